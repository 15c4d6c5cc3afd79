//! Training the EMD-net: a RON config, batches of 16 with random-contrast
//! augmentation, Adam, validation every N steps, the best-validation
//! checkpoint kept, resumable from the last checkpoint, losses per step in
//! a CSV and a loss-curve PNG.
//!
//! Every random choice is seeded: weights by the run's seed, the batches of
//! step k by (seed, epoch of k), the augmentation of step k by (seed, k). So
//! a run resumed from its checkpoint at step k takes the steps the
//! uninterrupted run would have taken.
//!
//! [`train`] is a loop over a [`Learner`], which takes one step at a time
//! and can be owned by a host that trains as it goes.

mod checkpoint;
mod config;
mod data;
mod learner;
pub mod negatives;
mod plot;

pub use checkpoint::{Checkpoint, CheckpointFileError, CheckpointInfo, load_model};
pub use config::{DeviceChoice, LrSchedule, ModelSpec, NetworkSpec, TrainConfig};
pub use data::{
    Batch, OutcomesMismatch, Pairs, epoch_order, frame_to_state, mirror_state, random_contrast,
    replayed_state, step_batch,
};
pub use learner::{Learner, StepBatch, StepReport, StepRng};
pub use plot::loss_curve_png;

use crate::core::exit::ExitKind;
use crate::engine::dataset::{Dataset, DatasetError, Split};
use crate::learn::model::{LossWeights, ModelError, Network, NetworkConfig, PlaneGeometry};
use burn::prelude::*;
use std::io::Write;
use std::path::{Path, PathBuf};
use std::time::Instant;

