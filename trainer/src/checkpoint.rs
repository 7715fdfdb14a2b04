//! Checkpoints: everything needed to resume exactly (weights, targets, Adam moments,
//! normalisers, every RNG stream, counters, the replay buffer), in one safetensors file
//! written atomically.

use std::path::Path;

use acssil_core::config::Config;
use acssil_core::demos::LearnerDemos;
use acssil_core::io::write_f32_tensors;
use acssil_core::learn::idm::IdmState;
use acssil_core::learn::norm::Normalizer;
use acssil_core::learn::trainer::{Streams, Trainer};
use anyhow::Context;
use safetensors::SafeTensors;
use serde::{Deserialize, Serialize};

pub const FORMAT: &str = "acssil-checkpoint";

#[derive(Serialize, Deserialize)]
struct State {
    env_steps: u64,
    episodes: u64,
    /// Step count of every optimiser by name.
    #[serde(default)]
    optimizer_steps: Vec<(String, u64)>,
    /// Checkpoints written before `optimizer_steps` (DDPG backbone only).
    #[serde(default, skip_serializing)]
    actor_opt_t: Option<u64>,
    #[serde(default, skip_serializing)]
    critic_opt_t: Option<u64>,
    obs_norm: Normalizer,
    goal_norm: Normalizer,
    streams: Streams,
    replay_size: usize,
    replay_stored: u64,
    #[serde(default)]
    replay_pinned: usize,
    /// Which slots hold demo episodes.
    #[serde(default)]
    replay_demo_slots: Vec<bool>,
    /// The inverse-dynamics model's normaliser, stream and step count (`inferred` runs).
    #[serde(default)]
    idm: Option<IdmState>,
    metrics_rows: usize,
}

pub fn save(path: &Path, t: &Trainer, metrics_rows: usize) -> anyhow::Result<()> {
    let a = &t.learner;
    let mut named: Vec<(String, Vec<f32>)> = vec![];
    for (name, var) in t.params() {
        named.push((name, var.as_tensor().flatten_all()?.to_vec1::<f32>()?));
    }
    let r = &t.replay;
    for (name, v) in [("replay.obs", &r.obs), ("replay.ag", &r.ag), ("replay.g", &r.g), ("replay.actions", &r.actions)]
    {
        named.push((name.to_string(), v.clone()));
    }
    let state = State {
        env_steps: t.env_steps,
        episodes: t.episodes,
        optimizer_steps: a.optimizer_steps().into_iter().map(|(n, t)| (n.to_string(), t)).collect(),
        actor_opt_t: None,
        critic_opt_t: None,
        obs_norm: a.normalizers().0.clone(),
        goal_norm: a.normalizers().1.clone(),
        streams: t.streams.clone(),
        replay_size: r.size,
        replay_stored: r.stored,
        replay_pinned: r.pinned,
        replay_demo_slots: r.demo.clone(),
        idm: t.idm.as_ref().map(|m| m.state()),
        metrics_rows,
    };
    let tensors: Vec<(&str, Vec<usize>, &[f32])> =
        named.iter().map(|(n, v)| (n.as_str(), vec![v.len()], v.as_slice())).collect();
    let meta = [
        ("format", FORMAT.to_string()),
        ("config", serde_json::to_string(t.cfg())?),
        ("state", serde_json::to_string(&state)?),
    ];
    let bytes = write_f32_tensors(&tensors, &meta)?;
    crate::write_atomically(path, &bytes)
}

/// Overwrites every named parameter of the learner from the checkpoint, refusing a tensor
/// that is missing or of another size than the learner's (a checkpoint of another shape).
fn restore_params(st: &SafeTensors<'_>, t: &Trainer) -> anyhow::Result<()> {
    for (name, var) in t.params() {
        let values = read(st, &name)?;
        if values.len() != var.elem_count() {
            anyhow::bail!(
                "checkpoint tensor {name} holds {} values; this run's {name} has shape {:?} ({} values)",
                values.len(),
                var.dims(),
                var.elem_count()
            );
        }
        var.set(&candle_core::Tensor::from_vec(values, var.shape(), var.device())?)?;
    }
    Ok(())
}

