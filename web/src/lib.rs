//! The wasm face of acssil: core's scenes, stepped from JavaScript, the playground's state
//! (`playground`), what it draws (`view`) and the wgpu renderer (`render`, browser only).
//! The browser tests run it in headless Chromium.

use acssil_core::env::{expert::Expert, Env, Task};
use acssil_core::rollout::{digest, time_episodes, DigestPolicy};
use wasm_bindgen::prelude::*;

pub mod playground;
#[cfg(target_arch = "wasm32")]
pub mod render;
pub mod view;

pub use playground::Playground;

pub(crate) fn js_error(e: impl std::fmt::Display) -> JsValue {
    JsValue::from_str(&e.to_string())
}

/// One environment, driven from JavaScript.
#[wasm_bindgen]
pub struct WebEnv {
    env: Env,
    expert: Option<Expert>,
}

#[wasm_bindgen]
impl WebEnv {
    /// A new environment of the task named `task` (`needle-pick`, ...).
    #[wasm_bindgen(constructor)]
    pub fn new(task: &str) -> Result<WebEnv, JsValue> {
        let task: Task = task.parse().map_err(js_error)?;
        Ok(WebEnv { env: Env::new(task), expert: None })
    }

    /// Starts an episode; returns `{observation, achieved_goal, desired_goal}`.
    pub fn reset(&mut self, seed: u64) -> Result<JsValue, JsValue> {
        let obs = self.env.reset(seed);
        self.expert = Expert::new(&self.env);
        serde_wasm_bindgen::to_value(&obs).map_err(js_error)
    }

    /// One step; returns `{obs, reward, success, truncated}` or throws on a bad action.
    pub fn step(&mut self, action: Vec<f32>) -> Result<JsValue, JsValue> {
        let step = self.env.step(&action).map_err(js_error)?;
        serde_wasm_bindgen::to_value(&step).map_err(js_error)
    }

    /// The scripted expert's action for the current state.
    pub fn expert_action(&mut self) -> Result<Vec<f32>, JsValue> {
        let scene = self.env.scene().ok_or_else(|| js_error("reset first"))?;
        let obs = scene.observe();
        let expert = self.expert.as_mut().ok_or_else(|| js_error("reset first"))?;
        Ok(expert.act(&obs))
    }
}

/// Env steps per second over `episodes` expert episodes with resets, timed by the page's
/// clock around the same loop as `acssil bench env` (`steps_per_s_with_reset`).
#[wasm_bindgen]
pub fn bench_env(task: &str, episodes: usize, seed: u64, now: &js_sys::Function) -> Result<f64, JsValue> {
    let task: Task = task.parse().map_err(js_error)?;
    let clock = || now.call0(&JsValue::NULL).ok().and_then(|v| v.as_f64()).unwrap_or(0.0) / 1000.0;
    let t = time_episodes(&mut Env::new(task), DigestPolicy::Expert, episodes.max(1), seed, &clock);
    Ok(t.steps as f64 / (t.stepping + t.resetting).max(1e-9))
}

/// The digest of one expert (`policy = "expert"`) or random rollout, as a JS object.
#[wasm_bindgen]
pub fn rollout_digest(task: &str, seed: u64, policy: &str) -> Result<JsValue, JsValue> {
    let task: Task = task.parse().map_err(js_error)?;
    let policy = match policy {
        "expert" => DigestPolicy::Expert,
        "random" => DigestPolicy::Random,
        other => return Err(js_error(format!("unknown policy '{other}'; use expert or random"))),
    };
    serde_wasm_bindgen::to_value(&digest(task, seed, policy)).map_err(js_error)
}
