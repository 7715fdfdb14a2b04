//! Demo collection and the demo file: determinism, the state-only view, and refusals.

use acssil_core::demos::{collect, DemoSet, STATES_PER_EPISODE};
use acssil_core::env::{is_success, Task, MAX_STEPS};
use acssil_core::io::demos::{load_demo_set, load_state_demos, to_bytes, DemoFileError};
use acssil_core::io::{write_f32_tensors, TensorError};

fn small(task: Task, with_actions: bool) -> DemoSet {
    collect(task, 3, 5, with_actions, &mut |_, _| {}).unwrap()
}

#[test]
fn collected_episodes_succeed_at_their_final_step() {
    for task in Task::ALL {
        let set = small(task, true);
        assert_eq!(set.episodes, 3);
        assert!(set.attempts >= 3);
        assert_eq!(set.observation.len(), 3 * STATES_PER_EPISODE * task.obs_dim());
        assert_eq!(set.action.as_ref().unwrap().len(), 3 * MAX_STEPS * task.act_dim());
        let demos = set.into_state_only();
        for e in 0..3 {
            let last = (e * STATES_PER_EPISODE + MAX_STEPS) * 3;
            let ag: [f32; 3] = demos.achieved_goal[last..last + 3].try_into().unwrap();
            let dg: [f32; 3] = demos.desired_goal(e, MAX_STEPS).try_into().unwrap();
            assert!(is_success(&ag, &dg, task), "{task} episode {e}");
            assert_eq!(demos.observation(e, 0).len(), task.obs_dim());
        }
    }
}

#[test]
fn same_seed_same_bytes_other_seed_other_bytes() {
    let a = to_bytes(&small(Task::PegTransfer, true)).unwrap();
    let b = to_bytes(&small(Task::PegTransfer, true)).unwrap();
    assert_eq!(a, b);
    let c = to_bytes(&collect(Task::PegTransfer, 3, 6, true, &mut |_, _| {}).unwrap()).unwrap();
    assert_ne!(a, c);
}

#[test]
fn round_trip_and_state_only_files() {
    let set = small(Task::NeedlePick, true);
    let bytes = to_bytes(&set).unwrap();
    assert_eq!(load_demo_set(&bytes, Task::NeedlePick).unwrap(), set);
    let states = load_state_demos(&bytes, Task::NeedlePick).unwrap();
    assert_eq!(states, set.clone().into_state_only());
    let state_only = small(Task::NeedlePick, false);
    let bytes = to_bytes(&state_only).unwrap();
    let st = safetensors::SafeTensors::deserialize(&bytes).unwrap();
    assert!(st.tensor("action").is_err(), "a state-only file carries no actions");
    let loaded = load_demo_set(&bytes, Task::NeedlePick).unwrap();
    assert_eq!(loaded.action, None);
    assert_eq!(loaded.into_state_only(), states);
}

#[test]
fn metadata_names_format_task_layout_seed_and_scene() {
    let bytes = to_bytes(&small(Task::GauzeRetrieve, true)).unwrap();
    let (_, meta) = safetensors::SafeTensors::read_metadata(&bytes).unwrap();
    let md = meta.metadata().clone().unwrap();
    assert_eq!(md["format"], "acssil-demos");
    assert_eq!(md["format_version"], "1");
    assert_eq!(md["task"], "gauze-retrieve");
    assert_eq!(md["seed"], "5");
    assert_eq!(md["scene_version"], acssil_core::env::SCENE_VERSION.to_string());
    assert!(md["observation_layout"].starts_with("psm1.x,psm1.y,psm1.z,psm1.roll"));
    assert_eq!(md["observation_layout"].split(',').count(), 19);
}

fn rebuilt(
    set: &DemoSet,
    edit: impl Fn(&mut Vec<(String, Vec<usize>, Vec<f32>)>, &mut Vec<(String, String)>),
) -> Vec<u8> {
    let bytes = to_bytes(set).unwrap();
    let st = safetensors::SafeTensors::deserialize(&bytes).unwrap();
    let (_, meta) = safetensors::SafeTensors::read_metadata(&bytes).unwrap();
    let mut tensors: Vec<(String, Vec<usize>, Vec<f32>)> = st
        .tensors()
        .into_iter()
        .map(|(n, v)| {
            let vals = v.data().chunks_exact(4).map(|c| f32::from_le_bytes(c.try_into().unwrap())).collect();
            (n, v.shape().to_vec(), vals)
        })
        .collect();
    tensors.sort_by(|a, b| a.0.cmp(&b.0));
    let mut md: Vec<(String, String)> = meta.metadata().clone().unwrap().into_iter().collect();
    md.sort();
    edit(&mut tensors, &mut md);
    let t: Vec<(&str, Vec<usize>, &[f32])> =
        tensors.iter().map(|(n, s, v)| (n.as_str(), s.clone(), v.as_slice())).collect();
    let m: Vec<(&str, String)> = md.iter().map(|(k, v)| (k.as_str(), v.clone())).collect();
    write_f32_tensors(&t, &m).unwrap()
}

