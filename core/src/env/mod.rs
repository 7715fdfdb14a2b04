//! Goal-conditioned surgical tasks modelled on SurRoL, built on rapier.
//!
//! The learning problem matches SurRoL's (observation layout, action semantics, sparse reward,
//! success thresholds, world frame and 5x scale; `surrol-dex-reference.md` §1). The physics
//! is a rapier model of it: a kinematic PSM end effector with two jaw fingers (`gripper`), one
//! file per task for the scene, and a scripted waypoint expert per task (`expert`).
//!
//! The API is data in, data out: [`Env::reset`] takes a seed and returns a [`GoalObs`],
//! [`Env::step`] takes an action and returns a [`Step`], and [`compute_reward`] is pure so that
//! hindsight relabelling can call it without a world.

pub mod expert;
pub mod gripper;
mod scene;
pub mod servo;
pub mod start;

mod gauze_retrieve;
mod needle_pick;
mod needle_regrasp;
mod peg_transfer;
mod tray;

use core::fmt;
use core::str::FromStr;

use serde::{Deserialize, Serialize};

pub use gripper::ToolModel;
pub use scene::{ObjectKind, Scene, WeldLift, TABLE_TOP};
pub use start::{ArmStart, ObjectPose, StartError, StartState};

/// Bumped whenever a change to a scene alters its trajectories (demo files record it).
/// 2: GauzeRetrieve's tray gained a half-space under its plate (the gauze could fall through).
/// 3: SurRoL's table under every task (objects fell for ever); in a hand-over the closed arm
/// takes the weld in the step the holder opens.
/// 4: PegTransfer's block hole closed at its corners to SurRoL's radius (a block over the goal
/// peg could rest 6.4 mm real off it and fail); the other tasks' trajectories are unchanged.
/// 5 (selectable, not yet the default): SurRoL's tool as servos on dynamic bodies: it collides
/// with the supports, the object and the other arm, fingers are force-limited joints, the
/// wrist follows SurRoL's servo profile inside a step, and SurRoL's grasp rule (activate on a
/// close, weld after the lift, force-limited, dropped on lost contact). See docs/scenes.md.
pub const SCENE_VERSION: u32 = 4;

/// The scene versions this build can simulate: 4 (the kinematic tool) and 5 (the servoed
/// one). Older versions are read in reports, not rebuilt.
pub const BUILDABLE_SCENE_VERSIONS: [u32; 2] = [4, 5];

/// The versions above that changed each task's trajectories (1 is every task's first).
const CHANGED_IN: [(Task, &[u32]); 4] = [
    (Task::NeedlePick, &[1, 3]),
    (Task::GauzeRetrieve, &[1, 2, 3]),
    (Task::PegTransfer, &[1, 3, 4]),
    (Task::NeedleRegrasp, &[1, 3]),
];

/// The newest scene version whose `task` is the one of `version`: a run recorded under a
/// version that did not touch its task counts as a run of every later version up to the
/// task's next change (a NeedleRegrasp run of version 3 is one of version 4). Versions past
/// this build's are returned as they are.
pub fn same_scene_until(task: Task, version: u32) -> u32 {
    if version > SCENE_VERSION {
        return version;
    }
    let changes = CHANGED_IN.iter().find(|(t, _)| *t == task).map_or(&[][..], |(_, c)| *c);
    changes.iter().find(|&&c| c > version).map_or(SCENE_VERSION, |&next| next - 1)
}
/// Episode length (SurRoL's `max_episode_steps`).
pub const MAX_STEPS: usize = 50;
/// Goal size (a 3D position).
pub const GOAL_DIM: usize = 3;
/// SurRoL's `SCALING`: 1 sim unit = 0.2 m real.
pub const SCALING: f32 = 5.0;
/// Success radius: 5 mm real.
pub const DISTANCE_THRESHOLD: f32 = 0.005 * SCALING;

/// One of the four tasks.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum Task {
    NeedlePick,
    GauzeRetrieve,
    PegTransfer,
    NeedleRegrasp,
}

impl Task {
    /// Every task, in the paper's order.
    pub const ALL: [Task; 4] = [Task::NeedlePick, Task::GauzeRetrieve, Task::PegTransfer, Task::NeedleRegrasp];

