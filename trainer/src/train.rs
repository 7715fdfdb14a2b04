//! `acssil train`: the training loop with its run folder (config, command line, git revision,
//! metrics.csv, checkpoints, policy.safetensors) and exact resume.

use std::io::Write;
use std::path::{Path, PathBuf};
use std::time::Instant;

use acssil_core::config::{Config, DemoReplay, Guidance, Method, RETIRED_DEMO_TRANSITIONS};
use acssil_core::demos::{DemoSet, LearnerDemos, StateDemos};
use acssil_core::env::Task;
use acssil_core::learn::eval::evaluate;
use acssil_core::learn::kernels::Kernels;
use acssil_core::learn::trainer::Trainer;
use anyhow::{bail, Context};
use clap::Args;
use indicatif::{ProgressBar, ProgressStyle};

use crate::checkpoint;
use crate::metrics::{Window, HEADER, IDM_HEADER};

#[derive(Args, Default)]
pub struct TrainArgs {
    /// Task (default needle-pick).
    #[arg(long)]
    task: Option<Task>,
    /// Method (default ac-ssil).
    #[arg(long, value_parser = crate::method_parser())]
    method: Option<Method>,
    /// Master seed (default 1).
    #[arg(long)]
    seed: Option<u64>,
    /// Env steps in all (default 150000); with --resume, the new total.
    #[arg(long)]
    steps: Option<u64>,
    /// Demo file (default: the shipped assets/demos/<task>.safetensors).
    #[arg(long)]
    demos: Option<PathBuf>,
    /// A TOML config; any field may be left out.
    #[arg(long)]
    config: Option<PathBuf>,
    /// Override one config key, e.g. --set ssil.k_neighbours=10 (repeatable).
    #[arg(long = "set", value_name = "KEY=VALUE")]
    set: Vec<String>,
    /// Run folder (default runs/<task>/<method>/s<seed>).
    #[arg(long)]
    out: Option<PathBuf>,
    /// Continue the run in this folder from its checkpoint.
    #[arg(long, conflicts_with_all = ["task", "method", "seed", "demos", "config", "set", "out"])]
    resume: Option<PathBuf>,
    /// With --resume: switch replay.keep_demos on from the checkpoint, which must be from
    /// before the buffer first replaced an episode (so the run is the one keep_demos from the
    /// start makes). For a paired measurement, resume a copy of the run folder.
    #[arg(long, requires = "resume")]
    keep_demos: bool,
}

impl TrainArgs {
    /// A new run of the shipped demos into `out`, as `acssil train --task .. --set ..` starts it.
    pub fn fresh(task: Task, method: Method, seed: u64, steps: Option<u64>, set: Vec<String>, out: PathBuf) -> Self {
        TrainArgs {
            task: Some(task),
            method: Some(method),
            seed: Some(seed),
            steps,
            set,
            out: Some(out),
            ..Default::default()
        }
    }

    /// `acssil train --resume DIR`.
    pub fn resume(dir: PathBuf) -> Self {
        TrainArgs { resume: Some(dir), ..Default::default() }
    }
}

/// The shipped demos for the config's task, or the given file (refusing files for other
/// tasks), cut to `train.demo_episodes`.
fn load_demos(cfg: &Config, path: Option<&Path>) -> anyhow::Result<StateDemos> {
    let (path, bytes) = read_demo_file(cfg.task, path)?;
    let demos = acssil_core::io::demos::load_state_demos(&bytes, cfg.task)
        .with_context(|| format!("demos {}", path.display()))?;
    let n = demo_episodes(cfg, demos.episodes, &path)?;
    Ok(demos.first_episodes(n))
}

/// The GEMM kernels `compute.kernels` names on this CPU.
fn kernels(cfg: &Config) -> anyhow::Result<Kernels> {
    Kernels::resolve(cfg.compute.kernels).map_err(anyhow::Error::msg)
}

