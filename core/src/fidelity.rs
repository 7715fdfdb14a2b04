//! Open-loop fidelity to SurRoL: replay a recording's actions from its starts in our scene and
//! measure, per step, how far our tool tips, object and jaws are from SurRoL's, when the grasp
//! weld is made and dropped, and whether the episode ends the same way.
//!
//! Tip positions come from each observation's wrist pose through our tool model (the wrist
//! plus the rotation times the shaft's tip offset), for both simulators alike, so the tip error
//! is the wrist pose's error where the object meets the tool. Distances are in mm real (1 sim
//! unit = 0.2 m).

use glam::Vec3;
use serde::{Deserialize, Serialize};

use crate::env::gripper::TIP_OFFSET;
use crate::env::{quat_from_pybullet_euler, Env, EnvError, StartError, SCALING};
use crate::io::record::{RecordedEpisode, Recording};

/// mm real per sim unit.
const MM_PER_UNIT: f32 = 1000.0 / SCALING;
/// A grasp event matches when it happens within this many steps in both simulators.
pub const EVENT_SLACK: usize = 1;

/// What happened to the weld in one step.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
pub enum GraspEvent {
    /// The weld to arm `arm` was made in step `step` (1-based: after the step-th action).
    Made { arm: usize, step: usize },
    /// The weld to arm `arm` was dropped in step `step`.
    Dropped { arm: usize, step: usize },
}

/// The weld events of a sequence of holders (index 0 is the state after reset).
pub fn grasp_events(held: &[Option<usize>]) -> Vec<GraspEvent> {
    let mut events = vec![];
    for (step, w) in held.windows(2).enumerate() {
        if w[0] != w[1] {
            if let Some(arm) = w[0] {
                events.push(GraspEvent::Dropped { arm, step: step + 1 });
            }
            if let Some(arm) = w[1] {
                events.push(GraspEvent::Made { arm, step: step + 1 });
            }
        }
    }
    events
}

/// Whether two event lists are the same events, each within [`EVENT_SLACK`] steps.
pub fn events_match(ours: &[GraspEvent], theirs: &[GraspEvent]) -> bool {
    let near = |a: &GraspEvent, b: &GraspEvent| match (a, b) {
        (GraspEvent::Made { arm: x, step: s }, GraspEvent::Made { arm: y, step: t })
        | (GraspEvent::Dropped { arm: x, step: s }, GraspEvent::Dropped { arm: y, step: t }) => {
            x == y && s.abs_diff(*t) <= EVENT_SLACK
        }
        _ => false,
    };
    ours.len() == theirs.len() && ours.iter().zip(theirs).all(|(a, b)| near(a, b))
}

/// One episode replayed in our scene.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct EpisodeReplay {
    pub seed: u64,
    /// Per step (51, reset included) and arm: tool tip distance, mm real.
    pub tip_mm: Vec<Vec<f32>>,
    /// Per step: the object's position (the observation's), mm real.
    pub object_mm: Vec<f32>,
    /// Per step and arm: |jaw reading difference|, rad.
    pub jaw_rad: Vec<Vec<f32>>,
    pub ours_events: Vec<GraspEvent>,
    pub surrol_events: Vec<GraspEvent>,
    /// How far the object ended from where it started, in each simulator, mm real.
    pub ours_travel_mm: f32,
    pub surrol_travel_mm: f32,
    pub ours_success: bool,
    pub surrol_success: bool,
}

/// The tool tips of an observation, one per arm, as our tool model places them.
pub fn tips(obs: &[f32], arms: usize) -> Vec<Vec3> {
    (0..arms)
        .map(|i| {
            let o = &obs[7 * i..7 * i + 7];
            let wrist = Vec3::new(o[0], o[1], o[2]);
            wrist + quat_from_pybullet_euler([o[3], o[4], o[5]]) * Vec3::new(0.0, TIP_OFFSET, 0.0)
        })
        .collect()
}

