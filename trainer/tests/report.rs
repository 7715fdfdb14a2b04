//! `acssil report` on hand-made run folders whose numbers are worked out below.

use std::path::Path;
use std::process::Command;

mod common;
use common::created_dir;

const HEADER: &str = "step,episode,kind,train/success_rate,eval/success_rate,eval/return";

/// A run folder: a config of defaults but task, method, seed and `extra`; eval rows at 50K,
/// 100K and 150K (or the first two only, unfinished) ending at `last`.
#[allow(clippy::too_many_arguments)]
fn run(root: &Path, folder: &str, task: &str, method: &str, seed: u64, extra: &str, last: f64, finished: bool) {
    let dir = root.join(folder).join(format!("s{seed}"));
    std::fs::create_dir_all(&dir).unwrap();
    std::fs::write(
        dir.join("config.toml"),
        format!("task = \"{task}\"\nmethod = \"{method}\"\nseed = {seed}\n{extra}"),
    )
    .unwrap();
    std::fs::write(dir.join("run.json"), "{\"git_revision\": \"0123456789abcdef\", \"scene_version\": 4}").unwrap();
    let mut metrics =
        format!("{HEADER}\n1000,20,train,0,,\n50000,1000,eval,,0.1,-45\n100000,2000,eval,,{},-40\n", last / 2.0);
    if finished {
        metrics.push_str(&format!("150000,3000,eval,,{last},-30\n"));
        std::fs::write(dir.join("policy.safetensors"), b"").unwrap();
    }
    std::fs::write(dir.join("metrics.csv"), metrics).unwrap();
}

fn report(roots: &[&Path], out: &Path) -> std::process::Output {
    report_with(roots, out, &[])
}

/// `acssil report` with options besides `--out`.
fn report_with(roots: &[&Path], out: &Path, options: &[&str]) -> std::process::Output {
    Command::new(env!("CARGO_BIN_EXE_acssil"))
        .arg("report")
        .args(roots)
        .arg("--out")
        .arg(out)
        .args(options)
        .output()
        .unwrap()
}

