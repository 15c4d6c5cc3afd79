//! The planner in the schedule: [`PlannerPlugin`] answers [`PlanRequest`]
//! messages by planning a cut from the world's next capture, off the
//! physics step, then making it through the knife and reporting what it
//! did ([`PlanExecuted`]).
//!
//! - **From what.** When a request comes, the plugin waits for the pieces
//!   to rest (at most `settle_seconds`), asks for a capture, and copies the
//!   world the capture shows ([`WorldSnapshot::take`]).
//! - **Off the step.** The copy, the capture and the goal go to the
//!   planner's own thread, where a twin of the world ([`WhatIf::twin`])
//!   makes the goal (a [`PlanGoal::Cut`] is simulated there; a
//!   [`PlanGoal::Frame`] is given) and answers sim-cem's candidates, each
//!   from the copy. The model planners plan through a fixed network or the
//!   [`LearnerPlugin`](crate::learn::plugin::LearnerPlugin)'s latest weights
//!   ([`PlannerModel`]). The physics steps on meanwhile.
//! - **Executed.** The plan is sent as a [`RequestCut`]; once the stroke
//!   is done and the pieces rest (at most `settle_seconds`), a capture of
//!   the result is compared with the goal, and [`PlanExecuted`] reports the
//!   plan, the loss, success and the seconds. A request that cannot be
//!   planned or made gets a [`PlanFailed`].
//! - **In a row.** Requests are answered one at a time, in the order sent:
//!   each plan starts from the state the last one left (the multi-step
//!   loop).
//!
//! The host keeps the world still while a plan is made (it sends no cuts of
//! its own): the plan is made for the state the copy holds. The twin
//! captures with a renderer of `options.renderer` (auto by default, as the
//! world's own), so its frames compare with the world's.

use crate::core::exit::ExitKind;
use crate::core::manipulation::{Infeasible, Manipulation};
use crate::core::planner_kind::PlannerKind;
use crate::core::scene::Scene;
use crate::engine::capture::{FrameCaptured, RequestCapture};
use crate::engine::knife::{KnifeMotion, RequestCut};
use crate::engine::physics::Physics;
use crate::engine::render::{Frame, Lighting, Renderer, create_renderer};
use crate::engine::run::what_if::WhatIf;
use crate::engine::run::{SnapshotError, WorldSnapshot};
use crate::engine::schedule::{MandolineStep, MandolineSystems};
use crate::engine::stage::ActiveScene;
use crate::learn::model::{EmdConfig, Network, NetworkConfig};
use crate::learn::plugin::LearnerWeights;
use crate::learn::state::mse;
use crate::plan::planner::{Candidate, SimError};
use crate::plan::solve::{CutPlanner, PlanOptions, PlanProblem, Planner, SolveError, volume_fractions_match};
use bevy_app::{App, Plugin};
use bevy_ecs::message::{MessageCursor, Messages};
use bevy_ecs::prelude::*;
use std::collections::VecDeque;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::mpsc::{Receiver, Sender, TryRecvError, channel};
use std::sync::{Arc, Mutex};

/// What a plan should reach.
#[derive(Clone, Debug)]
pub enum PlanGoal {
    /// A captured frame of the goal state (the same camera and renderer as
    /// the world's). Success is not judged: no piece volumes come with it.
    Frame(Arc<Frame>),
    /// A cut, board coordinates: the goal is what it leaves, simulated from
    /// the current state in the twin.
    Cut(Manipulation),
}

/// Asks the planner for a cut toward `goal` from the state the world is in
/// when the plugin comes to it.
#[derive(Message, Clone, Debug)]
pub struct PlanRequest {
    /// The host's number for it, repeated in the answer.
    pub id: u64,
    /// What the plan should reach.
    pub goal: PlanGoal,
}

