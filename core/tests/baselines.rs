//! The demo-guided baselines on the DDPG backbone (DDPGBC, CoL, DEX, AC-BC, AC-STD): worked
//! numbers for each new loss term, what each method may read of the demos, and that every
//! one of them trains deterministically.

mod common;
use common::*;

use acssil_core::config::{MatchSpace, Method};
use acssil_core::demos::{collect, DemoSet, LearnerDemos};
use acssil_core::env::{Task, GOAL_DIM, MAX_STEPS};
use acssil_core::learn::ddpg::Ddpg;
use acssil_core::learn::labels::TransitionDistances;
use acssil_core::learn::learner::Learner;
use acssil_core::learn::losses::{
    action_distance, critic_target_penalised, demo_actor_loss, q_filter, softmin_propagate,
};
use acssil_core::learn::norm::Normalizer;
use acssil_core::learn::trainer::Trainer;
use acssil_core::seed::Rng32;
use candle_core::{Device, Tensor};

fn demo_set(task: Task, episodes: usize) -> DemoSet {
    collect(task, episodes, 2, true, &mut |_, _| {}).unwrap()
}

#[test]
fn q_filter_keeps_rows_where_the_demo_action_is_valued_at_least_as_much() {
    let q_demo = t2(&[&[1.0], &[-2.0], &[3.0]]);
    let q_pi = t2(&[&[0.0], &[-1.0], &[3.0]]);
    assert_eq!(col(&q_filter(&q_demo, &q_pi).unwrap()), vec![1.0, 0.0, 1.0], "ties keep the BC term");
}

#[test]
fn demo_actor_loss_worked_numbers() {
    let q = t2(&[&[-2.0], &[-4.0]]);
    let pi = t2(&[&[0.5, 0.5], &[-0.5, 0.5]]);
    let demo = t2(&[&[0.5, -0.5], &[-0.5, 0.5]]);
    // d = [0.5, 0]; -mean Q = 3; mean π² = 0.25.
    // CoL (no filter): 3 + 0.25 + 5 * mean d = 3.25 + 1.25 = 4.5.
    let l = demo_actor_loss(&q, &pi, &demo, None, 5.0, 1.0, acssil_core::config::ActionDistance::SquaredMean).unwrap();
    assert!(close(l.total.to_scalar::<f32>().unwrap(), 4.5));
    assert!(close(l.ssil_distance.unwrap().to_scalar::<f32>().unwrap(), 0.25));
    // DDPGBC, the filter dropping row 0 (the only row with a distance): 3.25.
    let m = t2(&[&[0.0], &[1.0]]);
    let l =
        demo_actor_loss(&q, &pi, &demo, Some(&m), 5.0, 1.0, acssil_core::config::ActionDistance::SquaredMean).unwrap();
    assert!(close(l.total.to_scalar::<f32>().unwrap(), 3.25));
    assert!(close(l.q_mean.to_scalar::<f32>().unwrap(), -3.0));
}

#[test]
fn softmin_propagation_worked_numbers() {
    // 1-D keys 0, 1, 3, 10 with values 10, 20, 30, 40.
    let keys = [0.0, 1.0, 3.0, 10.0];
    let values = [10.0, 20.0, 30.0, 40.0];
    // Query 0, k = 2: d = 0, 1; w = e^0, e^-1 normalised (0.7311, 0.2689): 12.689.
    let a = softmin_propagate(&[0.0], &keys, &values, 1, 1, 2);
    assert!(close(a[0], 10.0 * 0.731_058_6 + 20.0 * 0.268_941_4), "{a:?}");
    // Query 2, k = 3: d = 2, 1, 1 (keys 0, 1, 3): (e^-1 (20 + 30) + e^-2 10) / (2 e^-1 + e^-2).
    let a = softmin_propagate(&[2.0], &keys, &values, 1, 1, 3);
    let (e1, e2) = ((-1.0f32).exp(), (-2.0f32).exp());
    assert!(close(a[0], (e1 * 50.0 + e2 * 10.0) / (2.0 * e1 + e2)), "{a:?}");
    // Distances are Euclidean over all dims (not squared): keys (3, 4) and (0, 0) from the
    // origin are 5 and 0 apart, weights e^0 and e^-5; two-dimensional values.
    let a = softmin_propagate(&[0.0, 0.0], &[3.0, 4.0, 0.0, 0.0], &[1.0, 1.0, -1.0, 0.0], 2, 2, 2);
    let w = (-5.0f32).exp() / (1.0 + (-5.0f32).exp());
    assert!(close(a[0], w - (1.0 - w)) && close(a[1], w), "{a:?}");
    // Far from every key the weights stay finite (the shift by the smallest distance).
    let a = softmin_propagate(&[1e4], &keys, &values, 1, 1, 2);
    assert!(close(a[0], (40.0 + 30.0 * (-7.0f32).exp()) / (1.0 + (-7.0f32).exp())), "{a:?}");
}

