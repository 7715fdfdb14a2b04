//! An episode's start as data: every dynamic object's pose, the goal, and each tool's wrist,
//! rotation and jaw. [`super::Env::reset`] draws one from a seed and builds the scene from it;
//! [`super::Env::reset_from`] builds the scene from a start recorded elsewhere (SurRoL's, for
//! the fidelity harness), so both simulators can run the same episode.

use glam::{Quat, Vec3};
use rapier3d::parry::query::contact;
use rapier3d::prelude::*;
use serde::{Deserialize, Serialize};

use super::gripper::JAW_OPEN;
use super::scene::Scene;
use super::Task;

/// A dynamic object's pose: the URDF link frame in the world, as SurRoL's
/// `getBasePositionAndOrientation` composed with the inverse of `getDynamicsInfo`'s local
/// inertial frame gives it (the frame our waypoint links are given in). Rotation is (x, y, z,
/// w), PyBullet's order.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct ObjectPose {
    pub position: [f32; 3],
    pub rotation: [f32; 4],
}

impl ObjectPose {
    pub fn from_pose(pose: &Pose) -> Self {
        ObjectPose { position: pose.translation.to_array(), rotation: pose.rotation.to_array() }
    }

    pub fn pose(&self) -> Pose {
        Pose::from_parts(Vec3::from_array(self.position), Quat::from_array(self.rotation))
    }

    /// The flat row recordings, fuzz inputs and Python use: position, then x, y, z, w.
    pub fn from_row(r: &[f32; 7]) -> Self {
        ObjectPose { position: [r[0], r[1], r[2]], rotation: [r[3], r[4], r[5], r[6]] }
    }

    pub fn row(&self) -> [f32; 7] {
        let (p, q) = (self.position, self.rotation);
        [p[0], p[1], p[2], q[0], q[1], q[2], q[3]]
    }
}

/// A tool at the start: its wrist (the observation's psm.x, .y, .z), the angle its action's 4th
/// value drives (yaw for the single-arm tasks, pitch for NeedleRegrasp: the observation's
/// psm.yaw or psm.pitch) and its jaw reading (psm.jaw).
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct ArmStart {
    pub position: [f32; 3],
    pub angle: f32,
    pub jaw: f32,
}

impl ArmStart {
    /// The flat row recordings, fuzz inputs and Python use: wrist x, y, z, angle, jaw.
    pub fn from_row(r: &[f32; 5]) -> Self {
        ArmStart { position: [r[0], r[1], r[2]], angle: r[3], jaw: r[4] }
    }

    pub fn row(&self) -> [f32; 5] {
        let p = self.position;
        [p[0], p[1], p[2], self.angle, self.jaw]
    }
}

/// Everything an episode starts from. Objects are listed in the order the task builds them
/// (PegTransfer: its four blocks by peg), `target` is the one the task is about.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct StartState {
    pub task: Task,
    pub objects: Vec<ObjectPose>,
    pub target: usize,
    pub goal: [f32; 3],
    pub arms: Vec<ArmStart>,
}

/// How far a recorded start may put an object into a support (1 mm real): SurRoL's settled
/// objects rest inside pybullet's collision margins, a tenth of this.
pub const MAX_PENETRATION: f32 = 0.001 * super::SCALING;
/// How far past its reach box a recorded wrist may start (1 mm real; SurRoL's IK leaves its
/// wrists within 0.01 mm of the commanded start).
pub const REACH_TOLERANCE: f32 = 0.001 * super::SCALING;
/// How far a recorded rotation's norm may be from 1 before it is refused rather than
/// normalised (a recorded quaternion printed to 4 digits is 1e-4 off).
const UNIT_TOLERANCE: f32 = 1e-3;
/// A norm this close to 1 is f32 rounding (a few ulps), not a skewed rotation.
const ROUNDING: f32 = 1e-6;

