//! `acssil._acssil`: the Rust side of the Python package. The envs, the expert and the demo
//! loader are core's, so Python sees the same episodes, bit for bit, as `acssil eval` and the
//! playground; `acssil/__init__.py` wraps them as Gymnasium environments.

use acssil_core::env::expert::Expert;
use acssil_core::env::{self, ArmStart, GoalObs, ObjectPose, StartState, Task, GOAL_DIM, MAX_STEPS};
use acssil_core::io::demos as demo_file;
use acssil_core::seed::{stream, Rng32, Stream};
use numpy::{
    IntoPyArray, PyArray1, PyArray2, PyArrayMethods, PyReadonlyArray1, PyReadonlyArray2, PyUntypedArrayMethods,
};
use pyo3::exceptions::{PyOSError, PyValueError};
use pyo3::prelude::*;
use pyo3::types::PyDict;

mod pool;
use pool::{Chunk, Pool};

fn value_error(e: impl std::fmt::Display) -> PyErr {
    PyValueError::new_err(e.to_string())
}

fn parse_task(name: &str) -> PyResult<Task> {
    name.parse().map_err(value_error)
}

/// One env, its episode seeds (the `Eval` stream of the seed given to `reset`, as `acssil
/// eval --seed` draws them) and the expert of its current episode.
struct Episodes {
    env: env::Env,
    seeds: Option<Rng32>,
    expert: Option<Expert>,
    /// The current episode's start.
    start: Option<StartState>,
}

impl Episodes {
    fn new(env: env::Env) -> Self {
        Episodes { env, seeds: None, expert: None, start: None }
    }

    /// Episode 0 of `acssil eval --seed seed`, or with no seed the next episode of the last.
    fn reset(&mut self, seed: Option<u64>) -> Result<GoalObs, String> {
        if let Some(s) = seed {
            self.seeds = Some(stream(s, Stream::Eval));
        }
        let seeds = self.seeds.as_mut().ok_or("the first reset needs a seed")?;
        let start = self.env.draw_start(seeds.next_u64());
        self.reset_from(start)
    }

    /// An episode from a given start; a start the scene cannot hold leaves the current one.
    fn reset_from(&mut self, start: StartState) -> Result<GoalObs, String> {
        let obs = self.env.reset_from(&start).map_err(|e| e.to_string())?;
        self.expert = Expert::new(&self.env);
        self.start = Some(start);
        Ok(obs)
    }

    fn step(&mut self, action: &[f32]) -> Result<env::Step, String> {
        self.env.step(action).map_err(|e| e.to_string())
    }

    fn expert_action(&mut self) -> Result<Vec<f32>, String> {
        let obs = self.env.scene().ok_or("reset the env first")?.observe();
        Ok(self.expert.as_mut().ok_or("reset the env first")?.act(&obs))
    }
}

type Arrays<'py> = (Bound<'py, PyArray1<f32>>, Bound<'py, PyArray1<f32>>, Bound<'py, PyArray1<f32>>);

/// `Env.step`'s observation, goals, reward, success and truncation.
type EnvStep<'py> = (Bound<'py, PyArray1<f32>>, Bound<'py, PyArray1<f32>>, Bound<'py, PyArray1<f32>>, f32, bool, bool);

fn arrays<'py>(py: Python<'py>, obs: &GoalObs) -> Arrays<'py> {
    (
        PyArray1::from_slice(py, &obs.observation),
        PyArray1::from_slice(py, &obs.achieved_goal),
        PyArray1::from_slice(py, &obs.desired_goal),
    )
}

/// One task's env.
#[pyclass(module = "acssil._acssil")]
struct Env {
    task: Task,
    inner: Episodes,
}

#[pymethods]
impl Env {
    /// `scene_version`: 4 (the default) or 5 (SurRoL's servoed tool, docs/scenes.md).
    #[new]
    #[pyo3(signature = (task, scene_version=env::SCENE_VERSION))]
    fn new(task: &str, scene_version: u32) -> PyResult<Self> {
        let task = parse_task(task)?;
        let inner = env::Env::with_version(task, scene_version).map_err(value_error)?;
        Ok(Env { task, inner: Episodes::new(inner) })
    }

    #[getter]
    fn scene_version(&self) -> u32 {
        self.inner.env.version()
    }

