//! Judging a trained EMD-net against the simulator: test-set losses, the
//! **cut-discrimination accuracy @1cm** (DESIGN.md, "Metrics"), and the
//! prediction figure (the paper's Fig. 6).
//!
//! Cut discrimination: for each test sample the engine re-simulates the
//! sample's initial state under distractor cuts whose contact point is
//! shifted by ±1, ±2 and ±4 cm along the cut's normal in the board plane
//! (along the ingredient). The prediction succeeds when its MSE to the true
//! post-state is below its MSE to every distractor's post-state. A
//! distractor that misses every piece leaves the initial state (that is
//! what such a cut does); one that cannot be made (a sliver, into the
//! board) is left out and counted.

pub mod pieces;
pub mod plan;

pub use plan::{PlanEval, eval_plan};

use crate::core::exit::ExitKind;
use crate::core::manipulation::Manipulation;
use crate::engine::dataset::{Dataset, GenerateConfig, Split};
use crate::engine::render::{Lighting, RendererChoice, create_renderer};
use crate::lab::generate::{Counterfactual, resimulate};
use crate::learn::model::{DepthRange, LossWeights, Network, NetworkConfig};
use crate::learn::state::{draw_headings, mse, state_grid_figure, tile};
use crate::learn::train::{LossValues, Pairs, TrainError, evaluate_losses};
use burn::prelude::*;
use image::{Rgb, RgbImage};
use std::collections::BTreeMap;

