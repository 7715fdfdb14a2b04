//! `acssil idm-check`: how the inverse-dynamics model of an `inferred` run labels a demo
//! file's transitions, against the actions the file recorded. A diagnostic outside training:
//! training itself opens demo files through the state-only type and never reads an action.

use std::path::PathBuf;

use acssil_core::config::DemoReplay;
use acssil_core::learn::idm::{compare, compare_labels, jaw_dims, IdmReport, PHASE_STEPS};
use anyhow::{bail, Context};
use clap::Args;

use crate::checkpoint;

#[derive(Args)]
pub struct IdmCheckArgs {
    /// A run folder trained with replay.demos = "inferred" (its checkpoint.safetensors is read).
    #[arg(long)]
    run: PathBuf,
    /// A demo file with actions, for the run's task.
    #[arg(long)]
    demos: PathBuf,
    #[arg(long)]
    json: bool,
}

/// What idm-check measured.
struct Check {
    task: acssil_core::env::Task,
    env_steps: u64,
    /// The model now, on every transition of the file.
    model: IdmReport,
    /// The labels the learner trains on now (the last relabelling), and where they are.
    in_use: IdmReport,
    in_use_source: &'static str,
    /// How many of the file's demo episodes the labels in use cover (a full replay buffer
    /// replaces demo episodes as it does the agent's).
    demo_episodes_held: usize,
    demo_episodes: usize,
    /// (env step, mean absolute change of the demo labels) at each relabelling the run logged.
    relabel_change: Vec<(u64, f64)>,
    /// (env step, the model's regression loss on the agent's own transitions) as logged: how
    /// invertible the agent's transitions were (an agent pressing its arms against a bound
    /// gives actions its states cannot tell apart).
    model_loss: Vec<(u64, f64)>,
}

pub fn run(args: IdmCheckArgs) -> anyhow::Result<()> {
    let c = check(&args)?;
    if args.json {
        println!(
            "{}",
            serde_json::json!({
                "task": c.task.name(),
                "env_steps": c.env_steps,
                "report": c.model,
                "labels_in_use": {
                    "source": c.in_use_source,
                    "demo_episodes": c.demo_episodes_held,
                    "report": c.in_use,
                },
                "relabel_change": c.relabel_change,
                "model_loss": c.model_loss,
            })
        );
        return Ok(());
    }
    let jaws = jaw_dims(c.task);
    let print = |r: &IdmReport| {
        for (i, (mae, rmse)) in r.mae.iter().zip(&r.rmse).enumerate() {
            let what = if jaws.contains(&i) { " (jaw: against the recorded sign)" } else { "" };
            println!("  action {i}: mean abs error {mae:.4}, rmse {rmse:.4}{what}");
        }
        println!(
            "  jaw sign right: {:.4} of all steps, {:.4} of the {} steps where the recorded jaw changes sign",
            r.jaw_sign_right, r.jaw_sign_right_at_changes, r.jaw_changes
        );
        let phases: Vec<String> = r
            .motion_mae_by_phase
            .iter()
            .enumerate()
            .map(|(k, e)| format!("steps {}-{}: {e:.4}", k * PHASE_STEPS, (k + 1) * PHASE_STEPS - 1))
            .collect();
        println!("  motion mean abs error by phase of the episode: {}", phases.join(", "));
    };
    println!(
        "{}, inverse-dynamics model at env step {}, {} demo transitions",
        c.task, c.env_steps, c.model.transitions
    );
    print(&c.model);
    println!(
        "the labels in use ({}: {} of the file's {} demo episodes, {} transitions), against the recorded actions:",
        c.in_use_source, c.demo_episodes_held, c.demo_episodes, c.in_use.transitions
    );
    print(&c.in_use);
    if let (Some(first), Some(last)) = (c.relabel_change.first(), c.relabel_change.last()) {
        println!(
            "  {} relabellings logged; mean change of the labels {:.4} at step {}, {:.4} at step {}",
            c.relabel_change.len(),
            first.1,
            first.0,
            last.1,
            last.0
        );
    }
    if let (Some(first), Some(last)) = (c.model_loss.first(), c.model_loss.last()) {
        let mean = c.model_loss.iter().map(|(_, l)| l).sum::<f64>() / c.model_loss.len() as f64;
        println!(
            "  the model's loss on the agent's own transitions {:.4} at step {}, {:.4} at step {}, {mean:.4} over the run",
            first.1, first.0, last.1, last.0
        );
    }
    Ok(())
}

