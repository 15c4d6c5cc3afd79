//! Sequential cuts of already-cut pieces at random blade orientations, in
//! one running world: each cut aims at the largest piece on the board, and
//! is either made (closed pieces, volume kept, pieces on the board) or
//! rejected before simulation with a reason.

mod common;

use bevy_ecs::prelude::*;
use mandoline::core::manipulation::Manipulation;
use mandoline::core::scene::Scene;
use mandoline::engine::cut::CutStats;
use mandoline::engine::fragment::{Fragment, Pose};
use mandoline::engine::knife::{CutRejected, KnifeMotion, RequestCut};
use mandoline::engine::physics::{Physics, PhysicsHealth};
use mandoline::engine::run::SceneRun;

#[derive(Resource, Default)]
struct Rejections(Vec<String>);

fn record_rejections(mut r: MessageReader<CutRejected>, mut log: ResMut<Rejections>) {
    log.0.extend(r.read().map(|c| c.reason.to_string()));
}

/// A tiny seeded generator (keeps the test's randomness explicit).
struct Lcg(u64);
impl Lcg {
    fn range(&mut self, lo: f64, hi: f64) -> f64 {
        self.0 = self.0.wrapping_mul(6364136223846793005).wrapping_add(1442695040888963407);
        lo + (hi - lo) * (((self.0 >> 11) as f64) / ((1u64 << 53) as f64))
    }
}

fn total_volume(sim: &mut SceneRun) -> f64 {
    let world = sim.app().world_mut();
    world.query::<&Fragment>().iter(world).map(|f| f.volume).sum()
}

#[test]
fn sequential_cuts_at_random_orientations() {
    let mut rng = Lcg(42);
    let mut requested = 0u32;
    let mut made = 0u32;
    for (trial, shape) in [
        "Potato(size: (0.09, 0.07, 0.05))",
        "Cuboid(size: (0.08, 0.06, 0.04))",
        "Cylinder(length: 0.1, radius: 0.025)",
    ]
    .iter()
    .enumerate()
    {
        let ingredient = format!("(shape: {shape}, skin: (0.6, 0.4, 0.2), flesh: (0.9, 0.9, 0.7)),");
        let scene =
            Scene::parse(&common::scene_text(&ingredient, "Settle(0.3),"), "trial.ron").expect("valid");
        let origin = scene.file.world.kitchen.board_origin();
        let dir = tempfile::tempdir().expect("tmp");
        let mut sim = SceneRun::new(scene, dir.path());
        sim.app().init_resource::<Rejections>().add_systems(
            bevy_app::Update,
            record_rejections.after(mandoline::engine::plugin::MandolineSystems::Knife),
        );
        sim.run(|_, _| {}).expect("settles");
        let start = total_volume(&mut sim);
        let mut seen_rejections = 0;
        for k in 0..4 {
            // Aim at the largest piece: contact 0.035 m tipwards of its centroid.
            let world = sim.app().world_mut();
            let (centre, top) = world
                .query::<(&Fragment, &Pose)>()
                .iter(world)
                .max_by(|a, b| a.0.volume.total_cmp(&b.0.volume))
                .map(|(f, p)| {
                    let top =
                        f.mesh.positions.iter().map(|q| p.transform_point(*q).z).fold(f64::MIN, f64::max);
                    (p.translation.as_dvec3() - origin, top - origin.z)
                })
                .expect("a fragment");
            let yaw = rng.range(-1.5, 1.5);
            let along = (-yaw.sin(), yaw.cos());
            let m = Manipulation {
                x: centre.x + 0.035 * along.0 + rng.range(-0.005, 0.005),
                y: centre.y + 0.035 * along.1 + rng.range(-0.005, 0.005),
                z: top,
                roll: rng.range(-0.5, 0.5),
                pitch: rng.range(-0.015, 0.015),
                yaw,
                a: rng.range(-0.01, 0.01),
                b: rng.range(-0.012, 0.012),
            };
            let before = sim.app().world().resource::<CutStats>().splits;
            sim.app().world_mut().write_message(RequestCut { manipulation: m, cut: requested });
            requested += 1;
            // Stroke, then settle (at most 2 s).
            for _ in 0..2000 {
                sim.step();
                let world = sim.app().world();
                if world.resource::<KnifeMotion>().is_idle() && world.resource::<Physics>().all_asleep() {
                    break;
                }
            }
            let world = sim.app().world_mut();
            let after = world.resource::<CutStats>().splits;
            let rejections = world.resource::<Rejections>().0.len();
            // Either the cut was made, or it was rejected with a reason (the
            // plane may cross a neighbouring piece beyond the blade's reach).
            assert!(
                after > before || rejections > seen_rejections,
                "trial {trial} cut {k}: {m:?} neither cut nor rejected"
            );
            if after > before {
                made += 1;
            }
            seen_rejections = rejections;
            for f in world.query::<&Fragment>().iter(world) {
                f.mesh
                    .check_closed()
                    .unwrap_or_else(|e| panic!("trial {trial} cut {k}, fragment {}: {e}", f.id));
            }
            let health = world.resource::<PhysicsHealth>();
            assert!(health.is_ok(), "trial {trial} cut {k} ({m:?}): {health:?}");
        }
        let end = total_volume(&mut sim);
        assert!(((end - start) / start).abs() < 1e-9, "trial {trial}: volume {start} -> {end}");
        let world = sim.app().world();
        for r in &world.resource::<Rejections>().0 {
            eprintln!("trial {trial}: rejected: {r}");
            assert!(
                r.starts_with("the blade") || r.starts_with("the cut misses"),
                "unexpected rejection: {r}"
            );
        }
    }
    assert!(made * 2 >= requested, "only {made} of {requested} aimed cuts were made");
}
