//! One type for every method: the backbone its method trains, chosen once from
//! `Method::backbone`. The training loop, checkpoints and benchmarks go through it.

use candle_core::Var;

use crate::config::{Backbone, Config};
use crate::demos::LearnerDemos;
use crate::learn::ddpg::{Ddpg, UpdateStats};
use crate::learn::error::Result;
use crate::learn::mlp::Adam;
use crate::learn::norm::Normalizer;
use crate::learn::policy::Policy;
use crate::learn::replay::{DemoLabels, Episode, Replay};
use crate::learn::sac::{explore_squashed, Sac};
use crate::seed::Rng32;

pub enum Learner {
    Ddpg(Ddpg),
    Sac(Sac),
}

/// How a training episode picks its actions after the seed phase.
pub enum Explorer {
    /// clip(π(s) + σ N(0, I), -1, 1).
    Noise { policy: Policy, sigma: f32 },
    /// tanh(μ + σ(s) ε): the SAC family samples its own Gaussian.
    Squashed { full: Policy },
}

impl Explorer {
    pub fn act(&self, obs: &[f32], goal: &[f32], rng: &mut Rng32) -> Vec<f32> {
        match self {
            Explorer::Noise { policy, sigma } => policy.explore(obs, goal, *sigma, rng),
            Explorer::Squashed { full } => explore_squashed(full, obs, goal, rng),
        }
    }
}

impl Learner {
    pub fn new(cfg: &Config, demos: LearnerDemos) -> Result<Learner> {
        Ok(match cfg.method.backbone() {
            Backbone::Ddpg => Learner::Ddpg(Ddpg::new(cfg, demos)?),
            Backbone::Sac => Learner::Sac(Sac::new(cfg, demos)?),
        })
    }

    pub fn cfg(&self) -> &Config {
        match self {
            Learner::Ddpg(l) => &l.cfg,
            Learner::Sac(l) => &l.cfg,
        }
    }

    pub fn cfg_mut(&mut self) -> &mut Config {
        match self {
            Learner::Ddpg(l) => &mut l.cfg,
            Learner::Sac(l) => &mut l.cfg,
        }
    }

    /// (observation, goal) normalisers.
    pub fn normalizers(&self) -> (&Normalizer, &Normalizer) {
        match self {
            Learner::Ddpg(l) => (&l.obs_norm, &l.goal_norm),
            Learner::Sac(l) => (&l.obs_norm, &l.goal_norm),
        }
    }

    /// Replaces both normalisers (a checkpoint's) and re-keys what depends on them.
    pub fn set_normalizers(&mut self, obs: Normalizer, goal: Normalizer) {
        match self {
            Learner::Ddpg(l) => {
                (l.obs_norm, l.goal_norm) = (obs, goal);
            }
            Learner::Sac(l) => {
                (l.obs_norm, l.goal_norm) = (obs, goal);
            }
        }
        self.rekey();
    }

    pub fn update_normalizers(&mut self, ep: &Episode, rng: &mut Rng32) {
        match self {
            Learner::Ddpg(l) => l.update_normalizers(ep, rng),
            Learner::Sac(l) => l.update_normalizers(ep, rng),
        }
    }

    pub fn rekey(&mut self) {
        if let Learner::Ddpg(l) = self {
            l.rekey();
        }
    }

    pub fn inputs(&self, obs: &[f32], goals: &[f32]) -> Vec<f32> {
        match self {
            Learner::Ddpg(l) => l.inputs(obs, goals),
            Learner::Sac(l) => l.inputs(obs, goals),
        }
    }

    pub fn policy(&self, steps: u64) -> Result<Policy> {
        match self {
            Learner::Ddpg(l) => l.policy(steps),
            Learner::Sac(l) => l.policy(steps),
        }
    }

    pub fn explorer(&self, steps: u64) -> Result<Explorer> {
        Ok(match self {
            Learner::Ddpg(l) => Explorer::Noise { policy: l.policy(steps)?, sigma: l.cfg.ddpg.noise_eps },
            Learner::Sac(l) => Explorer::Squashed { full: l.full_policy(steps)? },
        })
    }

    pub fn params(&self) -> Vec<(String, Var)> {
        match self {
            Learner::Ddpg(l) => l.params(),
            Learner::Sac(l) => l.params(),
        }
    }

    /// Every optimiser's step count by name (a checkpoint keeps them; the moments are params).
    pub fn optimizer_steps(&self) -> Vec<(&'static str, u64)> {
        let all: Vec<(&'static str, &Adam)> = match self {
            Learner::Ddpg(l) => vec![("actor_opt", &l.actor_opt), ("critic_opt", &l.critic_opt)],
            Learner::Sac(l) => l.optimizers(),
        };
        all.into_iter().map(|(name, opt)| (name, opt.t)).collect()
    }

