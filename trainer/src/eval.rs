//! `acssil eval`: run an exported policy, the scripted expert or random actions
//! deterministically; optional per-step trace.

use std::io::Write;
use std::path::PathBuf;

use acssil_core::env::Task;
use acssil_core::learn::eval::evaluate_with;
use acssil_core::rollout::Driver;
use anyhow::Context;
use clap::Args;

#[derive(Args)]
pub struct EvalArgs {
    /// policy.safetensors from a run folder or assets/policies, or `expert` (the scripted
    /// expert) or `random` (uniform actions from each episode seed's Actions stream).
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
    /// Add training's exploration noise N(0, σ²) to a policy file's actions (clipped), from
    /// each episode seed's Noise stream.
    #[arg(long, default_value_t = 0.0)]
    noise: f32,
}

pub fn run(args: EvalArgs) -> anyhow::Result<()> {
    if args.episodes == 0 {
        anyhow::bail!("--episodes must be at least 1");
    }
    // A file named `expert` or `random` is still reachable as `./expert`.
    let loaded = match args.policy.to_str() {
        Some("expert" | "random") => None,
        _ => {
            let bytes = std::fs::read(&args.policy).with_context(|| format!("reading {}", args.policy.display()))?;
            Some(
                acssil_core::io::policy::from_bytes(&bytes, args.task)
                    .with_context(|| format!("policy {}", args.policy.display()))?,
            )
        }
    };
    if !(args.noise.is_finite() && args.noise >= 0.0) {
        anyhow::bail!("--noise must be a finite number >= 0, not {}", args.noise);
    }
    if args.noise > 0.0 && loaded.is_none() {
        anyhow::bail!("--noise applies to a policy file, not to {}", args.policy.display());
    }
    let driver = match (&loaded, args.policy.to_str()) {
        (Some(p), _) if args.noise > 0.0 => Driver::NoisyPolicy(p, args.noise),
        (Some(p), _) => Driver::Policy(p),
        (None, Some("expert")) => Driver::Expert,
        (None, _) => Driver::Random,
    };
    let mut trace = match &args.trace {
        Some(p) => Some(std::io::BufWriter::new(
            std::fs::File::create(p).with_context(|| format!("creating {}", p.display()))?,
        )),
        None => None,
    };
    let mut write_error = None;
    let (sr, ret) = evaluate_with(args.task, driver, args.episodes, args.seed, &mut |s| {
        let Some(w) = trace.as_mut() else { return };
        let line = serde_json::json!({
            "episode": s.episode, "t": s.t, "observation": s.observation, "desired_goal": s.desired_goal,
            "action": s.action, "reward": s.reward, "success": s.success,
        });
        if let Err(e) = writeln!(w, "{line}") {
            write_error.get_or_insert(e);
        }
    })?;
    if let Some(e) = write_error {
        return Err(e).context("writing the trace");
    }
    if let Some(mut w) = trace {
        w.flush()?;
    }
    if args.json {
        println!("{}", serde_json::json!({"success_rate": sr, "return_mean": ret, "episodes": args.episodes}));
    } else {
        println!("{}: success {sr:.3}, mean return {ret:.2} over {} episodes", args.task, args.episodes);
    }
    Ok(())
}
