use acssil_core::env::{expert::Expert, Env, Task};
fn main() {
    let args: Vec<String> = std::env::args().collect();
    let task: Task = args[1].parse().unwrap();
    let n: u64 = args.get(2).map(|s| s.parse().unwrap()).unwrap_or(20);
    let verbose = args.get(3).is_some();
    let mut env = Env::new(task);
    let mut ok = 0;
    let t0 = std::time::Instant::now();
    let mut steps = 0;
    let off: u64 = std::env::var("OFF").map(|s| s.parse().unwrap()).unwrap_or(0);
    for seed in off..off + n {
        let mut obs = env.reset(seed);
        let mut ex = Expert::new(&env).unwrap();
        let mut first = None;
        let mut last = false;
        for t in 0..50 {
            let a = ex.act(&obs);
            let s = env.step(&a).unwrap();
            steps += 1;
            if verbose && seed == off {
                println!("t={t} wp_left={} a={:?} obs={:?} ag={:?} dg={:?} held={:?}", ex.remaining(), a.iter().map(|v| (v*100.0).round()/100.0).collect::<Vec<_>>(), s.obs.observation.iter().map(|v| (v*1000.0).round()/1000.0).collect::<Vec<_>>(), s.obs.achieved_goal, s.obs.desired_goal, env.scene().unwrap().held_by());
            }
            if s.success && first.is_none() { first = Some(t + 1); }
            last = s.success;
            obs = s.obs;
        }
        if last { ok += 1; } else if verbose { println!("seed {seed} failed: wp left {} ag {:?} dg {:?}", ex.remaining(), obs.achieved_goal, obs.desired_goal); }
        if verbose { println!("seed {seed} first success {:?} final {last}", first); }
    }
    let dt = t0.elapsed().as_secs_f64();
    println!("{task}: {ok}/{n} success; {:.0} steps/s", steps as f64 / dt);
}
