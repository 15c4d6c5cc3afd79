//! Running a scene headless from start to end of its script, and the report
//! of what is left on the board.

use crate::capture::RequestCapture;
use crate::capture::{ActiveRenderer, CaptureLog, contact_sheet, encode_png, render_scene};
use crate::cut::CutStats;
use crate::export::{ExportError, ExportLog, ExportSettings, encode_scene, write_atomic};
use crate::fragment::{Fragment, FragmentId, Material, Pose};
use crate::kitchen::ActiveScene;
use crate::knife::{KnifeMotion, RequestCut};
use crate::manipulation::{Infeasible, Manipulation};
use crate::mesh::Mesh;
use crate::physics::{BoardContact, Physics, PhysicsHealth, SimClock, board_contact, support_penetration};
use crate::plugin::MandolinePlugins;
use crate::render::{
    CameraModel, Frame, Lighting, RenderError, RenderScene, Renderer, RendererChoice, create_renderer,
};
use crate::scene::{MAX_INGREDIENT_HEIGHT, Scene, SceneFile, Step, step_budget};
use crate::script::{ScriptError, ScriptRunner, ScriptStatus};
use bevy_app::App;
use glam::DVec3;
use std::path::PathBuf;
use std::sync::Arc;

/// The longest a stroke of this scene's knife may take, seconds.
fn stroke_seconds(f: &SceneFile) -> f64 {
    f.knife.stroke_time_budget(&f.manipulation_ranges, MAX_INGREDIENT_HEIGHT)
}

/// A headless world built from a scene, stepped until its script ends.
pub struct SceneRun {
    app: App,
    max_steps: u64,
    next_cut: u32,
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
    /// the GPU when an adapter exists, else the ray caster.
    pub fn new(scene: Scene, out_dir: impl Into<PathBuf>) -> Self {
        Self::build(scene, out_dir.into(), None)
    }

    /// Like [`SceneRun::new`], with the renderer chosen by `choice`. It is
    /// made now when the script captures (or the GPU is asked for), so a
    /// missing GPU is an error here, before anything is simulated.
    pub fn with_renderer(
        scene: Scene,
        out_dir: impl Into<PathBuf>,
        choice: RendererChoice,
    ) -> Result<Self, RenderError> {
        let captures = scene.file.script.iter().any(|s| matches!(s, Step::Capture(_)));
        let renderer = if captures || choice == RendererChoice::Gpu {
            Some(create_renderer(choice, Lighting::default())?)
        } else {
            None
        };
        Ok(Self::build(scene, out_dir.into(), renderer))
    }

    fn build(scene: Scene, out_dir: PathBuf, renderer: Option<Box<dyn Renderer>>) -> Self {
        let f = &scene.file;
        let script_cuts = f.script.iter().filter(|s| matches!(s, Step::Cut(_))).count() as u32;
        let stroke = stroke_seconds(f);
        let budget: f64 = f.script.iter().map(|s| step_budget(s, f.physics.dt, stroke)).sum();
        let mut app = App::new();
        app.add_plugins(MandolinePlugins::new(scene)).insert_resource(ExportSettings { out_dir });
        if let Some(r) = renderer {
            app.insert_resource(ActiveRenderer(r));
        }
        app.finish();
        app.cleanup();
        Self { app, max_steps: budget as u64 + 10, next_cut: script_cuts }
    }

    /// The app, for inspection or for adding systems.
    pub fn app(&mut self) -> &mut App {
        &mut self.app
    }

    /// One physics step.
    pub fn step(&mut self) {
        self.app.update();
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
        if let Some((step, message)) = self.app.world().resource::<ExportLog>().failed.first().cloned() {
            return Err(ScriptError::Export { step, message }.into());
        }
        if let Some((step, message)) = self.app.world().resource::<CaptureLog>().failed.first().cloned() {
            return Err(ScriptError::Capture { step, message }.into());
        }
        self.write_contact_sheet()?;
        Ok(self.report())
    }

