//! Rolling and spinning resistance, which rapier (0.36) does not have.
//!
//! Real cut vegetables are moist and deform where they touch the board, so
//! the pressure under a rolling piece sits a little ahead of the contact and
//! opposes the roll. The model is Box2D v3.1's (PR 876), written for 3D and
//! for rapier's contact pairs:
//!
//! - per contact pair, an angular impulse opposes the pair's relative
//!   angular velocity, at most `mu_r * R * N`, where `N` is the pair's total
//!   normal impulse in the step (rapier's `ContactData::impulse`, summed over
//!   every point of every manifold), `R` the piece's rolling radius at the
//!   contact (the distance from its centre of mass to the centre of pressure)
//!   and `mu_r` the larger of the two bodies' coefficients (dimensionless, as
//!   in DEM calibrations);
//! - the part of the relative angular velocity along the contact normal
//!   (spin) is resisted the same way with the spinning coefficient;
//! - it is applied after the solver, as one more velocity pass: the impulse
//!   turns each body about the centre of pressure (so the contact does not
//!   start to slip), its size is what stops the relative rotation, clamped
//!   to the limit. So it never adds energy (a piece whose kinetic energy the
//!   turn would raise gets a plain couple about its centre of mass instead),
//!   and it is a static limit: a piece whose roll it can stop stays put, so
//!   a piece can rest on a slope;
//! - rolling resistance is, physically, the pressure shifted `mu_r * R`
//!   ahead within the contact patch: where the hull already touches over a
//!   wider support across the roll (lying on a face), its own contacts
//!   resist more, and the pair is left to them; spin is resisted by
//!   rapier's twist friction wherever a manifold has two or more points, so
//!   only point contacts get spinning resistance here;
//! - the step's position update is corrected by the same velocity change
//!   over one step, as if the impulse had been applied inside the solve
//!   before integration (otherwise a held piece would creep by one step's
//!   fall each step).
//!
//! Pairs with the knife's blade, sensors and sleeping pieces are left alone.

use glam::{Mat3, Quat, Vec3};
use rapier3d::prelude::*;
use std::collections::HashMap;

/// Resistance coefficients of one body (dimensionless).
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct Resistance {
    /// Rolling resistance `mu_r`: torque limit `mu_r * R * N`.
    pub rolling: f32,
    /// Spinning (torsional) resistance: torque limit `mu_s * R * N` about
    /// the contact normal.
    pub spinning: f32,
}

/// The coefficients of the bodies that have any, by body.
pub type Resistances = HashMap<RigidBodyHandle, Resistance>;

/// What one pass of [`apply_rolling_resistance`] did.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct RollingPass {
    /// Contact pairs resisted.
    pub pairs: u32,
    /// Pairs whose relative rotation the limit could not stop (rolling on).
    pub at_limit: u32,
    /// Kinetic energy taken out, joules (never negative: a test checks it).
    pub dissipated: f64,
}

/// The contact of one pair in one step, summed over its manifolds.
struct PairContact {
    body1: RigidBodyHandle,
    body2: RigidBodyHandle,
    /// Impulse-weighted contact normal (from body 1 to body 2), unit.
    normal: Vec3,
    /// Centre of pressure, world frame, metres.
    point: Vec3,
    /// Total normal impulse of the step, N s.
    impulse: f32,
    /// The points that carried it, world frame.
    points: Vec<Vec3>,
}

impl PairContact {
    /// How wide the contact is across `direction` (a unit tangent), metres:
    /// the spread of its points' positions along it.
    fn width_along(&self, direction: Vec3) -> f32 {
        let along = self.points.iter().map(|p| p.dot(direction));
        let (lo, hi) = along.fold((f32::INFINITY, f32::NEG_INFINITY), |(lo, hi), x| (lo.min(x), hi.max(x)));
        if hi >= lo { hi - lo } else { 0.0 }
    }
}

/// Applies rolling and spinning resistance to every touching pair after a
/// step of `dt` seconds; `resistances` gives each body's coefficients (a
/// body without an entry has none). Deterministic: pairs are visited in the
/// narrow phase's order.
pub fn apply_rolling_resistance(
    world: &mut PhysicsWorld,
    resistances: &Resistances,
    blade_user_data: u128,
    dt: f32,
) -> RollingPass {
    let mut pass = RollingPass::default();
    if resistances.is_empty() {
        return pass;
    }
    let contacts = pair_contacts(world, resistances, blade_user_data);
    for c in contacts {
        let r1 = resistances.get(&c.body1).copied().unwrap_or_default();
        let r2 = resistances.get(&c.body2).copied().unwrap_or_default();
        let coefficients =
            Resistance { rolling: r1.rolling.max(r2.rolling), spinning: r1.spinning.max(r2.spinning) };
        if let Some(done) = resist_pair(world, &c, coefficients, dt) {
            pass.pairs += 1;
            pass.at_limit += u32::from(done.at_limit);
            pass.dissipated += done.dissipated;
        }
    }
    pass
}

