//! The cut description: 8 parameters in board coordinates, their declared
//! ranges, normalisation to and from the network's [-1, 1]^8, and the
//! feasibility check that rejects a cut, with its reason, before anything is
//! simulated.
//!
//! Board coordinates: origin at the centre of the board's top surface, `x`
//! along the board's long side, `y` across it, `z` up, metres.
//!
//! The knife frame at zero orientation: the blade runs along +y (heel to
//! tip), its edge faces -z, and the cut plane's normal is +x. The orientation
//! is `R = Rz(yaw) * Ry'(roll) * Rx''(pitch)` (intrinsic): `yaw` turns the cut
//! direction in the board plane, `roll` turns the blade about its own long
//! axis (an oblique cut: the plane tilts), `pitch` turns it about the plane
//! normal (tip down or up: the plane stays, the edge tilts).

use crate::core::exit::ExitKind;
use crate::core::mesh::{Mesh, Plane};
use glam::{DQuat, DVec3};
use serde::{Deserialize, Serialize};

/// Number of manipulation parameters.
pub const DIM: usize = 8;

/// Parameter names in vector order.
pub const NAMES: [&str; DIM] = ["x", "y", "z", "roll", "pitch", "yaw", "a", "b"];

/// The parameters that change sign when the kitchen is mirrored left to
/// right (board `x -> -x`), in [`NAMES`] order: `x`, `roll`, `yaw` and `b`
/// (see [`Manipulation::mirrored`]).
pub const MIRROR_NEGATES: [bool; DIM] = [true, false, false, true, false, true, false, true];

/// One cut: contact point, knife orientation and slide, in board coordinates.
/// In a scene file, parameters left out are 0.
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct Manipulation {
    /// Contact point along the board's long side, metres.
    pub x: f64,
    /// Contact point across the board, metres.
    pub y: f64,
    /// Contact point height above the board surface, metres.
    pub z: f64,
    /// Blade tilt about its long axis, radians (oblique cuts).
    pub roll: f64,
    /// Blade tilt about the plane normal, radians (positive raises the tip).
    pub pitch: f64,
    /// Cut direction in the board plane, radians (0: plane normal along +x).
    pub yaw: f64,
    /// Slide after the cut along the blade (towards the tip), in the board
    /// plane, metres.
    pub a: f64,
    /// Slide after the cut across the blade (along the plane normal), in the
    /// board plane, metres.
    pub b: f64,
}

impl Manipulation {
    /// The parameters in [`NAMES`] order.
    pub fn to_array(&self) -> [f64; DIM] {
        [self.x, self.y, self.z, self.roll, self.pitch, self.yaw, self.a, self.b]
    }

    /// From parameters in [`NAMES`] order.
    pub fn from_array(v: [f64; DIM]) -> Self {
        Self { x: v[0], y: v[1], z: v[2], roll: v[3], pitch: v[4], yaw: v[5], a: v[6], b: v[7] }
    }

    /// The same cut in the kitchen mirrored left to right (board
    /// `x -> -x`, the reflection `M = diag(-1, 1, 1)`): the blade's
    /// direction and edge are mirrored (`M along`, `M edge`), so the tip and
    /// the stroke are, and its normal is `-M normal` so that the knife's
    /// frame stays right-handed. With `R = Rz(yaw) Ry(roll) Rx(pitch)` that
    /// is `M R diag(-1, 1, 1) = Rz(-yaw) Ry(-roll) Rx(pitch)`; the slide
    /// `a along + b normal` mirrors to `a along' - b normal'`. The blade is
    /// a slab centred on its plane, so flipping the normal changes no
    /// stroke: the mirrored cut of a mirrored scene is the mirror image of
    /// the cut.
    pub fn mirrored(&self) -> Self {
        let v = self.to_array();
        Self::from_array(std::array::from_fn(|i| if MIRROR_NEGATES[i] { -v[i] } else { v[i] }))
    }

    /// Knife orientation in board coordinates.
    pub fn rotation(&self) -> DQuat {
        DQuat::from_rotation_z(self.yaw)
            * DQuat::from_rotation_y(self.roll)
            * DQuat::from_rotation_x(self.pitch)
    }

