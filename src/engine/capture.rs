//! Capture in the schedule: a [`RequestCapture`] message renders the scene's
//! camera view into a [`FrameCaptured`] message (frame, camera, simulation
//! time, script step), which writers, the data recorder, the learner and the
//! planner consume. The writers here save RGB as PNG, depth as a 16-bit PNG
//! in millimetres, a preview (RGB beside colourised depth), and keep every
//! frame of a run for its contact sheet.

use crate::core::files::write_atomic;
use crate::core::mesh::FaceTag;
use crate::core::scene::Scene;
use crate::core::shared::Shared;
use crate::engine::export::ExportSettings;
use crate::engine::fragment::{Fragment, Material, Pose};
use crate::engine::physics::SimClock;
pub use crate::engine::render::images::{
    PREVIEW_DEPTH_SPAN, PictureError, ReadCaptureError, contact_sheet, depth_png, encode_png, preview,
    read_capture, rgb_png,
};
use crate::engine::render::{
    CameraModel, Frame, Lighting, RenderScene, Renderer, RendererChoice, create_renderer,
};
use crate::engine::schedule::{MandolineStep, MandolineSystems};
use crate::engine::stage::ActiveScene;
use bevy_app::prelude::*;
use bevy_ecs::prelude::*;
use bevy_ecs::system::SystemParam;
use glam::Vec3;
use std::path::PathBuf;
use std::sync::Arc;

/// Adds capture requests, the renderer and the frame writers.
#[derive(Default)]
pub struct CapturePlugin {
    choice: RendererChoice,
}

impl CapturePlugin {
    /// Which renderer to make when the app has no [`ActiveRenderer`] at the
    /// first capture (default: auto).
    pub fn with_renderer(mut self, choice: RendererChoice) -> Self {
        self.choice = choice;
        self
    }
}

impl Plugin for CapturePlugin {
    fn build(&self, app: &mut App) {
        app.add_message::<RequestCapture>()
            .add_message::<FrameCaptured>()
            .add_message::<CaptureFailed>()
            .insert_resource(RendererSetting(self.choice))
            .init_resource::<CaptureLog>()
            .init_resource::<CaptureSettings>()
            .add_systems(
                MandolineStep,
                (capture_frames, write_frames).chain().in_set(MandolineSystems::Capture),
            );
    }
}

/// The renderer captures use. Insert one to choose it; otherwise the plugin
/// makes one at the first capture.
#[derive(Resource)]
pub struct ActiveRenderer(pub Box<dyn Renderer>);

#[derive(Resource, Clone, Copy)]
struct RendererSetting(RendererChoice);

/// Which files the writers make.
#[derive(Resource, Clone, Debug)]
pub struct CaptureSettings {
    /// Write `<name>.png`, `<name>_depth.png` and `<name>_preview.png`.
    pub write_files: bool,
    /// Keep every frame in [`CaptureLog`] (for the contact sheet).
    pub keep_frames: bool,
}

impl Default for CaptureSettings {
    fn default() -> Self {
        Self { write_files: true, keep_frames: true }
    }
}

/// Asks for a frame from the scene's camera.
#[derive(Message, Clone, Debug)]
pub struct RequestCapture {
    /// Name of the capture (file stem).
    pub name: String,
    /// Script step that asked, if any.
    pub step: Option<usize>,
}

/// A frame was captured.
#[derive(Message, Clone, Debug)]
pub struct FrameCaptured {
    /// Name of the capture.
    pub name: String,
    /// Script step that asked, if any.
    pub step: Option<usize>,
    /// Simulated time, seconds.
    pub time: f64,
    /// The camera it was taken with.
    pub camera: CameraModel,
    /// Which renderer drew it.
    pub renderer: String,
    /// The image.
    pub frame: Arc<Frame>,
}

/// A capture or its files failed.
#[derive(Message, Clone, Debug)]
pub struct CaptureFailed {
    /// Name of the capture.
    pub name: String,
    /// Script step that asked, if any.
    pub step: Option<usize>,
    /// What went wrong.
    pub cause: Shared<CaptureError>,
}

