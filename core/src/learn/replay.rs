//! Replay of whole episodes with HER "future" relabelling (ac-ssil.md; DEX's HERSampler).
//!
//! Storage per episode: obs[T+1], ag[T+1], g[T], actions[T], with T = 50, flat in f32.
//! Sampling: an episode uniformly, t ~ U{0..T-1}; with probability p = 0.8 the goal becomes
//! ag[t'] with t' = t + 1 + floor(U * (T - t)), so t' ∈ [t+1, T]: with t = 3 and T = 50 the
//! future goal is drawn from ag[4..=50]. The reward is recomputed with the task's rule on
//! (ag[t+1], g).

use serde::{Deserialize, Serialize};

use crate::demos::{StateDemos, STATES_PER_EPISODE};
use crate::env::{compute_reward, Task, MAX_STEPS};
use crate::seed::Rng32;

const T: usize = MAX_STEPS;

/// One episode as the learner sees it.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct Episode {
    /// [T+1, O]
    pub obs: Vec<f32>,
    /// [T+1, 3]
    pub ag: Vec<f32>,
    /// [T, 3]
    pub g: Vec<f32>,
    /// [T, A]
    pub actions: Vec<f32>,
}

impl Episode {
    /// Demo episode `e` in this layout (goals of steps 0..50; no actions).
    pub fn demo_states(d: &StateDemos, e: usize) -> Episode {
        Episode::from_demo_arrays(d.task, &d.observation, &d.achieved_goal, &d.desired_goal, e)
    }

    /// Episode `e` of flat [E, 51, ·] demo arrays, without actions; g is the first 50 goals.
    pub fn from_demo_arrays(task: Task, observation: &[f32], achieved: &[f32], desired: &[f32], e: usize) -> Episode {
        let o = task.obs_dim();
        let s = STATES_PER_EPISODE;
        Episode {
            obs: observation[e * s * o..(e + 1) * s * o].to_vec(),
            ag: achieved[e * s * 3..(e + 1) * s * 3].to_vec(),
            g: desired[e * s * 3..(e * s + MAX_STEPS) * 3].to_vec(),
            actions: vec![],
        }
    }
}

/// A sampled minibatch, row-major.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct Batch {
    pub obs: Vec<f32>,
    pub obs_next: Vec<f32>,
    pub goal: Vec<f32>,
    pub actions: Vec<f32>,
    /// a[t+1] of each row (`Sampler::HerSeq` only; empty otherwise).
    pub actions_next: Vec<f32>,
    pub rewards: Vec<f32>,
}

/// Which transitions a minibatch draws (DEX's `her` and `her_seq` samplers).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Sampler {
    /// t ~ U{0..T-1}.
    Her,
    /// t ~ U{0..T-2}, with the next step's action: DEX's sampler, for replay and demo batches
    /// and the normaliser update alike.
    HerSeq,
}

impl Sampler {
    /// How many steps t is drawn from.
    fn steps(self) -> usize {
        match self {
            Sampler::Her => T,
            Sampler::HerSeq => T - 1,
        }
    }
}

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Replay {
    pub task: Task,
    /// Capacity in episodes.
    pub capacity: usize,
    pub size: usize,
    /// Episodes stored so far (FIFO while filling, then a random slot is replaced, as DEX).
    pub stored: u64,
    /// The first `pinned` episodes are never replaced (`replay.keep_demos`); 0 is DEX's rule.
    #[serde(default)]
    pub pinned: usize,
    /// Per slot: it holds a demo episode (stored with `store_demo`, until an agent episode
    /// replaces it). The inverse-dynamics model learns from the other slots only.
    #[serde(default)]
    pub demo: Vec<bool>,
    pub obs: Vec<f32>,
    pub ag: Vec<f32>,
    pub g: Vec<f32>,
    pub actions: Vec<f32>,
}

impl Replay {
    /// `capacity_transitions` / 50 episodes.
    pub fn new(task: Task, capacity_transitions: usize) -> Replay {
        let capacity = (capacity_transitions / T).max(1);
        Replay {
            task,
            capacity,
            size: 0,
            stored: 0,
            pinned: 0,
            demo: vec![],
            obs: vec![],
            ag: vec![],
            g: vec![],
            actions: vec![],
        }
    }