#[test]
fn penalised_critic_target_worked_numbers() {
    let r = t2(&[&[-1.0], &[0.0], &[-1.0]]);
    let q2 = t2(&[&[-10.0], &[5.0], &[-600.0]]);
    let penalty = t2(&[&[2.5], &[1.0], &[0.0]]);
    // DEX / AC-STD: the penalty outside the discount: -1 - 9.9 - 2.5 = -13.4; 0 + 4.95 - 1 =
    // 3.95 -> 0; -1 - 594 -> -500.
    let y = col(&critic_target_penalised(&r, &q2, &penalty, 0.99, 500.0).unwrap());
    assert!(close(y[0], -13.4) && y[1] == 0.0 && y[2] == -500.0, "{y:?}");
}

#[test]
fn transition_distance_is_zero_on_a_demo_transition_and_the_nearest_squared_mean_elsewhere() {
    let task = Task::NeedlePick;
    let demos = demo_set(task, 2).into_state_only();
    let (o, d) = (task.obs_dim(), task.obs_dim() + GOAL_DIM);
    let mut obs_norm = Normalizer::new(o);
    let mut goal_norm = Normalizer::new(GOAL_DIM);
    obs_norm.update(&demos.observation);
    goal_norm.update(&demos.desired_goal);
    let cfg = acssil_core::config::SsilConfig::default();
    let std = TransitionDistances::new(demos.clone(), &cfg, &obs_norm, &goal_norm);
    assert_eq!(std.matcher().len(), 2 * MAX_STEPS, "one key per demo transition");
    let (om, os) = obs_norm.stats_f32();
    let (gm, gs) = goal_norm.stats_f32();
    let norm = |x: &[f32], m: &[f32], s: &[f32]| {
        let mut out = vec![];
        acssil_core::learn::norm::normalize_into(x, m, s, &mut out);
        out
    };
    // Episode 1, t = 7: s = [o_7, g_7], s' = [o_8, g_7].
    let (s, s2) = {
        let g = norm(demos.desired_goal(1, 7), &gm, &gs);
        let mut s = norm(demos.observation(1, 7), &om, &os);
        s.extend_from_slice(&g);
        let mut s2 = norm(demos.observation(1, 8), &om, &os);
        s2.extend_from_slice(&g);
        (s, s2)
    };
    assert_eq!(std.distances(&s, &s2), vec![0.0]);
    // Moved by 0.5 in one observation coordinate: the nearest key's squared distance / (2o + 3),
    // against a brute-force search over the keys [o, g, o'].
    let mut moved = s.clone();
    moved[0] += 0.5;
    let mut query = moved[..o].to_vec();
    query.extend_from_slice(&moved[o..d]);
    query.extend_from_slice(&s2[..o]);
    let best = std.matcher().brute_force(&query, 1)[0].0 / (2 * o + GOAL_DIM) as f32;
    let got = std.distances(&moved, &s2)[0];
    assert!(close(got, best) && got > 0.0 && got <= 0.25 / (2 * o + 3) as f32 + 1e-6, "{got} vs {best}");
    // `ssil.match = "obs"` leaves the goal out of the key: a goal change costs nothing.
    let obs_cfg = acssil_core::config::SsilConfig { match_space: MatchSpace::Obs, ..cfg };
    let obs_only = TransitionDistances::new(demos, &obs_cfg, &obs_norm, &goal_norm);
    let (mut s_goal, mut s2_goal) = (s.clone(), s2.clone());
    s_goal[o] += 1.0;
    s2_goal[o] += 1.0;
    assert_eq!(obs_only.distances(&s_goal, &s2_goal), vec![0.0]);
    assert!(std.distances(&s_goal, &s2_goal)[0] > 0.0);
}