    #[getter]
    fn task(&self) -> &'static str {
        self.task.name()
    }

    #[getter]
    fn obs_dim(&self) -> usize {
        self.task.obs_dim()
    }

    #[getter]
    fn act_dim(&self) -> usize {
        self.task.act_dim()
    }

    /// (observation, achieved_goal, desired_goal) of the new episode.
    #[pyo3(signature = (seed=None))]
    fn reset<'py>(&mut self, py: Python<'py>, seed: Option<u64>) -> PyResult<Arrays<'py>> {
        let inner = &mut self.inner;
        let obs = py.detach(|| inner.reset(seed)).map_err(value_error)?;
        Ok(arrays(py, &obs))
    }

    /// (observation, achieved_goal, desired_goal, reward, success, truncated).
    fn step<'py>(&mut self, py: Python<'py>, action: PyReadonlyArray1<'py, f32>) -> PyResult<EnvStep<'py>> {
        let action = action.to_vec()?;
        let inner = &mut self.inner;
        let step = py.detach(|| inner.step(&action)).map_err(value_error)?;
        let (o, ag, g) = arrays(py, &step.obs);
        Ok((o, ag, g, step.reward, step.success, step.truncated))
    }

    /// The scripted expert's action for the current state.
    fn expert_action<'py>(&mut self, py: Python<'py>) -> PyResult<Bound<'py, PyArray1<f32>>> {
        let action = self.inner.expert_action().map_err(value_error)?;
        Ok(PyArray1::from_vec(py, action))
    }

    /// (observation, achieved_goal, desired_goal) of an episode from a given start: `objects`
    /// [N, 7] (each dynamic object's URDF-frame position and x, y, z, w rotation, in build
    /// order), the index of the target object, `goal` [3], `arms` [arms, 5] (wrist x, y, z, the
    /// driven yaw or pitch, jaw). A start the scene cannot hold raises ValueError and leaves
    /// the current episode as it was.
    fn reset_from<'py>(
        &mut self,
        py: Python<'py>,
        objects: PyReadonlyArray2<'py, f32>,
        target: usize,
        goal: PyReadonlyArray1<'py, f32>,
        arms: PyReadonlyArray2<'py, f32>,
    ) -> PyResult<Arrays<'py>> {
        let rows = |a: &PyReadonlyArray2<'py, f32>, width: usize, what: &str| -> PyResult<Vec<Vec<f32>>> {
            if a.shape()[1] != width {
                return Err(value_error(format!("{what} has {} columns, expected {width}", a.shape()[1])));
            }
            Ok(a.as_array().rows().into_iter().map(|r| r.to_vec()).collect())
        };
        let goal = goal.to_vec()?;
        let goal: [f32; GOAL_DIM] = goal
            .as_slice()
            .try_into()
            .map_err(|_| value_error(format!("goal has {} values, expected 3", goal.len())))?;
        let start = StartState {
            task: self.task,
            objects: rows(&objects, 7, "objects")?
                .iter()
                .map(|r| ObjectPose::from_row(r.as_slice().try_into().expect("rows of 7")))
                .collect(),
            target,
            goal,
            arms: rows(&arms, 5, "arms")?
                .iter()
                .map(|r| ArmStart::from_row(r.as_slice().try_into().expect("rows of 5")))
                .collect(),
        };
        let inner = &mut self.inner;
        let obs = py.detach(|| inner.reset_from(start)).map_err(value_error)?;
        Ok(arrays(py, &obs))
    }

    /// The current episode's start as a dict of `reset_from`'s arguments.
    fn start<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyDict>> {
        let start = self.inner.start.as_ref().ok_or_else(|| value_error("reset the env first"))?;
        let objects: Vec<Vec<f32>> = start.objects.iter().map(|o| o.row().to_vec()).collect();
        let arms: Vec<Vec<f32>> = start.arms.iter().map(|a| a.row().to_vec()).collect();
        let d = PyDict::new(py);
        d.set_item("objects", PyArray2::from_vec2(py, &objects).map_err(value_error)?)?;
        d.set_item("target", start.target)?;
        d.set_item("goal", PyArray1::from_slice(py, &start.goal))?;
        d.set_item("arms", PyArray2::from_vec2(py, &arms).map_err(value_error)?)?;
        Ok(d)
    }
}

/// N envs of one task, stepped together on up to one thread per core (`pool.rs`) with the
/// GIL released. An episode that ended is reset on the next step (Gymnasium's next-step
/// autoreset): that step's action is ignored and its reward is 0.
#[pyclass(module = "acssil._acssil")]
struct VecEnv {
    task: Task,
    num_envs: usize,
    pool: Pool<EnvChunk>,
}

