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

/// The schedule of one simulation step: every plugin's per-step systems,
/// ordered by [`MandolineSystems`]. [`SetsPlugin`] runs it once per run of
/// the host's schedule (`Update` unless the group is given another), so each
/// `App::update` is one step. Add a system here to order it inside the step;
/// in the host's schedule, `.after(MandolineSystems::Capture)` (any of the
/// sets) orders it after the whole step.
#[derive(ScheduleLabel, Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub struct MandolineStep;

/// Makes [`MandolineStep`] (single-threaded, its sets chained), runs it from
/// the host's `schedule`, and orders [`MandolineStartup`] in `Startup`.
pub struct SetsPlugin {
    /// The host schedule that runs one step per run.
    pub schedule: Interned<dyn ScheduleLabel>,
}

impl Default for SetsPlugin {
    fn default() -> Self {
        Self { schedule: Update.intern() }
    }
}

/// The step's sets (chained in this order in [`MandolineStep`]).
const STEP_SETS: [MandolineSystems; 9] = [
    MandolineSystems::Script,
    MandolineSystems::Knife,
    MandolineSystems::Kinematic,
    MandolineSystems::Cut,
    MandolineSystems::SyncBodies,
    MandolineSystems::Step,
    MandolineSystems::Writeback,
    MandolineSystems::Capture,
    MandolineSystems::Export,
];

/// Runs one [`MandolineStep`].
pub fn run_step(world: &mut World) {
    world.run_schedule(MandolineStep);
}

impl bevy_app::Plugin for SetsPlugin {
    fn build(&self, app: &mut bevy_app::App) {
        let mut step = Schedule::new(MandolineStep);
        step.set_executor(bevy_ecs::schedule::SingleThreadedExecutor::new());
        app.add_schedule(step);
        // Chained: each set after the one before it.
        for pair in STEP_SETS.windows(2) {
            app.configure_sets(MandolineStep, pair[1].after(pair[0]));
        }
        app.add_systems(self.schedule, run_step.in_set(StepSet)).configure_sets(
            Startup,
            (MandolineStartup::Physics, MandolineStartup::Ingredients, MandolineStartup::Knife).chain(),
        );
        // In the host's schedule every step set holds the whole step, so a
        // system ordered after (or before) any of them runs after (or
        // before) the step.
        for set in STEP_SETS {
            app.configure_sets(self.schedule, StepSet.in_set(set));
        }
    }
}

/// The host schedule's set of [`run_step`].
#[derive(SystemSet, Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub struct StepSet;
