//! Expert demonstrations: collection with the scripted experts, and the two in-memory views.
//!
//! [`DemoSet`] is what the collector produces and the file stores (actions optional).
//! [`StateDemos`] is the state-only view SSIL reads: its type has no action field at all, so
//! no code path that takes it can look at a demonstrated action.

use crate::env::{expert::Expert, Env, Task, MAX_STEPS};
use crate::seed::{stream, Stream};

/// States per episode: the reset observation and one after each of the 50 steps.
pub const STATES_PER_EPISODE: usize = MAX_STEPS + 1;

/// Demonstrations with (optionally) their actions, flat row-major storage.
#[derive(Clone, Debug, PartialEq)]
pub struct DemoSet {
    pub task: Task,
    pub seed: u64,
    pub episodes: usize,
    /// Episodes run to collect them (failed ones are discarded).
    pub attempts: usize,
    /// [E, 51, obs_dim]
    pub observation: Vec<f32>,
    /// [E, 51, 3]
    pub achieved_goal: Vec<f32>,
    /// [E, 51, 3]
    pub desired_goal: Vec<f32>,
    /// [E, 50, act_dim], absent in state-only files.
    pub action: Option<Vec<f32>>,
}

/// The state-only view of a demo file: observations and goals, no actions.
#[derive(Clone, Debug, PartialEq)]
pub struct StateDemos {
    pub task: Task,
    pub episodes: usize,
    /// [E, 51, obs_dim]
    pub observation: Vec<f32>,
    /// [E, 51, 3]
    pub achieved_goal: Vec<f32>,
    /// [E, 51, 3]
    pub desired_goal: Vec<f32>,
}

impl StateDemos {
    /// Observation of episode `e` at step `t` (0..=50).
    pub fn observation(&self, e: usize, t: usize) -> &[f32] {
        let o = self.task.obs_dim();
        let i = (e * STATES_PER_EPISODE + t) * o;
        &self.observation[i..i + o]
    }

    /// Desired goal of episode `e` at step `t`.
    pub fn desired_goal(&self, e: usize, t: usize) -> &[f32] {
        let i = (e * STATES_PER_EPISODE + t) * 3;
        &self.desired_goal[i..i + 3]
    }
}

/// Keeps the first `n` episodes of `[E, per_episode, width]` rows.
fn keep_episodes(rows: &mut Vec<f32>, episodes: usize, n: usize) {
    let per = rows.len() / episodes.max(1);
    rows.truncate(n * per);
}

impl StateDemos {
    /// The first `n` episodes (`train.demo_episodes`); `n` at most the episodes held.
    pub fn first_episodes(mut self, n: usize) -> StateDemos {
        let n = n.min(self.episodes);
        for rows in [&mut self.observation, &mut self.achieved_goal, &mut self.desired_goal] {
            keep_episodes(rows, self.episodes, n);
        }
        self.episodes = n;
        self
    }
}

impl DemoSet {
    /// The first `n` episodes (`train.demo_episodes`); `n` at most the episodes held.
    pub fn first_episodes(mut self, n: usize) -> DemoSet {
        let n = n.min(self.episodes);
        for rows in [&mut self.observation, &mut self.achieved_goal, &mut self.desired_goal]
            .into_iter()
            .chain(self.action.as_mut())
        {
            keep_episodes(rows, self.episodes, n);
        }
        self.episodes = n;
        self
    }

    /// The episodes at `which`, in that order (repeats allowed), e.g. the ones a replay
    /// buffer still holds. Every index must be below `episodes`.
    pub fn episodes_at(&self, which: &[usize]) -> DemoSet {
        let gather = |rows: &[f32]| {
            let per = rows.len() / self.episodes.max(1);
            which.iter().flat_map(|&e| rows[e * per..(e + 1) * per].iter().copied()).collect()
        };
        DemoSet {
            episodes: which.len(),
            observation: gather(&self.observation),
            achieved_goal: gather(&self.achieved_goal),
            desired_goal: gather(&self.desired_goal),
            action: self.action.as_deref().map(gather),
            ..*self
        }
    }

