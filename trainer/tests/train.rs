//! Training from the command line, with tiny budgets: determinism, exact resume, the export
//! read back by Python, and refusals.

use std::path::Path;
use std::process::Command;

mod common;
use common::{acssil, fresh_dir, metrics_without_clock, TINY};

fn train(dir: &Path, steps: &str, method: &str) -> std::process::Output {
    train_with(dir, steps, method, &[])
}

fn train_with(dir: &Path, steps: &str, method: &str, extra: &[&str]) -> std::process::Output {
    let mut args = vec![
        "train",
        "--task",
        "needle-pick",
        "--method",
        method,
        "--seed",
        "4",
        "--steps",
        steps,
        "--out",
        dir.to_str().unwrap(),
    ];
    args.extend_from_slice(TINY);
    args.extend_from_slice(extra);
    acssil(&args)
}

#[test]
fn same_seed_same_metrics_and_exact_resume() {
    let a = fresh_dir("a");
    let o = train(&a, "600", "ac-ssil");
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let b = fresh_dir("b");
    assert!(train(&b, "600", "ac-ssil").status.success());
    let ma = metrics_without_clock(&a);
    assert_eq!(ma, metrics_without_clock(&b), "same seed, same metrics");
    assert!(ma.len() > 6 && ma.iter().any(|l| l.contains(",eval,")));
    for f in [
        "config.toml",
        "run.json",
        "checkpoint.safetensors",
        "policy.safetensors",
        "policies/step-200.safetensors",
        "policies/step-600.safetensors",
    ] {
        assert!(a.join(f).exists(), "{f}");
    }
    let run: serde_json::Value = serde_json::from_str(&std::fs::read_to_string(a.join("run.json")).unwrap()).unwrap();
    assert!(run["command"].is_array());
    // The revision the binary was built from (a build script bakes it in).
    let head =
        Command::new("git").args(["rev-parse", "HEAD"]).current_dir(env!("CARGO_MANIFEST_DIR")).output().unwrap();
    let head = String::from_utf8_lossy(&head.stdout).trim().to_string();
    let revision = run["git_revision"].as_str().unwrap();
    assert!(!head.is_empty() && revision.starts_with(&head), "run.json names {revision}, the checkout is at {head}");
    // The demo setting is named in run.json, config.toml and the trainer's first line.
    assert_eq!(run["replay_demos"], "recorded");
    assert!(std::fs::read_to_string(a.join("config.toml")).unwrap().contains("demos = \"recorded\""));
    let first = String::from_utf8_lossy(&o.stderr).lines().next().unwrap_or_default().to_string();
    assert!(first.contains("replay.demos = recorded"), "{first}");
    // So is the reading of eq. 7 an SSIL run trains.
    assert_eq!((&run["ssil_memory"], &run["ssil_penalty"]), (&"demos".into(), &"discounted".into()));
    assert!(first.contains("ssil.memory = demos, ssil.penalty = discounted"), "{first}");
    let toml = std::fs::read_to_string(a.join("config.toml")).unwrap();
    assert!(toml.contains("memory = \"demos\"") && toml.contains("penalty = \"discounted\""), "{toml}");

    // Stopped at a checkpoint (400 steps), then resumed to 600: the same run.
    let c = fresh_dir("c");
    assert!(train(&c, "400", "ac-ssil").status.success());
    let o = acssil(&["train", "--resume", c.to_str().unwrap(), "--steps", "600"]);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    assert_eq!(ma, metrics_without_clock(&c), "resumed run diverged");
    assert_eq!(
        std::fs::read(a.join("policy.safetensors")).unwrap(),
        std::fs::read(c.join("policy.safetensors")).unwrap()
    );

    // A run folder is never overwritten.
    let o = train(&a, "600", "ac-ssil");
    assert_eq!(o.status.code(), Some(2));
    assert!(String::from_utf8_lossy(&o.stderr).contains("--resume"));
}

