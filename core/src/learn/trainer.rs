//! The training loop's state and its episode: roll out, store, update the normalisers, then
//! the gradient iterations. Everything here is what a checkpoint holds.

use serde::{Deserialize, Serialize};

use crate::config::{Config, DemoReplay};
use crate::demos::{DemoSet, LearnerDemos, StateDemos};
use crate::env::{Env, MAX_STEPS};
use crate::learn::ddpg::UpdateStats;
use crate::learn::error::{LearnError, Result};
use crate::learn::idm::{IdmStats, InverseDynamics};
use crate::learn::kernels::Kernels;
use crate::learn::learner::Learner;
use crate::learn::replay::{Episode, Replay};
use crate::seed::{stream, Rng32, Stream};

/// Random streams of a run (all of them checkpointed).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Streams {
    pub env: Rng32,
    pub noise: Rng32,
    pub replay: Rng32,
    pub actions: Rng32,
    pub norm: Rng32,
}

impl Streams {
    pub fn new(seed: u64) -> Streams {
        Streams {
            env: stream(seed, Stream::Env),
            noise: stream(seed, Stream::Noise),
            replay: stream(seed, Stream::Replay),
            actions: stream(seed, Stream::Actions),
            norm: stream(seed, Stream::Norm),
        }
    }
}

/// What one training episode did.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct EpisodeOutcome {
    pub success: bool,
    pub episode_return: f32,
    /// Mean over the episode's gradient iterations (None in the seed phase).
    pub update: Option<UpdateStats>,
    pub updates: usize,
    /// Seconds spent rolling out and updating (by the caller's clock).
    pub rollout_seconds: f64,
    pub update_seconds: f64,
    /// `replay.demos = "inferred"`: the mean of this episode's regression steps.
    pub idm: Option<IdmStats>,
    /// Mean absolute change of the demo labels where this episode re-labelled them.
    pub relabel_change: Option<f32>,
}

/// The training loop's state: everything a checkpoint must hold.
pub struct Trainer {
    pub learner: Learner,
    pub replay: Replay,
    pub streams: Streams,
    pub env_steps: u64,
    pub episodes: u64,
    /// The inverse-dynamics model labelling the demo episodes (`replay.demos = "inferred"`).
    pub idm: Option<InverseDynamics>,
    env: Env,
}

impl Trainer {
    pub fn new(cfg: &Config, demos: LearnerDemos) -> Result<Trainer> {
        Ok(Trainer {
            learner: Learner::new(cfg, demos)?,
            replay: Replay::new(cfg.task, cfg.replay.capacity),
            streams: Streams::new(cfg.seed),
            env_steps: 0,
            episodes: 0,
            idm: match cfg.replay.demos {
                DemoReplay::Inferred => Some(InverseDynamics::new(
                    cfg.task,
                    &cfg.idm,
                    cfg.seed,
                    Kernels::resolve(cfg.compute.kernels).map_err(LearnError::Config)?,
                )?),
                _ => None,
            },
            env: Env::new(cfg.task),
        })
    }

    pub fn cfg(&self) -> &Config {
        self.learner.cfg()
    }

    /// Every named tensor a checkpoint holds: the learner's, and the inverse-dynamics model's.
    pub fn params(&self) -> Vec<(String, candle_core::Var)> {
        let mut named = self.learner.params();
        if let Some(idm) = &self.idm {
            named.extend(idm.params());
        }
        named
    }

    /// `replay.demos = "recorded"`: stores every demo episode, actions included, in
    /// the replay buffer before training, as DEX's `init_buffer` does.
    pub fn store_demo_transitions(&mut self, set: &DemoSet) -> Result<()> {
        if self.cfg().replay.demos != DemoReplay::Recorded {
            return Err(LearnError::Config(format!(
                "recorded demo actions are stored only under replay.demos = \"recorded\", not \"{}\"",
                self.cfg().replay.demos
            )));
        }
        let actions = set.action.as_ref().ok_or(LearnError::DemoActionsMissing)?;
        let a = set.task.act_dim();
        let episodes = (0..set.episodes).map(|e| {
            let mut ep =
                Episode::from_demo_arrays(set.task, &set.observation, &set.achieved_goal, &set.desired_goal, e);
            ep.actions = actions[e * MAX_STEPS * a..(e + 1) * MAX_STEPS * a].to_vec();
            ep
        });
        self.store_demo_episodes(set.task, episodes.collect())?;
        if self.cfg().replay.keep_demos {
            self.replay.pin(set.episodes).map_err(LearnError::Config)?;
        }
        Ok(())
    }