/// A plan was made and executed.
#[derive(Message, Clone, Debug)]
pub struct PlanExecuted {
    /// The request's number.
    pub id: u64,
    /// The planner.
    pub planner: PlannerKind,
    /// The cut made, board coordinates.
    pub plan: Manipulation,
    /// The executed result's MSE to the goal (states at the network's size).
    pub loss: f64,
    /// The initial state's MSE to the goal.
    pub initial_loss: f64,
    /// The planner's own loss for its plan (a model's prediction or the
    /// simulation's MSE; NaN for random and truth-shift).
    pub planned_loss: f32,
    /// The goal's piece volumes matched within 5 % and the result is closer
    /// to the goal than the start was (`None` for a [`PlanGoal::Frame`]).
    pub success: Option<bool>,
    /// Wall time of the planning on the planner's thread, seconds.
    pub seconds: f64,
    /// Loss evaluations the planner made.
    pub evaluations: usize,
    /// Schedule updates from the request's turn to this report.
    pub updates: u64,
    /// The frame captured after the cut settled.
    pub result: Arc<Frame>,
}

/// A request could not be planned or its plan not made.
#[derive(Message, Clone, Debug)]
pub struct PlanFailed {
    /// The request's number.
    pub id: u64,
    /// Why.
    pub reason: String,
}

/// Which network the model planners (backprop, cem) plan through.
#[derive(Clone)]
pub enum PlannerModel {
    /// None: sim-cem, random and truth-shift only; states at the camera's size.
    None,
    /// A fixed network (for example `learn::train::load_model`'s, on the
    /// autodiff form of `options`' device) and its config.
    Fixed(Box<(Network, NetworkConfig)>),
    /// The latest weights of the app's
    /// [`LearnerPlugin`](crate::learn::plugin::LearnerPlugin), taken when
    /// each plan starts.
    Learner,
}

/// How the plugin plans.
#[derive(Clone)]
pub struct PlannerSettings {
    /// The planner and its search settings (`options.planner`; `fix_true`
    /// and truth-shift need a [`PlanGoal::Cut`]). The twin runs on the
    /// planner's one thread: `jobs` is not used.
    pub options: PlanOptions,
    /// The network of the model planners.
    pub model: PlannerModel,
    /// Longest wait for the pieces to rest before the initial capture and
    /// after the cut, seconds simulated (as a scene's PlanCut settles).
    pub settle_seconds: f64,
    /// The cut number ([`RequestCut::cut`]) of the first plan; later plans
    /// count on from it. Keep it clear of the host's own cut numbers.
    pub first_cut: u32,
    /// Seed of the plans: request `id` plans with `seed + id`.
    pub seed: u64,
    /// The device the network runs on (its autodiff form plans); a fixed
    /// network must be loaded on that form.
    pub device: burn::prelude::Device,
    /// Threads of the planner's work (the network's passes, the twin's ray
    /// caster): a rayon pool of its own (`None`: rayon's global pool).
    pub threads: Option<usize>,
}

impl Default for PlannerSettings {
    fn default() -> Self {
        Self {
            options: PlanOptions { planner: PlannerKind::SimCem, ..Default::default() },
            model: PlannerModel::None,
            settle_seconds: 1.0,
            first_cut: 1000,
            seed: 0,
            device: burn::prelude::Device::flex(),
            threads: None,
        }
    }
}

/// Plans and makes cuts on request (see the module doc).
pub struct PlannerPlugin {
    /// Taken by `build` (behind a mutex so that the plugin is `Sync`).
    settings: Mutex<Option<PlannerSettings>>,
}

impl PlannerPlugin {
    /// The plugin with `settings`.
    pub fn new(settings: PlannerSettings) -> Self {
        Self { settings: Mutex::new(Some(settings)) }
    }
}

