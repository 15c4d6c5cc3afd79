//! The two renderers agree on the shipped scenes, depth equals the geometry,
//! cut faces show their flesh colour, and captures flow through the schedule
//! into files. With CI=true a missing GPU adapter is a failure, not a skip.

mod common;

use bevy_ecs::prelude::*;
use glam::Vec3;
use mandoline::core::scene::Scene;
use mandoline::engine::capture::FrameCaptured;
use mandoline::engine::render::{
    CameraModel, Frame, GpuRenderer, Lighting, RayCaster, RenderScene, Renderer,
};
use mandoline::engine::run::SceneRun;

/// The GPU renderer, or `None` (with a notice) where no adapter exists;
/// under CI=true a missing adapter fails the test.
fn gpu() -> Option<GpuRenderer> {
    match GpuRenderer::new(Lighting::default()) {
        Ok(r) => Some(r),
        Err(e) if std::env::var("CI").as_deref() == Ok("true") => {
            panic!("CI=true, so the GPU path must run: {e}")
        }
        Err(e) => {
            eprintln!("NOTE: GPU comparison skipped on this machine: {e}");
            None
        }
    }
}

/// The world of a scene after its script, as a render scene, with its camera.
fn world_after_script(name: &str) -> (RenderScene, CameraModel, Scene) {
    let scene = common::scene(name);
    let dir = tempfile::tempdir().expect("tmp");
    let mut sim =
        SceneRun::with_renderer(scene.clone(), dir.path(), mandoline::engine::render::RendererChoice::Cpu)
            .expect("renderer");
    sim.run(|_, _| {}).expect("runs");
    let (soup, camera) = sim.render_scene();
    (soup, camera, scene)
}

struct Agreement {
    both: usize,
    depth_within_1mm: usize,
    coverage_mismatch: usize,
    rgb_mad: f64,
}

fn compare(a: &Frame, b: &Frame) -> Agreement {
    let n = a.depth.len();
    let (mut both, mut close, mut mismatch) = (0, 0, 0);
    for k in 0..n {
        let (da, db) = (a.depth[k], b.depth[k]);
        match (da > 0.0, db > 0.0) {
            (true, true) => {
                both += 1;
                if (da - db).abs() < 1e-3 {
                    close += 1;
                }
            }
            (false, false) => {}
            _ => mismatch += 1,
        }
    }
    let mad = a.rgb.iter().zip(&b.rgb).map(|(x, y)| (*x as f64 - *y as f64).abs()).sum::<f64>()
        / a.rgb.len() as f64;
    Agreement { both, depth_within_1mm: close, coverage_mismatch: mismatch, rgb_mad: mad }
}

#[test]
fn gpu_and_ray_caster_agree_on_the_shipped_scenes() {
    let Some(mut gpu) = gpu() else { return };
    let mut cpu = RayCaster::new(Lighting::default());
    for name in ["cucumber", "carrot_and_potato", "block_and_cylinder"] {
        let (soup, camera, _) = world_after_script(name);
        for (h, w) in [(128, 256), (64, 128)] {
            let cam = camera.with_resolution(h, w);
            let (a, b) = (cpu.render(&cam, &soup).expect("cpu"), gpu.render(&cam, &soup).expect("gpu"));
            let r = compare(&a, &b);
            let pixels = (h * w) as f64;
            assert!(r.both as f64 > 0.5 * pixels, "{name} {h}x{w}: only {} pixels seen by both", r.both);
            assert!(
                r.depth_within_1mm as f64 >= 0.999 * r.both as f64,
                "{name} {h}x{w}: {} of {} within 1 mm",
                r.depth_within_1mm,
                r.both
            );
            assert!(
                (r.coverage_mismatch as f64) < 0.005 * pixels,
                "{name} {h}x{w}: {} coverage mismatches",
                r.coverage_mismatch
            );
            // Stated bound: RGB differs by under one 8-bit level on average.
            assert!(r.rgb_mad < 1.0, "{name} {h}x{w}: RGB mean absolute difference {}", r.rgb_mad);
        }
    }
}

/// The z-depth at the pixel containing the board centre equals the distance
/// along the optical axis to the board plane through that pixel's centre.
fn check_board_centre(renderer: &mut dyn Renderer, soup: &RenderScene, camera: &CameraModel, board_top: f32) {
    let centre = Vec3::new(0.0, 0.0, board_top);
    let (i, j, z) = camera.project(centre).expect("the board centre is in view");
    let (i, j) = (i.floor() as u32, j.floor() as u32);
    let ray = camera.pixel_ray(i, j);
    let expected = (board_top - camera.eye.z) / ray.z;
    let frame = renderer.render(camera, soup).expect("render");
    let got = frame.depth_at(i, j);
    assert!(
        (got - expected).abs() < 1e-4,
        "{}: depth {got} at ({i}, {j}), geometry says {expected}",
        renderer.describe()
    );
    assert!((z - expected).abs() < 0.01, "projection z {z} vs pixel-centre depth {expected}");
}

