//! Catches pieces sinking into the board in data-set draws, and measures
//! variants of the physics settings and hulls on a batch of draws.
//!
//! Needs the probe hooks of `mandoline::engine::physics::probe` (branch sink-probe).
//!
//!   # a batch: samples FROM..FROM+COUNT of the config, JOBS threads
//!   cargo run --release --example sink_probe -- batch configs/generate/cuts_64x128.ron FROM COUNT JOBS
//!   # catch the first sink of sample ID and dump it BEFORE steps earlier
//!   cargo run --release --example sink_probe -- catch configs/generate/cuts_64x128.ron ID BEFORE OUT.json
//!
//! Variants come from environment variables (see `Variant::from_env`):
//!   SINK_IP="key=value,..."   IntegrationParameters (see `configure`)
//!   SINK_BODY="additional=N,ccd=1,soft_ccd=M"
//!   SINK_HULL="weld=EPS" | "cap=EPS"   how hull points are chosen
//!   SINK_COLLIDER="skin=M"
//!   SINK_NO_BLADE_HOOK=1, SINK_NO_LIFT_OUT=1
//!   SINK_DISPATCH=fresh|scratch   every contact manifold recomputed each step

use mandoline::engine::dataset::GenerateConfig;

use mandoline::engine::physics::BLADE_USER_DATA;
use mandoline::engine::physics::face_hull::FaceHull;
use mandoline::engine::physics::fresh_contacts::FreshContacts;
use mandoline::engine::physics::probe::{self, Tweaks};
use mandoline::engine::render::Renderer;
use mandoline::lab::generate::make_sample;
use rapier3d::prelude::*;
use serde::Serialize;
use std::cell::RefCell;
use std::collections::VecDeque;
use std::sync::OnceLock;
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::{Arc, Mutex};

/// The settings of this process, from the environment.
#[derive(Default, Debug)]
struct Variant {
    ip: Vec<(String, f64)>,
    body: Vec<(String, f64)>,
    hull: Vec<(String, f64)>,
    collider: Vec<(String, f64)>,
    no_blade_hook: bool,
    no_lift_out: bool,
}

fn parse_kv(s: &str) -> Vec<(String, f64)> {
    s.split(',')
        .filter(|p| !p.is_empty())
        .map(|p| {
            let (k, v) = p.split_once('=').unwrap_or((p, "1"));
            (k.trim().to_string(), v.trim().parse().expect("a number"))
        })
        .collect()
}

impl Variant {
    fn from_env() -> Self {
        let kv = |name: &str| std::env::var(name).map(|s| parse_kv(&s)).unwrap_or_default();
        Self {
            ip: kv("SINK_IP"),
            body: kv("SINK_BODY"),
            hull: kv("SINK_HULL"),
            collider: kv("SINK_COLLIDER"),
            no_blade_hook: std::env::var("SINK_NO_BLADE_HOOK").is_ok(),
            no_lift_out: std::env::var("SINK_NO_LIFT_OUT").is_ok(),
        }
    }
}

fn variant() -> &'static Variant {
    static V: OnceLock<Variant> = OnceLock::new();
    V.get_or_init(Variant::from_env)
}

fn configure(w: &mut PhysicsWorld) {
    // SINK_DISPATCH=fresh|scratch: every manifold recomputed each step
    // (scratch: GJK not started from the last normal either).
    // SINK_BOX_VERTICES=N: up to N hull vertices inside the board added to
    // its manifold (with parry's reuse kept unless SINK_DISPATCH is set).
    let box_vertices =
        std::env::var("SINK_BOX_VERTICES").map_or(0, |s| s.parse().expect("SINK_BOX_VERTICES"));
    let d = |from_scratch, keep_reuse| FreshContacts { from_scratch, keep_reuse, box_vertices };
    match std::env::var("SINK_DISPATCH").as_deref() {
        Ok("fresh") => w.narrow_phase.set_query_dispatcher(d(false, false)),
        Ok("scratch") => w.narrow_phase.set_query_dispatcher(d(true, false)),
        Ok(other) => panic!("unknown SINK_DISPATCH {other}"),
        Err(_) if box_vertices > 0 => w.narrow_phase.set_query_dispatcher(d(false, true)),
        Err(_) => {}
    }
    let p = &mut w.integration_parameters;
    for (k, v) in &variant().ip {
        let v = *v;
        match k.as_str() {
            "dt" => p.dt = v as f32,
            "length_unit" => p.length_unit = v as f32,
            "iters" => p.num_solver_iterations = v as usize,
            "pgs" => p.num_internal_pgs_iterations = v as usize,
            "stab" => p.num_internal_stabilization_iterations = v as usize,
            "allowed_linear_error" => p.normalized_allowed_linear_error = v as f32,
            "max_corrective_velocity" => p.normalized_max_corrective_velocity = v as f32,
            "prediction" => p.normalized_prediction_distance = v as f32,
            "nf" => p.contact_softness.natural_frequency = v as f32,
            "dr" => p.contact_softness.damping_ratio = v as f32,
            "static_nf" => p.static_contact_softness.natural_frequency = v as f32,
            "static_dr" => p.static_contact_softness.damping_ratio = v as f32,
            "recycling" => p.contact_recycling = v != 0.0,
            "clustering" => p.contact_clustering = v != 0.0,
            "warmstart" => p.warmstart_coefficient = v as f32,
            "ccd_substeps" => p.max_ccd_substeps = v as usize,
            "friction_in_bias" => p.friction_in_bias_pass = v != 0.0,
            other => panic!("unknown SINK_IP key {other}"),
        }
    }
}

