//! Scene version 5's tool: SurRoL's PSM as servos on dynamic bodies, so that the tool
//! collides with the supports, the object and the other arm, and a finger is a force-limited
//! joint that an object or a support can push open (`../shared/spec/fidelity.md`,
//! departures 1-3).
//!
//! Every number here was measured in SurRoL a903fa6 under pybullet 3.2.7
//! (`getJointInfo`, `getDynamicsInfo`, `getCollisionShapeData`, `getAABB` on `env.psm1.body`
//! after a NeedlePick reset, scaled world), or is pybullet's default that SurRoL runs with:
//! - the wrist (link 5) follows its command through SurRoL's arm servos, pybullet's
//!   `POSITION_CONTROL` with its default position gain 0.1 and force 1e5: each 1/240 s
//!   sub-step closes a tenth of the remaining error, and nothing in these tasks pushes back.
//!   Ours: a heavy dynamic body whose velocity is set each sub-step to close the same share
//!   of its remaining error, pushed back only through its fingers (on PegTransfer's board
//!   they are forced past their limits and the wrist goes on down, where SurRoL's stops);
//! - each finger (links 6, 7) is a revolute joint, limits ±1.0 rad, driven by the same
//!   servo law with force 2 (`Psm.move_jaw`), mass 0.02, a box 0.009 along the opening by
//!   0.007 along the hinge by 0.051 from the hinge to the tip, whose inner face closed sits
//!   1 mm past the tool's centre line (the two fingers do not collide with each other);
//! - SurRoL's tool pitch link (the clevis) collides too (its bounds: 0.058 along the opening,
//!   0.0375 along the hinge, 0.0146 below the wrist to 0.0635 above); ours does not (see
//!   [`wrist_mass`]).
//!
//! The tool passes through the tray (NeedlePick, GauzeRetrieve) and the pegs (PegTransfer):
//! see [`pass_tools_through`].

use glam::{Quat, Vec3};
use rapier3d::prelude::*;

use super::gripper::{Psm, RotMode, JAW_OPEN};
use super::wrap_angle;

/// Rapier sub-steps per env step with the servoed tool (SurRoL: 48 of 1/240 s). Fewer let the
/// wire slip out of a friction grasp before its weld: SurRoL's oracle, replayed from its own
/// starts, lifted the needle in 10 of 50 NeedlePick episodes with 8, 48 with 16, 50 with 24.
pub const SERVO_SUBSTEPS: usize = 24;
/// Settling after a reset (0.083 s): a recorded start is SurRoL's after its own settle
/// (`step(0.25)`), so this only lets the fingers and the weld take up their contacts.
pub const SERVO_SETTLE_SUBSTEPS: usize = 10;
/// A finger touches the object when a contact point of theirs is closer than this: rapier's
/// prediction distance (0.02 x `length_unit`), as pybullet reports the points of its last
/// collision pass, made before that step's motion.
pub const SERVO_TOUCH_DISTANCE: f32 = 0.002;
/// pybullet's default `positionGain` for `POSITION_CONTROL`: the share of a servo's remaining
/// error closed per 1/240 s sub-step.
const BULLET_POSITION_GAIN: f32 = 0.1;
/// SurRoL's sub-steps per env step (`step(0.2)` at 1/240 s).
const BULLET_SUBSTEPS_PER_STEP: f32 = 48.0;
/// SurRoL's jaw servo force (`Psm.move_jaw(..., force=2.)`).
pub const FINGER_TORQUE: f32 = 2.0;
/// The gripper joints' limits (`psm_tool_gripper{1,2}_joint`, ±1.0 rad each).
pub const FINGER_LIMIT: f32 = 1.0;
/// Each gripper link's mass.
pub const FINGER_MASS: f32 = 0.02;
/// The gripper box: along the opening (local x), along the hinge (local z), hinge to tip.
pub const FINGER_THICKNESS: f32 = 0.009;
pub const FINGER_WIDTH: f32 = 0.007;
pub const FINGER_LENGTH: f32 = 0.051;
/// How far a closed finger's inner face reaches past the tool's centre line.
pub const FINGER_INSET: f32 = 0.001;
/// Our wrist's mass: heavy enough that the objects (0.01-0.05) and the finger reactions do
/// not slow it (SurRoL's arm servos have force 1e5). At 0.1 (SurRoL's link 5 alone) the
/// GauzeRetrieve expert failed every episode; at 1-3 the board still did not stop it.
pub const WRIST_MASS: f32 = 10.0;
/// Gives the wrist the rotational inertia of the clevis box it stands for (about 0.01): with a
/// ball of 0.01 the fingers' reactions turned PSM1 in NeedleRegrasp, and SurRoL's oracle
/// succeeded in 29 of 50 episodes of ours instead of 48.
const WRIST_INERTIA_RADIUS: f32 = 0.05;
/// The weld's force limit (SurRoL's `changeConstraint(..., maxForce=20)`).
pub const WELD_MAX_FORCE: f32 = 20.0;
/// A velocity motor stiff enough to reach its target velocity unless its force limit stops it.
const MOTOR_DAMPING: f32 = 1.0e4;
/// The weld's motors: a position servo stiff enough to hold the relative pose rigidly up to
/// its force limit.
const WELD_STIFFNESS: f32 = 1.0e5;
const WELD_DAMPING: f32 = 1.0e3;