/// Every pair with a positive normal impulse this step, at least one of
/// whose bodies is an awake dynamic body with a coefficient.
fn pair_contacts(world: &PhysicsWorld, resistances: &Resistances, blade_user_data: u128) -> Vec<PairContact> {
    let mut out = Vec::new();
    for pair in world.narrow_phase.contact_pairs() {
        if !pair.has_any_active_contact() {
            continue;
        }
        let (Some(c1), Some(c2)) = (world.colliders.get(pair.collider1), world.colliders.get(pair.collider2))
        else {
            continue;
        };
        if c1.is_sensor()
            || c2.is_sensor()
            || c1.user_data == blade_user_data
            || c2.user_data == blade_user_data
        {
            continue;
        }
        let (Some(b1), Some(b2)) = (c1.parent(), c2.parent()) else { continue };
        let resisted = |h: RigidBodyHandle| {
            resistances.contains_key(&h)
                && world.bodies.get(h).is_some_and(|b| b.is_dynamic() && !b.is_sleeping())
        };
        if !(resisted(b1) || resisted(b2)) {
            continue;
        }
        let pose1 = *c1.position();
        let mut impulse = 0.0f32;
        let mut weighted_point = Vec3::ZERO;
        let mut weighted_normal = Vec3::ZERO;
        let mut points = Vec::new();
        for manifold in pair.solver_manifolds() {
            let normal = manifold.data.normal;
            for point in &manifold.points {
                let lambda = point.data.impulse;
                if !(lambda > 0.0 && lambda.is_finite()) {
                    continue;
                }
                impulse += lambda;
                let at = pose1.transform_point(point.local_p1);
                points.push(at);
                weighted_point += lambda * at;
                weighted_normal += lambda * normal;
            }
        }
        let normal = weighted_normal.normalize_or_zero();
        if impulse > 0.0 && normal != Vec3::ZERO {
            out.push(PairContact {
                body1: b1,
                body2: b2,
                normal,
                point: weighted_point / impulse,
                impulse,
                points,
            });
        }
    }
    out
}

/// One body's state as the resistance sees it.
#[derive(Clone, Copy)]
struct BodyState {
    dynamic: bool,
    mass: f32,
    com: Vec3,
    linvel: Vec3,
    angvel: Vec3,
    /// World inertia tensor about the centre of mass.
    inertia: Mat3,
}

impl BodyState {
    fn of(body: &RigidBody) -> Self {
        let mp = body.mass_properties();
        let dynamic = body.is_dynamic() && !body.is_sleeping() && mp.local_mprops.mass() > 0.0;
        let rot = Mat3::from_quat(body.position().rotation);
        let inertia = rot * mp.local_mprops.reconstruct_inertia_matrix() * rot.transpose();
        Self {
            dynamic,
            mass: mp.local_mprops.mass(),
            com: mp.world_com,
            linvel: body.linvel(),
            angvel: body.angvel(),
            inertia,
        }
    }

    fn kinetic_energy(&self, linvel: Vec3, angvel: Vec3) -> f64 {
        if !self.dynamic {
            return 0.0;
        }
        let lin = 0.5 * f64::from(self.mass) * f64::from(linvel.length_squared());
        let ang = 0.5 * f64::from(angvel.dot(self.inertia * angvel));
        lin + ang
    }

    /// Inertia about `point` (parallel axis).
    fn inertia_about(&self, point: Vec3) -> Mat3 {
        let r = self.com - point;
        let outer = Mat3::from_cols(r * r.x, r * r.y, r * r.z);
        self.inertia + (Mat3::from_diagonal(Vec3::splat(r.length_squared())) - outer) * self.mass
    }
}

/// What resisting one pair did.
struct PairDone {
    at_limit: bool,
    dissipated: f64,
}

/// Velocity changes of the two bodies: (linear, angular) each.
type Deltas = [(Vec3, Vec3); 2];

