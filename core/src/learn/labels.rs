//! Sources of the imitation term's action labels, decided once when the learner is built.
//! SSIL's source holds `StateDemos`, which carry no actions: its labels can only come from
//! the target actor at demo states (paper eq. 7).

use candle_core::{Device, Tensor};

use crate::config::{MatchSpace, SsilConfig, SsilMemory};
use crate::demos::StateDemos;
use crate::env::GOAL_DIM;
use crate::learn::error::{LearnError, Result};
use crate::learn::knn::{demo_keys, Matcher};
use crate::learn::losses::softmin_propagate;
use crate::learn::mlp::Mlp;
use crate::learn::norm::Normalizer;
use crate::learn::replay::{Batch, Replay};
use crate::seed::Rng32;

/// Normalises (o, g) rows into the network's input rows.
pub type Inputs<'a> = dyn Fn(&[f32], &[f32]) -> Vec<f32> + 'a;

/// SSIL's pseudo labels from the demo states, in one of the two readings of eq. 7
/// (`ssil.memory`).
pub struct SsilLabels {
    demos: StateDemos,
    memory: Memory,
    cfg: SsilConfig,
}

enum Memory {
    /// Every demo state keyed in the learner's normalised space, and the k-NN search over them.
    Demos(Matcher),
    /// The demo states as a buffer that each iteration draws a HER-relabelled minibatch from
    /// (its action slots hold zeros, never read).
    Batch(Replay),
}

impl SsilLabels {
    /// Keys `demos` with the current normaliser statistics (`demos` memory).
    pub fn new(demos: StateDemos, cfg: &SsilConfig, obs_norm: &Normalizer, goal_norm: &Normalizer) -> SsilLabels {
        let memory = match cfg.memory {
            SsilMemory::Demos => Memory::Demos(keyed_matcher(&demos, cfg, obs_norm, goal_norm)),
            SsilMemory::Batch => Memory::Batch(Replay::from_demo_states(&demos)),
        };
        SsilLabels { demos, memory, cfg: cfg.clone() }
    }

    /// Re-keys the demo states in the current normalised space (the search index rebuilt);
    /// the batch memory keys each minibatch as it is drawn.
    pub fn rekey(&mut self, obs_norm: &Normalizer, goal_norm: &Normalizer) {
        if let Memory::Demos(matcher) = &mut self.memory {
            *matcher = keyed_matcher(&self.demos, &self.cfg, obs_norm, goal_norm);
        }
    }

    /// The search over every demo state (`demos` memory); None for the batch memory.
    pub fn matcher(&self) -> Option<&Matcher> {
        match &self.memory {
            Memory::Demos(matcher) => Some(matcher),
            Memory::Batch(_) => None,
        }
    }

    /// The batch reading's minibatch of demo states, HER-relabelled as the replay's is.
    pub fn demo_batch(&self, n: usize, future_p: f32, rng: &mut Rng32) -> Option<Batch> {
        match &self.memory {
            Memory::Batch(replay) => Some(replay.sample(n, future_p, rng)),
            Memory::Demos(_) => None,
        }
    }

    /// The batch reading of eq. 7 (the DEX code's k-NN with the target actor's values):
    /// a_SSIL(s) = Σ_j softmin(d)_j π'(s_E,j) over the K keys s_E of `demo` nearest to s, and
    /// a_SSIL(s') the same over its next states s'_E, for normalised query rows `s_rows` and
    /// `s2_rows`; a side given None is neither computed nor returned (Actor-SSIL needs no
    /// next-state labels). `inputs` normalises (o, g) rows into the network's input space.
    pub fn batch_labels(
        &self,
        target_actor: &Mlp,
        demo: &Batch,
        inputs: &Inputs,
        (s_rows, s2_rows): (Option<&[f32]>, Option<&[f32]>),
        device: &Device,
    ) -> Result<(Option<Tensor>, Option<Tensor>)> {
        let task = self.demos.task;
        let (d, a) = (task.obs_dim() + GOAL_DIM, task.act_dim());
        if demo.obs.is_empty() {
            return Err(LearnError::Config("SSIL needs at least one demo state to match".into()));
        }
        // The keys of each wanted side, s_E then s'_E, and one target-actor forward for all.
        let sides = [(s_rows, &demo.obs), (s2_rows, &demo.obs_next)];
        let keys: Vec<f32> =
            sides.iter().filter(|(rows, _)| rows.is_some()).flat_map(|(_, obs)| inputs(obs, &demo.goal)).collect();
        let rows_in = keys.len() / d;
        let values = if rows_in == 0 {
            vec![]
        } else {
            let values = target_actor.forward_frozen(&Tensor::from_vec(keys.clone(), (rows_in, d), device)?)?.tanh()?;
            values.flatten_all()?.to_vec1::<f32>()?
        };
        let n = demo.obs.len() / task.obs_dim();
        let k = self.cfg.k_neighbours;
        let mut half = 0;
        let mut label = |rows: Option<&[f32]>| -> Result<Option<Tensor>> {
            let Some(rows) = rows else { return Ok(None) };
            let (keys, values) = (&keys[half * n * d..(half + 1) * n * d], &values[half * n * a..(half + 1) * n * a]);
            half += 1;
            Ok(Some(Tensor::from_vec(softmin_propagate(rows, keys, values, d, a, k), (rows.len() / d, a), device)?))
        };
        Ok((label(s_rows)?, label(s2_rows)?))
    }

