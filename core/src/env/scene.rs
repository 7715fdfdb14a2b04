//! What every task shares: the rapier world, the arms, the grasp object, the weld, the
//! observation.

use glam::{Quat, Vec3};
use rapier3d::prelude::*;

use super::gripper::{Psm, ToolModel};
use super::servo::{self, servo_share, SERVO_SETTLE_SUBSTEPS, SERVO_SUBSTEPS};
use super::{pybullet_euler, GoalObs};

/// Rapier sub-steps per env step with the kinematic tool (SurRoL runs 48 of 1/240 s). Chosen
/// by measuring speed and the experts' success together; see docs/scenes.md.
pub const SUBSTEPS: usize = 4;
/// Simulated time per env step, as SurRoL's `step(0.2)`.
pub const STEP_SECONDS: f32 = 0.2;
/// Sub-steps of settling after a reset, with the arms still (kinematic tool).
pub const SETTLE_SUBSTEPS: usize = 4;

/// When SurRoL's `_step_callback` welds an activated grasp (`_meet_contact_constraint_requirement`),
/// read on the achieved-goal point (the needle's link 1, or the object's centre of mass).
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum WeldLift {
    /// At once (NeedleRegrasp).
    Immediately,
    /// Once friction has lifted the point this far above where it settled (NeedlePick
    /// 0.005 x SCALING, GauzeRetrieve 0.0025 x SCALING).
    Rises(f32),
    /// Once the point is this far above the goal (PegTransfer 0.01 x SCALING).
    AboveGoal(f32),
}

impl ToolModel {
    /// Rapier sub-steps per env step, and after a reset.
    pub fn substeps(self) -> (usize, usize) {
        match self {
            ToolModel::Kinematic => (SUBSTEPS, SETTLE_SUBSTEPS),
            ToolModel::Servo => (SERVO_SUBSTEPS, SERVO_SETTLE_SUBSTEPS),
        }
    }
}
/// Lateral friction of objects and fingers (SurRoL's URDFs).
pub const FRICTION: f32 = 1.0;
/// Top of SurRoL's table (`table.urdf` at (0.5, 0, 0.001) x 5), under every task: the padded
/// tray's origin and the peg board's bottom sit on it.
pub const TABLE_TOP: f32 = 0.6751 * super::SCALING;
/// SurRoL's table top is 1.5 x 1 m real at (0.5, 0) x 5; ours is as wide, and thick.
pub const TABLE_HALF_SIZE: Vec3 = Vec3::new(3.75, 2.5, 0.5);

/// The object an episode is about.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum ObjectKind {
    Needle,
    Gauze,
    Block,
}

/// A live episode's world.
pub struct Scene {
    pub world: PhysicsWorld,
    pub arms: Vec<Psm>,
    pub kind: ObjectKind,
    /// The grasp object (needle, gauze or target block).
    pub object: RigidBodyHandle,
    pub object_collider: ColliderHandle,
    /// The observation's waypoint links (SurRoL's obj_link1, obj_link2), in the body frame.
    pub waypoint_links: Vec<Pose>,
    /// The link whose position is the achieved goal; None means the centre of mass.
    pub goal_link: Option<Pose>,
    pub goal: Vec3,
    /// The grasp weld: which arm holds the object, and the fixed joint.
    pub weld: Option<(usize, ImpulseJointHandle)>,
    /// Other dynamic bodies (PegTransfer's distractor blocks), for viewers.
    pub distractors: Vec<RigidBodyHandle>,
    /// Where the target object started (PegTransfer: its peg), for the expert.
    pub start_anchor: Vec3,
    /// How the tool is simulated (scene version 5: servos).
    pub tool: ToolModel,
    /// The servoed tool's grasp state, SurRoL's `_activated`: the arm whose close found both
    /// fingers on the object, welded or waiting for its lift.
    pub activated: Option<usize>,
    /// When an activated grasp is welded (servoed tool).
    pub weld_lift: WeldLift,
    /// The achieved-goal height above which an activated grasp welds, set after the settle.
    weld_floor: Option<f32>,
}

/// A world in SurRoL's frame: z up, gravity -9.81 (unscaled, as SurRoL has it), tolerances
/// sized for objects a few hundredths of a unit across, and SurRoL's table under everything:
/// a dropped object lands on it instead of falling for ever (which took its readings to z
/// of about -490 and wrecked the learners' normalisers). The table is a thick box, not a
/// half-space: rapier's CCD stops a falling needle at a box, while it sank up to 8 cm into a
/// half-space before being pushed out.
pub fn new_world(tool: ToolModel) -> PhysicsWorld {
    let mut world = PhysicsWorld::new();
    world.gravity = Vec3::new(0.0, 0.0, -9.81);
    world.integration_parameters.dt = STEP_SECONDS / tool.substeps().0 as f32;
    world.integration_parameters.length_unit = 0.1;
    world.colliders.insert(
        ColliderBuilder::cuboid(TABLE_HALF_SIZE.x, TABLE_HALF_SIZE.y, TABLE_HALF_SIZE.z)
            .translation(Vec3::new(2.5, 0.0, TABLE_TOP - TABLE_HALF_SIZE.z))
            .friction(FRICTION),
    );
    world
}

