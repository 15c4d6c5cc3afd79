//! Running a scene headless from start to end of its script, and the report
//! of what is left on the board.

pub mod what_if;

use crate::core::exit::ExitKind;
use crate::core::files::write_atomic;
use crate::core::manipulation::{CutChecker, Infeasible, Manipulation};
use crate::core::mesh::Mesh;
use crate::core::scene::{PlanCutSpec, Scene, SceneFile, Step, step_budget};
use crate::core::shared::Shared;
use crate::engine::capture::{
    ActiveRenderer, CaptureLog, CaptureSettings, contact_sheet, encode_png, render_scene,
};
use crate::engine::capture::{CaptureError, RequestCapture};
use crate::engine::cut::CutStats;
use crate::engine::export::{ExportError, ExportLog, ExportSettings, encode_scene};
use crate::engine::fragment::{Fragment, FragmentId, Material, Pose};
use crate::engine::knife::{KnifeMotion, RequestCut};
use crate::engine::physics::{
    BoardContact, Physics, PhysicsHealth, SimClock, board_contact, support_penetration,
};
use crate::engine::plugin::MandolinePlugins;
use crate::engine::render::{
    CameraModel, Frame, Lighting, RenderError, RenderScene, Renderer, RendererChoice, create_renderer,
    on_renderers_batched,
};
use crate::engine::script::{NO_PLAN_DRIVER, PlanDriver, ScriptError, ScriptRunner, ScriptStatus, StepCause};
use crate::engine::stage::ActiveScene;
use bevy_app::{App, Plugins};
use bevy_ecs::query::With;
use glam::DVec3;
use std::path::PathBuf;
use std::sync::Arc;
use what_if::WhatIf;

/// The longest a stroke of this scene's knife may take, seconds.
fn stroke_seconds(f: &SceneFile) -> f64 {
    crate::core::scene::stroke_seconds(&f.world.knife, &f.world.manipulation_ranges)
}

/// A headless world built from a scene, stepped until its script ends.
pub struct SceneRun {
    app: App,
    max_steps: u64,
    next_cut: u32,
    /// Plans made at the script's PlanCut steps, in order. A second world
    /// (a replay) makes these instead of planning again.
    plans: Vec<Manipulation>,
    /// A replay: it writes no files and plans nothing.
    replay: bool,
    /// What each PlanCut step did.
    plan_reports: Vec<PlanCutReport>,
    /// A world with no script: between captures, [`SceneRun::cut`] and
    /// [`SceneRun::settle`] run the step schedule alone
    /// ([`crate::engine::schedule::MandolineStep`]) instead of a whole
    /// `App::update`.
    scriptless: bool,
    /// What plans the cuts of the script's PlanCut steps (none: such a
    /// step fails, naming what to add).
    plan_cuts: Option<Box<dyn PlanCutDriver>>,
    /// The renderer kind captures use (second worlds' renderers are made
    /// the same, so that their frames are the same).
    choice: RendererChoice,
    /// Second worlds simulated at once.
    jobs: usize,
    /// Renderers of the further threads of second worlds, kept between
    /// PlanCut steps.
    helpers: Vec<Option<Box<dyn Renderer>>>,
}

/// Plans, makes and reports the cut of a [`Step::PlanCut`] in a live run
/// (a replay makes the recorded plan instead). [`SceneRun`] calls it when
/// the script reaches the step. An implementation captures the state with
/// [`SceneRun::capture`], may simulate candidate cuts in second worlds
/// ([`SceneRun::second_worlds`]), makes its cut with [`SceneRun::cut`]
/// and records it with [`SceneRun::record_plan`], so that later second
/// worlds make it too. `mandoline::plan::driver::ModelPlanCuts` plans with a
/// model or the simulator.
pub trait PlanCutDriver: Send {
    /// Runs the PlanCut at script step `step`.
    fn plan_cut(&mut self, run: &mut SceneRun, step: usize, spec: &PlanCutSpec) -> Result<(), ScriptError>;
}

/// One change to a world being built (plugins added, say).
type AppSetup = Box<dyn FnOnce(&mut App)>;

/// How a [`SceneRun`] is put together: the renderer, extra plugins (such as
/// `mandoline::lab::generate::DatasetPlugin` for Generate steps) and the PlanCut
/// driver. [`SceneRun::new`] is `SceneRun::builder(..).build()`.
pub struct SceneRunBuilder {
    scene: Scene,
    out_dir: PathBuf,
    renderer: Option<Box<dyn Renderer>>,
    choice: RendererChoice,
    jobs: usize,
    setup: Vec<AppSetup>,
    plan_cuts: Option<Box<dyn PlanCutDriver>>,
}

impl SceneRunBuilder {
    /// Captures with the renderer chosen by `choice`. It is made now when
    /// the script captures (or the GPU is asked for), so a missing GPU is an
    /// error here, before anything is simulated. Without this call captures
    /// use the GPU when an adapter exists, else the ray caster.
    pub fn renderer(mut self, choice: RendererChoice) -> Result<Self, RenderError> {
        let captures =
            self.scene.file.script.iter().any(|s| matches!(s, Step::Capture(_) | Step::PlanCut(_)));
        if captures || choice == RendererChoice::Gpu {
            self.renderer = Some(create_renderer(choice, Lighting::default())?);
        }
        self.choice = choice;
        Ok(self)
    }