/// Errors of evaluation.
#[derive(Debug, thiserror::Error)]
pub enum EvalError {
    /// Loading the model or the data failed.
    #[error(transparent)]
    Train(#[from] TrainError),
    /// The data set's generation config cannot be replayed.
    #[error("the data set's manifest config cannot be replayed: {0}")]
    Config(String),
    /// A renderer for the re-simulation could not be made.
    #[error(transparent)]
    Render(#[from] crate::engine::render::RenderError),
    /// A sample could not be re-simulated.
    #[error("re-simulating sample {id}: {cause}")]
    Replay {
        /// Sample id.
        id: u64,
        /// Why.
        cause: crate::plan::planner::SimError,
    },
    /// The data set's generation config does not read.
    #[error("the data set's manifest config cannot be replayed: {0}")]
    Manifest(crate::engine::dataset::ConfigError),
    /// The planner failed (its settings, its loss).
    #[error("the data set's manifest config cannot be replayed: {0}")]
    Plan(crate::plan::planner::PlanError),
    /// A sample's world could not be replayed.
    #[error("re-simulating sample {id}: {source}")]
    Draw {
        /// Sample id.
        id: u64,
        /// Why.
        #[source]
        source: crate::lab::generate::DrawError,
    },
    /// There is nothing to evaluate.
    #[error("the {0} split has no samples")]
    Empty(String),
    /// The model could not predict.
    #[error(transparent)]
    Model(#[from] crate::learn::model::ModelError),
    /// A capture cannot be planned from.
    #[error("{path}: {message}")]
    Capture {
        /// The capture's file.
        path: std::path::PathBuf,
        /// What is wrong and how to fix it.
        message: String,
    },
    /// A capture's record cannot be read.
    #[error(
        "{path}: cannot read the capture's record ({cause}): a scene's Capture step writes it beside <name>.png, and the model's camera is checked against it"
    )]
    CaptureRecord {
        /// The record.
        path: std::path::PathBuf,
        /// Why.
        cause: std::io::Error,
    },
    /// A capture's record does not read as one.
    #[error("{path}: not a capture record with a camera: {cause}")]
    NotACaptureRecord {
        /// The record.
        path: std::path::PathBuf,
        /// Why.
        cause: serde_json::Error,
    },
    /// The run would take more than the budget allows.
    #[error(transparent)]
    Budget(#[from] crate::plan::solve::BudgetError),
    /// The process was asked to stop ([`crate::core::files::interrupted`]); nothing
    /// was written.
    #[error("interrupted (SIGINT or SIGTERM): stopped before writing anything")]
    Interrupted,
}

impl EvalError {
    /// The exit code of a command that this error stops ([`ExitKind`]).
    pub fn exit_kind(&self) -> ExitKind {
        match self {
            Self::Train(e) => e.exit_kind(),
            Self::Draw { source, .. } => source.exit_kind(),
            // A planner's failure has always been reported as a config's.
            Self::Config(_)
            | Self::Manifest(_)
            | Self::Plan(_)
            | Self::Empty(_)
            | Self::Capture { .. }
            | Self::CaptureRecord { .. }
            | Self::NotACaptureRecord { .. }
            | Self::Budget(_) => ExitKind::BadInput,
            // The renderer's own kind would be bad input; an evaluation that
            // cannot make one has always exited 1.
            Self::Render(e) => e.exit_kind(),
            Self::Replay { .. } => ExitKind::Failed,
            Self::Model(_) => ExitKind::Failed,
            Self::Interrupted => ExitKind::Interrupted,
        }
    }
}

impl From<crate::plan::solve::SolveError> for EvalError {
    fn from(e: crate::plan::solve::SolveError) -> Self {
        use crate::plan::solve::SolveError;
        match e {
            SolveError::Interrupted => Self::Interrupted,
            SolveError::Config(message) => Self::Config(message),
            SolveError::Plan(e) => Self::Plan(e),
            SolveError::Model(source) => Self::Model(source),
        }
    }
}

/// How to evaluate.
#[derive(Clone, Debug)]
pub struct EvalOptions {
    /// Which split.
    pub split: Split,
    /// Evaluate only the first `limit` samples of the split.
    pub limit: Option<usize>,
    /// Distractor shifts, metres (each used with both signs).
    pub shifts_m: Vec<f64>,
    /// Renderer of the re-simulation (use the data set's kind).
    pub renderer: RendererChoice,
    /// Batch size of the forward passes.
    pub batch: usize,
    /// Stand-in predictions scored beside the model.
    pub baselines: Vec<Baseline>,
    /// Gaussian blur (pixels) applied alike to everything compared in the
    /// second judgement ([`PredictorScores::blurred`]).
    pub blur_px: f64,
    /// The third judgement ([`PredictorScores::expected`]): the truth and
    /// every distractor replaced by the mean outcome of its cut moved
    /// over this spread. `None`: not judged that way.
    pub expected: Option<Spread>,
    /// Rows of [`PredictEval::figure`]: the first this many judged samples
    /// on which the model or a baseline lost to a distractor (0: no figure).
    pub figure_rows: usize,
    /// Judge the model by the mean of its prediction and the mirror image
    /// of its prediction for the mirrored sample
    /// ([`predict_states_mirror_averaged`]) rather than by its prediction.
    pub mirror_average: bool,
}

/// Shifted copies of a cut along its normal: `n` shifts spread evenly over
/// [-`mm`, +`mm`] millimetres, 0 left out (`n` = 4: -`mm`, -`mm`/2,
/// +`mm`/2, +`mm`). Their mean outcome estimates a cut's expected outcome
/// when its plane is known to within `mm`: the settle after a cut is
/// chaotic, and cuts a fraction of a millimetre apart settle differently.
#[derive(Clone, Copy, Debug, PartialEq, serde::Serialize)]
pub struct Spread {
    /// The largest shift, millimetres.
    pub mm: f64,
    /// How many shifted cuts (even, 2 to 64).
    pub n: u32,
}

impl Spread {
    /// The signed shifts, metres, from -`mm` up to +`mm`.
    pub fn shifts_m(&self) -> Vec<f64> {
        let half = self.n / 2;
        (1..=half)
            .rev()
            .map(|k| -f64::from(k))
            .chain((1..=half).map(f64::from))
            .map(|k| k / f64::from(half) * self.mm / 1000.0)
            .collect()
    }

    /// As the command line writes it: `<mm>` for 4 shifts, else `<mm>:<n>`.
    pub fn name(&self) -> String {
        if self.n == 4 { format!("{}", self.mm) } else { format!("{}:{}", self.mm, self.n) }
    }
}

impl std::str::FromStr for Spread {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, String> {
        let (mm, n) = s.split_once(':').map_or((s, None), |(mm, n)| (mm, Some(n)));
        let n = match n.map(str::parse::<u32>) {
            None => 4,
            Some(Ok(n)) if (2..=64).contains(&n) && n % 2 == 0 => n,
            Some(_) => return Err("give <mm>[:<n>] with n an even count of shifted cuts in [2, 64]".into()),
        };
        match mm.parse::<f64>() {
            Ok(mm) if mm > 0.0 && mm <= 100.0 => Ok(Self { mm, n }),
            _ => Err("give <mm>[:<n>] with mm in (0, 100] millimetres".into()),
        }
    }
}

/// The mean of `states` (`None` when there are none).
fn mean_state(states: &[Vec<f32>]) -> Option<Vec<f32>> {
    let first = states.first()?;
    let mut mean = vec![0.0f64; first.len()];
    for s in states {
        for (m, v) in mean.iter_mut().zip(s) {
            *m += f64::from(*v);
        }
    }
    Some(mean.iter().map(|m| (m / states.len() as f64) as f32).collect())
}

impl Default for EvalOptions {
    fn default() -> Self {
        Self {
            split: Split::Test,
            limit: None,
            shifts_m: vec![0.01, 0.02, 0.04],
            renderer: RendererChoice::Auto,
            batch: 16,
            baselines: Vec::new(),
            blur_px: 2.0,
            expected: None,
            figure_rows: 0,
            mirror_average: false,
        }
    }
}

/// Correct out of judged, for one group of samples.
#[derive(Clone, Copy, Debug, Default, PartialEq, serde::Serialize)]
pub struct Tally {
    /// Samples judged.
    pub judged: usize,
    /// Samples whose prediction beat every distractor.
    pub correct: usize,
}

impl Tally {
    /// `correct / judged` (0 when nothing was judged).
    pub fn accuracy(&self) -> f64 {
        if self.judged == 0 { 0.0 } else { self.correct as f64 / self.judged as f64 }
    }
}

/// A stand-in prediction scored by the same metric as a model: the floor
/// and the ceiling of the metric.
#[derive(Clone, Copy, Debug, PartialEq, serde::Serialize)]
pub enum Baseline {
    /// The initial state, as if the cut did nothing.
    CopyInitial,
    /// The true post-state itself (the ceiling).
    Truth,
    /// The true post-state blurred by a Gaussian of `sigma_px` pixels: right
    /// placement, poor sharpness.
    TruthBlur {
        /// Standard deviation, pixels.
        sigma_px: f64,
    },
    /// The simulated outcome of the true cut with its contact point moved
    /// `mm` millimetres along the cut's normal (as the distractors are
    /// moved): a predictor that places the plane to within `mm` but cannot
    /// know the exact settle that follows.
    TruthShift {
        /// The shift, millimetres.
        mm: f64,
    },
    /// The mean of the simulated outcomes of the true cut moved over a
    /// [`Spread`]: an estimate of the expected outcome when the plane is
    /// known to within its `mm`, which is what an MSE-trained predictor
    /// tends to.
    TruthMean(Spread),
}

impl std::str::FromStr for Baseline {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, String> {
        match s {
            "copy-initial" => Ok(Self::CopyInitial),
            "truth" => Ok(Self::Truth),
            _ => {
                let number = |prefix: &str, unit: &str, max: f64| -> Option<Result<f64, String>> {
                    let v = s.strip_prefix(prefix)?;
                    Some(match v.parse::<f64>() {
                        Ok(x) if x > 0.0 && x <= max => Ok(x),
                        Ok(x) => Err(format!("{prefix}{x}: give a value in (0, {max}] {unit}")),
                        Err(_) => Err(format!("{v:?} in {s:?} is not a number of {unit}")),
                    })
                };
                if let Some(sigma) = number("truth-blur:", "pixels", 20.0) {
                    return sigma.map(|sigma_px| Self::TruthBlur { sigma_px });
                }
                if let Some(mm) = number("truth-shift:", "millimetres", 100.0) {
                    return mm.map(|mm| Self::TruthShift { mm });
                }
                if let Some(spread) = s.strip_prefix("truth-mean:") {
                    return spread.parse().map(Self::TruthMean).map_err(|e| format!("{s:?}: {e}"));
                }
                Err(format!(
                    "unknown baseline {s:?}; use copy-initial, truth, truth-blur:<sigma_px>, \
                     truth-shift:<mm> or truth-mean:<mm>"
                ))
            }
        }
    }
}

impl Baseline {
    /// Its name as the command line writes it.
    pub fn name(&self) -> String {
        match self {
            Self::CopyInitial => "copy-initial".into(),
            Self::Truth => "truth".into(),
            Self::TruthBlur { sigma_px } => format!("truth-blur:{sigma_px}"),
            Self::TruthShift { mm } => format!("truth-shift:{mm}"),
            Self::TruthMean(spread) => format!("truth-mean:{}", spread.name()),
        }
    }

    /// The shifts (metres, signed, along the cut's normal) of the true cut
    /// whose simulated outcomes this baseline is made of (none for the
    /// baselines that need no simulation).
    pub fn shifts_m(&self) -> Vec<f64> {
        match *self {
            Self::CopyInitial | Self::Truth | Self::TruthBlur { .. } => Vec::new(),
            Self::TruthShift { mm } => vec![mm / 1000.0],
            Self::TruthMean(spread) => spread.shifts_m(),
        }
    }

    /// Its prediction for a sample (states are channel-major, `4 x h x w`),
    /// given the outcomes of its [`Self::shifts_m`] that could be made (a
    /// shifted cut that misses every piece leaves `pre`). `None` when it
    /// needs outcomes and none could be made: the sample is then not
    /// judged for this baseline, and counted.
    pub fn predict(
        &self,
        pre: &[f32],
        post: &[f32],
        shifted: &[Vec<f32>],
        h: usize,
        w: usize,
    ) -> Option<Vec<f32>> {
        match *self {
            Self::CopyInitial => Some(pre.to_vec()),
            Self::Truth => Some(post.to_vec()),
            Self::TruthBlur { sigma_px } => Some(gaussian_blur(post, h, w, sigma_px)),
            Self::TruthShift { .. } | Self::TruthMean(_) => mean_state(shifted),
        }
    }
}

/// Blurs each `h x w` channel of `state` by a Gaussian of `sigma` pixels
/// (separable, edges clamped).
pub fn gaussian_blur(state: &[f32], h: usize, w: usize, sigma: f64) -> Vec<f32> {
    let r = (3.0 * sigma).ceil() as isize;
    let kernel: Vec<f64> = (-r..=r).map(|i| (-(i * i) as f64 / (2.0 * sigma * sigma)).exp()).collect();
    let total: f64 = kernel.iter().sum();
    let kernel: Vec<f64> = kernel.iter().map(|k| k / total).collect();
    let plane = h * w;
    let mut out = state.to_vec();
    let mut tmp = vec![0.0f32; plane];
    for c in 0..state.len() / plane.max(1) {
        let ch = &mut out[c * plane..(c + 1) * plane];
        for i in 0..h {
            for j in 0..w {
                let v: f64 = (-r..=r)
                    .zip(&kernel)
                    .map(|(d, k)| {
                        k * f64::from(ch[i * w + (j as isize + d).clamp(0, w as isize - 1) as usize])
                    })
                    .sum();
                tmp[i * w + j] = v as f32;
            }
        }
        for i in 0..h {
            for j in 0..w {
                let v: f64 = (-r..=r)
                    .zip(&kernel)
                    .map(|(d, k)| {
                        k * f64::from(tmp[(i as isize + d).clamp(0, h as isize - 1) as usize * w + j])
                    })
                    .sum();
                ch[i * w + j] = v as f32;
            }
        }
    }
    out
}

/// Cut-discrimination tallies of one predictor under one way of comparing
/// states.
#[derive(Clone, Debug, Default, PartialEq, serde::Serialize)]
pub struct Discrimination {
    /// Every judged sample.
    pub all: Tally,
    /// Single cuts.
    pub single_cuts: Tally,
    /// Cuts made after earlier cuts.
    pub sequential_cuts: Tally,
    /// Per shift (metres): samples whose prediction beat both distractors at that shift.
    pub by_shift: Vec<(f64, Tally)>,
    /// Per band of the cut's |yaw| (radians; each band's upper edge, see
    /// [`YAW_BANDS_RAD`]): near 0 the cut plane's normal is the board's x,
    /// across the camera's view; near pi/2 it is the board's y, along it.
    pub by_yaw: Vec<(f64, Tally)>,
    /// Per kind of ingredient (`Cuboid`, `Cylinder`, `Carrot`, ...: its
    /// shape's name in the sample's metadata): round pieces can roll as
    /// they settle, boxes cannot.
    pub by_ingredient: std::collections::BTreeMap<String, Tally>,
    /// Ids of the judged samples whose prediction lost to a distractor (to
    /// compare predictors sample by sample).
    pub failed_ids: Vec<u64>,
}

/// What a judged sample is tallied under: its id, whether earlier cuts came
/// before its cut, the cut's yaw (radians) and the ingredient's kind.
#[derive(Clone, Copy, Debug)]
struct SampleKey<'a> {
    id: u64,
    sequential: bool,
    yaw_rad: f64,
    ingredient: &'a str,
}

/// The kind of an ingredient as the sample's metadata writes it
/// (`Cuboid(size: ...)` is a `Cuboid`).
pub fn ingredient_kind(ingredient: &str) -> &str {
    ingredient.split_once('(').map_or(ingredient, |(kind, _)| kind).trim()
}

/// The upper edges of the |yaw| bands of [`Discrimination::by_yaw`],
/// radians; the last band also holds any |yaw| beyond it.
pub const YAW_BANDS_RAD: [f64; 5] = [0.3, 0.6, 0.9, 1.2, std::f64::consts::FRAC_PI_2];

impl Discrimination {
    fn new(shifts: &[f64]) -> Self {
        Self {
            by_shift: shifts.iter().map(|s| (*s, Tally::default())).collect(),
            by_yaw: YAW_BANDS_RAD.iter().map(|e| (*e, Tally::default())).collect(),
            ..Default::default()
        }
    }