/// Errors of training, checkpoints and evaluation.
#[derive(Debug, thiserror::Error)]
pub enum TrainError {
    /// The config file cannot be used.
    #[error(transparent)]
    Config(#[from] crate::core::scene::SceneError),
    /// The network's sizes do not fit together.
    #[error(transparent)]
    Model(#[from] ModelError),
    /// The data set cannot be read.
    #[error("data set: {0}")]
    Data(#[from] DatasetError),
    /// The data set's images do not fit the network.
    #[error(
        "the data set's images are {}x{}, the model takes {}x{}: generate the data at the model's size (camera.resolution) or set model height/width to the data's size divided by a whole factor",
        data.0, data.1, model.0, model.1
    )]
    Resolution {
        /// Data set rows and columns.
        data: (usize, usize),
        /// Model rows and columns.
        model: (usize, usize),
    },
    /// A split has too few samples.
    #[error("the data set's {split} split has {found} samples, {needed} needed: generate more samples")]
    TooFewSamples {
        /// Which split.
        split: &'static str,
        /// How many it has.
        found: usize,
        /// How many are needed.
        needed: usize,
    },
    /// Reading or writing a file failed.
    #[error("{}: {source}", path.display())]
    Io {
        /// The file.
        path: PathBuf,
        /// Why.
        #[source]
        source: std::io::Error,
    },
    /// A checkpoint is missing, damaged or of another network.
    #[error("checkpoint {}: {message}", path.display())]
    Checkpoint {
        /// The checkpoint folder or file.
        path: PathBuf,
        /// What is wrong and how to fix it.
        message: String,
    },
    /// A checkpoint's file could not be written or read.
    #[error("checkpoint {}: {cause}", path.display())]
    CheckpointFile {
        /// The checkpoint folder or file.
        path: PathBuf,
        /// Why.
        cause: CheckpointFileError,
    },
    /// A folder of simulated negatives is missing, unfinished, damaged or
    /// made for another data set or network.
    #[error("negatives {}: {message}", path.display())]
    Negatives {
        /// The folder or file.
        path: PathBuf,
        /// What is wrong and how to fix it.
        message: String,
    },
    /// Simulated negatives or outcomes that do not fit the pairs.
    #[error("negatives {}: {cause}", path.display())]
    NegativesFit {
        /// The folder.
        path: PathBuf,
        /// How they do not fit.
        cause: OutcomesMismatch,
    },
    /// A folder's `negatives.json` does not read.
    #[error("negatives {}: not a negatives file ({cause}): make it with `mandoline negatives`", path.display())]
    NotNegatives {
        /// The file.
        path: PathBuf,
        /// Why.
        cause: serde_json::Error,
    },
    /// A part of the negatives does not read as safetensors.
    #[error("negatives {}: {context}{cause}", path.display())]
    NegativesDecode {
        /// The file.
        path: PathBuf,
        /// What was being read, as the message's start.
        context: String,
        /// Why.
        cause: safetensors::SafeTensorError,
    },
    /// The requested device is not built in or not present.
    #[error("device {0}")]
    Device(String),
    /// A loss became NaN or infinite.
    #[error("loss became {value} at step {step}: lower learning_rate (the last good checkpoint is kept)")]
    NonFinite {
        /// The step.
        step: u64,
        /// The value.
        value: f64,
    },
    /// Mirroring asked for on a data set whose kitchen a mirror does not
    /// map to itself.
    #[error(
        "mirroring (mirror: true, or eval-predict --mirror-average) needs a kitchen symmetric left to right, and the data set {} is not: {why}; set `mirror: false` (leave out --mirror-average) or generate the data with a centred camera and symmetric ranges",
        data.display()
    )]
    Mirror {
        /// The data set folder.
        data: PathBuf,
        /// What is not symmetric.
        why: String,
    },
    /// A compositing network meets a data set seen through another camera
    /// (or drawn with other manipulation ranges) than it was trained on.
    #[error(
        "the model was trained on data seen through another camera or drawn with other manipulation ranges than the data set {} (the model's first: {what}): judge it on a data set generated with its camera, kitchen and manipulation_ranges, or train a model on this one",
        data.display()
    )]
    OtherCamera {
        /// The data set folder.
        data: PathBuf,
        /// What differs.
        what: String,
    },
    /// The network's depth range clamps the data set's near returns (the
    /// board and the pieces), or nearly all of them: its depth channel
    /// would be flat where the cuts are.
    #[error(
        "the data set {} has {:.1} % of its depth returns nearer than the network's depth range {near_m}–{far_m} m and {:.1} % farther (returns {:.3}–{:.3} m, in its first {samples} training samples), and the range clamps them: set the network's `depth: (near_m: {:.2}, far_m: {:.2})` (or a range that covers the board and the pieces) in the training config",
        data.display(), 100.0 * near_fraction, 100.0 * far_fraction, seen_m.0, seen_m.1, suggest_m.0, suggest_m.1
    )]
    DepthRange {
        /// The data set folder.
        data: PathBuf,
        /// The network's near depth, metres.
        near_m: f64,
        /// The network's far depth, metres.
        far_m: f64,
        /// The share of returns nearer than `near_m`.
        near_fraction: f64,
        /// The share of returns farther than `far_m`.
        far_fraction: f64,
        /// The nearest and farthest return seen, metres.
        seen_m: (f64, f64),
        /// A range that covers them, metres.
        suggest_m: (f64, f64),
        /// Samples read.
        samples: usize,
    },
    /// The loss-curve figure could not be drawn.
    #[error("plot {}: {message}", path.display())]
    Plot {
        /// The file.
        path: PathBuf,
        /// Why.
        message: String,
    },
    /// A step's batch ([`StepBatch`]) is empty or names a sample its pairs
    /// do not hold.
    #[error(
        "a training step's batch must name 1 or more of the {samples} samples it is drawn from; it names {}",
        index.map_or_else(|| "none".to_string(), |i| format!("sample {i}"))
    )]
    BadBatch {
        /// The first index past the end (`None`: the batch is empty).
        index: Option<usize>,
        /// Samples it is drawn from.
        samples: usize,
    },
    /// The loss-curve figure could not be drawn or saved, by the drawing
    /// library's or the image encoder's word.
    #[error("plot {}: {cause}", path.display())]
    Drawing {
        /// The file.
        path: PathBuf,
        /// Why.
        cause: Box<dyn std::error::Error + Send + Sync>,
    },
}

