//! Validation of a scene file, one function per section, each naming the
//! field at fault and how to fix it.

use super::schema::{MinPiece, PlanCutSpec, Rgb, SceneFile, Step};
use crate::core::manipulation::{KnifeSpec, Ranges};
use crate::core::mesh::Mesh;
use crate::core::planner_kind::PlannerKind;
use glam::{DQuat, DVec3};

type Invalid = (String, String);

fn bad(field: impl Into<String>, message: impl Into<String>) -> Invalid {
    (field.into(), message.into())
}

fn positive(field: &str, v: f64) -> Result<(), Invalid> {
    if v.is_finite() && v > 0.0 {
        Ok(())
    } else {
        Err(bad(field, format!("{v} must be a positive, finite number")))
    }
}

/// `v` must be finite and lie in `[lo, hi]` (`unit` names its unit in the
/// message). The bounds are physically sensible limits for a kitchen, and
/// keep the physics engine and the allocators inside what they handle.
fn within(field: &str, v: f64, lo: f64, hi: f64, unit: &str) -> Result<(), Invalid> {
    if v.is_finite() && v >= lo && v <= hi {
        Ok(())
    } else {
        Err(bad(field, format!("{v} {unit} is outside the allowed range [{lo}, {hi}] {unit}")))
    }
}

/// The longest run a scene may ask for, in physics steps (each
/// `App::update` is one). At 10–60 µs a step this is well under an hour;
/// more is a mistake (a tiny `physics.dt`, a huge settle), refused before
/// anything runs.
pub const MAX_RUN_STEPS: u64 = 2_000_000;

/// The smallest physics step, seconds (100 kHz).
pub const MIN_DT: f64 = 1e-5;

/// The tallest ingredient a scene may hold, metres.
pub const MAX_INGREDIENT_HEIGHT: f64 = 0.3;

/// The longest one stroke of `knife` within `ranges` may take, seconds,
/// for any ingredient that fits under it: the one budget a scene's
/// validation, a run's step limit and a generation config's step count use.
pub fn stroke_seconds(knife: &KnifeSpec, ranges: &Ranges) -> f64 {
    knife.stroke_time_budget(ranges, MAX_INGREDIENT_HEIGHT)
}

/// Most vertices around and rings along a round ingredient.
pub const MAX_TESSELLATION: (u32, u32) = (512, 256);

/// How many physics steps (`App::update`s) a script step may take at most:
/// its simulated time over `dt`, and at least one update, since every step
/// is started in one.
pub fn step_budget(step: &Step, dt: f64, stroke_seconds: f64) -> f64 {
    let seconds = match step {
        Step::Settle(t) => *t,
        Step::Cut(_) => stroke_seconds,
        // The plan's own cut is made outside the script's update loop.
        Step::Export(_) | Step::Capture(_) | Step::Generate(_) | Step::PlanCut(_) => 0.0,
    };
    (seconds / dt).ceil() + 1.0
}

/// A name that becomes a file or folder name: not empty, no path
/// separator, no leading dot (so not `.` or `..`), no control character.
fn plain_name(name: &str) -> bool {
    !name.trim().is_empty()
        && !name.contains(['/', '\\'])
        && !name.starts_with('.')
        && !name.chars().any(char::is_control)
}

fn unit_colour(field: &str, c: Rgb) -> Result<(), Invalid> {
    for v in c.to_array() {
        if !(0.0..=1.0).contains(&v) {
            return Err(bad(
                field,
                format!("colour channel {v} is outside [0, 1]; write sRGB as (r, g, b) with each in [0, 1]"),
            ));
        }
    }
    Ok(())
}

