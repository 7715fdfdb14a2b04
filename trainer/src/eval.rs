//! `acssil eval`: run an exported policy deterministically; optional per-step trace.

use std::io::Write;
use std::path::PathBuf;

use acssil_core::env::{Env, Task, MAX_STEPS};
use acssil_core::seed::{stream, Stream};
use anyhow::Context;
use clap::Args;

#[derive(Args)]
pub struct EvalArgs {
    /// policy.safetensors from a run folder or assets/policies.
    #[arg(long)]
    policy: PathBuf,
    #[arg(long)]
    task: Task,
    #[arg(long, default_value_t = 50)]
    episodes: usize,
    /// Episode seeds come from this seed's eval stream (training's evaluations use the run seed).
    #[arg(long, default_value_t = 1)]
    seed: u64,
    /// Write one JSON line per step: episode, t, observation, desired_goal, action, reward, success.
    #[arg(long)]
    trace: Option<PathBuf>,
    #[arg(long)]
    json: bool,
}

pub fn run(args: EvalArgs) -> anyhow::Result<()> {
    if args.episodes == 0 {
        anyhow::bail!("--episodes must be at least 1");
    }
    let bytes = std::fs::read(&args.policy).with_context(|| format!("reading {}", args.policy.display()))?;
    let policy = acssil_core::io::policy::from_bytes(&bytes, args.task).with_context(|| format!("policy {}", args.policy.display()))?;
    let mut trace = match &args.trace {
        Some(p) => Some(std::io::BufWriter::new(std::fs::File::create(p).with_context(|| format!("creating {}", p.display()))?)),
        None => None,
    };
    let mut env = Env::new(args.task);
    let mut seeds = stream(args.seed, Stream::Eval);
    let (mut wins, mut total) = (0usize, 0.0f64);
    for e in 0..args.episodes {
        let mut obs = env.reset(seeds.next_u64());
        let mut success = false;
        for t in 0..MAX_STEPS {
            let action = policy.act(&obs.observation, &obs.desired_goal);
            let step = env.step(&action)?;
            if let Some(w) = trace.as_mut() {
                let line = serde_json::json!({
                    "episode": e, "t": t, "observation": obs.observation, "desired_goal": obs.desired_goal,
                    "action": action, "reward": step.reward, "success": step.success,
                });
                writeln!(w, "{line}")?;
            }
            total += step.reward as f64;
            success = step.success;
            obs = step.obs;
        }
        wins += success as usize;
    }
    if let Some(mut w) = trace {
        w.flush()?;
    }
    let sr = wins as f64 / args.episodes as f64;
    let ret = total / args.episodes as f64;
    if args.json {
        println!("{}", serde_json::json!({"success_rate": sr, "return_mean": ret, "episodes": args.episodes}));
    } else {
        println!("{}: success {sr:.3}, mean return {ret:.2} over {} episodes", args.task, args.episodes);
    }
    Ok(())
}
