//! Pure geometry: closed triangle meshes with per-face material tags, the
//! ingredient shapes, and the plane splitter with capping.
//!
//! Nothing here imports an ECS, physics or rendering type, so every invariant
//! (closedness, consistent winding, volume conservation) is tested on its own.
//! Positions are `f64` metres so that volume bookkeeping stays exact to about
//! 1e-12 relative through many cuts; physics and rendering take `f32` copies.

mod shapes;
mod split;

pub use shapes::{Shape, ShapeError, Tessellation};
pub use split::{
    CapFailure, MIN_EDGE, Pieces, Plane, Side, SplitError, SplitKind, SplitOptions, SplitResult, split,
    split_into_pieces,
};

use crate::core::exit::ExitKind;
use glam::DVec3;
use std::collections::HashMap;

/// Which material a face shows: the ingredient's outer skin, or the flesh that
/// a cut exposed.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, serde::Serialize, serde::Deserialize)]
pub enum FaceTag {
    /// The uncut outer surface.
    Skin,
    /// A face created by a cut (a cap).
    Flesh,
}

/// A triangle mesh in some frame, in metres; triangles wind counter-clockwise
/// seen from outside (outward normals), one [`FaceTag`] per triangle.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct Mesh {
    /// Vertex positions, metres.
    pub positions: Vec<DVec3>,
    /// Vertex indices of each triangle, counter-clockwise from outside.
    pub triangles: Vec<[u32; 3]>,
    /// Material of each triangle (same length as `triangles`).
    pub tags: Vec<FaceTag>,
}

/// Why a mesh is not a closed, consistently wound 2-manifold.
#[derive(Clone, Debug, PartialEq, thiserror::Error)]
#[non_exhaustive]
pub enum TopologyError {
    /// An edge is used by only one triangle: the surface has a hole there.
    #[error("open edge {0}-{1}: it borders only one triangle (the mesh has a hole)")]
    OpenEdge(u32, u32),
    /// The same directed edge appears twice: two neighbours wind the same way,
    /// or more than two triangles share the edge.
    #[error("edge {0}-{1} is used twice in the same direction (inconsistent winding or a non-manifold edge)")]
    RepeatedEdge(u32, u32),
    /// A triangle repeats a vertex or refers to a vertex that does not exist.
    #[error("triangle {0} is degenerate or indexes a missing vertex")]
    BadTriangle(usize),
    /// `tags` and `triangles` differ in length.
    #[error("{tags} face tags for {triangles} triangles")]
    TagCount {
        /// Number of tags.
        tags: usize,
        /// Number of triangles.
        triangles: usize,
    },
    /// The mesh encloses no positive volume (it is inside-out or flat).
    #[error("the mesh encloses a volume of {0:e} m^3; it must be positive (outward winding)")]
    NonPositiveVolume(f64),
}

impl TopologyError {
    /// The exit code of a command that this error stops ([`ExitKind`]).
    pub fn exit_kind(&self) -> ExitKind {
        match self {
            Self::OpenEdge(..)
            | Self::RepeatedEdge(..)
            | Self::BadTriangle(_)
            | Self::TagCount { .. }
            | Self::NonPositiveVolume(_) => ExitKind::BadInput,
        }
    }
}

impl Mesh {
    /// Number of triangles.
    pub fn triangle_count(&self) -> usize {
        self.triangles.len()
    }

    /// The three corners of triangle `i`.
    pub fn corners(&self, i: usize) -> [DVec3; 3] {
        let [a, b, c] = self.triangles[i];
        [self.positions[a as usize], self.positions[b as usize], self.positions[c as usize]]
    }

    /// A reference point inside the vertex cloud (the mean vertex); volume
    /// sums use it to avoid cancellation far from the origin.
    pub fn mean_vertex(&self) -> DVec3 {
        if self.positions.is_empty() {
            return DVec3::ZERO;
        }
        self.positions.iter().copied().sum::<DVec3>() / self.positions.len() as f64
    }

    /// Enclosed volume in m^3 (signed: positive for outward winding), summed
    /// in f64 relative to `origin`.
    pub fn volume_about(&self, origin: DVec3) -> f64 {
        let mut six_v = 0.0;
        for i in 0..self.triangles.len() {
            let [a, b, c] = self.corners(i);
            six_v += tetra6(a - origin, b - origin, c - origin);
        }
        six_v / 6.0
    }

    /// Enclosed volume in m^3, relative to the mean vertex.
    pub fn volume(&self) -> f64 {
        self.volume_about(self.mean_vertex())
    }

