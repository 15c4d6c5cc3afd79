//! Runs a scene's script: one step at a time, each a request to the other
//! plugins (a cut to the knife, an export to the writer) or a settle of the
//! physics, advancing when the step's work is done.

use crate::core::exit::ExitKind;
use crate::core::manipulation::Infeasible;
use crate::core::scene::Step;
use crate::core::shared::Shared;
use crate::engine::capture::{CaptureError, CaptureFailed, RequestCapture};
use crate::engine::export::{ExportError, ExportFailed, RequestExport};
use crate::engine::knife::{CutRejected, RequestCut, StrokeFinished};
use crate::engine::physics::{Physics, PhysicsHealth, SimClock};
use crate::engine::schedule::{MandolineStep, MandolineSystems};
use crate::engine::stage::{ActiveScene, SpawnErrors};
use bevy_app::prelude::*;
use bevy_ecs::prelude::*;
use bevy_ecs::system::SystemParam;

/// Adds the [`ScriptRunner`] for the active scene's script.
#[derive(Default)]
pub struct ScriptPlugin;

impl Plugin for ScriptPlugin {
    fn build(&self, app: &mut App) {
        app.init_resource::<ScriptRunner>()
            .add_message::<RequestGenerate>()
            .add_message::<GenerateFinished>()
            .add_systems(Startup, load_script)
            .add_systems(MandolineStep, advance_script.in_set(MandolineSystems::Script));
    }
}

/// Why a script stopped early.
#[derive(Clone, Debug, PartialEq, thiserror::Error)]
#[non_exhaustive]
pub enum ScriptError {
    /// A cut was rejected before simulation.
    #[error("script[{step}]: the cut is infeasible: {reason}")]
    Infeasible {
        /// Step index.
        step: usize,
        /// Why.
        reason: Infeasible,
    },
    /// An export could not be written.
    #[error("script[{step}]: {cause}")]
    Export {
        /// Step index.
        step: usize,
        /// What went wrong.
        cause: Shared<ExportError>,
    },
    /// A capture could not be rendered or written.
    #[error("{}capture failed: {cause}", step.map(|s| format!("script[{s}]: ")).unwrap_or_default())]
    Capture {
        /// Step index, if a script step asked.
        step: Option<usize>,
        /// What went wrong.
        cause: Shared<CaptureError>,
    },
    /// A planned cut could not be planned or made.
    #[error("script[{step}]: PlanCut: {cause}")]
    Plan {
        /// Step index.
        step: usize,
        /// What went wrong and how to fix it (the driver's error).
        cause: StepCause,
    },
    /// A data-set generation failed.
    #[error("script[{step}]: data generation failed: {cause}")]
    Generate {
        /// Step index.
        step: usize,
        /// What went wrong (the generator's error).
        cause: StepCause,
    },
    /// An ingredient could not be built.
    #[error("{0}")]
    Spawn(String),
    /// The simulation failed (a NaN, an exploding speed, a piece in or off
    /// the board): the script stops at the step that was running.
    #[error("script[{step}]: physics failed at {time:.3} s simulated: {}", notes.join("; "))]
    Physics {
        /// Step index running when it failed.
        step: usize,
        /// Simulated time, seconds.
        time: f64,
        /// One note per failure seen.
        notes: Vec<String>,
    },
}

impl ScriptError {
    /// The exit code of a command that this error stops ([`ExitKind`]).
    pub fn exit_kind(&self) -> ExitKind {
        match self {
            Self::Physics { .. } => ExitKind::Physics,
            Self::Infeasible { .. }
            | Self::Export { .. }
            | Self::Capture { .. }
            | Self::Plan { .. }
            | Self::Generate { .. }
            | Self::Spawn(_) => ExitKind::Script,
        }
    }
}

/// Where the script is.
#[derive(Clone, Debug, PartialEq, Default)]
pub enum ScriptStatus {
    /// Steps remain.
    #[default]
    Running,
    /// Every step ran.
    Finished,
    /// A step failed; the script stopped there.
    Failed(ScriptError),
}

