//! The SAC backbone (`../shared/spec/surrol-dex-reference.md` §3.4, §4.5) and the methods on
//! it: AWAC (§4.7) and AMP (§4.8). A tanh-squashed Gaussian actor, twin critics with one
//! target each (no actor target), a learnable temperature; the policy exports tanh(μ), so
//! evaluation, the Python reader and the playground read it as they read a DDPG actor.

use candle_core::{Device, Tensor, Var};

use crate::config::{Config, DemoReplay, Method};
use crate::demos::LearnerDemos;
use crate::env::{Task, GOAL_DIM};
use crate::learn::ddpg::{BatchTensors, UpdateStats};
use crate::learn::error::{finite, LearnError, Result};
use crate::learn::kernels::Kernels;
use crate::learn::losses::{amp_style_reward, awac_weights, squashed_log_prob, LOG_STD_MAX, LOG_STD_MIN};
use crate::learn::mlp::{Adam, Mlp};
use crate::learn::norm::Normalizer;
use crate::learn::policy::{Policy, PolicyInfo};
use crate::learn::replay::{DemoLabels, Episode, Replay, Sampler};
use crate::seed::{stream, Rng32, Stream};

/// What the SAC backbone adds per method.
enum SacMethod {
    /// AWAC: offline steps on the demo buffer before the first online update; the actor
    /// regresses dataset actions weighted by their advantage; no entropy term.
    Awac { demos: Replay },
    /// AMP: a discriminator on normalised [o, g] states, trained on demo states against
    /// replayed ones (LSGAN with a gradient penalty), its style reward optionally added.
    Amp { demos: Replay, disc: Mlp, disc_opt: Adam },
}

/// Actor, twin critics and their targets, temperature, normalisers and the method's part.
pub struct Sac {
    pub cfg: Config,
    device: Device,
    /// Outputs [μ, raw log σ], 2A wide.
    pub actor: Mlp,
    pub critic1: Mlp,
    pub critic2: Mlp,
    pub critic1_target: Mlp,
    pub critic2_target: Mlp,
    pub actor_opt: Adam,
    /// Over both critics' parameters.
    pub critic_opt: Adam,
    pub log_alpha: Var,
    pub alpha_opt: Adam,
    pub obs_norm: Normalizer,
    pub goal_norm: Normalizer,
    method: SacMethod,
    /// Where AWAC's demo buffer gets its actions.
    pub demo_labels: DemoLabels,
}

