//! Plans executed and scored (the paper's Table I): for each test sample,
//! plan the cut from its initial state to its post-state, execute the plan
//! in the simulator from the same initial state, and compare.
//!
//! - **Plan position error**: |planned - true| of x, y, z (metres) and yaw
//!   (radians), min / max / mean over the samples.
//! - **Executed-plan success** (DESIGN.md, "Metrics"): the executed plan's
//!   pieces have the goal's volume fractions to within 0.05 each (sorted,
//!   the same number of pieces), and its outcome image is closer (MSE) to
//!   the goal than the initial state is.

use super::pieces::{PieceCounter, fraction_distance};
use super::{EvalError, Tally, mse, replayed_state};
use crate::dataset::{
    Counterfactual, Dataset, GenerateConfig, SampleMeta, Split, goal_cuts, replay_branches, replay_checker,
    replay_sequence,
};
use crate::manipulation::{CutChecker, Manipulation, Ranges};
use crate::model::{MANIPULATION_DIM, Network, NetworkConfig};
use crate::planner::{self, Candidate, CemConfig, Fixed, IrpropConfig, Plan, PlanError};
use crate::render::{Lighting, RendererChoice, create_renderer, on_renderers, on_renderers_batched};
use burn::prelude::*;
use std::time::Instant;

/// Which planner.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, serde::Serialize)]
pub enum PlannerKind {
    /// Gradient descent through the model with iRprop-, batched restarts.
    #[default]
    Backprop,
    /// The cross-entropy method on the model, the same number of forward passes.
    Cem,
    /// The cross-entropy method with the simulator in the loop: each
    /// candidate is simulated and rendered, no model.
    SimCem,
    /// A baseline: one uniformly random cut (a feasible one when the
    /// feasibility check is on), no model and no search.
    Random,
    /// A ceiling, not a planner: the true cut with its contact point moved
    /// this many micrometres along the cut's normal in the board plane
    /// (`+` for even seeds, `-` for odd ones), to measure how executed
    /// success falls with the plane's error (`truth-shift:<mm>`).
    TruthShift(u32),
}

impl std::str::FromStr for PlannerKind {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, String> {
        match s {
            "backprop" => Ok(Self::Backprop),
            "cem" => Ok(Self::Cem),
            "sim-cem" => Ok(Self::SimCem),
            "random" => Ok(Self::Random),
            _ => match s.strip_prefix("truth-shift:").map(str::parse::<f64>) {
                Some(Ok(mm)) if mm.is_finite() && (0.0..=100.0).contains(&mm) => {
                    Ok(Self::TruthShift((mm * 1000.0).round() as u32))
                }
                Some(_) => Err(format!("{s:?}: give truth-shift:<mm> with 0 <= mm <= 100")),
                None => Err(format!(
                    "unknown planner {s:?}: use backprop, cem, sim-cem, random or truth-shift:<mm>"
                )),
            },
        }
    }
}

impl PlannerKind {
    /// Its name as the command line writes it.
    pub fn name(&self) -> &'static str {
        match self {
            Self::Backprop => "backprop",
            Self::Cem => "cem",
            Self::SimCem => "sim-cem",
            Self::Random => "random",
            Self::TruthShift(_) => "truth-shift",
        }
    }
}

/// How sim-cem compares a simulated outcome with the goal (flat
/// `[4, h, w]` states: RGB, then normalised depth).
#[derive(Clone, Copy, Debug, Default, PartialEq, serde::Serialize)]
pub enum SimLossKind {
    /// Mean squared error over every channel.
    #[default]
    Mse,
    /// The same after a Gaussian blur of this many pixels (sigma) of both
    /// states: a piece that lies a little off costs less than one missing.
    Blur(f32),
    /// Mean squared error of the depth channel alone.
    Depth,
    /// Mean squared error plus this weight times the L1 distance between
    /// the pieces' size fractions in the outcome and in the goal
    /// ([`super::pieces`]): what the cut decides, which the settle leaves.
    Pieces(f32),
}

impl std::str::FromStr for SimLossKind {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, String> {
        match s {
            "mse" => Ok(Self::Mse),
            "depth" => Ok(Self::Depth),
            _ => {
                let number = |prefix: &str, max: f32| {
                    s.strip_prefix(prefix)
                        .and_then(|v| v.parse::<f32>().ok())
                        .filter(|v| *v > 0.0 && *v <= max)
                };
                number("blur:", 16.0)
                    .map(Self::Blur)
                    .or_else(|| number("pieces:", 1.0).map(Self::Pieces))
                    .ok_or_else(|| {
                        format!(
                            "unknown sim loss {s:?}: use mse, depth, blur:<sigma px in (0, 16]> or \
                             pieces:<weight in (0, 1]>"
                        )
                    })
            }
        }
    }
}

