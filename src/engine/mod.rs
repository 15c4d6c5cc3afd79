//! The engine: the world in a bevy schedule. Its system sets, fragments, the
//! stage, rapier physics, the renderers and capture, the knife and the cut,
//! export, the scene script, the plugin group and the headless runner, and
//! the data-set format the runner writes. It imports only [`crate::core`].

pub mod capture;
pub mod cut;
pub mod dataset;
pub mod export;
pub mod fragment;
pub mod knife;
pub mod physics;
pub mod plugin;
pub mod render;
pub mod run;
pub mod schedule;
pub mod script;
pub mod stage;
