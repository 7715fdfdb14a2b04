//! acssil core: SurRoL-like surgical scenes on rapier, scripted experts, state-only demos.
//! Builds for native targets and for wasm32 alike: no threads, no filesystem, no clocks.

pub mod config;
pub mod demos;
pub mod env;
pub mod fidelity;
pub mod io;
pub mod learn;
pub mod rollout;
pub mod seed;