    /// Refuses a restored buffer whose counters and arrays disagree (a corrupt checkpoint),
    /// before any slice of it is taken.
    pub fn check(&self) -> Result<(), String> {
        let (o, a) = self.dims();
        let n = self.size;
        if n > self.capacity || self.pinned > n || self.demo.len() > n || (self.stored as u128) < n as u128 {
            return Err(format!(
                "replay counters disagree: {n} episodes held of {} slots, {} pinned, {} demo flags, {} stored",
                self.capacity,
                self.pinned,
                self.demo.len(),
                self.stored
            ));
        }
        for (name, len, per_episode) in [
            ("replay.obs", self.obs.len(), (T + 1) * o),
            ("replay.ag", self.ag.len(), (T + 1) * 3),
            ("replay.g", self.g.len(), T * 3),
            ("replay.actions", self.actions.len(), T * a),
        ] {
            if len != n * per_episode {
                return Err(format!("{name} holds {len} values; {n} episodes of this task hold {}", n * per_episode));
            }
        }
        Ok(())
    }

    fn dims(&self) -> (usize, usize) {
        (self.task.obs_dim(), self.task.act_dim())
    }

    /// Stores an agent episode.
    pub fn store(&mut self, ep: &Episode, rng: &mut Rng32) {
        self.store_marked(ep, false, rng);
    }

    /// Stores a demo episode (marked in `demo`); the same slot rule as `store`.
    pub fn store_demo(&mut self, ep: &Episode, rng: &mut Rng32) {
        self.store_marked(ep, true, rng);
    }

    fn store_marked(&mut self, ep: &Episode, is_demo: bool, rng: &mut Rng32) {
        let (o, a) = self.dims();
        // Checkpoints from before the flags: their slots count as agent episodes.
        self.demo.resize(self.size, false);
        let slot = if self.size < self.capacity {
            self.size += 1;
            self.demo.push(is_demo);
            self.obs.extend_from_slice(&ep.obs);
            self.ag.extend_from_slice(&ep.ag);
            self.g.extend_from_slice(&ep.g);
            self.actions.extend_from_slice(&ep.actions);
            None
        } else {
            Some(self.pinned + rng.below((self.capacity - self.pinned) as u32) as usize)
        };
        if let Some(i) = slot {
            self.demo[i] = is_demo;
            self.obs[i * (T + 1) * o..(i + 1) * (T + 1) * o].copy_from_slice(&ep.obs);
            self.ag[i * (T + 1) * 3..(i + 1) * (T + 1) * 3].copy_from_slice(&ep.ag);
            self.g[i * T * 3..(i + 1) * T * 3].copy_from_slice(&ep.g);
            self.actions[i * T * a..(i + 1) * T * a].copy_from_slice(&ep.actions);
        }
        self.stored += 1;
    }

    /// Whether slot `e` holds a demo episode.
    pub fn is_demo(&self, e: usize) -> bool {
        self.demo.get(e).copied().unwrap_or(false)
    }

    /// The slots that hold the agent's own episodes.
    pub fn agent_slots(&self) -> Vec<usize> {
        (0..self.size).filter(|&e| !self.is_demo(e)).collect()
    }

    /// Observations [T+1, O] of slot `e`.
    pub fn episode_obs(&self, e: usize) -> &[f32] {
        let o = self.task.obs_dim();
        &self.obs[e * (T + 1) * o..(e + 1) * (T + 1) * o]
    }

    /// Overwrites the actions [T, A] of slot `e` (the inferred labels of a demo episode).
    pub fn set_episode_actions(&mut self, e: usize, actions: &[f32]) {
        let a = self.task.act_dim();
        self.actions[e * T * a..(e + 1) * T * a].copy_from_slice(actions);
    }

    /// Keeps the first `n` episodes from ever being replaced. Refused when they would leave
    /// no slot to replace.
    pub fn pin(&mut self, n: usize) -> Result<(), String> {
        if n >= self.capacity {
            return Err(format!(
                "replay.keep_demos: the {n} demo episodes fill the whole buffer ({} episodes); raise replay.capacity",
                self.capacity
            ));
        }
        self.pinned = n.min(self.size);
        Ok(())
    }

    /// The demo episodes of `set` with their actions, as DEX's demo buffer holds them.
    pub fn from_demos(set: &crate::demos::DemoSet) -> Option<Replay> {
        let actions = set.action.as_ref()?;
        let a = set.task.act_dim();
        let mut replay = Replay::new(set.task, set.episodes.max(1) * T);
        let mut unused = Rng32::from_seed(0); // no slot is ever replaced: capacity = episodes
        for e in 0..set.episodes {
            let mut ep =
                Episode::from_demo_arrays(set.task, &set.observation, &set.achieved_goal, &set.desired_goal, e);
            ep.actions = actions[e * T * a..(e + 1) * T * a].to_vec();
            replay.store(&ep, &mut unused);
        }
        Some(replay)
    }

