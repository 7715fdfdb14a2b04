//! Whole-episode rollouts reduced to a digest: the check that native and wasm32 builds
//! simulate the same trajectories bit for bit.

use serde::{Deserialize, Serialize};

use crate::env::{expert::Expert, Env, GoalObs, Task, MAX_STEPS};
use crate::learn::policy::Policy;
use crate::seed::{stream, Stream};

/// Which actions drive a digest rollout.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum DigestPolicy {
    Expert,
    /// Uniform actions from the `Actions` stream of the episode seed.
    Random,
}

/// What drives an evaluation episode: an exported policy, the scripted expert, or uniform
/// random actions (from the `Actions` stream of the episode's seed, as digests draw them).
#[derive(Clone, Copy)]
pub enum Driver<'a> {
    Policy(&'a Policy),
    /// The policy with training's exploration noise, clip(π(s) + σ N(0, I), -1, 1), drawn
    /// from the `Noise` stream of the episode's seed: how a policy fares while it explores.
    NoisyPolicy(&'a Policy, f32),
    Expert,
    Random,
}

impl Driver<'_> {
    /// The action source for the episode `env` was just reset to with `episode_seed`.
    pub fn for_episode(&self, env: &Env, episode_seed: u64) -> impl FnMut(&GoalObs) -> Vec<f32> + '_ {
        // Only the expert driver needs the expert's waypoints: a trained policy's evaluation
        // (every 10K steps in training) does not build them.
        let mut expert = matches!(self, Driver::Expert).then(|| Expert::new(env).expect("env was just reset"));
        let mut noise = stream(episode_seed, Stream::Actions);
        let mut exploration = stream(episode_seed, Stream::Noise);
        let act_dim = env.task().act_dim();
        move |obs: &GoalObs| match self {
            Driver::Policy(p) => p.act(&obs.observation, &obs.desired_goal),
            Driver::NoisyPolicy(p, sigma) => p.explore(&obs.observation, &obs.desired_goal, *sigma, &mut exploration),
            Driver::Expert => expert.as_mut().expect("built above for the expert driver").act(obs),
            Driver::Random => (0..act_dim).map(|_| noise.uniform(-1.0, 1.0)).collect(),
        }
    }
}

/// One episode, summarised: an FNV-1a hash over the bit patterns of every observation, goal
/// and reward, plus the first and last observations in the clear for readable diffs.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct RolloutDigest {
    pub task: Task,
    pub seed: u64,
    pub policy: DigestPolicy,
    /// Hex, so that JSON readers without 64-bit integers keep it exact.
    pub hash: String,
    pub success: bool,
    pub first_observation: Vec<f32>,
    pub final_observation: Vec<f32>,
}

struct Fnv(u64);

impl Fnv {
    fn eat(&mut self, values: &[f32]) {
        for v in values {
            for b in v.to_bits().to_le_bytes() {
                self.0 ^= b as u64;
                self.0 = self.0.wrapping_mul(0x0000_0100_0000_01b3);
            }
        }
    }
}

/// Runs one 50-step episode of `task` from `seed` and digests it.
pub fn digest(task: Task, seed: u64, policy: DigestPolicy) -> RolloutDigest {
    let mut env = Env::new(task);
    let mut obs = env.reset(seed);
    let driver = match policy {
        DigestPolicy::Expert => Driver::Expert,
        DigestPolicy::Random => Driver::Random,
    };
    let mut act = driver.for_episode(&env, seed);
    let mut fnv = Fnv(0xcbf2_9ce4_8422_2325);
    let first_observation = obs.observation.clone();
    let mut success = false;
    for _ in 0..MAX_STEPS {
        fnv.eat(&obs.observation);
        fnv.eat(&obs.achieved_goal);
        fnv.eat(&obs.desired_goal);
        let action = act(&obs);
        let step = env.step(&action).expect("well-formed action");
        fnv.eat(&[step.reward]);
        success = step.success;
        obs = step.obs;
    }
    fnv.eat(&obs.observation);
    RolloutDigest {
        task,
        seed,
        policy,
        hash: format!("{:016x}", fnv.0),
        success,
        first_observation,
        final_observation: obs.observation,
    }
}

/// The digests the cross-platform fixture holds: every task, both policies.
pub fn fixture_digests() -> Vec<RolloutDigest> {
    let mut v = vec![];
    for task in Task::ALL {
        for policy in [DigestPolicy::Expert, DigestPolicy::Random] {
            v.push(digest(task, 7, policy));
        }
    }
    v
}

/// What [`time_episodes`] measured.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct EpisodeTiming {
    /// Seconds spent stepping and resetting.
    pub stepping: f64,
    pub resetting: f64,
    pub steps: usize,
    /// Episodes that ended in success.
    pub successes: usize,
}

/// Seconds spent stepping and resetting `env` over `episodes` full episodes, the steps taken
/// and the successes; the policy's own time is left out. `now()` is the caller's clock in
/// seconds (`Instant` natively, `performance.now()` in the browser), so `acssil bench env`
/// and the wasm benchmark time the same loop.
pub fn time_episodes(
    env: &mut Env,
    policy: DigestPolicy,
    episodes: usize,
    seed: u64,
    now: &dyn Fn() -> f64,
) -> EpisodeTiming {
    let mut seeds = stream(seed, Stream::Env);
    let mut noise = stream(seed, Stream::Actions);
    let (mut stepping, mut resetting, mut steps, mut successes) = (0.0, 0.0, 0, 0);
    let mut action = vec![0.0f32; env.task().act_dim()];
    for _ in 0..episodes {
        let t0 = now();
        let mut obs = env.reset(seeds.next_u64());
        resetting += now() - t0;
        let mut expert = Expert::new(env).expect("env was just reset");
        let mut success = false;
        for _ in 0..MAX_STEPS {
            match policy {
                DigestPolicy::Expert => action = expert.act(&obs),
                DigestPolicy::Random => action.iter_mut().for_each(|a| *a = noise.uniform(-1.0, 1.0)),
            }
            let t0 = now();
            let step = env.step(&action).expect("well-formed action");
            stepping += now() - t0;
            steps += 1;
            success = step.success;
            obs = step.obs;
        }
        successes += success as usize;
    }
    EpisodeTiming { stepping, resetting, steps, successes }
}
