//! Every hyper-parameter, one field each, `Default` = the paper's or DEX's value
//! (`../shared/spec/ac-ssil.md`). Serialised into every run folder.

use serde::{Deserialize, Serialize};

/// Which learner: each method is an option of its backbone, decided once at construction.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum Method {
    /// DDPG + HER, no demonstrations.
    BaseAc,
    /// SSIL on the actor only (ablation).
    ActorSsil,
    /// SSIL on actor and critic (paper eq. 8, 9).
    AcSsil,
    /// BC on demo batches with the Q-filter (Nair et al. 2018, as the DEX code writes it).
    Ddpgbc,
    /// 2,000 actor BC pre-training steps, then DDPGBC without the Q-filter.
    Col,
    /// Softmin-weighted k-NN propagation of demo actions into actor and critic.
    Dex,
    /// α d(π(s_E), a_E) on demo batches added to the actor loss (the paper's analysis baseline).
    AcBc,
    /// The critic target shaped by the distance to the nearest demo transition (SEABO-like).
    AcStd,
    /// Advantage-weighted actor-critic on the SAC backbone, with an offline phase on the demos.
    Awac,
    /// SAC with a state discriminator's style reward (adversarial motion priors).
    Amp,
}

/// Which network family a method trains.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Backbone {
    /// Deterministic actor, one critic, both with targets.
    Ddpg,
    /// Tanh-Gaussian actor, twin critics with targets, a learnable temperature.
    Sac,
}

/// What a method reads of the demonstrations (besides what `replay.demos` stores).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Guidance {
    /// Nothing.
    None,
    /// States and goals only: the learner is built from `StateDemos`, which has no actions.
    StateOnly,
    /// States with their recorded actions.
    Actions,
}

impl Method {
    pub const ALL: [Method; 10] = [
        Method::BaseAc,
        Method::ActorSsil,
        Method::AcSsil,
        Method::Ddpgbc,
        Method::Col,
        Method::Dex,
        Method::AcBc,
        Method::AcStd,
        Method::Awac,
        Method::Amp,
    ];

    pub fn name(self) -> &'static str {
        match self {
            Method::BaseAc => "base-ac",
            Method::ActorSsil => "actor-ssil",
            Method::AcSsil => "ac-ssil",
            Method::Ddpgbc => "ddpgbc",
            Method::Col => "col",
            Method::Dex => "dex",
            Method::AcBc => "ac-bc",
            Method::AcStd => "ac-std",
            Method::Awac => "awac",
            Method::Amp => "amp",
        }
    }

    pub fn guidance(self) -> Guidance {
        match self {
            Method::BaseAc => Guidance::None,
            Method::ActorSsil | Method::AcSsil | Method::AcStd | Method::Amp => Guidance::StateOnly,
            Method::Ddpgbc | Method::Col | Method::Dex | Method::AcBc | Method::Awac => Guidance::Actions,
        }
    }

    pub fn backbone(self) -> Backbone {
        match self {
            Method::Awac | Method::Amp => Backbone::Sac,
            _ => Backbone::Ddpg,
        }
    }

    pub fn uses_demos(self) -> bool {
        self.guidance() != Guidance::None
    }
}

impl core::str::FromStr for Method {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, String> {
        Method::ALL.into_iter().find(|m| m.name() == s).ok_or_else(|| {
            let names: Vec<&str> = Method::ALL.iter().map(|m| m.name()).collect();
            format!("unknown method '{s}'; valid methods: {}", names.join(", "))
        })
    }
}

impl core::fmt::Display for Method {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        f.write_str(self.name())
    }
}

/// The DDPG + HER backbone.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct DdpgConfig {
    /// Hidden width of the 3 hidden layers of actor and critic.
    pub hidden: usize,
    /// Adam learning rate of the actor.
    pub actor_lr: f64,
    /// Adam learning rate of the critic.
    pub critic_lr: f64,
    /// Discount γ.
    pub gamma: f32,
    /// Polyak rate τ of both targets, after every iteration.
    pub tau: f64,
    /// Minibatch size.
    pub batch_size: usize,
    /// Weight of mean(π(s)²) in the actor loss.
    pub action_l2: f32,
    /// Exploration noise σ: a = clip(π(s) + σ N(0, I), -1, 1).
    pub noise_eps: f32,
    /// Critic targets are clamped to [-clip_return, 0] (1 / (1 - γ)).
    pub clip_return: f32,
}

