//! The planner in the schedule (`plan::plugin::PlannerPlugin`): requests
//! are planned off the step from a copy of the host's world, executed
//! through `RequestCut`, and reported.

use bevy_app::App;
use mandoline::core::manipulation::Manipulation;
use mandoline::core::planner_kind::PlannerKind;
use mandoline::core::scene::Scene;
use mandoline::engine::cut::CutPerformed;
use mandoline::engine::fragment::Fragment;
use mandoline::engine::plugin::MandolinePlugins;
use mandoline::engine::render::RendererChoice;
use mandoline::plan::planner::CemConfig;
use mandoline::plan::plugin::{
    PlanExecuted, PlanFailed, PlanGoal, PlanRequest, PlannerModel, PlannerPlugin, PlannerSettings,
    PlannerStatus,
};
use mandoline::plan::solve::PlanOptions;

/// A cucumber at 32x64, settled by its script.
const SCENE: &str = r#"Scene(
    name: "planner",
    seed: 3,
    camera: (resolution: (height: 32, width: 64)),
    ingredients: [(shape: Cucumber(length: 0.22, radius: 0.02), skin: (0.16, 0.36, 0.10),
        flesh: (0.80, 0.88, 0.62), pose: (x: 0.0, y: 0.0, yaw: 0.3))],
    script: [Settle(0.3)],
)"#;

const GOAL: Manipulation =
    Manipulation { x: 0.04, y: 0.012, z: 0.04, roll: 0.0, pitch: 0.0, yaw: 0.3, a: 0.0, b: 0.012 };

fn settings(planner: PlannerKind) -> PlannerSettings {
    let small = CemConfig {
        population: 8,
        first_population: Some(40),
        elites: 3,
        iterations: 3,
        ..CemConfig::default()
    };
    PlannerSettings {
        options: PlanOptions { planner, sim_cem: small, renderer: RendererChoice::Cpu, ..Default::default() },
        settle_seconds: 0.5,
        ..Default::default()
    }
}

fn app(settings: PlannerSettings) -> App {
    let scene = Scene::parse(SCENE, "planner.ron").expect("the scene parses");
    let mut app = App::new();
    app.add_plugins(MandolinePlugins::new(scene).with_renderer(RendererChoice::Cpu))
        .add_plugins(PlannerPlugin::new(settings));
    app.finish();
    app.cleanup();
    app
}

/// Steps `app` until `n` requests are answered (at most 20,000 updates).
fn answers(app: &mut App, n: usize) -> (Vec<PlanExecuted>, Vec<PlanFailed>, Vec<u32>) {
    let mut executed = bevy_ecs::message::MessageCursor::<PlanExecuted>::default();
    let mut failed = bevy_ecs::message::MessageCursor::<PlanFailed>::default();
    let mut cuts = bevy_ecs::message::MessageCursor::<CutPerformed>::default();
    let (mut done, mut refused, mut performed) = (Vec::new(), Vec::new(), Vec::new());
    for _ in 0..20_000 {
        app.update();
        let w = app.world();
        done.extend(executed.read(w.resource()).cloned());
        refused.extend(failed.read(w.resource()).cloned());
        performed.extend(cuts.read(w.resource::<bevy_ecs::message::Messages<CutPerformed>>()).map(|c| c.cut));
        if done.len() + refused.len() >= n {
            return (done, refused, performed);
        }
        if w.resource::<PlannerStatus>().pending > 0 {
            std::thread::sleep(std::time::Duration::from_micros(200));
        }
    }
    panic!("{} of {n} requests answered in 20,000 updates", done.len() + refused.len());
}

fn pieces(app: &mut App) -> usize {
    let w = app.world_mut();
    w.query::<&Fragment>().iter(w).count()
}

#[test]
fn the_goal_cut_itself_reproduces_the_goal_byte_for_byte() {
    // truth-shift:0 plans the goal cut itself: made in the host world, it
    // must leave exactly the frame the twin made from the copy.
    let mut app = app(settings(PlannerKind::TruthShift(0)));
    app.world_mut().write_message(PlanRequest { id: 7, goal: PlanGoal::Cut(GOAL) });
    let (done, failed, performed) = answers(&mut app, 1);
    assert!(failed.is_empty(), "{failed:?}");
    let e = &done[0];
    assert_eq!(e.id, 7);
    assert_eq!(e.loss, 0.0, "the host's result differs from the twin's goal");
    assert!(e.initial_loss > 0.0);
    assert_eq!(e.success, Some(true));
    assert_eq!(performed, vec![1000], "the plan is made through RequestCut with the first plan's number");
    assert_eq!(pieces(&mut app), 2);
}

