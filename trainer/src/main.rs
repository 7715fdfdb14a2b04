//! `acssil`: the headless command line of acssil.

use acssil_trainer::{bench, demos, eval, fidelity, idm_check, report, sweep, train};
use std::process::ExitCode;

use clap::{Parser, Subcommand};

#[derive(Parser)]
#[command(name = "acssil", version, about = "AC-SSIL on SurRoL-like surgical tasks, headless")]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Subcommand)]
enum Command {
    /// Train a policy (defaults: AC-SSIL on needle-pick, 150K steps, the shipped demos).
    Train(train::TrainArgs),
    /// Evaluate an exported policy.
    Eval(eval::EvalArgs),
    /// Collect successful expert demonstrations into a safetensors file.
    Demos(demos::DemosArgs),
    /// Compare an `inferred` run's inverse-dynamics model with a demo file's recorded actions.
    IdmCheck(idm_check::IdmCheckArgs),
    /// A grid of runs, on local cores or as a Slurm job array; restartable.
    Sweep(sweep::SweepArgs),
    /// Table I, rliable's aggregates and learning curves from run folders (report.md + SVG).
    Report(report::ReportArgs),
    /// Replay SurRoL's recorded rollouts in our scenes: tip, object and jaw errors, weld
    /// timing and outcome agreement per task and kind of sequence.
    Fidelity(fidelity::FidelityArgs),
    /// Benchmarks.
    Bench {
        #[command(subcommand)]
        what: bench::BenchCommand,
    },
}

fn main() -> ExitCode {
    // candle's CPU kernels busy-wait on extra threads; one thread is both fastest and
    // reproducible on this 2-core machine unless the user says otherwise.
    if std::env::var_os("RAYON_NUM_THREADS").is_none() {
        std::env::set_var("RAYON_NUM_THREADS", "1");
    }
    keep_freed_memory();
    die_quietly_on_closed_pipe();
    let cli = Cli::parse();
    let result = match cli.command {
        Command::Train(args) => train::run(args),
        Command::Eval(args) => eval::run(args),
        Command::Demos(args) => demos::run(args),
        Command::IdmCheck(args) => idm_check::run(args),
        Command::Sweep(args) => sweep::run(args),
        Command::Report(args) => report::run(args),
        Command::Fidelity(args) => fidelity::run(args),
        Command::Bench { what } => bench::run(what),
    };
    match result {
        Ok(()) => ExitCode::SUCCESS,
        Err(err) => {
            eprintln!("error: {err:#}");
            // Every error reported here comes from what the user asked for (a file, a value);
            // internal faults panic instead.
            ExitCode::from(2)
        }
    }
}

/// candle allocates a fresh buffer for every tensor op; buffers of 128 KiB and up are, by
/// glibc's default, mmapped and unmapped each time, so every update paid for page faults and
/// zeroing (a 256x256 weight is 256 KiB). Raising the thresholds keeps them in the heap:
/// 15.4 -> 8.7 ms per DDPG update (`acssil bench update`).
fn keep_freed_memory() {
    #[cfg(all(target_os = "linux", target_env = "gnu"))]
    // SAFETY: mallopt only changes allocator tuning; called before any other thread starts.
    unsafe {
        libc::mallopt(libc::M_MMAP_THRESHOLD, 256 << 20);
        libc::mallopt(libc::M_TRIM_THRESHOLD, 512 << 20);
    }
}

/// Rust ignores SIGPIPE, so `acssil bench env | head -1` made `println!` panic once head had
/// gone; restoring the default ends the process quietly instead, as cat or grep end. Files are
/// written atomically (`write_atomically`), so nothing is left half-written.
fn die_quietly_on_closed_pipe() {
    #[cfg(all(target_os = "linux", target_env = "gnu"))]
    // SAFETY: resets one signal's disposition to the default, before any other thread starts.
    unsafe {
        libc::signal(libc::SIGPIPE, libc::SIG_DFL);
    }
}