fn resist_pair(world: &mut PhysicsWorld, c: &PairContact, k: Resistance, dt: f32) -> Option<PairDone> {
    let s1 = BodyState::of(world.bodies.get(c.body1)?);
    let s2 = BodyState::of(world.bodies.get(c.body2)?);
    if !(s1.dynamic || s2.dynamic) {
        return None;
    }
    let length_unit = world.integration_parameters.length_unit;
    // The rolling radius: the dynamic bodies' larger lever arm to the
    // centre of pressure (Box2D takes the larger radius of the two).
    let arm = |s: &BodyState| if s.dynamic { (s.com - c.point).length() } else { 0.0 };
    let radius = arm(&s1).max(arm(&s2));
    let relative = s1.angvel - s2.angvel;
    let spin = c.normal * relative.dot(c.normal);
    let roll = relative - spin;
    let mut at_limit = false;
    let mut deltas: Deltas = [(Vec3::ZERO, Vec3::ZERO); 2];
    for (part, coefficient, is_roll) in [(roll, k.rolling, true), (spin, k.spinning, false)] {
        let limit = coefficient * radius * c.impulse;
        if limit.is_nan() || limit <= 0.0 || part.length_squared() == 0.0 {
            continue;
        }
        // The model shifts the pressure by `mu_r * R` within the contact
        // patch. Where the hull already touches over a wider support across
        // the roll (a face, not an edge or a point), its own contacts
        // resist more than that, and are left to do so. Spin is resisted
        // by rapier's twist friction wherever a manifold has two or more
        // points, so only point contacts get it here.
        let geometric = if is_roll {
            c.width_along(c.normal.cross(part.normalize_or_zero())) > 2.0 * coefficient * radius
        } else {
            c.points.len() > 1
        };
        if geometric {
            continue;
        }
        let state = |s: &BodyState, d: &(Vec3, Vec3)| (s.linvel + d.0, s.angvel + d.1);
        let current = (state(&s1, &deltas[0]), state(&s2, &deltas[1]));
        let about_point = turn(&s1, &s2, c.point, part, limit, true, current);
        let energy = |d: &Deltas| {
            s1.kinetic_energy(current.0.0 + d[0].0, current.0.1 + d[0].1)
                + s2.kinetic_energy(current.1.0 + d[1].0, current.1.1 + d[1].1)
        };
        let before =
            s1.kinetic_energy(current.0.0, current.0.1) + s2.kinetic_energy(current.1.0, current.1.1);
        // A sliding contact can make the turn about the centre of pressure
        // raise the energy; a plain couple never does.
        let (step, hit) = match about_point {
            Some((d, hit)) if energy(&d) <= before => (d, hit),
            _ => match turn(&s1, &s2, c.point, part, limit, false, current) {
                Some((d, hit)) if energy(&d) <= before => (d, hit),
                _ => continue,
            },
        };
        at_limit |= hit;
        for (total, d) in deltas.iter_mut().zip(step) {
            total.0 += d.0;
            total.1 += d.1;
        }
    }
    if deltas.iter().all(|d| d.0 == Vec3::ZERO && d.1 == Vec3::ZERO) {
        return None;
    }
    let before = s1.kinetic_energy(s1.linvel, s1.angvel) + s2.kinetic_energy(s2.linvel, s2.angvel);
    let after = s1.kinetic_energy(s1.linvel + deltas[0].0, s1.angvel + deltas[0].1)
        + s2.kinetic_energy(s2.linvel + deltas[1].0, s2.angvel + deltas[1].1);
    for ((handle, s), d) in [(c.body1, &s1), (c.body2, &s2)].into_iter().zip(deltas) {
        if s.dynamic {
            apply(world, handle, s, d, radius, (dt, length_unit));
        }
    }
    Some(PairDone { at_limit, dissipated: before - after })
}

/// The velocity changes that stop `part` of the pair's relative angular
/// velocity, at most an angular impulse of `limit` (N m s), and whether the
/// limit held them back. With `about_point` each body turns about `point`
/// (its linear velocity changes with it, so the material point at the
/// contact keeps its velocity); otherwise about its centre of mass.
fn turn(
    s1: &BodyState,
    s2: &BodyState,
    point: Vec3,
    part: Vec3,
    limit: f32,
    about_point: bool,
    current: ((Vec3, Vec3), (Vec3, Vec3)),
) -> Option<(Deltas, bool)> {
    let axis = part.normalize_or_zero();
    let inverse = |s: &BodyState| {
        if !s.dynamic {
            return None;
        }
        let inertia = if about_point { s.inertia_about(point) } else { s.inertia };
        (inertia.determinant().abs() > f32::MIN_POSITIVE).then(|| inertia.inverse())
    };
    let (i1, i2) = (inverse(s1), inverse(s2));
    // Effective inverse inertia of the pair about the axis.
    let k: f32 = [i1, i2].iter().flatten().map(|inv| axis.dot(*inv * axis)).sum();
    if !(k > 0.0 && k.is_finite()) {
        return None;
    }
    // The relative rotation about the axis now (earlier parts already applied).
    let speed = (current.0.1 - current.1.1).dot(axis);
    if speed <= 0.0 {
        return None;
    }
    let needed = speed / k;
    let lambda = needed.min(limit);
    let delta = |s: &BodyState, inv: Option<Mat3>, sign: f32| match inv {
        Some(inv) => {
            let dw = inv * axis * (sign * lambda);
            let dv = if about_point { dw.cross(s.com - point) } else { Vec3::ZERO };
            (dv, dw)
        }
        None => (Vec3::ZERO, Vec3::ZERO),
    };
    Some(([delta(s1, i1, -1.0), delta(s2, i2, 1.0)], needed > limit))
}

