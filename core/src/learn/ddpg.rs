//! The DDPG + HER backbone (paper §III) and the methods built on it as options of one struct:
//! Base AC, Actor-SSIL and AC-SSIL (eq. 7-9; `../shared/spec/ac-ssil.md`). The imitation
//! term is decided once, at construction, from the method.

use candle_core::{Device, Tensor, Var};

use crate::config::{Config, Method};
use crate::demos::StateDemos;
use crate::env::{Task, GOAL_DIM, MAX_STEPS};
use crate::learn::error::{finite, LearnError, Result};
use crate::learn::knn::Matcher;
use crate::learn::labels::SsilLabels;
use crate::learn::losses::{actor_loss, critic_target};
use crate::learn::mlp::{Adam, Mlp};
use crate::learn::norm::Normalizer;
use crate::learn::policy::{Dense, Policy, PolicyInfo};
use crate::learn::replay::{Episode, Replay};
use crate::seed::{stream, Rng32, Stream};

/// What one gradient iteration measured.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct UpdateStats {
    pub critic_loss: f32,
    pub actor_loss: f32,
    pub q_mean: f32,
    /// Mean d(π(s), a_SSIL(s)); 0 without SSIL.
    pub ssil_distance: f32,
    /// Seconds spent in the k-NN search.
    pub knn_seconds: f64,
}

/// The imitation term of a DDPG-family method.
enum Imitation {
    /// Base AC.
    None,
    /// SSIL's pseudo labels in the actor loss (eq. 8), and in the critic target (eq. 9)
    /// where `critic` (AC-SSIL; Actor-SSIL leaves the critic as Base AC's).
    Ssil { labels: SsilLabels, critic: bool },
}

/// Actor, critic, their targets and optimisers, the normalisers and the imitation term.
pub struct Ddpg {
    pub cfg: Config,
    device: Device,
    pub actor: Mlp,
    pub actor_target: Mlp,
    pub critic: Mlp,
    pub critic_target: Mlp,
    pub actor_opt: Adam,
    pub critic_opt: Adam,
    pub obs_norm: Normalizer,
    pub goal_norm: Normalizer,
    imitation: Imitation,
}

impl Ddpg {
    pub fn new(cfg: &Config, demos: Option<StateDemos>) -> Result<Ddpg> {
        let task = cfg.task;
        if cfg.method.uses_demos() && demos.is_none() {
            return Err(LearnError::NeedsDemos(cfg.method));
        }
        if let Some(d) = &demos {
            if d.task != task {
                return Err(LearnError::DemoTask { expected: task, found: d.task });
            }
        }
        if cfg.ssil.k_neighbours == 0 || cfg.ddpg.batch_size == 0 || cfg.ddpg.hidden == 0 {
            return Err(LearnError::Config("k_neighbours, batch_size and hidden must be at least 1".into()));
        }
        let device = Device::Cpu;
        let (o, a, h) = (task.obs_dim(), task.act_dim(), cfg.ddpg.hidden);
        let mut init = stream(cfg.seed, Stream::Init);
        let actor = Mlp::new(&[o + GOAL_DIM, h, h, h, a], &mut init, &device)?;
        let critic = Mlp::new(&[o + GOAL_DIM + a, h, h, h, 1], &mut init, &device)?;
        let mut learner = Ddpg {
            actor_target: actor.duplicate()?,
            critic_target: critic.duplicate()?,
            actor_opt: Adam::new(actor.vars(), cfg.ddpg.actor_lr)?,
            critic_opt: Adam::new(critic.vars(), cfg.ddpg.critic_lr)?,
            actor,
            critic,
            obs_norm: Normalizer::new(o),
            goal_norm: Normalizer::new(GOAL_DIM),
            cfg: cfg.clone(),
            device,
            imitation: Imitation::None,
        };
        let critic_term = match cfg.method {
            Method::BaseAc => return Ok(learner),
            Method::ActorSsil => false,
            Method::AcSsil => true,
        };
        let demos = demos.expect("checked above");
        // The demo states enter the normalisers once, as DEX's demo-buffer initialisation does
        // (50 HER-relabelled samples per episode), before they are keyed.
        let mut rng = stream(cfg.seed, Stream::Demos);
        for e in 0..demos.episodes {
            learner.update_normalizers(&Episode::demo_states(&demos, e), &mut rng);
        }
        let labels = SsilLabels::new(demos, &cfg.ssil, &learner.obs_norm, &learner.goal_norm);
        learner.imitation = Imitation::Ssil { labels, critic: critic_term };
        Ok(learner)
    }

