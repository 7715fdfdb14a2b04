//! Evaluation: deterministic episodes on the seeds of the `Eval` stream.

use crate::env::{Env, Task, MAX_STEPS};
use crate::learn::policy::Policy;
use crate::rollout::Driver;
use crate::seed::{stream, Stream};

/// One step of an evaluation episode, for traces.
pub struct EvalStep<'a> {
    pub episode: usize,
    pub t: usize,
    pub observation: &'a [f32],
    pub desired_goal: &'a [f32; 3],
    pub action: &'a [f32],
    pub reward: f32,
    pub success: bool,
}

/// Runs `episodes` deterministic episodes of `task` driven by `driver` with seeds from the
/// `Eval` stream of `seed` (the same episodes at every evaluation), calling `on_step` after
/// each step. Returns (success rate at the final step, mean return), or the env's refusal of
/// an action (a policy whose finite weights still overflow to NaN).
pub fn evaluate_with(
    task: Task,
    driver: Driver<'_>,
    episodes: usize,
    seed: u64,
    on_step: &mut dyn FnMut(EvalStep<'_>),
) -> core::result::Result<(f64, f64), crate::env::EnvError> {
    let mut env = Env::new(task);
    let (mut wins, mut total) = (0usize, 0.0f64);
    for episode in 0..episodes {
        let episode_seed = eval_episode_seed(seed, episode);
        let mut obs = env.reset(episode_seed);
        let mut act = driver.for_episode(&env, episode_seed);
        let mut success = false;
        for t in 0..MAX_STEPS {
            let action = act(&obs);
            let step = env.step(&action)?;
            on_step(EvalStep {
                episode,
                t,
                observation: &obs.observation,
                desired_goal: &obs.desired_goal,
                action: &action,
                reward: step.reward,
                success: step.success,
            });
            total += step.reward as f64;
            success = step.success;
            obs = step.obs;
        }
        wins += success as usize;
    }
    Ok((wins as f64 / episodes.max(1) as f64, total / episodes.max(1) as f64))
}

/// The env seed of evaluation episode `episode` under `seed`: the `episode`-th draw of the
/// seed's Eval stream. The playground resets with it, so its episode for seed s is episode 0
/// of `acssil eval --seed s`.
pub fn eval_episode_seed(seed: u64, episode: usize) -> u64 {
    let mut seeds = stream(seed, Stream::Eval);
    (0..episode).for_each(|_| {
        seeds.next_u64();
    });
    seeds.next_u64()
}

/// `evaluate_with` without a trace.
pub fn evaluate(policy: &Policy, episodes: usize, seed: u64) -> core::result::Result<(f64, f64), crate::env::EnvError> {
    evaluate_with(policy.task, Driver::Policy(policy), episodes, seed, &mut |_| {})
}