/// Why an episode could not be replayed.
#[derive(Debug, thiserror::Error, PartialEq)]
pub enum ReplayError {
    #[error("its start: {0}")]
    Start(#[from] StartError),
    #[error("its actions: {0}")]
    Step(#[from] EnvError),
}

/// Replays one recorded episode in `env` (of the recording's task).
pub fn replay(env: &mut Env, episode: &RecordedEpisode) -> Result<EpisodeReplay, ReplayError> {
    let task = env.task();
    let arms = task.arms();
    let mut obs = vec![env.reset_from(&episode.start)?.observation];
    let mut held = vec![env.scene().and_then(|s| s.held_by())];
    let mut success = false;
    for a in &episode.actions {
        let step = env.step(a)?;
        success = step.success;
        obs.push(step.obs.observation);
        held.push(env.scene().and_then(|s| s.held_by()));
    }
    let object = 7 * arms;
    let dist = |a: Vec3, b: Vec3| (a - b).length() * MM_PER_UNIT;
    let at = |o: &[f32]| Vec3::new(o[object], o[object + 1], o[object + 2]);
    let mut tip_mm = vec![];
    let mut object_mm = vec![];
    let mut jaw_rad = vec![];
    for (ours, theirs) in obs.iter().zip(&episode.obs) {
        tip_mm.push(tips(ours, arms).into_iter().zip(tips(theirs, arms)).map(|(a, b)| dist(a, b)).collect());
        object_mm.push(dist(at(ours), at(theirs)));
        jaw_rad.push((0..arms).map(|i| (ours[7 * i + 6] - theirs[7 * i + 6]).abs()).collect());
    }
    let travel = |o: &[Vec<f32>]| match (o.first(), o.last()) {
        (Some(a), Some(b)) => dist(at(a), at(b)),
        _ => 0.0,
    };
    Ok(EpisodeReplay {
        seed: episode.seed,
        ours_travel_mm: travel(&obs),
        surrol_travel_mm: travel(&episode.obs),
        tip_mm,
        object_mm,
        jaw_rad,
        ours_events: grasp_events(&held),
        surrol_events: grasp_events(&episode.held),
        ours_success: success,
        surrol_success: *episode.success.last().unwrap_or(&false),
    })
}

/// The median and 95th percentile of a sample (nearest rank), or zeros for none.
pub fn median_p95(values: &mut [f32]) -> (f32, f32) {
    if values.is_empty() {
        return (0.0, 0.0);
    }
    values.sort_by(f32::total_cmp);
    let rank = |q: f32| values[((q * values.len() as f32).ceil() as usize).clamp(1, values.len()) - 1];
    (rank(0.5), rank(0.95))
}

/// One recording's numbers: what the fidelity test holds the scene to.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct KindSummary {
    pub task: String,
    pub kind: String,
    pub episodes: usize,
    /// Starts our scene refused (each with its reason in `refused_because`).
    pub refused: usize,
    pub refused_because: Vec<String>,
    pub tip_mm_median: f32,
    pub tip_mm_p95: f32,
    /// The tip error at the last step only (the drift of a whole episode).
    pub tip_mm_final_median: f32,
    pub object_mm_median: f32,
    pub object_mm_p95: f32,
    pub object_mm_final_median: f32,
    /// The object's error right after reset and settling (the start itself).
    pub object_mm_reset_median: f32,
    pub jaw_rad_median: f32,
    pub jaw_rad_p95: f32,
    /// The jaw error at the last step (a jaw closed on the object reads its grip).
    pub jaw_rad_final_median: f32,
    /// The median distance the object ended from its start, in SurRoL and in ours.
    pub surrol_travel_mm_median: f32,
    pub ours_travel_mm_median: f32,
    /// Share of episodes whose weld events all match within ±1 step.
    pub events_agree: f32,
    /// Share of SurRoL's episodes with a weld, and of ours.
    pub surrol_grasped: f32,
    pub ours_grasped: f32,
    /// Share of episodes with the same final success in both.
    pub outcome_agree: f32,
    pub surrol_success: f32,
    pub ours_success: f32,
}

/// Replays every episode of a recording in scene version `version` (one of
/// `BUILDABLE_SCENE_VERSIONS`) and summarises them.
pub fn summarise(
    recording: &Recording,
    version: u32,
) -> Result<(KindSummary, Vec<EpisodeReplay>), crate::env::EnvError> {
    let mut env = Env::with_version(recording.task, version)?;
    let mut replays = vec![];
    let mut refused_because = vec![];
    for e in &recording.episodes {
        match replay(&mut env, e) {
            Ok(r) => replays.push(r),
            Err(err) => refused_because.push(format!("seed {}: {err}", e.seed)),
        }
    }
    let n = replays.len().max(1) as f32;
    let share = |f: &dyn Fn(&EpisodeReplay) -> bool| replays.iter().filter(|r| f(r)).count() as f32 / n;
    let mut tip: Vec<f32> = replays.iter().flat_map(|r| r.tip_mm.iter().flatten().copied()).collect();
    let mut tip_final: Vec<f32> = replays.iter().flat_map(|r| r.tip_mm.last().into_iter().flatten().copied()).collect();
    let mut object: Vec<f32> = replays.iter().flat_map(|r| r.object_mm.iter().copied()).collect();
    let mut object_final: Vec<f32> = replays.iter().filter_map(|r| r.object_mm.last().copied()).collect();
    let mut object_reset: Vec<f32> = replays.iter().filter_map(|r| r.object_mm.first().copied()).collect();
    let mut jaw_final: Vec<f32> =
        replays.iter().flat_map(|r| r.jaw_rad.last().into_iter().flatten().copied()).collect();
    let mut jaw: Vec<f32> = replays.iter().flat_map(|r| r.jaw_rad.iter().flatten().copied()).collect();
    let (tip_mm_median, tip_mm_p95) = median_p95(&mut tip);
    let (object_mm_median, object_mm_p95) = median_p95(&mut object);
    let (jaw_rad_median, jaw_rad_p95) = median_p95(&mut jaw);
    let summary = KindSummary {
        task: recording.task.name().to_string(),
        kind: recording.kind.clone(),
        episodes: recording.episodes.len(),
        refused: refused_because.len(),
        refused_because,
        tip_mm_median,
        tip_mm_p95,
        tip_mm_final_median: median_p95(&mut tip_final).0,
        object_mm_median,
        object_mm_p95,
        object_mm_final_median: median_p95(&mut object_final).0,
        object_mm_reset_median: median_p95(&mut object_reset).0,
        jaw_rad_median,
        jaw_rad_p95,
        jaw_rad_final_median: median_p95(&mut jaw_final).0,
        surrol_travel_mm_median: median_p95(&mut replays.iter().map(|r| r.surrol_travel_mm).collect::<Vec<_>>()).0,
        ours_travel_mm_median: median_p95(&mut replays.iter().map(|r| r.ours_travel_mm).collect::<Vec<_>>()).0,
        events_agree: share(&|r| events_match(&r.ours_events, &r.surrol_events)),
        surrol_grasped: share(&|r| r.surrol_events.iter().any(|e| matches!(e, GraspEvent::Made { .. }))),
        ours_grasped: share(&|r| r.ours_events.iter().any(|e| matches!(e, GraspEvent::Made { .. }))),
        outcome_agree: share(&|r| r.ours_success == r.surrol_success),
        surrol_success: share(&|r| r.surrol_success),
        ours_success: share(&|r| r.ours_success),
    };
    Ok((summary, replays))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn events_are_read_from_the_holder_sequence() {
        let held = [Some(0), Some(0), None, None, Some(1), Some(0)];
        assert_eq!(
            grasp_events(&held),
            vec![
                GraspEvent::Dropped { arm: 0, step: 2 },
                GraspEvent::Made { arm: 1, step: 4 },
                GraspEvent::Dropped { arm: 1, step: 5 },
                GraspEvent::Made { arm: 0, step: 5 },
            ]
        );
    }

    #[test]
    fn events_match_within_one_step_only() {
        let made = |arm, step| GraspEvent::Made { arm, step };
        assert!(events_match(&[made(0, 10)], &[made(0, 11)]));
        assert!(!events_match(&[made(0, 10)], &[made(0, 12)]));
        assert!(!events_match(&[made(0, 10)], &[made(1, 10)]));
        assert!(!events_match(&[made(0, 10)], &[]));
        assert!(events_match(&[], &[]));
    }

    #[test]
    fn quantiles_are_nearest_rank() {
        let mut v: Vec<f32> = (1..=100).rev().map(|x| x as f32).collect();
        assert_eq!(median_p95(&mut v), (50.0, 95.0));
        assert_eq!(median_p95(&mut []), (0.0, 0.0));
    }
}
