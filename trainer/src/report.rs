//! `acssil report`: reads run folders and writes report.md and SVG figures: the paper's
//! Table I beside ours, rliable's aggregates (IQM with stratified-bootstrap confidence
//! intervals, the probability of improvement), and learning curves (Table I, Fig. 4 and
//! Fig. 5 analogues). Runs are pooled only when their configs are equal apart from the seed,
//! and every cell names the settings and revisions that made it. The same runs give the same
//! bytes.

use std::collections::BTreeMap;
use std::fmt::Write as _;
use std::path::{Path, PathBuf};

use acssil_core::config::{Config, Method};
use acssil_core::env::Task;
use anyhow::{bail, Context};
use clap::Args;
use rand::{Rng, SeedableRng};

#[derive(Args)]
pub struct ReportArgs {
    /// Folders to search for run folders (any depth).
    #[arg(required = true)]
    roots: Vec<PathBuf>,
    /// Where report.md and the figures go.
    #[arg(long, default_value = "results/report")]
    out: PathBuf,
    /// A run's success: the mean of its last N evaluations. 1, the default, is the paper's
    /// reading (the evaluation at the last step); more reads a run's end less by one late swing.
    #[arg(long, default_value_t = 1, value_parser = clap::value_parser!(u64).range(1..))]
    last_evals: u64,
    /// The DEX code's runs on SurRoL (`<task>/<agent>-surrol/s<seed>/eval.csv`), whose
    /// claims the checklist's SurRoL column tests; a missing folder leaves it "not run".
    #[arg(long, default_value = "results/reference")]
    reference: PathBuf,
}

/// The columns of the paper's Table I, and its values (mean, std over 10 seeds) per task in
/// `Task::ALL` order.
const TABLE_I: [(Method, [(f64, f64); 4]); 6] = [
    (Method::Amp, [(0.77, 0.10), (0.50, 0.07), (0.05, 0.04), (0.04, 0.03)]),
    (Method::Ddpgbc, [(0.96, 0.02), (0.68, 0.08), (0.24, 0.10), (0.16, 0.06)]),
    (Method::Awac, [(0.96, 0.02), (0.88, 0.05), (0.48, 0.19), (0.18, 0.08)]),
    (Method::Col, [(0.99, 0.02), (0.89, 0.07), (0.85, 0.10), (0.22, 0.09)]),
    (Method::Dex, [(0.99, 0.02), (0.85, 0.06), (0.95, 0.05), (0.77, 0.11)]),
    (Method::AcSsil, [(0.99, 0.02), (0.89, 0.04), (0.94, 0.04), (0.83, 0.08)]),
];

/// Base AC's values the paper's text gives (Sect. IV-C): PegTransfer 0.81, NeedleRegrasp 0.02.
const BASE_AC_PAPER: [Option<f64>; 4] = [None, None, Some(0.81), Some(0.02)];

use acssil_core::config::HOW_ONLY_KEYS as HOW_ONLY;

/// The scene version of a run from before run.json recorded it.
const UNKNOWN_SCENE: &str = "—";

/// Bootstrap resamples and their fixed seed, so the report's bytes repeat.
const BOOTSTRAP_REPS: usize = 2000;
const BOOTSTRAP_SEED: u64 = 0x00ac_5511;

/// Cells are ordered by task rank, then folder, config fingerprint and scene.
type CellKey = (usize, PathBuf, String, String);

struct Run {
    dir: PathBuf,
    seed: u64,
    revision: String,
    /// run.json's scene_version (`UNKNOWN_SCENE` for runs from before it was recorded).
    scene: String,
    /// (step, eval success) of every evaluation.
    curve: Vec<(u64, f64)>,
    /// policy.safetensors written and the last evaluation at the config's final step.
    finished: bool,
}

impl Run {
    /// The mean of the last `last_evals` evaluations (of all, where there are fewer) of a
    /// finished run.
    fn final_success(&self, last_evals: usize) -> Option<f64> {
        if !self.finished || self.curve.is_empty() {
            return None;
        }
        let tail = &self.curve[self.curve.len().saturating_sub(last_evals)..];
        Some(tail.iter().map(|&(_, s)| s).sum::<f64>() / tail.len() as f64)
    }
}

/// Runs of one folder (`<task>/<method>[-<variant>]` above the s<seed> folders) whose configs
/// and scene version agree apart from the seed.
struct Cell {
    task: Task,
    method: Method,
    /// The folder above s<seed>, as found under the roots.
    label: String,
    scene: String,
    config: Config,
    /// `key = value` where the config differs from the method's defaults.
    settings: Vec<String>,
    runs: Vec<Run>,
    /// `--last-evals`: how many of a run's last evaluations its success averages.
    last_evals: usize,
}

impl Cell {
    fn finals(&self) -> Vec<f64> {
        self.runs.iter().filter_map(|r| r.final_success(self.last_evals)).collect()
    }

    /// The paper's protocol: defaults throughout (`replay.demos = "recorded"`), apart from
    /// how-only settings.
    fn is_paper_protocol(&self) -> bool {
        self.settings.iter().all(|s| HOW_ONLY.iter().any(|k| s.starts_with(&format!("{k} ="))))
    }

    /// Only `key` (besides how-only settings) differs from the defaults.
    fn varies_only(&self, key: &str) -> bool {
        self.settings_besides(key).is_empty()
    }

    /// The settings other than `key =` and the how-only ones, e.g. `idm.mask_clamped = true`.
    fn settings_besides(&self, key: &str) -> Vec<&str> {
        let is = |s: &str, k: &str| s.starts_with(&format!("{k} ="));
        self.settings.iter().map(String::as_str).filter(|s| !is(s, key) && !HOW_ONLY.iter().any(|k| is(s, k))).collect()
    }

    fn revisions(&self) -> String {
        let mut r: Vec<&str> = self.runs.iter().map(|r| r.revision.as_str()).collect();
        r.sort();
        r.dedup();
        r.join(", ")
    }
}

pub fn run(args: ReportArgs) -> anyhow::Result<()> {
    let mut dirs = Vec::new();
    for root in &args.roots {
        if !root.is_dir() {
            bail!("{} is not a folder", root.display());
        }
        find_runs(root, &mut dirs)?;
    }
    let mut skipped = Vec::new();
    let mut runs = Vec::new();
    for dir in dirs {
        match read_run(&dir) {
            Ok(r) => runs.push(r),
            Err(e) => {
                eprintln!("acssil report: skipped {}: {e:#}", dir.display());
                skipped.push(format!("{}: {e:#}", dir.display()));
            }
        }
    }
    if runs.is_empty() {
        bail!(
            "no run folders (config.toml with metrics.csv) under {}",
            args.roots.iter().map(|r| r.display().to_string()).collect::<Vec<_>>().join(", ")
        );
    }
    let last_evals = usize::try_from(args.last_evals).unwrap_or(usize::MAX);
    let cells = group(runs, last_evals)?;
    std::fs::create_dir_all(&args.out).with_context(|| format!("creating {}", args.out.display()))?;
    let figures = write_figures(&cells, &args.out)?;
    let surrol = SurrolRuns::read(&args.reference, last_evals)?;
    let md = report_markdown(&args.roots, last_evals, &cells, &skipped, &figures, &surrol);
    crate::write_atomically(&args.out.join("report.md"), md.as_bytes())?;
    eprintln!(
        "acssil report: {} runs in {} cells -> {} ({} figures)",
        cells.iter().map(|c| c.runs.len()).sum::<usize>(),
        cells.len(),
        args.out.join("report.md").display(),
        figures.len()
    );
    Ok(())
}