    /// How many second worlds a PlanCut driver may simulate at once
    /// ([`SecondWorlds::outcomes`]; default: one per core). Each thread has
    /// its own world and renderer; the outcomes do not depend on it.
    pub fn jobs(mut self, jobs: usize) -> Self {
        self.jobs = jobs.max(1);
        self
    }

    /// Adds plugins to the world, after the [`MandolinePlugins`] group.
    pub fn plugins<M>(mut self, plugins: impl Plugins<M> + 'static) -> Self {
        self.setup.push(Box::new(move |app: &mut App| {
            app.add_plugins(plugins);
        }));
        self
    }

    /// Runs the script's PlanCut steps with `driver`.
    pub fn plan_cuts(mut self, driver: impl PlanCutDriver + 'static) -> Self {
        self.plan_cuts = Some(Box::new(driver));
        self
    }

    /// The world, built.
    pub fn build(self) -> SceneRun {
        SceneRun::build(self)
    }
}

/// What a [`Step::PlanCut`] did, written as `<name>.json`.
#[derive(Clone, Debug, PartialEq, serde::Serialize)]
pub struct PlanCutReport {
    /// Its name.
    pub name: String,
    /// Script step index.
    pub step: usize,
    /// The planner.
    pub planner: String,
    /// The cut that made the goal (board coordinates, metres, radians).
    pub goal_cut: [f64; 8],
    /// The cut planned and made, the same units.
    pub plan: [f64; 8],
    /// Distance from the goal cut's contact point to the planned plane, metres.
    pub plane_offset_m: f64,
    /// Angle between the goal's and the plan's cut planes, radians.
    pub normal_angle_rad: f64,
    /// The planner's loss at the plan.
    pub loss: f32,
    /// Loss evaluations (simulations for sim-cem).
    pub evaluations: usize,
    /// Candidates refused as cuts the knife cannot make.
    pub infeasible_candidates: usize,
    /// Wall time of planning, seconds.
    pub plan_seconds: f64,
    /// The goal's piece volumes, m^3, in id order.
    pub goal_volumes_m3: Vec<f64>,
    /// The executed plan's piece volumes, m^3.
    pub executed_volumes_m3: Vec<f64>,
    /// MSE (64x128 state, as the models see it) of the result to the goal.
    pub mse_result_to_goal: f64,
    /// The same for the initial state.
    pub mse_initial_to_goal: f64,
    /// Success (DESIGN.md, "Metrics"): the volume fractions match the goal's
    /// to within 0.05 and the result is closer to the goal than the initial state.
    pub success: bool,
}

/// Why a run stopped early.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum RunError {
    /// A script step failed (an infeasible cut, an export that could not be written).
    #[error(transparent)]
    Script(#[from] ScriptError),
    /// The script did not finish within the step budget.
    #[error(
        "the script did not finish within {steps} physics steps ({seconds:.1} s simulated); a step is waiting for something that never happens"
    )]
    Stalled {
        /// Steps taken.
        steps: u64,
        /// Seconds simulated.
        seconds: f64,
    },
}

impl RunError {
    /// The exit code of a command that this error stops ([`ExitKind`]).
    pub fn exit_kind(&self) -> ExitKind {
        match self {
            Self::Script(e) => e.exit_kind(),
            Self::Stalled { .. } => ExitKind::Script,
        }
    }
}

/// A scriptless world's simulated state, copied by [`SceneRun::snapshot`]
/// and put back by [`SceneRun::restore`].
#[derive(Clone)]
pub struct WorldSnapshot {
    fragments: Vec<FragmentState>,
    physics: crate::engine::physics::PhysicsSnapshot,
    ids: crate::engine::fragment::FragmentIds,
    stats: CutStats,
    health: PhysicsHealth,
    clock: SimClock,
    motion: KnifeMotion,
    knife_moves: Option<crate::engine::physics::KinematicMoves>,
    /// Lengths of the capture log's frames, files and failures.
    captures: (usize, usize, usize),
    next_cut: u32,
}