/// An ingredient must be at least a minimum piece (thick and large enough
/// that the engine can cut and simulate it), no taller than
/// [`MAX_INGREDIENT_HEIGHT`], and of finite volume. Its footprint is
/// checked against the board separately.
fn check_ingredient_size(field: &str, kind: &str, mesh: &Mesh, min: MinPiece) -> Result<(), Invalid> {
    let (lo, hi) = mesh.bounds();
    let size = hi - lo;
    for (axis, v) in [("x", size.x), ("y", size.y), ("z", size.z)] {
        if !(v.is_finite() && v >= min.thickness) {
            return Err(bad(
                field,
                format!(
                    "the {kind} is {v:e} m across along {axis}, under physics.min_piece.thickness = {} m; make it larger",
                    min.thickness
                ),
            ));
        }
    }
    if size.z > MAX_INGREDIENT_HEIGHT {
        return Err(bad(
            field,
            format!(
                "the {kind} is {:e} m tall; at most {MAX_INGREDIENT_HEIGHT} m fits under the knife",
                size.z
            ),
        ));
    }
    let volume = mesh.volume();
    if !(volume.is_finite() && volume >= min.volume) {
        return Err(bad(
            field,
            format!(
                "the {kind} has a volume of {volume:e} m^3, under physics.min_piece.volume = {:e} m^3; make it larger",
                min.volume
            ),
        ));
    }
    Ok(())
}

pub(super) fn validate(f: &SceneFile) -> Result<(), Invalid> {
    validate_name(f)?;
    validate_kitchen(f)?;
    validate_camera(f)?;
    validate_knife(f)?;
    validate_physics(f)?;
    validate_ranges(f)?;
    validate_ingredients(f)?;
    validate_view(f)?;
    validate_script(f)?;
    validate_budget(f)?;
    Ok(())
}

/// The scene's name: it names the output folder.
fn validate_name(f: &SceneFile) -> Result<(), Invalid> {
    if !plain_name(&f.name) {
        return Err(bad(
            "name",
            format!(
                "{:?} must be a plain name: not empty, no path separators, not starting with '.' (it names the output folder)",
                f.name
            ),
        ));
    }
    Ok(())
}

/// The kitchen's sizes.
fn validate_kitchen(f: &SceneFile) -> Result<(), Invalid> {
    let k = &f.world.kitchen;
    within("kitchen.table_top", k.table_top, 0.05, 3.0, "m")?;
    within("kitchen.table_size.0", k.table_size.0, 0.01, 5.0, "m")?;
    within("kitchen.table_size.1", k.table_size.1, 0.01, 5.0, "m")?;
    within("kitchen.board_size.x", k.board_size.x, 0.01, 2.0, "m")?;
    within("kitchen.board_size.y", k.board_size.y, 0.01, 2.0, "m")?;
    within("kitchen.board_size.z", k.board_size.z, 1e-4, 0.1, "m")?;
    if k.board_size.x > k.table_size.0 || k.board_size.y > k.table_size.1 {
        return Err(bad(
            "kitchen.board_size",
            "the board is larger than the table top; make table_size larger",
        ));
    }
    unit_colour("kitchen.table_colour", k.table_colour)?;
    unit_colour("kitchen.board_colour", k.board_colour)?;
    unit_colour("kitchen.floor_colour", k.floor_colour)?;
    Ok(())
}

/// The camera: pose, field of view, resolution and clipping.
fn validate_camera(f: &SceneFile) -> Result<(), Invalid> {
    let c = &f.world.camera;
    within("camera.distance", c.distance, 0.0, 20.0, "m")?;
    positive("camera.distance", c.distance)?;
    within("camera.height", c.height, 0.0, 20.0, "m")?;
    positive("camera.height", c.height)?;
    if !c.tilt.is_finite() || c.tilt.abs() >= std::f64::consts::FRAC_PI_2 {
        return Err(bad("camera.tilt", format!("{} rad must be finite and within (-pi/2, pi/2)", c.tilt)));
    }
    let fov = c.fov.horizontal();
    if !(fov.is_finite() && fov > 0.01 && fov < 3.0) {
        return Err(bad("camera.fov", format!("{fov} rad horizontal must lie in (0.01, 3.0)")));
    }
    let r = c.resolution;
    if r.height < 8 || r.width < 8 || r.height > 4096 || r.width > 4096 {
        return Err(bad(
            "camera.resolution",
            format!(
                "{}x{} (H x W) must be between 8 and 4096 pixels on each side (the paper uses 128x256)",
                r.height, r.width
            ),
        ));
    }
    within("camera.near", c.near, 1e-3, 1.0, "m")?;
    if !(c.far > c.near && c.far.is_finite() && c.far <= 1000.0) {
        return Err(bad(
            "camera.far",
            format!("{} must be at most 1000 m and greater than camera.near = {}", c.far, c.near),
        ));
    }
    Ok(())
}

