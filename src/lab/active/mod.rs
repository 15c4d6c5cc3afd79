//! Active learning (`mandoline active CFG`): rounds of choosing which cuts
//! to simulate, adding them to a data set, and training on.
//!
//! Each round proposes a pool of candidate draws (round `r`'s pool is the
//! draw ids `r * pool .. (r + 1) * pool` of the generation config, seeded
//! by the run's seed as `generate` seeds them), chooses `per_round` of
//! them by the [`Criterion`] (a `random_fraction` of them at random),
//! writes the chosen samples as the round's shard in `generate`'s format,
//! trains every network `steps_per_round` steps on all the samples so far,
//! judges the model on a held-out set when one is given, checkpoints, and
//! records the round ([`RoundRecord`]). Round 0 is random for every
//! criterion.
//!
//! Every choice is a function of the seed, the round and the model the
//! round starts from, and a sample's bytes are a function of its id
//! alone, so a run gives the same data and weights whatever `--jobs` is,
//! and a run killed at any point and started again finishes with the bytes
//! an uninterrupted run writes ([`store`] says how).

mod config;
mod policy;
mod score;
pub mod store;

pub use config::{ActiveConfig, ActiveSpec, Criterion, MAX_POOL, MAX_ROUNDS, TestSpec};
pub use score::{RegionLoss, choose_by_progress, disagreement, prediction_errors, random_pick, region, top};

use crate::core::exit::ExitKind;
use crate::engine::dataset::{Dataset, Sample};
use crate::engine::render::{Lighting, Renderer, RendererChoice, create_renderer};
use crate::lab::eval::{EvalOptions, Spread};
use crate::lab::generate::{DrawError, SampleOutcome, Sampler};
use crate::learn::model::NetworkConfig;
use crate::learn::train::{Learner, Pairs, StepBatch, TrainConfig};
use burn::prelude::Device;
use std::collections::BTreeMap;
use std::path::PathBuf;
use std::sync::Mutex;
use std::sync::atomic::{AtomicUsize, Ordering};
use std::time::Instant;
use store::{ActiveState, RunFolder};

