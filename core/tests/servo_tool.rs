//! Scene version 5's servoed tool (`env::servo`): it behaves where it meets the scene as
//! SurRoL's measured tool does, and it is reproducible (its experts: `experts.rs`).

use acssil_core::env::expert::Expert;
use acssil_core::env::{Env, EnvError, Task, MAX_STEPS};

/// Open jaws driven straight down beside the object for 12 steps: the wrist's lowest height
/// and the largest jaw reading on the way.
fn press(task: Task, seed: u64) -> (f32, f32) {
    let mut env = Env::with_version(task, 5).unwrap();
    let obs = env.reset(seed);
    // Over a point 2 cm real beside the object, as SurRoL's press probe.
    let (wrist, object) = (&obs.observation[0..3], &obs.observation[7..10]);
    let target = [object[0] - wrist[0], object[1] + 0.1 - wrist[1]];
    for _ in 0..8 {
        let a = [(target[0] / 0.4).clamp(-1.0, 1.0), (target[1] / 0.4).clamp(-1.0, 1.0), 0.0, 0.0, 1.0];
        env.step(&a).unwrap();
    }
    let (mut lowest, mut widest) = (f32::MAX, 0.0f32);
    for _ in 0..12 {
        let o = env.step(&[0.0, 0.0, -1.0, 0.0, 1.0]).unwrap().obs.observation;
        lowest = lowest.min(o[2]);
        widest = widest.max(o[6]);
    }
    (lowest, widest)
}

#[test]
fn the_pad_lets_the_tool_through_and_the_peg_board_forces_the_fingers_open() {
    let floor = Task::NeedlePick.wrist_reach()[0].0.z;
    // SurRoL's tool goes through its tray's pad: the wrist reaches its reach floor with the jaw
    // as commanded (0.70 rad).
    let (lowest, widest) = press(Task::NeedlePick, 3);
    assert!(lowest < floor + 0.002, "NeedlePick: the wrist stopped at {lowest} above the floor {floor}");
    assert!(widest < 0.75, "NeedlePick: the fingers were forced open to {widest}");
    // PegTransfer's board forces SurRoL's fingers open (2.1 rad, median) and stops its wrist
    // 0.07 above the floor. Ours are forced open too, but past their limits, and the wrist goes
    // on down (a departure left open; docs/scenes.md).
    let (_, widest) = press(Task::PegTransfer, 3);
    assert!(widest > 1.2, "PegTransfer: the jaw read at most {widest}");
}

#[test]
fn the_servoed_scene_is_reproducible_and_versions_are_checked() {
    let run = || {
        let mut env = Env::with_version(Task::NeedleRegrasp, 5).unwrap();
        let mut obs = env.reset(11);
        let mut expert = Expert::new(&env).unwrap();
        for _ in 0..MAX_STEPS {
            obs = env.step(&expert.act(&obs)).unwrap().obs;
        }
        obs
    };
    assert_eq!(run(), run());
    assert_eq!(Env::with_version(Task::NeedlePick, 3).err(), Some(EnvError::UnknownSceneVersion(3)));
    assert_eq!(Env::with_version(Task::NeedlePick, 5).unwrap().version(), 5);
    // The default build is still version 4, bit for bit (the rollout fixture holds that).
    assert_eq!(Env::new(Task::NeedlePick).version(), 4);
}