/// More copies than any machine has cores for, few enough that a typo cannot exhaust memory
/// (each env holds a physics world) and take the interpreter down with it.
const MAX_ENVS: usize = 4096;

type Outcome = Result<(GoalObs, f32, bool, bool), String>;

/// What a chunk's envs do next.
enum Job {
    Idle,
    Reset(Vec<Option<u64>>),
    /// Their rows of the actions, flat.
    Step(Vec<f32>),
}

/// The envs one thread steps, their job and its outcomes.
struct EnvChunk {
    envs: Vec<Episodes>,
    ended: Vec<bool>,
    job: Job,
    out: Vec<Outcome>,
}

impl Chunk for EnvChunk {
    fn run(&mut self) {
        self.out.clear();
        match std::mem::replace(&mut self.job, Job::Idle) {
            Job::Idle => {}
            Job::Reset(seeds) => {
                for ((e, ended), seed) in self.envs.iter_mut().zip(&mut self.ended).zip(seeds) {
                    *ended = false;
                    self.out.push(e.reset(seed).map(|obs| (obs, 0.0, false, false)));
                }
            }
            Job::Step(actions) => {
                let a = actions.len() / self.envs.len().max(1);
                for ((e, ended), action) in self.envs.iter_mut().zip(&mut self.ended).zip(actions.chunks_exact(a)) {
                    let outcome = if *ended {
                        *ended = false;
                        e.reset(None).map(|obs| (obs, 0.0, false, false))
                    } else {
                        e.step(action).map(|s| {
                            *ended = s.truncated;
                            (s.obs, s.reward, s.success, s.truncated)
                        })
                    };
                    self.out.push(outcome);
                }
            }
        }
    }
}

/// Flat rows of the N envs' observations, goals, rewards and flags.
#[derive(Default)]
struct Batch {
    obs: Vec<f32>,
    ag: Vec<f32>,
    g: Vec<f32>,
    reward: Vec<f32>,
    /// 1.0 or 0.0, as `info["is_success"]` holds it.
    success: Vec<f32>,
    truncated: Vec<bool>,
}

type StepArrays<'py> = (
    Bound<'py, PyArray2<f32>>,
    Bound<'py, PyArray2<f32>>,
    Bound<'py, PyArray2<f32>>,
    Bound<'py, PyArray1<f32>>,
    Bound<'py, PyArray1<f32>>,
    Bound<'py, PyArray1<bool>>,
);

impl VecEnv {
    /// Runs the jobs `job(chunk start, chunk size)` gives with the GIL released, and gathers
    /// the outcomes in env order.
    fn run<'py>(&self, py: Python<'py>, job: impl Fn(usize, usize) -> Job) -> PyResult<StepArrays<'py>> {
        let mut start = 0;
        for mut chunk in self.pool.chunks() {
            chunk.job = job(start, chunk.envs.len());
            start += chunk.envs.len();
        }
        if !py.detach(|| self.pool.run()) {
            return Err(pyo3::exceptions::PyRuntimeError::new_err("an env panicked (a defect of acssil)"));
        }
        let mut b = Batch::default();
        for chunk in self.pool.chunks() {
            for outcome in &chunk.out {
                let (obs, reward, success, truncated) = outcome.as_ref().map_err(value_error)?;
                b.obs.extend_from_slice(&obs.observation);
                b.ag.extend_from_slice(&obs.achieved_goal);
                b.g.extend_from_slice(&obs.desired_goal);
                b.reward.push(*reward);
                b.success.push(f32::from(u8::from(*success)));
                b.truncated.push(*truncated);
            }
        }
        let n = self.num_envs;
        // One array object each (a reshape would make a second): Python steps this often.
        let rows = |v: Vec<f32>, width: usize| -> PyResult<Bound<'py, PyArray2<f32>>> {
            Ok(numpy::ndarray::Array2::from_shape_vec((n, width), v).map_err(value_error)?.into_pyarray(py))
        };
        Ok((
            rows(b.obs, self.task.obs_dim())?,
            rows(b.ag, GOAL_DIM)?,
            rows(b.g, GOAL_DIM)?,
            PyArray1::from_vec(py, b.reward),
            PyArray1::from_vec(py, b.success),
            PyArray1::from_vec(py, b.truncated),
        ))
    }
}

