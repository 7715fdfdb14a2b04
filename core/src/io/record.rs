//! A SurRoL recording (`scripts/fidelity/record_surrol.py`): E episodes of one task and one kind
//! of action sequence, each with its start and what SurRoL did. Tensors (all f32; indices are
//! small integers stored exactly): `seed` [E], `objects` [E, N, 7] (position, then rotation x,
//! y, z, w of each dynamic object's URDF frame, in build order), `target` [E], `goal` [E, 3],
//! `arms` [E, arms, 5] (wrist x, y, z, the driven angle, jaw), `actions` [E, 50, A], `obs`
//! [E, 51, O], `achieved` and `desired` [E, 51, 3], `held` [E, 51] (the arm SurRoL's weld ties
//! the object to, or -1) and `success` [E, 51] (0 or 1). Metadata: format, format_version,
//! task, kind, episodes, and where it came from (SurRoL's commit, pybullet's version, the
//! command).

use std::collections::HashMap;

use super::{check_header, open, read_f32, HeaderProblem, TensorError};
use crate::env::{ArmStart, ObjectPose, StartState, Task, GOAL_DIM, MAX_STEPS};

pub const FORMAT: &str = "acssil-surrol-record";
pub const FORMAT_VERSION: u32 = 1;
/// More episodes than any recording needs, so a corrupt count cannot exhaust memory.
const MAX_EPISODES: usize = 100_000;

/// Why a recording was refused.
#[derive(Debug, thiserror::Error, PartialEq)]
pub enum RecordFileError {
    #[error("not a safetensors file: {0}")]
    NotSafetensors(String),
    #[error("not a SurRoL recording: {}", super::foreign_format(FORMAT, found.as_deref()))]
    ForeignFormat { found: Option<String> },
    #[error("recording format version {found} is not supported (this build reads version {FORMAT_VERSION})")]
    Version { found: String },
    #[error("metadata '{key}' is missing or invalid: {detail}")]
    Metadata { key: &'static str, detail: String },
    #[error("episode {episode}: {detail}")]
    Episode { episode: usize, detail: String },
    #[error(transparent)]
    Tensor(#[from] TensorError),
}

/// One recorded episode.
#[derive(Clone, Debug, PartialEq)]
pub struct RecordedEpisode {
    /// The `np.random.seed` SurRoL's reset drew the start from.
    pub seed: u64,
    pub start: StartState,
    /// The 50 actions, each of the task's size.
    pub actions: Vec<Vec<f32>>,
    /// The observation after reset and after each step (51).
    pub obs: Vec<Vec<f32>>,
    /// The arm holding the object after reset and after each step, None when no weld.
    pub held: Vec<Option<usize>>,
    /// Success after reset and after each step.
    pub success: Vec<bool>,
}

/// A whole recording.
#[derive(Clone, Debug, PartialEq)]
pub struct Recording {
    pub task: Task,
    pub kind: String,
    pub episodes: Vec<RecordedEpisode>,
    pub metadata: HashMap<String, String>,
}

/// Reads a recording of any task (its metadata names it).
pub fn from_bytes(bytes: &[u8]) -> Result<Recording, RecordFileError> {
    let (st, md) = open(bytes).map_err(RecordFileError::NotSafetensors)?;
    let found = md.get("format").cloned();
    if found.as_deref() != Some(FORMAT) {
        return Err(RecordFileError::ForeignFormat { found });
    }
    let raw_task = md.get("task").cloned().unwrap_or_default();
    let task: Task = raw_task
        .parse()
        .map_err(|_| RecordFileError::Metadata { key: "task", detail: format!("{raw_task:?} is not a task") })?;
    check_header(&md, FORMAT, FORMAT_VERSION, task).map_err(|p| match p {
        HeaderProblem::Format(found) => RecordFileError::ForeignFormat { found },
        HeaderProblem::Version(found) => RecordFileError::Version { found },
        HeaderProblem::Task(found) => RecordFileError::Metadata { key: "task", detail: found },
    })?;
    let kind = md
        .get("kind")
        .cloned()
        .filter(|k| !k.is_empty())
        .ok_or(RecordFileError::Metadata { key: "kind", detail: "missing".into() })?;
    let raw = md.get("episodes").cloned().unwrap_or_default();
    let e: usize = raw
        .parse()
        .ok()
        .filter(|&e| (1..=MAX_EPISODES).contains(&e))
        .ok_or(RecordFileError::Metadata { key: "episodes", detail: format!("{raw:?} is not 1..{MAX_EPISODES}") })?;
    let (arms, o, a) = (task.arms(), task.obs_dim(), task.act_dim());
    let n = StartState::object_count(task);
    let s = MAX_STEPS + 1;
    let seed = read_f32(&st, "seed", &[e])?;
    let objects = read_f32(&st, "objects", &[e, n, 7])?;
    let target = read_f32(&st, "target", &[e])?;
    let goal = read_f32(&st, "goal", &[e, GOAL_DIM])?;
    let arm = read_f32(&st, "arms", &[e, arms, 5])?;
    let actions = read_f32(&st, "actions", &[e, MAX_STEPS, a])?;
    let obs = read_f32(&st, "obs", &[e, s, o])?;
    let held = read_f32(&st, "held", &[e, s])?;
    let success = read_f32(&st, "success", &[e, s])?;
    let index = |episode: usize, what: &str, v: f32, below: usize| -> Result<usize, RecordFileError> {
        if v.fract() == 0.0 && v >= 0.0 && (v as usize) < below {
            Ok(v as usize)
        } else {
            Err(RecordFileError::Episode { episode, detail: format!("{what} {v} is not an index below {below}") })
        }
    };
    let mut episodes = Vec::with_capacity(e);
    for i in 0..e {
        let sd = seed[i];
        if sd.fract() != 0.0 || !(0.0..=u32::MAX as f32).contains(&sd) {
            return Err(RecordFileError::Episode { episode: i, detail: format!("seed {sd} is not a whole number") });
        }
        let start = StartState {
            task,
            objects: objects[i * n * 7..(i + 1) * n * 7]
                .chunks_exact(7)
                .map(|c| ObjectPose::from_row(c.try_into().expect("chunks of 7")))
                .collect(),
            target: index(i, "target", target[i], n)?,
            goal: [goal[i * 3], goal[i * 3 + 1], goal[i * 3 + 2]],
            arms: arm[i * arms * 5..(i + 1) * arms * 5]
                .chunks_exact(5)
                .map(|c| ArmStart::from_row(c.try_into().expect("chunks of 5")))
                .collect(),
        };
        let held = held[i * s..(i + 1) * s]
            .iter()
            .map(|&h| if h < 0.0 { Ok(None) } else { index(i, "held", h, arms).map(Some) })
            .collect::<Result<_, _>>()?;
        let success = success[i * s..(i + 1) * s]
            .iter()
            .map(|&v| match v {
                0.0 => Ok(false),
                1.0 => Ok(true),
                _ => Err(RecordFileError::Episode { episode: i, detail: format!("success {v} is not 0 or 1") }),
            })
            .collect::<Result<_, _>>()?;
        episodes.push(RecordedEpisode {
            seed: sd as u64,
            start,
            actions: actions[i * MAX_STEPS * a..(i + 1) * MAX_STEPS * a].chunks_exact(a).map(<[f32]>::to_vec).collect(),
            obs: obs[i * s * o..(i + 1) * s * o].chunks_exact(o).map(<[f32]>::to_vec).collect(),
            held,
            success,
        });
    }
    Ok(Recording { task, kind, episodes, metadata: md })
}
