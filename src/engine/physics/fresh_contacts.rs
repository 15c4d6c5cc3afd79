//! A query dispatcher for measuring what parry's contact manifolds miss:
//! not used by the engine, only by `examples/sink_probe.rs`
//! (`SINK_DISPATCH`, `SINK_BOX_VERTICES`).
//!
//! parry 0.31.1's manifold for two convex polyhedra (`contact_manifold_pfm_pfm`,
//! the path of every pair of ours: hull against board, table, blade or
//! another hull) starts with a shortcut of its own,
//! `ContactManifold::try_update_contacts_eps(pos12, COS_1_DEGREES, 1.0e-6)`:
//! while the contact normal has turned by less than 1 degree and no cached
//! point has slid more than `sqrt(1e-6)` = 1 mm (a constant in metres, not
//! scaled by `length_unit`) or crossed from separated to touching, it only
//! refreshes the cached points' distances and builds no new ones. rapier's
//! `IntegrationParameters::contact_recycling` does not reach it. Then GJK
//! starts from the last normal, and EPA's answer depends on its start.
//!
//! The variants, each measured on the 2,048 draws of
//! `configs/generate/cuts_64x128.ron` (docs/experiments/sinking.md,
//! "Fresh manifolds and missed vertices"):
//! - [`FreshContacts`] marks each manifold as if its shapes had deformed
//!   (`ContactManifold::mark_shapes_deformed`, parry's own switch for "do
//!   not reuse these points") before handing the pair to parry's
//!   [`DefaultQueryDispatcher`]; the old points are kept for warm-starting;
//! - `from_scratch` also forgets the last normal;
//! - `box_vertices` adds the hull's vertices that reach into a box (the
//!   board, the table) and that the manifold does not hold
//!   ([`add_box_vertices`]).
//!
//! None of them removes the lift-outs (38 samples of 2,048 on main; 31-36
//! with them), so the engine keeps parry's dispatcher. Every other query
//! goes to parry unchanged.

use rapier3d::geometry::{ContactData, ContactManifoldData};
use rapier3d::parry::math::{Pose, Real, Vector};
use rapier3d::parry::query::details::NormalConstraints;
use rapier3d::parry::query::{
    ClosestPoints, Contact, ContactManifold, ContactManifoldsWorkspace, DefaultQueryDispatcher,
    NonlinearRigidMotion, PersistentQueryDispatcher, QueryDispatcher, ShapeCastHit, ShapeCastOptions,
    ShapeDistance, ShapeIntersection, TrackedContact, Unsupported,
};
use rapier3d::parry::shape::{Cuboid, PackedFeatureId, Shape};

use super::face_hull::FaceHull;

/// parry's dispatcher, with every contact manifold recomputed in full at
/// every step (module docs).
#[derive(Clone, Copy, Debug, Default)]
pub struct FreshContacts {
    /// Also forgets the last normal, so that GJK starts from the centres'
    /// direction instead of the last contact normal (EPA's result depends
    /// on where it starts).
    pub from_scratch: bool,
    /// Recomputes nothing more than parry does (parry's manifold reuse is
    /// kept); only [`FreshContacts::box_vertices`] applies.
    pub keep_reuse: bool,
    /// At most this many hull vertices that reach into a box's face and are
    /// not among the manifold's points are added to it, deepest first
    /// ([`add_box_vertices`]).
    pub box_vertices: usize,
}

impl FreshContacts {
    fn refresh<M, C: Default + Copy>(&self, m: &mut ContactManifold<M, C>) {
        if self.keep_reuse {
            return;
        }
        m.mark_shapes_deformed();
        if self.from_scratch {
            m.local_n1 = Vector::ZERO;
        }
    }
}

type Manifold = ContactManifold<ContactManifoldData, ContactData>;

impl PersistentQueryDispatcher<ContactManifoldData, ContactData> for FreshContacts {
    fn contact_manifolds(
        &self,
        pos12: &Pose,
        g1: &dyn Shape,
        g2: &dyn Shape,
        prediction: Real,
        manifolds: &mut Vec<Manifold>,
        workspace: &mut Option<ContactManifoldsWorkspace>,
    ) -> Result<(), Unsupported> {
        for m in manifolds.iter_mut() {
            self.refresh(m);
        }
        let old: Vec<Vec<TrackedContact<ContactData>>> = if self.box_vertices > 0 {
            manifolds.iter().map(|m| m.points.clone()).collect()
        } else {
            Vec::new()
        };
        DefaultQueryDispatcher.contact_manifolds(pos12, g1, g2, prediction, manifolds, workspace)?;
        if self.box_vertices > 0 {
            for (k, m) in manifolds.iter_mut().enumerate() {
                let before = old.get(k).map_or(&[][..], |o| &o[..]);
                add_box_vertices(pos12, g1, g2, m, before, self.box_vertices);
            }
        }
        Ok(())
    }

    fn contact_manifold_convex_convex(
        &self,
        pos12: &Pose,
        g1: &dyn Shape,
        g2: &dyn Shape,
        normal_constraints1: Option<&dyn NormalConstraints>,
        normal_constraints2: Option<&dyn NormalConstraints>,
        prediction: Real,
        manifold: &mut Manifold,
    ) -> Result<(), Unsupported> {
        self.refresh(manifold);
        DefaultQueryDispatcher.contact_manifold_convex_convex(
            pos12,
            g1,
            g2,
            normal_constraints1,
            normal_constraints2,
            prediction,
            manifold,
        )
    }
}

impl QueryDispatcher for FreshContacts {
    fn intersection_test(
        &self,
        pos12: &Pose,
        g1: &dyn Shape,
        g2: &dyn Shape,
    ) -> Result<ShapeIntersection, Unsupported> {
        DefaultQueryDispatcher.intersection_test(pos12, g1, g2)
    }