/// Every folder under `root` holding config.toml and metrics.csv, in path order.
fn find_runs(root: &Path, out: &mut Vec<PathBuf>) -> anyhow::Result<()> {
    if root.join("config.toml").is_file() && root.join("metrics.csv").is_file() {
        out.push(root.to_path_buf());
        return Ok(());
    }
    let mut entries: Vec<PathBuf> = std::fs::read_dir(root)
        .with_context(|| format!("reading {}", root.display()))?
        .filter_map(|e| e.ok().map(|e| e.path()))
        .filter(|p| p.is_dir())
        .collect();
    entries.sort();
    for e in entries {
        find_runs(&e, out)?;
    }
    Ok(())
}

fn read_run(dir: &Path) -> anyhow::Result<(Config, PathBuf, Run)> {
    let text = std::fs::read_to_string(dir.join("config.toml"))?;
    let config: Config = toml::from_str(&text).context("config.toml is not a config of this version")?;
    let run_json = std::fs::read_to_string(dir.join("run.json"))
        .ok()
        .and_then(|t| serde_json::from_str::<serde_json::Value>(&t).ok())
        .unwrap_or_default();
    let revision =
        run_json["git_revision"].as_str().map_or_else(|| "unknown".to_string(), |r| r.chars().take(7).collect());
    // The scene as of this build: a version that left the run's task as it was counts as the
    // newer one (scenes.md's versions; a NeedleRegrasp run of version 3 is one of version 4).
    let scene = run_json["scene_version"].as_u64().map_or_else(
        || UNKNOWN_SCENE.to_string(),
        |v| acssil_core::env::same_scene_until(config.task, v as u32).to_string(),
    );
    let metrics = std::fs::read_to_string(dir.join("metrics.csv"))?;
    let mut lines = metrics.lines();
    let header: Vec<&str> = lines.next().context("metrics.csv is empty")?.split(',').collect();
    let col = |name: &str| {
        header.iter().position(|h| *h == name).with_context(|| format!("metrics.csv has no {name} column"))
    };
    let (step_col, kind_col, success_col) = (col("step")?, col("kind")?, col("eval/success_rate")?);
    let mut curve = Vec::new();
    for (i, line) in lines.enumerate() {
        let fields: Vec<&str> = line.split(',').collect();
        if fields.get(kind_col) != Some(&"eval") {
            continue;
        }
        let parse = |c: usize| fields.get(c).and_then(|v| v.parse::<f64>().ok());
        let (Some(step), Some(success)) = (parse(step_col), parse(success_col)) else {
            bail!("metrics.csv line {}: an eval row without step or success", i + 2);
        };
        curve.push((step as u64, success));
    }
    let finished = dir.join(acssil_core::io::policy::FILE).is_file()
        && curve.last().is_some_and(|&(s, _)| s == config.train.steps);
    let group = dir.parent().map_or_else(|| dir.to_path_buf(), Path::to_path_buf);
    Ok((config.clone(), group, Run { dir: dir.to_path_buf(), seed: config.seed, revision, scene, curve, finished }))
}

/// Flat `key = value` lines of a config, seed left out.
fn flat(config: &Config) -> anyhow::Result<BTreeMap<String, String>> {
    fn walk(v: &toml::Value, prefix: &str, out: &mut BTreeMap<String, String>) {
        match v {
            toml::Value::Table(t) => {
                for (k, v) in t {
                    walk(v, &if prefix.is_empty() { k.clone() } else { format!("{prefix}.{k}") }, out);
                }
            }
            v => {
                out.insert(prefix.to_string(), v.to_string());
            }
        }
    }
    let mut out = BTreeMap::new();
    walk(&toml::Value::try_from(config)?, "", &mut out);
    out.remove("seed");
    Ok(out)
}

/// Cells keyed by task, folder and config (seed aside), and by scene version where two runs
/// record different ones (a run from before run.json recorded it joins its folder's cell); a
/// folder holding runs of several configs gives one cell each, with a numbered suffix: nothing
/// of different settings is pooled, nor runs of different folders.
fn group(runs: Vec<(Config, PathBuf, Run)>, last_evals: usize) -> anyhow::Result<Vec<Cell>> {
    let mut known_scenes: BTreeMap<(PathBuf, String), std::collections::BTreeSet<String>> = BTreeMap::new();
    let mut keyed = Vec::new();
    for (config, folder, run) in runs {
        // How-only settings (the k-NN search: every backend is exact) do not split a cell.
        let fingerprint =
            toml::to_string(&acssil_core::config::without_how_only(&Config { seed: 0, ..config.clone() }))?;
        if run.scene != UNKNOWN_SCENE {
            known_scenes.entry((folder.clone(), fingerprint.clone())).or_default().insert(run.scene.clone());
        }
        keyed.push((config, folder, fingerprint, run));
    }
    let mut by_key: BTreeMap<CellKey, (Config, Vec<Run>)> = BTreeMap::new();
    for (config, folder, fingerprint, run) in keyed {
        let task_rank = Task::ALL.iter().position(|t| *t == config.task).unwrap_or(0);
        let scenes = known_scenes.get(&(folder.clone(), fingerprint.clone()));
        let scene_key = if scenes.is_some_and(|s| s.len() > 1) { run.scene.clone() } else { String::new() };
        by_key.entry((task_rank, folder, fingerprint, scene_key)).or_insert_with(|| (config, Vec::new())).1.push(run);
    }
    let mut cells = Vec::new();
    let mut seen: BTreeMap<PathBuf, usize> = BTreeMap::new();
    for ((_, folder, _, _), (config, mut runs)) in by_key {
        let mut scenes: Vec<String> = runs.iter().map(|r| r.scene.clone()).collect();
        scenes.sort();
        scenes.dedup();
        let scene = scenes.join(", ");
        runs.sort_by_key(|r| (r.seed, r.dir.clone()));
        let n = seen.entry(folder.clone()).or_insert(0);
        *n += 1;
        let label = folder.display().to_string();
        let label = if *n == 1 { label } else { format!("{label} (settings {n})") };
        let defaults = flat(&Config { task: config.task, method: config.method, ..Config::default() })?;
        let settings = flat(&config)?
            .into_iter()
            .filter(|(k, v)| defaults.get(k) != Some(v))
            .map(|(k, v)| format!("{k} = {v}"))
            .collect();
        cells.push(Cell { task: config.task, method: config.method, label, scene, config, settings, runs, last_evals });
    }
    Ok(cells)
}

/// The paper-protocol cell of a task and method on this build's scene with the most finished
/// runs (ties: first label).
fn table_cell(cells: &[Cell], task: Task, method: Method) -> Option<&Cell> {
    let current = acssil_core::env::SCENE_VERSION.to_string();
    let mut best: Option<&Cell> = None;
    for c in cells.iter().filter(|c| {
        c.task == task && c.method == method && c.is_paper_protocol() && c.scene == current && !c.finals().is_empty()
    }) {
        if best.is_none_or(|b| c.finals().len() > b.finals().len()) {
            best = Some(c);
        }
    }
    best
}

fn mean(v: &[f64]) -> f64 {
    v.iter().sum::<f64>() / v.len() as f64
}

/// Population standard deviation (the paper does not say which; our tables use this one).
fn std(v: &[f64]) -> f64 {
    let m = mean(v);
    (v.iter().map(|x| (x - m) * (x - m)).sum::<f64>() / v.len() as f64).sqrt()
}