    /// Adds sample `s`: `beaten` holds (shift index, beat that distractor).
    fn record(&mut self, s: SampleKey, beaten: &[(usize, bool)]) {
        let ok = beaten.iter().all(|b| b.1);
        if !ok {
            self.failed_ids.push(s.id);
        }
        let band =
            YAW_BANDS_RAD.iter().position(|e| s.yaw_rad.abs() <= *e).unwrap_or(YAW_BANDS_RAD.len() - 1);
        let by_yaw = self.by_yaw.get_mut(band).map(|b| &mut b.1);
        let kind = self.by_ingredient.entry(ingredient_kind(s.ingredient).to_string()).or_default();
        for t in [
            &mut self.all,
            if s.sequential { &mut self.sequential_cuts } else { &mut self.single_cuts },
            kind,
        ]
        .into_iter()
        .chain(by_yaw)
        {
            t.judged += 1;
            t.correct += usize::from(ok);
        }
        for (s, tally) in self.by_shift.iter_mut().enumerate() {
            let at: Vec<bool> = beaten.iter().filter(|b| b.0 == s).map(|b| b.1).collect();
            if !at.is_empty() {
                tally.1.judged += 1;
                tally.1.correct += usize::from(at.iter().all(|b| *b));
            }
        }
    }
}

/// A predictor's cut discrimination, judged two ways: by MSE on the images
/// as they are (the definition so far), and by MSE after blurring the
/// prediction, the truth and every distractor alike by
/// [`EvalOptions::blur_px`]. The second asks whether the cut is in the
/// right place to within a few pixels, not whether the image is sharp: the
/// true post-state blurred by 2 px loses a fifth of its score on the first.
/// (Restricting the MSE to the pixels any candidate changes would not help:
/// elsewhere truth and distractors are equal, so both distances grow alike.)
#[derive(Clone, Debug, Default, PartialEq, serde::Serialize)]
pub struct PredictorScores {
    /// `model` or the baseline's name.
    pub name: String,
    /// MSE on the images as they are.
    pub whole_image: Discrimination,
    /// MSE after the same Gaussian blur of everything compared.
    pub blurred: Discrimination,
    /// MSE to the expected outcomes ([`EvalOptions::expected`]; empty
    /// when not asked for).
    pub expected: Discrimination,
    /// Samples with distractors this predictor could not be judged on (a
    /// simulated baseline none of whose shifted cuts could be made).
    pub not_judged: usize,
    /// For `truth-shift:<mm>`: the settle sensitivity at that shift, the
    /// median over the judged samples of MSE(outcome of the moved cut,
    /// true outcome) / MSE(initial state, true outcome). Small means the
    /// outcome follows the cut; near 1, the settle is chaos.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub settle_sensitivity: Option<f64>,
    /// The per-sample fractions behind [`Self::settle_sensitivity`], in
    /// sample order (not written to the report).
    #[serde(skip)]
    pub settle_fractions: Vec<f64>,
}

/// What `eval-predict` reports.
#[derive(Clone, Debug, Default, serde::Serialize)]
pub struct PredictEval {
    /// Samples evaluated.
    pub samples: usize,
    /// Mean losses of the model over them (`None`: only baselines were judged).
    pub losses: Option<LossValues>,
    /// With [`EvalOptions::mirror_average`]: the model was judged by its
    /// mirror-averaged prediction, and this is that prediction's `loss_s`
    /// (`losses` stays the network's own).
    pub mirror_averaged_loss_s: Option<f64>,
    /// The model's cut discrimination @1cm judged after the blur (the
    /// fields below give it on the images as they are).
    pub blurred: Discrimination,
    /// The blur of [`PredictorScores::blurred`], pixels.
    pub blur_px: f64,
    /// The model's cut discrimination against expected outcomes
    /// ([`EvalOptions::expected`]; empty when not asked for).
    pub expected: Discrimination,
    /// The spread of the expected outcomes, if they were judged.
    pub expected_spread: Option<Spread>,
    /// Samples with distractors not judged against expected outcomes: none
    /// of the true cut's spread, or of every distractor's, could be made.
    pub expected_not_judged: usize,
    /// Each baseline's scores, judged against the same distractors.
    pub baselines: Vec<PredictorScores>,
    /// The headline: the model's cut discrimination @1cm against expected
    /// outcomes (the same tally as `expected.all`; empty when expected
    /// outcomes were not judged). One settle is one draw of a chaotic
    /// outcome; its mean over the spread is what a predictor can know.
    pub cut_discrimination_expected_1cm: Tally,
    /// Cut-discrimination @1cm against the one stored settle, every sample.
    pub cut_discrimination_1cm: Tally,
    /// The same, single cuts only.
    pub single_cuts: Tally,
    /// The same, cuts made after earlier cuts.
    pub sequential_cuts: Tally,
    /// Per shift (metres): samples whose prediction beat both distractors at that shift.
    pub by_shift: Vec<(f64, Tally)>,
    /// Per band of the cut's |yaw| ([`Discrimination::by_yaw`]).
    pub by_yaw: Vec<(f64, Tally)>,
    /// Per kind of ingredient ([`Discrimination::by_ingredient`]).
    pub by_ingredient: std::collections::BTreeMap<String, Tally>,
    /// Ids of the samples the model got wrong, on the images as they are.
    pub failed_ids: Vec<u64>,
    /// Distractors simulated.
    pub distractors_simulated: usize,
    /// Distractors that missed every piece (judged as the initial state).
    pub distractors_missed: usize,
    /// Distractors left out, by reason.
    pub distractors_left_out: BTreeMap<crate::lab::generate::LeftOut, usize>,
    /// Samples with no usable distractor (not judged).
    pub samples_without_distractors: usize,
    /// Largest mean absolute difference between a replayed true cut and
    /// the stored post-state (0: the replay reproduces the data exactly).
    pub replay_max_mean_abs_diff: f64,
    /// Samples whose replayed true cut differed from the stored post-state
    /// at all, and the ids of the first few.
    pub replay_mismatches: usize,
    /// Ids of up to 8 mismatched samples.
    pub replay_mismatch_ids: Vec<u64>,
    /// With [`EvalOptions::figure_rows`]: one row per sample where some
    /// predictor lost, columns initial | truth | the model | each baseline
    /// | the ±1 cm distractors (blank where one is missing), and the ids
    /// of its rows.
    #[serde(skip)]
    pub figure: Option<(RgbImage, Vec<u64>)>,
}

pub use crate::core::manipulation::shifted;
pub use crate::learn::train::replayed_state;

/// The median of `v` (the mean of the middle two for an even count);
/// `None` when empty.
pub fn median(v: &[f64]) -> Option<f64> {
    let mut s: Vec<f64> = v.iter().copied().filter(|x| !x.is_nan()).collect();
    if s.is_empty() {
        return None;
    }
    s.sort_by(f64::total_cmp);
    let n = s.len();
    Some(if n % 2 == 1 { s[n / 2] } else { 0.5 * (s[n / 2 - 1] + s[n / 2]) })
}

/// A truth and the distractors it is judged against: (shift index, state).
type Judged = (Vec<f32>, Vec<(usize, Vec<f32>)>);

/// For each distractor (shift index, state): whether `pred` is closer to
/// `truth` than to it, by `distance`.
fn judge(
    pred: &[f32],
    truth: &[f32],
    distractors: &[(usize, Vec<f32>)],
    distance: &dyn Fn(&[f32], &[f32]) -> f64,
) -> Vec<(usize, bool)> {
    let to_truth = distance(pred, truth);
    distractors.iter().map(|(s, d)| (*s, to_truth < distance(pred, d))).collect()
}

/// Predictions for `idx` of `pairs`, as flat states.
pub fn predict_states(model: &Network, pairs: &Pairs, idx: &[usize], device: &Device) -> Vec<Vec<f32>> {
    predict_states_with_masks(model, pairs, idx, device).0
}

/// As [`predict_states`], each the mean of the prediction and the mirror
/// image of the prediction for the mirrored sample (its states mirrored
/// left to right and its cut by
/// [`crate::core::manipulation::Manipulation::mirrored`], as `mirror: true`
/// trains on): a test-time average over the kitchen's symmetry. Only for
/// data sets [`crate::learn::train::check_mirror`] accepts.
pub fn predict_states_mirror_averaged(
    model: &Network,
    pairs: &Pairs,
    idx: &[usize],
    device: &Device,
) -> Vec<Vec<f32>> {
    let mut out = predict_states(model, pairs, idx, device);
    let model = model.valid();
    let device = device.clone().inner();
    let w = pairs.width;
    let mut at = 0;
    for chunk in idx.chunks(16) {
        let b = pairs.augmented_batch(chunk, None, &vec![true; chunk.len()], &device, false);
        let mut v: Vec<f32> = model.predict_with_mask(b.s0, b.m).0.into_data().iter::<f32>().collect();
        crate::learn::train::mirror_state(&mut v, w);
        let n = v.len() / chunk.len().max(1);
        for (plain, mirrored) in out[at..at + chunk.len()].iter_mut().zip(v.chunks(n.max(1))) {
            plain.iter_mut().zip(mirrored).for_each(|(p, q)| *p = 0.5 * (*p + q));
        }
        at += chunk.len();
    }
    out
}

/// Predictions for `idx` of `pairs` as flat states, and the compositing
/// network's masks (`h * w` each; empty for the paper network).
pub fn predict_states_with_masks(
    model: &Network,
    pairs: &Pairs,
    idx: &[usize],
    device: &Device,
) -> (Vec<Vec<f32>>, Vec<Vec<f32>>) {
    let model = model.valid();
    let device = device.clone().inner();
    let (mut out, mut masks) = (Vec::new(), Vec::new());
    let rows = |t: Tensor<4>, k: usize| {
        // Read as f32 whatever the backend's float type (never empty).
        let v: Vec<f32> = t.into_data().iter::<f32>().collect();
        let n = v.len() / k.max(1);
        v.chunks(n.max(1)).map(<[f32]>::to_vec).collect::<Vec<_>>()
    };
    for chunk in idx.chunks(16) {
        let (s0, _, m) = pairs.batch(chunk, None, &device);
        let (p, a) = model.predict_with_mask(s0, m);
        out.extend(rows(p, chunk.len()));
        if let Some(a) = a {
            masks.extend(rows(a, chunk.len()));
        }
    }
    (out, masks)
}

/// What replaying samples needs: the data set's generation config (with
/// its seed), the samples of `split` (all splits with `None`) as states at
/// the network's size, up to `limit` of them, only `only_id` if given, and
/// the samples themselves.
pub(crate) fn replay_set(
    data: &Dataset,
    config: &NetworkConfig,
    split: Option<Split>,
    limit: Option<usize>,
    only_id: Option<u64>,
) -> Result<(GenerateConfig, Pairs, Vec<crate::engine::dataset::Sample>), EvalError> {
    let [height, width] = config.image_size();
    let depth = config.depth();
    let gen_cfg = data.generate_config().map_err(EvalError::Manifest)?;
    let mut pairs = Pairs { height, width, ..Default::default() };
    let mut samples = Vec::new();
    for s in data.samples(split) {
        let s = s.map_err(TrainError::from)?;
        if only_id.is_some_and(|id| id != s.meta.id) {
            continue;
        }
        if limit.is_some_and(|l| samples.len() >= l) {
            break;
        }
        pairs.push(&s, &depth)?;
        samples.push(s);
    }
    Ok((gen_cfg, pairs, samples))
}

/// Evaluates `model` on `data` as `opts` says. `on_sample` is called after
/// each judged sample with (done, total).
pub fn eval_predict(
    model: Option<&Network>,
    config: &NetworkConfig,
    data: &Dataset,
    opts: &EvalOptions,
    device: &Device,
    on_sample: &mut dyn FnMut(usize, usize),
) -> Result<PredictEval, EvalError> {
    if model.is_some() {
        crate::learn::train::check_model_data(config, data)?;
    }
    let [h, w] = config.image_size();
    let depth = config.depth();
    let (gen_cfg, pairs, samples) = replay_set(data, config, Some(opts.split), opts.limit, None)?;
    let metas: Vec<_> = samples.iter().map(|s| s.meta.clone()).collect();
    let raw: Vec<_> = samples.iter().map(|s| s.manipulation).collect();
    if pairs.is_empty() {
        return Err(EvalError::Empty(format!("{:?}", opts.split).to_lowercase()));
    }
    let mut report = empty_report(model, &pairs, opts, device);
    let mut model_whole = Discrimination::new(&opts.shifts_m);
    let mut figure_rows: Vec<(u64, Vec<Vec<f32>>)> = Vec::new();
    let predictions = model_predictions(model, &pairs, data, opts, device, &mut report)?;
    let mut renderer = Some(create_renderer(opts.renderer, Lighting::default())?);
    for (k, meta) in metas.iter().enumerate() {
        if crate::core::files::interrupted() {
            return Err(EvalError::Interrupted);
        }
        let m = Manipulation::from_array(meta.cut.unwrap_or(raw[k].map(f64::from)));
        let cuts = SampleCuts::new(&m, opts);
        let outcomes = resimulate(&gen_cfg, meta, &cuts.cuts, &mut renderer)
            .map_err(|source| EvalError::Draw { id: meta.id, source })?;
        let (pre, truth) = (pairs.pre_state(k), pairs.post_state(k));
        check_replay(&mut report, &outcomes[0], truth, meta.id, [h, w], &depth)?;
        let (distractors, nearest) =
            made_distractors(&mut report, &outcomes[1..=cuts.n_distractors], pre, [h, w], &depth)?;
        if distractors.is_empty() {
            report.samples_without_distractors += 1;
        } else {
            let key = SampleKey {
                id: meta.id,
                sequential: meta.earlier_cuts > 0,
                yaw_rad: m.yaw,
                ingredient: &meta.ingredient,
            };
            let judging = SampleJudging {
                opts,
                size: [h, w],
                depth: &depth,
                pre,
                truth,
                outcomes: &outcomes,
                cuts: &cuts,
                key,
                distractors: &distractors,
            };
            let prediction = predictions.as_ref().map(|p| &p[k]);
            judging.judge(prediction, nearest, &mut model_whole, &mut report, &mut figure_rows)?;
        }
        on_sample(k + 1, metas.len());
    }
    Ok(finish_report(report, model_whole, &figure_rows, model.is_some(), opts, [h, w]))
}

/// `eval-predict`'s report before any sample is judged: the model's
/// losses, and empty tallies for the model and each baseline.
fn empty_report(model: Option<&Network>, pairs: &Pairs, opts: &EvalOptions, device: &Device) -> PredictEval {
    let shifts = &opts.shifts_m;
    PredictEval {
        samples: pairs.len(),
        losses: model.map(|m| evaluate_losses(m, pairs, opts.batch, &LossWeights::new(), device)),
        by_shift: shifts.iter().map(|s| (*s, Tally::default())).collect(),
        blurred: Discrimination::new(shifts),
        blur_px: opts.blur_px,
        expected: Discrimination::new(shifts),
        expected_spread: opts.expected,
        baselines: opts
            .baselines
            .iter()
            .map(|b| PredictorScores {
                name: b.name(),
                whole_image: Discrimination::new(shifts),
                blurred: Discrimination::new(shifts),
                expected: Discrimination::new(shifts),
                not_judged: 0,
                settle_sensitivity: None,
                settle_fractions: Vec::new(),
            })
            .collect(),
        ..Default::default()
    }
}

/// The model's prediction of every sample (none without a model); with
/// [`EvalOptions::mirror_average`] the mirror-averaged one, its `loss_s`
/// recorded in `report`.
fn model_predictions(
    model: Option<&Network>,
    pairs: &Pairs,
    data: &Dataset,
    opts: &EvalOptions,
    device: &Device,
    report: &mut PredictEval,
) -> Result<Option<Vec<Vec<f32>>>, EvalError> {
    let idx: Vec<usize> = (0..pairs.len()).collect();
    Ok(match model {
        None => None,
        Some(m) if opts.mirror_average => {
            crate::learn::train::check_mirror(data)?;
            let p = predict_states_mirror_averaged(m, pairs, &idx, device);
            let loss =
                p.iter().enumerate().map(|(k, s)| mse(s, pairs.post_state(k))).sum::<f64>() / p.len() as f64;
            report.mirror_averaged_loss_s = Some(loss);
            Some(p)
        }
        Some(m) => Some(predict_states(m, pairs, &idx, device)),
    })
}

/// The cuts one sample re-simulates: the true cut, its distractors, each
/// simulated baseline's shifted cuts, then the spread of the true cut and
/// of every distractor.
struct SampleCuts {
    cuts: Vec<Manipulation>,
    /// Distractors, after the true cut.
    n_distractors: usize,
    /// Each baseline's cuts (empty for a baseline that simulates none).
    baseline_cuts: Vec<std::ops::Range<usize>>,
    /// The spread's shifts, metres (empty: no expected outcomes).
    spread: Vec<f64>,
    /// Where the spreads start.
    spread_from: usize,
}

impl SampleCuts {
    fn new(m: &Manipulation, opts: &EvalOptions) -> Self {
        let m = *m;
        let mut cuts = vec![m];
        cuts.extend(crate::core::manipulation::distractor_cuts(&m, &opts.shifts_m));
        let n_distractors = cuts.len() - 1;
        // The simulated baselines' shifted cuts follow the distractors.
        let mut baseline_cuts = Vec::new();
        for b in &opts.baselines {
            let offsets = b.shifts_m();
            baseline_cuts.push(cuts.len()..cuts.len() + offsets.len());
            cuts.extend(offsets.iter().map(|d| shifted(&m, *d)));
        }
        // Then the spread of the true cut and of every distractor.
        let spread = opts.expected.map(|e| e.shifts_m()).unwrap_or_default();
        let spread_from = cuts.len();
        let spread_cuts: Vec<Manipulation> =
            cuts[..=n_distractors].iter().flat_map(|c| spread.iter().map(move |d| shifted(c, *d))).collect();
        cuts.extend(spread_cuts);
        Self { cuts, n_distractors, baseline_cuts, spread, spread_from }
    }
}

/// Records in `report` how far the replayed true cut (`outcome`) lies
/// from the stored post-state `truth`.
fn check_replay(
    report: &mut PredictEval,
    outcome: &Counterfactual,
    truth: &[f32],
    id: u64,
    [h, w]: [usize; 2],
    depth: &DepthRange,
) -> Result<(), EvalError> {
    if let Counterfactual::Outcome(f, _) = outcome {
        let replay = replayed_state(f, h, w, depth)?;
        let diff =
            replay.iter().zip(truth).map(|(a, b)| f64::from((a - b).abs())).sum::<f64>() / truth.len() as f64;
        report.replay_max_mean_abs_diff = report.replay_max_mean_abs_diff.max(diff);
        if diff > 0.0 {
            report.replay_mismatches += 1;
            if report.replay_mismatch_ids.len() < 8 {
                report.replay_mismatch_ids.push(id);
            }
        }
    }
    Ok(())
}

/// Distractor states, each with its shift index.
type Distractors = Vec<(usize, Vec<f32>)>;

/// The distractors that could be made from `outcomes`, each with its
/// shift index (a miss leaves the initial state `pre`), counted in
/// `report`; and where the first shift's two (+d, -d) are among them, for
/// the figure.
fn made_distractors(
    report: &mut PredictEval,
    outcomes: &[Counterfactual],
    pre: &[f32],
    [h, w]: [usize; 2],
    depth: &DepthRange,
) -> Result<(Distractors, [Option<usize>; 2]), EvalError> {
    let mut distractors: Distractors = Vec::new();
    let mut nearest: [Option<usize>; 2] = [None, None];
    for (j, o) in outcomes.iter().enumerate() {
        let state = match o {
            Counterfactual::Outcome(f, _) => {
                report.distractors_simulated += 1;
                replayed_state(f, h, w, depth)?
            }
            Counterfactual::Missed => {
                report.distractors_missed += 1;
                pre.to_vec()
            }
            Counterfactual::Infeasible(kind, _) => {
                *report.distractors_left_out.entry(*kind).or_default() += 1;
                continue;
            }
        };
        if j < 2 {
            nearest[j] = Some(distractors.len());
        }
        distractors.push((j / 2, state));
    }
    Ok((distractors, nearest))
}

/// One sample with distractors, to judge every predictor on.
struct SampleJudging<'a> {
    opts: &'a EvalOptions,
    size: [usize; 2],
    depth: &'a DepthRange,
    /// The initial state.
    pre: &'a [f32],
    /// The stored post-state.
    truth: &'a [f32],
    /// The outcomes of [`SampleCuts::cuts`].
    outcomes: &'a [Counterfactual],
    cuts: &'a SampleCuts,
    key: SampleKey<'a>,
    /// The distractors made, each with its shift index.
    distractors: &'a [(usize, Vec<f32>)],
}

