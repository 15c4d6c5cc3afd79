//! A host bevy app that cuts a cucumber at random and learns as it goes:
//! `LearnerPlugin` records each cut between two captures and trains on the
//! pairs on its own thread, while the physics steps on.
//!
//! ```sh
//! cargo run --release --example online_learning            # 16 cuts
//! cargo run --release --example online_learning -- 4       # CI's size
//! ```
//!
//! It prints each training step's loss, then the steps per second of the
//! simulation and of the learner.

use bevy_app::{App, Update};
use bevy_ecs::prelude::*;
use mandoline::core::manipulation::Manipulation;
use mandoline::core::scene::Scene;
use mandoline::engine::capture::RequestCapture;
use mandoline::engine::knife::RequestCut;
use mandoline::engine::plugin::MandolinePlugins;
use mandoline::learn::model::NetworkConfig;
use mandoline::learn::plugin::{LearnerPlugin, LearnerSettings, LearnerStatus, LearnerStepped, ReplayBuffer};
use mandoline::learn::train::{Learner, NetworkSpec, TrainConfig};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

const SCENE: &str = r#"Scene(
    name: "online",
    seed: 3,
    camera: (resolution: (height: 32, width: 64)),
    ingredients: [(shape: Cucumber(length: 0.22, radius: 0.02), skin: (0.16, 0.36, 0.10),
        flesh: (0.80, 0.88, 0.62), pose: (x: 0.0, y: 0.0, yaw: 0.0))],
    script: [Settle(0.3)],
)"#;

const TRAIN: &str = r#"Train(
    name: "online",
    data: "none",
    out: "none",
    seed: 1,
    model: (height: 32, width: 64, channels: [8, 16, 16, 32], strides: [1, 2, 2, 2], manipulation_layers: 2),
    batch_size: 4,
    learning_rate: 0.001,
    max_steps: 100000,
)"#;

/// Updates between one cut and the next capture: the stroke and a settle.
const PERIOD: u64 = 360;

/// The host's cutting: a capture, then a random cut, every [`PERIOD`] updates.
#[derive(Resource)]
struct Cutter {
    rng: ChaCha8Rng,
    update: u64,
    cuts: u32,
    max_cuts: u32,
}

fn cut_at_random(
    mut c: ResMut<Cutter>,
    mut captures: MessageWriter<RequestCapture>,
    mut cuts: MessageWriter<RequestCut>,
) {
    c.update += 1;
    // Settle first (the scene's script), then one capture and cut a period.
    if c.update < 100 || !(c.update - 100).is_multiple_of(PERIOD) {
        return;
    }
    captures.write(RequestCapture { name: format!("state{}", c.cuts), step: None });
    if c.cuts >= c.max_cuts {
        return;
    }
    let manipulation = Manipulation {
        x: c.rng.random_range(-0.09..0.09),
        z: 0.04,
        yaw: c.rng.random_range(-0.5..0.5),
        b: if c.rng.random_bool(0.5) { 0.012 } else { -0.012 },
        ..Default::default()
    };
    let cut = c.cuts;
    c.cuts += 1;
    cuts.write(RequestCut { manipulation, cut });
}

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let max_cuts: u32 = std::env::args().nth(1).map(|a| a.parse()).transpose()?.unwrap_or(16);
    let scene = Scene::parse(SCENE, "online.ron")?;
    let cfg = TrainConfig::parse(TRAIN, "online.ron")?;
    let NetworkSpec::Paper(m) = cfg.network_spec() else {
        return Err("the example trains the paper's network".into());
    };
    let net = NetworkConfig::Paper(m.to_config());
    let learner = Learner::new(&cfg, &net, &cfg.device.device()?.autodiff())?;
    // Twenty steps a cut: the learner keeps going once the cutting is done.
    let train_steps = 20 * u64::from(max_cuts);
    let settings =
        LearnerSettings { capacity: 256, min_samples: 2, max_steps: Some(train_steps), ..Default::default() };

    let mut app = App::new();
    app.add_plugins(MandolinePlugins::new(scene))
        .add_plugins(LearnerPlugin::new(learner, settings))
        .insert_resource(Cutter { rng: ChaCha8Rng::seed_from_u64(7), update: 0, cuts: 0, max_cuts })
        .add_systems(Update, cut_at_random);
    app.finish();
    app.cleanup();

    let t0 = std::time::Instant::now();
    let cutting = 100 + PERIOD * (u64::from(max_cuts) + 1) + 2;
    let mut stepped = Vec::new();
    let mut reader = bevy_ecs::message::MessageCursor::<LearnerStepped>::default();
    let mut updates = 0u64;
    let mut sim_seconds = 0.0;
    while updates < cutting || app.world().resource::<LearnerStatus>().steps < train_steps {
        app.update();
        updates += 1;
        if updates == cutting {
            sim_seconds = t0.elapsed().as_secs_f64();
        }
        if updates > cutting {
            // Only the learner is working now: wait for it.
            std::thread::sleep(std::time::Duration::from_millis(5));
        }
        if app.world().resource::<LearnerStatus>().failed.is_some() {
            break;
        }
        let messages = app.world().resource::<bevy_ecs::message::Messages<LearnerStepped>>();
        for s in reader.read(messages) {
            println!(
                "step {:4}  loss {:.5}  ({} pairs, {:.2} s)",
                s.step, s.loss.total, s.samples, s.seconds
            );
            stepped.push(*s);
        }
    }
    let seconds = t0.elapsed().as_secs_f64();
    let status = app.world().resource::<LearnerStatus>().clone();
    let pairs = app.world().resource::<ReplayBuffer>().len();
    println!(
        "simulation: {cutting} physics steps in {sim_seconds:.1} s ({:.0} steps/s), {pairs} pairs from {max_cuts} cuts",
        cutting as f64 / sim_seconds.max(1e-9)
    );
    let learner_seconds: f64 = stepped.iter().map(|s| s.seconds).sum();
    println!(
        "learner: {} training steps in {seconds:.1} s of wall time ({:.1} steps/s while busy, {learner_seconds:.1} s)",
        status.steps,
        status.steps as f64 / learner_seconds.max(1e-9)
    );
    if let Some(e) = status.failed {
        return Err(e.into());
    }
    if let (Some(first), Some(last)) = (stepped.first(), stepped.last()) {
        println!("loss: first {:.5}, last {:.5}", first.loss.total, last.loss.total);
    }
    Ok(())
}