    fn task(&self) -> Task {
        self.cfg.task
    }

    /// Adds 50 HER-relabelled (o, g) samples of `ep` to the normalisers (DEX's
    /// `update_normalizer`); `rekey` then moves the demo keys into the new space.
    pub fn update_normalizers(&mut self, ep: &Episode, rng: &mut Rng32) {
        let o = self.task().obs_dim();
        let (mut obs, mut goals) = (vec![], vec![]);
        for (_, t, future) in Replay::sample_indices(1, MAX_STEPS, self.cfg.replay.her_future_p, rng) {
            obs.extend_from_slice(&ep.obs[t * o..(t + 1) * o]);
            let g = match future {
                Some(tf) => &ep.ag[tf * 3..tf * 3 + 3],
                None => &ep.g[t * 3..t * 3 + 3],
            };
            goals.extend_from_slice(g);
        }
        self.obs_norm.update(&obs);
        self.goal_norm.update(&goals);
    }

    /// Re-keys the demo states in the current normalised space (no-op without SSIL).
    pub fn rekey(&mut self) {
        if let Imitation::Ssil { labels, .. } = &mut self.imitation {
            labels.rekey(&self.obs_norm, &self.goal_norm);
        }
    }

    /// The matcher over demo states (None for Base AC).
    pub fn matcher(&self) -> Option<&Matcher> {
        match &self.imitation {
            Imitation::Ssil { labels, .. } => Some(labels.matcher()),
            Imitation::None => None,
        }
    }

    /// SSIL's pseudo labels (eq. 7) by the current target actor, for each batch of
    /// normalised rows; see `SsilLabels::labels`.
    pub fn pseudo_labels(&self, batches: &[&[f32]], now: &dyn Fn() -> f64) -> Result<(Vec<Tensor>, f64)> {
        match &self.imitation {
            Imitation::Ssil { labels, .. } => labels.labels(&self.actor_target, batches, now, &self.device),
            Imitation::None => Err(LearnError::Config(format!("{} has no SSIL labels", self.cfg.method))),
        }
    }

    /// Normalised inputs [norm_o(o), norm_g(g)] for a batch.
    pub fn inputs(&self, obs: &[f32], goals: &[f32]) -> Vec<f32> {
        let (om, os) = self.obs_norm.stats_f32();
        let (gm, gs) = self.goal_norm.stats_f32();
        let o = self.task().obs_dim();
        let mut x = Vec::with_capacity(obs.len() + goals.len());
        for (ob, g) in obs.chunks_exact(o).zip(goals.chunks_exact(GOAL_DIM)) {
            crate::learn::norm::normalize_into(ob, &om, &os, &mut x);
            crate::learn::norm::normalize_into(g, &gm, &gs, &mut x);
        }
        x
    }

    /// A snapshot of the actor for acting and export.
    pub fn policy(&self, steps: u64) -> Result<Policy> {
        let params = self.actor.to_vecs()?;
        let shapes = self.actor.shapes();
        let layers = params
            .chunks_exact(2)
            .zip(shapes.chunks_exact(2))
            .map(|(p, s)| Dense { weight: p[0].clone(), bias: p[1].clone(), fan_in: s[0][1], fan_out: s[0][0] })
            .collect();
        let (obs_mean, obs_std) = self.obs_norm.stats_f32();
        let (goal_mean, goal_std) = self.goal_norm.stats_f32();
        Ok(Policy {
            task: self.task(),
            layers,
            obs_mean,
            obs_std,
            goal_mean,
            goal_std,
            info: PolicyInfo { method: self.cfg.method.name().into(), steps, seed: self.cfg.seed },
        })
    }

    /// Every trained tensor by name (networks, targets, Adam moments), for checkpoints.
    pub fn params(&self) -> Vec<(String, Var)> {
        let mut named = vec![];
        let mut add = |prefix: &str, vars: Vec<Var>| {
            named.extend(vars.into_iter().enumerate().map(|(i, v)| (format!("{prefix}.{i}"), v)));
        };
        add("actor", self.actor.vars());
        add("actor_target", self.actor_target.vars());
        add("critic", self.critic.vars());
        add("critic_target", self.critic_target.vars());
        add("actor_opt.m", self.actor_opt.m.clone());
        add("actor_opt.v", self.actor_opt.v.clone());
        add("critic_opt.m", self.critic_opt.m.clone());
        add("critic_opt.v", self.critic_opt.v.clone());
        named
    }

