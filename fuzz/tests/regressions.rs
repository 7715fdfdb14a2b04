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

/// Rewrites a safetensors file's JSON header; the tensors' offsets count from the header's
/// end, so the data needs no change.
fn with_header(bytes: &[u8], edit: impl FnOnce(&mut serde_json::Value)) -> Vec<u8> {
    let n = u64::from_le_bytes(bytes[..8].try_into().unwrap()) as usize;
    let mut header: serde_json::Value = serde_json::from_slice(&bytes[8..8 + n]).unwrap();
    edit(&mut header);
    let mut text = serde_json::to_vec(&header).unwrap();
    text.resize(text.len().div_ceil(8) * 8, b' ');
    [&(text.len() as u64).to_le_bytes()[..], &text, &bytes[8 + n..]].concat()
}

fn seed(target: &str, name: &str) -> Vec<u8> {
    std::fs::read(root().join("seeds").join(target).join(name)).unwrap()
}

/// Headers that claim 10^12 elements are refused from the header alone: nothing of that
/// size is allocated (the test would abort if it were).
#[test]
fn headers_claiming_10_12_elements_are_refused_before_allocating() {
    use acssil_core::env::Task;
    let demos = with_header(&seed("demos", "needle-pick-1.safetensors"), |h| {
        h["__metadata__"]["episodes"] = "1000000000000".into();
    });
    let err = acssil_core::io::demos::load_state_demos(&demos, Task::NeedlePick).unwrap_err().to_string();
    assert!(err.contains("has shape [1, 51, 19], expected [1000000000000, 51, 19]"), "{err}");

    let policy = with_header(&seed("policy", "ac-ssil-tiny.safetensors"), |h| {
        h["__metadata__"]["hidden"] = "1000000000000,8,8".into();
    });
    let err = acssil_core::io::policy::from_bytes(&policy, Task::NeedlePick).unwrap_err().to_string();
    assert!(err.contains("expected [1000000000000, 22]"), "{err}");

    let tensor = with_header(&seed("policy", "ac-ssil-tiny.safetensors"), |h| {
        h["actor.layers.0.weight"]["shape"] = serde_json::json!([1_000_000_000_000u64, 22]);
    });
    assert!(acssil_core::io::policy::from_bytes(&tensor, Task::NeedlePick).is_err());

    let ckpt = with_header(&seed("checkpoint", "base-ac-tiny.safetensors"), |h| {
        let state = h["__metadata__"]["state"].as_str().unwrap().to_string();
        let mut state: serde_json::Value = serde_json::from_str(&state).unwrap();
        state["replay_size"] = 1_000_000_000_000u64.into();
        h["__metadata__"]["state"] = state.to_string().into();
    });
    let loaded = acssil_trainer::checkpoint::from_bytes(&ckpt, |_| unreachable!("refused before demos are read"));
    let err = format!("{:#}", loaded.err().expect("refused"));
    assert!(err.contains("it holds 1000000000000 replay episodes"), "{err}");
}

/// The crash an outside try found (3 of 200 mutated checkpoints): NaN bytes in the weights made
/// `acssil train --resume` panic at the first action ("actions are clipped and finite"). Now the
/// checkpoint is refused by name, and a NaN action in training is an error, not a panic.
#[test]
fn nan_weights_in_a_checkpoint_are_refused_not_panicked_on() {
    let mut bytes = seed("checkpoint", "base-ac-tiny.safetensors");
    let offset = {
        let st = safetensors::SafeTensors::deserialize(&bytes).unwrap();
        st.tensor("actor.0").unwrap().data().as_ptr() as usize - bytes.as_ptr() as usize
    };
    bytes[offset + 8..offset + 12].copy_from_slice(&f32::NAN.to_le_bytes());
    let loaded = acssil_trainer::checkpoint::from_bytes(&bytes, |_| Ok(acssil_core::demos::LearnerDemos::None));
    let err = format!("{:#}", loaded.err().expect("refused"));
    assert!(err.contains("tensor 'actor.0' holds a NaN or infinite value at flat index 2"), "{err}");
    acssil_fuzz::checkpoint(&bytes);
}