impl SimLossKind {
    /// The state as this loss sees it.
    fn view<'a>(&self, s: &'a [f32], h: usize, w: usize) -> std::borrow::Cow<'a, [f32]> {
        match *self {
            Self::Mse | Self::Pieces(_) => s.into(),
            Self::Depth => s[3 * h * w..].into(),
            Self::Blur(sigma) => blur(s, h, w, sigma).into(),
        }
    }
}

/// A separable Gaussian blur of each channel of a flat `[c, h, w]` state
/// (kernel radius 3 sigma, edges clamped).
fn blur(s: &[f32], h: usize, w: usize, sigma: f32) -> Vec<f32> {
    let r = (3.0 * sigma).ceil() as isize;
    let k: Vec<f32> = (-r..=r).map(|i| (-(i * i) as f32 / (2.0 * sigma * sigma)).exp()).collect();
    let sum: f32 = k.iter().sum();
    let k: Vec<f32> = k.iter().map(|v| v / sum).collect();
    let clamp = |i: isize, n: usize| i.clamp(0, n as isize - 1) as usize;
    let mut tmp = vec![0.0f32; s.len()];
    let mut out = vec![0.0f32; s.len()];
    for (src, dst) in s.chunks(h * w).zip(tmp.chunks_mut(h * w)) {
        for y in 0..h {
            for x in 0..w {
                dst[y * w + x] =
                    (-r..=r).map(|d| k[(d + r) as usize] * src[y * w + clamp(x as isize + d, w)]).sum();
            }
        }
    }
    for (src, dst) in tmp.chunks(h * w).zip(out.chunks_mut(h * w)) {
        for y in 0..h {
            for x in 0..w {
                dst[y * w + x] =
                    (-r..=r).map(|d| k[(d + r) as usize] * src[clamp(y as isize + d, h) * w + x]).sum();
            }
        }
    }
    out
}

/// How to plan and evaluate.
#[derive(Clone, Debug)]
pub struct PlanOptions {
    /// Which planner.
    pub planner: PlannerKind,
    /// The gradient planner's settings.
    pub irprop: IrpropConfig,
    /// CEM on the model.
    pub cem: CemConfig,
    /// CEM with the simulator in the loop (each evaluation is a simulation,
    /// so its default budget is smaller: a broad first iteration of 240,
    /// then 7 of 24, 408 in all, shared among `jobs` threads).
    pub sim_cem: CemConfig,
    /// How sim-cem compares an outcome with the goal.
    pub sim_loss: SimLossKind,
    /// Parameters held at the sample's true values (indices in
    /// [`crate::manipulation::NAMES`] order), as the paper held some.
    pub fix_true: Vec<usize>,
    /// Seed of the starts and samples.
    pub seed: u64,
    /// Which split.
    pub split: Split,
    /// Plan only the first `limit` samples.
    pub limit: Option<usize>,
    /// Plan only the sample with this id (of any split).
    pub only_id: Option<u64>,
    /// Cuts that make the goal (1: the sample's own cut; k > 1: it and
    /// k - 1 more, planned and executed one at a time with state feedback).
    pub steps: usize,
    /// Renderer of the simulations.
    pub renderer: RendererChoice,
    /// Simulations run at once (threads, each with its own world and
    /// renderer): a population's candidates are shared among them. The
    /// outcomes do not depend on it.
    pub jobs: usize,
    /// Plan only cuts the knife can make on the pieces as they lie (the
    /// replayed state's meshes judge each candidate). Off, the planners
    /// search the whole box and infeasible plans fail when executed.
    pub check_feasibility: bool,
    /// sim-cem replays the initial state (and the plans already executed)
    /// for every candidate, as it did before worlds could be copied,
    /// instead of once per thread and population, branching each
    /// candidate from a copy ([`replay_branches`]). The plans are the
    /// same; only the time differs.
    pub replay_each: bool,
}