/// The knife's sizes and speeds.
fn validate_knife(f: &SceneFile) -> Result<(), Invalid> {
    let kn = &f.world.knife;
    for (name, v, lo, hi, unit) in [
        ("blade_length", kn.blade_length, 0.01, 1.0, "m"),
        ("blade_height", kn.blade_height, 0.005, 0.3, "m"),
        ("thickness", kn.thickness, 1e-4, 0.01, "m"),
        ("clearance", kn.clearance, 1e-3, 0.5, "m"),
        ("lower_speed", kn.lower_speed, 0.01, 10.0, "m/s"),
        ("slide_speed", kn.slide_speed, 0.01, 10.0, "m/s"),
        ("lift_speed", kn.lift_speed, 0.01, 10.0, "m/s"),
    ] {
        within(&format!("knife.{name}"), v, lo, hi, unit)?;
    }
    if !(kn.contact_from_tip >= 0.0 && kn.contact_from_tip <= kn.blade_length) {
        return Err(bad(
            "knife.contact_from_tip",
            format!("{} must lie in [0, blade_length = {}]", kn.contact_from_tip, kn.blade_length),
        ));
    }
    Ok(())
}

/// The simulation settings.
fn validate_physics(f: &SceneFile) -> Result<(), Invalid> {
    let p = &f.world.physics;
    if !(p.dt.is_finite() && p.dt >= MIN_DT && p.dt <= 0.02) {
        return Err(bad(
            "physics.dt",
            format!(
                "{} s must lie in [{MIN_DT}, 0.02] s: coarser is too coarse for centimetre pieces, finer makes every second of simulation over 100,000 steps (1/240 is the default)",
                p.dt
            ),
        ));
    }
    within("physics.gravity", p.gravity, 0.0, 100.0, "m/s^2")?;
    within("physics.length_unit", p.length_unit, 1e-3, 1.0, "m")?;
    if p.solver_iterations == 0 || p.solver_iterations > 100 {
        return Err(bad("physics.solver_iterations", format!("{} must be in 1..=100", p.solver_iterations)));
    }
    within("physics.friction", p.friction, 0.0, 10.0, "")?;
    within("physics.restitution", p.restitution, 0.0, 1.0, "")?;
    within("physics.density", p.density, 1.0, 1e5, "kg/m^3")?;
    within("physics.min_piece.thickness", p.min_piece.thickness, 1e-4, 0.05, "m")?;
    within("physics.min_piece.volume", p.min_piece.volume, 1e-12, 1e-4, "m^3")?;
    within("physics.max_speed", p.max_speed, 1e-3, 1000.0, "m/s")?;
    within("physics.sleep_time", p.sleep_time, 1e-3, 60.0, "s")?;
    within("physics.linear_damping", p.linear_damping, 0.0, 1000.0, "1/s")?;
    within("physics.angular_damping", p.angular_damping, 0.0, 1000.0, "1/s")?;
    // Above 1 the limit would be a torque larger than the normal force at
    // the piece's full radius; published values are 0.006-0.3.
    for (name, table) in
        [("rolling_resistance", &p.rolling_resistance), ("spinning_resistance", &p.spinning_resistance)]
    {
        for (kind, v) in table.values() {
            within(&format!("physics.{name}.{kind}"), v, 0.0, MAX_RESISTANCE, "")?;
        }
    }
    Ok(())
}