#[test]
fn the_report_holds_numbers_worked_by_hand_and_repeats_its_bytes() {
    let root = created_dir("runs");
    let runs = root.join("runs");
    for (seed, last) in [(1, 1.0), (2, 0.9), (3, 0.5)] {
        run(&runs, "needle-pick/ac-ssil", "needle-pick", "ac-ssil", seed, "", last, true);
    }
    run(&runs, "needle-pick/base-ac", "needle-pick", "base-ac", 1, "", 0.5, true);
    run(&runs, "needle-pick/base-ac", "needle-pick", "base-ac", 2, "", 0.0, true);
    // Another setting in its own folder, and one hidden in the same folder: neither is pooled.
    run(&runs, "needle-pick/ac-ssil-none", "needle-pick", "ac-ssil", 1, "[replay]\ndemos = \"none\"\n", 0.0, true);
    run(&runs, "needle-pick/dex", "needle-pick", "dex", 1, "", 1.0, true);
    run(&runs, "needle-pick/dex", "needle-pick", "dex", 2, "[ssil]\nk_neighbours = 7\n", 0.2, true);
    run(&runs, "peg-transfer/ac-ssil", "peg-transfer", "ac-ssil", 1, "[ssil]\nknn = \"gemm\"\n", 0.75, true);
    run(&runs, "peg-transfer/ac-ssil", "peg-transfer", "ac-ssil", 2, "[ssil]\nknn = \"gemm\"\n", 0.85, true);
    run(&runs, "peg-transfer/ac-ssil-k10", "peg-transfer", "ac-ssil", 1, "[ssil]\nk_neighbours = 10\n", 0.6, true);
    run(&runs, "peg-transfer/base-ac", "peg-transfer", "base-ac", 1, "", 0.4, false);
    // Scene versions: version 4 changed PegTransfer only, so a needle-pick run of version 3
    // pools with version 4's, while a peg-transfer run of version 3 is its own cell, outside
    // Table I (which holds this build's scene only).
    let v3 = "{\"git_revision\": \"fedcba9876543210\", \"scene_version\": 3}";
    std::fs::write(runs.join("needle-pick/ac-ssil/s3/run.json"), v3).unwrap();
    run(&runs, "peg-transfer/dex", "peg-transfer", "dex", 1, "", 0.9, true);
    std::fs::write(runs.join("peg-transfer/dex/s1/run.json"), v3).unwrap();
    std::fs::create_dir_all(runs.join("broken/s1")).unwrap();
    std::fs::write(runs.join("broken/s1/config.toml"), "seed = \"one\"").unwrap();
    std::fs::write(runs.join("broken/s1/metrics.csv"), HEADER).unwrap();

    let (a, b) = (root.join("a"), root.join("b"));
    let o = report(&[&runs], &a);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let md = std::fs::read_to_string(a.join("report.md")).unwrap();
    let row = |task: &str| {
        md.lines()
            .find(|l| l.starts_with(&format!("| {task} |")))
            .unwrap_or_else(|| panic!("no {task} row in {md}"))
            .to_string()
    };

    // Table I, needle-pick: AC-SSIL 1.0, 0.9, 0.5 -> mean 0.80, population std
    // sqrt((0.04 + 0.01 + 0.09) / 3) = 0.216; Base AC 0.5, 0.0 -> 0.25 ± 0.25, and its bootstrap
    // means are 0, 0.25 or 0.5 (1/4, 1/2, 1/4): the 95% interval [0.00, 0.50]. The replay.demos
    // = "none" run and DEX's K = 7 seed are cells of their own, outside Table I.
    let np = row("needle-pick");
    assert!(np.contains("| 0.80 ± 0.22 ["), "{np}");
    assert!(np.contains("] (3) · paper 0.99 ± 0.02"), "{np}");
    assert!(np.contains("0.25 ± 0.25 [0.00, 0.50] (2) · paper —"), "{np}");
    assert!(np.contains("| 1.00 (1) · paper 0.99 ± 0.02"), "DEX seed 1 only, no interval: {np}");
    assert!(!np.contains("**"), "no needle-pick interval misses the paper: {np}");
    // peg-transfer: ssil.knn chooses only the search, so those runs are Table I's: 0.75 and
    // 0.85 -> 0.80 [0.75, 0.85], which misses the paper's 0.94 by more than 1/20: bold, and
    // said below the table. Base AC is unfinished and not counted.
    let pt = row("peg-transfer");
    assert!(pt.contains("**0.80 ± 0.05 [0.75, 0.85] (2)** · paper 0.94 ± 0.04"), "{pt}");
    assert!(pt.contains("— · paper 0.81"), "{pt}");
    assert!(
        md.contains("- peg-transfer: ours below the paper for ac-ssil (0.80 [0.75, 0.85] vs 0.94); 6 not run."),
        "{md}"
    );
    assert!(
        md.contains(
            "- needle-pick: no interval misses the paper's value; 1 with a single run (no interval); 4 not run."
        ),
        "{md}"
    );

    // The paper's claims: the lift needs Base AC's runs; P(AC-SSIL > DEX) on needle-pick:
    // 1.0 ties 1.0, 0.9 and 0.5 lose -> 0.5 / 3 = 0.17; K = 10 has one run, so K is unresolved.
    for line in [
        "| AC-SSIL lifts peg-transfer over Base AC | 0.81 → 0.94 | Base AC not run → AC-SSIL 0.80 ± 0.05 [0.75, 0.85] (2) | not resolved",
        "| P(AC-SSIL > dex) = 0.17 [",
        "over 1 task (1 runs of dex)",
        "K = 5: 0.80 ± 0.05 [0.75, 0.85] (2); K = 10: 0.60 (1) | not resolved: some K has a single run |",
    ] {
        assert!(md.contains(line), "expected {line:?} in\n{md}");
    }

    // IQM of AC-SSIL over both tasks: [0.5, 0.75, 0.85, 0.9, 1.0], one cut from each end ->
    // 0.833. P(AC-SSIL > Base AC) on needle-pick alone: of the 6 pairs, 5 wins and a tie
    // (0.5 = 0.5) -> 5.5 / 6 = 0.917. DEX has one run a task: no interval.
    let agg = |m: &str| {
        md.lines().find(|l| l.starts_with(&format!("| {m} | "))).unwrap_or_else(|| panic!("no {m} row")).to_string()
    };
    assert!(agg("ac-ssil").starts_with("| ac-ssil | 2 | 5 | 0.833 |"), "{}", agg("ac-ssil"));
    assert!(agg("base-ac").contains("| 0.917 (1 task) |"), "{}", agg("base-ac"));
    assert!(agg("base-ac").starts_with("| base-ac | 1 | 2 | 0.250 |"), "{}", agg("base-ac"));
    assert!(agg("dex").starts_with("| dex | 1 | 1 | 1.000 | — |"), "{}", agg("dex"));
    // P(AC-SSIL > DEX) is one number in two places: the checklist's interval is the
    // aggregates table's, rounded to two places (each once drew its own resamples).
    let bounds = |text: &str, after: &str| -> Vec<f64> {
        let tail = &text[text.find(after).unwrap_or_else(|| panic!("no {after:?} in {text}")) + after.len()..];
        let inside = &tail[tail.find('[').unwrap() + 1..tail.find(']').unwrap()];
        inside.split(", ").map(|v| v.parse().unwrap()).collect()
    };
    let (claim, table) = (bounds(&md, "P(AC-SSIL > dex) = "), bounds(&agg("dex"), "(1 task) |"));
    assert!(claim.iter().zip(&table).all(|(c, t)| (c - t).abs() <= 0.005 + 1e-9), "{claim:?} vs {table:?}");

    // Every cell, with its settings; nothing pooled across folders or settings.
    for line in [
        "needle-pick/ac-ssil-none | ac-ssil | none | 4 | f32 | replay.demos = \"none\" | 0123456 | 1 | 1 |",
        "needle-pick/dex (settings 2) | dex | recorded | 4 | f32 | ssil.k_neighbours = 7 |",
        "peg-transfer/ac-ssil-k10 | ac-ssil | recorded | 4 | f32 | ssil.k_neighbours = 10 |",
        "peg-transfer/base-ac | base-ac | recorded | 4 | f32 | — | 0123456 | 1 | 0 (in progress: s1 at 100000) | — |",
        "needle-pick/ac-ssil | ac-ssil | recorded | 4 | f32 | — | 0123456, fedcba9 | 1, 2, 3 | 3 |",
        "peg-transfer/dex | dex | recorded | 3 | f32 | — | fedcba9 | 1 | 1 | 0.90 (1) |",
    ] {
        assert!(md.contains(line), "expected {line:?} in\n{md}");
    }
    assert!(md.contains("broken/s1: config.toml is not a config of this version"), "{md}");
    for fig in ["curves-table1.svg", "fig4.svg", "fig5.svg", "cells.svg"] {
        let svg = std::fs::read_to_string(a.join(fig)).unwrap();
        assert!(svg.starts_with("<svg") && md.contains(&format!("]({fig})")), "{fig}");
    }
    let fig5 = std::fs::read_to_string(a.join("fig5.svg")).unwrap();
    assert!(fig5.contains("K = 10 (1)"), "the K panel names K = 10");
    // A band (the 95% interval of the mean) for each series of two seeds or more, in panel
    // order: (a) AC-SSIL; (b) K = 5 (AC-SSIL's Table I cell; K = 10 has one run, no band);
    // (c) all demos (the same cell). That cell keeps AC-SSIL's colour in every panel; K = 10
    // takes the first colour left.
    let bands: Vec<&str> = fig5
        .lines()
        .filter(|l| l.starts_with("<polygon opacity=\"0.15\""))
        .filter_map(|l| l.split("fill=\"").nth(1).and_then(|f| f.split('"').next()))
        .collect();
    let (ac_ssil, first) = ("#2CA02C", "#1F77B4");
    assert_eq!(bands, [ac_ssil, ac_ssil, ac_ssil], "bands in fig5.svg");
    assert!(fig5.contains(&format!("stroke=\"{first}\"")), "K = 10's line takes the first free colour");
    // Every cell has its curve in cells.svg, settings or not.
    let all = std::fs::read_to_string(a.join("cells.svg")).unwrap();
    for label in ["ac-ssil-none (1)", "ac-ssil-k10 (1)", "dex (settings 2) (1)", "ac-ssil (2)"] {
        assert!(all.contains(label), "{label} in cells.svg");
    }

    // The same runs give the same bytes.
    assert!(report(&[&runs], &b).status.success());
    for f in ["report.md", "curves-table1.svg", "fig4.svg", "fig5.svg", "cells.svg"] {
        assert_eq!(std::fs::read(a.join(f)).unwrap(), std::fs::read(b.join(f)).unwrap(), "{f}");
    }

    let o = report(&[&root.join("nowhere")], &root.join("c"));
    assert_eq!(o.status.code(), Some(2));
    assert!(String::from_utf8_lossy(&o.stderr).contains("is not a folder"));
    let _ = std::fs::remove_dir_all(&root);
}