    /// The knife's axes in board coordinates: `(along, edge, normal)`: along
    /// the blade towards the tip, the direction the edge faces (down for a
    /// level knife), and the cut plane's normal.
    pub fn axes(&self) -> (DVec3, DVec3, DVec3) {
        let r = self.rotation();
        (r * DVec3::Y, r * DVec3::NEG_Z, r * DVec3::X)
    }

    /// Contact point, board coordinates, metres.
    pub fn contact(&self) -> DVec3 {
        DVec3::new(self.x, self.y, self.z)
    }

    /// The cut plane in board coordinates.
    pub fn plane(&self) -> Plane {
        let (_, _, n) = self.axes();
        Plane::from_point_normal(self.contact(), n)
    }

    /// How far this cut's plane is from `truth`'s: the distance from
    /// `truth`'s contact point to this plane (metres) and the angle between
    /// the planes (radians, 0..π/2). Where along the blade the contact lies
    /// does not change a cut, so these judge a plan where x and y alone
    /// would overstate a turned one's error.
    pub fn plane_error(&self, truth: &Manipulation) -> (f64, f64) {
        let p = self.plane();
        (p.distance(truth.contact()).abs(), p.normal.dot(truth.plane().normal).abs().min(1.0).acos())
    }
}

/// A closed interval `(min, max)` a parameter may take.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct Range(pub f64, pub f64);

impl Range {
    /// Lower bound.
    pub fn min(&self) -> f64 {
        self.0
    }
    /// Upper bound.
    pub fn max(&self) -> f64 {
        self.1
    }
    /// Whether `v` lies in the range.
    pub fn contains(&self, v: f64) -> bool {
        v >= self.0 && v <= self.1
    }
}

/// The declared range of each parameter (the scene's `manipulation_ranges`).
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Ranges {
    /// Metres.
    pub x: Range,
    /// Metres.
    pub y: Range,
    /// Metres.
    pub z: Range,
    /// Radians.
    pub roll: Range,
    /// Radians.
    pub pitch: Range,
    /// Radians.
    pub yaw: Range,
    /// Metres.
    pub a: Range,
    /// Metres.
    pub b: Range,
}

impl Default for Ranges {
    /// Ranges covering the paper's board: the whole board surface, contact up
    /// to 10 cm high, oblique cuts up to 0.5 rad, pitch up to 0.1 rad, slides
    /// up to 5 cm.
    fn default() -> Self {
        Self {
            x: Range(-0.19, 0.19),
            y: Range(-0.12, 0.12),
            z: Range(0.0, 0.1),
            roll: Range(-0.5, 0.5),
            pitch: Range(-0.1, 0.1),
            yaw: Range(-std::f64::consts::FRAC_PI_2, std::f64::consts::FRAC_PI_2),
            a: Range(-0.05, 0.05),
            b: Range(-0.05, 0.05),
        }
    }
}

/// A manipulation or range that cannot be used.
#[derive(Clone, Debug, PartialEq, thiserror::Error)]
#[non_exhaustive]
pub enum RangeError {
    /// A range is empty, inverted or not finite.
    #[error("range {name} = ({min}, {max}) is empty or not finite; give (min, max) with min < max")]
    BadRange {
        /// Parameter name.
        name: &'static str,
        /// Lower bound.
        min: f64,
        /// Upper bound.
        max: f64,
    },
    /// A range reaches past what the kitchen can hold: 2 m for positions
    /// and slides, 2 pi for angles.
    #[error("range {name} = ({min}, {max}) reaches past +-{limit}; keep it within [-{limit}, {limit}]")]
    TooWide {
        /// Parameter name.
        name: &'static str,
        /// Lower bound.
        min: f64,
        /// Upper bound.
        max: f64,
        /// The largest magnitude allowed (metres or radians).
        limit: f64,
    },
    /// A parameter lies outside its declared range.
    #[error("{name} = {value} is outside its declared range ({min}, {max}) in manipulation_ranges.{name}")]
    OutOfRange {
        /// Parameter name.
        name: &'static str,
        /// The value.
        value: f64,
        /// Lower bound.
        min: f64,
        /// Upper bound.
        max: f64,
    },
}

impl RangeError {
    /// The exit code of a command that this error stops ([`ExitKind`]).
    pub fn exit_kind(&self) -> ExitKind {
        match self {
            Self::BadRange { .. } | Self::TooWide { .. } | Self::OutOfRange { .. } => ExitKind::BadInput,
        }
    }
}

