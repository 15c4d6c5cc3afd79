#![doc = include_str!("../README.md")]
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
pub mod physics_face_hull;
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