    /// `replay.demos = "inferred"`: stores every demo episode from the state-only view, its
    /// actions zero until the inverse-dynamics model's first labels, which are written before
    /// the first gradient iteration.
    pub fn store_inferred_demos(&mut self, demos: &StateDemos) -> Result<()> {
        if self.idm.is_none() {
            return Err(LearnError::Config(format!(
                "inferred demo actions need replay.demos = \"inferred\", not \"{}\"",
                self.cfg().replay.demos
            )));
        }
        let zeros = vec![0.0; MAX_STEPS * demos.task.act_dim()];
        let episodes =
            (0..demos.episodes).map(|e| Episode { actions: zeros.clone(), ..Episode::demo_states(demos, e) });
        self.store_demo_episodes(demos.task, episodes.collect())
    }

    /// Stores demo episodes before training. A method without demo guidance has not seen
    /// the demo states yet, so they enter its normalisers here, once.
    fn store_demo_episodes(&mut self, task: crate::env::Task, episodes: Vec<Episode>) -> Result<()> {
        if task != self.cfg().task {
            return Err(LearnError::DemoTask { expected: self.cfg().task, found: task });
        }
        let mut norm_rng = stream(self.cfg().seed, Stream::Demos);
        for ep in &episodes {
            self.replay.store_demo(ep, &mut self.streams.replay);
            if !self.cfg().method.uses_demos() {
                self.learner.update_normalizers(ep, &mut norm_rng);
            }
        }
        self.learner.rekey();
        Ok(())
    }

    /// Switches `replay.keep_demos` on in a resumed `recorded` run whose buffer has not yet
    /// replaced an episode: the run then goes on as one with `keep_demos` from the start
    /// would have (pinning changes nothing until the first replacement). `set` is the run's
    /// demo file; its episodes must be the first ones in the buffer.
    pub fn keep_demos_from_now(&mut self, set: &DemoSet) -> Result<()> {
        if self.cfg().replay.demos != crate::config::DemoReplay::Recorded {
            return Err(LearnError::Config(crate::config::KEEP_DEMOS_NEEDS_RECORDED.into()));
        }
        if self.replay.stored != self.replay.size as u64 {
            return Err(LearnError::Config(format!(
                "replay.keep_demos can be switched on only before the buffer first replaces an episode; \
                 this checkpoint (env step {}) has replaced {}",
                self.env_steps,
                self.replay.stored - self.replay.size as u64
            )));
        }
        let n = set.episodes * MAX_STEPS * set.task.act_dim();
        let actions = set.action.as_ref().ok_or(LearnError::DemoActionsMissing)?;
        if set.task != self.cfg().task || self.replay.actions.get(..n) != Some(&actions[..n]) {
            return Err(LearnError::Config("the buffer does not start with this demo file's episodes".into()));
        }
        self.replay.pin(set.episodes).map_err(LearnError::Config)?;
        self.learner.cfg_mut().replay.keep_demos = true;
        Ok(())
    }