    /// Drops the actions: the view SSIL may use.
    pub fn into_state_only(self) -> StateDemos {
        StateDemos {
            task: self.task,
            episodes: self.episodes,
            observation: self.observation,
            achieved_goal: self.achieved_goal,
            desired_goal: self.desired_goal,
        }
    }
}

/// What a learner is given of the demonstrations: by its method's guidance, never more.
#[derive(Clone, Debug, PartialEq)]
pub enum LearnerDemos {
    /// Methods without demo guidance.
    None,
    /// State-only methods: the view without an action field.
    States(StateDemos),
    /// Action-based methods: a set whose actions are present (checked when it is made).
    Actions(DemoSet),
}

impl LearnerDemos {
    /// The part of `set` that `method` may read: nothing, the state-only view, or the set
    /// with its actions (refused when it has none).
    pub fn for_method(
        method: crate::config::Method,
        set: DemoSet,
    ) -> Result<LearnerDemos, crate::learn::error::LearnError> {
        use crate::config::Guidance;
        match method.guidance() {
            Guidance::None => Ok(LearnerDemos::None),
            Guidance::StateOnly => Ok(LearnerDemos::States(set.into_state_only())),
            Guidance::Actions if set.action.is_some() => Ok(LearnerDemos::Actions(set)),
            Guidance::Actions => Err(crate::learn::error::LearnError::DemoActionsNeeded(method)),
        }
    }

    pub fn task(&self) -> Option<Task> {
        match self {
            LearnerDemos::None => None,
            LearnerDemos::States(d) => Some(d.task),
            LearnerDemos::Actions(d) => Some(d.task),
        }
    }
}

/// Why collection stopped short.
#[derive(Debug, thiserror::Error, PartialEq)]
pub enum CollectError {
    #[error("the {task} expert succeeded in only {got} of {attempts} episodes (wanted {wanted}); giving up")]
    TooManyFailures { task: Task, got: usize, wanted: usize, attempts: usize },
    #[error("episodes must be at least 1")]
    NoEpisodes,
}

/// Runs the expert until `episodes` episodes succeed at their final step, keeping only those.
/// Episode seeds come from the `Demos` stream of `seed`, so the same seed gives the same set.
/// `progress(kept, attempts)` is called after every episode.
pub fn collect(
    task: Task,
    episodes: usize,
    seed: u64,
    with_actions: bool,
    progress: &mut dyn FnMut(usize, usize),
) -> Result<DemoSet, CollectError> {
    let (o, a) = (task.obs_dim(), task.act_dim());
    let mut set = DemoSet {
        task,
        seed,
        episodes: 0,
        attempts: 0,
        observation: Vec::with_capacity(episodes * STATES_PER_EPISODE * o),
        achieved_goal: Vec::with_capacity(episodes * STATES_PER_EPISODE * 3),
        desired_goal: Vec::with_capacity(episodes * STATES_PER_EPISODE * 3),
        action: with_actions.then(|| Vec::with_capacity(episodes * MAX_STEPS * a)),
    };
    set.attempts = run_collection(task, episodes, seed, progress, &mut |_, ep| {
        set.episodes += 1;
        set.observation.extend_from_slice(&ep.observation);
        set.achieved_goal.extend_from_slice(&ep.achieved_goal);
        set.desired_goal.extend_from_slice(&ep.desired_goal);
        if let Some(acts) = set.action.as_mut() {
            acts.extend_from_slice(&ep.action);
        }
    })?;
    Ok(set)
}

/// The env seed of each of the first `episodes` demos that [`collect`] keeps for `seed`:
/// resetting an env with it and running the expert replays that demo bit for bit (the
/// playground's demo playback).
pub fn episode_seeds(task: Task, episodes: usize, seed: u64) -> Result<Vec<u64>, CollectError> {
    let mut seeds = Vec::with_capacity(episodes);
    run_collection(task, episodes, seed, &mut |_, _| {}, &mut |s, _| seeds.push(s))?;
    Ok(seeds)
}

/// One expert episode's states (51 each) and actions (50).
#[derive(Default)]
struct ExpertEpisode {
    observation: Vec<f32>,
    achieved_goal: Vec<f32>,
    desired_goal: Vec<f32>,
    action: Vec<f32>,
}

