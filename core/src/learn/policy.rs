//! The exported actor, run by one plain-Rust forward pass: fixed loop order, no fused
//! multiply-add, `libm::tanhf`, so evaluation natively and in the browser agree bit for bit
//! (candle's kernels sum in a different order on x86 SIMD and wasm simd128).

use crate::env::Task;
use crate::learn::norm::normalize_into;

/// One dense layer, weights [out, in] row-major as PyTorch stores them.
#[derive(Clone, Debug, PartialEq)]
pub struct Dense {
    pub weight: Vec<f32>,
    pub bias: Vec<f32>,
    pub fan_in: usize,
    pub fan_out: usize,
}

/// Facts about where a policy came from (its file's metadata).
#[derive(Clone, Debug, PartialEq, Default)]
pub struct PolicyInfo {
    pub method: String,
    pub steps: u64,
    pub seed: u64,
}

/// A deterministic actor with its input normalisers.
#[derive(Clone, Debug, PartialEq)]
pub struct Policy {
    pub task: Task,
    pub layers: Vec<Dense>,
    pub obs_mean: Vec<f32>,
    pub obs_std: Vec<f32>,
    pub goal_mean: Vec<f32>,
    pub goal_std: Vec<f32>,
    pub info: PolicyInfo,
}

impl Policy {
    /// The actor's current weights with the normalisers' statistics.
    pub fn snapshot(
        task: Task,
        actor: &crate::learn::mlp::Mlp,
        obs_norm: &crate::learn::norm::Normalizer,
        goal_norm: &crate::learn::norm::Normalizer,
        info: PolicyInfo,
    ) -> candle_core::Result<Policy> {
        let params = actor.to_vecs()?;
        let shapes = actor.shapes();
        let layers = params
            .chunks_exact(2)
            .zip(shapes.chunks_exact(2))
            .map(|(p, s)| Dense { weight: p[0].clone(), bias: p[1].clone(), fan_in: s[0][1], fan_out: s[0][0] })
            .collect();
        let (obs_mean, obs_std) = obs_norm.stats_f32();
        let (goal_mean, goal_std) = goal_norm.stats_f32();
        Ok(Policy { task, layers, obs_mean, obs_std, goal_mean, goal_std, info })
    }

    /// The normalised network input [norm_o(o), norm_g(g)].
    pub fn input(&self, obs: &[f32], goal: &[f32]) -> Vec<f32> {
        let mut x = Vec::with_capacity(obs.len() + goal.len());
        normalize_into(obs, &self.obs_mean, &self.obs_std, &mut x);
        normalize_into(goal, &self.goal_mean, &self.goal_std, &mut x);
        x
    }

    /// π(s) for a normalised input: ReLU between layers, tanh at the end.
    pub fn forward(&self, input: &[f32]) -> Vec<f32> {
        self.forward_raw(input).into_iter().map(libm::tanhf).collect()
    }

    /// The last layer's outputs before the tanh (the SAC family's μ and log σ heads).
    pub fn forward_raw(&self, input: &[f32]) -> Vec<f32> {
        let mut h = input.to_vec();
        let last = self.layers.len() - 1;
        for (l, layer) in self.layers.iter().enumerate() {
            let mut out = Vec::with_capacity(layer.fan_out);
            for j in 0..layer.fan_out {
                let row = &layer.weight[j * layer.fan_in..(j + 1) * layer.fan_in];
                let mut acc = layer.bias[j];
                for (w, x) in row.iter().zip(&h) {
                    acc += w * x;
                }
                out.push(if l < last { acc.max(0.0) } else { acc });
            }
            h = out;
        }
        h
    }

    /// The deterministic action for a raw observation and goal.
    pub fn act(&self, obs: &[f32], goal: &[f32]) -> Vec<f32> {
        self.forward(&self.input(obs, goal))
    }

    /// Training's exploration: clip(π(s) + σ N(0, I), -1, 1), the noise drawn from `rng`.
    pub fn explore(&self, obs: &[f32], goal: &[f32], sigma: f32, rng: &mut crate::seed::Rng32) -> Vec<f32> {
        self.act(obs, goal).into_iter().map(|a| (a + sigma * rng.normal()).clamp(-1.0, 1.0)).collect()
    }
}