    /// Centre of the enclosed volume (uniform density), metres.
    pub fn centroid(&self) -> DVec3 {
        let o = self.mean_vertex();
        let mut six_v = 0.0;
        let mut moment = DVec3::ZERO;
        for i in 0..self.triangles.len() {
            let [a, b, c] = self.corners(i);
            let (a, b, c) = (a - o, b - o, c - o);
            let w = tetra6(a, b, c);
            six_v += w;
            moment += w * (a + b + c);
        }
        if six_v.abs() < f64::MIN_POSITIVE {
            return o;
        }
        o + moment / (4.0 * six_v)
    }

    /// Axis-aligned bounds `(min, max)`, metres.
    pub fn bounds(&self) -> (DVec3, DVec3) {
        let mut lo = DVec3::splat(f64::INFINITY);
        let mut hi = DVec3::splat(f64::NEG_INFINITY);
        for p in &self.positions {
            lo = lo.min(*p);
            hi = hi.max(*p);
        }
        (lo, hi)
    }

    /// Total area of the faces with tag `tag`, m^2.
    pub fn area_of(&self, tag: FaceTag) -> f64 {
        (0..self.triangles.len())
            .filter(|&i| self.tags[i] == tag)
            .map(|i| {
                let [a, b, c] = self.corners(i);
                0.5 * (b - a).cross(c - a).length()
            })
            .sum()
    }

    /// A copy with every vertex mapped by `f` (an isometry keeps it closed).
    pub fn map_positions(&self, f: impl Fn(DVec3) -> DVec3) -> Mesh {
        Mesh {
            positions: self.positions.iter().map(|p| f(*p)).collect(),
            triangles: self.triangles.clone(),
            tags: self.tags.clone(),
        }
    }

    /// Checks that the mesh is closed and consistently wound: every directed
    /// edge appears exactly once and its reverse exactly once, and the volume
    /// is positive.
    pub fn check_closed(&self) -> Result<(), TopologyError> {
        if self.tags.len() != self.triangles.len() {
            return Err(TopologyError::TagCount { tags: self.tags.len(), triangles: self.triangles.len() });
        }
        let n = self.positions.len() as u32;
        let mut directed: HashMap<(u32, u32), u32> = HashMap::with_capacity(self.triangles.len() * 3);
        for (i, t) in self.triangles.iter().enumerate() {
            if t[0] == t[1] || t[1] == t[2] || t[0] == t[2] || t.iter().any(|&v| v >= n) {
                return Err(TopologyError::BadTriangle(i));
            }
            for k in 0..3 {
                let e = (t[k], t[(k + 1) % 3]);
                let count = directed.entry(e).or_insert(0);
                *count += 1;
                if *count > 1 {
                    return Err(TopologyError::RepeatedEdge(e.0, e.1));
                }
            }
        }
        let mut open: Vec<(u32, u32)> =
            directed.keys().filter(|(a, b)| !directed.contains_key(&(*b, *a))).copied().collect();
        open.sort_unstable();
        if let Some(&(a, b)) = open.first() {
            return Err(TopologyError::OpenEdge(a, b));
        }
        let v = self.volume();
        if v <= 0.0 || !v.is_finite() {
            return Err(TopologyError::NonPositiveVolume(v));
        }
        Ok(())
    }

    /// Splits the mesh into its edge-connected components, each with compacted
    /// vertices, in order of their lowest triangle index (deterministic).
    pub fn connected_components(&self) -> Vec<Mesh> {
        let n = self.positions.len();
        let mut parent: Vec<u32> = (0..n as u32).collect();
        fn find(parent: &mut [u32], mut x: u32) -> u32 {
            while parent[x as usize] != x {
                parent[x as usize] = parent[parent[x as usize] as usize];
                x = parent[x as usize];
            }
            x
        }
        for t in &self.triangles {
            let r0 = find(&mut parent, t[0]);
            for &v in &t[1..] {
                let r = find(&mut parent, v);
                if r != r0 {
                    parent[r as usize] = r0;
                }
            }
        }
        let mut component_of_root = vec![usize::MAX; n];
        let mut groups: Vec<Vec<usize>> = Vec::new();
        for (i, t) in self.triangles.iter().enumerate() {
            let root = find(&mut parent, t[0]) as usize;
            if component_of_root[root] == usize::MAX {
                component_of_root[root] = groups.len();
                groups.push(Vec::new());
            }
            groups[component_of_root[root]].push(i);
        }
        if groups.len() <= 1 {
            return vec![self.clone()];
        }
        groups.iter().map(|tris| self.subset(tris)).collect()
    }