/// A run resumed on a CPU whose kernels differ from those it ran on so far (a `native` run
/// moved between an AVX-512 and an AVX2 machine) continues on the new ones and says so in
/// run.json, `kernels_after_resume`: from that step its numbers are not the ones a run on
/// one machine gives. Runs from before `compute.kernels` name none and ran on AVX2+FMA.
fn note_resumed_kernels(
    dir: &Path,
    run: serde_json::Value,
    cfg: &Config,
    step: u64,
) -> anyhow::Result<serde_json::Value> {
    let now = kernels(cfg)?.name();
    let latest = run["kernels_after_resume"]
        .as_array()
        .and_then(|a| a.last())
        .map_or(&run["kernels"], |last| &last["kernels"])
        .as_str()
        .unwrap_or(Kernels::Avx2Fma.name());
    if latest == now {
        return Ok(run);
    }
    eprintln!("acssil train: this run used {latest} kernels until step {step} and continues on {now} (this CPU's)");
    let mut run = run;
    let mut changes = run["kernels_after_resume"].as_array().cloned().unwrap_or_default();
    changes.push(serde_json::json!({ "step": step, "kernels": now }));
    run["kernels_after_resume"] = changes.into();
    crate::write_atomically(&dir.join("run.json"), serde_json::to_string_pretty(&run)?.as_bytes())?;
    Ok(run)
}

/// The demos with their actions, for `replay.demos = "recorded"` only.
fn load_demos_with_actions(cfg: &Config, path: Option<&Path>) -> anyhow::Result<DemoSet> {
    let (path, bytes) = read_demo_file(cfg.task, path)?;
    let set =
        acssil_core::io::demos::load_demo_set(&bytes, cfg.task).with_context(|| format!("demos {}", path.display()))?;
    let n = demo_episodes(cfg, set.episodes, &path)?;
    Ok(set.first_episodes(n))
}

/// How many of a file's `held` episodes the run uses.
fn demo_episodes(cfg: &Config, held: usize, path: &Path) -> anyhow::Result<usize> {
    match cfg.train.demo_episodes {
        0 => Ok(held),
        n if n <= held => Ok(n),
        n => bail!("train.demo_episodes = {n}, but {} holds {held} episodes", path.display()),
    }
}

/// What `replay.demos` stores in the replay buffer before training.
pub enum ReplayDemos {
    None,
    /// The demo episodes with their recorded actions.
    Recorded(DemoSet),
    /// The demo episodes from the state-only view, labelled by the inverse-dynamics model.
    Inferred(StateDemos),
}

/// What a run reads of the demo file, in one read: what `replay.demos` stores, and the
/// method's view (`LearnerDemos::for_method`). Under `none` and `inferred` a method that
/// reads no action opens the file through the state-only type alone; under `inferred` so does
/// an action-based method, whose demo actions are then the inverse-dynamics model's.
pub fn run_demos(cfg: &Config, path: Option<&Path>) -> anyhow::Result<(ReplayDemos, LearnerDemos)> {
    let guidance = cfg.method.guidance();
    match cfg.replay.demos {
        DemoReplay::Inferred => {
            let states = load_demos(cfg, path)?;
            let view =
                if guidance == Guidance::None { LearnerDemos::None } else { LearnerDemos::States(states.clone()) };
            Ok((ReplayDemos::Inferred(states), view))
        }
        DemoReplay::None => Ok((
            ReplayDemos::None,
            match guidance {
                Guidance::None => LearnerDemos::None,
                Guidance::StateOnly => LearnerDemos::States(load_demos(cfg, path)?),
                Guidance::Actions => LearnerDemos::for_method(cfg.method, load_demos_with_actions(cfg, path)?)?,
            },
        )),
        DemoReplay::Recorded => {
            let set = load_demos_with_actions(cfg, path)?;
            let view = LearnerDemos::for_method(cfg.method, set.clone())?;
            Ok((ReplayDemos::Recorded(set), view))
        }
    }
}

fn read_demo_file(task: Task, path: Option<&Path>) -> anyhow::Result<(PathBuf, Vec<u8>)> {
    let path = match path {
        Some(p) => p.to_path_buf(),
        None => {
            let rel = PathBuf::from(format!("assets/demos/{}.safetensors", task.name()));
            if rel.exists() {
                rel
            } else {
                Path::new(env!("CARGO_MANIFEST_DIR")).join("..").join(&rel)
            }
        }
    };
    let bytes = std::fs::read(&path).with_context(|| format!("reading demos {}", path.display()))?;
    Ok((path, bytes))
}

