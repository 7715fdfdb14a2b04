//! `policy.safetensors`: the actor's weights as `actor.layers.{0,1,2,3}.weight` ([out, in])
//! and `.bias`, the normalisers as `obs_norm.{mean,std}` and `goal_norm.{mean,std}` (std
//! already floored; input = clip((x - mean) / std, -5, 5)), and metadata naming the format
//! and version, task, method, dims, hidden sizes, activation, steps and seed.

use super::{check_header, open, read_f32, write_f32_tensors, HeaderProblem, TensorError};
use crate::env::{Task, GOAL_DIM};
use crate::learn::policy::{Dense, Policy, PolicyInfo};

/// The name a run folder gives its final policy (assets/policies names them by task instead).
pub const FILE: &str = "policy.safetensors";
pub const FORMAT: &str = "acssil-policy";
pub const FORMAT_VERSION: u32 = 1;
pub const ACTIVATION: &str = "relu,tanh";

#[derive(Debug, thiserror::Error, PartialEq)]
pub enum PolicyFileError {
    #[error("not a safetensors file: {0}")]
    NotSafetensors(String),
    #[error("not an acssil policy file: {}", super::foreign_format(FORMAT, found.as_deref()))]
    ForeignFormat { found: Option<String> },
    #[error("policy format version {found} is not supported (this build reads version {FORMAT_VERSION})")]
    Version { found: String },
    #[error("this policy is for task {found}, expected {expected}")]
    WrongTask { expected: Task, found: String },
    #[error("metadata '{key}' is missing or invalid: {detail}")]
    Metadata { key: &'static str, detail: String },
    #[error(transparent)]
    Tensor(#[from] TensorError),
    #[error("could not write: {0}")]
    Write(String),
}

pub fn to_bytes(p: &Policy) -> Result<Vec<u8>, PolicyFileError> {
    let names: Vec<(String, String)> =
        (0..p.layers.len()).map(|i| (format!("actor.layers.{i}.weight"), format!("actor.layers.{i}.bias"))).collect();
    let mut tensors: Vec<(&str, Vec<usize>, &[f32])> = vec![];
    for (l, (w, b)) in p.layers.iter().zip(&names) {
        tensors.push((w, vec![l.fan_out, l.fan_in], &l.weight));
        tensors.push((b, vec![l.fan_out], &l.bias));
    }
    tensors.push(("obs_norm.mean", vec![p.obs_mean.len()], &p.obs_mean));
    tensors.push(("obs_norm.std", vec![p.obs_std.len()], &p.obs_std));
    tensors.push(("goal_norm.mean", vec![p.goal_mean.len()], &p.goal_mean));
    tensors.push(("goal_norm.std", vec![p.goal_std.len()], &p.goal_std));
    let hidden: Vec<String> = p.layers[..p.layers.len() - 1].iter().map(|l| l.fan_out.to_string()).collect();
    let metadata = [
        ("format", FORMAT.to_string()),
        ("format_version", FORMAT_VERSION.to_string()),
        ("task", p.task.name().to_string()),
        ("method", p.info.method.clone()),
        ("obs_dim", p.task.obs_dim().to_string()),
        ("goal_dim", GOAL_DIM.to_string()),
        ("act_dim", p.task.act_dim().to_string()),
        ("hidden", hidden.join(",")),
        ("activation", ACTIVATION.to_string()),
        ("steps", p.info.steps.to_string()),
        ("seed", p.info.seed.to_string()),
    ];
    write_f32_tensors(&tensors, &metadata).map_err(|e| PolicyFileError::Write(e.to_string()))
}

/// Loads a policy for `expected`, refusing other tasks, other formats, wrong shapes, NaNs.
pub fn from_bytes(bytes: &[u8], expected: Task) -> Result<Policy, PolicyFileError> {
    let (st, md) = open(bytes).map_err(PolicyFileError::NotSafetensors)?;
    let get = |k: &str| md.get(k).cloned();
    check_header(&md, FORMAT, FORMAT_VERSION, expected).map_err(|p| match p {
        HeaderProblem::Format(found) => PolicyFileError::ForeignFormat { found },
        HeaderProblem::Version(found) => PolicyFileError::Version { found },
        HeaderProblem::Task(found) => PolicyFileError::WrongTask { expected, found },
    })?;
    let hidden_raw = get("hidden").unwrap_or_default();
    let hidden: Vec<usize> = hidden_raw.split(',').map(|h| h.parse()).collect::<Result<_, _>>().map_err(|_| {
        PolicyFileError::Metadata { key: "hidden", detail: format!("\"{hidden_raw}\" is not a list of layer widths") }
    })?;
    let number = |key: &'static str| -> Result<u64, PolicyFileError> {
        let raw = get(key).unwrap_or_default();
        raw.parse().map_err(|_| PolicyFileError::Metadata { key, detail: format!("{raw:?} is not a number") })
    };
    let (o, a) = (expected.obs_dim(), expected.act_dim());
    let mut sizes = vec![o + GOAL_DIM];
    sizes.extend(&hidden);
    sizes.push(a);
    let mut layers = vec![];
    for (i, w) in sizes.windows(2).enumerate() {
        let (fan_in, fan_out) = (w[0], w[1]);
        layers.push(Dense {
            weight: read_f32(&st, &format!("actor.layers.{i}.weight"), &[fan_out, fan_in])?,
            bias: read_f32(&st, &format!("actor.layers.{i}.bias"), &[fan_out])?,
            fan_in,
            fan_out,
        });
    }
    let std_ok = |name: &str, v: Vec<f32>| -> Result<Vec<f32>, PolicyFileError> {
        match v.iter().position(|s| *s <= 0.0) {
            Some(index) => {
                Err(PolicyFileError::Metadata { key: "std", detail: format!("{name}[{index}] is not positive") })
            }
            None => Ok(v),
        }
    };
    Ok(Policy {
        task: expected,
        layers,
        obs_mean: read_f32(&st, "obs_norm.mean", &[o])?,
        obs_std: std_ok("obs_norm.std", read_f32(&st, "obs_norm.std", &[o])?)?,
        goal_mean: read_f32(&st, "goal_norm.mean", &[GOAL_DIM])?,
        goal_std: std_ok("goal_norm.std", read_f32(&st, "goal_norm.std", &[GOAL_DIM])?)?,
        info: PolicyInfo { method: get("method").unwrap_or_default(), steps: number("steps")?, seed: number("seed")? },
    })
}