/// idm.csv's (step, value) of one column, at the rows that logged it (idm/relabel_change
/// where a window relabelled, idm/loss where the model trained).
fn idm_series(dir: &std::path::Path, column: &str) -> anyhow::Result<Vec<(u64, f64)>> {
    let path = dir.join("idm.csv");
    let text = std::fs::read_to_string(&path).with_context(|| format!("reading {}", path.display()))?;
    let mut lines = text.lines();
    let header: Vec<&str> = lines.next().unwrap_or_default().split(',').collect();
    let col = |name: &str| {
        header.iter().position(|h| *h == name).with_context(|| format!("{} has no {name} column", path.display()))
    };
    let (step, value) = (col("step")?, col(column)?);
    Ok(lines
        .filter_map(|l| {
            let f: Vec<&str> = l.split(',').collect();
            Some((f.get(step)?.parse().ok()?, f.get(value)?.parse().ok()?))
        })
        .collect())
}

fn check(args: &IdmCheckArgs) -> anyhow::Result<Check> {
    let path = args.run.join(checkpoint::FILE);
    if !path.exists() {
        bail!("{} has no {}; is it a run folder?", args.run.display(), checkpoint::FILE);
    }
    // The run's own demos are only needed to rebuild its learner; the model is what is checked.
    let run: serde_json::Value = serde_json::from_str(
        &std::fs::read_to_string(args.run.join("run.json"))
            .with_context(|| format!("{} is not a run folder", args.run.display()))?,
    )?;
    let run_demos = run["demos"].as_str().map(PathBuf::from);
    let (trainer, _) = checkpoint::load(&path, |cfg| {
        if cfg.replay.demos != DemoReplay::Inferred {
            bail!(
                "{} was trained with replay.demos = \"{}\"; idm-check needs an \"inferred\" run",
                args.run.display(),
                cfg.replay.demos
            );
        }
        Ok(crate::train::run_demos(cfg, run_demos.as_deref())?.1)
    })?;
    let idm = trainer.idm.as_ref().context("the checkpoint holds no inverse-dynamics model")?;
    let task = trainer.cfg().task;
    let bytes = std::fs::read(&args.demos).with_context(|| format!("reading demos {}", args.demos.display()))?;
    let set = acssil_core::io::demos::load_demo_set(&bytes, task)
        .with_context(|| format!("demos {}", args.demos.display()))?;
    if set.action.is_none() {
        bail!(
            "{} is state-only: idm-check compares against recorded actions, so it needs a demo file with them",
            args.demos.display()
        );
    }
    // The labels in use: an action-based method's own demo buffer (every demo, never
    // replaced), else the replay's demo slots, of which a full buffer may have replaced some.
    // Each held episode is found in the file by its states, so that only the labels of the
    // file's own demos are compared, each against its own recorded actions.
    let (o, per_labels) = (task.obs_dim(), acssil_core::env::MAX_STEPS * task.act_dim());
    let (held, source): (Vec<(&[f32], &[f32])>, _) = match trainer.learner.inferred_demo_buffer() {
        Some((b, _)) => {
            let held = (0..b.size).map(|e| (b.episode_obs(e), &b.actions[e * per_labels..(e + 1) * per_labels]));
            (held.collect(), "the learner's demo buffer")
        }
        None => {
            let r = &trainer.replay;
            let held = (0..r.size)
                .filter(|&e| r.is_demo(e))
                .map(|e| (r.episode_obs(e), &r.actions[e * per_labels..(e + 1) * per_labels]));
            (held.collect(), "the replay buffer's demo episodes")
        }
    };
    let per_obs = (acssil_core::env::MAX_STEPS + 1) * o;
    let file_episode =
        |states: &[f32]| (0..set.episodes).find(|&i| &set.observation[i * per_obs..(i + 1) * per_obs] == states);
    let mut order = Vec::with_capacity(held.len());
    for (slot, (states, _)) in held.iter().enumerate() {
        let i = file_episode(states).with_context(|| {
            format!(
                "{} holds other demos than the run's (the run's demo episode {slot} is not in it)",
                args.demos.display()
            )
        })?;
        order.push(i);
    }
    let labels: Vec<f32> = held.iter().flat_map(|(_, l)| l.iter().copied()).collect();
    let held_set = set.episodes_at(&order);
    Ok(Check {
        task,
        env_steps: trainer.env_steps,
        model: compare(idm, &set)?,
        in_use: compare_labels(idm, &labels, &held_set)?,
        in_use_source: source,
        demo_episodes_held: held.len(),
        demo_episodes: set.episodes,
        relabel_change: idm_series(&args.run, "idm/relabel_change")?,
        model_loss: idm_series(&args.run, "idm/loss")?,
    })
}
