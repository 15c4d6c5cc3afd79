//! mandoline simulates a knife cutting food **at any plane**, any number of
//! times, in one running world: closed meshes are split and capped, the
//! pieces are [rapier3d](https://rapier.rs) rigid bodies, and the knife
//! slides them apart. On top of the engine sit RGB-D capture
//! ([`engine::capture`], [`engine::render`]), data-set generation
//! ([`lab::generate`]), the networks that learn a cut's outcome
//! ([`learn::model`], [`learn::train`]), their evaluation ([`lab::eval`]) and
//! cut planning ([`plan`]).
//!
//! The crate is five wings, each importing only those below it: [`core`]
//! (pure geometry and formats), [`engine`] (the world in a bevy schedule),
//! [`learn`], [`plan`] and [`lab`] (generation and evaluation).
//!
//! The engine is a set of plugins for a headless bevy `App`:
//! [`MandolinePlugins`](engine::plugin::MandolinePlugins) loads a [`Scene`](core::scene::Scene),
//! builds the kitchen, and runs its script one physics step per
//! `App::update`. The command line (`mandoline`, the crate's binary) and
//! [`SceneRun`](engine::run::SceneRun) (a scene from start to end, with a
//! [`RunReport`](engine::run::RunReport)) are built on the same plugins.
//!
//! ```no_run
//! use bevy_app::App;
//! use mandoline::prelude::*;
//!
//! let scene = Scene::load("scenes/cucumber.ron").expect("a valid scene");
//! let mut app = App::new();
//! // Or `.in_schedule(MyFixedStep)`: one physics step per run of your schedule.
//! app.add_plugins(MandolinePlugins::new(scene));
//! app.finish();
//! app.cleanup();
//! for _ in 0..240 {
//!     app.update(); // one physics step
//! }
//! let world = app.world_mut();
//! for (fragment, pose) in world.query::<(&Fragment, &Pose)>().iter(world) {
//!     println!("{} {:.1} cm3 at {:?}", fragment.id, fragment.volume * 1e6, pose.translation);
//! }
//! ```
//!
//! Cut from your own systems by sending [`engine::knife::RequestCut`] messages
//! and read what happened from [`engine::cut::CutPerformed`],
//! [`engine::cut::CutRefused`] and [`engine::knife::CutRejected`]. rapier3d
//! is re-exported as [`rapier`], and bevy_app, bevy_ecs, burn and glam
//! under their own names, so an app uses the same versions.
//!
//! Where to start: [`core::scene`] (the RON format), [`engine::plugin`] and
//! [`engine::schedule`] (the plugin group and the step's system sets),
//! [`engine::run`], [`engine::fragment`] and [`core::mesh`] (the pieces),
//! [`engine::knife`] and [`engine::cut`] (cutting), [`engine::physics`],
//! [`core::manipulation`] (the cut's eight parameters),
//! [`engine::dataset`], [`learn::train`], [`lab::eval`]. The repository's `README.md` and `docs/` hold the user guide;
//! `examples/` holds runnable programs.
#![warn(missing_docs)]

pub extern crate rapier3d as rapier;
/// The bevy app crate the plugins are built for (a host uses the same version).
pub use bevy_app;
/// The bevy ECS crate the engine's components and messages are built on.
pub use bevy_ecs;
/// The burn crate the networks and the learner are built on.
pub use burn;
/// The maths crate of poses and manipulations.
pub use glam;

pub mod core;
pub mod engine;
pub mod lab;
pub mod learn;
pub mod plan;

/// The types most users need.
pub mod prelude {
    pub use crate::core::manipulation::{Manipulation, Ranges};
    pub use crate::core::mesh::{Mesh, Plane, Shape};
    pub use crate::core::scene::{Scene, Step};
    pub use crate::engine::fragment::{Fragment, FragmentId, Material, Pose, Velocity};
    pub use crate::engine::plugin::{MandolinePlugins, MandolineSystems};
    pub use crate::engine::run::{RunReport, SceneRun};
}
