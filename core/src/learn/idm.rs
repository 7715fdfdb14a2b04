//! The inverse-dynamics model of `replay.demos = "inferred"` (`../shared/spec/ac-ssil.md`,
//! "How demos enter training"): f(o_t, o_t+1) -> a_t, trained by regression on the agent's
//! own replayed transitions, then used to label the demo episodes, which carry states only.
//!
//! Inputs are what an action can change: the step's change norm_Δ(o_t+1 - o_t) of every
//! observation value (with its own normaliser: a step's motion is a small fraction of the
//! spread of positions) and each jaw's reading before and after, scaled so that fully open is
//! 1 and closed -1. The absolute positions are left out: the arms are kinematic, so the same
//! action moves the wrist by the same amount anywhere (measured on the shipped NeedlePick
//! demos: Δwrist = 0.05 a to 1e-4), and with them in its input the model fitted the states the
//! agent had visited and missed the demos' (a NeedlePick run at 10K steps: mean errors of
//! 0.15-0.30 on the motion and 64% of jaw signs on the demo transitions, where its own
//! batches read 99.9%). The output is tanh'd into the action box. A jaw's effect is its sign alone (it closes below 0, `env::gripper`), so the
//! jaw targets are sign(a) in {-1, 1} (with 0 opening, as the scene reads it): its magnitude
//! cannot be recovered from states, and regressing it would pull labels towards 0, where the
//! sign is least certain.

use candle_core::{Device, Tensor, Var};
use glam::Vec3;
use serde::{Deserialize, Serialize};

use crate::config::IdmConfig;
use crate::demos::DemoSet;
use crate::env::gripper::{jaw_closes, JAW_OPEN};
use crate::env::{Task, MAX_STEPS};
use crate::learn::error::{finite, LearnError, Result};
use crate::learn::kernels::Kernels;
use crate::learn::mlp::{add_named, Adam, Mlp};
use crate::learn::norm::{normalize_into, Normalizer};
use crate::learn::replay::{Episode, Replay};
use crate::seed::{stream, Rng32, Stream};

const T: usize = MAX_STEPS;

/// Index of each arm's jaw in the action (5 values per arm: dx, dy, dz, dθ, jaw).
pub fn jaw_dims(task: Task) -> Vec<usize> {
    (0..task.arms()).map(|arm| 5 * arm + 4).collect()
}

/// What one regression step measured.
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct IdmStats {
    /// Mean squared error of tanh(f) against the targets over the batch.
    pub loss: f32,
    /// Fraction of the batch's jaw outputs with the target's sign.
    pub jaw_sign_agreement: f32,
}

/// Where each arm's reading `psm<i>.<value>` sits in the observation
/// (`Task::observation_layout`): `jaw`, or `x` (its wrist's .y and .z follow it).
fn arm_readings(task: Task, value: &str) -> Vec<usize> {
    let layout = task.observation_layout();
    (1..=task.arms())
        .map(|arm| {
            let name = format!("psm{arm}.{value}");
            layout.iter().position(|n| *n == name).unwrap_or_else(|| panic!("every arm reads {name}"))
        })
        .collect()
}

/// A wrist this close to a face of its reach box is on it (the scene's lerp to a clamped
/// target lands within an ulp or two).
const ON_FACE: f32 = 1e-5;

/// A jaw reading scaled to [-1, 1]: closed -1, fully open 1.
fn scaled_jaw(reading: f32) -> f32 {
    reading / JAW_OPEN * 2.0 - 1.0
}

/// What a checkpoint holds besides the named tensors.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct IdmState {
    pub delta_norm: Normalizer,
    pub rng: Rng32,
    pub opt_steps: u64,
}

pub struct InverseDynamics {
    task: Task,
    cfg: IdmConfig,
    device: Device,
    pub net: Mlp,
    pub opt: Adam,
    pub delta_norm: Normalizer,
    jaws: Vec<usize>,
    /// Per arm, where psm<i>.x sits in the observation and the box its wrist is held in.
    wrists: Vec<(usize, (Vec3, Vec3))>,
    /// Its own stream: initial weights, then minibatches.
    pub rng: Rng32,
}

