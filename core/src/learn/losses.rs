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
