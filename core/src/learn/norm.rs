//! Running mean/std normalisers (ac-ssil.md "Notation"): sums kept in f64 (Chan's parallel
//! update), std floored at eps = 0.01, raw values pre-clipped to ±200, output clipped to ±5.

use serde::{Deserialize, Serialize};

/// Pre-clip of raw values (DEX's `clip_obs`).
pub const RAW_CLIP: f64 = 200.0;
/// Output clip (DEX's `norm_clip`).
pub const NORM_CLIP: f32 = 5.0;
/// Std floor (DEX's `norm_eps`).
pub const STD_EPS: f64 = 0.01;

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Normalizer {
    pub count: f64,
    pub mean: Vec<f64>,
    /// Sum of squared deviations from the mean (Welford's M2).
    pub m2: Vec<f64>,
}

impl Normalizer {
    pub fn new(dim: usize) -> Self {
        Normalizer { count: 0.0, mean: vec![0.0; dim], m2: vec![0.0; dim] }
    }

    pub fn dim(&self) -> usize {
        self.mean.len()
    }

    /// Refuses a restored normaliser of another width, or with a count, mean or spread that no
    /// run can produce (negative, NaN, infinite).
    pub fn check(&self, dim: usize, name: &str) -> Result<(), String> {
        if self.mean.len() != dim || self.m2.len() != dim {
            let (m, s) = (self.mean.len(), self.m2.len());
            return Err(format!("{name} has {m} means and {s} spreads; this run's inputs have {dim}"));
        }
        let finite = |v: f64| v.is_finite() && v >= 0.0;
        if !finite(self.count) || !self.m2.iter().all(|&v| finite(v)) || !self.mean.iter().all(|v| v.is_finite()) {
            return Err(format!("{name} holds a negative, NaN or infinite statistic"));
        }
        Ok(())
    }

    /// Adds a batch of rows (flat, `dim` values each), merged with Chan's formula.
    pub fn update(&mut self, rows: &[f32]) {
        let d = self.dim();
        let n = (rows.len() / d) as f64;
        if n == 0.0 {
            return;
        }
        let mut bmean = vec![0.0f64; d];
        for row in rows.chunks_exact(d) {
            for (m, &x) in bmean.iter_mut().zip(row) {
                *m += (x as f64).clamp(-RAW_CLIP, RAW_CLIP);
            }
        }
        bmean.iter_mut().for_each(|m| *m /= n);
        let mut bm2 = vec![0.0f64; d];
        for row in rows.chunks_exact(d) {
            for ((s, &x), m) in bm2.iter_mut().zip(row).zip(&bmean) {
                let dx = (x as f64).clamp(-RAW_CLIP, RAW_CLIP) - m;
                *s += dx * dx;
            }
        }
        let total = self.count + n;
        for i in 0..d {
            let delta = bmean[i] - self.mean[i];
            self.mean[i] += delta * n / total;
            self.m2[i] += bm2[i] + delta * delta * self.count * n / total;
        }
        self.count = total;
    }

    /// Per-dimension std: sqrt(max(eps², variance)); eps when nothing was seen.
    pub fn std(&self) -> Vec<f64> {
        self.m2
            .iter()
            .map(|&m2| {
                let var = if self.count > 0.0 { m2 / self.count } else { 0.0 };
                var.max(STD_EPS * STD_EPS).sqrt()
            })
            .collect()
    }

    /// The f32 (mean, std) pair the policy export and the forward pass use.
    pub fn stats_f32(&self) -> (Vec<f32>, Vec<f32>) {
        (self.mean.iter().map(|&m| m as f32).collect(), self.std().iter().map(|&s| s as f32).collect())
    }
}