    /// One gradient iteration: critic step, actor step, Polyak on both targets.
    pub fn update(&mut self, replay: &Replay, rng: &mut Rng32, env_step: u64, now: &dyn Fn() -> f64) -> Result<UpdateStats> {
        let cfg = &self.cfg;
        let (bs, a_dim) = (cfg.ddpg.batch_size, self.task().act_dim());
        let d = self.task().obs_dim() + GOAL_DIM;
        let alpha = cfg.ssil.ssil_weight as f64;
        let (ssil_actor, ssil_critic) = match &self.imitation {
            Imitation::None => (false, false),
            Imitation::Ssil { critic, .. } => (true, *critic),
        };
        let batch = replay.sample(bs, cfg.replay.her_future_p, rng);
        let s_rows = self.inputs(&batch.obs, &batch.goal);
        let s2_rows = self.inputs(&batch.obs_next, &batch.goal);
        let s = Tensor::from_slice(&s_rows, (bs, d), &self.device)?;
        let s2 = Tensor::from_slice(&s2_rows, (bs, d), &self.device)?;
        let a = Tensor::from_vec(batch.actions, (bs, a_dim), &self.device)?;
        let r = Tensor::from_vec(batch.rewards, (bs, 1), &self.device)?;

        // Critic, eq. 9: y = clamp(r + γ (Q'(s', a') - α d(a', a_SSIL(s'))), -clip, 0), a' = π'(s').
        let a2 = self.actor_target.forward_frozen(&s2)?.tanh()?;
        let q2 = self.critic_target.forward_frozen(&Tensor::cat(&[&s2, &a2], 1)?)?;
        // Both label sets at once: the target actor is fixed until the Polyak step below.
        let wanted: Vec<&[f32]> = [(ssil_critic, &s2_rows), (ssil_actor, &s_rows)]
            .into_iter()
            .filter_map(|(used, rows)| used.then_some(rows.as_slice()))
            .collect();
        let (mut label_sets, knn_seconds) = if wanted.is_empty() { (vec![], 0.0) } else { self.pseudo_labels(&wanted, now)? };
        let labels = if ssil_actor { label_sets.pop() } else { None };
        let labels2 = if ssil_critic { label_sets.pop() } else { None };
        let clip = if ssil_critic { cfg.ssil.critic_clip } else { cfg.ddpg.clip_return };
        let y = critic_target(&r, &q2, labels2.as_ref().map(|l| (&a2, l)), cfg.ddpg.gamma, alpha, clip, cfg.ssil.distance)?;
        let q = self.critic.forward(&Tensor::cat(&[&s, &a], 1)?)?;
        let critic_loss = (q - y)?.sqr()?.mean_all()?;
        let critic_loss_v = finite("critic loss", critic_loss.to_scalar::<f32>()?, env_step)?;
        self.critic_opt.step(&critic_loss.backward()?)?;

        // Actor, eq. 8: -mean Q(s, π(s)) + α mean d(π(s), a_SSIL(s)) + λ mean π(s)².
        let pi = self.actor.forward(&s)?.tanh()?;
        let q_pi = self.critic.forward_frozen(&Tensor::cat(&[&s, &pi], 1)?)?;
        let terms = actor_loss(&q_pi, &pi, labels.as_ref(), cfg.ddpg.action_l2, alpha, cfg.ssil.distance)?;
        let (actor_loss, q_mean) = (terms.total, terms.q_mean);
        let ssil_distance = terms.ssil_distance.map(|d| d.to_scalar::<f32>()).transpose()?.unwrap_or(0.0);
        let actor_loss_v = finite("actor loss", actor_loss.to_scalar::<f32>()?, env_step)?;
        self.actor_opt.step(&actor_loss.backward()?)?;

        self.actor_target.polyak_from(&self.actor, cfg.ddpg.tau)?;
        self.critic_target.polyak_from(&self.critic, cfg.ddpg.tau)?;
        Ok(UpdateStats {
            critic_loss: critic_loss_v,
            actor_loss: actor_loss_v,
            q_mean: q_mean.to_scalar::<f32>()?,
            ssil_distance,
            knn_seconds,
        })
    }
}