#[test]
fn depth_at_the_board_centre_equals_the_geometry() {
    let (soup, camera, scene) = world_after_script("block_and_cylinder");
    let top = scene.file.world.kitchen.board_origin().z as f32;
    check_board_centre(&mut RayCaster::new(Lighting::default()), &soup, &camera, top);
    if let Some(mut g) = gpu() {
        check_board_centre(&mut g, &soup, &camera, top);
    }
}

#[test]
fn cut_faces_show_the_flesh_colour() {
    // A red block with blue flesh, cut and pushed apart: blue pixels appear.
    let ingredient = "(shape: Cuboid(size: (0.08, 0.05, 0.05)), skin: (0.8, 0.1, 0.1), flesh: (0.1, 0.2, 0.9), pose: (x: 0.0, y: 0.0, yaw: 0.6)),";
    let text = common::scene_text(
        ingredient,
        "Settle(0.3), Capture(\"before\"), Cut((x: 0.0, y: 0.02, z: 0.05, roll: 0.4, b: 0.02)), Settle(1.0), Capture(\"after\"),",
    );
    let scene = Scene::parse(&text, "t.ron").expect("valid");
    let dir = tempfile::tempdir().expect("tmp");
    let mut sim = SceneRun::with_renderer(scene, dir.path(), mandoline::engine::render::RendererChoice::Cpu)
        .expect("renderer");
    sim.run(|_, _| {}).expect("runs");
    let log = sim.app().world().resource::<mandoline::engine::capture::CaptureLog>();
    let blue = |f: &Frame| f.rgb.chunks(3).filter(|p| p[2] > 120 && p[0] < 90 && p[1] < 130).count();
    let (before, after) = (&log.frames[0].1, &log.frames[1].1);
    assert_eq!(blue(before), 0, "no flesh shows before the cut");
    assert!(blue(after) > 20, "the cut face shows: {} blue pixels", blue(after));
}

#[derive(Resource, Default)]
struct Seen(Vec<(String, Option<usize>, f64, u32, u32)>);

fn record(mut frames: MessageReader<FrameCaptured>, mut seen: ResMut<Seen>) {
    seen.0.extend(frames.read().map(|f| (f.name.clone(), f.step, f.time, f.frame.height, f.frame.width)));
}

#[test]
fn captures_flow_through_the_schedule_into_files() {
    let text = common::scene_text(common::CUCUMBER, "Capture(\"a\"), Settle(0.2), Capture(\"b\"),")
        .replace("name: \"t\",", "name: \"t\",\n    camera: (resolution: (height: 64, width: 128)),");
    let scene = Scene::parse(&text, "t.ron").expect("valid");
    let dir = tempfile::tempdir().expect("tmp");
    let mut sim = SceneRun::with_renderer(scene, dir.path(), mandoline::engine::render::RendererChoice::Cpu)
        .expect("renderer");
    sim.app()
        .init_resource::<Seen>()
        .add_systems(bevy_app::Update, record.after(mandoline::engine::plugin::MandolineSystems::Capture));
    let report = sim.run(|_, _| {}).expect("runs");
    let seen = &sim.app().world().resource::<Seen>().0;
    assert_eq!(seen.len(), 2);
    assert_eq!((seen[0].0.as_str(), seen[0].1, seen[0].3, seen[0].4), ("a", Some(0), 64, 128));
    assert_eq!((seen[1].0.as_str(), seen[1].1), ("b", Some(2)));
    assert!(seen[1].2 > seen[0].2, "simulation time advances between captures");
    for f in [
        "a.png",
        "a_depth.png",
        "a_preview.png",
        "a.json",
        "b.png",
        "b_depth.png",
        "b_preview.png",
        "b.json",
        "contact_sheet.png",
    ] {
        assert!(dir.path().join(f).exists(), "{f} missing; wrote {:?}", report.captures);
    }
    let depth = image::open(dir.path().join("a_depth.png")).expect("decode").into_luma16();
    assert_eq!((depth.width(), depth.height()), (128, 64));
    let centre = depth.get_pixel(64, 40)[0];
    assert!((900..2500).contains(&centre), "depth of the table region in mm: {centre}");
    let record: serde_json::Value =
        serde_json::from_slice(&std::fs::read(dir.path().join("b.json")).expect("read")).expect("json");
    assert_eq!(record["step"], 2);
    assert_eq!(record["camera"]["width"], 128);
    assert!((record["camera"]["fov_x"].as_f64().expect("fov") - 0.45).abs() < 1e-6);
    let rgb = image::open(dir.path().join("a.png")).expect("decode").into_rgb8();
    assert_eq!((rgb.width(), rgb.height()), (128, 64));
    let sheet = image::open(dir.path().join("contact_sheet.png")).expect("decode");
    assert!(sheet.width() >= 2 * 2 * 128, "two previews, each RGB beside depth");
}
