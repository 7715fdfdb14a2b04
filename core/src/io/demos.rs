//! The demo file: safetensors with `observation` [E, 51, O], `achieved_goal` [E, 51, 3],
//! `desired_goal` [E, 51, 3] and, unless state-only, `action` [E, 50, A]; metadata names the
//! format and version, the task, the observation layout, the seed and the scene version.

use safetensors::SafeTensors;

use super::{check_header, open, read_f32, write_f32_tensors, HeaderProblem, TensorError};
use crate::demos::{DemoSet, StateDemos, STATES_PER_EPISODE};
use crate::env::{Task, MAX_STEPS, SCENE_VERSION};

pub const FORMAT: &str = "acssil-demos";
pub const FORMAT_VERSION: u32 = 1;

/// Why a demo file was refused.
#[derive(Debug, thiserror::Error, PartialEq)]
pub enum DemoFileError {
    #[error("not a safetensors file: {0}")]
    NotSafetensors(String),
    #[error("not an acssil demo file: {}", super::foreign_format(FORMAT, found.as_deref()))]
    ForeignFormat { found: Option<String> },
    #[error("demo format version {found} is not supported (this build reads version {FORMAT_VERSION})")]
    Version { found: String },
    #[error("metadata '{key}' is missing or invalid: {detail}")]
    Metadata { key: &'static str, detail: String },
    #[error("this demo file is for task {found}, expected {expected}")]
    WrongTask { expected: Task, found: String },
    #[error("the demos were made with scene version {found}, this build has scene version {SCENE_VERSION}; regenerate them with `acssil demos`")]
    SceneVersion { found: String },
    #[error(transparent)]
    Tensor(#[from] TensorError),
    #[error("could not write: {0}")]
    Write(String),
}

/// Encodes a demo set. The same set always gives the same bytes.
pub fn to_bytes(set: &DemoSet) -> Result<Vec<u8>, DemoFileError> {
    let (e, s, o, a) = (set.episodes, STATES_PER_EPISODE, set.task.obs_dim(), set.task.act_dim());
    let mut tensors: Vec<(&str, Vec<usize>, &[f32])> = vec![
        ("observation", vec![e, s, o], &set.observation),
        ("achieved_goal", vec![e, s, 3], &set.achieved_goal),
        ("desired_goal", vec![e, s, 3], &set.desired_goal),
    ];
    if let Some(action) = &set.action {
        tensors.push(("action", vec![e, MAX_STEPS, a], action));
    }
    let metadata = [
        ("format", FORMAT.to_string()),
        ("format_version", FORMAT_VERSION.to_string()),
        ("task", set.task.name().to_string()),
        ("observation_layout", set.task.observation_layout().join(",")),
        ("seed", set.seed.to_string()),
        ("scene_version", SCENE_VERSION.to_string()),
        ("episodes", e.to_string()),
        ("attempts", set.attempts.to_string()),
        ("state_only", set.action.is_none().to_string()),
    ];
    write_f32_tensors(&tensors, &metadata).map_err(|err| DemoFileError::Write(err.to_string()))
}

/// Parsed, validated header of a demo file.
struct Header {
    task: Task,
    episodes: usize,
    seed: u64,
    attempts: usize,
}

fn read_header(bytes: &[u8], expected: Task) -> Result<(SafeTensors<'_>, Header), DemoFileError> {
    let (st, md) = open(bytes).map_err(DemoFileError::NotSafetensors)?;
    let get = |k: &str| md.get(k).cloned();
    check_header(&md, FORMAT, FORMAT_VERSION, expected).map_err(|p| match p {
        HeaderProblem::Format(found) => DemoFileError::ForeignFormat { found },
        HeaderProblem::Version(found) => DemoFileError::Version { found },
        HeaderProblem::Task(found) => DemoFileError::WrongTask { expected, found },
    })?;
    let scene = get("scene_version").unwrap_or_default();
    if scene != SCENE_VERSION.to_string() {
        return Err(DemoFileError::SceneVersion { found: scene });
    }
    let number = |key: &'static str| -> Result<u64, DemoFileError> {
        let raw = get(key).unwrap_or_default();
        raw.parse().map_err(|_| DemoFileError::Metadata { key, detail: format!("{raw:?} is not a number") })
    };
    let episodes = number("episodes")? as usize;
    if episodes == 0 {
        return Err(DemoFileError::Metadata { key: "episodes", detail: "must be at least 1".into() });
    }
    Ok((st, Header { task: expected, episodes, seed: number("seed")?, attempts: number("attempts")? as usize }))
}

/// Loads the state-only view for `expected`: observations and goals. Any action tensor in
/// the file is neither read nor kept.
pub fn load_state_demos(bytes: &[u8], expected: Task) -> Result<StateDemos, DemoFileError> {
    let (st, h) = read_header(bytes, expected)?;
    read_states(&st, &h)
}

fn read_states(st: &SafeTensors<'_>, h: &Header) -> Result<StateDemos, DemoFileError> {
    let (e, s, o) = (h.episodes, STATES_PER_EPISODE, h.task.obs_dim());
    Ok(StateDemos {
        task: h.task,
        episodes: e,
        observation: read_f32(st, "observation", &[e, s, o])?,
        achieved_goal: read_f32(st, "achieved_goal", &[e, s, 3])?,
        desired_goal: read_f32(st, "desired_goal", &[e, s, 3])?,
    })
}

/// Loads the whole file, actions included where present (for action-based baselines).
pub fn load_demo_set(bytes: &[u8], expected: Task) -> Result<DemoSet, DemoFileError> {
    let (st, h) = read_header(bytes, expected)?;
    let (e, a) = (h.episodes, h.task.act_dim());
    let action = match st.tensor("action") {
        Ok(_) => Some(read_f32(&st, "action", &[e, MAX_STEPS, a])?),
        Err(_) => None,
    };
    let states = read_states(&st, &h)?;
    Ok(DemoSet {
        task: h.task,
        seed: h.seed,
        episodes: e,
        attempts: h.attempts,
        observation: states.observation,
        achieved_goal: states.achieved_goal,
        desired_goal: states.desired_goal,
        action,
    })
}