impl Default for PlanOptions {
    fn default() -> Self {
        Self {
            planner: PlannerKind::Backprop,
            irprop: IrpropConfig::default(),
            cem: CemConfig::default(),
            sim_cem: CemConfig {
                population: 24,
                first_population: Some(240),
                elites: 6,
                iterations: 8,
                ..CemConfig::default()
            },
            sim_loss: SimLossKind::Mse,
            fix_true: Vec::new(),
            seed: 0,
            split: Split::Test,
            limit: None,
            only_id: None,
            steps: 1,
            renderer: RendererChoice::Auto,
            jobs: std::thread::available_parallelism().map_or(1, |n| n.get()),
            check_feasibility: true,
            replay_each: false,
        }
    }
}

/// min / max / mean of a set of errors.
#[derive(Clone, Copy, Debug, Default, PartialEq, serde::Serialize)]
pub struct Stats {
    /// Smallest.
    pub min: f64,
    /// Largest.
    pub max: f64,
    /// Mean.
    pub mean: f64,
}

impl Stats {
    fn of(v: &[f64]) -> Self {
        if v.is_empty() {
            return Self::default();
        }
        Self {
            min: v.iter().copied().fold(f64::INFINITY, f64::min),
            max: v.iter().copied().fold(f64::NEG_INFINITY, f64::max),
            mean: v.iter().sum::<f64>() / v.len() as f64,
        }
    }
}

/// Table I: the position error per axis, metres.
#[derive(Clone, Copy, Debug, Default, PartialEq, serde::Serialize)]
pub struct PositionError {
    /// |Δx|.
    pub x: Stats,
    /// |Δy|.
    pub y: Stats,
    /// |Δz|.
    pub z: Stats,
}

/// Median and 95th percentile, seconds.
#[derive(Clone, Copy, Debug, Default, PartialEq, serde::Serialize)]
pub struct Seconds {
    /// Median.
    pub median: f64,
    /// 95th percentile.
    pub p95: f64,
}

/// One planned sample.
#[derive(Clone, Debug, PartialEq, serde::Serialize)]
pub struct PlannedSample {
    /// Sample id.
    pub id: u64,
    /// Random cuts before the recorded one.
    pub earlier_cuts: u32,
    /// The recorded cut (board coordinates, metres, radians).
    pub truth: [f64; MANIPULATION_DIM],
    /// The (first) plan, the same units.
    pub plan: [f64; MANIPULATION_DIM],
    /// Distance from the true cut's contact point to the (first) planned
    /// cut plane, metres: where along the blade the contact lies does not
    /// change a cut, so x and y alone overstate a turned plan's error.
    pub plane_offset_m: f64,
    /// Angle between the true and planned cut planes, radians (0..π/2).
    pub normal_angle_rad: f64,
    /// The planner's loss at the (last) plan.
    pub loss: f32,
    /// Wall time of planning and executing every step, seconds.
    pub seconds: f64,
    /// Loss evaluations made.
    pub evaluations: usize,
    /// Whether the executed plan succeeded (`None`: the plan could not be
    /// executed, the reason in `executed_note`).
    pub success: Option<bool>,
    /// MSE of the executed outcome to the goal, and of the initial state.
    pub mse_executed_initial: Option<(f64, f64)>,
    /// Why an execution failed or what it left.
    pub executed_note: String,
    /// The executed outcome as a state (not in the JSON report).
    #[serde(skip)]
    pub executed_state: Option<Vec<f32>>,
}

/// The report of `eval-plan`.
#[derive(Clone, Debug, Default, PartialEq, serde::Serialize)]
pub struct PlanEval {
    /// Planner name.
    pub planner: String,
    /// Cuts per goal.
    pub steps: usize,
    /// Samples planned.
    pub samples: usize,
    /// Samples whose goal of `steps` cuts could not be made (not judged).
    pub goals_not_made: usize,
    /// Table I, metres.
    pub position_error_m: PositionError,
    /// |Δyaw|, radians.
    pub yaw_error_rad: Stats,
    /// Distance from the true contact point to the planned plane, metres.
    pub plane_offset_m: Stats,
    /// Angle between the true and planned cut planes, radians.
    pub normal_angle_rad: Stats,
    /// Executed-plan success over all samples (a plan that cannot be
    /// executed counts as a failure).
    pub executed_success: Tally,
    /// The same for single cuts only.
    pub executed_success_single: Tally,
    /// And for sequential ones.
    pub executed_success_sequential: Tally,
    /// Plans that could not be executed (infeasible or missing every piece).
    pub not_executable: usize,
    /// Planning steps where no candidate passed the feasibility check (the
    /// lowest-loss infeasible one was executed, and failed).
    pub no_feasible_plan: usize,
    /// Candidates the feasibility check refused, all plans together.
    pub infeasible_candidates: usize,
    /// Time per plan.
    pub plan_seconds: Seconds,
    /// Every sample.
    pub per_sample: Vec<PlannedSample>,
}

