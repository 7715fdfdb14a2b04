//! Scene behaviour: sizes, action semantics, grasp, reward rule, determinism, robustness.

use acssil_core::env::expert::Expert;
use acssil_core::env::gripper::{JAW_CLOSED, JAW_OPEN, TIP_OFFSET};
use acssil_core::env::{compute_reward, is_success, pybullet_euler, Env, EnvError, GoalObs, Task, MAX_STEPS};
use glam::{Quat, Vec3};

fn run_expert(env: &mut Env, seed: u64) -> (Vec<GoalObs>, bool) {
    let mut obs = env.reset(seed);
    let mut expert = Expert::new(env).unwrap();
    let mut trace = vec![obs.clone()];
    let mut success = false;
    for _ in 0..MAX_STEPS {
        let step = env.step(&expert.act(&obs)).unwrap();
        success = step.success;
        obs = step.obs;
        trace.push(obs.clone());
    }
    (trace, success)
}

#[test]
fn sizes_match_surrol() {
    let dims: Vec<_> = Task::ALL.iter().map(|t| (t.obs_dim(), t.act_dim())).collect();
    assert_eq!(dims, [(19, 5), (19, 5), (19, 5), (35, 10)]);
    for task in Task::ALL {
        let obs = Env::new(task).reset(0);
        assert_eq!(obs.observation.len(), task.obs_dim());
        assert_eq!(task.observation_layout().len(), task.obs_dim());
    }
}

#[test]
fn task_names_round_trip_and_unknown_lists_valid_ones() {
    for task in Task::ALL {
        assert_eq!(task.name().parse::<Task>().unwrap(), task);
    }
    let err = "needle-poke".parse::<Task>().unwrap_err().to_string();
    for task in Task::ALL {
        assert!(err.contains(task.name()), "{err}");
    }
}

#[test]
fn bad_actions_are_errors_not_panics() {
    let mut env = Env::new(Task::NeedlePick);
    assert_eq!(env.step(&[0.0; 5]), Err(EnvError::NotReset));
    env.reset(1);
    assert!(matches!(env.step(&[0.0; 4]), Err(EnvError::ActionLength { expected: 5, got: 4, .. })));
    assert!(matches!(env.step(&[0.0; 10]), Err(EnvError::ActionLength { .. })));
    assert!(matches!(env.step(&[0.0, 0.0, f32::NAN, 0.0, 0.0]), Err(EnvError::ActionNotFinite { index: 2, .. })));
    assert!(matches!(env.step(&[f32::INFINITY, 0.0, 0.0, 0.0, 0.0]), Err(EnvError::ActionNotFinite { index: 0, .. })));
    // Rejected actions did not advance the episode.
    assert_eq!(env.t(), 0);
    for _ in 0..MAX_STEPS {
        env.step(&[0.0; 5]).unwrap();
    }
    assert_eq!(env.step(&[0.0; 5]), Err(EnvError::EpisodeOver(MAX_STEPS)));
}

#[test]
fn same_seed_same_episode_other_seed_other_episode() {
    for task in Task::ALL {
        let (a, _) = run_expert(&mut Env::new(task), 11);
        let (b, _) = run_expert(&mut Env::new(task), 11);
        let (c, _) = run_expert(&mut Env::new(task), 12);
        assert_eq!(a, b, "{task}");
        assert_ne!(a[0], c[0], "{task}");
    }
}

#[test]
fn reset_leaves_nothing_behind() {
    for task in Task::ALL {
        let mut used = Env::new(task);
        let (_, success) = run_expert(&mut used, 3);
        assert!(success, "{task}");
        // The grasp was held at the end of the episode; a reset must not carry it over.
        let after = used.reset(4);
        assert_eq!(after, Env::new(task).reset(4), "{task}");
        // Only NeedleRegrasp starts held (by PSM1, by construction).
        let expected = if task == Task::NeedleRegrasp { Some(0) } else { None };
        assert_eq!(used.scene().unwrap().held_by(), expected, "{task}: grasp state leaked");
        assert_eq!(used.t(), 0);
        let (x, _) = run_expert(&mut used, 5);
        let (y, _) = run_expert(&mut Env::new(task), 5);
        assert_eq!(x, y, "{task}: a used env must replay a fresh one");
    }
}

