//! `acssil fidelity`: replays SurRoL recordings (`scripts/fidelity/record_surrol.py`) in our
//! scenes and reports, per task and kind of sequence, how far ours are from SurRoL's; with
//! `--check` it fails when any number is worse than a committed baseline.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use acssil_core::env::SCENE_VERSION;
use acssil_core::fidelity::{summarise, EpisodeReplay, KindSummary};
use acssil_core::io::record;
use anyhow::{bail, Context};
use clap::Args;
use indicatif::{ProgressBar, ProgressStyle};
use serde::{Deserialize, Serialize};

/// Where the committed recordings are.
pub const DEFAULT_DIR: &str = "results/reference/fidelity";

#[derive(Args)]
pub struct FidelityArgs {
    /// Recording files, or folders searched for `*.safetensors` recordings.
    #[arg(default_value = DEFAULT_DIR)]
    paths: Vec<PathBuf>,
    /// Write every kind's numbers (and the scene version) as JSON.
    #[arg(long)]
    json: Option<PathBuf>,
    /// Write each replayed episode's per-step errors and events as JSON lines.
    #[arg(long)]
    per_episode: Option<PathBuf>,
    /// Fail if any number is worse than this baseline's (a file written by --json).
    #[arg(long)]
    check: Option<PathBuf>,
    /// The scene version to replay in (4 or 5; default: this build's default version).
    #[arg(long, default_value_t = SCENE_VERSION)]
    scene_version: u32,
}

/// What `--json` writes and `--check` reads.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct FidelityReport {
    pub scene_version: u32,
    pub kinds: Vec<KindSummary>,
}

/// Every recording under `paths`, in a stable order (sorted by path).
pub fn recording_files(paths: &[PathBuf]) -> anyhow::Result<Vec<PathBuf>> {
    let mut files = vec![];
    for p in paths {
        if p.is_dir() {
            collect(p, &mut files)?;
        } else if p.exists() {
            files.push(p.clone());
        } else {
            bail!("{} does not exist", p.display());
        }
    }
    files.sort();
    if files.is_empty() {
        bail!(
            "no recordings (*.safetensors) under {}",
            paths.iter().map(|p| p.display().to_string()).collect::<Vec<_>>().join(", ")
        );
    }
    Ok(files)
}

fn collect(dir: &Path, out: &mut Vec<PathBuf>) -> anyhow::Result<()> {
    for entry in std::fs::read_dir(dir).with_context(|| format!("reading {}", dir.display()))? {
        let path = entry?.path();
        if path.is_dir() {
            collect(&path, out)?;
        } else if path.extension().is_some_and(|e| e == "safetensors") {
            out.push(path);
        }
    }
    Ok(())
}

/// Every recording's summary and replayed episodes.
pub type Measured = Vec<(KindSummary, Vec<EpisodeReplay>)>;

/// Replays every recording (calling `done` after each); returns the report and each file's
/// episodes.
pub fn measure(
    files: &[PathBuf],
    scene_version: u32,
    done: &mut dyn FnMut(&Path),
) -> anyhow::Result<(FidelityReport, Measured)> {
    let mut all = vec![];
    for f in files {
        let bytes = std::fs::read(f).with_context(|| format!("reading {}", f.display()))?;
        let rec = record::from_bytes(&bytes).with_context(|| format!("recording {}", f.display()))?;
        all.push(summarise(&rec, scene_version)?);
        done(f);
    }
    let kinds = all.iter().map(|(s, _)| s.clone()).collect();
    Ok((FidelityReport { scene_version, kinds }, all))
}

/// Slack for float noise when comparing with a baseline measured on another machine.
const SLACK: f32 = 1e-4;

/// Every way `now` is worse than `baseline`: a kind gone, more refused starts, lower agreement
/// (outcomes, events), larger errors (tip, object, jaw).
pub fn regressions(baseline: &FidelityReport, now: &FidelityReport) -> Vec<String> {
    let index: BTreeMap<(&str, &str), &KindSummary> =
        now.kinds.iter().map(|k| ((k.task.as_str(), k.kind.as_str()), k)).collect();
    let mut out = vec![];
    for b in &baseline.kinds {
        let Some(n) = index.get(&(b.task.as_str(), b.kind.as_str())) else {
            out.push(format!("{} {}: no longer measured", b.task, b.kind));
            continue;
        };
        let name = format!("{} {}", b.task, b.kind);
        if n.refused > b.refused {
            out.push(format!("{name}: {} starts refused, baseline {}", n.refused, b.refused));
        }
        let higher = [
            ("outcome agreement", n.outcome_agree, b.outcome_agree),
            ("event agreement", n.events_agree, b.events_agree),
        ];
        for (what, v, base) in higher {
            if v < base - SLACK {
                out.push(format!("{name}: {what} {v:.3}, baseline {base:.3}"));
            }
        }
        let lower = [
            ("tip error median (mm)", n.tip_mm_median, b.tip_mm_median),
            ("tip error p95 (mm)", n.tip_mm_p95, b.tip_mm_p95),
            ("object error median (mm)", n.object_mm_median, b.object_mm_median),
            ("object error p95 (mm)", n.object_mm_p95, b.object_mm_p95),
            ("jaw error median (rad)", n.jaw_rad_median, b.jaw_rad_median),
            ("jaw error p95 (rad)", n.jaw_rad_p95, b.jaw_rad_p95),
        ];
        for (what, v, base) in lower {
            if v > base * (1.0 + SLACK) + SLACK {
                out.push(format!("{name}: {what} {v:.3}, baseline {base:.3}"));
            }
        }
    }
    out
}

