//! Planning one cut: the planners' options, the memory and time budgets
//! that bound them, and the [`Planner`] trait with [`CutPlanner`], which the
//! command line's `plan` and `eval-plan` and a scene's `PlanCut` step all
//! call. The search algorithms themselves are in [`super::planner`]; the
//! planner kinds in [`crate::core::planner_kind`].

use super::planner::{self, Candidate, CemConfig, Fixed, IrpropConfig, Plan, PlanError, SimError};
use crate::core::exit::ExitKind;
use crate::core::manipulation::{CutChecker, Manipulation, Ranges};
use crate::core::planner_kind::PlannerKind;
use crate::engine::dataset::{GenerateConfig, Split};
use crate::engine::render::RendererChoice;
use crate::learn::model::{MANIPULATION_DIM, ModelError, Network, NetworkConfig};
use burn::prelude::*;

/// Why a cut could not be planned.
#[derive(Debug, thiserror::Error)]
pub enum SolveError {
    /// The process was asked to stop (SIGINT or SIGTERM).
    #[error("interrupted")]
    Interrupted,
    /// The planner's settings or inputs do not fit together.
    #[error("{0}")]
    Config(String),
    /// The planner failed (its settings, its loss).
    #[error("{0}")]
    Plan(PlanError),
    /// The model failed.
    #[error(transparent)]
    Model(#[from] ModelError),
}

impl SolveError {
    /// The exit code of a command that this error stops ([`ExitKind`]).
    pub fn exit_kind(&self) -> ExitKind {
        match self {
            Self::Interrupted => ExitKind::Interrupted,
            Self::Config(_) => ExitKind::BadInput,
            Self::Plan(e) => e.exit_kind(),
            Self::Model(e) => e.exit_kind(),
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
    /// (`lab::eval::pieces`): what the cut decides, which the settle leaves.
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
    pub fn view<'a>(&self, s: &'a [f32], h: usize, w: usize) -> std::borrow::Cow<'a, [f32]> {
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
    /// [`crate::core::manipulation::NAMES`] order), as the paper held some.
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
    /// candidate from a copy ([`crate::lab::generate::replay_branches`]). The plans are the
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

/// Most memory the candidates of one population (or one batch of
/// restarts) may hold at once, bytes: the 2 GB a data-set shard may take
/// while it is assembled (`dataset::config`), the engine's one memory budget.
pub const MAX_PLAN_BYTES: f64 = 2e9;

/// Most physics steps one `plan` or `eval-plan` may ask for, all its
/// simulations together (counted by [`PlanOptions::budget`]). A scene run
/// may take 2,000,000 steps ([`crate::core::scene::MAX_RUN_STEPS`], "well under an
/// hour at 10–60 µs a step"); this is 5,000 such runs, about 28 hours of one
/// core at the fastest 10 µs a step. A whole 2,000-sample test split of
/// `configs/generate/cuts_64x128.ron` planned by the default sim-cem (410 simulations
/// a plan, each counted at its upper bound of about 6,600 steps:
/// [`steps_per_simulation`]) is 5.4e9; more than this is a mistake (a
/// population in the millions), refused before anything runs.
pub const MAX_PLAN_PHYSICS_STEPS: f64 = 1e10;

/// Most forward passes of the model (one candidate's prediction, with its
/// gradient for backprop) one `plan` or `eval-plan` may ask for. Measured at
/// 64x128 with the compositing network (README, `cargo bench --bench
/// plan`), 1,000 forward passes take about 24 s, so this is about 67 hours;
/// a whole 2,000-sample test split at backprop's default 1,000 per plan is
/// 2e6.
pub const MAX_PLAN_FORWARD_PASSES: f64 = 1e7;

/// What a run of plans may cost at most, counted before it starts
/// ([`PlanOptions::budget`]).
#[derive(Clone, Copy, Debug, Default, PartialEq, serde::Serialize)]
pub struct PlanBudget {
    /// Simulations: sim-cem's candidates, and the goal and the execution of
    /// every plan.
    pub simulations: f64,
    /// Physics steps of those simulations, an upper bound (each counted as
    /// a whole replay of its sample, as `--replay-each` makes it).
    pub physics_steps: f64,
    /// Forward passes of the model.
    pub forward_passes: f64,
}

impl PlanBudget {
    /// Whether it fits [`MAX_PLAN_PHYSICS_STEPS`] and [`MAX_PLAN_FORWARD_PASSES`].
    pub fn fits(&self) -> bool {
        self.physics_steps <= MAX_PLAN_PHYSICS_STEPS && self.forward_passes <= MAX_PLAN_FORWARD_PASSES
    }
}

impl PlanOptions {
    /// The CEM settings the planner uses (sim-cem's or the model's).
    pub fn cem_config(&self) -> &CemConfig {
        if self.planner == PlannerKind::SimCem { &self.sim_cem } else { &self.cem }
    }

    /// Candidates one plan scores at most: CEM's first population and
    /// `iterations - 1` more populations, times its restarts; backprop's
    /// restarts times its iterations; none for random and truth-shift.
    pub fn candidates_per_plan(&self) -> f64 {
        match self.planner {
            PlannerKind::Backprop => self.irprop.restarts as f64 * self.irprop.max_iterations as f64,
            PlannerKind::Cem | PlannerKind::SimCem => {
                let c = self.cem_config();
                let first = c.first_population.unwrap_or(c.population) as f64;
                let rest = c.population as f64 * c.iterations.saturating_sub(1) as f64;
                (first + rest) * c.restarts as f64
            }
            PlannerKind::Random | PlannerKind::TruthShift(_) => 0.0,
        }
    }

    /// The most candidates held at once: the largest population, or
    /// backprop's batch of restarts.
    pub fn largest_batch(&self) -> usize {
        match self.planner {
            PlannerKind::Backprop => self.irprop.restarts,
            PlannerKind::Cem | PlannerKind::SimCem => {
                let c = self.cem_config();
                c.population.max(c.first_population.unwrap_or(0))
            }
            PlannerKind::Random | PlannerKind::TruthShift(_) => 1,
        }
    }

    /// What `plans` plans (samples times `steps`) cost at most, each
    /// simulation taking at most `steps_per_simulation` physics steps
    /// ([`steps_per_simulation`]).
    pub fn budget(&self, plans: f64, steps_per_simulation: f64) -> PlanBudget {
        let candidates = self.candidates_per_plan() * plans;
        // Every plan also simulates its goal and its execution.
        let (simulated, forward) = match self.planner {
            PlannerKind::SimCem => (candidates, 0.0),
            PlannerKind::Backprop | PlannerKind::Cem => (0.0, candidates),
            PlannerKind::Random | PlannerKind::TruthShift(_) => (0.0, 0.0),
        };
        let simulations = simulated + 2.0 * plans;
        PlanBudget { simulations, physics_steps: simulations * steps_per_simulation, forward_passes: forward }
    }
}

/// A setting of the planning that a budget names, so that the command line
/// can name its flag.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum PlanSetting {
    /// CEM's population ([`CemConfig::population`]).
    Population,
    /// CEM's first population ([`CemConfig::first_population`]).
    FirstPopulation,
    /// CEM's iterations ([`CemConfig::iterations`]).
    CemIterations,
    /// CEM's independent searches ([`CemConfig::restarts`]).
    CemRestarts,
    /// Backprop's restarts ([`IrpropConfig::restarts`]).
    Restarts,
    /// Backprop's iterations ([`IrpropConfig::max_iterations`]).
    Iterations,
    /// The samples planned ([`PlanOptions::limit`]).
    Samples,
    /// Cuts per goal ([`PlanOptions::steps`]).
    Steps,
}

impl PlanSetting {
    /// Its value in `opts` (`samples` planned).
    pub fn get(&self, opts: &PlanOptions, samples: usize) -> usize {
        let c = opts.cem_config();
        match self {
            Self::Population => c.population,
            Self::FirstPopulation => c.first_population.unwrap_or(c.population),
            Self::CemIterations => c.iterations,
            Self::CemRestarts => c.restarts,
            Self::Restarts => opts.irprop.restarts,
            Self::Iterations => opts.irprop.max_iterations,
            Self::Samples => samples,
            Self::Steps => opts.steps,
        }
    }

