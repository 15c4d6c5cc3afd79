//! The PlanCut driver over [`SceneRun`]: it plans a script's cuts with a
//! model or the simulator ([`ModelPlanCuts`]). The whole scene run the
//! `mandoline <scene>` command makes, with Generate steps too, is
//! `crate::lab::run_scene`.

use crate::core::camera::CameraModel;
use crate::core::exit::ExitKind;
use crate::core::files::write_atomic;
use crate::core::manipulation::Manipulation;
use crate::core::scene::{PlanCutSpec, Scene, SceneError, SceneFile, Step};
use crate::engine::capture::{depth_png, encode_png, rgb_png};
use crate::engine::render::Frame;
use crate::engine::run::{PlanCutDriver, PlanCutReport, SceneRun};
use crate::engine::script::{ScriptError, StepCause};
use crate::learn::model::NetworkConfig;
use crate::learn::state::mse;
use crate::plan::planner::SimError;
use crate::plan::solve::{CutPlanner, Planner};
use std::path::PathBuf;
use std::sync::Arc;

/// Checks what validating a scene cannot (the scene module knows no
/// model): every PlanCut's `model` folder exists, its checkpoint loads,
/// and it was trained with the scene's camera and manipulation ranges. Run
/// it before the scene, so that a missing or unusable model is bad input
/// found before anything is simulated, not a failed step.
pub fn check_scene(scene: &Scene) -> Result<(), SceneError> {
    for (i, step) in scene.file.script.iter().enumerate() {
        let Step::PlanCut(spec) = step else { continue };
        let Some(rel) = &spec.model else { continue };
        let dir = model_dir(scene, rel);
        let invalid = |message: String| SceneError::Invalid {
            path: scene.path.clone(),
            field: format!("script[{i}].PlanCut.model"),
            message,
        };
        if !dir.is_dir() {
            return Err(invalid(format!(
                "{rel:?}: no folder {} (relative to the scene file): give a trained model's folder",
                dir.display()
            )));
        }
        let device = burn::prelude::Device::flex();
        let (_, config, _) = crate::learn::train::load_model(&dir, &device)
            .map_err(|e| invalid(format!("{rel:?}: the model in {} does not load: {e}", dir.display())))?;
        check_model_matches(&config, &scene.file).map_err(|e| invalid(e.to_string()))?;
    }
    Ok(())
}

/// Why a PlanCut step could not plan or report its cut (the step's
/// [`ScriptError::Plan`] shows it).
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum PlanCutError {
    /// The second world could not replay or branch.
    #[error("{0}")]
    SecondWorld(crate::engine::run::SecondWorldError),
    /// The goal cut leaves the state as it is.
    #[error("the goal cut misses every piece: it would leave the state as it is")]
    GoalMisses,
    /// The second world did not start from this world's state.
    #[error(
        "the second world did not reach the state this one is in (the scene does not replay deterministically)"
    )]
    NotReplayed,
    /// The step's model does not load.
    #[error("model {}: {cause}", dir.display())]
    Model {
        /// Its folder.
        dir: PathBuf,
        /// Why.
        cause: Box<crate::learn::train::TrainError>,
    },
    /// The model was trained with another camera or other ranges.
    #[error(
        "the model was trained with another camera or other manipulation ranges than the scene's (the model's first: {what}): use the data set's camera, kitchen and manipulation_ranges in the scene, or plan with SimCem"
    )]
    OtherCamera {
        /// The first difference.
        what: String,
    },
    /// A frame could not be made a state.
    #[error("{0}")]
    State(Box<crate::learn::train::TrainError>),
    /// The planner failed.
    #[error("{0}")]
    Solve(crate::plan::solve::SolveError),
    /// A figure or the report could not be written.
    #[error("writing {}: {cause}", path.display())]
    Write {
        /// The file.
        path: PathBuf,
        /// Why.
        cause: WriteError,
    },
}

impl PlanCutError {
    /// The exit code of a command that this error stops ([`ExitKind`]).
    pub fn exit_kind(&self) -> ExitKind {
        match self {
            // The step failed, whatever the reason: exit 3 as every PlanCut failure.
            Self::SecondWorld(_)
            | Self::GoalMisses
            | Self::NotReplayed
            | Self::Model { .. }
            | Self::OtherCamera { .. }
            | Self::State(_)
            | Self::Solve(_)
            | Self::Write { .. } => ExitKind::Script,
        }
    }
}