    /// The CLI name (`needle-pick`, ...).
    pub fn name(self) -> &'static str {
        match self {
            Task::NeedlePick => "needle-pick",
            Task::GauzeRetrieve => "gauze-retrieve",
            Task::PegTransfer => "peg-transfer",
            Task::NeedleRegrasp => "needle-regrasp",
        }
    }

    /// Observation size: 19, or 35 for the bimanual task.
    pub fn obs_dim(self) -> usize {
        if self.arms() == 2 {
            35
        } else {
            19
        }
    }

    /// Action size: 5 per arm.
    pub fn act_dim(self) -> usize {
        5 * self.arms()
    }

    /// Number of PSM arms.
    pub fn arms(self) -> usize {
        match self {
            Task::NeedleRegrasp => 2,
            _ => 1,
        }
    }

    /// Per arm, the box its wrist (observation values psm<i>.x, .y, .z) is held in: a commanded
    /// motion past a face ends on it, and moves less than it asked (`gripper::reach`).
    pub fn wrist_reach(self) -> Vec<(glam::Vec3, glam::Vec3)> {
        match self {
            Task::NeedleRegrasp => (0..2).map(|arm| gripper::reach(needle_regrasp::workspace(arm))).collect(),
            _ => vec![gripper::reach(needle_pick::workspace())],
        }
    }

    /// The observation layout, one name per value (written into demo metadata).
    pub fn observation_layout(self) -> Vec<String> {
        let arm = |i: usize| ["x", "y", "z", "roll", "pitch", "yaw", "jaw"].map(|c| format!("psm{i}.{c}")).to_vec();
        let xyz = |p: &str| ["x", "y", "z"].map(|c| format!("{p}.{c}")).to_vec();
        let rpy = |p: &str| ["roll", "pitch", "yaw"].map(|c| format!("{p}.{c}")).to_vec();
        let mut v = arm(1);
        if self.arms() == 2 {
            v.extend(arm(2));
        }
        v.extend(xyz("object"));
        v.extend(xyz("object-psm1"));
        if self.arms() == 2 {
            v.extend(xyz("object-psm2"));
        }
        v.extend(xyz("waypoint1"));
        v.extend(rpy("waypoint1"));
        if self.arms() == 2 {
            v.extend(xyz("waypoint2"));
            v.extend(rpy("waypoint2"));
        }
        v
    }
}

impl fmt::Display for Task {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.name())
    }
}

impl FromStr for Task {
    type Err = EnvError;
    fn from_str(s: &str) -> Result<Self, EnvError> {
        Task::ALL.into_iter().find(|t| t.name() == s).ok_or_else(|| EnvError::UnknownTask(s.to_string()))
    }
}

/// What a caller can get wrong.
#[derive(Debug, thiserror::Error, PartialEq)]
pub enum EnvError {
    #[error("unknown task '{0}'; valid tasks: needle-pick, gauze-retrieve, peg-transfer, needle-regrasp")]
    UnknownTask(String),
    #[error("action has {got} values, but {task} takes {expected}")]
    ActionLength { task: Task, expected: usize, got: usize },
    #[error("action value {index} is {value}, not a finite number")]
    ActionNotFinite { index: usize, value: f32 },
    #[error("the episode is over after {0} steps; call reset")]
    EpisodeOver(usize),
    #[error("step called before reset")]
    NotReset,
    #[error("scene version {0} cannot be built by this code; it builds versions 4 and 5")]
    UnknownSceneVersion(u32),
}

/// A goal-conditioned observation, as in gym's GoalEnv.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct GoalObs {
    pub observation: Vec<f32>,
    pub achieved_goal: [f32; 3],
    pub desired_goal: [f32; 3],
}

/// The result of one step. `truncated` marks the time limit; these tasks never terminate.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Step {
    pub obs: GoalObs,
    pub reward: f32,
    pub success: bool,
    pub truncated: bool,
}

/// SurRoL's success rule: L2 distance under 5 mm real, or, for PegTransfer, 5 mm in xy and
/// 4 mm in z.
pub fn is_success(achieved: &[f32; 3], desired: &[f32; 3], task: Task) -> bool {
    let d = |i: usize| achieved[i] - desired[i];
    match task {
        Task::PegTransfer => (d(0) * d(0) + d(1) * d(1)).sqrt() < DISTANCE_THRESHOLD && d(2).abs() < 0.004 * SCALING,
        _ => (d(0) * d(0) + d(1) * d(1) + d(2) * d(2)).sqrt() < DISTANCE_THRESHOLD,
    }
}