    /// `opts` and `samples` with this setting at `v`.
    fn set(&self, opts: &PlanOptions, samples: usize, v: usize) -> (PlanOptions, usize) {
        let mut o = opts.clone();
        let c = if o.planner == PlannerKind::SimCem { &mut o.sim_cem } else { &mut o.cem };
        match self {
            Self::Population => c.population = v,
            Self::FirstPopulation => c.first_population = Some(v),
            Self::CemIterations => c.iterations = v,
            Self::CemRestarts => c.restarts = v,
            Self::Restarts => o.irprop.restarts = v,
            Self::Iterations => o.irprop.max_iterations = v,
            Self::Samples => return (o, v),
            Self::Steps => o.steps = v,
        }
        (o, samples)
    }

    /// Its name among the options.
    pub fn field(&self) -> &'static str {
        match self {
            Self::Population => "population",
            Self::FirstPopulation => "first_population",
            Self::CemIterations => "iterations",
            Self::CemRestarts => "restarts",
            Self::Restarts => "irprop.restarts",
            Self::Iterations => "irprop.max_iterations",
            Self::Samples => "limit",
            Self::Steps => "steps",
        }
    }
}

/// A run of plans over a budget ([`check_budget`]): what it would cost and
/// the settings that would lower it, the one that counts most first.
#[derive(Clone, Debug, PartialEq)]
pub struct BudgetError {
    /// What it would cost, against which limit.
    pub what: String,
    /// What to lower, with its value, the largest factor first.
    pub lower: Vec<(PlanSetting, usize)>,
    /// The largest value of the first of `lower` that fits, the others as
    /// they are (0: none does).
    pub at_most: usize,
}

impl BudgetError {
    /// The exit code of a command that this error stops ([`ExitKind`]).
    pub fn exit_kind(&self) -> ExitKind {
        // Settings that ask for more than the budget.
        ExitKind::BadInput
    }
}

impl std::fmt::Display for BudgetError {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(&self.render(|s| s.field().to_string()))
    }
}