/// A file of a PlanCut step that could not be made or written.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum WriteError {
    /// A picture could not be encoded.
    #[error("{0}")]
    Picture(crate::engine::render::images::PictureError),
    /// The report could not be encoded.
    #[error("{0}")]
    Json(serde_json::Error),
    /// The file could not be written.
    #[error("{0}")]
    File(crate::core::files::FileError),
}

impl WriteError {
    /// The exit code of a command that this error stops ([`ExitKind`]).
    pub fn exit_kind(&self) -> ExitKind {
        match self {
            Self::Picture(_) | Self::Json(_) | Self::File(_) => ExitKind::Script,
        }
    }
}

/// A PlanCut's model folder: `rel` relative to the scene file's folder.
fn model_dir(scene: &Scene, rel: &str) -> PathBuf {
    scene.path.parent().unwrap_or(std::path::Path::new(".")).join(rel)
}

/// The models' view of a frame for PlanCut: 64x128 (the shipped model's
/// size), depth normalised as in training.
const PLAN_STATE: [usize; 2] = [64, 128];

/// Plans a PlanCut's cut with the step's planner: backprop or CEM through
/// the step's model, or CEM over simulated candidates (sim-cem). The goal
/// is what the step's `goal_cut` leaves in a second world; the plan is made
/// through the normal cut path, and the figure and report are written
/// beside the captures (see [`crate::core::scene::Step::PlanCut`]).
///
/// Each PlanCut's model is loaded once, at its first step, on the driver's
/// device ([`ModelPlanCuts::on`]; the CPU's `flex` by default), and kept for
/// the later steps.
pub struct ModelPlanCuts {
    device: burn::prelude::Device,
    /// Loaded models by folder: the network and its config.
    models: std::collections::BTreeMap<PathBuf, (crate::learn::model::Network, NetworkConfig)>,
}

impl Default for ModelPlanCuts {
    fn default() -> Self {
        Self::on(burn::prelude::Device::flex())
    }
}

impl ModelPlanCuts {
    /// A driver whose models run on `device` (backprop plans on its
    /// autodiff form).
    pub fn on(device: burn::prelude::Device) -> Self {
        Self { device, models: std::collections::BTreeMap::new() }
    }

    /// The model in `dir`, loaded at its first use and checked against the
    /// scene's camera and ranges.
    fn model(
        &mut self,
        dir: PathBuf,
        file: &SceneFile,
    ) -> Result<&(crate::learn::model::Network, NetworkConfig), PlanCutError> {
        use std::collections::btree_map::Entry;
        match self.models.entry(dir) {
            Entry::Occupied(loaded) => Ok(loaded.into_mut()),
            Entry::Vacant(slot) => {
                let device = self.device.clone().autodiff();
                let (m, c, _) = crate::learn::train::load_model(slot.key(), &device).map_err(|cause| {
                    PlanCutError::Model { dir: slot.key().clone(), cause: Box::new(cause) }
                })?;
                check_model_matches(&c, file)?;
                Ok(slot.insert((m, c)))
            }
        }
    }
}