impl InverseDynamics {
    pub fn new(task: Task, cfg: &IdmConfig, seed: u64, kernels: Kernels) -> Result<InverseDynamics> {
        if cfg.hidden == 0 || cfg.batch_size == 0 || cfg.relabel_every_episodes == 0 {
            return Err(LearnError::Config(
                "idm.hidden, idm.batch_size and idm.relabel_every_episodes must be at least 1".into(),
            ));
        }
        let (o, a) = (task.obs_dim(), task.act_dim());
        let mut sizes = vec![o + 2 * task.arms()];
        sizes.extend(std::iter::repeat_n(cfg.hidden, cfg.hidden_layers));
        sizes.push(a);
        let device = Device::Cpu;
        let mut rng = stream(seed, Stream::Idm);
        let net = Mlp::new(&sizes, kernels, &mut rng, &device)?;
        Ok(InverseDynamics {
            task,
            cfg: cfg.clone(),
            opt: Adam::new(net.vars(), cfg.lr)?,
            net,
            delta_norm: Normalizer::new(o),
            jaws: arm_readings(task, "jaw"),
            wrists: arm_readings(task, "x").into_iter().zip(task.wrist_reach()).collect(),
            rng,
            device,
        })
    }

    /// Adds an agent episode's 50 step changes to the normaliser.
    pub fn observe(&mut self, ep: &Episode) {
        let o = self.task.obs_dim();
        let deltas: Vec<f32> =
            ep.obs.windows(2 * o).step_by(o).flat_map(|w| (0..o).map(move |i| w[o + i] - w[i])).collect();
        self.delta_norm.update(&deltas);
    }

    /// Network input width: the O step changes and two readings per jaw.
    fn input_dim(&self) -> usize {
        self.task.obs_dim() + 2 * self.jaws.len()
    }

    /// Network rows [norm_Δ(o' - o), per jaw: scaled o_jaw, scaled o'_jaw] for row-aligned
    /// batches of o and o'.
    pub fn inputs(&self, obs: &[f32], obs_next: &[f32]) -> Vec<f32> {
        let o = self.task.obs_dim();
        let (dm, ds) = self.delta_norm.stats_f32();
        let mut x = Vec::with_capacity(obs.len() / o * self.input_dim());
        let mut delta = vec![0.0; o];
        for (s, s2) in obs.chunks_exact(o).zip(obs_next.chunks_exact(o)) {
            delta.iter_mut().zip(s.iter().zip(s2)).for_each(|(d, (a, b))| *d = b - a);
            normalize_into(&delta, &dm, &ds, &mut x);
            for &j in &self.jaws {
                x.extend([scaled_jaw(s[j]), scaled_jaw(s2[j])]);
            }
        }
        x
    }

    /// The regression targets of recorded agent actions: the jaws' signs, the rest as they are.
    pub fn targets(&self, actions: &[f32]) -> Vec<f32> {
        let a = self.task.act_dim();
        let jaws = jaw_dims(self.task);
        actions.iter().enumerate().map(|(i, &v)| if jaws.contains(&(i % a)) { jaw_sign(v) } else { v }).collect()
    }

    /// Per (row, action value) of row-aligned batches of o' and actions: 0 where the action's
    /// motion in one axis pushed past the face of the reach box its wrist ended on (the states
    /// show only part of that motion), else 1. Jaws and rotations are always 1.
    pub fn readable(&self, obs_next: &[f32], actions: &[f32]) -> Vec<f32> {
        let (o, a) = (self.task.obs_dim(), self.task.act_dim());
        let mut kept = vec![1.0; actions.len()];
        for ((s2, act), row) in obs_next.chunks_exact(o).zip(actions.chunks_exact(a)).zip(kept.chunks_exact_mut(a)) {
            for (arm, &(x, (lo, hi))) in self.wrists.iter().enumerate() {
                for axis in 0..3 {
                    let (at, push) = (s2[x + axis], act[5 * arm + axis]);
                    let clamped = (push < 0.0 && at <= lo[axis] + ON_FACE) || (push > 0.0 && at >= hi[axis] - ON_FACE);
                    if clamped {
                        row[5 * arm + axis] = 0.0;
                    }
                }
            }
        }
        kept
    }

