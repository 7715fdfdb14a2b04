//! The k-nearest-neighbour matcher over demonstrated states (paper eq. 7), by squared
//! Euclidean distance: kiddo's k-d tree, and a brute-force reference that tests hold it to.
//!
//! Keys live in the current normalised input space, so the tree is rebuilt whenever the
//! normalisers change (once per episode). kiddo needs the dimension at compile time; the four
//! key sizes acssil uses (obs 19 or 35, plus a goal of 3) each get their tree type.

use std::cmp::Ordering;
use std::num::NonZero;

use kiddo::{ImmutableKdTree, SquaredEuclidean};

use crate::learn::kernels::Kernels;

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

            /// Every key within squared distance `radius` of `q` (inclusive), in no order.
            fn within(&self, q: &[f32], radius: f32) -> Vec<usize> {
                match self {
                    $(Tree::$name(t) => {
                        let q: &[f32; $d] = q.try_into().expect("query of dim");
                        t.query(q)
                            .within::<SquaredEuclidean<f32>>(radius)
                            .unsorted()
                            .execute()
                            .into_iter()
                            .map(|r| r.item as usize)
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
    /// The batched search's keys as [N, D + 1] rows [-2 k, |k|²]: a product with query rows
    /// [q, 1] is |k|² - 2 q·k, the squared distance less the query's own |q|², which ranks
    /// the keys as the distance does, straight out of the gemm with no pass of its own.
    /// Beside them the largest |k|², which bounds the product's rounding error.
    gemm: Option<(Vec<f32>, f32)>,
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
                let norms: Vec<f32> = keys.chunks_exact(dim).map(|k| k.iter().map(|v| v * v).sum()).collect();
                let largest = norms.iter().fold(0f32, |m, &n| m.max(n));
                // Non-finite keys have no error bound: those matchers answer a batch one query
                // at a time.
                if !largest.is_finite() {
                    return None;
                }
                let rows: Vec<f32> = keys
                    .chunks_exact(dim)
                    .zip(&norms)
                    .flat_map(|(k, &n)| k.iter().map(|v| -2.0 * v).chain([n]))
                    .collect();
                Some((rows, largest))
            })
            .flatten();
        Matcher { dim, keys, tree, gemm }
    }

    /// The k nearest keys of every query row (flat, `dim` per row), nearest first.
    pub fn nearest_batch(&self, queries: &[f32], k: usize) -> Vec<Vec<(f32, usize)>> {
        let Some((keys, largest_norm)) = &self.gemm else {
            return queries.chunks_exact(self.dim).map(|q| self.nearest(q, k)).collect();
        };
        let k = k.min(self.len());
        if k == 0 {
            return vec![vec![]; queries.len() / self.dim];
        }
        // A learner's batch per product: fewer rows re-pack the keys once per product (AC-STD
        // measured 1.6x slower at 16), more only grow the scores the selection reads.
        const QUERIES_PER_PRODUCT: usize = 128;
        let mut found = Vec::with_capacity(queries.len() / self.dim);
        for chunk in queries.chunks(QUERIES_PER_PRODUCT * self.dim) {
            let b = chunk.len() / self.dim;
            let augmented: Vec<f32> =
                chunk.chunks_exact(self.dim).flat_map(|q| q.iter().copied().chain([1.0])).collect();
            // The fastest kernels: the answers are exact whatever the summation order (the
            // shortlist's bound covers it), so a portable run needs no portable search.
            let width = self.dim + 1;
            let product = Kernels::native().product((b, self.len(), width), &augmented, (width, 1), keys, (1, width));
            let Ok(v) = product else {
                found.extend(chunk.chunks_exact(self.dim).map(|q| self.brute_force(q, k)));
                continue;
            };
            for (q, row) in chunk.chunks_exact(self.dim).zip(v.chunks_exact(self.len())) {
                found.push(self.select(q, row, k, *largest_norm));
            }
        }
        found
    }

    /// The exact k nearest to `q` from its gemm scores `row` (|k|² - 2 q·k per key).
    fn select(&self, q: &[f32], row: &[f32], k: usize, largest_norm: f32) -> Vec<(f32, usize)> {
        // (6d + 4) ε (max |k|² + |q|²) bounds, to first order, how far a score and the
        // reference's own sum (`distance`) may each stray from the true distance: every key of
        // the exact k scores within that slack of the k-th best score, so keeping those (often
        // just k; many where demo states nearly repeat) and re-measuring them is exact,
        // near-ties and ties included.
        let slack = (6 * self.dim + 4) as f32 * f32::EPSILON * (largest_norm + q.iter().map(|v| v * v).sum::<f32>());
        if !slack.is_finite() {
            return self.brute_force(q, k);
        }
        // Kept sorted; a block whose least score is beyond the cut is skipped whole.
        let mut kept: Vec<(f32, usize)> = Vec::with_capacity(2 * k);
        const BLOCK: usize = 32;
        for (block_index, block) in row.chunks(BLOCK).enumerate() {
            if kept.len() >= k && block_min(block) > kept[k - 1].0 + slack {
                continue;
            }
            for (j, &d) in block.iter().enumerate() {
                if kept.len() < k || d <= kept[k - 1].0 + slack {
                    let at = kept.partition_point(|a| a.0 <= d);
                    kept.insert(at, (d, block_index * BLOCK + j));
                    if kept.len() > k {
                        let cut = kept[k - 1].0 + slack;
                        let within = kept.partition_point(|a| a.0 <= cut);
                        kept.truncate(within.max(k));
                    }
                }
            }
        }
        let mut exact: Vec<(f32, usize)> = kept.iter().map(|&(_, i)| (self.distance(q, i), i)).collect();
        exact.sort_by(nearer_first);
        exact.truncate(k);
        exact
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
        let Some(tree) = &self.tree else { return self.brute_force(q, k) };
        // The tree's k are the right distances but its own order among equal ones: every key
        // as near as its k-th (with slack for the tree's summation order), re-measured as brute
        // force measures them, decides, so ties go to the lower index as in every search.
        let reach = tree.query(q, nz).last().map_or(0.0, |p| p.0);
        if !reach.is_finite() {
            return self.brute_force(q, k);
        }
        let mut near: Vec<(f32, usize)> = tree
            .within(q, reach * (1.0 + 1e-4) + f32::MIN_POSITIVE)
            .into_iter()
            .map(|i| (self.distance(q, i), i))
            .collect();
        near.sort_by(nearer_first);
        near.truncate(k);
        near
    }

    /// The squared distance from `q` to key i, summed in one fixed order (the reference's).
    fn distance(&self, q: &[f32], i: usize) -> f32 {
        self.key(i).iter().zip(q).map(|(a, b)| (a - b) * (a - b)).sum()
    }

    /// Exhaustive search: the reference.
    pub fn brute_force(&self, q: &[f32], k: usize) -> Vec<(f32, usize)> {
        let mut all: Vec<(f32, usize)> = (0..self.len()).map(|i| (self.distance(q, i), i)).collect();
        let k = k.min(all.len());
        if k == 0 {
            return vec![];
        }
        all.select_nth_unstable_by(k - 1, nearer_first);
        all.truncate(k);
        all.sort_by(nearer_first);
        all
    }

    /// Key row i.
    pub fn key(&self, i: usize) -> &[f32] {
        &self.keys[i * self.dim..(i + 1) * self.dim]
    }
}

/// The least of `block`, eight lanes at a time (a loop the compiler vectorises); NaN scores
/// are passed over (none arise: `select` sees finite keys and queries only).
fn block_min(block: &[f32]) -> f32 {
    let mut lanes = [f32::INFINITY; 8];
    let mut chunks = block.chunks_exact(8);
    for chunk in chunks.by_ref() {
        for (m, &d) in lanes.iter_mut().zip(chunk) {
            *m = if d < *m { d } else { *m };
        }
    }
    for &d in chunks.remainder() {
        lanes[0] = if d < lanes[0] { d } else { lanes[0] };
    }
    lanes.iter().fold(f32::INFINITY, |m, &d| if d < m { d } else { m })
}

/// Every search's order of (squared distance, key index): nearest first, ties to the lower
/// index, so that all backends answer alike.
fn nearer_first(a: &(f32, usize), b: &(f32, usize)) -> Ordering {
    a.0.total_cmp(&b.0).then(a.1.cmp(&b.1))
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