impl TrainError {
    /// The exit code of a command that this error stops ([`ExitKind`]).
    pub fn exit_kind(&self) -> ExitKind {
        match self {
            // A config, a flag, a data set or a checkpoint that does not fit.
            Self::Config(_)
            | Self::Model(_)
            | Self::Data(_)
            | Self::Resolution { .. }
            | Self::TooFewSamples { .. }
            | Self::Checkpoint { .. }
            | Self::CheckpointFile { .. }
            | Self::Negatives { .. }
            | Self::NegativesFit { .. }
            | Self::NotNegatives { .. }
            | Self::NegativesDecode { .. }
            | Self::Device(_)
            | Self::Mirror { .. }
            | Self::OtherCamera { .. }
            | Self::DepthRange { .. } => ExitKind::BadInput,
            // A failure while running.
            // A failure while running, or a caller's batch that names no
            // sample it holds (a bug, not bad input).
            Self::Io { .. }
            | Self::NonFinite { .. }
            | Self::Plot { .. }
            | Self::Drawing { .. }
            | Self::BadBatch { .. } => ExitKind::Failed,
        }
    }
}

/// Maps an I/O error at `path` to a [`TrainError`] that names it.
pub fn io_err(path: &Path) -> impl FnOnce(std::io::Error) -> TrainError + '_ {
    move |source| TrainError::Io { path: path.to_path_buf(), source }
}

/// Mean losses over a set of batches.
#[derive(Clone, Copy, Debug, Default, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct LossValues {
    /// Prediction loss.
    pub loss_s: f64,
    /// Latent transition loss.
    pub loss_c: f64,
    /// Reconstruction loss (mean over s0 and s1).
    pub loss_r: f64,
    /// Weighted total.
    pub total: f64,
}

impl LossValues {
    fn add(&mut self, o: &LossValues, weight: f64) {
        self.loss_s += o.loss_s * weight;
        self.loss_c += o.loss_c * weight;
        self.loss_r += o.loss_r * weight;
        self.total += o.total * weight;
    }
}

fn scalar(t: Tensor<1>) -> f64 {
    t.into_scalar::<f32>() as f64
}

/// The losses of `model` on every sample of `pairs` (no augmentation,
/// no gradients), in batches of `batch`.
pub fn evaluate_losses(
    model: &Network,
    pairs: &Pairs,
    batch: usize,
    w: &LossWeights,
    device: &Device,
) -> LossValues {
    let model = model.valid();
    let device = device.clone().inner();
    let mut mean = LossValues::default();
    let n = pairs.len();
    let mut start = 0;
    while start < n {
        let idx: Vec<usize> = (start..(start + batch).min(n)).collect();
        let (s0, s1, m) = pairs.batch(&idx, None, &device);
        let l = model.losses(s0, s1, m, w);
        let v = LossValues {
            loss_s: scalar(l.loss_s),
            loss_c: scalar(l.loss_c),
            loss_r: scalar(l.loss_r),
            total: scalar(l.total),
        };
        mean.add(&v, idx.len() as f64 / n as f64);
        start += batch;
    }
    mean
}

/// What happened at one step (for progress bars and logs).
#[derive(Clone, Debug)]
pub enum TrainEvent {
    /// Training is about to start (or resume) at `step` of `max_steps`.
    Started {
        /// First step this run takes.
        step: u64,
        /// Last step.
        max_steps: u64,
        /// Training samples.
        train_samples: usize,
        /// Validation samples.
        validation_samples: usize,
        /// Trainable parameters.
        parameters: usize,
    },
    /// One training step done.
    Step {
        /// Steps done.
        step: u64,
        /// Its losses.
        losses: LossValues,
        /// Its wall time, seconds.
        seconds: f64,
    },
    /// A validation pass done.
    Validated {
        /// After this many steps.
        step: u64,
        /// Mean validation losses.
        losses: LossValues,
        /// Whether it is the best so far (and so was saved as `best/`).
        best: bool,
    },
}

/// How a training run ended.
#[derive(Clone, Debug)]
pub struct TrainReport {
    /// Steps taken in all (including resumed ones).
    pub steps: u64,
    /// Steps this run took.
    pub steps_this_run: u64,
    /// The step training resumed from (0: a fresh run).
    pub resumed_from: u64,
    /// Best validation losses and their step.
    pub best: Option<(u64, LossValues)>,
    /// Wall time of this run, seconds.
    pub seconds: f64,
    /// Median wall time of a training step this run, milliseconds.
    pub median_step_ms: f64,
    /// The run folder.
    pub out_dir: PathBuf,
    /// Why it stopped.
    pub stopped: String,
    /// Stopped by SIGINT or SIGTERM (between steps; `last/` saved).
    pub interrupted: bool,
}