/// Whether two sets of piece volumes have the same fractions to within `tol`.
pub fn volume_fractions_match(a: &[f64], b: &[f64], tol: f64) -> bool {
    let frac = |v: &[f64]| {
        let total: f64 = v.iter().sum();
        let mut f: Vec<f64> = v.iter().map(|x| x / total.max(f64::MIN_POSITIVE)).collect();
        f.sort_by(f64::total_cmp);
        f
    };
    let (fa, fb) = (frac(a), frac(b));
    fa.len() == fb.len() && fa.iter().zip(&fb).all(|(x, y)| (x - y).abs() <= tol)
}

/// What a simulated cut left: its outcome state and piece volumes, or
/// `None` when the cut cannot be made.
pub type Outcome = Option<(Vec<f32>, Vec<f64>)>;

/// The simulator as a loss: each candidate (normalised by the data set's
/// ranges) is simulated from the sample's initial state, after the cuts of
/// `prefix` (the plans already executed), and its outcome compared with
/// `goal` (MSE at the model's resolution). A cut that misses leaves the
/// state as it was; one that cannot be made scores infinity.
pub struct SimLoss<'a> {
    /// The data set's generation config.
    pub cfg: &'a GenerateConfig,
    /// The sample.
    pub meta: &'a SampleMeta,
    /// Its initial state.
    pub initial: &'a [f32],
    /// The goal state.
    pub goal: Vec<f32>,
    /// Cuts made before the candidate, in order.
    pub prefix: Vec<Manipulation>,
    /// Model resolution.
    pub size: [usize; 2],
    /// Depth normalisation.
    pub depth: crate::model::DepthRange,
    /// The renderer, reused.
    pub renderer: Option<Box<dyn crate::render::Renderer>>,
    /// One more renderer for each further thread that simulates candidates
    /// at once (empty: one at a time).
    pub helpers: Vec<Option<Box<dyn crate::render::Renderer>>>,
    /// How an outcome is compared with the goal.
    pub loss: SimLossKind,
    /// Replay the initial state for every candidate
    /// ([`PlanOptions::replay_each`]).
    pub replay_each: bool,
}

impl SimLoss<'_> {
    /// What `cuts` made one after the other from the initial state leave.
    pub fn sequence(&mut self, cuts: &[Manipulation]) -> Result<Outcome, String> {
        let (replayed, _, renderer, _) = self.parts();
        replayed.sequence(cuts, renderer)
    }

    /// The shared inputs of the simulations, the cuts already made, the
    /// renderer and the helpers' renderers, borrowed apart.
    #[allow(clippy::type_complexity)]
    fn parts(
        &mut self,
    ) -> (
        Replayed<'_>,
        &[Manipulation],
        &mut Option<Box<dyn crate::render::Renderer>>,
        &mut Vec<Option<Box<dyn crate::render::Renderer>>>,
    ) {
        let replayed = Replayed {
            cfg: self.cfg,
            meta: self.meta,
            initial: self.initial,
            size: self.size,
            depth: &self.depth,
        };
        (replayed, &self.prefix, &mut self.renderer, &mut self.helpers)
    }

    /// The outcome of each cut made after `prefix`, simulated on as many
    /// threads as there are renderers (the candidates dealt out in turn;
    /// each outcome is the same whichever thread made it).
    pub fn outcomes(&mut self, cuts: &[Manipulation]) -> Result<Vec<Outcome>, String> {
        let replay_each = self.replay_each;
        let (replayed, prefix, renderer, helpers) = self.parts();
        let renderers = std::iter::once(renderer).chain(helpers.iter_mut()).collect();
        let slots = if replay_each {
            // Every candidate replayed from scratch (the old way).
            let sequences: Vec<Vec<Manipulation>> =
                cuts.iter().map(|m| prefix.iter().chain(std::iter::once(m)).copied().collect()).collect();
            on_renderers(&sequences, renderers, |all, renderer| replayed.sequence(all, renderer))
        } else {
            // Each thread replays the initial state and the prefix once,
            // then branches from a copy of it into its candidates.
            on_renderers_batched(cuts, renderers, |mine, renderer| {
                match replayed.branches(prefix, mine, renderer) {
                    Ok(each) => each.into_iter().map(Ok).collect(),
                    Err(e) => mine.iter().map(|_| Err(e.clone())).collect(),
                }
            })
        };
        slots
            .into_iter()
            .map(|s| s.unwrap_or_else(|| Err("a simulation thread panicked".to_string())))
            .collect()
    }

    /// Each candidate's loss.
    pub fn losses(&mut self, c: &[Candidate]) -> Result<Vec<f32>, String> {
        let ranges = self.cfg.world.manipulation_ranges;
        let cuts: Vec<Manipulation> = c.iter().map(|m| to_raw(&ranges, m)).collect();
        let outcomes = self.outcomes(&cuts)?;
        let [h, w] = self.size;
        let goal = self.loss.view(&self.goal, h, w);
        let pieces = match self.loss {
            SimLossKind::Pieces(weight) => {
                let counter = self.piece_counter();
                let goal_pieces = counter.fractions(&self.goal);
                Some((f64::from(weight), counter, goal_pieces))
            }
            _ => None,
        };
        Ok(outcomes
            .iter()
            .map(|o| {
                o.as_ref().map_or(f32::INFINITY, |(s, _)| {
                    let sizes = pieces.as_ref().map_or(0.0, |(weight, counter, goal_pieces)| {
                        weight * fraction_distance(&counter.fractions(s), goal_pieces)
                    });
                    (mse(&self.loss.view(s, h, w), &goal) + sizes) as f32
                })
            })
            .collect())
    }

    /// Finds the pieces in states at this loss's size, seen by the data
    /// set's camera.
    fn piece_counter(&self) -> PieceCounter {
        let [h, w] = self.size;
        let world = &self.cfg.world;
        let camera = crate::render::CameraModel::from_spec(&world.camera, &world.kitchen)
            .with_resolution(h as u32, w as u32);
        PieceCounter::new(&camera, &world.kitchen, &self.depth)
    }
}