impl Sac {
    pub fn new(cfg: &Config, demos: LearnerDemos) -> Result<Sac> {
        let task = cfg.task;
        // AWAC reads the demo actions; AMP only the demo states (`Method::guidance`).
        let inferred = cfg.replay.demos == DemoReplay::Inferred;
        let mut demo_labels = DemoLabels::Recorded;
        let (demo_buffer, states) = match (cfg.method, demos) {
            (Method::Awac, LearnerDemos::Actions(set)) => {
                (Replay::from_demos(&set).ok_or(LearnError::DemoActionsNeeded(cfg.method))?, set.into_state_only())
            }
            // Under replay.demos = "inferred", the offline phase waits for the
            // inverse-dynamics model's labels (written before the first update).
            (Method::Awac, LearnerDemos::States(d)) if inferred => {
                demo_labels = DemoLabels::Inferred { written: false };
                (Replay::from_demo_states(&d), d)
            }
            (Method::Amp, LearnerDemos::States(d)) => (Replay::from_demo_states(&d), d),
            (_, LearnerDemos::None) => return Err(LearnError::NeedsDemos(cfg.method)),
            (Method::Awac, _) => return Err(LearnError::DemoActionsNeeded(cfg.method)),
            (m, _) => {
                return Err(LearnError::Config(format!(
                    "{m} takes the demos through its own view (LearnerDemos::for_method)"
                )))
            }
        };
        if states.task != task {
            return Err(LearnError::DemoTask { expected: task, found: states.task });
        }
        if cfg.ddpg.batch_size == 0 || cfg.ddpg.hidden == 0 {
            return Err(LearnError::Config("batch_size and hidden must be at least 1".into()));
        }
        let device = Device::Cpu;
        let kernels = Kernels::resolve(cfg.compute.kernels).map_err(LearnError::Config)?;
        let (o, a, h) = (task.obs_dim(), task.act_dim(), cfg.ddpg.hidden);
        let lr = cfg.sac.lr;
        let mut init = stream(cfg.seed, Stream::Init);
        let actor = Mlp::new(&[o + GOAL_DIM, h, h, h, 2 * a], kernels, &mut init, &device)?;
        let critic1 = Mlp::new(&[o + GOAL_DIM + a, h, h, h, 1], kernels, &mut init, &device)?;
        let critic2 = Mlp::new(&[o + GOAL_DIM + a, h, h, h, 1], kernels, &mut init, &device)?;
        let log_alpha = Var::from_tensor(&Tensor::new(&[cfg.sac.init_temperature.ln() as f32], &device)?)?;
        let method = match cfg.method {
            Method::Awac => SacMethod::Awac { demos: demo_buffer },
            Method::Amp => {
                let disc = Mlp::new(&[o + GOAL_DIM, h, h, 1], kernels, &mut init, &device)?;
                let disc_opt = Adam::new(disc.vars(), cfg.sac.disc_lr)?;
                SacMethod::Amp { demos: demo_buffer, disc, disc_opt }
            }
            m => return Err(LearnError::Config(format!("{m} is not a SAC-backbone method"))),
        };
        let critic_vars = [critic1.vars(), critic2.vars()].concat();
        let mut learner = Sac {
            critic1_target: critic1.duplicate()?,
            critic2_target: critic2.duplicate()?,
            actor_opt: Adam::new(actor.vars(), lr)?,
            critic_opt: Adam::new(critic_vars, lr)?,
            alpha_opt: Adam::new(vec![log_alpha.clone()], cfg.sac.alpha_lr)?,
            log_alpha,
            actor,
            critic1,
            critic2,
            obs_norm: Normalizer::new(o),
            goal_norm: Normalizer::new(GOAL_DIM),
            cfg: cfg.clone(),
            device,
            method,
            demo_labels,
        };
        // The demo states enter the normalisers once, as in the DDPG backbone.
        let mut rng = stream(cfg.seed, Stream::Demos);
        for e in 0..states.episodes {
            learner.update_normalizers(&Episode::demo_states(&states, e), &mut rng);
        }
        Ok(learner)
    }

    fn task(&self) -> Task {
        self.cfg.task
    }

    /// As `Ddpg::update_normalizers` (the `her` sampler).
    pub fn update_normalizers(&mut self, ep: &Episode, rng: &mut Rng32) {
        let p = self.cfg.replay.her_future_p;
        crate::learn::norm::update_from_episode((&mut self.obs_norm, &mut self.goal_norm), ep, Sampler::Her, p, rng);
    }

    pub fn inputs(&self, obs: &[f32], goals: &[f32]) -> Vec<f32> {
        crate::learn::norm::inputs(&self.obs_norm, &self.goal_norm, self.task().obs_dim(), obs, goals)
    }

    /// The exported policy: the μ half of the last layer, so that `Policy::act` is tanh(μ).
    pub fn policy(&self, steps: u64) -> Result<Policy> {
        let mut p = self.full_policy(steps)?;
        let a = self.task().act_dim();
        let last = p.layers.last_mut().expect("4 layers");
        last.weight.truncate(a * last.fan_in);
        last.bias.truncate(a);
        last.fan_out = a;
        Ok(p)
    }

    /// Both heads (2A outputs), for exploration.
    pub fn full_policy(&self, steps: u64) -> Result<Policy> {
        let info = PolicyInfo { method: self.cfg.method.name().into(), steps, seed: self.cfg.seed };
        Ok(Policy::snapshot(self.task(), &self.actor, &self.obs_norm, &self.goal_norm, info)?)
    }

    pub fn params(&self) -> Vec<(String, Var)> {
        let mut named = vec![];
        let mut add = |prefix: &str, vars: Vec<Var>| crate::learn::mlp::add_named(&mut named, prefix, vars);
        add("actor", self.actor.vars());
        add("critic1", self.critic1.vars());
        add("critic2", self.critic2.vars());
        add("critic1_target", self.critic1_target.vars());
        add("critic2_target", self.critic2_target.vars());
        add("log_alpha", vec![self.log_alpha.clone()]);
        for (name, opt) in self.optimizers() {
            add(&format!("{name}.m"), opt.m.clone());
            add(&format!("{name}.v"), opt.v.clone());
        }
        if let SacMethod::Amp { disc, .. } = &self.method {
            add("disc", disc.vars());
        }
        named
    }

