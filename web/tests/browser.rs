//! Runs in headless Chromium (wasm-bindgen-test-runner): core's scenes in the browser must
//! reproduce the native rollouts bit for bit (the fixture is checked natively too).

use acssil_core::env::{Env, Task};
use acssil_core::rollout::{fixture_digests, RolloutDigest};
use wasm_bindgen_test::*;

wasm_bindgen_test_configure!(run_in_browser);

const FIXTURE: &str = include_str!("../../tests/fixtures/rollouts.json");

#[wasm_bindgen_test]
fn browser_rollouts_equal_native_fixture() {
    let native: Vec<RolloutDigest> = serde_json::from_str(FIXTURE).unwrap();
    let here = fixture_digests();
    assert_eq!(native.len(), here.len());
    for (n, h) in native.iter().zip(&here) {
        assert_eq!(n, h, "{} {:?}: wasm diverged from native", n.task, n.policy);
    }
}

#[wasm_bindgen_test]
fn browser_first_observation_equals_native() {
    let native: Vec<RolloutDigest> = serde_json::from_str(FIXTURE).unwrap();
    for n in &native {
        let obs = Env::new(n.task).reset(n.seed);
        let bits = |v: &[f32]| v.iter().map(|x| x.to_bits()).collect::<Vec<_>>();
        assert_eq!(bits(&obs.observation), bits(&n.first_observation), "{}", n.task);
    }
}

#[wasm_bindgen_test]
fn web_env_rejects_bad_input() {
    assert!(acssil_web::WebEnv::new("needle-poke").is_err());
    let mut env = acssil_web::WebEnv::new("needle-pick").unwrap();
    env.reset(1).unwrap();
    assert!(env.step(vec![0.0; 4]).is_err(), "wrong length");
    assert!(env.step(vec![0.0, f32::NAN, 0.0, 0.0, 0.0]).is_err(), "NaN");
    assert!(env.step(vec![0.0; 5]).is_ok());
    let mut e = Env::new(Task::NeedleRegrasp);
    e.reset(2);
    assert!(e.step(&[0.0; 10]).is_ok());
}