fn body_tweak(b: &mut RigidBody) {
    for (k, v) in &variant().body {
        match k.as_str() {
            "additional" => b.set_additional_solver_iterations(*v as usize),
            "ccd" => b.enable_ccd(*v != 0.0),
            "soft_ccd" => b.set_soft_ccd_prediction(*v as f32),
            other => panic!("unknown SINK_BODY key {other}"),
        }
    }
}

thread_local! {
    /// The points the last hull was asked of, and every fragment's (by user data).
    static LAST_POINTS: RefCell<Vec<Vec3>> = const { RefCell::new(Vec::new()) };
    static MESH_POINTS: RefCell<std::collections::HashMap<u128, Vec<Vec3>>> = RefCell::new(Default::default());
}

fn record_points(points: &[Vec3]) -> Vec<Vec3> {
    let out = hull_points(points);
    LAST_POINTS.with(|l| *l.borrow_mut() = out.clone());
    out
}

fn collider_tweak(c: &mut Collider) {
    let pts = LAST_POINTS.with(|l| std::mem::take(&mut *l.borrow_mut()));
    MESH_POINTS.with(|m| m.borrow_mut().insert(c.user_data, pts));
    for (k, v) in &variant().collider {
        match k.as_str() {
            "skin" => c.set_contact_skin(*v as f32),
            "face_hull_unchecked" => {
                if *v != 0.0
                    && let Some(p) = c.shape().as_convex_polyhedron()
                {
                    let shape = SharedShape::new(FaceHull::new_unchecked(p.clone()));
                    c.set_shape(shape);
                }
            }
            "face_hull" => {
                if *v != 0.0
                    && let Some(p) = c.shape().as_convex_polyhedron()
                {
                    let shape = SharedShape::new(FaceHull::new(p.clone()));
                    c.set_shape(shape);
                }
            }
            other => panic!("unknown SINK_COLLIDER key {other}"),
        }
    }
}

/// Welds points closer than `eps` (greedy, in input order).
pub fn weld(points: &[Vec3], eps: f32) -> Vec<Vec3> {
    let mut out: Vec<Vec3> = Vec::with_capacity(points.len());
    let cell = |p: Vec3| ((p.x / eps).floor() as i64, (p.y / eps).floor() as i64, (p.z / eps).floor() as i64);
    let mut grid: std::collections::HashMap<(i64, i64, i64), Vec<usize>> = Default::default();
    'next: for &p in points {
        let (cx, cy, cz) = cell(p);
        for dx in -1..=1 {
            for dy in -1..=1 {
                for dz in -1..=1 {
                    if let Some(list) = grid.get(&(cx + dx, cy + dy, cz + dz)) {
                        for &i in list {
                            if out[i].distance(p) < eps {
                                continue 'next;
                            }
                        }
                    }
                }
            }
        }
        grid.entry((cx, cy, cz)).or_default().push(out.len());
        out.push(p);
    }
    out
}

fn hull_points(points: &[Vec3]) -> Vec<Vec3> {
    let mut pts = points.to_vec();
    for (k, v) in &variant().hull {
        match k.as_str() {
            "weld" => pts = weld(&pts, *v as f32),
            "hull_weld" => {
                // The hull's vertices only, then welded.
                if let Some(c) = ColliderBuilder::convex_hull(&pts) {
                    let c = c.build();
                    if let Some(poly) = c.shape().as_convex_polyhedron() {
                        pts = weld(poly.points(), *v as f32);
                    }
                }
            }
            other => panic!("unknown SINK_HULL key {other}"),
        }
    }
    pts
}

