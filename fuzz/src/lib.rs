//! One harness per loader of a file users pass around: demo files (both views), policy files,
//! checkpoints, TOML configs, `--set` values, sweep grids, the playground's dropped file, SurRoL
//! recordings and start states.
//! Each takes any bytes and must end in a value or an error: a panic, an abort, an unbounded
//! allocation or a hang is a defect. libFuzzer drives them (`scripts/fuzz.sh`); `cargo test` replays the seeds
//! and every crash found (`tests/regressions.rs`).

use acssil_core::config::Config;
use acssil_core::env::Task;
use acssil_core::io::{demos as demo_file, policy as policy_file};
use acssil_core::learn::eval::evaluate;

/// The names of the harnesses, as the fuzz binaries and the seed folders are named.
pub const TARGETS: [&str; 9] =
    ["demos", "policy", "checkpoint", "config", "set", "grid", "web_drop", "record", "start"];

/// Runs harness `target` on `data`.
pub fn run(target: &str, data: &[u8]) {
    match target {
        "demos" => demos(data),
        "policy" => policy(data),
        "checkpoint" => checkpoint(data),
        "config" => config(data),
        "set" => set(data),
        "grid" => grid(data),
        "web_drop" => web_drop(data),
        "record" => record(data),
        "start" => start(data),
        other => panic!("no harness {other}"),
    }
}

/// A SurRoL recording, as `acssil fidelity` reads it; one that loads has its first episode
/// replayed from its start.
pub fn record(data: &[u8]) {
    if let Ok(mut rec) = acssil_core::io::record::from_bytes(data) {
        rec.episodes.truncate(1);
        let _ = acssil_core::fidelity::summarise(&rec, acssil_core::env::SCENE_VERSION);
    }
}

/// A start state, as `Env::reset_from` (and `acssil.surrol`'s `reset_to`) takes it, read from
/// the bytes as f32 values: the target index, the goal, each object's 7 and each arm's 5 values,
/// for every task; one the scene holds is stepped a few times.
pub fn start(data: &[u8]) {
    use acssil_core::env::{ArmStart, Env, ObjectPose, StartState};
    let values: Vec<f32> = data.chunks_exact(4).map(|c| f32::from_le_bytes([c[0], c[1], c[2], c[3]])).collect();
    for task in Task::ALL {
        let objects = StartState::object_count(task);
        let need = 4 + 7 * objects + 5 * task.arms();
        let Some(v) = values.get(..need) else { continue };
        let start = StartState {
            task,
            // An index past the objects, or a negative or fractional one, is a value to refuse.
            target: if v[0] >= 0.0 && v[0] < 16.0 { v[0] as usize } else { usize::MAX },
            goal: [v[1], v[2], v[3]],
            objects: v[4..4 + 7 * objects]
                .chunks_exact(7)
                .map(|c| ObjectPose::from_row(c.try_into().expect("chunks of 7")))
                .collect(),
            arms: v[4 + 7 * objects..need]
                .chunks_exact(5)
                .map(|c| ArmStart::from_row(c.try_into().expect("chunks of 5")))
                .collect(),
        };
        let mut env = Env::new(task);
        if env.reset_from(&start).is_ok() {
            for _ in 0..3 {
                let _ = env.step(&vec![1.0; task.act_dim()]);
            }
        }
    }
}

/// Both views of a demo file, as every task.
pub fn demos(data: &[u8]) {
    for task in Task::ALL {
        let _ = demo_file::load_state_demos(data, task);
        let _ = demo_file::load_demo_set(data, task);
    }
}

/// A policy file as every task; one that loads is evaluated for an episode, as `acssil eval`
/// does (finite weights can still overflow to a NaN action).
pub fn policy(data: &[u8]) {
    for task in Task::ALL {
        if let Ok(p) = policy_file::from_bytes(data, task) {
            let _ = evaluate(&p, 1, 0);
        }
    }
}

/// A checkpoint, as `acssil train --resume` reads it (with the shipped demos); one that loads
/// trains an episode, where a NaN once panicked.
pub fn checkpoint(data: &[u8]) {
    let loaded = acssil_trainer::checkpoint::from_bytes(data, |cfg| Ok(acssil_trainer::train::run_demos(cfg, None)?.1));
    if let Ok((mut trainer, _)) = loaded {
        let _ = trainer.train_episode(&|| 0.0);
    }
}

/// A config file's text, as `acssil train --config` reads it.
pub fn config(data: &[u8]) {
    let Ok(text) = std::str::from_utf8(data) else { return };
    if let Ok(cfg) = toml::from_str::<Config>(text) {
        let _ = cfg.check();
    }
}

/// One `--set KEY=VALUE`, applied to the defaults, then checked as a run's config is.
pub fn set(data: &[u8]) {
    let Ok(assignment) = std::str::from_utf8(data) else { return };
    if let Ok(cfg) = acssil_trainer::train::apply_set(&Config::default(), assignment) {
        let _ = cfg.check();
    }
}

/// A sweep grid's text, as `acssil sweep --grid` reads it.
pub fn grid(data: &[u8]) {
    let Ok(text) = std::str::from_utf8(data) else { return };
    let _ = acssil_trainer::sweep::Grid::parse(text, std::path::Path::new("fuzzed.toml"), None);
}

/// A file dropped on the playground: tried as a policy, then as demos (as index.html does);
/// what loads is played for a few steps, and demos are searched for neighbours.
pub fn web_drop(data: &[u8]) {
    let Ok(mut pg) = acssil_web::playground::Playground::new("needle-pick") else { panic!("needle-pick is a task") };
    if pg.load_policy_file(data, false).is_ok() {
        if pg.select("file").is_ok() {
            for _ in 0..3 {
                let _ = pg.step_state();
            }
        }
    } else if let Ok(n) = pg.load_demo_file(data) {
        if n > 0 && pg.start_demo(0).is_ok() {
            let _ = pg.step_state();
            let _ = pg.nearest();
        }
    }
}
