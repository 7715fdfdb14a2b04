//! `acssil idm-check`: how the inverse-dynamics model of an `inferred` run labels a demo
//! file's transitions, against the actions the file recorded. A diagnostic outside training:
//! training itself opens demo files through the state-only type and never reads an action.

use std::path::PathBuf;

use acssil_core::config::DemoReplay;
use acssil_core::learn::idm::{compare, jaw_dims, IdmReport};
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

pub fn run(args: IdmCheckArgs) -> anyhow::Result<()> {
    let (task, steps, r) = check(&args)?;
    if args.json {
        println!("{}", serde_json::json!({ "task": task.name(), "env_steps": steps, "report": r }));
        return Ok(());
    }
    println!("{task}, inverse-dynamics model at env step {steps}, {} demo transitions", r.transitions);
    let jaws = jaw_dims(task);
    for (i, (mae, rmse)) in r.mae.iter().zip(&r.rmse).enumerate() {
        let what = if jaws.contains(&i) { " (jaw: against the recorded sign)" } else { "" };
        println!("  action {i}: mean abs error {mae:.4}, rmse {rmse:.4}{what}");
    }
    println!(
        "  jaw sign right: {:.4} of all steps, {:.4} of the {} steps where the recorded jaw changes sign",
        r.jaw_sign_right, r.jaw_sign_right_at_changes, r.jaw_changes
    );
    Ok(())
}

fn check(args: &IdmCheckArgs) -> anyhow::Result<(acssil_core::env::Task, u64, IdmReport)> {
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
    Ok((task, trainer.env_steps, compare(idm, &set)?))
}