/// Applies `key=value` to the config through its TOML form, so unknown keys are refused.
pub fn apply_set(cfg: &Config, assignment: &str) -> anyhow::Result<Config> {
    let (key, value) =
        assignment.split_once('=').with_context(|| format!("--set {assignment:?}: expected KEY=VALUE"))?;
    if key.trim() == "replay.demo_transitions" {
        bail!("--set {key}: {RETIRED_DEMO_TRANSITIONS}");
    }
    let mut root = toml::Value::try_from(cfg)?;
    let parsed = toml::from_str::<toml::Table>(&format!("v = {value}"))
        .ok()
        .and_then(|t| t.get("v").cloned())
        .unwrap_or_else(|| toml::Value::String(value.to_string()));
    let mut node = &mut root;
    let parts: Vec<&str> = key.trim().split('.').collect();
    for (i, part) in parts.iter().enumerate() {
        let table = node.as_table_mut().with_context(|| format!("--set {key}: '{part}' is not a section"))?;
        if i + 1 == parts.len() {
            if !table.contains_key(*part) {
                bail!("--set {key}: unknown config key '{part}'");
            }
            table.insert(part.to_string(), parsed.clone());
            break;
        }
        node = table.get_mut(*part).with_context(|| format!("--set {key}: unknown config section '{part}'"))?;
    }
    root.try_into().with_context(|| format!("--set {assignment}"))
}

/// The config a new run of `args` trains with (file, then flags, then `--set`s), checked.
pub fn resolve_config(args: &TrainArgs) -> anyhow::Result<Config> {
    let mut cfg = match &args.config {
        Some(p) => {
            let text = std::fs::read_to_string(p).with_context(|| format!("reading {}", p.display()))?;
            toml::from_str(&text).with_context(|| format!("config {}", p.display()))?
        }
        None => Config::default(),
    };
    if let Some(t) = args.task {
        cfg.task = t;
    }
    if let Some(m) = args.method {
        cfg.method = m;
    }
    if let Some(s) = args.seed {
        cfg.seed = s;
    }
    if let Some(s) = args.steps {
        cfg.train.steps = s;
    }
    for s in &args.set {
        cfg = apply_set(&cfg, s)?;
    }
    cfg.check().map_err(|e| anyhow::anyhow!("{e}"))?;
    Ok(cfg)
}

