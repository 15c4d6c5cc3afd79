//! The planners on known losses: iRprop- reaches a quadratic's minimum,
//! batched restarts do not interact, clamping, fixed parameters and the
//! feasibility check hold, the same seed gives the same plan, the planners
//! run through a tiny compositing network, and sim-cem recovers a known cut
//! of a generated scene.

mod common;

use mandoline::plan::planner::{
    Candidate, CemConfig, Fixed, IrpropConfig, LossAndGradient, cem, cem_feasible, irprop_minus,
    irprop_minus_feasible, random_starts,
};

const TARGET: Candidate = [0.3, -0.7, 0.1, 0.9, -0.2, 0.55, -0.95, 0.0];
const WEIGHTS: [f32; 8] = [1.0, 3.0, 0.5, 2.0, 1.5, 0.7, 4.0, 1.0];

/// sum_i w_i (m_i - t_i)^2 and its gradient, recording every candidate.
fn quadratic(
    target: Candidate,
    seen: &mut Vec<Candidate>,
) -> impl FnMut(&[Candidate]) -> LossAndGradient + '_ {
    move |c: &[Candidate]| {
        seen.extend_from_slice(c);
        let loss = c.iter().map(|m| (0..8).map(|i| WEIGHTS[i] * (m[i] - target[i]).powi(2)).sum()).collect();
        let grad = c.iter().map(|m| std::array::from_fn(|i| 2.0 * WEIGHTS[i] * (m[i] - target[i]))).collect();
        Ok((loss, grad))
    }
}

#[test]
fn irprop_minimises_a_quadratic_to_1e_6() {
    let mut seen = Vec::new();
    let starts = random_starts(10, &[None; 8], 1);
    let plan = irprop_minus(&mut quadratic(TARGET, &mut seen), starts, &[None; 8], &IrpropConfig::default())
        .expect("plans");
    assert!(plan.loss < 1e-6, "loss {:e} at {:?}", plan.loss, plan.m);
    assert!(plan.m.iter().zip(&TARGET).all(|(a, b)| (a - b).abs() < 1e-3), "{:?}", plan.m);
    assert_eq!(plan.traces.len(), 10);
    assert!(plan.evaluations <= 10 * 100 && plan.evaluations == seen.len());
    // Each restart's best loss never rises.
    for t in &plan.traces {
        assert!(t.windows(2).all(|w| w[1] <= w[0]), "{t:?}");
    }
}

#[test]
fn restarts_in_one_batch_do_not_interact() {
    let starts = random_starts(3, &[None; 8], 7);
    let cfg = IrpropConfig { max_iterations: 30, ..Default::default() };
    let mut seen = Vec::new();
    let together =
        irprop_minus(&mut quadratic(TARGET, &mut seen), starts.clone(), &[None; 8], &cfg).expect("plans");
    for (r, start) in starts.iter().enumerate() {
        let mut seen = Vec::new();
        let alone =
            irprop_minus(&mut quadratic(TARGET, &mut seen), vec![*start], &[None; 8], &cfg).expect("plans");
        assert_eq!(alone.traces[0], together.traces[r], "restart {r} changed when run beside others");
    }
}

#[test]
fn plans_stay_in_range_and_fixed_parameters_hold() {
    // The minimum lies outside [-1, 1] in x and y; z is held at 0.25.
    let outside: Candidate = [1.6, -2.0, 0.1, 0.9, -0.2, 0.55, -0.95, 0.0];
    let mut fixed: Fixed = [None; 8];
    fixed[2] = Some(0.25);
    let mut seen = Vec::new();
    let plan = irprop_minus(
        &mut quadratic(outside, &mut seen),
        random_starts(4, &fixed, 3),
        &fixed,
        &IrpropConfig::default(),
    )
    .expect("plans");
    assert!(seen.iter().all(|c| c.iter().all(|v| (-1.0..=1.0).contains(v))), "a candidate left [-1, 1]");
    assert!(seen.iter().all(|c| c[2] == 0.25), "the fixed parameter moved");
    assert!((plan.m[0] - 1.0).abs() < 1e-4 && (plan.m[1] + 1.0).abs() < 1e-4, "{:?}", plan.m);
    let mut seen = Vec::new();
    let mut loss = |c: &[Candidate]| quadratic(outside, &mut seen)(c).map(|(l, _)| l);
    let plan = cem(&mut loss, &fixed, &CemConfig::default(), 5).expect("plans");
    assert_eq!(plan.m[2], 0.25);
    assert!(plan.m.iter().all(|v| (-1.0..=1.0).contains(v)));
}

