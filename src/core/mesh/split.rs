//! Splitting a closed mesh by a plane into two closed, consistently wound
//! meshes whose cut faces (caps) are triangulated and tagged flesh.
//!
//! The algorithm:
//! 1. classify each vertex by signed distance: positive, negative, or on the
//!    plane (within `epsilon`, snapped);
//! 2. clip each triangle crossing the plane; an edge from a strictly positive
//!    to a strictly negative vertex gets one intersection vertex shared by
//!    both sides; vertices on the plane belong to both sides; a triangle lying
//!    in the plane goes to the side its outward normal faces away from;
//! 3. each side's open boundary (directed edges with no reverse) lies in the
//!    plane: it is projected to 2D and capped with a constrained Delaunay
//!    triangulation (spade), keeping the triangles inside the section by the
//!    even-odd rule, so convex and non-convex sections, several loops and
//!    sections with holes all close;
//! 4. each cap is verified against its side's boundary before the side is
//!    returned; a degenerate case the capping cannot close is an error, never
//!    a silently open mesh. (The input must be closed: every mesh the engine
//!    makes is; the property tests check every output whole.)

use super::{FaceTag, Mesh, TopologyError};
use crate::core::exit::ExitKind;
use glam::DVec3;
use spade::{ConstrainedDelaunayTriangulation, Point2, Triangulation};
use std::collections::HashMap;

/// An oriented plane `normal . p = offset` (metres); `normal` is unit length.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Plane {
    /// Unit normal; the positive side is where it points.
    pub normal: DVec3,
    /// Signed distance of the plane from the origin along `normal`, metres.
    pub offset: f64,
}

impl Plane {
    /// The plane through `point` with normal `normal` (normalised here).
    pub fn from_point_normal(point: DVec3, normal: DVec3) -> Plane {
        let n = normal.normalize();
        Plane { normal: n, offset: n.dot(point) }
    }

    /// Signed distance of `p` from the plane, metres (positive on the normal side).
    pub fn distance(&self, p: DVec3) -> f64 {
        self.normal.dot(p) - self.offset
    }

    /// The same plane seen from a frame in which points are `f(p)`; `f` must
    /// be a rigid motion given as rotation `rot` then translation `trans`.
    pub fn transformed(&self, rot: glam::DQuat, trans: DVec3) -> Plane {
        let n = rot * self.normal;
        let point = rot * (self.normal * self.offset) + trans;
        Plane::from_point_normal(point, n)
    }
}

/// Edges of a split's pieces shorter than this are collapsed (volume kept),
/// metres: 100 nm, far below any feature of food and far above rounding.
/// (At 1 µm a collapse could fold the surface enough that a later cut's
/// section crossed itself; the sequential-cut property test found it.)
pub const MIN_EDGE: f64 = 1e-7;

/// Which side of a plane.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub enum Side {
    /// Where the plane normal points.
    Positive,
    /// Opposite the normal.
    Negative,
}

impl std::fmt::Display for Side {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(match self {
            Side::Positive => "positive",
            Side::Negative => "negative",
        })
    }
}

/// Tolerances of a split, metres.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct SplitOptions {
    /// Vertices closer to the plane than this are taken to lie on it.
    pub epsilon: f64,
    /// A resulting piece thinner than this along the plane normal is refused.
    pub min_thickness: f64,
    /// A resulting piece smaller than this (m^3) is refused.
    pub min_volume: f64,
}

impl Default for SplitOptions {
    fn default() -> Self {
        Self { epsilon: 1e-9, min_thickness: 1e-3, min_volume: 1e-8 }
    }
}

/// What a split produced.
#[derive(Clone, Debug, PartialEq)]
pub enum SplitResult<T> {
    /// The plane crosses the mesh: the part on each side.
    Pair {
        /// Opposite the normal.
        negative: T,
        /// On the normal's side.
        positive: T,
    },
    /// The whole mesh is on the negative side (or touches the plane).
    Negative,
    /// The whole mesh is on the positive side (or touches the plane).
    Positive,
}

