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
use crate::core::manipulation::{Manipulation, Ranges};
use crate::core::planner_kind::PlannerKind;
use crate::engine::dataset::{Dataset, GenerateConfig, SampleMeta};
use crate::engine::render::{Lighting, create_renderer, on_renderers, on_renderers_batched};
use crate::lab::generate::{Counterfactual, goal_cuts, replay_branches, replay_checker, replay_sequence};
use crate::learn::model::{MANIPULATION_DIM, Network, NetworkConfig};
use crate::plan::planner::{Candidate, SimError};
use crate::plan::solve::*;
use burn::prelude::*;
use std::time::Instant;

/// The record a capture `path` (`<name>`, `<name>.png` or
/// `<name>_depth.png`) has beside it: `<name>.json`.
pub fn capture_record_path(path: &std::path::Path) -> std::path::PathBuf {
    let text = path.to_string_lossy();
    let stem = text.strip_suffix("_depth.png").or_else(|| text.strip_suffix(".png")).unwrap_or(&text);
    std::path::PathBuf::from(format!("{stem}.json"))
}

/// Refuses a capture seen through another camera than the one the
/// compositing network `config` was trained with (the same check as
/// [`crate::learn::train::check_model_data`], [`crate::learn::model::PlaneGeometry::difference_from`]):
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
    let text = std::fs::read_to_string(&record)
        .map_err(|cause| EvalError::CaptureRecord { path: record.clone(), cause })?;
    #[derive(serde::Deserialize)]
    struct Record {
        camera: crate::core::camera::CameraModel,
    }
    let camera = serde_json::from_str::<Record>(&text)
        .map_err(|cause| EvalError::NotACaptureRecord { path: record.clone(), cause })?
        .camera;
    let kitchen = crate::core::scene::Kitchen::default();
    let mut here = crate::learn::model::PlaneGeometry::new(
        &camera,
        &kitchen,
        &crate::core::manipulation::Ranges::default(),
    );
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
    pub depth: crate::learn::model::DepthRange,
    /// The renderer, reused.
    pub renderer: Option<Box<dyn crate::engine::render::Renderer>>,
    /// One more renderer for each further thread that simulates candidates
    /// at once (empty: one at a time).
    pub helpers: Vec<Option<Box<dyn crate::engine::render::Renderer>>>,
    /// How an outcome is compared with the goal.
    pub loss: SimLossKind,
    /// Replay the initial state for every candidate
    /// ([`PlanOptions::replay_each`]).
    pub replay_each: bool,
}