/// The interquartile mean as rliable computes it (scipy's trim_mean at 0.25): sorted, with
/// floor(n/4) values cut from each end.
pub fn iqm(scores: &[f64]) -> f64 {
    let mut s = scores.to_vec();
    s.sort_by(f64::total_cmp);
    let cut = s.len() / 4;
    mean(&s[cut..s.len() - cut])
}

/// numpy's default percentile (linear between order statistics), q in [0, 100].
fn percentile(sorted: &[f64], q: f64) -> f64 {
    let pos = q / 100.0 * (sorted.len() - 1) as f64;
    let (lo, hi) = (pos.floor() as usize, pos.ceil() as usize);
    sorted[lo] + (sorted[hi] - sorted[lo]) * (pos - lo as f64)
}

/// A 95% interval of `statistic` over stratified bootstrap resamples: each stratum (a task's
/// runs; for two methods, each method's runs of a task) resampled with replacement on its own.
fn bootstrap_ci(
    strata: &[Vec<f64>],
    statistic: impl Fn(&[Vec<f64>]) -> f64,
    rng: &mut rand_chacha::ChaCha8Rng,
) -> (f64, f64) {
    let mut stats: Vec<f64> = (0..BOOTSTRAP_REPS)
        .map(|_| {
            let sample: Vec<Vec<f64>> =
                strata.iter().map(|s| (0..s.len()).map(|_| s[rng.random_range(0..s.len())]).collect()).collect();
            statistic(&sample)
        })
        .collect();
    stats.sort_by(f64::total_cmp);
    (percentile(&stats, 2.5), percentile(&stats, 97.5))
}

/// A stream of its own per interval (FNV-1a of its name, xor the report's seed): an interval
/// depends on its own runs only, and the same runs give the same bytes.
fn rng_for(name: &str) -> rand_chacha::ChaCha8Rng {
    let mut h: u64 = 0xcbf2_9ce4_8422_2325;
    for b in name.bytes() {
        h ^= u64::from(b);
        h = h.wrapping_mul(0x0100_0000_01b3);
    }
    rand_chacha::ChaCha8Rng::seed_from_u64(BOOTSTRAP_SEED ^ h)
}

/// The 95% bootstrap interval of the mean; none for a single run (a point is no interval).
fn mean_interval(v: &[f64], name: &str) -> Option<(f64, f64)> {
    (v.len() >= 2).then(|| bootstrap_ci(&[v.to_vec()], |s| mean(&s[0]), &mut rng_for(name)))
}

/// The 95% bootstrap interval of mean(x) - mean(y), each side resampled on its own; none
/// unless both sides have two runs or more.
fn difference_interval(x: &[f64], y: &[f64], name: &str) -> Option<(f64, f64)> {
    (x.len() >= 2 && y.len() >= 2)
        .then(|| bootstrap_ci(&[x.to_vec(), y.to_vec()], |s| mean(&s[0]) - mean(&s[1]), &mut rng_for(name)))
}

/// P(X > Y) as rliable defines it: per task, the share of run pairs where x beats y (ties
/// count half), averaged over tasks. `pairs[t] = (x's scores, y's scores)` of task t.
pub fn probability_of_improvement(pairs: &[(Vec<f64>, Vec<f64>)]) -> f64 {
    let per_task = |(x, y): &(Vec<f64>, Vec<f64>)| {
        let wins: f64 = x
            .iter()
            .flat_map(|a| {
                y.iter().map(move |b| {
                    if a > b {
                        1.0
                    } else if a == b {
                        0.5
                    } else {
                        0.0
                    }
                })
            })
            .sum();
        wins / (x.len() * y.len()) as f64
    };
    pairs.iter().map(per_task).sum::<f64>() / pairs.len() as f64
}

/// P(AC-SSIL > m) over the tasks both have runs on (pairs of AC-SSIL's and m's finals), with
/// its stratified bootstrap interval; None when every task has one run a side, which resamples
/// to the point itself. One stream per method, so that the checklist and the aggregates table
/// print the same interval for the same runs.
fn improvement_over(pairs: &[(Vec<f64>, Vec<f64>)], m: Method) -> (f64, Option<(f64, f64)>) {
    let p = probability_of_improvement(pairs);
    let strata: Vec<Vec<f64>> = pairs.iter().flat_map(|(x, y)| [x.clone(), y.clone()]).collect();
    if strata.iter().all(|s| s.len() == 1) {
        return (p, None);
    }
    let poi = |s: &[Vec<f64>]| {
        probability_of_improvement(&s.chunks(2).map(|p| (p[0].clone(), p[1].clone())).collect::<Vec<_>>())
    };
    (p, Some(bootstrap_ci(&strata, poi, &mut rng_for(&format!("improvement over {m}")))))
}

/// `1 task`, `4 tasks`.
fn task_count(n: usize) -> String {
    if n == 1 {
        "1 task".to_string()
    } else {
        format!("{n} tasks")
    }
}

/// `0.40 ± 0.40 [0.00, 0.80] (3)`: mean ± std, the 95% interval of the mean, the run count;
/// a single run is its value and count alone.
fn fmt_summary(v: &[f64], interval: Option<(f64, f64)>) -> String {
    match interval {
        Some((lo, hi)) => format!("{:.2} ± {:.2} [{lo:.2}, {hi:.2}] ({})", mean(v), std(v), v.len()),
        None if v.len() == 1 => format!("{:.2} (1)", v[0]),
        None => format!("{:.2} ± {:.2} ({})", mean(v), std(v), v.len()),
    }
}

/// `+0.25 [-0.00, +0.50]`: mean(x) - mean(y), and its interval where there is one.
fn fmt_difference(x: &[f64], y: &[f64], interval: Option<(f64, f64)>) -> String {
    let mut text = format!("{:+.2}", mean(x) - mean(y));
    if let Some((lo, hi)) = interval {
        let _ = write!(text, " [{lo:+.2}, {hi:+.2}]");
    }
    text
}

/// A cell's finished runs summarised, with the interval seeded by the cell's label.
fn cell_summary(c: &Cell) -> String {
    let finals = c.finals();
    if finals.is_empty() {
        return "—".to_string();
    }
    fmt_summary(&finals, mean_interval(&finals, &c.label))
}

/// The paper's value of a Table I method on the task of index `t`: its mean (Base AC's from
/// the text, where it gives one).
fn paper_mean(t: usize, m: Method) -> Option<f64> {
    match m {
        Method::BaseAc => BASE_AC_PAPER[t],
        _ => TABLE_I.iter().find(|(pm, _)| *pm == m).map(|(_, v)| v[t].0),
    }
}

/// The paper's "action-based" columns of Table I, against which it claims AC-SSIL on par or above.
const ACTION_BASED: [Method; 4] = [Method::Ddpgbc, Method::Awac, Method::Col, Method::Dex];

/// AC-SSIL's PegTransfer cells that vary only `key` (Fig. 5 (b), (c)), by the value `value`
/// reads, the one with the most finished runs for each value.
fn sensitivity_cells<'a>(cells: &'a [Cell], key: &str, value: &dyn Fn(&Config) -> usize) -> BTreeMap<usize, &'a Cell> {
    let mut by_value: BTreeMap<usize, &Cell> = BTreeMap::new();
    for c in cells.iter().filter(|c| {
        c.task == Task::PegTransfer && c.method == Method::AcSsil && c.varies_only(key) && !c.finals().is_empty()
    }) {
        let best = by_value.entry(value(&c.config)).or_insert(c);
        if c.finals().len() > best.finals().len() {
            *best = c;
        }
    }
    by_value
}

fn k_of(c: &Config) -> usize {
    c.ssil.k_neighbours
}