/// Why a split was refused.
#[derive(Clone, Debug, PartialEq, thiserror::Error)]
#[non_exhaustive]
pub enum SplitError {
    /// The input is not a closed, consistently wound mesh.
    #[error("the mesh to split is not closed: {0}")]
    OpenInput(#[source] TopologyError),
    /// A piece would be thinner than the minimum (a grazing cut).
    #[error(
        "the {side} piece would be {thickness:.5} m thick, under the minimum of {min} m (a grazing cut); move the cut inward"
    )]
    TooThin {
        /// Which piece.
        side: Side,
        /// Its extent along the plane normal, metres.
        thickness: f64,
        /// `SplitOptions::min_thickness`, metres.
        min: f64,
    },
    /// A piece would be smaller than the minimum volume.
    #[error("a {side} piece would be {volume:.3e} m^3, under the minimum of {min:.3e} m^3 (a crumb)")]
    TooSmall {
        /// Which piece.
        side: Side,
        /// Its volume, m^3.
        volume: f64,
        /// `SplitOptions::min_volume`, m^3.
        min: f64,
    },
    /// The section could not be capped into a closed piece (a degenerate or
    /// self-touching section beyond the tolerances).
    #[error("the cross-section could not be capped ({0}); nudge the cut plane by a fraction of a millimetre")]
    Capping(CapFailure),
    /// The plane is not finite or its normal is not unit length.
    #[error("the cut plane is invalid (normal {0:?}); its normal must be finite and non-zero")]
    BadPlane(DVec3),
}

/// Why a cross-section could not be capped ([`SplitError::Capping`]).
#[derive(Clone, Debug, PartialEq, thiserror::Error)]
#[non_exhaustive]
pub enum CapFailure {
    /// A half did not stay closed when its nanometre edges were collapsed.
    #[error("{side} half after edge collapse: {cause}")]
    Collapse {
        /// Which half.
        side: Side,
        /// What is open.
        cause: TopologyError,
    },
    /// The cap does not close the half's open boundary.
    #[error("{side} half: {cause}")]
    Cap {
        /// Which half.
        side: Side,
        /// What is open.
        cause: TopologyError,
    },
    /// The section could not be triangulated.
    #[error("triangulation failed: {0:?}")]
    Triangulation(spade::InsertionError),
    /// Section vertices fall on one another in the plane.
    #[error("{0} section vertices coincide")]
    Coincident(usize),
    /// Section edges cross each other.
    #[error("{0} section edges cross each other")]
    Crossing(usize),
}

impl SplitError {
    /// The exit code of a command that this error stops ([`ExitKind`]).
    pub fn exit_kind(&self) -> ExitKind {
        match self {
            // The cut cannot be made: the step that asked for it fails.
            Self::OpenInput(_) | Self::TooThin { .. } | Self::TooSmall { .. } | Self::Capping(_) => {
                ExitKind::Script
            }
            Self::BadPlane(_) => ExitKind::Failed,
        }
    }
}

crate::core::kind::kinds! {
    /// The kind of a [`SplitError`], for counting refusals
    /// ([`crate::engine::cut::CutStats::refused`]).
    pub enum SplitKind {
        /// [`SplitError::TooThin`].
        TooThin => "too thin",
        /// [`SplitError::TooSmall`].
        TooSmall => "too small",
        /// [`SplitError::Capping`].
        Capping => "capping",
        /// [`SplitError::OpenInput`].
        OpenInput => "open input",
        /// [`SplitError::BadPlane`].
        BadPlane => "bad plane",
    }
}

impl SplitError {
    /// A stable name for counting refusals ([`crate::engine::cut::CutStats::refused`]).
    pub fn kind(&self) -> SplitKind {
        match self {
            Self::TooThin { .. } => SplitKind::TooThin,
            Self::TooSmall { .. } => SplitKind::TooSmall,
            Self::Capping(_) => SplitKind::Capping,
            Self::OpenInput(_) => SplitKind::OpenInput,
            Self::BadPlane(_) => SplitKind::BadPlane,
        }
    }
}

#[derive(Clone, Copy, PartialEq, Eq, Debug)]
enum Class {
    Pos,
    Neg,
    On,
}