/// Why a capture or one of its files failed.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum CaptureError {
    /// No renderer could be made, or it could not draw.
    #[error("{0}")]
    Render(crate::engine::render::RenderError),
    /// A picture could not be encoded.
    #[error("{0}")]
    Picture(crate::engine::render::images::PictureError),
    /// The capture's record could not be encoded.
    #[error("{0}")]
    Record(serde_json::Error),
    /// A file could not be written.
    #[error("{0}")]
    Write(crate::core::files::FileError),
    /// The capture made no frame.
    #[error("the capture produced no frame (is the CapturePlugin disabled, or keep_frames off?)")]
    NoFrame,
}

impl CaptureError {
    /// The exit code of a command that this error stops ([`ExitKind`]).
    pub fn exit_kind(&self) -> crate::core::exit::ExitKind {
        match self {
            // As every capture that fails: a script step failed.
            Self::Render(_) | Self::Picture(_) | Self::Record(_) | Self::Write(_) | Self::NoFrame => {
                crate::core::exit::ExitKind::Script
            }
        }
    }
}

/// Every capture of a run, in order.
#[derive(Resource, Clone, Debug, Default)]
pub struct CaptureLog {
    /// `(name, frame)` of each capture, when `keep_frames` is on.
    pub frames: Vec<(String, Arc<Frame>)>,
    /// Files written.
    pub written: Vec<PathBuf>,
    /// `(step, why)` of each failure.
    pub failed: Vec<(Option<usize>, Shared<CaptureError>)>,
    /// The renderer used, once one was made.
    pub renderer: Option<String>,
}

/// The triangles of the kitchen (floor, table, board) and `fragments`, in
/// the world frame, with linear albedo; fragments in id order.
pub fn render_scene(scene: &Scene, fragments: &[(&Fragment, &Pose, &Material)]) -> RenderScene {
    let mut out = RenderScene::default();
    let k = scene.file.world.kitchen;
    // Floor: a large square at z = 0.
    let f = 10.0f32;
    let floor = k.floor_colour.to_linear();
    let c = [Vec3::new(-f, -f, 0.0), Vec3::new(f, -f, 0.0), Vec3::new(f, f, 0.0), Vec3::new(-f, f, 0.0)];
    out.push([c[0], c[1], c[2]], floor);
    out.push([c[0], c[2], c[3]], floor);
    for (_, mesh, pose, material) in crate::engine::stage::kitchen_items(scene) {
        let albedo = material.skin.to_linear();
        for i in 0..mesh.triangle_count() {
            out.push(mesh.corners(i).map(|p| pose.transform_point(p).as_vec3()), albedo);
        }
    }
    let mut list = fragments.to_vec();
    list.sort_by_key(|(f, _, _)| f.id);
    for (fragment, pose, material) in list {
        let (skin, flesh) = (material.skin.to_linear(), material.flesh.to_linear());
        for i in 0..fragment.mesh.triangle_count() {
            let albedo = if fragment.mesh.tags[i] == FaceTag::Skin { skin } else { flesh };
            out.push(fragment.mesh.corners(i).map(|p| pose.transform_point(p).as_vec3()), albedo);
        }
    }
    out
}

/// What a capture reports.
#[derive(SystemParam)]
struct CaptureOutput<'w> {
    captured: MessageWriter<'w, FrameCaptured>,
    failed: MessageWriter<'w, CaptureFailed>,
    log: ResMut<'w, CaptureLog>,
}

