//! The active-learning config (RON `Active(...)`): which generation and
//! training configs it drives, the criterion, and the round sizes.
//!
//! Its paths (`generate`, `train`, `test.data`) follow the rule of scene
//! files: a relative path is taken from the folder of the config file.

use super::ActiveError;
use crate::core::scene::SceneError;
use crate::engine::dataset::{GenerateConfig, Split};
use crate::learn::train::TrainConfig;
use crate::plan::planner::CemConfig;
use serde::{Deserialize, Serialize};
use std::path::{Path, PathBuf};

/// Most rounds of one run.
pub const MAX_ROUNDS: u64 = 10_000;
/// Most candidates of one round's pool (each is simulated and held in
/// memory while it is scored).
pub const MAX_POOL: u64 = 100_000;

/// The first draw id of the `Progress` probe ([`ActiveConfig::progress_probe`]):
/// past every round's pool, since `rounds * pool` is at most this.
pub const PROBE_FIRST: u64 = crate::engine::dataset::MAX_SAMPLES;

/// How a round chooses the draws it simulates and keeps.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub enum Criterion {
    /// The control: the first `per_round` draws of the pool.
    Random,
    /// The paper's loop: each draw is a goal (its initial state and the
    /// state its own cut leaves); the current model plans a cut for it by
    /// CEM, the plan is executed in the simulator from the same initial
    /// state, and the executed (state, plan, outcome) is the new sample.
    OnPolicy,
    /// The variance of an ensemble's predicted outcomes: `heads` networks
    /// (the model and `heads - 1` more of the same kind, each from its own
    /// seed, trained alongside on the same data), scored on the whole
    /// pool; the draws they disagree on most are kept. The score reads
    /// only a draw's initial state and cut, never its outcome.
    Disagreement {
        /// Networks in the ensemble, 3 to 5.
        heads: usize,
    },
    /// The current model's prediction loss (`loss_s`) on the whole pool,
    /// simulated (it is cheap); the draws it predicts worst are kept.
    Error,
    /// Learning progress: the whole pool is simulated and the current
    /// model's loss is measured per region (ingredient kind × single or
    /// sequential cut); each region gets a share of the round's samples in
    /// proportion to how fast its mean loss fell since the round before,
    /// and its draws are taken at random within it. A region whose loss
    /// stays high because its outcomes are chaotic stops drawing samples,
    /// where `Error` would keep chasing it ([`super::choose_by_progress`]).
    Progress,
}

impl Criterion {
    /// The criterion's name as the log and the docs write it.
    pub fn name(&self) -> String {
        match self {
            Self::Random => "random".into(),
            Self::OnPolicy => "on-policy".into(),
            Self::Disagreement { heads } => format!("disagreement:{heads}"),
            Self::Error => "error".into(),
            Self::Progress => "progress".into(),
        }
    }

    /// Networks trained: the ensemble's heads, or the model alone.
    pub fn networks(&self) -> usize {
        match self {
            Self::Disagreement { heads } => *heads,
            Self::Random | Self::OnPolicy | Self::Error | Self::Progress => 1,
        }
    }
}

/// A fixed held-out set each round's model is judged on, as
/// `eval-predict --expected` judges it.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct TestSpec {
    /// A data set made by `mandoline generate` (with another seed than the
    /// run's) through the same camera; a relative path is from the config
    /// file's folder. It is opened when the run starts.
    pub data: PathBuf,
    /// Its split judged.
    #[serde(default = "default_split")]
    pub split: Split,
    /// Judge only its first this many samples.
    #[serde(default, deserialize_with = "present")]
    pub limit: Option<usize>,
    /// The spread of the expected outcomes, `<mm>[:<n>]` as
    /// `eval-predict --expected` takes it (default `1:8`: eight cuts over
    /// ±1 mm).
    #[serde(default = "default_expected")]
    pub expected: String,
    /// Also plan this many of its samples (the first of the split) with
    /// `cem` through the model (the run's `cem` settings), execute the plans
    /// in the simulator and count the executed-plan successes
    /// (`eval-plan --planner cem`); none: not planned.
    #[serde(default, deserialize_with = "present")]
    pub plans: Option<usize>,
}

fn default_split() -> Split {
    Split::Test
}
fn default_expected() -> String {
    "1:8".into()
}
fn default_cem() -> CemConfig {
    CemConfig { population: 32, elites: 6, iterations: 6, ..CemConfig::default() }
}

/// An optional field written without `Some(...)`.
fn present<'de, D: serde::Deserializer<'de>, T: Deserialize<'de>>(d: D) -> Result<Option<T>, D::Error> {
    T::deserialize(d).map(Some)
}

