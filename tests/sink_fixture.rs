//! A piece caught sinking into the board in a data-set draw, replayed in a
//! fresh rapier world built from its fixture alone (no engine code): the
//! piece, the board, every body it touched, the integration parameters.
//!
//! Made by `cargo run --release --example sink_probe -- catch ...` (see
//! docs/experiments/sinking.md). With plain `ColliderBuilder::convex_hull`
//! the piece sinks several millimetres: parry clips only the first four
//! vertices of a hull's support face, so a cut cap or a long skin strip is
//! held up at a sliver near one end. With [`FaceHull`] (the same hull,
//! whose support feature is the face's largest quadrilateral) it stays on
//! the board.

// The shape alone (it depends on rapier only), not the engine.
#[path = "../src/engine/physics/face_hull.rs"]
#[allow(dead_code)]
mod face_hull;

use face_hull::FaceHull;
use rapier3d::prelude::*;
use serde::Deserialize;

#[derive(Deserialize)]
struct ShapeDump {
    kind: String,
    half_extents: Option<[f32; 3]>,
    points: Option<Vec<[f32; 3]>>,
    /// The points the engine built the hull from; the hull's vertices if absent.
    mesh_points: Option<Vec<[f32; 3]>>,
}

#[derive(Deserialize)]
struct BodyDump {
    role: String,
    body_type: String,
    translation: [f32; 3],
    rotation: [f32; 4],
    linvel: [f32; 3],
    angvel: [f32; 3],
    linear_damping: f32,
    angular_damping: f32,
    sleeping: bool,
    time_until_sleep: f32,
    additional_solver_iterations: usize,
    collider_translation: [f32; 3],
    collider_rotation: [f32; 4],
    shape: ShapeDump,
    friction: f32,
    restitution: f32,
    density: f32,
    sensor: bool,
}

#[derive(Deserialize)]
struct ParamsDump {
    dt: f32,
    length_unit: f32,
    num_solver_iterations: usize,
    num_internal_pgs_iterations: usize,
    num_internal_stabilization_iterations: usize,
    contact_recycling: bool,
    contact_clustering: bool,
    normalized_allowed_linear_error: f32,
    normalized_max_corrective_velocity: f32,
    normalized_prediction_distance: f32,
    normalized_max_linear_velocity: f32,
    contact_natural_frequency: f32,
    contact_damping_ratio: f32,
    static_contact_natural_frequency: f32,
    static_contact_damping_ratio: f32,
    warmstart_coefficient: f32,
    max_ccd_substeps: usize,
    friction_in_bias_pass: bool,
}

#[derive(Deserialize)]
struct Fixture {
    board_top: f32,
    gravity: [f32; 3],
    params: ParamsDump,
    bodies: Vec<BodyDump>,
}

fn v3(a: [f32; 3]) -> Vector {
    Vector::new(a[0], a[1], a[2])
}

fn q4(a: [f32; 4]) -> Rotation {
    Rotation::from_xyzw(a[0], a[1], a[2], a[3]).normalize()
}

/// `IntegrationParameters::normalized_prediction_distance` with the fix
/// (10 mm at the 0.05 m length unit; rapier's default is 0.02, 1 mm).
const FIXED_PREDICTION: f32 = 0.2;

/// How the pieces' hulls are built.
#[derive(Clone, Copy, Debug, PartialEq)]
enum Hull {
    /// `ColliderBuilder::convex_hull`, as the engine does now.
    Plain,
    /// [`FaceHull`] and [`FIXED_PREDICTION`]: the fix.
    Face,
}

