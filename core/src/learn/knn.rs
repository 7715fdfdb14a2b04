//! The k-nearest-neighbour matcher over demonstrated states (paper eq. 7), by squared
//! Euclidean distance: kiddo's k-d tree, and a brute-force reference that tests hold it to.
//!
//! Keys live in the current normalised input space, so the tree is rebuilt whenever the
//! normalisers change (once per episode). kiddo needs the dimension at compile time; the four
//! key sizes acssil uses (obs 19 or 35, plus a goal of 3) each get their tree type.

use std::num::NonZero;

use kiddo::{ImmutableKdTree, SquaredEuclidean};

/// The keys of the demo-state search in a normalised input space (ac-ssil.md): per state,
/// [norm_o(o_E), norm_g(g_E)], or norm_o(o_E) alone for `MatchSpace::Obs`. Returns the flat
/// keys and their dimension. Training and the playground key the demos with this one function.
pub fn demo_keys(
    demos: &crate::demos::StateDemos,
    (obs_mean, obs_std): (&[f32], &[f32]),
    (goal_mean, goal_std): (&[f32], &[f32]),
    space: crate::config::MatchSpace,
) -> (Vec<f32>, usize) {
    use crate::learn::norm::normalize_into;
    let with_goal = space == crate::config::MatchSpace::ObsGoal;
    let dim = demos.task.obs_dim() + if with_goal { crate::env::GOAL_DIM } else { 0 };
    let mut keys = Vec::with_capacity(demos.episodes * crate::demos::STATES_PER_EPISODE * dim);
    for e in 0..demos.episodes {
        for t in 0..crate::demos::STATES_PER_EPISODE {
            normalize_into(demos.observation(e, t), obs_mean, obs_std, &mut keys);
            if with_goal {
                normalize_into(demos.desired_goal(e, t), goal_mean, goal_std, &mut keys);
            }
        }
    }
    (keys, dim)
}

pub use crate::config::KnnBackend;

macro_rules! trees {
    ($($name:ident = $d:literal),*) => {
        enum Tree { $($name(ImmutableKdTree<f32, $d>)),* }

        impl Tree {
            fn build(keys: &[f32], dim: usize) -> Option<Tree> {
                match dim {
                    $($d => {
                        let pts: Vec<[f32; $d]> =
                            keys.chunks_exact($d).map(|c| c.try_into().expect("chunk of dim")).collect();
                        ImmutableKdTree::new_from_slice(&pts).ok().map(Tree::$name)
                    })*
                    _ => None,
                }
            }

            fn query(&self, q: &[f32], k: NonZero<usize>) -> Vec<(f32, usize)> {
                match self {
                    $(Tree::$name(t) => {
                        let q: &[f32; $d] = q.try_into().expect("query of dim");
                        t.query(q)
                            .nearest_n::<SquaredEuclidean<f32>>(k)
                            .execute()
                            .into_iter()
                            .map(|r| (r.distance, r.item as usize))
                            .collect()
                    })*
                }
            }
        }
    };
}

trees!(D19 = 19, D22 = 22, D35 = 35, D38 = 38);

/// Demo-state keys and a search over them.
pub struct Matcher {
    dim: usize,
    keys: Vec<f32>,
    tree: Option<Tree>,
    /// Keys as a [N, D] tensor and their squared norms, for the batched search.
    gemm: Option<(candle_core::Tensor, Vec<f32>)>,
}

impl Matcher {
    /// Builds over `keys` (flat, `dim` per row). A k-d tree where `backend` asks for one and
    /// the dimension has a tree type (single queries); the keys as a matrix where it asks for
    /// the batched search (`nearest_batch`); brute force otherwise.
    pub fn new(keys: Vec<f32>, dim: usize, backend: KnnBackend) -> Matcher {
        let tree = match backend {
            KnnBackend::KdTree | KnnBackend::Auto => Tree::build(&keys, dim),
            _ => None,
        };
        let gemm = (matches!(backend, KnnBackend::Gemm | KnnBackend::Auto) && !keys.is_empty())
            .then(|| {
                let t =
                    candle_core::Tensor::from_slice(&keys, (keys.len() / dim, dim), &candle_core::Device::Cpu).ok()?;
                let norms = keys.chunks_exact(dim).map(|k| k.iter().map(|v| v * v).sum()).collect();
                Some((t, norms))
            })
            .flatten();
        Matcher { dim, keys, tree, gemm }
    }