    /// Every optimiser by name (their moments are in `params`, their step counts in checkpoints).
    pub fn optimizers(&self) -> Vec<(&'static str, &Adam)> {
        let mut all =
            vec![("actor_opt", &self.actor_opt), ("critic_opt", &self.critic_opt), ("alpha_opt", &self.alpha_opt)];
        if let SacMethod::Amp { disc_opt, .. } = &self.method {
            all.push(("disc_opt", disc_opt));
        }
        all
    }

    pub fn optimizers_mut(&mut self) -> Vec<(&'static str, &mut Adam)> {
        let mut all = vec![
            ("actor_opt", &mut self.actor_opt),
            ("critic_opt", &mut self.critic_opt),
            ("alpha_opt", &mut self.alpha_opt),
        ];
        if let SacMethod::Amp { disc_opt, .. } = &mut self.method {
            all.push(("disc_opt", disc_opt));
        }
        all
    }

    fn alpha(&self) -> Result<f64> {
        Ok(self.log_alpha.as_tensor().exp()?.to_vec1::<f32>()?[0] as f64)
    }

    /// (μ, log σ) of π(·|s), log σ squashed into [LOG_STD_MIN, LOG_STD_MAX].
    fn distribution(&self, s: &Tensor, frozen: bool) -> Result<(Tensor, Tensor)> {
        let a = self.task().act_dim();
        let out = if frozen { self.actor.forward_frozen(s)? } else { self.actor.forward(s)? };
        let mu = out.narrow(1, 0, a)?;
        let raw = out.narrow(1, a, a)?;
        let log_std = (raw.tanh()? + 1.0)?.affine(0.5 * (LOG_STD_MAX - LOG_STD_MIN), LOG_STD_MIN)?;
        Ok((mu, log_std))
    }

    /// a = tanh(μ + σ ε) with ε ~ N(0, I) from `rng`, and log π(a|s) ([B, 1]).
    fn sample(&self, s: &Tensor, rng: &mut Rng32, frozen: bool) -> Result<(Tensor, Tensor)> {
        let (mu, log_std) = self.distribution(s, frozen)?;
        let eps: Vec<f32> = (0..mu.elem_count()).map(|_| rng.normal()).collect();
        let eps = Tensor::from_vec(eps, mu.shape(), &self.device)?;
        let u = (&mu + (log_std.exp()? * &eps)?)?;
        let log_prob = squashed_log_prob(&u, &eps, &log_std)?;
        Ok((u.tanh()?, log_prob))
    }

    fn q_pair(&self, s: &Tensor, a: &Tensor, target: bool, frozen: bool) -> Result<(Tensor, Tensor)> {
        let x = Tensor::cat(&[s, a], 1)?;
        let (c1, c2) =
            if target { (&self.critic1_target, &self.critic2_target) } else { (&self.critic1, &self.critic2) };
        Ok(if frozen || target {
            (c1.forward_frozen(&x)?, c2.forward_frozen(&x)?)
        } else {
            (c1.forward(&x)?, c2.forward(&x)?)
        })
    }

    /// What runs once before the first gradient iteration: AWAC's offline phase
    /// (`awac.offline_steps` iterations on demo batches). Returns the last critic loss.
    pub fn before_first_update(&mut self, rng: &mut Rng32, env_step: u64) -> Result<Option<f32>> {
        let SacMethod::Awac { demos } = &self.method else { return Ok(None) };
        self.demo_labels.check_written(self.cfg.method)?;
        let demos = demos.clone();
        let mut last = None;
        for _ in 0..self.cfg.awac.offline_steps {
            last = Some(self.update(&demos, rng, env_step)?.critic_loss);
        }
        Ok(last)
    }

    /// AWAC's demo buffer (its offline phase's data).
    pub fn demo_buffer(&self) -> Option<&Replay> {
        match &self.method {
            SacMethod::Awac { demos } => Some(demos),
            SacMethod::Amp { .. } => None,
        }
    }

    pub fn demo_buffer_mut(&mut self) -> Option<&mut Replay> {
        match &mut self.method {
            SacMethod::Awac { demos } => Some(demos),
            SacMethod::Amp { .. } => None,
        }
    }

