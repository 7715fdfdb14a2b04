//! The fidelity harness on the committed SurRoL recordings: every start is one our scene holds,
//! and no number is worse than the committed baseline of this scene version, so a change to a
//! scene cannot lose fidelity to SurRoL unseen (a change that gains it rewrites the baseline
//! with `acssil fidelity --json`).

use std::path::{Path, PathBuf};

use acssil_core::env::{Task, SCENE_VERSION};
use acssil_trainer::fidelity::{measure, recording_files, regressions, FidelityReport, DEFAULT_DIR};

fn repo() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("..")
}

fn baseline() -> FidelityReport {
    let path = repo().join(DEFAULT_DIR).join(format!("baseline-v{SCENE_VERSION}.json"));
    let text = std::fs::read_to_string(&path).unwrap_or_else(|e| panic!("{}: {e}", path.display()));
    serde_json::from_str(&text).unwrap()
}

#[test]
fn the_scene_is_no_further_from_surrol_than_its_baseline() {
    let files = recording_files(&[repo().join(DEFAULT_DIR)]).unwrap();
    let (now, _) = measure(&files, &mut |_| {}).unwrap();
    let base = baseline();
    assert_eq!(base.scene_version, SCENE_VERSION);
    // Every task is measured, on at least 50 episodes of the oracle, random actions and probes.
    for task in Task::ALL {
        let kinds: Vec<_> = now.kinds.iter().filter(|k| k.task == task.name()).collect();
        for needed in ["oracle-0", "oracle-0.1", "oracle-0.3", "random"] {
            assert!(kinds.iter().any(|k| k.kind == needed && k.episodes >= 50), "{task}: no {needed} recording");
        }
        assert!(kinds.iter().filter(|k| k.kind.starts_with("probe-")).count() >= 4, "{task}: too few probes");
    }
    for k in &now.kinds {
        assert_eq!(k.refused, 0, "{} {}: our scene refused SurRoL starts: {:?}", k.task, k.kind, k.refused_because);
    }
    let worse = regressions(&base, &now);
    assert!(worse.is_empty(), "fidelity to SurRoL got worse:\n  {}", worse.join("\n  "));
}

#[test]
fn a_worse_scene_fails_the_check() {
    // The check itself: a report that lost agreement or gained error is caught.
    let base = baseline();
    let mut worse = base.clone();
    worse.kinds[0].outcome_agree -= 0.02;
    worse.kinds[1].tip_mm_median += 0.1;
    worse.kinds[2].refused += 1;
    let found = regressions(&base, &worse);
    assert_eq!(found.len(), 3, "{found:?}");
    let mut better = base.clone();
    better.kinds[0].tip_mm_p95 *= 0.5;
    better.kinds[0].events_agree = 1.0;
    assert!(regressions(&base, &better).is_empty());
    let mut fewer = base.clone();
    fewer.kinds.pop();
    assert_eq!(regressions(&base, &fewer).len(), 1);
}
