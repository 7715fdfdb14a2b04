//! `acssil demos`: run a task's scripted expert and keep the successful episodes.

use std::path::PathBuf;
use std::time::Instant;

use acssil_core::demos::collect;
use acssil_core::env::Task;
use acssil_core::io::demos::to_bytes;
use clap::Args;
use indicatif::{ProgressBar, ProgressStyle};

#[derive(Args)]
pub struct DemosArgs {
    /// Task: needle-pick, gauze-retrieve, peg-transfer or needle-regrasp.
    #[arg(long)]
    task: Task,
    /// Successful episodes to keep.
    #[arg(long, default_value_t = 100)]
    episodes: usize,
    /// Master seed; the same seed gives a byte-identical file.
    #[arg(long, default_value_t = 0)]
    seed: u64,
    /// Output file (.safetensors).
    #[arg(long)]
    out: PathBuf,
    /// Leave the actions out of the file (the form SSIL needs).
    #[arg(long)]
    state_only: bool,
    /// Print a one-line JSON summary.
    #[arg(long)]
    json: bool,
}

pub fn run(args: DemosArgs) -> anyhow::Result<()> {
    if args.episodes == 0 {
        anyhow::bail!("--episodes must be at least 1");
    }
    let bar = ProgressBar::new(args.episodes as u64);
    bar.set_style(
        ProgressStyle::with_template("{prefix} [{bar:30}] {pos}/{len} kept, {msg} ({eta} left)")
            .expect("valid template")
            .progress_chars("=> "),
    );
    bar.set_prefix(args.task.name());
    let start = Instant::now();
    let set = collect(args.task, args.episodes, args.seed, !args.state_only, &mut |kept, attempts| {
        bar.set_position(kept as u64);
        bar.set_message(format!("{attempts} tried"));
    })?;
    bar.finish_and_clear();
    let bytes = to_bytes(&set)?;
    crate::write_atomically(&args.out, &bytes)?;
    let seconds = start.elapsed().as_secs_f64();
    let success_rate = set.episodes as f64 / set.attempts as f64;
    if args.json {
        println!(
            "{}",
            serde_json::json!({
                "task": args.task.name(),
                "episodes": set.episodes,
                "attempts": set.attempts,
                "success_rate": success_rate,
                "seconds": seconds,
                "out": args.out.display().to_string(),
            })
        );
    } else {
        eprintln!(
            "{}: kept {} of {} episodes ({:.1}% success) in {:.1} s -> {}",
            args.task,
            set.episodes,
            set.attempts,
            100.0 * success_rate,
            seconds,
            args.out.display()
        );
    }
    Ok(())
}