#[test]
fn refuses_other_tasks_shapes_nans_and_foreign_files() {
    let set = small(Task::NeedlePick, true);
    let good = to_bytes(&set).unwrap();
    let err = load_state_demos(&good, Task::PegTransfer).unwrap_err();
    assert!(matches!(err, DemoFileError::WrongTask { .. }));
    assert!(err.to_string().contains("needle-pick") && err.to_string().contains("peg-transfer"));

    let nan = rebuilt(&set, |t, _| {
        let obs = t.iter_mut().find(|x| x.0 == "observation").unwrap();
        obs.2[17] = f32::NAN;
    });
    assert!(matches!(
        load_state_demos(&nan, Task::NeedlePick),
        Err(DemoFileError::Tensor(TensorError::NotFinite { index: 17, .. }))
    ));

    let short = rebuilt(&set, |t, _| {
        let obs = t.iter_mut().find(|x| x.0 == "observation").unwrap();
        obs.1 = vec![3, 51, 18];
        obs.2.truncate(3 * 51 * 18);
    });
    let err = load_state_demos(&short, Task::NeedlePick).unwrap_err();
    assert!(err.to_string().contains("[3, 51, 19]"), "{err}");

    let bad_actions = rebuilt(&set, |t, _| {
        let a = t.iter_mut().find(|x| x.0 == "action").unwrap();
        a.1 = vec![3, 50, 10];
        a.2.resize(3 * 50 * 10, 0.0);
    });
    assert!(load_demo_set(&bad_actions, Task::NeedlePick).is_err());
    // The state-only loader never reads the action tensor.
    assert!(load_state_demos(&bad_actions, Task::NeedlePick).is_ok());

    let foreign = rebuilt(&set, |_, m| m.retain(|(k, _)| k != "format"));
    let err = load_state_demos(&foreign, Task::NeedlePick).unwrap_err();
    assert!(matches!(err, DemoFileError::ForeignFormat { found: None }));
    assert_eq!(
        err.to_string(),
        "not an acssil demo file: its metadata has no 'format' entry (an acssil file says \"acssil-demos\")"
    );
    // A demo file given as a policy says what it is, in words (no `Some("acssil-demos")`).
    let as_policy = acssil_core::io::policy::from_bytes(&good, Task::NeedlePick).unwrap_err().to_string();
    assert_eq!(
        as_policy,
        "not an acssil policy file: it is a demo file (format \"acssil-demos\"), expected \"acssil-policy\""
    );
    let future =
        rebuilt(&set, |_, m| m.iter_mut().filter(|(k, _)| k == "format_version").for_each(|(_, v)| *v = "9".into()));
    assert!(matches!(load_state_demos(&future, Task::NeedlePick), Err(DemoFileError::Version { .. })));
    let old_scene =
        rebuilt(&set, |_, m| m.iter_mut().filter(|(k, _)| k == "scene_version").for_each(|(_, v)| *v = "0".into()));
    assert!(matches!(load_state_demos(&old_scene, Task::NeedlePick), Err(DemoFileError::SceneVersion { .. })));

    assert!(matches!(load_state_demos(b"not a file", Task::NeedlePick), Err(DemoFileError::NotSafetensors(_))));
    assert!(matches!(
        load_state_demos(&good[..good.len() / 2], Task::NeedlePick),
        Err(DemoFileError::NotSafetensors(_))
    ));
    assert!(matches!(load_state_demos(&[], Task::NeedlePick), Err(DemoFileError::NotSafetensors(_))));
}

/// Playback: the expert from each kept episode's env seed replays that demo exactly.
#[test]
fn episode_seeds_replay_the_kept_demos_bit_for_bit() {
    use acssil_core::env::{expert::Expert, Env};
    let task = Task::PegTransfer;
    let set = collect(task, 3, 11, false, &mut |_, _| {}).unwrap();
    let seeds = acssil_core::demos::episode_seeds(task, 3, 11).unwrap();
    let o = task.obs_dim();
    for (e, &s) in seeds.iter().enumerate() {
        let mut env = Env::new(task);
        let mut obs = env.reset(s);
        let mut expert = Expert::new(&env).unwrap();
        for t in 0..=50 {
            let row = (e * 51 + t) * o;
            assert_eq!(obs.observation[..], set.observation[row..row + o], "episode {e} step {t}");
            if t < 50 {
                obs = env.step(&expert.act(&obs)).unwrap().obs;
            }
        }
    }
}
