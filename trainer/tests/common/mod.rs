//! Helpers shared by the command-line tests.
// Each test binary that includes this module uses only some of it.
#![allow(dead_code)]

use std::path::{Path, PathBuf};
use std::process::{Command, Output};

pub fn acssil(args: &[&str]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_acssil")).args(args).output().unwrap()
}

/// An empty folder under the temp dir, named by test and process.
pub fn fresh_dir(name: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!("acssil-test-{}-{name}", std::process::id()));
    let _ = std::fs::remove_dir_all(&d);
    d
}

/// `fresh_dir`, created.
pub fn created_dir(name: &str) -> PathBuf {
    let d = fresh_dir(name);
    std::fs::create_dir_all(&d).unwrap();
    d
}

/// A run small enough for a test: 32-wide layers, a train row every 100 steps, an evaluation
/// and a checkpoint every 200.
pub const TINY: &[&str] = &[
    "--set",
    "ddpg.hidden=32",
    "--set",
    "ddpg.batch_size=16",
    "--set",
    "train.seed_episodes=2",
    "--set",
    "train.updates_per_episode=2",
    "--set",
    "train.log_every_episodes=2",
    "--set",
    "train.eval_every=200",
    "--set",
    "train.checkpoint_every=200",
    "--set",
    "train.eval_episodes=2",
];

/// metrics.csv without the wall-clock (perf/*) columns.
pub fn metrics_without_clock(dir: &Path) -> Vec<String> {
    let text = std::fs::read_to_string(dir.join("metrics.csv")).unwrap();
    let header: Vec<&str> = text.lines().next().unwrap().split(',').collect();
    text.lines()
        .map(|l| {
            l.split(',')
                .zip(&header)
                .filter(|(_, h)| !h.starts_with("perf/"))
                .map(|(v, _)| v)
                .collect::<Vec<_>>()
                .join(",")
        })
        .collect()
}