impl Default for DdpgConfig {
    fn default() -> Self {
        DdpgConfig {
            hidden: 256,
            actor_lr: 1e-3,
            critic_lr: 1e-3,
            gamma: 0.99,
            tau: 0.005,
            batch_size: 128,
            action_l2: 1.0,
            noise_eps: 0.1,
            clip_return: 100.0,
        }
    }
}

/// Keys of the demo-state search.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum MatchSpace {
    /// [norm_o(o_E), norm_g(g_E)].
    ObsGoal,
    /// norm_o(o_E) alone; labels evaluate π' with the query's goal.
    Obs,
}

/// Distance between actions.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum ActionDistance {
    /// ||a - b||² / A (the DEX code's convention).
    SquaredMean,
    /// ||a - b||₂ (the paper's literal form).
    Euclidean,
}

/// Where SSIL's neighbours come from: the two readings of eq. 7 (`ac-ssil.md`).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum SsilMemory {
    /// Every demo state, exact K-NN, the plain mean of π' at the K neighbours.
    Demos,
    /// The DEX code's memory: each iteration's HER-relabelled demo minibatch (batch_size
    /// states), softmin-weighted over the K nearest; the critic's keys are its next states.
    Batch,
}

/// Where AC-SSIL's critic penalty sits relative to the discount.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum PenaltyPlacement {
    /// y = r + γ (Q'(s', a') - α d(a', a_SSIL(s'))): eq. 9 as printed.
    Discounted,
    /// y = r + γ Q'(s', a') - α d(a', a_SSIL(s')): the DEX code's placement of its own term.
    Undiscounted,
}

impl SsilMemory {
    pub fn name(self) -> &'static str {
        match self {
            SsilMemory::Demos => "demos",
            SsilMemory::Batch => "batch",
        }
    }
}

impl PenaltyPlacement {
    pub fn name(self) -> &'static str {
        match self {
            PenaltyPlacement::Discounted => "discounted",
            PenaltyPlacement::Undiscounted => "undiscounted",
        }
    }
}

/// Which exact k-NN search answers queries (`learn::knn::Matcher`); all give the same
/// neighbours, ties included, so the choice changes speed only.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum KnnBackend {
    /// kiddo's k-d tree.
    KdTree,
    /// Every key, one query at a time: the reference the tests hold the others to.
    BruteForce,
    /// Exhaustive, batched: one matrix product gives every query-key distance, the best
    /// K + 3 are re-ranked with exact differences.
    Gemm,
    /// The fastest for the call's shape, measured by `acssil bench update`: a batch of
    /// queries (the learner's 128) by `Gemm`, a single query (the playground's) by the k-d tree.
    Auto,
}

/// State-only imitation (paper eq. 7-9).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct SsilConfig {
    /// K, neighbours per pseudo label.
    pub k_neighbours: usize,
    /// α, the weight of the distance to the pseudo label (actor and critic).
    pub ssil_weight: f32,
    #[serde(rename = "match")]
    pub match_space: MatchSpace,
    pub distance: ActionDistance,
    /// Search: `auto` (the default: the batched gemm search for the learner's batches, the
    /// k-d tree for single queries), or one of them for everything.
    pub knn: KnnBackend,
    /// Critic targets with the SSIL term are clamped to [-critic_clip, 0].
    pub critic_clip: f32,
    /// Neighbours among every demo state or among each iteration's demo minibatch.
    pub memory: SsilMemory,
    /// The critic penalty inside or outside the discount.
    pub penalty: PenaltyPlacement,
}

impl Default for SsilConfig {
    fn default() -> Self {
        SsilConfig {
            k_neighbours: 5,
            ssil_weight: 5.0,
            match_space: MatchSpace::ObsGoal,
            distance: ActionDistance::SquaredMean,
            knn: KnnBackend::Auto,
            critic_clip: 500.0,
            memory: SsilMemory::Demos,
            penalty: PenaltyPlacement::Discounted,
        }
    }
}

