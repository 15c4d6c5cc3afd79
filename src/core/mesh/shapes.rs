//! Ingredient shapes: cuboid, cylinder and the pseudo-vegetables (cucumber,
//! tapered carrot, ellipsoid potato), tessellated into closed meshes lying
//! along the body-frame x axis, centred on the origin, all faces [`FaceTag::Skin`].

use super::{FaceTag, Mesh};
use crate::core::exit::ExitKind;
use glam::DVec3;
use serde::{Deserialize, Serialize};
use std::f64::consts::PI;

/// An ingredient's shape and size, metres. Long shapes lie along x.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub enum Shape {
    /// A box with edge lengths `size` (x, y, z), metres.
    Cuboid {
        /// Edge lengths along x, y, z, metres.
        size: DVec3,
    },
    /// A flat-ended cylinder lying along x.
    Cylinder {
        /// Length along x, metres.
        length: f64,
        /// Radius, metres.
        radius: f64,
    },
    /// A cylinder with rounded, slightly pointed ends.
    Cucumber {
        /// Tip-to-tip length along x, metres.
        length: f64,
        /// Radius of the body, metres.
        radius: f64,
    },
    /// A cone-like root: thick rounded end at -x tapering to a rounded tip at +x.
    Carrot {
        /// Length along x, metres.
        length: f64,
        /// Radius at the thick end, metres.
        radius: f64,
        /// Radius near the tip, metres (smaller than `radius`).
        tip_radius: f64,
    },
    /// An ellipsoid with full extents `size` (x, y, z), metres.
    Potato {
        /// Full extents along x, y, z, metres.
        size: DVec3,
    },
}

/// A shape parameter that cannot make a mesh.
#[derive(Clone, Debug, PartialEq, thiserror::Error)]
#[non_exhaustive]
pub enum ShapeError {
    /// A size is zero, negative or not finite.
    #[error("{field} = {value} m must be a positive, finite length")]
    NonPositive {
        /// The offending parameter's name.
        field: &'static str,
        /// Its value, metres.
        value: f64,
    },
    /// Sizes that contradict each other.
    #[error("{0}")]
    Inconsistent(String),
    /// Too few segments or rings to make a closed solid.
    #[error("tessellation {field} = {value} is too coarse; use at least {min}")]
    TooCoarse {
        /// `segments` or `rings`.
        field: &'static str,
        /// The value given.
        value: u32,
        /// The smallest usable value.
        min: u32,
    },
}

impl ShapeError {
    /// The exit code of a command that this error stops ([`ExitKind`]).
    pub fn exit_kind(&self) -> ExitKind {
        match self {
            Self::NonPositive { .. } | Self::Inconsistent(_) | Self::TooCoarse { .. } => ExitKind::BadInput,
        }
    }
}

/// How finely round shapes are tessellated.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct Tessellation {
    /// Vertices around the axis of round shapes.
    pub segments: u32,
    /// Rings along the axis.
    pub rings: u32,
}

impl Default for Tessellation {
    fn default() -> Self {
        Self { segments: 32, rings: 24 }
    }
}

