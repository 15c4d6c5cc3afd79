//! Property tests of the plane splitter on random convex and non-convex
//! closed meshes and random planes.

use glam::DVec3;
use mandoline::core::mesh::{FaceTag, MIN_EDGE, Mesh, Plane, Shape, SplitOptions, SplitResult, split};
use mandoline::rapier::parry::transformation::convex_hull;
use proptest::prelude::*;
use std::f64::consts::PI;

/// A closed mesh on a (u, v) grid, u around the major circle (periodic), v
/// from pole to pole or periodic (torus).
fn grid_mesh(nu: usize, nv: usize, periodic_v: bool, f: impl Fn(f64, f64) -> DVec3) -> Mesh {
    let mut m = Mesh::default();
    let rows = if periodic_v { nv } else { nv - 1 };
    // Pole vertices for the closed-v case.
    if !periodic_v {
        m.positions.push(f(0.0, 0.0));
    }
    let first_row = if periodic_v { 0 } else { 1 };
    for j in first_row..first_row + rows {
        let v = j as f64 / nv as f64;
        for i in 0..nu {
            m.positions.push(f(i as f64 / nu as f64, v));
        }
    }
    let base = if periodic_v { 0 } else { 1 };
    let idx = |row: usize, i: usize| (base + row * nu + i % nu) as u32;
    let quad_rows = if periodic_v { rows } else { rows - 1 };
    for r in 0..quad_rows {
        let r2 = (r + 1) % rows;
        for i in 0..nu {
            let (a, b, c, d) = (idx(r, i), idx(r, i + 1), idx(r2, i), idx(r2, i + 1));
            m.triangles.push([a, b, d]);
            m.triangles.push([a, d, c]);
        }
    }
    if !periodic_v {
        let south = m.positions.len() as u32;
        m.positions.push(f(0.0, 1.0));
        for i in 0..nu {
            m.triangles.push([0, idx(0, i + 1), idx(0, i)]);
            m.triangles.push([south, idx(rows - 1, i), idx(rows - 1, i + 1)]);
        }
    }
    m.tags = vec![FaceTag::Skin; m.triangles.len()];
    if m.volume() < 0.0 {
        for t in &mut m.triangles {
            t.swap(1, 2);
        }
    }
    m
}

/// A star-shaped, non-convex "bumpy potato".
fn bumpy(seed: [f64; 6], n: usize) -> Mesh {
    grid_mesh(n, n, false, |u, v| {
        let th = 2.0 * PI * u;
        let ph = PI * v;
        let r = 0.03
            * (1.0
                + 0.35 * (seed[0] * th + seed[1]).sin() * (seed[2] * ph + seed[3]).sin()
                + 0.2 * (seed[4] * th).cos() * (seed[5] * ph).sin());
        DVec3::new(r * ph.sin() * th.cos(), r * ph.sin() * th.sin(), r * ph.cos())
    })
}

/// A torus: sections through it have holes or come in two loops.
fn torus(major: f64, minor: f64, n: usize) -> Mesh {
    grid_mesh(n, n / 2 + 3, true, |u, v| {
        let th = 2.0 * PI * u;
        let ph = 2.0 * PI * v;
        let r = major + minor * ph.cos();
        DVec3::new(r * th.cos(), r * th.sin(), minor * ph.sin())
    })
}

fn hull(points: &[DVec3]) -> Mesh {
    let pts: Vec<_> = points.iter().map(|p| p.as_vec3()).collect();
    let (v, t) = convex_hull(&pts);
    let positions: Vec<DVec3> = v.iter().map(|p| p.as_dvec3()).collect();
    Mesh { tags: vec![FaceTag::Skin; t.len()], positions, triangles: t }
}

fn unit(theta: f64, phi: f64) -> DVec3 {
    DVec3::new(phi.sin() * theta.cos(), phi.sin() * theta.sin(), phi.cos())
}

/// Area change an edge collapse may make, m^2 (areas are otherwise exact to
/// rounding): an edge under MIN_EDGE (100 nm) between neighbours a few
/// centimetres long moves well under 1 µm x 1 cm.
const AREA_TOLERANCE_M2: f64 = 1e-8;

fn shortest_edge(m: &Mesh) -> f64 {
    m.triangles
        .iter()
        .flat_map(|t| (0..3).map(move |k| (t[k], t[(k + 1) % 3])))
        .map(|(a, b)| (m.positions[a as usize] - m.positions[b as usize]).length())
        .fold(f64::INFINITY, f64::min)
}