/// How the demonstrations enter the replay buffer (`../shared/spec/ac-ssil.md`, "How demos
/// enter training"). SSIL itself reads the demos through the state-only type whatever this says.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum DemoReplay {
    /// The DEX code's protocol, the paper's, for every method alike: the demo episodes, with
    /// their recorded actions, are stored in the replay buffer before training. Not state-only.
    Recorded,
    /// Strictly state-only: only the agent's own episodes are replayed; no action of a demo
    /// reaches the learner.
    None,
    /// State-only end to end: the demo episodes are replayed with actions inferred from their
    /// states by an inverse-dynamics model trained on the agent's own transitions (`[idm]`).
    /// The demo file is opened through the state-only type; its actions, if any, are never read.
    Inferred,
}

impl DemoReplay {
    pub fn name(self) -> &'static str {
        match self {
            DemoReplay::Recorded => "recorded",
            DemoReplay::None => "none",
            DemoReplay::Inferred => "inferred",
        }
    }
}

impl core::fmt::Display for DemoReplay {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        f.write_str(self.name())
    }
}

/// What an old config's `replay.demo_transitions` becomes.
pub const RETIRED_DEMO_TRANSITIONS: &str = "replay.demo_transitions is gone: write replay.demos = \"recorded\" \
     (what demo_transitions = true did; the default) or replay.demos = \"none\" (what false did)";

/// Why `replay.keep_demos` is refused without `replay.demos = "recorded"` (one message for a
/// new run's config and a resumed run's switch).
pub const KEEP_DEMOS_NEEDS_RECORDED: &str =
    "replay.keep_demos keeps the recorded demo episodes in the buffer; it needs replay.demos = \"recorded\"";

/// Why `ssil.memory = "batch"` refuses `ssil.match = "obs"`.
pub const BATCH_NEEDS_OBS_GOAL: &str =
    "ssil.memory = \"batch\" keys each demo minibatch on [o, g], as the DEX code does; \
     ssil.match = \"obs\" needs ssil.memory = \"demos\"";

/// Refuses the retired key with what to write instead, rather than serde's "unknown field".
fn retired_demo_transitions<'de, D: serde::Deserializer<'de>>(_: D) -> Result<(), D::Error> {
    Err(serde::de::Error::custom(RETIRED_DEMO_TRANSITIONS))
}

/// The demo-guided baselines on the DDPG backbone (`../shared/spec/surrol-dex-reference.md`
/// §3.2, §4; `ac-ssil.md`, the table of methods).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct GuidanceConfig {
    /// w, the weight of the demo term: DDPGBC, CoL, AC-BC and DEX (the DEX code's
    /// `aux_weight`), and AC-STD's α.
    pub weight: f32,
    /// CoL's actor-only BC steps on demo batches before the first online update.
    pub col_pretrain_steps: usize,
    /// DEX's neighbours among the demo minibatch.
    pub dex_k: usize,
    /// DEX and AC-STD clamp their critic targets to [-critic_clip, 0].
    pub critic_clip: f32,
}

impl Default for GuidanceConfig {
    fn default() -> Self {
        GuidanceConfig { weight: 5.0, col_pretrain_steps: 2000, dex_k: 5, critic_clip: 500.0 }
    }
}

/// The SAC backbone (AWAC, AMP), the DEX code's values (§3.2). Its γ, τ, batch, width and
/// action L2 weight are `[ddpg]`'s.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct SacConfig {
    /// Adam learning rate of actor and critics.
    pub lr: f64,
    /// Adam learning rate of log α.
    pub alpha_lr: f64,
    /// α at the start.
    pub init_temperature: f64,
    /// Adam learning rate of AMP's discriminator.
    pub disc_lr: f64,
}

impl Default for SacConfig {
    fn default() -> Self {
        SacConfig { lr: 1e-4, alpha_lr: 1e-4, init_temperature: 0.1, disc_lr: 1e-4 }
    }
}

/// AWAC (§4.7).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct AwacConfig {
    /// Iterations on demo batches before the first online update.
    pub offline_steps: usize,
    /// λ of the advantage weights softmax(adv / λ).
    pub lambda: f32,
}

impl Default for AwacConfig {
    fn default() -> Self {
        AwacConfig { offline_steps: 25_000, lambda: 1.0 }
    }
}

/// AMP (§4.8; `ac-ssil.md`: the style reward is used, which the DEX code leaves out).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct AmpConfig {
    /// Discriminator steps per episode, before its gradient iterations.
    pub disc_steps: usize,
    /// λ_GP of the gradient penalty.
    pub gradient_penalty: f32,
    /// Add r_D(s') = max(0, 1 - 0.25 (D(s') - 1)²) to the task reward; false is the DEX code.
    pub style_reward: bool,
    /// The style reward's weight beside the task reward.
    pub style_weight: f32,
}