/// Splits `mesh` by `plane` into two closed halves (each possibly several
/// connected pieces). Halves are not checked against the minimum sizes; see
/// [`split_into_pieces`].
pub fn split(mesh: &Mesh, plane: &Plane, opts: &SplitOptions) -> Result<SplitResult<Mesh>, SplitError> {
    if !plane.normal.is_finite() || (plane.normal.length() - 1.0).abs() > 1e-6 || !plane.offset.is_finite() {
        return Err(SplitError::BadPlane(plane.normal));
    }
    let dist: Vec<f64> = mesh.positions.iter().map(|p| plane.distance(*p)).collect();
    let class: Vec<Class> = dist
        .iter()
        .map(|&d| {
            if d.abs() <= opts.epsilon {
                Class::On
            } else if d > 0.0 {
                Class::Pos
            } else {
                Class::Neg
            }
        })
        .collect();
    if !class.contains(&Class::Neg) {
        return Ok(SplitResult::Positive);
    }
    if !class.contains(&Class::Pos) {
        return Ok(SplitResult::Negative);
    }

    let (positions, sides) = clip_triangles(mesh, plane, &class, &dist);

    let mut on_plane: Vec<bool> = class.iter().map(|c| *c == Class::On).collect();
    on_plane.resize(positions.len(), true);
    let mut negative = close_side(&positions, &on_plane, &sides[0], plane, Side::Negative)?;
    let mut positive = close_side(&positions, &on_plane, &sides[1], plane, Side::Positive)?;
    // A plane passing a hair from a vertex leaves nanometre edges that
    // would open the pieces under any tolerance weld downstream.
    for (side, half) in [(Side::Negative, &mut negative), (Side::Positive, &mut positive)] {
        if half.collapse_short_edges(MIN_EDGE) > 0 {
            half.check_closed().map_err(|cause| SplitError::Capping(CapFailure::Collapse { side, cause }))?;
        }
    }
    Ok(SplitResult::Pair { negative, positive })
}

/// The triangles of each side of a cut, with their tags: [negative, positive].
type Sides = [Vec<([u32; 3], FaceTag)>; 2];

/// Each side's triangles of `mesh` ([negative, positive]) with those
/// crossing `plane` clipped, and the vertex buffer they share: the
/// originals, then the points where edges cross the plane.
fn clip_triangles(mesh: &Mesh, plane: &Plane, class: &[Class], dist: &[f64]) -> (Vec<DVec3>, Sides) {
    let mut positions = mesh.positions.clone();
    let mut edge_point: HashMap<(u32, u32), u32> = HashMap::new();
    let mut sides: Sides = [Vec::new(), Vec::new()];
    let mut poly: Vec<u32> = Vec::with_capacity(4);

    for (ti, tri) in mesh.triangles.iter().enumerate() {
        let tag = mesh.tags[ti];
        let c = [class[tri[0] as usize], class[tri[1] as usize], class[tri[2] as usize]];
        let has_pos = c.contains(&Class::Pos);
        let has_neg = c.contains(&Class::Neg);
        match (has_pos, has_neg) {
            (true, false) => sides[1].push((*tri, tag)),
            (false, true) => sides[0].push((*tri, tag)),
            (false, false) => {
                // In the plane: it bounds the side its normal points away from.
                let [a, b, cc] = mesh.corners(ti);
                let up = (b - a).cross(cc - a).dot(plane.normal) > 0.0;
                sides[if up { 0 } else { 1 }].push((*tri, tag));
            }
            (true, true) => {
                for (side_index, keep) in [(0, Class::Neg), (1, Class::Pos)] {
                    poly.clear();
                    for k in 0..3 {
                        let (i, j) = (tri[k], tri[(k + 1) % 3]);
                        let (ci, cj) = (class[i as usize], class[j as usize]);
                        if ci == keep || ci == Class::On {
                            poly.push(i);
                        }
                        let crosses = matches!((ci, cj), (Class::Pos, Class::Neg) | (Class::Neg, Class::Pos));
                        if crosses {
                            let key = (i.min(j), i.max(j));
                            let v = *edge_point.entry(key).or_insert_with(|| {
                                let (a, b) = (key.0 as usize, key.1 as usize);
                                let t = dist[a] / (dist[a] - dist[b]);
                                let p = positions[a] + (positions[b] - positions[a]) * t;
                                positions.push(p);
                                (positions.len() - 1) as u32
                            });
                            poly.push(v);
                        }
                    }
                    for k in 1..poly.len().saturating_sub(1) {
                        sides[side_index].push(([poly[0], poly[k], poly[k + 1]], tag));
                    }
                }
            }
        }
    }
    (positions, sides)
}

