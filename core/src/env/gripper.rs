//! The shared PSM end-effector model: a kinematic wrist (SurRoL's link 5) and two kinematic
//! jaw fingers hinged at it, moved by Cartesian commands.
//!
//! SurRoL's IK tracks commands almost exactly (a unit action moves the wrist 0.0496 of a
//! commanded 0.05), so no arm is simulated: the wrist body is moved position-based through the
//! env step's sub-steps to its target. Tool frame: the shaft (wrist to tip) is local +y, the
//! jaws open along local x and hinge about local z. In yaw mode R = Rz(yaw) Rx(-90°), so the
//! tip hangs 0.051 below the wrist; in pitch mode R = Rz(e2) Ry(pitch) Rx(e0) (NeedleRegrasp),
//! so the shaft points along world +x and pitch turns the jaws about it.

use glam::{Quat, Vec3};
use rapier3d::prelude::*;

use super::servo;
use super::start::ArmStart;
use super::{pybullet_euler, wrap_angle, SCALING};

/// Wrist to tip along the shaft (0.0102 m real, scaled).
pub const TIP_OFFSET: f32 = 0.0102 * SCALING;
/// Jaw opening when commanded open: 40° in total.
pub const JAW_OPEN: f32 = 40.0 * core::f32::consts::PI / 180.0;
/// Jaw reading when closed on nothing (SurRoL reads ~0.004).
pub const JAW_CLOSED: f32 = 0.004;
/// Finger collider: a capsule over the distal part of the shaft length.
pub const FINGER_START: f32 = 0.025;
pub const FINGER_RADIUS: f32 = 0.0018;
/// Balls along a finger for the touch test, spaced closer than the thinnest object (wire).
const FINGER_PROBES: usize = 9;
/// A finger closer to the object than this touches it (0.1 mm real).
pub const TOUCH_DISTANCE: f32 = 0.0005;
/// 1 action unit = 1 cm real.
pub const ACTION_SCALE: f32 = 0.01 * SCALING;
/// How far past its workspace a wrist's target may go, below and above (the target is
/// clamped, not the action).
const REACH_MARGIN_LO: Vec3 = Vec3::new(0.02, 0.02, 0.0);
const REACH_MARGIN_HI: Vec3 = Vec3::new(0.02, 0.02, 0.08);
const YAW_PER_UNIT: f32 = 30.0 * core::f32::consts::PI / 180.0;
const PITCH_PER_UNIT: f32 = 15.0 * core::f32::consts::PI / 180.0;

/// The box a wrist's commanded target is clamped into, for its workspace (lo, hi): a motion
/// that would leave it ends on its face.
pub fn reach(workspace: (Vec3, Vec3)) -> (Vec3, Vec3) {
    (workspace.0 - REACH_MARGIN_LO, workspace.1 + REACH_MARGIN_HI)
}

/// Which rotational degree of freedom the action's 4th value drives.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum RotMode {
    /// Euler (-90°, 0, yaw) in scipy's extrinsic xyz, 30° per unit.
    Yaw,
    /// Euler (e0, pitch, e2), 15° per unit, pitch clipped to ±90°.
    Pitch { e0: f32, e2: f32 },
}

/// How a tool is simulated, by scene version.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum ToolModel {
    /// Versions 1-4: a kinematic wrist and fingers; a closing finger stops where it first
    /// touches the object (bisection), and nothing else touches the tool.
    Kinematic,
    /// Version 5: SurRoL's servos on dynamic bodies (`servo`).
    Servo,
}

impl ToolModel {
    /// The model of a scene version (5 and later: servos).
    pub fn of_version(version: u32) -> ToolModel {
        if version >= 5 {
            ToolModel::Servo
        } else {
            ToolModel::Kinematic
        }
    }
}

/// SurRoL's jaw rule: a jaw action below 0 closes the jaw, any other opens it.
pub fn jaw_closes(action: f32) -> bool {
    action < 0.0
}