    /// One episode: roll out (random in the seed phase, else π + noise), store, update the
    /// normalisers and the matcher, then the gradient iterations.
    pub fn train_episode(&mut self, now: &dyn Fn() -> f64) -> Result<EpisodeOutcome> {
        let task = self.cfg().task;
        let seed_phase = self.episodes < self.cfg().train.seed_episodes;
        let first_update = self.episodes == self.cfg().train.seed_episodes;
        let explorer = self.learner.explorer(self.env_steps)?;
        let t0 = now();
        let mut obs = self.env.reset(self.streams.env.next_u64());
        let mut ep = Episode::default();
        let mut out = EpisodeOutcome::default();
        for _ in 0..MAX_STEPS {
            ep.obs.extend_from_slice(&obs.observation);
            ep.ag.extend_from_slice(&obs.achieved_goal);
            ep.g.extend_from_slice(&obs.desired_goal);
            let action: Vec<f32> = if seed_phase {
                (0..task.act_dim()).map(|_| self.streams.actions.uniform(-1.0, 1.0)).collect()
            } else {
                explorer.act(&obs.observation, &obs.desired_goal, &mut self.streams.noise)
            };
            // A NaN action means the actor diverged (its weights are finite, its sums overflowed).
            let step = self.env.step(&action).map_err(|_| {
                let value = action.iter().copied().find(|v| !v.is_finite()).unwrap_or(f32::NAN);
                LearnError::NonFinite { what: "an action of the actor", value, step: self.env_steps }
            })?;
            ep.actions.extend_from_slice(&action);
            out.episode_return += step.reward;
            out.success = step.success;
            obs = step.obs;
        }
        ep.obs.extend_from_slice(&obs.observation);
        ep.ag.extend_from_slice(&obs.achieved_goal);
        self.replay.store(&ep, &mut self.streams.replay);
        if let Some(idm) = &mut self.idm {
            idm.observe(&ep);
        }
        self.learner.update_normalizers(&ep, &mut self.streams.norm);
        self.learner.rekey();
        self.env_steps += MAX_STEPS as u64;
        self.episodes += 1;
        let t1 = now();
        out.rollout_seconds = t1 - t0;
        // The inverse-dynamics model labels the demos first, so that a method's pre-training
        // (CoL's BC, AWAC's offline phase) reads its labels under "inferred".
        if !seed_phase {
            self.infer_demo_actions(first_update, &mut out)?;
        }
        if first_update {
            self.learner.before_first_update(&mut self.streams.replay, self.env_steps)?;
        }
        if !seed_phase {
            self.learner.before_updates(&self.replay, &mut self.streams.replay, self.env_steps)?;
            let n = self.cfg().train.updates_per_episode;
            let mut sum = UpdateStats::default();
            for _ in 0..n {
                let s = self.learner.update(&self.replay, &mut self.streams.replay, self.env_steps, now)?;
                sum.critic_loss += s.critic_loss / n as f32;
                sum.actor_loss += s.actor_loss / n as f32;
                sum.q_mean += s.q_mean / n as f32;
                sum.ssil_distance += s.ssil_distance / n as f32;
                sum.knn_seconds += s.knn_seconds;
            }
            out.update = (n > 0).then_some(sum);
            out.updates = n;
        }
        out.update_seconds = now() - t1;
        Ok(out)
    }

    /// `replay.demos = "inferred"`: the model's regression steps on the agent's transitions
    /// (at the first update, its pre-training on the seed phase's episodes too), and the demo
    /// labels re-written on schedule (and at the first update, before any gradient step).
    fn infer_demo_actions(&mut self, first_update: bool, out: &mut EpisodeOutcome) -> Result<()> {
        let Some(idm) = &mut self.idm else { return Ok(()) };
        let cfg = &self.learner.cfg().idm;
        let steps = cfg.updates_per_episode + if first_update { cfg.pretrain_updates } else { 0 };
        let relabel = first_update || self.episodes.is_multiple_of(cfg.relabel_every_episodes);
        let mut sum = IdmStats::default();
        let mut done = 0;
        for _ in 0..steps {
            if let Some(s) = idm.train_step(&self.replay, self.env_steps)? {
                sum.loss += s.loss;
                sum.jaw_sign_agreement += s.jaw_sign_agreement;
                done += 1;
            }
        }
        if done > 0 {
            out.idm = Some(IdmStats {
                loss: sum.loss / done as f32,
                jaw_sign_agreement: sum.jaw_sign_agreement / done as f32,
            });
        }
        if relabel {
            let (labelled, change) = idm.label_demos(&mut self.replay)?;
            out.relabel_change = (labelled > 0).then_some(change);
            // An action-based method's own demo buffer (all the demos) gets the same labels.
            self.learner.write_inferred_demo_actions(|buffer| idm.label_all(buffer).map(|_| ()))?;
        }
        Ok(())
    }

    pub fn done(&self) -> bool {
        self.env_steps >= self.cfg().train.steps
    }
}