fn read(st: &SafeTensors<'_>, name: &str) -> anyhow::Result<Vec<f32>> {
    let view = st.tensor(name).with_context(|| format!("checkpoint tensor {name} missing"))?;
    Ok(view.data().chunks_exact(4).map(|c| f32::from_le_bytes(c.try_into().expect("4 bytes"))).collect())
}

/// Loads a checkpoint; `demos` supplies the demo states for the stored config.
/// Returns the trainer and the number of metrics.csv lines the checkpoint covers.
pub fn load(
    path: &Path,
    demos: impl FnOnce(&Config) -> anyhow::Result<LearnerDemos>,
) -> anyhow::Result<(Trainer, usize)> {
    let bytes = std::fs::read(path).with_context(|| format!("reading checkpoint {}", path.display()))?;
    let (_, meta) =
        SafeTensors::read_metadata(&bytes).map_err(|e| anyhow::anyhow!("checkpoint {}: {e}", path.display()))?;
    let st = SafeTensors::deserialize(&bytes).map_err(|e| anyhow::anyhow!("checkpoint {}: {e}", path.display()))?;
    let md = meta.metadata().clone().unwrap_or_default();
    if md.get("format").map(String::as_str) != Some(FORMAT) {
        anyhow::bail!("{} is not an acssil checkpoint", path.display());
    }
    let cfg: Config = serde_json::from_str(md.get("config").context("checkpoint without config")?)?;
    let state: State = serde_json::from_str(md.get("state").context("checkpoint without state")?)?;
    let mut t = Trainer::new(&cfg, demos(&cfg)?)?;
    restore_params(&st, &t)?;
    let mut steps = state.optimizer_steps;
    if steps.is_empty() {
        steps = [("actor_opt", state.actor_opt_t), ("critic_opt", state.critic_opt_t)]
            .into_iter()
            .filter_map(|(n, t)| Some((n.to_string(), t?)))
            .collect();
    }
    t.learner.set_optimizer_steps(&steps)?;
    t.learner.set_normalizers(state.obs_norm, state.goal_norm);
    t.replay.obs = read(&st, "replay.obs")?;
    t.replay.ag = read(&st, "replay.ag")?;
    t.replay.g = read(&st, "replay.g")?;
    t.replay.actions = read(&st, "replay.actions")?;
    t.replay.size = state.replay_size;
    t.replay.stored = state.replay_stored;
    t.replay.pinned = state.replay_pinned;
    t.replay.demo = state.replay_demo_slots;
    match (&mut t.idm, state.idm) {
        (Some(idm), Some(s)) => idm.set_state(s),
        (None, None) => {}
        _ => anyhow::bail!("checkpoint {}: its inverse-dynamics state does not match its replay.demos", path.display()),
    }
    t.streams = state.streams;
    t.env_steps = state.env_steps;
    t.episodes = state.episodes;
    Ok((t, state.metrics_rows))
}

#[cfg(test)]
mod tests {
    use super::*;
    use acssil_core::config::Method;

    fn base_ac(hidden: usize) -> Trainer {
        let mut cfg = Config { method: Method::BaseAc, ..Default::default() };
        cfg.ddpg.hidden = hidden;
        Trainer::new(&cfg, LearnerDemos::None).unwrap()
    }

    /// Parameters come back by name, and a tensor of another size is refused by name
    /// rather than read into the wrong shape.
    #[test]
    fn params_restore_by_name_and_refuse_another_shape() {
        let path = std::env::temp_dir().join(format!("acssil-ckpt-{}.safetensors", std::process::id()));
        let saved = base_ac(16);
        save(&path, &saved, 0).unwrap();
        let bytes = std::fs::read(&path).unwrap();
        let st = SafeTensors::deserialize(&bytes).unwrap();
        let same = base_ac(16);
        let actor = &same.learner.as_ddpg().unwrap().actor;
        actor.layers[0].0.set(&actor.layers[0].0.zeros_like().unwrap()).unwrap();
        restore_params(&st, &same).unwrap();
        assert_eq!(same.learner.actor_vecs().unwrap(), saved.learner.actor_vecs().unwrap());
        let err = restore_params(&st, &base_ac(32)).unwrap_err().to_string();
        assert!(err.contains("checkpoint tensor actor.0 holds 352 values") && err.contains("[32, 22]"), "{err}");
        std::fs::remove_file(&path).unwrap();
    }
}