/// What a plan's simulations share: the data set's config, the sample,
/// its initial state, and the size and depth range outcomes are made at.
#[derive(Clone, Copy)]
struct Replayed<'a> {
    cfg: &'a GenerateConfig,
    meta: &'a SampleMeta,
    initial: &'a [f32],
    size: [usize; 2],
    depth: &'a crate::model::DepthRange,
}

impl Replayed<'_> {
    /// What `cuts` made one after the other from the initial state leave
    /// (see [`SimLoss::sequence`]).
    fn sequence(
        &self,
        cuts: &[Manipulation],
        renderer: &mut Option<Box<dyn crate::render::Renderer>>,
    ) -> Result<Outcome, String> {
        let c = replay_sequence(self.cfg, self.meta, cuts, renderer).map_err(|e| e.to_string())?;
        self.outcome(c)
    }

    /// What each of `cuts`, made after `prefix`, leaves (see
    /// [`SimLoss::outcomes`]); the state and prefix are replayed once
    /// ([`replay_branches`]).
    fn branches(
        &self,
        prefix: &[Manipulation],
        cuts: &[Manipulation],
        renderer: &mut Option<Box<dyn crate::render::Renderer>>,
    ) -> Result<Vec<Outcome>, String> {
        replay_branches(self.cfg, self.meta, prefix, cuts, renderer)
            .map_err(|e| e.to_string())?
            .into_iter()
            .map(|c| self.outcome(c))
            .collect()
    }

    /// A counterfactual as a planning outcome: a state at `size`.
    fn outcome(&self, c: Counterfactual) -> Result<Outcome, String> {
        let [h, w] = self.size;
        Ok(match c {
            Counterfactual::Outcome(f, v) => {
                Some((replayed_state(&f, h, w, self.depth).map_err(|e| e.to_string())?, v))
            }
            Counterfactual::Missed => Some((self.initial.to_vec(), self.meta.volumes_before.clone())),
            Counterfactual::Infeasible(..) => None,
        })
    }
}

/// A simulator as a planning loss: each normalised candidate's loss, or why
/// the simulation failed.
pub type SimLossFn<'a> = dyn FnMut(&[Candidate]) -> Result<Vec<f32>, String> + 'a;

/// A normalised candidate in raw units.
pub fn to_raw(ranges: &Ranges, c: &Candidate) -> Manipulation {
    ranges.denormalize(c.map(f64::from))
}

fn state_tensor(v: &[f32], h: usize, w: usize, device: &Device) -> Tensor<4> {
    Tensor::from_data(TensorData::new(v.to_vec(), [1, crate::model::STATE_CHANNELS, h, w]), device)
}