#[derive(Clone, Copy, Debug, PartialEq, Default)]
enum Waiting {
    #[default]
    Nothing,
    Cut(u32),
    Settle {
        until: f64,
    },
    Generate,
    Plan,
}

/// Asks for a data set to be generated from a config file (a path relative
/// to the scene file's folder).
#[derive(Message, Clone, Debug)]
pub struct RequestGenerate {
    /// The generation config.
    pub config: String,
    /// Script step that asked, if any.
    pub step: Option<usize>,
}

/// A generation ended: a one-line summary, or what went wrong.
#[derive(Message, Clone, Debug)]
pub struct GenerateFinished {
    /// Script step that asked, if any.
    pub step: Option<usize>,
    /// A one-line summary, or why it failed.
    pub result: Result<String, GenerateFailure>,
}

/// Why a step failed, as the error of the code that ran it (a higher
/// wing's, which the script cannot name: downcast [`StepCause::error`] to
/// read it), or a sentence for the user.
#[derive(Clone, Debug)]
pub struct StepCause(pub std::sync::Arc<dyn std::error::Error + Send + Sync>);

impl StepCause {
    /// The cause `e`.
    pub fn new(e: impl std::error::Error + Send + Sync + 'static) -> Self {
        Self(std::sync::Arc::new(e))
    }

    /// A sentence for the user, with no error behind it.
    pub fn message(message: impl Into<String>) -> Self {
        Self::new(Message(message.into()))
    }

    /// The error.
    pub fn error(&self) -> &(dyn std::error::Error + Send + Sync + 'static) {
        &*self.0
    }
}

impl std::fmt::Display for StepCause {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        self.0.fmt(f)
    }
}

/// Two causes are equal when they are the same error, or say the same.
impl PartialEq for StepCause {
    fn eq(&self, other: &Self) -> bool {
        std::sync::Arc::ptr_eq(&self.0, &other.0) || self.0.to_string() == other.0.to_string()
    }
}

/// A step's failure that is a sentence for the user.
#[derive(Debug, thiserror::Error)]
#[error("{0}")]
struct Message(String);

/// Why a generation failed: the generating code's own error, kept whole
/// (`mandoline::lab::generate::GenerateStepError` for [`crate::engine::dataset`]'s
/// plugin; downcast to read it).
pub type GenerateFailure = std::sync::Arc<dyn std::error::Error + Send + Sync>;

/// Present when something runs [`Step::Generate`] steps
/// (`mandoline::lab::generate::DatasetPlugin` inserts it). Without it a Generate
/// step fails with a clear error rather than wait forever.
#[derive(Resource, Clone, Copy, Debug, Default)]
pub struct Generator;

/// Why a PlanCut step cannot run in a world with no [`PlanDriver`].
pub const NO_PLAN_DRIVER: &str = "PlanCut steps are run by a SceneRun with a PlanCut driver (mandoline::lab::run_scene::scene_run adds one, as the `mandoline <scene>` command does); this app has none";

/// Present when something drives [`Step::PlanCut`] steps (a SceneRun with a
/// PlanCut driver inserts it): planning needs a second world, which the schedule cannot build
/// from inside. Without it a PlanCut step fails with a clear error rather
/// than wait forever.
#[derive(Resource, Clone, Copy, Debug, Default)]
pub struct PlanDriver;

/// The script and its progress.
#[derive(Resource, Clone, Debug, Default)]
pub struct ScriptRunner {
    steps: Vec<Step>,
    next: usize,
    waiting: Waiting,
    cuts: u32,
    /// Running, finished or failed.
    pub status: ScriptStatus,
}

impl ScriptRunner {
    /// A runner for `steps`.
    pub fn new(steps: Vec<Step>) -> Self {
        Self { steps, ..Default::default() }
    }