/// The demo amount, all demos (`train.demo_episodes = 0`) sorting last.
fn demos_of(c: &Config) -> usize {
    if c.train.demo_episodes == 0 {
        usize::MAX
    } else {
        c.train.demo_episodes
    }
}

fn demos_name(n: usize) -> String {
    if n == usize::MAX {
        "all demos".to_string()
    } else {
        format!("{n} demos")
    }
}

/// The verdict of a difference with fewer than two finished runs on a side.
const TOO_FEW: &str = "not resolved: needs 2 or more finished runs on each side";

/// What an interval of a difference says: above zero, below it, or neither.
fn sign_verdict(interval: Option<(f64, f64)>, above: &str, below: &str, neither: &str, short: &str) -> String {
    match interval {
        Some((lo, _)) if lo > 0.0 => above.to_string(),
        Some((_, hi)) if hi < 0.0 => below.to_string(),
        Some(_) => neither.to_string(),
        None => short.to_string(),
    }
}

/// "Base AC x → AC-SSIL y; difference d [lo, hi]" and its verdict, from the two sides' finals.
fn lift_claim(
    task: Task,
    base: &[f64],
    ours: &[f64],
    summary: &dyn Fn(&[f64], &str) -> String,
    stream: &str,
) -> (String, String) {
    let diff = difference_interval(ours, base, &format!("{stream} {task}"));
    let mut text = format!("Base AC {} → AC-SSIL {}", summary(base, "base-ac"), summary(ours, "ac-ssil"));
    if !ours.is_empty() && !base.is_empty() {
        let _ = write!(text, "; difference {}", fmt_difference(ours, base, diff));
    }
    let verdict = sign_verdict(
        diff,
        "holds: the lift's interval is above 0",
        "contradicted: AC-SSIL is below Base AC",
        "not shown: the lift's interval holds 0",
        TOO_FEW,
    );
    (text, verdict)
}

/// "P(AC-SSIL > m) = p [lo, hi] over n tasks" and its verdict, from per-task pairs of finals
/// (AC-SSIL's, m's); None where no task has both.
fn improvement_claim(pairs: &[(Vec<f64>, Vec<f64>)], m: Method) -> Option<(String, String)> {
    if pairs.is_empty() {
        return None;
    }
    let (p, interval) = improvement_over(pairs, m);
    let runs: usize = pairs.iter().map(|(_, y)| y.len()).sum();
    let mut text = format!("P(AC-SSIL > {m}) = {p:.2}");
    if let Some((lo, hi)) = interval {
        let _ = write!(text, " [{lo:.2}, {hi:.2}]");
    }
    let tasks = task_count(pairs.len());
    let _ = write!(text, " over {tasks} ({runs} runs of {m})");
    let verdict = match interval {
        Some((lo, _)) if lo > 0.5 => "holds: above".to_string(),
        Some((_, hi)) if hi >= 0.5 => "holds: on par (the interval holds 0.5)".to_string(),
        Some(_) => format!("contradicted: AC-SSIL is below {m}"),
        None => "not resolved: one run a side per task, no interval".to_string(),
    };
    Some((text, verdict))
}

/// The DEX code's agents on SurRoL whose folders (`<agent>-surrol`) the SurRoL column reads,
/// and the methods they are: `acssil_demos` is AC-SSIL in our reading (`ssil.memory =
/// "demos"`, the default); the batch reading (`ac-ssil-batch-surrol`) and shorter runs
/// (`dex-surrol-60k`) are other settings and stay out.
const SURROL_AGENTS: [(&str, Method); 3] =
    [("ddpg-surrol", Method::BaseAc), ("dex-surrol", Method::Dex), ("ac-ssil-demos-surrol", Method::AcSsil)];

/// The DEX code's default run length (`n_train_steps=150001`): its last evaluation.
const SURROL_STEPS: f64 = 150_000.0;

/// The DEX code's runs on SurRoL, as committed under `results/reference` (eval.csv: one row
/// per evaluation, `episode_sr` its success over the evaluation episodes).
struct SurrolRuns {
    root: PathBuf,
    /// (task, method, finished runs' successes).
    finals: Vec<(Task, Method, Vec<f64>)>,
    /// Runs that stop before `SURROL_STEPS`: listed, not counted.
    unfinished: Vec<String>,
}

impl SurrolRuns {
    fn read(root: &Path, last_evals: usize) -> anyhow::Result<SurrolRuns> {
        let mut runs = SurrolRuns { root: root.to_path_buf(), finals: vec![], unfinished: vec![] };
        for task in Task::ALL {
            for (agent, method) in SURROL_AGENTS {
                let dir = root.join(task.name()).join(agent);
                let mut seeds: Vec<PathBuf> = match std::fs::read_dir(&dir) {
                    Ok(entries) => entries
                        .filter_map(|e| e.ok().map(|e| e.path().join("eval.csv")))
                        .filter(|p| p.is_file())
                        .collect(),
                    Err(_) => continue,
                };
                seeds.sort();
                let mut finals = vec![];
                for eval in seeds {
                    let curve = surrol_curve(&eval)?;
                    if curve.last().is_some_and(|&(step, _)| step >= SURROL_STEPS) {
                        let tail = &curve[curve.len().saturating_sub(last_evals)..];
                        finals.push(tail.iter().map(|&(_, s)| s).sum::<f64>() / tail.len() as f64);
                    } else {
                        runs.unfinished.push(eval.parent().unwrap_or(&eval).display().to_string());
                    }
                }
                if !finals.is_empty() {
                    runs.finals.push((task, method, finals));
                }
            }
        }
        Ok(runs)
    }

    fn of(&self, task: Task, method: Method) -> Vec<f64> {
        self.finals.iter().find(|(t, m, _)| (*t, *m) == (task, method)).map(|(_, _, v)| v.clone()).unwrap_or_default()
    }

    /// Which runs there are, for the report's text.
    fn describe(&self) -> String {
        if self.finals.is_empty() {
            return format!("none under `{}`", self.root.display());
        }
        let cells: Vec<String> = self.finals.iter().map(|(t, m, v)| format!("{t} {m} {}", v.len())).collect::<Vec<_>>();
        let mut text = format!("under `{}`, runs per task and method: {}", self.root.display(), cells.join(", "));
        if !self.unfinished.is_empty() {
            let _ = write!(text, "; {} unfinished, not counted", self.unfinished.len());
        }
        text
    }

    /// The SurRoL column of `claims`, row for row: the lifts, then P(AC-SSIL > m) for each
    /// action-based method (DEX alone has SurRoL runs); None where the claim is not tested here.
    fn claims(&self) -> Vec<Option<(String, String)>> {
        let summary = |v: &[f64], name: &str| {
            if v.is_empty() {
                "not run".to_string()
            } else {
                fmt_summary(v, mean_interval(v, &format!("surrol {name}")))
            }
        };
        let mut rows = vec![];
        for (task, _) in LIFTS {
            let (base, ours) = (self.of(task, Method::BaseAc), self.of(task, Method::AcSsil));
            let named = |v: &[f64], side: &str| summary(v, &format!("{task} {side}"));
            rows.push(Some(lift_claim(task, &base, &ours, &named, "surrol lift")));
        }
        for m in ACTION_BASED {
            let pairs: Vec<(Vec<f64>, Vec<f64>)> = Task::ALL
                .iter()
                .map(|&t| (self.of(t, Method::AcSsil), self.of(t, m)))
                .filter(|(x, y)| !x.is_empty() && !y.is_empty())
                .collect();
            let tested = SURROL_AGENTS.iter().any(|(_, a)| *a == m);
            rows.push(
                tested.then(|| improvement_claim(&pairs, m).unwrap_or_else(|| ("not run".into(), TOO_FEW.into()))),
            );
        }
        rows
    }
}