/// The pieces of a split, each closed, each above the minimum sizes.
#[derive(Clone, Debug, PartialEq)]
pub struct Pieces {
    /// Connected pieces opposite the normal.
    pub negative: Vec<Mesh>,
    /// Connected pieces on the normal's side.
    pub positive: Vec<Mesh>,
}

/// Splits `mesh` and separates each half into connected pieces; refuses the
/// split if any piece would be thinner or smaller than `opts` allows.
/// Returns `Ok(None)` when the plane does not cross the mesh.
pub fn split_into_pieces(
    mesh: &Mesh,
    plane: &Plane,
    opts: &SplitOptions,
) -> Result<Option<Pieces>, SplitError> {
    // A grazing plane is refused before any work, on the vertex extents.
    let (mut lo, mut hi) = (f64::INFINITY, f64::NEG_INFINITY);
    for p in &mesh.positions {
        let d = plane.distance(*p);
        lo = lo.min(d);
        hi = hi.max(d);
    }
    if hi <= opts.epsilon || lo >= -opts.epsilon {
        return Ok(None);
    }
    if hi < opts.min_thickness {
        return Err(SplitError::TooThin { side: Side::Positive, thickness: hi, min: opts.min_thickness });
    }
    if -lo < opts.min_thickness {
        return Err(SplitError::TooThin { side: Side::Negative, thickness: -lo, min: opts.min_thickness });
    }
    let (negative, positive) = match split(mesh, plane, opts)? {
        SplitResult::Pair { negative, positive } => (negative, positive),
        SplitResult::Negative | SplitResult::Positive => return Ok(None),
    };
    let mut out =
        Pieces { negative: negative.connected_components(), positive: positive.connected_components() };
    for (side, list) in [(Side::Negative, &mut out.negative), (Side::Positive, &mut out.positive)] {
        for piece in list.iter() {
            let (a, b) = piece.positions.iter().fold((f64::INFINITY, f64::NEG_INFINITY), |(a, b), p| {
                let d = plane.distance(*p);
                (a.min(d), b.max(d))
            });
            let thickness = b - a;
            if thickness < opts.min_thickness {
                return Err(SplitError::TooThin { side, thickness, min: opts.min_thickness });
            }
            let volume = piece.volume();
            if volume < opts.min_volume {
                return Err(SplitError::TooSmall { side, volume, min: opts.min_volume });
            }
        }
    }
    Ok(Some(out))
}

/// Caps one side's open boundary and compacts its vertices.
///
/// With a closed, consistently wound input, every edge of a side that has a
/// vertex off the plane is matched within the side (shared intersection
/// vertices see to that), so the open boundary is found among the edges
/// whose both ends lie on the plane: a small set, the section's size. The
/// cap is then verified against that boundary: each boundary edge is met by
/// exactly one reversed cap edge and the cap's own edges pair up, so the
/// side is closed without a whole-mesh check.
fn close_side(
    positions: &[DVec3],
    on_plane: &[bool],
    tris: &[([u32; 3], FaceTag)],
    plane: &Plane,
    side: Side,
) -> Result<Mesh, SplitError> {
    let mut planar: HashMap<(u32, u32), u32> = HashMap::new();
    for (t, _) in tris {
        for k in 0..3 {
            let e = (t[k], t[(k + 1) % 3]);
            if on_plane[e.0 as usize] && on_plane[e.1 as usize] {
                *planar.entry(e).or_insert(0) += 1;
            }
        }
    }
    if let Some((&(a, b), _)) = planar.iter().find(|(_, n)| **n > 1) {
        return Err(SplitError::OpenInput(TopologyError::RepeatedEdge(a, b)));
    }
    let mut boundary: Vec<(u32, u32)> =
        planar.keys().filter(|(a, b)| !planar.contains_key(&(*b, *a))).copied().collect();
    boundary.sort_unstable();

    let mut all: Vec<([u32; 3], FaceTag)> = tris.to_vec();
    if !boundary.is_empty() {
        // The cap faces away from this side: -n for the positive side.
        let outward = match side {
            Side::Positive => -plane.normal,
            Side::Negative => plane.normal,
        };
        let cap_tris = cap(positions, &boundary, outward)?;
        verify_cap(&boundary, &cap_tris)
            .map_err(|cause| SplitError::Capping(CapFailure::Cap { side, cause }))?;
        all.extend(cap_tris.into_iter().map(|t| (t, FaceTag::Flesh)));
    }

    // Compact, in first-use order.
    let mut remap = vec![u32::MAX; positions.len()];
    let mut mesh = Mesh::default();
    mesh.triangles.reserve(all.len());
    mesh.tags.reserve(all.len());
    for (t, tag) in &all {
        let mut nt = [0u32; 3];
        for k in 0..3 {
            let slot = &mut remap[t[k] as usize];
            if *slot == u32::MAX {
                *slot = mesh.positions.len() as u32;
                mesh.positions.push(positions[t[k] as usize]);
            }
            nt[k] = *slot;
        }
        mesh.triangles.push(nt);
        mesh.tags.push(*tag);
    }
    Ok(mesh)
}

