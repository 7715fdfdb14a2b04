//! NeedleRegrasp's hand-over over the timings a learner will try: PSM2 closed 0, 1 or 2 steps
//! before PSM1 opens, with PSM1 first backing off along its shaft or both arms moving apart at
//! once (SurRoL's expert).

use acssil_core::env::expert::{Expert, HandOver};
use acssil_core::env::{Env, Task, MAX_STEPS};

struct Outcome {
    /// Episodes that end in success.
    success: usize,
    /// Episodes that end with PSM2 holding the needle.
    held_by_psm2: usize,
    /// The largest change of link 4's height over the step in which PSM1 opens.
    worst_hand_over_dz: f32,
}

fn hand_over_outcomes(hand_over: HandOver, seeds: std::ops::Range<u64>) -> Outcome {
    let mut env = Env::new(Task::NeedleRegrasp);
    let mut out = Outcome { success: 0, held_by_psm2: 0, worst_hand_over_dz: 0.0 };
    for seed in seeds {
        let mut obs = env.reset(seed);
        let mut expert = Expert::with_hand_over(&env, hand_over).unwrap();
        let mut success = false;
        for _ in 0..MAX_STEPS {
            let action = expert.act(&obs);
            let holder_before = env.scene().unwrap().held_by();
            let step = env.step(&action).unwrap();
            if holder_before == Some(0) && action[4] >= 0.0 {
                let dz = (step.obs.achieved_goal[2] - obs.achieved_goal[2]).abs();
                out.worst_hand_over_dz = out.worst_hand_over_dz.max(dz);
            }
            success = step.success;
            obs = step.obs;
        }
        out.success += success as usize;
        out.held_by_psm2 += (env.scene().unwrap().held_by() == Some(1)) as usize;
    }
    out
}

/// A hand-over that SurRoL completes (PSM2's fingers touch the needle in the step before PSM1
/// opens, so its `_activate` takes the slot at once) completes here, with or without the
/// back-off, and the needle does not sag while it changes hands (a free fall over one
/// sub-step is about 0.025, eight wire radii).
#[test]
fn psm2_closed_before_psm1_opens_takes_the_needle() {
    for back_off in [true, false] {
        for lead_steps in [1, 2] {
            let h = HandOver { lead_steps, back_off };
            let o = hand_over_outcomes(h, 1000..1040);
            assert_eq!((o.success, o.held_by_psm2), (40, 40), "{h:?}");
            assert!(o.worst_hand_over_dz < 1e-3, "{h:?}: link 4 moved {} in the hand-over step", o.worst_hand_over_dz);
        }
    }
}

/// Closing PSM2 in the very step PSM1 opens leaves the needle free while PSM2's jaws close
/// (SurRoL's `_activate` sees no contact from the step before, either): it is caught in only
/// some episodes, and whatever is not caught falls to the table.
#[test]
fn psm2_closing_as_psm1_opens_catches_the_needle_only_sometimes() {
    for back_off in [true, false] {
        let o = hand_over_outcomes(HandOver { lead_steps: 0, back_off }, 1000..1040);
        println!("lead 0, back_off {back_off}: {} of 40 caught, {} succeed", o.held_by_psm2, o.success);
        assert!(o.held_by_psm2 < 30, "back_off {back_off}: {} of 40 caught", o.held_by_psm2);
        assert!(o.success <= o.held_by_psm2);
    }
}
