//! The loss terms of the DDPG backbone (paper eq. 8, 9), as free functions with worked-number
//! tests (`core/tests/learn.rs`).

use candle_core::{Tensor, D};

use crate::config::ActionDistance;
use crate::learn::error::Result;
use crate::learn::ops::matmul;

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

impl ActorLoss {
    /// The mean distance to the label as a number for the logs; 0 without a label term.
    pub fn label_distance(&self) -> Result<f32> {
        Ok(self.ssil_distance.as_ref().map(|d| d.to_scalar::<f32>()).transpose()?.unwrap_or(0.0))
    }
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
pub fn softmin_propagate(
    queries: &[f32],
    keys: &[f32],
    values: &[f32],
    dim: usize,
    a_dim: usize,
    k: usize,
) -> Vec<f32> {
    let n_keys = keys.len() / dim;
    let k = k.min(n_keys);
    let mut out = Vec::with_capacity(queries.len() / dim * a_dim);
    let mut dist: Vec<(f32, usize)> = Vec::with_capacity(n_keys);
    for q in queries.chunks_exact(dim) {
        dist.clear();
        dist.extend(
            keys.chunks_exact(dim)
                .enumerate()
                .map(|(j, key)| (key.iter().zip(q).map(|(a, b)| (a - b) * (a - b)).sum::<f32>().sqrt(), j)),
        );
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

/// The SAC family's log σ range (the DEX code's StochasticActor).
pub const LOG_STD_MIN: f64 = -4.0;
pub const LOG_STD_MAX: f64 = 2.0;

/// log π(a|s) of a = tanh(u), u = μ + σ ε, summed over action dims ([B, 1]):
/// Σ (-ε²/2 - log σ - log(2π)/2) - Σ 2 (log 2 - u - softplus(-2u)).
pub fn squashed_log_prob(u: &Tensor, eps: &Tensor, log_std: &Tensor) -> Result<Tensor> {
    let gaussian = ((eps.sqr()? * -0.5)? - log_std)?.affine(1.0, -0.5 * (2.0 * std::f64::consts::PI).ln())?;
    let tanh_correction = ((softplus(&(u * -2.0)?)? + u)?.affine(-2.0, 2.0 * std::f64::consts::LN_2)?).neg()?;
    // log |d tanh(u) / du| = 2 (log 2 - u - softplus(-2u)); subtracted from the Gaussian's.
    Ok((gaussian.sum_keepdim(D::Minus1)? + tanh_correction.sum_keepdim(D::Minus1)?)?)
}

/// softplus(x) = max(x, 0) + log(1 + exp(-|x|)), stable for large |x|.
fn softplus(x: &Tensor) -> candle_core::Result<Tensor> {
    x.relu()? + ((x.abs()?.neg()?.exp()? + 1.0)?.log()?)
}

/// AWAC's weights over a batch of advantages [B, 1]: softmax_batch(adv / λ) · B.
pub fn awac_weights(adv: &Tensor, lambda: f32) -> Result<Tensor> {
    let b = adv.dim(0)? as f64;
    let scaled = (adv / lambda as f64)?;
    let shifted = scaled.broadcast_sub(&scaled.max_keepdim(0)?)?.exp()?;
    Ok((shifted.broadcast_div(&shifted.sum_keepdim(0)?)? * b)?)
}

/// AMP's style reward max(0, 1 - 0.25 (D(s) - 1)²), no gradient.
pub fn amp_style_reward(d: &Tensor) -> Result<Tensor> {
    Ok(((d - 1.0)?.sqr()?.affine(-0.25, 1.0)?.relu()?).detach())
}

/// AMP's discriminator loss (LSGAN with a gradient penalty, §4.8):
/// mean (D(s_E) - 1)² + mean (D(s_P) + 1)² + λ_GP mean (||∇_x D(x̂)||₂ - 1)².
/// ∇_x D of the Linear-Tanh-Linear-Tanh-Linear net is written out, so that the penalty is an
/// ordinary expression whose gradient reaches every weight.
pub fn amp_discriminator_loss(
    disc: &crate::learn::mlp::Mlp,
    s_expert: &Tensor,
    s_policy: &Tensor,
    x_hat: &Tensor,
    penalty_weight: f32,
) -> Result<Tensor> {
    let expert = (disc.forward_tanh(s_expert)? - 1.0)?.sqr()?.mean_all()?;
    let policy = (disc.forward_tanh(s_policy)? + 1.0)?.sqr()?.mean_all()?;
    let grad = discriminator_input_gradient(disc, x_hat)?;
    let norm = (grad.sqr()?.sum_keepdim(D::Minus1)? + 1e-12)?.sqrt()?;
    let penalty = (norm - 1.0)?.sqr()?.mean_all()?;
    Ok(((expert + policy)? + (penalty * penalty_weight as f64)?)?)
}

/// ∂D/∂x for each row of `x`: back through the layers, g ← (g W) ⊙ (1 - h²) at every tanh.
pub fn discriminator_input_gradient(disc: &crate::learn::mlp::Mlp, x: &Tensor) -> Result<Tensor> {
    let mut hidden = vec![];
    let mut h = x.clone();
    let last = disc.layers.len() - 1;
    for (w, b) in &disc.layers[..last] {
        h = matmul(disc.kernels, &h, &w.as_tensor().t()?)?.broadcast_add(b.as_tensor())?.tanh()?;
        hidden.push(h.clone());
    }
    // dD/dh_last = w_last (one output): [1, H] broadcast to the batch.
    let mut g = disc.layers[last].0.as_tensor().broadcast_as((x.dim(0)?, disc.layers[last].0.dim(1)?))?;
    for (l, h) in hidden.iter().enumerate().rev() {
        g = (g * (1.0 - h.sqr()?)?)?;
        g = matmul(disc.kernels, &g, disc.layers[l].0.as_tensor())?;
    }
    Ok(g)
}