/// What a capture draws: the scene (kitchen and camera), its pieces, and
/// the time.
#[derive(SystemParam)]
struct Subject<'w, 's> {
    scene: Res<'w, ActiveScene>,
    clock: Res<'w, SimClock>,
    fragments: Query<'w, 's, (&'static Fragment, &'static Pose, &'static Material)>,
}

fn capture_frames(
    mut commands: Commands,
    mut requests: MessageReader<RequestCapture>,
    mut renderer: Option<ResMut<ActiveRenderer>>,
    setting: Res<RendererSetting>,
    mut out: CaptureOutput,
    subject: Subject,
) {
    let CaptureOutput { captured, failed, log } = &mut out;
    let Subject { scene, clock, fragments } = &subject;
    let requests: Vec<RequestCapture> = requests.read().cloned().collect();
    if requests.is_empty() {
        return;
    }
    let mut made: Option<Box<dyn Renderer>> = None;
    if renderer.is_none() {
        match create_renderer(setting.0, Lighting::default()) {
            Ok(r) => made = Some(r),
            Err(e) => {
                let cause = Shared::new(CaptureError::Render(e));
                for req in requests {
                    log.failed.push((req.step, cause.clone()));
                    failed.write(CaptureFailed { name: req.name, step: req.step, cause: cause.clone() });
                }
                return;
            }
        }
    }
    let r: &mut Box<dyn Renderer> = match (&mut renderer, &mut made) {
        (Some(r), _) => &mut r.0,
        (None, Some(m)) => m,
        (None, None) => return,
    };
    log.renderer = Some(r.describe());
    let camera = CameraModel::from_spec(&scene.0.file.world.camera, &scene.0.file.world.kitchen);
    let list: Vec<_> = fragments.iter().collect();
    let soup = {
        let _phase = crate::phase!("render scene");
        render_scene(&scene.0, &list)
    };
    for req in requests {
        let _phase = crate::phase!("render");
        match r.render(&camera, &soup) {
            Ok(frame) => {
                captured.write(FrameCaptured {
                    name: req.name,
                    step: req.step,
                    time: clock.time,
                    camera,
                    renderer: r.describe(),
                    frame: Arc::new(frame),
                });
            }
            Err(e) => {
                let cause = Shared::new(CaptureError::Render(e));
                log.failed.push((req.step, cause.clone()));
                failed.write(CaptureFailed { name: req.name, step: req.step, cause });
            }
        }
    }
    if let Some(m) = made {
        commands.insert_resource(ActiveRenderer(m));
    }
}

fn write_frames(
    mut frames: MessageReader<FrameCaptured>,
    mut failed: MessageWriter<CaptureFailed>,
    mut log: ResMut<CaptureLog>,
    settings: Res<CaptureSettings>,
    export: Res<ExportSettings>,
) {
    for f in frames.read() {
        if settings.keep_frames {
            log.frames.push((f.name.clone(), f.frame.clone()));
        }
        if !settings.write_files {
            continue;
        }
        let files = [
            (format!("{}.png", f.name), rgb_png(&f.frame).map_err(CaptureError::Picture)),
            (format!("{}_depth.png", f.name), depth_png(&f.frame).map_err(CaptureError::Picture)),
            (
                format!("{}_preview.png", f.name),
                encode_png(&preview(&f.frame)).map_err(CaptureError::Picture),
            ),
            (format!("{}.json", f.name), capture_record(f).map_err(CaptureError::Record)),
        ];
        for (file, bytes) in files {
            let path = export.out_dir.join(file);
            match bytes.and_then(|b| write_atomic(&path, &b).map_err(CaptureError::Write)) {
                Ok(()) => log.written.push(path),
                Err(e) => {
                    tracing::error!("capture {}: {e}", f.name);
                    let cause = Shared::new(e);
                    log.failed.push((f.step, cause.clone()));
                    failed.write(CaptureFailed { name: f.name.clone(), step: f.step, cause });
                }
            }
        }
    }
}

/// What a capture was taken with, as JSON beside its images: the camera
/// (pose, field of view, resolution, clipping), simulated time, script step
/// and renderer.
pub fn capture_record(f: &FrameCaptured) -> Result<Vec<u8>, serde_json::Error> {
    let record = serde_json::json!({
        "name": f.name,
        "step": f.step,
        "time_s": f.time,
        "renderer": f.renderer,
        "camera": f.camera,
        "depth": "metric z-depth along camera.forward; <name>_depth.png is 16-bit millimetres, 0 = no return",
    });
    serde_json::to_vec_pretty(&record)
}
