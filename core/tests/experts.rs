//! The scripted experts succeed at the final step in >= 97% of 200 episodes per task, on
//! seeds they were never tuned on (tuning used seeds 0..100 and 5000..5200), in the default
//! scene version and in version 5 (the servoed tool).

use acssil_core::env::expert::Expert;
use acssil_core::env::{Env, Task, MAX_STEPS};

fn success_rate(task: Task, seeds: std::ops::Range<u64>) -> f64 {
    success_rate_in(Env::new(task), seeds)
}

fn success_rate_in(mut env: Env, seeds: std::ops::Range<u64>) -> f64 {
    let n = seeds.end - seeds.start;
    let mut wins = 0;
    for seed in seeds {
        let mut obs = env.reset(seed);
        let mut expert = Expert::new(&env).unwrap();
        let mut last = false;
        for _ in 0..MAX_STEPS {
            let s = env.step(&expert.act(&obs)).unwrap();
            last = s.success;
            obs = s.obs;
        }
        wins += last as u64;
    }
    wins as f64 / n as f64
}

#[test]
fn needle_pick_expert() {
    let r = success_rate(Task::NeedlePick, 900_000..900_200);
    assert!(r >= 0.97, "{r}");
}

#[test]
fn gauze_retrieve_expert() {
    let r = success_rate(Task::GauzeRetrieve, 900_000..900_200);
    assert!(r >= 0.97, "{r}");
}

#[test]
fn peg_transfer_expert() {
    let r = success_rate(Task::PegTransfer, 900_000..900_200);
    assert!(r >= 0.97, "{r}");
}

#[test]
fn needle_regrasp_expert() {
    let r = success_rate(Task::NeedleRegrasp, 900_000..900_200);
    assert!(r >= 0.97, "{r}");
}

#[test]
fn every_expert_succeeds_on_scene_version_5() {
    for task in Task::ALL {
        let r = success_rate_in(Env::with_version(task, 5).unwrap(), 900_000..900_200);
        assert!(r >= 0.97, "{task}: {r} on scene version 5");
    }
}