/// The board's top (z) and half extents (x, y), found from the fixed colliders.
#[derive(Clone, Copy, Debug)]
struct BoardInfo {
    top: f32,
    centre: [f32; 2],
    half: [f32; 2],
    collider: ColliderHandle,
}

#[derive(Clone)]
struct Snap {
    step: u64,
    bodies: RigidBodySet,
    colliders: ColliderSet,
    narrow_phase: NarrowPhase,
}

#[derive(Default)]
struct ProbeState {
    board: Option<BoardInfo>,
    calls: u64,
    /// Per world (draw attempt): the deepest reach of an awake piece into the board.
    world_max_depth: Vec<f32>,
    /// Per world: steps at which some piece was > 1 mm in.
    world_sink_steps: Vec<u32>,
    /// Catch mode: how many snapshots to keep, and the fixture made.
    keep: usize,
    ring: VecDeque<Snap>,
    /// First step each collider was seen, and whether it was > 1 mm in last step.
    born: std::collections::HashMap<ColliderHandle, u64>,
    deep_last: std::collections::HashSet<ColliderHandle>,
    caught: Option<Fixture>,
    params: Option<IntegrationParameters>,
    gravity: Vec3,
    /// The sample being made (for the CORR lines).
    sample: u64,
}

thread_local! {
    static STATE: RefCell<ProbeState> = RefCell::new(ProbeState::default());
}

fn find_board(w: &PhysicsWorld) -> Option<BoardInfo> {
    let mut best: Option<BoardInfo> = None;
    for (h, c) in w.colliders.iter() {
        let Some(parent) = c.parent().and_then(|b| w.bodies.get(b)) else { continue };
        if !parent.is_fixed() {
            continue;
        }
        let a = c.compute_aabb();
        if best.is_none_or(|b| a.maxs.z > b.top) {
            best = Some(BoardInfo {
                top: a.maxs.z,
                centre: [0.5 * (a.mins.x + a.maxs.x), 0.5 * (a.mins.y + a.maxs.y)],
                half: [0.5 * (a.maxs.x - a.mins.x), 0.5 * (a.maxs.y - a.mins.y)],
                collider: h,
            });
        }
    }
    best
}

/// How deep the hull of `c` reaches below the board top, counting only
/// vertices over the board (as the engine's lift-out does), metres.
fn hull_of(c: &Collider) -> Option<&ConvexPolyhedron> {
    c.shape().as_convex_polyhedron().or_else(|| c.shape().as_shape::<FaceHull>().map(|h| &h.poly))
}

fn depth_of(c: &Collider, board: &BoardInfo) -> f32 {
    let Some(poly) = hull_of(c) else { return f32::NEG_INFINITY };
    let pos = c.position();
    let mut depth = f32::NEG_INFINITY;
    for p in poly.points() {
        let q = pos.transform_point(*p);
        if (q.x - board.centre[0]).abs() <= board.half[0] && (q.y - board.centre[1]).abs() <= board.half[1] {
            depth = depth.max(board.top - q.z);
        }
    }
    depth
}

