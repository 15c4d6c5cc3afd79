//! Rolling and spinning resistance (`physics::rolling`): it only ever takes
//! energy out, it holds a round piece on a slope below its static limit and
//! lets it roll above, and it stops a rolling piece that rapier alone would
//! let roll on.

use glam::{DVec3, Quat, Vec3};
use mandoline::core::mesh::{Shape, Tessellation};
use mandoline::core::scene::PhysicsSpec;
use mandoline::engine::fragment::{Fragment, FragmentId, Lineage, Pose, Velocity};
use mandoline::engine::physics::{Physics, Resistance};
use mandoline::rapier::prelude::*;
use std::sync::Arc;

/// A fine tessellation: the facets of a 32-gon hold a cylinder on slopes
/// up to 5.6 degrees by themselves, which would hide the resistance.
const FINE: Tessellation = Tessellation { segments: 160, rings: 4 };

fn cylinder(length: f64, radius: f64) -> Fragment {
    let mesh = Shape::Cylinder { length, radius }.mesh_with(FINE).expect("a cylinder mesh");
    let volume = mesh.volume();
    Fragment {
        id: FragmentId(1),
        mesh: Arc::new(mesh),
        volume,
        lineage: Lineage { parent: None, cut: None, ingredient: 0 },
    }
}

/// A world with a fixed ground box whose top surface passes through the
/// origin, tilted by `slope` radians about x (it falls towards -y).
fn world(slope: f32) -> Physics {
    let spec = PhysicsSpec { angular_damping: 0.0, linear_damping: 0.0, ..PhysicsSpec::default() };
    let mut physics = Physics::new(spec);
    let tilt = Quat::from_rotation_x(slope);
    physics.world.insert(
        RigidBodyBuilder::fixed()
            .rotation(tilt.to_scaled_axis())
            .translation(tilt * Vec3::new(0.0, 0.0, -0.05)),
        ColliderBuilder::cuboid(1.0, 1.0, 0.05).friction(spec.friction as f32),
    );
    physics
}

/// Puts a cylinder (axis along x) of `radius` on the ground of `world`,
/// touching it, moving at `speed` m/s along the slope's downhill direction
/// and rolling with it.
fn place(physics: &mut Physics, slope: f32, radius: f64, speed: f32, rolling: f32) -> RigidBodyHandle {
    let tilt = Quat::from_rotation_x(slope);
    let centre = tilt * Vec3::new(0.0, 0.0, radius as f32 + 1e-5);
    let linear = tilt * Vec3::new(0.0, -speed, 0.0);
    // Rolling without slipping towards -y turns about +x (the lowest
    // point's velocity v + w x (-R z) is then zero).
    let angular = tilt * Vec3::new(speed / radius as f32, 0.0, 0.0);
    let fragment = cylinder(0.03, radius);
    let handle = physics
        .add_fragment(
            &fragment,
            &Pose { translation: centre, rotation: tilt },
            &Velocity { linear, angular },
            Resistance { rolling, spinning: rolling },
        )
        .expect("a hull");
    handle.body
}

fn kinetic_energy(physics: &Physics, body: RigidBodyHandle) -> f64 {
    let b = &physics.world.bodies[body];
    let mp = b.mass_properties();
    let rot = glam::Mat3::from_quat(b.position().rotation);
    let inertia = rot * mp.local_mprops.reconstruct_inertia_matrix() * rot.transpose();
    let (v, w) = (b.linvel(), b.angvel());
    0.5 * f64::from(mp.local_mprops.mass()) * f64::from(v.length_squared())
        + 0.5 * f64::from(w.dot(inertia * w))
}

fn position(physics: &Physics, body: RigidBodyHandle) -> DVec3 {
    physics.world.bodies[body].translation().as_dvec3()
}

/// Kinetic plus potential energy (gravity along -z), joules.
fn energy(physics: &Physics, body: RigidBodyHandle) -> f64 {
    let b = &physics.world.bodies[body];
    let g = f64::from(-physics.world.gravity.z);
    kinetic_energy(physics, body) + f64::from(b.mass()) * g * f64::from(b.center_of_mass().z)
}