#[test]
fn the_same_seed_gives_the_same_plan_and_cem_finds_the_minimum() {
    let run = |seed| {
        let mut seen = Vec::new();
        let mut loss = |c: &[Candidate]| quadratic(TARGET, &mut seen)(c).map(|(l, _)| l);
        cem(&mut loss, &[None; 8], &CemConfig::default(), seed).expect("plans")
    };
    let (a, b, c) = (run(4), run(4), run(5));
    assert_eq!(a, b);
    assert_ne!(a.m, c.m);
    assert!(a.loss < 1e-2, "CEM reached only {:e}", a.loss);
    assert_eq!(a.evaluations, 50 * 20);
    assert_eq!(random_starts(5, &[None; 8], 9), random_starts(5, &[None; 8], 9));
}

#[test]
fn the_gradient_planner_runs_through_a_tiny_compositing_network() {
    use burn::prelude::*;
    use mandoline::learn::model::{ComposeConfig, NetworkConfig};
    use mandoline::plan::planner::model_gradient;
    let d = Device::flex().autodiff();
    let model = NetworkConfig::Compose(ComposeConfig::tiny()).init_seeded(&d, 1).expect("valid");
    let s0 = Tensor::<4>::ones([1, 4, 16, 32], &d).mul_scalar(0.5);
    let truth = Tensor::<2>::from_data(TensorData::new(TARGET.to_vec(), [1, 8]), &d);
    let goal = model.predict(s0.clone(), truth).detach();
    let prepared = model.prepare(s0).detach().repeat(4);
    let mut f = model_gradient(&model, &prepared, &goal, &d);
    let cfg = IrpropConfig { restarts: 4, max_iterations: 30, ..Default::default() };
    let plan = irprop_minus(&mut f, random_starts(4, &[None; 8], 2), &[None; 8], &cfg).expect("plans");
    let first = plan.traces.iter().map(|t| t[0]).fold(f32::INFINITY, f32::min);
    assert!(plan.loss.is_finite() && plan.loss < first, "no progress: {} from {first}", plan.loss);
}

#[test]
fn only_feasible_candidates_become_plans() {
    // The minimum (x = 0.3) lies where the check refuses: x must be <= 0.
    let mut feasible = |c: &Candidate| c[0] <= 0.0;
    let mut seen = Vec::new();
    let plan = irprop_minus_feasible(
        &mut quadratic(TARGET, &mut seen),
        &mut feasible,
        random_starts(6, &[None; 8], 4),
        &[None; 8],
        &IrpropConfig::default(),
    )
    .expect("plans");
    assert!(plan.feasible && plan.m[0] <= 0.0 && plan.m[0] > -0.05, "{:?}", plan.m);
    assert!(plan.infeasible > 0, "the gradient never crossed into the refused half");
    // CEM never scores a refused candidate, and still finds the boundary.
    let mut scored = Vec::new();
    let mut loss = |c: &[Candidate]| quadratic(TARGET, &mut scored)(c).map(|(l, _)| l);
    let plan = cem_feasible(&mut loss, &mut feasible, &[None; 8], &CemConfig::default(), 3).expect("plans");
    assert!(scored.iter().all(|c| c[0] <= 0.0), "CEM scored a refused candidate");
    assert!(plan.feasible && plan.m[0] <= 0.0 && plan.m[0] > -0.05, "{:?}", plan.m);
    // Nothing feasible: the plan says so instead of passing for one.
    let mut never = |_: &Candidate| false;
    let mut seen = Vec::new();
    let cfg = IrpropConfig { max_iterations: 5, ..Default::default() };
    let plan = irprop_minus_feasible(
        &mut quadratic(TARGET, &mut seen),
        &mut never,
        random_starts(2, &[None; 8], 1),
        &[None; 8],
        &cfg,
    )
    .expect("plans");
    assert!(!plan.feasible && plan.loss.is_finite() && plan.infeasible == 10, "{plan:?}");
    let mut loss = |c: &[Candidate]| quadratic(TARGET, &mut seen)(c).map(|(l, _)| l);
    let plan = cem_feasible(&mut loss, &mut never, &[None; 8], &CemConfig::default(), 3).expect("plans");
    assert!(!plan.feasible && plan.evaluations == 0, "{plan:?}");
}