/// Checks that `cap` closes `boundary`: every boundary edge (a, b) is met by
/// exactly one cap edge (b, a), and every other cap edge by its reverse in
/// the cap.
fn verify_cap(boundary: &[(u32, u32)], cap: &[[u32; 3]]) -> Result<(), TopologyError> {
    let mut edges: HashMap<(u32, u32), u32> = HashMap::with_capacity(cap.len() * 3 + boundary.len());
    for t in cap {
        if t[0] == t[1] || t[1] == t[2] || t[0] == t[2] {
            return Err(TopologyError::BadTriangle(0));
        }
        for k in 0..3 {
            *edges.entry((t[k], t[(k + 1) % 3])).or_insert(0) += 1;
        }
    }
    for &e in boundary {
        *edges.entry(e).or_insert(0) += 1;
    }
    for (&(a, b), &n) in &edges {
        if n > 1 {
            return Err(TopologyError::RepeatedEdge(a, b));
        }
        if !edges.contains_key(&(b, a)) {
            return Err(TopologyError::OpenEdge(a, b));
        }
    }
    Ok(())
}

/// Triangulates the region bounded by `boundary` (directed edges in the
/// plane), wound so that each triangle's normal is `outward`.
fn cap(positions: &[DVec3], boundary: &[(u32, u32)], outward: DVec3) -> Result<Vec<[u32; 3]>, SplitError> {
    // A right-handed basis (u, v) of the plane seen from `outward`.
    let w = outward.normalize();
    let helper = if w.x.abs() < 0.9 { DVec3::X } else { DVec3::Y };
    let u = helper.cross(w).normalize();
    let v = w.cross(u);

    let mut local: HashMap<u32, usize> = HashMap::new();
    let mut verts: Vec<u32> = Vec::new();
    for &(a, b) in boundary {
        for x in [a, b] {
            local.entry(x).or_insert_with(|| {
                verts.push(x);
                verts.len() - 1
            });
        }
    }
    let points: Vec<Point2<f64>> = verts
        .iter()
        .map(|&i| {
            let p = positions[i as usize];
            Point2::new(p.dot(u), p.dot(v))
        })
        .collect();
    let edges: Vec<[usize; 2]> = boundary.iter().map(|(a, b)| [local[a], local[b]]).collect();
    let mut conflicts = 0usize;
    let cdt: ConstrainedDelaunayTriangulation<Point2<f64>> =
        ConstrainedDelaunayTriangulation::try_bulk_load_cdt(points, edges, |_| conflicts += 1)
            .map_err(|e| SplitError::Capping(CapFailure::Triangulation(e)))?;
    if cdt.num_vertices() != verts.len() {
        return Err(SplitError::Capping(CapFailure::Coincident(verts.len() - cdt.num_vertices())));
    }
    if conflicts > 0 {
        return Err(SplitError::Capping(CapFailure::Crossing(conflicts)));
    }

    let inside = inside_faces(&cdt);
    // spade's faces list their vertices counter-clockwise in (u, v), and
    // u x v = outward, so that order already winds the cap outward.
    let mut out = Vec::new();
    for face in cdt.inner_faces() {
        if inside[face.fix().index()] == Some(true) {
            let [a, b, c] = face.vertices().map(|h| h.fix().index());
            out.push([verts[a], verts[b], verts[c]]);
        }
    }
    Ok(out)
}

