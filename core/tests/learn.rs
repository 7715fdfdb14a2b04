//! The learner's maths with worked numbers, the SSIL labels against a by-hand computation,
//! and a probe problem that DDPG must solve.

mod common;
use common::*;

use acssil_core::config::{ActionDistance, Config, MatchSpace, Method, PenaltyPlacement, SsilMemory};
use acssil_core::demos::{collect, LearnerDemos};
use acssil_core::env::{Task, MAX_STEPS};
use acssil_core::learn::ddpg::Ddpg;
use acssil_core::learn::knn::{KnnBackend, Matcher};
use acssil_core::learn::labels::SsilLabels;
use acssil_core::learn::losses::{
    action_distance, actor_loss, critic_target, critic_target_penalised, softmin_propagate,
};
use acssil_core::learn::replay::Replay;
use acssil_core::seed::Rng32;
use candle_core::{Device, Tensor};

#[test]
fn action_distances_worked_numbers() {
    let a = t2(&[&[1.0, 0.0], &[0.5, 0.5]]);
    let b = t2(&[&[0.0, 0.0], &[0.5, -0.5]]);
    // ||(1, 0)||² / 2 = 0.5; ||(0, 1)||² / 2 = 0.5. Euclidean: 1 and 1.
    assert_eq!(col(&action_distance(&a, &b, ActionDistance::SquaredMean).unwrap()), vec![0.5, 0.5]);
    let e = col(&action_distance(&a, &b, ActionDistance::Euclidean).unwrap());
    assert!((e[0] - 1.0).abs() < 1e-5 && (e[1] - 1.0).abs() < 1e-5);
}

#[test]
fn critic_target_worked_numbers() {
    let r = t2(&[&[-1.0], &[0.0], &[-1.0]]);
    let q2 = t2(&[&[-10.0], &[5.0], &[-600.0]]);
    // Base AC: y = clamp(r + 0.99 q', -100, 0): -10.9, 0 (clamped from 4.95), -100.
    let y = col(&critic_target(&r, &q2, None, 0.99, 5.0, 100.0, ActionDistance::SquaredMean).unwrap());
    assert!((y[0] + 10.9).abs() < 1e-5 && y[1] == 0.0 && y[2] == -100.0, "{y:?}");
    // AC-SSIL: the penalty α d(a', a_SSIL(s')) sits inside the discount, clip 500.
    let a2 = t2(&[&[1.0, 0.0], &[0.0, 0.0], &[0.0, 0.0]]);
    let labels = t2(&[&[0.0, 0.0], &[0.0, 0.0], &[0.0, 0.0]]);
    let y = col(&critic_target(&r, &q2, Some((&a2, &labels)), 0.99, 5.0, 500.0, ActionDistance::SquaredMean).unwrap());
    // Row 0: -1 + 0.99 (-10 - 5 * 0.5) = -13.375; row 2: -1 + 0.99 * -600 = -595 -> -500.
    assert!((y[0] + 13.375).abs() < 1e-4 && y[1] == 0.0 && y[2] == -500.0, "{y:?}");
}

#[test]
fn actor_loss_worked_numbers() {
    let q = t2(&[&[-2.0], &[-4.0]]);
    let pi = t2(&[&[0.5, 0.5], &[-0.5, 0.5]]);
    // -mean Q = 3; mean π² = 0.25.
    let base = actor_loss(&q, &pi, None, 1.0, 5.0, ActionDistance::SquaredMean).unwrap();
    assert!((base.total.to_scalar::<f32>().unwrap() - 3.25).abs() < 1e-6);
    assert!(base.ssil_distance.is_none());
    let labels = t2(&[&[0.5, -0.5], &[-0.5, 0.5]]);
    // d = [1 / 2, 0] -> mean 0.25; α d = 1.25.
    let l = actor_loss(&q, &pi, Some(&labels), 1.0, 5.0, ActionDistance::SquaredMean).unwrap();
    assert!((l.ssil_distance.unwrap().to_scalar::<f32>().unwrap() - 0.25).abs() < 1e-6);
    assert!((l.total.to_scalar::<f32>().unwrap() - 4.5).abs() < 1e-6);
    assert!((l.q_mean.to_scalar::<f32>().unwrap() + 3.0).abs() < 1e-6);
}