/// The collection loop: expert episodes from the `Demos` stream of `seed` until `episodes`
/// succeed at their final step; `keep(env_seed, episode)` gets each kept one. Returns the
/// number of attempts.
fn run_collection(
    task: Task,
    episodes: usize,
    seed: u64,
    progress: &mut dyn FnMut(usize, usize),
    keep: &mut dyn FnMut(u64, &ExpertEpisode),
) -> Result<usize, CollectError> {
    if episodes == 0 {
        return Err(CollectError::NoEpisodes);
    }
    let max_attempts = episodes * 4 + 20;
    let mut seeds = stream(seed, Stream::Demos);
    let mut env = Env::new(task);
    let (mut kept, mut attempts) = (0, 0);
    while kept < episodes {
        if attempts >= max_attempts {
            return Err(CollectError::TooManyFailures { task, got: kept, wanted: episodes, attempts });
        }
        attempts += 1;
        let env_seed = seeds.next_u64();
        let mut ep = ExpertEpisode::default();
        let mut obs = env.reset(env_seed);
        let mut expert = Expert::new(&env).expect("env was just reset");
        let mut success = false;
        for _ in 0..MAX_STEPS {
            ep.observation.extend_from_slice(&obs.observation);
            ep.achieved_goal.extend_from_slice(&obs.achieved_goal);
            ep.desired_goal.extend_from_slice(&obs.desired_goal);
            let action = expert.act(&obs);
            let step = env.step(&action).expect("the expert's actions are well formed");
            ep.action.extend_from_slice(&action);
            success = step.success;
            obs = step.obs;
        }
        ep.observation.extend_from_slice(&obs.observation);
        ep.achieved_goal.extend_from_slice(&obs.achieved_goal);
        ep.desired_goal.extend_from_slice(&obs.desired_goal);
        // Kept only on success at the final step (the metric the learner is judged by).
        if success {
            kept += 1;
            keep(env_seed, &ep);
        }
        progress(kept, attempts);
    }
    Ok(attempts)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn first_episodes_keeps_the_leading_episodes_whole() {
        let task = Task::NeedlePick;
        let (o, a) = (task.obs_dim(), task.act_dim());
        let rows = |e: usize, t: usize, w: usize| (0..e * t * w).map(|i| i as f32).collect::<Vec<_>>();
        let set = DemoSet {
            task,
            seed: 1,
            episodes: 3,
            attempts: 3,
            observation: rows(3, STATES_PER_EPISODE, o),
            achieved_goal: rows(3, STATES_PER_EPISODE, 3),
            desired_goal: rows(3, STATES_PER_EPISODE, 3),
            action: Some(rows(3, MAX_STEPS, a)),
        };
        let two = set.clone().first_episodes(2);
        assert_eq!(two.episodes, 2);
        assert_eq!(two.observation[..], set.observation[..2 * STATES_PER_EPISODE * o]);
        assert_eq!(two.desired_goal[..], set.desired_goal[..2 * STATES_PER_EPISODE * 3]);
        assert_eq!(two.action.as_ref().unwrap()[..], set.action.as_ref().unwrap()[..2 * MAX_STEPS * a]);
        let states = set.clone().into_state_only().first_episodes(1);
        assert_eq!((states.episodes, states.observation.len()), (1, STATES_PER_EPISODE * o));
        assert_eq!(set.clone().first_episodes(9), set, "more than held keeps them all");

        let picked = set.episodes_at(&[2, 0]);
        assert_eq!(picked.episodes, 2);
        let per = STATES_PER_EPISODE * o;
        assert_eq!(picked.observation[..per], set.observation[2 * per..3 * per]);
        assert_eq!(picked.observation[per..], set.observation[..per]);
        let per = MAX_STEPS * a;
        let (got, all) = (picked.action.as_ref().unwrap(), set.action.as_ref().unwrap());
        assert_eq!((&got[..per], &got[per..]), (&all[2 * per..3 * per], &all[..per]));
        assert_eq!(set.episodes_at(&[0, 1, 2]), set, "every episode in order is the set");
    }
}