/// The largest magnitude a range of parameter `name` may reach: metres for
/// positions and slides, radians for angles.
fn range_limit(name: &str) -> f64 {
    match name {
        "roll" | "pitch" | "yaw" => std::f64::consts::TAU,
        _ => 2.0,
    }
}

impl Ranges {
    /// The ranges in [`NAMES`] order.
    pub fn to_array(&self) -> [Range; DIM] {
        [self.x, self.y, self.z, self.roll, self.pitch, self.yaw, self.a, self.b]
    }

    /// Checks every range is non-empty and finite.
    pub fn validate(&self) -> Result<(), RangeError> {
        for (name, r) in NAMES.iter().zip(self.to_array()) {
            if !(r.0.is_finite() && r.1.is_finite() && r.0 < r.1) {
                return Err(RangeError::BadRange { name, min: r.0, max: r.1 });
            }
            let limit = range_limit(name);
            if r.0 < -limit || r.1 > limit {
                return Err(RangeError::TooWide { name, min: r.0, max: r.1, limit });
            }
        }
        Ok(())
    }

    /// Checks every parameter of `m` lies in its range; the error names it.
    pub fn check(&self, m: &Manipulation) -> Result<(), RangeError> {
        for ((name, r), v) in NAMES.iter().zip(self.to_array()).zip(m.to_array()) {
            if !r.contains(v) {
                return Err(RangeError::OutOfRange { name, value: v, min: r.0, max: r.1 });
            }
        }
        Ok(())
    }

    /// The first parameter that changes sign under [`Manipulation::mirrored`]
    /// whose range is not symmetric about 0 (the mirrored cut of a sample
    /// would then fall outside the ranges), with its range; `None` when
    /// every one is.
    pub fn mirror_asymmetry(&self) -> Option<(&'static str, Range)> {
        NAMES
            .iter()
            .zip(self.to_array())
            .zip(MIRROR_NEGATES)
            .find(|((_, r), negates)| *negates && (r.0 + r.1).abs() > 1e-9 * (r.1 - r.0).abs().max(1.0))
            .map(|((name, r), _)| (*name, r))
    }

    /// Maps each parameter linearly from its range to [-1, 1].
    pub fn normalize(&self, m: &Manipulation) -> [f64; DIM] {
        let r = self.to_array();
        let v = m.to_array();
        std::array::from_fn(|i| 2.0 * (v[i] - r[i].0) / (r[i].1 - r[i].0) - 1.0)
    }

    /// The inverse of [`Ranges::normalize`]; values outside [-1, 1] are
    /// clamped to it first, so the result always lies in the ranges.
    pub fn denormalize(&self, v: [f64; DIM]) -> Manipulation {
        let r = self.to_array();
        Manipulation::from_array(std::array::from_fn(|i| {
            let t = (v[i].clamp(-1.0, 1.0) + 1.0) * 0.5;
            r[i].0 + t * (r[i].1 - r[i].0)
        }))
    }
}

/// The knife's size and motion (the scene's `knife`).
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct KnifeSpec {
    /// Blade length, heel to tip, metres.
    pub blade_length: f64,
    /// Distance of the contact point from the tip, metres.
    pub contact_from_tip: f64,
    /// Blade height, edge to spine, metres.
    pub blade_height: f64,
    /// Blade thickness, metres; the pieces of a cut are parted by this much.
    pub thickness: f64,
    /// Height above the highest crossed point where the stroke starts, metres.
    pub clearance: f64,
    /// Lowering speed, metres per second.
    pub lower_speed: f64,
    /// Sliding speed, metres per second.
    pub slide_speed: f64,
    /// Lifting speed, metres per second.
    pub lift_speed: f64,
}

impl Default for KnifeSpec {
    /// The paper's knife: 0.13 m blade, first contact 0.03 m from the tip.
    fn default() -> Self {
        Self {
            blade_length: 0.13,
            contact_from_tip: 0.03,
            blade_height: 0.04,
            thickness: 0.001,
            clearance: 0.01,
            lower_speed: 0.3,
            slide_speed: 0.15,
            lift_speed: 0.5,
        }
    }
}