    fn distance(&self, pos12: &Pose, g1: &dyn Shape, g2: &dyn Shape) -> Result<ShapeDistance, Unsupported> {
        DefaultQueryDispatcher.distance(pos12, g1, g2)
    }

    fn contact(
        &self,
        pos12: &Pose,
        g1: &dyn Shape,
        g2: &dyn Shape,
        prediction: Real,
    ) -> Result<Option<Contact>, Unsupported> {
        DefaultQueryDispatcher.contact(pos12, g1, g2, prediction)
    }

    fn closest_points(
        &self,
        pos12: &Pose,
        g1: &dyn Shape,
        g2: &dyn Shape,
        max_dist: Real,
    ) -> Result<ClosestPoints, Unsupported> {
        DefaultQueryDispatcher.closest_points(pos12, g1, g2, max_dist)
    }

    fn cast_shapes(
        &self,
        pos12: &Pose,
        local_vel12: Vector,
        g1: &dyn Shape,
        g2: &dyn Shape,
        options: ShapeCastOptions,
    ) -> Result<Option<ShapeCastHit>, Unsupported> {
        DefaultQueryDispatcher.cast_shapes(pos12, local_vel12, g1, g2, options)
    }

    fn cast_shapes_nonlinear(
        &self,
        motion1: &NonlinearRigidMotion,
        g1: &dyn Shape,
        motion2: &NonlinearRigidMotion,
        g2: &dyn Shape,
        start_time: Real,
        end_time: Real,
        stop_at_penetration: bool,
    ) -> Result<Option<ShapeCastHit>, Unsupported> {
        DefaultQueryDispatcher.cast_shapes_nonlinear(
            motion1,
            g1,
            motion2,
            g2,
            start_time,
            end_time,
            stop_at_penetration,
        )
    }
}

/// A hull's vertex inside a box, beneath the box's face the contact normal
/// leaves from.
struct Held {
    /// The box's face.
    face: PackedFeatureId,
    /// The hull's vertex.
    vertex: PackedFeatureId,
    /// The vertex, in the hull's frame.
    at: Vector,
    /// Its projection on the face, in the box's frame.
    on_face: Vector,
    /// Its signed distance to the face, metres (negative: inside).
    dist: Real,
}

/// Adds to `m` (a manifold of a box and a hull, either way round) the
/// hull's vertices that reach into the box's face the manifold's normal
/// leaves from and are not among its points: at most `most`, deepest first,
/// each with the warm-start data of the same pair of features in `before`.
///
/// parry's convex-convex manifold holds the points of one support feature
/// of each shape and GJK/EPA's deepest point; a piece that rests on an edge
/// or creeps while leaning on a neighbour can turn a vertex that is none of
/// those into the board with no contact to stop it
/// (docs/experiments/sinking.md, "Vertices the manifold misses").
pub fn add_box_vertices<M, C: Default + Copy>(
    pos12: &Pose,
    g1: &dyn Shape,
    g2: &dyn Shape,
    m: &mut ContactManifold<M, C>,
    before: &[TrackedContact<C>],
    most: usize,
) {
    if m.points.is_empty() {
        return;
    }
    let (held, box_first) = if let (Some(b), Some(h)) = (g1.as_cuboid(), g2.as_shape::<FaceHull>()) {
        (held_vertices(b, h, pos12, m.local_n1), true)
    } else if let (Some(h), Some(b)) = (g1.as_shape::<FaceHull>(), g2.as_cuboid()) {
        (held_vertices(b, h, &pos12.inverse(), m.local_n2), false)
    } else {
        return;
    };
    let mut new: Vec<Held> = held
        .into_iter()
        .filter(|v| !m.points.iter().any(|p| v.vertex == if box_first { p.fid2 } else { p.fid1 }))
        .collect();
    new.sort_by(|a, b| a.dist.total_cmp(&b.dist));
    for v in new.into_iter().take(most) {
        let mut c = if box_first {
            TrackedContact::new(v.on_face, v.at, v.face, v.vertex, v.dist)
        } else {
            TrackedContact::new(v.at, v.on_face, v.vertex, v.face, v.dist)
        };
        if let Some(old) = before.iter().find(|o| o.fid1 == c.fid1 && o.fid2 == c.fid2) {
            c.data = old.data;
        }
        m.points.push(c);
    }
}

/// The vertices of `hull` (posed by `hull_in_box` in the box's frame) inside
/// the box, beneath the face whose outward normal is within 2.6 degrees of
/// `normal` (the box's frame); none if no face is.
fn held_vertices(cuboid: &Cuboid, hull: &FaceHull, hull_in_box: &Pose, normal: Vector) -> Vec<Held> {
    let a = normal.abs();
    let axis = if a.x >= a.y && a.x >= a.z {
        0
    } else if a.y >= a.z {
        1
    } else {
        2
    };
    if a[axis] < 0.999 {
        return Vec::new();
    }
    let sign = normal[axis].signum();
    let mut outward = Vector::ZERO;
    outward[axis] = sign;
    let he = cuboid.half_extents;
    let face = PackedFeatureId::face(axis as u32 + if sign < 0.0 { 3 } else { 0 });
    hull.poly
        .points()
        .iter()
        .enumerate()
        .filter_map(|(k, &at)| {
            let p = hull_in_box.transform_point(at);
            let dist = p.dot(outward) - he[axis];
            let inside = (0..3).all(|j| j == axis || p[j].abs() <= he[j]);
            (dist < 0.0 && inside).then(|| Held {
                face,
                vertex: PackedFeatureId::vertex(k as u32),
                at,
                on_face: p - outward * dist,
                dist,
            })
        })
        .collect()
}