/// Sparse reward: 0 on success, -1 otherwise. Pure: HER calls it on relabelled goals.
pub fn compute_reward(achieved: &[f32; 3], desired: &[f32; 3], task: Task) -> f32 {
    if is_success(achieved, desired, task) {
        0.0
    } else {
        -1.0
    }
}

/// One environment of one task. The world is rebuilt from the seed on every reset, so no
/// state (contacts, joints, grasp flags) carries over between episodes.
pub struct Env {
    task: Task,
    version: u32,
    scene: Option<Scene>,
    t: usize,
}

impl Env {
    /// An env of the default scene version ([`SCENE_VERSION`]).
    pub fn new(task: Task) -> Self {
        Env { task, version: SCENE_VERSION, scene: None, t: 0 }
    }

    /// An env of a given scene version, one of [`BUILDABLE_SCENE_VERSIONS`].
    pub fn with_version(task: Task, version: u32) -> Result<Self, EnvError> {
        if !BUILDABLE_SCENE_VERSIONS.contains(&version) {
            return Err(EnvError::UnknownSceneVersion(version));
        }
        Ok(Env { task, version, scene: None, t: 0 })
    }

    pub fn task(&self) -> Task {
        self.task
    }

    /// The scene version this env simulates.
    pub fn version(&self) -> u32 {
        self.version
    }

    /// Steps taken in the current episode.
    pub fn t(&self) -> usize {
        self.t
    }

    /// The live scene, for experts, viewers and tests (None before the first reset).
    pub fn scene(&self) -> Option<&Scene> {
        self.scene.as_ref()
    }

    /// Starts a new episode. The same seed gives the same episode, bit for bit.
    pub fn reset(&mut self, seed: u64) -> GoalObs {
        let start = self.draw_start(seed);
        self.reset_from(&start).expect("a drawn start is one the scene can hold")
    }

    /// The start that [`Env::reset`] builds for `seed`.
    pub fn draw_start(&self, seed: u64) -> StartState {
        let mut rng = crate::seed::Rng32::from_seed(seed);
        match self.task {
            Task::NeedlePick => needle_pick::draw(&mut rng),
            Task::GauzeRetrieve => gauze_retrieve::draw(&mut rng),
            Task::PegTransfer => peg_transfer::draw(&mut rng),
            Task::NeedleRegrasp => needle_regrasp::draw(&mut rng),
        }
    }

    /// Starts a new episode from a given start (one recorded in SurRoL, say): the scene is
    /// built at it and settled as after a drawn reset. A start this scene cannot hold (another
    /// task, a number that is not finite, an object inside a support, a wrist out of reach)
    /// is refused, and the env keeps its current episode.
    pub fn reset_from(&mut self, start: &StartState) -> Result<GoalObs, StartError> {
        let start = start.validated(self.task)?;
        let tool = ToolModel::of_version(self.version);
        let mut scene = match self.task {
            Task::NeedlePick => needle_pick::build(&start, tool),
            Task::GauzeRetrieve => gauze_retrieve::build(&start, tool),
            Task::PegTransfer => peg_transfer::build(&start, tool),
            Task::NeedleRegrasp => needle_regrasp::build(&start, tool),
        };
        let bodies: Vec<_> = core::iter::once(scene.object).chain(scene.distractors.iter().copied()).collect();
        start::check_supports(&scene, &bodies)?;
        scene.settle();
        let obs = scene.observe();
        self.scene = Some(scene);
        self.t = 0;
        Ok(obs)
    }

    /// Applies one action (clipped to [-1, 1]) for 0.2 s of simulated time.
    pub fn step(&mut self, action: &[f32]) -> Result<Step, EnvError> {
        let expected = self.task.act_dim();
        if action.len() != expected {
            return Err(EnvError::ActionLength { task: self.task, expected, got: action.len() });
        }
        if let Some((index, &value)) = action.iter().enumerate().find(|(_, v)| !v.is_finite()) {
            return Err(EnvError::ActionNotFinite { index, value });
        }
        if self.t >= MAX_STEPS {
            return Err(EnvError::EpisodeOver(self.t));
        }
        let scene = self.scene.as_mut().ok_or(EnvError::NotReset)?;
        let mut clipped = [0.0f32; 10];
        for (c, a) in clipped.iter_mut().zip(action) {
            *c = a.clamp(-1.0, 1.0);
        }
        if self.task == Task::GauzeRetrieve {
            clipped[3] = 0.0; // SurRoL forces dθ = 0 for the gauze.
        }
        scene.apply_action(&clipped[..expected]);
        self.t += 1;
        let obs = scene.observe();
        let success = is_success(&obs.achieved_goal, &obs.desired_goal, self.task);
        Ok(Step { reward: if success { 0.0 } else { -1.0 }, success, truncated: self.t >= MAX_STEPS, obs })
    }
}

