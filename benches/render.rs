//! Render benches: one RGB-D frame of the cut cucumber scene (2,578
//! triangles with the kitchen; the count is printed), readback included, vertex data re-uploaded
//! every frame, at 128x256 and 64x128, for the wgpu renderer (where an
//! adapter exists) and the CPU ray caster (on rayon's threads).

use criterion::{Criterion, Throughput, criterion_group, criterion_main};
use mandoline::core::scene::Scene;
use mandoline::engine::render::{
    CameraModel, GpuRenderer, Lighting, RayCaster, RenderScene, Renderer, RendererChoice,
};
use mandoline::engine::run::SceneRun;

fn cut_cucumber() -> (RenderScene, CameraModel) {
    let path = concat!(env!("CARGO_MANIFEST_DIR"), "/scenes/cucumber.ron");
    let scene = Scene::load(path).expect("scene");
    let dir = tempfile::tempdir().expect("tmp");
    let mut sim = SceneRun::with_renderer(scene, dir.path(), RendererChoice::Cpu).expect("renderer");
    sim.run(|_, _| {}).expect("runs");
    sim.render_scene()
}

fn render_bench(c: &mut Criterion) {
    let (soup, camera) = cut_cucumber();
    let mut renderers: Vec<(&str, Box<dyn Renderer>)> =
        vec![("cpu_raycast", Box::new(RayCaster::new(Lighting::default())))];
    match GpuRenderer::new(Lighting::default()) {
        Ok(g) => {
            eprintln!("gpu: {}", g.describe());
            renderers.push(("gpu_wgpu", Box::new(g)));
        }
        Err(e) => eprintln!("gpu bench skipped: {e}"),
    }
    let mut g = c.benchmark_group("render_frame");
    g.throughput(Throughput::Elements(1));
    eprintln!("{} triangles, {} threads", soup.len(), rayon::current_num_threads());
    for (name, r) in renderers.iter_mut() {
        for (h, w) in [(128u32, 256u32), (64, 128)] {
            let cam = camera.with_resolution(h, w);
            g.bench_function(format!("{name}/{h}x{w}"), |b| {
                b.iter(|| r.render(&cam, &soup).expect("render"))
            });
        }
    }
    g.finish();
}

criterion_group!(benches, render_bench);
criterion_main!(benches);