/// An active-learning run, as written in its file.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(rename = "Active", deny_unknown_fields)]
pub struct ActiveConfig {
    /// Name of the run.
    pub name: String,
    /// The generation config the draws come from (`Generate(...)`, with
    /// `episodes: false`); its `samples` and `seed` are not used.
    pub generate: PathBuf,
    /// The training config (`Train(...)`): its network, batch, learning
    /// rate and schedule, augmentation and device. Its `data`, `out`,
    /// `seed` and `max_steps` are replaced (the run's data set and folder,
    /// this config's `seed`, `rounds * steps_per_round`).
    pub train: PathBuf,
    /// How each round chooses its draws.
    pub criterion: Criterion,
    /// The share of every round's samples drawn at random from the pool
    /// whatever the criterion (0 to 1; `Random` ignores it): top-k batches
    /// are redundant and can lose to random.
    #[serde(default)]
    pub random_fraction: f64,
    /// Rounds. Round 0 is random for every criterion (there is no trained
    /// model to score with yet).
    pub rounds: u64,
    /// Candidate draws proposed per round: round `r`'s pool is the draw ids
    /// `r * pool .. (r + 1) * pool`.
    pub pool: u64,
    /// Samples simulated and added per round (at most `pool`).
    pub per_round: u64,
    /// Training steps per round, the same for every criterion (each head of
    /// an ensemble takes them all).
    pub steps_per_round: u64,
    /// Seed of everything: the draws (it replaces the generation config's
    /// seed), the random share, the plans and the networks (it replaces the
    /// training config's seed).
    #[serde(default)]
    pub seed: u64,
    /// `Progress` only: measure each region's loss on a fixed probe of this
    /// many draws instead of on each round's candidates. The probe is
    /// simulated when the run opens (draw ids from [`PROBE_FIRST`], outside
    /// every round's pool; never trained on), so every round measures the
    /// same samples, and a region's progress is no longer partly the noise
    /// of which draws its pool held. 0 (the default): the round's
    /// candidates.
    #[serde(default)]
    pub progress_probe: u64,
    /// The on-policy planner's CEM on the model (default: 32 candidates, 6
    /// elites, 6 iterations).
    #[serde(default = "default_cem")]
    pub cem: CemConfig,
    /// A held-out set judged after every round (none: not judged).
    #[serde(default, deserialize_with = "present")]
    pub test: Option<TestSpec>,
}

/// A loaded run: the config and the configs it names, with their texts.
#[derive(Clone, Debug)]
pub struct ActiveSpec {
    /// The run's config, its paths resolved.
    pub config: ActiveConfig,
    /// Its text as written.
    pub text: String,
    /// The generation config, its seed the run's.
    pub generate: GenerateConfig,
    /// Its text as written.
    pub generate_written: String,
    /// Its text as the data set's manifest records it: as written, with the
    /// run's seed as a `// --seed` line.
    pub generate_text: String,
    /// The training config, as the run trains it (see [`ActiveConfig::train`]).
    pub train: TrainConfig,
    /// Its text as written.
    pub train_text: String,
}

impl ActiveSpec {
    /// Reads and validates `path` and the configs it names.
    pub fn load(path: impl AsRef<Path>) -> Result<Self, ActiveError> {
        let path = path.as_ref();
        let text = crate::core::scene::read_text(path)?;
        Self::parse(&text, path)
    }

    /// Parses and validates the text of config file `path` and loads the
    /// configs it names (relative paths from `path`'s folder).
    pub fn parse(text: &str, path: impl AsRef<Path>) -> Result<Self, ActiveError> {
        let path = path.as_ref().to_path_buf();
        let mut config: ActiveConfig = crate::core::scene::parse_ron(text, &path)?;
        let dir = path.parent().unwrap_or(Path::new("")).to_path_buf();
        let at = |p: &mut PathBuf| {
            if p.is_relative() {
                *p = dir.join(&*p);
            }
        };
        at(&mut config.generate);
        at(&mut config.train);
        if let Some(t) = &mut config.test {
            at(&mut t.data);
        }
        let invalid = |field: &str, message: String| SceneError::Invalid {
            path: path.clone(),
            field: field.into(),
            message,
        };
        config.validate().map_err(|(f, m)| invalid(f, m))?;
        let exists = |field: &str, p: &Path| {
            if p.exists() {
                Ok(())
            } else {
                Err(invalid(
                    field,
                    format!(
                        "{} does not exist (a relative path is taken from the config file's folder)",
                        p.display()
                    ),
                ))
            }
        };
        exists("generate", &config.generate)?;
        exists("train", &config.train)?;
        let (generate, generate_written) = load_generate(&config, &invalid)?;
        let (train, train_text) = load_train(&config, &invalid)?;
        let seed = config.seed;
        let spec = Self {
            config,
            text: text.to_string(),
            generate,
            generate_text: generate_written.clone(),
            generate_written,
            train,
            train_text,
        };
        Ok(spec.seeded(seed))
    }

    /// The run with seed `seed` in place of its config's (`active --seed`,
    /// recorded in [`ActiveSpec::text`] as a `// --seed` line).
    pub fn with_seed(mut self, seed: u64) -> Self {
        self.text.push_str(&format!("\n// --seed {seed}\n"));
        self.seeded(seed)
    }

