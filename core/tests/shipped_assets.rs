//! The demos shipped in assets/demos are what `acssil demos --episodes 100 --seed 0` makes
//! with this build, byte for byte (so a scene change cannot leave them stale).

use acssil_core::demos::collect;
use acssil_core::env::Task;
use acssil_core::io::demos::{load_state_demos, to_bytes};

#[test]
fn shipped_demos_load_and_are_reproducible() {
    for task in Task::ALL {
        let path = format!("{}/../assets/demos/{}.safetensors", env!("CARGO_MANIFEST_DIR"), task.name());
        let bytes = std::fs::read(&path).unwrap_or_else(|e| panic!("{path}: {e}"));
        let demos = load_state_demos(&bytes, task).unwrap();
        assert_eq!(demos.episodes, 100);
        let fresh = to_bytes(&collect(task, 100, 0, true, &mut |_, _| {}).unwrap()).unwrap();
        assert!(fresh == bytes, "{path} is stale: regenerate it (README, 'Demos')");
    }
}