/// Builds the fixture's world; returns it and the sinking piece's collider.
fn build(fixture: &Fixture, hull: Hull) -> (PhysicsWorld, ColliderHandle) {
    let mut w = PhysicsWorld::new();
    w.gravity = v3(fixture.gravity);
    let p = &fixture.params;
    let ip = &mut w.integration_parameters;
    ip.dt = p.dt;
    ip.length_unit = p.length_unit;
    ip.num_solver_iterations = p.num_solver_iterations;
    ip.num_internal_pgs_iterations = p.num_internal_pgs_iterations;
    ip.num_internal_stabilization_iterations = p.num_internal_stabilization_iterations;
    ip.contact_recycling = p.contact_recycling;
    ip.contact_clustering = p.contact_clustering;
    ip.normalized_allowed_linear_error = p.normalized_allowed_linear_error;
    ip.normalized_max_corrective_velocity = p.normalized_max_corrective_velocity;
    ip.normalized_prediction_distance = p.normalized_prediction_distance;
    ip.normalized_max_linear_velocity = p.normalized_max_linear_velocity;
    ip.contact_softness.natural_frequency = p.contact_natural_frequency;
    ip.contact_softness.damping_ratio = p.contact_damping_ratio;
    ip.static_contact_softness.natural_frequency = p.static_contact_natural_frequency;
    ip.static_contact_softness.damping_ratio = p.static_contact_damping_ratio;
    ip.warmstart_coefficient = p.warmstart_coefficient;
    ip.max_ccd_substeps = p.max_ccd_substeps;
    ip.friction_in_bias_pass = p.friction_in_bias_pass;
    if hull == Hull::Face {
        // The fix's second half: speculative contacts reach 10 mm.
        ip.normalized_prediction_distance = ip.normalized_prediction_distance.max(FIXED_PREDICTION);
    }
    let mut piece = None;
    for b in &fixture.bodies {
        let builder = match b.body_type.as_str() {
            "dynamic" => RigidBodyBuilder::dynamic(),
            "fixed" => RigidBodyBuilder::fixed(),
            "kinematic_position" => RigidBodyBuilder::kinematic_position_based(),
            other => panic!("body type {other}"),
        };
        let mut body = builder
            .pose(Pose3::from_parts(v3(b.translation), q4(b.rotation)))
            .linvel(v3(b.linvel))
            .angvel(v3(b.angvel))
            .linear_damping(b.linear_damping)
            .angular_damping(b.angular_damping)
            .additional_solver_iterations(b.additional_solver_iterations)
            .sleeping(b.sleeping)
            .build();
        body.activation_mut().time_until_sleep = b.time_until_sleep;
        let collider = match b.shape.kind.as_str() {
            "cuboid" => {
                let h = b.shape.half_extents.expect("half extents");
                ColliderBuilder::cuboid(h[0], h[1], h[2])
            }
            "convex_hull" => {
                let src = b.shape.mesh_points.as_ref().or(b.shape.points.as_ref()).expect("points");
                let pts: Vec<Vector> = src.iter().map(|p| v3(*p)).collect();
                match hull {
                    Hull::Plain => ColliderBuilder::convex_hull(&pts).expect("a hull"),
                    Hull::Face => {
                        ColliderBuilder::new(SharedShape::new(FaceHull::from_points(&pts).expect("a hull")))
                    }
                }
            }
            other => panic!("shape {other}"),
        };
        let collider = collider
            .position(Pose3::from_parts(v3(b.collider_translation), q4(b.collider_rotation)))
            .friction(b.friction)
            .restitution(b.restitution)
            .density(b.density)
            .sensor(b.sensor)
            .build();
        let (_, ch) = w.insert(body, collider);
        if b.role == "piece" {
            piece = Some(ch);
        }
    }
    (w, piece.expect("a piece"))
}

