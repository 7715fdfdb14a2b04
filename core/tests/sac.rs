//! The SAC backbone and its methods (AWAC, AMP): worked numbers for each loss term, the
//! probe problem, AWAC's offline phase, the exported policy, and determinism.

mod common;
use common::*;

use acssil_core::config::Method;
use acssil_core::demos::{collect, LearnerDemos};
use acssil_core::env::{Task, GOAL_DIM, MAX_STEPS};
use acssil_core::learn::kernels::Kernels;
use acssil_core::learn::losses::{amp_style_reward, awac_weights, discriminator_input_gradient, squashed_log_prob};
use acssil_core::learn::mlp::Mlp;
use acssil_core::learn::replay::Replay;
use acssil_core::learn::sac::Sac;
use acssil_core::seed::Rng32;
use candle_core::{Device, Tensor};

fn demos_for(task: Task, method: Method, episodes: usize) -> LearnerDemos {
    LearnerDemos::for_method(method, collect(task, episodes, 2, true, &mut |_, _| {}).unwrap()).unwrap()
}

#[test]
fn squashed_log_prob_worked_numbers() {
    // u = 0, ε = 0, log σ = 0: the standard normal's log density, no tanh correction
    // (2 (log 2 - 0 - softplus(0)) = 0): -log(2π)/2 per dimension.
    let lp = col(&squashed_log_prob(&t2(&[&[0.0, 0.0]]), &t2(&[&[0.0, 0.0]]), &t2(&[&[0.0, 0.0]])).unwrap());
    assert!(close(lp[0], -(2.0 * std::f32::consts::PI).ln()), "{lp:?}");
    // u = 1, ε = 0.5, log σ = -1: -0.125 + 1 - 0.9189 = -0.0439; log(1 - tanh²(1)) = -0.8676.
    let lp = col(&squashed_log_prob(&t2(&[&[1.0]]), &t2(&[&[0.5]]), &t2(&[&[-1.0]])).unwrap());
    let by_hand = -0.125 + 1.0 - 0.5 * (2.0 * std::f32::consts::PI).ln() - (1.0 - 1f32.tanh().powi(2)).ln();
    assert!(close(lp[0], by_hand), "{lp:?} vs {by_hand}");
    // Far in the tail the correction stays finite (softplus written stably).
    let lp = col(&squashed_log_prob(&t2(&[&[30.0]]), &t2(&[&[0.0]]), &t2(&[&[0.0]])).unwrap());
    assert!(lp[0].is_finite() && lp[0] > 50.0, "{lp:?}");
}

#[test]
fn awac_weights_are_the_batch_softmax_times_its_size() {
    let w = col(&awac_weights(&t2(&[&[0.0], &[3f32.ln()]]), 1.0).unwrap());
    assert!(close(w[0], 0.5) && close(w[1], 1.5), "{w:?}");
    // λ = 2 halves the advantages: softmax(0, ln 3 / 2) = (1, √3) / (1 + √3).
    let w = col(&awac_weights(&t2(&[&[0.0], &[3f32.ln()]]), 2.0).unwrap());
    let s3 = 3f32.sqrt();
    assert!(close(w[0], 2.0 / (1.0 + s3)) && close(w[1], 2.0 * s3 / (1.0 + s3)), "{w:?}");
    // Large advantages do not overflow (shifted by the maximum).
    let w = col(&awac_weights(&t2(&[&[1000.0], &[1000.0]]), 1.0).unwrap());
    assert!(close(w[0], 1.0) && close(w[1], 1.0), "{w:?}");
}

#[test]
fn amp_style_reward_worked_numbers() {
    // max(0, 1 - 0.25 (D - 1)²): D = 1 -> 1, 2 -> 0.75, 3 -> 0, -1 -> 0, 0 -> 0.75.
    let r = col(&amp_style_reward(&t2(&[&[1.0], &[2.0], &[3.0], &[-1.0], &[0.0]])).unwrap());
    assert_eq!(r, vec![1.0, 0.75, 0.0, 0.0, 0.75]);
}

/// The written-out input gradient of the tanh discriminator against central differences.
#[test]
fn discriminator_gradient_matches_finite_differences() {
    let dev = Device::Cpu;
    let disc = Mlp::new(&[4, 6, 6, 1], Kernels::native(), &mut Rng32::from_seed(8), &dev).unwrap();
    let x = [0.3f32, -0.2, 0.5, 0.1];
    let g = col(&discriminator_input_gradient(&disc, &Tensor::from_slice(&x, (1, 4), &dev).unwrap()).unwrap());
    for i in 0..4 {
        let at = |dx: f32| {
            let mut y = x;
            y[i] += dx;
            let d = disc.forward_tanh(&Tensor::from_slice(&y, (1, 4), &dev).unwrap()).unwrap();
            col(&d)[0]
        };
        let numeric = (at(1e-2) - at(-1e-2)) / 2e-2;
        assert!((g[i] - numeric).abs() < 1e-3, "dD/dx{i}: {} vs {numeric}", g[i]);
    }
}