#[test]
fn resistance_only_takes_energy_out_and_never_speeds_a_piece_up() {
    // A round rolling on flat ground at 0.2 m/s: with resistance, every
    // pass takes energy out (never puts any in), and the total energy
    // falls step by step (within the solver's own noise) until it stops.
    let mut physics = world(0.0);
    let body = place(&mut physics, 0.0, 0.015, 0.2, 0.1);
    let mut last = energy(&physics, body);
    let mut speed = physics.world.bodies[body].linvel().length();
    let start = last;
    for step in 0..(240 * 2) {
        physics.step();
        let pass = physics.last_rolling;
        assert!(pass.dissipated >= -1e-12, "step {step}: the resistance added energy: {pass:?}");
        // rapier's solver alone moves the energy by ~1e-6 of it.
        let e = energy(&physics, body);
        assert!(e <= last + 2e-6 * start, "step {step}: energy rose from {last} to {e} J");
        let v = physics.world.bodies[body].linvel().length();
        assert!(v <= speed + 1e-3, "step {step}: speed rose from {speed} to {v} m/s");
        last = e;
        speed = v;
    }
    let ke = kinetic_energy(&physics, body);
    assert!(ke < 1e-3 * start, "still moving after 2 s: {ke} J of {start} J");
}

/// How far a cylinder put at rest on a slope of `degrees` moves in 2 s, metres.
fn creep(degrees: f32, rolling: f32) -> f64 {
    let slope = degrees.to_radians();
    let mut physics = world(slope);
    let body = place(&mut physics, slope, 0.015, 0.0, rolling);
    // Let it settle onto the ground first.
    for _ in 0..24 {
        physics.step();
    }
    let start = position(&physics, body);
    for _ in 0..480 {
        physics.step();
    }
    (position(&physics, body) - start).length()
}

#[test]
fn a_cylinder_rests_on_a_slope_under_its_static_limit_and_rolls_over_it() {
    // The static limit: tan(slope) = mu_r (mu_r = 0.1: 5.7 degrees).
    let held = creep(3.0, 0.1);
    assert!(held < 1e-3, "under the limit it crept {:.2} mm in 2 s", held * 1e3);
    let rolls = creep(9.0, 0.1);
    assert!(rolls > 0.02, "over the limit it moved only {:.2} mm in 2 s", rolls * 1e3);
    // Without resistance the same slope under the limit lets it roll away
    // (the fine facets alone do not hold it).
    let free = creep(3.0, 0.0);
    assert!(free > 0.02, "without resistance it moved only {:.2} mm in 2 s", free * 1e3);
}

/// Distance a round rolls on flat ground from 0.2 m/s before it stops, metres.
fn roll_distance(rolling: f32) -> f64 {
    let mut physics = world(0.0);
    let body = place(&mut physics, 0.0, 0.015, 0.2, rolling);
    let start = position(&physics, body);
    for _ in 0..(240 * 6) {
        physics.step();
    }
    (position(&physics, body) - start).length()
}

#[test]
fn a_rolling_round_stops_sooner_the_more_it_resists() {
    // Rolling resistance decelerates a rolling cylinder by mu_r g / 1.5
    // (the torque mu_r R m g against the inertia about the contact, 1.5 m
    // R^2): from 0.2 m/s it rolls v^2 / (2 a) = 0.00306 / mu_r metres.
    let mut last = f64::INFINITY;
    for mu in [0.05f32, 0.1, 0.2] {
        let d = roll_distance(mu);
        let expected = 0.2f64.powi(2) / (2.0 * f64::from(mu) * 9.81 / 1.5);
        assert!(d < last, "mu_r {mu}: rolled {d} m, not less than {last} m");
        // rapier's contacts with the hull's facets take some energy out
        // too, so it rolls a little less than the model alone gives.
        assert!(
            d > 0.5 * expected && d < 1.1 * expected + 2e-3,
            "mu_r {mu}: rolled {:.1} mm, the model gives {:.1} mm",
            d * 1e3,
            expected * 1e3
        );
        last = d;
    }
    // Without it, the round rolls much further (rapier's facet contacts
    // alone slow it, to 0.2 m in 6 s).
    let free = roll_distance(0.0);
    assert!(free > 3.0 * roll_distance(0.05), "without resistance it rolled only {:.1} mm", free * 1e3);
}

