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

/// Most memory the candidates of one population (or one batch of
/// restarts) may hold at once, bytes: the 2 GB a data-set shard may take
/// while it is assembled (`dataset::config`), the engine's one memory budget.
pub const MAX_PLAN_BYTES: f64 = 2e9;

/// Most physics steps one `plan` or `eval-plan` may ask for, all its
/// simulations together (counted by [`PlanOptions::budget`]). A scene run
/// may take 2,000,000 steps ([`crate::scene::MAX_RUN_STEPS`], "well under an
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
    let mut lower: Vec<(PlanSetting, usize)> = match opts.planner {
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
    };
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

/// The most candidates of `bytes` each that fit [`MAX_PLAN_BYTES`] at once.
pub fn max_batch(bytes: f64) -> usize {
    (MAX_PLAN_BYTES / bytes.max(1.0)).floor() as usize
}

/// The record a capture `path` (`<name>`, `<name>.png` or
/// `<name>_depth.png`) has beside it: `<name>.json`.
pub fn capture_record_path(path: &std::path::Path) -> std::path::PathBuf {
    let text = path.to_string_lossy();
    let stem = text.strip_suffix("_depth.png").or_else(|| text.strip_suffix(".png")).unwrap_or(&text);
    std::path::PathBuf::from(format!("{stem}.json"))
}

/// Refuses a capture seen through another camera than the one the
/// compositing network `config` was trained with (the same check as
/// [`crate::train::check_model_data`], [`crate::model::PlaneGeometry::difference_from`]):
/// its plane channels would put the cut elsewhere. The camera is read from
/// the `<name>.json` a Capture step writes beside the images
/// ([`capture_record_path`]). That record gives the camera in the world
/// frame and not the board it looks at, so the board is taken to be the
/// default kitchen's (every shipped scene and data set uses it). The
/// paper's network carries no geometry and is not checked.
pub fn check_capture_camera(config: &NetworkConfig, capture: &std::path::Path) -> Result<(), EvalError> {
    let NetworkConfig::Compose(c) = config else {
        return Ok(());
    };
    let Some(trained) = &c.geometry else {
        return Ok(());
    };
    let record = capture_record_path(capture);
    let bad = |message: String| EvalError::Capture { path: record.clone(), message };
    let text = std::fs::read_to_string(&record).map_err(|e| {
        bad(format!(
            "cannot read the capture's record ({e}): a scene's Capture step writes it beside <name>.png, and the \
             model's camera is checked against it"
        ))
    })?;
    #[derive(serde::Deserialize)]
    struct Record {
        camera: crate::camera::CameraModel,
    }
    let camera = serde_json::from_str::<Record>(&text)
        .map_err(|e| bad(format!("not a capture record with a camera: {e}")))?
        .camera;
    let kitchen = crate::scene::Kitchen::default();
    let mut here =
        crate::model::PlaneGeometry::new(&camera, &kitchen, &crate::manipulation::Ranges::default());
    // A capture records no manipulation ranges: the model's are used.
    here.ranges = trained.ranges;
    match trained.difference_from(&here) {
        None => Ok(()),
        Some(what) => Err(bad(format!(
            "the capture was seen through another camera than the model was trained with (the model's first: \
             {what}): capture with the camera of the model's data set"
        ))),
    }
}

/// Physics steps one simulation of a sample of `cfg` may take, with
/// `extra_cuts` more cuts than a sample holds (the plans before it of a
/// goal of several cuts): a whole replay, the placement settle, then each
/// earlier cut, the recorded one and the extra ones, each a stroke and a
/// settle. An upper bound: a candidate branched from a copied world takes
/// only its own stroke and settle.
pub fn steps_per_simulation(cfg: &GenerateConfig, extra_cuts: usize) -> f64 {
    let stroke = crate::scene::stroke_seconds(&cfg.world.knife, &cfg.world.manipulation_ranges);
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
    let io = (crate::model::STATE_CHANNELS + MANIPULATION_DIM + 4 + 3 + 7) as f64;
    let bytes = 4.0 * (maps + io) * pixels;
    if gradient { 2.0 * bytes } else { bytes }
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
            on_renderers(&sequences, renderers, |all, renderer| {
                if crate::files::interrupted() {
                    return Err(INTERRUPTED.to_string());
                }
                replayed.sequence(all, renderer)
            })
        } else {
            // Each thread replays the initial state and the prefix once
            // every BRANCH_BATCH candidates, then branches from a copy of
            // it into them; between batches it stops if asked to.
            on_renderers_batched(cuts, renderers, |mine, renderer| {
                let mut out = Vec::with_capacity(mine.len());
                for batch in mine.chunks(BRANCH_BATCH) {
                    if crate::files::interrupted() {
                        out.extend(batch.iter().map(|_| Err(INTERRUPTED.to_string())));
                        continue;
                    }
                    match replayed.branches(prefix, batch, renderer) {
                        Ok(each) => out.extend(each.into_iter().map(Ok)),
                        Err(e) => out.extend(batch.iter().map(|_| Err(e.clone()))),
                    }
                }
                out
            })
        };
        slots
            .into_iter()
            .map(|s| s.unwrap_or_else(|| Err("a simulation thread panicked".to_string())))
            .collect()
    }

    /// Each candidate's loss.
    pub fn losses(&mut self, c: &[Candidate]) -> Result<Vec<f32>, String> {
        if crate::files::interrupted() {
            return Err(INTERRUPTED.into());
        }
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

/// Most candidates one thread branches from one replay of the initial
/// state: at about 3 ms a candidate at 64x128 (10 ms at 16x32 on a loaded
/// machine) a batch takes well under a second, so a plan stops within one
/// when asked to; sim-cem's default populations (240 first, then 24, over
/// 2 threads) replay once or twice a population, as before.
const BRANCH_BATCH: usize = 64;

/// Why a loss stopped when the process was asked to stop.
const INTERRUPTED: &str = "interrupted";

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
    let plan_err = |e: PlanError| {
        if crate::files::interrupted() { EvalError::Interrupted } else { EvalError::Config(e.to_string()) }
    };
    // A model's loss stops between batches when the process is asked to stop.
    let stop = || {
        if crate::files::interrupted() {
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
    if model.is_some() {
        // A model plans only data seen through its camera, drawn with its ranges.
        crate::train::check_model_data(config, data)?;
    }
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
    let frame =
        [gen_cfg.world.camera.resolution.height as usize, gen_cfg.world.camera.resolution.width as usize];
    check_budget(opts, pairs.len(), steps_per_simulation(&gen_cfg, opts.steps - 1), config, frame)?;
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
        if crate::files::interrupted() {
            return Err(EvalError::Interrupted);
        }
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
        if crate::files::interrupted() {
            return Err(EvalError::Interrupted);
        }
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
                Err(_) if crate::files::interrupted() => return Err(EvalError::Interrupted),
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