impl KnifeSpec {
    /// An upper bound on the simulated time of one stroke (lower, slide,
    /// lift) of any cut within `ranges` through pieces at most `max_height`
    /// metres tall, seconds. The edge is at least 0.2 from horizontal
    /// ([`Infeasible::EdgeNotDown`]), so lowering from above the tallest
    /// piece to the board is at most (z + blade + height) / 0.2 plus the
    /// clearance; the lift retraces it. One second is added for the steps
    /// that end each segment.
    pub fn stroke_time_budget(&self, ranges: &Ranges, max_height: f64) -> f64 {
        let lower = (ranges.z.1.max(0.0) + self.blade_length + max_height) / 0.2 + self.clearance;
        let slide = ranges.a.0.abs().max(ranges.a.1.abs()).hypot(ranges.b.0.abs().max(ranges.b.1.abs()));
        lower / self.lower_speed + slide / self.slide_speed + lower / self.lift_speed + 1.0
    }
}

/// A fragment as the feasibility check sees it: an id and its mesh already
/// in board coordinates.
#[derive(Clone, Copy, Debug)]
pub struct FragmentView<'a> {
    /// The caller's id for the fragment (reported back).
    pub id: u64,
    /// The fragment's closed mesh, board coordinates.
    pub mesh: &'a Mesh,
}

/// Why a cut is rejected before simulation.
#[derive(Clone, Debug, PartialEq, thiserror::Error)]
#[non_exhaustive]
pub enum Infeasible {
    /// The blade would have to enter the board to reach the contact point.
    #[error(
        "the blade would enter the board: with the contact point at z = {z:.4} m and pitch {pitch:.3} rad its lowest point is {depth:.4} m below the board surface; raise z or reduce pitch"
    )]
    EntersBoard {
        /// Contact height, metres.
        z: f64,
        /// Pitch, radians.
        pitch: f64,
        /// How far below the surface, metres.
        depth: f64,
    },
    /// The edge does not face downwards enough to lower the knife.
    #[error(
        "the blade edge points {edge_z:.3} in z (roll {roll:.3} rad, pitch {pitch:.3} rad); it must face down (below -0.2) for the knife to be lowered"
    )]
    EdgeNotDown {
        /// z component of the edge direction.
        edge_z: f64,
        /// Roll, radians.
        roll: f64,
        /// Pitch, radians.
        pitch: f64,
    },
    /// The blade's path crosses no fragment (or only grazes them).
    #[error("the cut misses every fragment{detail}")]
    Misses {
        /// Extra detail (grazed fragments), may be empty.
        detail: String,
    },
    /// A fragment is crossed by the plane but the blade is too short, or
    /// placed so, that it would not sever it.
    #[error(
        "the blade would not sever fragment {id}: its section spans {lo:.4}..{hi:.4} m along the blade but the blade covers {blade_lo:.4}..{blade_hi:.4} m; move the contact point along the blade (y for yaw 0)"
    )]
    NotSevered {
        /// The fragment.
        id: u64,
        /// Section extent along the blade, metres from the contact point.
        lo: f64,
        /// Upper end, metres.
        hi: f64,
        /// Blade extent from the contact point (heel end), metres.
        blade_lo: f64,
        /// Blade extent (tip end), metres.
        blade_hi: f64,
    },
    /// The plane crosses a fragment below where the blade's edge stops (a
    /// pitched blade stops when its low end meets the board, so its high end
    /// leaves the bottom of the section uncut).
    #[error(
        "the blade would not sever fragment {id}: its edge stops {gap:.4} m above the bottom of the section (pitch {pitch:.3} rad); reduce pitch"
    )]
    TooShallow {
        /// The fragment.
        id: u64,
        /// Uncut height, metres.
        gap: f64,
        /// Pitch, radians.
        pitch: f64,
    },
    /// A cut was requested while the knife was still making another.
    #[error("the knife is still making cut {busy_with}; request the next cut after its StrokeFinished")]
    KnifeBusy {
        /// The cut in progress.
        busy_with: u32,
    },
    /// A parameter is outside its declared range.
    #[error(transparent)]
    Range(#[from] RangeError),
}

impl Infeasible {
    /// The exit code of a command that this error stops ([`ExitKind`]).
    pub fn exit_kind(&self) -> ExitKind {
        match self {
            // The cut cannot be made: the step that asked for it fails.
            Self::EntersBoard { .. }
            | Self::EdgeNotDown { .. }
            | Self::Misses { .. }
            | Self::NotSevered { .. }
            | Self::TooShallow { .. }
            | Self::KnifeBusy { .. }
            | Self::Range(_) => ExitKind::Script,
        }
    }
}

