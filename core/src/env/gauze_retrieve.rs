//! GauzeRetrieve (SurRoL `gauze_retrieve.py`): pick a gauze pad from a tray and carry it to a
//! goal. The yaw action is ignored (forced to 0). Achieved goal: the gauze's centre.

use glam::Vec3;
use rapier3d::prelude::*;

use super::gripper::{Psm, RotMode, ToolModel};
use super::scene::{dynamic_body, new_world, yaw_pose, ObjectKind, Scene, WeldLift};
use super::start::{ArmStart, ObjectPose, StartState};
use super::Task;
use super::{needle_pick, tray, SCALING};
use crate::seed::Rng32;

/// Gauze box size (0.004 x 0.002 x 0.003 m real) and mass.
pub const GAUZE_SIZE: Vec3 = Vec3::new(0.004 * SCALING, 0.002 * SCALING, 0.003 * SCALING);
pub const GAUZE_MASS: f32 = 0.05;

/// Draws an episode's start as SurRoL's `_env_setup` and `_sample_goal` do.
pub fn draw(rng: &mut Rng32) -> StartState {
    let x = 2.75 + rng.uniform(-0.05, 0.05);
    let y = rng.uniform(-0.05, 0.05);
    let half = GAUZE_SIZE / 2.0;
    let gauze = yaw_pose(Vec3::new(x, y, tray::surface_top(false) + half.z), 0.0);
    let goal = Vec3::new(2.75 + 0.1 * rng.normal(), 0.1 * rng.normal(), 3.776 - 0.15);
    StartState {
        task: Task::GauzeRetrieve,
        objects: vec![ObjectPose::from_pose(&gauze)],
        target: 0,
        goal: goal.to_array(),
        arms: vec![ArmStart {
            position: needle_pick::START_WRIST.to_array(),
            angle: core::f32::consts::FRAC_PI_2,
            jaw: 0.0,
        }],
    }
}

/// Builds the scene of a validated start.
pub fn build(start: &StartState, tool: ToolModel) -> Scene {
    let mut world = new_world(tool);
    let tray = tray::build(&mut world, false);
    if tool == ToolModel::Servo {
        super::servo::pass_tools_through(&mut world, &tray);
    }
    let half = GAUZE_SIZE / 2.0;
    let pose = start.objects[0].pose();
    let object = dynamic_body(&mut world, pose, ColliderBuilder::cuboid(half.x, half.y, half.z), GAUZE_MASS);
    let arm = Psm::spawn_at(&mut world, RotMode::Yaw, &start.arms[0], needle_pick::workspace(), tool, 0);
    let goal = Vec3::from_array(start.goal);
    // SurRoL welds once friction has lifted the gauze by 2.5 mm real.
    let lift = WeldLift::Rises(0.0025 * super::SCALING);
    // obj_link1 = -1: the waypoint is the base itself.
    let mut scene =
        Scene::new(world, vec![arm], ObjectKind::Gauze, object, vec![Pose::IDENTITY], None, goal, tool, lift);
    scene.start_anchor = pose.translation;
    scene
}