/// Why a start cannot be held by our scene.
#[derive(Debug, thiserror::Error, PartialEq)]
pub enum StartError {
    #[error("this start is for task {found}, but the env is {expected}")]
    WrongTask { expected: Task, found: Task },
    #[error("{task} starts with {expected} object(s), this start has {got}")]
    ObjectCount { task: Task, expected: usize, got: usize },
    #[error("target object {target} is not one of the start's {count} objects")]
    Target { target: usize, count: usize },
    #[error("{task} has {expected} arm(s), this start has {got}")]
    ArmCount { task: Task, expected: usize, got: usize },
    #[error("{what} is {value}, not a finite number")]
    NotFinite { what: String, value: f32 },
    #[error("object {index}'s rotation has norm {norm}, not a unit quaternion")]
    NotUnitRotation { index: usize, norm: f32 },
    #[error("object {index} starts {depth_mm:.2} mm real inside a fixed part of the scene (the table, tray, pad, board or a peg); at most {:.1} mm is accepted", MAX_PENETRATION / super::SCALING * 1000.0)]
    InsideSupport { index: usize, depth_mm: f32 },
    #[error("arm {arm}'s wrist {position:?} is outside the box it can reach, {lo:?} to {hi:?}")]
    OutOfReach { arm: usize, position: [f32; 3], lo: [f32; 3], hi: [f32; 3] },
    #[error("arm {arm}'s jaw reading {jaw} is outside 0..{max} rad")]
    Jaw { arm: usize, jaw: f32, max: f32 },
}

impl StartState {
    /// How many objects each task builds (the grasp object, and PegTransfer's other blocks).
    pub fn object_count(task: Task) -> usize {
        match task {
            Task::PegTransfer => super::peg_transfer::BLOCKS,
            _ => 1,
        }
    }

    /// Checks what can be checked without a world; rotations are returned normalised.
    pub(super) fn validated(&self, expected: Task) -> Result<StartState, StartError> {
        let task = self.task;
        if task != expected {
            return Err(StartError::WrongTask { expected, found: task });
        }
        let count = Self::object_count(task);
        if self.objects.len() != count {
            return Err(StartError::ObjectCount { task, expected: count, got: self.objects.len() });
        }
        if self.target >= count {
            return Err(StartError::Target { target: self.target, count });
        }
        if self.arms.len() != task.arms() {
            return Err(StartError::ArmCount { task, expected: task.arms(), got: self.arms.len() });
        }
        let finite = |what: String, values: &[f32]| match values.iter().find(|v| !v.is_finite()) {
            Some(&value) => Err(StartError::NotFinite { what, value }),
            None => Ok(()),
        };
        finite("the goal".into(), &self.goal)?;
        let mut out = self.clone();
        for (index, o) in out.objects.iter_mut().enumerate() {
            finite(format!("object {index}'s position"), &o.position)?;
            finite(format!("object {index}'s rotation"), &o.rotation)?;
            let q = Quat::from_array(o.rotation);
            let norm = q.length();
            if (norm - 1.0).abs() > UNIT_TOLERANCE {
                return Err(StartError::NotUnitRotation { index, norm });
            }
            // A rotation within f32 rounding of unit is kept as given, so that a drawn start
            // builds the same bits as before the start was data.
            if (norm - 1.0).abs() > ROUNDING {
                o.rotation = q.normalize().to_array();
            }
        }
        for (arm, (a, (lo, hi))) in self.arms.iter().zip(task.wrist_reach()).enumerate() {
            finite(format!("arm {arm}'s wrist"), &a.position)?;
            finite(format!("arm {arm}'s angle"), &[a.angle])?;
            finite(format!("arm {arm}'s jaw"), &[a.jaw])?;
            let p = Vec3::from_array(a.position);
            let (lo, hi) = (lo - Vec3::splat(REACH_TOLERANCE), hi + Vec3::splat(REACH_TOLERANCE));
            if p.cmplt(lo).any() || p.cmpgt(hi).any() {
                return Err(StartError::OutOfReach { arm, position: a.position, lo: lo.to_array(), hi: hi.to_array() });
            }
            // SurRoL reads a closed jaw as a few 1e-9 below zero, and a finger forced open
            // against a support up to about 2 rad.
            if !(-0.01..=core::f32::consts::PI).contains(&a.jaw) {
                return Err(StartError::Jaw { arm, jaw: a.jaw, max: core::f32::consts::PI });
            }
            out.arms[arm].jaw = a.jaw.clamp(0.0, JAW_OPEN);
        }
        Ok(out)
    }
}