impl SampleJudging<'_> {
    /// Judges the model's `prediction` (if any) and each baseline's against
    /// the truth and the distractors, as they are, blurred and against
    /// expected outcomes; keeps the figure's row (while the figure wants
    /// rows) where a predictor lost, with the `nearest` distractors.
    fn judge(
        &self,
        prediction: Option<&Vec<f32>>,
        nearest: [Option<usize>; 2],
        model_whole: &mut Discrimination,
        report: &mut PredictEval,
        figure_rows: &mut Vec<(u64, Vec<Vec<f32>>)>,
    ) -> Result<(), EvalError> {
        let [h, w] = self.size;
        let (pre, truth, distractors, key) = (self.pre, self.truth, self.distractors, self.key);
        let blur = |x: &[f32]| gaussian_blur(x, h, w, self.opts.blur_px);
        let truth_b = blur(truth);
        let distractors_b: Vec<(usize, Vec<f32>)> = distractors.iter().map(|(s, d)| (*s, blur(d))).collect();
        let score = |pred: &[f32], whole: &mut Discrimination, blurred: &mut Discrimination| {
            whole.record(key, &judge(pred, truth, distractors, &mse));
            blurred.record(key, &judge(&blur(pred), &truth_b, &distractors_b, &mse));
        };
        if let Some(p) = prediction {
            score(p, model_whole, &mut report.blurred);
        }
        let expected = self.expected(report)?;
        let judge_expected = |pred: &[f32], e: &mut Discrimination| {
            if let Some((t, ds)) = &expected {
                e.record(key, &judge(pred, t, ds, &mse));
            }
        };
        if let Some(p) = prediction {
            judge_expected(p, &mut report.expected);
        }
        // The figure's row, kept only while the figure wants rows.
        let want_row = figure_rows.len() < self.opts.figure_rows;
        let mut row: Vec<Vec<f32>> = Vec::new();
        if want_row {
            row.extend([pre.to_vec(), truth.to_vec()]);
            row.extend(prediction.cloned());
        }
        let mut lost = model_whole.failed_ids.last() == Some(&key.id);
        for ((b, scores), range) in
            self.opts.baselines.iter().zip(report.baselines.iter_mut()).zip(&self.cuts.baseline_cuts)
        {
            match b.predict(pre, truth, &self.made(range.clone())?, h, w) {
                Some(p) => {
                    if matches!(b, Baseline::TruthShift { .. }) {
                        let initial = mse(pre, truth);
                        if initial > 0.0 {
                            scores.settle_fractions.push(mse(&p, truth) / initial);
                        }
                    }
                    score(&p, &mut scores.whole_image, &mut scores.blurred);
                    judge_expected(&p, &mut scores.expected);
                    lost |= scores.whole_image.failed_ids.last() == Some(&key.id);
                    if want_row {
                        row.push(p);
                    }
                }
                None => {
                    scores.not_judged += 1;
                    if want_row {
                        row.push(vec![0.0; truth.len()]);
                    }
                }
            }
        }
        if lost && want_row {
            for d in nearest {
                row.push(d.map_or_else(|| vec![0.0; truth.len()], |i| distractors[i].1.clone()));
            }
            figure_rows.push((key.id, row));
        }
        Ok(())
    }

    /// The outcomes of `range` of the cuts that could be made (a miss
    /// leaves the initial state).
    fn made(&self, range: std::ops::Range<usize>) -> Result<Vec<Vec<f32>>, EvalError> {
        let [h, w] = self.size;
        let mut made = Vec::new();
        for o in &self.outcomes[range] {
            match o {
                Counterfactual::Outcome(f, _) => made.push(replayed_state(f, h, w, self.depth)?),
                Counterfactual::Missed => made.push(self.pre.to_vec()),
                Counterfactual::Infeasible(..) => {}
            }
        }
        Ok(made)
    }

    /// Expected outcomes: the truth's, then each distractor's that was
    /// judged (its shift index kept). `None` when not asked for, or when
    /// the truth's or every distractor's could not be made (counted in
    /// `report`).
    fn expected(&self, report: &mut PredictEval) -> Result<Option<Judged>, EvalError> {
        let spread = &self.cuts.spread;
        if spread.is_empty() {
            return Ok(None);
        }
        let mean_of = |i: usize| -> Result<Option<Vec<f32>>, EvalError> {
            let from = self.cuts.spread_from + i * spread.len();
            Ok(mean_state(&self.made(from..from + spread.len())?))
        };
        let mut ds = Vec::new();
        for (j, o) in self.outcomes[1..=self.cuts.n_distractors].iter().enumerate() {
            if matches!(o, Counterfactual::Infeasible(..)) {
                continue;
            }
            if let Some(d) = mean_of(j + 1)? {
                ds.push((j / 2, d));
            }
        }
        match mean_of(0)? {
            Some(t) if !ds.is_empty() => Ok(Some((t, ds))),
            _ => {
                report.expected_not_judged += 1;
                Ok(None)
            }
        }
    }
}