/// Options that override the config.
#[derive(Clone, Debug, Default)]
pub struct TrainOptions {
    /// Ignore any checkpoint in the run folder and start from step 0.
    pub fresh: bool,
}

const CSV_HEADER: &str = "step,epoch,split,loss_s,loss_c,loss_r,total,seconds";

/// Trains as `cfg` says, resuming from `cfg.out/last` if it holds a
/// checkpoint of the same network (unless `opts.fresh`): a loop over a
/// [`Learner`] on the batches [`Learner::next_batch`] draws, validating,
/// checkpointing and drawing the loss curve every `validate_every` steps.
pub fn train(
    cfg: &TrainConfig,
    config_text: &str,
    opts: &TrainOptions,
    on_event: &mut dyn FnMut(&TrainEvent),
) -> Result<TrainReport, TrainError> {
    let t0 = Instant::now();
    cfg.check_paths()?;
    let device = cfg.device.device()?.autodiff();
    let data = Dataset::open(&cfg.data)?;
    let network = cfg.network_config(&data)?;
    network.validate()?;
    if cfg.mirror {
        check_mirror(&data)?;
    }
    let (train_set, val_set) = load_splits(cfg, &data, &network)?;
    let out = cfg.out.clone();
    std::fs::create_dir_all(&out).map_err(io_err(&out))?;
    let (learner, best) = start_or_resume(cfg, &out, &network, &device, opts.fresh)?;
    let start = learner.steps();
    let log = LossLog::open(out.join("losses.csv"), start)?;
    std::fs::write(out.join("train.ron"), config_text).map_err(io_err(&out.join("train.ron")))?;
    on_event(&TrainEvent::Started {
        step: start,
        max_steps: cfg.max_steps,
        train_samples: train_set.len(),
        validation_samples: val_set.len(),
        parameters: learner.model().num_params(),
    });
    let mut run = Run { cfg, text: config_text, out, learner, best, log, times: Vec::new() };
    let deadline = cfg.max_minutes.map(|m| t0 + std::time::Duration::from_secs_f64(m * 60.0));
    let mut stopped = format!("reached max_steps = {}", cfg.max_steps);
    let mut interrupted = false;
    while run.learner.steps() < cfg.max_steps {
        if deadline.is_some_and(|d| Instant::now() >= d) {
            stopped = format!("reached max_minutes = {}", cfg.max_minutes.unwrap_or_default());
            break;
        }
        if crate::core::files::interrupted() {
            stopped = "interrupted (SIGINT or SIGTERM): last/ holds every step taken; run the same command again to go on".into();
            interrupted = true;
            break;
        }
        run.step(&train_set, &val_set, on_event)?;
    }
    run.finish(start)?;
    let mut times = run.times;
    times.sort_by(f64::total_cmp);
    Ok(TrainReport {
        steps: run.learner.steps(),
        steps_this_run: run.learner.steps() - start,
        resumed_from: start,
        best: run.best,
        seconds: t0.elapsed().as_secs_f64(),
        median_step_ms: times.get(times.len() / 2).map_or(0.0, |t| t * 1e3),
        out_dir: run.out,
        stopped,
        interrupted,
    })
}

/// A training run under way: its learner and what `train` writes beside
/// it (the run folder, the loss log, the best validation so far).
struct Run<'a> {
    cfg: &'a TrainConfig,
    /// The config as written, recorded in each checkpoint.
    text: &'a str,
    out: PathBuf,
    learner: Learner,
    best: Option<(u64, LossValues)>,
    log: LossLog,
    /// Wall time of each step, seconds.
    times: Vec<f64>,
}