#[test]
fn pseudo_labels_are_the_mean_target_action_at_the_nearest_demo_states() {
    let task = Task::NeedlePick;
    let demos = collect(task, 4, 2, false, &mut |_, _| {}).unwrap().into_state_only();
    let learner = Ddpg::new(&small_config(task, Method::AcSsil), LearnerDemos::States(demos)).unwrap();
    let matcher = learner.matcher().unwrap();
    assert_eq!(matcher.len(), 4 * 51);
    let mut rng = Rng32::from_seed(1);
    let queries: Vec<f32> = (0..3 * 22).map(|_| rng.normal()).collect();
    // A second batch that repeats a query of the first and adds one near it: the batches
    // share neighbours, which the one forward over distinct demo states must keep apart.
    let mut second: Vec<f32> = queries[22..44].to_vec();
    second.extend(queries[..22].iter().map(|v| v + 0.01));
    let (sets, _) = learner.pseudo_labels(&[&queries, &second], &|| 0.0).unwrap();
    assert_eq!(sets.len(), 2);
    let first = sets[0].to_vec2::<f32>().unwrap();
    let repeated = sets[1].to_vec2::<f32>().unwrap();
    assert_eq!(repeated[0], first[1], "the same query gets the same label in either batch");
    let all_queries: Vec<f32> = queries.iter().chain(&second).copied().collect();
    let labels: Vec<Vec<f32>> = first.into_iter().chain(repeated).collect();
    for (i, q) in all_queries.chunks_exact(22).enumerate() {
        // By hand: the 5 nearest keys by brute force, the target actor at each, their mean.
        let mut mean = vec![0.0f32; 5];
        for (_, j) in matcher.brute_force(q, 5) {
            let x = Tensor::from_slice(matcher.key(j), (1, 22), &Device::Cpu).unwrap();
            let a = learner.actor_target.forward(&x).unwrap().tanh().unwrap().to_vec2::<f32>().unwrap();
            for (m, v) in mean.iter_mut().zip(&a[0]) {
                *m += v / 5.0;
            }
        }
        for (a, b) in labels[i].iter().zip(&mean) {
            assert!((a - b).abs() < 1e-5, "row {i}: {:?} vs {mean:?}", labels[i]);
        }
    }
}

/// The two readings of eq. 7 on a 4-state demo batch with K = 2 (`ssil.memory`).
#[test]
fn the_two_readings_of_eq_7_worked_numbers() {
    // Keys (0, 0), (1, 0), (0, 2), (3, 3); the target actor's actions there (1, 0), (0, 1),
    // (-1, 0), (0, -1); the query (0.4, 0).
    let keys = [0.0, 0.0, 1.0, 0.0, 0.0, 2.0, 3.0, 3.0];
    let values = [1.0, 0.0, 0.0, 1.0, -1.0, 0.0, 0.0, -1.0];
    let query = [0.4, 0.0];
    // Which neighbours: (0, 0) at 0.4 and (1, 0) at 0.6 (the others at 2.04 and 4.31), by
    // every search the demos memory may use.
    for backend in [KnnBackend::KdTree, KnnBackend::BruteForce, KnnBackend::Gemm, KnnBackend::Auto] {
        let nn = Matcher::new(keys.to_vec(), 2, backend).nearest_batch(&query, 2);
        assert_eq!(nn[0].iter().map(|p| p.1).collect::<Vec<_>>(), [0, 1], "{backend:?}");
    }
    // demos: the plain mean, (0.5, 0.5). batch: softmin of the distances 0.4, 0.6, weights
    // e^-0.4 / (e^-0.4 + e^-0.6) = 0.549834 and 0.450166, so the label is (0.549834, 0.450166).
    let batch = softmin_propagate(&query, &keys, &values, 2, 2, 2);
    assert!(close(batch[0], 0.549_834) && close(batch[1], 0.450_166), "{batch:?}");
    // The penalty's placement, r = -1, Q' = -10, d(a', a_SSIL(s')) = 0.5, α = 5, γ = 0.99:
    // discounted -1 + 0.99 (-10 - 2.5) = -13.375; undiscounted -1 + 0.99 (-10) - 2.5 = -13.4.
    let (r, q2) = (t2(&[&[-1.0]]), t2(&[&[-10.0]]));
    let (a2, label) = (t2(&[&[1.0, 0.0]]), t2(&[&[0.0, 0.0]]));
    let inside = critic_target(&r, &q2, Some((&a2, &label)), 0.99, 5.0, 500.0, ActionDistance::SquaredMean).unwrap();
    let penalty = (action_distance(&a2, &label, ActionDistance::SquaredMean).unwrap() * 5.0).unwrap();
    let outside = critic_target_penalised(&r, &q2, &penalty, 0.99, 500.0).unwrap();
    assert!(close(col(&inside)[0], -13.375) && close(col(&outside)[0], -13.4), "{inside} {outside}");
}

