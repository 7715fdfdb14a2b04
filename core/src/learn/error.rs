//! The learner's errors.

use crate::config::Method;
use crate::env::Task;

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
    #[error("method {0} learns from demonstrated actions; this demo file is state-only (collect one with actions, or pick a state-only method: actor-ssil, ac-ssil, ac-std)")]
    DemoActionsNeeded(Method),
    #[error("replay.demos = \"recorded\" needs a demo file with actions; this one is state-only (use replay.demos = \"none\")")]
    DemoActionsMissing,
}

pub type Result<T> = core::result::Result<T, LearnError>;

pub(crate) fn finite(what: &'static str, value: f32, step: u64) -> Result<f32> {
    if value.is_finite() {
        Ok(value)
    } else {
        Err(LearnError::NonFinite { what, value, step })
    }
}
