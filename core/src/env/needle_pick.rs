//! NeedlePick (SurRoL `needle_pick.py`): lift a 40 mm semicircular needle from a tray pad to
//! a goal in the air. Achieved goal: the needle's arc midpoint (waypoint link 1).

use glam::Vec3;
use rapier3d::prelude::*;

use super::gripper::{Psm, RotMode, ToolModel};
use super::scene::{dynamic_body, new_world, yaw_pose, ObjectKind, Scene, WeldLift};
use super::start::{ArmStart, ObjectPose, StartState};
use super::tray;
use super::Task;
use crate::seed::Rng32;

/// Needle arc radius (0.02 m real) and wire radius (1.2 mm thick).
pub const NEEDLE_RADIUS: f32 = 0.1;
pub const WIRE_RADIUS: f32 = 0.003;
pub const NEEDLE_MASS: f32 = 0.01;
/// Capsules along the arc.
const ARC_SEGMENTS: usize = 12;

/// Single-arm workspace (x, y, z), scaled, tip offset included.
pub fn workspace() -> (Vec3, Vec3) {
    (Vec3::new(2.5, -0.25, 3.426), Vec3::new(3.0, 0.25, 3.776))
}

/// The semicircle in the body's xy plane, centred on the body origin, bulging to -x (so that
/// link 1, the arc midpoint, is at (-r, 0, 0) as in the URDF).
pub fn needle_collider() -> ColliderBuilder {
    let point = |k: usize| {
        let phi = core::f32::consts::FRAC_PI_2 + core::f32::consts::PI * k as f32 / ARC_SEGMENTS as f32;
        Vec3::new(NEEDLE_RADIUS * libm::cosf(phi), NEEDLE_RADIUS * libm::sinf(phi), 0.0)
    };
    let parts = (0..ARC_SEGMENTS)
        .map(|k| {
            let (a, b) = (point(k), point(k + 1));
            (Pose::IDENTITY, SharedShape::capsule(a, b, WIRE_RADIUS))
        })
        .collect();
    ColliderBuilder::compound(parts)
}

/// Needle waypoint link i of the URDF (0..=5), in the body frame.
pub fn needle_link(i: usize) -> Pose {
    let s = super::SCALING;
    let (x, y, yaw_deg) = match i {
        1 => (-0.02, 0.0, 0.0),
        2 => (-0.01414, -0.01414, 45.0),
        3 => (-0.01414, 0.01414, -45.0),
        4 => (-0.01, -0.01732, 60.0),
        5 => (-0.01, 0.01732, -60.0),
        _ => (0.0, 0.0, 0.0),
    };
    yaw_pose(Vec3::new(x * s, y * s, 0.0), (yaw_deg as f32).to_radians())
}

/// Draws an episode's start as SurRoL's `_env_setup` and `_sample_goal` do.
pub fn draw(rng: &mut Rng32) -> StartState {
    // SurRoL's offsets here are not multiplied by SCALING (±1 cm real).
    let x = 2.75 + rng.uniform(-0.05, 0.05);
    let y = rng.uniform(-0.05, 0.05);
    let yaw = rng.uniform(-core::f32::consts::FRAC_PI_2, core::f32::consts::FRAC_PI_2);
    let needle = yaw_pose(Vec3::new(x, y, tray::surface_top(true) + WIRE_RADIUS), yaw);
    let goal = Vec3::new(2.75 + 0.05 * rng.normal(), 0.05 * rng.normal(), 3.776 - 0.2);
    StartState {
        task: Task::NeedlePick,
        objects: vec![ObjectPose::from_pose(&needle)],
        target: 0,
        goal: goal.to_array(),
        arms: vec![ArmStart { position: START_WRIST.to_array(), angle: core::f32::consts::FRAC_PI_2, jaw: 0.0 }],
    }
}

/// The wrist's start (SurRoL: workspace x low, y high, z middle; scaled, tip offset included).
pub const START_WRIST: Vec3 = Vec3::new(2.5, 0.25, 3.601);

/// Builds the scene of a validated start.
pub fn build(start: &StartState, tool: ToolModel) -> Scene {
    let mut world = new_world(tool);
    let tray = tray::build(&mut world, true);
    if tool == ToolModel::Servo {
        super::servo::pass_tools_through(&mut world, &tray);
    }
    let pose = start.objects[0].pose();
    let object = dynamic_body(&mut world, pose, needle_collider(), NEEDLE_MASS);
    let arm = Psm::spawn_at(&mut world, RotMode::Yaw, &start.arms[0], workspace(), tool, 0);
    let goal = Vec3::from_array(start.goal);
    // SurRoL welds once friction has lifted link 1 by 5 mm real.
    let lift = WeldLift::Rises(0.005 * super::SCALING);
    let link = Some(needle_link(1));
    let mut scene =
        Scene::new(world, vec![arm], ObjectKind::Needle, object, vec![needle_link(1)], link, goal, tool, lift);
    scene.start_anchor = pose.translation;
    scene
}
