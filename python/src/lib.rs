//! `acssil._acssil`: the Rust side of the Python package. The envs, the expert and the demo
//! loader are core's, so Python sees the same episodes, bit for bit, as `acssil eval` and the
//! playground; `acssil/__init__.py` wraps them as Gymnasium environments.

use acssil_core::env::expert::Expert;
use acssil_core::env::{self, GoalObs, Task, GOAL_DIM, MAX_STEPS};
use acssil_core::io::demos as demo_file;
use acssil_core::seed::{stream, Rng32, Stream};
use numpy::{PyArray1, PyArray2, PyArrayMethods, PyReadonlyArray1, PyReadonlyArray2, PyUntypedArrayMethods};
use pyo3::exceptions::{PyOSError, PyValueError};
use pyo3::prelude::*;
use pyo3::types::PyDict;
use rayon::prelude::*;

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
}

impl Episodes {
    fn new(task: Task) -> Self {
        Episodes { env: env::Env::new(task), seeds: None, expert: None }
    }

    /// Episode 0 of `acssil eval --seed seed`, or with no seed the next episode of the last.
    fn reset(&mut self, seed: Option<u64>) -> Result<GoalObs, String> {
        if let Some(s) = seed {
            self.seeds = Some(stream(s, Stream::Eval));
        }
        let seeds = self.seeds.as_mut().ok_or("the first reset needs a seed")?;
        let obs = self.env.reset(seeds.next_u64());
        self.expert = Expert::new(&self.env);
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
    #[new]
    fn new(task: &str) -> PyResult<Self> {
        let task = parse_task(task)?;
        Ok(Env { task, inner: Episodes::new(task) })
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
    #[allow(clippy::type_complexity)]
    fn step<'py>(
        &mut self,
        py: Python<'py>,
        action: PyReadonlyArray1<'py, f32>,
    ) -> PyResult<(Bound<'py, PyArray1<f32>>, Bound<'py, PyArray1<f32>>, Bound<'py, PyArray1<f32>>, f32, bool, bool)>
    {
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
}

/// N envs of one task, stepped together on up to one thread per core with the GIL released.
/// An episode that ended is reset on the next step (Gymnasium's next-step autoreset): that
/// step's action is ignored and its reward is 0.
#[pyclass(module = "acssil._acssil")]
struct VecEnv {
    task: Task,
    envs: Vec<Episodes>,
    ended: Vec<bool>,
    pool: rayon::ThreadPool,
}

/// Flat rows of the N envs' observations, goals, rewards and flags.
#[derive(Default)]
struct Batch {
    obs: Vec<f32>,
    ag: Vec<f32>,
    g: Vec<f32>,
    reward: Vec<f32>,
    success: Vec<bool>,
    truncated: Vec<bool>,
}

impl Batch {
    fn push(&mut self, obs: &GoalObs, reward: f32, success: bool, truncated: bool) {
        self.obs.extend_from_slice(&obs.observation);
        self.ag.extend_from_slice(&obs.achieved_goal);
        self.g.extend_from_slice(&obs.desired_goal);
        self.reward.push(reward);
        self.success.push(success);
        self.truncated.push(truncated);
    }
}

type StepArrays<'py> = (
    Bound<'py, PyArray2<f32>>,
    Bound<'py, PyArray2<f32>>,
    Bound<'py, PyArray2<f32>>,
    Bound<'py, PyArray1<f32>>,
    Bound<'py, PyArray1<bool>>,
    Bound<'py, PyArray1<bool>>,
);

impl VecEnv {
    fn to_arrays<'py>(&self, py: Python<'py>, b: Batch) -> PyResult<StepArrays<'py>> {
        let n = self.envs.len();
        Ok((
            PyArray1::from_vec(py, b.obs).reshape([n, self.task.obs_dim()])?,
            PyArray1::from_vec(py, b.ag).reshape([n, GOAL_DIM])?,
            PyArray1::from_vec(py, b.g).reshape([n, GOAL_DIM])?,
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
        if num_envs == 0 {
            return Err(value_error("num_envs must be at least 1"));
        }
        let cores = std::thread::available_parallelism().map_or(1, |n| n.get());
        let pool = rayon::ThreadPoolBuilder::new().num_threads(num_envs.min(cores)).build().map_err(value_error)?;
        let envs = (0..num_envs).map(|_| Episodes::new(task)).collect();
        Ok(VecEnv { task, envs, ended: vec![false; num_envs], pool })
    }

    #[getter]
    fn num_envs(&self) -> usize {
        self.envs.len()
    }

    /// Resets every env: env i to episode 0 of `acssil eval --seed seeds[i]` (None: the
    /// next episode of each).
    #[pyo3(signature = (seeds=None))]
    fn reset<'py>(&mut self, py: Python<'py>, seeds: Option<Vec<u64>>) -> PyResult<StepArrays<'py>> {
        if let Some(s) = &seeds {
            if s.len() != self.envs.len() {
                return Err(value_error(format!("{} seeds for {} envs", s.len(), self.envs.len())));
            }
        }
        let (envs, pool) = (&mut self.envs, &self.pool);
        let reset: Result<Vec<GoalObs>, String> = py.detach(|| {
            pool.install(|| {
                envs.par_iter_mut().enumerate().map(|(i, e)| e.reset(seeds.as_ref().map(|s| s[i]))).collect()
            })
        });
        let mut batch = Batch::default();
        for obs in reset.map_err(value_error)? {
            batch.push(&obs, 0.0, false, false);
        }
        self.ended.iter_mut().for_each(|e| *e = false);
        self.to_arrays(py, batch)
    }

