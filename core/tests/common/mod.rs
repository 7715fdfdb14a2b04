//! Helpers the learner tests share: small tensors, a small config, and the probe problem.
#![allow(dead_code)] // each test file uses its own part

use acssil_core::config::{Config, Method};
use acssil_core::env::{Task, MAX_STEPS};
use acssil_core::learn::policy::Policy;
use acssil_core::learn::replay::Episode;
use acssil_core::seed::Rng32;
use candle_core::{Device, Tensor};

pub fn t2(rows: &[&[f32]]) -> Tensor {
    let cols = rows[0].len();
    let flat: Vec<f32> = rows.iter().flat_map(|r| r.iter().copied()).collect();
    Tensor::from_vec(flat, (rows.len(), cols), &Device::Cpu).unwrap()
}

pub fn col(t: &Tensor) -> Vec<f32> {
    t.flatten_all().unwrap().to_vec1().unwrap()
}

pub fn close(a: f32, b: f32) -> bool {
    (a - b).abs() < 1e-4
}

pub fn small_config(task: Task, method: Method) -> Config {
    let mut cfg = Config { task, method, seed: 3, ..Default::default() };
    cfg.ddpg.hidden = 32;
    cfg.ddpg.batch_size = 16;
    cfg
}

/// The probe's 40 GauzeRetrieve-shaped episodes of random actions, where the goal is reached
/// exactly when the action's first component is positive; `keep(episode, rng)` stores each.
pub fn probe_episodes(rng: &mut Rng32, keep: &mut dyn FnMut(&Episode, &mut Rng32)) {
    for _ in 0..40 {
        let mut ep = Episode::default();
        let goal = [1.0f32, 2.0, 3.0];
        for t in 0..=MAX_STEPS {
            ep.obs.extend((0..19).map(|_| rng.normal()));
            if t < MAX_STEPS {
                let a: Vec<f32> = (0..5).map(|_| rng.uniform(-1.0, 1.0)).collect();
                ep.actions.extend_from_slice(&a);
                ep.g.extend_from_slice(&goal);
            }
        }
        // ag[t+1] = goal iff action t pushed right.
        ep.ag.extend_from_slice(&[0.0, 0.0, 0.0]);
        for t in 0..MAX_STEPS {
            let hit = ep.actions[t * 5] > 0.0;
            ep.ag.extend_from_slice(if hit { &goal } else { &[0.0, 0.0, 0.0] });
        }
        keep(&ep, rng);
    }
}

/// In how many of 50 random states the policy pushes right (first component above 0.3).
pub fn probe_pushes(policy: &Policy, rng: &mut Rng32) -> usize {
    (0..50)
        .filter(|_| {
            let obs: Vec<f32> = (0..19).map(|_| rng.normal()).collect();
            policy.act(&obs, &[1.0, 2.0, 3.0])[0] > 0.3
        })
        .count()
}