#[test]
fn reward_is_the_success_rule() {
    for task in Task::ALL {
        let mut env = Env::new(task);
        let mut obs = env.reset(21);
        let mut expert = Expert::new(&env).unwrap();
        let mut rewards = vec![];
        for _ in 0..MAX_STEPS {
            let s = env.step(&expert.act(&obs)).unwrap();
            assert_eq!(s.reward, compute_reward(&s.obs.achieved_goal, &s.obs.desired_goal, task));
            assert_eq!(s.success, s.reward == 0.0);
            rewards.push(s.reward);
            obs = s.obs;
        }
        assert!(rewards.contains(&-1.0) && rewards.contains(&0.0), "{task}: {rewards:?}");
    }
}

#[test]
fn success_thresholds_worked_numbers() {
    let g = [2.8, 0.215, 3.5405];
    // Euclidean 5 mm real = 0.025 sim.
    assert!(is_success(&[2.8 + 0.024, 0.215, 3.5405], &g, Task::NeedlePick));
    assert!(!is_success(&[2.8 + 0.0145, 0.215 + 0.0145, 3.5405 + 0.0145], &g, Task::NeedlePick));
    // PegTransfer: 0.025 in xy and 0.02 in z, separately. A block at rest sits 0.0175 low.
    assert!(is_success(&[2.8 + 0.017, 0.215 + 0.017, 3.523], &g, Task::PegTransfer));
    assert!(!is_success(&[2.8, 0.215, 3.5405 - 0.021], &g, Task::PegTransfer));
    assert!(!is_success(&[2.8 + 0.026, 0.215, 3.5405], &g, Task::PegTransfer));
    assert_eq!(compute_reward(&g, &g, Task::GauzeRetrieve), 0.0);
    assert_eq!(compute_reward(&[0.0; 3], &g, Task::GauzeRetrieve), -1.0);
}

#[test]
fn action_scaling_matches_surrol() {
    let mut env = Env::new(Task::NeedlePick);
    let o0 = env.reset(0).observation;
    assert_eq!(&o0[0..3], &[2.5, 0.25, 3.601]);
    assert!((o0[3] + core::f32::consts::FRAC_PI_2).abs() < 1e-5 && o0[4].abs() < 1e-5);
    assert!((o0[5] - core::f32::consts::FRAC_PI_2).abs() < 1e-5);
    assert_eq!(o0[6], 0.0, "jaw reads 0 before the first command, as in SurRoL");
    let o1 = env.step(&[1.0, 0.0, 0.0, 0.0, 0.5]).unwrap().obs.observation;
    assert!((o1[0] - o0[0] - 0.05).abs() < 1e-5, "1 unit = 0.05 sim");
    assert!((o1[6] - JAW_OPEN).abs() < 1e-5, "jaw opens within one step");
    let o2 = env.step(&[0.0, 0.0, 0.0, 1.0, 0.5]).unwrap().obs.observation;
    assert!((o2[5] - o1[5] - 30f32.to_radians()).abs() < 1e-5, "30° per yaw unit");
    let o3 = env.step(&[0.0, 0.0, 0.0, -0.5, 0.5]).unwrap().obs.observation;
    assert!((o3[5] - o2[5] + 15f32.to_radians()).abs() < 1e-5);
    let o4 = env.step(&[0.0, 0.0, 0.0, 0.0, -1.0]).unwrap().obs.observation;
    assert!((o4[6] - JAW_CLOSED).abs() < 1e-6, "closed on nothing within one step");
    // Clipped to [-1, 1] and to the workspace (x >= 2.5 - 0.02).
    let o5 = env.step(&[-7.0, 0.0, 0.0, 0.0, 0.5]).unwrap().obs.observation;
    assert!((o5[0] - (o4[0] - 0.05)).abs() < 1e-5);
    for _ in 0..5 {
        env.step(&[-1.0, 0.0, 0.0, 0.0, 0.5]).unwrap();
    }
    let o = env.scene().unwrap().observe().observation;
    assert!((o[0] - 2.48).abs() < 1e-5, "x clipped at 2.48, got {}", o[0]);
}