impl SimLoss<'_> {
    /// What `cuts` made one after the other from the initial state leave.
    pub fn sequence(&mut self, cuts: &[Manipulation]) -> Result<Outcome, SimError> {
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
        &mut Option<Box<dyn crate::engine::render::Renderer>>,
        &mut Vec<Option<Box<dyn crate::engine::render::Renderer>>>,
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
    pub fn outcomes(&mut self, cuts: &[Manipulation]) -> Result<Vec<Outcome>, SimError> {
        let replay_each = self.replay_each;
        let (replayed, prefix, renderer, helpers) = self.parts();
        let renderers = std::iter::once(renderer).chain(helpers.iter_mut()).collect();
        let slots = if replay_each {
            // Every candidate replayed from scratch (the old way).
            let sequences: Vec<Vec<Manipulation>> =
                cuts.iter().map(|m| prefix.iter().chain(std::iter::once(m)).copied().collect()).collect();
            on_renderers(&sequences, renderers, |all, renderer| {
                if crate::core::files::interrupted() {
                    return Err(SimError::Interrupted);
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
                    if crate::core::files::interrupted() {
                        out.extend(batch.iter().map(|_| Err(SimError::Interrupted)));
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
        slots.into_iter().map(|s| s.unwrap_or(Err(SimError::Panicked))).collect()
    }

    /// Each candidate's loss.
    pub fn losses(&mut self, c: &[Candidate]) -> Result<Vec<f32>, SimError> {
        if crate::core::files::interrupted() {
            return Err(SimError::Interrupted);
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
        let camera = crate::engine::render::CameraModel::from_spec(&world.camera, &world.kitchen)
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
    depth: &'a crate::learn::model::DepthRange,
}

impl Replayed<'_> {
    /// What `cuts` made one after the other from the initial state leave
    /// (see [`SimLoss::sequence`]).
    fn sequence(
        &self,
        cuts: &[Manipulation],
        renderer: &mut Option<Box<dyn crate::engine::render::Renderer>>,
    ) -> Result<Outcome, SimError> {
        let c = replay_sequence(self.cfg, self.meta, cuts, renderer).map_err(SimError::failed)?;
        self.outcome(c)
    }

    /// What each of `cuts`, made after `prefix`, leaves (see
    /// [`SimLoss::outcomes`]); the state and prefix are replayed once
    /// ([`replay_branches`]).
    fn branches(
        &self,
        prefix: &[Manipulation],
        cuts: &[Manipulation],
        renderer: &mut Option<Box<dyn crate::engine::render::Renderer>>,
    ) -> Result<Vec<Outcome>, SimError> {
        replay_branches(self.cfg, self.meta, prefix, cuts, renderer)
            .map_err(SimError::failed)?
            .into_iter()
            .map(|c| self.outcome(c))
            .collect()
    }

    /// A counterfactual as a planning outcome: a state at `size`.
    fn outcome(&self, c: Counterfactual) -> Result<Outcome, SimError> {
        let [h, w] = self.size;
        Ok(match c {
            Counterfactual::Outcome(f, v) => {
                Some((replayed_state(&f, h, w, self.depth).map_err(SimError::failed)?, v))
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

/// One planned sample's row: its first plan against the `truth`, the
/// planning's (loss, seconds, evaluations), and the executed outcome
/// (state, piece volumes; `None`: a plan could not be executed) judged
/// against (the initial state, the goal, its volumes): a success when the
/// pieces' volumes match and it is closer to the goal than the initial
/// state. Counted in `report`'s tallies.
fn judged_plan(
    meta: &SampleMeta,
    truth: Manipulation,
    planned: Manipulation,
    (loss, seconds, evaluations): (f32, f64, usize),
    executed: Option<(Vec<f32>, Vec<f64>)>,
    (initial, goal, goal_volumes): (&[f32], &[f32], &[f64]),
    report: &mut PlanEval,
) -> PlannedSample {
    let mut row = PlannedSample {
        id: meta.id,
        earlier_cuts: meta.earlier_cuts,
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
    if let Some((current, volumes)) = executed {
        let (e, i) = (mse(&current, goal), mse(initial, goal));
        let volumes_ok = volume_fractions_match(&volumes, goal_volumes, 0.05);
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
        (meta.earlier_cuts == 0).then_some(&mut report.executed_success_single),
        (meta.earlier_cuts > 0).then_some(&mut report.executed_success_sequential),
    ]
    .into_iter()
    .flatten()
    {
        t.judged += 1;
        t.correct += usize::from(ok);
    }
    row
}

/// Table I and the time per plan over `report`'s samples.
fn summarise(report: &mut PlanEval) {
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
}

/// What planning a goal's cuts one after the other left: the first plan,
/// the last plan's loss, the evaluations of all, and the state and piece
/// volumes the executed plans left (`None` when one could not be made).
struct PlannedSequence {
    first: Option<Manipulation>,
    loss: f32,
    evaluations: usize,
    executed: Option<(Vec<f32>, Vec<f64>)>,
}

/// What every plan of one sample is made with.
struct PlanRun<'a> {
    model: Option<&'a Network>,
    opts: &'a PlanOptions,
    device: &'a Device,
    ranges: Ranges,
    gen_cfg: &'a GenerateConfig,
    size: [usize; 2],
    seed: u64,
}

impl PlanRun<'_> {
    /// Plans one cut per goal cut from `start`, each from the state the
    /// plans before it left (executed in `sim`, whose prefix grows), toward
    /// `goal`.
    fn plan_each_cut(
        &self,
        sim: &mut SimLoss<'_>,
        goal_cuts: &[Manipulation],
        start: (Vec<f32>, Vec<f64>),
        goal: &[f32],
        report: &mut PlanEval,
    ) -> Result<PlannedSequence, EvalError> {
        let (mut current, mut volumes) = start;
        let mut done = PlannedSequence { first: None, loss: 0.0, evaluations: 0, executed: None };
        let replay_err = |cause| EvalError::Replay { id: sim.meta.id, cause };
        for (step, goal_cut) in goal_cuts.iter().enumerate() {
            let fixed_at: Candidate = self.ranges.normalize(goal_cut).map(|v| v as f32);
            let checker = if self.opts.check_feasibility {
                Some(
                    replay_checker(self.gen_cfg, sim.meta, &sim.prefix, &mut sim.renderer)
                        .map_err(|source| EvalError::Draw { id: sim.meta.id, source })?,
                )
            } else {
                None
            };
            let mut sim_loss = |c: &[Candidate]| sim.losses(c);
            let problem = PlanProblem {
                current: &current,
                goal,
                size: self.size,
                checker: checker.as_ref(),
                fixed_at: &fixed_at,
            };
            let plan = CutPlanner {
                opts: self.opts,
                model: self.model,
                sim: Some(&mut sim_loss),
                device: self.device,
            }
            .plan(&problem, self.seed ^ step as u64)?;
            report.infeasible_candidates += plan.infeasible;
            report.no_feasible_plan += usize::from(!plan.feasible);
            let planned = to_raw(&self.ranges, &plan.m);
            done.first.get_or_insert(planned);
            (done.loss, done.evaluations) = (plan.loss, done.evaluations + plan.evaluations);
            let mut executed = sim.prefix.clone();
            executed.push(planned);
            match sim.sequence(&executed) {
                Ok(Some((state, v))) => (current, volumes) = (state, v),
                Ok(None) => return Ok(done),
                Err(_) if crate::core::files::interrupted() => return Err(EvalError::Interrupted),
                Err(e) => return Err(replay_err(e)),
            }
            sim.prefix = executed;
        }
        done.executed = Some((current, volumes));
        Ok(done)
    }
}

/// The samples `eval_plan` plans (the split, or the one id), checked: a
/// model plans only data seen through its camera, there are samples, at
/// least one step, and the run fits its budget.
fn plan_set(
    with_model: bool,
    config: &NetworkConfig,
    data: &Dataset,
    opts: &PlanOptions,
) -> Result<(GenerateConfig, crate::learn::train::Pairs, Vec<crate::engine::dataset::Sample>), EvalError> {
    if with_model {
        crate::learn::train::check_model_data(config, data)?;
    }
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
    Ok((gen_cfg, pairs, samples))
}

/// The main renderer and, for sim-cem's further threads, one each.
#[allow(clippy::type_complexity)]
fn plan_renderers(
    opts: &PlanOptions,
) -> Result<
    (Option<Box<dyn crate::engine::render::Renderer>>, Vec<Option<Box<dyn crate::engine::render::Renderer>>>),
    EvalError,
> {
    let renderer = Some(create_renderer(opts.renderer, Lighting::default())?);
    // Further threads' renderers: only sim-cem simulates candidates at once.
    let threads = if opts.planner == PlannerKind::SimCem { opts.jobs.max(1) } else { 1 };
    let helpers = (1..threads)
        .map(|_| create_renderer(opts.renderer, Lighting::default()).map(Some))
        .collect::<Result<Vec<_>, _>>()?;
    Ok((renderer, helpers))
}

/// The cuts whose outcome is the goal: the recorded cut alone, or it and
/// `steps - 1` more drawn ([`goal_cuts`]); `None` when no such goal can be
/// made from this sample.
fn goal_of(
    gen_cfg: &GenerateConfig,
    meta: &SampleMeta,
    truth: Manipulation,
    steps: usize,
    seed: u64,
    renderer: &mut Option<Box<dyn crate::engine::render::Renderer>>,
) -> Option<Vec<Manipulation>> {
    if steps == 1 {
        return Some(vec![truth]);
    }
    match goal_cuts(gen_cfg, meta, truth, steps, seed, renderer) {
        Ok(c) => Some(c),
        Err(why) => {
            tracing::debug!(id = meta.id, %why, "no goal of {steps} cuts");
            None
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
    let (gen_cfg, pairs, samples) = plan_set(model.is_some(), config, data, opts)?;
    let (mut renderer, mut helpers) = plan_renderers(opts)?;
    let mut report = PlanEval {
        planner: opts.planner.name().into(),
        steps: opts.steps,
        samples: pairs.len(),
        ..Default::default()
    };
    let ranges = gen_cfg.world.manipulation_ranges;
    for (k, s) in samples.iter().enumerate() {
        if crate::core::files::interrupted() {
            return Err(EvalError::Interrupted);
        }
        let truth = Manipulation::from_array(s.meta.cut.unwrap_or(s.manipulation.map(f64::from)));
        let seed = crate::engine::dataset::splitmix(opts.seed ^ s.meta.id);
        let replay_err = |cause| EvalError::Replay { id: s.meta.id, cause };
        let goal_cuts = match goal_of(&gen_cfg, &s.meta, truth, opts.steps, seed, &mut renderer) {
            Some(c) => c,
            None => {
                report.goals_not_made += 1;
                continue;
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
        if crate::core::files::interrupted() {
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
        let start = (pairs.pre_state(k).to_vec(), s.meta.volumes_before.clone());
        let plans = PlanRun { model, opts, device, ranges, gen_cfg: &gen_cfg, size: [h, w], seed };
        let done = plans.plan_each_cut(&mut sim, &goal_cuts, start, &goal, &mut report)?;
        let seconds = t.elapsed().as_secs_f64();
        renderer = sim.renderer.take();
        helpers = std::mem::take(&mut sim.helpers);
        let (planned, cost) = (done.first.unwrap_or_default(), (done.loss, seconds, done.evaluations));
        let goal_of_sample = (pairs.pre_state(k), &goal[..], &goal_volumes[..]);
        let row = judged_plan(&s.meta, truth, planned, cost, done.executed, goal_of_sample, &mut report);
        report.per_sample.push(row);
        on_sample(k + 1, samples.len());
    }
    summarise(&mut report);
    Ok(report)
}
