//! Scripted waypoint experts, modelled on SurRoL's `get_oracle_action` (reference §2).
//!
//! Each task keeps an ordered list of waypoints computed from the settled scene at reset.
//! Every call steers towards the first unfinished waypoint: the position error in action
//! units (1 unit = 0.05 sim), L∞-saturated to 1, times the task gain; the rotation error
//! clipped as SurRoL does. A waypoint is done when every arm is within `tol` (sim units) and
//! the rotation within `tol_rot`; the call that sees this still returns its (small) action,
//! so each waypoint lasts at least one step, which is how "close the jaw" gets its step.

use std::collections::VecDeque;

use glam::Vec3;

use super::gripper::{ACTION_SCALE, TIP_OFFSET};
use super::needle_pick::needle_link;
use super::{wrap_angle, Env, GoalObs, Task, SCALING};

const DEG: f32 = core::f32::consts::PI / 180.0;
const OPEN: f32 = 0.5;
const CLOSE: f32 = -0.5;

/// Where an arm should go.
#[derive(Clone, Copy, Debug)]
enum Target {
    /// A fixed wrist position.
    At(Vec3),
    /// Move the wrist by the gap between the achieved and desired goal, fixed when the
    /// waypoint begins (the object is welded, so this places it on the goal).
    AchievedToGoal,
}

#[derive(Clone, Copy, Debug)]
struct ArmGoal {
    target: Target,
    /// Yaw or pitch target; None keeps the current angle.
    angle: Option<f32>,
    jaw: f32,
}

#[derive(Clone, Debug)]
struct Waypoint(Vec<ArmGoal>);

/// How NeedleRegrasp's expert hands the needle over: PSM2 closes on the wire `lead_steps`
/// env steps before PSM1 opens (0: in the same step), and then either PSM1 first backs off
/// along its shaft until its jaws clear the wire (`back_off`), or both arms move apart at once
/// as SurRoL's expert does (reference §2.2, step 5).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct HandOver {
    pub lead_steps: usize,
    pub back_off: bool,
}

impl HandOver {
    /// SurRoL's expert: PSM2 closes one step before PSM1 opens, then both move apart.
    pub const SURROL: HandOver = HandOver { lead_steps: 1, back_off: false };
}

/// A scripted expert for one episode; build it right after `Env::reset`.
#[derive(Clone, Debug)]
pub struct Expert {
    task: Task,
    waypoints: VecDeque<Waypoint>,
    gain: f32,
    tol: f32,
    tol_rot: f32,
    default_action: Vec<f32>,
}

impl Expert {
    /// The expert for the env's current episode. Returns None before the first reset.
    pub fn new(env: &Env) -> Option<Expert> {
        Self::with_hand_over(env, HandOver::SURROL)
    }