/// PyBullet's `getEulerFromQuaternion`: (roll, pitch, yaw) with R = Rz(yaw) Ry(pitch) Rx(roll),
/// including its singular branch near pitch ±90° (roll := 0, yaw = 2 atan2(..), which can leave
/// [-π, π]); computed in f64 as Bullet does. Only the singular branch depends on the
/// quaternion's sign; we take the sign with w <= 0 there, which reproduces SurRoL's measured
/// reading for PSM2's start in NeedleRegrasp (yaw 4.7124 rather than the equal -π/2).
pub fn pybullet_euler(q: glam::Quat) -> [f32; 3] {
    let q = if q.w > 0.0 { -q } else { q };
    let (x, y, z, w) = (q.x as f64, q.y as f64, q.z as f64, q.w as f64);
    let sarg = -2.0 * (x * z - w * y);
    let half_pi = core::f64::consts::FRAC_PI_2;
    let rpy = if sarg <= -0.99999 {
        [0.0, -half_pi, 2.0 * libm::atan2(x, -y)]
    } else if sarg >= 0.99999 {
        [0.0, half_pi, 2.0 * libm::atan2(-x, y)]
    } else {
        [
            libm::atan2(2.0 * (y * z + w * x), w * w - x * x - y * y + z * z),
            libm::asin(sarg),
            libm::atan2(2.0 * (x * y + w * z), w * w + x * x - y * y - z * z),
        ]
    };
    rpy.map(|v| v as f32)
}

/// The rotation R = Rz(yaw) Ry(pitch) Rx(roll) that PyBullet's Euler angles describe: turns an
/// observation's (roll, pitch, yaw) back into a pose, e.g. to draw a demonstrated state.
pub fn quat_from_pybullet_euler([roll, pitch, yaw]: [f32; 3]) -> glam::Quat {
    glam::Quat::from_rotation_z(yaw) * glam::Quat::from_rotation_y(pitch) * glam::Quat::from_rotation_x(roll)
}

/// Wraps an angle to [-π, π).
pub fn wrap_angle(a: f32) -> f32 {
    let two_pi = core::f32::consts::TAU;
    let mut r = libm::fmodf(a + core::f32::consts::PI, two_pi);
    if r < 0.0 {
        r += two_pi;
    }
    r - core::f32::consts::PI
}

#[cfg(test)]
mod scene_version_tests {
    use super::*;

    #[test]
    fn a_run_counts_for_every_version_until_its_task_changes() {
        // Version 4 changed PegTransfer only.
        assert_eq!(same_scene_until(Task::NeedleRegrasp, 3), 4);
        assert_eq!(same_scene_until(Task::NeedleRegrasp, 4), 4);
        assert_eq!(same_scene_until(Task::PegTransfer, 3), 3);
        assert_eq!(same_scene_until(Task::PegTransfer, 4), 4);
        // Version 2 changed GauzeRetrieve only; 3 every task.
        assert_eq!(same_scene_until(Task::NeedlePick, 1), 2);
        assert_eq!(same_scene_until(Task::GauzeRetrieve, 1), 1);
        assert_eq!(same_scene_until(Task::GauzeRetrieve, 2), 2);
        assert_eq!(same_scene_until(Task::NeedlePick, 9), 9);
    }

    #[test]
    fn every_scene_version_names_the_tasks_it_changed() {
        // A bump of SCENE_VERSION must say which tasks it changed, or old runs would count as new.
        for v in 1..=SCENE_VERSION {
            assert!(CHANGED_IN.iter().any(|(_, c)| c.contains(&v)), "version {v} changed no task in CHANGED_IN");
        }
        for task in Task::ALL {
            assert!(CHANGED_IN.iter().any(|(t, c)| *t == task && c.first() == Some(&1)), "{task}");
        }
    }
}