/// A fixed box given by its centre and full size.
pub fn fixed_box(world: &mut PhysicsWorld, centre: Vec3, size: Vec3) -> ColliderHandle {
    let half = size / 2.0;
    world.colliders.insert(ColliderBuilder::cuboid(half.x, half.y, half.z).translation(centre).friction(FRICTION))
}

/// A dynamic body at `pose` with one collider of the given shape and mass.
pub fn dynamic_body(
    world: &mut PhysicsWorld,
    pose: Pose,
    collider: ColliderBuilder,
    mass: f32,
) -> (RigidBodyHandle, ColliderHandle) {
    let body = world.bodies.insert(RigidBodyBuilder::dynamic().pose(pose).ccd_enabled(true));
    let collider = world.colliders.insert_with_parent(collider.mass(mass).friction(FRICTION), body, &mut world.bodies);
    (body, collider)
}

/// A pose from a position and a rotation about z.
pub fn yaw_pose(pos: Vec3, yaw: f32) -> Pose {
    Pose::from_parts(pos, Quat::from_rotation_z(yaw))
}

impl Scene {
    /// A scene of `arms` around `object`, nothing held yet.
    #[allow(clippy::too_many_arguments)]
    pub fn new(
        world: PhysicsWorld,
        arms: Vec<Psm>,
        kind: ObjectKind,
        (object, object_collider): (RigidBodyHandle, ColliderHandle),
        waypoint_links: Vec<Pose>,
        goal_link: Option<Pose>,
        goal: Vec3,
        tool: ToolModel,
        weld_lift: WeldLift,
    ) -> Scene {
        Scene {
            world,
            arms,
            kind,
            object,
            object_collider,
            waypoint_links,
            goal_link,
            goal,
            weld: None,
            distractors: vec![],
            start_anchor: Vec3::ZERO,
            tool,
            activated: None,
            weld_lift,
            weld_floor: None,
        }
    }

    /// The object's body pose.
    pub fn object_pose(&self) -> Pose {
        *self.world.bodies[self.object].position()
    }

    /// World pose of a link given in the object's body frame.
    pub fn link_pose(&self, local: &Pose) -> Pose {
        self.object_pose() * *local
    }

    /// The object's centre of mass (SurRoL's `getBasePositionAndOrientation`).
    pub fn object_com(&self) -> Vec3 {
        self.world.bodies[self.object].center_of_mass()
    }

    pub fn achieved_goal(&self) -> Vec3 {
        match &self.goal_link {
            Some(link) => self.link_pose(link).translation,
            None => self.object_com(),
        }
    }

    /// SurRoL's observation: robot states, object position, object relative to each wrist,
    /// then each waypoint link's position and PyBullet Euler angles.
    pub fn observe(&self) -> GoalObs {
        let mut o = Vec::with_capacity(35);
        for arm in &self.arms {
            o.extend_from_slice(&arm.state());
        }
        let com = self.object_com();
        o.extend_from_slice(&com.to_array());
        for arm in &self.arms {
            o.extend_from_slice(&(com - arm.pos).to_array());
        }
        for link in &self.waypoint_links {
            let p = self.link_pose(link);
            o.extend_from_slice(&p.translation.to_array());
            o.extend_from_slice(&pybullet_euler(p.rotation));
        }
        GoalObs { observation: o, achieved_goal: self.achieved_goal().to_array(), desired_goal: self.goal.to_array() }
    }

    /// One env step: per arm (in order) release on an open command, then the grasp test on
    /// the contacts of the previous step, then the motion over the sub-steps with the grasp
    /// test after each.
    ///
    /// The test before the motion is SurRoL's `_activate`, which runs in `_set_action` before
    /// the physics step: in a hand-over the arm that closed on the needle in an earlier step
    /// takes the slot in the very step the holder opens. SurRoL's closed jaws then grip the
    /// needle by friction until the weld forms after the step; our kinematic fingers squeeze
    /// nothing, so without this the needle was held by nothing for the first sub-step and was
    /// welded where it had sagged to (0.4 mm; 0.03 mm with it, `core/tests/hand_over.rs`).
    pub fn apply_action(&mut self, action: &[f32]) {
        if self.tool == ToolModel::Servo {
            return self.apply_servo_action(action);
        }
        for (i, a) in action.chunks_exact(5).enumerate() {
            self.arms[i].command(a);
            if !self.arms[i].closing {
                self.release(i);
            }
        }
        self.grasp();
        self.run_substeps(SUBSTEPS, true);
    }