    /// The expert with a chosen NeedleRegrasp hand-over (the other tasks ignore it).
    pub fn with_hand_over(env: &Env, hand_over: HandOver) -> Option<Expert> {
        let scene = env.scene()?;
        let task = env.task();
        let o = |i: usize| scene.link_pose(&scene.waypoint_links[i]);
        let arm0 = &scene.arms[0];
        let goal = scene.goal;
        let s = SCALING;
        let wp = |pos: Vec3, angle: Option<f32>, jaw: f32| ArmGoal { target: Target::At(pos), angle, jaw };
        let (waypoints, gain, tol, tol_rot, default_action) = match task {
            Task::NeedlePick => {
                let link = o(0);
                let p = link.translation;
                let yaw = nearest_half_turn(yaw_of(link.rotation), arm0.angle);
                let above = p + Vec3::Z * (-0.0007 + 0.0102 + 0.005) * s;
                let grasp = p + Vec3::Z * (-0.0007 + 0.0102) * s;
                let carry = goal + Vec3::Z * TIP_OFFSET;
                let w = vec![
                    vec![wp(above, Some(yaw), OPEN)],
                    vec![wp(grasp, Some(yaw), OPEN)],
                    vec![wp(grasp, Some(yaw), CLOSE)],
                    vec![wp(carry, Some(yaw), CLOSE)],
                ];
                (w, 0.4, 1e-4 * s, 1e-2, vec![0.0, 0.0, 0.0, 0.0, CLOSE])
            }
            Task::GauzeRetrieve => {
                let p = o(0).translation;
                let above = p + Vec3::Z * (-0.0007 + 0.0102 + 0.005) * s;
                let grasp = p + Vec3::Z * (-0.0007 + 0.0102) * s;
                let carry = goal + Vec3::Z * TIP_OFFSET;
                let w = vec![
                    vec![wp(above, None, OPEN)],
                    vec![wp(grasp, None, OPEN)],
                    vec![wp(grasp, None, CLOSE)],
                    vec![wp(above, None, CLOSE)],
                    vec![wp(carry, None, CLOSE)],
                ];
                (w, 0.6, 1e-4 * s, f32::INFINITY, vec![0.0, 0.0, 0.0, 0.0, CLOSE])
            }
            Task::PegTransfer => {
                let link = o(0);
                let p = link.translation;
                let yaw = nearest_half_turn(yaw_of(link.rotation), arm0.angle);
                let lift_z = p.z + 0.045 * s;
                let above = Vec3::new(p.x, p.y, lift_z);
                let grasp = p + Vec3::Z * (0.003 + 0.0102) * s;
                let offset = p - scene.start_anchor;
                let over_goal = Vec3::new(goal.x + offset.x, goal.y + offset.y, lift_z);
                let w = vec![
                    vec![wp(above, Some(yaw), OPEN)],
                    vec![wp(grasp, Some(yaw), OPEN)],
                    vec![wp(grasp, Some(yaw), CLOSE)],
                    vec![wp(above, Some(yaw), CLOSE)],
                    vec![wp(over_goal, Some(yaw), CLOSE)],
                    vec![wp(over_goal, Some(yaw), OPEN)],
                ];
                (w, 0.7, 2e-3 * s, 2.0 * DEG, vec![0.0; 5])
            }
            Task::NeedleRegrasp => {
                // o1: the held link 5; PSM2 takes the needle at link 4, d apart. Targets are
                // tip positions; the shaft points along +x in pitch mode.
                let o1 = scene.link_pose(&needle_link(5)).translation;
                let d = (needle_link(5).translation - needle_link(4).translation).length();
                let eef = |tip: Vec3| tip - Vec3::X * TIP_OFFSET;
                let at = |x: f32, y: f32| eef(Vec3::new(x, y, o1.z));
                let pitch = Some(-30.0 * DEG);
                let (c, op) = (-0.8, 0.8);
                let a = |pos: Vec3, jaw: f32| wp(pos, pitch, jaw);
                let h = d / 2.0;
                let psm1_at = at(o1.x, h);
                let psm2_at = at(o1.x + 0.002 * s, -h);
                let mut w = vec![
                    // Both to the middle, the needle straddling y = 0.
                    vec![a(at(o1.x + 0.002 * s, h), c), a(at(o1.x - 0.002 * s, -h), op)],
                    // PSM2 slides its open jaws over the wire.
                    vec![a(psm1_at, c), a(psm2_at, op)],
                ];
                // PSM2 closes (each waypoint here lasts one step), then PSM1 lets go.
                w.extend((0..hand_over.lead_steps).map(|_| vec![a(psm1_at, c), a(psm2_at, c)]));
                w.push(vec![a(psm1_at, op), a(psm2_at, c)]);
                let place = ArmGoal { target: Target::AchievedToGoal, angle: pitch, jaw: c };
                if hand_over.back_off {
                    // PSM1 backs off along its shaft until its jaws clear the wire, then
                    // PSM2 places link 4 on the goal.
                    let away = at(o1.x - 0.006 * s, h);
                    w.push(vec![a(away, op), a(psm2_at, c)]);
                    w.push(vec![a(away, op), place]);
                } else {
                    // SurRoL's: both move apart at once, then PSM2 places link 4 on the goal.
                    let away = at(o1.x - 0.005 * s, h + 0.01 * s);
                    w.push(vec![a(away, op), a(at(o1.x + 0.005 * s, -h), c)]);
                    w.push(vec![a(away, op), place]);
                }
                (w, 0.5, 1e-4 * s, f32::INFINITY, vec![0.0, 0.0, 0.0, 0.0, op, 0.0, 0.0, 0.0, 0.0, c])
            }
        };
        Some(Expert {
            task,
            waypoints: waypoints.into_iter().map(Waypoint).collect(),
            gain,
            tol,
            tol_rot,
            default_action,
        })
    }

    /// Waypoints not yet reached.
    pub fn remaining(&self) -> usize {
        self.waypoints.len()
    }

    /// The expert's action for `obs`.
    pub fn act(&mut self, obs: &GoalObs) -> Vec<f32> {
        let task = self.task;
        let Some(wp) = self.waypoints.front_mut() else {
            return self.default_action.clone();
        };
        let mut action = Vec::with_capacity(task.act_dim());
        let mut done = true;
        for (i, goal) in wp.0.iter_mut().enumerate() {
            let state = &obs.observation[7 * i..7 * i + 7];
            let eef = Vec3::new(state[0], state[1], state[2]);
            if let Target::AchievedToGoal = goal.target {
                let gap = Vec3::from_array(obs.desired_goal) - Vec3::from_array(obs.achieved_goal);
                goal.target = Target::At(eef + gap);
            }
            let Target::At(target) = goal.target else { unreachable!("resolved above") };
            let mut dp = (target - eef) / ACTION_SCALE;
            let max = dp.abs().max_element();
            if max > 1.0 {
                dp /= max;
            }
            dp *= self.gain;
            // Position tolerance on the remaining distance (SurRoL: ‖Δp‖·0.01/k in metres).
            if (target - eef).length() >= self.tol {
                done = false;
            }
            let rot = match (task, goal.angle) {
                (_, None) => 0.0,
                (Task::NeedleRegrasp, Some(p)) => ((p - state[4]) / (15.0 * DEG)).clamp(-1.0, 1.0),
                (_, Some(yaw)) => wrap_angle(yaw - state[5]).clamp(-0.4, 0.4),
            };
            if rot.abs() >= self.tol_rot {
                done = false;
            }
            action.extend_from_slice(&[dp.x, dp.y, dp.z, rot, goal.jaw]);
        }
        if done {
            self.waypoints.pop_front();
        }
        action
    }
}

/// Yaw of a rotation (its PyBullet Euler yaw).
fn yaw_of(q: glam::Quat) -> f32 {
    super::pybullet_euler(q)[2]
}

/// `yaw` or `yaw + π`, whichever is closer to `current`: the jaws are symmetric.
fn nearest_half_turn(yaw: f32, current: f32) -> f32 {
    let a = wrap_angle(yaw);
    let b = wrap_angle(yaw + core::f32::consts::PI);
    if wrap_angle(a - current).abs() <= wrap_angle(b - current).abs() {
        a
    } else {
        b
    }
}