    /// tanh(f(o, o')) for row-aligned batches, flat [N, A].
    pub fn predict(&self, obs: &[f32], obs_next: &[f32]) -> Result<Vec<f32>> {
        let n = obs.len() / self.task.obs_dim();
        let x = Tensor::from_vec(self.inputs(obs, obs_next), (n, self.input_dim()), &self.device)?;
        Ok(self.net.forward(&x)?.tanh()?.flatten_all()?.to_vec1()?)
    }

    /// One regression step on a minibatch of the agent's own transitions (never a demo slot).
    /// None while the buffer holds no agent episode.
    pub fn train_step(&mut self, replay: &Replay, env_step: u64) -> Result<Option<IdmStats>> {
        let slots = replay.agent_slots();
        if slots.is_empty() {
            return Ok(None);
        }
        let (o, a, n) = (self.task.obs_dim(), self.task.act_dim(), self.cfg.batch_size);
        let (mut obs, mut next, mut actions) =
            (Vec::with_capacity(n * o), Vec::with_capacity(n * o), Vec::with_capacity(n * a));
        for _ in 0..n {
            let e = slots[self.rng.below(slots.len() as u32) as usize];
            let t = self.rng.below(T as u32) as usize;
            let ep = replay.episode_obs(e);
            obs.extend_from_slice(&ep[t * o..(t + 1) * o]);
            next.extend_from_slice(&ep[(t + 1) * o..(t + 2) * o]);
            actions.extend_from_slice(&replay.actions[(e * T + t) * a..(e * T + t + 1) * a]);
        }
        let target_rows = self.targets(&actions);
        let x = Tensor::from_vec(self.inputs(&obs, &next), (n, self.input_dim()), &self.device)?;
        let target = Tensor::from_slice(&target_rows, (n, a), &self.device)?;
        let out = self.net.forward(&x)?.tanh()?;
        let squared = (&out - &target)?.sqr()?;
        let loss = if self.cfg.mask_clamped {
            let kept = self.readable(&next, &actions);
            let count = kept.iter().sum::<f32>().max(1.0);
            (squared * Tensor::from_vec(kept, (n, a), &self.device)?)?.sum_all()?.affine(1.0 / count as f64, 0.0)?
        } else {
            squared.mean_all()?
        };
        let value = finite("inverse-dynamics loss", loss.to_scalar::<f32>()?, env_step)?;
        self.opt.step(&loss.backward()?)?;
        let predicted: Vec<f32> = out.flatten_all()?.to_vec1()?;
        Ok(Some(IdmStats { loss: value, jaw_sign_agreement: jaw_agreement(self.task, &predicted, &target_rows) }))
    }

    /// Writes f's actions into every demo slot of `replay`; returns how many were labelled
    /// and the mean absolute change of their actions.
    pub fn label_demos(&self, replay: &mut Replay) -> Result<(usize, f32)> {
        let slots: Vec<usize> = (0..replay.size).filter(|&e| replay.is_demo(e)).collect();
        self.label_slots(replay, &slots)
    }

    /// Labels every episode of `buffer` (an action-based learner's demo buffer, all demos).
    pub fn label_all(&self, buffer: &mut Replay) -> Result<(usize, f32)> {
        let slots: Vec<usize> = (0..buffer.size).collect();
        self.label_slots(buffer, &slots)
    }