/// (step, success) of each row of a DEX-code eval.csv.
fn surrol_curve(path: &Path) -> anyhow::Result<Vec<(f64, f64)>> {
    let text = std::fs::read_to_string(path).with_context(|| format!("reading {}", path.display()))?;
    let mut lines = text.lines();
    let header: Vec<&str> = lines.next().unwrap_or_default().split(',').collect();
    let column = |name: &str| {
        header.iter().position(|h| *h == name).with_context(|| format!("{} has no {name} column", path.display()))
    };
    let (step, success) = (column("step")?, column("episode_sr")?);
    lines
        .filter(|l| !l.trim().is_empty())
        .map(|l| {
            let v: Vec<&str> = l.split(',').collect();
            let num = |i: usize| -> anyhow::Result<f64> {
                let x: f64 =
                    v.get(i).unwrap_or(&"").parse().with_context(|| format!("{}: bad row {l:?}", path.display()))?;
                anyhow::ensure!(x.is_finite(), "{}: non-finite value in {l:?}", path.display());
                Ok(x)
            };
            Ok((num(step)?, num(success)?))
        })
        .collect()
}

/// The tasks of the headline lift, with the paper's Base AC → AC-SSIL.
const LIFTS: [(Task, &str); 2] = [(Task::PegTransfer, "0.81 → 0.94"), (Task::NeedleRegrasp, "0.02 → 0.83")];

/// The paper's claims, each with ours and a verdict from the intervals (rows of a table).
fn claims(cells: &[Cell]) -> Vec<[String; 4]> {
    let finals = |t: Task, m: Method| table_cell(cells, t, m).map(Cell::finals).unwrap_or_default();
    // The same text and interval as the cell's Table I entry.
    let summary = |t: Task, m: Method| table_cell(cells, t, m).map_or_else(|| "not run".to_string(), cell_summary);
    let mut rows = Vec::new();
    for (task, paper) in LIFTS {
        let (ours, base) = (finals(task, Method::AcSsil), finals(task, Method::BaseAc));
        let cell_text =
            |_: &[f64], side: &str| summary(task, if side == "base-ac" { Method::BaseAc } else { Method::AcSsil });
        let (text, verdict) = lift_claim(task, &base, &ours, &cell_text, "claim lift");
        rows.push([format!("AC-SSIL lifts {task} over Base AC"), paper.to_string(), text, verdict]);
    }
    let ours_by_task: Vec<(Task, Vec<f64>)> = Task::ALL.iter().map(|&t| (t, finals(t, Method::AcSsil))).collect();
    for m in ACTION_BASED {
        let pairs: Vec<(Vec<f64>, Vec<f64>)> = ours_by_task
            .iter()
            .map(|(t, x)| (x.clone(), finals(*t, m)))
            .filter(|(x, y)| !x.is_empty() && !y.is_empty())
            .collect();
        let paper = Task::ALL
            .iter()
            .enumerate()
            .map(|(t, _)| {
                format!("{:.2} vs {:.2}", paper_mean(t, Method::AcSsil).unwrap_or(0.0), paper_mean(t, m).unwrap_or(0.0))
            })
            .collect::<Vec<_>>()
            .join(", ");
        let (text, verdict) = improvement_claim(&pairs, m).unwrap_or_else(|| ("not run".into(), TOO_FEW.into()));
        rows.push([format!("AC-SSIL on par with or above {m}"), paper, text, verdict]);
    }
    let ks = sensitivity_cells(cells, "ssil.k_neighbours", &k_of);
    let k_text = ks.iter().map(|(k, c)| format!("K = {k}: {}", cell_summary(c))).collect::<Vec<_>>().join("; ");
    let k_verdict = match ks.get(&5) {
        _ if ks.len() < 2 => "not resolved: fewer than two values of K run".to_string(),
        None => "not resolved: no K = 5 cell".to_string(),
        Some(five) => {
            let fives = five.finals();
            match mean_interval(&fives, &five.label) {
                _ if ks.values().any(|c| c.finals().len() < 2) => "not resolved: some K has a single run".to_string(),
                None => "not resolved: K = 5 has a single run".to_string(),
                Some((_, hi)) => {
                    let better: Vec<String> =
                        ks.iter().filter(|(_, c)| mean(&c.finals()) > hi).map(|(k, _)| format!("K = {k}")).collect();
                    if better.is_empty() {
                        "holds: no K's mean is above K = 5's interval".to_string()
                    } else {
                        format!("contradicted: {} above K = 5's interval", better.join(", "))
                    }
                }
            }
        }
    };
    rows.push([
        "K around 5 works best (PegTransfer)".into(),
        "Fig. 5 (b)".into(),
        if k_text.is_empty() { "not run".into() } else { k_text },
        k_verdict,
    ]);
    let demos = sensitivity_cells(cells, "train.demo_episodes", &demos_of);
    let mut demo_text =
        demos.iter().map(|(n, c)| format!("{}: {}", demos_name(*n), cell_summary(c))).collect::<Vec<_>>().join("; ");
    let (fewest, most) = (demos.values().next(), demos.values().last());
    let demo_verdict = match (fewest, most) {
        (Some(a), Some(b)) if demos.len() >= 2 => {
            let diff = difference_interval(&b.finals(), &a.finals(), "claim demos");
            let _ = write!(demo_text, "; most − fewest {}", fmt_difference(&b.finals(), &a.finals(), diff));
            sign_verdict(
                diff,
                "holds: the most demos beat the fewest",
                "contradicted: the fewest demos do better",
                "not shown: the difference's interval holds 0",
                TOO_FEW,
            )
        }
        _ => "not resolved: fewer than two demo amounts run".to_string(),
    };
    rows.push([
        "More demos help (PegTransfer)".into(),
        "Fig. 5 (c)".into(),
        if demo_text.is_empty() { "not run".into() } else { demo_text },
        demo_verdict,
    ]);
    rows
}

/// Rows of the state-only table: every cell on this build's scene whose settings differ
/// from the paper's protocol in `replay.demos` alone (`none` or `inferred`: no recorded
/// action reaches the learner), beside its task and method's Table I cell (`recorded`).
fn state_only_rows(cells: &[Cell]) -> Vec<[String; 6]> {
    let current = acssil_core::env::SCENE_VERSION.to_string();
    cells
        .iter()
        .filter(|c| {
            c.config.replay.demos != acssil_core::config::DemoReplay::Recorded
                && c.settings_besides("replay.demos").iter().all(|s| s.starts_with("idm."))
                && c.scene == current
                && !c.finals().is_empty()
        })
        .map(|c| {
            // The inverse-dynamics model's own settings (`inferred` only) name the row.
            let demos = [c.config.replay.demos.name()]
                .into_iter()
                .chain(c.settings_besides("replay.demos"))
                .collect::<Vec<_>>()
                .join(", ");
            let recorded = table_cell(cells, c.task, c.method);
            let (ours, theirs) = (c.finals(), recorded.map(Cell::finals).unwrap_or_default());
            let (difference, verdict) = if theirs.is_empty() {
                ("—".to_string(), "not resolved: no recorded run".to_string())
            } else {
                let interval = difference_interval(&ours, &theirs, &format!("state-only {}", c.label));
                let text = fmt_difference(&ours, &theirs, interval);
                let verdict = sign_verdict(
                    interval,
                    "state-only above recorded",
                    "state-only below recorded",
                    "level: the interval holds 0",
                    TOO_FEW,
                );
                (text, verdict)
            };
            [
                c.task.to_string(),
                format!("{} ({demos})", c.method),
                recorded.map_or_else(|| "not run".to_string(), cell_summary),
                cell_summary(c),
                difference,
                verdict,
            ]
        })
        .collect()
}

