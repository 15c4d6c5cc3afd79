//! [`MandolinePlugins`], the plugin group an app adds, and the system sets
//! that order one simulation step.

use crate::capture::CapturePlugin;
use crate::cut::CutPlugin;
use crate::dataset::DatasetPlugin;
use crate::export::ExportPlugin;
use crate::kitchen::ScenePlugin;
use crate::knife::KnifePlugin;
use crate::physics::PhysicsPlugin;
use crate::render::RendererChoice;
use crate::scene::Scene;
use crate::script::ScriptPlugin;
use bevy_app::{PluginGroup, PluginGroupBuilder, Startup, Update};
use bevy_ecs::intern::Interned;
use bevy_ecs::prelude::*;
use bevy_ecs::schedule::ScheduleLabel;

/// The phases of one step, run in this order (chained). Each `App::update`
/// is one physics step of `physics.dt` seconds.
#[derive(SystemSet, Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub enum MandolineSystems {
    /// The scene script issues requests.
    Script,
    /// The knife plans cuts and moves.
    Knife,
    /// The CutSystem splits crossed fragments.
    Cut,
    /// New fragments get physics bodies.
    SyncBodies,
    /// One rapier step.
    Step,
    /// Poses and velocities are written back; health is checked.
    Writeback,
    /// RGB-D frames are captured and written.
    Capture,
    /// Exports of the current state.
    Export,
}

/// Start-up phases, chained.
#[derive(SystemSet, Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub enum MandolineStartup {
    /// The physics world, table and board.
    Physics,
    /// Ingredients.
    Ingredients,
    /// The knife.
    Knife,
}

/// Everything a headless cutting world needs: scene, physics, knife, cuts,
/// script and export. Disable parts with `.build().disable::<ExportPlugin>()`.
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

    /// Runs every per-step system in `schedule` instead (for example a fixed
    /// time-step schedule of the host app); one run is one physics step.
    pub fn in_schedule(mut self, schedule: impl ScheduleLabel) -> Self {
        self.schedule = schedule.intern();
        self
    }

    /// Which renderer captures use when the app inserts no
    /// [`crate::capture::ActiveRenderer`] (default: auto).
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
            .add(PhysicsPlugin::in_schedule(s))
            .add(KnifePlugin::in_schedule(s))
            .add(CutPlugin::in_schedule(s))
            .add(ScriptPlugin::in_schedule(s))
            .add(ExportPlugin::in_schedule(s))
            .add(CapturePlugin::in_schedule(s).with_renderer(self.renderer))
            .add(DatasetPlugin::in_schedule(s))
    }
}

/// Orders [`MandolineSystems`] in a schedule and [`MandolineStartup`] in `Startup`.
pub struct SetsPlugin {
    /// The schedule the per-step systems run in.
    pub schedule: Interned<dyn ScheduleLabel>,
}

impl Default for SetsPlugin {
    fn default() -> Self {
        Self { schedule: Update.intern() }
    }
}

impl bevy_app::Plugin for SetsPlugin {
    fn build(&self, app: &mut bevy_app::App) {
        app.configure_sets(
            self.schedule,
            (
                MandolineSystems::Script,
                MandolineSystems::Knife,
                MandolineSystems::Cut,
                MandolineSystems::SyncBodies,
                MandolineSystems::Step,
                MandolineSystems::Writeback,
                MandolineSystems::Capture,
                MandolineSystems::Export,
            )
                .chain(),
        )
        .configure_sets(
            Startup,
            (MandolineStartup::Physics, MandolineStartup::Ingredients, MandolineStartup::Knife).chain(),
        );
    }
}