/// The report with the model's tallies (`model_whole`), each baseline's
/// settle sensitivity and the figure of `figure_rows`.
fn finish_report(
    mut report: PredictEval,
    model_whole: Discrimination,
    figure_rows: &[(u64, Vec<Vec<f32>>)],
    with_model: bool,
    opts: &EvalOptions,
    [h, w]: [usize; 2],
) -> PredictEval {
    for b in &mut report.baselines {
        b.settle_sensitivity = median(&b.settle_fractions);
    }
    report.cut_discrimination_expected_1cm = report.expected.all;
    report.cut_discrimination_1cm = model_whole.all;
    report.single_cuts = model_whole.single_cuts;
    report.sequential_cuts = model_whole.sequential_cuts;
    report.by_shift = model_whole.by_shift;
    report.by_yaw = model_whole.by_yaw;
    report.by_ingredient = model_whole.by_ingredient;
    report.failed_ids = model_whole.failed_ids;
    if !figure_rows.is_empty() {
        let mut names: Vec<String> = vec!["initial".into(), "truth".into()];
        if with_model {
            names.push("model".into());
        }
        names.extend(opts.baselines.iter().map(Baseline::name));
        let d_cm = opts.shifts_m.first().map_or(0.0, |d| d * 100.0);
        names.extend([format!("+{d_cm} cm"), format!("-{d_cm} cm")]);
        let names: Vec<&str> = names.iter().map(String::as_str).collect();
        let rows: Vec<Vec<&[f32]>> =
            figure_rows.iter().map(|(_, r)| r.iter().map(Vec::as_slice).collect()).collect();
        let ids = figure_rows.iter().map(|(id, _)| *id).collect();
        report.figure = Some((state_grid_figure(&rows, &names, h, w), ids));
    }
    report
}