/// The default k-NN search (`auto`: the batched gemm search for the learner's batches) trains
/// the very run `ssil.knn = "gemm"` does, so committed gemm runs are runs of the default.
#[test]
fn the_default_search_trains_the_gemm_run_bit_for_bit() {
    for method in ["ac-ssil", "ac-std"] {
        let (auto, gemm) = (fresh_dir(&format!("knn-auto-{method}")), fresh_dir(&format!("knn-gemm-{method}")));
        assert!(train(&auto, "600", method).status.success());
        assert!(train_with(&gemm, "600", method, &["--set", "ssil.knn=\"gemm\""]).status.success());
        assert_eq!(metrics_without_clock(&auto), metrics_without_clock(&gemm), "{method}");
        assert_eq!(
            std::fs::read(auto.join("policy.safetensors")).unwrap(),
            std::fs::read(gemm.join("policy.safetensors")).unwrap(),
            "{method}"
        );
        let config = std::fs::read_to_string(auto.join("config.toml")).unwrap();
        assert!(config.contains("knn = \"auto\""), "{config}");
    }
}

#[test]
fn exported_policy_reads_the_same_in_python() {
    let d = fresh_dir("py");
    assert!(train(&d, "200", "base-ac").status.success());
    let policy = d.join("policy.safetensors");
    let trace = d.join("trace.jsonl");
    let o = acssil(&[
        "eval",
        "--policy",
        policy.to_str().unwrap(),
        "--task",
        "needle-pick",
        "--episodes",
        "2",
        "--seed",
        "3",
        "--trace",
        trace.to_str().unwrap(),
        "--json",
    ]);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let v: serde_json::Value = serde_json::from_str(String::from_utf8_lossy(&o.stdout).trim()).unwrap();
    assert_eq!(v["episodes"], 2);
    assert!(v["success_rate"].is_number() && v["return_mean"].is_number());
    assert_eq!(std::fs::read_to_string(&trace).unwrap().lines().count(), 100);
    let script = concat!(env!("CARGO_MANIFEST_DIR"), "/../tests/python/check_policy.py");
    let o = Command::new("python3").args([script, policy.to_str().unwrap(), trace.to_str().unwrap()]).output().unwrap();
    assert!(
        o.status.success(),
        "python check failed: {}{}",
        String::from_utf8_lossy(&o.stdout),
        String::from_utf8_lossy(&o.stderr)
    );
    assert!(String::from_utf8_lossy(&o.stdout).contains("100 actions agree"));
}

/// The baselines from the command line: DEX (her_seq batches, a demo buffer), CoL (BC
/// pre-training before the first update), and on the SAC backbone AWAC (an offline phase) and
/// AMP (discriminator steps) resume exactly; an action-based method refuses a state-only demo
/// file, naming itself.
#[test]
fn baselines_resume_exactly_and_refuse_state_only_demos() {
    let extra: &[&str] = &["--set", "awac.offline_steps=20", "--set", "amp.disc_steps=2"];
    for method in ["dex", "col", "awac", "amp"] {
        let a = fresh_dir(&format!("{method}-a"));
        let o = train_with(&a, "600", method, extra);
        assert!(o.status.success(), "{method}: {}", String::from_utf8_lossy(&o.stderr));
        let c = fresh_dir(&format!("{method}-c"));
        assert!(train_with(&c, "400", method, extra).status.success());
        let o = acssil(&["train", "--resume", c.to_str().unwrap(), "--steps", "600"]);
        assert!(o.status.success(), "{method}: {}", String::from_utf8_lossy(&o.stderr));
        assert_eq!(metrics_without_clock(&a), metrics_without_clock(&c), "{method}: resumed run diverged");
        let config = std::fs::read_to_string(a.join("config.toml")).unwrap();
        assert!(config.contains(&format!("method = \"{method}\"")) && config.contains("[guidance]"), "{config}");
    }
    let d = fresh_dir("state-only");
    std::fs::create_dir_all(&d).unwrap();
    let file = d.join("demos.safetensors");
    let o =
        acssil(&["demos", "--task", "needle-pick", "--episodes", "2", "--state-only", "--out", file.to_str().unwrap()]);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let out = d.join("run");
    let o = acssil(&[
        "train",
        "--task",
        "needle-pick",
        "--method",
        "ddpgbc",
        "--demos",
        file.to_str().unwrap(),
        "--set",
        "replay.demos=\"none\"",
        "--out",
        out.to_str().unwrap(),
    ]);
    let err = String::from_utf8_lossy(&o.stderr);
    assert_eq!(o.status.code(), Some(2), "{err}");
    assert!(err.contains("method ddpgbc learns from demonstrated actions") && err.contains("state-only"), "{err}");
    // The same file serves a state-only method.
    let mut args = vec![
        "train",
        "--task",
        "needle-pick",
        "--method",
        "ac-std",
        "--demos",
        file.to_str().unwrap(),
        "--set",
        "replay.demos=\"none\"",
        "--steps",
        "200",
        "--out",
        out.to_str().unwrap(),
    ];
    args.extend_from_slice(TINY);
    let o = acssil(&args);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
}

