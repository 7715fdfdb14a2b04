//! The playground's state: one task's env stepped by the chosen policy, the demo matcher, demo
//! playback and the camera. The wasm face is a thin layer over the `*_state` methods, which
//! native tests call directly.

use acssil_core::config::MatchSpace;
use acssil_core::demos::{episode_seeds, StateDemos, STATES_PER_EPISODE};
use acssil_core::env::{expert::Expert, Env, Task, MAX_STEPS};
use acssil_core::learn::eval::eval_episode_seed;
use acssil_core::learn::knn::{demo_keys, KnnBackend, Matcher};
use acssil_core::learn::norm::{normalize_into, Normalizer};
use acssil_core::learn::policy::Policy;
use acssil_core::seed::{stream, Rng32, Stream};
use serde::Serialize;
use wasm_bindgen::prelude::*;

use crate::js_error;
use crate::view::{ghost_from_observation, goal_sphere, Ghost, OrbitCamera, SceneMeshes};

/// Who acts.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Source {
    /// The shipped policy (assets/policies/<task>.safetensors).
    Shipped,
    /// A policy file the user dropped in.
    Dropped,
    Expert,
    /// Uniform actions from the episode seed's Actions stream.
    Random,
    /// Playback of demo episode `e`: its seed, stepped by the expert that made it.
    Demo(usize),
}

impl Source {
    fn name(self) -> String {
        match self {
            Source::Shipped => "shipped".into(),
            Source::Dropped => "file".into(),
            Source::Expert => "expert".into(),
            Source::Random => "random".into(),
            Source::Demo(e) => format!("demo {e}"),
        }
    }
}

/// What the panel shows after each step.
#[derive(Clone, Debug, Serialize, PartialEq)]
pub struct PanelState {
    pub task: String,
    pub policy: String,
    pub seed: u64,
    pub step: usize,
    pub done: bool,
    #[serde(rename = "return")]
    pub episode_return: f32,
    pub success: bool,
    /// Jaw angle per arm, radians.
    pub jaw: Vec<f32>,
    pub action: Vec<f32>,
    /// Demo playback only: whether the replayed state equals the file's, bit for bit.
    pub demo_matches_file: Option<bool>,
}

/// One nearest demo state.
#[derive(Clone, Debug, Serialize, PartialEq)]
pub struct MatchRow {
    pub episode: usize,
    pub step: usize,
    /// Euclidean distance in the normalised input space.
    pub distance: f32,
}

/// The K nearest demo states of the current state, with the SSIL pseudo action (the mean of
/// the policy at them, eq. 7) beside the policy's own action, where a network policy is loaded.
#[derive(Clone, Debug, Serialize, PartialEq)]
pub struct Matches {
    pub rows: Vec<MatchRow>,
    /// Which normaliser keyed the search: "shipped", "file" or "demo states".
    pub space: String,
    pub pseudo_action: Option<Vec<f32>>,
    pub policy_action: Option<Vec<f32>>,
}

/// Which statistics key the matcher.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
enum KeySpace {
    Shipped,
    Dropped,
    DemoStates,
}

/// The demo states keyed in one normalised space, with that space's statistics (queries are
/// normalised with the same ones).
struct DemoIndex {
    space: KeySpace,
    matcher: Matcher,
    obs_mean: Vec<f32>,
    obs_std: Vec<f32>,
    goal_mean: Vec<f32>,
    goal_std: Vec<f32>,
}

fn to_js<T: Serialize>(v: &T) -> Result<JsValue, JsValue> {
    serde_wasm_bindgen::to_value(v).map_err(js_error)
}

#[wasm_bindgen]
pub struct Playground {
    task: Task,
    env: Env,
    expert: Option<Expert>,
    meshes: Option<SceneMeshes>,
    source: Source,
    shipped: Option<Policy>,
    dropped: Option<Policy>,
    demos: Option<StateDemos>,
    demo_collection_seed: u64,
    demo_env_seeds: Option<Vec<u64>>,
    index: Option<DemoIndex>,
    k: usize,
    seed: u64,
    random: Rng32,
    episode_return: f32,
    success: bool,
    action: Vec<f32>,
    demo_matches_file: Option<bool>,
    /// The last search and the (episode, step, K) it was for: frames between steps reuse it.
    cached_matches: Option<((u64, usize, usize), Matches)>,
    episode_counter: u64,
    pub(crate) camera: OrbitCamera,
}