    /// Index of the step being run (or the number of steps when done).
    pub fn current_step(&self) -> usize {
        self.next
    }

    /// Whether the script has stopped (finished or failed).
    pub fn is_done(&self) -> bool {
        self.status != ScriptStatus::Running
    }

    /// The PlanCut step waiting for its driver, if any: (step index, spec).
    pub fn pending_plan(&self) -> Option<(usize, crate::core::scene::PlanCutSpec)> {
        match (self.waiting, self.steps.get(self.next)) {
            (Waiting::Plan, Some(Step::PlanCut(p))) if !self.is_done() => Some((self.next, p.clone())),
            _ => None,
        }
    }

    /// The driver made the pending PlanCut (`Ok`) or could not: the script
    /// goes on with the next step, or stops with the error.
    pub fn plan_done(&mut self, result: Result<(), ScriptError>) {
        if !matches!(self.waiting, Waiting::Plan) {
            return;
        }
        self.waiting = Waiting::Nothing;
        match result {
            Ok(()) => self.next += 1,
            Err(e) => self.status = ScriptStatus::Failed(e),
        }
    }
}

fn load_script(mut runner: ResMut<ScriptRunner>, scene: Res<ActiveScene>) {
    if runner.steps.is_empty() {
        runner.steps = scene.0.file.script.clone();
    }
}

/// What the script asks of the other plugins.
#[derive(SystemParam)]
struct Requests<'w> {
    cuts: MessageWriter<'w, RequestCut>,
    exports: MessageWriter<'w, RequestExport>,
    captures: MessageWriter<'w, RequestCapture>,
    generations: MessageWriter<'w, RequestGenerate>,
}

/// What the other plugins answer the script.
#[derive(SystemParam)]
struct Replies<'w, 's> {
    capture_failed: MessageReader<'w, 's, CaptureFailed>,
    generated: MessageReader<'w, 's, GenerateFinished>,
    rejected: MessageReader<'w, 's, CutRejected>,
    finished: MessageReader<'w, 's, StrokeFinished>,
    export_failed: MessageReader<'w, 's, ExportFailed>,
}

/// The simulation's state as the script sees it.
#[derive(SystemParam)]
struct Simulation<'w> {
    clock: Res<'w, SimClock>,
    physics: Res<'w, Physics>,
    health: Res<'w, PhysicsHealth>,
}

fn advance_script(
    mut runner: ResMut<ScriptRunner>,
    mut requests: Requests,
    mut replies: Replies,
    spawn_errors: Option<Res<SpawnErrors>>,
    drivers: (Option<Res<PlanDriver>>, Option<Res<Generator>>),
    sim: Simulation,
) {
    let (driver, generator) = drivers;
    let Simulation { clock, physics, health } = &sim;
    if runner.is_done() {
        return;
    }
    if let Some(e) = script_failure(&runner, clock, health, spawn_errors.as_deref(), &mut replies) {
        runner.status = ScriptStatus::Failed(e);
        return;
    }
    if !wait_is_over(&mut runner, &mut replies, clock, physics) {
        return;
    }
    runner.waiting = Waiting::Nothing;
    start_steps(&mut runner, &mut requests, clock, [driver.is_some(), generator.is_some()]);
}

/// Why the script fails now, if it does: the physics failed, a piece could
/// not be spawned, an export or a capture failed.
fn script_failure(
    runner: &ScriptRunner,
    clock: &SimClock,
    health: &PhysicsHealth,
    spawn_errors: Option<&SpawnErrors>,
    replies: &mut Replies<'_, '_>,
) -> Option<ScriptError> {
    if !health.is_ok() {
        let step = runner.next.min(runner.steps.len().saturating_sub(1));
        return Some(ScriptError::Physics { step, time: clock.time, notes: health.notes.clone() });
    }
    if let Some(e) = spawn_errors {
        return Some(ScriptError::Spawn(e.0.join("; ")));
    }
    if let Some(f) = replies.export_failed.read().next() {
        return Some(ScriptError::Export { step: f.step, cause: f.cause.clone() });
    }
    if let Some(f) = replies.capture_failed.read().next() {
        return Some(ScriptError::Capture { step: f.step, cause: f.cause.clone() });
    }
    None
}