/// `Task::wrist_reach` is the scene's clamp: on every task and arm, a motion pushed past each
/// face of the box ends on that face, in the observation's psm<i>.x, .y, .z.
#[test]
fn wrist_reach_is_where_each_scene_stops_the_wrist() {
    for task in Task::ALL {
        for (arm, (lo, hi)) in task.wrist_reach().into_iter().enumerate() {
            for axis in 0..3 {
                for (sign, face) in [(-1.0f32, lo[axis]), (1.0, hi[axis])] {
                    let mut env = Env::new(task);
                    env.reset(3);
                    let mut action = vec![0.0; task.act_dim()];
                    action[5 * arm + axis] = sign;
                    // 0.05 a step: 20 steps (1.0) cross every box here (0.54 at the widest).
                    for _ in 0..20 {
                        env.step(&action).unwrap();
                    }
                    let o = env.scene().unwrap().observe().observation;
                    let at = o[7 * arm + axis];
                    assert!((at - face).abs() < 1e-5, "{task} arm {arm} axis {axis} {sign}: at {at}, face {face}");
                }
            }
        }
    }
}

#[test]
fn gauze_ignores_yaw_and_regrasp_uses_pitch() {
    let mut env = Env::new(Task::GauzeRetrieve);
    let o0 = env.reset(0).observation;
    let o1 = env.step(&[0.0, 0.0, 0.0, 1.0, 0.5]).unwrap().obs.observation;
    assert_eq!(o0[5], o1[5]);
    let mut env = Env::new(Task::NeedleRegrasp);
    let o0 = env.reset(0).observation;
    let o1 = env.step(&[0.0, 0.0, 0.0, 1.0, -0.5, 0.0, 0.0, 0.0, 1.0, 0.5]).unwrap().obs.observation;
    assert!((o1[4] - o0[4] - 15f32.to_radians()).abs() < 1e-4, "PSM1 pitch +15°");
    // PSM2 starts at the pitch -90° singularity, where PyBullet reports roll 0, yaw 4.7124.
    assert!((o0[11] + core::f32::consts::FRAC_PI_2).abs() < 1e-5);
    assert!((o0[12] - 4.712389).abs() < 1e-4, "singular yaw {}", o0[12]);
    assert!(
        (o1[11] - o0[11] - 15f32.to_radians()).abs() < 1e-4,
        "PSM2 pitch +15°: {:?} -> {:?}",
        &o0[7..14],
        &o1[7..14]
    );
    // PSM2's jaw opens on its first command; PSM1 keeps holding.
    assert!((o1[13] - JAW_OPEN).abs() < 1e-5);
    assert_eq!(env.scene().unwrap().held_by(), Some(0));
}

#[test]
fn pybullet_euler_regular_and_singular_branches() {
    let q = Quat::from_rotation_z(0.3) * Quat::from_rotation_y(0.2) * Quat::from_rotation_x(-0.1);
    let e = pybullet_euler(q);
    for (a, b) in e.iter().zip([-0.1, 0.2, 0.3]) {
        assert!((a - b).abs() < 1e-5, "{e:?}");
    }
    let singular = Quat::from_rotation_z(0.4) * Quat::from_rotation_y(-core::f32::consts::FRAC_PI_2);
    for q in [singular, -singular] {
        let e = pybullet_euler(q);
        assert_eq!(e[0], 0.0);
        assert!((e[1] + core::f32::consts::FRAC_PI_2).abs() < 1e-6);
        // The same reading whichever sign the quaternion has.
        assert_eq!(e, pybullet_euler(singular));
    }
}

