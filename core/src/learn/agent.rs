//! One learner for Base AC, Actor-SSIL and AC-SSIL: DDPG + HER with switches for the SSIL
//! terms (paper §III, eq. 7-9; `../shared/spec/ac-ssil.md`), and the episode loop around it.

use candle_core::{Device, Tensor, D};
use serde::{Deserialize, Serialize};

use crate::config::{ActionDistance, Config, MatchSpace, Method};
use crate::demos::{DemoSet, StateDemos, STATES_PER_EPISODE};
use crate::env::{Env, Task, GOAL_DIM, MAX_STEPS};
use crate::learn::knn::{demo_keys, Matcher};
use crate::learn::mlp::{Adam, Mlp};
use crate::learn::norm::Normalizer;
use crate::learn::policy::{Dense, Policy, PolicyInfo};
use crate::learn::replay::{Episode, Replay};
use crate::rollout::Driver;
use crate::seed::{stream, Rng32, Stream};

#[derive(Debug, thiserror::Error)]
pub enum LearnError {
    #[error("tensor error: {0}")]
    Tensor(#[from] candle_core::Error),
    #[error("{what} became {value} at env step {step}; stopping (the last checkpoint is intact)")]
    NonFinite { what: &'static str, value: f32, step: u64 },
    #[error("method {0} needs demonstrations; pass --demos or use the shipped ones")]
    NeedsDemos(Method),
    #[error("the demos are for {found}, but the run is on {expected}")]
    DemoTask { expected: Task, found: Task },
    #[error("invalid config: {0}")]
    Config(String),
    #[error("replay.demos = \"recorded\" needs a demo file with actions; this one is state-only (use replay.demos = \"none\")")]
    DemoActionsMissing,
}

pub type Result<T> = core::result::Result<T, LearnError>;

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

/// Actor, critic, their targets and optimisers, the normalisers and the demo matcher.
pub struct Agent {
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
    demos: Option<StateDemos>,
    matcher: Option<Matcher>,
}

impl Agent {
    pub fn new(cfg: &Config, demos: Option<StateDemos>) -> Result<Agent> {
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
        let mut agent = Agent {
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
            demos: if cfg.method.uses_demos() { demos } else { None },
            matcher: None,
        };
        // The demo states enter the normalisers once, as DEX's demo-buffer initialisation does
        // (50 HER-relabelled samples per episode).
        if let Some(d) = agent.demos.take() {
            let mut rng = stream(cfg.seed, Stream::Demos);
            for e in 0..d.episodes {
                agent.update_normalizers(&demo_episode(&d, e), &mut rng);
            }
            agent.demos = Some(d);
        }
        agent.rebuild_matcher();
        Ok(agent)
    }

    fn task(&self) -> Task {
        self.cfg.task
    }

    /// Adds 50 HER-relabelled (o, g) samples of `ep` to the normalisers (DEX's
    /// `update_normalizer`), then re-keys the matcher in the new space.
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

    /// Re-keys the demo states in the current normalised space (kiddo tree rebuilt).
    pub fn rebuild_matcher(&mut self) {
        let Some(d) = &self.demos else { return };
        let (om, os) = self.obs_norm.stats_f32();
        let (gm, gs) = self.goal_norm.stats_f32();
        let (keys, dim) = demo_keys(d, (&om, &os), (&gm, &gs), self.cfg.ssil.match_space);
        self.matcher = Some(Matcher::new(keys, dim, self.cfg.ssil.knn));
    }

    /// The matcher over demo states (None for Base AC).
    pub fn matcher(&self) -> Option<&Matcher> {
        self.matcher.as_ref()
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

    /// SSIL pseudo labels, eq. 7: a_SSIL(s) = (1/K) Σ_{s_E ∈ kNN(s)} π'(s_E), with the target
    /// actor and no gradient, for each batch of normalised [o, g] rows in `batches`. One
    /// target-actor forward covers every batch, over the distinct neighbours only (many
    /// queries share demo states), and seconds spent in the k-NN search come back beside.
    pub fn pseudo_labels(&self, batches: &[&[f32]], now: &dyn Fn() -> f64) -> Result<(Vec<Tensor>, f64)> {
        let matcher = self.matcher.as_ref().expect("SSIL methods build a matcher");
        let d = self.task().obs_dim() + GOAL_DIM;
        let o = self.task().obs_dim();
        let k = self.cfg.ssil.k_neighbours.min(matcher.len());
        if k == 0 {
            return Err(LearnError::Config("SSIL needs at least one demo state to match".into()));
        }
        let obs_only = self.cfg.ssil.match_space == MatchSpace::Obs;
        // One search for every batch's queries.
        let t0 = now();
        let keys: Vec<f32> = if obs_only {
            batches.iter().flat_map(|rows| rows.chunks_exact(d)).flat_map(|row| row[..o].to_vec()).collect()
        } else {
            batches.concat()
        };
        let mut neighbours = matcher.nearest_batch(&keys, k).into_iter();
        let knn = now() - t0;
        // Rows fed to the target actor, and for each batch the row of every (query, neighbour).
        let (mut x, mut rows) = (vec![], 0usize);
        let mut row_of_demo = vec![u32::MAX; matcher.len()];
        let mut gathers = vec![];
        for inputs in batches {
            let mut gather = Vec::with_capacity(inputs.len() / d * k);
            for (query, nn) in inputs.chunks_exact(d).zip(neighbours.by_ref()) {
                for (_, j) in nn {
                    if obs_only {
                        // Keys hold only the observation; the label is for the query's goal,
                        // so each (query, neighbour) is its own row.
                        x.extend_from_slice(matcher.key(j));
                        x.extend_from_slice(&query[o..]);
                    } else if row_of_demo[j] == u32::MAX {
                        row_of_demo[j] = rows as u32;
                        x.extend_from_slice(matcher.key(j));
                    } else {
                        gather.push(row_of_demo[j]);
                        continue;
                    }
                    gather.push(rows as u32);
                    rows += 1;
                }
            }
            gathers.push(gather);
        }
        let x = Tensor::from_vec(x, (rows, d), &self.device)?;
        let actions = self.actor_target.forward_frozen(&x)?.tanh()?.detach();
        let labels = gathers
            .into_iter()
            .map(|gather| {
                let b = gather.len() / k;
                let index = Tensor::from_vec(gather, b * k, &self.device)?;
                Ok(actions.index_select(&index, 0)?.reshape((b, k, self.task().act_dim()))?.mean(1)?)
            })
            .collect::<Result<_>>()?;
        Ok((labels, knn))
    }

    /// One gradient iteration: critic step, actor step, Polyak on both targets.
    pub fn update(&mut self, replay: &Replay, rng: &mut Rng32, env_step: u64, now: &dyn Fn() -> f64) -> Result<UpdateStats> {
        let cfg = &self.cfg;
        let (bs, a_dim) = (cfg.ddpg.batch_size, self.task().act_dim());
        let d = self.task().obs_dim() + GOAL_DIM;
        let alpha = cfg.ssil.ssil_weight as f64;
        let ssil_actor = matches!(cfg.method, Method::ActorSsil | Method::AcSsil);
        let ssil_critic = cfg.method == Method::AcSsil;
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

/// d(a, b) per row as a [B, 1] tensor: ||a - b||² / A, or ||a - b||₂.
pub fn action_distance(a: &Tensor, b: &Tensor, kind: ActionDistance) -> Result<Tensor> {
    let sq = (a - b)?.sqr()?.sum_keepdim(D::Minus1)?;
    Ok(match kind {
        ActionDistance::SquaredMean => (sq / a.dim(D::Minus1)? as f64)?,
        // The epsilon keeps the gradient finite where the two actions coincide.
        ActionDistance::Euclidean => (sq + 1e-12)?.sqrt()?,
    })
}

/// The critic's regression target, eq. 9 (no gradient):
/// y = clamp(r + γ (Q'(s', a') - α d(a', a_SSIL(s'))), -clip, 0); without the SSIL pair,
/// Base AC's y = clamp(r + γ Q'(s', a'), -clip, 0). No done mask: episodes end by time limit.
pub fn critic_target(
    r: &Tensor,
    q_next: &Tensor,
    ssil: Option<(&Tensor, &Tensor)>,
    gamma: f32,
    alpha: f64,
    clip: f32,
    kind: ActionDistance,
) -> Result<Tensor> {
    let mut q = q_next.clone();
    if let Some((a_next, labels_next)) = ssil {
        q = (q - (action_distance(a_next, labels_next, kind)? * alpha)?)?;
    }
    Ok(((q * gamma as f64)? + r)?.clamp(-clip, 0.0)?.detach())
}

/// The actor's loss terms, eq. 8.
pub struct ActorLoss {
    /// -mean Q(s, π(s)) + λ mean π(s)² + α mean d(π(s), a_SSIL(s)).
    pub total: Tensor,
    pub q_mean: Tensor,
    pub ssil_distance: Option<Tensor>,
}

pub fn actor_loss(
    q_pi: &Tensor,
    pi: &Tensor,
    labels: Option<&Tensor>,
    action_l2: f32,
    alpha: f64,
    kind: ActionDistance,
) -> Result<ActorLoss> {
    let q_mean = q_pi.mean_all()?;
    let mut total = ((pi.sqr()?.mean_all()? * action_l2 as f64)? - &q_mean)?;
    let mut ssil_distance = None;
    if let Some(labels) = labels {
        let d = action_distance(pi, labels, kind)?.mean_all()?;
        total = (total + (&d * alpha)?)?;
        ssil_distance = Some(d);
    }
    Ok(ActorLoss { total, q_mean, ssil_distance })
}

fn finite(what: &'static str, value: f32, step: u64) -> Result<f32> {
    if value.is_finite() {
        Ok(value)
    } else {
        Err(LearnError::NonFinite { what, value, step })
    }
}

/// A demo episode in the learner's episode layout (goals of steps 0..50; no actions).
fn demo_episode(d: &StateDemos, e: usize) -> Episode {
    episode_states(d.task, &d.observation, &d.achieved_goal, &d.desired_goal, e)
}

/// Episode `e` of flat [E, 51, ·] demo arrays, without actions; g is the first 50 goals.
fn episode_states(task: Task, observation: &[f32], achieved: &[f32], desired: &[f32], e: usize) -> Episode {
    let o = task.obs_dim();
    let s = STATES_PER_EPISODE;
    Episode {
        obs: observation[e * s * o..(e + 1) * s * o].to_vec(),
        ag: achieved[e * s * 3..(e + 1) * s * 3].to_vec(),
        g: desired[e * s * 3..(e * s + MAX_STEPS) * 3].to_vec(),
        actions: vec![],
    }
}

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
}

/// The training loop's state: everything a checkpoint must hold.
pub struct Trainer {
    pub agent: Agent,
    pub replay: Replay,
    pub streams: Streams,
    pub env_steps: u64,
    pub episodes: u64,
    env: Env,
}

impl Trainer {
    pub fn new(cfg: &Config, demos: Option<StateDemos>) -> Result<Trainer> {
        Ok(Trainer {
            agent: Agent::new(cfg, demos)?,
            replay: Replay::new(cfg.task, cfg.replay.capacity),
            streams: Streams::new(cfg.seed),
            env_steps: 0,
            episodes: 0,
            env: Env::new(cfg.task),
        })
    }

    pub fn cfg(&self) -> &Config {
        &self.agent.cfg
    }

    /// `replay.demos = "recorded"`: stores every demo episode, actions included, in
    /// the replay buffer before training, as DEX's `init_buffer` does. A method without SSIL
    /// has not seen the demo states yet, so they enter its normalisers here, once.
    pub fn store_demo_transitions(&mut self, set: &DemoSet) -> Result<()> {
        if set.task != self.cfg().task {
            return Err(LearnError::DemoTask { expected: self.cfg().task, found: set.task });
        }
        let actions = set.action.as_ref().ok_or(LearnError::DemoActionsMissing)?;
        let a = set.task.act_dim();
        let mut norm_rng = stream(self.cfg().seed, Stream::Demos);
        for e in 0..set.episodes {
            let mut ep = episode_states(set.task, &set.observation, &set.achieved_goal, &set.desired_goal, e);
            ep.actions = actions[e * MAX_STEPS * a..(e + 1) * MAX_STEPS * a].to_vec();
            self.replay.store(&ep, &mut self.streams.replay);
            if !self.cfg().method.uses_demos() {
                self.agent.update_normalizers(&ep, &mut norm_rng);
            }
        }
        if self.cfg().replay.keep_demos {
            self.replay.pin(set.episodes).map_err(LearnError::Config)?;
        }
        self.agent.rebuild_matcher();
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
        self.agent.cfg.replay.keep_demos = true;
        Ok(())
    }

    /// One episode: roll out (random in the seed phase, else π + noise), store, update the
    /// normalisers and the matcher, then the gradient iterations.
    pub fn train_episode(&mut self, now: &dyn Fn() -> f64) -> Result<EpisodeOutcome> {
        let task = self.cfg().task;
        let seed_phase = self.episodes < self.cfg().train.seed_episodes;
        let policy = self.agent.policy(self.env_steps)?;
        let sigma = self.cfg().ddpg.noise_eps;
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
                policy.explore(&obs.observation, &obs.desired_goal, sigma, &mut self.streams.noise)
            };
            let step = self.env.step(&action).expect("actions are clipped and finite");
            ep.actions.extend_from_slice(&action);
            out.episode_return += step.reward;
            out.success = step.success;
            obs = step.obs;
        }
        ep.obs.extend_from_slice(&obs.observation);
        ep.ag.extend_from_slice(&obs.achieved_goal);
        self.replay.store(&ep, &mut self.streams.replay);
        self.agent.update_normalizers(&ep, &mut self.streams.norm);
        self.agent.rebuild_matcher();
        self.env_steps += MAX_STEPS as u64;
        self.episodes += 1;
        let t1 = now();
        out.rollout_seconds = t1 - t0;
        if !seed_phase {
            let n = self.cfg().train.updates_per_episode;
            let mut sum = UpdateStats::default();
            for _ in 0..n {
                let s = self.agent.update(&self.replay, &mut self.streams.replay, self.env_steps, now)?;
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

    pub fn done(&self) -> bool {
        self.env_steps >= self.cfg().train.steps
    }
}

/// One step of an evaluation episode, for traces.
pub struct EvalStep<'a> {
    pub episode: usize,
    pub t: usize,
    pub observation: &'a [f32],
    pub desired_goal: &'a [f32; 3],
    pub action: &'a [f32],
    pub reward: f32,
    pub success: bool,
}

/// Runs `episodes` deterministic episodes of `task` driven by `driver` with seeds from the
/// `Eval` stream of `seed` (the same episodes at every evaluation), calling `on_step` after
/// each step. Returns (success rate at the final step, mean return), or the env's refusal of
/// an action (a policy whose finite weights still overflow to NaN).
pub fn evaluate_with(
    task: Task,
    driver: Driver<'_>,
    episodes: usize,
    seed: u64,
    on_step: &mut dyn FnMut(EvalStep<'_>),
) -> core::result::Result<(f64, f64), crate::env::EnvError> {
    let mut env = Env::new(task);
    let (mut wins, mut total) = (0usize, 0.0f64);
    for episode in 0..episodes {
        let episode_seed = eval_episode_seed(seed, episode);
        let mut obs = env.reset(episode_seed);
        let mut act = driver.for_episode(&env, episode_seed);
        let mut success = false;
        for t in 0..MAX_STEPS {
            let action = act(&obs);
            let step = env.step(&action)?;
            on_step(EvalStep {
                episode,
                t,
                observation: &obs.observation,
                desired_goal: &obs.desired_goal,
                action: &action,
                reward: step.reward,
                success: step.success,
            });
            total += step.reward as f64;
            success = step.success;
            obs = step.obs;
        }
        wins += success as usize;
    }
    Ok((wins as f64 / episodes.max(1) as f64, total / episodes.max(1) as f64))
}

/// The env seed of evaluation episode `episode` under `seed`: the `episode`-th draw of the
/// seed's Eval stream. The playground resets with it, so its episode for seed s is episode 0
/// of `acssil eval --seed s`.
pub fn eval_episode_seed(seed: u64, episode: usize) -> u64 {
    let mut seeds = stream(seed, Stream::Eval);
    (0..episode).for_each(|_| {
        seeds.next_u64();
    });
    seeds.next_u64()
}

/// `evaluate_with` without a trace.
pub fn evaluate(policy: &Policy, episodes: usize, seed: u64) -> core::result::Result<(f64, f64), crate::env::EnvError> {
    evaluate_with(policy.task, Driver::Policy(policy), episodes, seed, &mut |_| {})
}