/// Which faces of `cdt` are inside the section, by face index: inside =
/// odd number of constraint edges crossed from the outer face. A flood
/// fill over the triangulation's adjacency is exact where a
/// point-in-polygon test of each triangle's centroid is not (sliver
/// triangles beside a nearly straight section edge).
fn inside_faces(cdt: &ConstrainedDelaunayTriangulation<Point2<f64>>) -> Vec<Option<bool>> {
    let mut inside: Vec<Option<bool>> = vec![None; cdt.num_all_faces()];
    let mut queue = std::collections::VecDeque::new();
    for face in cdt.inner_faces() {
        for e in face.adjacent_edges() {
            if e.rev().face().is_outer() {
                let parity = e.is_constraint_edge();
                let slot = &mut inside[face.fix().index()];
                if slot.is_none() {
                    *slot = Some(parity);
                    queue.push_back(face.fix());
                }
            }
        }
    }
    while let Some(fixed) = queue.pop_front() {
        let face = cdt.face(fixed);
        let here = inside[fixed.index()].unwrap_or(false);
        for e in face.adjacent_edges() {
            if let Some(next) = e.rev().face().as_inner() {
                let slot = &mut inside[next.fix().index()];
                if slot.is_none() {
                    *slot = Some(here ^ e.is_constraint_edge());
                    queue.push_back(next.fix());
                }
            }
        }
    }
    inside
}

#[cfg(test)]
mod tests {
    use super::super::Shape;
    use super::*;

    fn pair(r: SplitResult<Mesh>) -> (Mesh, Mesh) {
        match r {
            SplitResult::Pair { negative, positive } => (negative, positive),
            other => panic!("expected a pair, got {other:?}"),
        }
    }

    #[test]
    fn cube_split_in_half() {
        let m = Shape::Cuboid { size: DVec3::ONE }.mesh().expect("cube");
        let plane = Plane::from_point_normal(DVec3::new(0.2, 0.0, 0.0), DVec3::X);
        let (n, p) = pair(split(&m, &plane, &SplitOptions::default()).expect("split"));
        assert!((n.volume() - 0.7).abs() < 1e-12);
        assert!((p.volume() - 0.3).abs() < 1e-12);
        assert!((n.area_of(FaceTag::Flesh) - 1.0).abs() < 1e-12);
        assert!((p.area_of(FaceTag::Flesh) - 1.0).abs() < 1e-12);
    }

    #[test]
    fn plane_through_vertices_and_along_edges() {
        let m = Shape::Cuboid { size: DVec3::ONE }.mesh().expect("cube");
        // Through the cube's diagonal: passes exactly through four vertices.
        let plane = Plane::from_point_normal(DVec3::ZERO, DVec3::new(1.0, -1.0, 0.0));
        let (n, p) = pair(split(&m, &plane, &SplitOptions::default()).expect("split"));
        assert!((n.volume() - 0.5).abs() < 1e-12);
        assert!((p.volume() - 0.5).abs() < 1e-12);
        // A face of the cube lying in the plane: nothing to cut.
        let face = Plane::from_point_normal(DVec3::new(0.5, 0.0, 0.0), DVec3::X);
        assert_eq!(split(&m, &face, &SplitOptions::default()).expect("split"), SplitResult::Negative);
    }

    #[test]
    fn grazing_cuts_are_refused_with_a_reason() {
        let m = Shape::Cuboid { size: DVec3::splat(0.02) }.mesh().expect("cube");
        let plane = Plane::from_point_normal(DVec3::new(0.0099, 0.0, 0.0), DVec3::X);
        let e = split_into_pieces(&m, &plane, &SplitOptions::default()).expect_err("thin");
        assert!(matches!(e, SplitError::TooThin { side: Side::Positive, .. }), "{e}");
        assert!(e.to_string().contains("grazing"));
        let miss = Plane::from_point_normal(DVec3::new(0.5, 0.0, 0.0), DVec3::X);
        assert_eq!(split_into_pieces(&m, &miss, &SplitOptions::default()).expect("miss"), None);
    }
}