pub fn run(args: TrainArgs) -> anyhow::Result<()> {
    let (dir, mut trainer, progress) = match &args.resume {
        Some(dir) => {
            let Resumed { run, stored, mut trainer, progress } = resume_folder(dir)?;
            if let Some(s) = args.steps {
                trainer.learner.cfg_mut().train.steps = s;
            }
            let run = note_resumed_kernels(dir, run, trainer.cfg(), trainer.env_steps)?;
            if args.keep_demos && !trainer.cfg().replay.keep_demos {
                let ReplayDemos::Recorded(set) = stored else {
                    bail!(acssil_core::config::KEEP_DEMOS_NEEDS_RECORDED);
                };
                trainer.keep_demos_from_now(&set)?;
                let mut run = run.clone();
                run["keep_demos_from_step"] = trainer.env_steps.into();
                run["replay_keep_demos"] = true.into();
                crate::write_atomically(&dir.join("run.json"), serde_json::to_string_pretty(&run)?.as_bytes())?;
                crate::write_atomically(&dir.join("config.toml"), toml::to_string(trainer.cfg())?.as_bytes())?;
            }
            truncate_metrics(&dir.join("metrics.csv"), progress.metrics_rows, trainer.env_steps)?;
            if trainer.idm.is_some() {
                truncate_after_step(&dir.join("idm.csv"), trainer.env_steps)?;
            }
            (dir.clone(), trainer, progress)
        }
        None => {
            let cfg = resolve_config(&args)?;
            let dir = args.out.clone().unwrap_or_else(|| {
                PathBuf::from(format!("runs/{}/{}/s{}", cfg.task.name(), cfg.method.name(), cfg.seed))
            });
            if dir.join(checkpoint::FILE).exists() || dir.join("metrics.csv").exists() {
                bail!("{} already holds a run; continue it with --resume {0}, or pick another --out", dir.display());
            }
            let (stored, demos) = run_demos(&cfg, args.demos.as_deref())?;
            let mut trainer = Trainer::new(&cfg, demos)?;
            match &stored {
                ReplayDemos::None => {}
                ReplayDemos::Recorded(set) => trainer.store_demo_transitions(set)?,
                ReplayDemos::Inferred(states) => trainer.store_inferred_demos(states)?,
            }
            std::fs::create_dir_all(&dir).with_context(|| format!("creating {}", dir.display()))?;
            let run = serde_json::json!({
                "command": std::env::args().collect::<Vec<_>>(),
                "git_revision": env!("ACSSIL_GIT_REVISION"),
                "scene_version": acssil_core::env::SCENE_VERSION,
                "demos": args.demos.as_ref().map(|p| p.display().to_string()),
                "replay_demos": cfg.replay.demos.name(),
                "replay_keep_demos": cfg.replay.keep_demos,
                "ssil_memory": cfg.ssil.memory.name(),
                "ssil_penalty": cfg.ssil.penalty.name(),
                "kernels": kernels(&cfg)?.name(),
            });
            crate::write_atomically(&dir.join("run.json"), serde_json::to_string_pretty(&run)?.as_bytes())?;
            crate::write_atomically(&dir.join("config.toml"), toml::to_string(&cfg)?.as_bytes())?;
            std::fs::write(dir.join("metrics.csv"), format!("{HEADER}\n"))?;
            if trainer.idm.is_some() {
                std::fs::write(dir.join("idm.csv"), format!("{IDM_HEADER}\n"))?;
            }
            (dir, trainer, checkpoint::Progress { metrics_rows: 1, ..Default::default() })
        }
    };
    let (mut rows, mut window) = (progress.metrics_rows, progress.window);
    let mut last_checkpoint = args.resume.as_ref().map(|_| trainer.env_steps);
    let cfg = trainer.cfg().clone();
    // Which reading of eq. 7 an SSIL run trains (`ssil.memory`, `ssil.penalty`).
    let reading = match cfg.method {
        Method::ActorSsil => format!(", ssil.memory = {}", cfg.ssil.memory.name()),
        Method::AcSsil => {
            format!(", ssil.memory = {}, ssil.penalty = {}", cfg.ssil.memory.name(), cfg.ssil.penalty.name())
        }
        _ => String::new(),
    };
    eprintln!(
        "acssil train: {} {} seed {}, replay.demos = {}{}{reading}, {} steps, {} kernels, run folder {}",
        cfg.task,
        cfg.method,
        cfg.seed,
        cfg.replay.demos,
        if cfg.replay.keep_demos { " (kept: never replaced)" } else { "" },
        cfg.train.steps,
        kernels(&cfg)?.name(),
        dir.display()
    );
    let mut metrics = std::fs::OpenOptions::new().append(true).open(dir.join("metrics.csv"))?;
    let mut idm_log = match trainer.idm {
        Some(_) => Some(std::fs::OpenOptions::new().append(true).open(dir.join("idm.csv")).context("opening idm.csv")?),
        None => None,
    };
    let start = Instant::now();
    let clock = move || start.elapsed().as_secs_f64();
    let bar = ProgressBar::new(cfg.train.steps);
    bar.set_style(
        ProgressStyle::with_template("{prefix} [{bar:30}] {pos}/{len} steps {msg} ETA {eta}")
            .expect("valid template")
            .progress_chars("=> "),
    );
    bar.set_prefix(format!("{} {} s{}", cfg.task, cfg.method, cfg.seed));
    bar.set_position(trainer.env_steps);
    let tty = std::io::IsTerminal::is_terminal(&std::io::stderr());
    let mut last_eval = String::from("-");
    let started_at = trainer.env_steps;
    // Any failure from here on (a full disk, a diverged loss) leaves the last checkpoint as it
    // was; the error says which one that is.
    let trained = (|| -> anyhow::Result<()> {
        while !trainer.done() {
            let outcome = trainer.train_episode(&clock)?;
            window.add(&outcome);
            let step = trainer.env_steps;
            bar.set_position(step);
            if trainer.episodes % cfg.train.log_every_episodes == 0 {
                writeln!(metrics, "{}", window.row(step, trainer.episodes)).context("writing metrics.csv")?;
                rows += 1;
                if let Some(log) = &mut idm_log {
                    writeln!(log, "{}", window.idm_row(step, trainer.episodes)).context("writing idm.csv")?;
                }
                let rate = (step - started_at) as f64 / clock().max(1e-9);
                let msg =
                    format!("{:.0} steps/s, train success {:.2}, eval {}", rate, window.success_rate(), last_eval);
                bar.set_message(msg.clone());
                if !tty {
                    eprintln!("{} step {step}/{}: {msg}", bar.prefix(), cfg.train.steps);
                }
                window = Window::default();
            }
            let at_end = trainer.done();
            if step.is_multiple_of(cfg.train.eval_every) || at_end {
                let policy = trainer.learner.policy(step)?;
                // Every evaluated policy is kept, so that a curve's swings can be re-measured on
                // more episodes afterwards (`acssil eval --policy DIR/policies/step-N.safetensors`).
                crate::write_atomically(
                    &dir.join(format!("policies/step-{step}.safetensors")),
                    &acssil_core::io::policy::to_bytes(&policy)?,
                )?;
                let (sr, ret) = evaluate(&policy, cfg.train.eval_episodes, cfg.seed)?;
                writeln!(metrics, "{step},{},eval,,{sr},{ret},,,,,,,", trainer.episodes)
                    .context("writing metrics.csv")?;
                rows += 1;
                last_eval = format!("{sr:.2}");
                if !tty {
                    eprintln!("{} step {step}: eval success {sr:.2}, return {ret:.1}", bar.prefix());
                }
            }
            if step % cfg.train.checkpoint_every == 0 || at_end {
                metrics.flush().context("writing metrics.csv")?;
                if let Some(log) = &mut idm_log {
                    log.flush()?;
                }
                let progress = checkpoint::Progress { metrics_rows: rows, window: window.clone() };
                checkpoint::save(&dir.join(checkpoint::FILE), &trainer, &progress)?;
                last_checkpoint = Some(step);
            }
        }
        bar.finish_and_clear();
        let policy = trainer.learner.policy(trainer.env_steps)?;
        crate::write_atomically(
            &dir.join(acssil_core::io::policy::FILE),
            &acssil_core::io::policy::to_bytes(&policy)?,
        )?;
        Ok(())
    })();
    if let Err(e) = trained {
        return Err(stopped(e, &dir, trainer.env_steps, last_checkpoint));
    }
    eprintln!(
        "{}: {} steps in {:.0} s, final eval {last_eval}; run folder {}",
        bar.prefix(),
        trainer.env_steps,
        clock(),
        dir.display()
    );
    Ok(())
}