impl Run<'_> {
    /// One step on the batch the learner draws from `train_set`, logged;
    /// every `validate_every` steps (and at the last), a validation on
    /// `val_set`, the checkpoints and the loss curve.
    fn step(
        &mut self,
        train_set: &Pairs,
        val_set: &Pairs,
        on_event: &mut dyn FnMut(&TrainEvent),
    ) -> Result<(), TrainError> {
        let (epoch, idx) = self.learner.next_batch(train_set.len());
        let r = self.learner.step(StepBatch::new(train_set, &idx))?;
        self.times.push(r.seconds);
        self.log.row(r.step, epoch, "train", &r.losses, Some(r.seconds))?;
        on_event(&TrainEvent::Step { step: r.step, losses: r.losses, seconds: r.seconds });
        if r.step.is_multiple_of(self.cfg.validate_every) || r.step == self.cfg.max_steps {
            let vl = self.learner.evaluate(val_set);
            let is_best = self.best.is_none_or(|(_, b)| vl.loss_s < b.loss_s);
            self.log.row(r.step, epoch, "validation", &vl, None)?;
            self.log.flush()?;
            if is_best {
                self.best = Some((r.step, vl));
                self.learner.save_weights(
                    &self.out.join("best"),
                    &self.learner.checkpoint_info(self.text, self.best),
                )?;
            }
            on_event(&TrainEvent::Validated { step: r.step, losses: vl, best: is_best });
            self.save_last()?;
            loss_curve_png(&self.log.path, &self.out.join("loss_curve.png"), &self.cfg.name)?;
        }
        Ok(())
    }

    /// The learner, with its optimiser, as `last/`.
    fn save_last(&self) -> Result<(), TrainError> {
        self.learner.save(&self.out.join("last"), &self.learner.checkpoint_info(self.text, self.best))
    }

    /// After the last step of a run that started at `start`: the log
    /// flushed, the progress kept when the time budget stopped it between
    /// validations, the loss curve drawn.
    fn finish(&mut self, start: u64) -> Result<(), TrainError> {
        self.log.flush()?;
        let step = self.learner.steps();
        if step > start && !step.is_multiple_of(self.cfg.validate_every) && step != self.cfg.max_steps {
            self.save_last()?;
        }
        if step > start {
            loss_curve_png(&self.log.path, &self.out.join("loss_curve.png"), &self.cfg.name)?;
        }
        Ok(())
    }
}

/// A folder made by `mandoline negatives` for the training split (its
/// negatives, or the outcomes of expected targets); another split's is
/// refused.
fn train_split_outcomes(
    dir: &Path,
    data: &Dataset,
    size: [usize; 2],
    depth: &crate::learn::model::DepthRange,
) -> Result<(negatives::NegativesInfo, negatives::NegativeStates), TrainError> {
    let (info, states) = negatives::load_negatives(dir, data, size, depth)?;
    if info.split != Split::Train {
        return Err(TrainError::Negatives {
            path: dir.to_path_buf(),
            message: format!(
                "holds outcomes of the {:?} split; training needs the train split's",
                info.split
            ),
        });
    }
    Ok((info, states))
}

/// The most of a data set's depth returns that may lie nearer than the
/// network's depth range before training is refused: they are the board
/// and the pieces, clamped to 0.
pub const MAX_NEAR_CLAMPED_DEPTH: f64 = 0.01;
/// The most that may lie farther. Some far clamping is by design: the
/// floor behind the table, seen by the paper's camera, is many metres away
/// and lies beyond the default range.
pub const MAX_FAR_CLAMPED_DEPTH: f64 = 0.6;

/// Refuses a network whose depth range clamps more than
/// [`MAX_NEAR_CLAMPED_DEPTH`] of the returns (pre- and post-states) of the
/// first `samples` training samples on its near side, or more than
/// [`MAX_FAR_CLAMPED_DEPTH`] on its far side: a camera nearer or farther
/// than the range was made for would leave the depth channel flat.
pub fn check_depth_range(
    data: &Dataset,
    depth: &crate::learn::model::DepthRange,
    samples: usize,
) -> Result<(), TrainError> {
    let (mut returns, mut near, mut far, mut read) = (0usize, 0usize, 0usize, 0usize);
    let (mut lo, mut hi) = (f64::INFINITY, 0.0f64);
    for sample in data.samples(Some(Split::Train)).take(samples) {
        let sample = sample?;
        read += 1;
        for d in sample.pre.depth.iter().chain(sample.post.depth.iter()).map(|&d| f64::from(d)) {
            if d > 0.0 {
                returns += 1;
                lo = lo.min(d);
                hi = hi.max(d);
                near += usize::from(d < depth.near_m);
                far += usize::from(d > depth.far_m);
            }
        }
    }
    let share = |k: usize| k as f64 / returns.max(1) as f64;
    let (near_fraction, far_fraction) = (share(near), share(far));
    if near_fraction <= MAX_NEAR_CLAMPED_DEPTH && far_fraction <= MAX_FAR_CLAMPED_DEPTH {
        return Ok(());
    }
    let suggest_near = if near_fraction > MAX_NEAR_CLAMPED_DEPTH { 0.9 * lo } else { depth.near_m };
    let suggest_far = if far_fraction > MAX_FAR_CLAMPED_DEPTH { 1.1 * hi } else { depth.far_m };
    Err(TrainError::DepthRange {
        data: data.dir().to_path_buf(),
        near_m: depth.near_m,
        far_m: depth.far_m,
        near_fraction,
        far_fraction,
        seen_m: (lo, hi),
        suggest_m: (suggest_near, suggest_far.max(suggest_near + 0.1)),
        samples: read,
    })
}