/// Refuses a built scene whose objects start inside a fixed collider (the table, the tray and
/// its pad, the peg board, the pegs) by more than [`MAX_PENETRATION`].
pub(super) fn check_supports(scene: &Scene, bodies: &[RigidBodyHandle]) -> Result<(), StartError> {
    let world = &scene.world;
    for (index, &body) in bodies.iter().enumerate() {
        for &c in world.bodies[body].colliders() {
            let object = &world.colliders[c];
            for (_, fixed) in world.colliders.iter().filter(|(_, f)| f.parent().is_none()) {
                // The fixed shape first: parry 0.31 reports a box's full height as the depth
                // into a half-space given second.
                let hit = contact(fixed.position(), fixed.shape(), object.position(), object.shape(), 0.0);
                if let Ok(Some(hit)) = hit {
                    if -hit.dist > MAX_PENETRATION {
                        return Err(StartError::InsideSupport { index, depth_mm: -hit.dist / super::SCALING * 1000.0 });
                    }
                }
            }
        }
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::super::{Env, GoalObs, SCALING};
    use super::*;

    fn real_mm(sim: f32) -> f32 {
        sim / SCALING * 1000.0
    }

    #[test]
    fn a_start_moved_sideways_starts_there() {
        for task in Task::ALL {
            let mut env = Env::new(task);
            let drawn = env.draw_start(7);
            let before = env.reset_from(&drawn).unwrap();
            let mut moved = drawn.clone();
            for o in &mut moved.objects {
                o.position[1] += 0.01; // 2 mm real
            }
            moved.goal[0] += 0.02;
            moved.arms[0].position[2] += 0.01;
            let after = env.reset_from(&moved).unwrap();
            let object = |o: &GoalObs| o.observation[7 * task.arms()..7 * task.arms() + 3].to_vec();
            let (o0, o1) = (object(&before), object(&after));
            // NeedleRegrasp's needle is welded to PSM1, which was not moved sideways.
            if task != Task::NeedleRegrasp {
                assert!((o1[1] - o0[1] - 0.01).abs() < 1e-4, "{task}: the object moved {}", o1[1] - o0[1]);
            }
            assert!((after.desired_goal[0] - before.desired_goal[0] - 0.02).abs() < 1e-6, "{task}");
            assert!((after.observation[2] - before.observation[2] - 0.01).abs() < 1e-6, "{task}");
        }
    }

    #[test]
    fn starts_the_scene_cannot_hold_are_refused_and_the_episode_kept() {
        let mut env = Env::new(Task::NeedlePick);
        let drawn = env.draw_start(3);
        let obs = env.reset_from(&drawn).unwrap();
        let refuse = |env: &mut Env, s: StartState| env.reset_from(&s).unwrap_err();

        let mut sunk = drawn.clone();
        sunk.objects[0].position[2] -= 0.025; // 5 mm real into the pad
        match refuse(&mut env, sunk) {
            StartError::InsideSupport { index: 0, depth_mm } => {
                assert!(depth_mm > real_mm(MAX_PENETRATION), "{depth_mm}")
            }
            e => panic!("{e}"),
        }
        let mut nan = drawn.clone();
        nan.goal[1] = f32::NAN;
        assert!(matches!(refuse(&mut env, nan), StartError::NotFinite { .. }));
        let mut other = drawn.clone();
        other.task = Task::GauzeRetrieve;
        assert_eq!(
            refuse(&mut env, other),
            StartError::WrongTask { expected: Task::NeedlePick, found: Task::GauzeRetrieve }
        );
        let mut two = drawn.clone();
        two.objects.push(two.objects[0]);
        assert!(matches!(refuse(&mut env, two), StartError::ObjectCount { expected: 1, got: 2, .. }));
        let mut skew = drawn.clone();
        skew.objects[0].rotation = [0.0, 0.0, 0.0, 2.0];
        assert!(matches!(refuse(&mut env, skew), StartError::NotUnitRotation { .. }));
        let mut far = drawn.clone();
        far.arms[0].position[0] = 1.0;
        assert!(matches!(refuse(&mut env, far), StartError::OutOfReach { arm: 0, .. }));
        let mut jaw = drawn.clone();
        jaw.arms[0].jaw = -1.0;
        assert!(matches!(refuse(&mut env, jaw), StartError::Jaw { arm: 0, .. }));
        let mut target = drawn;
        target.target = 1;
        assert!(matches!(refuse(&mut env, target), StartError::Target { target: 1, count: 1 }));
        // Every refusal left the episode as it was.
        assert_eq!(env.scene().unwrap().observe(), obs);
        assert!(env.step(&[0.0; 5]).is_ok());
    }

    #[test]
    fn a_start_resting_within_the_margin_is_accepted() {
        // SurRoL's settled needle rests 0.2 mm real lower than ours, inside pybullet's margin.
        let mut env = Env::new(Task::NeedlePick);
        let mut s = env.draw_start(5);
        s.objects[0].position[2] -= 0.0005 * SCALING;
        assert!(env.reset_from(&s).is_ok());
        s.objects[0].position[2] -= 0.001 * SCALING;
        let e = env.reset_from(&s).unwrap_err();
        assert!(matches!(e, StartError::InsideSupport { depth_mm, .. } if depth_mm > real_mm(MAX_PENETRATION)), "{e}");
    }
}