/// Whether collapsing would still change `m` (an edge under MIN_EDGE that
/// passes the link condition); a short edge that fails it may stay.
fn collapsible_left(m: &Mesh) -> bool {
    m.clone().collapse_short_edges(MIN_EDGE) > 0
}

fn check_split(mesh: &Mesh, plane: &Plane) -> Result<(), TestCaseError> {
    mesh.check_closed().map_err(|e| TestCaseError::fail(format!("input not closed: {e}")))?;
    let opts = SplitOptions::default();
    let parent = mesh.volume();
    match split(mesh, plane, &opts) {
        Ok(SplitResult::Pair { negative, positive }) => {
            negative.check_closed().map_err(|e| TestCaseError::fail(format!("negative: {e}")))?;
            positive.check_closed().map_err(|e| TestCaseError::fail(format!("positive: {e}")))?;
            let sum = negative.volume() + positive.volume();
            prop_assert!(((sum - parent) / parent).abs() < 1e-9, "volumes {sum} vs parent {parent}");
            // Collapsing a sub-micrometre edge moves its merged vertex by
            // less than MIN_EDGE (keeping the volume): that much slack here.
            let slack = opts.epsilon + MIN_EDGE;
            for p in &negative.positions {
                prop_assert!(plane.distance(*p) <= slack, "negative vertex on the positive side");
            }
            for p in &positive.positions {
                prop_assert!(plane.distance(*p) >= -slack, "positive vertex on the negative side");
            }
            for half in [&negative, &positive] {
                prop_assert!(
                    shortest_edge(half) >= MIN_EDGE || !collapsible_left(half),
                    "an edge under MIN_EDGE was left"
                );
            }
            // Caps: the new flesh is the same section on both sides; earlier
            // flesh (sequential cuts) is shared between the halves.
            let (fa, fb) = (negative.area_of(FaceTag::Flesh), positive.area_of(FaceTag::Flesh));
            let old = mesh.area_of(FaceTag::Flesh);
            let skin = mesh.area_of(FaceTag::Skin);
            let skin_after = negative.area_of(FaceTag::Skin) + positive.area_of(FaceTag::Skin);
            // Areas move by at most an edge collapse's sliver.
            prop_assert!(
                (skin_after - skin).abs() < 1e-9 * skin + AREA_TOLERANCE_M2,
                "skin area {skin_after} vs {skin}"
            );
            let new_flesh = fa + fb - old;
            prop_assert!(new_flesh > 0.0, "no cap");
            if old == 0.0 {
                prop_assert!((fa - fb).abs() < 1e-9 * fa + AREA_TOLERANCE_M2, "cap areas {fa} vs {fb}");
            }
        }
        Ok(SplitResult::Negative) => {
            prop_assert!(mesh.positions.iter().all(|p| plane.distance(*p) <= opts.epsilon));
        }
        Ok(SplitResult::Positive) => {
            prop_assert!(mesh.positions.iter().all(|p| plane.distance(*p) >= -opts.epsilon));
        }
        Err(e) => return Err(TestCaseError::fail(format!("split failed: {e}"))),
    }
    Ok(())
}

fn plane_through(mesh: &Mesh, theta: f64, phi: f64, t: f64) -> Plane {
    let n = unit(theta, phi);
    let (lo, hi) = mesh
        .positions
        .iter()
        .fold((f64::INFINITY, f64::NEG_INFINITY), |(a, b), p| (a.min(n.dot(*p)), b.max(n.dot(*p))));
    Plane { normal: n, offset: lo + (hi - lo) * t }
}