/// The share of a servo's remaining error that SurRoL closes in 1/`substeps` of an env step:
/// 1 - 0.9^(48 / substeps).
pub fn servo_share(substeps: usize) -> f32 {
    1.0 - libm::powf(1.0 - BULLET_POSITION_GAIN, BULLET_SUBSTEPS_PER_STEP / substeps as f32)
}

/// The group of supports the servoed tool passes through. SurRoL's tool goes through its
/// tray's pad and plate: driven open onto them it still reaches its reach floor with the jaw
/// at its commanded 0.70 (`probe-press`, NeedlePick and GauzeRetrieve, median), while
/// PegTransfer's board stops it (the wrist halts 0.07 above the floor, the fingers forced
/// open to 2.1 rad). Colliding with the pad, our fingertips caught on it and SurRoL's
/// oracle grasped nothing. The pegs: colliding with them, a finger landed on the target's
/// peg and SurRoL's oracle grasped 16 of 50 PegTransfer blocks in ours (49 in SurRoL, 49 in
/// ours with the pegs passed through); how SurRoL's fingers clear its pegs is not measured.
const PASSED_THROUGH: Group = Group::GROUP_32;

/// Arm i's tool colliders are in group i+1 and meet everything but their own tool and the
/// supports it passes through.
pub fn tool_groups(arm: usize) -> InteractionGroups {
    let own = Group::from_bits_truncate(1 << (arm + 1));
    InteractionGroups::new(own, Group::ALL ^ own ^ PASSED_THROUGH, InteractionTestMode::And)
}

/// Lets the servoed tool pass through these fixed colliders (the tray, the pegs).
pub fn pass_tools_through(world: &mut PhysicsWorld, colliders: &[ColliderHandle]) {
    for &h in colliders {
        world.colliders[h].set_collision_groups(InteractionGroups::new(
            PASSED_THROUGH,
            Group::ALL,
            InteractionTestMode::And,
        ));
    }
}

/// The wrist's mass and inertia, a ball's of radius `WRIST_INERTIA_RADIUS`. The wrist has no
/// collider of its own: a box of the clevis's measured bounds stopped our tool on the
/// PegTransfer block where SurRoL's descends, and SurRoL's oracle then failed its grasp in our
/// scene 32 times in 50.
pub fn wrist_mass() -> MassProperties {
    let r = WRIST_INERTIA_RADIUS;
    MassProperties::from_ball(WRIST_MASS / (4.0 / 3.0 * core::f32::consts::PI * r * r * r), r)
}

/// Finger i's box in its own frame (hinged at the origin, shaft along +y): finger 0 on the
/// tool's -x side, finger 1 on its +x side.
pub fn finger_collider(arm: usize, finger: usize) -> ColliderBuilder {
    let side = if finger == 0 { -1.0 } else { 1.0 };
    let centre_x = side * (FINGER_THICKNESS / 2.0 - FINGER_INSET);
    ColliderBuilder::cuboid(FINGER_THICKNESS / 2.0, FINGER_LENGTH / 2.0, FINGER_WIDTH / 2.0)
        .translation(Vec3::new(centre_x, FINGER_LENGTH / 2.0, 0.0))
        .mass(FINGER_MASS)
        .friction(super::scene::FRICTION)
        .collision_groups(tool_groups(arm))
}

/// A finger's revolute joint to the wrist, about the wrist's local z at its origin (the joint
/// angle is the finger's signed rotation there), limited and driven as SurRoL's.
pub fn finger_joint() -> RevoluteJointBuilder {
    RevoluteJointBuilder::new(Vec3::Z)
        .limits([-FINGER_LIMIT, FINGER_LIMIT])
        // Force-based: the damping is an absolute gain, so a blocked finger pushes at its limit.
        .motor_model(MotorModel::ForceBased)
        .motor_velocity(0.0, MOTOR_DAMPING)
        .motor_max_force(FINGER_TORQUE)
        .contacts_enabled(false)
}

/// A force-limited weld holding `frame2` (the wrist in the object's frame) on body 2.
pub fn weld_joint(frame2: Pose) -> GenericJoint {
    let mut joint = GenericJointBuilder::new(JointAxesMask::empty())
        .local_frame1(Pose::IDENTITY)
        .local_frame2(frame2)
        .contacts_enabled(true)
        .build();
    for axis in [JointAxis::LinX, JointAxis::LinY, JointAxis::LinZ, JointAxis::AngX, JointAxis::AngY, JointAxis::AngZ] {
        joint.set_motor_position(axis, 0.0, WELD_STIFFNESS, WELD_DAMPING);
        joint.set_motor_max_force(axis, WELD_MAX_FORCE);
    }
    joint
}