#[test]
fn state_only_cells_stand_beside_their_recorded_cell_with_a_worked_difference() {
    let root = created_dir("state-only");
    let runs = root.join("runs");
    let inferred = "[replay]\ndemos = \"inferred\"\n";
    for seed in [1, 2] {
        run(&runs, "needle-regrasp/dex-recorded", "needle-regrasp", "dex", seed, "", 1.0, true);
        run(&runs, "needle-regrasp/dex-inferred", "needle-regrasp", "dex", seed, inferred, 0.0, true);
        run(&runs, "needle-regrasp/col-recorded", "needle-regrasp", "col", seed, "", 1.0, true);
    }
    run(&runs, "needle-regrasp/col-inferred", "needle-regrasp", "col", 1, inferred, 0.0, true);
    run(&runs, "needle-regrasp/col-inferred", "needle-regrasp", "col", 2, inferred, 1.0, true);
    // Another setting besides replay.demos: not a same-method comparison, so not a row.
    run(
        &runs,
        "needle-regrasp/col-inferred-k7",
        "needle-regrasp",
        "col",
        1,
        &format!("{inferred}[ssil]\nk_neighbours = 7\n"),
        1.0,
        true,
    );
    // The inverse-dynamics model's own settings keep a cell state-only: a row of its own, named.
    for seed in [1, 2] {
        let masked = format!("{inferred}[idm]\nmask_clamped = true\n");
        run(&runs, "needle-regrasp/col-inferred-masked", "needle-regrasp", "col", seed, &masked, 1.0, true);
    }
    // No recorded cell of its task and method; and a single state-only run.
    run(&runs, "needle-regrasp/awac-inferred", "needle-regrasp", "awac", 1, inferred, 0.5, true);
    run(
        &runs,
        "needle-regrasp/ac-ssil-none",
        "needle-regrasp",
        "ac-ssil",
        1,
        "[replay]\ndemos = \"none\"\n",
        0.0,
        true,
    );
    run(&runs, "needle-regrasp/ac-ssil-recorded", "needle-regrasp", "ac-ssil", 1, "", 1.0, true);

    let out = root.join("report");
    let o = report(&[&runs], &out);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let md = std::fs::read_to_string(out.join("report.md")).unwrap();
    let section = md.split("## State-only vs action-based, same method").nth(1).expect("no state-only section");
    let section = section.split("\n## ").next().unwrap();
    let row = |method: &str| {
        section
            .lines()
            .find(|l| l.starts_with(&format!("| needle-regrasp | {method} |")))
            .unwrap_or_else(|| panic!("no {method} row in {section}"))
            .to_string()
    };
    // DEX: 0, 0 against 1, 1: every resample's difference is -1.
    let dex = row("dex (inferred)");
    assert!(
        dex.contains("| 1.00 ± 0.00 [1.00, 1.00] (2) | 0.00 ± 0.00 [0.00, 0.00] (2) | -1.00 [-1.00, -1.00] |"),
        "{dex}"
    );
    assert!(dex.ends_with("| state-only below recorded |"), "{dex}");
    // CoL: 0, 1 against 1, 1: the state-only side resamples to means 0, 0.5, 1 (1/4, 1/2,
    // 1/4 of the time), so the difference's 2.5th and 97.5th percentiles are -1 and 0.
    let col = row("col (inferred)");
    assert!(col.contains("| -0.50 [-1.00, +0.00] | level: the interval holds 0 |"), "{col}");
    assert_eq!(section.matches("| col (inferred) |").count(), 1, "the K = 7 cell is not a same-method row: {section}");
    let masked = row("col (inferred, idm.mask_clamped = true)");
    assert!(masked.contains("| +0.00 [+0.00, +0.00] | level: the interval holds 0 |"), "{masked}");
    assert!(row("awac (inferred)").contains("| not run | 0.50 (1) | — | not resolved: no recorded run |"));
    assert!(row("ac-ssil (none)").contains("| 1.00 (1) | 0.00 (1) | -1.00 | not resolved: needs 2 or more"));
    assert!(!section.contains("(recorded) |"), "recorded cells are not state-only rows: {section}");
}