    /// The k nearest keys of every query row (flat, `dim` per row), nearest first.
    pub fn nearest_batch(&self, queries: &[f32], k: usize) -> Vec<Vec<(f32, usize)>> {
        let Some((keys, norms)) = &self.gemm else {
            return queries.chunks_exact(self.dim).map(|q| self.nearest(q, k)).collect();
        };
        let b = queries.len() / self.dim;
        let exhaustive = || queries.chunks_exact(self.dim).map(|q| self.brute_force(q, k)).collect();
        let scores =
            candle_core::Tensor::from_slice(queries, (b, self.dim), keys.device()).and_then(|q| q.matmul(&keys.t()?));
        let Ok(scores) = scores else { return exhaustive() };
        // Read the product where it lies rather than copying its b x keys floats out.
        let (storage, layout) = scores.storage_and_layout();
        let (candle_core::Storage::Cpu(candle_core::CpuStorage::F32(v)), Some((start, end))) =
            (&*storage, layout.contiguous_offsets())
        else {
            return exhaustive();
        };
        let scores = &v[start..end];
        let shortlist = (k + 3).min(self.len());
        if shortlist == 0 {
            return vec![vec![]; b];
        }
        let mut distances = vec![0f32; self.len()];
        queries
            .chunks_exact(self.dim)
            .zip(scores.chunks_exact(self.len()))
            .map(|(q, row)| {
                let qn: f32 = q.iter().map(|v| v * v).sum();
                // |q|² + |k|² - 2 q·k for every key (a loop the compiler vectorises), then the
                // shortlist, kept sorted, from blocks whose minimum beats its worst entry.
                distances.iter_mut().zip(row.iter().zip(norms)).for_each(|(d, (s, n))| *d = qn + n - 2.0 * s);
                let mut approx: Vec<(f32, usize)> = Vec::with_capacity(shortlist + 1);
                const BLOCK: usize = 32;
                for (block_index, block) in distances.chunks(BLOCK).enumerate() {
                    if approx.len() == shortlist {
                        let least = block.iter().fold(f32::INFINITY, |m, &d| if d < m { d } else { m });
                        // Skips a block whose nearest is no nearer than the shortlist's farthest (or is NaN).
                        if least.partial_cmp(&approx[shortlist - 1].0) != Some(std::cmp::Ordering::Less) {
                            continue;
                        }
                    }
                    for (j, &d) in block.iter().enumerate() {
                        if approx.len() < shortlist || d < approx[shortlist - 1].0 {
                            let at = approx.partition_point(|a| a.0 <= d);
                            approx.insert(at, (d, block_index * BLOCK + j));
                            approx.truncate(shortlist);
                        }
                    }
                }
                let mut exact: Vec<(f32, usize)> = approx
                    .iter()
                    .map(|&(_, i)| (self.key(i).iter().zip(q).map(|(a, b)| (a - b) * (a - b)).sum(), i))
                    .collect();
                exact.sort_by(|a, b| a.0.total_cmp(&b.0).then(a.1.cmp(&b.1)));
                exact.truncate(k);
                exact
            })
            .collect()
    }

    pub fn len(&self) -> usize {
        self.keys.len() / self.dim
    }

    pub fn is_empty(&self) -> bool {
        self.keys.is_empty()
    }

    pub fn uses_tree(&self) -> bool {
        self.tree.is_some()
    }

    /// The k nearest keys to `q`: (squared distance, key index), nearest first.
    pub fn nearest(&self, q: &[f32], k: usize) -> Vec<(f32, usize)> {
        let k = k.min(self.len());
        let Some(nz) = NonZero::new(k) else { return vec![] };
        match &self.tree {
            Some(t) => t.query(q, nz),
            None => self.brute_force(q, k),
        }
    }

    /// Exhaustive search: the reference.
    pub fn brute_force(&self, q: &[f32], k: usize) -> Vec<(f32, usize)> {
        let mut all: Vec<(f32, usize)> = self
            .keys
            .chunks_exact(self.dim)
            .enumerate()
            .map(|(i, key)| (key.iter().zip(q).map(|(a, b)| (a - b) * (a - b)).sum::<f32>(), i))
            .collect();
        let k = k.min(all.len());
        if k == 0 {
            return vec![];
        }
        all.select_nth_unstable_by(k - 1, |a, b| a.0.total_cmp(&b.0).then(a.1.cmp(&b.1)));
        all.truncate(k);
        all.sort_by(|a, b| a.0.total_cmp(&b.0).then(a.1.cmp(&b.1)));
        all
    }

