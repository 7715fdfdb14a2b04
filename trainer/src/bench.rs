//! `acssil bench`: speed measurements, printed as JSON lines.

use std::time::Instant;

use acssil_core::env::{Env, Task};
use acssil_core::learn::kernels::{self, Kernels};
use acssil_core::rollout::{time_episodes, DigestPolicy};
use acssil_core::seed::{stream, Stream};
use clap::{Args, Subcommand};

#[derive(Subcommand)]
pub enum BenchCommand {
    /// Env steps per second on this thread, for the expert and for random actions.
    Env(EnvBenchArgs),
    /// Milliseconds per gradient iteration (batch 128), and k-NN time per batch.
    Update(UpdateBenchArgs),
}

#[derive(Args)]
pub struct EnvBenchArgs {
    /// Task to measure (all four when left out).
    #[arg(long)]
    task: Option<Task>,
    /// Episodes per policy.
    #[arg(long, default_value_t = 200)]
    episodes: usize,
    #[arg(long, default_value_t = 0)]
    seed: u64,
    /// One JSON line per task and policy.
    #[arg(long)]
    json: bool,
    /// The scene version to step (4 or 5; default: this build's default version).
    #[arg(long, default_value_t = acssil_core::env::SCENE_VERSION)]
    scene_version: u32,
}

pub fn run(cmd: BenchCommand) -> anyhow::Result<()> {
    match cmd {
        BenchCommand::Env(args) => env_bench(args),
        BenchCommand::Update(args) => update_bench(args),
    }
}

fn env_bench(args: EnvBenchArgs) -> anyhow::Result<()> {
    if args.episodes == 0 {
        anyhow::bail!("--episodes must be at least 1");
    }
    let tasks = args.task.map(|t| vec![t]).unwrap_or_else(|| Task::ALL.to_vec());
    for task in tasks {
        for (policy, name) in [(DigestPolicy::Expert, "expert"), (DigestPolicy::Random, "random")] {
            let start = Instant::now();
            let clock = || start.elapsed().as_secs_f64();
            let mut env = Env::with_version(task, args.scene_version)?;
            let t = time_episodes(&mut env, policy, args.episodes, args.seed, &clock);
            let rate = t.steps as f64 / t.stepping;
            let with_reset = t.steps as f64 / (t.stepping + t.resetting);
            let success = t.successes as f64 / args.episodes as f64;
            if args.json {
                println!(
                    "{}",
                    serde_json::json!({
                        "task": task.name(),
                        "policy": name,
                        "scene_version": args.scene_version,
                        "steps_per_s": rate.round(),
                        "steps_per_s_with_reset": with_reset.round(),
                        "success_rate": success,
                    })
                );
            } else {
                println!(
                    "{:<15} {:<7} {:>9.0} steps/s  {:>9.0} with resets  success {:.3}",
                    task.name(),
                    name,
                    rate,
                    with_reset,
                    success
                );
            }
        }
    }
    Ok(())
}

#[derive(Args)]
pub struct UpdateBenchArgs {
    /// The method to time (every one when left out).
    #[arg(long, value_parser = crate::method_parser())]
    method: Option<acssil_core::config::Method>,
    #[arg(long, default_value = "needle-pick")]
    task: Task,
    /// Gradient iterations timed per measurement (after 20 warm-up iterations).
    #[arg(long, default_value_t = 200)]
    iterations: usize,
    /// One JSON line per method and thread count.
    #[arg(long)]
    json: bool,
    /// Override one config key, as for `acssil train`, e.g. --set ssil.knn='"gemm"'.
    #[arg(long = "set", value_name = "KEY=VALUE")]
    set: Vec<String>,
}

/// A trainer with a full-ish replay (random episodes) and the shipped demos, ready to update,
/// and the number of gradient iterations its config runs per episode.
fn bench_trainer(
    task: Task,
    method: acssil_core::config::Method,
    set: &[String],
) -> anyhow::Result<(acssil_core::learn::trainer::Trainer, usize)> {
    let mut cfg = acssil_core::config::Config { task, method, ..Default::default() };
    for s in set {
        cfg = crate::train::apply_set(&cfg, s)?;
    }
    let per_episode = cfg.train.updates_per_episode.max(1);
    cfg.train.seed_episodes = 40;
    cfg.train.updates_per_episode = 0;
    let (_, demos) = crate::train::run_demos(&cfg, None)?;
    let mut t = acssil_core::learn::trainer::Trainer::new(&cfg, demos)?;
    for _ in 0..40 {
        t.train_episode(&|| 0.0)?;
    }
    Ok((t, per_episode))
}

