//! A convex hull whose contact faces span the whole face.
//!
//! parry 0.31.1 builds a convex-polyhedron contact manifold by clipping the
//! two shapes' support faces (`contact_manifold_pfm_pfm`), and
//! `ConvexPolyhedron::local_support_feature` hands over only the FIRST FOUR
//! vertices of a face (`face.num_vertices_or_edges.min(4)`, with a TODO
//! saying it should pick the four that span the largest area). parry merges
//! coplanar triangles of a hull into one polygon, so a cut cap (a 20-60-gon)
//! or a long skin strip becomes one face, and its first four vertices are a
//! sliver at one end of it: the piece is held up there and at GJK's single
//! deepest point, and the rest of the face sinks into the board.
//!
//! [`FaceHull`] is the same [`ConvexPolyhedron`] (same mass properties,
//! queries, support map), except that its support feature is the
//! quadrilateral of largest area (approximately) among the face's vertices.
//!
//! Only rapier/parry are used here, so a test can include this file alone.

use rapier3d::parry::bounding_volume::{Aabb, BoundingSphere};
use rapier3d::parry::mass_properties::MassProperties;
use rapier3d::parry::math::{Pose, Real, Vector};
use rapier3d::parry::query::{PointProjection, PointQuery, Ray, RayCast, RayIntersection};
use rapier3d::parry::shape::{
    ConvexPolyhedron, FeatureId, PackedFeatureId, PolygonalFeature, PolygonalFeatureMap, Shape, ShapeType,
    SubShapeId, SupportMap, TypedShape,
};

/// A convex polyhedron whose polygonal support feature is the largest
/// quadrilateral of the support face, not its first four vertices, and
/// never a face whose plane does not support the hull.
#[derive(Clone, Debug)]
pub struct FaceHull {
    /// The hull.
    pub poly: ConvexPolyhedron,
    /// Per face: whether its plane supports the hull (no vertex more than
    /// [`FaceHull::PLANE_TOLERANCE`] outside it). parry's hull of points
    /// with near-duplicates (the ~1e-9 m slivers of a cut cap) can hold
    /// sliver triangles whose normals point anywhere, flipped ones included:
    /// chosen as the support face toward the board, such a face puts the
    /// contact patch on the far side of the piece.
    valid: std::sync::Arc<[bool]>,
}

impl FaceHull {
    /// How far (metres) a hull vertex may lie outside a face's plane for
    /// the face to count as supporting: rounding leaves ~1e-8 m; the bad
    /// faces seen put vertices 2e-5 to 6e-2 m outside.
    pub const PLANE_TOLERANCE: Real = 1.0e-6;

    /// Wraps `poly`, checking its faces.
    pub fn new(poly: ConvexPolyhedron) -> Self {
        let pts = poly.points();
        let vids = poly.vertices_adj_to_face();
        let valid = poly
            .faces()
            .iter()
            .map(|f| {
                let v0 = pts[vids[f.first_vertex_or_edge as usize] as usize];
                pts.iter().all(|p| (*p - v0).dot(f.normal) <= Self::PLANE_TOLERANCE)
            })
            .collect();
        Self { poly, valid }
    }

    /// Wraps `poly` trusting every face (for experiments: what the face
    /// check prevents).
    pub fn new_unchecked(poly: ConvexPolyhedron) -> Self {
        let valid = vec![true; poly.faces().len()].into();
        Self { poly, valid }
    }

    /// The hull of `points`; `None` if they span no volume.
    pub fn from_points(points: &[Vector]) -> Option<Self> {
        ConvexPolyhedron::from_convex_hull(points).map(Self::new)
    }

    /// How many faces do not support the hull (and are never a support feature).
    pub fn invalid_faces(&self) -> usize {
        self.valid.iter().filter(|v| !**v).count()
    }
}

/// Indices (into a convex polygon of `n` vertices in order, vertex `i` at
/// `v(i)`) of four vertices spanning a large quadrilateral, in polygon
/// order: a far pair `a`, `c` (a diameter, found by two farthest-point
/// sweeps), then on each side of `ac` the vertex farthest from it. At least
/// half the largest inscribed quadrilateral. It allocates nothing: it runs
/// for every contact manifold of every step.
fn spanning_quad(n: usize, v: impl Fn(usize) -> Vector) -> [usize; 4] {
    let farthest = |from: usize| {
        (0..n)
            .max_by(|&i, &j| v(i).distance_squared(v(from)).total_cmp(&v(j).distance_squared(v(from))))
            .unwrap_or(0)
    };
    let a = farthest(0);
    let c = farthest(a);
    let (a, c) = if a < c { (a, c) } else { (c, a) };
    let ac = v(c) - v(a);
    let off = |i: usize| (v(i) - v(a)).cross(ac).length_squared();
    let best = |range: &mut dyn Iterator<Item = usize>, fallback: usize| {
        range.max_by(|&i, &j| off(i).total_cmp(&off(j))).unwrap_or(fallback)
    };
    let b = best(&mut (a + 1..c), a);
    let d = best(&mut (c + 1..n).chain(0..a), c);
    [a, b, c, d]
}

