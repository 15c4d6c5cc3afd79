//! A host bevy app that plans with the default model: it loads a scene (a
//! cucumber cut once, as in `scenes/plan_cucumber.ron`, seen through the
//! model's close camera) and
//! `assets/models/default`, asks `PlannerPlugin` for the state a goal cut
//! would leave, and prints the plan, the executed outcome and the timing.
//! The plan is made on the planner's own thread while the physics steps on.
//!
//! ```sh
//! cargo run --release --example embed_planner                 # cem, 4 x 120 candidates
//! cargo run --release --example embed_planner -- sim-cem 240  # the simulator in the loop
//! cargo run --release --example embed_planner -- cem 16       # CI's size
//! ```
//!
//! The arguments: the planner (`cem`, `backprop`, `sim-cem`) and the
//! candidates of each CEM population (or backprop's restarts).

use bevy_app::App;
use mandoline::core::manipulation::Manipulation;
use mandoline::core::planner_kind::PlannerKind;
use mandoline::core::scene::{Scene, Step};
use mandoline::engine::dataset::GenerateConfig;
use mandoline::engine::plugin::MandolinePlugins;
use mandoline::engine::script::ScriptRunner;
use mandoline::plan::plugin::{
    PlanExecuted, PlanFailed, PlanGoal, PlanRequest, PlannerModel, PlannerPlugin, PlannerSettings,
};
use mandoline::plan::solve::PlanOptions;
use std::path::Path;

/// The goal: the slice `scenes/plan_cucumber.ron` asks for.
const GOAL: Manipulation =
    Manipulation { x: 0.04, y: 0.012, z: 0.04, roll: 0.0, pitch: 0.0, yaw: 0.3, a: 0.0, b: 0.012 };

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let mut args = std::env::args().skip(1);
    let planner: PlannerKind = args.next().as_deref().unwrap_or("cem").parse()?;
    let candidates: usize = args.next().map(|a| a.parse()).transpose()?.unwrap_or(120);
    let root = Path::new(env!("CARGO_MANIFEST_DIR"));
    // The scene up to its PlanCut: the planner plugin plans instead.
    let mut scene = Scene::load(root.join("scenes/plan_cucumber.ron"))?;
    scene.file.script.retain(|s| !matches!(s, Step::PlanCut(_) | Step::Capture(_)));
    scene.file.script.truncate(3);
    // The default model was trained through the close camera of
    // `configs/generate/cuts_64x128_close.ron`, and a model plans only in
    // the camera it was trained with: the host's world uses that camera.
    let (close, _) = GenerateConfig::load(root.join("configs/generate/cuts_64x128_close.ron"))?;
    scene.file.world.camera = close.world.camera;
    let device = burn::prelude::Device::flex();
    let t = std::time::Instant::now();
    let (network, config, _) =
        mandoline::learn::train::load_model(&root.join("assets/models/default"), &device.clone().autodiff())?;
    println!("model: assets/models/default loaded in {:.2} s", t.elapsed().as_secs_f64());

    let mut options = PlanOptions { planner, ..Default::default() };
    options.cem.population = candidates;
    options.sim_cem.population = candidates / 4;
    options.sim_cem.first_population = Some(candidates);
    options.irprop.restarts = candidates;
    // A small population keeps at most half of it as elites.
    options.cem.elites = options.cem.elites.min(candidates / 2).max(1);
    options.sim_cem.elites = options.sim_cem.elites.min(candidates / 8).max(1);
    let settings = PlannerSettings {
        options,
        model: PlannerModel::Fixed(Box::new((network, config))),
        device,
        ..Default::default()
    };
    let mut app = App::new();
    app.add_plugins(MandolinePlugins::new(scene)).add_plugins(PlannerPlugin::new(settings));
    app.finish();
    app.cleanup();
    // The host's own script first (settle, the first cut, settle), then the request.
    let t0 = std::time::Instant::now();
    let mut script_updates = 0u64;
    while !app.world().get_resource::<ScriptRunner>().is_some_and(ScriptRunner::is_done) {
        app.update();
        script_updates += 1;
    }
    println!(
        "simulation: the scene's script in {script_updates} updates, {:.2} s",
        t0.elapsed().as_secs_f64()
    );
    app.world_mut().write_message(PlanRequest { id: 1, goal: PlanGoal::Cut(GOAL) });

    let t0 = std::time::Instant::now();
    let mut done = bevy_ecs::message::MessageCursor::<PlanExecuted>::default();
    let mut failed = bevy_ecs::message::MessageCursor::<PlanFailed>::default();
    loop {
        app.update();
        let w = app.world();
        if let Some(f) = failed.read(w.resource()).next() {
            return Err(format!("plan {} failed: {}", f.id, f.reason).into());
        }
        if let Some(e) = done.read(w.resource()).next() {
            let wall = t0.elapsed().as_secs_f64();
            println!("planner: {} ({} loss evaluations)", e.planner.name(), e.evaluations);
            println!("goal cut: {}", show(&GOAL));
            println!("plan:     {}", show(&e.plan));
            println!("plane offset from the goal's: {:.1} mm", e.plan.plane_error(&GOAL).0 * 1000.0);
            println!(
                "executed: MSE to the goal {:.5} (the start's {:.5}), success {}",
                e.loss,
                e.initial_loss,
                e.success.map_or("not judged".into(), |s| s.to_string())
            );
            println!(
                "timing: planned in {:.2} s on the planner's thread; {} updates ({:.2} s) from the request to the report",
                e.seconds, e.updates, wall
            );
            break;
        }
        if t0.elapsed().as_secs() > 600 {
            return Err("no answer in 10 minutes".into());
        }
        // The host's frame pacing: the planner works on its own thread meanwhile.
        std::thread::sleep(std::time::Duration::from_millis(1));
    }
    Ok(())
}

/// A cut's parameters, metres and radians.
fn show(m: &Manipulation) -> String {
    format!(
        "x {:+.3} y {:+.3} z {:.3} roll {:+.2} pitch {:+.2} yaw {:+.2} a {:+.3} b {:+.3}",
        m.x, m.y, m.z, m.roll, m.pitch, m.yaw, m.a, m.b
    )
}