fn after_step(w: &mut PhysicsWorld, step: u64) {
    STATE.with(|s| {
        let mut s = s.borrow_mut();
        s.calls += 1;
        if step == 1 || s.board.is_none() {
            s.board = find_board(w);
            s.world_max_depth.push(f32::NEG_INFINITY);
            s.world_sink_steps.push(0);
            s.ring.clear();
        }
        let Some(board) = s.board else { return };
        let log = std::env::var("SINK_EVENTS").is_ok();
        if log {
            let mut deep_now = std::collections::HashSet::new();
            for (h, c) in w.colliders.iter() {
                let born = *s.born.entry(h).or_insert(step);
                if c.user_data == BLADE_USER_DATA {
                    continue;
                }
                let Some(b) = c.parent().and_then(|b| w.bodies.get(b)) else { continue };
                if !b.is_dynamic() || b.is_sleeping() {
                    continue;
                }
                let d = depth_of(c, &board);
                if d > 1e-3 {
                    deep_now.insert(h);
                    if !s.deep_last.contains(&h) {
                        let mut blade = false;
                        let mut others = 0;
                        for pair in w.narrow_phase.contact_pairs_with(h) {
                            if !pair.has_any_active_contact() {
                                continue;
                            }
                            let o = if pair.collider1 == h { pair.collider2 } else { pair.collider1 };
                            match w.colliders.get(o) {
                                Some(oc) if oc.user_data == BLADE_USER_DATA => blade = true,
                                Some(oc) if oc.parent().and_then(|p| w.bodies.get(p)).is_some_and(|p| p.is_dynamic()) => others += 1,
                                _ => {}
                            }
                        }
                        let r = c.shape().compute_local_bounding_sphere().radius;
                        // How far inside the board's edge the deepest vertex is.
                        let edge = hull_of(c).map_or(f32::NAN, |poly| {
                            let pos = c.position();
                            let mut best = (f32::NEG_INFINITY, f32::NAN);
                            for p in poly.points() {
                                let q = pos.transform_point(*p);
                                let inside = (board.half[0] - (q.x - board.centre[0]).abs())
                                    .min(board.half[1] - (q.y - board.centre[1]).abs());
                                if inside >= 0.0 && board.top - q.z > best.0 {
                                    best = (board.top - q.z, inside);
                                }
                            }
                            best.1
                        });
                        eprintln!(
                            "EVENT step {step} age {} edge {:.2} mm depth {:.2} mm |v| {:.3} vz {:.3} |w| {:.2} r {:.1} mm w*r*dt {:.2} mm blade {blade} neighbours {others} mass {:.4}",
                            step - born,
                            edge * 1e3,
                            d * 1e3,
                            b.linvel().length(),
                            b.linvel().z,
                            b.angvel().length(),
                            r * 1e3,
                            b.angvel().length() * r * w.integration_parameters.dt * 1e3,
                            b.mass()
                        );
                    }
                }
            }
            s.deep_last = deep_now;
        }
        if std::env::var("SINK_CORR").is_ok() {
            // One line per lift-out to come (the engine lifts every awake
            // piece deeper than 1 mm after this hook): what the piece is doing.
            let sample = s.sample;
            let (mut blade_v, mut blade_solid) = (0.0f32, false);
            for (_, c) in w.colliders.iter() {
                if c.user_data == BLADE_USER_DATA {
                    blade_solid = !c.is_sensor();
                    if let Some(b) = c.parent().and_then(|b| w.bodies.get(b)) {
                        blade_v = b.linvel().length();
                    }
                }
            }
            for (h, c) in w.colliders.iter() {
                if c.user_data == BLADE_USER_DATA {
                    continue;
                }
                let Some(b) = c.parent().and_then(|b| w.bodies.get(b)) else { continue };
                if !b.is_dynamic() || b.is_sleeping() {
                    continue;
                }
                let d = depth_of(c, &board);
                if d <= 1e-3 {
                    continue;
                }
                let born = s.born.get(&h).copied().unwrap_or(step);
                let mut blade = false;
                let mut blade_near = false;
                let mut others = 0;
                for pair in w.narrow_phase.contact_pairs_with(h) {
                    let o = if pair.collider1 == h { pair.collider2 } else { pair.collider1 };
                    let is_blade = w.colliders.get(o).is_some_and(|oc| oc.user_data == BLADE_USER_DATA);
                    if is_blade && pair.manifolds().iter().any(|m| !m.points.is_empty()) {
                        blade_near = true;
                    }
                    if !pair.has_any_active_contact() {
                        continue;
                    }
                    match w.colliders.get(o) {
                        Some(_) if is_blade => blade = true,
                        Some(oc) if oc.parent().and_then(|p| w.bodies.get(p)).is_some_and(|p| p.is_dynamic()) => others += 1,
                        _ => {}
                    }
                }
                let r = c.shape().compute_local_bounding_sphere().radius;
                let npts = hull_of(c).map_or(0, |p| p.points().len());
                eprintln!(
                    "CORR sample {sample} world {} step {step} piece {} age {} depth {:.3} |v| {:.4} vz {:.4} |w| {:.3} r {:.2} wrdt {:.3} blade {blade} blade_near {blade_near} blade_solid {blade_solid} blade_v {:.3} neighbours {others} mass {:.5} npts {npts} inertia {:.3e}",
                    s.world_max_depth.len(),
                    c.user_data,
                    step - born,
                    d * 1e3,
                    b.linvel().length(),
                    b.linvel().z,
                    b.angvel().length(),
                    r * 1e3,
                    b.angvel().length() * r * w.integration_parameters.dt * 1e3,
                    blade_v,
                    b.mass(),
                    b.mass_properties().local_mprops.principal_inertia().min_element(),
                );
            }
        }
        let mut deepest: Option<(f32, ColliderHandle)> = None;
        for (h, c) in w.colliders.iter() {
            if c.user_data == BLADE_USER_DATA {
                continue;
            }
            let Some(b) = c.parent().and_then(|b| w.bodies.get(b)) else { continue };
            if !b.is_dynamic() || b.is_sleeping() {
                continue;
            }
            let d = depth_of(c, &board);
            if deepest.is_none_or(|(x, _)| d > x) {
                deepest = Some((d, h));
            }
        }
        if let Some((d, h)) = deepest {
            let last = s.world_max_depth.last_mut().expect("a world");
            *last = last.max(d);
            if d > 1e-3 {
                *s.world_sink_steps.last_mut().expect("a world") += 1;
                if s.keep > 0 && s.caught.is_none() {
                    // The oldest snapshot that has the piece (a piece a cut
                    // just made is younger than the ring).
                    let oldest = s.ring.iter().find(|snap| snap.colliders.get(h).is_some()).cloned();
                    if let Some(snap) = oldest {
                        s.params = Some(w.integration_parameters);
                        s.gravity = w.gravity;
                        let fixture = make_fixture(&s, &snap, h, w, step, d);
                        s.caught = Some(fixture);
                    }
                }
            }
        }
        if s.keep > 0 && s.caught.is_none() {
            let snap = Snap {
                step,
                bodies: w.bodies.clone(),
                colliders: w.colliders.clone(),
                narrow_phase: w.narrow_phase.clone(),
            };
            s.ring.push_back(snap);
            while s.ring.len() > s.keep {
                s.ring.pop_front();
            }
        }
    });
}