/// One PSM tool: its commanded pose, jaw and rapier bodies.
#[derive(Clone, Debug)]
pub struct Psm {
    pub mode: RotMode,
    /// Wrist (link 5) position.
    pub pos: Vec3,
    /// Yaw or pitch, by mode.
    pub angle: f32,
    /// Each finger's half-angle from the shaft.
    pub half: [f32; 2],
    /// The jaw is commanded closed (a_jaw < 0).
    pub closing: bool,
    /// Whether each finger touches the grasp object (within `TOUCH_DISTANCE`).
    pub touching: [bool; 2],
    /// Workspace limits of the wrist (SurRoL's WORKSPACE_LIMITS, scaled, tip offset included).
    pub ws_lo: Vec3,
    pub ws_hi: Vec3,
    pub wrist: RigidBodyHandle,
    pub fingers: [RigidBodyHandle; 2],
    pub finger_colliders: [ColliderHandle; 2],
    /// The servoed tool's finger joints (scene version 5); None for the kinematic tool.
    pub finger_joints: Option<[ImpulseJointHandle; 2]>,
    /// The servoed wrist's rotation as simulated (a collision can tilt it off its command).
    pub(super) actual_rotation: Option<Quat>,
    pub(super) from_pos: Vec3,
    pub(super) to_pos: Vec3,
    pub(super) from_angle: f32,
    pub(super) delta_angle: f32,
}

impl Psm {
    /// Adds arm `arm`'s PSM to `world` at `pos` with the given rotation angle and jaw opening.
    #[allow(clippy::too_many_arguments)]
    pub fn spawn(
        world: &mut PhysicsWorld,
        mode: RotMode,
        pos: Vec3,
        angle: f32,
        jaw: f32,
        workspace: (Vec3, Vec3),
        tool: ToolModel,
        arm: usize,
    ) -> Psm {
        let half = [jaw / 2.0; 2];
        let (wrist, fingers, finger_colliders, finger_joints) = match tool {
            ToolModel::Kinematic => {
                let wrist = world.bodies.insert(RigidBodyBuilder::kinematic_position_based());
                let mut fingers = [wrist; 2];
                let mut finger_colliders = [ColliderHandle::invalid(); 2];
                for i in 0..2 {
                    fingers[i] = world.bodies.insert(RigidBodyBuilder::kinematic_position_based());
                    let capsule = ColliderBuilder::capsule_from_endpoints(
                        Vec3::new(0.0, FINGER_START, 0.0),
                        Vec3::new(0.0, TIP_OFFSET, 0.0),
                        FINGER_RADIUS,
                    )
                    .friction(1.0);
                    finger_colliders[i] = world.colliders.insert_with_parent(capsule, fingers[i], &mut world.bodies);
                }
                (wrist, fingers, finger_colliders, None)
            }
            ToolModel::Servo => {
                let poses = tool_poses(pos, Self::rotation_for(mode, angle), half);
                // CCD: at SurRoL's servo speed a finger crosses the wire within a sub-step.
                let body = |pose: Pose| RigidBodyBuilder::dynamic().pose(pose).gravity_scale(0.0).ccd_enabled(true);
                let wrist = world.bodies.insert(body(poses[0]).additional_mass_properties(servo::wrist_mass()));
                let mut fingers = [wrist; 2];
                let mut finger_colliders = [ColliderHandle::invalid(); 2];
                let mut joints = [ImpulseJointHandle::invalid(); 2];
                for i in 0..2 {
                    fingers[i] = world.bodies.insert(body(poses[1 + i]));
                    finger_colliders[i] = world.colliders.insert_with_parent(
                        servo::finger_collider(arm, i),
                        fingers[i],
                        &mut world.bodies,
                    );
                    joints[i] = world.impulse_joints.insert(wrist, fingers[i], servo::finger_joint(), true);
                }
                (wrist, fingers, finger_colliders, Some(joints))
            }
        };
        let psm = Psm {
            mode,
            pos,
            angle,
            half,
            closing: false,
            touching: [false; 2],
            ws_lo: workspace.0,
            ws_hi: workspace.1,
            wrist,
            fingers,
            finger_colliders,
            finger_joints,
            actual_rotation: None,
            from_pos: pos,
            to_pos: pos,
            from_angle: angle,
            delta_angle: 0.0,
        };
        if tool == ToolModel::Kinematic {
            psm.place(world, true);
        }
        psm
    }

