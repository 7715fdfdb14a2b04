//! PegTransfer (SurRoL `peg_transfer.py`): lift a block off its peg and drop it over a goal
//! peg on the far side of a 12-peg board. Achieved goal: the target block's centre.
//! Success: 5 mm real in xy and 4 mm in z of the peg origin.

use glam::{Quat, Vec3};
use rapier3d::prelude::*;

use super::gripper::{Psm, RotMode, ToolModel};
use super::needle_pick::workspace;
use super::scene::{dynamic_body, fixed_box, new_world, yaw_pose, ObjectKind, Scene, WeldLift, FRICTION};
use super::start::{ArmStart, ObjectPose, StartState};
use super::Task;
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
/// SurRoL's block hole (its vhacd hulls, measured): nearly round, 4.0-4.1 mm real from the
/// centre toward the walls and toward the corners alike, so a block resting over a peg sits at
/// most 3.5 mm real from it, inside the 5 mm success radius. Three walls alone left the
/// triangle's corners open (8.4 mm real toward a vertex): a block dropped over the goal peg
/// could rest 6.4 mm off and score a failure. A filler in each corner closes the hole to this
/// radius.
pub const BLOCK_HOLE_RADIUS: f32 = 0.0041 * SCALING;
const CORNER_DIRECTIONS_DEG: [f32; 3] = [0.0, 120.0, -120.0];
/// Spans the triangle's inner width at the hole radius, ends buried in the walls.
const CORNER_FILLER_HALF_LENGTH: f32 = 0.0125;

pub fn board_top() -> f32 {
    BOARD_CENTRE.z + BOARD_SIZE.z / 2.0
}

pub fn block_collider() -> ColliderBuilder {
    // An upright slab of the block's height, its centre `centre_radius` from the block's
    // centre toward `deg`, its long side across that direction.
    let slab = |deg: f32, centre_radius: f32, half_length: f32| {
        let phi = deg.to_radians();
        let centre = centre_radius * Vec3::new(libm::cosf(phi), libm::sinf(phi), 0.0);
        let shape = SharedShape::cuboid(BLOCK_WALL_HALF_THICKNESS, half_length, BLOCK_HALF_HEIGHT);
        (Pose::from_parts(centre, Quat::from_rotation_z(phi)), shape)
    };
    let walls = WALL_DIRECTIONS_DEG.iter().map(|&d| slab(d, BLOCK_WALL_RADIUS, BLOCK_WALL_HALF_LENGTH));
    let fillers = CORNER_DIRECTIONS_DEG
        .iter()
        .map(|&d| slab(d, BLOCK_HOLE_RADIUS + BLOCK_WALL_HALF_THICKNESS, CORNER_FILLER_HALF_LENGTH));
    ColliderBuilder::compound(walls.chain(fillers).collect())
}

/// Block waypoint link 1 (URDF: (0.0025, 0.00433, 0) m, yaw -120°), the wall the expert grasps.
pub fn block_link1() -> Pose {
    yaw_pose(Vec3::new(0.0025 * SCALING, 0.00433 * SCALING, 0.0), (-120.0f32).to_radians())
}

/// Blocks on the board (SurRoL's `num_blocks`).
pub const BLOCKS: usize = 4;
/// The wrist's start (SurRoL: workspace x low, y high, z high; scaled, tip offset included).
const START_WRIST: Vec3 = Vec3::new(2.5, 0.25, 3.776);

/// Draws an episode's start as SurRoL's `_env_setup` and `_sample_goal` do: the goal peg is
/// one of the first six, the blocks sit on four of the other six, and the target is one of
/// them at random.
pub fn draw(rng: &mut Rng32) -> StartState {
    let mut pegs: Vec<usize> = (0..12).collect();
    rng.shuffle(&mut pegs[0..6]);
    rng.shuffle(&mut pegs[6..12]);
    // SurRoL drops the blocks from 3 cm above the peg origin; we place them at rest on the
    // board (the settle that follows finds the contact).
    let rest_z = board_top() + BLOCK_HALF_HEIGHT;
    let objects: Vec<ObjectPose> = pegs[6..6 + BLOCKS]
        .iter()
        .map(|&p| {
            let (x, y) = PEGS_XY[p];
            let yaw = rng.uniform(-30f32.to_radians(), 30f32.to_radians());
            ObjectPose::from_pose(&yaw_pose(Vec3::new(x, y, rest_z), yaw))
        })
        .collect();
    let mut order: Vec<usize> = (0..BLOCKS).collect();
    rng.shuffle(&mut order);
    let (gx, gy) = PEGS_XY[pegs[0]];
    StartState {
        task: Task::PegTransfer,
        objects,
        target: order[0],
        goal: [gx, gy, PEG_Z],
        arms: vec![ArmStart { position: START_WRIST.to_array(), angle: core::f32::consts::FRAC_PI_2, jaw: 0.0 }],
    }
}