    /// One env step with the servoed tool, in SurRoL's order: per arm, the command, then on a
    /// close `_activate` (both fingers on the object at the end of the step before, no arm
    /// activated yet) or on an open `_release`; the physics; then `_step_callback`: an
    /// activated grasp welds once its lift is met, and a weld is dropped when no finger of
    /// its arm touches the object any more.
    fn apply_servo_action(&mut self, action: &[f32]) {
        for (i, a) in action.chunks_exact(5).enumerate() {
            self.arms[i].command(a);
            if self.arms[i].closing {
                if self.activated.is_none() && self.arms[i].touching.iter().all(|&t| t) {
                    self.activated = Some(i);
                }
            } else if self.activated == Some(i) {
                self.release(i);
            }
        }
        self.run_servo_substeps(self.tool.substeps().0, false);
        if let Some(i) = self.activated {
            if self.weld.is_none() {
                if self.weld_floor.is_none_or(|floor| self.achieved_goal().z > floor) {
                    self.weld_to(i);
                }
            } else if !self.arms[i].touching.iter().any(|&t| t) {
                self.release(i);
            }
        }
    }

    /// Lets the world settle after building it, arms still.
    pub fn settle(&mut self) {
        for arm in &mut self.arms {
            arm.command(&[0.0, 0.0, 0.0, 0.0, if arm.closing { -1.0 } else { 1.0 }]);
        }
        if self.tool == ToolModel::Servo {
            // Jaws held as built: SurRoL's reset commands no jaw.
            self.run_servo_substeps(SERVO_SETTLE_SUBSTEPS, true);
            self.weld_floor = match self.weld_lift {
                WeldLift::Immediately => None,
                WeldLift::Rises(d) => Some(self.achieved_goal().z + d),
                WeldLift::AboveGoal(d) => Some(self.goal.z + d),
            };
            return;
        }
        // Jaws frozen: settling leaves them as built.
        self.run_substeps(SETTLE_SUBSTEPS, false);
    }

    fn run_servo_substeps(&mut self, n: usize, hold_jaws: bool) {
        let dt = self.world.integration_parameters.dt;
        let share = servo_share(self.tool.substeps().0);
        for _ in 0..n {
            for arm in &self.arms {
                arm.drive(&mut self.world, share, dt, hold_jaws);
            }
            self.world.step();
            for arm in &mut self.arms {
                arm.sync(&self.world, self.object_collider);
            }
        }
    }

    fn run_substeps(&mut self, n: usize, move_jaws: bool) {
        for k in 1..=n {
            let frac = k as f32 / n as f32;
            let collider = &self.world.colliders[self.object_collider];
            let (pose, shape) = (*collider.position(), collider.shared_shape().clone());
            for (i, arm) in self.arms.iter_mut().enumerate() {
                let frozen = !move_jaws || self.weld.is_some_and(|(w, _)| w == i);
                arm.advance(&mut self.world, frac, SUBSTEPS, frozen, (&pose, shape.as_ref()));
            }
            self.world.step();
            self.grasp();
        }
    }

    /// SurRoL's activation rule: an arm commanded closed whose two fingers both touch the
    /// object takes the (single) weld slot. Departure: SurRoL also waits for a short friction
    /// lift before welding; we weld on two-finger contact (see docs/scenes.md).
    fn grasp(&mut self) {
        if self.weld.is_some() {
            return;
        }
        if let Some(i) = self.arms.iter().position(|a| a.closing && a.touching[0] && a.touching[1]) {
            self.weld_to(i);
        }
    }

    /// Fixes the object to arm i's wrist at their current relative pose.
    /// With the servoed tool the weld is SurRoL's: force-limited, from the wrist body's pose
    /// as simulated, and it activates the arm.
    pub fn weld_to(&mut self, i: usize) {
        let object = self.object_pose();
        let h = match self.tool {
            ToolModel::Kinematic => {
                let wrist = self.arms[i].wrist_pose();
                let joint =
                    FixedJointBuilder::new().local_frame1(Pose::IDENTITY).local_frame2(object.inverse() * wrist);
                self.world.impulse_joints.insert(self.arms[i].wrist, self.object, joint, true)
            }
            ToolModel::Servo => {
                let wrist = *self.world.bodies[self.arms[i].wrist].position();
                let joint = servo::weld_joint(object.inverse() * wrist);
                self.activated = Some(i);
                self.world.impulse_joints.insert(self.arms[i].wrist, self.object, joint, true)
            }
        };
        self.weld = Some((i, h));
    }

    fn release(&mut self, i: usize) {
        if self.activated == Some(i) {
            self.activated = None;
        }
        if let Some((arm, h)) = self.weld {
            if arm == i {
                self.world.impulse_joints.remove(h, true);
                self.weld = None;
            }
        }
    }

    /// Which arm holds the object, if any.
    pub fn held_by(&self) -> Option<usize> {
        self.weld.map(|(i, _)| i)
    }
}
