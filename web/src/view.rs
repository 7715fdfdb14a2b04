//! What the renderer draws, as plain triangles: each collider of the live scene as a mesh in
//! its body's frame, posed every frame; translucent ghosts of the tool and object at matched
//! demo states; the goal sphere. Pure Rust, so native tests can check it.

use acssil_core::env::gripper::tool_poses;
use acssil_core::env::{quat_from_pybullet_euler, Scene, Task, DISTANCE_THRESHOLD};
use glam::Vec3;
use rapier3d::parry::shape::{Ball, Capsule, Cylinder, TypedShape};
use rapier3d::prelude::*;

/// Floats per vertex: position (3) and colour (4). Normals come from screen-space derivatives
/// in the shader, which gives flat shading without storing them.
pub const VERTEX_FLOATS: usize = 7;

/// What a collider is, for its colour.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Role {
    /// Tray, board, pegs, table.
    Fixture,
    /// The grasp object.
    Object,
    /// PegTransfer's other blocks.
    Distractor,
    /// Arm `arm`'s wrist (part 0) or finger (part 1, 2).
    Tool { arm: usize, part: usize },
}

/// One collider's triangles in its body frame.
#[derive(Clone, Debug)]
pub struct Part {
    pub role: Role,
    pub body: RigidBodyHandle,
    /// Triangle corners, three per triangle, in the body frame.
    pub corners: Vec<Vec3>,
}

/// The meshes of a scene, built once per episode (the world is rebuilt on reset).
#[derive(Clone, Debug)]
pub struct SceneMeshes {
    pub parts: Vec<Part>,
}

/// A demonstrated state to draw: tool poses and the object's body pose.
#[derive(Clone, Copy, Debug)]
pub struct Ghost {
    pub tools: [[Pose; 3]; 2],
    pub arms: usize,
    pub object: Pose,
}

fn colour(role: Role, task: Task) -> [f32; 4] {
    match role {
        Role::Fixture => [0.46, 0.52, 0.60, 1.0],
        Role::Object => match task {
            Task::GauzeRetrieve => [0.93, 0.93, 0.88, 1.0],
            Task::PegTransfer => [0.86, 0.33, 0.26, 1.0],
            _ => [0.85, 0.80, 0.35, 1.0],
        },
        Role::Distractor => [0.35, 0.55, 0.80, 1.0],
        Role::Tool { part: 0, .. } => [0.25, 0.27, 0.30, 1.0],
        Role::Tool { .. } => [0.70, 0.72, 0.76, 1.0],
    }
}

/// Triangle corners of a shape in its own frame, or nothing for shapes no scene uses.
fn shape_corners(shape: &dyn rapier3d::parry::shape::Shape, out: &mut Vec<Vec3>, at: &Pose) {
    let (vertices, indices): (Vec<Vec3>, Vec<[u32; 3]>) = match shape.as_typed_shape() {
        TypedShape::Cuboid(c) => c.to_trimesh(),
        TypedShape::Ball(b) => b.to_trimesh(8, 6),
        TypedShape::Capsule(c) => c.to_trimesh(8, 3),
        TypedShape::Cylinder(c) => c.to_trimesh(16),
        TypedShape::TriMesh(m) => (m.vertices().to_vec(), m.indices().to_vec()),
        TypedShape::Compound(c) => {
            for (pose, sub) in c.shapes() {
                shape_corners(sub.as_ref(), out, &(*at * *pose));
            }
            return;
        }
        _ => return,
    };
    for tri in indices {
        for i in tri {
            out.push(at.transform_point(vertices[i as usize]));
        }
    }
}