proptest! {
    #![proptest_config(ProptestConfig { cases: 256, .. ProptestConfig::default() })]

    #[test]
    fn convex_hulls_split_closed(
        pts in prop::collection::vec((-0.05f64..0.05, -0.05f64..0.05, -0.05f64..0.05), 8..60),
        theta in 0.0f64..(2.0 * PI), phi in 0.0f64..PI, t in 0.02f64..0.98,
    ) {
        let points: Vec<DVec3> = pts.iter().map(|&(x, y, z)| DVec3::new(x, y, z)).collect();
        let m = hull(&points);
        prop_assume!(m.check_closed().is_ok());
        check_split(&m, &plane_through(&m, theta, phi, t))?;
    }

    #[test]
    fn ingredient_shapes_split_closed(
        kind in 0usize..5, scale in 0.5f64..2.0,
        theta in 0.0f64..(2.0 * PI), phi in 0.0f64..PI, t in 0.02f64..0.98,
    ) {
        let shape = match kind {
            0 => Shape::Cuboid { size: DVec3::new(0.1, 0.05, 0.03) * scale },
            1 => Shape::Cylinder { length: 0.12 * scale, radius: 0.025 },
            2 => Shape::Cucumber { length: 0.2 * scale, radius: 0.02 },
            3 => Shape::Carrot { length: 0.16 * scale, radius: 0.018, tip_radius: 0.004 },
            _ => Shape::Potato { size: DVec3::new(0.09, 0.06, 0.05) * scale },
        };
        let m = shape.mesh().map_err(|e| TestCaseError::fail(e.to_string()))?;
        check_split(&m, &plane_through(&m, theta, phi, t))?;
    }

    #[test]
    fn non_convex_bumpy_shapes_split_closed(
        seed in prop::array::uniform6(0.5f64..5.0), n in 8usize..28,
        theta in 0.0f64..(2.0 * PI), phi in 0.0f64..PI, t in 0.02f64..0.98,
    ) {
        let m = bumpy(seed, n);
        check_split(&m, &plane_through(&m, theta, phi, t))?;
    }

    #[test]
    fn tori_split_closed_with_holes_and_two_loops(
        major in 0.03f64..0.06, minor in 0.005f64..0.025, n in 10usize..40,
        theta in 0.0f64..(2.0 * PI), phi in 0.0f64..PI, t in 0.02f64..0.98,
    ) {
        let m = torus(major, minor, n);
        check_split(&m, &plane_through(&m, theta, phi, t))?;
    }

    #[test]
    fn sequential_cuts_stay_closed(
        planes in prop::collection::vec((0.0f64..(2.0 * PI), 0.0f64..PI, 0.1f64..0.9), 1..5),
    ) {
        let mut pieces = vec![Shape::Cucumber { length: 0.2, radius: 0.02 }.mesh().map_err(|e| TestCaseError::fail(e.to_string()))?];
        let total: f64 = pieces[0].volume();
        for (theta, phi, t) in planes {
            let mut next = Vec::new();
            for p in &pieces {
                let plane = plane_through(p, theta, phi, t);
                check_split(p, &plane)?;
                match split(p, &plane, &SplitOptions::default()) {
                    Ok(SplitResult::Pair { negative, positive }) => { next.push(negative); next.push(positive); }
                    _ => next.push(p.clone()),
                }
            }
            pieces = next;
        }
        let sum: f64 = pieces.iter().map(Mesh::volume).sum();
        prop_assert!(((sum - total) / total).abs() < 1e-9);
    }
}

#[test]
fn torus_cut_through_its_hole_gives_an_annulus_cap() {
    let m = torus(0.05, 0.015, 32);
    let plane = Plane { normal: DVec3::Z, offset: 0.0 };
    match split(&m, &plane, &SplitOptions::default()).expect("split") {
        SplitResult::Pair { negative, positive } => {
            negative.check_closed().expect("closed");
            positive.check_closed().expect("closed");
            // The cap is an annulus: area between the two circles (as tessellated).
            let area = positive.area_of(FaceTag::Flesh);
            let exact = PI * ((0.065f64).powi(2) - (0.035f64).powi(2));
            assert!((area / exact - 1.0).abs() < 0.02, "annulus area {area} vs {exact}");
        }
        other => panic!("expected a pair, got {other:?}"),
    }
}

#[test]
fn a_c_shaped_half_ring_cut_near_its_back_falls_into_two_arms() {
    let m = torus(0.05, 0.015, 32);
    let opts = SplitOptions::default();
    let across = Plane { normal: DVec3::X, offset: 0.0 };
    let c_shape = match split(&m, &across, &opts).expect("split") {
        SplitResult::Pair { negative, .. } => negative,
        other => panic!("expected a pair, got {other:?}"),
    };
    assert_eq!(c_shape.connected_components().len(), 1);
    let near_back = Plane { normal: DVec3::X, offset: -0.03 };
    let pieces = mandoline::core::mesh::split_into_pieces(&c_shape, &near_back, &opts)
        .expect("split")
        .expect("crosses");
    assert_eq!(pieces.negative.len(), 1, "the back of the C");
    assert_eq!(pieces.positive.len(), 2, "the two arms of the C");
    let total: f64 = pieces.negative.iter().chain(&pieces.positive).map(Mesh::volume).sum();
    assert!(((total - c_shape.volume()) / total).abs() < 1e-9);
    for p in pieces.negative.iter().chain(&pieces.positive) {
        p.check_closed().expect("closed piece");
    }
}