    /// Steps every env with its row of `actions` [N, A].
    fn step<'py>(&mut self, py: Python<'py>, actions: PyReadonlyArray2<'py, f32>) -> PyResult<StepArrays<'py>> {
        let (n, a) = (self.envs.len(), self.task.act_dim());
        if actions.shape() != [n, a] {
            return Err(value_error(format!(
                "actions have shape {:?}, but {n} envs of {} take [{n}, {a}]",
                actions.shape(),
                self.task
            )));
        }
        let flat = actions.to_vec()?;
        let (envs, ended, pool) = (&mut self.envs, &mut self.ended, &self.pool);
        type Outcome = Result<(GoalObs, f32, bool, bool), String>;
        let outcomes: Vec<Outcome> = py.detach(|| {
            pool.install(|| {
                envs.par_iter_mut()
                    .zip(ended.par_iter_mut())
                    .zip(flat.par_chunks_exact(a))
                    .map(|((e, ended), action)| {
                        if *ended {
                            *ended = false;
                            return Ok((e.reset(None)?, 0.0, false, false));
                        }
                        let s = e.step(action)?;
                        *ended = s.truncated;
                        Ok((s.obs, s.reward, s.success, s.truncated))
                    })
                    .collect()
            })
        });
        let mut batch = Batch::default();
        for outcome in outcomes {
            let (obs, reward, success, truncated) = outcome.map_err(value_error)?;
            batch.push(&obs, reward, success, truncated);
        }
        self.to_arrays(py, batch)
    }

    /// The expert's action for each env's current state, [N, A].
    fn expert_actions<'py>(&mut self, py: Python<'py>) -> PyResult<Bound<'py, PyArray2<f32>>> {
        let mut flat = Vec::with_capacity(self.envs.len() * self.task.act_dim());
        for e in &mut self.envs {
            flat.extend(e.expert_action().map_err(value_error)?);
        }
        PyArray1::from_vec(py, flat).reshape([self.envs.len(), self.task.act_dim()])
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

#[pymodule]
fn _acssil(m: &Bound<'_, PyModule>) -> PyResult<()> {
    m.add_class::<Env>()?;
    m.add_class::<VecEnv>()?;
    m.add_function(wrap_pyfunction!(compute_reward, m)?)?;
    m.add_function(wrap_pyfunction!(load_demos, m)?)?;
    m.add("TASKS", Task::ALL.map(Task::name).to_vec())?;
    m.add("MAX_STEPS", MAX_STEPS)?;
    Ok(())
}