#[pymethods]
impl VecEnv {
    #[new]
    fn new(task: &str, num_envs: usize) -> PyResult<Self> {
        let task = parse_task(task)?;
        if !(1..=MAX_ENVS).contains(&num_envs) {
            return Err(value_error(format!("num_envs = {num_envs} is outside 1..={MAX_ENVS}")));
        }
        let cores = std::thread::available_parallelism().map_or(1, |n| n.get());
        let threads = num_envs.min(cores);
        let chunks = (0..threads)
            .map(|t| {
                let size = num_envs / threads + usize::from(t < num_envs % threads);
                EnvChunk {
                    envs: (0..size).map(|_| Episodes::new(env::Env::new(task))).collect(),
                    ended: vec![false; size],
                    job: Job::Idle,
                    out: vec![],
                }
            })
            .collect();
        Ok(VecEnv { task, num_envs, pool: Pool::new(chunks) })
    }

    #[getter]
    fn num_envs(&self) -> usize {
        self.num_envs
    }

    /// Resets every env: env i to episode 0 of `acssil eval --seed seeds[i]` (None: the
    /// next episode of each). Returns the observations, goals and zero rewards and flags.
    #[pyo3(signature = (seeds=None))]
    fn reset<'py>(&mut self, py: Python<'py>, seeds: Option<Vec<u64>>) -> PyResult<StepArrays<'py>> {
        if let Some(s) = &seeds {
            if s.len() != self.num_envs {
                return Err(value_error(format!("{} seeds for {} envs", s.len(), self.num_envs)));
            }
        }
        self.run(py, |start, size| Job::Reset((start..start + size).map(|i| seeds.as_ref().map(|s| s[i])).collect()))
    }

    /// Steps every env with its row of `actions` [N, A].
    fn step<'py>(&mut self, py: Python<'py>, actions: PyReadonlyArray2<'py, f32>) -> PyResult<StepArrays<'py>> {
        let (n, a) = (self.num_envs, self.task.act_dim());
        if actions.shape() != [n, a] {
            return Err(value_error(format!(
                "actions have shape {:?}, but {n} envs of {} take [{n}, {a}]",
                actions.shape(),
                self.task
            )));
        }
        let flat = actions.as_slice().map(<[f32]>::to_vec).or_else(|_| actions.to_vec())?;
        self.run(py, |start, size| Job::Step(flat[start * a..(start + size) * a].to_vec()))
    }

    /// The expert's action for each env's current state, [N, A].
    fn expert_actions<'py>(&mut self, py: Python<'py>) -> PyResult<Bound<'py, PyArray2<f32>>> {
        let mut flat = Vec::with_capacity(self.num_envs * self.task.act_dim());
        for mut chunk in self.pool.chunks() {
            for e in &mut chunk.envs {
                flat.extend(e.expert_action().map_err(value_error)?);
            }
        }
        PyArray1::from_vec(py, flat).reshape([self.num_envs, self.task.act_dim()])
    }
}

/// The env's reward (0 on success, -1 otherwise) for each row of `achieved` and `desired`
/// [N, 3]: what HER buffers call on relabelled goals.
#[pyfunction]
fn compute_reward<'py>(
    py: Python<'py>,
    task: &str,
    achieved: PyReadonlyArray2<'py, f32>,
    desired: PyReadonlyArray2<'py, f32>,
) -> PyResult<Bound<'py, PyArray1<f32>>> {
    let task = parse_task(task)?;
    if achieved.shape() != desired.shape() || achieved.shape()[1] != GOAL_DIM {
        return Err(value_error(format!(
            "achieved_goal {:?} and desired_goal {:?} must both be [N, 3]",
            achieved.shape(),
            desired.shape()
        )));
    }
    let (ag, g) = (achieved.as_array(), desired.as_array());
    let rewards = ag
        .rows()
        .into_iter()
        .zip(g.rows())
        .map(|(a, d)| env::compute_reward(&[a[0], a[1], a[2]], &[d[0], d[1], d[2]], task))
        .collect();
    Ok(PyArray1::from_vec(py, rewards))
}

