//! The learner in the schedule: `LearnerPlugin` records a scene's cuts as
//! pairs, trains on them off the physics step, and its steps are the
//! offline learner's: the same batches give the same weights.

use burn::module::{Module, ModuleVisitor, Param};
use burn::prelude::*;
use mandoline::core::scene::Scene;
use mandoline::engine::plugin::MandolinePlugins;
use mandoline::learn::model::{Network, NetworkConfig};
use mandoline::learn::plugin::{LearnerPlugin, LearnerSettings, LearnerStatus, ReplayBuffer, take_learner};
use mandoline::learn::train::{Learner, NetworkSpec, StepBatch, TrainConfig};

/// A cucumber cut four times at 16x32, a capture before and after each cut.
const SCENE: &str = r#"Scene(
    name: "online",
    seed: 5,
    camera: (resolution: (height: 16, width: 32)),
    ingredients: [(shape: Cucumber(length: 0.22, radius: 0.02), skin: (0.16, 0.36, 0.10),
        flesh: (0.80, 0.88, 0.62), pose: (x: 0.0, y: 0.0, yaw: 0.0))],
    script: [
        Settle(0.3),
        Capture("c0"),
        Cut((x: -0.07, y: 0.0, z: 0.04, b: -0.012)),
        Settle(0.5),
        Capture("c1"),
        Cut((x: -0.03, y: 0.0, z: 0.04, b: -0.012)),
        Settle(0.5),
        Capture("c2"),
        Capture("c2_again"),
        Cut((x: 0.01, y: 0.0, z: 0.04, b: -0.012)),
        Settle(0.5),
        Capture("c3"),
        Cut((x: 0.05, y: 0.0, z: 0.04, yaw: 0.3, b: 0.012)),
        Settle(0.5),
        Capture("c4"),
    ],
)"#;

const TRAIN: &str = r#"Train(
    name: "online",
    data: "unused",
    out: "unused",
    seed: 9,
    model: (height: 16, width: 32, channels: [8, 8, 16, 16], strides: [1, 2, 2, 2], manipulation_layers: 2),
    batch_size: 3,
    learning_rate: 0.001,
    max_steps: 100,
)"#;

fn learner() -> (Learner, TrainConfig, NetworkConfig) {
    let cfg = TrainConfig::parse(TRAIN, "online.ron").unwrap_or_else(|e| panic!("{e}"));
    let NetworkSpec::Paper(m) = cfg.network_spec() else { panic!("the paper's network") };
    let net = NetworkConfig::Paper(m.to_config());
    let device = cfg.device.device().expect("flex").autodiff();
    (Learner::new(&cfg, &net, &device).expect("learner"), cfg, net)
}

fn weights(model: &Network) -> Vec<Vec<u32>> {
    struct Collect(Vec<Vec<u32>>);
    impl ModuleVisitor for Collect {
        fn visit_float<const D: usize>(&mut self, param: &Param<Tensor<D>>) {
            let v = param.val().into_data().try_to_vec::<f32>().expect("f32 weights");
            self.0.push(v.into_iter().map(f32::to_bits).collect());
        }
    }
    let mut c = Collect(Vec::new());
    model.visit(&mut c);
    c.0
}

#[test]
fn the_plugin_records_each_cut_and_its_steps_are_the_offline_learners() {
    let scene = Scene::parse(SCENE, "online.ron").unwrap_or_else(|e| panic!("{e}"));
    let (plugin_learner, _, _) = learner();
    let steps = 4;
    let settings =
        LearnerSettings { capacity: 64, min_samples: 4, max_steps: Some(steps), ..Default::default() };
    let mut app = bevy_app::App::new();
    app.add_plugins(MandolinePlugins::new(scene)).add_plugins(LearnerPlugin::new(plugin_learner, settings));
    app.finish();
    app.cleanup();
    // The script, then updates until the worker has reported every step.
    let mut updates = 0;
    while app.world().resource::<LearnerStatus>().steps < steps {
        app.update();
        updates += 1;
        assert!(updates < 200_000, "the learner did not take its steps");
        if updates > 2_000 {
            std::thread::sleep(std::time::Duration::from_millis(1));
        }
    }
    let status = app.world().resource::<LearnerStatus>().clone();
    assert_eq!(status.failed, None);
    assert_eq!(status.skipped, 0);
    let buffer = app.world().resource::<ReplayBuffer>().clone();
    // Four cuts, each between a capture and the next one.
    assert_eq!(buffer.len(), 4, "one pair per cut");
    let learned = take_learner(app.world_mut()).expect("the learner comes back");
    assert_eq!(learned.steps(), steps);

    // The same batches offline: the buffer was whole before the first step.
    let (mut hand, _, _) = learner();
    for _ in 0..steps {
        let (_, idx) = hand.next_batch(buffer.len());
        hand.step(StepBatch::new(buffer.pairs(), &idx)).expect("step");
    }
    assert!(
        weights(hand.model()) == weights(learned.model()),
        "the plugin's weights differ from the offline learner's"
    );
    // The pairs are the frames around each cut: the first pair's post-state
    // is the next pair's pre-state, and a pair's two states differ.
    let p = buffer.pairs();
    let n = 4 * p.height * p.width;
    assert_eq!(p.post[..n], p.pre[n..2 * n]);
    assert!(p.pre[..n] != p.post[..n]);
}