    /// Adds arm `arm`'s PSM to `world` at a start's wrist, angle and jaw.
    pub fn spawn_at(
        world: &mut PhysicsWorld,
        mode: RotMode,
        start: &ArmStart,
        workspace: (Vec3, Vec3),
        tool: ToolModel,
        arm: usize,
    ) -> Psm {
        Psm::spawn(world, mode, Vec3::from_array(start.position), start.angle, start.jaw, workspace, tool, arm)
    }

    /// Tool rotation for a yaw/pitch angle in this arm's mode.
    pub fn rotation_for(mode: RotMode, angle: f32) -> Quat {
        match mode {
            RotMode::Yaw => Quat::from_rotation_z(angle) * Quat::from_rotation_x(-core::f32::consts::FRAC_PI_2),
            RotMode::Pitch { e0, e2 } => {
                Quat::from_rotation_z(e2) * Quat::from_rotation_y(angle) * Quat::from_rotation_x(e0)
            }
        }
    }

    /// The tool's rotation: as commanded for the kinematic tool, as simulated for the servoed.
    pub fn rotation(&self) -> Quat {
        self.actual_rotation.unwrap_or_else(|| Self::rotation_for(self.mode, self.angle))
    }

    /// Jaw reading: the angle between the fingers, radians.
    pub fn jaw(&self) -> f32 {
        self.half[0] + self.half[1]
    }

    /// The tool tip (link 8) position.
    pub fn tip(&self) -> Vec3 {
        self.pos + self.rotation() * Vec3::new(0.0, TIP_OFFSET, 0.0)
    }

    /// The wrist pose.
    pub fn wrist_pose(&self) -> Pose {
        tool_poses(self.pos, self.rotation(), self.half)[0]
    }

    /// Finger i's pose (see [`tool_poses`]).
    pub fn finger_pose(&self, i: usize) -> Pose {
        tool_poses(self.pos, self.rotation(), self.half)[1 + i]
    }

    /// SurRoL's robot state: wrist position, PyBullet Euler angles, jaw.
    pub fn state(&self) -> [f32; 7] {
        let e = pybullet_euler(self.rotation());
        [self.pos.x, self.pos.y, self.pos.z, e[0], e[1], e[2], self.jaw()]
    }

    /// Takes a clipped action [dx, dy, dz, dθ, jaw] and sets this step's motion target.
    pub fn command(&mut self, a: &[f32]) {
        let (lo, hi) = reach((self.ws_lo, self.ws_hi));
        let target = (self.pos + ACTION_SCALE * Vec3::new(a[0], a[1], a[2])).clamp(lo, hi);
        let to_angle = match self.mode {
            RotMode::Yaw => wrap_angle(self.angle + a[3] * YAW_PER_UNIT),
            RotMode::Pitch { .. } => wrap_angle(self.angle + a[3] * PITCH_PER_UNIT)
                .clamp(-core::f32::consts::FRAC_PI_2, core::f32::consts::FRAC_PI_2),
        };
        self.from_pos = self.pos;
        self.to_pos = target;
        self.from_angle = self.angle;
        // The short way round, so a wrapped yaw does not spin the tool.
        self.delta_angle = wrap_angle(to_angle - self.angle);
        self.closing = jaw_closes(a[4]);
    }