impl PlanCutDriver for ModelPlanCuts {
    fn plan_cut(&mut self, run: &mut SceneRun, step: usize, spec: &PlanCutSpec) -> Result<(), ScriptError> {
        let err = |e: PlanCutError| ScriptError::Plan { step, cause: StepCause::new(e) };
        let scene = run.scene().clone();
        let initial = run.capture(&format!("{}_initial", spec.name))?;
        let checker = run.cut_checker();
        let planned = run.second_worlds(step, |worlds| self.plan(worlds, &scene, spec, &initial, &checker));
        let Planned {
            plan,
            seconds: plan_seconds,
            cut: planned,
            goal,
            goal_volumes,
            s0,
            s1,
            predicted,
            size,
            depth,
        } = planned.map_err(err)?;
        let [h, w] = size;
        run.cut(planned, spec.settle_seconds).map_err(|reason| ScriptError::Infeasible { step, reason })?;
        let result = run.capture(&format!("{}_result", spec.name))?;
        let executed_volumes: Vec<f64> = run.fragments_on_board().iter().map(|(_, v, _)| *v).collect();
        let s_result = crate::learn::train::replayed_state(&result, h, w, &depth)
            .map_err(|e| err(PlanCutError::State(Box::new(e))))?;
        let (e, i) = (mse(&s_result, &s1), mse(&s0, &s1));
        let report = PlanCutReport {
            name: spec.name.clone(),
            step,
            planner: format!("{:?}", spec.planner),
            goal_cut: spec.goal_cut.to_array(),
            plan: planned.to_array(),
            plane_offset_m: planned.plane_error(&spec.goal_cut).0,
            normal_angle_rad: planned.plane_error(&spec.goal_cut).1,
            loss: plan.loss,
            evaluations: plan.evaluations,
            infeasible_candidates: plan.infeasible,
            plan_seconds,
            success: crate::plan::solve::volume_fractions_match(&executed_volumes, &goal_volumes, 0.05)
                && e < i,
            goal_volumes_m3: goal_volumes,
            executed_volumes_m3: executed_volumes,
            mse_result_to_goal: e,
            mse_initial_to_goal: i,
        };
        let states =
            PlanStates { s0: &s0, goal: &s1, predicted: predicted.as_deref(), result: &s_result, size };
        write_plan_files(run, spec, &report, &states, &goal).map_err(err)?;
        tracing::info!(
            step,
            plane_offset_m = report.plane_offset_m,
            success = report.success,
            "PlanCut {}: planned in {:.2} s",
            spec.name,
            plan_seconds
        );
        run.record_plan(planned, report);
        Ok(())
    }
}

/// The states a PlanCut's figure shows, at the network's `size`.
struct PlanStates<'a> {
    s0: &'a [f32],
    goal: &'a [f32],
    predicted: Option<&'a [f32]>,
    result: &'a [f32],
    size: [usize; 2],
}

/// Writes a PlanCut's goal images, its figure (initial | goal | predicted
/// | executed) and its report beside the captures, each recorded as
/// written by `run`.
fn write_plan_files(
    run: &mut SceneRun,
    spec: &PlanCutSpec,
    report: &PlanCutReport,
    states: &PlanStates<'_>,
    goal: &Frame,
) -> Result<(), PlanCutError> {
    let [h, w] = states.size;
    let blank = vec![1.0f32; states.s0.len()];
    let shown = [states.s0, states.goal, states.predicted.unwrap_or(&blank), states.result];
    let predicted = if states.predicted.is_some() { "predicted" } else { "predicted (no model)" };
    let fig =
        crate::learn::state::state_row_figure(&shown, &["initial", "goal", predicted, "executed"], h, w);
    let files = [
        (format!("{}_goal.png", spec.name), rgb_png(goal).map_err(WriteError::Picture)),
        (format!("{}_goal_depth.png", spec.name), depth_png(goal).map_err(WriteError::Picture)),
        (format!("{}.png", spec.name), encode_png(&fig).map_err(WriteError::Picture)),
        (format!("{}.json", spec.name), serde_json::to_vec_pretty(report).map_err(WriteError::Json)),
    ];
    let out_dir = run.out_dir();
    for (file, bytes) in files {
        let path = out_dir.join(&file);
        bytes
            .and_then(|b| write_atomic(&path, &b).map_err(WriteError::File))
            .map_err(|cause| PlanCutError::Write { path: path.clone(), cause })?;
        run.record_written(path);
    }
    Ok(())
}

/// What a PlanCut planned, before the plan is made.
struct Planned {
    plan: crate::plan::planner::Plan,
    seconds: f64,
    cut: Manipulation,
    goal: Arc<Frame>,
    goal_volumes: Vec<f64>,
    s0: Vec<f32>,
    s1: Vec<f32>,
    predicted: Option<Vec<f32>>,
    size: [usize; 2],
    depth: crate::learn::model::DepthRange,
}

