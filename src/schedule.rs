//! The system sets that order one simulation step and the start-up, and
//! the plugin that configures them. A leaf: it imports no plugin, so every
//! plugin can put its systems in a set without depending on the group.

use bevy_app::{Startup, Update};
use bevy_ecs::intern::Interned;
use bevy_ecs::prelude::*;
use bevy_ecs::schedule::ScheduleLabel;

/// The phases of one step, run in this order (chained). Each `App::update`
/// is one physics step of `physics.dt` seconds.
#[derive(SystemSet, Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub enum MandolineSystems {
    /// The scene script issues requests.
    Script,
    /// The knife plans cuts and declares its moves.
    Knife,
    /// Kinematic bodies (the knife) take the moves declared for them.
    Kinematic,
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
                MandolineSystems::Kinematic,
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
