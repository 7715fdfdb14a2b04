//! NeedleRegrasp (SurRoL `needle_regrasp_bimanual.py`): PSM1 starts holding a needle in the
//! air; PSM2 must take it over and bring the needle's link 4 to a goal near its own
//! workspace centre. Action 10 (5 per arm, pitch mode), observation 35.

use glam::{Quat, Vec3};

use super::gripper::{Psm, RotMode, ToolModel, FINGER_RADIUS, TIP_OFFSET};
use super::needle_pick::{needle_collider, needle_link, NEEDLE_MASS, WIRE_RADIUS};
use super::scene::{dynamic_body, new_world, ObjectKind, Scene, WeldLift};
use super::start::{ArmStart, ObjectPose, StartState};
use super::Task;
use super::{wrap_angle, SCALING};
use crate::seed::Rng32;

const DEG: f32 = core::f32::consts::PI / 180.0;

/// PSM1's and PSM2's workspaces (scaled, tip offset included).
pub fn workspace(arm: usize) -> (Vec3, Vec3) {
    let (y0, y1) = if arm == 0 { (0.05, 0.4) } else { (-0.4, -0.05) };
    (Vec3::new(2.75, y0, 3.526), Vec3::new(3.0, y1, 3.776))
}

/// Fixed Euler angles (e0, e2) of each arm's tool in pitch mode.
pub fn pitch_mode(arm: usize) -> RotMode {
    if arm == 0 {
        RotMode::Pitch { e0: 0.0, e2: -90.0 * DEG }
    } else {
        RotMode::Pitch { e0: -180.0 * DEG, e2: 90.0 * DEG }
    }
}

/// The pitch in [-90°, 90°] that opens arm's jaws along `dir` (either sense). The jaw
/// direction is Rz(e2) Ry(p) x = Rz(e2) (cos p, 0, -sin p).
pub fn pitch_for_jaw_direction(mode: RotMode, dir: Vec3) -> f32 {
    let RotMode::Pitch { e2, .. } = mode else { return 0.0 };
    let t = Quat::from_rotation_z(-e2) * dir;
    let p = libm::atan2f(-t.z, t.x);
    if p.abs() <= 90.0 * DEG {
        p
    } else {
        wrap_angle(p + core::f32::consts::PI)
    }
}

/// How far behind the tip PSM1 holds the wire (SurRoL's 0.0015 m real).
pub const GRASP_BEHIND_TIP: f32 = 0.0015 * SCALING;

/// Draws an episode's start as SurRoL's `_env_setup` and `_sample_goal` do, with PSM1 holding
/// the wire at link 5 and PSM2 open in the middle of its workspace.
pub fn draw(rng: &mut Rng32) -> StartState {
    // The needle's COM in the middle third of PSM1's workspace, Euler (-90°, pitch, 90°).
    let com = Vec3::new(rng.uniform(2.833, 2.917), rng.uniform(0.167, 0.283), rng.uniform(3.609, 3.693));
    let pitch = rng.uniform(-105.0 * DEG, -75.0 * DEG);
    let rot = Quat::from_rotation_z(90.0 * DEG) * Quat::from_rotation_y(pitch) * Quat::from_rotation_x(-90.0 * DEG);
    // Put the body so that its centre of mass (not its arc centre) is the sampled point.
    let local_com = needle_collider().mass(NEEDLE_MASS).build().mass_properties().local_com;
    let origin = com - rot * local_com;
    let goal = {
        let (lo, hi) = workspace(1);
        (lo + hi) / 2.0 + 0.025 * Vec3::new(rng.normal(), rng.normal(), rng.normal())
    };

    // PSM1 holds the wire at link 5, its jaws across the wire (along the radius there).
    let link5 = needle_link(5).translation;
    let pose = rapier3d::prelude::Pose::from_parts(origin, rot);
    let grasp = pose.transform_point(link5);
    let radial = rot * link5.normalize();
    let mode1 = pitch_mode(0);
    let p1 = pitch_for_jaw_direction(mode1, radial);
    let shaft = Psm::rotation_for(mode1, p1) * Vec3::Y;
    let tip = grasp + GRASP_BEHIND_TIP * shaft;
    let along = TIP_OFFSET - GRASP_BEHIND_TIP;
    let clamp = 2.0 * libm::asinf((WIRE_RADIUS + FINGER_RADIUS) / along);
    let (lo, hi) = workspace(1);
    StartState {
        task: Task::NeedleRegrasp,
        objects: vec![ObjectPose::from_pose(&pose)],
        target: 0,
        goal: goal.to_array(),
        arms: vec![
            ArmStart { position: (tip - TIP_OFFSET * shaft).to_array(), angle: p1, jaw: clamp },
            ArmStart { position: ((lo + hi) / 2.0).to_array(), angle: -90.0 * DEG, jaw: 0.0 },
        ],
    }
}

/// Builds the scene of a validated start: PSM1 closed on the needle and welded to it, as
/// SurRoL's reset leaves it.
pub fn build(start: &StartState, tool: ToolModel) -> Scene {
    let mut world = new_world(tool);
    let pose = start.objects[0].pose();
    let object = dynamic_body(&mut world, pose, needle_collider(), NEEDLE_MASS);
    let psm1 = Psm::spawn_at(&mut world, pitch_mode(0), &start.arms[0], workspace(0), tool, 0);
    let psm2 = Psm::spawn_at(&mut world, pitch_mode(1), &start.arms[1], workspace(1), tool, 1);
    let goal = Vec3::from_array(start.goal);
    let links = vec![needle_link(4), needle_link(5)];
    // SurRoL's bimanual task welds as soon as a close finds both fingers on the needle.
    let mut scene = Scene::new(
        world,
        vec![psm1, psm2],
        ObjectKind::Needle,
        object,
        links,
        Some(needle_link(4)),
        goal,
        tool,
        WeldLift::Immediately,
    );
    scene.start_anchor = pose.transform_point(needle_link(5).translation);
    scene.arms[0].closing = true;
    scene.weld_to(0);
    scene
}