/// The largest rolling or spinning resistance coefficient (dimensionless).
pub const MAX_RESISTANCE: f64 = 1.0;

/// The manipulation ranges and the tessellation.
fn validate_ranges(f: &SceneFile) -> Result<(), Invalid> {
    f.world.manipulation_ranges.validate().map_err(|e| bad("manipulation_ranges", e.to_string()))?;
    let t = f.world.tessellation;
    let (max_segments, max_rings) = MAX_TESSELLATION;
    if t.segments < 3 || t.rings < 2 || t.segments > max_segments || t.rings > max_rings {
        return Err(bad(
            "tessellation",
            format!(
                "segments = {}, rings = {}: segments must be in 3..={max_segments} and rings in 2..={max_rings}",
                t.segments, t.rings
            ),
        ));
    }
    Ok(())
}

/// The ingredients: each shape valid, on the board, apart from the others.
fn validate_ingredients(f: &SceneFile) -> Result<(), Invalid> {
    let k = &f.world.kitchen;
    let p = &f.world.physics;
    if f.ingredients.is_empty() {
        return Err(bad("ingredients", "the scene has no ingredient; add at least one"));
    }
    let (hx, hy) = (0.5 * k.board_size.x, 0.5 * k.board_size.y);
    let mut footprints: Vec<(DVec3, DVec3)> = Vec::new();
    for (i, ing) in f.ingredients.iter().enumerate() {
        let field = format!("ingredients[{i}]");
        ing.shape.validate().map_err(|e| {
            let name = match &e {
                crate::core::mesh::ShapeError::NonPositive { field: param, .. } => {
                    format!("{field}.shape.{param}")
                }
                _ => format!("{field}.shape"),
            };
            bad(name, e.to_string())
        })?;
        unit_colour(&format!("{field}.skin"), ing.skin)?;
        unit_colour(&format!("{field}.flesh"), ing.flesh)?;
        let pose = ing.pose;
        for (name, v) in [("x", pose.x), ("y", pose.y), ("yaw", pose.yaw)] {
            if !v.is_finite() {
                return Err(bad(format!("{field}.pose.{name}"), format!("{v} must be finite")));
            }
        }
        let mesh = ing
            .shape
            .mesh_with(f.world.tessellation)
            .map_err(|e| bad(format!("{field}.shape"), e.to_string()))?;
        check_ingredient_size(&format!("{field}.shape"), ing.shape.kind(), &mesh, p.min_piece)?;
        let rot = DQuat::from_rotation_z(pose.yaw);
        let (mut lo, mut hi) = (DVec3::splat(f64::INFINITY), DVec3::splat(f64::NEG_INFINITY));
        for q in &mesh.positions {
            let w = rot * *q + DVec3::new(pose.x, pose.y, 0.0);
            lo = lo.min(w);
            hi = hi.max(w);
        }
        for (axis, value, (l, h), half) in [("x", pose.x, (lo.x, hi.x), hx), ("y", pose.y, (lo.y, hi.y), hy)]
        {
            if l < -half || h > half {
                return Err(bad(
                    format!("{field}.pose.{axis}"),
                    format!(
                        "{value} puts the {} over the board's edge (it spans {axis} {l:.3}..{h:.3} m; the board spans {:.3}..{half:.3})",
                        ing.shape.kind(),
                        -half
                    ),
                ));
            }
        }
        if let Some(j) =
            footprints.iter().position(|(a, b)| lo.x < b.x && hi.x > a.x && lo.y < b.y && hi.y > a.y)
        {
            return Err(bad(
                format!("{field}.pose"),
                format!(
                    "the {} (x {:.3}..{:.3}, y {:.3}..{:.3} m) overlaps the bounding box of ingredients[{j}] on the board; move one of them apart",
                    ing.shape.kind(),
                    lo.x,
                    hi.x,
                    lo.y,
                    hi.y
                ),
            ));
        }
        footprints.push((lo, hi));
    }
    Ok(())
}