impl Shape {
    /// Checks every size; the error names the parameter.
    pub fn validate(&self) -> Result<(), ShapeError> {
        let positive = |field: &'static str, value: f64| {
            if value.is_finite() && value > 0.0 {
                Ok(())
            } else {
                Err(ShapeError::NonPositive { field, value })
            }
        };
        match *self {
            Shape::Cuboid { size } | Shape::Potato { size } => {
                positive("size.x", size.x)?;
                positive("size.y", size.y)?;
                positive("size.z", size.z)
            }
            Shape::Cylinder { length, radius } | Shape::Cucumber { length, radius } => {
                positive("length", length)?;
                positive("radius", radius)?;
                if matches!(self, Shape::Cucumber { .. }) && length < 2.0 * radius {
                    return Err(ShapeError::Inconsistent(format!(
                        "a cucumber of radius {radius} m must be at least {} m long (2 x radius); got length = {length}",
                        2.0 * radius
                    )));
                }
                Ok(())
            }
            Shape::Carrot { length, radius, tip_radius } => {
                positive("length", length)?;
                positive("radius", radius)?;
                positive("tip_radius", tip_radius)?;
                if tip_radius >= radius {
                    return Err(ShapeError::Inconsistent(format!(
                        "tip_radius = {tip_radius} m must be smaller than radius = {radius} m"
                    )));
                }
                if length < 2.0 * radius {
                    return Err(ShapeError::Inconsistent(format!(
                        "a carrot of radius {radius} m must be at least {} m long; got length = {length}",
                        2.0 * radius
                    )));
                }
                Ok(())
            }
        }
    }

    /// The shape's kind as a lower-case word (`"cucumber"`, ...).
    pub fn kind(&self) -> &'static str {
        match self {
            Shape::Cuboid { .. } => "cuboid",
            Shape::Cylinder { .. } => "cylinder",
            Shape::Cucumber { .. } => "cucumber",
            Shape::Carrot { .. } => "carrot",
            Shape::Potato { .. } => "potato",
        }
    }

    /// A closed mesh with the default tessellation.
    pub fn mesh(&self) -> Result<Mesh, ShapeError> {
        self.mesh_with(Tessellation::default())
    }

    /// A closed, outward-wound mesh centred on the origin (bounding box
    /// centre), skin on every face.
    pub fn mesh_with(&self, tess: Tessellation) -> Result<Mesh, ShapeError> {
        self.validate()?;
        if tess.segments < 3 {
            return Err(ShapeError::TooCoarse { field: "segments", value: tess.segments, min: 3 });
        }
        if tess.rings < 2 {
            return Err(ShapeError::TooCoarse { field: "rings", value: tess.rings, min: 2 });
        }
        let seg = tess.segments as usize;
        let rings = tess.rings as usize;
        let mesh = match *self {
            Shape::Cuboid { size } => cuboid(size),
            Shape::Cylinder { length, radius } => {
                let mut profile = vec![(0.0, 0.0)];
                profile.extend((0..=rings).map(|i| (length * i as f64 / rings as f64, radius)));
                profile.push((length, 0.0));
                lathe(&profile, seg, DVec3::ONE)
            }
            Shape::Cucumber { length, radius } => {
                let u0 = (0.8 * radius / length).min(0.5);
                let r = |u: f64| radius * 1f64.min((u / u0).sqrt()).min(((1.0 - u) / u0).sqrt());
                lathe(&sampled_profile(length, rings, r), seg, DVec3::ONE)
            }
            Shape::Carrot { length, radius, tip_radius } => {
                let u0 = (0.5 * radius / length).min(0.5);
                let u1 = (tip_radius / length).min(0.5);
                let r = |u: f64| {
                    let thick = radius * (u / u0).sqrt();
                    let taper = radius + (tip_radius - radius) * (u - u0) / (1.0 - u0);
                    let tip = tip_radius * ((1.0 - u) / u1).sqrt();
                    thick.min(taper).min(tip).max(0.0)
                };
                lathe(&sampled_profile(length, rings, r), seg, DVec3::ONE)
            }
            Shape::Potato { size } => {
                let r = |u: f64| (1.0 - (2.0 * u - 1.0).powi(2)).max(0.0).sqrt();
                let profile = sampled_profile(size.x, rings, r);
                lathe(&profile, seg, DVec3::new(1.0, 0.5 * size.y, 0.5 * size.z))
            }
        };
        Ok(mesh)
    }
}

/// Axial profile `(x, r)` from pole to pole, with rings bunched at the ends
/// (cosine spacing) where the radius changes fastest.
fn sampled_profile(length: f64, rings: usize, r: impl Fn(f64) -> f64) -> Vec<(f64, f64)> {
    let n = rings + 1;
    (0..=n)
        .map(|i| {
            let u = 0.5 * (1.0 - (PI * i as f64 / n as f64).cos());
            let u = if i == 0 {
                0.0
            } else if i == n {
                1.0
            } else {
                u
            };
            let radius = if i == 0 || i == n { 0.0 } else { r(u) };
            (u * length, radius)
        })
        .collect()
}