impl std::error::Error for BudgetError {}

impl BudgetError {
    /// The message, each setting named by `name` (the command line names
    /// its flags).
    pub fn render(&self, name: impl Fn(PlanSetting) -> String) -> String {
        let mut parts = Vec::new();
        for (k, (setting, v)) in self.lower.iter().enumerate() {
            if k == 0 && self.at_most > 0 {
                parts.push(format!(
                    "{} {v} (to at most {} with the others as they are)",
                    name(*setting),
                    self.at_most
                ));
            } else {
                parts.push(format!("{} {v}", name(*setting)));
            }
        }
        if parts.is_empty() {
            self.what.clone()
        } else {
            format!("{}: lower {}", self.what, parts.join(", or "))
        }
    }
}

/// The largest value of `setting` (up to its value in `opts`) with which
/// planning `samples` samples fits the budget ([`check_budget`]), the
/// other settings as they are; 0 when none does.
pub fn largest_fitting(
    opts: &PlanOptions,
    samples: usize,
    steps_per_simulation: f64,
    config: &NetworkConfig,
    frame: [usize; 2],
    setting: PlanSetting,
) -> usize {
    let fits = |v: usize| {
        let (o, n) = setting.set(opts, samples, v);
        check_budget_once(&o, n, steps_per_simulation, config, frame).is_ok()
    };
    let (mut lo, mut hi) = (0usize, setting.get(opts, samples));
    if fits(hi) {
        return hi;
    }
    // fits(lo) or lo == 0; !fits(hi).
    while hi - lo > 1 {
        let mid = lo + (hi - lo) / 2;
        if fits(mid) { lo = mid } else { hi = mid }
    }
    lo
}