/// A demo file's arrays through the same loader and refusals as the command line: the
/// state-only view unless `with_actions`. `task` defaults to the one the file names.
#[pyfunction]
#[pyo3(signature = (path, task=None, with_actions=false))]
fn load_demos<'py>(
    py: Python<'py>,
    path: std::path::PathBuf,
    task: Option<&str>,
    with_actions: bool,
) -> PyResult<Bound<'py, PyDict>> {
    let bytes =
        std::fs::read(&path).map_err(|e| PyOSError::new_err(format!("reading demos {}: {e}", path.display())))?;
    let task = match task {
        Some(t) => parse_task(t)?,
        None => acssil_core::io::named_task(&bytes).unwrap_or(Task::NeedlePick),
    };
    let refused = |e: demo_file::DemoFileError| value_error(format!("demos {}: {e}", path.display()));
    let (episodes, obs, ag, g, action) = if with_actions {
        let set = demo_file::load_demo_set(&bytes, task).map_err(refused)?;
        if set.action.is_none() {
            return Err(value_error(format!("demos {}: the file is state-only; it holds no actions", path.display())));
        }
        (set.episodes, set.observation, set.achieved_goal, set.desired_goal, set.action)
    } else {
        let s = demo_file::load_state_demos(&bytes, task).map_err(refused)?;
        (s.episodes, s.observation, s.achieved_goal, s.desired_goal, None)
    };
    let states = acssil_core::demos::STATES_PER_EPISODE;
    let out = PyDict::new(py);
    out.set_item("task", task.name())?;
    out.set_item("episodes", episodes)?;
    out.set_item("observation", PyArray1::from_vec(py, obs).reshape([episodes, states, task.obs_dim()])?)?;
    out.set_item("achieved_goal", PyArray1::from_vec(py, ag).reshape([episodes, states, GOAL_DIM])?)?;
    out.set_item("desired_goal", PyArray1::from_vec(py, g).reshape([episodes, states, GOAL_DIM])?)?;
    if let Some(a) = action {
        out.set_item("action", PyArray1::from_vec(py, a).reshape([episodes, MAX_STEPS, task.act_dim()])?)?;
    }
    Ok(out)
}

/// The bytes of a `policy.safetensors` for `task`: the actor's layers as (weight [out, in],
/// bias [out]) pairs (ReLU between them, tanh after the last), the observation and goal
/// normalisers (input = clip((clip(x, -200, 200) - mean) / std, -5, 5)) and where it came from.
/// The file is read back before it is returned, so what it holds is what `acssil eval` loads.
#[pyfunction]
#[allow(clippy::too_many_arguments)]
fn policy_bytes<'py>(
    py: Python<'py>,
    task: &str,
    layers: Vec<(PyReadonlyArray2<'py, f32>, PyReadonlyArray1<'py, f32>)>,
    obs_mean: PyReadonlyArray1<'py, f32>,
    obs_std: PyReadonlyArray1<'py, f32>,
    goal_mean: PyReadonlyArray1<'py, f32>,
    goal_std: PyReadonlyArray1<'py, f32>,
    method: String,
    steps: u64,
    seed: u64,
) -> PyResult<Bound<'py, pyo3::types::PyBytes>> {
    use acssil_core::io::policy as policy_file;
    use acssil_core::learn::policy::{Dense, Policy, PolicyInfo};
    let task = parse_task(task)?;
    let layers = layers
        .iter()
        .map(|(w, b)| {
            let (fan_out, fan_in) = (w.shape()[0], w.shape()[1]);
            Ok(Dense { weight: w.as_array().iter().copied().collect(), bias: b.to_vec()?, fan_in, fan_out })
        })
        .collect::<PyResult<Vec<_>>>()?;
    let policy = Policy {
        task,
        layers,
        obs_mean: obs_mean.to_vec()?,
        obs_std: obs_std.to_vec()?,
        goal_mean: goal_mean.to_vec()?,
        goal_std: goal_std.to_vec()?,
        info: PolicyInfo { method, steps, seed },
    };
    let bytes = policy_file::to_bytes(&policy).map_err(value_error)?;
    policy_file::from_bytes(&bytes, task).map_err(value_error)?;
    Ok(pyo3::types::PyBytes::new(py, &bytes))
}

#[pymodule]
fn _acssil(m: &Bound<'_, PyModule>) -> PyResult<()> {
    m.add_class::<Env>()?;
    m.add_class::<VecEnv>()?;
    m.add_function(wrap_pyfunction!(compute_reward, m)?)?;
    m.add_function(wrap_pyfunction!(load_demos, m)?)?;
    m.add_function(wrap_pyfunction!(policy_bytes, m)?)?;
    m.add("TASKS", Task::ALL.map(Task::name).to_vec())?;
    m.add("MAX_STEPS", MAX_STEPS)?;
    Ok(())
}