/// The model's prediction from one flat state `s0` (`[4, h, w]`) under one
/// normalised manipulation, as a flat state (no gradients are kept).
pub fn predict_one(
    model: &Network,
    s0: &[f32],
    m: &Candidate,
    size: [usize; 2],
    device: &Device,
) -> Result<Vec<f32>, EvalError> {
    let [h, w] = size;
    let inner = device.clone().inner();
    let mt = Tensor::<2>::from_data(TensorData::new(m.to_vec(), [1, MANIPULATION_DIM]), &inner);
    model.valid().predict(state_tensor(s0, h, w, &inner), mt).into_data().try_to_vec::<f32>().map_err(|e| {
        crate::model::ModelError::Tensor { what: "prediction", message: format!("{e:?}") }.into()
    })
}

/// What one cut is planned for: from state `current` towards `goal` (flat
/// states at the network's `size`), `fixed_at` holding the values of
/// `opts.fix_true`'s parameters, and with a `checker` (the pieces as they
/// lie) only cuts the knife can make as plans.
#[derive(Clone, Copy)]
pub struct PlanProblem<'a> {
    /// The state now.
    pub current: &'a [f32],
    /// The goal state.
    pub goal: &'a [f32],
    /// The states' rows and columns.
    pub size: [usize; 2],
    /// The pieces as they lie, to judge candidates (none: all are feasible).
    pub checker: Option<&'a CutChecker>,
    /// Values of the fixed parameters, normalised.
    pub fixed_at: &'a Candidate,
}

/// Plans one cut for `problem` with `opts.planner` (through `model`, or
/// `sim` for sim-cem): the plan, normalised ([`Plan::feasible`] says
/// whether a feasible one was found).
pub fn plan_cut(
    model: Option<&Network>,
    problem: &PlanProblem<'_>,
    sim: Option<&mut SimLossFn<'_>>,
    opts: &PlanOptions,
    seed: u64,
    device: &Device,
) -> Result<Plan, EvalError> {
    let PlanProblem { current, goal, size, checker, fixed_at } = *problem;
    let mut fixed: Fixed = [None; MANIPULATION_DIM];
    for &i in &opts.fix_true {
        if i < MANIPULATION_DIM {
            fixed[i] = Some(fixed_at[i]);
        }
    }
    let plan_err = |e: PlanError| EvalError::Config(e.to_string());
    let mut feasible = |c: &Candidate| match checker {
        Some(k) => k.feasible(&to_raw(&k.ranges, c)),
        None => true,
    };
    if opts.planner == PlannerKind::Random {
        // Up to 1,000 draws for a feasible one; the last is kept otherwise.
        let draws = planner::random_starts(1000, &fixed, seed);
        let found = draws.iter().position(&mut feasible);
        let m = draws[found.unwrap_or(draws.len() - 1)];
        return Ok(Plan {
            m,
            loss: f32::NAN,
            feasible: found.is_some(),
            infeasible: found.unwrap_or(draws.len()),
            evaluations: 0,
            traces: Vec::new(),
        });
    }
    if let PlannerKind::TruthShift(um) = opts.planner {
        // `fixed_at` holds the true cut's values whatever `fix_true` says.
        let ranges = checker
            .map(|k| k.ranges)
            .ok_or_else(|| EvalError::Config("truth-shift needs the feasibility check on".into()))?;
        let d = f64::from(um) * 1e-6 * if seed.is_multiple_of(2) { 1.0 } else { -1.0 };
        let m =
            ranges.normalize(&crate::manipulation::shifted(&to_raw(&ranges, fixed_at), d)).map(|v| v as f32);
        return Ok(Plan {
            m,
            loss: f32::NAN,
            feasible: feasible(&m),
            infeasible: 0,
            evaluations: 0,
            traces: Vec::new(),
        });
    }
    if opts.planner == PlannerKind::SimCem {
        let sim = sim.ok_or_else(|| EvalError::Config("sim-cem needs a simulator".into()))?;
        let mut f = |c: &[Candidate]| sim(c).map_err(|message| PlanError::Config { field: "sim", message });
        return planner::cem_feasible(&mut f, &mut feasible, &fixed, &opts.sim_cem, seed).map_err(plan_err);
    }
    let model =
        model.ok_or_else(|| EvalError::Config(format!("--planner {} needs --model", opts.planner.name())))?;
    let [h, w] = size;
    let (s0, s1) = (state_tensor(current, h, w, device), state_tensor(goal, h, w, device));
    match opts.planner {
        PlannerKind::Backprop => {
            // One row, repeated for the restarts still running.
            let prepared = model.prepare(s0).detach();
            let starts = planner::random_starts(opts.irprop.restarts, &fixed, seed);
            let mut f = planner::model_gradient(model, &prepared, &s1, device);
            planner::irprop_minus_feasible(&mut f, &mut feasible, starts, &fixed, &opts.irprop)
                .map_err(plan_err)
        }
        PlannerKind::Cem | PlannerKind::SimCem | PlannerKind::Random | PlannerKind::TruthShift(_) => {
            let inner = device.clone().inner();
            let valid = model.valid();
            let prepared = valid.prepare(s0.inner());
            let goal = s1.inner();
            let mut f = planner::model_loss(&valid, &prepared, &goal, &inner);
            planner::cem_feasible(&mut f, &mut feasible, &fixed, &opts.cem, seed).map_err(plan_err)
        }
    }
}