impl Default for AmpConfig {
    fn default() -> Self {
        AmpConfig { disc_steps: 20, gradient_penalty: 10.0, style_reward: true, style_weight: 1.0 }
    }
}

/// The inverse-dynamics model f(o_t, o_t+1) -> a_t of `replay.demos = "inferred"`
/// (`learn::idm`).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct IdmConfig {
    /// Width of each hidden layer.
    pub hidden: usize,
    /// Hidden layers (ReLU); the output layer is tanh'd into the action box.
    pub hidden_layers: usize,
    /// Adam learning rate.
    pub lr: f64,
    /// Agent transitions per minibatch.
    pub batch_size: usize,
    /// Regression steps on the seed phase's random episodes, before the first labels.
    pub pretrain_updates: usize,
    /// Regression steps after each training episode.
    pub updates_per_episode: usize,
    /// The demo episodes still in the buffer are re-labelled every this many episodes.
    pub relabel_every_episodes: u64,
    /// Leave out of the loss each motion component whose wrist ended on a face of its reach
    /// box while the action pushed past it: the states show only part of such a motion, so
    /// its action cannot be read from them (`Task::wrist_reach`).
    pub mask_clamped: bool,
}

impl Default for IdmConfig {
    fn default() -> Self {
        IdmConfig {
            hidden: 256,
            hidden_layers: 2,
            lr: 1e-3,
            batch_size: 256,
            pretrain_updates: 1000,
            updates_per_episode: 10,
            relabel_every_episodes: 10,
            mask_clamped: false,
        }
    }
}

/// Replay and hindsight relabelling.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
// `retired` is private to refuse a retired key with its own message, not to stop construction.
#[allow(clippy::manual_non_exhaustive)]
pub struct ReplayConfig {
    /// Capacity in transitions (whole episodes of 50).
    pub capacity: usize,
    /// Probability of a HER "future" goal.
    pub her_future_p: f32,
    /// How the demos enter the replay buffer; `recorded` (the paper's protocol) by default.
    pub demos: DemoReplay,
    /// An option beyond the DEX code (off by default): once the buffer is full, random-slot
    /// replacement skips the demo episodes, so `recorded` demos stay for the whole run.
    pub keep_demos: bool,
    #[serde(rename = "demo_transitions", skip_serializing, deserialize_with = "retired_demo_transitions")]
    retired: (),
}

impl Default for ReplayConfig {
    fn default() -> Self {
        ReplayConfig {
            capacity: 100_000,
            her_future_p: 0.8,
            demos: DemoReplay::Recorded,
            keep_demos: false,
            retired: (),
        }
    }
}

/// The training schedule.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct TrainConfig {
    /// Env steps in all.
    pub steps: u64,
    /// Episodes of uniform random actions, without updates, at the start.
    pub seed_episodes: u64,
    /// Gradient iterations after each episode.
    pub updates_per_episode: usize,
    /// Evaluate every this many env steps.
    pub eval_every: u64,
    /// Deterministic evaluation episodes.
    pub eval_episodes: usize,
    /// Checkpoint every this many env steps.
    pub checkpoint_every: u64,
    /// A train row in metrics.csv every this many episodes.
    pub log_every_episodes: u64,
    /// Demo episodes used, the file's first ones (0: all of them); the paper's Fig. 5(c).
    pub demo_episodes: usize,
}

impl Default for TrainConfig {
    fn default() -> Self {
        TrainConfig {
            steps: 150_000,
            seed_episodes: 20,
            updates_per_episode: 40,
            eval_every: 10_000,
            eval_episodes: 20,
            checkpoint_every: 10_000,
            log_every_episodes: 20,
            demo_episodes: 0,
        }
    }
}

/// A whole run.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct Config {
    pub task: crate::env::Task,
    pub method: Method,
    pub seed: u64,
    pub ddpg: DdpgConfig,
    pub ssil: SsilConfig,
    pub guidance: GuidanceConfig,
    pub sac: SacConfig,
    pub awac: AwacConfig,
    pub amp: AmpConfig,
    pub replay: ReplayConfig,
    pub idm: IdmConfig,
    pub train: TrainConfig,
    pub compute: ComputeConfig,
}