/// Why an active-learning run failed.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum ActiveError {
    /// The config (or a config it names) cannot be used.
    #[error(transparent)]
    Config(#[from] crate::core::scene::SceneError),
    /// Training, a checkpoint or the network failed.
    #[error(transparent)]
    Train(#[from] crate::learn::train::TrainError),
    /// The data set could not be written or read.
    #[error(transparent)]
    Data(#[from] crate::engine::dataset::DatasetError),
    /// A file could not be written.
    #[error(transparent)]
    File(#[from] crate::core::files::FileError),
    /// The held-out evaluation failed.
    #[error("evaluating on the test set: {0}")]
    Eval(#[source] Box<crate::lab::eval::EvalError>),
    /// An on-policy plan failed.
    #[error("planning the goal of draw {id}: {source}")]
    Plan {
        /// The draw id.
        id: u64,
        /// Why.
        #[source]
        source: Box<crate::plan::solve::SolveError>,
    },
    /// An on-policy goal's world could not be replayed.
    #[error("replaying draw {id}: {source}")]
    Replay {
        /// The draw id.
        id: u64,
        /// Why.
        #[source]
        source: Box<DrawError>,
    },
    /// The output folder holds another run.
    #[error("{}: {message}; use another --out folder", path.display())]
    OtherRun {
        /// Its `active.ron`.
        path: PathBuf,
        /// What it holds.
        message: String,
    },
    /// A file of the run folder is missing or not what the run wrote.
    #[error("{}: {message}; the run folder was changed: start again in a fresh --out folder", path.display())]
    Damaged {
        /// The file.
        path: PathBuf,
        /// What is wrong.
        message: String,
    },
    /// A JSON file of the run folder cannot be written or read.
    #[error("{}: {cause}", path.display())]
    Json {
        /// The file.
        path: PathBuf,
        /// Why.
        cause: serde_json::Error,
    },
    /// Stopped by SIGINT or SIGTERM between rounds (the finished rounds are
    /// kept; run again to go on).
    #[error("interrupted after {rounds} finished rounds; run the same command again to go on")]
    Interrupted {
        /// Rounds finished.
        rounds: u64,
    },
}

impl ActiveError {
    /// The exit code of a command that this error stops ([`ExitKind`]).
    pub fn exit_kind(&self) -> ExitKind {
        match self {
            Self::Config(e) => e.exit_kind(),
            Self::Train(e) => e.exit_kind(),
            Self::Data(e) => e.exit_kind(),
            Self::File(e) => e.exit_kind(),
            Self::Eval(e) => e.exit_kind(),
            Self::Plan { source, .. } => source.exit_kind(),
            Self::Replay { source, .. } => source.exit_kind(),
            Self::OtherRun { .. } => ExitKind::BadInput,
            Self::Damaged { .. } | Self::Json { .. } => ExitKind::Failed,
            Self::Interrupted { .. } => ExitKind::Interrupted,
        }
    }
}

/// The model's score on the held-out set after a round.
#[derive(Clone, Copy, Debug, Default, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct TestScore {
    /// Samples judged (with distractors).
    pub judged: usize,
    /// Cut discrimination @1cm against expected outcomes (the headline).
    pub expected_1cm: f64,
    /// Cut discrimination @1cm against the stored settle.
    pub stored_1cm: f64,
    /// The model's mean `loss_s` on the set.
    pub loss_s: f64,
    /// Plans made through the model with `cem` and executed (`test.plans`;
    /// 0: none).
    #[serde(default)]
    pub plans: usize,
    /// Of them, the executed-plan successes (the goal's volume fractions
    /// within 0.05 and closer to the goal than the start).
    #[serde(default)]
    pub plan_successes: usize,
}

/// One finished round, as `rounds.json` and `rounds.csv` record it.
#[derive(Clone, Debug, Default, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct RoundRecord {
    /// The round (0-based).
    pub round: u64,
    /// The criterion's name.
    pub criterion: String,
    /// Samples in the data set after the round.
    pub samples: u64,
    /// Samples this round added.
    pub added: u64,
    /// Of those, drawn at random.
    pub random: u64,
    /// On-policy plans that could not be executed (their goal's own sample
    /// was added instead).
    pub fallbacks: u64,
    /// Draws simulated this round (candidates scored, samples added, plans
    /// executed).
    pub simulated: u64,
    /// Training steps taken by the model so far.
    pub steps: u64,
    /// The round's mean training loss (`total`) over its steps.
    pub train_loss: f64,
    /// Its mean `loss_s`.
    pub train_loss_s: f64,
    /// Wall time of the round, seconds: all of it, and its parts.
    pub seconds: f64,
    /// Wall time of the run so far (every earlier run of it too), seconds.
    pub wall_seconds: f64,
    /// Simulating (the pool, the chosen draws, the executed plans).
    pub simulate_seconds: f64,
    /// Scoring and planning.
    pub score_seconds: f64,
    /// Training (every network).
    pub train_seconds: f64,
    /// Judging the held-out set.
    pub test_seconds: f64,
    /// The model on the held-out set (none given: `None`).
    pub test: Option<TestScore>,
    /// `Progress` only: each region's loss under the model the round
    /// started from, its progress and the samples chosen from it.
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub regions: Vec<RegionLoss>,
}

impl RoundRecord {
    /// The header of `rounds.csv`.
    pub const CSV_HEADER: &'static str = "round,criterion,samples,added,random,fallbacks,simulated,steps,train_loss,train_loss_s,seconds,wall_seconds,simulate_seconds,score_seconds,train_seconds,test_seconds,test_judged,test_expected_1cm,test_stored_1cm,test_loss_s,test_plans,test_plan_success";

    /// Its row of `rounds.csv` (empty test fields without a test set).
    pub fn csv_row(&self) -> String {
        let test = self.test.map_or_else(
            || ",,,,,".to_string(),
            |t| {
                let success = if t.plans > 0 {
                    format!("{:.4}", t.plan_successes as f64 / t.plans as f64)
                } else {
                    String::new()
                };
                format!(
                    "{},{:.4},{:.4},{:.6},{},{success}",
                    t.judged, t.expected_1cm, t.stored_1cm, t.loss_s, t.plans
                )
            },
        );
        format!(
            "{},{},{},{},{},{},{},{},{:.6},{:.6},{:.3},{:.3},{:.3},{:.3},{:.3},{:.3},{test}",
            self.round,
            self.criterion,
            self.samples,
            self.added,
            self.random,
            self.fallbacks,
            self.simulated,
            self.steps,
            self.train_loss,
            self.train_loss_s,
            self.seconds,
            self.wall_seconds,
            self.simulate_seconds,
            self.score_seconds,
            self.train_seconds,
            self.test_seconds,
        )
    }
}

/// How to run.
#[derive(Clone, Debug)]
pub struct ActiveOptions {
    /// The run folder ([`store`]).
    pub out: PathBuf,
    /// Simulation threads, each with its own world and renderer. The data
    /// and weights do not depend on it.
    pub jobs: usize,
    /// Renderer of the captures.
    pub renderer: RendererChoice,
    /// Stop after this many rounds are finished (a run started again goes
    /// on); `None`: run every round.
    pub stop_after: Option<u64>,
}

/// What happened (for progress bars and logs).
#[derive(Clone, Debug)]
pub enum ActiveEvent {
    /// The run starts (or resumes) at round `round` of `rounds`.
    Started {
        /// First round this run makes.
        round: u64,
        /// Rounds in all.
        rounds: u64,
    },
    /// A round finished.
    Round(Box<RoundRecord>),
}

/// How a run ended.
#[derive(Clone, Debug)]
pub struct ActiveReport {
    /// The run folder.
    pub out: PathBuf,
    /// Rounds finished in all.
    pub rounds: u64,
    /// The round this run started at (0: a fresh run).
    pub resumed_from: u64,
    /// Every finished round's record.
    pub records: Vec<RoundRecord>,
    /// The model's checkpoint after the last finished round.
    pub model: Option<PathBuf>,
}

/// Runs (or resumes) the active-learning run `spec` in `opts.out`.
pub fn active(
    spec: &ActiveSpec,
    opts: &ActiveOptions,
    on_event: &mut dyn FnMut(&ActiveEvent),
) -> Result<ActiveReport, ActiveError> {
    let mut run = Run::open(spec, opts)?;
    let start = run.state.rounds;
    let cfg = &spec.config;
    let last = opts.stop_after.map_or(cfg.rounds, |n| n.min(cfg.rounds));
    on_event(&ActiveEvent::Started { round: start, rounds: cfg.rounds });
    for round in start..last.max(start) {
        if crate::core::files::interrupted() {
            return Err(ActiveError::Interrupted { rounds: round });
        }
        let record = run.round(round)?;
        on_event(&ActiveEvent::Round(Box::new(record)));
    }
    let rounds = run.state.rounds;
    Ok(ActiveReport {
        out: opts.out.clone(),
        rounds,
        resumed_from: start,
        records: run.records,
        model: rounds.checked_sub(1).map(|r| run.folder.network_dir(r, 0)),
    })
}

/// A run under way: its folder, networks, data and renderers.
struct Run<'a> {
    spec: &'a ActiveSpec,
    opts: &'a ActiveOptions,
    folder: RunFolder,
    network: NetworkConfig,
    device: Device,
    /// The model, then an ensemble's other heads.
    learners: Vec<Learner>,
    /// Every sample of the data set, in shard order.
    pairs: Pairs,
    state: ActiveState,
    records: Vec<RoundRecord>,
    renderers: Mutex<Vec<Option<Box<dyn Renderer>>>>,
    renderer_name: String,
    test: Option<(Dataset, EvalOptions)>,
    /// `Progress`'s fixed probe ([`ActiveConfig::progress_probe`]), by draw
    /// id; empty without one.
    probe: BTreeMap<u64, Sample>,
}

/// The training config of network `k`: the model's, or an ensemble head's
/// with a seed of its own.
fn head_config(train: &TrainConfig, k: usize) -> TrainConfig {
    let mut t = train.clone();
    if k > 0 {
        t.seed = crate::engine::dataset::splitmix(train.seed ^ (k as u64) << 32);
    }
    t
}

impl<'a> Run<'a> {
    /// Claims the folder and starts fresh, or resumes its last finished
    /// round.
    fn open(spec: &'a ActiveSpec, opts: &'a ActiveOptions) -> Result<Self, ActiveError> {
        let cfg = &spec.config;
        let folder = RunFolder::claim(&opts.out, &spec.text)?;
        let state = folder.state()?.unwrap_or_default();
        folder.write_manifest(&spec.generate, &spec.generate_text, cfg.pool, state.rounds)?;
        let data = folder.dataset()?;
        let train = spec.train_in(&opts.out);
        let network = train.network_config(&data)?;
        network.validate().map_err(crate::learn::train::TrainError::from)?;
        if train.mirror {
            crate::learn::train::check_mirror(&data)?;
        }
        let device = train.device.device()?.autodiff();
        let learners = open_learners(&folder, &train, &network, &device, cfg.criterion.networks(), &state)?;
        let [h, w] = network.image_size();
        let pairs = folder.pairs(state.rounds, h, w, &network.depth())?;
        let records = folder.records(state.rounds)?;
        let mut pool = Vec::with_capacity(opts.jobs.max(1));
        for _ in 0..opts.jobs.max(1) {
            pool.push(Some(
                create_renderer(opts.renderer, Lighting::default())
                    .map_err(crate::engine::dataset::DatasetError::from)?,
            ));
        }
        let renderer_name = pool.first().and_then(|r| r.as_ref()).map_or_else(String::new, |r| r.describe());
        let test = open_test(cfg.test.as_ref(), &network, opts.renderer)?;
        let pool = Mutex::new(pool);
        let probe = open_probe(spec, opts.jobs, &pool);
        Ok(Self {
            spec,
            opts,
            folder,
            network,
            device,
            learners,
            pairs,
            state,
            records,
            renderers: pool,
            renderer_name,
            test,
            probe,
        })
    }
}

/// `Progress`'s probe: draws [`config::PROBE_FIRST`].. of the run's
/// generation config, simulated on `jobs` threads (the same samples for
/// any `jobs`, and again on every resume); a draw that fails is left out
/// and counted in the log.
fn open_probe(
    spec: &ActiveSpec,
    jobs: usize,
    pool: &Mutex<Vec<Option<Box<dyn Renderer>>>>,
) -> BTreeMap<u64, Sample> {
    // The config refuses a probe for any other criterion.
    let n = spec.config.progress_probe;
    if n == 0 {
        return BTreeMap::new();
    }
    let t = Instant::now();
    let ids: Vec<u64> = (config::PROBE_FIRST..config::PROBE_FIRST + n).collect();
    let made: BTreeMap<u64, Sample> = simulate(&spec.generate, jobs, pool, &ids)
        .into_iter()
        .filter_map(|(id, o)| Some((id, o.sample?)))
        .collect();
    let failed = ids.len() - made.len();
    tracing::info!(
        probe = made.len(),
        failed,
        seconds = t.elapsed().as_secs_f64(),
        "progress probe simulated"
    );
    made
}

/// The networks: fresh at round 0, else those of the last finished round's
/// checkpoint folder (their steps checked against the state).
fn open_learners(
    folder: &RunFolder,
    train: &TrainConfig,
    network: &NetworkConfig,
    device: &Device,
    n: usize,
    state: &ActiveState,
) -> Result<Vec<Learner>, ActiveError> {
    (0..n)
        .map(|k| {
            let cfg = head_config(train, k);
            let Some(round) = state.rounds.checked_sub(1) else {
                return Ok(seeded_ids(Learner::new(&cfg, network, device)?, &cfg, network, device));
            };
            let dir = folder.network_dir(round, k);
            let (learner, info) = Learner::load(&dir, &cfg, network, device)?;
            if info.step != state.steps {
                return Err(ActiveError::Damaged {
                    path: dir,
                    message: format!("it holds step {}, state.json says {}", info.step, state.steps),
                });
            }
            Ok(learner)
        })
        .collect()
}

/// `learner` (fresh, at step 0) with parameter ids drawn from its seed
/// rather than from burn's process-wide generator: the ids are written into
/// the checkpoints, so two runs of one config write the same bytes.
fn seeded_ids(learner: Learner, cfg: &TrainConfig, network: &NetworkConfig, device: &Device) -> Learner {
    struct SeededIds {
        seed: u64,
        next: u64,
    }
    impl burn::module::ModuleMapper for SeededIds {
        fn map_float<const D: usize>(
            &mut self,
            mut param: burn::module::Param<burn::prelude::Tensor<D>>,
        ) -> burn::module::Param<burn::prelude::Tensor<D>> {
            self.next += 1;
            let id =
                crate::engine::dataset::splitmix(self.seed ^ crate::engine::dataset::splitmix(self.next));
            param.id = burn::module::ParamId::from(id);
            param
        }
    }
    let (model, optimiser, step) = learner.into_parts();
    let model = burn::module::Module::map(model, &mut SeededIds { seed: cfg.seed, next: 0 });
    Learner::from_parts(model, optimiser, step, cfg, network, device)
}

/// The held-out set and how it is judged.
fn open_test(
    test: Option<&TestSpec>,
    network: &NetworkConfig,
    renderer: RendererChoice,
) -> Result<Option<(Dataset, EvalOptions)>, ActiveError> {
    let Some(t) = test else { return Ok(None) };
    let data = Dataset::open(&t.data)?;
    crate::learn::train::check_model_data(network, &data)?;
    // Validated with the config.
    let expected: Option<Spread> = t.expected.parse().ok();
    let opts = EvalOptions { split: t.split, limit: t.limit, renderer, expected, ..EvalOptions::default() };
    Ok(Some((data, opts)))
}

/// A round's chosen samples and what choosing them cost.
#[derive(Default)]
struct Chosen {
    /// The samples, in id order.
    samples: Vec<Sample>,
    /// Of them, drawn at random.
    random: u64,
    /// On-policy plans not executed.
    fallbacks: u64,
    /// Draws simulated.
    simulated: u64,
    /// Ids that failed every draw, with the last reason.
    missing: Vec<(u64, String)>,
    /// Rejected draws by reason.
    rejected: BTreeMap<String, u64>,
    simulate_seconds: f64,
    score_seconds: f64,
    /// `Progress`: the regions' losses and shares.
    regions: Vec<RegionLoss>,
}

impl Chosen {
    /// Counts the outcomes of simulated draws, keeping the samples made
    /// (by id).
    fn count(&mut self, outcomes: Vec<(u64, SampleOutcome)>) -> BTreeMap<u64, Sample> {
        let mut made = BTreeMap::new();
        for (id, o) in outcomes {
            self.simulated += 1;
            for r in &o.rejected {
                *self.rejected.entry(r.kind().to_string()).or_default() += 1;
            }
            match o.sample {
                Some(s) => {
                    made.insert(id, s);
                }
                None => {
                    let last = o.rejected.last().map(|r| r.to_string()).unwrap_or_default();
                    self.missing.push((id, last));
                }
            }
        }
        made
    }
}

impl Run<'_> {
    /// Round `round`: choose, write, train, judge, checkpoint, record.
    fn round(&mut self, round: u64) -> Result<RoundRecord, ActiveError> {
        let t0 = Instant::now();
        let cfg = &self.spec.config;
        let chosen = self.choose(round)?;
        let added = chosen.samples.len() as u64;
        let (h, w) = (
            self.spec.generate.world.camera.resolution.height,
            self.spec.generate.world.camera.resolution.width,
        );
        let first = round * cfg.pool;
        self.folder.write_shard(
            round,
            (first, cfg.pool),
            chosen.samples,
            (chosen.missing, chosen.rejected),
            &self.renderer_name,
            (h, w),
        )?;
        // As the shard holds them (depth in f16): a resumed run reads them so.
        self.folder.push_shard(round, &mut self.pairs, &self.network.depth())?;
        let t_train = Instant::now();
        let (train_loss, train_loss_s) = self.train_round()?;
        let train_seconds = t_train.elapsed().as_secs_f64();
        let t_test = Instant::now();
        let test = self.judge()?;
        let test_seconds = t_test.elapsed().as_secs_f64();
        self.checkpoint(round)?;
        let seconds = t0.elapsed().as_secs_f64();
        let record = RoundRecord {
            round,
            criterion: cfg.criterion.name(),
            samples: self.pairs.len() as u64,
            added,
            random: chosen.random,
            fallbacks: chosen.fallbacks,
            simulated: chosen.simulated,
            steps: self.learners[0].steps(),
            train_loss,
            train_loss_s,
            seconds,
            wall_seconds: self.records.iter().map(|r| r.seconds).sum::<f64>() + seconds,
            simulate_seconds: chosen.simulate_seconds,
            score_seconds: chosen.score_seconds,
            train_seconds,
            test_seconds,
            test,
            regions: chosen.regions,
        };
        self.records.push(record.clone());
        self.folder.write_records(&self.records)?;
        self.state = ActiveState {
            rounds: round + 1,
            steps: self.learners[0].steps(),
            samples: self.pairs.len() as u64,
        };
        self.folder.write_manifest(&self.spec.generate, &self.spec.generate_text, cfg.pool, round + 1)?;
        self.folder.write_state(&self.state)?;
        self.folder.prune_checkpoints(round);
        tracing::info!(round, samples = record.samples, train_loss, "round finished");
        Ok(record)
    }

    /// Trains every network `steps_per_round` steps on all the samples;
    /// returns the model's mean losses (`total`, `loss_s`) over them.
    fn train_round(&mut self) -> Result<(f64, f64), ActiveError> {
        let steps = self.spec.config.steps_per_round;
        let (mut total, mut loss_s) = (0.0, 0.0);
        for (k, learner) in self.learners.iter_mut().enumerate() {
            for _ in 0..steps {
                let (_, idx) = learner.next_batch(self.pairs.len());
                let r = learner.step(StepBatch::new(&self.pairs, &idx))?;
                if k == 0 {
                    total += r.losses.total / steps as f64;
                    loss_s += r.losses.loss_s / steps as f64;
                }
            }
        }
        Ok((total, loss_s))
    }

    /// Writes every network into this round's checkpoint folder.
    fn checkpoint(&self, round: u64) -> Result<(), ActiveError> {
        for (k, learner) in self.learners.iter().enumerate() {
            let info = learner.checkpoint_info(&self.spec.train_text, None);
            learner.save(&self.folder.network_dir(round, k), &info)?;
        }
        Ok(())
    }

    /// The model on the held-out set, when one is given.
    fn judge(&self) -> Result<Option<TestScore>, ActiveError> {
        let Some((data, opts)) = &self.test else { return Ok(None) };
        let model = self.learners[0].model();
        let e = crate::lab::eval::eval_predict(
            Some(model),
            &self.network,
            data,
            opts,
            &self.device,
            &mut |_, _| {},
        )
        .map_err(|e| ActiveError::Eval(Box::new(e)))?;
        let tally = e.cut_discrimination_expected_1cm;
        let (plans, plan_successes) = self.plan_test(data, opts)?;
        Ok(Some(TestScore {
            judged: e.cut_discrimination_1cm.judged,
            expected_1cm: tally.accuracy(),
            stored_1cm: e.cut_discrimination_1cm.accuracy(),
            loss_s: e.losses.map_or(f64::NAN, |l| l.loss_s),
            plans,
            plan_successes,
        }))
    }

    /// `test.plans` of the held-out set planned with `cem` through the
    /// model and executed: (plans judged, successes).
    fn plan_test(&self, data: &Dataset, eval: &EvalOptions) -> Result<(usize, usize), ActiveError> {
        let Some(n) = self.spec.config.test.as_ref().and_then(|t| t.plans) else { return Ok((0, 0)) };
        let opts = crate::plan::solve::PlanOptions {
            planner: crate::core::planner_kind::PlannerKind::Cem,
            cem: self.spec.config.cem.clone(),
            split: eval.split,
            limit: Some(n),
            renderer: eval.renderer,
            jobs: self.opts.jobs.max(1),
            seed: self.spec.config.seed,
            ..Default::default()
        };
        let p = crate::lab::eval::eval_plan(
            Some(self.learners[0].model()),
            &self.network,
            data,
            &opts,
            &self.device,
            &mut |_, _| {},
        )
        .map_err(|e| ActiveError::Eval(Box::new(e)))?;
        Ok((p.executed_success.judged, p.executed_success.correct))
    }

    /// The samples of round `round`: its random share, and the rest by the
    /// criterion.
    fn choose(&mut self, round: u64) -> Result<Chosen, ActiveError> {
        let cfg = &self.spec.config;
        let pool: Vec<u64> = (round * cfg.pool..(round + 1) * cfg.pool).collect();
        let n_random = cfg.random_share(round) as usize;
        let n_scored = cfg.per_round as usize - n_random;
        let mut chosen = Chosen::default();
        let t = Instant::now();
        let probe = self.probe_losses()?;
        chosen.score_seconds = t.elapsed().as_secs_f64();
        if n_scored == 0 {
            // The control: the first of the pool.
            let t = Instant::now();
            let outcomes = self.simulate(&pool[..n_random]);
            chosen.simulate_seconds = t.elapsed().as_secs_f64();
            chosen.samples = chosen.count(outcomes).into_values().collect();
            chosen.random = chosen.samples.len() as u64;
            if cfg.criterion == Criterion::Progress {
                // The first regions' losses, the fresh network's: what round
                // 1's progress is measured from (on the probe when the run
                // has one: then the samples are only counted).
                let t = Instant::now();
                chosen.regions = match &probe {
                    Some(probe) => {
                        let counted: Vec<(u64, String, f64)> =
                            chosen.samples.iter().map(|s| (s.meta.id, region(&s.meta), f64::NAN)).collect();
                        score::measured_on(score::region_losses(&counted), probe)
                    }
                    None => {
                        let made: BTreeMap<u64, &Sample> =
                            chosen.samples.iter().map(|s| (s.meta.id, s)).collect();
                        let ids: Vec<u64> = made.keys().copied().collect();
                        score::region_losses(&self.scored_regions(&made, &ids)?)
                    }
                };
                chosen.regions.iter_mut().for_each(|r| r.chosen = r.scored);
                chosen.score_seconds += t.elapsed().as_secs_f64();
            }
            return Ok(chosen);
        }
        let random = random_pick(&pool, n_random, crate::engine::dataset::splitmix(cfg.seed ^ round));
        let rest: Vec<u64> = pool.iter().copied().filter(|id| !random.contains(id)).collect();
        match cfg.criterion {
            Criterion::OnPolicy => {
                policy::on_policy(self, &random, &rest[..n_scored.min(rest.len())], &mut chosen)?
            }
            Criterion::Disagreement { .. } | Criterion::Error | Criterion::Progress => {
                self.by_score(&random, &rest, n_scored, probe.as_deref(), &mut chosen)?
            }
            Criterion::Random => {}
        }
        Ok(chosen)
    }

    /// `Progress`'s probe measured by the current model, by region (none
    /// without a probe).
    fn probe_losses(&self) -> Result<Option<Vec<RegionLoss>>, ActiveError> {
        if self.probe.is_empty() {
            return Ok(None);
        }
        let by_id: BTreeMap<u64, &Sample> = self.probe.iter().map(|(id, s)| (*id, s)).collect();
        let ids: Vec<u64> = by_id.keys().copied().collect();
        Ok(Some(score::probe_losses(&self.scored_regions(&by_id, &ids)?)))
    }

    /// Simulates the whole pool, keeps `random` and the `n` of `rest` the
    /// criterion scores highest (`Progress`: measured on `probe` when the
    /// run has one).
    fn by_score(
        &self,
        random: &[u64],
        rest: &[u64],
        n: usize,
        probe: Option<&[RegionLoss]>,
        chosen: &mut Chosen,
    ) -> Result<(), ActiveError> {
        let t = Instant::now();
        let all: Vec<u64> = random.iter().chain(rest).copied().collect();
        let outcomes = self.simulate(&all);
        chosen.simulate_seconds = t.elapsed().as_secs_f64();
        let mut made = chosen.count(outcomes);
        let t = Instant::now();
        let scored_ids: Vec<u64> = rest.iter().copied().filter(|id| made.contains_key(id)).collect();
        let keep: Vec<u64> = match self.spec.config.criterion {
            Criterion::Progress => {
                let by_id: BTreeMap<u64, &Sample> = made.iter().map(|(id, s)| (*id, s)).collect();
                let scored = self.scored_regions(&by_id, &scored_ids)?;
                let before = self.records.last().map_or(&[][..], |r| r.regions.as_slice());
                let seed =
                    crate::engine::dataset::splitmix(self.spec.config.seed ^ 0x9e05 ^ self.state.rounds);
                let (keep, regions) = choose_by_progress(before, probe, &scored, n, seed);
                chosen.regions = regions;
                keep
            }
            _ => {
                let candidates = self.candidate_pairs(&made, &scored_ids)?;
                let scores = if let Criterion::Error = self.spec.config.criterion {
                    prediction_errors(self.learners[0].model(), &candidates, &self.device)
                } else {
                    let heads: Vec<_> = self.learners.iter().map(Learner::model).collect();
                    disagreement(&heads, &candidates, &self.device)
                };
                let scored: Vec<(u64, f64)> = scored_ids.iter().copied().zip(scores).collect();
                top(&scored, n)
            }
        };
        chosen.score_seconds += t.elapsed().as_secs_f64();
        chosen.random = random.iter().filter(|id| made.contains_key(id)).count() as u64;
        let ids: std::collections::BTreeSet<u64> = random.iter().chain(&keep).copied().collect();
        chosen.samples = ids.into_iter().filter_map(|id| made.remove(&id)).collect();
        Ok(())
    }

    /// The samples `ids` of `made` as network inputs.
    fn candidate_pairs<S: std::borrow::Borrow<Sample>>(
        &self,
        made: &BTreeMap<u64, S>,
        ids: &[u64],
    ) -> Result<Pairs, ActiveError> {
        let [h, w] = self.network.image_size();
        let mut candidates = Pairs { height: h, width: w, ..Default::default() };
        for id in ids {
            if let Some(s) = made.get(id) {
                candidates.push(s.borrow(), &self.network.depth())?;
            }
        }
        Ok(candidates)
    }

    /// `(id, region, loss_s under the model)` of the samples `ids` of `made`
    /// (each present).
    fn scored_regions(
        &self,
        made: &BTreeMap<u64, &Sample>,
        ids: &[u64],
    ) -> Result<Vec<(u64, String, f64)>, ActiveError> {
        let ids: Vec<u64> = ids.iter().copied().filter(|id| made.contains_key(id)).collect();
        let candidates = self.candidate_pairs(made, &ids)?;
        let losses = prediction_errors(self.learners[0].model(), &candidates, &self.device);
        Ok(ids.iter().zip(losses).map(|(id, loss)| (*id, region(&made[id].meta), loss)).collect())
    }

    /// The outcomes of draws `ids` ([`simulate`]).
    fn simulate(&self, ids: &[u64]) -> Vec<(u64, SampleOutcome)> {
        simulate(&self.spec.generate, self.opts.jobs, &self.renderers, ids)
    }

    /// A renderer of the pool, lent to a sequential simulation.
    fn lend_renderer(&self) -> Option<Box<dyn Renderer>> {
        self.renderers.lock().ok().and_then(|mut p| p.pop()).flatten()
    }

    /// Gives a lent renderer back.
    fn give_back(&self, renderer: Option<Box<dyn Renderer>>) {
        if let Ok(mut p) = self.renderers.lock() {
            p.push(renderer);
        }
    }
}