/// Builds the scene of a validated start.
pub fn build(start: &StartState, tool: ToolModel) -> Scene {
    let mut world = new_world(tool);
    fixed_box(&mut world, BOARD_CENTRE, BOARD_SIZE);
    let mut pegs = vec![];
    for (x, y) in PEGS_XY {
        pegs.push(
            world.colliders.insert(
                ColliderBuilder::cylinder(PEG_LENGTH / 2.0, PEG_RADIUS)
                    .position(Pose::from_parts(
                        Vec3::new(x, y, PEG_Z),
                        Quat::from_rotation_x(core::f32::consts::FRAC_PI_2),
                    ))
                    .friction(FRICTION),
            ),
        );
    }
    if tool == ToolModel::Servo {
        super::servo::pass_tools_through(&mut world, &pegs);
    }
    let blocks: Vec<(RigidBodyHandle, ColliderHandle)> =
        start.objects.iter().map(|o| dynamic_body(&mut world, o.pose(), block_collider(), BLOCK_MASS)).collect();
    let arm = Psm::spawn_at(&mut world, RotMode::Yaw, &start.arms[0], workspace(), tool, 0);
    let object = blocks[start.target];
    let goal = Vec3::from_array(start.goal);
    // SurRoL welds once friction has lifted the block 1 cm real above the goal.
    let lift = WeldLift::AboveGoal(0.01 * super::SCALING);
    let mut scene =
        Scene::new(world, vec![arm], ObjectKind::Block, object, vec![block_link1()], None, goal, tool, lift);
    scene.distractors = blocks.iter().map(|b| b.0).filter(|&b| b != object.0).collect();
    scene.start_anchor = Vec3::from_array(start.objects[start.target].position);
    scene
}

#[cfg(test)]
mod tests {
    use super::*;

    /// How far a peg's centre can sit from the block's centre, toward `deg`: the first offset
    /// along the ray at which the peg touches the block. The walls are upright prisms, so the
    /// peg's cross-section at mid-height (a ball of its radius: parry's ball queries are exact)
    /// meets them where the cylinder would.
    fn peg_reach(deg: f32) -> f32 {
        let block = block_collider().build();
        let peg = rapier3d::parry::shape::Ball::new(PEG_RADIUS);
        let dir = Vec3::new(libm::cosf(deg.to_radians()), libm::sinf(deg.to_radians()), 0.0);
        let mut r = 0.0;
        while r < 0.1 {
            let at = Pose::from_parts(r * dir, Quat::IDENTITY);
            if rapier3d::parry::query::intersection_test(&Pose::IDENTITY, block.shape(), &at, &peg)
                .unwrap()
                .intersecting
            {
                return r;
            }
            r += 0.0001;
        }
        panic!("the peg never meets the block toward {deg} degrees");
    }

    /// SurRoL's block lets a peg's centre reach 3.1-3.5 mm real from the block centre in every
    /// direction (its hulls, measured); ours must stay inside the 5 mm success radius too, or a
    /// block dropped over the goal peg can rest where it scores a failure.
    #[test]
    fn a_block_over_a_peg_rests_inside_the_success_radius() {
        let reach: Vec<f32> = (0..72).map(|i| peg_reach(i as f32 * 5.0)).collect();
        let (lo, hi) = reach.iter().fold((f32::MAX, 0.0f32), |(lo, hi), &r| (lo.min(r), hi.max(r)));
        let real_mm = |r: f32| r / SCALING * 1000.0;
        assert!(real_mm(hi) < 4.0, "the peg reaches {:.2} mm real from the centre", real_mm(hi));
        assert!(real_mm(lo) > 2.8, "the hole is tighter than SurRoL's: {:.2} mm real", real_mm(lo));
    }
}
