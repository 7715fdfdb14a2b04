//! The loss terms of the DDPG backbone (paper eq. 8, 9), as free functions with worked-number
//! tests (`core/tests/learn.rs`).

use candle_core::{Tensor, D};

use crate::config::ActionDistance;
use crate::learn::error::Result;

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

/// A critic target with an undiscounted penalty (DEX, AC-STD; no gradient):
/// y = clamp(r + γ Q'(s', a') - penalty, -clip, 0), with `penalty` [B, 1] already weighted.
pub fn critic_target_penalised(r: &Tensor, q_next: &Tensor, penalty: &Tensor, gamma: f32, clip: f32) -> Result<Tensor> {
    Ok((((q_next * gamma as f64)? + r)? - penalty)?.clamp(-clip, 0.0)?.detach())
}

/// DDPGBC's Q-filter: 1 where the target critic values the demo action at least as much as
/// the policy's, else 0 ([B, 1], no gradient).
pub fn q_filter(q_demo: &Tensor, q_pi: &Tensor) -> Result<Tensor> {
    Ok(q_demo.ge(q_pi)?.to_dtype(candle_core::DType::F32)?.detach())
}

/// The actor loss on a demo batch (DDPGBC, CoL):
/// -mean[Q(s, π(s)) - w m d(π(s), a_E)] + λ mean π(s)², with m the Q-filter (1 without it).
/// `ssil_distance` holds the unfiltered mean d(π(s), a_E).
pub fn demo_actor_loss(
    q_pi: &Tensor,
    pi: &Tensor,
    demo_actions: &Tensor,
    filter: Option<&Tensor>,
    weight: f64,
    action_l2: f32,
    kind: ActionDistance,
) -> Result<ActorLoss> {
    let d = action_distance(pi, demo_actions, kind)?;
    let kept = match filter {
        Some(m) => (&d * m)?,
        None => d.clone(),
    };
    let q_mean = q_pi.mean_all()?;
    let total = (((pi.sqr()?.mean_all()? * action_l2 as f64)? - &q_mean)? + (kept.mean_all()? * weight)?)?;
    Ok(ActorLoss { total, q_mean, ssil_distance: Some(d.mean_all()?) })
}

/// DEX's action propagation (local weighted regression) over one demo minibatch: for each
/// query row, the `k` keys nearest by Euclidean distance d_j, weights softmin(d) =
/// exp(-d_j) / Σ exp(-d_i) over those k, and the weighted mean of their `values`.
/// Rows are flat: `dim` per query and key, `a_dim` per value. Returns [queries, a_dim].
pub fn softmin_propagate(queries: &[f32], keys: &[f32], values: &[f32], dim: usize, a_dim: usize, k: usize) -> Vec<f32> {
    let n_keys = keys.len() / dim;
    let k = k.min(n_keys);
    let mut out = Vec::with_capacity(queries.len() / dim * a_dim);
    let mut dist: Vec<(f32, usize)> = Vec::with_capacity(n_keys);
    for q in queries.chunks_exact(dim) {
        dist.clear();
        dist.extend(keys.chunks_exact(dim).enumerate().map(|(j, key)| {
            (key.iter().zip(q).map(|(a, b)| (a - b) * (a - b)).sum::<f32>().sqrt(), j)
        }));
        if k == 0 {
            out.extend(std::iter::repeat_n(0.0, a_dim));
            continue;
        }
        dist.select_nth_unstable_by(k - 1, |a, b| a.0.total_cmp(&b.0).then(a.1.cmp(&b.1)));
        let nearest = &dist[..k];
        // Softmin, shifted by the smallest distance so that exp cannot underflow to 0 / 0.
        let d_min = nearest.iter().map(|p| p.0).fold(f32::INFINITY, f32::min);
        let w: Vec<f32> = nearest.iter().map(|p| (d_min - p.0).exp()).collect();
        let w_sum: f32 = w.iter().sum();
        let start = out.len();
        out.extend(std::iter::repeat_n(0.0, a_dim));
        for (wj, &(_, j)) in w.iter().zip(nearest) {
            for (o, v) in out[start..].iter_mut().zip(&values[j * a_dim..(j + 1) * a_dim]) {
                *o += wj / w_sum * v;
            }
        }
    }
    out
}