#[derive(Serialize, Clone, Debug)]
struct ShapeDump {
    /// "cuboid" or "convex_hull".
    kind: String,
    half_extents: Option<[f32; 3]>,
    /// Hull vertices in the collider's frame.
    points: Option<Vec<[f32; 3]>>,
    /// The points the hull was built from (a fragment's mesh vertices), if known.
    mesh_points: Option<Vec<[f32; 3]>>,
    /// Hull faces (vertex count per face), for the record.
    face_vertex_counts: Option<Vec<u32>>,
}

#[derive(Serialize, Clone, Debug)]
struct BodyDump {
    /// "piece" (the one that sinks), "board", "table", "neighbour", "blade".
    role: String,
    /// "dynamic", "fixed", "kinematic_position".
    body_type: String,
    user_data: String,
    translation: [f32; 3],
    /// x, y, z, w.
    rotation: [f32; 4],
    linvel: [f32; 3],
    angvel: [f32; 3],
    linear_damping: f32,
    angular_damping: f32,
    sleeping: bool,
    time_until_sleep: f32,
    additional_solver_iterations: usize,
    ccd: bool,
    mass: f32,
    local_com: [f32; 3],
    principal_inertia: [f32; 3],
    /// x, y, z, w.
    principal_inertia_frame: [f32; 4],
    collider_translation: [f32; 3],
    /// x, y, z, w.
    collider_rotation: [f32; 4],
    shape: ShapeDump,
    friction: f32,
    restitution: f32,
    density: f32,
    sensor: bool,
    contact_skin: f32,
    /// Contact points with the piece at the snapshot (distance, world point on this body).
    contacts_with_piece: Vec<(f32, [f32; 3])>,
}

#[derive(Serialize, Clone, Debug)]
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

#[derive(Serialize, Clone, Debug)]
struct Fixture {
    source: String,
    /// The step (of its world) the snapshot is from, and the step the sink was seen.
    snapshot_step: u64,
    sink_step: u64,
    sink_depth: f32,
    board_top: f32,
    gravity: [f32; 3],
    params: ParamsDump,
    bodies: Vec<BodyDump>,
}

fn v3(v: Vec3) -> [f32; 3] {
    [v.x, v.y, v.z]
}

fn q4(q: Rotation) -> [f32; 4] {
    [q.x, q.y, q.z, q.w]
}