impl WorldSnapshot {
    /// A copy of `world`'s simulated state now (what [`SceneRun::snapshot`]
    /// copies), from any app with [`MandolinePlugins`] that has run its
    /// first update: a host's own world too. A script's progress is not
    /// part of it. [`SceneRun::restore`] puts it into a scriptless world of
    /// the same scene ([`what_if::WhatIf::twin`]). Its cut numbering
    /// starts at 0.
    pub fn take(world: &mut bevy_ecs::world::World) -> Result<Self, SnapshotError> {
        if !world.contains_resource::<Physics>() {
            return Err(SnapshotError::NotStarted);
        }
        if !world.resource::<KnifeMotion>().is_idle() {
            return Err(SnapshotError::KnifeBusy);
        }
        let mut q = world.query::<(
            &Fragment,
            &Material,
            &Pose,
            Option<&crate::engine::fragment::Velocity>,
            Option<&crate::engine::physics::BodyHandle>,
            Option<&crate::engine::physics::NoCollider>,
        )>();
        // Query order is the order every system meets the fragments in;
        // restore spawns them in it again.
        let fragments = q
            .iter(world)
            .map(|(f, m, p, v, b, n)| FragmentState {
                fragment: f.clone(),
                material: *m,
                pose: *p,
                velocity: v.copied(),
                body: b.copied(),
                no_collider: n.is_some(),
            })
            .collect();
        let mut knife = world
            .query_filtered::<&crate::engine::physics::KinematicMoves, With<crate::engine::knife::Knife>>();
        let knife_moves = knife.iter(world).next().cloned();
        let log = world.resource::<CaptureLog>();
        Ok(WorldSnapshot {
            fragments,
            physics: world.resource::<Physics>().snapshot(),
            ids: world.resource::<crate::engine::fragment::FragmentIds>().clone(),
            stats: world.resource::<CutStats>().clone(),
            health: world.resource::<PhysicsHealth>().clone(),
            clock: *world.resource::<SimClock>(),
            motion: world.resource::<KnifeMotion>().clone(),
            knife_moves,
            captures: (log.frames.len(), log.written.len(), log.failed.len()),
            next_cut: 0,
        })
    }
}

/// One fragment entity of a [`WorldSnapshot`].
#[derive(Clone)]
struct FragmentState {
    fragment: Fragment,
    material: Material,
    pose: Pose,
    velocity: Option<crate::engine::fragment::Velocity>,
    body: Option<crate::engine::physics::BodyHandle>,
    no_collider: bool,
}

/// Why a world cannot be copied or put back.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum SnapshotError {
    /// The world's script is still running, and a copy does not hold its
    /// progress.
    #[error(
        "the world's script is still running; only a world without a script (a replay, a data-set draw) or whose script has ended can be copied"
    )]
    Scripted,
    /// The world has not run its first update.
    #[error("the world has not started; step it once (or settle it) before copying it")]
    NotStarted,
    /// The knife is in the middle of a stroke.
    #[error("the knife is in the middle of a stroke; copy or restore the world between cuts")]
    KnifeBusy,
    /// A second branch was asked of a what-if world that was never copied.
    #[error("no copy of the world to put back: copy its start before branching more than once")]
    NoCopy,
}

impl SnapshotError {
    /// The exit code of a command that this error stops ([`ExitKind`]).
    pub fn exit_kind(&self) -> ExitKind {
        match self {
            // A caller's mistake, not the user's.
            Self::Scripted | Self::NotStarted | Self::KnifeBusy | Self::NoCopy => ExitKind::Failed,
        }
    }
}

/// What [`SceneRun::cut`] did.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct CutOutcome {
    /// Fragments split.
    pub splits: u32,
    /// Crossed fragments left whole (too thin a piece, a capping failure, ...).
    pub refused: u32,
    /// Whether every body came to rest within the settle time.
    pub rested: bool,
}

/// One fragment at the end of a run.
#[derive(Clone, Debug, PartialEq)]
pub struct FragmentReport {
    /// Its id.
    pub id: FragmentId,
    /// The fragment it was cut from.
    pub parent: Option<FragmentId>,
    /// The cut that made it.
    pub cut: Option<u32>,
    /// Name of the ingredient it comes from.
    pub ingredient: String,
    /// Volume, m^3.
    pub volume: f64,
    /// Centroid in board coordinates, metres.
    pub centroid: DVec3,
    /// World pose (bit-exact, for determinism checks).
    pub pose: Pose,
    /// Whether it rests on the board (above its surface, within its edges).
    pub on_board: bool,
    /// Lowest point above the board surface, metres (negative: below it).
    pub lowest: f64,
    /// Number of triangles.
    pub triangles: usize,
}

/// What a run did and left.
#[derive(Clone, Debug, PartialEq)]
pub struct RunReport {
    /// Scene name.
    pub scene: String,
    /// Final fragments, by id.
    pub fragments: Vec<FragmentReport>,
    /// Volume of the ingredients at the start, m^3.
    pub initial_volume: f64,
    /// What the CutSystem did.
    pub cuts: CutStats,
    /// Physics failures seen.
    pub health: PhysicsHealth,
    /// Simulated time, seconds, and steps.
    pub clock: SimClock,
    /// Files exported.
    pub exports: Vec<PathBuf>,
    /// Image files written by captures (and the contact sheet).
    pub captures: Vec<PathBuf>,
    /// The renderer captures used, if any capture was made.
    pub renderer: Option<String>,
}

impl RunReport {
    /// Total volume of the final fragments, m^3.
    pub fn final_volume(&self) -> f64 {
        self.fragments.iter().map(|f| f.volume).sum()
    }
}

impl SceneRun {
    /// Builds the world for `scene`; exports go to `out_dir`. Captures use
    /// the GPU when an adapter exists, else the ray caster. Its script may
    /// not hold Generate or PlanCut steps: see [`SceneRun::builder`].
    pub fn new(scene: Scene, out_dir: impl Into<PathBuf>) -> Self {
        Self::builder(scene, out_dir).build()
    }

    /// Like [`SceneRun::new`], with the renderer chosen by `choice`
    /// ([`SceneRunBuilder::renderer`]).
    pub fn with_renderer(
        scene: Scene,
        out_dir: impl Into<PathBuf>,
        choice: RendererChoice,
    ) -> Result<Self, RenderError> {
        Ok(Self::builder(scene, out_dir).renderer(choice)?.build())
    }