/// Checks that planning `samples` samples as `opts` says fits
/// [`MAX_PLAN_PHYSICS_STEPS`] and [`MAX_PLAN_FORWARD_PASSES`] (each
/// simulation taking at most `steps_per_simulation` physics steps), and
/// that the largest population fits [`MAX_PLAN_BYTES`] ([`candidate_bytes`],
/// the data rendered at `frame`).
pub fn check_budget(
    opts: &PlanOptions,
    samples: usize,
    steps_per_simulation: f64,
    config: &NetworkConfig,
    frame: [usize; 2],
) -> Result<(), BudgetError> {
    check_budget_once(opts, samples, steps_per_simulation, config, frame).map_err(|mut e| {
        if let Some((setting, _)) = e.lower.first() {
            e.at_most = largest_fitting(opts, samples, steps_per_simulation, config, frame, *setting);
        }
        e
    })
}

/// [`check_budget`] without [`BudgetError::at_most`].
fn check_budget_once(
    opts: &PlanOptions,
    samples: usize,
    steps_per_simulation: f64,
    config: &NetworkConfig,
    frame: [usize; 2],
) -> Result<(), BudgetError> {
    let simulated = opts.planner == PlannerKind::SimCem;
    let per = candidate_bytes(config, frame, simulated, opts.planner == PlannerKind::Backprop);
    let batch = opts.largest_batch();
    if batch as f64 * per > MAX_PLAN_BYTES {
        let c = opts.cem_config();
        let setting = match opts.planner {
            PlannerKind::Backprop => PlanSetting::Restarts,
            _ if c.first_population.is_some_and(|f| f > c.population) => PlanSetting::FirstPopulation,
            _ => PlanSetting::Population,
        };
        let [h, w] = config.image_size();
        return Err(BudgetError {
            what: format!(
                "{batch} candidates at once would hold {:.1} GB ({:.0} bytes each at {h}x{w}), over the limit of \
                 {:.0} GB",
                batch as f64 * per / 1e9,
                per,
                MAX_PLAN_BYTES / 1e9,
            ),
            lower: vec![(setting, batch)],
            at_most: max_batch(per),
        });
    }
    let plans = (samples * opts.steps) as f64;
    let budget = opts.budget(plans, steps_per_simulation);
    if budget.fits() {
        return Ok(());
    }
    let mut lower = planner_settings(opts);
    lower.push((PlanSetting::Samples, samples));
    lower.push((PlanSetting::Steps, opts.steps));
    lower.retain(|(_, n)| *n > 1);
    let what = if budget.forward_passes > MAX_PLAN_FORWARD_PASSES {
        format!(
            "{plans} plan(s) of {} candidates each would take {:.3e} forward passes of the model, over the limit \
             of {MAX_PLAN_FORWARD_PASSES:.0e}",
            opts.candidates_per_plan(),
            budget.forward_passes
        )
    } else {
        format!(
            "{plans} plan(s) would take {:.3e} simulations of up to {steps_per_simulation:.0} physics steps each, \
             {:.3e} steps, over the limit of {MAX_PLAN_PHYSICS_STEPS:.0e}",
            budget.simulations, budget.physics_steps
        )
    };
    Err(BudgetError { what, lower, at_most: 0 })
}

/// The planner's settings that a budget may ask to lower, with their
/// values, in the order to lower them.
fn planner_settings(opts: &PlanOptions) -> Vec<(PlanSetting, usize)> {
    match opts.planner {
        PlannerKind::Backprop => {
            vec![
                (PlanSetting::Iterations, opts.irprop.max_iterations),
                (PlanSetting::Restarts, opts.irprop.restarts),
            ]
        }
        PlannerKind::Cem | PlannerKind::SimCem => {
            let c = opts.cem_config();
            let first = c.first_population.unwrap_or(c.population);
            let rest = c.population.saturating_mul(c.iterations.saturating_sub(1));
            let mut v = if c.first_population.is_some() && first >= rest {
                vec![(PlanSetting::FirstPopulation, first)]
            } else {
                Vec::new()
            };
            let mut pair =
                [(PlanSetting::Population, c.population), (PlanSetting::CemIterations, c.iterations)];
            pair.sort_by_key(|(_, n)| std::cmp::Reverse(*n));
            v.extend(pair);
            if c.first_population.is_some() && first < rest {
                v.push((PlanSetting::FirstPopulation, first));
            }
            v.push((PlanSetting::CemRestarts, c.restarts));
            v
        }
        PlannerKind::Random | PlannerKind::TruthShift(_) => Vec::new(),
    }
}