/// The outcomes of draws `ids` of `cfg`, made on `jobs` threads (each with
/// a renderer of `renderers`), in the order of `ids`.
fn simulate(
    cfg: &crate::engine::dataset::GenerateConfig,
    jobs: usize,
    renderers: &Mutex<Vec<Option<Box<dyn Renderer>>>>,
    ids: &[u64],
) -> Vec<(u64, SampleOutcome)> {
    let next = AtomicUsize::new(0);
    let slots: Mutex<Vec<Option<SampleOutcome>>> = Mutex::new((0..ids.len()).map(|_| None).collect());
    std::thread::scope(|s| {
        for _ in 0..jobs.max(1).min(ids.len()) {
            s.spawn(|| {
                let renderer = renderers.lock().ok().and_then(|mut p| p.pop()).flatten();
                let mut sampler = Sampler::new(cfg, renderer);
                loop {
                    let k = next.fetch_add(1, Ordering::Relaxed);
                    let Some(&id) = ids.get(k) else { break };
                    let outcome = sampler.draw(id, id + 1).pop().unwrap_or_default();
                    if let Ok(mut slots) = slots.lock() {
                        slots[k] = Some(outcome);
                    }
                }
                if let Ok(mut p) = renderers.lock() {
                    p.push(sampler.into_renderer());
                }
            });
        }
    });
    let slots = slots.into_inner().unwrap_or_default();
    ids.iter().copied().zip(slots.into_iter().map(Option::unwrap_or_default)).collect()
}

