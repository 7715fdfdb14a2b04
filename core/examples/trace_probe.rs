use acssil_core::env::{Env, Task};
use acssil_core::env::expert::Expert;
use acssil_core::seed::Rng32;
fn main() {
    let task = Task::NeedlePick;
    let mut rng = Rng32::from_seed(5);
    for ep in 0..4 {
        let mut env = Env::new(task);
        let mut obs = env.reset(1000 + ep);
        let mut ex = Expert::new(&env).unwrap();
        println!("--- ep {ep}");
        for t in 0..30 {
            let mut act = ex.act(&obs);
            let clean = act.clone();
            act[0] += 0.05 * rng.normal();
            obs = env.step(&act).unwrap().obs;
            let s = env.scene().unwrap();
            let a = &s.arms[0];
            println!("t{t} act {:?} tip {:.4?} needle {:.4?} jaw {:.3} half {:.3?} touch {:?} weld {:?}", clean.iter().map(|v| (v*100.0).round()/100.0).collect::<Vec<_>>(), a.tip().to_array(), obs.achieved_goal, a.jaw(), a.half, a.touching, s.held_by());
        }
    }
}
