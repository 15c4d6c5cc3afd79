//! [`MandolinePlugins`], the plugin group an app adds. The system sets
//! that order one simulation step live in [`crate::engine::schedule`], which every
//! plugin uses and which uses none of them; they are re-exported here.

use crate::core::scene::Scene;
use crate::engine::capture::CapturePlugin;
use crate::engine::cut::CutPlugin;
use crate::engine::export::ExportPlugin;
use crate::engine::knife::KnifePlugin;
use crate::engine::physics::PhysicsPlugin;
use crate::engine::render::RendererChoice;
use crate::engine::script::ScriptPlugin;
use crate::engine::stage::ScenePlugin;
use bevy_app::{PluginGroup, PluginGroupBuilder, Update};
use bevy_ecs::intern::Interned;
use bevy_ecs::schedule::ScheduleLabel;

pub use crate::engine::schedule::{MandolineStartup, MandolineStep, MandolineSystems, SetsPlugin};

/// Everything a headless cutting world needs: scene, physics, knife, cuts,
/// script, capture and export. Disable parts with
/// `.build().disable::<ExportPlugin>()`. Data-set generation
/// (`mandoline::lab::generate::DatasetPlugin`, for `Generate` steps) is not in
/// the group: the host adds it, as [`crate::lab::run_scene::scene_run`] does.
pub struct MandolinePlugins {
    scene: Scene,
    schedule: Interned<dyn ScheduleLabel>,
    renderer: RendererChoice,
}

impl MandolinePlugins {
    /// The plugins for `scene`, stepping in `Update` (one physics step per
    /// `App::update`).
    pub fn new(scene: Scene) -> Self {
        Self { scene, schedule: Update.intern(), renderer: RendererChoice::Auto }
    }

    /// Runs the step ([`MandolineStep`]) from `schedule` instead (for
    /// example a fixed time-step schedule of the host app); one run is one
    /// physics step.
    pub fn in_schedule(mut self, schedule: impl ScheduleLabel) -> Self {
        self.schedule = schedule.intern();
        self
    }

    /// Which renderer captures use when the app inserts no
    /// [`crate::engine::capture::ActiveRenderer`] (default: auto).
    pub fn with_renderer(mut self, choice: RendererChoice) -> Self {
        self.renderer = choice;
        self
    }
}

impl PluginGroup for MandolinePlugins {
    fn build(self) -> PluginGroupBuilder {
        let s = self.schedule;
        PluginGroupBuilder::start::<Self>()
            .add(SetsPlugin { schedule: s })
            .add(ScenePlugin::new(self.scene))
            .add(PhysicsPlugin)
            .add(KnifePlugin)
            .add(CutPlugin)
            .add(ScriptPlugin)
            .add(ExportPlugin)
            .add(CapturePlugin::default().with_renderer(self.renderer))
    }
}