#[wasm_bindgen]
impl Playground {
    /// A playground for `task`, reset at seed 1 with the expert acting (until a policy loads).
    #[wasm_bindgen(constructor)]
    pub fn new(task: &str) -> Result<Playground, JsValue> {
        let task: Task = task.parse().map_err(js_error)?;
        let mut pg = Playground {
            task,
            env: Env::new(task),
            expert: None,
            meshes: None,
            source: Source::Expert,
            shipped: None,
            dropped: None,
            demos: None,
            demo_collection_seed: 0,
            demo_env_seeds: None,
            index: None,
            k: 5,
            seed: 1,
            random: Rng32::from_seed(0),
            episode_return: 0.0,
            success: false,
            action: vec![0.0; task.act_dim()],
            demo_matches_file: None,
            cached_matches: None,
            episode_counter: 0,
            camera: OrbitCamera { target: glam::Vec3::ZERO, yaw: 0.0, pitch: 0.5, distance: 1.5 },
        };
        pg.reset(1);
        pg.camera = OrbitCamera::for_scene(pg.env.scene().expect("just reset"));
        Ok(pg)
    }

    pub fn task(&self) -> String {
        self.task.name().into()
    }

    /// Loads a policy file: `shipped` for the playground's default, else as the dropped file.
    /// A bad file is refused with a message and leaves what was loaded in place.
    pub fn load_policy(&mut self, bytes: &[u8], shipped: bool) -> Result<String, JsValue> {
        self.load_policy_file(bytes, shipped).map_err(js_error)
    }

    /// Loads a demo file for this task (state-only or with actions; actions are never read).
    pub fn load_demos(&mut self, bytes: &[u8]) -> Result<usize, JsValue> {
        self.load_demo_file(bytes).map_err(js_error)
    }

    /// Chooses who acts: `shipped`, `file`, `expert` or `random`; resets the episode.
    pub fn select_policy(&mut self, name: &str) -> Result<(), JsValue> {
        self.select(name).map_err(js_error)
    }

    /// Plays demo episode `episode` (its seed, stepped by the expert that recorded it).
    pub fn play_demo(&mut self, episode: usize) -> Result<(), JsValue> {
        self.start_demo(episode).map_err(js_error)
    }

    /// Demo episodes loaded (0 without demos).
    pub fn demo_episodes(&self) -> usize {
        self.demos.as_ref().map_or(0, |d| d.episodes)
    }

    /// Starts the episode for `seed`: episode 0 of `acssil eval --seed <seed>`.
    pub fn reset(&mut self, seed: u64) {
        self.seed = seed;
        let env_seed = match self.source {
            Source::Demo(e) => self.demo_env_seeds.as_ref().map_or(0, |s| s[e]),
            _ => eval_episode_seed(seed, 0),
        };
        self.env.reset(env_seed);
        self.expert = Expert::new(&self.env);
        self.meshes = self.env.scene().map(SceneMeshes::new);
        self.random = stream(env_seed, Stream::Actions);
        self.episode_return = 0.0;
        self.success = false;
        self.action = vec![0.0; self.task.act_dim()];
        self.demo_matches_file = matches!(self.source, Source::Demo(_)).then_some(true);
        self.episode_counter += 1;
    }

    /// One env step by the chosen policy; a no-op once the episode's 50 steps are done.
    pub fn step(&mut self) -> Result<JsValue, JsValue> {
        self.step_state().map_err(js_error)?;
        to_js(&self.panel())
    }

    /// The panel: step, return, success, jaw, action.
    pub fn state(&self) -> Result<JsValue, JsValue> {
        to_js(&self.panel())
    }

    /// The K nearest demo states of the current state (empty without demos).
    pub fn matches(&mut self) -> Result<JsValue, JsValue> {
        to_js(&self.nearest())
    }

    pub fn set_k(&mut self, k: usize) {
        self.k = k.clamp(1, 20);
    }

    pub fn k(&self) -> usize {
        self.k
    }