    /// What runs once per episode before its gradient iterations: AMP's discriminator steps.
    pub fn before_updates(&mut self, replay: &Replay, rng: &mut Rng32, env_step: u64) -> Result<()> {
        if !matches!(self.method, SacMethod::Amp { .. }) {
            return Ok(());
        }
        for _ in 0..self.cfg.amp.disc_steps {
            self.discriminator_step(replay, rng, env_step)?;
        }
        Ok(())
    }

    /// L_D = mean (D(s_E) - 1)² + mean (D(s_P) + 1)² + λ_GP mean (||∇D(x̂)|| - 1)², x̂ between
    /// an expert and a policy state (§4.8). Returns L_D.
    fn discriminator_step(&mut self, replay: &Replay, rng: &mut Rng32, env_step: u64) -> Result<f32> {
        let (bs, p) = (self.cfg.ddpg.batch_size, self.cfg.replay.her_future_p);
        let SacMethod::Amp { demos, .. } = &self.method else { unreachable!("AMP only") };
        let expert = demos.sample(bs, p, rng);
        let policy = replay.sample(bs, p, rng);
        let d = self.task().obs_dim() + GOAL_DIM;
        let s_e = Tensor::from_vec(self.inputs(&expert.obs, &expert.goal), (bs, d), &self.device)?;
        let s_p = Tensor::from_vec(self.inputs(&policy.obs, &policy.goal), (bs, d), &self.device)?;
        let mix: Vec<f32> = (0..bs).map(|_| rng.unit()).collect();
        let mix = Tensor::from_vec(mix, (bs, 1), &self.device)?;
        let x_hat = (s_e.broadcast_mul(&mix)? + s_p.broadcast_mul(&(1.0 - &mix)?)?)?;
        let SacMethod::Amp { disc, disc_opt, .. } = &mut self.method else { unreachable!("AMP only") };
        let loss =
            crate::learn::losses::amp_discriminator_loss(disc, &s_e, &s_p, &x_hat, self.cfg.amp.gradient_penalty)?;
        let value = finite("discriminator loss", loss.to_scalar::<f32>()?, env_step)?;
        disc_opt.step(&loss.backward()?)?;
        Ok(value)
    }

    /// One gradient iteration on a batch of `replay`: critic, actor (and temperature), Polyak
    /// on both critic targets.
    pub fn update(&mut self, replay: &Replay, rng: &mut Rng32, env_step: u64) -> Result<UpdateStats> {
        let batch = replay.sample(self.cfg.ddpg.batch_size, self.cfg.replay.her_future_p, rng);
        let BatchTensors { s, a, mut r, s2, .. } =
            BatchTensors::new(batch, self.task(), |o, g| self.inputs(o, g), &self.device)?;
        let gamma = self.cfg.ddpg.gamma as f64;
        let alpha = self.alpha()?;
        let awac = matches!(self.method, SacMethod::Awac { .. });
        if let SacMethod::Amp { disc, .. } = &self.method {
            if self.cfg.amp.style_reward {
                // The style of the state reached, r_D(s'), added to the task reward.
                let style = amp_style_reward(&disc.forward_tanh_frozen(&s2)?)?;
                r = (r + (style * self.cfg.amp.style_weight as f64)?)?;
            }
        }

        // Critic: y = r + γ (min Q'(s', a') - α log π(a'|s')), a' ~ π(·|s'); AWAC drops the
        // entropy term. No clamp on either.
        let (a2, log_prob2) = self.sample(&s2, rng, true)?;
        let (q1n, q2n) = self.q_pair(&s2, &a2, true, true)?;
        let mut next = q1n.minimum(&q2n)?;
        if !awac {
            next = (next - (log_prob2 * alpha)?)?;
        }
        let y = ((next * gamma)? + &r)?.detach();
        let (q1, q2) = self.q_pair(&s, &a, false, false)?;
        let critic_loss = ((&q1 - &y)?.sqr()?.mean_all()? + (&q2 - &y)?.sqr()?.mean_all()?)?;
        let critic_loss_v = finite("critic loss", critic_loss.to_scalar::<f32>()?, env_step)?;
        self.critic_opt.step(&critic_loss.backward()?)?;

        let (actor_loss_v, q_mean) =
            if awac { self.awac_actor_step(&s, &a, rng, env_step)? } else { self.sac_actor_step(&s, rng, env_step)? };
        for (target, source) in [(&self.critic1_target, &self.critic1), (&self.critic2_target, &self.critic2)] {
            target.polyak_from(source, self.cfg.ddpg.tau)?;
        }
        Ok(UpdateStats {
            critic_loss: critic_loss_v,
            actor_loss: actor_loss_v,
            q_mean,
            ssil_distance: 0.0,
            knn_seconds: 0.0,
        })
    }