/// A step is split while a piece moves fast (`physics::SPLIT_REACH`), not
/// once it rests; a split step still takes a kinematic body (the blade)
/// exactly to the pose it was sent to, at the same speed throughout; and
/// boxes dropped spinning at 40 rad/s onto the ground at 120 Hz stay out
/// of it (they do unsplit too: these shapes' support faces hold them; the
/// data-set draws that sank are measured in docs/experiments/sinking.md).
#[test]
fn fast_steps_are_split_and_a_spinning_cube_stays_out_of_the_ground() {
    for (size, w) in [
        (DVec3::splat(0.03), Vec3::new(40.0, 15.0, 0.0)),
        (DVec3::new(0.08, 0.02, 0.006), Vec3::new(0.0, 40.0, 0.0)),
        (DVec3::new(0.08, 0.02, 0.006), Vec3::new(10.0, 40.0, 20.0)),
        (DVec3::new(0.06, 0.03, 0.003), Vec3::new(30.0, 30.0, 5.0)),
    ] {
        let split = spinning_cube_deepest(size, w);
        // The same without splitting (the engine before physics version 3).
        mandoline::engine::physics::probe::set(mandoline::engine::physics::probe::Tweaks {
            split_at: Some(0.0),
            ..Default::default()
        });
        let whole = spinning_cube_deepest(size, w);
        mandoline::engine::physics::probe::set(Default::default());
        eprintln!("{size:?} {w:?} deepest {:.3} mm split, {:.3} mm unsplit", split * 1e3, whole * 1e3);
        assert!(split < 1e-3, "the cube reached {:.2} mm into the ground", split * 1e3);
    }
}

/// How deep the cube of the test above reaches into the ground, metres.
fn spinning_cube_deepest(size: DVec3, spin: Vec3) -> f32 {
    let spec =
        PhysicsSpec { dt: 1.0 / 120.0, angular_damping: 0.0, linear_damping: 0.0, ..PhysicsSpec::default() };
    let mut physics = Physics::new(spec);
    physics.world.insert(
        RigidBodyBuilder::fixed().translation(Vec3::new(0.0, 0.0, -0.05)),
        ColliderBuilder::cuboid(1.0, 1.0, 0.05).friction(spec.friction as f32),
    );
    let (blade, _) = physics.world.insert(
        RigidBodyBuilder::kinematic_position_based().translation(Vec3::new(0.5, 0.0, 0.2)),
        ColliderBuilder::cuboid(0.01, 0.01, 0.01).sensor(true),
    );
    let mesh = Shape::Cuboid { size }.mesh().expect("a cube");
    let volume = mesh.volume();
    let cube = Fragment {
        id: FragmentId(1),
        mesh: Arc::new(mesh),
        volume,
        lineage: Lineage { parent: None, cut: None, ingredient: 0 },
    };
    let handle = physics
        .add_fragment(
            &cube,
            &Pose { translation: Vec3::new(0.0, 0.0, 0.04), rotation: Quat::from_rotation_z(0.3) },
            &Velocity { linear: Vec3::new(0.1, 0.0, -0.3), angular: spin },
            Resistance::default(),
        )
        .expect("a hull");
    let mut deepest = f32::NEG_INFINITY;
    let mut splits = Vec::new();
    for step in 0..120 {
        let target = Vec3::new(0.5 + 0.001 * (step + 1) as f32, 0.0, 0.2);
        if let Some(b) = physics.world.bodies.get_mut(blade) {
            b.set_next_kinematic_position(Pose3::from_parts(target, Quat::IDENTITY));
        }
        physics.step();
        splits.push(physics.last_split);
        let b = &physics.world.bodies[blade];
        assert!(
            (b.translation() - target).length() < 1e-6,
            "step {step}: the blade is at {:?}",
            b.translation()
        );
        if step > 0 {
            assert!((b.linvel().x - 0.12).abs() < 1e-3, "step {step}: the blade moves at {:?}", b.linvel());
        }
        let c = &physics.world.colliders[handle.collider];
        deepest = deepest.max(-c.compute_aabb().mins.z);
    }
    let splitting = mandoline::engine::physics::probe::with(|t| t.split_at) != Some(0.0);
    assert_eq!(splits[0] > 1, splitting, "{splits:?}");
    assert_eq!(*splits.last().expect("steps"), 1, "{splits:?}");
    deepest
}