/// How the arithmetic runs: the GEMM kernels (`learn::kernels`). How-only: `native` and
/// `portable` train the same method and differ only in float summation order.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct ComputeConfig {
    /// `native` (the default: AVX-512 where the CPU has it) or `portable` (AVX2+FMA: the
    /// same bits on every x86_64 machine, and the kernels of every run made before issue 56).
    pub kernels: crate::learn::kernels::KernelChoice,
}

impl Default for Config {
    fn default() -> Self {
        Config {
            task: crate::env::Task::NeedlePick,
            method: Method::AcSsil,
            seed: 1,
            ddpg: DdpgConfig::default(),
            ssil: SsilConfig::default(),
            guidance: GuidanceConfig::default(),
            sac: SacConfig::default(),
            awac: AwacConfig::default(),
            amp: AmpConfig::default(),
            replay: ReplayConfig::default(),
            idm: IdmConfig::default(),
            train: TrainConfig::default(),
            compute: ComputeConfig::default(),
        }
    }
}

/// The largest sizes a config may ask for: far above anything the paper uses, low enough that a
/// mistyped or corrupted value is refused before it allocates (a 10^9-wide layer would ask for
/// exabytes).
const MAX_HIDDEN: usize = 4096;
const MAX_HIDDEN_LAYERS: usize = 16;
const MAX_BATCH: usize = 65_536;
const MAX_CAPACITY: usize = 10_000_000;
const MAX_NEIGHBOURS: usize = 1024;
const MAX_PER_EPISODE: usize = 100_000;

impl Config {
    /// Refuses a config that cannot train: sizes of zero or beyond the limits above, values that
    /// are not finite, probabilities outside [0, 1], a schedule whose checkpoints fall between
    /// logging windows. Every way a config is made (file, `--set`, checkpoint) passes here.
    pub fn check(&self) -> Result<(), String> {
        non_finite_key(&serde_json::to_value(self).map_err(|e| e.to_string())?, "")
            .map_or(Ok(()), |key| Err(format!("{key} is not a finite number")))?;
        let sizes: [(&str, usize, usize); 9] = [
            ("ddpg.hidden", self.ddpg.hidden, MAX_HIDDEN),
            ("ddpg.batch_size", self.ddpg.batch_size, MAX_BATCH),
            ("ssil.k_neighbours", self.ssil.k_neighbours, MAX_NEIGHBOURS),
            ("guidance.dex_k", self.guidance.dex_k, MAX_NEIGHBOURS),
            ("idm.hidden", self.idm.hidden, MAX_HIDDEN),
            ("idm.hidden_layers", self.idm.hidden_layers, MAX_HIDDEN_LAYERS),
            ("idm.batch_size", self.idm.batch_size, MAX_BATCH),
            ("train.updates_per_episode", self.train.updates_per_episode, MAX_PER_EPISODE),
            ("train.eval_episodes", self.train.eval_episodes, MAX_PER_EPISODE),
        ];
        for (key, value, max) in sizes {
            if value == 0 || value > max {
                return Err(format!("{key} = {value} is outside 1..={max}"));
            }
        }
        if !(crate::env::MAX_STEPS..=MAX_CAPACITY).contains(&self.replay.capacity) {
            let (capacity, low) = (self.replay.capacity, crate::env::MAX_STEPS);
            return Err(format!("replay.capacity = {capacity} is outside {low}..={MAX_CAPACITY} (transitions)"));
        }
        for (key, p) in [("replay.her_future_p", self.replay.her_future_p), ("ddpg.gamma", self.ddpg.gamma)] {
            if !(0.0..=1.0).contains(&p) {
                return Err(format!("{key} = {p} is outside [0, 1]"));
            }
        }
        if self.idm.relabel_every_episodes == 0 {
            return Err("idm.relabel_every_episodes must be at least 1".into());
        }
        if self.replay.keep_demos && self.replay.demos != DemoReplay::Recorded {
            return Err(KEEP_DEMOS_NEEDS_RECORDED.into());
        }
        if self.ssil.memory == SsilMemory::Batch && self.ssil.match_space == MatchSpace::Obs {
            return Err(BATCH_NEEDS_OBS_GOAL.into());
        }
        let t = &self.train;
        let log_steps = t.log_every_episodes.saturating_mul(crate::env::MAX_STEPS as u64);
        if log_steps == 0 || !t.checkpoint_every.is_multiple_of(log_steps) || !t.eval_every.is_multiple_of(log_steps) {
            return Err(format!(
                "train.checkpoint_every and train.eval_every must be multiples of train.log_every_episodes * {} ({log_steps})",
                crate::env::MAX_STEPS
            ));
        }
        if t.checkpoint_every == 0 || t.eval_every == 0 {
            return Err("train.checkpoint_every and train.eval_every must be at least one logging window".into());
        }
        Ok(())
    }
}