/// This core's sgemm speed on given kernels, in GFLOP/s: the best of several timed blocks.
#[derive(Clone, Copy)]
struct SgemmPeak {
    /// A hidden layer's forward product, [128 x 256] times a [256 x 256] weight read
    /// transposed: the update's commonest shape, operands in cache.
    at_update_shape: f64,
    /// 1024-cube, row-major operands: the kernels' speed where packing is amortised.
    large: f64,
}

fn sgemm_peak(kernels: Kernels) -> SgemmPeak {
    let best = |(m, n, k): (usize, usize, usize), reps: usize, rhs_strides: (usize, usize)| {
        let mut rng = stream(11, Stream::Noise);
        let a: Vec<f32> = (0..m * k).map(|_| rng.normal()).collect();
        let b: Vec<f32> = (0..k * n).map(|_| rng.normal()).collect();
        let mut fastest = f64::INFINITY;
        for _ in 0..5 {
            let t0 = Instant::now();
            for _ in 0..reps {
                std::hint::black_box(kernels.product((m, n, k), &a, (k, 1), &b, rhs_strides).ok());
            }
            fastest = fastest.min(t0.elapsed().as_secs_f64() / reps as f64);
        }
        2.0 * (m * n * k) as f64 / fastest / 1e9
    };
    SgemmPeak { at_update_shape: best((128, 256, 256), 200, (1, 256)), large: best((1024, 1024, 1024), 3, (1024, 1)) }
}

/// One k-NN search of a query row: (squared distance, key index) pairs.
type Search<'a> = dyn Fn(&[f32]) -> Vec<(f32, usize)> + 'a;