/// `ssil.memory = "batch"`: each label is the softmin over the K nearest of the iteration's
/// demo minibatch (next states for the critic's), of the target actor's actions there.
#[test]
fn batch_memory_labels_are_the_softmin_over_the_demo_minibatch_by_hand() {
    let task = Task::NeedlePick;
    let demos = collect(task, 4, 2, false, &mut |_, _| {}).unwrap().into_state_only();
    let mut cfg = small_config(task, Method::AcSsil);
    cfg.ssil.memory = SsilMemory::Batch;
    let learner = Ddpg::new(&cfg, LearnerDemos::States(demos.clone())).unwrap();
    assert!(learner.matcher().is_none(), "the batch memory keeps no index over every demo state");
    let labels = SsilLabels::new(demos.clone(), &cfg.ssil, &learner.obs_norm, &learner.goal_norm);
    let demo = labels.demo_batch(16, 0.8, &mut Rng32::from_seed(5)).unwrap();
    assert_eq!(demo.obs.len(), 16 * 19);
    let demo_state = |row: &[f32]| (0..4).any(|e| (0..=MAX_STEPS).any(|t| demos.observation(e, t) == row));
    assert!(demo.obs.chunks_exact(19).chain(demo.obs_next.chunks_exact(19)).all(demo_state));
    let mut rng = Rng32::from_seed(6);
    let (s, s2): (Vec<f32>, Vec<f32>) =
        ((0..3 * 22).map(|_| rng.normal()).collect(), (0..3 * 22).map(|_| rng.normal()).collect());
    let inputs = |o: &[f32], g: &[f32]| learner.inputs(o, g);
    let (l, l2) =
        labels.batch_labels(&learner.actor_target, &demo, &inputs, (Some(&s), Some(&s2)), &Device::Cpu).unwrap();
    let (l, l2) = (l.unwrap(), l2.unwrap());
    // One side alone (Actor-SSIL's): the same labels, and no next-state labels computed.
    let (alone, none) =
        labels.batch_labels(&learner.actor_target, &demo, &inputs, (Some(&s), None), &Device::Cpu).unwrap();
    assert!(none.is_none());
    assert_eq!(alone.unwrap().to_vec2::<f32>().unwrap(), l.to_vec2::<f32>().unwrap());
    let (keys, keys_next) = (learner.inputs(&demo.obs, &demo.goal), learner.inputs(&demo.obs_next, &demo.goal));
    for (queries, keys, got) in [(&s, &keys, l), (&s2, &keys_next, l2)] {
        let got = got.to_vec2::<f32>().unwrap();
        for (i, q) in queries.chunks_exact(22).enumerate() {
            let mut d: Vec<(f32, &[f32])> = keys
                .chunks_exact(22)
                .map(|k| (k.iter().zip(q).map(|(a, b)| (a - b) * (a - b)).sum::<f32>().sqrt(), k))
                .collect();
            d.sort_by(|a, b| a.0.total_cmp(&b.0));
            let z: f32 = d[..5].iter().map(|p| (-p.0).exp()).sum();
            let mut want = [0.0f32; 5];
            for (dist, key) in &d[..5] {
                let x = Tensor::from_slice(key, (1, 22), &Device::Cpu).unwrap();
                let a = learner.actor_target.forward(&x).unwrap().tanh().unwrap().to_vec2::<f32>().unwrap();
                for (w, v) in want.iter_mut().zip(&a[0]) {
                    *w += (-dist).exp() / z * v;
                }
            }
            for (a, b) in got[i].iter().zip(&want) {
                assert!((a - b).abs() < 1e-5, "row {i}: {:?} vs {want:?}", got[i]);
            }
        }
    }
}

