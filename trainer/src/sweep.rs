//! `acssil sweep`: a grid of training runs (tasks x methods x seeds x named override sets), run
//! by local workers pinned one to a core, or submitted to Slurm as a job array. Every cell is
//! one run folder, `<out>/<task>/<method>[-<variant>]/s<seed>`, and the folders alone say what
//! is done: a finished run is skipped, an interrupted one resumes from its checkpoint (exactly,
//! as `acssil train --resume` does), so the same command continues a stopped grid.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

use acssil_core::config::{Config, Method};
use acssil_core::env::Task;
use anyhow::{bail, Context};
use clap::Args;
use indicatif::{ProgressBar, ProgressStyle};
use serde::Deserialize;

use crate::train::{self, TrainArgs};

#[derive(Args)]
pub struct SweepArgs {
    /// The grid: a TOML file naming tasks, methods, seeds and override sets (see grids/).
    #[arg(long)]
    grid: PathBuf,
    /// Output root, instead of the grid's `out`.
    #[arg(long)]
    out: Option<PathBuf>,
    /// Local workers, one core each (default: the cores this process may use).
    #[arg(long, conflicts_with_all = ["status", "index", "slurm"])]
    jobs: Option<usize>,
    /// Print each run's state, read from the run folders alone, and exit.
    #[arg(long, conflicts_with_all = ["index", "slurm"])]
    status: bool,
    /// Run (or resume, or skip if finished) the grid's run number INDEX only: what each Slurm
    /// array task does. Numbers are the runs' places in the grid file, from 0, as `--status`
    /// prints them.
    #[arg(long, conflicts_with = "slurm")]
    index: Option<usize>,
    /// Submit the unfinished runs to Slurm as one job array (`sbatch`, which honours SLURM_CONF).
    #[arg(long)]
    slurm: bool,
    /// With --slurm: the partition to submit to.
    #[arg(long, requires = "slurm")]
    partition: Option<String>,
    /// With --slurm: at most this many array tasks at once.
    #[arg(long, requires = "slurm")]
    max_parallel: Option<usize>,
    /// With --slurm: print the sbatch script instead of submitting it.
    #[arg(long, requires = "slurm")]
    dry_run: bool,
    /// The order a local sweep starts runs in, and `--status` lists them: `grid` (the file's),
    /// or `cheapest` (the fewest estimated core-seconds left first, so that a session with
    /// little time finishes the most runs). Run numbers stay the grid's either way.
    #[arg(long, value_enum, default_value_t = Order::Grid, conflicts_with_all = ["index", "slurm"])]
    order: Order,
}

#[derive(Clone, Copy, Debug, PartialEq, Eq, clap::ValueEnum)]
pub enum Order {
    Grid,
    Cheapest,
}

/// A grid file as written.
#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct GridFile {
    /// Output root, relative to the current directory.
    out: PathBuf,
    /// Env steps of every run (default: the config's).
    steps: Option<u64>,
    /// Config overrides of every run, `"section.key" = value` (nested tables work too).
    #[serde(default)]
    settings: toml::Table,
    /// Named override sets; a run of variant `v` adds `variants.v` after `settings`.
    #[serde(default)]
    variants: BTreeMap<String, toml::Table>,
    /// Blocks of runs: each the product of its tasks, methods, variants and seeds.
    cells: Vec<BlockFile>,
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct BlockFile {
    tasks: Vec<String>,
    methods: Vec<String>,
    seeds: Vec<u64>,
    /// Variant names; "" is the plain settings (the default, `[""]`).
    #[serde(default)]
    variants: Vec<String>,
    steps: Option<u64>,
    /// Overrides of this block's runs, after the grid's `settings`.
    #[serde(default)]
    settings: toml::Table,
}

/// One run of a grid.
pub struct Cell {
    pub task: Task,
    pub method: Method,
    pub seed: u64,
    pub variant: Option<String>,
    /// `--set` assignments: the grid's settings, the block's, then the variant's.
    pub sets: Vec<String>,
    pub dir: PathBuf,
    /// The config this run trains with.
    pub config: Config,
}

impl Cell {
    fn train_args(&self) -> TrainArgs {
        TrainArgs::fresh(
            self.task,
            self.method,
            self.seed,
            Some(self.config.train.steps),
            self.sets.clone(),
            self.dir.clone(),
        )
    }

    /// `<task>/<method>[-<variant>]/s<seed>`, the folder under the output root.
    fn name(&self) -> String {
        let method = match &self.variant {
            Some(v) => format!("{}-{v}", self.method),
            None => self.method.to_string(),
        };
        format!("{}/{method}/s{}", self.task, self.seed)
    }

    /// `<dir>.<ext>`, beside the run folder: its log and its lock.
    fn beside(&self, ext: &str) -> PathBuf {
        let mut name = self.dir.as_os_str().to_owned();
        name.push(".");
        name.push(ext);
        PathBuf::from(name)
    }

    fn log_path(&self) -> PathBuf {
        self.beside("log")
    }
}

/// Far beyond any grid a cluster runs (the paper's is 440), and small enough to check quickly.
const MAX_GRID_RUNS: u128 = 100_000;

pub struct Grid {
    pub out: PathBuf,
    pub cells: Vec<Cell>,
}