    /// The seed set everywhere it is used: the draws (the generation
    /// config's seed, recorded in its text as `generate --seed` records
    /// it), the networks and the choices.
    fn seeded(mut self, seed: u64) -> Self {
        self.config.seed = seed;
        self.generate.seed = seed;
        self.train.seed = seed;
        self.generate_text = format!("{}\n// --seed {seed}\n", self.generate_written);
        self
    }

    /// The training config as a run in folder `out` trains it: its data
    /// set `out/data`, its checkpoints under `out/checkpoints`.
    pub fn train_in(&self, out: &Path) -> TrainConfig {
        let mut t = self.train.clone();
        t.data = out.join("data");
        t.out = out.join("checkpoints");
        t
    }
}

/// The generation config `config.generate`, seeded by `config.seed`.
fn load_generate(
    config: &ActiveConfig,
    invalid: &dyn Fn(&str, String) -> SceneError,
) -> Result<(GenerateConfig, String), ActiveError> {
    let (mut generate, text) = GenerateConfig::load(&config.generate)?;
    if generate.episodes {
        return Err(invalid(
            "generate",
            format!(
                "{} draws episodes (episodes: true); active learning draws single samples: set episodes: false",
                config.generate.display()
            ),
        )
        .into());
    }
    // The seed comes from the run ([`ActiveSpec::seeded`]).
    generate.seed = config.seed;
    Ok((generate, text))
}

/// The training config `config.train`, as the run trains it.
fn load_train(
    config: &ActiveConfig,
    invalid: &dyn Fn(&str, String) -> SceneError,
) -> Result<(TrainConfig, String), ActiveError> {
    let (mut train, text) = TrainConfig::load(&config.train)?;
    for (field, given) in
        [("negatives", train.negatives.is_some()), ("expected_targets", train.expected_targets.is_some())]
    {
        if given {
            return Err(invalid(
                "train",
                format!(
                    "{} gives `{field}`, made for a fixed data set; active learning trains on the samples it chooses: leave it out",
                    config.train.display()
                ),
            )
            .into());
        }
    }
    train.seed = config.seed;
    train.max_steps = config.rounds * config.steps_per_round;
    Ok((train, text))
}

impl ActiveConfig {
    /// The fields' ranges: the field and what is wrong.
    fn validate(&self) -> Result<(), (&'static str, String)> {
        if !(1..=MAX_ROUNDS).contains(&self.rounds) {
            return Err(("rounds", format!("{} must be in 1..={MAX_ROUNDS}", self.rounds)));
        }
        if !(1..=MAX_POOL).contains(&self.pool) {
            return Err(("pool", format!("{} must be in 1..={MAX_POOL}", self.pool)));
        }
        if self.per_round == 0 || self.per_round > self.pool {
            return Err(("per_round", format!("{} must be in 1..={} (the pool)", self.per_round, self.pool)));
        }
        if self.steps_per_round == 0 {
            return Err(("steps_per_round", "must be at least 1".into()));
        }
        if self.rounds.checked_mul(self.pool).is_none_or(|n| n > crate::engine::dataset::MAX_SAMPLES) {
            return Err((
                "pool",
                format!(
                    "rounds x pool draw ids must be at most {} (the data set's most samples)",
                    crate::engine::dataset::MAX_SAMPLES
                ),
            ));
        }
        if !(0.0..=1.0).contains(&self.random_fraction) {
            return Err(("random_fraction", format!("{} must be in [0, 1]", self.random_fraction)));
        }
        if self.progress_probe > MAX_POOL {
            return Err(("progress_probe", format!("{} must be in 0..={MAX_POOL}", self.progress_probe)));
        }
        if self.progress_probe > 0 && self.criterion != Criterion::Progress {
            return Err((
                "progress_probe",
                format!(
                    "is read by criterion Progress only, not {}; remove it or set criterion: Progress",
                    self.criterion.name()
                ),
            ));
        }
        if let Criterion::Disagreement { heads } = self.criterion
            && !(3..=5).contains(&heads)
        {
            return Err(("criterion.heads", format!("{heads} must be in 3..=5")));
        }
        if let Err(crate::plan::planner::PlanError::Config { field, message }) = self.cem.validate() {
            return Err(("cem", format!("{field}: {message}")));
        }
        if let Some(t) = &self.test {
            if t.limit == Some(0) {
                return Err(("test.limit", "must be at least 1 (or left out: the whole split)".into()));
            }
            if t.plans.is_some_and(|n| !(1..=100_000).contains(&n)) {
                return Err(("test.plans", "must be in 1..=100000 (or left out: no plans)".into()));
            }
            if let Err(e) = t.expected.parse::<crate::lab::eval::Spread>() {
                return Err(("test.expected", format!("{:?}: {e}", t.expected)));
            }
        }
        Ok(())
    }

    /// Samples of round `round` drawn at random: all of round 0's and of
    /// `Random`'s, else `random_fraction` of `per_round`, rounded.
    pub fn random_share(&self, round: u64) -> u64 {
        if round == 0 || self.criterion == Criterion::Random {
            self.per_round
        } else {
            ((self.random_fraction * self.per_round as f64).round() as u64).min(self.per_round)
        }
    }
}