/// A small data set at 64x128 (the shipped resolution), made here.
fn generated(samples: u64) -> (tempfile::TempDir, mandoline::engine::dataset::Dataset) {
    use mandoline::engine::dataset::{Dataset, GenerateConfig};
    use mandoline::lab::generate::{GenerateOptions, ShardSelection, generate};
    let base =
        std::fs::read_to_string(concat!(env!("CARGO_MANIFEST_DIR"), "/configs/generate/cuts_64x128.ron"))
            .expect("config");
    let text = base.replace("samples: 2048", &format!("samples: {samples}")).replace("(0, 2)", "(0, 0)");
    let cfg = GenerateConfig::parse(&text, "test.ron").expect("valid");
    let dir = tempfile::tempdir().expect("tmp");
    let opts = GenerateOptions {
        out_dir: dir.path().to_path_buf(),
        jobs: 2,
        shard: ShardSelection::default(),
        renderer: mandoline::engine::render::RendererChoice::Auto,
        preview_samples: 0,
    };
    generate(&cfg, &text, &opts, &|_| {}).expect("generates");
    let data = Dataset::open(dir.path()).expect("opens");
    (dir, data)
}

#[test]
fn sim_cem_plans_the_same_whatever_its_thread_count() {
    use burn::prelude::*;
    use mandoline::core::planner_kind::PlannerKind;
    use mandoline::engine::dataset::Split;
    use mandoline::lab::eval::eval_plan;
    use mandoline::learn::model::{EmdConfig, NetworkConfig};
    use mandoline::plan::solve::PlanOptions;
    let (_dir, data) = generated(8);
    let net = NetworkConfig::Paper(EmdConfig::new().with_height(64).with_width(128));
    let mut opts = PlanOptions {
        planner: PlannerKind::SimCem,
        split: Split::Train,
        limit: Some(1),
        ..Default::default()
    };
    opts.sim_cem.population = 7;
    opts.sim_cem.first_population = Some(12);
    opts.sim_cem.elites = 3;
    opts.sim_cem.iterations = 2;
    let device = Device::flex().autodiff();
    let plans: Vec<_> = [1, 3]
        .map(|jobs| {
            let opts = PlanOptions { jobs, ..opts.clone() };
            let r = eval_plan(None, &net, &data, &opts, &device, &mut |_, _| {}).expect("plans");
            let s = &r.per_sample[0];
            (s.plan, s.loss.to_bits(), s.evaluations, s.success)
        })
        .into();
    assert_eq!(plans[0], plans[1], "1 thread against 3");
    assert!(plans[0].2 > 0, "it simulated candidates: {:?}", plans[0]);
}

#[test]
fn sim_cem_recovers_a_known_cut_to_within_5_mm() {
    use burn::prelude::*;
    use mandoline::core::planner_kind::PlannerKind;
    use mandoline::engine::dataset::Split;
    use mandoline::lab::eval::eval_plan;
    use mandoline::learn::model::{EmdConfig, NetworkConfig};
    use mandoline::plan::solve::PlanOptions;
    let (_dir, data) = generated(8);
    let net = NetworkConfig::Paper(EmdConfig::new().with_height(64).with_width(128));
    // Everything but x, y and yaw held at the truth: the search is over
    // where the blade comes down and how it is turned.
    let opts = PlanOptions {
        planner: PlannerKind::SimCem,
        split: Split::Train,
        limit: Some(3),
        fix_true: vec![2, 3, 4, 6, 7],
        ..Default::default()
    };
    let device = Device::flex().autodiff();
    let r = eval_plan(None, &net, &data, &opts, &device, &mut |_, _| {}).expect("plans");
    assert_eq!(r.per_sample.len(), 3);
    // Where along the blade the contact lies does not change the cut, so
    // the plan is judged by its plane: the true contact point lies within
    // 5 mm of it, and it is turned less than 0.1 rad from the true one.
    for s in &r.per_sample {
        eprintln!(
            "sample {}: contact to plan plane {:.5} m, angle {:.4} rad, |dx| {:.5} m, success {:?}",
            s.id,
            s.plane_offset_m,
            s.normal_angle_rad,
            (s.plan[0] - s.truth[0]).abs(),
            s.success
        );
        assert!(
            s.plane_offset_m < 0.005,
            "the plan's plane is {:.4} m from the true cut: {s:?}",
            s.plane_offset_m
        );
        assert!(s.normal_angle_rad < 0.1, "the plan's plane is turned {:.3} rad: {s:?}", s.normal_angle_rad);
        assert_eq!(s.success, Some(true), "{s:?}");
    }
    assert_eq!(r.no_feasible_plan, 0);
}

