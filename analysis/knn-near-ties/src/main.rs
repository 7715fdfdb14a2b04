//! How often the gemm k-NN before be0e379 (approximate scores, a fixed k + 3 shortlist, then
//! re-measured) returned other neighbours than the exact search, and how far apart the two
//! answers are, on every task's shipped demo keys. Queries: the demo keys themselves (where a
//! policy that imitates the demos sits) and the keys plus Gaussian noise in normalised space.
use acssil_core::config::{KnnBackend, MatchSpace};
use acssil_core::env::{Task, GOAL_DIM};
use acssil_core::io::demos::load_state_demos;
use acssil_core::learn::knn::{demo_keys, Matcher};
use acssil_core::learn::norm::Normalizer;
use acssil_core::seed::Rng32;
use candle_core::{Device, Tensor};

/// The search of be0e379^ (knn.rs nearest_batch), without its block skipping (which only
/// skips keys that cannot enter the shortlist) and keeping the first-seen key at ties.
/// `kt` and `norms` are the key matrix and |k|² per key, built once as the old Matcher did.
fn old_search(
    matcher: &Matcher,
    kt: &Tensor,
    norms: &[f32],
    dim: usize,
    queries: &[f32],
    k: usize,
) -> Vec<Vec<(f32, usize)>> {
    let n = norms.len();
    let b = queries.len() / dim;
    let q = Tensor::from_slice(queries, (b, dim), &Device::Cpu).unwrap();
    let scores: Vec<f32> = q.matmul(&kt.t().unwrap()).unwrap().flatten_all().unwrap().to_vec1().unwrap();
    let shortlist = (k + 3).min(n);
    queries
        .chunks_exact(dim)
        .zip(scores.chunks_exact(n))
        .map(|(q, row)| {
            let qn: f32 = q.iter().map(|v| v * v).sum();
            let mut approx: Vec<(f32, usize)> = Vec::new();
            for (j, (s, nn)) in row.iter().zip(norms).enumerate() {
                let d = qn + nn - 2.0 * s;
                if approx.len() < shortlist || d < approx[shortlist - 1].0 {
                    let at = approx.partition_point(|a| a.0 <= d);
                    approx.insert(at, (d, j));
                    approx.truncate(shortlist);
                }
            }
            let mut exact: Vec<(f32, usize)> = approx
                .iter()
                .map(|&(_, i)| (matcher.key(i).iter().zip(q).map(|(a, b)| (a - b) * (a - b)).sum(), i))
                .collect();
            exact.sort_by(|a, b| a.0.total_cmp(&b.0).then(a.1.cmp(&b.1)));
            exact.truncate(k);
            exact
        })
        .collect()
}

fn main() {
    let k = 5;
    println!("task | noise sigma | queries | other neighbour states | mean key gap (where other) | max key gap | median 5-NN radius");
    println!("---|---|---|---|---|---|---");
    for task in Task::ALL {
        let bytes =
            std::fs::read(format!("{}/../../assets/demos/{}.safetensors", env!("CARGO_MANIFEST_DIR"), task.name()))
                .unwrap();
        let demos = load_state_demos(&bytes, task).unwrap();
        // The normalisers as the trainer's would read the demos alone (std floored at 0.01).
        let (mut obs_norm, mut goal_norm) = (Normalizer::new(task.obs_dim()), Normalizer::new(GOAL_DIM));
        obs_norm.update(&demos.observation);
        goal_norm.update(&demos.desired_goal);
        let (obs, goal) = (obs_norm.stats_f32(), goal_norm.stats_f32());
        let (keys, dim) = demo_keys(&demos, (&obs.0, &obs.1), (&goal.0, &goal.1), MatchSpace::ObsGoal);
        let exact = Matcher::new(keys.clone(), dim, KnnBackend::BruteForce);
        let n = keys.len() / dim;
        let kt = Tensor::from_slice(&keys, (n, dim), &Device::Cpu).unwrap();
        let norms: Vec<f32> = keys.chunks_exact(dim).map(|r| r.iter().map(|v| v * v).sum()).collect();
        let mut rng = Rng32::from_seed(7);
        for sigma in [0.0f32, 0.01, 0.1, 0.5] {
            let queries: Vec<f32> = keys.iter().map(|v| v + sigma * rng.normal()).collect();
            let (mut other, mut gaps, mut max_gap, mut radii) = (0usize, 0f64, 0f32, Vec::new());
            for chunk in queries.chunks(128 * dim) {
                let old = old_search(&exact, &kt, &norms, dim, chunk, k);
                for (q, o) in chunk.chunks_exact(dim).zip(old) {
                    let e = exact.brute_force(q, k);
                    radii.push(e[k - 1].0.sqrt());
                    // Compares the neighbours' states (mean key), not their indices: identical
                    // repeated states give the same pseudo label whichever index is taken.
                    let mean = |set: &[(f32, usize)]| -> Vec<f32> {
                        (0..dim).map(|c| set.iter().map(|&(_, i)| exact.key(i)[c]).sum::<f32>() / k as f32).collect()
                    };
                    let gap = mean(&o).iter().zip(mean(&e)).map(|(a, b)| (a - b).powi(2)).sum::<f32>().sqrt();
                    if gap > 0.0 {
                        other += 1;
                        gaps += gap as f64;
                        max_gap = max_gap.max(gap);
                    }
                }
            }
            radii.sort_by(f32::total_cmp);
            println!(
                "{} | {sigma} | {n} | {} ({:.2}%) | {:.2e} | {:.2e} | {:.3}",
                task.name(),
                other,
                100.0 * other as f64 / n as f64,
                if other > 0 { gaps / other as f64 } else { 0.0 },
                max_gap,
                radii[n / 2]
            );
        }
    }
}
