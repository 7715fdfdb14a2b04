//! The native half of the native/wasm bit-identity check: today's native rollouts must equal
//! the committed fixture, which the browser test (web/tests/browser.rs) also checks against.
//! Regenerate after an intended scene change with ACSSIL_UPDATE_FIXTURES=1 (and bump
//! SCENE_VERSION).

use acssil_core::rollout::{fixture_digests, RolloutDigest};

const FIXTURE: &str = concat!(env!("CARGO_MANIFEST_DIR"), "/../tests/fixtures/rollouts.json");

#[test]
fn native_rollouts_match_the_committed_fixture() {
    let now = fixture_digests();
    if std::env::var_os("ACSSIL_UPDATE_FIXTURES").is_some() {
        let json = serde_json::to_string_pretty(&now).unwrap();
        std::fs::write(FIXTURE, json + "\n").unwrap();
    }
    let text = std::fs::read_to_string(FIXTURE).expect("fixture present");
    let committed: Vec<RolloutDigest> = serde_json::from_str(&text).unwrap();
    assert_eq!(committed.len(), 8);
    for (c, n) in committed.iter().zip(&now) {
        assert_eq!(c, n, "{} {:?} diverged from the fixture", c.task, c.policy);
    }
}