/// Plans every sample of the split (up to `opts.limit`), executes each plan
/// in the simulator and scores it. With `opts.steps = k > 1` the goal is
/// the sample's recorded cut followed by `k - 1` more drawn cuts: plan one
/// cut, execute it, plan again from the new state toward the same goal, `k`
/// times, and judge the final state. `device` must be an autodiff device
/// for the gradient planner. `on_sample(done, total)` reports progress.
pub fn eval_plan(
    model: Option<&Network>,
    config: &NetworkConfig,
    data: &Dataset,
    opts: &PlanOptions,
    device: &Device,
    on_sample: &mut dyn FnMut(usize, usize),
) -> Result<PlanEval, EvalError> {
    let [h, w] = config.image_size();
    let depth = config.depth();
    let split = if opts.only_id.is_some() { None } else { Some(opts.split) };
    let (gen_cfg, pairs, samples) = super::replay_set(data, config, split, opts.limit, opts.only_id)?;
    if pairs.is_empty() {
        return Err(match opts.only_id {
            Some(id) => EvalError::Config(format!("the data set has no sample with id {id}")),
            None => EvalError::Empty(format!("{:?}", opts.split).to_lowercase()),
        });
    }
    if opts.steps == 0 {
        return Err(EvalError::Config("steps must be at least 1".into()));
    }
    let mut renderer = Some(create_renderer(opts.renderer, Lighting::default())?);
    // Further threads' renderers: only sim-cem simulates candidates at once.
    let threads = if opts.planner == PlannerKind::SimCem { opts.jobs.max(1) } else { 1 };
    let mut helpers = (1..threads)
        .map(|_| create_renderer(opts.renderer, Lighting::default()).map(Some))
        .collect::<Result<Vec<_>, _>>()?;
    let mut report = PlanEval {
        planner: opts.planner.name().into(),
        steps: opts.steps,
        samples: pairs.len(),
        ..Default::default()
    };
    let ranges = gen_cfg.world.manipulation_ranges;
    for (k, s) in samples.iter().enumerate() {
        let truth = Manipulation::from_array(s.meta.cut.unwrap_or(s.manipulation.map(f64::from)));
        let seed = crate::dataset::splitmix(opts.seed ^ s.meta.id);
        let replay_err = |message| EvalError::Replay { id: s.meta.id, message };
        let goal_cuts = if opts.steps == 1 {
            vec![truth]
        } else {
            match goal_cuts(&gen_cfg, &s.meta, truth, opts.steps, seed, &mut renderer) {
                Ok(c) => c,
                Err(why) => {
                    report.goals_not_made += 1;
                    tracing::debug!(id = s.meta.id, %why, "no goal of {} cuts", opts.steps);
                    continue;
                }
            }
        };
        let mut sim = SimLoss {
            cfg: &gen_cfg,
            meta: &s.meta,
            initial: pairs.pre_state(k),
            goal: Vec::new(),
            prefix: Vec::new(),
            size: [h, w],
            depth: depth.clone(),
            renderer: renderer.take(),
            helpers: std::mem::take(&mut helpers),
            loss: opts.sim_loss,
            replay_each: opts.replay_each,
        };
        let goal = sim.sequence(&goal_cuts).map_err(replay_err);
        let (goal, goal_volumes) = match goal {
            Ok(Some(g)) => g,
            Ok(None) => {
                renderer = sim.renderer.take();
                helpers = std::mem::take(&mut sim.helpers);
                report.goals_not_made += 1;
                continue;
            }
            Err(e) => return Err(e),
        };
        sim.goal = goal.clone();
        let t = Instant::now();
        let (mut current, mut volumes) = (pairs.pre_state(k).to_vec(), s.meta.volumes_before.clone());
        let (mut first, mut loss, mut evaluations, mut executable) = (None, 0.0, 0, true);
        for (step, goal_cut) in goal_cuts.iter().enumerate() {
            let fixed_at: Candidate = ranges.normalize(goal_cut).map(|v| v as f32);
            let checker = if opts.check_feasibility {
                Some(
                    replay_checker(&gen_cfg, &s.meta, &sim.prefix, &mut sim.renderer)
                        .map_err(|source| EvalError::Draw { id: s.meta.id, source })?,
                )
            } else {
                None
            };
            let mut sim_loss = |c: &[Candidate]| sim.losses(c);
            let problem = PlanProblem {
                current: &current,
                goal: &goal,
                size: [h, w],
                checker: checker.as_ref(),
                fixed_at: &fixed_at,
            };
            let plan = plan_cut(model, &problem, Some(&mut sim_loss), opts, seed ^ step as u64, device);
            let plan = plan?;
            report.infeasible_candidates += plan.infeasible;
            report.no_feasible_plan += usize::from(!plan.feasible);
            let planned = to_raw(&ranges, &plan.m);
            first.get_or_insert(planned);
            (loss, evaluations) = (plan.loss, evaluations + plan.evaluations);
            let mut executed = sim.prefix.clone();
            executed.push(planned);
            match sim.sequence(&executed) {
                Ok(Some((state, v))) => (current, volumes) = (state, v),
                Ok(None) => {
                    executable = false;
                    break;
                }
                Err(e) => return Err(replay_err(e)),
            }
            sim.prefix = executed;
        }
        let seconds = t.elapsed().as_secs_f64();
        renderer = sim.renderer.take();
        helpers = std::mem::take(&mut sim.helpers);
        let planned = first.unwrap_or_default();
        let mut row = PlannedSample {
            id: s.meta.id,
            earlier_cuts: s.meta.earlier_cuts,
            truth: truth.to_array(),
            plan: planned.to_array(),
            plane_offset_m: planned.plane_error(&truth).0,
            normal_angle_rad: planned.plane_error(&truth).1,
            loss,
            seconds,
            evaluations,
            success: Some(false),
            mse_executed_initial: None,
            executed_note: String::new(),
            executed_state: None,
        };
        if executable {
            let (e, i) = (mse(&current, &goal), mse(pairs.pre_state(k), &goal));
            let volumes_ok = volume_fractions_match(&volumes, &goal_volumes, 0.05);
            row.success = Some(volumes_ok && e < i);
            row.mse_executed_initial = Some((e, i));
            row.executed_note =
                format!("{} pieces{}", volumes.len(), if volumes_ok { "" } else { ", volumes differ" });
            row.executed_state = Some(current);
        } else {
            report.not_executable += 1;
            row.executed_note = "a plan could not be executed".into();
        }
        let ok = row.success == Some(true);
        for t in [
            Some(&mut report.executed_success),
            (s.meta.earlier_cuts == 0).then_some(&mut report.executed_success_single),
            (s.meta.earlier_cuts > 0).then_some(&mut report.executed_success_sequential),
        ]
        .into_iter()
        .flatten()
        {
            t.judged += 1;
            t.correct += usize::from(ok);
        }
        report.per_sample.push(row);
        on_sample(k + 1, samples.len());
    }
    let err = |i: usize| report.per_sample.iter().map(|r| (r.plan[i] - r.truth[i]).abs()).collect::<Vec<_>>();
    report.position_error_m =
        PositionError { x: Stats::of(&err(0)), y: Stats::of(&err(1)), z: Stats::of(&err(2)) };
    report.yaw_error_rad = Stats::of(&err(5));
    let of = |f: fn(&PlannedSample) -> f64| Stats::of(&report.per_sample.iter().map(f).collect::<Vec<_>>());
    report.plane_offset_m = of(|r| r.plane_offset_m);
    report.normal_angle_rad = of(|r| r.normal_angle_rad);
    let mut secs: Vec<f64> = report.per_sample.iter().map(|r| r.seconds).collect();
    secs.sort_by(f64::total_cmp);
    let pick = |q: f64| secs.get(((secs.len() as f64 - 1.0) * q).round() as usize).copied().unwrap_or(0.0);
    report.plan_seconds = Seconds { median: pick(0.5), p95: pick(0.95) };
    Ok(report)
}