    /// Camera drag in radians, and wheel zoom as a distance factor.
    pub fn orbit(&mut self, d_yaw: f32, d_pitch: f32) {
        self.camera.orbit(d_yaw, d_pitch);
    }

    pub fn zoom(&mut self, factor: f32) {
        self.camera.zoom(factor);
    }
}

impl Playground {
    pub fn load_policy_file(&mut self, bytes: &[u8], shipped: bool) -> Result<String, String> {
        let p = acssil_core::io::policy::from_bytes(bytes, self.task).map_err(|e| format!("policy refused: {e}"))?;
        let about = format!("{} policy, {} steps, seed {}", p.info.method, p.info.steps, p.info.seed);
        if shipped {
            self.shipped = Some(p);
        } else {
            self.dropped = Some(p);
        }
        self.index = None;
        self.cached_matches = None;
        Ok(about)
    }

    pub fn load_demo_file(&mut self, bytes: &[u8]) -> Result<usize, String> {
        let set = acssil_core::io::demos::load_demo_set(bytes, self.task).map_err(|e| format!("demos refused: {e}"))?;
        self.demo_collection_seed = set.seed;
        let n = set.episodes;
        self.demos = Some(set.into_state_only());
        self.demo_env_seeds = None;
        self.index = None;
        self.cached_matches = None;
        if matches!(self.source, Source::Demo(_)) {
            self.source = Source::Expert;
        }
        Ok(n)
    }

    pub fn select(&mut self, name: &str) -> Result<(), String> {
        self.source = match name {
            "shipped" if self.shipped.is_some() => Source::Shipped,
            "shipped" => return Err(format!("no shipped policy for {} yet", self.task)),
            "file" if self.dropped.is_some() => Source::Dropped,
            "file" => return Err("drop a policy file first".into()),
            "expert" => Source::Expert,
            "random" => Source::Random,
            other => return Err(format!("unknown policy '{other}'; use shipped, file, expert or random")),
        };
        self.reset(self.seed);
        Ok(())
    }

    pub fn start_demo(&mut self, episode: usize) -> Result<(), String> {
        let demos = self.demos.as_ref().ok_or("load demos first")?;
        if episode >= demos.episodes {
            return Err(format!("demo episode {episode} does not exist; the file has {}", demos.episodes));
        }
        if self.demo_env_seeds.as_ref().is_none_or(|s| s.len() < demos.episodes) {
            let seeds =
                episode_seeds(self.task, demos.episodes, self.demo_collection_seed).map_err(|e| e.to_string())?;
            self.demo_env_seeds = Some(seeds);
        }
        self.source = Source::Demo(episode);
        self.reset(self.seed);
        self.check_demo_state();
        Ok(())
    }

    fn network(&self) -> Option<&Policy> {
        match self.source {
            Source::Shipped => self.shipped.as_ref(),
            Source::Dropped => self.dropped.as_ref(),
            _ => None,
        }
    }

    pub fn step_state(&mut self) -> Result<(), String> {
        if self.env.t() >= MAX_STEPS {
            return Ok(());
        }
        let obs = self.env.scene().ok_or("reset first")?.observe();
        self.action = match self.source {
            Source::Shipped | Source::Dropped => {
                self.network().ok_or("the chosen policy is not loaded")?.act(&obs.observation, &obs.desired_goal)
            }
            Source::Expert | Source::Demo(_) => self.expert.as_mut().ok_or("reset first")?.act(&obs),
            Source::Random => (0..self.task.act_dim()).map(|_| self.random.uniform(-1.0, 1.0)).collect(),
        };
        let step = self.env.step(&self.action).map_err(|e| e.to_string())?;
        self.episode_return += step.reward;
        self.success = step.success;
        self.check_demo_state();
        Ok(())
    }

    /// In playback, compares the live observation with the file's state at this step.
    fn check_demo_state(&mut self) {
        let (Source::Demo(e), Some(d), Some(scene)) = (self.source, &self.demos, self.env.scene()) else { return };
        let o = self.task.obs_dim();
        let row = (e * STATES_PER_EPISODE + self.env.t()) * o;
        let same = scene.observe().observation[..] == d.observation[row..row + o];
        self.demo_matches_file = Some(self.demo_matches_file.unwrap_or(true) && same);
    }