    /// The demo states of `d` as a buffer to draw HER-relabelled states from (AMP's expert
    /// batches). The file's actions never reach it: its action slots hold zeros, which no
    /// state-only learner reads.
    pub fn from_demo_states(d: &StateDemos) -> Replay {
        let mut replay = Replay::new(d.task, d.episodes.max(1) * T);
        let mut unused = Rng32::from_seed(0); // capacity = episodes: no slot is replaced
        for e in 0..d.episodes {
            let mut ep = Episode::demo_states(d, e);
            ep.actions = vec![0.0; T * d.task.act_dim()];
            replay.store(&ep, &mut unused);
        }
        replay
    }

    /// Draws (episode, t, t_goal) index triples; t_goal = None keeps the episode's goal.
    pub fn sample_indices(size: usize, n: usize, future_p: f32, rng: &mut Rng32) -> Vec<(usize, usize, Option<usize>)> {
        Self::sample_indices_with(Sampler::Her, size, n, future_p, rng)
    }

    /// `sample_indices` with t drawn as `sampler` draws it.
    pub fn sample_indices_with(
        sampler: Sampler,
        size: usize,
        n: usize,
        future_p: f32,
        rng: &mut Rng32,
    ) -> Vec<(usize, usize, Option<usize>)> {
        (0..n)
            .map(|_| {
                let e = rng.below(size as u32) as usize;
                let t = rng.below(sampler.steps() as u32) as usize;
                let future = (rng.unit() < future_p).then(|| future_index(t, rng.unit()));
                (e, t, future)
            })
            .collect()
    }

    /// A HER-relabelled minibatch of `n` transitions.
    pub fn sample(&self, n: usize, future_p: f32, rng: &mut Rng32) -> Batch {
        self.sample_with(Sampler::Her, n, future_p, rng)
    }

    /// `sample` with `sampler`'s transitions.
    pub fn sample_with(&self, sampler: Sampler, n: usize, future_p: f32, rng: &mut Rng32) -> Batch {
        let (o, a) = self.dims();
        let mut b = Batch::default();
        for (e, t, future) in Self::sample_indices_with(sampler, self.size, n, future_p, rng) {
            let at = |t: usize| e * (T + 1) + t;
            b.obs.extend_from_slice(&self.obs[at(t) * o..(at(t) + 1) * o]);
            b.obs_next.extend_from_slice(&self.obs[at(t + 1) * o..(at(t + 1) + 1) * o]);
            b.actions.extend_from_slice(&self.actions[(e * T + t) * a..(e * T + t + 1) * a]);
            if sampler == Sampler::HerSeq {
                b.actions_next.extend_from_slice(&self.actions[(e * T + t + 1) * a..(e * T + t + 2) * a]);
            }
            let goal: [f32; 3] = match future {
                Some(tf) => self.ag[at(tf) * 3..at(tf) * 3 + 3].try_into().expect("3"),
                None => self.g[(e * T + t) * 3..(e * T + t) * 3 + 3].try_into().expect("3"),
            };
            let ag_next: [f32; 3] = self.ag[at(t + 1) * 3..at(t + 1) * 3 + 3].try_into().expect("3");
            b.rewards.push(compute_reward(&ag_next, &goal, self.task));
            b.goal.extend_from_slice(&goal);
        }
        b
    }
}

