//! Engine benches: the plane split of a 2,000-triangle ingredient, one
//! physics step (through the App) with 1 and 32 fragments, and one whole cut
//! episode (knife in, cut, slide, lift, settle until every body sleeps).

use criterion::{BatchSize, Criterion, criterion_group, criterion_main};
use glam::DVec3;
use mandoline::core::manipulation::Manipulation;
use mandoline::core::mesh::{Plane, Shape, SplitOptions, Tessellation, split, split_into_pieces};
use mandoline::core::scene::Scene;
use mandoline::engine::knife::{KnifeMotion, RequestCut};
use mandoline::engine::physics::Physics;
use mandoline::engine::run::SceneRun;
use std::hint::black_box;

fn split_bench(c: &mut Criterion) {
    let mesh = Shape::Cucumber { length: 0.2, radius: 0.02 }
        .mesh_with(Tessellation { segments: 40, rings: 25 })
        .expect("mesh");
    assert_eq!(mesh.triangle_count(), 2000);
    let plane = Plane::from_point_normal(DVec3::new(0.013, 0.002, 0.0), DVec3::new(1.0, 0.2, 0.35));
    let mut g = c.benchmark_group("split");
    g.bench_function("cucumber_2000_triangles", |b| {
        b.iter(|| split(black_box(&mesh), &plane, &SplitOptions::default()))
    });
    g.bench_function("cucumber_2000_triangles_pieces_checked", |b| {
        b.iter(|| split_into_pieces(black_box(&mesh), &plane, &SplitOptions::default()))
    });
    g.finish();
}

/// A scene with `n` small blocks in a grid on the board.
fn blocks(n: usize) -> Scene {
    let mut ingredients = String::new();
    for i in 0..n {
        let (col, row) = (i % 8, i / 8);
        let x = -0.16 + 0.045 * col as f64;
        let y = -0.09 + 0.05 * row as f64;
        ingredients.push_str(&format!(
            "(shape: Cuboid(size: (0.03, 0.025, 0.02)), skin: (0.7, 0.3, 0.2), flesh: (0.9, 0.8, 0.7), pose: (x: {x}, y: {y}, yaw: 0.3)),\n"
        ));
    }
    let text = format!("Scene(name: \"bench\", ingredients: [{ingredients}], script: [Settle(0.05)])");
    Scene::parse(&text, "bench.ron").expect("bench scene")
}

fn step_bench(c: &mut Criterion) {
    let mut g = c.benchmark_group("physics_step");
    for n in [1usize, 32] {
        let dir = tempfile::tempdir().expect("tmp");
        let mut sim = SceneRun::new(blocks(n), dir.path());
        sim.run(|_, _| {}).expect("runs");
        // Bodies resting in contact, kept awake: the cost of a settling step.
        g.bench_function(format!("{n}_fragments_awake"), |b| {
            b.iter(|| {
                sim.app().world_mut().resource_mut::<Physics>().world.wake_up_all(true);
                sim.step();
            })
        });
    }
    g.finish();
}

fn cucumber_on_board() -> SceneRun {
    let text = r#"Scene(name: "episode", ingredients: [
        (shape: Cucumber(length: 0.2, radius: 0.02), skin: (0.2, 0.4, 0.1), flesh: (0.8, 0.9, 0.6)),
    ], script: [Settle(2.0)])"#;
    let scene = Scene::parse(text, "episode.ron").expect("scene");
    let mut sim = SceneRun::new(scene, std::env::temp_dir());
    sim.run(|_, _| {}).expect("settles");
    sim
}

fn episode_bench(c: &mut Criterion) {
    let mut g = c.benchmark_group("cut_episode");
    g.sample_size(30);
    g.bench_function("single_cut_settle_until_asleep", |b| {
        b.iter_batched(
            cucumber_on_board,
            |mut sim| {
                let m = Manipulation { x: 0.03, z: 0.04, b: 0.012, ..Default::default() };
                sim.app().world_mut().write_message(RequestCut { manipulation: m, cut: 0 });
                let mut steps = 0;
                loop {
                    sim.step();
                    steps += 1;
                    let w = sim.app().world();
                    if (w.resource::<KnifeMotion>().is_idle() && w.resource::<Physics>().all_asleep())
                        || steps > 2400
                    {
                        break;
                    }
                }
                black_box(steps)
            },
            BatchSize::LargeInput,
        )
    });
    g.finish();
}

criterion_group!(benches, split_bench, step_bench, episode_bench);
criterion_main!(benches);