#[test]
fn bad_input_is_refused_with_exit_2() {
    let expect_2 = |args: &[&str], needle: &str| {
        let o = acssil(args);
        let err = String::from_utf8_lossy(&o.stderr).to_string();
        assert_eq!(o.status.code(), Some(2), "{args:?}: {err}");
        assert!(err.contains(needle), "{args:?}: {err}");
    };
    let d = fresh_dir("bad");
    expect_2(
        &["train", "--method", "ddpg-plus", "--out", d.to_str().unwrap()],
        "[possible values: base-ac, actor-ssil, ac-ssil, ddpgbc, col, dex, ac-bc, ac-std, awac, amp]",
    );
    expect_2(
        &["train", "--set", "ssil.k_nieghbours=3", "--out", d.to_str().unwrap()],
        "unknown config key 'k_nieghbours'",
    );
    expect_2(&["train", "--set", "nope.x=1", "--out", d.to_str().unwrap()], "unknown config section 'nope'");
    expect_2(&["train", "--set", "ddpg.gamma=fast", "--out", d.to_str().unwrap()], "ddpg.gamma=fast");
    expect_2(&["train", "--set", "replay.demos=\"all\"", "--out", d.to_str().unwrap()], "replay.demos");
    expect_2(&["train", "--set", "ssil.memory=\"minibatch\"", "--out", d.to_str().unwrap()], "ssil.memory");
    expect_2(
        &["train", "--set", "ssil.memory=\"batch\"", "--set", "ssil.match=\"obs\"", "--out", d.to_str().unwrap()],
        "ssil.match = \"obs\" needs ssil.memory = \"demos\"",
    );
    // The retired boolean says what to write instead, from --set and from a config file.
    expect_2(
        &["train", "--set", "replay.demo_transitions=true", "--out", d.to_str().unwrap()],
        "write replay.demos = \"recorded\"",
    );
    let old = d.with_extension("toml");
    std::fs::write(&old, "[replay]\ndemo_transitions = true\n").unwrap();
    expect_2(
        &["train", "--config", old.to_str().unwrap(), "--out", d.to_str().unwrap()],
        "write replay.demos = \"recorded\"",
    );
    expect_2(
        &["train", "--set", "replay.demos=\"none\"", "--set", "replay.keep_demos=true", "--out", d.to_str().unwrap()],
        "replay.keep_demos keeps the recorded demo episodes",
    );
    expect_2(
        &["train", "--set", "train.demo_episodes=101", "--out", d.to_str().unwrap()],
        "train.demo_episodes = 101, but",
    );
    let gauze = concat!(env!("CARGO_MANIFEST_DIR"), "/../assets/demos/gauze-retrieve.safetensors");
    expect_2(&["train", "--demos", gauze, "--out", d.to_str().unwrap()], "expected needle-pick");

    // Policies: another task, truncated, NaN weights, not a policy at all.
    let p = fresh_dir("pol");
    assert!(train(&p, "200", "base-ac").status.success());
    let good = std::fs::read(p.join("policy.safetensors")).unwrap();
    let path = p.join("x.safetensors");
    let eval = |bytes: &[u8], task: &str, needle: &str| {
        std::fs::write(&path, bytes).unwrap();
        expect_2(&["eval", "--policy", path.to_str().unwrap(), "--task", task, "--episodes", "1"], needle);
    };
    eval(&good, "peg-transfer", "for task needle-pick, expected peg-transfer");
    eval(&good[..good.len() - 100], "needle-pick", "not a safetensors file");
    eval(b"hello", "needle-pick", "not a safetensors file");
    let demos = std::fs::read(gauze).unwrap();
    eval(&demos, "gauze-retrieve", "not an acssil policy file");
    let bytes = acssil_core::io::policy::to_bytes(&{
        let mut pol = acssil_core::io::policy::from_bytes(&good, acssil_core::env::Task::NeedlePick).unwrap();
        pol.layers[2].weight[7] = f32::NAN;
        pol
    })
    .unwrap();
    eval(&bytes, "needle-pick", "NaN");
    expect_2(&["eval", "--policy", "/nonexistent.safetensors", "--task", "needle-pick"], "reading /nonexistent");
}

