//! Checkpoints: everything needed to resume exactly (weights, targets, Adam moments,
//! normalisers, every RNG stream, counters, the replay buffer), in one safetensors file
//! written atomically.

use std::path::Path;

use acssil_core::config::Config;
use acssil_core::demos::StateDemos;
use acssil_core::io::write_f32_tensors;
use acssil_core::learn::agent::{Streams, Trainer};
use acssil_core::learn::mlp::{Adam, Mlp};
use acssil_core::learn::norm::Normalizer;
use anyhow::Context;
use safetensors::SafeTensors;
use serde::{Deserialize, Serialize};

pub const FORMAT: &str = "acssil-checkpoint";

#[derive(Serialize, Deserialize)]
struct State {
    env_steps: u64,
    episodes: u64,
    actor_opt_t: u64,
    critic_opt_t: u64,
    obs_norm: Normalizer,
    goal_norm: Normalizer,
    streams: Streams,
    replay_size: usize,
    replay_stored: u64,
    #[serde(default)]
    replay_pinned: usize,
    metrics_rows: usize,
}

fn var_vecs(vars: &[candle_core::Var]) -> anyhow::Result<Vec<Vec<f32>>> {
    Ok(vars.iter().map(|v| v.as_tensor().flatten_all()?.to_vec1::<f32>()).collect::<Result<_, _>>()?)
}

fn net_tensors(prefix: &str, values: Vec<Vec<f32>>, out: &mut Vec<(String, Vec<f32>)>) {
    for (i, v) in values.into_iter().enumerate() {
        out.push((format!("{prefix}.{i}"), v));
    }
}

pub fn save(path: &Path, t: &Trainer, metrics_rows: usize) -> anyhow::Result<()> {
    let a = &t.agent;
    let mut named: Vec<(String, Vec<f32>)> = vec![];
    net_tensors("actor", a.actor.to_vecs()?, &mut named);
    net_tensors("actor_target", a.actor_target.to_vecs()?, &mut named);
    net_tensors("critic", a.critic.to_vecs()?, &mut named);
    net_tensors("critic_target", a.critic_target.to_vecs()?, &mut named);
    net_tensors("actor_opt.m", var_vecs(&a.actor_opt.m)?, &mut named);
    net_tensors("actor_opt.v", var_vecs(&a.actor_opt.v)?, &mut named);
    net_tensors("critic_opt.m", var_vecs(&a.critic_opt.m)?, &mut named);
    net_tensors("critic_opt.v", var_vecs(&a.critic_opt.v)?, &mut named);
    let r = &t.replay;
    for (name, v) in [("replay.obs", &r.obs), ("replay.ag", &r.ag), ("replay.g", &r.g), ("replay.actions", &r.actions)] {
        named.push((name.to_string(), v.clone()));
    }
    let state = State {
        env_steps: t.env_steps,
        episodes: t.episodes,
        actor_opt_t: a.actor_opt.t,
        critic_opt_t: a.critic_opt.t,
        obs_norm: a.obs_norm.clone(),
        goal_norm: a.goal_norm.clone(),
        streams: t.streams.clone(),
        replay_size: r.size,
        replay_stored: r.stored,
        replay_pinned: r.pinned,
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

fn restore_net(st: &SafeTensors<'_>, prefix: &str, net: &Mlp) -> anyhow::Result<()> {
    let values = (0..net.vars().len()).map(|i| read(st, &format!("{prefix}.{i}"))).collect::<anyhow::Result<Vec<_>>>()?;
    net.load_vecs(&values)?;
    Ok(())
}

fn restore_adam(st: &SafeTensors<'_>, prefix: &str, opt: &mut Adam, t: u64) -> anyhow::Result<()> {
    for (i, (m, v)) in opt.m.iter().zip(&opt.v).enumerate() {
        m.set(&candle_core::Tensor::from_vec(read(st, &format!("{prefix}.m.{i}"))?, m.shape(), m.device())?)?;
        v.set(&candle_core::Tensor::from_vec(read(st, &format!("{prefix}.v.{i}"))?, v.shape(), v.device())?)?;
    }
    opt.t = t;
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
    demos: impl FnOnce(&Config) -> anyhow::Result<Option<StateDemos>>,
) -> anyhow::Result<(Trainer, usize)> {
    let bytes = std::fs::read(path).with_context(|| format!("reading checkpoint {}", path.display()))?;
    let (_, meta) = SafeTensors::read_metadata(&bytes).map_err(|e| anyhow::anyhow!("checkpoint {}: {e}", path.display()))?;
    let st = SafeTensors::deserialize(&bytes).map_err(|e| anyhow::anyhow!("checkpoint {}: {e}", path.display()))?;
    let md = meta.metadata().clone().unwrap_or_default();
    if md.get("format").map(String::as_str) != Some(FORMAT) {
        anyhow::bail!("{} is not an acssil checkpoint", path.display());
    }
    let cfg: Config = serde_json::from_str(md.get("config").context("checkpoint without config")?)?;
    let state: State = serde_json::from_str(md.get("state").context("checkpoint without state")?)?;
    let mut t = Trainer::new(&cfg, demos(&cfg)?)?;
    restore_net(&st, "actor", &t.agent.actor)?;
    restore_net(&st, "actor_target", &t.agent.actor_target)?;
    restore_net(&st, "critic", &t.agent.critic)?;
    restore_net(&st, "critic_target", &t.agent.critic_target)?;
    restore_adam(&st, "actor_opt", &mut t.agent.actor_opt, state.actor_opt_t)?;
    restore_adam(&st, "critic_opt", &mut t.agent.critic_opt, state.critic_opt_t)?;
    t.agent.obs_norm = state.obs_norm;
    t.agent.goal_norm = state.goal_norm;
    t.agent.rebuild_matcher();
    t.replay.obs = read(&st, "replay.obs")?;
    t.replay.ag = read(&st, "replay.ag")?;
    t.replay.g = read(&st, "replay.g")?;
    t.replay.actions = read(&st, "replay.actions")?;
    t.replay.size = state.replay_size;
    t.replay.stored = state.replay_stored;
    t.replay.pinned = state.replay_pinned;
    t.streams = state.streams;
    t.env_steps = state.env_steps;
    t.episodes = state.episodes;
    Ok((t, state.metrics_rows))
}