pub fn update_bench(args: UpdateBenchArgs) -> anyhow::Result<()> {
    use acssil_core::config::Method;
    let methods = args.method.map(|m| vec![m]).unwrap_or_else(|| Method::ALL.to_vec());
    let mut peaks = std::collections::BTreeMap::new();
    let start = Instant::now();
    let clock = move || start.elapsed().as_secs_f64();
    for method in methods {
        let (mut t, per_episode) = bench_trainer(args.task, method, &args.set)?;
        let mut rng = stream(7, Stream::Replay);
        // The per-episode work (AMP's discriminator steps) runs as often as in training, so
        // that its cost is spread over the iterations it precedes.
        let mut iteration = |t: &mut acssil_core::learn::trainer::Trainer, i: usize| -> anyhow::Result<f64> {
            if i.is_multiple_of(per_episode) {
                t.learner.before_updates(&t.replay, &mut rng, 0)?;
            }
            Ok(t.learner.update(&t.replay, &mut rng, 0, &clock)?.knn_seconds)
        };
        for i in 0..20 {
            iteration(&mut t, i)?;
        }
        let kernels = Kernels::resolve(t.learner.cfg().compute.kernels).map_err(anyhow::Error::msg)?;
        let peak = *peaks.entry(kernels.name()).or_insert_with(|| sgemm_peak(kernels));
        let flops_before = kernels::flops_so_far();
        let t0 = Instant::now();
        let mut knn = 0.0;
        for i in 0..args.iterations {
            knn += iteration(&mut t, i)?;
        }
        let ms = t0.elapsed().as_secs_f64() * 1e3 / args.iterations as f64;
        // Every product the iterations ran (the networks' and the k-NN's), counted as they ran.
        let flops = (kernels::flops_so_far() - flops_before) as f64 / args.iterations as f64;
        let gflops = flops / (ms * 1e6);
        let threads = candle_core::utils::get_num_threads();
        let line = serde_json::json!({
            "bench": "update", "task": args.task.name(), "method": method.name(), "batch": 128,
            "threads": threads, "knn": t.learner.cfg().ssil.knn, "ms_per_update": ms,
            "knn_ms_per_update": knn * 1e3 / args.iterations as f64,
            "kernels": kernels.name(), "mflop_per_update": flops / 1e6, "gflop_per_s": gflops,
            "sgemm_peak_gflop_per_s": peak.at_update_shape, "sgemm_1024_gflop_per_s": peak.large,
            "fraction_of_peak": gflops / peak.at_update_shape,
        });
        if args.json {
            println!("{line}")
        } else {
            let search = if knn > 0.0 { format!(", k-NN by {:?}", t.learner.cfg().ssil.knn) } else { String::new() };
            println!(
                "{method}: {ms:.2} ms per update ({threads} threads{search}), {:.0} MFLOP at {gflops:.1} GFLOP/s: \
                 {:.0}% of this core's sgemm at 128x256x256 on {} ({:.1} GFLOP/s; 1024-cube {:.1})",
                flops / 1e6,
                100.0 * gflops / peak.at_update_shape,
                kernels.name(),
                peak.at_update_shape,
                peak.large
            )
        }
    }
    // k-NN per batch of 128 queries: kiddo against brute force, same keys, same queries.
    let (t, _) = bench_trainer(args.task, Method::AcSsil, &[])?;
    let matcher = t.learner.as_ddpg().and_then(|l| l.matcher()).expect("SSIL builds a matcher");
    let mut rng = stream(8, Stream::Replay);
    let batch = t.replay.sample(128, 0.8, &mut rng);
    let rows = t.learner.inputs(&batch.obs, &batch.goal);
    let dim = rows.len() / 128;
    // Far: replay states of a random policy. Near: demo states with a little noise, which is
    // where SSIL's queries go once the agent behaves like the expert.
    let mut noise = stream(9, Stream::Noise);
    let near: Vec<f32> = (0..128)
        .flat_map(|i| matcher.key(i * 37 % matcher.len()).to_vec())
        .map(|v| v + 0.05 * noise.normal())
        .collect();
    let all_keys: Vec<f32> = (0..matcher.len()).flat_map(|i| matcher.key(i).to_vec()).collect();
    let gemm = acssil_core::learn::knn::Matcher::new(all_keys, dim, acssil_core::learn::knn::KnnBackend::Gemm);
    for (name, queries) in [("far", &rows), ("near", &near)] {
        let time = |search: &Search| {
            let reps = 20;
            let t0 = Instant::now();
            for _ in 0..reps {
                for q in queries.chunks_exact(dim) {
                    std::hint::black_box(search(q));
                }
            }
            t0.elapsed().as_secs_f64() * 1e3 / reps as f64
        };
        let tree_ms = time(&|q| matcher.nearest(q, 5));
        let brute_ms = time(&|q| matcher.brute_force(q, 5));
        let t0 = Instant::now();
        for _ in 0..20 {
            std::hint::black_box(gemm.nearest_batch(queries, 5));
        }
        let gemm_ms = t0.elapsed().as_secs_f64() * 1e3 / 20.0;
        // One query at a time (the playground's shape): the batched search on batches of one.
        let gemm_single_ms = time(&|q| gemm.nearest_batch(q, 5).pop().unwrap_or_default()) / 128.0;
        let tree_single_ms = tree_ms / 128.0;
        let line = serde_json::json!({
            "bench": "knn", "task": args.task.name(), "queries": name, "keys": matcher.len(), "batch": 128, "k": 5,
            "kd_tree_ms": tree_ms, "brute_force_ms": brute_ms, "gemm_ms": gemm_ms, "speedup": brute_ms / tree_ms,
            "kd_tree_single_ms": tree_single_ms, "gemm_single_ms": gemm_single_ms,
        });
        if args.json {
            println!("{line}")
        } else {
            println!(
                "k-NN ({name}): per batch of 128, kd-tree {tree_ms:.3} ms, brute force {brute_ms:.3} ms, gemm {gemm_ms:.3} ms; \
                 per single query, kd-tree {tree_single_ms:.4} ms, gemm {gemm_single_ms:.4} ms"
            )
        }
    }
    Ok(())
}