#[test]
fn nan_losses_stop_training_and_keep_the_last_checkpoint() {
    let d = fresh_dir("nan");
    let mut args = vec!["train", "--method", "base-ac", "--steps", "2000", "--out", d.to_str().unwrap()];
    args.extend_from_slice(TINY);
    // Updates start after 6 random episodes, past the checkpoint at step 200.
    args.extend_from_slice(&[
        "--set",
        "train.seed_episodes=6",
        "--set",
        "ddpg.critic_lr=1e30",
        "--set",
        "ddpg.actor_lr=1e30",
    ]);
    let o = acssil(&args);
    let err = String::from_utf8_lossy(&o.stderr);
    assert_eq!(o.status.code(), Some(2), "{err}");
    assert!(err.contains("at env step 350"), "{err}");
    assert!(!d.join("policy.safetensors").exists(), "no policy from a diverged run");
    assert!(d.join("checkpoint.safetensors").exists(), "the last good checkpoint is kept");
    // It resumes from step 200, so the run can be continued with saner settings.
    let o = acssil(&["train", "--resume", d.to_str().unwrap(), "--steps", "300"]);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
}

/// `replay.keep_demos` is part of the state a checkpoint holds: with a buffer that fills
/// (100 demo episodes + 4 agent slots), a run resumed at 400 steps matches one run straight to 600.
#[test]
fn kept_demos_resume_exactly() {
    // Base AC on a buffer of 104 episodes: the 100 demos and 4 agent slots.
    let run = |dir: &Path, steps: &str, keep: bool| {
        let mut args = vec![
            "train",
            "--task",
            "needle-pick",
            "--method",
            "base-ac",
            "--seed",
            "4",
            "--steps",
            steps,
            "--out",
            dir.to_str().unwrap(),
        ];
        args.extend_from_slice(TINY);
        args.extend_from_slice(&["--set", "replay.capacity=5200"]);
        if keep {
            args.extend_from_slice(&["--set", "replay.keep_demos=true"]);
        }
        let o = acssil(&args);
        assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
        o
    };
    let a = fresh_dir("keep-a");
    let o = run(&a, "600", true);
    assert!(String::from_utf8_lossy(&o.stderr).contains("replay.demos = recorded (kept: never replaced)"));
    let run_json: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(a.join("run.json")).unwrap()).unwrap();
    assert_eq!(run_json["replay_keep_demos"], true);
    let c = fresh_dir("keep-c");
    run(&c, "400", true);
    let o = acssil(&["train", "--resume", c.to_str().unwrap(), "--steps", "600"]);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    assert_eq!(metrics_without_clock(&a), metrics_without_clock(&c), "resumed run diverged");
    assert_eq!(
        std::fs::read(a.join("policy.safetensors")).unwrap(),
        std::fs::read(c.join("policy.safetensors")).unwrap()
    );

    // Switched on at a checkpoint from before the first replacement (200 steps: 4 agent
    // episodes in the 4 slots beside the demos), it is the same run as keep_demos from the start.
    let d = fresh_dir("keep-d");
    run(&d, "200", false);
    let o = acssil(&["train", "--resume", d.to_str().unwrap(), "--steps", "600", "--keep-demos"]);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    assert_eq!(metrics_without_clock(&a), metrics_without_clock(&d), "keep_demos switched on at 200 steps");
    assert_eq!(
        std::fs::read(a.join("policy.safetensors")).unwrap(),
        std::fs::read(d.join("policy.safetensors")).unwrap()
    );
    let run_json: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(d.join("run.json")).unwrap()).unwrap();
    assert_eq!(
        (run_json["keep_demos_from_step"].as_u64(), run_json["replay_keep_demos"].as_bool()),
        (Some(200), Some(true))
    );

    // After the buffer has replaced episodes it is refused: the demos may already be gone.
    let e = fresh_dir("keep-e");
    run(&e, "400", false);
    let o = acssil(&["train", "--resume", e.to_str().unwrap(), "--steps", "600", "--keep-demos"]);
    assert_eq!(o.status.code(), Some(2));
    assert!(
        String::from_utf8_lossy(&o.stderr).contains("before the buffer first replaces an episode"),
        "{}",
        String::from_utf8_lossy(&o.stderr)
    );
}