/// t' = t + 1 + floor(u * (T - t)) ∈ [t+1, T] for u ∈ [0, 1).
pub fn future_index(t: usize, u: f32) -> usize {
    (t + 1 + (u * (T - t) as f32) as usize).min(T)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn future_index_worked_numbers() {
        // t = 3, T = 50: u = 0 gives 4, u -> 1 gives 50.
        assert_eq!(future_index(3, 0.0), 4);
        assert_eq!(future_index(3, 0.999_999), 50);
        assert_eq!(future_index(3, 0.5), 3 + 1 + 23);
        assert_eq!(future_index(49, 0.7), 50, "the last step can only look at the final state");
    }

    fn toy_episode(k: f32, task: Task) -> Episode {
        let (o, a) = (task.obs_dim(), task.act_dim());
        Episode {
            obs: (0..(T + 1) * o).map(|i| k + (i / o) as f32).collect(),
            ag: (0..(T + 1) * 3).map(|i| k + (i / 3) as f32).collect(),
            g: vec![-1000.0; T * 3],
            actions: (0..T * a).map(|i| (i / a) as f32).collect(),
        }
    }

    #[test]
    fn her_batch_is_consistent() {
        let task = Task::NeedlePick;
        let mut r = Replay::new(task, 500);
        let mut rng = Rng32::from_seed(4);
        for k in 0..3 {
            r.store(&toy_episode(1000.0 * k as f32, task), &mut rng);
        }
        let b = r.sample(2000, 0.8, &mut rng);
        let mut relabelled = 0;
        for i in 0..2000 {
            let obs = b.obs[i * 19];
            let next = b.obs_next[i * 19];
            assert_eq!(next, obs + 1.0, "s' follows s");
            let t = (obs % 1000.0) as usize;
            assert_eq!(b.actions[i * 5], t as f32);
            let g = b.goal[i * 3];
            if g != -1000.0 {
                relabelled += 1;
                let tf = (g % 1000.0) as usize;
                assert!(tf > t && tf <= T, "future goal from t+1..=T");
                // The goal equals ag[t+1] exactly when t' = t + 1: reward 0 then, else -1.
                assert_eq!(b.rewards[i], if tf == t + 1 { 0.0 } else { -1.0 });
            } else {
                assert_eq!(b.rewards[i], -1.0);
            }
        }
        let p = relabelled as f64 / 2000.0;
        assert!((p - 0.8).abs() < 0.03, "relabelled fraction {p}");
    }

    #[test]
    fn her_seq_batch_stops_a_step_early_and_carries_the_next_action() {
        let task = Task::NeedlePick;
        let mut r = Replay::new(task, 500);
        let mut rng = Rng32::from_seed(6);
        r.store(&toy_episode(0.0, task), &mut rng);
        let b = r.sample_with(Sampler::HerSeq, 3000, 0.8, &mut rng);
        let ts: Vec<usize> = (0..3000).map(|i| b.obs[i * 19] as usize).collect();
        assert_eq!(*ts.iter().max().unwrap(), T - 2, "t ~ U{{0..T-2}}");
        assert_eq!(*ts.iter().min().unwrap(), 0);
        for (i, t) in ts.iter().enumerate() {
            assert_eq!(b.actions[i * 5], *t as f32);
            assert_eq!(b.actions_next[i * 5], (*t + 1) as f32, "a[t+1]");
        }
        assert!(r.sample(10, 0.8, &mut rng).actions_next.is_empty(), "her carries no next action");
    }

    #[test]
    fn full_buffer_replaces_a_random_slot() {
        let task = Task::GauzeRetrieve;
        let mut r = Replay::new(task, 100); // 2 episodes
        let mut rng = Rng32::from_seed(5);
        for k in 0..5 {
            r.store(&toy_episode(k as f32 * 1000.0, task), &mut rng);
        }
        assert_eq!((r.size, r.stored), (2, 5));
        assert_eq!(r.obs.len(), 2 * 51 * 19);
    }

    #[test]
    fn pinned_episodes_are_never_replaced() {
        let task = Task::GauzeRetrieve;
        let first_obs = |r: &Replay, e: usize| r.obs[e * 51 * 19];
        let mut r = Replay::new(task, 150); // 3 episodes
        let mut rng = Rng32::from_seed(5);
        r.store(&toy_episode(7000.0, task), &mut rng);
        r.pin(1).unwrap();
        let mut replaced = [false; 3];
        for k in 0..200 {
            r.store(&toy_episode(k as f32 * 10.0, task), &mut rng);
            for (e, seen) in replaced.iter_mut().enumerate() {
                *seen |= r.size == 3 && first_obs(&r, e) != 7000.0 && k > 1;
            }
        }
        assert_eq!(first_obs(&r, 0), 7000.0, "the pinned episode survives 200 stores");
        assert_eq!(replaced, [false, true, true], "the other slots are both replaced");
        // Pinning a full buffer would leave nothing to replace.
        let mut full = Replay::new(task, 50);
        full.store(&toy_episode(1.0, task), &mut rng);
        assert!(full.pin(1).unwrap_err().contains("raise replay.capacity"));
    }
}

/// Where an action-based method's demo buffer gets its actions.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum DemoLabels {
    /// The demo file's recorded actions (or no demo buffer with actions at all).
    Recorded,
    /// `replay.demos = "inferred"`: the inverse-dynamics model's labels, written before the
    /// first gradient iteration (`written` from then on) and re-written on its schedule.
    Inferred { written: bool },
}

impl DemoLabels {
    /// Refuses a demo batch before the model has labelled the demos: zeros are no actions.
    pub fn check_written(self, method: crate::config::Method) -> Result<(), crate::learn::error::LearnError> {
        match self {
            DemoLabels::Inferred { written: false } => Err(crate::learn::error::LearnError::Config(format!(
                "{method}'s demo actions are inferred, and the inverse-dynamics model has not labelled them yet"
            ))),
            _ => Ok(()),
        }
    }
}