/// The prediction figure: one row per sample of `idx`, columns initial |
/// goal | prediction, each RGB above depth (the paper's Fig. 6); for the
/// compositing network a fourth column shows its mask (white: painted,
/// black: copied from the initial state) above |prediction - goal|
/// (brighter is further off). Column headings are drawn in the bundled font.
pub fn prediction_figure(model: &Network, pairs: &Pairs, idx: &[usize], device: &Device) -> RgbImage {
    let (h, w) = (pairs.height, pairs.width);
    let (preds, masks) = predict_states_with_masks(model, pairs, idx, device);
    let cols: u32 = if masks.is_empty() { 3 } else { 4 };
    let scale = (256 / w).max(1) as u32;
    let (tw, th) = (w as u32 * scale, 2 * h as u32 * scale);
    let (pad, head) = (6u32, 28u32);
    let mut fig = RgbImage::from_pixel(
        cols * (tw + pad) + pad,
        head + idx.len() as u32 * (th + pad) + pad,
        Rgb([255; 3]),
    );
    for (r, (&k, pred)) in idx.iter().zip(&preds).enumerate() {
        let mut tiles: Vec<RgbImage> = [pairs.pre_state(k), pairs.post_state(k), pred.as_slice()]
            .iter()
            .map(|s| tile(s, h, w))
            .collect();
        if let Some(mask) = masks.get(r) {
            tiles.push(mask_tile(mask, pred, pairs.post_state(k), h, w));
        }
        for (c, t) in tiles.iter().enumerate() {
            let t = image::imageops::resize(t, tw, th, image::imageops::FilterType::Nearest);
            let (x, y) = (pad + c as u32 * (tw + pad), head + r as u32 * (th + pad));
            image::imageops::overlay(&mut fig, &t, x as i64, y as i64);
        }
    }
    let names: &[&str] = if masks.is_empty() {
        &["initial", "goal", "prediction"]
    } else {
        &["initial", "goal", "prediction", "mask | error x4"]
    };
    draw_headings(&mut fig, names, tw + pad, pad);
    fig
}