impl Grid {
    /// Reads and checks a grid: every task, method and variant known, every override a config
    /// key (through the same `--set` path as `acssil train`), no folder claimed twice.
    pub fn load(path: &Path, out: Option<&Path>) -> anyhow::Result<Grid> {
        let text = std::fs::read_to_string(path).with_context(|| format!("reading grid {}", path.display()))?;
        Grid::parse(&text, path, out)
    }

    /// `load` of a grid file's text (`path` names it in messages; the fuzz harness calls this).
    pub fn parse(text: &str, path: &Path, out: Option<&Path>) -> anyhow::Result<Grid> {
        let file: GridFile = toml::from_str(text).with_context(|| format!("grid {}", path.display()))?;
        let runs = file.cells.iter().map(|b| {
            let variants = b.variants.len().max(1);
            [b.tasks.len(), b.methods.len(), variants, b.seeds.len()].iter().fold(1u128, |n, &k| n * k as u128)
        });
        let total: u128 = runs.sum();
        if total > MAX_GRID_RUNS {
            bail!("grid {}: {total} runs listed; a grid holds at most {MAX_GRID_RUNS}", path.display());
        }
        let out = out.map(Path::to_path_buf).unwrap_or(file.out);
        let settings = assignments(&file.settings, "")?;
        let mut variants = BTreeMap::new();
        for (name, table) in &file.variants {
            if name.is_empty() || !name.chars().all(|c| c.is_ascii_alphanumeric() || c == '-' || c == '_') {
                bail!("grid {}: variant name {name:?} must be letters, digits, '-' or '_'", path.display());
            }
            variants.insert(name.clone(), assignments(table, "")?);
        }
        let mut cells: Vec<Cell> = Vec::new();
        let mut seen = BTreeMap::new();
        for (b, block) in file.cells.iter().enumerate() {
            let block_variants = if block.variants.is_empty() { vec![String::new()] } else { block.variants.clone() };
            let mut block_settings = settings.clone();
            block_settings.extend(assignments(&block.settings, "")?);
            for task in &block.tasks {
                let task: Task = task.parse().with_context(|| format!("grid {}, cells[{b}]", path.display()))?;
                for method in &block.methods {
                    let method: Method = method
                        .parse()
                        .map_err(|e: String| anyhow::anyhow!(e))
                        .with_context(|| format!("grid {}, cells[{b}]", path.display()))?;
                    for variant in &block_variants {
                        let mut sets = block_settings.clone();
                        let variant = if variant.is_empty() {
                            None
                        } else {
                            let extra = variants.get(variant).with_context(|| {
                                format!(
                                    "grid {}, cells[{b}]: no variant {variant:?} in [variants] (there: {})",
                                    path.display(),
                                    variants.keys().cloned().collect::<Vec<_>>().join(", ")
                                )
                            })?;
                            sets.extend(extra.iter().cloned());
                            Some(variant.clone())
                        };
                        for &seed in &block.seeds {
                            let steps = block.steps.or(file.steps);
                            let mut cell = Cell {
                                task,
                                method,
                                seed,
                                variant: variant.clone(),
                                sets: sets.clone(),
                                dir: PathBuf::new(),
                                config: Config::default(),
                            };
                            cell.dir = out.join(cell.name());
                            cell.config = train::resolve_config(&TrainArgs::fresh(
                                task,
                                method,
                                seed,
                                steps,
                                sets.clone(),
                                cell.dir.clone(),
                            ))
                            .with_context(|| format!("grid {}, run {}", path.display(), cell.name()))?;
                            if let Some(&other) = seen.get(&cell.dir) {
                                let first: &Cell = &cells[other];
                                if toml::to_string(&first.config)? != toml::to_string(&cell.config)? {
                                    bail!(
                                        "grid {}: run {} is listed twice with different settings",
                                        path.display(),
                                        cell.name()
                                    );
                                }
                                continue;
                            }
                            seen.insert(cell.dir.clone(), cells.len());
                            cells.push(cell);
                        }
                    }
                }
            }
        }
        if cells.is_empty() {
            bail!("grid {}: no runs (every [[cells]] block needs tasks, methods and seeds)", path.display());
        }
        Ok(Grid { out, cells })
    }
}

/// `"a.b" = v` and `[a] b = v` alike become `a.b=v`, in key order.
fn assignments(table: &toml::Table, prefix: &str) -> anyhow::Result<Vec<String>> {
    let mut out = Vec::new();
    for (key, value) in table {
        let key = if prefix.is_empty() { key.clone() } else { format!("{prefix}.{key}") };
        match value {
            toml::Value::Table(inner) => out.extend(assignments(inner, &key)?),
            v => out.push(format!("{key}={v}")),
        }
    }
    Ok(out)
}

/// What a run folder holds.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum RunState {
    /// policy.safetensors is there.
    Finished,
    /// A checkpoint, at least; the run resumes from it. `step` is metrics.csv's last row.
    Interrupted { step: u64 },
    /// Nothing yet, or a start that died before its first checkpoint (`leftovers`), which
    /// starts over.
    Unstarted { leftovers: bool },
}