impl SceneMeshes {
    pub fn new(scene: &Scene) -> SceneMeshes {
        let mut parts = vec![];
        for (handle, collider) in scene.world.colliders.iter() {
            // Fixed colliders without a parent body carry their absolute pose.
            let parent = collider.parent();
            let body = parent.unwrap_or_else(RigidBodyHandle::invalid);
            let role = if handle == scene.object_collider || parent == Some(scene.object) {
                Role::Object
            } else if let Some(arm) = scene.arms.iter().position(|a| a.wrist == body) {
                Role::Tool { arm, part: 0 }
            } else if let Some((arm, f)) = scene
                .arms
                .iter()
                .enumerate()
                .find_map(|(i, a)| a.fingers.iter().position(|&f| f == body).map(|f| (i, f)))
            {
                Role::Tool { arm, part: 1 + f }
            } else if scene.distractors.contains(&body) {
                Role::Distractor
            } else {
                Role::Fixture
            };
            let local = match parent {
                Some(_) => collider.position_wrt_parent().copied().unwrap_or(Pose::IDENTITY),
                None => *collider.position(),
            };
            let mut corners = vec![];
            shape_corners(collider.shape(), &mut corners, &local);
            parts.push(Part { role, body, corners });
        }
        // The instrument itself has no collider above the jaw: draw its shaft and clevis so
        // the tool reads as a tool (along the wrist's -y, away from the tip).
        for (arm, psm) in scene.arms.iter().enumerate() {
            let mut corners = vec![];
            let shaft = Cylinder::new(0.3, 0.007);
            shape_corners(&shaft, &mut corners, &Pose::from_translation(Vec3::new(0.0, -0.3 - 0.004, 0.0)));
            let clevis = Capsule::new(Vec3::new(0.0, -0.004, 0.0), Vec3::new(0.0, 0.022, 0.0), 0.0045);
            shape_corners(&clevis, &mut corners, &Pose::IDENTITY);
            parts.push(Part { role: Role::Tool { arm, part: 0 }, body: psm.wrist, corners });
        }
        SceneMeshes { parts }
    }

    /// Triangles of the live scene (opaque) into `out`, as [`VERTEX_FLOATS`] floats per corner.
    pub fn live(&self, scene: &Scene, task: Task, out: &mut Vec<f32>) {
        for part in &self.parts {
            let pose = scene.world.bodies.get(part.body).map(|b| *b.position()).unwrap_or(Pose::IDENTITY);
            push(out, &part.corners, &pose, colour(part.role, task));
        }
    }

    /// A ghost: the tool(s) and the object posed at a demonstrated state, at `alpha`.
    pub fn ghost(&self, ghost: &Ghost, task: Task, alpha: f32, out: &mut Vec<f32>) {
        for part in &self.parts {
            let pose = match part.role {
                Role::Object => ghost.object,
                Role::Tool { arm, part: p } if arm < ghost.arms => ghost.tools[arm][p],
                _ => continue,
            };
            let mut c = colour(part.role, task);
            c[3] = alpha;
            push(out, &part.corners, &pose, c);
        }
    }
}

/// The goal as a translucent sphere with the success radius.
pub fn goal_sphere(goal: Vec3, out: &mut Vec<f32>) {
    let (v, idx) = Ball::new(DISTANCE_THRESHOLD).to_trimesh(12, 8);
    let corners: Vec<Vec3> = idx.iter().flat_map(|t| t.map(|i| v[i as usize])).collect();
    push(out, &corners, &Pose::from_translation(goal), [0.2, 0.85, 0.35, 0.45]);
}

fn push(out: &mut Vec<f32>, corners: &[Vec3], pose: &Pose, c: [f32; 4]) {
    out.reserve(corners.len() * VERTEX_FLOATS);
    for p in corners {
        let w = pose.transform_point(*p);
        out.extend_from_slice(&[w.x, w.y, w.z, c[0], c[1], c[2], c[3]]);
    }
}

/// The poses a demonstrated observation describes: each arm's wrist and fingers from its
/// position, PyBullet Euler angles and jaw; the object body from waypoint link 1's pose and
/// the link's offset in the body frame (`waypoint_link`).
pub fn ghost_from_observation(task: Task, obs: &[f32], waypoint_link: &Pose) -> Ghost {
    let arms = task.arms();
    let mut tools = [[Pose::IDENTITY; 3]; 2];
    for (i, tool) in tools.iter_mut().enumerate().take(arms) {
        let s = &obs[7 * i..7 * i + 7];
        let rot = quat_from_pybullet_euler([s[3], s[4], s[5]]);
        *tool = tool_poses(Vec3::new(s[0], s[1], s[2]), rot, [s[6] / 2.0; 2]);
    }
    let w = 7 * arms + 3 + 3 * arms;
    let link = Pose::from_parts(
        Vec3::new(obs[w], obs[w + 1], obs[w + 2]),
        quat_from_pybullet_euler([obs[w + 3], obs[w + 4], obs[w + 5]]),
    );
    Ghost { tools, arms, object: link * waypoint_link.inverse() }
}

