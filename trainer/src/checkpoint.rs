//! Checkpoints: everything needed to resume exactly (weights, targets, Adam moments,
//! normalisers, every RNG stream, counters, the replay buffer), in one safetensors file
//! written atomically.

use std::path::Path;

use acssil_core::config::Config;
use acssil_core::demos::LearnerDemos;
use acssil_core::env::{GOAL_DIM, MAX_STEPS};
use acssil_core::io::{foreign_format, read_f32, write_f32_tensors};
use acssil_core::learn::idm::IdmState;
use acssil_core::learn::norm::Normalizer;
use acssil_core::learn::trainer::{Streams, Trainer};
use anyhow::{bail, Context};
use safetensors::SafeTensors;
use std::collections::BTreeSet;

use crate::metrics::Window;
use serde::{Deserialize, Serialize};

pub const FORMAT: &str = "acssil-checkpoint";
/// A run folder's checkpoint file, as train, sweep and idm-check look for it.
pub const FILE: &str = "checkpoint.safetensors";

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
    /// An action-based method under `inferred`: whether the model has labelled its demo
    /// buffer yet (the labels are the `learner.inferred_demo_actions` tensor).
    #[serde(default)]
    inferred_demo_actions_written: Option<bool>,
    metrics_rows: usize,
    /// The logging window in progress (absent in checkpoints from before it was kept).
    #[serde(default)]
    window: Window,
}

/// What a checkpoint holds besides the trainer: how many metrics.csv lines it covers, and the
/// logging window in progress (a run stopped between two train rows resumes its averages).
#[derive(Clone, Default, Serialize, Deserialize)]
pub struct Progress {
    pub metrics_rows: usize,
    #[serde(default)]
    pub window: Window,
}

/// The env step a checkpoint was saved at, from its metadata alone (no tensor is checked):
/// where an interrupted run resumes, as `acssil sweep --status` says.
pub fn saved_step(path: &Path) -> anyhow::Result<u64> {
    #[derive(Deserialize)]
    struct Steps {
        env_steps: u64,
    }
    let bytes = std::fs::read(path).with_context(|| format!("reading {}", path.display()))?;
    let md = metadata(&bytes)?;
    let state = md.get("state").context("its metadata has no state")?;
    Ok(serde_json::from_str::<Steps>(state).context("its state does not parse")?.env_steps)
}

/// The file's safetensors metadata: its format, config and state.
fn metadata(bytes: &[u8]) -> anyhow::Result<std::collections::HashMap<String, String>> {
    let (_, meta) = SafeTensors::read_metadata(bytes).map_err(|e| anyhow::anyhow!("not a safetensors file ({e})"))?;
    Ok(meta.metadata().clone().unwrap_or_default())
}

pub fn save(path: &Path, t: &Trainer, progress: &Progress) -> anyhow::Result<()> {
    let a = &t.learner;
    let mut named: Vec<(String, Vec<f32>)> = vec![];
    for (name, var) in t.params() {
        named.push((name, var.as_tensor().flatten_all()?.to_vec1::<f32>()?));
    }
    let r = &t.replay;
    for (name, v) in REPLAY_TENSORS.iter().zip([&r.obs, &r.ag, &r.g, &r.actions]) {
        named.push((name.to_string(), v.clone()));
    }
    if let Some((actions, _)) = a.inferred_demo_actions() {
        named.push((INFERRED_DEMO_ACTIONS.to_string(), actions.to_vec()));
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
        inferred_demo_actions_written: a.inferred_demo_actions().map(|(_, written)| written),
        metrics_rows: progress.metrics_rows,
        window: progress.window.clone(),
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

/// An action-based method's demo actions under `inferred` (the model's last labels).
const INFERRED_DEMO_ACTIONS: &str = "learner.inferred_demo_actions";

/// The replay buffer's arrays, stored beside the learner's parameters.
const REPLAY_TENSORS: [&str; 4] = ["replay.obs", "replay.ag", "replay.g", "replay.actions"];

/// The file's tensors not yet taken: each is read (and checked) once, through core's reader,
/// and any left over at the end is refused.
struct Tensors<'a> {
    st: &'a SafeTensors<'a>,
    left: BTreeSet<String>,
}

impl<'a> Tensors<'a> {
    fn new(st: &'a SafeTensors<'a>) -> Tensors<'a> {
        Tensors { st, left: st.names().into_iter().map(str::to_string).collect() }
    }

    /// `name`'s values, refused when missing, not a flat F32 array of `len` values, or not
    /// finite; `what` says what it should hold.
    fn take(&mut self, name: &str, len: usize, what: &str) -> anyhow::Result<Vec<f32>> {
        if !self.left.remove(name) {
            bail!("tensor {name} is missing ({what})");
        }
        read_f32(self.st, name, &[len]).map_err(|e| anyhow::anyhow!("{e} ({what})"))
    }
}