    /// Writes the model's labels into the actions of `slots`; returns how many episodes and
    /// the mean absolute change of their actions.
    fn label_slots(&self, replay: &mut Replay, slots: &[usize]) -> Result<(usize, f32)> {
        let o = self.task.obs_dim();
        if slots.is_empty() {
            return Ok((0, 0.0));
        }
        let (mut obs, mut next) = (Vec::with_capacity(slots.len() * T * o), Vec::with_capacity(slots.len() * T * o));
        for &e in slots {
            push_transitions(replay.episode_obs(e), o, &mut obs, &mut next);
        }
        let labels = self.predict(&obs, &next)?;
        let per_episode = T * self.task.act_dim();
        let mut change = 0.0f64;
        for (&e, label) in slots.iter().zip(labels.chunks_exact(per_episode)) {
            let old = &replay.actions[e * per_episode..(e + 1) * per_episode];
            change += old.iter().zip(label).map(|(a, b)| (a - b).abs() as f64).sum::<f64>();
            replay.set_episode_actions(e, label);
        }
        Ok((slots.len(), (change / labels.len() as f64) as f32))
    }

    /// Parameters and Adam moments by name (what a checkpoint stores).
    pub fn params(&self) -> Vec<(String, Var)> {
        let mut named = vec![];
        add_named(&mut named, "idm", self.net.vars());
        add_named(&mut named, "idm_opt.m", self.opt.m.clone());
        add_named(&mut named, "idm_opt.v", self.opt.v.clone());
        named
    }

    pub fn state(&self) -> IdmState {
        IdmState { delta_norm: self.delta_norm.clone(), rng: self.rng.clone(), opt_steps: self.opt.t }
    }

    pub fn set_state(&mut self, s: IdmState) {
        (self.delta_norm, self.rng, self.opt.t) = (s.delta_norm, s.rng, s.opt_steps);
    }
}

/// +1 where the jaw action opens the jaw, -1 where it closes it (the scene's rule).
fn jaw_sign(v: f32) -> f32 {
    if jaw_closes(v) {
        -1.0
    } else {
        1.0
    }
}

/// Appends the 50 transitions (o_t, o_t+1) of one episode's 51 observations.
fn push_transitions(episode_obs: &[f32], o: usize, obs: &mut Vec<f32>, next: &mut Vec<f32>) {
    obs.extend_from_slice(&episode_obs[..T * o]);
    next.extend_from_slice(&episode_obs[o..]);
}

/// Fraction of jaw entries of flat [N, A] `predicted` with the sign of `reference`'s.
fn jaw_agreement(task: Task, predicted: &[f32], reference: &[f32]) -> f32 {
    let a = task.act_dim();
    let jaws = jaw_dims(task);
    let (mut same, mut all) = (0usize, 0usize);
    for (p, r) in predicted.chunks_exact(a).zip(reference.chunks_exact(a)) {
        for &j in &jaws {
            same += (jaw_sign(p[j]) == jaw_sign(r[j])) as usize;
            all += 1;
        }
    }
    same as f32 / all.max(1) as f32
}

/// How f's actions on a demo file's transitions compare with the file's recorded actions
/// (`acssil idm-check`; training never calls this, nor reads the actions).
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct IdmReport {
    pub transitions: usize,
    /// Per action dimension: mean absolute error against the recorded action (jaws: against
    /// its sign, the target f learns).
    pub mae: Vec<f32>,
    pub rmse: Vec<f32>,
    /// Fraction of jaw actions with the recorded sign, over all steps and over the steps
    /// where the recorded jaw changes sign from the step before.
    pub jaw_sign_right: f32,
    pub jaw_sign_right_at_changes: f32,
    pub jaw_changes: usize,
    /// Mean absolute error over the motion (non-jaw) dimensions in each `PHASE_STEPS`-step
    /// phase of the episode (steps 0-9, 10-19, ...): where in the task the labels are off
    /// (a hand-over, say), which the whole-episode means hide.
    pub motion_mae_by_phase: Vec<f32>,
}

/// Steps per phase of `IdmReport::motion_mae_by_phase` (five phases of a 50-step episode).
pub const PHASE_STEPS: usize = 10;

pub fn compare(idm: &InverseDynamics, set: &DemoSet) -> Result<IdmReport> {
    let task = idm.task;
    if set.task != task {
        return Err(LearnError::DemoTask { expected: task, found: set.task });
    }
    let o = task.obs_dim();
    let (mut obs, mut next) = (vec![], vec![]);
    for e in 0..set.episodes {
        push_transitions(&set.observation[e * (T + 1) * o..(e + 1) * (T + 1) * o], o, &mut obs, &mut next);
    }
    let predicted = idm.predict(&obs, &next)?;
    compare_labels(idm, &predicted, set)
}

