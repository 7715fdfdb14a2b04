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
        assert!(fresh == bytes, "{path} is stale: regenerate it (docs/demos.md)");
    }
}

/// assets/policies/manifest.json lists exactly the policy files beside it (the playground
/// fetches only what it lists), and each loads for its task with the method it names.
#[test]
fn shipped_policies_match_their_manifest() {
    let dir = format!("{}/../assets/policies", env!("CARGO_MANIFEST_DIR"));
    let manifest: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(format!("{dir}/manifest.json")).unwrap()).unwrap();
    let listed = manifest["policies"].as_object().expect("a 'policies' object");
    let mut files: Vec<String> = std::fs::read_dir(&dir)
        .unwrap()
        .map(|e| e.unwrap().file_name().into_string().unwrap())
        .filter(|n| n.ends_with(".safetensors"))
        .collect();
    files.sort();
    let mut named: Vec<String> = listed.values().map(|v| v["file"].as_str().unwrap().to_string()).collect();
    named.sort();
    assert_eq!(files, named, "manifest.json and the files in {dir} disagree");
    for (task, entry) in listed {
        let task: Task = task.parse().unwrap();
        let bytes = std::fs::read(format!("{dir}/{}", entry["file"].as_str().unwrap())).unwrap();
        let policy = acssil_core::io::policy::from_bytes(&bytes, task).unwrap();
        assert_eq!(policy.info.method, entry["method"].as_str().unwrap(), "{task}");
        // The success the manifest (and the results table) states on episodes training never
        // evaluated is what this build measures.
        let unseen = &entry["unseen_eval"];
        assert_eq!(
            unseen["scene_version"],
            acssil_core::env::SCENE_VERSION,
            "{task}: re-measure it on this scene version"
        );
        let (episodes, seed) = (unseen["episodes"].as_u64().unwrap() as usize, unseen["seed"].as_u64().unwrap());
        assert_ne!(seed, policy.info.seed, "{task}: the unseen seed must differ from the run's");
        let (rate, _) = acssil_core::learn::eval::evaluate(&policy, episodes, seed).unwrap();
        assert_eq!(rate, unseen["success_rate"].as_f64().unwrap(), "{task}: `acssil eval --policy assets/policies/{task}.safetensors --task {task} --episodes {episodes} --seed {seed}`");
    }
}