fn report_markdown(
    roots: &[PathBuf],
    last_evals: usize,
    cells: &[Cell],
    skipped: &[String],
    figures: &[(String, String)],
    surrol: &SurrolRuns,
) -> String {
    let mut md = String::new();
    let mut report_args = roots.iter().map(|r| r.display().to_string()).collect::<Vec<_>>().join(" ");
    let success_text = if last_evals == 1 {
        "the evaluation at the run's last step".to_string()
    } else {
        let _ = write!(report_args, " --last-evals {last_evals}");
        format!("the mean of the run's last {last_evals} evaluations (of all, where it has fewer)")
    };
    let n_runs: usize = cells.iter().map(|c| c.runs.len()).sum();
    let n_finished: usize = cells.iter().map(|c| c.finals().len()).sum();
    let _ = writeln!(md, "# Report\n");
    let _ = writeln!(
        md,
        "Built by `acssil report {report_args}` from {n_runs} run folders ({n_finished} finished) in {} cells. A cell is the seeds of \
         one folder whose configs (and scene versions) are equal apart from the seed; cells are never pooled. \
         Success is {success_text} (`train.eval_episodes`, 20 by default). A cell reads mean ± std over \
         seeds (population), [the 95% bootstrap interval of the mean] ({BOOTSTRAP_REPS} resamples) and (the number of seeds); \
         a single run has no interval. Unfinished runs are listed but not counted.\n",
        cells.len()
    );

    let _ = writeln!(md, "## Table I\n");
    let _ = writeln!(
        md,
        "The paper's protocol (`replay.demos = \"recorded\"`, every other setting at its default; the k-NN search \
         may be either exact one). Ours, then the paper's value (10 seeds); Base AC's paper values are from its text. \
         **Bold**: our interval misses the paper's value by more than one evaluation episode \
         (1/`train.eval_episodes`, 0.05 by default: our success rates move in those steps).\n"
    );
    let methods: Vec<Method> = std::iter::once(Method::BaseAc).chain(TABLE_I.iter().map(|(m, _)| *m)).collect();
    let _ = writeln!(md, "| task | {} |", methods.iter().map(|m| m.name()).collect::<Vec<_>>().join(" | "));
    let _ = writeln!(md, "|---|{}", "---|".repeat(methods.len()));
    let mut verdicts = Vec::new();
    for (t, task) in Task::ALL.iter().enumerate() {
        let mut row = format!("| {task} |");
        let (mut below, mut above, mut inside, mut single, mut missing) = (vec![], vec![], 0, 0, 0);
        for m in &methods {
            let paper = paper_mean(t, *m);
            let paper_text = match m {
                Method::BaseAc => paper.map_or_else(|| "—".to_string(), |v| format!("{v:.2}")),
                _ => TABLE_I
                    .iter()
                    .find(|(pm, _)| pm == m)
                    .map_or_else(String::new, |(_, v)| format!("{:.2} ± {:.2}", v[t].0, v[t].1)),
            };
            let ours = match table_cell(cells, *task, *m) {
                None => {
                    missing += 1;
                    "—".to_string()
                }
                Some(c) => {
                    let finals = c.finals();
                    let interval = mean_interval(&finals, &c.label);
                    let text = fmt_summary(&finals, interval);
                    // A gap under one evaluation episode (success moves in steps of
                    // 1/eval_episodes) is below what our numbers resolve.
                    let step = 1.0 / c.config.train.eval_episodes.max(1) as f64;
                    match (interval, paper) {
                        (Some((lo, hi)), Some(p)) if p < lo - step || p > hi + step => {
                            let note = format!("{m} ({:.2} [{lo:.2}, {hi:.2}] vs {p:.2})", mean(&finals));
                            if p < lo {
                                above.push(note)
                            } else {
                                below.push(note)
                            }
                            format!("**{text}**")
                        }
                        (Some(_), Some(_)) => {
                            inside += 1;
                            text
                        }
                        (None, _) => {
                            single += 1;
                            text
                        }
                        (Some(_), None) => text,
                    }
                }
            };
            let _ = write!(row, " {ours} · paper {paper_text} |");
        }
        let _ = writeln!(md, "{row}");
        let mut parts = Vec::new();
        if !below.is_empty() {
            parts.push(format!("ours below the paper for {}", below.join(", ")));
        }
        if !above.is_empty() {
            parts.push(format!("ours above the paper for {}", above.join(", ")));
        }
        if below.is_empty() && above.is_empty() && inside > 0 {
            parts.push("no interval misses the paper's value".to_string());
        }
        if inside > 0 && !(below.is_empty() && above.is_empty()) {
            let (noun, verb) = if inside == 1 { ("interval", "holds") } else { ("intervals", "hold") };
            parts.push(format!("{inside} other {noun} {verb} the paper's value"));
        }
        if single > 0 {
            parts.push(format!("{single} with a single run (no interval)"));
        }
        if missing > 0 {
            parts.push(format!("{missing} not run"));
        }
        verdicts.push(format!("- {task}: {}.", parts.join("; ")));
    }
    let _ = writeln!(md);
    for v in verdicts {
        let _ = writeln!(md, "{v}");
    }

    let _ = writeln!(md, "\n## The paper's claims\n");
    let _ = writeln!(
        md,
        "Each with ours from the Table I cells (and Fig. 5's PegTransfer cells) and a verdict from the 95% bootstrap \
         intervals: a difference of means whose interval excludes 0, or the probability of improvement whose \
         interval excludes 0.5.\n"
    );
    let _ = writeln!(
        md,
        "The SurRoL columns test the same claims, by the same tests, on the DEX code's runs on SurRoL itself \
         ({}): Base AC is its `ddpg`, DEX its `dex`, AC-SSIL our reading written into it (`acssil_demos`); 150K-step \
         runs only, success {success_text}.\n",
        surrol.describe()
    );
    let _ = writeln!(md, "| claim | paper | ours | verdict | on SurRoL (the DEX code) | verdict on SurRoL |");
    let _ = writeln!(md, "|---|---|---|---|---|---|");
    let on_surrol = surrol.claims();
    for ([claim, paper, ours, verdict], i) in claims(cells).into_iter().zip(0..) {
        let (s_ours, s_verdict) = on_surrol.get(i).cloned().flatten().unwrap_or_else(|| ("—".into(), "—".into()));
        let _ = writeln!(md, "| {claim} | {paper} | {ours} | {verdict} | {s_ours} | {s_verdict} |");
    }
    let state_only = state_only_rows(cells);
    if !state_only.is_empty() {
        let _ = writeln!(md, "\n## State-only vs action-based, same method\n");
        let _ = writeln!(
            md,
            "Each cell whose settings differ from the paper's protocol in `replay.demos` alone (and, under `inferred`, \
             the inverse-dynamics model's `idm.*` settings, named in the row), so that no recorded \
             demo action reaches its learner (`none`: the agent's own episodes only; `inferred`: the demos with the \
             inverse-dynamics model's actions), beside the same task and method under `recorded` (its Table I cell). \
             Difference: state-only minus recorded, with the 95% bootstrap interval of the difference of means.\n"
        );
        let _ = writeln!(md, "| task | method | recorded | state-only | difference | verdict |");
        let _ = writeln!(md, "|---|---|---|---|---|---|");
        for [task, method, recorded, ours, difference, verdict] in state_only {
            let _ = writeln!(md, "| {task} | {method} | {recorded} | {ours} | {difference} | {verdict} |");
        }
    }
    let _ = writeln!(md, "\n## Aggregates (rliable)\n");
    let _ = writeln!(
        md,
        "Over the Table I cells above: the interquartile mean of every finished run's success, pooled over the tasks \
         the method has runs on, with a 95% stratified bootstrap interval ({BOOTSTRAP_REPS} resamples of each task's \
         runs, seeded {BOOTSTRAP_SEED:#x} xor the method's index so that each row depends on its own runs only); and the probability that AC-SSIL beats each method (per task, the share of \
         run pairs AC-SSIL wins, ties half, averaged over the tasks both have runs on), with its interval (drawn once, the one the checklist gives).\n"
    );
    let finals_of = |m: Method| -> Vec<(Task, Vec<f64>)> {
        Task::ALL.iter().filter_map(|&t| table_cell(cells, t, m).map(|c| (t, c.finals()))).collect()
    };
    let ours = finals_of(Method::AcSsil);
    if methods.iter().all(|m| finals_of(*m).is_empty()) {
        let _ = writeln!(
            md,
            "No cell under the paper's protocol has a finished run, so there is nothing to aggregate here; every \
             cell's own numbers are under Every cell, and its curves in cells.svg."
        );
    } else {
        let _ = writeln!(md, "| method | tasks | runs | IQM | 95% CI | P(AC-SSIL > method) | 95% CI |");
        let _ = writeln!(md, "|---|---|---|---|---|---|---|");
    }
    for m in &methods {
        let per_task = finals_of(*m);
        if per_task.is_empty() {
            continue;
        }
        // A stream of its own per method, so that a row's interval depends on its runs alone.
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(
            BOOTSTRAP_SEED ^ Method::ALL.iter().position(|x| x == m).unwrap_or(0) as u64,
        );
        let strata: Vec<Vec<f64>> = per_task.iter().map(|(_, v)| v.clone()).collect();
        let pooled_iqm = |s: &[Vec<f64>]| iqm(&s.concat());
        // One run per task resamples to itself: a point, not an interval.
        let interval = if strata.iter().all(|s| s.len() == 1) {
            "—".to_string()
        } else {
            let (lo, hi) = bootstrap_ci(&strata, pooled_iqm, &mut rng);
            format!("[{lo:.3}, {hi:.3}]")
        };
        let mut row = format!(
            "| {m} | {} | {} | {:.3} | {interval} |",
            per_task.len(),
            strata.iter().map(Vec::len).sum::<usize>(),
            pooled_iqm(&strata)
        );
        let pairs: Vec<(Vec<f64>, Vec<f64>)> = ours
            .iter()
            .filter_map(|(t, x)| per_task.iter().find(|(u, _)| u == t).map(|(_, y)| (x.clone(), y.clone())))
            .collect();
        if *m == Method::AcSsil || pairs.is_empty() {
            row.push_str(" — | — |");
        } else {
            let (p, interval) = improvement_over(&pairs, *m);
            let interval = interval.map_or("—".to_string(), |(lo, hi)| format!("[{lo:.3}, {hi:.3}]"));
            let tasks = task_count(pairs.len());
            let _ = write!(row, " {p:.3} ({tasks}) | {interval} |");
        }
        let _ = writeln!(md, "{row}");
    }

    let _ = writeln!(md, "\n## Figures\n");
    for (file, caption) in figures {
        let _ = writeln!(md, "![{caption}]({file})\n\n{caption}\n");
    }

    let _ = writeln!(md, "## Every cell\n");
    let _ = writeln!(
        md,
        "Scene: the run's scene version as this build reads it (a run of an older version that left its task as it \
         was counts as the newer one: version 4 changed PegTransfer only); Table I holds version {} only.\n",
        acssil_core::env::SCENE_VERSION
    );
    let _ = writeln!(md, "| cell | method | replay.demos | scene | precision | settings (besides the defaults) | revisions | seeds | finished | final success |");
    let _ = writeln!(md, "|---|---|---|---|---|---|---|---|---|---|");
    for c in cells {
        let finals = c.finals();
        let unfinished: Vec<String> = c
            .runs
            .iter()
            .filter(|r| !r.finished)
            .map(|r| format!("s{} at {}", r.seed, r.curve.last().map_or(0, |p| p.0)))
            .collect();
        let _ = writeln!(
            md,
            "| {} | {} | {} | {} | f32 | {} | {} | {} | {}{} | {} |",
            c.label,
            c.method,
            c.config.replay.demos,
            c.scene,
            if c.settings.is_empty() { "—".to_string() } else { c.settings.join("; ").replace('|', "\\|") },
            c.revisions(),
            c.runs.iter().map(|r| r.seed.to_string()).collect::<Vec<_>>().join(", "),
            finals.len(),
            if unfinished.is_empty() { String::new() } else { format!(" (in progress: {})", unfinished.join(", ")) },
            cell_summary(c),
        );
    }
    if !skipped.is_empty() {
        let _ = writeln!(md, "\n## Skipped folders\n");
        for s in skipped {
            let _ = writeln!(md, "- {s}");
        }
    }
    md
}