impl PolygonalFeatureMap for FaceHull {
    fn local_support_feature(&self, dir: Vector, out: &mut PolygonalFeature) {
        let poly = &self.poly;
        let faces = poly.faces();
        let mut best = 0;
        let mut best_dot = Real::NEG_INFINITY;
        for (i, f) in faces.iter().enumerate() {
            let d = f.normal.dot(dir);
            if d > best_dot && self.valid[i] {
                best = i;
                best_dot = d;
            }
        }
        let face = &faces[best];
        let first = face.first_vertex_or_edge as usize;
        let n = face.num_vertices_or_edges as usize;
        let vids = &poly.vertices_adj_to_face()[first..first + n];
        let eids = &poly.edges_adj_to_face()[first..first + n];
        let points = poly.points();
        let pick: [usize; 4] =
            if n <= 4 { [0, 1, 2, 3] } else { spanning_quad(n, |k| points[vids[k] as usize]) };
        let m = n.min(4);
        for (k, &j) in pick[..m].iter().enumerate() {
            out.vertices[k] = points[vids[j] as usize];
            out.vids[k] = PackedFeatureId::vertex(vids[j]);
            // The edge leaving the vertex: the quad's own edges are chords
            // of the face, but each needs a stable id of its own.
            out.eids[k] = PackedFeatureId::edge(eids[j]);
        }
        out.fid = PackedFeatureId::face(best as u32);
        out.num_vertices = m;
    }

    fn is_convex_polyhedron(&self) -> bool {
        true
    }
}

impl SupportMap for FaceHull {
    fn local_support_point(&self, dir: Vector) -> Vector {
        self.poly.local_support_point(dir)
    }
}

impl RayCast for FaceHull {
    fn cast_local_ray_and_get_normal(
        &self,
        ray: &Ray,
        max_time_of_impact: Real,
        solid: bool,
    ) -> Option<RayIntersection> {
        self.poly.cast_local_ray_and_get_normal(ray, max_time_of_impact, solid)
    }
}

impl PointQuery for FaceHull {
    fn project_local_point(&self, pt: Vector, solid: bool) -> PointProjection {
        self.poly.project_local_point(pt, solid)
    }

    fn project_local_point_and_get_feature(&self, pt: Vector) -> (PointProjection, FeatureId) {
        self.poly.project_local_point_and_get_feature(pt)
    }
}

impl Shape for FaceHull {
    fn compute_local_aabb(&self) -> Aabb {
        self.poly.compute_local_aabb()
    }

    fn compute_local_bounding_sphere(&self) -> BoundingSphere {
        self.poly.compute_local_bounding_sphere()
    }

    fn compute_aabb(&self, position: &Pose) -> Aabb {
        self.poly.compute_aabb(position)
    }

    fn clone_dyn(&self) -> Box<dyn Shape> {
        Box::new(self.clone())
    }

    fn scale_dyn(&self, scale: Vector, _num_subdivisions: u32) -> Option<Box<dyn Shape>> {
        Some(Box::new(Self::new(self.poly.clone().scaled(scale)?)))
    }

    fn mass_properties(&self, density: Real) -> MassProperties {
        self.poly.mass_properties(density)
    }

    fn is_convex(&self) -> bool {
        true
    }

    fn shape_type(&self) -> ShapeType {
        ShapeType::Custom
    }

    fn as_typed_shape(&self) -> TypedShape<'_> {
        TypedShape::Custom(self)
    }

    fn ccd_thickness(&self) -> Real {
        self.poly.ccd_thickness()
    }

    fn ccd_angular_thickness(&self) -> Real {
        self.poly.ccd_angular_thickness()
    }

    fn as_support_map(&self) -> Option<&dyn SupportMap> {
        Some(self as &dyn SupportMap)
    }

    fn as_polygonal_feature_map(&self) -> Option<(&dyn PolygonalFeatureMap, Real)> {
        Some((self as &dyn PolygonalFeatureMap, 0.0))
    }

    fn feature_normal_at_point(
        &self,
        subshape: SubShapeId,
        feature: FeatureId,
        point: Vector,
    ) -> Option<Vector> {
        self.poly.feature_normal_at_point(subshape, feature, point)
    }
}
