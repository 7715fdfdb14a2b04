//! The learner: DDPG + HER with state-only imitation (SSIL, AC-SSIL).

pub mod agent;
pub mod knn;
pub mod mlp;
pub mod norm;
pub mod ops;
pub mod policy;
pub mod replay;