crate::core::kind::kinds! {
    /// The kind of an [`Infeasible`] reason, for counting.
    pub enum InfeasibleKind {
        /// [`Infeasible::EntersBoard`].
        EntersBoard => "the blade would enter the board",
        /// [`Infeasible::EdgeNotDown`].
        EdgeNotDown => "the edge does not face down",
        /// [`Infeasible::Misses`].
        Misses => "the cut misses every piece",
        /// [`Infeasible::NotSevered`].
        NotSevered => "the blade would not sever a piece it crosses",
        /// [`Infeasible::TooShallow`].
        TooShallow => "too shallow for its pitch",
        /// [`Infeasible::KnifeBusy`].
        KnifeBusy => "the knife was busy",
        /// [`Infeasible::Range`].
        Range => "outside the manipulation ranges",
    }
}

impl Infeasible {
    /// A short, stable name of the reason (for counting reasons by kind).
    pub fn kind(&self) -> InfeasibleKind {
        match self {
            Self::EntersBoard { .. } => InfeasibleKind::EntersBoard,
            Self::EdgeNotDown { .. } => InfeasibleKind::EdgeNotDown,
            Self::Misses { .. } => InfeasibleKind::Misses,
            Self::NotSevered { .. } => InfeasibleKind::NotSevered,
            Self::TooShallow { .. } => InfeasibleKind::TooShallow,
            Self::KnifeBusy { .. } => InfeasibleKind::KnifeBusy,
            Self::Range(_) => InfeasibleKind::Range,
        }
    }
}

/// How far a section may reach below the stroke's end and still count as
/// severed: resting pieces sink slightly into the board, metres.
pub const DEPTH_TOLERANCE: f64 = 0.002;

/// A feasible cut: where the knife goes and what it cuts.
#[derive(Clone, Debug, PartialEq)]
pub struct CutPlan {
    /// The manipulation this came from.
    pub manipulation: Manipulation,
    /// The cut plane, board coordinates.
    pub plane: Plane,
    /// Knife orientation, board coordinates.
    pub rotation: DQuat,
    /// Contact-point position where the stroke starts, board coordinates.
    pub start: DVec3,
    /// Contact-point position at the bottom of the stroke (the blade's
    /// lowest point on the board surface), board coordinates.
    pub bottom: DVec3,
    /// Slide displacement after the cut, board coordinates, metres; in the
    /// board plane (the knife slides on the board, never into it).
    pub slide: DVec3,
    /// Ids of the fragments the blade severs.
    pub severs: Vec<u64>,
    /// Ids of fragments the plane only grazes (left whole).
    pub grazes: Vec<u64>,
}

/// The unit projection of `v` on the board plane (zero if `v` is vertical).
fn horizontal(v: DVec3) -> DVec3 {
    DVec3::new(v.x, v.y, 0.0).normalize_or_zero()
}