/// The train and validation pairs at the network's size, refused when
/// there are too few to train on, or when the network's depth range does
/// not cover the data's.
pub fn load_splits(
    cfg: &TrainConfig,
    data: &Dataset,
    emd_cfg: &NetworkConfig,
) -> Result<(Pairs, Pairs), TrainError> {
    let [h, w] = emd_cfg.image_size();
    let depth = emd_cfg.depth();
    check_depth_range(data, &depth, 32)?;
    let mut train_set = match &cfg.negatives {
        None => Pairs::load(data, Split::Train, h, w, &depth)?,
        Some(dir) => {
            let (info, negatives) = train_split_outcomes(dir, data, [h, w], &depth)?;
            let mut pairs = Pairs::load_limited(data, Split::Train, h, w, &depth, Some(info.samples))?;
            tracing::info!(
                samples = negatives.ids.len(),
                per_sample = negatives.per_sample,
                "training on samples with simulated negatives"
            );
            pairs
                .attach_negatives(negatives)
                .map_err(|cause| TrainError::NegativesFit { path: dir.clone(), cause })?;
            pairs
        }
    };
    if let Some(dir) = &cfg.expected_targets {
        let (info, spread) = train_split_outcomes(dir, data, [h, w], &depth)?;
        let averaged = train_set
            .expect_targets(&spread)
            .map_err(|cause| TrainError::NegativesFit { path: dir.clone(), cause })?;
        tracing::info!(
            samples = train_set.len(),
            shifts_m = ?info.shifts_m,
            outcomes_averaged = averaged,
            "training targets: each post-state averaged with its shifted cuts' outcomes"
        );
    }
    let val_set = Pairs::load_limited(data, Split::Validation, h, w, &depth, cfg.validation_samples)?;
    if train_set.len() < cfg.batch_size {
        return Err(TrainError::TooFewSamples {
            split: "train",
            found: train_set.len(),
            needed: cfg.batch_size,
        });
    }
    if val_set.is_empty() {
        return Err(TrainError::TooFewSamples { split: "validation", found: 0, needed: 1 });
    }
    Ok((train_set, val_set))
}

/// The learner a run starts from and the best validation so far (its
/// step and losses): `out/last`'s when it holds a checkpoint (unless
/// `fresh`), else a fresh one ([`Learner::new`]), the earlier run's
/// checkpoints removed.
fn start_or_resume(
    cfg: &TrainConfig,
    out: &Path,
    network: &NetworkConfig,
    device: &Device,
    fresh: bool,
) -> Result<(Learner, Option<(u64, LossValues)>), TrainError> {
    if !fresh && let Some((learner, info)) = Learner::resume(out, cfg, network, device)? {
        return Ok((learner, info.best_step.zip(info.best_validation)));
    }
    // A fresh start must not leave an older run's checkpoints looking like
    // this run's.
    for old in ["best", "last", "last.old"] {
        let dir = out.join(old);
        if dir.exists() {
            tracing::warn!(dir = %dir.display(), "starting fresh: removing the earlier run's checkpoint");
            std::fs::remove_dir_all(&dir).map_err(io_err(&dir))?;
        }
    }
    Ok((Learner::new(cfg, network, device)?, None))
}