fn dump_body(
    role: &str,
    bodies: &RigidBodySet,
    colliders: &ColliderSet,
    ch: ColliderHandle,
    contacts: Vec<(f32, [f32; 3])>,
) -> Option<BodyDump> {
    let c = colliders.get(ch)?;
    let b = bodies.get(c.parent()?)?;
    let shape = if let Some(cu) = c.shape().as_cuboid() {
        ShapeDump {
            kind: "cuboid".into(),
            half_extents: Some(v3(cu.half_extents)),
            points: None,
            mesh_points: None,
            face_vertex_counts: None,
        }
    } else if let Some(p) = hull_of(c) {
        ShapeDump {
            kind: "convex_hull".into(),
            half_extents: None,
            points: Some(p.points().iter().map(|p| v3(*p)).collect()),
            mesh_points: MESH_POINTS
                .with(|m| m.borrow().get(&c.user_data).map(|v| v.iter().map(|p| v3(*p)).collect())),
            face_vertex_counts: Some(p.faces().iter().map(|f| f.num_vertices_or_edges).collect()),
        }
    } else {
        return None;
    };
    let rel = c.position_wrt_parent().copied().unwrap_or(Pose3::IDENTITY);
    let m = b.mass_properties().local_mprops;
    let inv = m.inv_principal_inertia;
    let inv_or = |x: f32| if x > 0.0 { 1.0 / x } else { 0.0 };
    let pos = b.position();
    Some(BodyDump {
        role: role.into(),
        body_type: match b.body_type() {
            RigidBodyType::Dynamic => "dynamic",
            RigidBodyType::Fixed => "fixed",
            RigidBodyType::KinematicPositionBased => "kinematic_position",
            RigidBodyType::KinematicVelocityBased => "kinematic_velocity",
            _ => "other",
        }
        .into(),
        user_data: b.user_data.to_string(),
        translation: v3(pos.translation),
        rotation: q4(pos.rotation),
        linvel: v3(b.linvel()),
        angvel: v3(b.angvel()),
        linear_damping: b.linear_damping(),
        angular_damping: b.angular_damping(),
        sleeping: b.is_sleeping(),
        time_until_sleep: b.activation().time_until_sleep,
        additional_solver_iterations: b.additional_solver_iterations(),
        ccd: b.is_ccd_enabled(),
        mass: b.mass(),
        local_com: v3(m.local_com),
        principal_inertia: [inv_or(inv.x), inv_or(inv.y), inv_or(inv.z)],
        principal_inertia_frame: q4(m.principal_inertia_local_frame),
        collider_translation: v3(rel.translation),
        collider_rotation: q4(rel.rotation),
        shape,
        friction: c.friction(),
        restitution: c.restitution(),
        density: c.density(),
        sensor: c.is_sensor(),
        contact_skin: c.contact_skin(),
        contacts_with_piece: contacts,
    })
}

fn make_fixture(
    s: &ProbeState,
    snap: &Snap,
    piece: ColliderHandle,
    now: &PhysicsWorld,
    sink_step: u64,
    depth: f32,
) -> Fixture {
    let board = s.board.expect("a board");
    let mut bodies = Vec::new();
    let np = &snap.narrow_phase;
    let piece_dump = dump_body("piece", &snap.bodies, &snap.colliders, piece, vec![]).expect("the piece");
    bodies.push(piece_dump);
    // Every collider the piece has a contact pair with at the snapshot, or
    // now (the sinking step): the board, neighbours, the blade.
    let mut others: Vec<ColliderHandle> = Vec::new();
    for nph in [np, &now.narrow_phase] {
        for pair in nph.contact_pairs_with(piece) {
            let other = if pair.collider1 == piece { pair.collider2 } else { pair.collider1 };
            if !others.contains(&other) {
                others.push(other);
            }
        }
    }
    if !others.contains(&board.collider) {
        others.push(board.collider);
    }
    for other in others {
        let Some(c) = snap.colliders.get(other) else { continue };
        let role = if other == board.collider {
            "board"
        } else if c.user_data == BLADE_USER_DATA {
            "blade"
        } else if c.parent().and_then(|b| snap.bodies.get(b)).is_some_and(|b| b.is_fixed()) {
            "table"
        } else {
            "neighbour"
        };
        let mut contacts = Vec::new();
        if let Some(pair) = np.contact_pair(piece, other) {
            for m in pair.manifolds() {
                for p in &m.points {
                    let on_other = if pair.collider1 == other { p.local_p1 } else { p.local_p2 };
                    contacts.push((p.dist, v3(c.position().transform_point(on_other))));
                }
            }
        }
        if let Some(d) = dump_body(role, &snap.bodies, &snap.colliders, other, contacts) {
            bodies.push(d);
        }
    }
    let p = s.params.expect("params");
    Fixture {
        source: String::new(),
        snapshot_step: snap.step,
        sink_step,
        sink_depth: depth,
        board_top: board.top,
        gravity: v3(s.gravity),
        params: ParamsDump {
            dt: p.dt,
            length_unit: p.length_unit,
            num_solver_iterations: p.num_solver_iterations,
            num_internal_pgs_iterations: p.num_internal_pgs_iterations,
            num_internal_stabilization_iterations: p.num_internal_stabilization_iterations,
            contact_recycling: p.contact_recycling,
            contact_clustering: p.contact_clustering,
            normalized_allowed_linear_error: p.normalized_allowed_linear_error,
            normalized_max_corrective_velocity: p.normalized_max_corrective_velocity,
            normalized_prediction_distance: p.normalized_prediction_distance,
            normalized_max_linear_velocity: p.normalized_max_linear_velocity,
            contact_natural_frequency: p.contact_softness.natural_frequency,
            contact_damping_ratio: p.contact_softness.damping_ratio,
            static_contact_natural_frequency: p.static_contact_softness.natural_frequency,
            static_contact_damping_ratio: p.static_contact_softness.damping_ratio,
            warmstart_coefficient: p.warmstart_coefficient,
            max_ccd_substeps: p.max_ccd_substeps,
            friction_in_bias_pass: p.friction_in_bias_pass,
        },
        bodies,
    }
}