/// Why the planner's thread could not plan a request.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum PlannerError {
    /// The world could not be copied or the twin could not take the copy.
    #[error("cannot copy the world for planning: {0}")]
    Snapshot(#[source] SnapshotError),
    /// The twin could not capture.
    #[error("the planner's twin world could not capture: {0}")]
    Capture(#[source] crate::engine::script::ScriptError),
    /// The knife cannot make the goal cut (other than missing every piece).
    #[error("the goal cut cannot be made: {0}")]
    GoalCut(#[source] Infeasible),
    /// The goal cut leaves the state as it is.
    #[error("the goal cut misses every piece: it would leave the state as it is")]
    GoalMisses,
    /// The planner needs the goal's cut, and the goal is a frame.
    #[error("{0} needs a goal cut (PlanGoal::Cut), not a goal frame")]
    NeedsGoalCut(&'static str),
    /// A model planner has no network.
    #[error(
        "the {0} planner plans through a network: give PlannerModel::Fixed or ::Learner (with a LearnerPlugin)"
    )]
    NoModel(&'static str),
    /// The network was trained with another camera or other ranges than
    /// the scene's.
    #[error("{0}")]
    OtherCamera(String),
    /// A frame could not be made a state.
    #[error("{0}")]
    State(#[source] Box<crate::learn::train::TrainError>),
    /// The planner failed.
    #[error("{0}")]
    Solve(#[source] SolveError),
    /// The planner's thread is gone.
    #[error("the planner's thread stopped")]
    Stopped,
}

impl PlannerError {
    /// The exit code of a command that this error stops ([`ExitKind`]).
    pub fn exit_kind(&self) -> ExitKind {
        match self {
            Self::GoalCut(e) => e.exit_kind(),
            Self::State(e) => e.exit_kind(),
            Self::Solve(e) => e.exit_kind(),
            Self::NeedsGoalCut(_) | Self::NoModel(_) | Self::OtherCamera(_) => ExitKind::BadInput,
            Self::Snapshot(_) | Self::Capture(_) | Self::GoalMisses | Self::Stopped => ExitKind::Failed,
        }
    }
}

/// What the plugin has done, as the schedule sees it.
#[derive(Resource, Clone, Debug, Default)]
pub struct PlannerStatus {
    /// Plans made and executed.
    pub executed: u64,
    /// Of them, those judged a success.
    pub succeeded: u64,
    /// Requests that failed (each also a [`PlanFailed`]).
    pub failed: u64,
    /// Requests waiting for their turn, the current one included.
    pub pending: usize,
}

/// A plan for the planner's thread to make.
struct Job {
    snapshot: WorldSnapshot,
    initial: Arc<Frame>,
    goal: PlanGoal,
    seed: u64,
    /// The learner's network at the plan's start ([`PlannerModel::Learner`]).
    learner: Option<(Network, NetworkConfig)>,
}

/// What the planner's thread sends back.
struct Planned {
    cut: Manipulation,
    planned_loss: f32,
    evaluations: usize,
    seconds: f64,
    goal: Arc<Frame>,
    goal_volumes: Option<Vec<f64>>,
    state: StateView,
}

/// The network's view of frames: size and depth range.
#[derive(Clone)]
struct StateView {
    size: [usize; 2],
    depth: crate::learn::model::DepthRange,
}

impl StateView {
    fn of(config: &NetworkConfig) -> Self {
        Self { size: config.image_size(), depth: config.depth() }
    }

    fn state(&self, f: &Frame) -> Result<Vec<f32>, PlannerError> {
        let [h, w] = self.size;
        crate::learn::train::replayed_state(f, h, w, &self.depth)
            .map_err(|e| PlannerError::State(Box::new(e)))
    }
}

/// Where the current request stands.
enum Phase {
    /// Waiting for the pieces to rest before the initial capture, from update.
    Resting(u64),
    /// The initial capture is asked for.
    Initial(String),
    /// The planner's thread has the job.
    Planning(Arc<Frame>),
    /// The plan's cut is asked for: strokes finished before it.
    Cutting(Box<Planned>, Arc<Frame>, u32),
    /// The stroke is done; settling from update.
    Settling(Box<Planned>, Arc<Frame>, u64),
    /// The result's capture is asked for.
    Result(Box<Planned>, Arc<Frame>, String),
}

/// The schedule's side of the plugin.
#[derive(Resource)]
struct Driver {
    queue: VecDeque<(PlanRequest, u64)>,
    phase: Option<Phase>,
    jobs: Option<Sender<Job>>,
    /// Behind a mutex so that the resource is `Sync`; only the schedule reads it.
    answers: Mutex<Receiver<Result<Planned, PlannerError>>>,
    requests: MessageCursor<PlanRequest>,
    frames: MessageCursor<FrameCaptured>,
    update: u64,
    next_cut: u32,
    planner: PlannerKind,
    settle_seconds: f64,
    seed: u64,
    uses_learner: bool,
    /// Set when the app drops the plugin's state: sim-cem stops at its
    /// next candidate instead of planning for a world that is gone.
    stop: Arc<AtomicBool>,
    /// The planner's thread, joined when the app drops the plugin's state.
    worker: Option<std::thread::JoinHandle<()>>,
}

impl Drop for Driver {
    /// Stops the planner's thread and waits for it: closing its job channel
    /// ends its loop, and a process must not exit while the thread still
    /// tears down its twin world and renderer (a host that returned from
    /// `main` right after dropping its app could exit under the thread's
    /// frees).
    fn drop(&mut self) {
        self.stop.store(true, Ordering::Relaxed);
        self.jobs = None;
        if let Some(worker) = self.worker.take()
            && worker.join().is_err()
        {
            tracing::error!("the planner's thread panicked");
        }
    }
}

impl Plugin for PlannerPlugin {
    fn build(&self, app: &mut App) {
        let Some(scene) = app.world().get_resource::<ActiveScene>().map(|s| s.0.clone()) else {
            tracing::error!("PlannerPlugin needs MandolinePlugins added before it");
            return;
        };
        let Some(settings) = self.settings.lock().ok().and_then(|mut s| s.take()) else {
            tracing::error!("PlannerPlugin was built twice: its settings went to the first app");
            return;
        };
        let (jobs, job_rx) = channel::<Job>();
        let (answer_tx, answers) = channel();
        let (planner, settle_seconds, seed, first_cut) =
            (settings.options.planner, settings.settle_seconds, settings.seed, settings.first_cut);
        let uses_learner = matches!(settings.model, PlannerModel::Learner);
        let stop = Arc::new(AtomicBool::new(false));
        let stopped = stop.clone();
        let pool = match settings.threads.map(|n| rayon::ThreadPoolBuilder::new().num_threads(n).build()) {
            Some(Ok(p)) => Some(p),
            Some(Err(e)) => {
                tracing::error!("the planner's thread pool could not be made: {e}");
                None
            }
            None => None,
        };
        let spawned =
            std::thread::Builder::new().name("mandoline-planner".into()).spawn(move || match pool {
                Some(p) => p.install(|| work(scene, settings, job_rx, answer_tx, stopped)),
                None => work(scene, settings, job_rx, answer_tx, stopped),
            });
        if let Err(e) = &spawned {
            tracing::error!("the planner's thread could not start: {e}");
        }
        let started = spawned.is_ok();
        app.add_message::<PlanRequest>()
            .add_message::<PlanExecuted>()
            .add_message::<PlanFailed>()
            .init_resource::<PlannerStatus>()
            .insert_resource(Driver {
                queue: VecDeque::new(),
                phase: None,
                jobs: started.then_some(jobs),
                answers: Mutex::new(answers),
                requests: MessageCursor::default(),
                frames: MessageCursor::default(),
                update: 0,
                next_cut: first_cut,
                planner,
                settle_seconds,
                seed,
                uses_learner,
                stop,
                worker: spawned.ok(),
            })
            .add_systems(MandolineStep, drive.after(MandolineSystems::Capture));
    }
}

/// The planner's thread: plans each job in a twin of the copied world.
fn work(
    scene: Scene,
    settings: PlannerSettings,
    jobs: Receiver<Job>,
    answers: Sender<Result<Planned, PlannerError>>,
    stop: Arc<AtomicBool>,
) {
    let mut renderer: Option<Box<dyn Renderer>> = None;
    for job in jobs {
        if renderer.is_none() {
            // Made once; a failure here is left to the twin's own renderer.
            renderer = create_renderer(settings.options.renderer, Lighting::default()).ok();
        }
        let planned = plan_job(&scene, &settings, job, &mut renderer, &stop);
        if answers.send(planned).is_err() {
            break;
        }
    }
}

/// Makes the goal and the plan of `job` in a twin of its copied world.
fn plan_job(
    scene: &Scene,
    settings: &PlannerSettings,
    job: Job,
    renderer: &mut Option<Box<dyn Renderer>>,
    stop: &AtomicBool,
) -> Result<Planned, PlannerError> {
    let opts = &settings.options;
    let (network, view) = network_and_view(settings, scene, &job)?;
    let twin = WhatIf::twin(scene, &job.snapshot).map_err(PlannerError::Snapshot)?;
    let ranges = scene.file.world.manipulation_ranges;
    let settle = settings.settle_seconds;
    WhatIf::with(twin, renderer, |w| {
        let checker = w.world().cut_checker();
        w.copy_start().map_err(PlannerError::Snapshot)?;
        let (goal, goal_volumes) = make_goal(w, &job.goal, settle)?;
        let (s0, s1) = (view.state(&job.initial)?, view.state(&goal)?);
        let fixed_at: Candidate = match &job.goal {
            PlanGoal::Cut(m) => ranges.normalize(m).map(|v| v as f32),
            PlanGoal::Frame(_) => [0.0; 8],
        };
        let base = mse(&s0, &s1) as f32;
        let mut sim = |c: &[Candidate]| -> Result<Vec<f32>, SimError> {
            let mut losses = Vec::with_capacity(c.len());
            for m in c {
                if stop.load(Ordering::Relaxed) {
                    return Err(SimError::Interrupted);
                }
                let run = w.branch().map_err(SimError::failed)?;
                let loss = match run.cut(ranges.denormalize(m.map(f64::from)), settle) {
                    Ok(_) => {
                        let f = WhatIf::capture(run, "candidate").map_err(SimError::failed)?;
                        mse(&view.state(&f.frame).map_err(SimError::failed)?, &s1) as f32
                    }
                    Err(Infeasible::Misses { .. }) => base,
                    Err(e) => return Err(SimError::failed(e)),
                };
                losses.push(loss);
            }
            Ok(losses)
        };
        let problem = PlanProblem {
            current: &s0,
            goal: &s1,
            size: view.size,
            checker: Some(&checker),
            fixed_at: &fixed_at,
        };
        let device = settings.device.clone().autodiff();
        let t = std::time::Instant::now();
        let plan = CutPlanner {
            opts,
            model: network.as_ref().map(|(m, _)| m),
            sim: Some(&mut sim),
            device: &device,
        }
        .plan(&problem, job.seed)
        .map_err(PlannerError::Solve)?;
        Ok(Planned {
            cut: ranges.denormalize(plan.m.map(f64::from)),
            planned_loss: plan.loss,
            evaluations: plan.evaluations,
            seconds: t.elapsed().as_secs_f64(),
            goal,
            goal_volumes,
            state: view.clone(),
        })
    })
}

/// The network a job plans through (if any) and the states' view, after
/// the checks the planner kind and the goal need.
fn network_and_view(
    settings: &PlannerSettings,
    scene: &Scene,
    job: &Job,
) -> Result<(Option<(Network, NetworkConfig)>, StateView), PlannerError> {
    let opts = &settings.options;
    let kind = opts.planner;
    let needs_cut = matches!(kind, PlannerKind::TruthShift(_)) || !opts.fix_true.is_empty();
    if needs_cut && matches!(job.goal, PlanGoal::Frame(_)) {
        let what = if matches!(kind, PlannerKind::TruthShift(_)) { kind.name() } else { "fix_true" };
        return Err(PlannerError::NeedsGoalCut(what));
    }
    let network = match (&settings.model, &job.learner) {
        (PlannerModel::Fixed(m), _) => Some((m.0.clone(), m.1.clone())),
        (PlannerModel::Learner, Some(m)) => Some(m.clone()),
        _ => None,
    };
    if network.is_none() && matches!(kind, PlannerKind::Backprop | PlannerKind::Cem) {
        return Err(PlannerError::NoModel(kind.name()));
    }
    let view = match &network {
        Some((_, config)) => {
            crate::plan::driver::check_model_matches(config, &scene.file)
                .map_err(|e| PlannerError::OtherCamera(e.to_string()))?;
            StateView::of(config)
        }
        // No network: states at the camera's own size.
        None => StateView {
            size: [job.initial.height as usize, job.initial.width as usize],
            ..StateView::of(&NetworkConfig::Paper(EmdConfig::new()))
        },
    };
    Ok((network, view))
}

/// The goal frame and, for a goal cut, the piece volumes it leaves (m^3),
/// made in the twin's first branch.
fn make_goal(
    w: &mut WhatIf,
    goal: &PlanGoal,
    settle: f64,
) -> Result<(Arc<Frame>, Option<Vec<f64>>), PlannerError> {
    match goal {
        PlanGoal::Frame(f) => Ok((f.clone(), None)),
        PlanGoal::Cut(m) => {
            let run = w.branch().map_err(PlannerError::Snapshot)?;
            match run.cut(*m, settle) {
                Ok(_) => {}
                Err(Infeasible::Misses { .. }) => return Err(PlannerError::GoalMisses),
                Err(e) => return Err(PlannerError::GoalCut(e)),
            }
            let c = WhatIf::capture(run, "goal").map_err(PlannerError::Capture)?;
            Ok((c.frame, Some(c.volumes)))
        }
    }
}

/// The schedule's system: moves the current request on by one update.
fn drive(world: &mut World) {
    world.resource_scope(|world, mut d: Mut<Driver>| {
        d.update += 1;
        let update = d.update;
        let requests: Vec<PlanRequest> = {
            let messages = world.resource::<Messages<PlanRequest>>();
            let Driver { requests, .. } = &mut *d;
            requests.read(messages).cloned().collect()
        };
        d.queue.extend(requests.into_iter().map(|r| (r, update)));
        let frames: Vec<FrameCaptured> = {
            let messages = world.resource::<Messages<FrameCaptured>>();
            let Driver { frames, .. } = &mut *d;
            frames.read(messages).cloned().collect()
        };
        if d.phase.is_none() && !d.queue.is_empty() {
            d.phase = Some(Phase::Resting(update));
        }
        if let Some(phase) = d.phase.take() {
            d.phase = step_phase(world, &mut d, phase, &frames);
            if d.phase.is_none() {
                d.queue.pop_front();
            }
        }
        world.resource_mut::<PlannerStatus>().pending = d.queue.len();
    });
}

/// Steps since the scene's `seconds` of simulated time began, as
/// [`SceneRun::settle`](crate::engine::run::SceneRun::settle) counts them.
fn settle_steps(world: &World, seconds: f64) -> u64 {
    let dt = world.resource::<ActiveScene>().0.file.world.physics.dt;
    (seconds / dt).ceil() as u64
}

/// The next phase of the current request after this update (`None`: it is
/// answered).
fn step_phase(world: &mut World, d: &mut Driver, phase: Phase, frames: &[FrameCaptured]) -> Option<Phase> {
    let update = d.update;
    let (request, started) = d.queue.front().cloned()?;
    let settle = settle_steps(world, d.settle_seconds);
    let resting = world.resource::<Physics>().all_asleep();
    match phase {
        Phase::Resting(from) => {
            if !resting && update - from < settle {
                return Some(Phase::Resting(from));
            }
            let name = format!("plan{}_initial", request.id);
            world.write_message(RequestCapture { name: name.clone(), step: None });
            Some(Phase::Initial(name))
        }
        Phase::Initial(name) => {
            let Some(f) = frames.iter().find(|f| f.name == name) else {
                return Some(Phase::Initial(name));
            };
            let initial = f.frame.clone();
            match send_job(world, d, &request, initial.clone()) {
                Ok(()) => Some(Phase::Planning(initial)),
                Err(e) => fail(world, request.id, e),
            }
        }
        Phase::Planning(initial) => {
            let answer = match d.answers.get_mut() {
                Ok(r) => r.try_recv(),
                Err(_) => Err(TryRecvError::Disconnected),
            };
            match answer {
                Err(TryRecvError::Empty) => Some(Phase::Planning(initial)),
                Err(TryRecvError::Disconnected) => fail(world, request.id, PlannerError::Stopped),
                Ok(Err(e)) => fail(world, request.id, e),
                Ok(Ok(planned)) => {
                    let cut = d.next_cut;
                    d.next_cut += 1;
                    let strokes = world.resource::<KnifeMotion>().strokes_finished;
                    world.write_message(RequestCut { manipulation: planned.cut, cut });
                    Some(Phase::Cutting(Box::new(planned), initial, strokes))
                }
            }
        }
        Phase::Cutting(planned, initial, strokes) => {
            let motion = world.resource::<KnifeMotion>();
            let cut = d.next_cut - 1;
            if let Some((c, reason)) = &motion.last_rejected
                && *c == cut
            {
                let reason = format!("the planned cut was not made: {reason}");
                return fail_with(world, request.id, reason);
            }
            if motion.strokes_finished > strokes {
                return Some(Phase::Settling(planned, initial, update));
            }
            Some(Phase::Cutting(planned, initial, strokes))
        }
        Phase::Settling(planned, initial, from) => {
            if !resting && update - from < settle {
                return Some(Phase::Settling(planned, initial, from));
            }
            let name = format!("plan{}_result", request.id);
            world.write_message(RequestCapture { name: name.clone(), step: None });
            Some(Phase::Result(planned, initial, name))
        }
        Phase::Result(planned, initial, name) => {
            let Some(f) = frames.iter().find(|f| f.name == name) else {
                return Some(Phase::Result(planned, initial, name));
            };
            let result = f.frame.clone();
            report(world, d, &request, started, *planned, &initial, result);
            None
        }
    }
}

/// Copies the world and hands the planner's thread the job.
fn send_job(
    world: &mut World,
    d: &Driver,
    request: &PlanRequest,
    initial: Arc<Frame>,
) -> Result<(), PlannerError> {
    let snapshot = WorldSnapshot::take(world).map_err(PlannerError::Snapshot)?;
    let learner = if d.uses_learner {
        world.get_resource::<LearnerWeights>().and_then(LearnerWeights::latest)
    } else {
        None
    };
    let job = Job { snapshot, initial, goal: request.goal.clone(), seed: d.seed + request.id, learner };
    d.jobs.as_ref().ok_or(PlannerError::Stopped)?.send(job).map_err(|_| PlannerError::Stopped)
}

/// Judges the executed result against the goal and sends [`PlanExecuted`].
fn report(
    world: &mut World,
    d: &Driver,
    request: &PlanRequest,
    started: u64,
    planned: Planned,
    initial: &Frame,
    result: Arc<Frame>,
) {
    let view = &planned.state;
    let states = view.state(initial).and_then(|s0| {
        let s1 = view.state(&planned.goal)?;
        Ok((s0, s1, view.state(&result)?))
    });
    let (s0, s1, sr) = match states {
        Ok(s) => s,
        Err(e) => {
            fail(world, request.id, e);
            return;
        }
    };
    let (loss, initial_loss) = (mse(&sr, &s1), mse(&s0, &s1));
    let success = planned.goal_volumes.as_ref().map(|goal| {
        let mut q = world.query::<&crate::engine::fragment::Fragment>();
        let mut volumes: Vec<(crate::engine::fragment::FragmentId, f64)> =
            q.iter(world).map(|f| (f.id, f.volume)).collect();
        volumes.sort_by_key(|(id, _)| *id);
        let executed: Vec<f64> = volumes.into_iter().map(|(_, v)| v).collect();
        volume_fractions_match(&executed, goal, 0.05) && loss < initial_loss
    });
    let mut status = world.resource_mut::<PlannerStatus>();
    status.executed += 1;
    status.succeeded += u64::from(success == Some(true));
    world.write_message(PlanExecuted {
        id: request.id,
        planner: d.planner,
        plan: planned.cut,
        loss,
        initial_loss,
        planned_loss: planned.planned_loss,
        success,
        seconds: planned.seconds,
        evaluations: planned.evaluations,
        updates: d.update - started,
        result,
    });
}

/// Answers the current request with [`PlanFailed`].
fn fail(world: &mut World, id: u64, e: PlannerError) -> Option<Phase> {
    fail_with(world, id, e.to_string())
}

fn fail_with(world: &mut World, id: u64, reason: String) -> Option<Phase> {
    tracing::warn!(id, "a plan request failed: {reason}");
    world.resource_mut::<PlannerStatus>().failed += 1;
    world.write_message(PlanFailed { id, reason });
    None
}