/// The files `acssil train` writes before its first checkpoint: what a restart clears.
const RUN_FILES: [&str; 4] = ["run.json", "config.toml", "metrics.csv", "idm.csv"];

/// The folder's state, refusing one that holds a run of other settings.
pub fn run_state(cell: &Cell) -> anyhow::Result<RunState> {
    let dir = &cell.dir;
    let config = dir.join("config.toml");
    if config.exists() {
        let text = std::fs::read_to_string(&config).with_context(|| format!("reading {}", config.display()))?;
        // Read as a config of this version, so that a key added since (at its default) is
        // no difference.
        let held: Config = toml::from_str(&text)
            .with_context(|| format!("{} is not a run config of this version", config.display()))?;
        // A run that differs only in how it searches (ssil.knn) is this cell's run.
        if let Some((key, held, wanted)) = acssil_core::config::first_substantive_difference(&held, &cell.config) {
            bail!(
                "{} holds a run with other settings than the grid's ({key}: {held} in the folder vs {wanted} in the grid); move it away or give the grid another out",
                dir.display()
            );
        }
    }
    if dir.join(acssil_core::io::policy::FILE).exists() {
        return Ok(RunState::Finished);
    }
    if dir.join(crate::checkpoint::FILE).exists() {
        return Ok(RunState::Interrupted { step: last_step(dir).unwrap_or(0) });
    }
    Ok(RunState::Unstarted { leftovers: RUN_FILES.iter().any(|f| dir.join(f).exists()) })
}

/// The step of metrics.csv's last row: how far a run has got.
fn last_step(dir: &Path) -> Option<u64> {
    let text = std::fs::read_to_string(dir.join("metrics.csv")).ok()?;
    text.lines().rev().find_map(|l| l.split(',').next()?.parse().ok())
}

/// The core-seconds and env steps a run folder's metrics.csv records: each train row's
/// rollouts (its steps at perf/env_steps_per_s) and updates (its episodes past the seed
/// phase times `updates_per_episode`, at perf/update_steps_per_s). Evaluations are not timed
/// there, so this is a floor; it ranks runs, which is all `--order cheapest` needs.
fn timed_steps(dir: &Path, config: &Config) -> Option<(f64, u64)> {
    let text = std::fs::read_to_string(dir.join("metrics.csv")).ok()?;
    let mut lines = text.lines();
    let header: Vec<&str> = lines.next()?.split(',').collect();
    let col = |name: &str| header.iter().position(|h| *h == name);
    let (step, episode, kind) = (col("step")?, col("episode")?, col("kind")?);
    let (env_rate, update_rate) = (col("perf/env_steps_per_s")?, col("perf/update_steps_per_s")?);
    let (mut prev_step, mut prev_episode) = (0u64, 0u64);
    let (mut seconds, mut steps) = (0.0, 0u64);
    for line in lines {
        let f: Vec<&str> = line.split(',').collect();
        if f.get(kind) != Some(&"train") {
            continue;
        }
        let int = |c: usize| f.get(c).and_then(|v| v.parse::<u64>().ok());
        let real = |c: usize| f.get(c).and_then(|v| v.parse::<f64>().ok()).filter(|v| v.is_finite() && *v > 0.0);
        let (Some(s), Some(e)) = (int(step), int(episode)) else { continue };
        if s <= prev_step || e < prev_episode {
            continue;
        }
        let updated_episodes = e.saturating_sub(prev_episode.max(config.train.seed_episodes));
        let updates = updated_episodes * config.train.updates_per_episode as u64;
        seconds += real(env_rate).map_or(0.0, |r| (s - prev_step) as f64 / r);
        if updates > 0 {
            seconds += real(update_rate).map_or(0.0, |r| updates as f64 / r);
        }
        steps += s - prev_step;
        (prev_step, prev_episode) = (s, e);
    }
    (steps > 0 && seconds > 0.0).then_some((seconds, steps))
}

/// Steps each run has to go.
fn steps_left(grid: &Grid, states: &[RunState]) -> Vec<u64> {
    grid.cells
        .iter()
        .zip(states)
        .map(|(cell, state)| {
            let steps = cell.config.train.steps;
            match *state {
                RunState::Finished => 0,
                RunState::Interrupted { step } => steps.saturating_sub(step),
                RunState::Unstarted { .. } => steps,
            }
        })
        .collect()
}

/// Each run's estimated core-seconds left: its steps to go at the rate its grid's own runs
/// of the same task and method record (else of the same method, else of any run): their
/// seconds over their steps, so that a run 1K steps in counts for 1K steps, not for a run.
/// None while no run of the grid has recorded its speed: an estimate from nothing would mislead.
fn seconds_left(grid: &Grid, states: &[RunState]) -> Option<Vec<f64>> {
    let timed: Vec<Option<(f64, u64)>> = grid.cells.iter().map(|c| timed_steps(&c.dir, &c.config)).collect();
    let mean_rate = |keep: &dyn Fn(&Cell) -> bool| {
        let (seconds, steps) = grid
            .cells
            .iter()
            .zip(&timed)
            .filter(|(c, _)| keep(c))
            .filter_map(|(_, t)| *t)
            .fold((0.0, 0u64), |(s, n), (ds, dn)| (s + ds, n + dn));
        (steps > 0).then(|| seconds / steps as f64)
    };
    let any_run = mean_rate(&|_| true)?;
    let left = steps_left(grid, states);
    let cost = grid.cells.iter().zip(left).map(|(cell, left)| {
        let rate = mean_rate(&|c| c.task == cell.task && c.method == cell.method)
            .or_else(|| mean_rate(&|c| c.method == cell.method))
            .unwrap_or(any_run);
        left as f64 * rate
    });
    Some(cost.collect())
}

