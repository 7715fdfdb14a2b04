use acssil_core::env::{Env, Task};
use acssil_core::env::expert::Expert;
use acssil_core::seed::Rng32;
fn main() {
    for task in [Task::NeedlePick] {
        let a = task.act_dim();
        for (mode, dim) in [("expert+0.05", 0usize), ("expert+0.05", 1), ("expert+0.05", 2), ("expert+0.05", 3), ("expert+0.05", 4), ("expert+0.3", 4)] {
            let (mut moved, mut lifted) = (0, 0);
            let mut rng = Rng32::from_seed(5);
            let n = 100; let mut succ = 0;
            for ep in 0..n {
                let mut env = Env::new(task);
                let mut obs = env.reset(1000 + ep);
                let ag0 = obs.achieved_goal;
                let mut ex = Expert::new(&env);
                let mut maxd = 0f32; let mut maxz = 0f32;
                for _ in 0..50 {
                    let act: Vec<f32> = match mode {
                        "random" => (0..a).map(|_| rng.uniform(-1.0, 1.0)).collect(),
                        "zero+noise" => (0..a).map(|_| 0.1 * rng.normal()).collect(),
                        _ => { let s: f32 = mode[7..].parse().unwrap(); ex.as_mut().unwrap().act(&obs).iter().enumerate().map(|(i,v)| if i==dim { v + s * rng.normal() } else {*v}).collect() },
                    };
                    obs = env.step(&act).unwrap().obs;
                    let d: f32 = (0..3).map(|i| (obs.achieved_goal[i]-ag0[i]).powi(2)).sum::<f32>().sqrt();
                    maxd = maxd.max(d); maxz = maxz.max(obs.achieved_goal[2]-ag0[2]);
                }
                if maxd > 0.025 { moved += 1; } if acssil_core::env::is_success(&obs.achieved_goal,&obs.desired_goal,task) {succ+=1;}
                if maxz > 0.05 { lifted += 1; }
            }
            println!("{task:?} {mode} dim {dim}: moved>5mm {moved}/{n}, lifted>1cm {lifted}/{n} success {succ}");
        }
    }
}
