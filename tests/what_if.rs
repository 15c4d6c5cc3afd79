//! The what-if service (`engine::run::what_if::WhatIf`) and the planner
//! kinds a PlanCut takes through it.

mod common;

use mandoline::core::manipulation::Manipulation;
use mandoline::core::planner_kind::PlannerKind;
use mandoline::core::scene::Step;
use mandoline::engine::run::what_if::WhatIf;
use mandoline::engine::run::{SceneRun, SnapshotError};

/// The cucumber scene without its script, settled for a few steps.
fn settled_world(dir: &std::path::Path) -> SceneRun {
    let mut scene = common::scene("cucumber");
    scene.file.script.clear();
    let mut run = SceneRun::builder(scene, dir)
        .renderer(mandoline::engine::render::RendererChoice::Cpu)
        .expect("the ray caster")
        .build();
    for _ in 0..5 {
        run.step();
    }
    run
}

#[test]
fn branches_start_from_the_copy_and_a_second_branch_needs_one() {
    let dir = tempfile::tempdir().expect("tmp");
    let cut = Manipulation { x: 0.03, z: 0.04, ..Default::default() };
    let mut renderer = None;
    let (first, again, without_copy) = WhatIf::with(settled_world(dir.path()), &mut renderer, |w| {
        w.copy_start().expect("copy");
        let made = w
            .branches(&[cut, cut], |world, m| {
                world.cut(*m, 0.3).expect("the cut is made");
                WhatIf::capture(world, "after").expect("capture")
            })
            .expect("branches");
        // A world with no copy gives its first branch and refuses a second.
        let mut fresh = WhatIf::with(settled_world(dir.path()), &mut None, |v| {
            let _ = v.branch().expect("the first branch needs no copy");
            v.branch().map(|_| ()).err()
        });
        (made[0].clone(), made[1].clone(), fresh.take())
    });
    assert!(
        first.frame.rgb == again.frame.rgb && first.frame.depth == again.frame.depth,
        "the branches differ"
    );
    assert_eq!(first.volumes, again.volumes);
    assert_eq!(first.volumes.len(), 2, "the cut makes two pieces");
    assert!(matches!(without_copy, Some(SnapshotError::NoCopy)), "{without_copy:?}");
    assert!(renderer.is_some(), "the world's renderer is handed back");
}

/// plan_cucumber with its PlanCut's planner set to `kind`.
fn plan_scene(kind: PlannerKind) -> mandoline::core::scene::Scene {
    let mut scene = common::scene("plan_cucumber");
    for step in &mut scene.file.script {
        if let Step::PlanCut(p) = step {
            p.planner = kind;
        }
    }
    scene
}

#[test]
fn a_plan_cut_takes_the_baseline_and_the_ceiling_planners_without_a_model() {
    for kind in [PlannerKind::TruthShift(0), PlannerKind::Random] {
        let dir = tempfile::tempdir().expect("tmp");
        let mut run = mandoline::lab::run_scene::scene_run(plan_scene(kind), dir.path());
        run.run(|_, _| {}).unwrap_or_else(|e| panic!("{kind:?}: {e}"));
        let p = &run.plan_reports()[0];
        assert_eq!(p.planner, format!("{kind:?}"));
        if kind == PlannerKind::TruthShift(0) {
            // The ceiling plans the goal cut itself.
            assert!(p.plane_offset_m < 1e-6, "{p:?}");
            assert!(p.success, "{p:?}");
        }
    }
}

#[test]
fn a_scene_names_the_planner_kinds_as_the_enum_does() {
    let text = common::scene_text(
        common::CUCUMBER,
        "PlanCut((name: \"p\", goal_cut: (x: 0.02, z: 0.04), planner: TruthShift(500))),",
    );
    let scene = mandoline::core::scene::Scene::parse(&text, "t.ron").unwrap_or_else(|e| panic!("{e}"));
    let Step::PlanCut(p) = &scene.file.script[0] else { panic!("not a PlanCut") };
    assert_eq!(p.planner, PlannerKind::TruthShift(500));
    let default =
        common::scene_text(common::CUCUMBER, "PlanCut((name: \"p\", goal_cut: (x: 0.02, z: 0.04))),");
    let scene = mandoline::core::scene::Scene::parse(&default, "t.ron").unwrap_or_else(|e| panic!("{e}"));
    let Step::PlanCut(p) = &scene.file.script[0] else { panic!("not a PlanCut") };
    assert_eq!(p.planner, PlannerKind::SimCem, "a PlanCut plans with sim-cem unless told");
}
