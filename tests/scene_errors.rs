//! Bad scenes fail with `path:line:col: what` or `path: field: what`, never
//! a panic; infeasible cuts say why; nothing already written is lost.

mod common;

use common::{CUCUMBER, scene_text};
use mandoline::core::scene::{Scene, SceneError};
use mandoline::engine::run::{RunError, SceneRun};

fn parse_err(text: &str) -> SceneError {
    Scene::parse(text, "bad.ron").expect_err("should fail")
}

#[test]
fn syntax_errors_give_line_and_column() {
    let text = scene_text(CUCUMBER, "Settle(1.0)").replace("ingredients: [", "ingredients: [[");
    let e = parse_err(&text);
    let msg = e.to_string();
    assert!(matches!(e, SceneError::Parse { line: 3, .. }), "{msg}");
    assert!(msg.starts_with("bad.ron:3:"), "{msg}");
}

#[test]
fn wrong_types_and_unknown_fields_are_located() {
    let text = scene_text(CUCUMBER, "Settle(\"long\")");
    let e = parse_err(&text);
    assert!(matches!(e, SceneError::Parse { line: 7, .. }), "{e}");
    assert!(e.to_string().contains("bad.ron:7:"), "{e}");

    let typo = scene_text(&CUCUMBER.replace("radius", "radus"), "Settle(1.0)");
    let e = parse_err(&typo);
    let msg = e.to_string();
    assert!(msg.starts_with("bad.ron:4:") && msg.contains("radus"), "{msg}");

    let unknown = scene_text(CUCUMBER, "Settle(1.0)").replace("name: \"t\",", "name: \"t\",\n    colour: 3,");
    let msg = parse_err(&unknown).to_string();
    assert!(msg.starts_with("bad.ron:3:") && msg.contains("colour"), "{msg}");

    let bad_step = scene_text(CUCUMBER, "Chop(1.0)");
    let msg = parse_err(&bad_step).to_string();
    assert!(msg.starts_with("bad.ron:7:") && msg.contains("Chop"), "{msg}");
}

#[test]
fn out_of_range_values_name_their_field() {
    let cases = [
        (scene_text(&CUCUMBER.replace("radius: 0.02", "radius: -0.02"), "Settle(1.0)"), "ingredients[0].shape.radius"),
        (scene_text(&CUCUMBER.replace("x: 0.0, y", "x: 0.3, y"), "Settle(1.0)"), "ingredients[0].pose.x"),
        (scene_text(&CUCUMBER.replace("y: 0.0, yaw", "y: -0.11, yaw"), "Settle(1.0)"), "ingredients[0].pose.y"),
        (scene_text(CUCUMBER, "Cut((x: 0.5, z: 0.04))"), "script[0].Cut.x"),
        (scene_text(&format!("{CUCUMBER}\n{}", CUCUMBER.replace("y: 0.0, yaw", "y: 0.03, yaw")), "Settle(1.0)"), "ingredients[1].pose"),
        (scene_text(CUCUMBER, "Cut((x: 0.0, z: 0.04, roll: 2.0))"), "script[0].Cut.roll"),
        (scene_text(CUCUMBER, "Settle(-1.0)"), "script[0].Settle"),
        (scene_text(CUCUMBER, "Export(\"../escape\")"), "script[0].Export"),
        (scene_text(&CUCUMBER.replace("skin: (0.2", "skin: (1.2"), "Settle(1.0)"), "ingredients[0].skin"),
        (
            scene_text(CUCUMBER, "Settle(1.0)").replace("name: \"t\",", "name: \"t\",\n    camera: (resolution: (height: 0, width: 256)),"),
            "camera.resolution",
        ),
        (
            scene_text(CUCUMBER, "Settle(1.0)").replace("name: \"t\",", "name: \"t\",\n    manipulation_ranges: (x: (0.1, -0.1), y: (-0.1, 0.1), z: (0.0, 0.1), roll: (-0.5, 0.5), pitch: (-0.1, 0.1), yaw: (-1.0, 1.0), a: (-0.05, 0.05), b: (-0.05, 0.05)),"),
            "manipulation_ranges",
        ),
        (scene_text(CUCUMBER, "Settle(1.0)").replace("name: \"t\",", "name: \"t\",\n    physics: (dt: 0.5),"), "physics.dt"),
        (
            scene_text(CUCUMBER, "Settle(1.0)").replace("name: \"t\",", "name: \"t\",\n    camera: (distance: 0.2, height: 0.5),"),
            "camera",
        ),
    ];
    for (text, field) in cases {
        match parse_err(&text) {
            SceneError::Invalid { field: f, message, .. } => {
                assert_eq!(f, field, "{message}");
                assert!(!message.is_empty());
            }
            other => panic!("expected an invalid-field error for {field}, got {other}"),
        }
    }
    let e = parse_err(&scene_text(&CUCUMBER.replace("x: 0.0, y", "x: 0.3, y"), "Settle(1.0)"));
    assert!(
        e.to_string()
            .starts_with("bad.ron: ingredients[0].pose.x: 0.3 puts the cucumber over the board's edge"),
        "{e}"
    );
}

#[test]
fn a_missing_file_is_named() {
    let e = Scene::load("does/not/exist.ron").expect_err("missing");
    assert!(e.to_string().contains("does/not/exist.ron"), "{e}");
}

#[test]
fn an_infeasible_cut_stops_the_script_with_its_reason_and_keeps_earlier_exports() {
    let text = scene_text(
        CUCUMBER,
        "Settle(0.2), Export(\"before\"), Cut((x: 0.15, z: 0.04, b: 0.01)), Export(\"after\"),",
    );
    let scene = Scene::parse(&text, "t.ron").expect("valid");
    let dir = tempfile::tempdir().expect("tmp");
    let err = SceneRun::new(scene, dir.path()).run(|_, _| {}).expect_err("misses");
    assert!(matches!(err, RunError::Script(_)), "{err}");
    assert_eq!(err.to_string(), "script[2]: the cut is infeasible: the cut misses every fragment");
    let before = dir.path().join("before.glb");
    assert!(before.exists(), "the earlier export survives");
    gltf::Gltf::from_slice(&std::fs::read(&before).expect("read")).expect("a valid glb");
    assert!(!dir.path().join("after.glb").exists());
    let leftovers: Vec<_> = std::fs::read_dir(dir.path())
        .expect("ls")
        .filter_map(Result::ok)
        .filter(|e| e.path().extension().is_some_and(|x| x == "tmp"))
        .collect();
    assert!(leftovers.is_empty(), "temporary files left behind: {leftovers:?}");
}

#[test]
fn a_cut_into_the_board_is_rejected_with_its_reason() {
    let text = scene_text(CUCUMBER, "Cut((x: 0.0, z: 0.002, pitch: 0.1))");
    let scene = Scene::parse(&text, "t.ron").expect("valid");
    let dir = tempfile::tempdir().expect("tmp");
    let err = SceneRun::new(scene, dir.path()).run(|_, _| {}).expect_err("board");
    assert!(err.to_string().contains("the blade would enter the board"), "{err}");
}