    /// A world for `scene` (exports go to `out_dir`) to put together.
    pub fn builder(scene: Scene, out_dir: impl Into<PathBuf>) -> SceneRunBuilder {
        SceneRunBuilder {
            scene,
            out_dir: out_dir.into(),
            renderer: None,
            choice: RendererChoice::Auto,
            jobs: std::thread::available_parallelism().map_or(1, |n| n.get()),
            setup: Vec::new(),
            plan_cuts: None,
        }
    }

    fn build(parts: SceneRunBuilder) -> Self {
        let SceneRunBuilder { scene, out_dir, renderer, choice, jobs, setup, plan_cuts } = parts;
        let f = &scene.file;
        let script_cuts = f.script.iter().filter(|s| matches!(s, Step::Cut(_))).count() as u32;
        let stroke = stroke_seconds(f);
        let budget: f64 = f.script.iter().map(|s| step_budget(s, f.world.physics.dt, stroke)).sum();
        let scriptless = f.script.is_empty();
        let mut app = App::new();
        app.add_plugins(MandolinePlugins::new(scene)).insert_resource(ExportSettings { out_dir });
        for add in setup {
            add(&mut app);
        }
        if plan_cuts.is_some() {
            app.insert_resource(PlanDriver);
        }
        if let Some(r) = renderer {
            app.insert_resource(ActiveRenderer(r));
        }
        app.finish();
        app.cleanup();
        Self {
            app,
            max_steps: budget as u64 + 10,
            next_cut: script_cuts,
            plans: Vec::new(),
            replay: false,
            plan_reports: Vec::new(),
            scriptless,
            plan_cuts,
            choice,
            jobs,
            helpers: Vec::new(),
        }
    }

    /// What the script's PlanCut steps did so far.
    pub fn plan_reports(&self) -> &[PlanCutReport] {
        &self.plan_reports
    }

    /// The scene this world was built from.
    pub fn scene(&self) -> &Scene {
        &self.app.world().resource::<ActiveScene>().0
    }

    /// The folder exports and captures are written to.
    pub fn out_dir(&self) -> PathBuf {
        self.app.world().resource::<ExportSettings>().out_dir.clone()
    }

    /// Records a file written beside the captures (it is listed in
    /// [`RunReport::captures`]).
    pub fn record_written(&mut self, path: PathBuf) {
        self.app.world_mut().resource_mut::<CaptureLog>().written.push(path);
    }

    /// Records the cut a [`PlanCutDriver`] planned and made, and its report:
    /// second worlds made later replay it.
    pub fn record_plan(&mut self, cut: Manipulation, report: PlanCutReport) {
        self.plans.push(cut);
        self.plan_reports.push(report);
    }

    /// Runs `f` with second worlds for the PlanCut at script step `step`:
    /// the scene replayed up to that step, then one cut. The renderer is
    /// lent to them meanwhile.
    pub fn second_worlds<R>(&mut self, step: usize, f: impl FnOnce(&mut SecondWorlds) -> R) -> R {
        let mut worlds = SecondWorlds {
            scene: self.scene().clone(),
            step,
            plans: self.plans.clone(),
            renderer: self.app.world_mut().remove_resource::<ActiveRenderer>().map(|r| r.0),
            helpers: std::mem::take(&mut self.helpers),
            choice: self.choice,
            jobs: self.jobs,
        };
        let result = f(&mut worlds);
        if let Some(r) = worlds.renderer {
            self.app.insert_resource(ActiveRenderer(r));
        }
        self.helpers = worlds.helpers;
        result
    }

    /// The app, for inspection or for adding systems.
    pub fn app(&mut self) -> &mut App {
        &mut self.app
    }

    /// One physics step.
    pub fn step(&mut self) {
        self.app.update();
    }

    /// Whether the first update, which runs the startup systems (the
    /// physics world, the kitchen, the ingredients, the knife), is done.
    fn started(&self) -> bool {
        self.app.world().contains_resource::<Physics>()
    }

    /// One physics step of a scriptless world, between captures: the step
    /// schedule alone, with the same system instances an update runs (so
    /// every message reader keeps one cursor). The host's other schedules
    /// (message rotation among them) wait for the next update, which loses
    /// nothing: messages stay until read. A world with a script, or one not
    /// started, takes a whole update.
    fn step_alone(&mut self) {
        if self.scriptless && self.started() {
            self.app.world_mut().run_schedule(crate::engine::schedule::MandolineStep);
        } else {
            self.app.update();
        }
    }

    /// Index of the script step running now, and the number of steps.
    pub fn progress(&self) -> (usize, usize) {
        let runner = self.app.world().resource::<ScriptRunner>();
        let total = self.app.world().resource::<ActiveScene>().0.file.script.len();
        (runner.current_step().min(total), total)
    }