/// Prints the piece's depth and its contacts with the board at every step
/// (`SINK_TRACE=<fixture file> cargo test --release --test sink_fixture trace -- --nocapture`).
#[test]
#[ignore = "a diagnostic that prints (set SINK_TRACE and pass --ignored), not a check"]
fn trace() {
    let Ok(name) = std::env::var("SINK_TRACE") else { return };
    let f = load(&name);
    for hull in [Hull::Plain, Hull::Face] {
        let (mut w, piece) = build(&f, hull);
        let board = w
            .colliders
            .iter()
            .find(|(_, c)| c.shape().as_cuboid().is_some_and(|b| b.half_extents.z > 0.04))
            .map(|(h, _)| h)
            .expect("a board");
        for step in 0..steps(&f) {
            w.step();
            let c = w.colliders.get(piece).expect("the piece");
            let d = f.board_top - c.compute_aabb().mins.z;
            let b = w.bodies.get(c.parent().expect("a body")).expect("a body");
            let mut pts = Vec::new();
            if let Some(pair) = w.narrow_phase.contact_pair(piece, board) {
                for m in pair.solver_manifolds() {
                    for sc in &m.data.solver_contacts {
                        pts.push(format!("{:.2}", sc.dist * 1e3));
                    }
                    pts.push(format!(
                        "n=({:.2},{:.2},{:.2}) pts={}",
                        m.data.normal.x,
                        m.data.normal.y,
                        m.data.normal.z,
                        m.points.len()
                    ));
                    if std::env::var("SINK_TRACE_ALL").is_ok() {
                        let raw: Vec<String> =
                            m.points.iter().map(|p| format!("{:.2}", p.dist * 1e3)).collect();
                        pts.push(format!("raw {raw:?}"));
                    }
                }
            }
            if std::env::var("SINK_TRACE_ALL").is_ok() {
                use rapier3d::parry::query::gjk::{GJKResult, VoronoiSimplex};
                use rapier3d::parry::shape::PolygonalFeature;
                let bc = w.colliders.get(board).expect("board");
                let pos12 = c.position().inverse() * *bc.position();
                let (pfm1, _) = c.shape().as_polygonal_feature_map().expect("pfm");
                let (pfm2, _) = bc.shape().as_polygonal_feature_map().expect("pfm");
                let r = rapier3d::parry::query::details::contact_support_map_support_map_with_params(
                    &pos12,
                    pfm1,
                    pfm2,
                    0.01,
                    &mut VoronoiSimplex::new(),
                    None,
                );
                if let GJKResult::ClosestPoints(p1, p2, dir) = r {
                    let mut f1 = PolygonalFeature::default();
                    pfm1.local_support_feature(dir, &mut f1);
                    let zs: Vec<String> = f1.vertices[..f1.num_vertices]
                        .iter()
                        .map(|v| format!("{:.2}", ((c.position() * *v).z - f.board_top) * 1e3))
                        .collect();
                    println!(
                        "   gjk dir1 world {:?} dist {:.3} mm, piece feature z {:?}",
                        c.position().rotation * dir,
                        (p2 - p1).dot(dir) * 1e3,
                        zs
                    );
                } else {
                    println!("   gjk {r:?}");
                }
                let q =
                    rapier3d::parry::query::contact(bc.position(), bc.shape(), c.position(), c.shape(), 0.01);
                println!("   parry contact: {:?}", q.map(|o| o.map(|k| (k.dist * 1e3, k.normal1))));
            }
            println!(
                "{hull:?} {step:3} depth {:6.2} mm vz {:7.3} w ({:6.2},{:6.2},{:6.2}) sleeping {} contacts {:?}",
                d * 1e3,
                b.linvel().z,
                b.angvel().x,
                b.angvel().y,
                b.angvel().z,
                b.is_sleeping(),
                pts
            );
        }
    }
}

/// Steps `steps` times; returns the deepest reach of the piece's hull below
/// the board top over the steps, metres.
fn deepest(fixture: &Fixture, hull: Hull, steps: usize) -> f32 {
    let (mut w, piece) = build(fixture, hull);
    let mut deepest = f32::NEG_INFINITY;
    for _ in 0..steps {
        w.step();
        let c = w.colliders.get(piece).expect("the piece");
        deepest = deepest.max(fixture.board_top - c.compute_aabb().mins.z);
    }
    deepest
}