    /// The triangles `tris` with compacted vertices, in first-use order.
    fn subset(&self, tris: &[usize]) -> Mesh {
        let mut remap = vec![u32::MAX; self.positions.len()];
        let mut out = Mesh::default();
        for &i in tris {
            let t = self.triangles[i];
            let mut nt = [0u32; 3];
            for k in 0..3 {
                let slot = &mut remap[t[k] as usize];
                if *slot == u32::MAX {
                    *slot = out.positions.len() as u32;
                    out.positions.push(self.positions[t[k] as usize]);
                }
                nt[k] = *slot;
            }
            out.triangles.push(nt);
            out.tags.push(self.tags[i]);
        }
        out
    }
}

/// Six times the signed volume of the tetrahedron (origin, a, b, c).
impl Mesh {
    /// Collapses every edge shorter than `min_edge` metres whose collapse
    /// keeps the mesh a closed manifold, and returns how many it collapsed.
    ///
    /// An edge (a, b) is collapsed when it borders exactly two triangles and
    /// a and b have no common neighbour but those triangles' third vertices
    /// (the link condition); the two triangles go, and a and b become one
    /// vertex. That vertex is placed where the enclosed volume is unchanged:
    /// the volume is linear in one vertex's position, so the point nearest
    /// the edge's midpoint on that plane keeps it exactly (to rounding). An
    /// edge whose collapse would move the vertex farther than `min_edge`
    /// from the midpoint, or that fails the link condition, is left as it is.
    pub fn collapse_short_edges(&mut self, min_edge: f64) -> usize {
        let mut collapsed = 0;
        while self.positions.len() > 4 {
            let mut adjacent: Vec<Vec<usize>> = vec![Vec::new(); self.positions.len()];
            let mut short: Vec<(f64, u32, u32)> = Vec::new();
            for (i, t) in self.triangles.iter().enumerate() {
                for k in 0..3 {
                    adjacent[t[k] as usize].push(i);
                    let (a, b) = (t[k], t[(k + 1) % 3]);
                    let len = (self.positions[a as usize] - self.positions[b as usize]).length();
                    if a < b && len < min_edge {
                        short.push((len, a, b));
                    }
                }
            }
            short.sort_by(|x, y| x.0.total_cmp(&y.0).then((x.1, x.2).cmp(&(y.1, y.2))));
            let Some((a, b, x, shared)) = short.iter().find_map(|&(_, a, b)| {
                self.plan_collapse(&adjacent, a, b, min_edge).map(|(x, s)| (a, b, x, s))
            }) else {
                break;
            };
            self.positions[a as usize] = x;
            for &t in &adjacent[b as usize] {
                for v in &mut self.triangles[t] {
                    if *v == b {
                        *v = a;
                    }
                }
            }
            let mut keep = (0..self.triangles.len()).map(|i| !shared.contains(&i));
            self.tags.retain(|_| keep.next().unwrap_or(true));
            let mut keep = (0..self.triangles.len()).map(|i| !shared.contains(&i));
            self.triangles.retain(|_| keep.next().unwrap_or(true));
            collapsed += 1;
        }
        if collapsed > 0 {
            self.drop_unused_vertices();
        }
        collapsed
    }