#[test]
fn tool_geometry() {
    let env = {
        let mut e = Env::new(Task::NeedleRegrasp);
        e.reset(0);
        e
    };
    for arm in &env.scene().unwrap().arms {
        // Pitch mode: the shaft points along world +x whatever the pitch.
        let d = arm.tip() - arm.pos;
        assert!((d - Vec3::X * TIP_OFFSET).length() < 1e-5, "{d:?}");
    }
    let mut e = Env::new(Task::NeedlePick);
    e.reset(0);
    let arm = &e.scene().unwrap().arms[0];
    assert!((arm.tip() - arm.pos - Vec3::new(0.0, 0.0, -TIP_OFFSET)).length() < 1e-5);
}

#[test]
fn grasp_welds_on_two_finger_contact_and_releases_on_open() {
    let mut env = Env::new(Task::NeedlePick);
    let mut obs = env.reset(8);
    let mut expert = Expert::new(&env).unwrap();
    let mut welded_at = None;
    for t in 0..MAX_STEPS {
        let a = expert.act(&obs);
        obs = env.step(&a).unwrap().obs;
        let scene = env.scene().unwrap();
        if a[4] >= 0.0 {
            assert_eq!(scene.held_by(), None, "no weld while the jaw is open (t={t})");
        }
        if welded_at.is_none() && scene.held_by().is_some() {
            welded_at = Some(t);
            // The fingers stopped on the wire: the jaw reads neither open nor shut.
            let jaw = obs.observation[6];
            assert!(jaw > 0.05 && jaw < 0.4, "jaw on the needle {jaw}");
        }
    }
    let t = welded_at.expect("the expert's grasp welded");
    assert!(t > 10 && t < 40, "weld at step {t}");
    let lifted = obs.achieved_goal[2];
    assert!(lifted > 3.5, "carried up to {lifted}");
    // Opening releases the weld and the needle falls.
    let mut env3 = Env::new(Task::NeedlePick);
    let mut obs3 = env3.reset(8);
    let mut expert3 = Expert::new(&env3).unwrap();
    for _ in 0..45 {
        obs3 = env3.step(&expert3.act(&obs3)).unwrap().obs;
    }
    assert!(env3.scene().unwrap().held_by().is_some());
    let before = obs3.achieved_goal[2];
    let mut o = obs3.clone();
    for _ in 0..3 {
        o = env3.step(&[0.0, 0.0, 0.0, 0.0, 1.0]).unwrap().obs;
    }
    assert_eq!(env3.scene().unwrap().held_by(), None);
    assert!(o.achieved_goal[2] < before - 0.05, "released needle fell: {before} -> {}", o.achieved_goal[2]);
}

#[test]
fn closing_on_nothing_does_not_weld() {
    let mut env = Env::new(Task::PegTransfer);
    env.reset(2);
    for _ in 0..5 {
        env.step(&[0.0, 0.0, 0.0, 0.0, -1.0]).unwrap();
    }
    assert_eq!(env.scene().unwrap().held_by(), None);
}

#[test]
fn random_rollouts_stay_finite() {
    let mut rng = acssil_core::seed::Rng32::from_seed(99);
    for task in Task::ALL {
        let mut env = Env::new(task);
        for seed in 0..12 {
            env.reset(seed);
            for _ in 0..MAX_STEPS {
                let a: Vec<f32> = (0..task.act_dim()).map(|_| rng.uniform(-1.5, 1.5)).collect();
                let s = env.step(&a).unwrap();
                let all = s.obs.observation.iter().chain(&s.obs.achieved_goal).chain(&s.obs.desired_goal);
                assert!(all.into_iter().all(|v| v.is_finite()), "{task} seed {seed}");
            }
        }
    }
}