/// Refuses mirroring (`mirror: true`, `eval-predict --mirror-average`) on
/// a data set whose kitchen is not symmetric under the mirror (its camera
/// or ranges), naming the data set and what is not symmetric.
pub fn check_mirror(data: &Dataset) -> Result<(), TrainError> {
    let gen_cfg = data.generate_config()?;
    let geometry = geometry_of(data, 1, 1)?;
    let why = geometry.camera_mirror_asymmetry().or_else(|| {
        gen_cfg.world.manipulation_ranges.mirror_asymmetry().map(|(name, r)| {
            format!(
                "manipulation_ranges.{name} = ({}, {}) is not symmetric about 0, and a mirror negates {name}",
                r.0, r.1
            )
        })
    });
    match why {
        None => Ok(()),
        Some(why) => Err(TrainError::Mirror { data: data.dir().to_path_buf(), why }),
    }
}

/// The loss CSV (`losses.csv`), one row per step and per validation.
struct LossLog {
    path: PathBuf,
    csv: std::io::BufWriter<std::fs::File>,
}

impl LossLog {
    /// Opens it for a run starting at `start` (see [`open_csv`]).
    fn open(path: PathBuf, start: u64) -> Result<Self, TrainError> {
        let csv = open_csv(&path, start)?;
        Ok(Self { path, csv })
    }

    /// One row; `secs` is a training step's time (validation rows write 0).
    fn row(
        &mut self,
        step: u64,
        epoch: u64,
        split: &str,
        v: &LossValues,
        secs: Option<f64>,
    ) -> Result<(), TrainError> {
        let time = secs.map_or_else(|| "0".to_string(), |s| format!("{s:.4}"));
        writeln!(self.csv, "{step},{epoch},{split},{},{},{},{},{time}", v.loss_s, v.loss_c, v.loss_r, v.total)
            .map_err(io_err(&self.path))
    }

    fn flush(&mut self) -> Result<(), TrainError> {
        self.csv.flush().map_err(io_err(&self.path))
    }
}

/// Refuses to run a compositing network on a data set seen through another
/// camera, or drawn with other manipulation ranges, than the one it was
/// trained on: its plane channels would put the cut elsewhere. The paper's
/// network carries no geometry and is not checked.
pub fn check_model_data(config: &NetworkConfig, data: &Dataset) -> Result<(), TrainError> {
    let NetworkConfig::Compose(c) = config else {
        return Ok(());
    };
    let Some(trained) = &c.geometry else {
        return Ok(());
    };
    let here = geometry_of(data, c.height, c.width)?;
    match trained.difference_from(&here) {
        None => Ok(()),
        Some(what) => Err(TrainError::OtherCamera { data: data.dir().to_path_buf(), what }),
    }
}

/// The compositing network's geometry for data set `data` at `h x w`: the
/// camera of its generation config and its manipulation ranges.
pub fn geometry_of(data: &Dataset, h: usize, w: usize) -> Result<PlaneGeometry, TrainError> {
    let gen_cfg = data.generate_config()?;
    let camera = crate::engine::render::CameraModel::from_spec(&gen_cfg.world.camera, &gen_cfg.world.kitchen)
        .with_resolution(h as u32, w as u32);
    Ok(PlaneGeometry::new(&camera, &gen_cfg.world.kitchen, &gen_cfg.world.manipulation_ranges))
}

/// Opens the loss CSV for appending, dropping any rows after `start` (a
/// run resumed from step `start` rewrites what came after it).
fn open_csv(path: &Path, start: u64) -> Result<std::io::BufWriter<std::fs::File>, TrainError> {
    let mut kept = String::from(CSV_HEADER);
    kept.push('\n');
    if start > 0
        && let Ok(old) = std::fs::read_to_string(path)
    {
        for line in old.lines().skip(1) {
            let s: Option<u64> = line.split(',').next().and_then(|s| s.parse().ok());
            if s.is_some_and(|s| s <= start) {
                kept.push_str(line);
                kept.push('\n');
            }
        }
    }
    std::fs::write(path, kept).map_err(io_err(path))?;
    let f = std::fs::OpenOptions::new().append(true).open(path).map_err(io_err(path))?;
    Ok(std::io::BufWriter::new(f))
}