/// Whether the step the script waits on is done (a cut's stroke, a
/// settle, a generation; a plan is resumed by its driver). A step that
/// failed fails the script, and is not done.
fn wait_is_over(
    runner: &mut ScriptRunner,
    replies: &mut Replies<'_, '_>,
    clock: &SimClock,
    physics: &Physics,
) -> bool {
    let rejections: Vec<CutRejected> = replies.rejected.read().cloned().collect();
    let strokes: Vec<u32> = replies.finished.read().map(|f| f.cut).collect();
    match runner.waiting {
        Waiting::Cut(cut) => {
            if let Some(r) = rejections.into_iter().find(|r| r.cut == cut) {
                let step = runner.next;
                runner.status = ScriptStatus::Failed(ScriptError::Infeasible { step, reason: r.reason });
                return false;
            }
            if !strokes.contains(&cut) {
                return false;
            }
            runner.next += 1;
        }
        Waiting::Settle { until } => {
            if clock.time + 1e-12 < until && !physics.all_asleep() {
                return false;
            }
            runner.next += 1;
        }
        Waiting::Generate => {
            let step = runner.next;
            match replies.generated.read().find(|g| g.step == Some(step)).map(|g| g.result.clone()) {
                None => return false,
                Some(Err(cause)) => {
                    let cause = StepCause(cause);
                    runner.status = ScriptStatus::Failed(ScriptError::Generate { step, cause });
                    return false;
                }
                Some(Ok(_)) => runner.next += 1,
            }
        }
        // The driver resumes the script (ScriptRunner::plan_done).
        Waiting::Plan => return false,
        Waiting::Nothing => {}
    }
    true
}

/// Starts the script's steps until one has to wait; `[driver, generator]`:
/// whether a PlanCut driver and a generator are there to run those steps.
fn start_steps(
    runner: &mut ScriptRunner,
    requests: &mut Requests<'_>,
    clock: &SimClock,
    [driver, generator]: [bool; 2],
) {
    while runner.next < runner.steps.len() {
        let step = runner.next;
        match runner.steps[step].clone() {
            Step::Cut(manipulation) => {
                let cut = runner.cuts;
                runner.cuts += 1;
                requests.cuts.write(RequestCut { manipulation, cut });
                runner.waiting = Waiting::Cut(cut);
                return;
            }
            Step::Settle(seconds) => {
                runner.waiting = Waiting::Settle { until: clock.time + seconds };
                return;
            }
            Step::Export(name) => {
                requests.exports.write(RequestExport { name, step });
                runner.next += 1;
            }
            Step::Capture(name) => {
                requests.captures.write(RequestCapture { name, step: Some(step) });
                runner.next += 1;
            }
            Step::Generate(config) => {
                if !generator {
                    runner.status = ScriptStatus::Failed(ScriptError::Generate {
                        step,
                        cause: StepCause::message(
                            "Generate steps are run by mandoline::lab::generate::DatasetPlugin (mandoline::lab::run_scene::scene_run adds it, as the `mandoline <scene>` command does); add it to this app",
                        ),
                    });
                    return;
                }
                requests.generations.write(RequestGenerate { config, step: Some(step) });
                runner.waiting = Waiting::Generate;
                return;
            }
            Step::PlanCut(_) => {
                if !driver {
                    runner.status = ScriptStatus::Failed(ScriptError::Plan {
                        step,
                        cause: StepCause::message(NO_PLAN_DRIVER),
                    });
                    return;
                }
                runner.waiting = Waiting::Plan;
                return;
            }
        }
    }
    runner.status = ScriptStatus::Finished;
}