    /// Steps until the script ends; `on_step` sees progress after each step.
    /// The world stays available (for [`SceneRun::export`]) afterwards.
    pub fn run(&mut self, mut on_step: impl FnMut(usize, usize)) -> Result<RunReport, RunError> {
        let mut steps = 0u64;
        loop {
            self.app.update();
            steps += 1;
            let pending = self.app.world().resource::<ScriptRunner>().pending_plan();
            if let Some((step, spec)) = pending {
                let result = self.plan_step(step, &spec);
                self.app.world_mut().resource_mut::<ScriptRunner>().plan_done(result);
            }
            let (at, total) = self.progress();
            on_step(at, total);
            let status = self.app.world().resource::<ScriptRunner>().status.clone();
            match status {
                ScriptStatus::Running => {}
                ScriptStatus::Finished => break,
                ScriptStatus::Failed(e) => return Err(e.into()),
            }
            if steps > self.max_steps {
                let clock = *self.app.world().resource::<SimClock>();
                return Err(RunError::Stalled { steps: clock.steps, seconds: clock.time });
            }
        }
        // An export or capture requested by the last step is done in that same update.
        if let Some((step, cause)) = self.app.world().resource::<ExportLog>().failed.first().cloned() {
            return Err(ScriptError::Export { step, cause }.into());
        }
        if let Some((step, cause)) = self.app.world().resource::<CaptureLog>().failed.first().cloned() {
            return Err(ScriptError::Capture { step, cause }.into());
        }
        self.write_contact_sheet()?;
        Ok(self.report())
    }

    /// Writes every capture of the run into `contact_sheet.png` in the output
    /// folder (nothing when there was no capture).
    fn write_contact_sheet(&mut self) -> Result<(), RunError> {
        if self.replay {
            return Ok(());
        }
        let world = self.app.world_mut();
        let log = world.resource::<CaptureLog>();
        let frames: Vec<&Frame> = log.frames.iter().map(|(_, f)| f.as_ref()).collect();
        let Some(sheet) = contact_sheet(&frames) else {
            return Ok(());
        };
        let path = world.resource::<ExportSettings>().out_dir.join("contact_sheet.png");
        let failed = |e| ScriptError::Capture { step: None, cause: Shared::new(e) };
        let bytes = encode_png(&sheet).map_err(|e| failed(CaptureError::Picture(e)))?;
        write_atomic(&path, &bytes).map_err(|e| failed(CaptureError::Write(e)))?;
        world.resource_mut::<CaptureLog>().written.push(path);
        Ok(())
    }

    /// Steps until every body sleeps, for at most `max_seconds` of simulated
    /// time; returns whether everything came to rest.
    pub fn settle(&mut self, max_seconds: f64) -> bool {
        let dt = self.app.world().resource::<ActiveScene>().0.file.world.physics.dt;
        let steps = (max_seconds / dt).ceil() as u64;
        for _ in 0..steps {
            self.step_alone();
            if self.app.world().resource::<Physics>().all_asleep() {
                return true;
            }
        }
        false
    }

    /// Makes one cut now: requests it, steps through the stroke, then settles
    /// for at most `settle_seconds`. Returns how the cut went.
    pub fn cut(&mut self, manipulation: Manipulation, settle_seconds: f64) -> Result<CutOutcome, Infeasible> {
        let world = self.app.world_mut();
        // Cuts made here are numbered after the script's own.
        let cut = self.next_cut;
        self.next_cut += 1;
        let before = world.resource::<CutStats>().clone();
        let strokes = world.resource::<KnifeMotion>().strokes_finished;
        world.write_message(RequestCut { manipulation, cut });
        let file = &world.resource::<ActiveScene>().0.file;
        let stroke_steps = (stroke_seconds(file) / file.world.physics.dt).ceil() as u64 + 1;
        let stroke = crate::phase!("knife stroke");
        for _ in 0..stroke_steps {
            self.step_alone();
            let motion = self.app.world().resource::<KnifeMotion>();
            if let Some((c, reason)) = &motion.last_rejected
                && *c == cut
            {
                return Err(reason.clone());
            }
            if motion.strokes_finished > strokes {
                break;
            }
        }
        drop(stroke);
        let rested = {
            let _phase = crate::phase!("settle after a cut");
            self.settle(settle_seconds)
        };
        let after = self.app.world().resource::<CutStats>();
        Ok(CutOutcome {
            splits: after.splits - before.splits,
            refused: after.refused.values().sum::<u32>() - before.refused.values().sum::<u32>(),
            rested,
        })
    }

    /// Captures a frame now (through the schedule's capture messages) and
    /// returns it; `name` names its files if the writers are on.
    pub fn capture(&mut self, name: &str) -> Result<Arc<Frame>, ScriptError> {
        let _phase = crate::phase!("capture");
        let world = self.app.world_mut();
        let before = world.resource::<CaptureLog>().frames.len();
        world.write_message(RequestCapture { name: name.to_string(), step: None });
        self.app.update();
        let log = self.app.world().resource::<CaptureLog>();
        if let Some((_, cause)) = log.failed.last() {
            return Err(ScriptError::Capture { step: None, cause: cause.clone() });
        }
        log.frames
            .get(before)
            .map(|(_, f)| f.clone())
            .ok_or_else(|| ScriptError::Capture { step: None, cause: Shared::new(CaptureError::NoFrame) })
    }

