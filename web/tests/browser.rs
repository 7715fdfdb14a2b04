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

const SHIPPED_POLICY: &[u8] = include_bytes!("../../assets/policies/needle-pick.safetensors");
/// `acssil eval --policy assets/policies/needle-pick.safetensors --task needle-pick
/// --episodes 1 --seed 1 --trace` (trainer/tests/cli.rs holds it equal to a fresh native run).
const NATIVE_TRACE: &str = include_str!("../../tests/fixtures/trace-needle-pick-s1.jsonl");

#[derive(serde::Deserialize)]
struct TraceLine {
    t: usize,
    observation: Vec<f32>,
    desired_goal: Vec<f32>,
    action: Vec<f32>,
    reward: f32,
    success: bool,
}

fn bits(v: &[f32]) -> Vec<u32> {
    v.iter().map(|x| x.to_bits()).collect()
}

#[wasm_bindgen_test]
fn playground_rollout_of_the_shipped_policy_equals_native_eval_trace() {
    let mut pg = acssil_web::Playground::new("needle-pick").unwrap();
    pg.load_policy_file(SHIPPED_POLICY, true).unwrap();
    pg.select("shipped").unwrap();
    pg.reset(1);
    let lines: Vec<TraceLine> = NATIVE_TRACE.lines().map(|l| serde_json::from_str(l).unwrap()).collect();
    assert_eq!(lines.len(), 50);
    for line in &lines {
        let obs = pg.observation().unwrap();
        assert_eq!(bits(&obs.observation), bits(&line.observation), "observation at step {}", line.t);
        assert_eq!(bits(&obs.desired_goal), bits(&line.desired_goal), "goal at step {}", line.t);
        pg.step_state().unwrap();
        let panel = pg.panel();
        assert_eq!(bits(&panel.action), bits(&line.action), "action at step {}", line.t);
        assert_eq!(panel.success, line.success, "success at step {}", line.t);
        assert_eq!(line.reward, if line.success { 0.0 } else { -1.0 });
    }
}

#[wasm_bindgen_test]
fn playground_refuses_a_policy_for_another_task_and_keeps_its_own() {
    let mut pg = acssil_web::Playground::new("peg-transfer").unwrap();
    let err = pg.load_policy_file(SHIPPED_POLICY, false).unwrap_err();
    assert!(err.contains("needle-pick"), "{err}");
    assert!(pg.select("file").is_err());
    let mut bad = SHIPPED_POLICY.to_vec();
    bad.truncate(bad.len() / 2);
    assert!(acssil_web::Playground::new("needle-pick").unwrap().load_policy_file(&bad, true).is_err());
}

#[wasm_bindgen_test]
fn kd_tree_matches_brute_force_in_wasm() {
    use acssil_core::learn::knn::{KnnBackend, Matcher};
    use acssil_core::seed::Rng32;
    let mut rng = Rng32::from_seed(3);
    let keys: Vec<f32> = (0..400 * 22).map(|_| rng.normal()).collect();
    let m = Matcher::new(keys, 22, KnnBackend::KdTree);
    assert!(m.uses_tree());
    for _ in 0..20 {
        let q: Vec<f32> = (0..22).map(|_| rng.normal()).collect();
        let tree: Vec<f32> = m.nearest(&q, 5).iter().map(|p| p.0).collect();
        let brute: Vec<f32> = m.brute_force(&q, 5).iter().map(|p| p.0).collect();
        assert_eq!(tree, brute);
    }
}