/// What each method may read: the action-based ones refuse a state-only file with a clear
/// error, the state-only ones are built from the view without actions.
#[test]
fn each_method_reads_only_what_its_guidance_allows() {
    let task = Task::NeedlePick;
    let set = demo_set(task, 2);
    let mut state_only = set.clone();
    state_only.action = None;
    for method in Method::ALL {
        let view = LearnerDemos::for_method(method, set.clone()).unwrap();
        match method.guidance() {
            acssil_core::config::Guidance::None => assert_eq!(view, LearnerDemos::None),
            acssil_core::config::Guidance::StateOnly => assert!(matches!(view, LearnerDemos::States(_)), "{method}"),
            acssil_core::config::Guidance::Actions => {
                assert!(matches!(view, LearnerDemos::Actions(_)), "{method}");
                let err = LearnerDemos::for_method(method, state_only.clone()).unwrap_err().to_string();
                assert!(err.contains(method.name()) && err.contains("state-only"), "{err}");
                let err =
                    Learner::new(&small_config(task, method), LearnerDemos::States(set.clone().into_state_only()))
                        .err()
                        .unwrap()
                        .to_string();
                assert!(err.contains("demonstrated actions"), "{err}");
            }
        }
        Learner::new(&small_config(task, method), view).unwrap();
        if method.uses_demos() {
            assert!(Learner::new(&small_config(task, method), LearnerDemos::None).is_err(), "{method} without demos");
        }
    }
    // A state-only method handed actions is refused: its label source takes `StateDemos` only.
    for method in [Method::AcStd, Method::Amp] {
        assert!(Learner::new(&small_config(task, method), LearnerDemos::Actions(set.clone())).is_err(), "{method}");
    }
}

/// Under `replay.demos = "inferred"` an action-based method takes the state-only view: its
/// demo buffer holds zeros, no demo batch (nor CoL's or AWAC's pre-training) is drawn before
/// the inverse-dynamics model writes its labels, and then its demo batches read those labels.
#[test]
fn inferred_action_methods_wait_for_their_labels() {
    use acssil_core::config::{DemoReplay, Guidance};
    let task = Task::NeedlePick;
    let set = demo_set(task, 2);
    let replay = acssil_core::learn::replay::Replay::from_demos(&set).unwrap();
    let recorded = set.action.clone().unwrap();
    for method in Method::ALL.into_iter().filter(|m| m.guidance() == Guidance::Actions) {
        let mut cfg = small_config(task, method);
        cfg.replay.demos = DemoReplay::Inferred;
        (cfg.guidance.col_pretrain_steps, cfg.awac.offline_steps) = (2, 2);
        let mut learner = Learner::new(&cfg, LearnerDemos::States(set.clone().into_state_only())).unwrap();
        let (held, written) = learner.inferred_demo_actions().unwrap();
        assert!(!written && held.len() == recorded.len() && held.iter().all(|&a| a == 0.0), "{method}");
        let mut rng = Rng32::from_seed(1);
        let err = match method {
            Method::Col | Method::Awac => learner.before_first_update(&mut rng, 0).map(|_| ()),
            _ => learner.update(&replay, &mut rng, 0, &|| 0.0).map(|_| ()),
        }
        .unwrap_err()
        .to_string();
        assert!(err.contains("has not labelled them yet"), "{method}: {err}");
        let labels: Vec<f32> = recorded.iter().map(|a| 0.5 * a).collect();
        assert!(learner
            .write_inferred_demo_actions(|buffer| {
                buffer.actions.copy_from_slice(&labels);
                Ok(())
            })
            .unwrap());
        assert_eq!(learner.inferred_demo_actions(), Some((labels.as_slice(), true)), "{method}");
        learner.before_first_update(&mut rng, 0).unwrap();
        learner.update(&replay, &mut rng, 0, &|| 0.0).unwrap();
        // Under "recorded" the file's actions are the buffer's, and nothing is inferred.
        let mut recorded_learner =
            Learner::new(&small_config(task, method), LearnerDemos::for_method(method, set.clone()).unwrap()).unwrap();
        assert_eq!(recorded_learner.inferred_demo_actions(), None);
        assert!(!recorded_learner.write_inferred_demo_actions(|_| Ok(())).unwrap(), "{method}");
    }
}