    /// Sets the step count of each named optimiser; refuses a name this learner lacks.
    pub fn set_optimizer_steps(&mut self, steps: &[(String, u64)]) -> Result<()> {
        let mut all: Vec<(&'static str, &mut Adam)> = match self {
            Learner::Ddpg(l) => vec![("actor_opt", &mut l.actor_opt), ("critic_opt", &mut l.critic_opt)],
            Learner::Sac(l) => l.optimizers_mut(),
        };
        for (name, t) in steps {
            let Some((_, opt)) = all.iter_mut().find(|(n, _)| n == name) else {
                return Err(crate::learn::error::LearnError::Config(format!("this learner has no optimiser {name}")));
            };
            opt.t = *t;
        }
        Ok(())
    }

    /// The actor's parameters, flat (tests and digests).
    pub fn actor_vecs(&self) -> Result<Vec<Vec<f32>>> {
        Ok(match self {
            Learner::Ddpg(l) => l.actor.to_vecs()?,
            Learner::Sac(l) => l.actor.to_vecs()?,
        })
    }

    pub fn as_ddpg(&self) -> Option<&Ddpg> {
        match self {
            Learner::Ddpg(l) => Some(l),
            Learner::Sac(_) => None,
        }
    }

    fn demo_labels_mut(&mut self) -> &mut DemoLabels {
        match self {
            Learner::Ddpg(l) => &mut l.demo_labels,
            Learner::Sac(l) => &mut l.demo_labels,
        }
    }

    fn demo_buffer_mut(&mut self) -> Option<&mut Replay> {
        match self {
            Learner::Ddpg(l) => l.demo_buffer_mut(),
            Learner::Sac(l) => l.demo_buffer_mut(),
        }
    }

    /// `replay.demos = "inferred"`, an action-based method: `label` writes the demo buffer's
    /// actions (the inverse-dynamics model's labels), and from then on demo batches may be
    /// drawn. Returns whether there was such a buffer.
    pub fn write_inferred_demo_actions(&mut self, label: impl FnOnce(&mut Replay) -> Result<()>) -> Result<bool> {
        if !matches!(*self.demo_labels_mut(), DemoLabels::Inferred { .. }) {
            return Ok(false);
        }
        let Some(buffer) = self.demo_buffer_mut() else { return Ok(false) };
        label(buffer)?;
        *self.demo_labels_mut() = DemoLabels::Inferred { written: true };
        Ok(true)
    }

    /// The inferred demo actions in use and whether they are written yet (what a checkpoint
    /// stores); None where the demo actions are the file's or there are none.
    pub fn inferred_demo_actions(&self) -> Option<(&[f32], bool)> {
        let (buffer, written) = self.inferred_demo_buffer()?;
        Some((buffer.actions.as_slice(), written))
    }

    /// The demo buffer whose actions are the inverse-dynamics model's labels, and whether
    /// they are written yet; None where the demo actions are the file's or there are none.
    pub fn inferred_demo_buffer(&self) -> Option<(&Replay, bool)> {
        let (labels, buffer) = match self {
            Learner::Ddpg(l) => (l.demo_labels, l.demo_buffer()),
            Learner::Sac(l) => (l.demo_labels, l.demo_buffer()),
        };
        let DemoLabels::Inferred { written } = labels else { return None };
        buffer.map(|b| (b, written))
    }

    /// Restores what `inferred_demo_actions` gave.
    pub fn restore_inferred_demo_actions(&mut self, actions: Vec<f32>, written: bool) -> Result<()> {
        if !matches!(*self.demo_labels_mut(), DemoLabels::Inferred { .. }) {
            return Err(crate::learn::error::LearnError::Config("this learner's demo actions are not inferred".into()));
        }
        let buffer = self.demo_buffer_mut().expect("an inferred demo buffer");
        if actions.len() != buffer.actions.len() {
            return Err(crate::learn::error::LearnError::Config(format!(
                "{} inferred demo actions for a demo buffer of {}",
                actions.len(),
                buffer.actions.len()
            )));
        }
        buffer.actions = actions;
        *self.demo_labels_mut() = DemoLabels::Inferred { written };
        Ok(())
    }

    pub fn before_first_update(&mut self, rng: &mut Rng32, env_step: u64) -> Result<Option<f32>> {
        match self {
            Learner::Ddpg(l) => l.before_first_update(rng, env_step),
            Learner::Sac(l) => l.before_first_update(rng, env_step),
        }
    }

    /// Once per episode, before its gradient iterations (AMP's discriminator steps).
    pub fn before_updates(&mut self, replay: &Replay, rng: &mut Rng32, env_step: u64) -> Result<()> {
        match self {
            Learner::Ddpg(_) => Ok(()),
            Learner::Sac(l) => l.before_updates(replay, rng, env_step),
        }
    }

    pub fn update(
        &mut self,
        replay: &Replay,
        rng: &mut Rng32,
        env_step: u64,
        now: &dyn Fn() -> f64,
    ) -> Result<UpdateStats> {
        match self {
            Learner::Ddpg(l) => l.update(replay, rng, env_step, now),
            Learner::Sac(l) => l.update(replay, rng, env_step),
        }
    }
}