impl std::fmt::Display for RoundRecord {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(
            f,
            "round {}: {} samples (+{}, {} random{}), {} steps, train loss {:.5}, {:.1} s",
            self.round,
            self.samples,
            self.added,
            self.random,
            if self.fallbacks > 0 {
                format!(", {} plans not executed", self.fallbacks)
            } else {
                String::new()
            },
            self.steps,
            self.train_loss,
            self.seconds,
        )?;
        if let Some(t) = self.test {
            write!(
                f,
                "; test: cut discrimination @1cm {:.1} % against expected outcomes, {:.1} % against the stored settle, of {}",
                100.0 * t.expected_1cm,
                100.0 * t.stored_1cm,
                t.judged
            )?;
            if t.plans > 0 {
                write!(f, "; cem executed success {}/{}", t.plan_successes, t.plans)?;
            }
        }
        Ok(())
    }
}

impl std::fmt::Display for ActiveReport {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        let criterion = self.records.first().map_or("", |r| r.criterion.as_str());
        writeln!(
            f,
            "active learning ({criterion}): {} rounds finished in {}",
            self.rounds,
            self.out.display()
        )?;
        if self.resumed_from > 0 {
            writeln!(f, "  resumed after round {}", self.resumed_from - 1)?;
        }
        if let Some(last) = self.records.last() {
            writeln!(f, "  last round: {last}")?;
            writeln!(f, "  wall time: {:.1} s in all", last.wall_seconds)?;
        }
        if let Some(model) = &self.model {
            writeln!(f, "  model: {}", model.display())?;
        }
        writeln!(f, "  data set: {}", self.out.join("data").display())?;
        writeln!(f, "  log: {} and rounds.json", self.out.join("rounds.csv").display())
    }
}