/// One learning-curve series: the mean over the finished runs at each step, and the 95%
/// bootstrap interval of that mean as its band (none where a step has a single run).
struct Series {
    label: String,
    /// Index into the palette: a method keeps its colour in every panel.
    colour: usize,
    /// (K steps, mean, interval low, interval high).
    points: Vec<(f64, f64, f64, f64)>,
}

fn series(label: String, colour: usize, cell: &Cell) -> Option<Series> {
    let finished: Vec<&Run> = cell.runs.iter().filter(|r| r.finished).collect();
    if finished.is_empty() {
        return None;
    }
    let mut at: BTreeMap<u64, Vec<f64>> = BTreeMap::new();
    for r in &finished {
        for &(s, v) in &r.curve {
            at.entry(s).or_default().push(v);
        }
    }
    let points = at
        .into_iter()
        .map(|(s, v)| {
            let m = mean(&v);
            let (lo, hi) = mean_interval(&v, &format!("{} at {s}", cell.label)).unwrap_or((m, m));
            (s as f64 / 1000.0, m, lo, hi)
        })
        .collect();
    Some(Series { label: format!("{label} ({})", finished.len()), colour, points })
}

/// A figure's panels: (title, series).
type Panels = Vec<(String, Vec<Series>)>;

/// The band caption every figure shares.
const BAND: &str = "mean over seeds; band: the 95% bootstrap interval of the mean, where a cell has two seeds or more";