/// The probe of the DDPG tests: the goal is reached exactly when the first action component
/// is positive; the SAC critic and its tanh-Gaussian actor must learn to push right.
#[test]
fn sac_solves_the_probe_problem() {
    let task = Task::GauzeRetrieve;
    let mut cfg = small_config(task, Method::Amp);
    cfg.ddpg.hidden = 64;
    cfg.ddpg.batch_size = 64;
    cfg.ddpg.action_l2 = 0.0;
    cfg.replay.her_future_p = 0.0;
    cfg.sac.lr = 1e-3;
    cfg.amp.style_reward = false;
    let mut learner = Sac::new(&cfg, demos_for(task, Method::Amp, 1)).unwrap();
    let mut replay = Replay::new(task, 100_000);
    let mut rng = Rng32::from_seed(11);
    probe_episodes(&mut rng, &mut |ep, rng| {
        learner.update_normalizers(ep, rng);
        replay.store(ep, rng);
    });
    let mut sample_rng = Rng32::from_seed(12);
    for _ in 0..600 {
        let s = learner.update(&replay, &mut sample_rng, 0).unwrap();
        assert!(s.critic_loss.is_finite() && s.actor_loss.is_finite());
    }
    let policy = learner.policy(0).unwrap();
    assert_eq!(policy.layers.last().unwrap().fan_out, 5, "the export holds μ only");
    let pushes = probe_pushes(&policy, &mut rng);
    assert!(pushes >= 45, "tanh(μ) pushes right in {pushes}/50 states");
}

/// The exported policy is tanh(μ): the μ half of the actor's output.
#[test]
fn exported_policy_is_tanh_of_the_mean() {
    let task = Task::NeedlePick;
    let learner = Sac::new(&small_config(task, Method::Amp), demos_for(task, Method::Amp, 1)).unwrap();
    let (export, full) = (learner.policy(0).unwrap(), learner.full_policy(0).unwrap());
    let obs = vec![0.1f32; task.obs_dim()];
    let goal = [0.0f32, 0.1, 3.4];
    let raw = full.forward_raw(&full.input(&obs, &goal));
    assert_eq!(raw.len(), 2 * task.act_dim());
    let mean: Vec<f32> = raw[..task.act_dim()].iter().map(|&m| libm::tanhf(m)).collect();
    assert_eq!(export.act(&obs, &goal), mean);
}

/// AWAC's offline phase on the demo buffer: the advantage-weighted regression brings tanh(μ)
/// at demo states towards the demonstrated actions.
#[test]
fn awac_offline_phase_moves_the_actor_towards_the_demos() {
    let task = Task::NeedlePick;
    let set = collect(task, 3, 2, true, &mut |_, _| {}).unwrap();
    let mut cfg = small_config(task, Method::Awac);
    cfg.ddpg.hidden = 64;
    cfg.ddpg.batch_size = 64;
    cfg.sac.lr = 1e-3;
    cfg.awac.offline_steps = 400;
    let mut learner = Sac::new(&cfg, LearnerDemos::for_method(Method::Awac, set.clone()).unwrap()).unwrap();
    let gap = |learner: &Sac| {
        let (o, a) = (task.obs_dim(), task.act_dim());
        let policy = learner.policy(0).unwrap();
        let mut total = 0.0;
        for e in 0..3 {
            for t in 0..MAX_STEPS {
                let row = e * (MAX_STEPS + 1) + t;
                let act = policy.act(
                    &set.observation[row * o..(row + 1) * o],
                    &set.desired_goal[row * GOAL_DIM..(row + 1) * GOAL_DIM],
                );
                let demo = &set.action.as_ref().unwrap()[(e * MAX_STEPS + t) * a..(e * MAX_STEPS + t + 1) * a];
                total += act.iter().zip(demo).map(|(x, y)| (x - y) * (x - y)).sum::<f32>() / a as f32;
            }
        }
        total / (3 * MAX_STEPS) as f32
    };
    let before = gap(&learner);
    learner.before_first_update(&mut Rng32::from_seed(5), 0).unwrap().expect("AWAC has an offline phase");
    let after = gap(&learner);
    assert!(after < 0.5 * before, "gap to the demo actions {before} -> {after}");
}