#[test]
fn last_evals_averages_each_runs_last_evaluations_and_says_so() {
    let root = created_dir("runs-last-evals");
    let runs = root.join("runs");
    // Each run's evaluations: 0.1, last / 2, last.
    for (seed, last) in [(1, 1.0), (2, 0.9), (3, 0.5)] {
        run(&runs, "needle-pick/ac-ssil", "needle-pick", "ac-ssil", seed, "", last, true);
    }
    let with = |n: &str, out: &str| report_with(&[&runs], &root.join(out), &["--last-evals", n]);
    let row = |out: &str| {
        let md = std::fs::read_to_string(root.join(out).join("report.md")).unwrap();
        let row = md.lines().find(|l| l.starts_with("| needle-pick |")).unwrap().to_string();
        (md, row)
    };
    // Two: 0.75, 0.675, 0.375 -> mean 0.60, population std sqrt(0.07875 / 3) = 0.162.
    assert!(with("2", "two").status.success());
    let (md, np) = row("two");
    assert!(np.contains("0.60 ± 0.16 [0.38, 0.75] (3)"), "{np}");
    assert!(md.contains("--last-evals 2` from"), "the command names the option: {md}");
    assert!(md.contains("Success is the mean of the run's last 2 evaluations"), "{md}");
    // Five, where each run has three: all three averaged, 0.533, 0.483, 0.283 -> 0.43.
    assert!(with("5", "five").status.success());
    assert!(row("five").1.contains("0.43 ± "), "{}", row("five").1);
    // One is the default's reading, byte for byte.
    assert!(with("1", "one").status.success());
    assert!(report(&[&runs], &root.join("default")).status.success());
    assert_eq!(
        std::fs::read(root.join("one/report.md")).unwrap(),
        std::fs::read(root.join("default/report.md")).unwrap()
    );
    let o = with("0", "zero");
    assert_eq!(o.status.code(), Some(2));
    assert!(String::from_utf8_lossy(&o.stderr).contains("--last-evals"), "{}", String::from_utf8_lossy(&o.stderr));
    let _ = std::fs::remove_dir_all(&root);
}