/// The most candidates of `bytes` each that fit [`MAX_PLAN_BYTES`] at once.
pub fn max_batch(bytes: f64) -> usize {
    (MAX_PLAN_BYTES / bytes.max(1.0)).floor() as usize
}

/// Physics steps one simulation of a sample of `cfg` may take, with
/// `extra_cuts` more cuts than a sample holds (the plans before it of a
/// goal of several cuts): a whole replay, the placement settle, then each
/// earlier cut, the recorded one and the extra ones, each a stroke and a
/// settle. An upper bound: a candidate branched from a copied world takes
/// only its own stroke and settle.
pub fn steps_per_simulation(cfg: &GenerateConfig, extra_cuts: usize) -> f64 {
    let stroke = crate::core::scene::stroke_seconds(&cfg.world.knife, &cfg.world.manipulation_ranges);
    let cuts = f64::from(cfg.earlier_cuts.1) + 1.0 + extra_cuts as f64;
    ((cuts + 1.0) * cfg.settle_seconds + cuts * stroke) / cfg.world.physics.dt + cuts + 1.0
}

/// Memory each candidate of a population holds while it is scored, bytes,
/// for the network `config` planning on data rendered at `frame` (rows,
/// columns):
/// - sim-cem (`simulated`): its rendered frame (RGB bytes and f32 depth, 7
///   bytes a pixel) and its outcome as a state (4 f32 channels at the
///   network's size, 16 bytes a pixel);
/// - through the model: the network's activations for its row of the
///   batch, three f32 maps a block (its input, convolution and
///   activation) at each scale's channels and size, in the encoder and
///   again in the decoder, kept for the backward pass, plus the input and
///   output channels at full size; twice that with the gradient
///   (`gradient`).
pub fn candidate_bytes(config: &NetworkConfig, frame: [usize; 2], simulated: bool, gradient: bool) -> f64 {
    let [h, w] = config.image_size();
    let pixels = (h * w) as f64;
    if simulated {
        return 7.0 * (frame[0] * frame[1]) as f64 + 16.0 * pixels;
    }
    // Channels of each scale and its size relative to full resolution.
    let scales: Vec<(f64, f64)> = match config {
        NetworkConfig::Compose(c) => {
            c.channels.iter().enumerate().map(|(s, ch)| (*ch as f64, 0.25f64.powi(s as i32))).collect()
        }
        NetworkConfig::Paper(e) => {
            let mut area = 1.0;
            e.channels
                .iter()
                .zip(&e.strides)
                .map(|(ch, stride)| {
                    area /= (*stride * *stride) as f64;
                    (*ch as f64, area)
                })
                .collect()
        }
    };
    let maps: f64 = scales.iter().map(|(ch, area)| 3.0 * 2.0 * ch * area).sum::<f64>();
    // State, tiled manipulation, plane and coordinate channels in; state,
    // mask and flow out.
    let io = (crate::learn::model::STATE_CHANNELS + MANIPULATION_DIM + 4 + 3 + 7) as f64;
    let bytes = 4.0 * (maps + io) * pixels;
    if gradient { 2.0 * bytes } else { bytes }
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

/// Why a loss stopped when the process was asked to stop.
pub(crate) const INTERRUPTED: &str = "interrupted";

/// A simulator as a planning loss: each normalised candidate's loss, or why
/// the simulation failed.
pub type SimLossFn<'a> = dyn FnMut(&[Candidate]) -> Result<Vec<f32>, SimError> + 'a;

/// A normalised candidate in raw units.
pub fn to_raw(ranges: &Ranges, c: &Candidate) -> Manipulation {
    ranges.denormalize(c.map(f64::from))
}

fn state_tensor(v: &[f32], h: usize, w: usize, device: &Device) -> Tensor<4> {
    Tensor::from_data(TensorData::new(v.to_vec(), [1, crate::learn::model::STATE_CHANNELS, h, w]), device)
}

/// The model's prediction from one flat state `s0` (`[4, h, w]`) under one
/// normalised manipulation, as a flat state (no gradients are kept).
pub fn predict_one(
    model: &Network,
    s0: &[f32],
    m: &Candidate,
    size: [usize; 2],
    device: &Device,
) -> Result<Vec<f32>, SolveError> {
    let [h, w] = size;
    let inner = device.clone().inner();
    let mt = Tensor::<2>::from_data(TensorData::new(m.to_vec(), [1, MANIPULATION_DIM]), &inner);
    model
        .valid()
        .predict(state_tensor(s0, h, w, &inner), mt)
        .into_data()
        .try_to_vec::<f32>()
        .map_err(|e| crate::learn::model::ModelError::Data { what: "prediction", cause: e }.into())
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

/// A planner: one cut from a state toward a goal. The command line's
/// `plan` and `eval-plan` and a scene's `PlanCut` all plan through it, and
/// a host's systems can hold one (issue: the planner in the schedule).
pub trait Planner {
    /// Plans one cut for `problem` (from `problem.current` toward
    /// `problem.goal`, candidates judged by `problem.checker`), drawing its
    /// randomness from `seed`. The plan is normalised
    /// ([`Plan::feasible`] says whether a feasible one was found).
    fn plan(&mut self, problem: &PlanProblem<'_>, seed: u64) -> Result<Plan, SolveError>;
}

/// Every [`PlannerKind`] as a [`Planner`], with `opts`' settings and
/// budget: through `model` (backprop, cem), through `sim` (sim-cem, each
/// candidate simulated), or neither (random, truth-shift).
pub struct CutPlanner<'a, 's> {
    /// The kind and its search settings.
    pub opts: &'a PlanOptions,
    /// The network the model planners plan through.
    pub model: Option<&'a Network>,
    /// The simulator as a batch loss, for sim-cem.
    pub sim: Option<&'a mut SimLossFn<'s>>,
    /// Where the network runs (an autodiff device for backprop).
    pub device: &'a Device,
}

impl Planner for CutPlanner<'_, '_> {
    fn plan(&mut self, problem: &PlanProblem<'_>, seed: u64) -> Result<Plan, SolveError> {
        plan_cut(self.model, problem, self.sim.as_deref_mut(), self.opts, seed, self.device)
    }
}

/// `random`: up to 1,000 draws for a feasible one; the last is kept
/// otherwise.
fn random_plan(fixed: &Fixed, seed: u64, feasible: &mut impl FnMut(&Candidate) -> bool) -> Plan {
    let draws = planner::random_starts(1000, fixed, seed);
    let found = draws.iter().position(feasible);
    let m = draws[found.unwrap_or(draws.len() - 1)];
    Plan {
        m,
        loss: f32::NAN,
        feasible: found.is_some(),
        infeasible: found.unwrap_or(draws.len()),
        evaluations: 0,
        traces: Vec::new(),
    }
}

/// `truth-shift:<um>`: the true cut moved along its normal by `um`
/// micrometres, away or towards by the seed's parity. `fixed_at` holds
/// the true cut's values whatever `fix_true` says.
fn truth_shift_plan(
    um: u32,
    fixed_at: &Candidate,
    checker: Option<&CutChecker>,
    seed: u64,
    feasible: &mut impl FnMut(&Candidate) -> bool,
) -> Result<Plan, SolveError> {
    let ranges = checker
        .map(|k| k.ranges)
        .ok_or_else(|| SolveError::Config("truth-shift needs the feasibility check on".into()))?;
    let d = f64::from(um) * 1e-6 * if seed.is_multiple_of(2) { 1.0 } else { -1.0 };
    let m = ranges
        .normalize(&crate::core::manipulation::shifted(&to_raw(&ranges, fixed_at), d))
        .map(|v| v as f32);
    Ok(Plan { m, loss: f32::NAN, feasible: feasible(&m), infeasible: 0, evaluations: 0, traces: Vec::new() })
}

/// Plans one cut for `problem` with `opts.planner` (through `model`, or
/// `sim` for sim-cem): the plan, normalised ([`Plan::feasible`] says
/// whether a feasible one was found). [`CutPlanner`] is its [`Planner`].
fn plan_cut(
    model: Option<&Network>,
    problem: &PlanProblem<'_>,
    sim: Option<&mut SimLossFn<'_>>,
    opts: &PlanOptions,
    seed: u64,
    device: &Device,
) -> Result<Plan, SolveError> {
    let PlanProblem { current, goal, size, checker, fixed_at } = *problem;
    let mut fixed: Fixed = [None; MANIPULATION_DIM];
    for &i in &opts.fix_true {
        if i < MANIPULATION_DIM {
            fixed[i] = Some(fixed_at[i]);
        }
    }
    let plan_err = |e: PlanError| {
        if crate::core::files::interrupted() { SolveError::Interrupted } else { SolveError::Plan(e) }
    };
    // A model's loss stops between batches when the process is asked to stop.
    let stop = || {
        if crate::core::files::interrupted() {
            Err(PlanError::Config { field: "interrupted", message: INTERRUPTED.into() })
        } else {
            Ok(())
        }
    };
    let mut feasible = |c: &Candidate| match checker {
        Some(k) => k.feasible(&to_raw(&k.ranges, c)),
        None => true,
    };
    if opts.planner == PlannerKind::Random {
        return Ok(random_plan(&fixed, seed, &mut feasible));
    }
    if let PlannerKind::TruthShift(um) = opts.planner {
        return truth_shift_plan(um, fixed_at, checker, seed, &mut feasible);
    }
    if opts.planner == PlannerKind::SimCem {
        let sim = sim.ok_or_else(|| SolveError::Config("sim-cem needs a simulator".into()))?;
        let mut f = |c: &[Candidate]| sim(c).map_err(PlanError::Sim);
        return planner::cem_feasible(&mut f, &mut feasible, &fixed, &opts.sim_cem, seed).map_err(plan_err);
    }
    let model = model
        .ok_or_else(|| SolveError::Config(format!("--planner {} needs --model", opts.planner.name())))?;
    let [h, w] = size;
    let (s0, s1) = (state_tensor(current, h, w, device), state_tensor(goal, h, w, device));
    match opts.planner {
        PlannerKind::Backprop => {
            // One row, repeated for the restarts still running.
            let prepared = model.prepare(s0).detach();
            let starts = planner::random_starts(opts.irprop.restarts, &fixed, seed);
            let mut inner = planner::model_gradient(model, &prepared, &s1, device);
            let mut f = |c: &[Candidate]| stop().and_then(|()| inner(c));
            planner::irprop_minus_feasible(&mut f, &mut feasible, starts, &fixed, &opts.irprop)
                .map_err(plan_err)
        }
        PlannerKind::Cem | PlannerKind::SimCem | PlannerKind::Random | PlannerKind::TruthShift(_) => {
            let inner = device.clone().inner();
            let valid = model.valid();
            let prepared = valid.prepare(s0.inner());
            let goal = s1.inner();
            let mut loss = planner::model_loss(&valid, &prepared, &goal, &inner);
            let mut f = |c: &[Candidate]| stop().and_then(|()| loss(c));
            planner::cem_feasible(&mut f, &mut feasible, &fixed, &opts.cem, seed).map_err(plan_err)
        }
    }
}
