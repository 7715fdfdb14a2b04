//! The DDPG + HER backbone (paper §III) and the methods built on it as options of one struct:
//! Base AC, Actor-SSIL and AC-SSIL (eq. 7-9; `../shared/spec/ac-ssil.md`), and the
//! demo-guided baselines DDPGBC, CoL, DEX, AC-BC and AC-STD as the DEX code writes them
//! (`../shared/spec/surrol-dex-reference.md` §4). The imitation term is decided once, at
//! construction, from the method.

use candle_core::{Device, Tensor, Var};

use crate::config::{ActionDistance, Config, DemoReplay, Guidance, Method, PenaltyPlacement, SsilMemory};
use crate::demos::LearnerDemos;
use crate::env::{Task, GOAL_DIM};
use crate::learn::error::{finite, LearnError, Result};
use crate::learn::kernels::Kernels;
use crate::learn::knn::Matcher;
use crate::learn::labels::{SsilLabels, TransitionDistances};
use crate::learn::losses::{
    action_distance, actor_loss, critic_target, critic_target_penalised, demo_actor_loss, q_filter, softmin_propagate,
};
use crate::learn::mlp::{Adam, Mlp};
use crate::learn::norm::Normalizer;
use crate::learn::policy::{Policy, PolicyInfo};
use crate::learn::replay::{Batch, DemoLabels, Episode, Replay, Sampler};
use crate::seed::{stream, Rng32, Stream};

/// The action distance of the action-based baselines: the DEX code's ||a - b||² / A.
const DEX_DISTANCE: ActionDistance = ActionDistance::SquaredMean;

/// What one gradient iteration measured.
#[derive(Clone, Copy, Debug, Default, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct UpdateStats {
    pub critic_loss: f32,
    pub actor_loss: f32,
    pub q_mean: f32,
    /// Mean distance to the imitation term's label: d(π(s), a_SSIL(s)) for SSIL, d(π(s_E),
    /// a_E) for DDPGBC / CoL / AC-BC, d(π(s), ã(s)) for DEX, d_STD for AC-STD; 0 for Base AC.
    pub ssil_distance: f32,
    /// Seconds spent in the k-NN search.
    pub knn_seconds: f64,
}

/// What an actor step measured: its loss, mean Q(s, π(s)) over the replay batch, and the mean
/// distance to the imitation term's label (`UpdateStats::ssil_distance`).
#[derive(Clone, Copy)]
struct ActorStep {
    loss: f32,
    q_mean: f32,
    label_distance: f32,
}

/// The imitation term of a DDPG-family method.
enum Imitation {
    /// Base AC.
    None,
    /// SSIL's pseudo labels in the actor loss (eq. 8), and in the critic target (eq. 9)
    /// where `critic` (AC-SSIL; Actor-SSIL leaves the critic as Base AC's).
    Ssil { labels: SsilLabels, critic: bool },
    /// DDPGBC (`q_filter`) and CoL (without it; its BC pre-training is `before_first_update`):
    /// after the replay batch's critic and actor steps, a critic and an actor step on a demo batch.
    DemoBatch { demos: Replay, q_filter: bool },
    /// AC-BC: w d(π(s_E), a_E) over a demo batch joins the replay batch's actor loss.
    ActorBc { demos: Replay },
    /// DEX: labels propagated from a demo minibatch (`softmin_propagate`) in actor and critic.
    Dex { demos: Replay },
    /// AC-STD: the critic target less α d_STD.
    Std { distances: TransitionDistances },
}

/// A minibatch as tensors, with its normalised rows (both backbones).
pub(crate) struct BatchTensors {
    pub s_rows: Vec<f32>,
    pub s2_rows: Vec<f32>,
    pub s: Tensor,
    pub s2: Tensor,
    pub a: Tensor,
    pub r: Tensor,
}