/// Names the checkpoint a failed run can resume from, or that there is none.
fn stopped(e: anyhow::Error, dir: &Path, step: u64, last_checkpoint: Option<u64>) -> anyhow::Error {
    let resume = match last_checkpoint {
        Some(c) => format!(
            "its checkpoint of step {c} is intact: `acssil train --resume {}` continues from it once the cause is fixed",
            dir.display()
        ),
        None => "no checkpoint was written yet: start the run again once the cause is fixed".to_string(),
    };
    e.context(format!("training stopped at env step {step}; {resume}"))
}

/// Keeps the header and the rows of a step-keyed CSV up to `step` (what the checkpoint saw).
fn truncate_after_step(path: &Path, step: u64) -> anyhow::Result<()> {
    let text = std::fs::read_to_string(path).with_context(|| format!("reading {}", path.display()))?;
    let kept: Vec<&str> = text
        .lines()
        .enumerate()
        .filter(|(i, line)| {
            *i == 0 || line.split(',').next().and_then(|v| v.parse::<u64>().ok()).is_some_and(|s| s <= step)
        })
        .map(|(_, line)| line)
        .collect();
    crate::write_atomically(path, (kept.join("\n") + "\n").as_bytes())
}

/// Keeps the first `rows` lines (header included) of metrics.csv: what the checkpoint of
/// `step` saw. Refuses a file that lost any of them (cut mid-line, edited).
fn truncate_metrics(path: &Path, rows: usize, step: u64) -> anyhow::Result<()> {
    let text = std::fs::read_to_string(path).with_context(|| {
        format!("reading {} (the checkpoint of step {step} covers {rows} lines of it)", path.display())
    })?;
    // A line counts once its newline is written: a kill or a full disk can cut the last one.
    let complete: Vec<&str> = text.split_inclusive('\n').filter(|l| l.ends_with('\n')).map(str::trim_end).collect();
    if complete.first().is_some_and(|first| *first != HEADER) {
        bail!("{} does not start with acssil's metrics header; it is not this run's metrics.csv", path.display());
    }
    if complete.len() < rows {
        bail!(
            "{} holds {} complete lines, but the checkpoint of step {step} covers {rows}: the file was cut or edited since, and rows of the run are lost; put back a copy or start the run again",
            path.display(),
            complete.len()
        );
    }
    crate::write_atomically(path, (complete[..rows].join("\n") + "\n").as_bytes())
}