/// Surface of revolution about x. `profile` runs from a pole (r = 0) to a
/// pole; `scale` stretches the result (y, z radii for ellipsoids). The result
/// is centred on its bounding-box centre and wound outward.
fn lathe(profile: &[(f64, f64)], segments: usize, scale: DVec3) -> Mesh {
    let length = profile.last().map_or(0.0, |p| p.0);
    let ring_count = profile.len() - 2;
    let mut m = Mesh::default();
    m.positions.push(DVec3::new(profile[0].0, 0.0, 0.0));
    for &(x, r) in &profile[1..profile.len() - 1] {
        for j in 0..segments {
            let th = 2.0 * PI * j as f64 / segments as f64;
            m.positions.push(DVec3::new(x, r * th.cos(), r * th.sin()));
        }
    }
    let last_pole = m.positions.len() as u32;
    m.positions.push(DVec3::new(length, 0.0, 0.0));
    let ring = |i: usize, j: usize| (1 + i * segments + j % segments) as u32;
    for j in 0..segments {
        m.triangles.push([0, ring(0, j), ring(0, j + 1)]);
        m.triangles.push([last_pole, ring(ring_count - 1, j + 1), ring(ring_count - 1, j)]);
    }
    for i in 0..ring_count - 1 {
        for j in 0..segments {
            let (a, b, c, d) = (ring(i, j), ring(i, j + 1), ring(i + 1, j), ring(i + 1, j + 1));
            m.triangles.push([a, c, d]);
            m.triangles.push([a, d, b]);
        }
    }
    m.tags = vec![FaceTag::Skin; m.triangles.len()];
    let centre = DVec3::new(0.5 * length, 0.0, 0.0);
    let mut m = m.map_positions(|p| (p - centre) * scale);
    if m.volume() < 0.0 {
        for t in &mut m.triangles {
            t.swap(1, 2);
        }
    }
    m
}

/// A box of edge lengths `size` centred on the origin, 12 outward triangles.
fn cuboid(size: DVec3) -> Mesh {
    let h = 0.5 * size;
    let positions = (0..8)
        .map(|i| {
            DVec3::new(
                if i & 1 == 0 { -h.x } else { h.x },
                if i & 2 == 0 { -h.y } else { h.y },
                if i & 4 == 0 { -h.z } else { h.z },
            )
        })
        .collect();
    let quads: [[u32; 4]; 6] = [
        [0, 2, 3, 1], // -z
        [4, 5, 7, 6], // +z
        [0, 1, 5, 4], // -y
        [2, 6, 7, 3], // +y
        [0, 4, 6, 2], // -x
        [1, 3, 7, 5], // +x
    ];
    let triangles = quads.iter().flat_map(|q| [[q[0], q[1], q[2]], [q[0], q[2], q[3]]]).collect::<Vec<_>>();
    Mesh { tags: vec![FaceTag::Skin; triangles.len()], positions, triangles }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn all_shapes() -> Vec<Shape> {
        vec![
            Shape::Cuboid { size: DVec3::new(0.1, 0.05, 0.03) },
            Shape::Cylinder { length: 0.12, radius: 0.025 },
            Shape::Cucumber { length: 0.2, radius: 0.02 },
            Shape::Carrot { length: 0.16, radius: 0.018, tip_radius: 0.004 },
            Shape::Potato { size: DVec3::new(0.09, 0.06, 0.05) },
        ]
    }

    #[test]
    fn every_shape_is_closed_and_outward() {
        for s in all_shapes() {
            let m = s.mesh().expect("mesh");
            m.check_closed().unwrap_or_else(|e| panic!("{}: {e}", s.kind()));
            let (lo, hi) = m.bounds();
            assert!((lo + hi).length() < 1e-9, "{} not centred", s.kind());
        }
    }

    #[test]
    fn volumes_match_formulas() {
        let cyl = Shape::Cylinder { length: 0.12, radius: 0.025 }
            .mesh_with(Tessellation { segments: 256, rings: 4 });
        let exact = PI * 0.025f64.powi(2) * 0.12;
        assert!((cyl.expect("cyl").volume() / exact - 1.0).abs() < 1e-3);
        let pot = Shape::Potato { size: DVec3::new(0.09, 0.06, 0.05) }
            .mesh_with(Tessellation { segments: 256, rings: 256 })
            .expect("potato");
        let exact = 4.0 / 3.0 * PI * 0.045 * 0.03 * 0.025;
        assert!((pot.volume() / exact - 1.0).abs() < 1e-3);
    }

    #[test]
    fn bad_sizes_name_the_parameter() {
        let e = Shape::Cylinder { length: 0.1, radius: -0.01 }.validate().expect_err("negative");
        assert!(e.to_string().contains("radius"), "{e}");
        let e = Shape::Carrot { length: 0.1, radius: 0.01, tip_radius: 0.02 }.validate().expect_err("tip");
        assert!(e.to_string().contains("tip_radius"), "{e}");
        let e = Shape::Cuboid { size: DVec3::new(0.1, 0.0, 0.1) }.mesh().expect_err("zero");
        assert!(e.to_string().contains("size.y"), "{e}");
    }
}
