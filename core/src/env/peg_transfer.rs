//! PegTransfer (SurRoL `peg_transfer.py`): lift a block off its peg and drop it over a goal
//! peg on the far side of a 12-peg board. Achieved goal: the target block's centre.
//! Success: 5 mm real in xy and 4 mm in z of the peg origin.

use glam::{Quat, Vec3};
use rapier3d::prelude::*;

use super::gripper::{Psm, RotMode};
use super::needle_pick::workspace;
use super::scene::{dynamic_body, fixed_box, new_world, yaw_pose, ObjectKind, Scene, FRICTION};
use super::SCALING;
use crate::seed::Rng32;

/// Board centre, full size and top.
pub const BOARD_CENTRE: Vec3 = Vec3::new(0.55 * SCALING, 0.0, 0.6861 * SCALING);
pub const BOARD_SIZE: Vec3 = Vec3::new(0.103 * SCALING, 0.154 * SCALING, 0.022 * SCALING);
/// Peg origins' height (0.022 m real above the board centre) and cylinder size.
pub const PEG_Z: f32 = 0.6861 * SCALING + 0.022 * SCALING;
pub const PEG_RADIUS: f32 = 0.001 * SCALING;
pub const PEG_LENGTH: f32 = 0.028 * SCALING;
/// The 12 pegs' xy, in URDF link order.
pub const PEGS_XY: [(f32, f32); 12] = [
    (2.6, 0.215),
    (2.7, 0.215),
    (2.8, 0.215),
    (2.6, 0.065),
    (2.7, 0.065),
    (2.8, 0.065),
    (2.585, -0.135),
    (2.815, -0.135),
    (2.6425, -0.0354),
    (2.7575, -0.0354),
    (2.6425, -0.2346),
    (2.7575, -0.2346),
];
/// Block: a triangular ring of three walls around a hole that fits over a peg. The walls'
/// mid-planes sit 0.005 m real from the centre, towards the URDF's waypoint links 0, 1, 2.
pub const BLOCK_HALF_HEIGHT: f32 = 0.0073 * SCALING;
pub const BLOCK_WALL_RADIUS: f32 = 0.005 * SCALING;
pub const BLOCK_WALL_HALF_THICKNESS: f32 = 0.004;
pub const BLOCK_WALL_HALF_LENGTH: f32 = 0.0475;
pub const BLOCK_MASS: f32 = 0.01;
const WALL_DIRECTIONS_DEG: [f32; 3] = [180.0, 60.0, -60.0];

pub fn board_top() -> f32 {
    BOARD_CENTRE.z + BOARD_SIZE.z / 2.0
}

pub fn block_collider() -> ColliderBuilder {
    let parts = WALL_DIRECTIONS_DEG
        .iter()
        .map(|d| {
            let phi = d.to_radians();
            let centre = BLOCK_WALL_RADIUS * Vec3::new(libm::cosf(phi), libm::sinf(phi), 0.0);
            let wall = SharedShape::cuboid(
                BLOCK_WALL_HALF_THICKNESS,
                BLOCK_WALL_HALF_LENGTH,
                BLOCK_HALF_HEIGHT,
            );
            (Pose::from_parts(centre, Quat::from_rotation_z(phi)), wall)
        })
        .collect();
    ColliderBuilder::compound(parts)
}

/// Block waypoint link 1 (URDF: (0.0025, 0.00433, 0) m, yaw -120°), the wall the expert grasps.
pub fn block_link1() -> Pose {
    yaw_pose(Vec3::new(0.0025 * SCALING, 0.00433 * SCALING, 0.0), (-120.0f32).to_radians())
}

pub fn build(rng: &mut Rng32) -> Scene {
    let mut world = new_world();
    fixed_box(&mut world, BOARD_CENTRE, BOARD_SIZE);
    for (x, y) in PEGS_XY {
        world.colliders.insert(
            ColliderBuilder::cylinder(PEG_LENGTH / 2.0, PEG_RADIUS)
                .position(Pose::from_parts(
                    Vec3::new(x, y, PEG_Z),
                    Quat::from_rotation_x(core::f32::consts::FRAC_PI_2),
                ))
                .friction(FRICTION),
        );
    }
    let mut pegs: Vec<usize> = (0..12).collect();
    rng.shuffle(&mut pegs[0..6]);
    rng.shuffle(&mut pegs[6..12]);
    // SurRoL drops the blocks from 3 cm above the peg origin; we place them at rest on the
    // board (the settle that follows finds the contact).
    let rest_z = board_top() + BLOCK_HALF_HEIGHT;
    let mut blocks: Vec<(RigidBodyHandle, ColliderHandle, Vec3)> = pegs[6..10]
        .iter()
        .map(|&p| {
            let (x, y) = PEGS_XY[p];
            let yaw = rng.uniform(-30f32.to_radians(), 30f32.to_radians());
            let pos = Vec3::new(x, y, rest_z);
            let (b, c) = dynamic_body(&mut world, yaw_pose(pos, yaw), block_collider(), BLOCK_MASS);
            (b, c, pos)
        })
        .collect();
    rng.shuffle(&mut blocks);
    let (gx, gy) = PEGS_XY[pegs[0]];
    let arm = Psm::spawn(
        &mut world,
        RotMode::Yaw,
        Vec3::new(2.5, 0.25, 3.776),
        core::f32::consts::FRAC_PI_2,
        0.0,
        workspace(),
    );
    let (object, object_collider, start) = blocks[0];
    let mut scene = Scene {
        world,
        arms: vec![arm],
        kind: ObjectKind::Block,
        object,
        object_collider,
        waypoint_links: vec![block_link1()],
        goal_link: None,
        goal: Vec3::new(gx, gy, PEG_Z),
        weld: None,
        distractors: blocks[1..].iter().map(|b| b.0).collect(),
        start_anchor: start,
    };
    scene.settle();
    scene
}