fn install() {
    let v = variant();
    probe::set(Tweaks {
        configure: Some(configure),
        hull_points: Some(record_points),
        collider: Some(collider_tweak),
        body: if v.body.is_empty() { None } else { Some(body_tweak) },
        after_step: Some(after_step),
        no_lift_out: v.no_lift_out,
        no_blade_hook: v.no_blade_hook,
        split_at: std::env::var("SINK_SPLIT_AT").ok().map(|s| s.parse().expect("SINK_SPLIT_AT metres")),
        max_split: std::env::var("SINK_MAX_SPLIT").ok().map(|s| s.parse().expect("SINK_MAX_SPLIT")),
        blade_mode: std::env::var("SINK_BLADE").map_or(0, |s| s.parse().expect("SINK_BLADE bits")),
    });
}

#[derive(Default, Clone, Serialize)]
struct SampleStat {
    id: u64,
    made: bool,
    depenetrations: u32,
    /// Deepest reach of an awake piece in the stored draw, before any lift-out, mm.
    max_depth_mm: f32,
    /// Steps of the stored draw with some piece > 1 mm in.
    sink_steps: u32,
    /// Draws rejected before the stored one, and how many of them had a sink.
    rejected: usize,
    rejected_with_sink: usize,
    steps: u64,
    rejected_kinds: Vec<String>,
}

fn run_sample(cfg: &GenerateConfig, id: u64, renderer: &mut Option<Box<dyn Renderer>>) -> SampleStat {
    STATE.with(|s| {
        let mut s = s.borrow_mut();
        let keep = s.keep;
        *s = ProbeState { keep, sample: id, ..Default::default() };
    });
    let out = make_sample(cfg, id, renderer);
    STATE.with(|s| {
        let s = s.borrow();
        let made = out.sample.is_some();
        let last = if made { s.world_max_depth.last().copied() } else { None };
        let rejected_with_sink =
            s.world_max_depth.iter().rev().skip(usize::from(made)).filter(|d| **d > 1e-3).count();
        SampleStat {
            id,
            made,
            depenetrations: out.depenetrations,
            max_depth_mm: last.unwrap_or(f32::NAN) * 1e3,
            sink_steps: if made { s.world_sink_steps.last().copied().unwrap_or(0) } else { 0 },
            rejected: out.rejected.len(),
            rejected_with_sink,
            steps: s.calls,
            rejected_kinds: out.rejected.iter().map(|e| e.kind().as_str().to_string()).collect(),
        }
    })
}