    /// Key row i.
    pub fn key(&self, i: usize) -> &[f32] {
        &self.keys[i * self.dim..(i + 1) * self.dim]
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::seed::Rng32;

    #[test]
    fn kd_tree_agrees_with_brute_force() {
        for dim in [19, 22, 35, 38] {
            let mut rng = Rng32::from_seed(dim as u64);
            let keys: Vec<f32> = (0..2000 * dim).map(|_| rng.normal()).collect();
            let m = Matcher::new(keys.clone(), dim, KnnBackend::KdTree);
            assert!(m.uses_tree());
            for qi in 0..50 {
                // Half the queries near a key (as SSIL's are), half anywhere.
                let q: Vec<f32> = if qi % 2 == 0 {
                    m.key(qi * 7).iter().map(|v| v + 0.05 * rng.normal()).collect()
                } else {
                    (0..dim).map(|_| 2.0 * rng.normal()).collect()
                };
                let tree = m.nearest(&q, 5);
                let brute = m.brute_force(&q, 5);
                assert_eq!(tree.len(), 5);
                // Distances must agree; indices may differ only between tied keys.
                for (a, b) in tree.iter().zip(&brute) {
                    assert!((a.0 - b.0).abs() <= 1e-4 * b.0.max(1.0), "dim {dim}: {tree:?} vs {brute:?}");
                }
            }
        }
    }

    #[test]
    fn auto_answers_single_queries_by_the_tree_and_batches_by_gemm() {
        let dim = 22;
        let mut rng = Rng32::from_seed(6);
        let keys: Vec<f32> = (0..2000 * dim).map(|_| rng.normal()).collect();
        let auto = Matcher::new(keys.clone(), dim, KnnBackend::Auto);
        let (tree, gemm) =
            (Matcher::new(keys.clone(), dim, KnnBackend::KdTree), Matcher::new(keys, dim, KnnBackend::Gemm));
        assert!(auto.uses_tree() && auto.gemm.is_some());
        let queries: Vec<f32> = (0..32 * dim).map(|_| rng.normal()).collect();
        assert_eq!(auto.nearest_batch(&queries, 5), gemm.nearest_batch(&queries, 5));
        for q in queries.chunks_exact(dim) {
            assert_eq!(auto.nearest(q, 5), tree.nearest(q, 5));
            let ids = |v: Vec<(f32, usize)>| v.into_iter().map(|p| p.1).collect::<Vec<_>>();
            assert_eq!(ids(auto.nearest(q, 5)), ids(auto.brute_force(q, 5)), "the same neighbours either way");
        }
    }

    #[test]
    fn batched_gemm_search_agrees_with_brute_force() {
        let dim = 22;
        let mut rng = Rng32::from_seed(5);
        let keys: Vec<f32> = (0..3000 * dim).map(|_| rng.normal()).collect();
        let m = Matcher::new(keys, dim, KnnBackend::Gemm);
        let queries: Vec<f32> = (0..64 * dim).map(|_| 1.5 * rng.normal()).collect();
        for (q, got) in queries.chunks_exact(dim).zip(m.nearest_batch(&queries, 5)) {
            let want = m.brute_force(q, 5);
            assert_eq!(got.len(), 5);
            for (a, b) in got.iter().zip(&want) {
                assert!((a.0 - b.0).abs() <= 1e-4 * b.0.max(1.0), "{got:?} vs {want:?}");
            }
        }
        // Fewer keys than K: all of them, nearest first.
        let few = Matcher::new(vec![0.0, 0.0, 3.0, 0.0, 1.0, 0.0], 2, KnnBackend::Gemm);
        let got = few.nearest_batch(&[0.0, 0.0, 2.9, 0.0], 5);
        assert_eq!(got[0].iter().map(|n| n.1).collect::<Vec<_>>(), vec![0, 2, 1]);
        assert_eq!(got[1].iter().map(|n| n.1).collect::<Vec<_>>(), vec![1, 2, 0]);
    }

    #[test]
    fn worked_example_and_small_sets() {
        let keys = vec![0.0, 0.0, 1.0, 0.0, 0.0, 2.0, 5.0, 5.0];
        let m = Matcher::new(keys, 2, KnnBackend::BruteForce);
        // From (0.9, 0.1): key 1 at (1, 0) is 0.01 + 0.01 away, key 0 at (0, 0) 0.81 + 0.01.
        let near = m.nearest(&[0.9, 0.1], 2);
        assert_eq!(near.iter().map(|n| n.1).collect::<Vec<_>>(), vec![1, 0]);
        assert!((near[0].0 - 0.02).abs() < 1e-6 && (near[1].0 - 0.82).abs() < 1e-6);
        assert_eq!(m.nearest(&[0.0, 0.0], 10).len(), 4, "k capped at the number of keys");
    }
}