/// Sets the body's new velocity and moves it as the changed velocity would
/// have over the step (turning about its centre of mass).
/// `radius` (metres) is the piece's reach from its centre of mass.
fn apply(
    world: &mut PhysicsWorld,
    handle: RigidBodyHandle,
    s: &BodyState,
    (dv, dw): (Vec3, Vec3),
    radius: f32,
    (dt, length_unit): (f32, f32),
) {
    let Some(body) = world.bodies.get_mut(handle) else { return };
    body.set_linvel(s.linvel + dv, false);
    body.set_angvel(s.angvel + dw, false);
    // rapier wakes a body the user moves (and its island), so a piece slow
    // enough to be falling asleep (its speed under rapier's sleep
    // threshold) is not moved: its velocity alone is corrected.
    let threshold = body.activation().normalized_linear_threshold * length_unit;
    if s.linvel.length() + s.angvel.length() * radius < threshold {
        return;
    }
    let pose = *body.position();
    let turn = Quat::from_scaled_axis(dw * dt);
    let translation = s.com + turn * (pose.translation - s.com) + dv * dt;
    let rotation = (turn * pose.rotation).normalize();
    body.set_position(Pose3::from_parts(translation, rotation), false);
}

#[cfg(test)]
mod tests {
    use super::*;

    fn state(mass: f32, inertia: f32, com: Vec3, linvel: Vec3, angvel: Vec3) -> BodyState {
        BodyState {
            dynamic: true,
            mass,
            com,
            linvel,
            angvel,
            inertia: Mat3::from_diagonal(Vec3::splat(inertia)),
        }
    }

    #[test]
    fn a_turn_about_the_contact_keeps_the_contact_still_and_stops_a_roll() {
        // A ball of radius 1 rolling along +x on the ground: angular
        // velocity about -y... here about +y with v = w x r.
        let com = Vec3::new(0.0, 0.0, 1.0);
        let w = Vec3::new(0.0, 2.0, 0.0);
        let v = w.cross(com - Vec3::ZERO);
        let s = state(1.0, 0.4, com, v, w);
        let fixed = BodyState { dynamic: false, ..s };
        let ((d, hit), cur) = {
            let cur = ((s.linvel, s.angvel), (Vec3::ZERO, Vec3::ZERO));
            (turn(&s, &fixed, Vec3::ZERO, w, 100.0, true, cur).expect("a turn"), cur)
        };
        assert!(!hit);
        let (lin, ang) = (cur.0.0 + d[0].0, cur.0.1 + d[0].1);
        assert!(ang.length() < 1e-5, "{ang:?}");
        assert!(lin.length() < 1e-5, "{lin:?}");
        // The contact point's velocity is unchanged (zero: rolling).
        let contact = lin + ang.cross(Vec3::ZERO - com);
        assert!(contact.length() < 1e-5);
    }

    #[test]
    fn the_limit_caps_the_impulse() {
        let com = Vec3::new(0.0, 0.0, 1.0);
        let w = Vec3::new(0.0, 2.0, 0.0);
        let s = state(1.0, 0.4, com, w.cross(com), w);
        let fixed = BodyState { dynamic: false, ..s };
        let cur = ((s.linvel, s.angvel), (Vec3::ZERO, Vec3::ZERO));
        let (d, hit) = turn(&s, &fixed, Vec3::ZERO, w, 0.1, true, cur).expect("a turn");
        assert!(hit);
        // About the contact, I_p = 0.4 + 1 = 1.4: an impulse of 0.1 takes
        // 0.1 / 1.4 rad/s off.
        assert!((d[0].1.y + 0.1 / 1.4).abs() < 1e-6, "{:?}", d[0].1);
    }
}