/// The first key (dotted) whose value serialised to null: serde_json writes NaN and infinity
/// as null, and a config has no optional fields.
fn non_finite_key(value: &serde_json::Value, prefix: &str) -> Option<String> {
    match value {
        serde_json::Value::Null => Some(prefix.to_string()),
        serde_json::Value::Object(map) => map
            .iter()
            .find_map(|(k, v)| non_finite_key(v, &if prefix.is_empty() { k.clone() } else { format!("{prefix}.{k}") })),
        _ => None,
    }
}

/// Settings that choose how, not what, is computed: the k-NN search (every backend is exact,
/// the same neighbours ties included) and the GEMM kernels (the same arithmetic in another
/// summation order). Runs that differ only in these are runs of one setting.
pub const HOW_ONLY_KEYS: [&str; 2] = ["ssil.knn", "compute.kernels"];

/// `cfg` with every `HOW_ONLY_KEYS` setting at its default: two configs that train the same
/// thing map to the same value.
pub fn without_how_only(cfg: &Config) -> Config {
    let mut c = cfg.clone();
    c.ssil.knn = SsilConfig::default().knn;
    c.compute = ComputeConfig::default();
    c
}

/// `first_difference` apart from `HOW_ONLY_KEYS`: where two configs would train different things.
pub fn first_substantive_difference(a: &Config, b: &Config) -> Option<(String, String, String)> {
    first_difference(&without_how_only(a), &without_how_only(b))
}

/// The first key (dotted, in order) where two configs differ, with both values as JSON.
pub fn first_difference(a: &Config, b: &Config) -> Option<(String, String, String)> {
    fn walk(a: &serde_json::Value, b: &serde_json::Value, prefix: &str) -> Option<(String, String, String)> {
        match (a, b) {
            (serde_json::Value::Object(x), serde_json::Value::Object(y)) => {
                let keys: std::collections::BTreeSet<&String> = x.keys().chain(y.keys()).collect();
                keys.into_iter().find_map(|k| {
                    let key = if prefix.is_empty() { k.clone() } else { format!("{prefix}.{k}") };
                    let null = serde_json::Value::Null;
                    walk(x.get(k).unwrap_or(&null), y.get(k).unwrap_or(&null), &key)
                })
            }
            (x, y) if x == y => None,
            (x, y) => Some((prefix.to_string(), x.to_string(), y.to_string())),
        }
    }
    walk(&serde_json::to_value(a).ok()?, &serde_json::to_value(b).ok()?, "")
}

#[cfg(test)]
mod how_only_tests {
    use super::*;

    #[test]
    fn how_only_settings_are_no_difference_and_others_are() {
        let mut tree = Config::default();
        tree.ssil.knn = KnnBackend::KdTree;
        let (key, held, wanted) = first_difference(&tree, &Config::default()).unwrap();
        assert!(HOW_ONLY_KEYS.contains(&key.as_str()), "{key}");
        assert_eq!((held.as_str(), wanted.as_str()), ("\"kd-tree\"", "\"auto\""));
        assert_eq!(first_substantive_difference(&tree, &Config::default()), None);
        assert_eq!(without_how_only(&tree), without_how_only(&Config::default()));
        let mut portable = tree.clone();
        portable.compute.kernels = crate::learn::kernels::KernelChoice::Portable;
        let (key, held, _) = first_difference(&portable, &Config::default()).unwrap();
        assert_eq!((key.as_str(), held.as_str()), ("compute.kernels", "\"portable\""));
        assert!(HOW_ONLY_KEYS.contains(&key.as_str()));
        assert_eq!(first_substantive_difference(&portable, &Config::default()), None);
        let mut k10 = tree.clone();
        k10.ssil.k_neighbours = 10;
        assert_eq!(
            first_substantive_difference(&k10, &Config::default()).map(|d| d.0).as_deref(),
            Some("ssil.k_neighbours")
        );
    }
}