    /// Writes every capture of the run into `contact_sheet.png` in the output
    /// folder (nothing when there was no capture).
    fn write_contact_sheet(&mut self) -> Result<(), RunError> {
        let world = self.app.world_mut();
        let log = world.resource::<CaptureLog>();
        let frames: Vec<&Frame> = log.frames.iter().map(|(_, f)| f.as_ref()).collect();
        let Some(sheet) = contact_sheet(&frames) else {
            return Ok(());
        };
        let path = world.resource::<ExportSettings>().out_dir.join("contact_sheet.png");
        let bytes = encode_png(&sheet).map_err(|message| ScriptError::Capture { step: None, message })?;
        write_atomic(&path, &bytes)
            .map_err(|e| ScriptError::Capture { step: None, message: e.to_string() })?;
        world.resource_mut::<CaptureLog>().written.push(path);
        Ok(())
    }

    /// Steps until every body sleeps, for at most `max_seconds` of simulated
    /// time; returns whether everything came to rest.
    pub fn settle(&mut self, max_seconds: f64) -> bool {
        let dt = self.app.world().resource::<ActiveScene>().0.file.physics.dt;
        let steps = (max_seconds / dt).ceil() as u64;
        for _ in 0..steps {
            self.app.update();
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
        let stroke_steps = (stroke_seconds(file) / file.physics.dt).ceil() as u64 + 1;
        for _ in 0..stroke_steps {
            self.app.update();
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
        let rested = self.settle(settle_seconds);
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
        let world = self.app.world_mut();
        let before = world.resource::<CaptureLog>().frames.len();
        world.write_message(RequestCapture { name: name.to_string(), step: None });
        self.app.update();
        let log = self.app.world().resource::<CaptureLog>();
        if let Some((_, message)) = log.failed.last() {
            return Err(ScriptError::Capture { step: None, message: message.clone() });
        }
        log.frames.get(before).map(|(_, f)| f.clone()).ok_or_else(|| ScriptError::Capture {
            step: None,
            message: "the capture produced no frame (is the CapturePlugin disabled, or keep_frames off?)"
                .into(),
        })
    }

    /// What the camera would draw now: the kitchen and every fragment, as
    /// world-space triangles, with the scene's camera.
    pub fn render_scene(&mut self) -> (RenderScene, CameraModel) {
        let world = self.app.world_mut();
        let scene = world.resource::<ActiveScene>().0.clone();
        let mut q = world.query::<(&Fragment, &Pose, &Material)>();
        let list: Vec<_> = q.iter(world).collect();
        let camera = CameraModel::from_spec(&scene.file.camera, &scene.file.kitchen);
        (render_scene(&scene, &list), camera)
    }

    /// The fragments now, their meshes in board coordinates, in id order.
    pub fn fragments_on_board(&mut self) -> Vec<(FragmentId, f64, Mesh)> {
        let world = self.app.world_mut();
        let origin = world.resource::<ActiveScene>().0.file.kitchen.board_origin();
        let mut list: Vec<(FragmentId, f64, Mesh)> = world
            .query::<(&Fragment, &Pose)>()
            .iter(world)
            .map(|(f, p)| (f.id, f.volume, f.mesh.map_positions(|q| p.transform_point(q) - origin)))
            .collect();
        list.sort_by_key(|(id, _, _)| *id);
        list
    }

    /// Writes the fragments as they are now to `path` (`.glb`), atomically.
    pub fn export(&mut self, path: &std::path::Path) -> Result<(), ExportError> {
        let world = self.app.world_mut();
        let scene = world.resource::<ActiveScene>().0.clone();
        let mut q = world.query::<(&Fragment, &Pose, &Material)>();
        let list: Vec<_> = q.iter(world).collect();
        let bytes = encode_scene(&scene, &list)?;
        write_atomic(path, &bytes)
    }

    /// The state of the world now.
    pub fn report(&mut self) -> RunReport {
        let world = self.app.world_mut();
        let scene = world.resource::<ActiveScene>().0.clone();
        let k = scene.file.kitchen;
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