fn main() {
    let args: Vec<String> = std::env::args().collect();
    let mode = args.get(1).map(String::as_str).unwrap_or("batch");
    let config = args.get(2).map(String::as_str).unwrap_or("configs/generate/cuts_64x128.ron");
    let (mut cfg, _) = GenerateConfig::load(config).expect("config");
    // SINK_SPEC="dt=...,solver_iterations=...,angular_damping=...": the config's physics.
    for (k, v) in std::env::var("SINK_SPEC").map(|s| parse_kv(&s)).unwrap_or_default() {
        let p = &mut cfg.world.physics;
        match k.as_str() {
            "dt" => p.dt = v,
            "solver_iterations" => p.solver_iterations = v as u32,
            "length_unit" => p.length_unit = v,
            "angular_damping" => p.angular_damping = v,
            "linear_damping" => p.linear_damping = v,
            "sleep_time" => p.sleep_time = v,
            other => panic!("unknown SINK_SPEC key {other}"),
        }
    }
    match mode {
        "batch" => {
            let from: u64 = args.get(3).map_or(0, |s| s.parse().expect("FROM"));
            let count: u64 = args.get(4).map_or(200, |s| s.parse().expect("COUNT"));
            let jobs: usize = args.get(5).map_or(2, |s| s.parse().expect("JOBS"));
            let verbose = std::env::var("SINK_VERBOSE").is_ok();
            let next = Arc::new(AtomicU64::new(from));
            let stats = Arc::new(Mutex::new(Vec::new()));
            let started = std::time::Instant::now();
            std::thread::scope(|scope| {
                for _ in 0..jobs {
                    let (next, stats, cfg) = (next.clone(), stats.clone(), &cfg);
                    scope.spawn(move || {
                        install();
                        let mut renderer = None;
                        loop {
                            let id = next.fetch_add(1, Ordering::Relaxed);
                            if id >= from + count {
                                break;
                            }
                            let st = run_sample(cfg, id, &mut renderer);
                            if verbose {
                                eprintln!("{}", serde_json::to_string(&st).expect("json"));
                            }
                            stats.lock().expect("lock").push(st);
                        }
                    });
                }
            });
            let secs = started.elapsed().as_secs_f64();
            let stats = stats.lock().expect("lock");
            let made: Vec<&SampleStat> = stats.iter().filter(|s| s.made).collect();
            let lifted = made.iter().filter(|s| s.depenetrations > 0).count();
            let corrections: u32 = made.iter().map(|s| s.depenetrations).sum();
            let sunk = made.iter().filter(|s| s.max_depth_mm > 1.0).count();
            let deepest = made.iter().map(|s| s.max_depth_mm).fold(0.0f32, f32::max);
            let rejected: usize = stats.iter().map(|s| s.rejected).sum();
            let rej_sink: usize = stats.iter().map(|s| s.rejected_with_sink).sum();
            let steps: u64 = stats.iter().map(|s| s.steps).sum();
            let mut worst: Vec<&&SampleStat> = made.iter().filter(|s| s.depenetrations > 0).collect();
            worst.sort_by(|a, b| b.max_depth_mm.total_cmp(&a.max_depth_mm));
            let worst_ids: Vec<(u64, f32, u32)> =
                worst.iter().take(8).map(|s| (s.id, s.max_depth_mm, s.depenetrations)).collect();
            let mut kinds: std::collections::BTreeMap<String, usize> = Default::default();
            for s in stats.iter() {
                for k in &s.rejected_kinds {
                    *kinds.entry(k.clone()).or_default() += 1;
                }
            }
            println!(
                "{}",
                serde_json::json!({
                    "variant": format!("{:?}", variant()),
                    "config": config,
                    "from": from, "count": count,
                    "made": made.len(),
                    "lifted_samples": lifted,
                    "corrections": corrections,
                    "samples_over_1mm": sunk,
                    "deepest_mm": deepest,
                    "rejected_draws": rejected,
                    "rejected_draws_with_sink": rej_sink,
                    "rejected_kinds": kinds,
                    "steps": steps,
                    "seconds": secs,
                    "samples_per_s": made.len() as f64 / secs,
                    "steps_per_s": steps as f64 / secs,
                    "worst": worst_ids,
                })
            );
        }
        "catch" => {
            let id: u64 = args.get(3).map_or(0, |s| s.parse().expect("ID"));
            let before: usize = args.get(4).map_or(5, |s| s.parse().expect("BEFORE"));
            let out = args.get(5).cloned().unwrap_or_else(|| format!("sink_{id}.json"));
            install();
            STATE.with(|s| s.borrow_mut().keep = before);
            let mut renderer = None;
            let st = run_sample(&cfg, id, &mut renderer);
            eprintln!("{}", serde_json::to_string(&st).expect("json"));
            let caught = STATE.with(|s| s.borrow_mut().caught.take());
            match caught {
                Some(mut f) => {
                    f.source = format!("{config} sample {id}, {before} steps before the sink");
                    std::fs::write(&out, serde_json::to_string_pretty(&f).expect("json")).expect("write");
                    eprintln!(
                        "wrote {out}: snapshot step {}, sink at step {} ({:.2} mm), {} bodies",
                        f.snapshot_step,
                        f.sink_step,
                        f.sink_depth * 1e3,
                        f.bodies.len()
                    );
                }
                None => eprintln!("no sink caught"),
            }
        }
        other => panic!("unknown mode {other}"),
    }
}
