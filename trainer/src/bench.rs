//! `acssil bench`: speed measurements, printed as JSON lines.

use std::time::{Duration, Instant};

use acssil_core::env::{expert::Expert, Env, Task, MAX_STEPS};
use acssil_core::seed::{stream, Stream};
use clap::{Args, Subcommand};

#[derive(Subcommand)]
pub enum BenchCommand {
    /// Env steps per second on this thread, for the expert and for random actions.
    Env(EnvBenchArgs),
}

#[derive(Args)]
pub struct EnvBenchArgs {
    /// Task to measure (all four when left out).
    #[arg(long)]
    task: Option<Task>,
    /// Episodes per policy.
    #[arg(long, default_value_t = 200)]
    episodes: usize,
    #[arg(long, default_value_t = 0)]
    seed: u64,
    /// One JSON line per task and policy.
    #[arg(long)]
    json: bool,
}

pub fn run(cmd: BenchCommand) -> anyhow::Result<()> {
    match cmd {
        BenchCommand::Env(args) => env_bench(args),
    }
}

#[derive(Clone, Copy)]
enum Policy {
    Expert,
    Random,
}

/// Times `episodes` full episodes; the policy's own time is left out of both rates.
fn time_episodes(task: Task, policy: Policy, episodes: usize, seed: u64) -> (Duration, Duration, usize) {
    let mut env = Env::new(task);
    let mut seeds = stream(seed, Stream::Env);
    let mut noise = stream(seed, Stream::Actions);
    let (mut stepping, mut resetting, mut steps) = (Duration::ZERO, Duration::ZERO, 0);
    let mut action = vec![0.0f32; task.act_dim()];
    for _ in 0..episodes {
        let t0 = Instant::now();
        let mut obs = env.reset(seeds.next_u64());
        resetting += t0.elapsed();
        let mut expert = Expert::new(&env).expect("env was just reset");
        for _ in 0..MAX_STEPS {
            match policy {
                Policy::Expert => action = expert.act(&obs),
                Policy::Random => action.iter_mut().for_each(|a| *a = noise.uniform(-1.0, 1.0)),
            }
            let t0 = Instant::now();
            let step = env.step(&action).expect("well-formed action");
            stepping += t0.elapsed();
            steps += 1;
            obs = step.obs;
        }
    }
    (stepping, resetting, steps)
}

fn env_bench(args: EnvBenchArgs) -> anyhow::Result<()> {
    if args.episodes == 0 {
        anyhow::bail!("--episodes must be at least 1");
    }
    let tasks = args.task.map(|t| vec![t]).unwrap_or_else(|| Task::ALL.to_vec());
    for task in tasks {
        for (policy, name) in [(Policy::Expert, "expert"), (Policy::Random, "random")] {
            let (stepping, resetting, steps) = time_episodes(task, policy, args.episodes, args.seed);
            let rate = steps as f64 / stepping.as_secs_f64();
            let with_reset = steps as f64 / (stepping + resetting).as_secs_f64();
            if args.json {
                println!(
                    "{}",
                    serde_json::json!({
                        "task": task.name(),
                        "policy": name,
                        "steps_per_s": rate.round(),
                        "steps_per_s_with_reset": with_reset.round(),
                    })
                );
            } else {
                println!("{:<15} {:<7} {:>9.0} steps/s  {:>9.0} with resets", task.name(), name, rate, with_reset);
            }
        }
    }
    Ok(())
}
