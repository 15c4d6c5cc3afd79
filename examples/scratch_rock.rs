use glam::{DVec3, Quat, Vec3};
use mandoline::core::mesh::{Mesh, Shape, Tessellation};
use mandoline::core::scene::PhysicsSpec;
use mandoline::engine::fragment::{Fragment, FragmentId, Lineage, Pose, Velocity};
use mandoline::engine::physics::{Physics, Resistance};
use mandoline::rapier::prelude::*;
use std::sync::Arc;
fn main() {
    let mu: f32 = std::env::args().nth(1).and_then(|s| s.parse().ok()).unwrap_or(0.1);
    let full = Shape::Cylinder { length: 0.04, radius: 0.016 }.mesh_with(Tessellation::default()).unwrap();
    let mut points: Vec<DVec3> = full.positions.iter().copied().filter(|p| p.z <= 1e-9).collect();
    points.iter_mut().for_each(|p| p.z += 0.008);
    let mesh = Mesh { positions: points, triangles: vec![], tags: vec![] };
    let spec = PhysicsSpec { dt: 1.0 / 120.0, sleep_time: 0.15, ..PhysicsSpec::default() };
    let mut physics = Physics::new(spec);
    physics.world.insert(
        RigidBodyBuilder::fixed().translation(Vec3::new(0.0, 0.0, -0.05)),
        ColliderBuilder::cuboid(2.0, 2.0, 0.05).friction(0.6),
    );
    let tip = Quat::from_rotation_x(0.4);
    let centre = Vec3::new(0.0, 0.0, 0.016 + 1e-4) - tip * Vec3::new(0.0, 0.0, 0.008);
    let f = Fragment {
        id: FragmentId(1),
        mesh: Arc::new(mesh),
        volume: 0.0,
        lineage: Lineage { parent: None, cut: None, ingredient: 0 },
    };
    let body = physics
        .add_fragment(
            &f,
            &Pose { translation: centre, rotation: tip },
            &Velocity::default(),
            Resistance { rolling: mu, spinning: mu },
        )
        .unwrap()
        .body;
    let m = physics.world.bodies[body].mass();
    for k in 0..240 {
        physics.step();
        let b = &physics.world.bodies[body];
        let up = b.rotation() * Vec3::Z;
        let mut n = 0.0;
        let mut pts = 0;
        for pair in physics.world.narrow_phase.contact_pairs() {
            for man in pair.solver_manifolds() {
                for p in &man.points {
                    n += p.data.impulse;
                    pts += 1;
                }
            }
        }
        if k % 6 == 0 {
            println!(
                "k {k} tilt {:.3} N/(mg dt) {:.2} pts {pts} com {:?} v {:?} w {:?} pass {:?}",
                up.y.atan2(up.z),
                n / (m * 9.81 / 120.0),
                b.center_of_mass(),
                b.linvel(),
                b.angvel(),
                physics.last_rolling
            );
        }
    }
}
