//! The learner: DDPG + HER with state-only imitation (SSIL, AC-SSIL) and the demo-guided
//! baselines on the same backbone.

pub mod ddpg;
pub mod error;
pub mod eval;
pub mod idm;
pub mod kernels;
pub mod knn;
pub mod labels;
pub mod learner;
pub mod losses;
pub mod mlp;
pub mod norm;
pub mod ops;
pub mod policy;
pub mod replay;
pub mod sac;
pub mod trainer;
