//! Components shared by the engine's plugins: fragments, their materials and
//! poses, and the kitchen's fixed entities.

use crate::core::mesh::Mesh;
use crate::core::scene::Rgb;
use bevy_ecs::prelude::*;
use glam::{DQuat, DVec3, Quat, Vec3};
use std::sync::Arc;

/// A stable id for a fragment, unique within a run (never reused after a
/// cut despawns the fragment).
#[derive(Clone, Copy, Debug, PartialEq, Eq, PartialOrd, Ord, Hash, serde::Serialize, serde::Deserialize)]
pub struct FragmentId(pub u32);

impl std::fmt::Display for FragmentId {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "#{}", self.0)
    }
}

/// Where a fragment came from.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Lineage {
    /// The fragment this one was cut from; `None` for a whole ingredient.
    pub parent: Option<FragmentId>,
    /// The index (in the run) of the cut that made it.
    pub cut: Option<u32>,
    /// Index of the scene ingredient it descends from.
    pub ingredient: usize,
}

/// A piece of an ingredient: a closed mesh in its body frame (origin at its
/// centroid, metres), its volume (m^3, f64 bookkeeping) and lineage.
#[derive(Component, Clone, Debug)]
pub struct Fragment {
    /// Stable id.
    pub id: FragmentId,
    /// Closed mesh, body frame, metres.
    pub mesh: Arc<Mesh>,
    /// Enclosed volume, m^3.
    pub volume: f64,
    /// Parent and cut.
    pub lineage: Lineage,
}

/// The colours an ingredient shows: skin outside, flesh where cut.
#[derive(Component, Clone, Copy, Debug, PartialEq)]
pub struct Material {
    /// Outer colour, sRGB.
    pub skin: Rgb,
    /// Cut-face colour, sRGB.
    pub flesh: Rgb,
}

/// A rigid pose in the world frame (z up from the floor, metres). Written
/// back from the physics world every step.
#[derive(Component, Clone, Copy, Debug, PartialEq, Default)]
pub struct Pose {
    /// Position of the body frame's origin, metres.
    pub translation: Vec3,
    /// Orientation.
    pub rotation: Quat,
}

impl Pose {
    /// Maps a body-frame point to the world (f64).
    pub fn transform_point(&self, p: DVec3) -> DVec3 {
        self.rotation.as_dquat() * p + self.translation.as_dvec3()
    }

    /// The rotation in f64.
    pub fn rotation_f64(&self) -> DQuat {
        self.rotation.as_dquat()
    }
}

/// Linear and angular velocity, world frame (m/s, rad/s); written back from
/// physics, carried over to the children of a cut.
#[derive(Component, Clone, Copy, Debug, PartialEq, Default)]
pub struct Velocity {
    /// m/s.
    pub linear: Vec3,
    /// rad/s.
    pub angular: Vec3,
}

/// Marks the cutting board entity.
#[derive(Component, Clone, Copy, Debug)]
pub struct Board;

/// Marks the table entity.
#[derive(Component, Clone, Copy, Debug)]
pub struct Table;

/// Counter handing out [`FragmentId`]s.
#[derive(Resource, Clone, Debug, Default)]
pub struct FragmentIds {
    next: u32,
}

impl FragmentIds {
    /// The next unused id.
    pub fn allocate(&mut self) -> FragmentId {
        let id = FragmentId(self.next);
        self.next += 1;
        id
    }
}