/// Overwrites every named parameter of the learner from the checkpoint, refusing a tensor
/// that is missing or of another size than the learner's (a checkpoint of another shape).
fn restore_params(tensors: &mut Tensors<'_>, t: &Trainer) -> anyhow::Result<()> {
    for (name, var) in t.params() {
        let what = format!("this run's {name} of shape {:?}", var.dims());
        let values = tensors.take(&name, var.elem_count(), &what)?;
        var.set(&candle_core::Tensor::from_vec(values, var.shape(), var.device())?)?;
    }
    Ok(())
}

/// Loads a checkpoint; `demos` supplies the demo states for the stored config. Every tensor
/// (dtype, shape, values) and every counter is checked against what the stored config implies
/// before the trainer is handed back.
pub fn load(
    path: &Path,
    demos: impl FnOnce(&Config) -> anyhow::Result<LearnerDemos>,
) -> anyhow::Result<(Trainer, Progress)> {
    let bytes = std::fs::read(path).with_context(|| format!("reading checkpoint {}", path.display()))?;
    from_bytes(&bytes, demos).with_context(|| format!("checkpoint {} refused", path.display()))
}

/// `load` of the file's bytes (the fuzz harness calls it directly).
pub fn from_bytes(
    bytes: &[u8],
    demos: impl FnOnce(&Config) -> anyhow::Result<LearnerDemos>,
) -> anyhow::Result<(Trainer, Progress)> {
    if bytes.is_empty() {
        bail!("the file is empty: it was cut off before anything was written");
    }
    let st = SafeTensors::deserialize(bytes)
        .map_err(|e| anyhow::anyhow!("not a safetensors file ({e}): it is cut off or corrupt"))?;
    let md = metadata(bytes)?;
    if md.get("format").map(String::as_str) != Some(FORMAT) {
        bail!("not an acssil checkpoint: {}", foreign_format(FORMAT, md.get("format").map(String::as_str)));
    }
    let cfg: Config = serde_json::from_str(md.get("config").context("its metadata has no config")?)
        .context("its config does not parse")?;
    cfg.check().map_err(|e| anyhow::anyhow!("its config is refused: {e}"))?;
    let state: State = serde_json::from_str(md.get("state").context("its metadata has no state")?)
        .context("its state does not parse")?;
    let mut tensors = Tensors::new(&st);
    let (o, a) = (cfg.task.obs_dim(), cfg.task.act_dim());
    if state.env_steps != state.episodes.saturating_mul(MAX_STEPS as u64) || state.metrics_rows == 0 {
        bail!(
            "its counters disagree: {} env steps in {} episodes, {} metrics.csv lines",
            state.env_steps,
            state.episodes,
            state.metrics_rows
        );
    }
    state.obs_norm.check(o, "obs_norm").map_err(anyhow::Error::msg)?;
    state.goal_norm.check(GOAL_DIM, "goal_norm").map_err(anyhow::Error::msg)?;
    if let Some(idm) = &state.idm {
        idm.delta_norm.check(o, "idm.delta_norm").map_err(anyhow::Error::msg)?;
    }
    // The buffer's sizes are checked before the learner (and its demos) are built.
    let n = state.replay_size;
    if n > cfg.replay.capacity / MAX_STEPS {
        bail!("it holds {n} replay episodes; its config's buffer has {} slots", cfg.replay.capacity / MAX_STEPS);
    }
    let replay_lens =
        [n * (MAX_STEPS + 1) * o, n * (MAX_STEPS + 1) * GOAL_DIM, n * MAX_STEPS * GOAL_DIM, n * MAX_STEPS * a];
    let what = format!("{n} replay episodes of {}", cfg.task);
    let mut replay_values = vec![];
    for (name, len) in REPLAY_TENSORS.iter().zip(replay_lens) {
        replay_values.push(tensors.take(name, len, &what)?);
    }
    let mut t = Trainer::new(&cfg, demos(&cfg)?)?;
    restore_params(&mut tensors, &t)?;
    if let Some((fresh, _)) = t.learner.inferred_demo_actions() {
        let len = fresh.len();
        let actions = tensors.take(INFERRED_DEMO_ACTIONS, len, "the inferred demo actions")?;
        let written = state
            .inferred_demo_actions_written
            .context("its state does not say whether the inferred demo actions are written")?;
        t.learner.restore_inferred_demo_actions(actions, written)?;
    }
    if let Some(extra) = tensors.left.first() {
        bail!("it holds tensor {extra}, which a {} run of this config does not have", cfg.method);
    }
    let mut steps = state.optimizer_steps;
    if steps.is_empty() {
        steps = [("actor_opt", state.actor_opt_t), ("critic_opt", state.critic_opt_t)]
            .into_iter()
            .filter_map(|(n, t)| Some((n.to_string(), t?)))
            .collect();
    }
    t.learner.set_optimizer_steps(&steps)?;
    t.learner.set_normalizers(state.obs_norm, state.goal_norm);
    let [obs, ag, g, actions]: [Vec<f32>; 4] = replay_values.try_into().expect("four replay tensors");
    (t.replay.obs, t.replay.ag, t.replay.g, t.replay.actions) = (obs, ag, g, actions);
    t.replay.size = n;
    t.replay.stored = state.replay_stored;
    t.replay.pinned = state.replay_pinned;
    t.replay.demo = state.replay_demo_slots;
    t.replay.check().map_err(anyhow::Error::msg)?;
    match (&mut t.idm, state.idm) {
        (Some(idm), Some(s)) => idm.set_state(s),
        (None, None) => {}
        _ => bail!("its inverse-dynamics state does not match its replay.demos"),
    }
    t.streams = state.streams;
    t.env_steps = state.env_steps;
    t.episodes = state.episodes;
    Ok((t, Progress { metrics_rows: state.metrics_rows, window: state.window }))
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
        save(&path, &saved, &Progress { metrics_rows: 1, ..Default::default() }).unwrap();
        let bytes = std::fs::read(&path).unwrap();
        std::fs::remove_file(&path).unwrap();
        let st = SafeTensors::deserialize(&bytes).unwrap();
        let same = base_ac(16);
        let actor = &same.learner.as_ddpg().unwrap().actor;
        actor.layers[0].0.set(&actor.layers[0].0.zeros_like().unwrap()).unwrap();
        restore_params(&mut Tensors::new(&st), &same).unwrap();
        assert_eq!(same.learner.actor_vecs().unwrap(), saved.learner.actor_vecs().unwrap());
        let err = restore_params(&mut Tensors::new(&st), &base_ac(32)).unwrap_err().to_string();
        assert!(err.contains("tensor 'actor.0' has shape [352], expected [704]") && err.contains("[32, 22]"), "{err}");
        let (back, _) = from_bytes(&bytes, |_| Ok(LearnerDemos::None)).unwrap();
        assert_eq!(back.learner.actor_vecs().unwrap(), saved.learner.actor_vecs().unwrap());
    }
}