    /// Moves the wrist to fraction `frac` of this step's motion and the jaw one sub-step
    /// further, then hands rapier the kinematic targets. `frozen` holds the jaw where it is
    /// (the object is welded). A closing finger stops on `object` (its pose and shape): the
    /// angle where it would first touch is found by bisection, so fingers never sink into
    /// what they grasp, as SurRoL's force-limited jaws stop on it.
    pub fn advance(
        &mut self,
        world: &mut PhysicsWorld,
        frac: f32,
        substeps: usize,
        frozen: bool,
        object: (&Pose, &dyn Shape),
    ) {
        self.pos = self.from_pos.lerp(self.to_pos, frac);
        self.angle = if frac >= 1.0 {
            wrap_angle(self.from_angle + self.delta_angle)
        } else {
            self.from_angle + self.delta_angle * frac
        };
        let rate = JAW_OPEN / 2.0 / substeps as f32;
        if !frozen {
            for i in 0..2 {
                if self.closing {
                    self.close_finger(i, rate, object);
                } else {
                    self.half[i] = (self.half[i] + rate).min(JAW_OPEN / 2.0);
                    self.touching[i] = false;
                }
            }
        }
        self.place(world, false);
    }

    /// Signed gap between finger i at half-angle `half` and the object (negative: overlap).
    /// The finger is probed as a chain of balls along its capsule: parry's ball queries are
    /// exact, while its capsule-vs-box distance (GJK, parry 0.31) came out wrong in tests.
    fn finger_gap(&self, i: usize, half: f32, (pose, shape): (&Pose, &dyn Shape)) -> f32 {
        let mut probe = self.clone();
        probe.half[i] = half;
        let fp = probe.finger_pose(i);
        let ball = Ball::new(FINGER_RADIUS);
        (0..FINGER_PROBES)
            .map(|k| {
                let along = FINGER_START + (TIP_OFFSET - FINGER_START) * k as f32 / (FINGER_PROBES - 1) as f32;
                let at = Pose::from_translation(fp.transform_point(Vec3::new(0.0, along, 0.0)));
                match rapier3d::parry::query::contact(&at, &ball, pose, shape, TOUCH_DISTANCE) {
                    Ok(Some(c)) => c.dist,
                    _ => f32::INFINITY,
                }
            })
            .fold(f32::INFINITY, f32::min)
    }

    fn close_finger(&mut self, i: usize, rate: f32, object: (&Pose, &dyn Shape)) {
        let target = (self.half[i] - rate).max(JAW_CLOSED / 2.0);
        if self.finger_gap(i, target, object) > TOUCH_DISTANCE {
            self.half[i] = target;
            self.touching[i] = false;
            return;
        }
        // Touches within this sub-step: bisect for the smallest angle still clear of it.
        let (mut clear, mut blocked) = (self.half[i], target);
        if self.finger_gap(i, clear, object) < 0.0 {
            self.touching[i] = true;
            return;
        }
        for _ in 0..12 {
            let mid = 0.5 * (clear + blocked);
            if self.finger_gap(i, mid, object) < 0.0 {
                blocked = mid;
            } else {
                clear = mid;
            }
        }
        self.half[i] = clear;
        self.touching[i] = true;
    }

    /// Poses the rapier bodies: teleported at spawn, kinematic targets while stepping.
    fn place(&self, world: &mut PhysicsWorld, teleport: bool) {
        let poses = [self.wrist_pose(), self.finger_pose(0), self.finger_pose(1)];
        let handles = [self.wrist, self.fingers[0], self.fingers[1]];
        for (h, p) in handles.into_iter().zip(poses) {
            let body = &mut world.bodies[h];
            if teleport {
                body.set_position(p, true);
            } else {
                body.set_next_kinematic_position(p);
            }
        }
    }
}

/// The wrist and the two finger poses of a tool at `pos` with rotation `rot` and finger
/// half-angles `half`: each finger is the wrist rotated about the hinge (local z) by ∓ its
/// half-angle, so finger 0 sits on the tool's -x side and finger 1 on its +x side.
pub fn tool_poses(pos: Vec3, rot: Quat, half: [f32; 2]) -> [Pose; 3] {
    [
        Pose::from_parts(pos, rot),
        Pose::from_parts(pos, rot * Quat::from_rotation_z(half[0])),
        Pose::from_parts(pos, rot * Quat::from_rotation_z(-half[1])),
    ]
}
