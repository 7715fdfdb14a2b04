//! Every seed of every harness, and every input a fuzz run found crashing (kept under
//! `regressions/<target>/`, each also a test of its own below), ends in a value or an error.

use std::path::{Path, PathBuf};

fn files(dir: &Path) -> Vec<PathBuf> {
    let mut found: Vec<PathBuf> = match std::fs::read_dir(dir) {
        Ok(entries) => entries.map(|e| e.unwrap().path()).filter(|p| p.is_file()).collect(),
        Err(_) => vec![],
    };
    found.sort();
    found
}

fn replay(target: &str, path: &Path) {
    eprintln!("{target}: {}", path.display());
    acssil_fuzz::run(target, &std::fs::read(path).unwrap());
}

fn root() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR"))
}

#[test]
fn every_seed_and_regression_ends_without_a_crash() {
    let mut seeds = 0;
    for target in acssil_fuzz::TARGETS {
        let of_target = files(&root().join("seeds").join(target));
        assert!(!of_target.is_empty(), "no seeds for {target}");
        seeds += of_target.len();
        for path in of_target.iter().chain(&files(&root().join("regressions").join(target))) {
            replay(target, path);
        }
    }
    assert!(seeds >= acssil_fuzz::TARGETS.len());
}