fn load(name: &str) -> Fixture {
    let path = format!("{}/tests/fixtures/sink/{name}", env!("CARGO_MANIFEST_DIR"));
    let text = std::fs::read_to_string(&path).expect("the fixture");
    serde_json::from_str(&text).expect("a fixture")
}

const FIXTURES: &[&str] = &["cap_first_four.json", "flipped_face.json", "landing.json"];

/// One second of simulated time.
fn steps(f: &Fixture) -> usize {
    (1.0 / f.params.dt).round() as usize
}

#[test]
fn plain_hulls_sink_into_the_board() {
    for name in FIXTURES {
        let f = load(name);
        let d = deepest(&f, Hull::Plain, steps(&f));
        eprintln!("{name}: plain hull reaches {:.2} mm into the board", d * 1e3);
        assert!(d > 1e-3, "{name}: the plain hull no longer sinks ({:.3} mm): is parry fixed?", d * 1e3);
    }
}

#[test]
fn face_hulls_stay_on_the_board() {
    for name in FIXTURES {
        let f = load(name);
        let d = deepest(&f, Hull::Face, steps(&f));
        eprintln!("{name}: face hull reaches {:.2} mm into the board", d * 1e3);
        assert!(d < 1e-3, "{name}: the face hull reaches {:.3} mm into the board", d * 1e3);
    }
}

/// Faces of `poly` that are not supporting planes: some hull vertex lies
/// more than `tol` outside them (a wrong, typically flipped, normal).
fn bad_faces(poly: &rapier3d::parry::shape::ConvexPolyhedron, tol: f32) -> Vec<(usize, u32, f32, Vector)> {
    let pts = poly.points();
    let vids = poly.vertices_adj_to_face();
    let mut out = Vec::new();
    for (i, f) in poly.faces().iter().enumerate() {
        let v0 = pts[vids[f.first_vertex_or_edge as usize] as usize];
        let worst = pts.iter().map(|p| (*p - v0).dot(f.normal)).fold(f32::NEG_INFINITY, f32::max);
        if worst > tol {
            out.push((i, f.num_vertices_or_edges, worst, f.normal));
        }
    }
    out
}

#[test]
#[ignore = "a diagnostic that prints (set SINK_SURVEY and pass --ignored), not a check"]
fn survey() {
    if std::env::var("SINK_SURVEY").is_err() {
        return;
    }
    let dir = format!("{}/tests/fixtures/sink", env!("CARGO_MANIFEST_DIR"));
    let mut names: Vec<String> = std::fs::read_dir(dir)
        .expect("dir")
        .map(|e| e.expect("entry").file_name().to_string_lossy().into_owned())
        .collect();
    names.sort();
    for name in names {
        let f = load(&name);
        let n = steps(&f);
        println!(
            "{name}: plain {:.2} mm, face {:.2} mm",
            deepest(&f, Hull::Plain, n) * 1e3,
            deepest(&f, Hull::Face, n) * 1e3
        );
    }
}

#[test]
#[ignore = "a diagnostic that prints (set SINK_FACES and pass --ignored), not a check"]
fn list_bad_faces() {
    let Ok(name) = std::env::var("SINK_FACES") else { return };
    let f = load(&name);
    for b in &f.bodies {
        let Some(src) = b.shape.mesh_points.as_ref().or(b.shape.points.as_ref()) else { continue };
        let pts: Vec<Vector> = src.iter().map(|p| v3(*p)).collect();
        let poly = rapier3d::parry::shape::ConvexPolyhedron::from_convex_hull(&pts).expect("hull");
        let bad = bad_faces(&poly, 1e-5);
        println!(
            "{} {}: {} points, {} hull vertices, {} faces, bad {:?}",
            name,
            b.role,
            pts.len(),
            poly.points().len(),
            poly.faces().len(),
            bad
        );
    }
}