/// The camera sees the board from outside every solid.
fn validate_view(f: &SceneFile) -> Result<(), Invalid> {
    let k = &f.world.kitchen;
    let c = &f.world.camera;
    // The camera must see the board from outside every solid.
    let board = k.board_origin();
    let eye = DVec3::new(board.x, board.y - c.distance, c.height);
    let (tx, ty) = (0.5 * k.table_size.0, 0.5 * k.table_size.1);
    if eye.z <= board.z && eye.x.abs() <= tx && eye.y.abs() <= ty {
        return Err(bad(
            "camera",
            format!(
                "the camera at (0, {:.3}, {:.3}) m is inside or under the table; raise camera.height above {:.3} m or increase camera.distance",
                eye.y, eye.z, board.z
            ),
        ));
    }
    for (i, ing) in f.ingredients.iter().enumerate() {
        if let Ok(mesh) = ing.shape.mesh_with(f.world.tessellation) {
            let rot = DQuat::from_rotation_z(ing.pose.yaw);
            let lowest = mesh.positions.iter().map(|p| (rot * *p).z).fold(f64::INFINITY, f64::min);
            let (mut lo, mut hi) = (DVec3::splat(f64::INFINITY), DVec3::splat(f64::NEG_INFINITY));
            for q in &mesh.positions {
                let w = rot * *q + DVec3::new(ing.pose.x, ing.pose.y, -lowest) + board;
                lo = lo.min(w);
                hi = hi.max(w);
            }
            if eye.cmpge(lo).all() && eye.cmple(hi).all() {
                return Err(bad(
                    "camera",
                    format!(
                        "the camera is inside ingredients[{i}]; move it away (camera.distance, camera.height)"
                    ),
                ));
            }
        }
    }
    Ok(())
}

/// Each script step's fields.
fn validate_script(f: &SceneFile) -> Result<(), Invalid> {
    for (i, step) in f.script.iter().enumerate() {
        match step {
            Step::Cut(m) => f.world.manipulation_ranges.check(m).map_err(|e| {
                let name = match &e {
                    crate::core::manipulation::RangeError::OutOfRange { name, .. } => {
                        format!("script[{i}].Cut.{name}")
                    }
                    _ => format!("script[{i}].Cut"),
                };
                bad(name, e.to_string())
            })?,
            Step::Settle(s) => {
                if !(s.is_finite() && *s >= 0.0 && *s <= 600.0) {
                    return Err(bad(format!("script[{i}].Settle"), format!("{s} s must be in [0, 600]")));
                }
            }
            Step::Generate(config) => {
                if config.trim().is_empty() {
                    return Err(bad(
                        format!("script[{i}].Generate"),
                        "give the path of a generation config".to_string(),
                    ));
                }
            }
            Step::PlanCut(p) => validate_plan_cut(f, i, p)?,
            Step::Export(name) | Step::Capture(name) => {
                let kind = if matches!(step, Step::Export(_)) { "Export" } else { "Capture" };
                if !plain_name(name) {
                    return Err(bad(
                        format!("script[{i}].{kind}"),
                        format!(
                            "{name:?} must be a plain file name (not empty, no path separators or control characters, not starting with '.')"
                        ),
                    ));
                }
            }
        }
    }
    Ok(())
}