/// The run in `dir`, refused with a reason when the folder is not one `--resume` can continue:
/// no run.json, no checkpoint (a start that died before its first), a checkpoint of another
/// run than the folder's config.toml.
fn resume_folder(dir: &Path) -> anyhow::Result<Resumed> {
    let d = dir.display();
    if !dir.is_dir() {
        bail!("{d} is not a folder");
    }
    let run_json = dir.join("run.json");
    if !run_json.exists() {
        bail!("{d} is not a run folder: it has no run.json (`acssil train` writes one when a run starts)");
    }
    let run: serde_json::Value = serde_json::from_str(
        &std::fs::read_to_string(&run_json).with_context(|| format!("reading {}", run_json.display()))?,
    )
    .with_context(|| format!("{} does not parse", run_json.display()))?;
    let config_path = dir.join("config.toml");
    let text = std::fs::read_to_string(&config_path).with_context(|| format!("{d} has no readable config.toml"))?;
    let folder_cfg: Config = toml::from_str(&text)
        .with_context(|| format!("{} is not a run config of this version", config_path.display()))?;
    let ckpt = dir.join(checkpoint::FILE);
    if !ckpt.exists() {
        let every = folder_cfg.train.checkpoint_every;
        bail!(
            "{d} has no {file}: the run stopped before its first checkpoint (every {every} steps), so there is nothing to resume; remove the folder and start the run again",
            file = checkpoint::FILE
        );
    }
    let demos_path = run["demos"].as_str().map(PathBuf::from);
    // One read of the demo file: the learner's view, and what the replay stores (kept for
    // `--keep-demos`).
    let mut stored = ReplayDemos::None;
    let (trainer, progress) = checkpoint::load(&ckpt, |cfg| {
        let (replay, view) = run_demos(cfg, demos_path.as_deref())?;
        stored = replay;
        Ok(view)
    })?;
    // `--resume --steps` and `--keep-demos` change these two; anything else is another run.
    let mut expected = folder_cfg;
    expected.train.steps = trainer.cfg().train.steps;
    expected.replay.keep_demos = trainer.cfg().replay.keep_demos;
    if let Some((key, held, folder)) = acssil_core::config::first_difference(trainer.cfg(), &expected) {
        bail!(
            "{} is not of this folder's run: {key} is {held} in the checkpoint and {folder} in config.toml; was one of them copied from another run?",
            ckpt.display()
        );
    }
    Ok(Resumed { run, stored, trainer, progress })
}

/// A run folder read back by `resume_folder`: its run.json, what `replay.demos` stores of
/// the demo file it names, and the trainer at its checkpoint.
struct Resumed {
    run: serde_json::Value,
    stored: ReplayDemos,
    trainer: Trainer,
    progress: checkpoint::Progress,
}