    /// Eq. 7: a_SSIL(s) = (1/K) Σ_{s_E ∈ kNN(s)} π'(s_E), with the target actor and no
    /// gradient, for each batch of normalised [o, g] rows in `batches`. One target-actor
    /// forward covers every batch, over the distinct neighbours only (many queries share demo
    /// states), and seconds spent in the k-NN search come back beside.
    pub fn labels(
        &self,
        target_actor: &Mlp,
        batches: &[&[f32]],
        now: &dyn Fn() -> f64,
        device: &Device,
    ) -> Result<(Vec<Tensor>, f64)> {
        let Memory::Demos(matcher) = &self.memory else {
            return Err(LearnError::Config("ssil.memory = \"batch\" labels come from batch_labels".into()));
        };
        let task = self.demos.task;
        let d = task.obs_dim() + GOAL_DIM;
        let o = task.obs_dim();
        let k = self.cfg.k_neighbours.min(matcher.len());
        if k == 0 {
            return Err(LearnError::Config("SSIL needs at least one demo state to match".into()));
        }
        let obs_only = self.cfg.match_space == MatchSpace::Obs;
        // One search for every batch's queries.
        let t0 = now();
        let keys: Vec<f32> = if obs_only {
            batches.iter().flat_map(|rows| rows.chunks_exact(d)).flat_map(|row| row[..o].to_vec()).collect()
        } else {
            batches.concat()
        };
        let mut neighbours = matcher.nearest_batch(&keys, k).into_iter();
        let knn = now() - t0;
        // Rows fed to the target actor, and for each batch the row of every (query, neighbour).
        let (mut x, mut rows) = (vec![], 0usize);
        let mut row_of_demo = vec![u32::MAX; matcher.len()];
        let mut gathers = vec![];
        for inputs in batches {
            let mut gather = Vec::with_capacity(inputs.len() / d * k);
            for (query, nn) in inputs.chunks_exact(d).zip(neighbours.by_ref()) {
                for (_, j) in nn {
                    if obs_only {
                        // Keys hold only the observation; the label is for the query's goal,
                        // so each (query, neighbour) is its own row.
                        x.extend_from_slice(matcher.key(j));
                        x.extend_from_slice(&query[o..]);
                    } else if row_of_demo[j] == u32::MAX {
                        row_of_demo[j] = rows as u32;
                        x.extend_from_slice(matcher.key(j));
                    } else {
                        gather.push(row_of_demo[j]);
                        continue;
                    }
                    gather.push(rows as u32);
                    rows += 1;
                }
            }
            gathers.push(gather);
        }
        let x = Tensor::from_vec(x, (rows, d), device)?;
        let actions = target_actor.forward_frozen(&x)?.tanh()?.detach();
        let labels = gathers
            .into_iter()
            .map(|gather| {
                let b = gather.len() / k;
                let index = Tensor::from_vec(gather, b * k, device)?;
                Ok(actions.index_select(&index, 0)?.reshape((b, k, task.act_dim()))?.mean(1)?)
            })
            .collect::<Result<_>>()?;
        Ok((labels, knn))
    }
}