/// Checks that `m` is a cut the knife can make on `fragments` and plans its
/// stroke; `min_thickness` (metres) is the thinnest piece a cut may leave.
pub fn plan_cut(
    m: &Manipulation,
    ranges: &Ranges,
    knife: &KnifeSpec,
    fragments: &[FragmentView<'_>],
    min_thickness: f64,
) -> Result<CutPlan, Infeasible> {
    ranges.check(m)?;
    let (along, edge, normal) = m.axes();
    if edge.z > -0.2 {
        return Err(Infeasible::EdgeNotDown { edge_z: edge.z, roll: m.roll, pitch: m.pitch });
    }
    let heel = -(knife.blade_length - knife.contact_from_tip);
    let tip = knife.contact_from_tip;
    let contact = m.contact();
    let lowest_offset = (heel * along.z).min(tip * along.z);
    let lowest = contact.z + lowest_offset;
    if lowest < 0.0 {
        return Err(Infeasible::EntersBoard { z: m.z, pitch: m.pitch, depth: -lowest });
    }
    // Lower along the edge direction until the lowest edge point meets z = 0.
    let t_bottom = lowest / -edge.z;
    let plane = m.plane();

    let mut severs = Vec::new();
    let mut grazes = Vec::new();
    let mut t_top = 0.0f64;
    for f in fragments {
        let (lo_d, hi_d) = f.mesh.positions.iter().fold((f64::INFINITY, f64::NEG_INFINITY), |(a, b), p| {
            let d = plane.distance(*p);
            (a.min(d), b.max(d))
        });
        if lo_d >= 0.0 || hi_d <= 0.0 {
            continue;
        }
        let (s_range, t_range) = section_extent(f.mesh, &plane, contact, along, edge);
        let touches = s_range.1 >= heel && s_range.0 <= tip && t_range.0 <= t_bottom;
        if !touches {
            continue;
        }
        if hi_d < min_thickness || -lo_d < min_thickness {
            grazes.push(f.id);
            continue;
        }
        let tol = 1e-6;
        if s_range.0 < heel - tol || s_range.1 > tip + tol {
            return Err(Infeasible::NotSevered {
                id: f.id,
                lo: s_range.0,
                hi: s_range.1,
                blade_lo: heel,
                blade_hi: tip,
            });
        }
        if t_range.1 > t_bottom + DEPTH_TOLERANCE {
            return Err(Infeasible::TooShallow { id: f.id, gap: t_range.1 - t_bottom, pitch: m.pitch });
        }
        t_top = t_top.min(t_range.0);
        severs.push(f.id);
    }
    if severs.is_empty() {
        return Err(misses(&grazes, min_thickness));
    }
    let t_start = t_top - knife.clearance;
    Ok(CutPlan {
        manipulation: *m,
        plane,
        rotation: m.rotation(),
        start: contact + edge * t_start,
        bottom: contact + edge * t_bottom,
        slide: horizontal(along) * m.a + horizontal(normal) * m.b,
        severs,
        grazes,
    })
}

/// The extent of `mesh`'s section by `plane` in the blade's (along, edge)
/// coordinates relative to `contact`: the (min, max) of each over the
/// points where mesh edges cross the plane.
fn section_extent(
    mesh: &Mesh,
    plane: &Plane,
    contact: DVec3,
    along: DVec3,
    edge: DVec3,
) -> ((f64, f64), (f64, f64)) {
    let mut s_range = (f64::INFINITY, f64::NEG_INFINITY);
    let mut t_range = (f64::INFINITY, f64::NEG_INFINITY);
    for tri in &mesh.triangles {
        for k in 0..3 {
            let (a, b) = (mesh.positions[tri[k] as usize], mesh.positions[tri[(k + 1) % 3] as usize]);
            let (da, db) = (plane.distance(a), plane.distance(b));
            if (da > 0.0) == (db > 0.0) {
                continue;
            }
            let p = a + (b - a) * (da / (da - db)) - contact;
            let (s, t) = (p.dot(along), p.dot(edge));
            s_range = (s_range.0.min(s), s_range.1.max(s));
            t_range = (t_range.0.min(t), t_range.1.max(t));
        }
    }
    (s_range, t_range)
}

/// A cut that severs nothing, naming the fragments it only grazes.
fn misses(grazes: &[u64], min_thickness: f64) -> Infeasible {
    let detail = if grazes.is_empty() {
        String::new()
    } else {
        format!(
            " (it only grazes fragment(s) {:?}, leaving pieces thinner than min_piece.thickness = {min_thickness} m)",
            grazes
        )
    };
    Infeasible::Misses { detail }
}

/// Everything [`plan_cut`] needs to judge cuts on one state: the pieces
/// as they lie (board coordinates) and the knife and limits. A planner
/// asks it about every candidate without touching the simulation.
#[derive(Clone, Debug)]
pub struct CutChecker {
    /// The manipulation ranges.
    pub ranges: Ranges,
    /// The knife.
    pub knife: KnifeSpec,
    /// Thinnest piece a cut may leave, metres.
    pub min_thickness: f64,
    /// Each piece's id and closed mesh, board coordinates, in id order.
    pub pieces: Vec<(u64, Mesh)>,
}

impl CutChecker {
    /// Plans `m`'s stroke on the pieces, or says why it cannot be made.
    pub fn check(&self, m: &Manipulation) -> Result<CutPlan, Infeasible> {
        let views: Vec<FragmentView<'_>> =
            self.pieces.iter().map(|(id, mesh)| FragmentView { id: *id, mesh }).collect();
        plan_cut(m, &self.ranges, &self.knife, &views, self.min_thickness)
    }

    /// Whether `m` can be made and cuts something.
    pub fn feasible(&self, m: &Manipulation) -> bool {
        self.check(m).is_ok()
    }
}

/// Cut `m` with its contact point moved `d` metres along the cut plane's
/// normal projected on the board (along the ingredient): the distractor
/// cuts of the evaluation and the negatives of the margin loss.
pub fn shifted(m: &Manipulation, d: f64) -> Manipulation {
    let mut s = *m;
    s.x += d * m.yaw.cos();
    s.y += d * m.yaw.sin();
    s
}

/// The distractor cuts of `m`: for each shift `d` (metres), `m` shifted by
/// `+d`, then by `-d` ([`shifted`]). The evaluation judges against their
/// outcomes, and the margin loss trains against the same.
pub fn distractor_cuts(m: &Manipulation, shifts_m: &[f64]) -> Vec<Manipulation> {
    shifts_m.iter().flat_map(|&d| [shifted(m, d), shifted(m, -d)]).collect()
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::core::mesh::Shape;
    use proptest::prelude::*;

    #[test]
    fn mirroring_needs_symmetric_ranges_for_the_parameters_it_negates() {
        let r = Ranges::default();
        assert_eq!(r.mirror_asymmetry(), None);
        // y and z keep their sign: their ranges may be anything.
        assert_eq!(Ranges { y: Range(0.0, 0.1), z: Range(0.01, 0.2), ..r }.mirror_asymmetry(), None);
        assert_eq!(Ranges { x: Range(-0.1, 0.19), ..r }.mirror_asymmetry(), Some(("x", Range(-0.1, 0.19))));
        assert_eq!(Ranges { b: Range(0.0, 0.03), ..r }.mirror_asymmetry(), Some(("b", Range(0.0, 0.03))));
    }

    fn level(x: f64, z: f64) -> Manipulation {
        Manipulation { x, y: 0.0, z, roll: 0.0, pitch: 0.0, yaw: 0.0, a: 0.0, b: 0.01 }
    }

    fn cucumber_on_board() -> Mesh {
        let m = Shape::Cucumber { length: 0.2, radius: 0.02 }.mesh().expect("mesh");
        m.map_positions(|p| p + DVec3::new(0.0, 0.0, 0.02))
    }

    proptest! {
        #[test]
        fn normalisation_round_trips(v in prop::array::uniform8(-1.0f64..=1.0)) {
            let r = Ranges::default();
            let m = r.denormalize(v);
            prop_assert!(r.check(&m).is_ok());
            let back = r.normalize(&m);
            for i in 0..DIM {
                prop_assert!((back[i] - v[i]).abs() < 1e-12);
            }
        }

        #[test]
        fn a_mirrored_cut_mirrors_the_blade_and_flips_the_normal(
            v in prop::array::uniform8(-1.0f64..=1.0),
        ) {
            let r = Ranges::default();
            let m = r.denormalize(v);
            let k = m.mirrored();
            let mirror = |p: DVec3| DVec3::new(-p.x, p.y, p.z);
            let ((along, edge, normal), (along_k, edge_k, normal_k)) = (m.axes(), k.axes());
            prop_assert!((along_k - mirror(along)).length() < 1e-12);
            prop_assert!((edge_k - mirror(edge)).length() < 1e-12);
            prop_assert!((normal_k + mirror(normal)).length() < 1e-12);
            prop_assert!((k.contact() - mirror(m.contact())).length() < 1e-15);
            // The slide a along + b normal mirrors too.
            let slide = |m: &Manipulation| {
                let (along, _, normal) = m.axes();
                along * m.a + normal * m.b
            };
            prop_assert!((slide(&k) - mirror(slide(&m))).length() < 1e-12);
            prop_assert_eq!(k.mirrored(), m);
            // Symmetric ranges: the normalised cut's mirrored parameters negate.
            prop_assert!(r.check(&k).is_ok());
            let (n, nk) = (r.normalize(&m), r.normalize(&k));
            for i in 0..DIM {
                let want = if MIRROR_NEGATES[i] { -n[i] } else { n[i] };
                prop_assert!((nk[i] - want).abs() < 1e-12, "{}: {} vs {}", NAMES[i], nk[i], want);
            }
        }

        #[test]
        fn axes_are_orthonormal_and_right_handed(roll in -1.0f64..1.0, pitch in -1.0f64..1.0, yaw in -3.0f64..3.0) {
            let m = Manipulation { roll, pitch, yaw, ..level(0.0, 0.0) };
            let (a, e, n) = m.axes();
            prop_assert!((a.length() - 1.0).abs() < 1e-12 && (e.length() - 1.0).abs() < 1e-12);
            prop_assert!(a.dot(e).abs() < 1e-12 && a.dot(n).abs() < 1e-12);
            // Pitch turns the blade inside the plane: the plane depends on yaw and roll only.
            let flat = Manipulation { pitch: 0.0, ..m };
            prop_assert!((flat.axes().2 - n).length() < 1e-12);
        }
    }

    #[test]
    fn denormalize_clamps() {
        let r = Ranges::default();
        let m = r.denormalize([5.0; DIM]);
        assert_eq!(m.x, r.x.max());
        assert_eq!(m.b, r.b.max());
    }

    #[test]
    fn level_cut_through_a_cucumber_is_planned() {
        let mesh = cucumber_on_board();
        let frags = [FragmentView { id: 7, mesh: &mesh }];
        let plan = plan_cut(&level(0.03, 0.04), &Ranges::default(), &KnifeSpec::default(), &frags, 1e-3)
            .expect("feasible");
        assert_eq!(plan.severs, vec![7]);
        assert!(plan.bottom.z.abs() < 1e-12, "stroke ends on the board");
        assert!(plan.start.z > 0.04 + 0.009, "stroke starts above the cucumber: {}", plan.start.z);
        assert!((plan.slide - DVec3::new(0.01, 0.0, 0.0)).length() < 1e-12);
    }

    #[test]
    fn infeasible_cuts_say_why() {
        let mesh = cucumber_on_board();
        let frags = [FragmentView { id: 1, mesh: &mesh }];
        let r = Ranges::default();
        let k = KnifeSpec::default();
        let miss = plan_cut(&level(0.15, 0.04), &r, &k, &frags, 1e-3).expect_err("miss");
        assert!(matches!(miss, Infeasible::Misses { .. }), "{miss}");
        let graze = plan_cut(&level(0.0999, 0.04), &r, &k, &frags, 2e-3).expect_err("graze");
        assert!(graze.to_string().contains("grazes fragment(s) [1]"), "{graze}");
        let tip_up = Manipulation { pitch: 0.1, ..level(0.0, 0.005) };
        let board = plan_cut(&tip_up, &r, &k, &frags, 1e-3).expect_err("board");
        // Heel down, tip up: the edge stops above the bottom of the section.
        let shallow = plan_cut(&Manipulation { pitch: 0.1, ..level(0.0, 0.04) }, &r, &k, &frags, 1e-3)
            .expect_err("shallow");
        assert!(matches!(shallow, Infeasible::TooShallow { id: 1, .. }), "{shallow}");
        // A slight pitch still severs (within the depth tolerance).
        plan_cut(&Manipulation { pitch: -0.03, ..level(0.0, 0.04) }, &r, &k, &frags, 1e-3)
            .expect("slight pitch");
        assert!(matches!(board, Infeasible::EntersBoard { .. }), "{board}");
        let out = plan_cut(&level(0.5, 0.04), &r, &k, &frags, 1e-3).expect_err("range");
        assert!(out.to_string().contains("manipulation_ranges.x"), "{out}");
        // Cutting the cucumber lengthwise: a 13 cm blade cannot sever 20 cm.
        let lengthwise = Manipulation { yaw: std::f64::consts::FRAC_PI_2, ..level(0.0, 0.04) };
        let short = plan_cut(&lengthwise, &r, &k, &frags, 1e-3).expect_err("too long");
        assert!(matches!(short, Infeasible::NotSevered { id: 1, .. }), "{short}");
    }

    #[test]
    fn oblique_cut_plane_tilts_with_roll() {
        let m = Manipulation { roll: 0.4, ..level(0.0, 0.04) };
        let n = m.plane().normal;
        assert!((n.z.abs() - 0.4f64.sin()).abs() < 1e-12);
        let mesh = cucumber_on_board();
        let plan = plan_cut(
            &m,
            &Ranges::default(),
            &KnifeSpec::default(),
            &[FragmentView { id: 0, mesh: &mesh }],
            1e-3,
        )
        .expect("feasible");
        assert!(plan.bottom.z.abs() < 1e-12);
    }
}