/// The signed angle of `q` about `axis` (its swing discarded): a finger's half-angle from
/// its rotation relative to the wrist.
pub fn twist_angle(q: Quat, axis: Vec3) -> f32 {
    let v = Vec3::new(q.x, q.y, q.z);
    2.0 * libm::atan2f(v.dot(axis), q.w)
}

/// The angular velocity that turns `from` into `to` over `dt`, by the short way.
pub fn angular_velocity(from: Quat, to: Quat, dt: f32) -> Vec3 {
    let mut d = to * from.inverse();
    if d.w < 0.0 {
        d = -d;
    }
    let v = Vec3::new(d.x, d.y, d.z);
    let s = v.length();
    if s < 1e-9 {
        return Vec3::ZERO;
    }
    v / s * (2.0 * libm::atan2f(s, d.w) / dt)
}

/// Finger 0 turns +half about the hinge, finger 1 -half (as `gripper::tool_poses` poses them).
fn finger_sign(i: usize) -> f32 {
    if i == 0 {
        1.0
    } else {
        -1.0
    }
}

impl Psm {
    /// Sets the servos for the next sub-step of `dt`: the wrist's velocity closes `share` of
    /// its remaining error to this step's target pose, each finger's motor `share` of its own
    /// to the jaw's target (0 closed, as SurRoL's `close_jaw`, or 40° open; `hold_jaw` keeps
    /// the jaw where it is, for the settle after a reset).
    pub fn drive(&self, world: &mut PhysicsWorld, share: f32, dt: f32, hold_jaw: bool) {
        let joints = self.finger_joints.expect("a servoed tool");
        let body = &mut world.bodies[self.wrist];
        let (pos, rot) = (body.translation(), *body.rotation());
        body.set_linvel(share * (self.to_pos - pos) / dt, true);
        let target = Psm::rotation_for(self.mode, wrap_angle(self.from_angle + self.delta_angle));
        body.set_angvel(share * angular_velocity(rot, target, dt), true);
        for (i, joint) in joints.into_iter().enumerate() {
            let sign = finger_sign(i);
            let goal = if hold_jaw {
                self.half[i]
            } else if self.closing {
                0.0
            } else {
                JAW_OPEN / 2.0
            };
            let velocity = sign * share * (goal - self.half[i]) / dt;
            if let Some(j) = world.impulse_joints.get_mut(joint, true) {
                if let Some(r) = j.data.as_revolute_mut() {
                    r.set_motor_velocity(velocity, MOTOR_DAMPING);
                }
            }
        }
    }

    /// Reads the tool back from the simulation after a sub-step: the wrist's pose, the
    /// rotation angle the action drives, each finger's half-angle, and whether each finger
    /// touches the object (a contact within `SERVO_TOUCH_DISTANCE`).
    pub fn sync(&mut self, world: &PhysicsWorld, object: ColliderHandle) {
        let wrist = &world.bodies[self.wrist];
        let rot = *wrist.rotation();
        self.pos = wrist.translation();
        self.actual_rotation = Some(rot);
        let x = rot * Vec3::X;
        self.angle = match self.mode {
            // R = Rz(yaw) Rx(-90°): R x = (cos yaw, sin yaw, 0).
            RotMode::Yaw => libm::atan2f(x.y, x.x),
            // R = Rz(e2) Ry(pitch) Rx(e0): R x = Rz(e2) (cos p, 0, -sin p).
            RotMode::Pitch { .. } => libm::atan2f(-x.z, libm::hypotf(x.x, x.y)),
        };
        for i in 0..2 {
            let sign = finger_sign(i);
            let relative = rot.inverse() * *world.bodies[self.fingers[i]].rotation();
            self.half[i] = sign * twist_angle(relative, Vec3::Z);
            self.touching[i] = world.narrow_phase.contact_pair(self.finger_colliders[i], object).is_some_and(|pair| {
                pair.manifolds().iter().any(|m| m.points.iter().any(|p| p.dist < SERVO_TOUCH_DISTANCE))
            });
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_servo_closes_what_surrol_closes_in_a_step() {
        // 48 sub-steps of a tenth each leave 0.9^48 = 0.6% of a move: SurRoL's IK tracking of
        // 0.0496 per commanded 0.05.
        let left = libm::powf(1.0 - servo_share(SERVO_SUBSTEPS), SERVO_SUBSTEPS as f32);
        assert!((left - libm::powf(0.9, 48.0)).abs() < 1e-5, "{left}");
        assert!((servo_share(48) - 0.1).abs() < 1e-6);
    }

    #[test]
    fn angles_come_back_from_rotations() {
        let q = Quat::from_rotation_z(0.3);
        assert!((twist_angle(q, Vec3::Z) - 0.3).abs() < 1e-6);
        assert!((twist_angle(q.inverse(), Vec3::Z) + 0.3).abs() < 1e-6);
        let w = angular_velocity(Quat::from_rotation_x(0.1), Quat::from_rotation_x(0.3), 0.5);
        assert!((w - Vec3::new(0.4, 0.0, 0.0)).length() < 1e-5, "{w}");
    }
}
