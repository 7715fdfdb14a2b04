//! `compute.kernels`: the portable kernels (AVX2+FMA) give the same run on every x86_64
//! machine, the committed one, which was made before the AVX-512 kernels were switched on and
//! so ran on AVX2+FMA whatever the CPU; the native ones are this CPU's fastest and, on an
//! AVX-512 CPU, another summation order. Regenerate the fixture after an intended change to a
//! run's numbers with ACSSIL_UPDATE_FIXTURES=1 (on any x86_64 machine: it is the portable run).
#![cfg(target_arch = "x86_64")]

use std::path::Path;

mod common;
use common::{acssil, fresh_dir, metrics_without_clock, TINY};

const FIXTURE: &str = concat!(env!("CARGO_MANIFEST_DIR"), "/../tests/fixtures/portable-run");

fn train(dir: &Path, steps: &str, extra: &[&str]) {
    let mut args =
        vec!["train", "--task", "needle-pick", "--method", "ac-ssil", "--seed", "4", "--steps", steps, "--out"];
    args.push(dir.to_str().unwrap());
    args.extend_from_slice(TINY);
    args.extend_from_slice(extra);
    let o = acssil(&args);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
}

fn run_json(dir: &Path) -> serde_json::Value {
    serde_json::from_str(&std::fs::read_to_string(dir.join("run.json")).unwrap()).unwrap()
}

const PORTABLE: &[&str] = &["--set", "compute.kernels=\"portable\""];

#[test]
fn portable_kernels_give_the_committed_run_and_native_ones_are_the_cpus_own() {
    let portable = fresh_dir("kernels-portable");
    train(&portable, "600", PORTABLE);
    let (metrics, policy) =
        (metrics_without_clock(&portable), std::fs::read(portable.join("policy.safetensors")).unwrap());
    if std::env::var_os("ACSSIL_UPDATE_FIXTURES").is_some() {
        std::fs::write(Path::new(FIXTURE).join("metrics.csv"), metrics.join("\n") + "\n").unwrap();
        std::fs::write(Path::new(FIXTURE).join("policy.safetensors"), &policy).unwrap();
    }
    let committed = std::fs::read_to_string(Path::new(FIXTURE).join("metrics.csv")).unwrap();
    assert!(metrics.len() > 6 && metrics.iter().any(|l| l.contains(",eval,")));
    assert_eq!(metrics, committed.lines().collect::<Vec<_>>(), "the portable run's metrics moved");
    assert!(
        policy == std::fs::read(Path::new(FIXTURE).join("policy.safetensors")).unwrap(),
        "the portable policy moved"
    );
    assert_eq!(run_json(&portable)["kernels"], "avx2-fma");

    let native = fresh_dir("kernels-native");
    train(&native, "600", &[]);
    let avx512 = std::arch::is_x86_feature_detected!("avx512f");
    assert_eq!(run_json(&native)["kernels"], if avx512 { "avx512f" } else { "avx2-fma" });
    let native_policy = std::fs::read(native.join("policy.safetensors")).unwrap();
    if avx512 {
        assert!(native_policy != policy, "AVX-512 trained the AVX2 run's policy bit for bit");
    } else {
        assert_eq!(metrics_without_clock(&native), metrics);
        assert!(native_policy == policy);
    }
}

/// A run resumed where its kernels differ from those it started on (here: run.json says it
/// ran on AVX-512 so far) continues on this CPU's and records from which step.
#[test]
fn a_resume_on_other_kernels_is_recorded() {
    let dir = fresh_dir("kernels-resume");
    train(&dir, "400", PORTABLE);
    let mut run = run_json(&dir);
    run["kernels"] = "avx512f".into();
    std::fs::write(dir.join("run.json"), serde_json::to_string_pretty(&run).unwrap()).unwrap();
    let o = acssil(&["train", "--resume", dir.to_str().unwrap(), "--steps", "600"]);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    assert!(String::from_utf8_lossy(&o.stderr).contains("used avx512f kernels until step 400"));
    let run = run_json(&dir);
    assert_eq!(run["kernels"], "avx512f");
    assert_eq!(run["kernels_after_resume"], serde_json::json!([{ "step": 400, "kernels": "avx2-fma" }]));
    let committed = std::fs::read_to_string(Path::new(FIXTURE).join("metrics.csv")).unwrap();
    assert_eq!(metrics_without_clock(&dir), committed.lines().collect::<Vec<_>>(), "resumed portable run diverged");
    // The same kernels as the last ones recorded: nothing more to say.
    let o = acssil(&["train", "--resume", dir.to_str().unwrap(), "--steps", "800"]);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    assert_eq!(run_json(&dir)["kernels_after_resume"].as_array().unwrap().len(), 1);
}
