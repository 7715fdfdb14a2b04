//! The fidelity harness on the committed SurRoL recordings: every start is one our scene holds,
//! and no number is worse than the committed baseline of each buildable scene version, so a
//! change to a scene cannot lose fidelity to SurRoL unseen (a change that gains it rewrites the
//! baseline with `acssil fidelity --scene-version N --json`).

use std::path::{Path, PathBuf};
use std::sync::OnceLock;

use acssil_core::env::{Task, BUILDABLE_SCENE_VERSIONS};
use acssil_trainer::fidelity::{measure, recording_files, regressions, FidelityReport, DEFAULT_DIR};

fn repo() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("..")
}

fn baseline(version: u32) -> FidelityReport {
    let path = repo().join(DEFAULT_DIR).join(format!("baseline-v{version}.json"));
    let text = std::fs::read_to_string(&path).unwrap_or_else(|e| panic!("{}: {e}", path.display()));
    serde_json::from_str(&text).unwrap()
}

/// Every committed recording replayed in `version`, once per test run (a minute of one core
/// for version 5).
fn measured(version: u32) -> &'static FidelityReport {
    static MEASURED: [OnceLock<FidelityReport>; 2] = [OnceLock::new(), OnceLock::new()];
    let slot = BUILDABLE_SCENE_VERSIONS.iter().position(|&v| v == version).expect("a buildable version");
    MEASURED[slot].get_or_init(|| {
        let files = recording_files(&[repo().join(DEFAULT_DIR)]).unwrap();
        measure(&files, version, &mut |_| {}).unwrap().0
    })
}

fn kind<'a>(report: &'a FidelityReport, task: Task, name: &str) -> &'a acssil_core::fidelity::KindSummary {
    report.kinds.iter().find(|k| k.task == task.name() && k.kind == name).unwrap()
}

#[test]
fn version_4_is_no_further_from_surrol_than_its_baseline() {
    no_further_than_baseline(4);
}

#[test]
fn version_5_is_no_further_from_surrol_than_its_baseline() {
    no_further_than_baseline(5);
}

fn no_further_than_baseline(version: u32) {
    assert!(BUILDABLE_SCENE_VERSIONS.contains(&version));
    let now = measured(version);
    let base = baseline(version);
    assert_eq!(base.scene_version, version);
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
    let worse = regressions(&base, now);
    assert!(worse.is_empty(), "fidelity to SurRoL got worse:\n  {}", worse.join("\n  "));
}

/// What version 5's servoed tool gained over version 4's kinematic one, on SurRoL's own oracle
/// and probes (docs/scenes.md, scene version 5): the weld forms in the step SurRoL's does,
/// free motion tracks SurRoL's servo, a push moves the needle, and a hand-over with PSM1
/// opening as PSM2 closes succeeds as in SurRoL.
#[test]
fn version_5_welds_moves_and_hands_over_as_surrol_does_where_version_4_did_not() {
    let (v4, v5) = (baseline(4), measured(5));
    for task in [Task::NeedlePick, Task::PegTransfer] {
        assert!(kind(&v4, task, "oracle-0").events_agree < 0.1, "{task}: v4's weld timing agreed");
        assert!(kind(v5, task, "oracle-0").events_agree >= 0.95, "{task}: {:?}", kind(v5, task, "oracle-0"));
    }
    for task in Task::ALL {
        let (old, new) = (kind(&v4, task, "random").tip_mm_median, kind(v5, task, "random").tip_mm_median);
        assert!(new < 0.1 && new < old / 2.0, "{task}: free-motion tip error {new} mm (v4 {old})");
    }
    let push = kind(v5, Task::NeedlePick, "probe-push");
    assert!(
        push.ours_travel_mm_median > 20.0,
        "the needle moved {} mm (SurRoL {})",
        push.ours_travel_mm_median,
        push.surrol_travel_mm_median
    );
    let lead0 = kind(v5, Task::NeedleRegrasp, "probe-handover-lead0");
    assert!(lead0.outcome_agree >= 0.75 && kind(&v4, Task::NeedleRegrasp, "probe-handover-lead0").outcome_agree < 0.1);
}

#[test]
fn a_worse_scene_fails_the_check() {
    // The check itself: a report that lost agreement or gained error is caught.
    let base = baseline(4);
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
