//! The pure core: geometry, the cut's eight parameters, the scene format,
//! the camera model, file helpers and figures. It imports no other wing and
//! names no ECS, physics or rendering crate.

pub mod camera;
pub mod exit;
pub mod figure;
pub mod files;
pub mod kind;
pub mod manipulation;
pub mod mesh;
pub mod planner_kind;
pub mod profile;
pub mod scene;
pub mod shared;
