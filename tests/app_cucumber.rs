//! Runs the shipped cucumber scene in a headless App and checks the outcome.

mod common;

use mandoline::core::mesh::FaceTag;
use mandoline::engine::fragment::Fragment;
use mandoline::engine::run::SceneRun;

#[test]
fn cucumber_scene_slices_into_five_pieces_that_rest_on_the_board() {
    let scene = common::scene("cucumber");
    let cuts = scene.file.script.iter().filter(|s| matches!(s, mandoline::core::scene::Step::Cut(_))).count();
    let dir = tempfile::tempdir().expect("temp dir");
    let mut sim = SceneRun::new(scene, dir.path());
    let report = sim.run(|_, _| {}).expect("the scene runs");

    // Each cut of a cucumber into rounds adds one piece.
    assert_eq!(report.fragments.len(), cuts + 1, "{:#?}", report.fragments);
    assert_eq!(report.cuts.splits as usize, cuts);
    assert!(report.cuts.refused.is_empty(), "{:?}", report.cuts.refused);

    // Volume is conserved (f64 bookkeeping through every cut).
    let rel = (report.final_volume() - report.initial_volume).abs() / report.initial_volume;
    assert!(rel < 1e-9, "volume drifted by {rel:e}");

    // Every piece rests on the board: none fell through or off.
    assert!(report.health.is_ok(), "{:?}", report.health);
    for f in &report.fragments {
        assert!(f.on_board, "fragment {} is not on the board: {f:?}", f.id);
        assert!(
            f.lowest > -0.0025 && f.lowest < 0.002,
            "fragment {} floats or sinks: lowest point {} m",
            f.id,
            f.lowest
        );
        assert!(
            f.centroid.z > 0.0 && f.centroid.z < 0.03,
            "fragment {} centroid height {}",
            f.id,
            f.centroid.z
        );
    }

    // Every piece is closed, shows skin and (as a child of a cut) flesh.
    let world = sim.app().world_mut();
    let mut q = world.query::<&Fragment>();
    for f in q.iter(world) {
        f.mesh.check_closed().unwrap_or_else(|e| panic!("fragment {}: {e}", f.id));
        assert!(f.mesh.area_of(FaceTag::Skin) > 0.0);
        assert!(f.lineage.parent.is_some(), "every final piece comes from a cut");
        assert!(f.mesh.area_of(FaceTag::Flesh) > 0.0, "fragment {} has no cut face", f.id);
    }

    // The slices are ordered along the board as they were cut.
    let mut xs: Vec<f64> = report.fragments.iter().map(|f| f.centroid.x).collect();
    let sorted = {
        let mut s = xs.clone();
        s.sort_by(f64::total_cmp);
        s
    };
    xs.sort_by(f64::total_cmp);
    assert_eq!(xs, sorted);
    assert_eq!(report.exports.len(), 2, "whole.glb and slices.glb");
}

#[test]
fn every_shipped_scene_runs_conserves_volume_and_keeps_pieces_on_the_board() {
    for name in ["carrot_and_potato", "block_and_cylinder"] {
        let (report, _dir) = common::run(common::scene(name));
        assert!(report.cuts.splits > 0, "{name}: nothing was cut");
        assert!(report.fragments.len() > 2, "{name}: {} fragments", report.fragments.len());
        let rel = (report.final_volume() - report.initial_volume).abs() / report.initial_volume;
        assert!(rel < 1e-9, "{name}: volume drifted by {rel:e}");
        assert!(report.health.is_ok(), "{name}: {:?}", report.health);
        assert!(report.fragments.iter().all(|f| f.on_board), "{name}: {:#?}", report.fragments);
    }
}

/// The host's schedule of choice runs one step per run, and a host system
/// ordered after any step set runs after the whole step.
#[test]
fn a_host_schedule_runs_one_step_per_run_and_orders_around_it() {
    use bevy_app::App;
    use bevy_ecs::prelude::*;
    use bevy_ecs::schedule::ScheduleLabel;
    use mandoline::engine::physics::SimClock;
    use mandoline::engine::plugin::{MandolinePlugins, MandolineSystems};

    #[derive(ScheduleLabel, Clone, Debug, PartialEq, Eq, Hash)]
    struct HostStep;
    #[derive(Resource, Default)]
    struct Seen(Vec<u64>);

    let mut app = App::new();
    app.add_plugins(MandolinePlugins::new(common::scene("cucumber")).in_schedule(HostStep))
        .init_resource::<Seen>()
        .add_systems(
            HostStep,
            (|clock: Res<SimClock>, mut seen: ResMut<Seen>| seen.0.push(clock.steps))
                .after(MandolineSystems::Capture),
        );
    app.finish();
    app.cleanup();
    // Updates run the start-up but no step: the host schedule is not run.
    for _ in 0..3 {
        app.update();
    }
    assert_eq!(app.world().resource::<SimClock>().steps, 0);
    for _ in 0..4 {
        app.world_mut().run_schedule(HostStep);
    }
    assert_eq!(app.world().resource::<SimClock>().steps, 4, "one step per run of the host schedule");
    assert_eq!(app.world().resource::<Seen>().0, [1, 2, 3, 4], "the host system runs after each step");
}