/// The markdown table `acssil fidelity` prints.
pub fn table(report: &FidelityReport) -> String {
    let mut s = format!(
        "Scene version {}: SurRoL's recorded actions replayed from SurRoL's starts (errors per step, mm real; jaw in rad)\n\n",
        report.scene_version
    );
    s.push_str("| task | kind | episodes | tip median / p95 | tip at 50 | object median / p95 | object at 50 | object at reset | jaw median / p95 | jaw at 50 | object travel SurRoL / ours | weld events agree | SurRoL / ours grasped | outcome agrees | SurRoL / ours success |\n");
    s.push_str("|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|\n");
    for k in &report.kinds {
        let refused = if k.refused > 0 { format!(" ({} refused)", k.refused) } else { String::new() };
        s.push_str(&format!(
            "| {} | {} | {}{} | {:.2} / {:.2} | {:.2} | {:.2} / {:.2} | {:.2} | {:.2} | {:.3} / {:.3} | {:.3} | {:.1} / {:.1} | {:.2} | {:.2} / {:.2} | {:.2} | {:.2} / {:.2} |\n",
            k.task,
            k.kind,
            k.episodes,
            refused,
            k.tip_mm_median,
            k.tip_mm_p95,
            k.tip_mm_final_median,
            k.object_mm_median,
            k.object_mm_p95,
            k.object_mm_final_median,
            k.object_mm_reset_median,
            k.jaw_rad_median,
            k.jaw_rad_p95,
            k.jaw_rad_final_median,
            k.surrol_travel_mm_median,
            k.ours_travel_mm_median,
            k.events_agree,
            k.surrol_grasped,
            k.ours_grasped,
            k.outcome_agree,
            k.surrol_success,
            k.ours_success
        ));
    }
    s
}

pub fn run(args: FidelityArgs) -> anyhow::Result<()> {
    let files = recording_files(&args.paths)?;
    let bar = ProgressBar::new(files.len() as u64);
    bar.set_style(
        ProgressStyle::with_template("fidelity [{bar:30}] {pos}/{len} recordings, {msg} ({eta} left)")
            .expect("valid template")
            .progress_chars("=> "),
    );
    let (report, all) = measure(&files, args.scene_version, &mut |path| {
        bar.set_message(path.display().to_string());
        bar.inc(1);
    })?;
    bar.finish_and_clear();
    print!("{}", table(&report));
    for k in report.kinds.iter().filter(|k| k.refused > 0) {
        for why in &k.refused_because {
            eprintln!("{} {}: refused {why}", k.task, k.kind);
        }
    }
    if let Some(path) = &args.json {
        crate::write_atomically(path, (serde_json::to_string_pretty(&report)? + "\n").as_bytes())?;
    }
    if let Some(path) = &args.per_episode {
        let mut lines = String::new();
        for (k, eps) in &all {
            for e in eps {
                let line = serde_json::json!({"task": k.task, "kind": k.kind, "episode": e});
                lines.push_str(&line.to_string());
                lines.push('\n');
            }
        }
        crate::write_atomically(path, lines.as_bytes())?;
    }
    if let Some(path) = &args.check {
        let text = std::fs::read_to_string(path).with_context(|| format!("reading {}", path.display()))?;
        let baseline: FidelityReport =
            serde_json::from_str(&text).with_context(|| format!("{} is not a fidelity report", path.display()))?;
        if baseline.scene_version != report.scene_version {
            bail!(
                "{} is scene version {}'s baseline; this build has scene version {}",
                path.display(),
                baseline.scene_version,
                report.scene_version
            );
        }
        let worse = regressions(&baseline, &report);
        if !worse.is_empty() {
            bail!("fidelity is worse than {}:\n  {}", path.display(), worse.join("\n  "));
        }
        eprintln!("no number is worse than {}", path.display());
    }
    Ok(())
}