impl BatchTensors {
    /// `inputs` normalises (observations, goals) into network rows.
    pub fn new(
        batch: Batch,
        task: Task,
        inputs: impl Fn(&[f32], &[f32]) -> Vec<f32>,
        device: &Device,
    ) -> Result<BatchTensors> {
        let n = batch.rewards.len();
        let (d, a_dim) = (task.obs_dim() + GOAL_DIM, task.act_dim());
        let s_rows = inputs(&batch.obs, &batch.goal);
        let s2_rows = inputs(&batch.obs_next, &batch.goal);
        Ok(BatchTensors {
            s: Tensor::from_slice(&s_rows, (n, d), device)?,
            s2: Tensor::from_slice(&s2_rows, (n, d), device)?,
            a: Tensor::from_vec(batch.actions, (n, a_dim), device)?,
            r: Tensor::from_vec(batch.rewards, (n, 1), device)?,
            s_rows,
            s2_rows,
        })
    }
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
    /// Where the demo buffer's actions come from (the action-based methods).
    pub demo_labels: DemoLabels,
}

impl Ddpg {
    pub fn new(cfg: &Config, demos: LearnerDemos) -> Result<Ddpg> {
        let task = cfg.task;
        let method = cfg.method;
        if method.backbone() != crate::config::Backbone::Ddpg {
            return Err(LearnError::Config(format!("{method} is not a DDPG-backbone method")));
        }
        // Under replay.demos = "inferred" an action-based method gets the state-only view: its
        // demo actions are the inverse-dynamics model's, never the file's.
        let inferred = cfg.replay.demos == DemoReplay::Inferred;
        match (method.guidance(), &demos) {
            (Guidance::None, _)
            | (Guidance::StateOnly, LearnerDemos::States(_))
            | (Guidance::Actions, LearnerDemos::Actions(_)) => {}
            (Guidance::Actions, LearnerDemos::States(_)) if inferred => {}
            (_, LearnerDemos::None) => return Err(LearnError::NeedsDemos(method)),
            (Guidance::Actions, LearnerDemos::States(_)) => return Err(LearnError::DemoActionsNeeded(method)),
            (Guidance::StateOnly, LearnerDemos::Actions(_)) => {
                return Err(LearnError::Config(format!(
                    "{method} is state-only: build it from the state-only view of the demos"
                )))
            }
        }
        if let Some(found) = demos.task().filter(|_| method.uses_demos()) {
            if found != task {
                return Err(LearnError::DemoTask { expected: task, found });
            }
        }
        if cfg.ssil.k_neighbours == 0 || cfg.guidance.dex_k == 0 || cfg.ddpg.batch_size == 0 || cfg.ddpg.hidden == 0 {
            return Err(LearnError::Config("k_neighbours, dex_k, batch_size and hidden must be at least 1".into()));
        }
        let device = Device::Cpu;
        let kernels = Kernels::resolve(cfg.compute.kernels).map_err(LearnError::Config)?;
        let (o, a, h) = (task.obs_dim(), task.act_dim(), cfg.ddpg.hidden);
        let mut init = stream(cfg.seed, Stream::Init);
        let actor = Mlp::new(&[o + GOAL_DIM, h, h, h, a], kernels, &mut init, &device)?;
        let critic = Mlp::new(&[o + GOAL_DIM + a, h, h, h, 1], kernels, &mut init, &device)?;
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
            demo_labels: DemoLabels::Recorded,
        };
        if !method.uses_demos() {
            return Ok(learner);
        }
        // The demo states enter the normalisers once, as DEX's demo-buffer initialisation does
        // (50 HER-relabelled samples per episode), before they are keyed.
        let mut rng = stream(cfg.seed, Stream::Demos);
        let (observation, achieved, desired, episodes) = match &demos {
            LearnerDemos::States(d) => (&d.observation, &d.achieved_goal, &d.desired_goal, d.episodes),
            LearnerDemos::Actions(d) => (&d.observation, &d.achieved_goal, &d.desired_goal, d.episodes),
            LearnerDemos::None => unreachable!("checked above"),
        };
        for e in 0..episodes {
            learner.update_normalizers(&Episode::from_demo_arrays(task, observation, achieved, desired, e), &mut rng);
        }
        let (obs_norm, goal_norm) = (&learner.obs_norm, &learner.goal_norm);
        let action_based = |demos: Replay| match method {
            Method::Ddpgbc => Imitation::DemoBatch { demos, q_filter: true },
            Method::Col => Imitation::DemoBatch { demos, q_filter: false },
            Method::AcBc => Imitation::ActorBc { demos },
            Method::Dex => Imitation::Dex { demos },
            _ => unreachable!("the action-based methods"),
        };
        learner.imitation = match demos {
            LearnerDemos::States(d) if method.guidance() == Guidance::Actions => {
                learner.demo_labels = DemoLabels::Inferred { written: false };
                action_based(Replay::from_demo_states(&d))
            }
            LearnerDemos::States(d) => match method {
                Method::ActorSsil | Method::AcSsil => Imitation::Ssil {
                    labels: SsilLabels::new(d, &cfg.ssil, obs_norm, goal_norm),
                    critic: method == Method::AcSsil,
                },
                Method::AcStd => {
                    Imitation::Std { distances: TransitionDistances::new(d, &cfg.ssil, obs_norm, goal_norm) }
                }
                _ => unreachable!("the state-only methods"),
            },
            LearnerDemos::Actions(set) => {
                action_based(Replay::from_demos(&set).ok_or(LearnError::DemoActionsNeeded(method))?)
            }
            LearnerDemos::None => unreachable!("checked above"),
        };
        Ok(learner)
    }

    /// The transitions this learner's minibatches and normaliser updates draw: DEX's
    /// `her_seq`, else `her`.
    fn sampler(&self) -> Sampler {
        if self.cfg.method == Method::Dex {
            Sampler::HerSeq
        } else {
            Sampler::Her
        }
    }

    fn task(&self) -> Task {
        self.cfg.task
    }

    /// Adds 50 HER-relabelled (o, g) samples of `ep` to the normalisers (DEX's
    /// `update_normalizer`); `rekey` then moves the demo keys into the new space.
    pub fn update_normalizers(&mut self, ep: &Episode, rng: &mut Rng32) {
        let (sampler, p) = (self.sampler(), self.cfg.replay.her_future_p);
        crate::learn::norm::update_from_episode((&mut self.obs_norm, &mut self.goal_norm), ep, sampler, p, rng);
    }

    /// Re-keys the demo states in the current normalised space (SSIL and AC-STD; the
    /// demo-batch methods normalise each batch as it is drawn).
    pub fn rekey(&mut self) {
        match &mut self.imitation {
            Imitation::Ssil { labels, .. } => labels.rekey(&self.obs_norm, &self.goal_norm),
            Imitation::Std { distances } => distances.rekey(&self.obs_norm, &self.goal_norm),
            _ => {}
        }
    }

    /// The matcher over demo states (SSIL) or demo transitions (AC-STD); None otherwise.
    pub fn matcher(&self) -> Option<&Matcher> {
        match &self.imitation {
            Imitation::Ssil { labels, .. } => labels.matcher(),
            Imitation::Std { distances } => Some(distances.matcher()),
            _ => None,
        }
    }

    /// SSIL's pseudo labels (eq. 7) by the current target actor, for each batch of
    /// normalised rows; see `SsilLabels::labels`.
    pub fn pseudo_labels(&self, batches: &[&[f32]], now: &dyn Fn() -> f64) -> Result<(Vec<Tensor>, f64)> {
        match &self.imitation {
            Imitation::Ssil { labels, .. } => labels.labels(&self.actor_target, batches, now, &self.device),
            _ => Err(LearnError::Config(format!("{} has no SSIL labels", self.cfg.method))),
        }
    }

    /// Normalised inputs [norm_o(o), norm_g(g)] for a batch.
    pub fn inputs(&self, obs: &[f32], goals: &[f32]) -> Vec<f32> {
        crate::learn::norm::inputs(&self.obs_norm, &self.goal_norm, self.task().obs_dim(), obs, goals)
    }

    /// A snapshot of the actor for acting and export.
    pub fn policy(&self, steps: u64) -> Result<Policy> {
        let info = PolicyInfo { method: self.cfg.method.name().into(), steps, seed: self.cfg.seed };
        Ok(Policy::snapshot(self.task(), &self.actor, &self.obs_norm, &self.goal_norm, info)?)
    }

    /// Every trained tensor by name (networks, targets, Adam moments), for checkpoints.
    pub fn params(&self) -> Vec<(String, Var)> {
        let mut named = vec![];
        let mut add = |prefix: &str, vars: Vec<Var>| crate::learn::mlp::add_named(&mut named, prefix, vars);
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

    /// What runs once before the first gradient iteration: CoL's actor-only BC pre-training
    /// (`guidance.col_pretrain_steps` steps of mean d(π(s_E), a_E) on demo batches, then the
    /// actor target copied from the actor). Returns the last BC loss, or None.
    pub fn before_first_update(&mut self, rng: &mut Rng32, env_step: u64) -> Result<Option<f32>> {
        if self.cfg.method != Method::Col {
            return Ok(None);
        }
        let mut last = None;
        for _ in 0..self.cfg.guidance.col_pretrain_steps {
            let demo = self.tensors(self.demo_batch(Sampler::Her, rng)?)?;
            let pi = self.actor.forward(&demo.s)?.tanh()?;
            let loss = action_distance(&pi, &demo.a, DEX_DISTANCE)?.mean_all()?;
            last = Some(self.actor_step(&loss, "BC pre-training loss", env_step)?);
        }
        self.actor_target.load_vecs(&self.actor.to_vecs()?)?;
        Ok(last)
    }

    /// One gradient iteration of the method: for every method a critic step and an actor step
    /// on a replay batch, then Polyak on both targets.
    pub fn update(
        &mut self,
        replay: &Replay,
        rng: &mut Rng32,
        env_step: u64,
        now: &dyn Fn() -> f64,
    ) -> Result<UpdateStats> {
        match &self.imitation {
            Imitation::None | Imitation::Ssil { .. } => self.update_ssil(replay, rng, env_step, now),
            Imitation::DemoBatch { q_filter, .. } => {
                let q_filter = *q_filter;
                self.update_demo_batch(replay, rng, env_step, q_filter)
            }
            Imitation::ActorBc { .. } => self.update_actor_bc(replay, rng, env_step),
            Imitation::Dex { .. } => self.update_dex(replay, rng, env_step),
            Imitation::Std { .. } => self.update_std(replay, rng, env_step, now),
        }
    }

    /// The demo buffer of an action-based method.
    pub fn demo_buffer(&self) -> Option<&Replay> {
        match &self.imitation {
            Imitation::DemoBatch { demos, .. } | Imitation::ActorBc { demos } | Imitation::Dex { demos } => Some(demos),
            _ => None,
        }
    }

    pub fn demo_buffer_mut(&mut self) -> Option<&mut Replay> {
        match &mut self.imitation {
            Imitation::DemoBatch { demos, .. } | Imitation::ActorBc { demos } | Imitation::Dex { demos } => Some(demos),
            _ => None,
        }
    }

    /// A minibatch of the demo buffer (the action-based methods).
    fn demo_batch(&self, sampler: Sampler, rng: &mut Rng32) -> Result<Batch> {
        let demos = match &self.imitation {
            Imitation::DemoBatch { demos, .. } | Imitation::ActorBc { demos } | Imitation::Dex { demos } => demos,
            _ => return Err(LearnError::Config(format!("{} has no demo buffer", self.cfg.method))),
        };
        self.demo_labels.check_written(self.cfg.method)?;
        Ok(demos.sample_with(sampler, self.cfg.ddpg.batch_size, self.cfg.replay.her_future_p, rng))
    }

    fn tensors(&self, batch: Batch) -> Result<BatchTensors> {
        BatchTensors::new(batch, self.task(), |o, g| self.inputs(o, g), &self.device)
    }

    /// (a', Q'(s', a')) with a' = π'(s'), both targets, no gradient.
    fn target_next(&self, s2: &Tensor) -> Result<(Tensor, Tensor)> {
        let a2 = self.actor_target.forward_frozen(s2)?.tanh()?;
        let q2 = self.critic_target.forward_frozen(&Tensor::cat(&[s2, &a2], 1)?)?;
        Ok((a2, q2))
    }

    /// One critic step on MSE(Q(s, a), y); returns the loss.
    fn critic_step(&mut self, s: &Tensor, a: &Tensor, y: &Tensor, env_step: u64) -> Result<f32> {
        let q = self.critic.forward(&Tensor::cat(&[s, a], 1)?)?;
        let loss = (q - y)?.sqr()?.mean_all()?;
        let value = finite("critic loss", loss.to_scalar::<f32>()?, env_step)?;
        self.critic_opt.step(&loss.backward()?)?;
        Ok(value)
    }

    /// (π(s), Q(s, π(s))) with the gradient through π only.
    fn policy_and_q(&self, s: &Tensor) -> Result<(Tensor, Tensor)> {
        let pi = self.actor.forward(s)?.tanh()?;
        let q_pi = self.critic.forward_frozen(&Tensor::cat(&[s, &pi], 1)?)?;
        Ok((pi, q_pi))
    }

    fn actor_step(&mut self, loss: &Tensor, what: &'static str, env_step: u64) -> Result<f32> {
        let value = finite(what, loss.to_scalar::<f32>()?, env_step)?;
        self.actor_opt.step(&loss.backward()?)?;
        Ok(value)
    }

    fn polyak(&self) -> Result<()> {
        self.actor_target.polyak_from(&self.actor, self.cfg.ddpg.tau)?;
        self.critic_target.polyak_from(&self.critic, self.cfg.ddpg.tau)?;
        Ok(())
    }

    /// The replay batch's actor step: -mean Q(s, π(s)) + α mean d(π(s), label) + λ mean π²,
    /// the label term only where `labels` is given.
    fn replay_actor_step(
        &mut self,
        s: &Tensor,
        labels: Option<&Tensor>,
        alpha: f64,
        distance: ActionDistance,
        env_step: u64,
    ) -> Result<ActorStep> {
        let (pi, q_pi) = self.policy_and_q(s)?;
        let terms = actor_loss(&q_pi, &pi, labels, self.cfg.ddpg.action_l2, alpha, distance)?;
        let loss = self.actor_step(&terms.total, "actor loss", env_step)?;
        Ok(ActorStep { loss, q_mean: terms.q_mean.to_scalar::<f32>()?, label_distance: terms.label_distance()? })
    }

    /// How every DDPG-family iteration ends: Polyak on both targets, then what it measured.
    fn finish(&self, critic_loss: f32, actor: ActorStep, knn_seconds: f64) -> Result<UpdateStats> {
        self.polyak()?;
        Ok(UpdateStats {
            critic_loss,
            actor_loss: actor.loss,
            q_mean: actor.q_mean,
            ssil_distance: actor.label_distance,
            knn_seconds,
        })
    }

    /// Base AC, Actor-SSIL and AC-SSIL.
    fn update_ssil(
        &mut self,
        replay: &Replay,
        rng: &mut Rng32,
        env_step: u64,
        now: &dyn Fn() -> f64,
    ) -> Result<UpdateStats> {
        let cfg = &self.cfg;
        let alpha = cfg.ssil.ssil_weight as f64;
        let (ssil_actor, ssil_critic) = match &self.imitation {
            Imitation::Ssil { critic, .. } => (true, *critic),
            _ => (false, false),
        };
        let b = self.tensors(replay.sample(cfg.ddpg.batch_size, cfg.replay.her_future_p, rng))?;

        // Critic, eq. 9: y = clamp(r + γ (Q'(s', a') - α d(a', a_SSIL(s'))), -clip, 0), a' = π'(s').
        let (a2, q2) = self.target_next(&b.s2)?;
        // Both label sets at once: the target actor is fixed until the Polyak step below.
        let (labels, labels2, knn_seconds) = match (&self.imitation, cfg.ssil.memory) {
            (Imitation::Ssil { labels, .. }, SsilMemory::Batch) => {
                let t0 = now();
                let demo = labels
                    .demo_batch(cfg.ddpg.batch_size, cfg.replay.her_future_p, rng)
                    .ok_or_else(|| LearnError::Config("the batch memory holds no demo states".into()))?;
                let inputs = |o: &[f32], g: &[f32]| self.inputs(o, g);
                let wanted = (ssil_actor.then_some(&b.s_rows[..]), ssil_critic.then_some(&b.s2_rows[..]));
                let (l, l2) = labels.batch_labels(&self.actor_target, &demo, &inputs, wanted, &self.device)?;
                (l, l2, now() - t0)
            }
            _ => {
                let wanted: Vec<&[f32]> = [(ssil_critic, &b.s2_rows), (ssil_actor, &b.s_rows)]
                    .into_iter()
                    .filter_map(|(used, rows)| used.then_some(rows.as_slice()))
                    .collect();
                let (mut sets, knn) = if wanted.is_empty() { (vec![], 0.0) } else { self.pseudo_labels(&wanted, now)? };
                let labels = if ssil_actor { sets.pop() } else { None };
                (labels, if ssil_critic { sets.pop() } else { None }, knn)
            }
        };
        let clip = if ssil_critic { cfg.ssil.critic_clip } else { cfg.ddpg.clip_return };
        let y = match (&labels2, cfg.ssil.penalty) {
            (Some(l2), PenaltyPlacement::Undiscounted) => {
                let penalty = (action_distance(&a2, l2, cfg.ssil.distance)? * alpha)?;
                critic_target_penalised(&b.r, &q2, &penalty, cfg.ddpg.gamma, clip)?
            }
            _ => critic_target(
                &b.r,
                &q2,
                labels2.as_ref().map(|l| (&a2, l)),
                cfg.ddpg.gamma,
                alpha,
                clip,
                cfg.ssil.distance,
            )?,
        };
        let critic_loss = self.critic_step(&b.s, &b.a, &y, env_step)?;

        // Actor, eq. 8: -mean Q(s, π(s)) + α mean d(π(s), a_SSIL(s)) + λ mean π(s)².
        let distance = self.cfg.ssil.distance;
        let actor = self.replay_actor_step(&b.s, labels.as_ref(), alpha, distance, env_step)?;
        self.finish(critic_loss, actor, knn_seconds)
    }

    /// Base AC's critic step on `b` (y = clamp(r + γ Q'(s', π'(s')), -clip_return, 0)).
    fn base_critic_step(&mut self, b: &BatchTensors, env_step: u64) -> Result<f32> {
        let cfg = &self.cfg;
        let (_, q2) = self.target_next(&b.s2)?;
        let y = critic_target(&b.r, &q2, None, cfg.ddpg.gamma, 0.0, cfg.ddpg.clip_return, cfg.ssil.distance)?;
        self.critic_step(&b.s, &b.a, &y, env_step)
    }

    /// DDPGBC and CoL (§4.2, §4.3): (a) the replay batch as Base AC; (b) a demo batch: a
    /// critic step, then an actor step with -mean[Q - w m d(π(s_E), a_E)] + λ mean π²,
    /// m the Q-filter by the target critic (DDPGBC) or 1 (CoL); (c) Polyak. Losses and Q are
    /// (a)'s, as the DEX code logs them.
    fn update_demo_batch(
        &mut self,
        replay: &Replay,
        rng: &mut Rng32,
        env_step: u64,
        use_q_filter: bool,
    ) -> Result<UpdateStats> {
        let (bs, p, l2) = (self.cfg.ddpg.batch_size, self.cfg.replay.her_future_p, self.cfg.ddpg.action_l2);
        let b = self.tensors(replay.sample(bs, p, rng))?;
        let critic_loss = self.base_critic_step(&b, env_step)?;
        let actor = self.replay_actor_step(&b.s, None, 0.0, DEX_DISTANCE, env_step)?;

        let e = self.tensors(self.demo_batch(Sampler::Her, rng)?)?;
        self.base_critic_step(&e, env_step)?;
        let (pi_e, q_pi_e) = self.policy_and_q(&e.s)?;
        let filter = if use_q_filter {
            let q_demo = self.critic_target.forward_frozen(&Tensor::cat(&[&e.s, &e.a], 1)?)?;
            let q_policy = self.critic_target.forward_frozen(&Tensor::cat(&[&e.s, &pi_e.detach()], 1)?)?;
            Some(q_filter(&q_demo, &q_policy)?)
        } else {
            None
        };
        let w = self.cfg.guidance.weight as f64;
        let bc = demo_actor_loss(&q_pi_e, &pi_e, &e.a, filter.as_ref(), w, l2, DEX_DISTANCE)?;
        let label_distance = bc.label_distance()?;
        self.actor_step(&bc.total, "demo actor loss", env_step)?;
        self.finish(critic_loss, ActorStep { label_distance, ..actor }, 0.0)
    }

    /// AC-BC: Base AC's critic step; one actor step on Base AC's loss over the replay batch
    /// plus w mean d(π(s_E), a_E) over a demo batch; Polyak.
    fn update_actor_bc(&mut self, replay: &Replay, rng: &mut Rng32, env_step: u64) -> Result<UpdateStats> {
        let (bs, p, l2) = (self.cfg.ddpg.batch_size, self.cfg.replay.her_future_p, self.cfg.ddpg.action_l2);
        let b = self.tensors(replay.sample(bs, p, rng))?;
        let critic_loss = self.base_critic_step(&b, env_step)?;
        let e = self.tensors(self.demo_batch(Sampler::Her, rng)?)?;
        let (pi, q_pi) = self.policy_and_q(&b.s)?;
        let terms = actor_loss(&q_pi, &pi, None, l2, 0.0, DEX_DISTANCE)?;
        let pi_e = self.actor.forward(&e.s)?.tanh()?;
        let bc = action_distance(&pi_e, &e.a, DEX_DISTANCE)?.mean_all()?;
        let total = (&terms.total + (&bc * self.cfg.guidance.weight as f64)?)?;
        let loss = self.actor_step(&total, "actor loss", env_step)?;
        let actor =
            ActorStep { loss, q_mean: terms.q_mean.to_scalar::<f32>()?, label_distance: bc.to_scalar::<f32>()? };
        self.finish(critic_loss, actor, 0.0)
    }

    /// DEX (§4.4): replay and demo batches from `her_seq`; ã(s) propagates a_E over the demo
    /// batch's s_E, ã'(s') propagates a'_E over its s'_E. Critic: y = clamp(r + γ Q'(s', a')
    /// - w d(ã'(s'), a'), -critic_clip, 0); actor: -mean[Q - w d(π(s), ã(s))] + λ mean π².
    fn update_dex(&mut self, replay: &Replay, rng: &mut Rng32, env_step: u64) -> Result<UpdateStats> {
        let (bs, p) = (self.cfg.ddpg.batch_size, self.cfg.replay.her_future_p);
        let (d, a_dim, k) = (self.task().obs_dim() + GOAL_DIM, self.task().act_dim(), self.cfg.guidance.dex_k);
        let w = self.cfg.guidance.weight as f64;
        let b = self.tensors(replay.sample_with(Sampler::HerSeq, bs, p, rng))?;
        let demo = self.demo_batch(Sampler::HerSeq, rng)?;
        let keys = self.inputs(&demo.obs, &demo.goal);
        let keys_next = self.inputs(&demo.obs_next, &demo.goal);
        let label = |rows: &[f32], keys: &[f32], values: &[f32]| {
            Tensor::from_vec(softmin_propagate(rows, keys, values, d, a_dim, k), (bs, a_dim), &self.device)
        };
        let labels = label(&b.s_rows, &keys, &demo.actions)?;
        let labels2 = label(&b.s2_rows, &keys_next, &demo.actions_next)?;

        let (a2, q2) = self.target_next(&b.s2)?;
        let penalty = (action_distance(&labels2, &a2, DEX_DISTANCE)? * w)?;
        let y = critic_target_penalised(&b.r, &q2, &penalty, self.cfg.ddpg.gamma, self.cfg.guidance.critic_clip)?;
        let critic_loss = self.critic_step(&b.s, &b.a, &y, env_step)?;
        let actor = self.replay_actor_step(&b.s, Some(&labels), w, DEX_DISTANCE, env_step)?;
        self.finish(critic_loss, actor, 0.0)
    }

    /// AC-STD (`ac-ssil.md`): y = clamp(r + γ Q'(s', π'(s')) - α d_STD, -critic_clip, 0);
    /// the actor is Base AC's.
    fn update_std(
        &mut self,
        replay: &Replay,
        rng: &mut Rng32,
        env_step: u64,
        now: &dyn Fn() -> f64,
    ) -> Result<UpdateStats> {
        let (bs, p) = (self.cfg.ddpg.batch_size, self.cfg.replay.her_future_p);
        let b = self.tensors(replay.sample(bs, p, rng))?;
        let Imitation::Std { distances } = &self.imitation else { unreachable!("update_std is AC-STD's") };
        let t0 = now();
        let d_std = distances.distances(&b.s_rows, &b.s2_rows);
        let knn_seconds = now() - t0;
        let mean_d_std = d_std.iter().sum::<f32>() / d_std.len().max(1) as f32;
        let penalty = (Tensor::from_vec(d_std, (bs, 1), &self.device)? * self.cfg.guidance.weight as f64)?;
        let (_, q2) = self.target_next(&b.s2)?;
        let y = critic_target_penalised(&b.r, &q2, &penalty, self.cfg.ddpg.gamma, self.cfg.guidance.critic_clip)?;
        let critic_loss = self.critic_step(&b.s, &b.a, &y, env_step)?;
        let actor = self.replay_actor_step(&b.s, None, 0.0, DEX_DISTANCE, env_step)?;
        self.finish(critic_loss, ActorStep { label_distance: mean_d_std, ..actor }, knn_seconds)
    }
}