    /// SAC's actor: mean(α log π(ã|s) - min Q(s, ã)) + λ mean ã², ã ~ π; then the temperature:
    /// mean(-α (log π + H_target)) over log α, H_target = -A.
    fn sac_actor_step(&mut self, s: &Tensor, rng: &mut Rng32, env_step: u64) -> Result<(f32, f32)> {
        let alpha = self.alpha()?;
        let (pi, log_prob) = self.sample(s, rng, false)?;
        let (q1, q2) = self.q_pair(s, &pi, false, true)?;
        let q = q1.minimum(&q2)?;
        let q_mean = q.mean_all()?.to_scalar::<f32>()?;
        let loss =
            (((&log_prob * alpha)? - q)?.mean_all()? + (pi.sqr()?.mean_all()? * self.cfg.ddpg.action_l2 as f64)?)?;
        let value = finite("actor loss", loss.to_scalar::<f32>()?, env_step)?;
        self.actor_opt.step(&loss.backward()?)?;
        let target_entropy = -(self.task().act_dim() as f64);
        let alpha_loss =
            (self.log_alpha.as_tensor().exp()?.broadcast_mul(&((log_prob.detach() + target_entropy)? * -1.0)?)?)
                .mean_all()?;
        finite("temperature loss", alpha_loss.to_scalar::<f32>()?, env_step)?;
        self.alpha_opt.step(&alpha_loss.backward()?)?;
        Ok((value, q_mean))
    }

    /// AWAC's actor on the batch's own actions: -Σ_batch log π(a|s) w, w = softmax(adv / λ) B,
    /// adv = min Q(s, a) - min Q(s, a'), a' ~ π; plus λ mean a² (no gradient: dataset actions).
    /// A NaN loss skips the step, as the DEX code does.
    fn awac_actor_step(&mut self, s: &Tensor, a: &Tensor, rng: &mut Rng32, env_step: u64) -> Result<(f32, f32)> {
        let (mu, log_std) = self.distribution(s, false)?;
        let clipped = a.clamp(-1.0 + 1e-6, 1.0 - 1e-6)?;
        let u = ((((&clipped + 1.0)? / (1.0 - &clipped)?)?.log()?) * 0.5)?;
        let eps = ((&u - &mu)? / log_std.exp()?)?;
        let log_prob = squashed_log_prob(&u, &eps, &log_std)?.clamp(-30.0, 30.0)?;
        let (q1, q2) = self.q_pair(s, a, false, true)?;
        let q_data = q1.minimum(&q2)?;
        let (pi, _) = self.sample(s, rng, true)?;
        let (p1, p2) = self.q_pair(s, &pi, false, true)?;
        let v = p1.minimum(&p2)?;
        let weights = awac_weights(&(&q_data - &v)?.detach(), self.cfg.awac.lambda)?;
        let loss =
            ((log_prob * weights)?.sum_all()?.neg()? + (a.sqr()?.mean_all()? * self.cfg.ddpg.action_l2 as f64)?)?;
        let value = loss.to_scalar::<f32>()?;
        if value.is_nan() {
            return Ok((value, q_data.mean_all()?.to_scalar::<f32>()?));
        }
        let value = finite("actor loss", value, env_step)?;
        self.actor_opt.step(&loss.backward()?)?;
        Ok((value, q_data.mean_all()?.to_scalar::<f32>()?))
    }
}

/// Exploration of the SAC family: a = tanh(μ + σ ε) by the plain-Rust forward of both heads.
pub fn explore_squashed(full: &Policy, obs: &[f32], goal: &[f32], rng: &mut Rng32) -> Vec<f32> {
    let raw = full.forward_raw(&full.input(obs, goal));
    let a = raw.len() / 2;
    (0..a)
        .map(|i| {
            let log_std =
                (libm::tanhf(raw[a + i]) + 1.0) * (0.5 * (LOG_STD_MAX - LOG_STD_MIN) as f32) + LOG_STD_MIN as f32;
            libm::tanhf(raw[i] + log_std.exp() * rng.normal())
        })
        .collect()
}
