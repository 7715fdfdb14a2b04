//! GauzeRetrieve (SurRoL `gauze_retrieve.py`): pick a gauze pad from a tray and carry it to a
//! goal. The yaw action is ignored (forced to 0). Achieved goal: the gauze's centre.

use glam::Vec3;
use rapier3d::prelude::*;

use super::gripper::{Psm, RotMode};
use super::scene::{dynamic_body, new_world, yaw_pose, ObjectKind, Scene};
use super::{needle_pick, tray, SCALING};
use crate::seed::Rng32;

/// Gauze box size (0.004 x 0.002 x 0.003 m real) and mass.
pub const GAUZE_SIZE: Vec3 = Vec3::new(0.004 * SCALING, 0.002 * SCALING, 0.003 * SCALING);
pub const GAUZE_MASS: f32 = 0.05;

pub fn build(rng: &mut Rng32) -> Scene {
    let mut world = new_world();
    let top = tray::build(&mut world, false);
    let x = 2.75 + rng.uniform(-0.05, 0.05);
    let y = rng.uniform(-0.05, 0.05);
    let half = GAUZE_SIZE / 2.0;
    let pose = yaw_pose(Vec3::new(x, y, top + half.z), 0.0);
    let (object, object_collider) =
        dynamic_body(&mut world, pose, ColliderBuilder::cuboid(half.x, half.y, half.z), GAUZE_MASS);
    let goal = Vec3::new(2.75 + 0.1 * rng.normal(), 0.1 * rng.normal(), 3.776 - 0.15);
    let arm = Psm::spawn(
        &mut world,
        RotMode::Yaw,
        Vec3::new(2.5, 0.25, 3.601),
        core::f32::consts::FRAC_PI_2,
        0.0,
        needle_pick::workspace(),
    );
    let mut scene = Scene {
        world,
        arms: vec![arm],
        kind: ObjectKind::Gauze,
        object,
        object_collider,
        // obj_link1 = -1: the waypoint is the base itself.
        waypoint_links: vec![Pose::IDENTITY],
        goal_link: None,
        goal,
        weld: None,
        distractors: vec![],
        start_anchor: pose.translation,
    };
    scene.settle();
    scene
}