fn write_figures(cells: &[Cell], out: &Path) -> anyhow::Result<Vec<(String, String)>> {
    let colour = |m: Method| Method::ALL.iter().position(|x| *x == m).unwrap_or(0);
    let methods_panels = |methods: &[Method]| -> Panels {
        Task::ALL
            .iter()
            .map(|&t| {
                let s = methods
                    .iter()
                    .filter_map(|&m| table_cell(cells, t, m).and_then(|c| series(m.to_string(), colour(m), c)));
                (t.to_string(), s.collect())
            })
            .collect()
    };
    let table_methods: Vec<Method> = std::iter::once(Method::BaseAc).chain(TABLE_I.iter().map(|(m, _)| *m)).collect();
    // One series per value of `key` among AC-SSIL's PegTransfer cells that vary only it. The
    // default value's cell is AC-SSIL's Table I cell, so it keeps AC-SSIL's colour; the other
    // values take the remaining colours in order.
    let sensitivity = |key: &str, value: &dyn Fn(&Config) -> usize, name: &dyn Fn(usize) -> String| -> Vec<Series> {
        let ac_ssil = colour(Method::AcSsil);
        let mut others = (0..).filter(|&i| i != ac_ssil);
        sensitivity_cells(cells, key, value)
            .into_iter()
            .filter_map(|(v, c)| {
                let chosen = if c.is_paper_protocol() { ac_ssil } else { others.next().unwrap_or(0) };
                series(name(v), chosen, c)
            })
            .collect()
    };
    let k_series = sensitivity("ssil.k_neighbours", &k_of, &|k| format!("K = {k}"));
    let demo_series = sensitivity("train.demo_episodes", &demos_of, &demos_name);
    let ablation: Vec<Series> = [Method::BaseAc, Method::ActorSsil, Method::AcSsil]
        .iter()
        .filter_map(|&m| table_cell(cells, Task::PegTransfer, m).and_then(|c| series(m.to_string(), colour(m), c)))
        .collect();
    // Every cell, whatever its settings: a user's own grid gets its curves too.
    let every_cell: Panels = Task::ALL
        .iter()
        .map(|&t| {
            let s = cells.iter().filter(|c| c.task == t).enumerate().filter_map(|(i, c)| {
                let name = Path::new(&c.label)
                    .file_name()
                    .map_or_else(|| c.label.clone(), |n| n.to_string_lossy().into_owned());
                series(name, i, c)
            });
            (t.to_string(), s.collect::<Vec<_>>())
        })
        .filter(|(_, s)| !s.is_empty())
        .collect();
    let figures: [(&str, String, Panels); 4] = [
        ("curves-table1.svg", format!("Learning curves of the Table I methods ({BAND})"), methods_panels(&table_methods)),
        (
            "fig4.svg",
            format!("Fig. 4 analogue: Base AC, AC-BC, AC-STD and AC-SSIL ({BAND})"),
            methods_panels(&[Method::BaseAc, Method::AcBc, Method::AcStd, Method::AcSsil]),
        ),
        (
            "fig5.svg",
            format!(
                "Fig. 5 analogue on PegTransfer: (a) the ablation, (b) the number K of neighbours, (c) the demo amount ({BAND})"
            ),
            vec![("(a) ablation".into(), ablation), ("(b) K".into(), k_series), ("(c) demos".into(), demo_series)],
        ),
        ("cells.svg", format!("Every cell's learning curve, one panel per task ({BAND})"), every_cell),
    ];
    let mut written = Vec::new();
    for (file, caption, panels) in figures {
        if panels.iter().all(|(_, s)| s.is_empty()) {
            continue;
        }
        let svg = draw(&panels).with_context(|| format!("drawing {file}"))?;
        crate::write_atomically(&out.join(file), svg.as_bytes())?;
        written.push((file.to_string(), caption));
    }
    Ok(written)
}

fn draw(panels: &Panels) -> anyhow::Result<String> {
    use plotters::prelude::*;
    const COLOURS: [RGBColor; 10] = [
        RGBColor(31, 119, 180),
        RGBColor(255, 127, 14),
        RGBColor(44, 160, 44),
        RGBColor(214, 39, 40),
        RGBColor(148, 103, 189),
        RGBColor(140, 86, 75),
        RGBColor(227, 119, 194),
        RGBColor(127, 127, 127),
        RGBColor(188, 189, 34),
        RGBColor(23, 190, 207),
    ];
    let cols = if panels.len() == 4 { 2 } else { panels.len().min(3) };
    let rows = panels.len().div_ceil(cols);
    // The legend sits right of each chart, one line a series, so that it never covers a curve
    // however many cells a panel holds.
    const CHART_W: u32 = 480;
    const LEGEND_W: u32 = 210;
    const LINE_H: u32 = 15;
    let most = panels.iter().map(|(_, s)| s.len()).max().unwrap_or(0) as u32;
    let panel_h = 340.max(60 + LINE_H * most);
    let mut svg = String::new();
    {
        let root = SVGBackend::with_string(&mut svg, ((CHART_W + LEGEND_W) * cols as u32, panel_h * rows as u32))
            .into_drawing_area();
        root.fill(&WHITE)?;
        for (area, (title, series)) in root.split_evenly((rows, cols)).iter().zip(panels) {
            let (chart_area, legend_area) = area.split_horizontally(CHART_W);
            let x_max = series.iter().flat_map(|s| s.points.iter().map(|p| p.0)).fold(1.0f64, f64::max);
            let mut chart = ChartBuilder::on(&chart_area)
                .caption(title, ("sans-serif", 18))
                .margin(12)
                .x_label_area_size(32)
                .y_label_area_size(40)
                .build_cartesian_2d(0f64..x_max, 0f64..1.05f64)?;
            chart.configure_mesh().x_desc("env steps (K)").y_desc("success").light_line_style(WHITE).draw()?;
            for (i, s) in series.iter().enumerate() {
                let colour = COLOURS[s.colour % COLOURS.len()];
                // Past the palette, colours repeat with dashed lines.
                let dashed = s.colour >= COLOURS.len();
                if s.points.iter().any(|p| p.3 > p.2) {
                    let band: Vec<(f64, f64)> =
                        s.points.iter().map(|p| (p.0, p.3)).chain(s.points.iter().rev().map(|p| (p.0, p.2))).collect();
                    chart.draw_series(std::iter::once(Polygon::new(band, colour.mix(0.15).filled())))?;
                }
                let line = s.points.iter().map(|p| (p.0, p.1));
                if dashed {
                    chart.draw_series(DashedLineSeries::new(line, 6, 4, colour.stroke_width(2)))?;
                } else {
                    chart.draw_series(LineSeries::new(line, colour.stroke_width(2)))?;
                }
                let y = 40 + LINE_H as i32 * i as i32;
                let key: Vec<(i32, i32)> = if dashed { vec![(4, y), (10, y)] } else { vec![(4, y), (22, y)] };
                legend_area.draw(&PathElement::new(key, colour.stroke_width(2)))?;
                if dashed {
                    legend_area.draw(&PathElement::new(vec![(16, y), (22, y)], colour.stroke_width(2)))?;
                }
                legend_area.draw(&Text::new(s.label.clone(), (28, y - 6), ("sans-serif", 12)))?;
            }
        }
        root.present()?;
    }
    Ok(svg)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn iqm_cuts_a_quarter_from_each_end_as_scipy_does() {
        assert_eq!(iqm(&[0.2, 1.0, 0.5, 0.9]), 0.7);
        // n = 5: floor(5/4) = 1 cut each end.
        assert!((iqm(&[0.0, 0.1, 0.2, 0.3, 1.0]) - 0.2).abs() < 1e-12);
        // n = 3: nothing cut.
        assert!((iqm(&[0.0, 0.3, 0.9]) - 0.4).abs() < 1e-12);
    }

    #[test]
    fn probability_of_improvement_counts_ties_half_and_averages_tasks() {
        // Task 1: x = [1.0, 0.5], y = [0.5]: pairs win, tie -> 0.75. Task 2: x = [0.0], y = [1.0] -> 0.
        let p = probability_of_improvement(&[(vec![1.0, 0.5], vec![0.5]), (vec![0.0], vec![1.0])]);
        assert!((p - 0.375).abs() < 1e-12);
    }

    #[test]
    fn percentile_interpolates_as_numpy() {
        let s = [0.0, 1.0, 2.0, 3.0];
        assert_eq!(percentile(&s, 50.0), 1.5);
        assert!((percentile(&s, 2.5) - 0.075).abs() < 1e-12);
        assert_eq!(percentile(&s, 100.0), 3.0);
    }
}