/// The run numbers in `order`: the grid's, or the cheapest left first (ties in grid order).
fn ordered(grid: &Grid, states: &[RunState], order: Order) -> Vec<usize> {
    let mut indices: Vec<usize> = (0..grid.cells.len()).collect();
    if order == Order::Cheapest {
        // With no speed recorded yet, the steps left rank the runs.
        let cost = seconds_left(grid, states)
            .unwrap_or_else(|| steps_left(grid, states).into_iter().map(|s| s as f64).collect());
        indices.sort_by(|&a, &b| cost[a].total_cmp(&cost[b]).then(a.cmp(&b)));
    }
    indices
}

pub fn run(args: SweepArgs) -> anyhow::Result<()> {
    let grid = Grid::load(&args.grid, args.out.as_deref())?;
    if args.status {
        return print_status(&args.grid, &grid, args.order);
    }
    if let Some(i) = args.index {
        let cell = grid
            .cells
            .get(i)
            .with_context(|| format!("--index {i}: the grid has runs 0 to {}", grid.cells.len() - 1))?;
        return run_cell(cell);
    }
    if args.slurm {
        return submit_to_slurm(&args, &grid);
    }
    run_local(&args, &grid)
}

/// Held while a process trains a cell (`<dir>.lock`, flock): a second sweep of the same grid
/// (a resubmitted array, a local sweep beside a cluster's) refuses the cell instead of writing
/// its folder twice. The kernel drops it when the process dies, however it dies.
struct CellLock(#[allow(dead_code)] std::fs::File);

/// The cell's lock, or None while another process holds it.
fn lock_cell(cell: &Cell) -> anyhow::Result<Option<CellLock>> {
    let path = cell.beside("lock");
    if let Some(parent) = path.parent() {
        std::fs::create_dir_all(parent).with_context(|| format!("creating {}", parent.display()))?;
    }
    let file = std::fs::OpenOptions::new()
        .create(true)
        .truncate(false)
        .write(true)
        .open(&path)
        .with_context(|| format!("opening {}", path.display()))?;
    #[cfg(all(target_os = "linux", target_env = "gnu"))]
    {
        use std::os::fd::AsRawFd;
        // SAFETY: flock on a descriptor we own.
        if unsafe { libc::flock(file.as_raw_fd(), libc::LOCK_EX | libc::LOCK_NB) } != 0 {
            let err = std::io::Error::last_os_error();
            if err.kind() == std::io::ErrorKind::WouldBlock {
                return Ok(None);
            }
            return Err(err).with_context(|| format!("locking {}", path.display()));
        }
    }
    Ok(Some(CellLock(file)))
}

/// Runs one cell in this process: skips it if finished, resumes it, or starts it.
fn run_cell(cell: &Cell) -> anyhow::Result<()> {
    let Some(_lock) = lock_cell(cell)? else {
        bail!("{} is being trained by another process (it holds {}.lock)", cell.dir.display(), cell.dir.display());
    };
    match run_state(cell)? {
        RunState::Finished => {
            eprintln!("{}: finished, skipped", cell.dir.display());
            Ok(())
        }
        RunState::Interrupted { step } => {
            let checkpoint = cell.dir.join(crate::checkpoint::FILE);
            let saved = crate::checkpoint::saved_step(&checkpoint)
                .with_context(|| format!("{} cannot resume", cell.dir.display()))?;
            eprintln!(
                "{}: interrupted at step {step}, resumed from its checkpoint at step {saved}",
                cell.dir.display()
            );
            train::run(TrainArgs::resume(cell.dir.clone()))
        }
        RunState::Unstarted { leftovers } => {
            if leftovers {
                eprintln!("{}: a start without a checkpoint, started over", cell.dir.display());
                for f in RUN_FILES {
                    let p = cell.dir.join(f);
                    if p.exists() {
                        std::fs::remove_file(&p).with_context(|| format!("removing {}", p.display()))?;
                    }
                }
            }
            train::run(cell.train_args())
        }
    }
}

fn print_status(grid_path: &Path, grid: &Grid, order: Order) -> anyhow::Result<()> {
    let mut counts = [0usize; 3];
    let mut lines = Vec::new();
    let width = grid.cells.iter().map(|c| c.name().len()).max().unwrap_or(0);
    let states: Vec<RunState> = grid.cells.iter().map(run_state).collect::<anyhow::Result<_>>()?;
    let cost = if order == Order::Cheapest { seconds_left(grid, &states) } else { None };
    for i in ordered(grid, &states, order) {
        let cell = &grid.cells[i];
        let steps = cell.config.train.steps;
        let state = states[i];
        // A held lock means a process is training it now; --status takes the lock for a moment
        // only where the folder has a lock file already.
        let running = state != RunState::Finished && cell.beside("lock").exists() && lock_cell(cell)?.is_none();
        let (k, what) = match state {
            RunState::Finished => (0, format!("finished      {steps}/{steps}")),
            RunState::Interrupted { step } if running => (1, format!("running       {step}/{steps}")),
            // metrics.csv runs ahead of the last checkpoint, where the run goes on from.
            RunState::Interrupted { step } => {
                match crate::checkpoint::saved_step(&cell.dir.join(crate::checkpoint::FILE)) {
                    Ok(saved) => (1, format!("interrupted   {step}/{steps} (resumes from step {saved})")),
                    Err(e) => (1, format!("interrupted   {step}/{steps} (its checkpoint is unreadable: {e:#})")),
                }
            }
            RunState::Unstarted { .. } if running => (1, format!("running       0/{steps}")),
            RunState::Unstarted { .. } => (2, format!("not started   0/{steps}")),
        };
        counts[k] += 1;
        let estimate = match &cost {
            Some(cost) if state != RunState::Finished => format!("  (about {:.0} core-min left)", cost[i] / 60.0),
            _ => String::new(),
        };
        lines.push(format!("{i:>4}  {:<width$}  {what}{estimate}", cell.name()));
    }
    println!(
        "grid {}: {} runs under {}: {} finished, {} running or interrupted, {} not started",
        grid_path.display(),
        grid.cells.len(),
        grid.out.display(),
        counts[0],
        counts[1],
        counts[2]
    );
    if order == Order::Cheapest && cost.is_none() {
        println!("no run of this grid has recorded its speed yet: the fewest steps left come first");
    }
    for l in lines {
        println!("{l}");
    }
    Ok(())
}

/// The CPUs this process may run on (all of them where that cannot be read).
fn allowed_cpus() -> Vec<usize> {
    #[cfg(all(target_os = "linux", target_env = "gnu"))]
    // SAFETY: sched_getaffinity fills the zeroed set we own.
    unsafe {
        let mut set: libc::cpu_set_t = std::mem::zeroed();
        if libc::sched_getaffinity(0, std::mem::size_of::<libc::cpu_set_t>(), &mut set) == 0 {
            let cpus: Vec<usize> = (0..libc::CPU_SETSIZE as usize).filter(|&c| libc::CPU_ISSET(c, &set)).collect();
            if !cpus.is_empty() {
                return cpus;
            }
        }
    }
    (0..std::thread::available_parallelism().map_or(1, |n| n.get())).collect()
}

/// Makes the child run on `cpu` alone, as `taskset -c` would.
fn pin(command: &mut Command, cpu: usize) {
    #[cfg(all(target_os = "linux", target_env = "gnu"))]
    {
        use std::os::unix::process::CommandExt;
        // SAFETY: only async-signal-safe calls between fork and exec.
        unsafe {
            command.pre_exec(move || {
                let mut set: libc::cpu_set_t = std::mem::zeroed();
                libc::CPU_SET(cpu, &mut set);
                if libc::sched_setaffinity(0, std::mem::size_of::<libc::cpu_set_t>(), &set) != 0 {
                    return Err(std::io::Error::last_os_error());
                }
                Ok(())
            });
        }
    }
    #[cfg(not(all(target_os = "linux", target_env = "gnu")))]
    let _ = (command, cpu);
}

/// This binary's `sweep --index i` for the same grid and output root.
fn cell_command(grid_path: &Path, out: &Path, index: usize) -> anyhow::Result<Command> {
    let exe = std::env::current_exe().context("finding the acssil binary")?;
    let mut c = Command::new(exe);
    c.arg("sweep").arg("--grid").arg(grid_path).arg("--out").arg(out).arg("--index").arg(index.to_string());
    Ok(c)
}

struct Running {
    index: usize,
    slot: usize,
    child: Child,
}

fn run_local(args: &SweepArgs, grid: &Grid) -> anyhow::Result<()> {
    // Every folder is checked before anything starts: a clash is refused, not half-run.
    let states: Vec<RunState> = grid.cells.iter().map(run_state).collect::<anyhow::Result<_>>()?;
    let mut queue: std::collections::VecDeque<usize> =
        ordered(grid, &states, args.order).into_iter().filter(|&i| states[i] != RunState::Finished).collect();
    let total_steps: u64 = grid.cells.iter().map(|c| c.config.train.steps).sum();
    if args.jobs == Some(0) {
        bail!("--jobs 0: at least one worker is needed");
    }
    let cpus = allowed_cpus();
    let jobs = args.jobs.unwrap_or(cpus.len()).min(queue.len().max(1));
    let finished_before = grid.cells.len() - queue.len();
    eprintln!(
        "acssil sweep: {} runs under {} ({finished_before} finished, {} to run), {jobs} worker{} on CPU{} {}",
        grid.cells.len(),
        grid.out.display(),
        queue.len(),
        if jobs == 1 { "" } else { "s" },
        if jobs == 1 { "" } else { "s" },
        (0..jobs).map(|s| cpus[s % cpus.len()].to_string()).collect::<Vec<_>>().join(",")
    );
    if jobs > cpus.len() {
        eprintln!("acssil sweep: {jobs} workers share {} CPUs; runs will be slower than one core each", cpus.len());
    }
    if queue.is_empty() {
        eprintln!("acssil sweep: every run is finished");
        return Ok(());
    }
    let tty = std::io::IsTerminal::is_terminal(&std::io::stderr());
    let bar = ProgressBar::new(total_steps);
    bar.set_style(
        ProgressStyle::with_template("sweep [{bar:30}] {pos}/{len} steps {msg} ETA {eta}")
            .expect("valid template")
            .progress_chars("=> "),
    );
    let say = |msg: String| if tty { bar.println(msg) } else { eprintln!("{msg}") };
    let steps_of = |i: usize| grid.cells[i].config.train.steps;
    let step_now = |i: usize| last_step(&grid.cells[i].dir).unwrap_or(0).min(steps_of(i));
    // Steps of each run: read once here, then only for the runs that move (finished ones jump
    // to their total, running ones are re-read each poll).
    let mut progress: Vec<u64> = (0..grid.cells.len())
        .map(|i| match states[i] {
            RunState::Finished => steps_of(i),
            RunState::Interrupted { step } => step.min(steps_of(i)),
            RunState::Unstarted { .. } => 0,
        })
        .collect();
    let mut done: Vec<bool> = states.iter().map(|s| *s == RunState::Finished).collect();
    // The ETA counts only this sweep's steps, not the ones finished or checkpointed before.
    bar.set_position(progress.iter().sum());
    bar.reset_eta();
    let mut running: Vec<Running> = Vec::new();
    let mut free_slots: Vec<usize> = (0..jobs).rev().collect();
    let mut failed: Vec<usize> = Vec::new();
    let started = Instant::now();
    loop {
        while let (Some(&slot), Some(&index)) = (free_slots.last(), queue.front()) {
            let cell = &grid.cells[index];
            if let Some(parent) = cell.dir.parent() {
                std::fs::create_dir_all(parent).with_context(|| format!("creating {}", parent.display()))?;
            }
            let log = std::fs::OpenOptions::new()
                .create(true)
                .append(true)
                .open(cell.log_path())
                .with_context(|| format!("opening {}", cell.log_path().display()))?;
            let mut command = cell_command(&args.grid, &grid.out, index)?;
            command.stdin(Stdio::null()).stdout(log.try_clone()?).stderr(log);
            let cpu = cpus[slot % cpus.len()];
            pin(&mut command, cpu);
            let child = command.spawn().context("starting a worker")?;
            say(format!("start {} on CPU {cpu} (log {})", cell.name(), cell.log_path().display()));
            running.push(Running { index, slot, child });
            free_slots.pop();
            queue.pop_front();
        }
        if running.is_empty() {
            break;
        }
        std::thread::sleep(Duration::from_millis(500));
        let mut i = 0;
        while i < running.len() {
            match running[i].child.try_wait()? {
                None => i += 1,
                Some(status) => {
                    let r = running.swap_remove(i);
                    let cell = &grid.cells[r.index];
                    free_slots.push(r.slot);
                    if status.success() {
                        done[r.index] = true;
                        say(format!("done  {}", cell.name()));
                    } else {
                        failed.push(r.index);
                        say(format!("FAILED {} ({status}); see {}", cell.name(), cell.log_path().display()));
                    }
                }
            }
        }
        for r in &running {
            progress[r.index] = step_now(r.index);
        }
        for i in (0..grid.cells.len()).filter(|&i| done[i]) {
            progress[i] = steps_of(i);
        }
        bar.set_position(progress.iter().sum());
        bar.set_message(format!(
            "{} done, {} running, {} queued{}",
            done.iter().filter(|d| **d).count(),
            running.len(),
            queue.len(),
            if failed.is_empty() { String::new() } else { format!(", {} failed", failed.len()) }
        ));
    }
    bar.finish_and_clear();
    eprintln!(
        "acssil sweep: {} of {} runs finished in {:.0} s; {}",
        done.iter().filter(|d| **d).count(),
        grid.cells.len(),
        started.elapsed().as_secs_f64(),
        grid.out.display()
    );
    if !failed.is_empty() {
        bail!(
            "{} run{} failed: {}",
            failed.len(),
            if failed.len() == 1 { "" } else { "s" },
            failed.iter().map(|&i| grid.cells[i].log_path().display().to_string()).collect::<Vec<_>>().join(", ")
        );
    }
    Ok(())
}

/// `0-3,5,7-9`: Slurm's array syntax for sorted indices.
fn array_ranges(indices: &[usize]) -> String {
    let mut parts = Vec::new();
    let mut i = 0;
    while i < indices.len() {
        let mut j = i;
        while j + 1 < indices.len() && indices[j + 1] == indices[j] + 1 {
            j += 1;
        }
        parts.push(if i == j { indices[i].to_string() } else { format!("{}-{}", indices[i], indices[j]) });
        i = j + 1;
    }
    parts.join(",")
}

/// A path for a shell script, in single quotes.
fn quoted(p: &Path) -> String {
    format!("'{}'", p.display().to_string().replace('\'', "'\\''"))
}

fn absolute(p: &Path) -> anyhow::Result<PathBuf> {
    Ok(if p.is_absolute() { p.to_path_buf() } else { std::env::current_dir()?.join(p) })
}

/// The job array's script: one task per unfinished run, each `acssil sweep --index` with this
/// binary, this grid and this output root (absolute, for nodes that start elsewhere).
fn sbatch_script(args: &SweepArgs, grid: &Grid, pending: &[usize]) -> anyhow::Result<String> {
    let exe = std::env::current_exe().context("finding the acssil binary")?;
    let grid_path = absolute(&args.grid)?;
    let out = absolute(&grid.out)?;
    let mut array = array_ranges(pending);
    if let Some(m) = args.max_parallel {
        array.push_str(&format!("%{m}"));
    }
    let mut s = String::from("#!/bin/bash\n");
    s.push_str(&format!(
        "# `acssil sweep --slurm`: the {} unfinished runs of {}\n",
        pending.len(),
        grid_path.display()
    ));
    s.push_str("#SBATCH --job-name=acssil-sweep\n");
    s.push_str(&format!("#SBATCH --array={array}\n"));
    s.push_str("#SBATCH --ntasks=1\n#SBATCH --cpus-per-task=1\n");
    // A preempted or failed-node task goes back in the queue and, started again, resumes its
    // run from the checkpoint (run_cell); its log keeps the first attempt's lines.
    s.push_str("#SBATCH --requeue\n#SBATCH --open-mode=append\n");
    if let Some(p) = &args.partition {
        s.push_str(&format!("#SBATCH --partition={p}\n"));
    }
    s.push_str(&format!("#SBATCH --output={}/slurm/logs/%A_%a.log\n", out.display()));
    s.push_str("set -euo pipefail\n");
    s.push_str(&format!(
        "exec {} sweep --grid {} --out {} --index \"$SLURM_ARRAY_TASK_ID\"\n",
        quoted(&exe),
        quoted(&grid_path),
        quoted(&out)
    ));
    Ok(s)
}

fn submit_to_slurm(args: &SweepArgs, grid: &Grid) -> anyhow::Result<()> {
    if args.max_parallel == Some(0) {
        bail!("--max-parallel 0: at least one array task must run");
    }
    let states: Vec<RunState> = grid.cells.iter().map(run_state).collect::<anyhow::Result<_>>()?;
    let pending: Vec<usize> = (0..grid.cells.len()).filter(|&i| states[i] != RunState::Finished).collect();
    if pending.is_empty() {
        eprintln!("acssil sweep: every run of the grid is finished; nothing to submit");
        return Ok(());
    }
    let script = sbatch_script(args, grid, &pending)?;
    if args.dry_run {
        print!("{script}");
        return Ok(());
    }
    let slurm_dir = absolute(&grid.out)?.join("slurm");
    std::fs::create_dir_all(slurm_dir.join("logs")).with_context(|| format!("creating {}", slurm_dir.display()))?;
    let stamp = std::time::SystemTime::now().duration_since(std::time::UNIX_EPOCH).map_or(0, |d| d.as_secs());
    let path = slurm_dir.join(format!("sweep-{stamp}.sbatch"));
    crate::write_atomically(&path, script.as_bytes())?;
    let output = Command::new("sbatch")
        .arg("--parsable")
        .arg(&path)
        .output()
        .context("running sbatch (is Slurm's client installed and on PATH?)")?;
    if !output.status.success() {
        bail!("sbatch refused {}: {}", path.display(), String::from_utf8_lossy(&output.stderr).trim());
    }
    let stdout = String::from_utf8_lossy(&output.stdout);
    let job = stdout.trim().split(';').next().unwrap_or_default().to_string();
    if job.is_empty() {
        bail!("sbatch printed no job id for {}", path.display());
    }
    eprintln!(
        "acssil sweep: submitted {} runs as array tasks {} of job {job} (script {}, logs {}/logs); \
         `acssil sweep --grid {} --status` follows them",
        pending.len(),
        array_ranges(&pending),
        path.display(),
        slurm_dir.display(),
        args.grid.display()
    );
    println!("{job}");
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn array_ranges_compress_runs_of_indices() {
        assert_eq!(array_ranges(&[0, 1, 2, 3]), "0-3");
        assert_eq!(array_ranges(&[0, 2, 3, 4, 7, 9, 10]), "0,2-4,7,9-10");
        assert_eq!(array_ranges(&[5]), "5");
    }

    #[test]
    fn nested_and_dotted_settings_are_the_same_assignments() {
        let a: toml::Table = toml::from_str("\"ssil.k_neighbours\" = 10\n\"replay.demos\" = \"none\"").unwrap();
        let b: toml::Table = toml::from_str("[ssil]\nk_neighbours = 10\n[replay]\ndemos = \"none\"").unwrap();
        assert_eq!(assignments(&a, "").unwrap(), vec!["replay.demos=\"none\"", "ssil.k_neighbours=10"]);
        assert_eq!(assignments(&a, "").unwrap(), assignments(&b, "").unwrap());
    }

    #[test]
    fn cheapest_first_ranks_runs_by_the_core_seconds_their_grid_records() {
        let out = std::env::temp_dir().join(format!("acssil-sweep-order-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&out);
        let text = "out = \"x\"\nsteps = 2000\n[[cells]]\ntasks = [\"needle-pick\"]\nmethods = [\"base-ac\", \"col\"]\nseeds = [1, 2]\n";
        let grid = Grid::parse(text, Path::new("order.toml"), Some(&out)).unwrap();
        let names: Vec<String> = grid.cells.iter().map(Cell::name).collect();
        assert_eq!(
            names,
            ["needle-pick/base-ac/s1", "needle-pick/base-ac/s2", "needle-pick/col/s1", "needle-pick/col/s2"]
        );
        let header = "step,episode,kind,train/success_rate,eval/success_rate,eval/return,train/critic_loss,train/actor_loss,train/q_mean,train/ssil_distance,perf/knn_ms,perf/env_steps_per_s,perf/update_steps_per_s";
        // Base AC: 1,000 steps at 1,000/s in the seed phase (20 episodes, no update), then
        // 1,000 at 1,000/s and 20 x 40 updates at 400/s: 4 s for 2,000 steps. CoL: ten times slower.
        let write = |cell: usize, env: f64, upd: f64| {
            let dir = &grid.cells[cell].dir;
            std::fs::create_dir_all(dir).unwrap();
            let rows = format!(
                "{header}\n1000,20,train,0,,,,,,,0.0,{env},0.0\n2000,20,eval,,0,-50,,,,,,,\n2000,40,train,0,,,1,1,1,0,0.0,{env},{upd}\n"
            );
            std::fs::write(dir.join("metrics.csv"), rows).unwrap();
        };
        write(0, 1000.0, 400.0);
        write(3, 100.0, 40.0);
        let (seconds, steps) = timed_steps(&grid.cells[0].dir, &grid.cells[0].config).unwrap();
        assert!((seconds - 4.0).abs() < 1e-12 && steps == 2000, "{seconds} {steps}");
        let (seconds, steps) = timed_steps(&grid.cells[3].dir, &grid.cells[3].config).unwrap();
        assert!((seconds - 40.0).abs() < 1e-12 && steps == 2000, "{seconds} {steps}");
        assert_eq!(timed_steps(&grid.cells[1].dir, &grid.cells[1].config), None, "no metrics.csv");

        // CoL s2 has 100 steps left (2 s), Base AC 2,000 each (4 s), CoL s1 2,000 at CoL's rate (40 s).
        let states = [
            RunState::Unstarted { leftovers: false },
            RunState::Unstarted { leftovers: false },
            RunState::Unstarted { leftovers: false },
            RunState::Interrupted { step: 1900 },
        ];
        let cost = seconds_left(&grid, &states).unwrap();
        assert!((cost[0] - 4.0).abs() < 1e-9 && (cost[1] - 4.0).abs() < 1e-9, "{cost:?}");
        assert!((cost[2] - 40.0).abs() < 1e-9 && (cost[3] - 2.0).abs() < 1e-9, "{cost:?}");
        assert_eq!(ordered(&grid, &states, Order::Cheapest), [3, 0, 1, 2]);
        assert_eq!(ordered(&grid, &states, Order::Grid), [0, 1, 2, 3]);
        // A finished run costs nothing; with nothing measured, steps left decide.
        let finished = [RunState::Finished, states[1], states[2], states[3]];
        assert_eq!(seconds_left(&grid, &finished).unwrap()[0], 0.0);
        let _ = std::fs::remove_dir_all(&out);
        let bare = Grid::parse(text, Path::new("order.toml"), Some(&out)).unwrap();
        assert_eq!(seconds_left(&bare, &states), None, "no speed recorded: no estimate");
        assert_eq!(ordered(&bare, &states, Order::Cheapest), [3, 0, 1, 2]);

        // Rates weigh by steps: Base AC s1's 2,000 steps in 4 s and s2's first 1,000 (the seed
        // phase, 1 s) give 5 s over 3,000 steps, where the mean of the two rates (0.002 and
        // 0.001) would give 0.0015 a step.
        let text = "out = \"x\"\nsteps = 2000\n[[cells]]\ntasks = [\"needle-pick\"]\nmethods = [\"base-ac\"]\nseeds = [1, 2, 3]\n";
        let grid = Grid::parse(text, Path::new("order.toml"), Some(&out)).unwrap();
        write(0, 1000.0, 400.0); // the first grid's base-ac/s1 folder is this grid's too
        std::fs::create_dir_all(&grid.cells[1].dir).unwrap();
        std::fs::write(
            grid.cells[1].dir.join("metrics.csv"),
            format!("{header}\n1000,20,train,0,,,,,,,0.0,1000,0.0\n"),
        )
        .unwrap();
        let states =
            [RunState::Finished, RunState::Interrupted { step: 1000 }, RunState::Unstarted { leftovers: false }];
        let cost = seconds_left(&grid, &states).unwrap();
        let rate = 5.0 / 3000.0;
        assert!((cost[1] - 1000.0 * rate).abs() < 1e-9 && (cost[2] - 2000.0 * rate).abs() < 1e-9, "{cost:?}");
        let _ = std::fs::remove_dir_all(&out);
    }

    #[test]
    fn a_quote_in_a_path_stays_inside_the_shell_word() {
        assert_eq!(quoted(Path::new("/a/it's")), "'/a/it'\\''s'");
    }
}
