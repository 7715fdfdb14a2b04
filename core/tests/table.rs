//! SurRoL's table under every task: whatever the arms do, no object's reading leaves the range
//! SurRoL's scene could produce (below the table top, or flung off it).

use acssil_core::env::expert::Expert;
use acssil_core::env::{Env, Task, MAX_STEPS, TABLE_TOP};
use acssil_core::seed::Rng32;
use glam::Vec3;

/// SurRoL's table (`table.urdf`, 1.5 x 1 m real at (0.5, 0) x 5) spans these x and y; no
/// object is carried above the workspace top plus a needle's length.
const X_RANGE: (f32, f32) = (2.5 - 3.75, 2.5 + 3.75);
const Y_HALF: f32 = 2.5;
const Z_MAX: f32 = 4.2;
/// How far a body may be below the table top: contact slop, and one case of 1,600 episodes
/// (GauzeRetrieve, seed 50296, step 37: 0.008 for one step) where a finger had pressed the
/// gauze into the tray's plate, the weld formed there and dragged it along under the floor.
/// A fall for ever, or one sunk into a half-space, goes far past it (8 cm).
const SINK: f32 = 0.01;

fn check_in_range(task: Task, what: &str, p: Vec3, seed: u64, t: usize) {
    assert!(
        p.z >= TABLE_TOP - SINK && p.z <= Z_MAX && p.x > X_RANGE.0 && p.x < X_RANGE.1 && p.y.abs() < Y_HALF,
        "{task} seed {seed} step {t}: {what} at {p} left SurRoL's range (table top {TABLE_TOP})"
    );
}

/// Every object reading of the observation (object position, waypoint links), the achieved
/// goal, and every dynamic body's centre of mass (PegTransfer's other blocks).
fn check_readings(env: &Env, obs: &acssil_core::env::GoalObs, seed: u64, t: usize) {
    let task = env.task();
    let o = &obs.observation;
    let arms = task.arms();
    let object = 7 * arms;
    let first_waypoint = object + 3 + 3 * arms;
    let at = |i: usize| Vec3::new(o[i], o[i + 1], o[i + 2]);
    check_in_range(task, "object", at(object), seed, t);
    for w in 0..arms {
        check_in_range(task, "waypoint link", at(first_waypoint + 6 * w), seed, t);
    }
    check_in_range(task, "achieved goal", Vec3::from_array(obs.achieved_goal), seed, t);
    let scene = env.scene().unwrap();
    for body in scene.world.bodies.iter().filter(|(_, b)| b.is_dynamic()) {
        check_in_range(task, "a dynamic body", body.1.center_of_mass(), seed, t);
    }
}

/// 200 episodes of uniform random actions and 200 of the expert with N(0, 0.5²) noise on every
/// action value (the jaw's sign flips often, so objects are dropped from every height).
#[test]
fn no_object_leaves_the_table_or_surrols_range() {
    for task in Task::ALL {
        let mut env = Env::new(task);
        let mut rng = Rng32::from_seed(task as u64 + 100);
        let mut below_start = 0;
        for episode in 0..400u64 {
            let seed = 50_000 + episode;
            let mut obs = env.reset(seed);
            let start_z = obs.achieved_goal[2];
            let mut expert = Expert::new(&env).unwrap();
            check_readings(&env, &obs, seed, 0);
            for t in 1..=MAX_STEPS {
                let action: Vec<f32> = if episode < 200 {
                    (0..task.act_dim()).map(|_| rng.uniform(-1.0, 1.0)).collect()
                } else {
                    expert.act(&obs).iter().map(|a| a + 0.5 * rng.normal()).collect()
                };
                obs = env.step(&action).unwrap().obs;
                check_readings(&env, &obs, seed, t);
            }
            below_start += (obs.achieved_goal[2] < start_z - 0.05) as usize;
        }
        // The check saw objects fall: NeedleRegrasp's needle (held in the air at the start)
        // must have been dropped onto the table in some episodes.
        if task == Task::NeedleRegrasp {
            assert!(below_start > 20, "only {below_start} needles dropped: the test exercised nothing");
        }
    }
}