    /// The current observation (None before the first reset).
    pub fn observation(&self) -> Option<acssil_core::env::GoalObs> {
        self.env.scene().map(|s| s.observe())
    }

    pub fn panel(&self) -> PanelState {
        let jaw = self.env.scene().map(|s| s.arms.iter().map(|a| a.jaw()).collect()).unwrap_or_default();
        PanelState {
            task: self.task.name().into(),
            policy: self.source.name(),
            seed: self.seed,
            step: self.env.t(),
            done: self.env.t() >= MAX_STEPS,
            episode_return: self.episode_return,
            success: self.success,
            jaw,
            action: self.action.clone(),
            demo_matches_file: self.demo_matches_file,
        }
    }

    /// The normaliser the search uses: the acting network's, else the shipped policy's, else
    /// the dropped one's, else statistics of the demo states themselves.
    fn key_space(&self) -> KeySpace {
        match self.source {
            Source::Dropped => KeySpace::Dropped,
            _ if self.shipped.is_some() => KeySpace::Shipped,
            _ if self.dropped.is_some() => KeySpace::Dropped,
            _ => KeySpace::DemoStates,
        }
    }

    fn key_policy(&self, space: KeySpace) -> Option<&Policy> {
        match space {
            KeySpace::Shipped => self.shipped.as_ref(),
            KeySpace::Dropped => self.dropped.as_ref(),
            KeySpace::DemoStates => None,
        }
    }

    fn ensure_matcher(&mut self) {
        let space = self.key_space();
        if self.index.as_ref().is_some_and(|m| m.space == space) {
            return;
        }
        let Some(d) = &self.demos else { return };
        let (om, os, gm, gs) = match self.key_policy(space) {
            Some(p) => (p.obs_mean.clone(), p.obs_std.clone(), p.goal_mean.clone(), p.goal_std.clone()),
            None => {
                let (mut on, mut gn) = (Normalizer::new(self.task.obs_dim()), Normalizer::new(3));
                on.update(&d.observation);
                gn.update(&d.desired_goal);
                let (om, os) = on.stats_f32();
                let (gm, gs) = gn.stats_f32();
                (om, os, gm, gs)
            }
        };
        let (keys, dim) = demo_keys(d, (&om, &os), (&gm, &gs), MatchSpace::ObsGoal);
        let matcher = Matcher::new(keys, dim, KnnBackend::Auto);
        self.index = Some(DemoIndex { space, matcher, obs_mean: om, obs_std: os, goal_mean: gm, goal_std: gs });
    }

    pub fn nearest(&mut self) -> Matches {
        let key = (self.episode_counter, self.env.t(), self.k);
        if let Some((k, m)) = &self.cached_matches {
            if *k == key {
                return m.clone();
            }
        }
        let m = self.search();
        self.cached_matches = Some((key, m.clone()));
        m
    }

    fn search(&mut self) -> Matches {
        self.ensure_matcher();
        let space = self.key_space();
        let empty = Matches { rows: vec![], space: String::new(), pseudo_action: None, policy_action: None };
        let (Some(index), Some(scene)) = (&self.index, self.env.scene()) else { return empty };
        let obs = scene.observe();
        let mut q = vec![];
        normalize_into(&obs.observation, &index.obs_mean, &index.obs_std, &mut q);
        normalize_into(&obs.desired_goal, &index.goal_mean, &index.goal_std, &mut q);
        let matcher = &index.matcher;
        let found = matcher.nearest(&q, self.k);
        let rows = found
            .iter()
            .map(|&(d2, i)| MatchRow {
                episode: i / STATES_PER_EPISODE,
                step: i % STATES_PER_EPISODE,
                distance: d2.sqrt(),
            })
            .collect();
        let policy = self.key_policy(space);
        let pseudo_action = policy.map(|p| {
            let mut mean = vec![0.0f32; self.task.act_dim()];
            for &(_, i) in &found {
                for (m, a) in mean.iter_mut().zip(p.forward(matcher.key(i))) {
                    *m += a / found.len() as f32;
                }
            }
            mean
        });
        let policy_action = policy.map(|p| p.forward(&q));
        let space = match space {
            KeySpace::Shipped => "shipped",
            KeySpace::Dropped => "file",
            KeySpace::DemoStates => "demo states",
        };
        Matches { rows, space: space.into(), pseudo_action, policy_action }
    }

