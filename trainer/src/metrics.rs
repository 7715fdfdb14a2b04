//! metrics.csv and idm.csv: their columns, and the logging window of episodes whose sums
//! make one row (the trainer writes the rows; a checkpoint holds the window in progress).

use acssil_core::learn::ddpg::UpdateStats;
use acssil_core::learn::idm::IdmStats;
use acssil_core::learn::trainer::EpisodeOutcome;

/// metrics.csv's columns: the train and eval rows share them (an eval row leaves the train columns empty).
pub const HEADER: &str = "step,episode,kind,train/success_rate,eval/success_rate,eval/return,train/critic_loss,train/actor_loss,train/q_mean,train/ssil_distance,perf/knn_ms,perf/env_steps_per_s,perf/update_steps_per_s";

/// `replay.demos = "inferred"` runs: the inverse-dynamics model per logging window, beside
/// metrics.csv (whose columns stay those of every other run).
pub const IDM_HEADER: &str = "step,episode,idm/loss,idm/jaw_sign_agreement,idm/relabel_change";

/// Sums over one logging window of episodes; a checkpoint holds the one in progress.
#[derive(Clone, Default, serde::Serialize, serde::Deserialize)]
pub struct Window {
    episodes: u64,
    successes: u64,
    updated: u64,
    stats: UpdateStats,
    updates: u64,
    rollout_s: f64,
    update_s: f64,
    idm_episodes: u64,
    idm: IdmStats,
    relabels: u64,
    relabel_change: f32,
}

impl Window {
    pub fn add(&mut self, o: &EpisodeOutcome) {
        self.episodes += 1;
        if let Some(s) = o.idm {
            self.idm_episodes += 1;
            self.idm.loss += s.loss;
            self.idm.jaw_sign_agreement += s.jaw_sign_agreement;
        }
        if let Some(c) = o.relabel_change {
            self.relabels += 1;
            self.relabel_change += c;
        }
        self.successes += o.success as u64;
        self.rollout_s += o.rollout_seconds;
        self.update_s += o.update_seconds;
        if let Some(s) = o.update {
            self.updated += 1;
            self.updates += o.updates as u64;
            self.stats.critic_loss += s.critic_loss;
            self.stats.actor_loss += s.actor_loss;
            self.stats.q_mean += s.q_mean;
            self.stats.ssil_distance += s.ssil_distance;
            self.stats.knn_seconds += s.knn_seconds;
        }
    }

    /// Training success over the window's episodes.
    pub fn success_rate(&self) -> f64 {
        self.successes as f64 / self.episodes.max(1) as f64
    }

    pub fn idm_row(&self, step: u64, episode: u64) -> String {
        let mean = |v: f32, n: u64| if n == 0 { String::new() } else { format!("{}", v / n as f32) };
        format!(
            "{step},{episode},{},{},{}",
            mean(self.idm.loss, self.idm_episodes),
            mean(self.idm.jaw_sign_agreement, self.idm_episodes),
            mean(self.relabel_change, self.relabels)
        )
    }

    pub fn row(&self, step: u64, episode: u64) -> String {
        let n = self.updated.max(1) as f32;
        let mean = |v: f32| if self.updated == 0 { String::new() } else { format!("{}", v / n) };
        format!(
            "{step},{episode},train,{},,,{},{},{},{},{:.4},{:.1},{:.1}",
            self.successes as f64 / self.episodes.max(1) as f64,
            mean(self.stats.critic_loss),
            mean(self.stats.actor_loss),
            mean(self.stats.q_mean),
            mean(self.stats.ssil_distance),
            self.stats.knn_seconds * 1e3 / self.updates.max(1) as f64,
            (self.episodes * 50) as f64 / self.rollout_s.max(1e-9),
            self.updates as f64 / self.update_s.max(1e-9),
        )
    }
}