/// An orbit camera around `target`: yaw about +z, pitch above the horizon, distance.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct OrbitCamera {
    pub target: Vec3,
    pub yaw: f32,
    pub pitch: f32,
    pub distance: f32,
}

impl OrbitCamera {
    /// Looking at the tray from the front-right, above, as SurRoL's default view.
    pub fn for_scene(scene: &Scene) -> OrbitCamera {
        let target = 0.5 * (scene.object_com() + scene.goal);
        OrbitCamera { target, yaw: -2.2, pitch: 0.6, distance: 1.0 }
    }

    pub fn eye(&self) -> Vec3 {
        let (sy, cy) = self.yaw.sin_cos();
        let (sp, cp) = self.pitch.sin_cos();
        self.target + self.distance * Vec3::new(cp * cy, cp * sy, sp)
    }

    /// Drag: radians of yaw and pitch; pitch stays between just above the table and the top.
    pub fn orbit(&mut self, d_yaw: f32, d_pitch: f32) {
        self.yaw += d_yaw;
        self.pitch = (self.pitch + d_pitch).clamp(0.05, 1.5);
    }

    /// Wheel: a factor on the distance, kept within sensible bounds.
    pub fn zoom(&mut self, factor: f32) {
        self.distance = (self.distance * factor).clamp(0.2, 6.0);
    }

    /// Column-major view-projection matrix for a viewport's aspect ratio (wgpu depth 0..1).
    pub fn view_projection(&self, aspect: f32) -> glam::Mat4 {
        let view = glam::camera::rh::view::look_at_mat4(self.eye(), self.target, Vec3::Z);
        let proj = glam::camera::rh::proj::directx::perspective(0.8, aspect.max(0.1), 0.02, 20.0);
        proj * view
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use acssil_core::env::{expert::Expert, Env};

    /// A ghost drawn from the live observation sits on the live tool and object.
    #[test]
    fn ghost_from_the_current_observation_matches_the_scene() {
        for task in Task::ALL {
            let mut env = Env::new(task);
            let mut obs = env.reset(3);
            let mut expert = Expert::new(&env).unwrap();
            for _ in 0..20 {
                obs = env.step(&expert.act(&obs)).unwrap().obs;
            }
            let scene = env.scene().unwrap();
            let g = ghost_from_observation(task, &obs.observation, &scene.waypoint_links[0]);
            let near = |a: Pose, b: Pose| {
                (a.translation - b.translation).length() < 1e-4 && a.rotation.angle_between(b.rotation) < 1e-3
            };
            assert!(near(g.object, scene.object_pose()), "{task}: object {:?} vs {:?}", g.object, scene.object_pose());
            for (i, arm) in scene.arms.iter().enumerate() {
                assert!(near(g.tools[i][0], arm.wrist_pose()), "{task}: arm {i} wrist");
            }
            let meshes = SceneMeshes::new(scene);
            assert!(
                meshes.parts.iter().any(|p| p.role == Role::Object && !p.corners.is_empty()),
                "{task}: object mesh"
            );
            assert!(meshes.parts.iter().all(|p| p.corners.len() % 3 == 0));
        }
    }

    #[test]
    fn the_camera_stays_above_the_table_and_within_range() {
        let mut c = OrbitCamera { target: Vec3::ZERO, yaw: 0.0, pitch: 0.5, distance: 1.0 };
        c.orbit(0.3, 10.0);
        assert!(c.pitch <= 1.5 && c.eye().z > 0.0);
        c.orbit(0.0, -10.0);
        assert!(c.pitch >= 0.05 && c.eye().z > 0.0);
        c.zoom(1e6);
        assert_eq!(c.distance, 6.0);
        let m = c.view_projection(16.0 / 9.0);
        let p = m.project_point3(c.target);
        assert!(p.x.abs() < 1e-5 && p.y.abs() < 1e-5 && (0.0..1.0).contains(&p.z), "the target is centred: {p:?}");
    }
}