/// Both settings reach the updates (AC-SSIL's critic reads the penalty, Actor-SSIL's does
/// not), and a config names them; `batch` refuses obs-only keys.
#[test]
fn the_readings_are_settings_that_change_the_updates() {
    let train = |method: Method, memory: SsilMemory, penalty: PenaltyPlacement| {
        let demos = collect(Task::NeedlePick, 2, 2, false, &mut |_, _| {}).unwrap().into_state_only();
        let mut cfg = small_config(Task::NeedlePick, method);
        (cfg.ssil.memory, cfg.ssil.penalty) = (memory, penalty);
        cfg.train.seed_episodes = 2;
        cfg.train.updates_per_episode = 3;
        let mut t = acssil_core::learn::trainer::Trainer::new(&cfg, LearnerDemos::States(demos)).unwrap();
        for _ in 0..4 {
            t.train_episode(&|| 0.0).unwrap();
        }
        t.learner.actor_vecs().unwrap()
    };
    use PenaltyPlacement::{Discounted, Undiscounted};
    let today = train(Method::AcSsil, SsilMemory::Demos, Discounted);
    assert_eq!(today, train(Method::AcSsil, SsilMemory::Demos, Discounted), "the same seed, the same run");
    assert_ne!(today, train(Method::AcSsil, SsilMemory::Demos, Undiscounted));
    assert_ne!(today, train(Method::AcSsil, SsilMemory::Batch, Discounted));
    let actor_only = train(Method::ActorSsil, SsilMemory::Batch, Discounted);
    assert_eq!(actor_only, train(Method::ActorSsil, SsilMemory::Batch, Undiscounted), "no critic term, no placement");
    assert_ne!(actor_only, train(Method::ActorSsil, SsilMemory::Demos, Discounted));

    let cfg: Config = serde_json::from_str(r#"{"ssil": {"memory": "batch", "penalty": "undiscounted"}}"#).unwrap();
    assert_eq!((cfg.ssil.memory, cfg.ssil.penalty), (SsilMemory::Batch, Undiscounted));
    assert_eq!(Config::default().ssil.memory, SsilMemory::Demos, "today's reading stays the default");
    assert!(serde_json::from_str::<Config>(r#"{"ssil": {"memory": "minibatch"}}"#).is_err());
    let mut cfg = Config::default();
    (cfg.ssil.memory, cfg.ssil.match_space) = (SsilMemory::Batch, MatchSpace::Obs);
    assert!(cfg.check().unwrap_err().contains("needs ssil.memory = \"demos\""));
}

#[test]
fn methods_that_need_demos_refuse_to_start_without_them() {
    assert!(Ddpg::new(&small_config(Task::NeedlePick, Method::AcSsil), LearnerDemos::None).is_err());
    assert!(Ddpg::new(&small_config(Task::NeedlePick, Method::BaseAc), LearnerDemos::None).is_ok());
    let demos = collect(Task::GauzeRetrieve, 1, 2, false, &mut |_, _| {}).unwrap().into_state_only();
    let err = Ddpg::new(&small_config(Task::NeedlePick, Method::ActorSsil), LearnerDemos::States(demos)).err().unwrap();
    assert!(err.to_string().contains("gauze-retrieve"), "{err}");
}

/// A probe: from replayed transitions where the goal is reached exactly when the action's
/// first component is positive, DDPG must learn a critic that prefers such actions and an
/// actor that takes them.
#[test]
fn ddpg_solves_a_probe_problem() {
    let task = Task::GauzeRetrieve;
    let mut cfg = small_config(task, Method::BaseAc);
    cfg.ddpg.hidden = 64;
    cfg.ddpg.batch_size = 64;
    cfg.ddpg.action_l2 = 0.0;
    cfg.replay.her_future_p = 0.0;
    let mut learner = Ddpg::new(&cfg, LearnerDemos::None).unwrap();
    let mut replay = Replay::new(task, 100_000);
    let mut rng = Rng32::from_seed(11);
    probe_episodes(&mut rng, &mut |ep, rng| {
        learner.update_normalizers(ep, rng);
        replay.store(ep, rng);
    });
    let mut sample_rng = Rng32::from_seed(12);
    for _ in 0..400 {
        learner.update(&replay, &mut sample_rng, 0, &|| 0.0).unwrap();
    }
    let pushes = probe_pushes(&learner.policy(0).unwrap(), &mut rng);
    assert!(pushes >= 45, "the actor learned to push right in {pushes}/50 states");
}

#[test]
fn same_seed_same_updates() {
    let run = || {
        let demos = collect(Task::NeedlePick, 2, 2, false, &mut |_, _| {}).unwrap().into_state_only();
        let mut cfg = small_config(Task::NeedlePick, Method::AcSsil);
        cfg.train.seed_episodes = 2;
        cfg.train.updates_per_episode = 3;
        let mut t = acssil_core::learn::trainer::Trainer::new(&cfg, LearnerDemos::States(demos)).unwrap();
        let mut out = vec![];
        for _ in 0..4 {
            out.push(format!("{:?}", t.train_episode(&|| 0.0).unwrap().update));
        }
        (out, t.learner.actor_vecs().unwrap())
    };
    assert_eq!(run(), run());
}

/// `replay.demos = "recorded"` stores each demo episode with its actions, and moves
/// the normalisers of a method that has not seen the demo states; a state-only file is refused.
#[test]
fn demo_transitions_enter_the_replay_with_their_actions() {
    let set = collect(Task::NeedlePick, 3, 2, true, &mut |_, _| {}).unwrap();
    let mut cfg = small_config(Task::NeedlePick, Method::BaseAc);
    cfg.replay.demos = acssil_core::config::DemoReplay::Recorded;
    let mut t = acssil_core::learn::trainer::Trainer::new(&cfg, LearnerDemos::None).unwrap();
    let before = t.learner.normalizers().0.stats_f32();
    t.store_demo_transitions(&set).unwrap();
    assert_eq!(t.replay.size, 3);
    let (o, a) = (Task::NeedlePick.obs_dim(), Task::NeedlePick.act_dim());
    assert_eq!(t.replay.actions, set.action.clone().unwrap());
    // Episode 1, step 7: obs row 1 * 51 + 7 of both layouts.
    let row = 51 + 7;
    assert_eq!(t.replay.obs[row * o..(row + 1) * o], set.observation[row * o..(row + 1) * o]);
    assert_eq!(t.replay.g[(50 + 7) * 3..(50 + 8) * 3], set.desired_goal[row * 3..(row + 1) * 3]);
    assert_ne!(t.learner.normalizers().0.stats_f32(), before, "base-ac's normaliser saw the demo states");
    assert_eq!(t.replay.actions.len(), 3 * MAX_STEPS * a);

    let mut state_only = set.clone();
    state_only.action = None;
    let err = t.store_demo_transitions(&state_only).err().unwrap();
    assert!(err.to_string().contains("state-only"), "{err}");
}

/// `replay.keep_demos`: once the buffer is full, agent episodes replace agent episodes only,
/// so every demo transition is still there; without it the same run loses demo episodes.
#[test]
fn kept_demos_survive_a_full_buffer() {
    let set = collect(Task::NeedlePick, 3, 2, true, &mut |_, _| {}).unwrap();
    let run = |keep: bool| {
        let mut cfg = small_config(Task::NeedlePick, Method::BaseAc);
        cfg.replay.capacity = 5 * MAX_STEPS; // 3 demo episodes + 2 agent slots
        cfg.replay.keep_demos = keep;
        cfg.train.seed_episodes = 12;
        let mut t = acssil_core::learn::trainer::Trainer::new(&cfg, LearnerDemos::None).unwrap();
        t.store_demo_transitions(&set).unwrap();
        for _ in 0..12 {
            t.train_episode(&|| 0.0).unwrap();
        }
        assert_eq!((t.replay.size, t.replay.stored), (5, 15));
        let a = Task::NeedlePick.act_dim();
        let demo_actions = &set.action.as_ref().unwrap()[..];
        (0..3)
            .filter(|&e| {
                t.replay.actions[e * MAX_STEPS * a..(e + 1) * MAX_STEPS * a]
                    == demo_actions[e * MAX_STEPS * a..(e + 1) * MAX_STEPS * a]
            })
            .count()
    };
    assert_eq!(run(true), 3, "every demo episode kept");
    assert!(run(false) < 3, "DEX's rule replaces demo episodes too");

    let mut cfg = small_config(Task::NeedlePick, Method::BaseAc);
    cfg.replay.capacity = 3 * MAX_STEPS;
    cfg.replay.keep_demos = true;
    let mut t = acssil_core::learn::trainer::Trainer::new(&cfg, LearnerDemos::None).unwrap();
    let err = t.store_demo_transitions(&set).err().unwrap();
    assert!(err.to_string().contains("raise replay.capacity"), "{err}");
}

/// Every search finds the same neighbours on every task's demo keys, in the normalised space
/// the learner keys them in, ties included: a copy of some demo states puts two keys at
/// distance 0 from a query, and the nearer index wins, as brute force orders them.
#[test]
fn every_search_finds_the_same_neighbours_on_every_tasks_keys() {
    use acssil_core::learn::knn::demo_keys;
    for task in Task::ALL {
        let demos = collect(task, 12, 3, false, &mut |_, _| {}).unwrap().into_state_only();
        let stats = |rows: Vec<&[f32]>| {
            let (n, d) = (rows.len() as f32, rows[0].len());
            let mean: Vec<f32> = (0..d).map(|i| rows.iter().map(|r| r[i]).sum::<f32>() / n).collect();
            let std = (0..d)
                .map(|i| (rows.iter().map(|r| (r[i] - mean[i]).powi(2)).sum::<f32>() / n).sqrt().max(1e-2))
                .collect::<Vec<f32>>();
            (mean, std)
        };
        let states = || (0..12).flat_map(|e| (0..=MAX_STEPS).map(move |t| (e, t)));
        let (om, os) = stats(states().map(|(e, t)| demos.observation(e, t)).collect());
        let (gm, gs) = stats(states().map(|(e, t)| demos.desired_goal(e, t)).collect());
        for space in [MatchSpace::ObsGoal, MatchSpace::Obs] {
            let (mut keys, dim) = demo_keys(&demos, (&om, &os), (&gm, &gs), space);
            let copied: Vec<f32> = keys[40 * dim..60 * dim].to_vec();
            keys.extend(copied);
            let mut rng = Rng32::from_seed(task as u64);
            let mut queries = vec![];
            for i in 0..60 {
                let key = &keys[(i * 11 % 600) * dim..][..dim];
                let noise = [0.0, 0.01, 0.3][i % 3];
                queries.extend(key.iter().map(|v| v + noise * rng.normal()));
            }
            queries.extend((0..10 * dim).map(|_| 3.0 * rng.normal()));
            let matchers = [KnnBackend::BruteForce, KnnBackend::Gemm, KnnBackend::KdTree, KnnBackend::Auto]
                .map(|backend| (backend, Matcher::new(keys.clone(), dim, backend)));
            let ids = |v: &[(f32, usize)]| v.iter().map(|p| p.1).collect::<Vec<_>>();
            for (qi, q) in queries.chunks_exact(dim).enumerate() {
                let want = matchers[0].1.brute_force(q, 5);
                for (backend, m) in &matchers {
                    let batch = &m.nearest_batch(q, 5)[0];
                    assert_eq!(ids(batch), ids(&want), "{task:?} {space:?} query {qi}, {backend:?} batched");
                    assert_eq!(ids(&m.nearest(q, 5)), ids(&want), "{task:?} {space:?} query {qi}, {backend:?} single");
                }
            }
        }
    }
}