/// A PlanCut step's fields (`script[i]`).
fn validate_plan_cut(f: &SceneFile, i: usize, p: &PlanCutSpec) -> Result<(), Invalid> {
    let field = |f: &str| format!("script[{i}].PlanCut.{f}");
    if !plain_name(&p.name) {
        return Err(bad(field("name"), format!("{:?} must be a plain file name", p.name)));
    }
    f.world.manipulation_ranges.check(&p.goal_cut).map_err(|e| {
        let name = match &e {
            crate::core::manipulation::RangeError::OutOfRange { name, .. } => {
                field(&format!("goal_cut.{name}"))
            }
            _ => field("goal_cut"),
        };
        bad(name, e.to_string())
    })?;
    match (p.planner, &p.model) {
        (PlannerKind::Backprop | PlannerKind::Cem, None) => {
            return Err(bad(
                field("model"),
                format!(
                    "planner {:?} plans through a model: give model: Some(\"<trained model folder>\"), or use SimCem",
                    p.planner
                ),
            ));
        }
        (_, Some(m)) if m.trim().is_empty() => {
            return Err(bad(field("model"), "give the path of a trained model's folder"));
        }
        _ => {}
    }
    for name in &p.fix {
        if !crate::core::manipulation::NAMES.contains(&name.as_str()) {
            return Err(bad(
                field("fix"),
                format!("{name:?} is not a parameter; use {}", crate::core::manipulation::NAMES.join(", ")),
            ));
        }
    }
    if !(p.settle_seconds.is_finite() && (0.0..=600.0).contains(&p.settle_seconds)) {
        return Err(bad(field("settle_seconds"), format!("{} s must be in [0, 600]", p.settle_seconds)));
    }
    if let Some(g) = f.script[..i].iter().position(|s| matches!(s, Step::Generate(_))) {
        return Err(bad(
            field("name"),
            format!(
                "a PlanCut cannot follow a Generate step (script[{g}]): its second world replays the steps before it; move the Generate after it"
            ),
        ));
    }

    Ok(())
}

/// The whole run fits the step budget; the error names the step that breaks it.
fn validate_budget(f: &SceneFile) -> Result<(), Invalid> {
    let p = &f.world.physics;
    // The whole run must fit the step budget; say which step breaks it.
    let stroke = stroke_seconds(&f.world.knife, &f.world.manipulation_ranges);
    let mut total = 0.0f64;
    for (i, step) in f.script.iter().enumerate() {
        // A PlanCut's own cut and settle are made outside the script's
        // update loop (so `step_budget` counts none), but they are physics
        // steps of this run all the same. Each of its plan's candidates is
        // simulated in a second world that replays this run up to its cut:
        // at most 408 simulations (sim-cem's default budget, the most a
        // PlanCut asks for) of at most MAX_RUN_STEPS each, 8.2e8 steps,
        // inside the planner's budget (`eval::plan::MAX_PLAN_PHYSICS_STEPS`).
        let steps = match step {
            Step::PlanCut(plan) => ((stroke + plan.settle_seconds) / p.dt).ceil() + 1.0,
            _ => step_budget(step, p.dt, stroke),
        };
        total += steps;
        if total > MAX_RUN_STEPS as f64 {
            let what = match step {
                Step::Settle(t) => {
                    format!("Settle({t}) is {steps:.3e} physics steps at physics.dt = {} s", p.dt)
                }
                Step::PlanCut(plan) => format!(
                    "the PlanCut's cut and its settle_seconds = {} s may take {steps:.3e} physics steps at physics.dt = {} s",
                    plan.settle_seconds, p.dt
                ),
                Step::Cut(_) => format!(
                    "a cut's stroke may take {stroke:.1} s of simulated time, {steps:.3e} physics steps at physics.dt = {} s",
                    p.dt
                ),
                _ => format!("this step brings the run to {total:.3e} physics steps"),
            };
            let field = match step {
                Step::PlanCut(_) => format!("script[{i}].PlanCut.settle_seconds"),
                _ => format!("script[{i}]"),
            };
            return Err(bad(
                field,
                format!(
                    "{what}; with the steps before it the run would take {total:.3e} steps, over the limit of {MAX_RUN_STEPS}: raise physics.dt or shorten the script"
                ),
            ));
        }
    }
    Ok(())
}