    /// Where edge (a, b) collapses to, and the two triangles it removes;
    /// `None` if it cannot collapse (see [`Mesh::collapse_short_edges`]).
    fn plan_collapse(
        &self,
        adjacent: &[Vec<usize>],
        a: u32,
        b: u32,
        min_edge: f64,
    ) -> Option<(DVec3, [usize; 2])> {
        let (ta, tb) = (&adjacent[a as usize], &adjacent[b as usize]);
        let shared: Vec<usize> = ta.iter().copied().filter(|t| tb.contains(t)).collect();
        let [s0, s1] = shared[..] else { return None };
        let third = |t: usize| self.triangles[t].into_iter().find(|&v| v != a && v != b);
        let (c0, c1) = (third(s0)?, third(s1)?);
        if c0 == c1 {
            return None;
        }
        let ring = |list: &[usize], me: u32| -> std::collections::BTreeSet<u32> {
            list.iter().flat_map(|&t| self.triangles[t]).filter(|&v| v != me).collect()
        };
        let (na, nb) = (ring(ta, a), ring(tb, b));
        let common: Vec<u32> = na.intersection(&nb).copied().filter(|&v| v != a && v != b).collect();
        if common.len() != 2 || !common.contains(&c0) || !common.contains(&c1) {
            return None;
        }
        // Volume about the midpoint m, before and as a function of x - m.
        let m = 0.5 * (self.positions[a as usize] + self.positions[b as usize]);
        let mut before = 0.0;
        let mut g = DVec3::ZERO;
        let mut fan: Vec<usize> = ta.iter().chain(tb.iter()).copied().collect();
        fan.sort_unstable();
        fan.dedup();
        for &t in &fan {
            let tri = self.triangles[t];
            let [p, q, r] = tri.map(|v| self.positions[v as usize] - m);
            before += tetra6(p, q, r);
            if t == s0 || t == s1 {
                continue;
            }
            // Rotate so the merged vertex comes first (same winding).
            let k = tri.iter().position(|&v| v == a || v == b)?;
            let (q, r) = (tri[(k + 1) % 3], tri[(k + 2) % 3]);
            g += (self.positions[q as usize] - m).cross(self.positions[r as usize] - m);
        }
        let gg = g.length_squared();
        if !gg.is_normal() {
            return None;
        }
        let offset = g * (before / gg);
        if offset.length() > min_edge {
            return None;
        }
        // No remaining triangle of the fan may fold over: a flipped normal
        // would make the surface cross itself, and a later cut's section too.
        let x = m + offset;
        for &t in &fan {
            if t == s0 || t == s1 {
                continue;
            }
            let tri = self.triangles[t];
            let old = tri.map(|v| self.positions[v as usize]);
            let new = tri.map(|v| if v == a || v == b { x } else { self.positions[v as usize] });
            let normal = |p: [DVec3; 3]| (p[1] - p[0]).cross(p[2] - p[0]);
            if normal(old).dot(normal(new)) <= 0.0 {
                return None;
            }
        }
        Some((x, [s0, s1]))
    }

    /// Removes vertices no triangle uses, keeping the others in order.
    fn drop_unused_vertices(&mut self) {
        let mut used = vec![false; self.positions.len()];
        for t in &self.triangles {
            for &v in t {
                used[v as usize] = true;
            }
        }
        let mut remap = vec![u32::MAX; self.positions.len()];
        let mut positions = Vec::with_capacity(self.positions.len());
        for (i, p) in self.positions.iter().enumerate() {
            if used[i] {
                remap[i] = positions.len() as u32;
                positions.push(*p);
            }
        }
        for t in &mut self.triangles {
            for v in t.iter_mut() {
                *v = remap[*v as usize];
            }
        }
        self.positions = positions;
    }
}

fn tetra6(a: DVec3, b: DVec3, c: DVec3) -> f64 {
    a.dot(b.cross(c))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn unit_cube_volume_centroid_and_closedness() {
        let m = Shape::Cuboid { size: DVec3::new(1.0, 2.0, 3.0) }.mesh().expect("cuboid");
        m.check_closed().expect("closed");
        assert!((m.volume() - 6.0).abs() < 1e-12);
        assert!(m.centroid().length() < 1e-12);
    }

    #[test]
    fn open_and_flipped_meshes_are_named() {
        let mut m = Shape::Cuboid { size: DVec3::ONE }.mesh().expect("cuboid");
        let mut flipped = m.clone();
        for t in &mut flipped.triangles {
            t.swap(1, 2);
        }
        assert!(matches!(flipped.check_closed(), Err(TopologyError::NonPositiveVolume(_))));
        m.triangles.pop();
        m.tags.pop();
        assert!(matches!(m.check_closed(), Err(TopologyError::OpenEdge(..))));
    }

    #[test]
    fn components_of_two_disjoint_boxes() {
        let a = Shape::Cuboid { size: DVec3::ONE }.mesh().expect("cuboid");
        let mut b = a.map_positions(|p| p + DVec3::X * 3.0);
        let off = a.positions.len() as u32;
        for t in &mut b.triangles {
            for v in t.iter_mut() {
                *v += off;
            }
        }
        let mut both = a.clone();
        both.positions.extend(b.positions);
        both.triangles.extend(b.triangles);
        both.tags.extend(b.tags);
        let parts = both.connected_components();
        assert_eq!(parts.len(), 2);
        for p in &parts {
            p.check_closed().expect("closed part");
            assert!((p.volume() - 1.0).abs() < 1e-12);
        }
    }
}
