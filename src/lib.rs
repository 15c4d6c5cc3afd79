//! mandoline simulates a knife cutting food **at any plane**, any number of
//! times, in one running world: closed meshes are split and capped, the
//! pieces are [rapier3d](https://rapier.rs) rigid bodies, and the knife
//! slides them apart. On top of the engine sit RGB-D capture
//! ([`capture`], [`render`]), data-set generation ([`dataset`]), the
//! EMD-net that learns a cut's outcome ([`model`], [`train`]), its
//! evaluation ([`eval`]) and cut planning ([`planner`], [`eval::plan`]).
//!
//! The engine is a set of plugins for a headless bevy `App`:
//! [`MandolinePlugins`](plugin::MandolinePlugins) loads a [`Scene`](scene::Scene),
//! builds the kitchen, and runs its script one physics step per
//! `App::update`. The command line (`mandoline`, the crate's binary) and
//! [`SceneRun`](run::SceneRun) (a scene from start to end, with a
//! [`RunReport`](run::RunReport)) are built on the same plugins.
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
//! Cut from your own systems by sending [`knife::RequestCut`] messages and
//! read what happened from [`cut::CutPerformed`], [`cut::CutRefused`]
//! and [`knife::CutRejected`]. rapier3d is re-exported as [`rapier`], so an
//! app uses the same version.
//!
//! Where to start: [`scene`] (the RON format), [`plugin`] and [`schedule`]
//! (the plugin group and the step's system sets), [`run`], [`fragment`] and
//! [`mesh`] (the pieces), [`knife`] and [`cut`] (cutting), [`physics`],
//! [`manipulation`] (the cut's eight parameters), [`dataset`], [`train`],
//! [`eval`]. The repository's `README.md` and `docs/` hold the user guide;
//! `examples/` holds runnable programs.
#![warn(missing_docs)]

pub extern crate rapier3d as rapier;

pub mod camera;
pub mod capture;
pub mod cut;
pub mod dataset;
pub mod driver;
pub mod eval;
pub mod export;
pub mod figure;
pub mod files;
pub mod fragment;
pub mod kind;
pub mod knife;
pub mod manipulation;
pub mod mesh;
pub mod model;
pub mod physics;
pub mod planner;
pub mod plugin;
pub mod profile;
pub mod render;
pub mod run;
pub mod scene;
pub mod schedule;
pub mod script;
pub mod stage;
pub mod train;

/// The types most users need.
pub mod prelude {
    pub use crate::fragment::{Fragment, FragmentId, Material, Pose, Velocity};
    pub use crate::manipulation::{Manipulation, Ranges};
    pub use crate::mesh::{Mesh, Plane, Shape};
    pub use crate::plugin::{MandolinePlugins, MandolineSystems};
    pub use crate::run::{RunReport, SceneRun};
    pub use crate::scene::{Scene, Step};
}