/// `replay.demos = "inferred"`, from the command line, for AC-SSIL and every action-based
/// method (their demo actions are then the inverse-dynamics model's): a run resumes exactly
/// with its model and the learner's labels (metrics.csv, idm.csv and the policy as one run
/// straight through); the demo file's actions are never read (a file whose actions are all
/// NaN trains the very same run as the state-only file of the same demos); `idm-check`
/// reports on the model against recorded actions and refuses a state-only file.
#[test]
fn inferred_demos_resume_exactly_and_never_read_an_action() {
    let d = fresh_dir("inferred-demos");
    std::fs::create_dir_all(&d).unwrap();
    let (with, without, poisoned) =
        (d.join("with.safetensors"), d.join("state-only.safetensors"), d.join("nan.safetensors"));
    for (file, flag) in [(&with, None), (&without, Some("--state-only"))] {
        let mut args =
            vec!["demos", "--task", "needle-pick", "--episodes", "4", "--seed", "3", "--out", file.to_str().unwrap()];
        args.extend(flag);
        let o = acssil(&args);
        assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    }
    let bytes = std::fs::read(&with).unwrap();
    let mut set = acssil_core::io::demos::load_demo_set(&bytes, acssil_core::env::Task::NeedlePick).unwrap();
    set.action.as_mut().unwrap().iter_mut().for_each(|a| *a = f32::NAN);
    std::fs::write(&poisoned, acssil_core::io::demos::to_bytes(&set).unwrap()).unwrap();

    let extra = |file: &Path| -> Vec<String> {
        [
            "--demos",
            file.to_str().unwrap(),
            "--set",
            "replay.demos=\"inferred\"",
            "--set",
            "idm.hidden=32",
            "--set",
            "idm.batch_size=16",
            "--set",
            "idm.pretrain_updates=20",
            "--set",
            "idm.updates_per_episode=2",
            "--set",
            "idm.relabel_every_episodes=3",
            // CoL's BC pre-training and AWAC's offline phase, short: both read the labels.
            "--set",
            "guidance.col_pretrain_steps=20",
            "--set",
            "awac.offline_steps=20",
        ]
        .map(String::from)
        .to_vec()
    };
    let run = |dir: &Path, steps: &str, method: &str, file: &Path| {
        let args = extra(file);
        let args: Vec<&str> = args.iter().map(String::as_str).collect();
        let o = train_with(dir, steps, method, &args);
        assert!(o.status.success(), "{method}: {}", String::from_utf8_lossy(&o.stderr));
        o
    };
    let idm_rows = |dir: &Path| std::fs::read_to_string(dir.join("idm.csv")).unwrap();
    let policy = |dir: &Path| std::fs::read(dir.join("policy.safetensors")).unwrap();
    let mut finals = Vec::new();
    for method in ["ac-ssil", "dex", "col", "ddpgbc", "ac-bc", "awac"] {
        let a = fresh_dir(&format!("inferred-{method}-a"));
        let o = run(&a, "600", method, &without);
        assert!(String::from_utf8_lossy(&o.stderr).contains("replay.demos = inferred"));
        let rows = idm_rows(&a);
        assert_eq!(rows.lines().count(), 1 + 6, "{method}: a row per logging window: {rows}");
        let last: Vec<f64> = rows.lines().last().unwrap().split(',').map(|v| v.parse().unwrap()).collect();
        assert!(last[2] > 0.0 && (0.0..=1.0).contains(&last[3]), "{method}: loss and jaw agreement: {rows}");

        let b = fresh_dir(&format!("inferred-{method}-nan"));
        run(&b, "600", method, &poisoned);
        assert_eq!(metrics_without_clock(&a), metrics_without_clock(&b), "{method}: the NaN actions reached the run");
        assert_eq!(rows, idm_rows(&b), "{method}");
        assert_eq!(policy(&a), policy(&b), "{method}");

        let c = fresh_dir(&format!("inferred-{method}-c"));
        run(&c, "400", method, &without);
        let o = acssil(&["train", "--resume", c.to_str().unwrap(), "--steps", "600"]);
        assert!(o.status.success(), "{method}: {}", String::from_utf8_lossy(&o.stderr));
        assert_eq!(metrics_without_clock(&a), metrics_without_clock(&c), "{method}: resumed run diverged");
        assert_eq!(rows, idm_rows(&c), "{method}: idm.csv of the resumed run");
        assert_eq!(policy(&a), policy(&c), "{method}: the resumed run's policy");
        finals.push(policy(&a));
        if method == "dex" {
            // An action-based method's labels in use are its own demo buffer's.
            let check =
                acssil(&["idm-check", "--run", a.to_str().unwrap(), "--demos", with.to_str().unwrap(), "--json"]);
            assert!(check.status.success(), "{}", String::from_utf8_lossy(&check.stderr));
            let v: serde_json::Value = serde_json::from_str(String::from_utf8_lossy(&check.stdout).trim()).unwrap();
            assert_eq!(v["labels_in_use"]["source"], "the learner's demo buffer");
            assert_eq!(v["labels_in_use"]["report"]["transitions"].as_u64(), Some(200));
        }
        if method != "ac-ssil" {
            let _ = std::fs::remove_dir_all(&a);
        }
        let _ = std::fs::remove_dir_all(&b);
        let _ = std::fs::remove_dir_all(&c);
    }
    // The methods differ (each reads the labels its own way).
    for (i, p) in finals.iter().enumerate() {
        assert!(finals[..i].iter().all(|q| q != p), "two methods trained the same policy");
    }
    let a = std::env::temp_dir().join(format!("acssil-test-{}-inferred-ac-ssil-a", std::process::id()));

    let check = acssil(&["idm-check", "--run", a.to_str().unwrap(), "--demos", with.to_str().unwrap(), "--json"]);
    assert!(check.status.success(), "{}", String::from_utf8_lossy(&check.stderr));
    let v: serde_json::Value = serde_json::from_str(String::from_utf8_lossy(&check.stdout).trim()).unwrap();
    assert_eq!((v["env_steps"].as_u64(), v["report"]["transitions"].as_u64()), (Some(600), Some(200)));
    assert_eq!(v["report"]["mae"].as_array().unwrap().len(), 5);
    assert!(v["report"]["jaw_changes"].as_u64().unwrap() > 0, "the expert opens and closes its jaw");
    // The labels the learner trained on last, and every relabelling idm.csv logged.
    assert_eq!(v["labels_in_use"]["source"], "the replay buffer's demo episodes");
    assert_eq!(v["labels_in_use"]["report"]["transitions"].as_u64(), Some(200));
    let relabels = v["relabel_change"].as_array().unwrap();
    assert!(!relabels.is_empty() && relabels.iter().all(|r| r[1].as_f64().unwrap() >= 0.0), "{relabels:?}");
    // The model's loss, row for row as idm.csv logged it.
    let idm_csv = std::fs::read_to_string(a.join("idm.csv")).unwrap();
    let logged: Vec<(u64, f64)> = idm_csv
        .lines()
        .skip(1)
        .filter_map(|l| {
            let f: Vec<&str> = l.split(',').collect();
            Some((f[0].parse().ok()?, f[2].parse().ok()?))
        })
        .collect();
    let reported: Vec<(u64, f64)> =
        v["model_loss"].as_array().unwrap().iter().map(|r| (r[0].as_u64().unwrap(), r[1].as_f64().unwrap())).collect();
    assert!(!logged.is_empty() && reported == logged, "{reported:?} vs idm.csv {logged:?}");

    let refused = |args: &[&str], needle: &str| {
        let o = acssil(args);
        let err = String::from_utf8_lossy(&o.stderr).to_string();
        assert_eq!(o.status.code(), Some(2), "{args:?}: {err}");
        assert!(err.contains(needle), "{args:?}: {err}");
    };
    refused(&["idm-check", "--run", a.to_str().unwrap(), "--demos", without.to_str().unwrap()], "is state-only");
    let recorded = fresh_dir("inferred-recorded");
    assert!(train(&recorded, "200", "base-ac").status.success());
    refused(
        &["idm-check", "--run", recorded.to_str().unwrap(), "--demos", with.to_str().unwrap()],
        "needs an \"inferred\" run",
    );

    // A full replay buffer (6 episodes: 4 demos, then 12 of the agent's) replaces demo
    // episodes as it does the agent's: idm-check compares the labels of the demos it still
    // holds, each against its own recorded actions; DEX's own demo buffer keeps all four.
    for (method, source) in [("ac-ssil", "the replay buffer's demo episodes"), ("dex", "the learner's demo buffer")] {
        let full = fresh_dir(&format!("inferred-{method}-full"));
        let mut args = extra(&without);
        args.extend(["--set".to_string(), "replay.capacity=300".to_string()]);
        let args: Vec<&str> = args.iter().map(String::as_str).collect();
        let o = train_with(&full, "600", method, &args);
        assert!(o.status.success(), "{method}: {}", String::from_utf8_lossy(&o.stderr));
        let check =
            acssil(&["idm-check", "--run", full.to_str().unwrap(), "--demos", with.to_str().unwrap(), "--json"]);
        assert!(check.status.success(), "{method}: {}", String::from_utf8_lossy(&check.stderr));
        let v: serde_json::Value = serde_json::from_str(String::from_utf8_lossy(&check.stdout).trim()).unwrap();
        let held = v["labels_in_use"]["demo_episodes"].as_u64().unwrap();
        assert_eq!(v["labels_in_use"]["source"], source);
        assert_eq!(v["labels_in_use"]["report"]["transitions"].as_u64(), Some(50 * held), "{method}");
        if method == "dex" {
            assert_eq!(held, 4, "DEX's demo buffer is never replaced");
        } else {
            assert!(held < 4, "the buffer replaced no demo episode: the case is not tested");
        }
        let _ = std::fs::remove_dir_all(&full);
    }
}