    /// What the camera would draw now: the kitchen and every fragment, as
    /// world-space triangles, with the scene's camera.
    pub fn render_scene(&mut self) -> (RenderScene, CameraModel) {
        let world = self.app.world_mut();
        let scene = world.resource::<ActiveScene>().0.clone();
        let mut q = world.query::<(&Fragment, &Pose, &Material)>();
        let list: Vec<_> = q.iter(world).collect();
        let camera = CameraModel::from_spec(&scene.file.world.camera, &scene.file.world.kitchen);
        (render_scene(&scene, &list), camera)
    }

    /// The fragments now, their meshes in board coordinates, in id order.
    pub fn fragments_on_board(&mut self) -> Vec<(FragmentId, f64, Mesh)> {
        let world = self.app.world_mut();
        let origin = world.resource::<ActiveScene>().0.file.world.kitchen.board_origin();
        let mut list: Vec<(FragmentId, f64, Mesh)> = world
            .query::<(&Fragment, &Pose)>()
            .iter(world)
            .map(|(f, p)| (f.id, f.volume, f.mesh.map_positions(|q| p.transform_point(q) - origin)))
            .collect();
        list.sort_by_key(|(id, _, _)| *id);
        list
    }

    /// Whether the world can be copied: it has no script, or its script
    /// has ended (a second world replayed up to a PlanCut step).
    fn branchable(&self) -> bool {
        self.scriptless || self.app.world().get_resource::<ScriptRunner>().is_some_and(ScriptRunner::is_done)
    }

    /// A copy of this world's simulated state now: every fragment (mesh,
    /// pose, velocity, colours, body), the rapier world, the knife, the
    /// fragment-id counter, the cut and health counts, the clock and the
    /// cut numbering. [`SceneRun::restore`] puts it back, so that one
    /// replayed state can branch into many cuts without replaying it for
    /// each. Only a world without a script, or whose script has ended,
    /// and whose knife is idle can be copied: a script's or a stroke's
    /// progress is not part of the copy.
    pub fn snapshot(&mut self) -> Result<WorldSnapshot, SnapshotError> {
        if !self.branchable() {
            return Err(SnapshotError::Scripted);
        }
        if !self.started() {
            return Err(SnapshotError::NotStarted);
        }
        let mut snapshot = WorldSnapshot::take(self.app.world_mut())?;
        snapshot.next_cut = self.next_cut;
        Ok(snapshot)
    }

    /// Puts the state `snapshot` copied back ([`SceneRun::snapshot`]):
    /// fragments made since are gone, those copied are back as they were
    /// (as new entities, met in the same order), and the world steps on
    /// exactly as it did from the copy. Captures taken since are dropped
    /// from the [`CaptureLog`].
    pub fn restore(&mut self, snapshot: &WorldSnapshot) -> Result<(), SnapshotError> {
        if !self.branchable() {
            return Err(SnapshotError::Scripted);
        }
        let world = self.app.world_mut();
        if !world.resource::<KnifeMotion>().is_idle() {
            return Err(SnapshotError::KnifeBusy);
        }
        let now: Vec<bevy_ecs::entity::Entity> =
            world.query_filtered::<bevy_ecs::entity::Entity, With<Fragment>>().iter(world).collect();
        for e in now {
            // Takes its body out of the rapier world, which is replaced next.
            world.despawn(e);
        }
        world.resource_mut::<Physics>().restore(&snapshot.physics);
        for f in &snapshot.fragments {
            let mut e = world.spawn((f.fragment.clone(), f.material, f.pose));
            if let Some(v) = f.velocity {
                e.insert(v);
            }
            if let Some(b) = f.body {
                e.insert(b);
            }
            if f.no_collider {
                e.insert(crate::engine::physics::NoCollider);
            }
        }
        world.insert_resource(snapshot.ids.clone());
        world.insert_resource(snapshot.stats.clone());
        world.insert_resource(snapshot.health.clone());
        world.insert_resource(snapshot.clock);
        world.insert_resource(snapshot.motion.clone());
        if let Some(moves) = &snapshot.knife_moves {
            let mut knife =
                world.query_filtered::<&mut crate::engine::physics::KinematicMoves, With<crate::engine::knife::Knife>>();
            for mut m in knife.iter_mut(world) {
                m.clone_from(moves);
            }
        }
        let mut log = world.resource_mut::<CaptureLog>();
        let (frames, written, failed) = snapshot.captures;
        log.frames.truncate(frames);
        log.written.truncate(written);
        log.failed.truncate(failed);
        self.next_cut = snapshot.next_cut;
        Ok(())
    }

    /// A [`CutChecker`] for the pieces as they lie now: judges candidate
    /// cuts exactly as the knife will, without touching the world.
    pub fn cut_checker(&mut self) -> CutChecker {
        let pieces =
            self.fragments_on_board().into_iter().map(|(id, _, mesh)| (u64::from(id.0), mesh)).collect();
        let file = &self.app.world().resource::<ActiveScene>().0.file;
        CutChecker {
            ranges: file.world.manipulation_ranges,
            knife: file.world.knife,
            min_thickness: file.world.physics.min_piece.thickness,
            pieces,
        }
    }