/// `compare` for labels already written (the ones a learner trained on): `labels` holds the
/// first `labels.len() / (T·A)` episodes of `set`, in the model's action space.
pub fn compare_labels(idm: &InverseDynamics, labels: &[f32], set: &DemoSet) -> Result<IdmReport> {
    let task = idm.task;
    let a = task.act_dim();
    let episodes = labels.len() / (T * a);
    if set.task != task {
        return Err(LearnError::DemoTask { expected: task, found: set.task });
    }
    if labels.len() != episodes * T * a || episodes > set.episodes {
        return Err(LearnError::Config(format!(
            "{} labels are not whole episodes of the {} in the demo file",
            labels.len(),
            set.episodes
        )));
    }
    let recorded = set.action.as_ref().ok_or(LearnError::DemoActionsMissing)?;
    let recorded = &recorded[..episodes * T * a];
    let predicted = labels;
    let target = idm.targets(recorded);
    let n = episodes * T;
    let (mut abs, mut sq) = (vec![0.0f64; a], vec![0.0f64; a]);
    for (p, r) in predicted.chunks_exact(a).zip(target.chunks_exact(a)) {
        for i in 0..a {
            let d = (p[i] - r[i]) as f64;
            abs[i] += d.abs();
            sq[i] += d * d;
        }
    }
    let (mut at_changes, mut changes) = (0usize, 0usize);
    let jaws = jaw_dims(task);
    for e in 0..episodes {
        for t in 1..T {
            for &j in &jaws {
                let (now, before) = (recorded[(e * T + t) * a + j], recorded[(e * T + t - 1) * a + j]);
                if jaw_sign(now) != jaw_sign(before) {
                    changes += 1;
                    at_changes += (jaw_sign(predicted[(e * T + t) * a + j]) == jaw_sign(now)) as usize;
                }
            }
        }
    }
    let phases = T.div_ceil(PHASE_STEPS);
    let (mut phase_abs, mut phase_n) = (vec![0.0f64; phases], vec![0usize; phases]);
    for (row, (p, r)) in predicted.chunks_exact(a).zip(target.chunks_exact(a)).enumerate() {
        let phase = (row % T) / PHASE_STEPS;
        for i in (0..a).filter(|i| !jaws.contains(i)) {
            phase_abs[phase] += (p[i] - r[i]).abs() as f64;
            phase_n[phase] += 1;
        }
    }
    Ok(IdmReport {
        motion_mae_by_phase: phase_abs.iter().zip(&phase_n).map(|(s, &k)| (s / k.max(1) as f64) as f32).collect(),
        transitions: n,
        mae: abs.iter().map(|s| (s / n.max(1) as f64) as f32).collect(),
        rmse: sq.iter().map(|s| (s / n.max(1) as f64).sqrt() as f32).collect(),
        jaw_sign_right: jaw_agreement(task, predicted, &target),
        jaw_sign_right_at_changes: at_changes as f32 / changes.max(1) as f32,
        jaw_changes: changes,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    fn small() -> IdmConfig {
        IdmConfig { hidden: 64, batch_size: 128, ..IdmConfig::default() }
    }

    /// A toy world on NeedlePick's dimensions: the wrist (dims 0-2) moves by 0.01 a, the
    /// rotation (dim 5) by 0.1 a_θ, the jaw (dim 6) is fully open where a_jaw >= 0 else closed;
    /// the rest of the observation drifts on its own. Actions uniform in the box, as the seed phase's.
    fn toy_episode(rng: &mut Rng32) -> Episode {
        let (o, a) = (19, 5);
        let mut s: Vec<f32> = (0..o).map(|_| rng.uniform(-0.5, 0.5)).collect();
        let mut ep = Episode { obs: s.clone(), g: vec![0.0; T * 3], ag: vec![0.0; (T + 1) * 3], actions: vec![] };
        for _ in 0..T {
            let act: Vec<f32> = (0..a).map(|_| rng.uniform(-1.0, 1.0)).collect();
            for i in 0..3 {
                s[i] += 0.01 * act[i];
            }
            s[5] += 0.1 * act[3];
            s[6] = if act[4] >= 0.0 { JAW_OPEN } else { 0.0 };
            for v in s.iter_mut().skip(7) {
                *v += 0.001;
            }
            ep.obs.extend_from_slice(&s);
            ep.actions.extend_from_slice(&act);
        }
        ep
    }

    #[test]
    fn inputs_and_targets_worked_numbers() {
        let mut idm = InverseDynamics::new(Task::NeedlePick, &small(), 1, Kernels::Generic).unwrap();
        // Step changes: mean 0, std 0.5 in every dimension.
        idm.delta_norm.update(&[[-0.5f32; 19], [0.5; 19]].concat());
        let (mut s, mut s2) = ([2.0f32; 19], [2.25f32; 19]);
        (s[6], s2[6]) = (0.0, JAW_OPEN / 2.0); // psm1.jaw: closed, then half open
        let x = idm.inputs(&s, &s2);
        assert_eq!(x.len(), 19 + 2);
        assert!(x.iter().take(19).enumerate().all(|(i, v)| i == 6 || (v - 0.5).abs() < 1e-6), "0.25 / 0.5: {x:?}");
        assert_eq!(&x[19..], &[-1.0, 0.0], "the jaw before and after, closed -1 to open 1");
        let two_arms = InverseDynamics::new(Task::NeedleRegrasp, &small(), 1, Kernels::Generic).unwrap();
        assert_eq!(two_arms.jaws, vec![6, 13], "psm1.jaw and psm2.jaw");
        let t = idm.targets(&[0.3, -0.2, 0.5, 0.1, -0.4, 0.3, -0.2, 0.5, 0.1, 0.0]);
        assert_eq!(t, vec![0.3, -0.2, 0.5, 0.1, -1.0, 0.3, -0.2, 0.5, 0.1, 1.0], "jaws become signs; 0 opens");
        assert_eq!(jaw_dims(Task::NeedleRegrasp), vec![4, 9]);
    }

    /// On the toy world f learns the actions back from the states: on an unseen episode the
    /// motion dimensions are within 0.03 on average (guessing 0 misses by 0.5) and every jaw
    /// sign is right.
    #[test]
    fn regression_recovers_toy_actions() {
        let task = Task::NeedlePick;
        let mut idm = InverseDynamics::new(task, &small(), 3, Kernels::Generic).unwrap();
        let mut replay = Replay::new(task, 200 * T);
        let mut rng = Rng32::from_seed(11);
        for _ in 0..200 {
            let ep = toy_episode(&mut rng);
            idm.observe(&ep);
            replay.store(&ep, &mut rng);
        }
        let first = idm.train_step(&replay, 0).unwrap().unwrap();
        let mut last = first;
        for _ in 0..3000 {
            last = idm.train_step(&replay, 0).unwrap().unwrap();
        }
        assert!(last.loss < first.loss / 10.0, "loss {} -> {}", first.loss, last.loss);
        let test = toy_episode(&mut Rng32::from_seed(99));
        let o = 19;
        let got = idm.predict(&test.obs[..T * o], &test.obs[o..]).unwrap();
        let want = idm.targets(&test.actions);
        let maes: Vec<f32> = (0..4)
            .map(|dim| (0..T).map(|t| (got[t * 5 + dim] - want[t * 5 + dim]).abs()).sum::<f32>() / T as f32)
            .collect();
        for (dim, mae) in maes.iter().enumerate() {
            assert!(*mae < 0.03, "dim {dim}: mean error {mae}");
        }
        assert_eq!(jaw_agreement(task, &got, &want), 1.0);
    }

    /// Labels go into the demo slots only, and a demo slot that an agent episode replaced is
    /// an agent slot from then on: the model never trains on its own labels.
    #[test]
    fn labels_fill_demo_slots_only() {
        let task = Task::NeedlePick;
        let mut idm = InverseDynamics::new(task, &small(), 5, Kernels::Generic).unwrap();
        let mut replay = Replay::new(task, 3 * T);
        let mut rng = Rng32::from_seed(2);
        let demo = Episode { actions: vec![7.0; T * 5], ..toy_episode(&mut rng) };
        replay.store_demo(&demo, &mut rng);
        let agent = toy_episode(&mut rng);
        replay.store(&agent, &mut rng);
        idm.observe(&agent);
        assert_eq!(replay.agent_slots(), vec![1]);
        let (labelled, change) = idm.label_demos(&mut replay).unwrap();
        let want = idm.predict(&demo.obs[..T * 19], &demo.obs[19..]).unwrap();
        assert_eq!(labelled, 1);
        assert_eq!(&replay.actions[..T * 5], want.as_slice());
        assert_eq!(&replay.actions[T * 5..], agent.actions.as_slice(), "the agent's actions are untouched");
        let mean = want.iter().map(|v| (7.0 - v).abs()).sum::<f32>() / want.len() as f32;
        assert!((change - mean).abs() < 1e-4);
        // Fill the buffer, then replace until the demo slot is taken by an agent episode.
        while replay.is_demo(0) {
            replay.store(&toy_episode(&mut rng), &mut rng);
        }
        assert_eq!(replay.agent_slots(), vec![0, 1, 2]);
        assert_eq!(idm.label_demos(&mut replay).unwrap(), (0, 0.0));
    }

    /// Labels off by 0.2 on one motion dimension in steps 10-19 only, and a wrong jaw sign
    /// at step 45: the phase means show where, the jaw counts apart from the motion.
    #[test]
    fn labels_compared_per_phase_of_the_episode() {
        let task = Task::NeedlePick;
        let (o, a) = (task.obs_dim(), task.act_dim());
        let idm = InverseDynamics::new(task, &small(), 1, Kernels::Generic).unwrap();
        let recorded: Vec<f32> = (0..T * a).map(|i| if i % a == 4 { 1.0 } else { 0.1 }).collect();
        let set = DemoSet {
            task,
            seed: 1,
            episodes: 1,
            attempts: 1,
            observation: vec![0.0; (T + 1) * o],
            achieved_goal: vec![0.0; (T + 1) * 3],
            desired_goal: vec![0.0; (T + 1) * 3],
            action: Some(recorded.clone()),
        };
        let mut labels = recorded.clone();
        for t in 10..20 {
            labels[t * a] += 0.2;
        }
        labels[45 * a + 4] = -1.0;
        let report = compare_labels(&idm, &labels, &set).unwrap();
        // Steps 10-19: 0.2 on one of four motion dimensions; the jaw is not a motion dimension.
        let expected = [0.0, 0.05, 0.0, 0.0, 0.0];
        assert_eq!(report.motion_mae_by_phase.len(), 5);
        for (got, want) in report.motion_mae_by_phase.iter().zip(expected) {
            assert!((got - want).abs() < 1e-6, "{:?}", report.motion_mae_by_phase);
        }
        assert!((report.mae[0] - 0.2 * 10.0 / 50.0).abs() < 1e-6);
        assert!((report.jaw_sign_right - 49.0 / 50.0).abs() < 1e-6);
    }

    #[test]
    fn readable_marks_motions_pushed_past_the_reach_box() {
        let task = Task::NeedleRegrasp;
        let idm = InverseDynamics::new(task, &small(), 1, Kernels::Generic).unwrap();
        let reach = task.wrist_reach();
        let (lo1, hi1, lo2) = (reach[0].0, reach[0].1, reach[1].0);
        let mut s2 = vec![0.0f32; task.obs_dim()];
        // psm1 on its x maximum, in the middle of y and z; psm2 on its z minimum.
        s2[0..3].copy_from_slice(&[hi1.x, (lo1.y + hi1.y) / 2.0, (lo1.z + hi1.z) / 2.0]);
        let mid2 = (lo2 + reach[1].1) / 2.0;
        s2[7..10].copy_from_slice(&[mid2.x, mid2.y, lo2.z]);
        let pushing = [0.5, 1.0, -1.0, 1.0, -1.0, 1.0, 0.0, -0.2, 1.0, 1.0];
        assert_eq!(
            idm.readable(&s2, &pushing),
            vec![0.0, 1.0, 1.0, 1.0, 1.0, 1.0, 1.0, 0.0, 1.0, 1.0],
            "psm1 pushing +x on its x maximum, psm2 pushing -z on its z minimum"
        );
        let pulling = [-0.5, 1.0, -1.0, 1.0, -1.0, 1.0, 0.0, 0.2, 1.0, 1.0];
        assert_eq!(idm.readable(&s2, &pulling), vec![1.0; 10], "moving off a face is a whole motion");
    }

    /// A toy world whose wrist is held in NeedlePick's reach box, starting near its x minimum
    /// so that random actions often push past it: there the states show only part of the
    /// motion. Learnt with those components masked, the model reads the whole motions better
    /// than learnt from every component.
    #[test]
    fn masking_clamped_motions_reads_the_whole_ones_better() {
        let task = Task::NeedlePick;
        let (lo, hi) = task.wrist_reach()[0];
        let episode = |rng: &mut Rng32| {
            let mut ep = toy_episode(rng);
            let mut p = Vec3::new(lo.x + rng.uniform(0.0, 0.1), (lo.y + hi.y) / 2.0, (lo.z + hi.z) / 2.0);
            for t in 0..=T {
                ep.obs[t * 19..t * 19 + 3].copy_from_slice(&p.to_array());
                if t < T {
                    let a = &ep.actions[t * 5..t * 5 + 3];
                    p = (p + 0.05 * Vec3::new(a[0], a[1], a[2])).clamp(lo, hi);
                }
            }
            ep
        };
        let mut rng = Rng32::from_seed(11);
        let episodes: Vec<Episode> = (0..200).map(|_| episode(&mut rng)).collect();
        let test = episode(&mut Rng32::from_seed(99));
        let o = 19;
        let (test_obs, test_next) = (&test.obs[..T * o], &test.obs[o..]);
        let learnt_error = |mask_clamped: bool| {
            let mut idm =
                InverseDynamics::new(task, &IdmConfig { mask_clamped, ..small() }, 3, Kernels::Generic).unwrap();
            let mut replay = Replay::new(task, 200 * T);
            let mut rng = Rng32::from_seed(5);
            for ep in &episodes {
                idm.observe(ep);
                replay.store(ep, &mut rng);
            }
            for _ in 0..1500 {
                idm.train_step(&replay, 0).unwrap();
            }
            let got = idm.predict(test_obs, test_next).unwrap();
            let kept = idm.readable(test_next, &test.actions);
            let (mut error, mut n) = (0.0, 0.0);
            for i in (0..T * 5).filter(|i| i % 5 == 0 && kept[*i] == 1.0) {
                error += (got[i] - test.actions[i]).abs();
                n += 1.0;
            }
            (error / n, T as f32 - n)
        };
        let (masked, clamped) = learnt_error(true);
        let (unmasked, _) = learnt_error(false);
        assert!(clamped >= 5.0, "the test episode pushes past x's minimum {clamped} times");
        // Seeded: 0.027 against 0.063 on the machine that wrote this.
        assert!(masked < 0.6 * unmasked, "whole x motions read to {masked} masked, {unmasked} not");
    }

    #[test]
    fn same_seed_same_model() {
        let build = || {
            let mut idm = InverseDynamics::new(Task::NeedlePick, &small(), 8, Kernels::Generic).unwrap();
            let mut replay = Replay::new(Task::NeedlePick, 5 * T);
            let mut rng = Rng32::from_seed(1);
            for _ in 0..5 {
                let ep = toy_episode(&mut rng);
                idm.observe(&ep);
                replay.store(&ep, &mut rng);
            }
            for _ in 0..20 {
                idm.train_step(&replay, 0).unwrap();
            }
            idm.net.to_vecs().unwrap()
        };
        assert_eq!(build(), build());
    }
}