/// A DEX-code run on SurRoL as committed under results/reference: eval.csv with an
/// evaluation every 15K steps, the last (at `last_step`) scoring `last`.
fn surrol_run(root: &Path, task: &str, agent: &str, seed: u64, last: f64, last_step: u64) {
    let dir = root.join(task).join(agent).join(format!("s{seed}"));
    std::fs::create_dir_all(&dir).unwrap();
    let mut csv = "episode,episode_length,episode_reward,episode_sr,frame,step\n".to_string();
    for step in (15_000..last_step).step_by(15_000) {
        csv.push_str(&format!("{}.0,50.0,-50.0,0.0,{step},{step}.0\n", step / 50));
    }
    csv.push_str(&format!("{}.0,50.0,-20.0,{last},{last_step},{last_step}.0\n", last_step / 50));
    std::fs::write(dir.join("eval.csv"), csv).unwrap();
}

/// The checklist's SurRoL column: the lift and P(AC-SSIL > DEX) from the DEX code's runs,
/// worked by hand; unfinished and shorter-run folders are not counted.
#[test]
fn the_surrol_column_tests_the_claims_on_the_dex_codes_runs() {
    let root = created_dir("runs-surrol");
    let (runs, reference) = (root.join("runs"), root.join("reference"));
    run(&runs, "peg-transfer/ac-ssil", "peg-transfer", "ac-ssil", 1, "", 0.8, true);
    for (seed, last) in [(1, 0.5), (2, 0.7)] {
        surrol_run(&reference, "peg-transfer", "ddpg-surrol", seed, last, 150_000);
    }
    for (seed, last) in [(1, 0.9), (2, 1.0)] {
        surrol_run(&reference, "peg-transfer", "ac-ssil-demos-surrol", seed, last, 150_000);
    }
    surrol_run(&reference, "peg-transfer", "dex-surrol", 1, 0.95, 150_000);
    // Cut off at 60K: listed, not counted; a 60K-step folder is another setting.
    surrol_run(&reference, "peg-transfer", "dex-surrol", 2, 0.0, 60_000);
    surrol_run(&reference, "peg-transfer", "dex-surrol-60k", 1, 0.0, 60_000);
    let out = root.join("out");
    let o = report_with(&[&runs], &out, &["--reference", reference.to_str().unwrap()]);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let md = std::fs::read_to_string(out.join("report.md")).unwrap();
    assert!(
        md.contains("peg-transfer base-ac 2, peg-transfer dex 1, peg-transfer ac-ssil 2; 1 unfinished, not counted"),
        "{md}"
    );
    let row = |claim: &str| md.lines().find(|l| l.starts_with(&format!("| {claim} |"))).unwrap().to_string();
    // Base AC 0.6, AC-SSIL 0.95: +0.35, and every resample's AC-SSIL (0.9 or 1.0) beats every
    // Base AC (0.5 or 0.7), so the interval is above 0.
    let lift = row("AC-SSIL lifts peg-transfer over Base AC");
    assert!(lift.contains("| Base AC 0.60 ± 0.10 ["), "{lift}");
    assert!(lift.contains("] (2) → AC-SSIL 0.95 ± 0.05 ["), "{lift}");
    assert!(lift.ends_with("difference +0.35 [+0.20, +0.50] | holds: the lift's interval is above 0 |"), "{lift}");
    // 0.9 loses to DEX's 0.95 and 1.0 beats it: P = 0.5, on par.
    let dex = row("AC-SSIL on par with or above dex");
    assert!(dex.contains("| P(AC-SSIL > dex) = 0.50 ["), "{dex}");
    assert!(dex.ends_with("over 1 task (1 runs of dex) | holds: on par (the interval holds 0.5) |"), "{dex}");
    // No SurRoL runs of NeedleRegrasp; nothing of the DEX code for the methods it has no agent run of.
    assert!(row("AC-SSIL lifts needle-regrasp over Base AC")
        .ends_with("| Base AC not run → AC-SSIL not run | not resolved: needs 2 or more finished runs on each side |"));
    assert!(row("AC-SSIL on par with or above col").ends_with("| — | — |"));

    // A broken eval.csv is refused with its path, not read as zeros.
    std::fs::write(reference.join("peg-transfer/dex-surrol/s1/eval.csv"), "episode,step\n1,2\n").unwrap();
    let o = report_with(&[&runs], &root.join("out2"), &["--reference", reference.to_str().unwrap()]);
    assert!(!o.status.success());
    assert!(
        String::from_utf8_lossy(&o.stderr).contains("has no episode_sr column"),
        "{}",
        String::from_utf8_lossy(&o.stderr)
    );
}