    /// Triangles to draw: the live scene (opaque), then the goal and the match ghosts
    /// (translucent). Returns the float count of the opaque part.
    pub fn triangles(&mut self, ghosts: bool, out: &mut Vec<f32>) -> usize {
        out.clear();
        let (Some(meshes), Some(scene)) = (&self.meshes, self.env.scene()) else { return 0 };
        meshes.live(scene, self.task, out);
        let opaque = out.len();
        goal_sphere(scene.goal, out);
        if ghosts && self.demos.is_some() {
            let rows = self.nearest().rows;
            let (Some(meshes), Some(scene), Some(d)) = (&self.meshes, self.env.scene(), &self.demos) else {
                return opaque;
            };
            let link = scene.waypoint_links[0];
            for r in rows {
                let g: Ghost = ghost_from_observation(self.task, d.observation(r.episode, r.step), &link);
                meshes.ghost(&g, self.task, 0.22, out);
            }
        }
        opaque
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn demo_bytes(task: Task) -> Vec<u8> {
        let set = acssil_core::demos::collect(task, 3, 4, false, &mut |_, _| {}).unwrap();
        acssil_core::io::demos::to_bytes(&set).unwrap()
    }

    #[test]
    fn the_expert_solves_needle_pick_in_the_playground() {
        let mut pg = Playground::new("needle-pick").unwrap();
        for _ in 0..60 {
            pg.step_state().unwrap();
        }
        let p = pg.panel();
        assert_eq!((p.step, p.done, p.policy.as_str()), (50, true, "expert"));
        assert!(p.success, "{p:?}");
    }

    #[test]
    fn demo_playback_reproduces_the_file() {
        let mut pg = Playground::new("gauze-retrieve").unwrap();
        pg.load_demo_file(&demo_bytes(Task::GauzeRetrieve)).unwrap();
        pg.start_demo(2).unwrap();
        for _ in 0..50 {
            pg.step_state().unwrap();
        }
        assert_eq!(pg.panel().demo_matches_file, Some(true));
        assert!(pg.start_demo(3).is_err());
    }

    #[test]
    fn matches_are_the_k_nearest_demo_states() {
        let mut pg = Playground::new("needle-pick").unwrap();
        assert!(pg.nearest().rows.is_empty(), "no demos, no matches");
        pg.load_demo_file(&demo_bytes(Task::NeedlePick)).unwrap();
        pg.set_k(4);
        let m = pg.nearest();
        assert_eq!(m.rows.len(), 4);
        assert_eq!(m.space, "demo states");
        assert!(m.rows.windows(2).all(|w| w[0].distance <= w[1].distance));
        // At reset every demo starts near the same pose: the nearest states are early steps.
        assert!(m.rows.iter().all(|r| r.step < 10), "{:?}", m.rows);
        let mut out = vec![];
        let opaque = pg.triangles(true, &mut out);
        assert!(opaque > 0 && out.len() > opaque, "ghosts and goal are drawn after the scene");
        assert_eq!(out.len() % (3 * crate::view::VERTEX_FLOATS), 0);
    }

    #[test]
    fn bad_files_are_refused_and_the_old_ones_kept() {
        let mut pg = Playground::new("needle-pick").unwrap();
        pg.load_demo_file(&demo_bytes(Task::NeedlePick)).unwrap();
        let err = pg.load_demo_file(&demo_bytes(Task::PegTransfer)).unwrap_err();
        assert!(err.contains("peg-transfer"), "{err}");
        assert_eq!(pg.demo_episodes(), 3);
        let err = pg.load_policy_file(b"not a safetensors file", false).unwrap_err();
        assert!(err.starts_with("policy refused"), "{err}");
        assert!(pg.select("file").is_err());
        assert!(pg.select("shipped").is_err());
        assert!(pg.select("teleport").is_err());
        assert_eq!(pg.panel().policy, "expert");
    }
}