#[test]
fn a_plan_cut_step_plans_makes_and_reports_its_cut() {
    let dir = tempfile::tempdir().expect("tmp");
    let built = |scene, out: &std::path::Path, jobs| {
        mandoline::engine::run::SceneRun::builder(scene, out)
            .plugins(mandoline::lab::generate::DatasetPlugin)
            .plan_cuts(mandoline::plan::driver::ModelPlanCuts::default())
            .jobs(jobs)
            .build()
    };
    let mut run = built(common::scene("plan_cucumber"), dir.path(), 3);
    let report = run.run(|_, _| {}).unwrap_or_else(|e| panic!("{e}"));
    assert_eq!(report.cuts.splits, 2, "the scripted cut and the planned one");
    let plans = run.plan_reports().to_vec();
    assert_eq!(plans.len(), 1);
    let p = &plans[0];
    assert!(
        p.plane_offset_m < 0.01,
        "the planned plane is {:.4} m from the goal cut: {p:?}",
        p.plane_offset_m
    );
    assert!(p.success, "{p:?}");
    assert!(p.mse_result_to_goal < p.mse_initial_to_goal, "{p:?}");
    for f in [
        "plan.png",
        "plan.json",
        "plan_goal.png",
        "plan_goal_depth.png",
        "plan_initial.png",
        "plan_result.png",
    ] {
        assert!(dir.path().join(f).is_file(), "{f} was not written");
    }
    let json: serde_json::Value =
        serde_json::from_slice(&std::fs::read(dir.path().join("plan.json")).expect("read")).expect("json");
    assert_eq!(json["plan"][0].as_f64(), Some(p.plan[0]));
    // The same scene and seed plan the same cut, whatever the number of
    // second worlds simulated at once.
    let again = tempfile::tempdir().expect("tmp");
    let mut rerun = built(common::scene("plan_cucumber"), again.path(), 1);
    rerun.run(|_, _| {}).unwrap_or_else(|e| panic!("{e}"));
    assert_eq!(rerun.plan_reports()[0].plan, p.plan);
}

#[test]
fn second_worlds_branched_from_one_replay_equal_one_replay_each() {
    use mandoline::core::manipulation::{Manipulation, shifted};
    let dir = tempfile::tempdir().expect("tmp");
    let mut run =
        mandoline::engine::run::SceneRun::builder(common::scene("plan_cucumber"), dir.path()).jobs(2).build();
    let goal = Manipulation { x: 0.04, y: 0.012, z: 0.04, yaw: 0.3, b: 0.012, ..Default::default() };
    // The goal cut, moved either way, once more (a branch after others),
    // and one that misses every piece.
    let miss = Manipulation { x: 0.17, y: 0.1, z: 0.04, ..Default::default() };
    let cuts = [goal, shifted(&goal, 0.005), shifted(&goal, -0.005), goal, miss];
    // Step 4 is the PlanCut: its second worlds replay the settle and the cut before it.
    run.second_worlds(4, |w| {
        let branched = w.outcomes(&cuts, 1.0).expect("branched outcomes");
        let mut made = 0;
        for (cut, b) in cuts.iter().zip(&branched) {
            let each = w.outcome(*cut, 1.0).expect("one replay");
            match (b, &each) {
                (Some((bs, be, bv)), Some((es, ee, ev))) => {
                    assert!(bs == es && be == ee && bv == ev, "{cut:?}: the branch differs from its replay");
                    made += 1;
                }
                (None, None) => {}
                _ => panic!("{cut:?}: branched {:?}, replayed {:?}", b.is_some(), each.is_some()),
            }
        }
        assert_eq!(made, 4, "four cuts cut");
        assert!(branched[0].as_ref().map(|o| &o.1) == branched[3].as_ref().map(|o| &o.1));
    });
}

#[test]
fn a_plan_cut_in_an_app_without_a_driver_fails_clearly() {
    use bevy_app::App;
    use mandoline::engine::plugin::MandolinePlugins;
    use mandoline::engine::script::{ScriptError, ScriptRunner, ScriptStatus};
    let text = common::scene_text(
        common::CUCUMBER,
        "Settle(0.02), PlanCut((name: \"p\", goal_cut: (x: 0.02, z: 0.04))),",
    );
    let scene = mandoline::core::scene::Scene::parse(&text, "inline.ron").expect("valid");
    let mut app = App::new();
    app.add_plugins(MandolinePlugins::new(scene));
    app.finish();
    app.cleanup();
    for _ in 0..20 {
        app.update();
    }
    match &app.world().resource::<ScriptRunner>().status {
        ScriptStatus::Failed(e @ ScriptError::Plan { step: 1, .. }) => {
            assert!(e.to_string().contains("SceneRun"), "{e}");
        }
        other => panic!("expected a PlanCut failure, got {other:?}"),
    }
}