#[test]
fn sim_cem_plans_through_the_twin_and_requests_in_a_row_go_on_from_the_last_state() {
    // The search is over x alone (the others held at the goal cut's), so
    // that its small budget finds the slice.
    let mut s = settings(PlannerKind::SimCem);
    s.options.fix_true = (1..8).collect();
    let mut app = app(s);
    let second = Manipulation { x: -0.05, ..GOAL };
    app.world_mut().write_message(PlanRequest { id: 1, goal: PlanGoal::Cut(GOAL) });
    app.world_mut().write_message(PlanRequest { id: 2, goal: PlanGoal::Cut(second) });
    let (done, failed, performed) = answers(&mut app, 2);
    assert!(failed.is_empty(), "{failed:?}");
    assert_eq!(done.iter().map(|e| e.id).collect::<Vec<_>>(), vec![1, 2], "answered in order");
    assert_eq!(performed, vec![1000, 1001]);
    for e in &done {
        assert_eq!(e.planner, PlannerKind::SimCem);
        assert!(
            (1..=40 + 2 * 8).contains(&e.evaluations),
            "{} evaluations: the search's budget is 56",
            e.evaluations
        );
        // The host made the plan exactly as the twin simulated it.
        assert_eq!(e.loss as f32, e.planned_loss, "plan {}: executed and simulated outcomes differ", e.id);
        assert!(e.seconds > 0.0 && e.loss.is_finite());
        assert!(e.loss < e.initial_loss, "plan {}: {} against {}", e.id, e.loss, e.initial_loss);
        let goal_x = if e.id == 1 { GOAL.x } else { second.x };
        assert!(
            (e.plan.x - goal_x).abs() < 0.01,
            "plan {}: x {} against the goal's {goal_x}",
            e.id,
            e.plan.x
        );
    }
    // The second plan started from the first's result: three pieces are
    // left unless a plan missed.
    assert!(pieces(&mut app) >= 3, "{} pieces", pieces(&mut app));
    let status = app.world().resource::<PlannerStatus>();
    assert_eq!((status.executed, status.failed, status.pending), (2, 0, 0));
}

#[test]
fn bad_requests_are_answered_with_a_reason() {
    let mut a = app(settings(PlannerKind::TruthShift(0)));
    let frame = std::sync::Arc::new(mandoline::engine::render::Frame::blank(32, 64));
    a.world_mut().write_message(PlanRequest { id: 1, goal: PlanGoal::Frame(frame.clone()) });
    let (_, failed, performed) = answers(&mut a, 1);
    assert!(failed[0].reason.contains("needs a goal cut"), "{}", failed[0].reason);
    assert!(performed.is_empty());

    let mut a = app_with_backprop_and_no_model();
    a.world_mut().write_message(PlanRequest { id: 2, goal: PlanGoal::Frame(frame) });
    let (_, failed, _) = answers(&mut a, 1);
    assert!(failed[0].reason.contains("PlannerModel::Fixed"), "{}", failed[0].reason);

    let mut a = app(settings(PlannerKind::TruthShift(0)));
    let miss = Manipulation { x: 0.18, y: 0.1, yaw: 0.0, ..GOAL };
    a.world_mut().write_message(PlanRequest { id: 3, goal: PlanGoal::Cut(miss) });
    let (_, failed, _) = answers(&mut a, 1);
    assert!(failed[0].reason.contains("misses every piece"), "{}", failed[0].reason);
    assert_eq!(a.world().resource::<PlannerStatus>().failed, 1);
}

fn app_with_backprop_and_no_model() -> App {
    app(PlannerSettings { model: PlannerModel::None, ..settings(PlannerKind::Backprop) })
}

#[test]
fn the_model_planners_plan_through_the_learners_latest_weights() {
    use mandoline::learn::plugin::{LearnerPlugin, LearnerSettings, LearnerWeights};
    use mandoline::learn::train::{Learner, NetworkSpec, TrainConfig};
    let cfg = TrainConfig::parse(
        r#"Train(name: "t", data: "none", out: "none", seed: 1,
            model: (height: 32, width: 64, channels: [4, 8, 8, 8], strides: [1, 2, 2, 2], manipulation_layers: 1),
            batch_size: 2, learning_rate: 0.001, max_steps: 10)"#,
        "t.ron",
    )
    .expect("the config parses");
    let NetworkSpec::Paper(m) = cfg.network_spec() else { panic!("a paper network") };
    let net = mandoline::learn::model::NetworkConfig::Paper(m.to_config());
    let device = cfg.device.device().expect("the CPU").autodiff();
    let learner = Learner::new(&cfg, &net, &device).expect("a learner");
    let mut s = settings(PlannerKind::Cem);
    s.model = PlannerModel::Learner;
    s.options.cem =
        CemConfig { population: 8, first_population: None, elites: 2, iterations: 2, ..CemConfig::default() };
    let scene = Scene::parse(SCENE, "planner.ron").expect("the scene parses");
    let mut app = App::new();
    app.add_plugins(MandolinePlugins::new(scene).with_renderer(RendererChoice::Cpu))
        .add_plugins(LearnerPlugin::new(learner, LearnerSettings::default()))
        .add_plugins(PlannerPlugin::new(s));
    app.finish();
    app.cleanup();
    assert_eq!(app.world().resource::<LearnerWeights>().step(), Some(0), "the start's weights are published");
    app.world_mut().write_message(PlanRequest { id: 1, goal: PlanGoal::Cut(GOAL) });
    let (done, failed, performed) = answers(&mut app, 1);
    assert!(failed.is_empty(), "{failed:?}");
    assert_eq!(done[0].planner, PlannerKind::Cem);
    assert!(done[0].evaluations > 0 && done[0].planned_loss.is_finite());
    assert_eq!(performed, vec![1000]);
}