/// CoL's pre-training: behaviour cloning on demo batches brings the actor's actions at demo
/// states close to the demonstrated ones, and the actor target starts from the cloned actor.
#[test]
fn col_pretraining_clones_the_demo_actions() {
    let task = Task::NeedlePick;
    let set = demo_set(task, 3);
    let mut cfg = small_config(task, Method::Col);
    cfg.ddpg.hidden = 64;
    cfg.ddpg.batch_size = 64;
    cfg.guidance.col_pretrain_steps = 600;
    let mut learner = Ddpg::new(&cfg, LearnerDemos::for_method(Method::Col, set.clone()).unwrap()).unwrap();
    let gap = |learner: &Ddpg| {
        let (o, a) = (task.obs_dim(), task.act_dim());
        let (mut obs, mut goals) = (vec![], vec![]);
        for e in 0..3 {
            for t in 0..MAX_STEPS {
                let row = e * (MAX_STEPS + 1) + t;
                obs.extend_from_slice(&set.observation[row * o..(row + 1) * o]);
                goals.extend_from_slice(&set.desired_goal[row * 3..(row + 1) * 3]);
            }
        }
        let n = obs.len() / o;
        let x = Tensor::from_vec(learner.inputs(&obs, &goals), (n, o + GOAL_DIM), &Device::Cpu).unwrap();
        let pi = learner.actor.forward(&x).unwrap().tanh().unwrap();
        let demo = Tensor::from_vec(set.action.clone().unwrap(), (n, a), &Device::Cpu).unwrap();
        let d = action_distance(&pi, &demo, acssil_core::config::ActionDistance::SquaredMean).unwrap();
        d.mean_all().unwrap().to_scalar::<f32>().unwrap()
    };
    let before = gap(&learner);
    let last = learner.before_first_update(&mut Rng32::from_seed(5), 0).unwrap().expect("CoL pre-trains");
    let after = gap(&learner);
    assert!(after < 0.25 * before, "BC gap {before} -> {after} (last batch loss {last})");
    assert_eq!(learner.actor_target.to_vecs().unwrap(), learner.actor.to_vecs().unwrap(), "target copied");
    // Nothing to pre-train for the others.
    let mut ddpgbc =
        Ddpg::new(&small_config(task, Method::Ddpgbc), LearnerDemos::for_method(Method::Ddpgbc, set).unwrap()).unwrap();
    assert_eq!(ddpgbc.before_first_update(&mut Rng32::from_seed(5), 0).unwrap(), None);
}

/// Every new method, on either backbone, trains: finite losses, a label distance that is
/// measured (DDPG backbone), and the same numbers from the same seed.
#[test]
fn every_baseline_trains_deterministically() {
    let task = Task::NeedlePick;
    let set = demo_set(task, 2);
    for method in [Method::Ddpgbc, Method::Col, Method::Dex, Method::AcBc, Method::AcStd, Method::Awac, Method::Amp] {
        let run = || {
            let mut cfg = small_config(task, method);
            cfg.train.seed_episodes = 2;
            cfg.train.updates_per_episode = 3;
            cfg.guidance.col_pretrain_steps = 5;
            cfg.awac.offline_steps = 5;
            cfg.amp.disc_steps = 2;
            let mut t = Trainer::new(&cfg, LearnerDemos::for_method(method, set.clone()).unwrap()).unwrap();
            t.store_demo_transitions(&set).unwrap();
            let mut out = vec![];
            for _ in 0..4 {
                out.push(t.train_episode(&|| 0.0).unwrap().update);
            }
            (out, t.learner.actor_vecs().unwrap())
        };
        let (stats, actor) = run();
        let last = stats.last().unwrap().expect("updates after the seed episodes");
        assert!(last.critic_loss.is_finite() && last.actor_loss.is_finite(), "{method}: {last:?}");
        if method.backbone() == acssil_core::config::Backbone::Ddpg {
            assert!(last.ssil_distance > 0.0, "{method} measures its label distance: {last:?}");
        }
        assert_eq!((stats, actor), run(), "{method}: same seed, same numbers");
    }
}