    /// Writes the fragments as they are now to `path` (`.glb`), atomically.
    pub fn export(&mut self, path: &std::path::Path) -> Result<(), ExportError> {
        let world = self.app.world_mut();
        let scene = world.resource::<ActiveScene>().0.clone();
        let mut q = world.query::<(&Fragment, &Pose, &Material)>();
        let list: Vec<_> = q.iter(world).collect();
        let bytes = encode_scene(&scene, &list)?;
        Ok(write_atomic(path, &bytes)?)
    }

    /// The state of the world now.
    pub fn report(&mut self) -> RunReport {
        let world = self.app.world_mut();
        let scene = world.resource::<ActiveScene>().0.clone();
        let k = scene.file.world.kitchen;
        let origin = k.board_origin();
        let mut fragments: Vec<FragmentReport> = world
            .query::<(&Fragment, &Pose)>()
            .iter(world)
            .map(|(f, pose)| {
                let centroid = pose.translation.as_dvec3() - origin;
                let lowest =
                    f.mesh.positions.iter().map(|p| pose.transform_point(*p).z).fold(f64::INFINITY, f64::min)
                        - origin.z;

                let ing = &scene.file.ingredients[f.lineage.ingredient];
                FragmentReport {
                    id: f.id,
                    parent: f.lineage.parent,
                    cut: f.lineage.cut,
                    ingredient: ing.name.clone().unwrap_or_else(|| ing.shape.kind().to_string()),
                    volume: f.volume,
                    centroid,
                    pose: *pose,
                    on_board: board_contact(
                        k.board_size,
                        centroid,
                        support_penetration(
                            &k,
                            f.mesh.positions.iter().map(|p| pose.transform_point(*p) - origin),
                        ),
                    ) == BoardContact::On,
                    lowest,
                    triangles: f.mesh.triangle_count(),
                }
            })
            .collect();
        fragments.sort_by_key(|f| f.id);
        let initial_volume = (0..scene.file.ingredients.len())
            .filter_map(|i| scene.ingredient_mesh(i).ok())
            .map(|m| m.volume())
            .sum();
        RunReport {
            scene: scene.file.name.clone(),
            fragments,
            initial_volume,
            cuts: world.resource::<CutStats>().clone(),
            health: world.resource::<PhysicsHealth>().clone(),
            clock: *world.resource::<SimClock>(),
            exports: world.resource::<ExportLog>().written.clone(),
            captures: world.resource::<CaptureLog>().written.clone(),
            renderer: world.resource::<CaptureLog>().renderer.clone(),
        }
    }
}

impl SceneRun {
    /// Runs the PlanCut at script step `step` (see [`Step::PlanCut`]). In a
    /// replay it makes the plan recorded by the live run, the same way.
    fn plan_step(&mut self, step: usize, spec: &PlanCutSpec) -> Result<(), ScriptError> {
        let err = |message: String| ScriptError::Plan { step, cause: StepCause::message(message) };
        if self.replay {
            let ordinal =
                self.scene().file.script[..step].iter().filter(|s| matches!(s, Step::PlanCut(_))).count();
            let m = *self.plans.get(ordinal).ok_or_else(|| err("a replay has no plan to make".into()))?;
            self.capture(&format!("{}_initial", spec.name))?;
            self.cut(m, spec.settle_seconds).map_err(|reason| ScriptError::Infeasible { step, reason })?;
            self.capture(&format!("{}_result", spec.name))?;
            return Ok(());
        }
        let Some(mut driver) = self.plan_cuts.take() else {
            return Err(err(NO_PLAN_DRIVER.into()));
        };
        let result = driver.plan_cut(self, step, spec);
        self.plan_cuts = Some(driver);
        result
    }
}

/// A replay's start, what the cut left, and the piece volumes (m^3); `None`
/// when the cut missed.
pub type ReplayOutcome = Option<(Arc<Frame>, Arc<Frame>, Vec<f64>)>;