fn keyed_matcher(demos: &StateDemos, cfg: &SsilConfig, obs_norm: &Normalizer, goal_norm: &Normalizer) -> Matcher {
    let (om, os) = obs_norm.stats_f32();
    let (gm, gs) = goal_norm.stats_f32();
    let (keys, dim) = demo_keys(demos, (&om, &os), (&gm, &gs), cfg.match_space);
    Matcher::new(keys, dim, cfg.knn)
}

/// AC-STD's shaping distance: from an agent transition's normalised [o, g, o'] (or [o, o'] with
/// `ssil.match = "obs"`) to the nearest demo transition's, squared mean over the key (K = 1,
/// exact). Built from `StateDemos`: the demo transitions' states only, never an action.
pub struct TransitionDistances {
    demos: StateDemos,
    matcher: Matcher,
    cfg: SsilConfig,
}

impl TransitionDistances {
    pub fn new(
        demos: StateDemos,
        cfg: &SsilConfig,
        obs_norm: &Normalizer,
        goal_norm: &Normalizer,
    ) -> TransitionDistances {
        let matcher = transition_matcher(&demos, cfg, obs_norm, goal_norm);
        TransitionDistances { demos, matcher, cfg: cfg.clone() }
    }

    pub fn rekey(&mut self, obs_norm: &Normalizer, goal_norm: &Normalizer) {
        self.matcher = transition_matcher(&self.demos, &self.cfg, obs_norm, goal_norm);
    }

    pub fn matcher(&self) -> &Matcher {
        &self.matcher
    }

    /// d_STD per transition, for normalised rows `s` = [o, g] and `s2` = [o', g] of one batch.
    pub fn distances(&self, s: &[f32], s2: &[f32]) -> Vec<f32> {
        let o = self.demos.task.obs_dim();
        let d = o + GOAL_DIM;
        let mut queries = Vec::with_capacity(s.len() / d * self.matcher_dim());
        for (row, next) in s.chunks_exact(d).zip(s2.chunks_exact(d)) {
            push_transition_key(&mut queries, &row[..o], &row[o..], &next[..o], self.cfg.match_space);
        }
        let dim = self.matcher_dim() as f32;
        self.matcher.nearest_batch(&queries, 1).into_iter().map(|nn| nn.first().map_or(0.0, |p| p.0 / dim)).collect()
    }

    fn matcher_dim(&self) -> usize {
        transition_key_dim(self.demos.task.obs_dim(), self.cfg.match_space)
    }
}

fn transition_key_dim(obs_dim: usize, space: MatchSpace) -> usize {
    2 * obs_dim + if space == MatchSpace::ObsGoal { GOAL_DIM } else { 0 }
}

/// [o, g, o'] for `ObsGoal`, [o, o'] for `Obs`, already normalised.
fn push_transition_key(keys: &mut Vec<f32>, o: &[f32], g: &[f32], o_next: &[f32], space: MatchSpace) {
    keys.extend_from_slice(o);
    if space == MatchSpace::ObsGoal {
        keys.extend_from_slice(g);
    }
    keys.extend_from_slice(o_next);
}

fn transition_matcher(demos: &StateDemos, cfg: &SsilConfig, obs_norm: &Normalizer, goal_norm: &Normalizer) -> Matcher {
    use crate::learn::norm::normalize_into;
    let (om, os) = obs_norm.stats_f32();
    let (gm, gs) = goal_norm.stats_f32();
    let o = demos.task.obs_dim();
    let dim = transition_key_dim(o, cfg.match_space);
    let mut keys = Vec::with_capacity(demos.episodes * crate::env::MAX_STEPS * dim);
    let (mut obs, mut goal, mut next) = (Vec::with_capacity(o), Vec::with_capacity(GOAL_DIM), Vec::with_capacity(o));
    for e in 0..demos.episodes {
        for t in 0..crate::env::MAX_STEPS {
            obs.clear();
            goal.clear();
            next.clear();
            normalize_into(demos.observation(e, t), &om, &os, &mut obs);
            normalize_into(demos.desired_goal(e, t), &gm, &gs, &mut goal);
            normalize_into(demos.observation(e, t + 1), &om, &os, &mut next);
            push_transition_key(&mut keys, &obs, &goal, &next, cfg.match_space);
        }
    }
    Matcher::new(keys, dim, cfg.knn)
}