/// DEX's `update_normalizer`: 50 HER-relabelled (o, g) samples of `ep`, drawn as `sampler`
/// draws transitions, added to the observation and goal statistics.
pub fn update_from_episode(
    (obs_norm, goal_norm): (&mut Normalizer, &mut Normalizer),
    ep: &crate::learn::replay::Episode,
    sampler: crate::learn::replay::Sampler,
    future_p: f32,
    rng: &mut crate::seed::Rng32,
) {
    use crate::learn::replay::Replay;
    let o = obs_norm.dim();
    let (mut obs, mut goals) = (vec![], vec![]);
    for (_, t, future) in Replay::sample_indices_with(sampler, 1, crate::env::MAX_STEPS, future_p, rng) {
        obs.extend_from_slice(&ep.obs[t * o..(t + 1) * o]);
        let g = match future {
            Some(tf) => &ep.ag[tf * 3..tf * 3 + 3],
            None => &ep.g[t * 3..t * 3 + 3],
        };
        goals.extend_from_slice(g);
    }
    obs_norm.update(&obs);
    goal_norm.update(&goals);
}

/// Normalised network inputs [norm_o(o), norm_g(g)] for a batch of observations and goals.
pub fn inputs(obs_norm: &Normalizer, goal_norm: &Normalizer, obs_dim: usize, obs: &[f32], goals: &[f32]) -> Vec<f32> {
    let (om, os) = obs_norm.stats_f32();
    let (gm, gs) = goal_norm.stats_f32();
    let mut x = Vec::with_capacity(obs.len() + goals.len());
    for (ob, g) in obs.chunks_exact(obs_dim).zip(goals.chunks_exact(crate::env::GOAL_DIM)) {
        normalize_into(ob, &om, &os, &mut x);
        normalize_into(g, &gm, &gs, &mut x);
    }
    x
}

/// clip((x - mean) / std, -5, 5) with the raw pre-clip, in f32 (the same arithmetic everywhere).
pub fn normalize_into(x: &[f32], mean: &[f32], std: &[f32], out: &mut Vec<f32>) {
    for ((&v, &m), &s) in x.iter().zip(mean).zip(std) {
        let v = v.clamp(-RAW_CLIP as f32, RAW_CLIP as f32);
        out.push(((v - m) / s).clamp(-NORM_CLIP, NORM_CLIP));
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn worked_numbers() {
        let mut n = Normalizer::new(2);
        n.update(&[1.0, 10.0, 3.0, 10.0]);
        n.update(&[5.0, 10.0]);
        // mean (3, 10); variance of [1, 3, 5] is 8/3; the constant column floors at eps.
        assert!((n.mean[0] - 3.0).abs() < 1e-12 && (n.mean[1] - 10.0).abs() < 1e-12);
        let std = n.std();
        assert!((std[0] - (8.0f64 / 3.0).sqrt()).abs() < 1e-12);
        assert_eq!(std[1], 0.01);
        let (m, s) = n.stats_f32();
        let mut out = vec![];
        normalize_into(&[3.0 + 2.0 * s[0], 10.5], &m, &s, &mut out);
        assert!((out[0] - 2.0).abs() < 1e-5);
        assert_eq!(out[1], 5.0, "0.5 / 0.01 = 50, clipped to 5");
    }

    #[test]
    fn batched_equals_one_pass() {
        let rows: Vec<f32> = (0..60).map(|i| ((i * 37) % 11) as f32 * 0.3 - 1.0).collect();
        let mut a = Normalizer::new(3);
        a.update(&rows);
        let mut b = Normalizer::new(3);
        for chunk in rows.chunks(9) {
            b.update(chunk);
        }
        for i in 0..3 {
            assert!((a.mean[i] - b.mean[i]).abs() < 1e-12);
            assert!((a.m2[i] - b.m2[i]).abs() < 1e-9);
        }
    }

    #[test]
    fn raw_values_are_pre_clipped() {
        let mut n = Normalizer::new(1);
        n.update(&[1e6, -1e6]);
        assert_eq!(n.mean[0], 0.0);
        assert!((n.std()[0] - 200.0).abs() < 1e-9);
    }
}