/// The mask (grey, above) and the prediction's mean absolute error over
/// the four channels, times 4 (grey, below).
fn mask_tile(mask: &[f32], pred: &[f32], goal: &[f32], h: usize, w: usize) -> RgbImage {
    let plane = h * w;
    let grey = |v: f32| {
        let g = (v.clamp(0.0, 1.0) * 255.0 + 0.5) as u8;
        Rgb([g, g, g])
    };
    let mut img = RgbImage::new(w as u32, 2 * h as u32);
    for p in 0..plane {
        let (i, j) = ((p / w) as u32, (p % w) as u32);
        img.put_pixel(j, i, grey(mask[p]));
        let err = (0..4).map(|c| (pred[c * plane + p] - goal[c * plane + p]).abs()).sum::<f32>() / 4.0;
        img.put_pixel(j, h as u32 + i, grey(4.0 * err));
    }
    img
}

/// What the depth tiles' colours mean (they are drawn from the normalised
/// channel: red at `near_m`, blue half-way to `far_m`).
pub fn depth_note(d: &DepthRange) -> String {
    format!("depth tiles: red {:.2} m to blue {:.2} m", d.near_m, d.near_m + 0.5 * (d.far_m - d.near_m))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn baselines_parse_and_refuse_bad_names() {
        assert_eq!("copy-initial".parse::<Baseline>(), Ok(Baseline::CopyInitial));
        assert_eq!("truth".parse::<Baseline>(), Ok(Baseline::Truth));
        assert_eq!("truth-blur:1.5".parse::<Baseline>(), Ok(Baseline::TruthBlur { sigma_px: 1.5 }));
        assert_eq!(Baseline::TruthBlur { sigma_px: 1.5 }.name(), "truth-blur:1.5");
        assert_eq!("truth-shift:2".parse::<Baseline>(), Ok(Baseline::TruthShift { mm: 2.0 }));
        let mean = |mm, n| Baseline::TruthMean(Spread { mm, n });
        assert_eq!("truth-mean:1.5".parse::<Baseline>(), Ok(mean(1.5, 4)));
        assert_eq!(mean(1.5, 4).name(), "truth-mean:1.5");
        assert_eq!("truth-mean:1:8".parse::<Baseline>(), Ok(mean(1.0, 8)));
        assert_eq!(mean(1.0, 8).name(), "truth-mean:1:8");
        for bad in ["blur", "truth-blur:", "truth-blur:x", "truth-blur:0", "truth-blur:-1", "truth-blur:50"] {
            let e = bad.parse::<Baseline>().expect_err(bad);
            assert!(e.contains("truth-blur") || e.contains("pixels"), "{bad}: {e}");
        }
        for bad in ["truth-shift:", "truth-shift:0", "truth-mean:-2", "truth-mean:200", "truth-shift:mm"] {
            let e = bad.parse::<Baseline>().expect_err(bad);
            assert!(e.contains("millimetres") && e.contains("truth-"), "{bad}: {e}");
        }
        for bad in ["truth-mean:1:3", "truth-mean:1:0", "truth-mean:1:66", "truth-mean:1:x"] {
            let e = bad.parse::<Baseline>().expect_err(bad);
            assert!(e.contains("even count"), "{bad}: {e}");
        }
    }

    #[test]
    fn the_blur_keeps_constants_and_spreads_a_point_keeping_its_mass() {
        let (h, w) = (9, 11);
        let flat = vec![0.25f32; 4 * h * w];
        assert!(gaussian_blur(&flat, h, w, 1.5).iter().all(|v| (v - 0.25).abs() < 1e-6));
        let mut point = vec![0.0f32; h * w];
        point[4 * w + 5] = 1.0;
        let b = gaussian_blur(&point, h, w, 1.0);
        let mass: f32 = b.iter().sum();
        assert!((mass - 1.0).abs() < 1e-4, "{mass}");
        assert!(b[4 * w + 5] < 0.2 && b[4 * w + 5] > b[4 * w + 6] && b[4 * w + 6] > b[4 * w + 7]);
        assert!((b[4 * w + 4] - b[4 * w + 6]).abs() < 1e-6 && (b[3 * w + 5] - b[5 * w + 5]).abs() < 1e-6);
    }

    #[test]
    fn distractors_move_the_contact_point_across_the_blade() {
        let m = Manipulation::from_array([0.01, -0.02, 0.05, 0.1, 0.0, 0.7, 0.01, 0.0]);
        let s = shifted(&m, 0.02);
        let (dx, dy) = (s.x - m.x, s.y - m.y);
        assert!(((dx * dx + dy * dy).sqrt() - 0.02).abs() < 1e-12);
        // The blade runs along (-sin yaw, cos yaw): the shift is normal to it.
        assert!((dx * -m.yaw.sin() + dy * m.yaw.cos()).abs() < 1e-12);
        assert_eq!((s.z, s.roll, s.pitch, s.yaw, s.a, s.b), (m.z, m.roll, m.pitch, m.yaw, m.a, m.b));
    }

    #[test]
    fn simulated_baselines_ask_for_their_shifts_and_average_what_was_made() {
        assert!(Baseline::Truth.shifts_m().is_empty());
        assert_eq!(Baseline::TruthShift { mm: 2.0 }.shifts_m(), vec![0.002]);
        let mean = |mm, n| Baseline::TruthMean(Spread { mm, n });
        assert_eq!(mean(2.0, 4).shifts_m(), vec![-0.002, -0.001, 0.001, 0.002]);
        assert_eq!(mean(3.0, 2).shifts_m(), vec![-0.003, 0.003]);
        let eight = mean(2.0, 8).shifts_m();
        assert_eq!(eight.len(), 8);
        assert!((eight[3] + 0.0005).abs() < 1e-15 && (eight[4] - 0.0005).abs() < 1e-15, "{eight:?}");
        assert_eq!("2:8".parse::<Spread>(), Ok(Spread { mm: 2.0, n: 8 }));
        assert_eq!(Spread { mm: 2.0, n: 8 }.name(), "2:8");
        let (pre, post) = (vec![0.0f32; 4], vec![1.0f32; 4]);
        let b = mean(2.0, 4);
        assert_eq!(b.predict(&pre, &post, &[], 1, 1), None);
        let made = [vec![0.2f32, 0.4, 0.6, 0.8], vec![0.4f32, 0.4, 0.2, 0.0]];
        let mean = b.predict(&pre, &post, &made, 1, 1).expect("made");
        for (m, want) in mean.iter().zip([0.3f32, 0.4, 0.4, 0.4]) {
            assert!((m - want).abs() < 1e-6, "{mean:?}");
        }
        assert_eq!(
            Baseline::TruthShift { mm: 1.0 }.predict(&pre, &post, &made[..1], 1, 1),
            Some(made[0].clone())
        );
        assert_eq!(Baseline::CopyInitial.predict(&pre, &post, &[], 1, 1), Some(pre.clone()));
    }

    #[test]
    fn tallies_divide_safely() {
        assert_eq!(Tally::default().accuracy(), 0.0);
        assert_eq!(Tally { judged: 4, correct: 3 }.accuracy(), 0.75);
    }
}