/// Why a second world gave no outcome.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum SecondWorldError {
    /// Replaying the scene up to the step failed.
    #[error("the second world failed: {0}")]
    Run(#[source] RunError),
    /// A capture failed.
    #[error(transparent)]
    Capture(#[from] ScriptError),
    /// The knife cannot make the cut (other than missing every piece).
    #[error("the cut cannot be made: {0}")]
    Cut(#[source] Infeasible),
    /// A further thread's renderer could not be made.
    #[error("a renderer for a second world: {0}")]
    Render(#[source] RenderError),
    /// A thread simulating second worlds panicked.
    #[error("a thread simulating second worlds panicked")]
    Thread,
    /// The replayed world could not be copied or put back.
    #[error("cannot branch the second world: {0}")]
    Snapshot(#[source] SnapshotError),
    /// The replay that this cut's second world shared failed (the first
    /// of its cuts holds the error itself).
    #[error("the shared second world failed: {0}")]
    Branch(String),
}

impl SecondWorldError {
    /// The exit code of a command that this error stops ([`ExitKind`]).
    pub fn exit_kind(&self) -> ExitKind {
        match self {
            Self::Run(e) => e.exit_kind(),
            Self::Capture(e) => e.exit_kind(),
            Self::Cut(e) => e.exit_kind(),
            Self::Render(e) => e.exit_kind(),
            Self::Thread | Self::Snapshot(_) | Self::Branch(_) => ExitKind::Failed,
        }
    }
}

/// Second worlds ([`SceneRun::second_worlds`]): the scene replayed up to a
/// PlanCut step (its captures and exports left out, earlier plans made as
/// recorded), then one cut.
pub struct SecondWorlds {
    scene: Scene,
    step: usize,
    plans: Vec<Manipulation>,
    renderer: Option<Box<dyn Renderer>>,
    helpers: Vec<Option<Box<dyn Renderer>>>,
    choice: RendererChoice,
    jobs: usize,
}

impl SecondWorlds {
    /// The replayed start, what `cut` leaves (after settling) and the piece
    /// volumes; `None` if the cut misses every piece.
    pub fn outcome(&mut self, cut: Manipulation, settle: f64) -> Result<ReplayOutcome, SecondWorldError> {
        let mut one =
            replay_branched(&self.scene, self.step, &self.plans, &[cut], settle, &mut self.renderer)?;
        // One cut gives one outcome; an empty list would mean the replay
        // lost it, reported as the lost branch it is.
        one.pop()
            .unwrap_or_else(|| Err(SecondWorldError::Branch("the replay gave no outcome for the cut".into())))
    }

    /// [`SecondWorlds::outcome`] of each of `cuts`, on up to the run's
    /// `jobs` threads (the cuts dealt out in turn, each thread with its own
    /// world and renderer); each outcome is the same whichever thread made it.
    pub fn outcomes(
        &mut self,
        cuts: &[Manipulation],
        settle: f64,
    ) -> Result<Vec<ReplayOutcome>, SecondWorldError> {
        let threads = self.jobs.min(cuts.len()).max(1);
        while self.helpers.len() < threads - 1 {
            let r = create_renderer(self.choice, Lighting::default()).map_err(SecondWorldError::Render)?;
            self.helpers.push(Some(r));
        }
        let (scene, step, plans) = (&self.scene, self.step, &self.plans[..]);
        let renderers =
            std::iter::once(&mut self.renderer).chain(self.helpers.iter_mut()).take(threads).collect();
        // Each thread replays the scene once and branches from a copy of
        // it into its cuts (k mod threads).
        let slots = on_renderers_batched(cuts, renderers, |mine, renderer| {
            match replay_branched(scene, step, plans, mine, settle, renderer) {
                Ok(each) => each,
                // The replay itself failed: so does every one of its cuts,
                // as each replay would have (the first holds the error).
                Err(e) => {
                    let message = e.to_string();
                    let rest = (1..mine.len()).map(|_| Err(SecondWorldError::Branch(message.clone())));
                    std::iter::once(Err(e)).chain(rest).collect()
                }
            }
        });
        slots.into_iter().map(|s| s.unwrap_or(Err(SecondWorldError::Thread))).collect()
    }
}

/// Second worlds for each of `cuts` (what [`SecondWorlds::outcome`] gives
/// for each, with the same bytes): the scene is replayed once, copied, and
/// put back before each cut ([`WhatIf`]). `Err` when the replay itself
/// fails.
fn replay_branched(
    scene: &Scene,
    step: usize,
    plans: &[Manipulation],
    cuts: &[Manipulation],
    settle: f64,
    renderer: &mut Option<Box<dyn Renderer>>,
) -> Result<Vec<Result<ReplayOutcome, SecondWorldError>>, SecondWorldError> {
    WhatIf::with(replay_up_to(scene, step, plans), renderer, |w| {
        w.world().run(|_, _| {}).map_err(SecondWorldError::Run)?;
        let start = w.world().capture("start")?;
        if cuts.len() > 1 {
            w.copy_start().map_err(SecondWorldError::Snapshot)?;
        }
        w.branches(cuts, |run, cut| branch_outcome(run, start.clone(), *cut, settle))
            .map_err(SecondWorldError::Snapshot)
    })
}

/// The scene's second world before its replay: the script up to `step`
/// (captures and exports left out), earlier PlanCuts making `plans`.
fn replay_up_to(scene: &Scene, step: usize, plans: &[Manipulation]) -> SceneRun {
    let mut replayed = scene.clone();
    replayed.file.script = scene.file.script[..step]
        .iter()
        .filter(|s| !matches!(s, Step::Capture(_) | Step::Export(_)))
        .cloned()
        .collect();
    let mut run = SceneRun::builder(replayed, std::env::temp_dir()).build();
    run.replay = true;
    run.app.insert_resource(PlanDriver);
    run.plans = plans.to_vec();
    run.app.insert_resource(CaptureSettings { write_files: false, keep_frames: true });
    run
}

/// `cut` made in a replayed second world whose start is `start`.
fn branch_outcome(
    run: &mut SceneRun,
    start: Arc<Frame>,
    cut: Manipulation,
    settle: f64,
) -> Result<ReplayOutcome, SecondWorldError> {
    match run.cut(cut, settle) {
        Ok(_) => {}
        Err(Infeasible::Misses { .. }) => return Ok(None),
        Err(e) => return Err(SecondWorldError::Cut(e)),
    }
    let end = WhatIf::capture(run, "end")?;
    Ok(Some((start, end.frame, end.volumes)))
}