#[test]
fn initial_states_match_surrol_reference_ranges() {
    for seed in 0..20 {
        // NeedlePick: needle flat on the pad (midpoint z ≈ 3.41), goal z 3.576.
        let o = Env::new(Task::NeedlePick).reset(seed);
        assert!((o.achieved_goal[2] - 3.4106).abs() < 0.003, "{:?}", o.achieved_goal);
        assert!((o.desired_goal[2] - 3.576).abs() < 1e-6);
        assert!((o.observation[7] - 2.75).abs() < 0.12 && o.observation[8].abs() < 0.12);
        // GauzeRetrieve: gauze on the tray at z ≈ 3.3997, goal z 3.626.
        let o = Env::new(Task::GauzeRetrieve).reset(seed);
        assert!((o.achieved_goal[2] - 3.3997).abs() < 0.002, "{:?}", o.achieved_goal);
        assert!((o.desired_goal[2] - 3.626).abs() < 1e-6);
        // PegTransfer: block at rest 3.523 against a peg goal of 3.5405, on a +y peg.
        let o = Env::new(Task::PegTransfer).reset(seed);
        assert!((o.achieved_goal[2] - 3.523).abs() < 0.002, "{:?}", o.achieved_goal);
        assert!((o.desired_goal[2] - 3.5405).abs() < 1e-6 && o.desired_goal[1] > 0.0);
        assert!(o.achieved_goal[1] < 0.0, "the target starts on a -y peg");
        // NeedleRegrasp: goal around PSM2's workspace centre, needle held in PSM1's.
        let o = Env::new(Task::NeedleRegrasp).reset(seed);
        let g = Vec3::from_array(o.desired_goal);
        assert!((g - Vec3::new(2.875, -0.225, 3.651)).length() < 0.15);
        assert!(o.observation[14 + 1] > 0.1, "needle COM in PSM1's half: {:?}", o.observation);
    }
}

#[test]
fn pitch_is_clipped_at_minus_ninety() {
    let mut env = Env::new(Task::NeedleRegrasp);
    let o0 = env.reset(0).observation;
    let o1 = env.step(&[0.0, 0.0, 0.0, 0.0, -0.5, 0.0, 0.0, 0.0, -1.0, 0.5]).unwrap().obs.observation;
    assert_eq!(o0[11], o1[11], "PSM2 already at -90°");
}

/// A tool driven down onto the object at full speed, jaw opening and closing, never pushes it
/// through what it rests on, and once the tool rises the object is back on top of its support
/// (the plain tray's 1.8 mm plate once let the gauze fall through, and a learned policy found
/// that).
///
/// Known exception, left for a scene fix: the kinematic tool passes through the fixed peg
/// board (its workspace reaches 6 cm below the board top), so a finger that catches the block
/// from above drags it into the board, where it stays. Since scene version 4 closed the
/// block's hole, the fingers of this press catch a corner filler in 1 of the 40 PegTransfer
/// seeds (seed 11); with the open triangle they slipped into the corners.
#[test]
fn pressing_down_never_pushes_the_object_through_its_support() {
    const KNOWN: &[(Task, u64)] = &[(Task::PegTransfer, 11)];
    for task in [Task::NeedlePick, Task::GauzeRetrieve, Task::PegTransfer] {
        let mut env = Env::new(task);
        for seed in 0..40 {
            let mut obs = env.reset(seed);
            let rest = obs.observation[9];
            let mut lowest = rest;
            for t in 0..MAX_STEPS {
                // Over the object (object minus wrist is obs[10..13]) and straight down, then
                // for the last 10 steps straight up with the jaw open.
                let toward = |d: f32| (d / 0.05).clamp(-1.0, 1.0);
                let a = if t < 40 {
                    let jaw = if (t / 4) % 2 == 0 { 1.0 } else { -1.0 };
                    [toward(obs.observation[10]), toward(obs.observation[11]), -1.0, 0.0, jaw]
                } else {
                    [0.0, 0.0, 1.0, 0.0, 1.0]
                };
                obs = env.step(&a).unwrap().obs;
                lowest = lowest.min(obs.observation[9]);
            }
            let z = obs.observation[9];
            if KNOWN.contains(&(task, seed)) {
                // Still the defect it was: a scene fix makes this fail, and the case goes.
                assert!(z < rest - 0.05, "{task} seed {seed} no longer sinks: drop it from KNOWN");
                continue;
            }
            // Squeezed under a finger it may sink a little; falling passes 0.1 at once.
            assert!(lowest > rest - 0.1, "{task} seed {seed}: object down to z {lowest}, resting at {rest}");
            assert!(z > rest - 0.01, "{task} seed {seed}: left at z {z}, resting at {rest}");
        }
    }
}