impl ModelPlanCuts {
    /// Makes the goal in a second world, checks that world started from
    /// `initial`, and plans. Errors are the step's message.
    fn plan(
        &mut self,
        replays: &mut crate::engine::run::SecondWorlds,
        scene: &Scene,
        spec: &PlanCutSpec,
        initial: &Frame,
        checker: &crate::core::manipulation::CutChecker,
    ) -> Result<Planned, PlanCutError> {
        // The goal, from the current state in a second world; that world's
        // initial state must be this one.
        let (start, goal, goal_volumes) = replays
            .outcome(spec.goal_cut, spec.settle_seconds)
            .map_err(PlanCutError::SecondWorld)?
            .ok_or(PlanCutError::GoalMisses)?;
        if start.rgb != initial.rgb || start.depth != initial.depth {
            return Err(PlanCutError::NotReplayed);
        }
        let device = self.device.clone().autodiff();
        let no_model = NetworkConfig::Paper(crate::learn::model::EmdConfig::new());
        let (model, config) = match &spec.model {
            Some(rel) => {
                let (m, c) = self.model(model_dir(scene, rel), &scene.file)?;
                (Some(m), c)
            }
            None => (None, &no_model),
        };
        let [h, w] = if model.is_some() { config.image_size() } else { PLAN_STATE };
        let depth = config.depth();
        let state = |f: &Frame| crate::learn::train::replayed_state(f, h, w, &depth);
        let (s0, s1): (Vec<f32>, Vec<f32>) = (
            state(initial).map_err(|e| PlanCutError::State(Box::new(e)))?,
            state(&goal).map_err(|e| PlanCutError::State(Box::new(e)))?,
        );
        let ranges = scene.file.world.manipulation_ranges;
        let fixed_at = ranges.normalize(&spec.goal_cut).map(|v| v as f32);
        let opts = plan_options(spec);
        let t = std::time::Instant::now();
        let mut sim = |c: &[crate::plan::planner::Candidate]| -> Result<Vec<f32>, SimError> {
            let cuts: Vec<Manipulation> = c.iter().map(|m| ranges.denormalize(m.map(f64::from))).collect();
            let outcomes = replays.outcomes(&cuts, spec.settle_seconds).map_err(SimError::failed)?;
            outcomes
                .iter()
                .map(|o| {
                    Ok(match o {
                        Some((_, f, _)) => mse(&state(f).map_err(SimError::failed)?, &s1) as f32,
                        None => mse(&s0, &s1) as f32,
                    })
                })
                .collect()
        };
        let problem = crate::plan::solve::PlanProblem {
            current: &s0,
            goal: &s1,
            size: [h, w],
            checker: Some(checker),
            fixed_at: &fixed_at,
        };
        let plan = CutPlanner { opts: &opts, model, sim: Some(&mut sim), device: &device }
            .plan(&problem, spec.seed)
            .map_err(PlanCutError::Solve)?;
        let seconds = t.elapsed().as_secs_f64();
        let cut = ranges.denormalize(plan.m.map(f64::from));
        let predicted = match &model {
            Some(m) => Some(
                crate::plan::solve::predict_one(m, &s0, &plan.m, [h, w], &device)
                    .map_err(PlanCutError::Solve)?,
            ),
            None => None,
        };
        Ok(Planned { plan, seconds, cut, goal, goal_volumes, s0, s1, predicted, size: [h, w], depth })
    }
}

/// A PlanCut's planner with its default settings, `fix` naming the
/// parameters held at the goal cut's values.
fn plan_options(spec: &PlanCutSpec) -> crate::plan::solve::PlanOptions {
    crate::plan::solve::PlanOptions {
        planner: spec.planner,
        fix_true: spec
            .fix
            .iter()
            .filter_map(|n| crate::core::manipulation::NAMES.iter().position(|m| m == n))
            .collect(),
        ..Default::default()
    }
}

/// A model plans in the camera and ranges it was trained with: refuse a
/// scene whose camera or ranges differ.
pub(crate) fn check_model_matches(config: &NetworkConfig, file: &SceneFile) -> Result<(), PlanCutError> {
    let NetworkConfig::Compose(c) = config else {
        return Ok(());
    };
    let Some(trained) = &c.geometry else {
        return Ok(());
    };
    let [h, w] = config.image_size();
    let camera =
        CameraModel::from_spec(&file.world.camera, &file.world.kitchen).with_resolution(h as u32, w as u32);
    let here = crate::learn::model::PlaneGeometry::new(
        &camera,
        &file.world.kitchen,
        &file.world.manipulation_ranges,
    );
    match trained.difference_from(&here) {
        None => Ok(()),
        Some(what) => Err(PlanCutError::OtherCamera { what }),
    }
}
