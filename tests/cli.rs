//! The real binary, run in a temporary folder.

mod common;

use std::process::Command;

fn mandoline() -> Command {
    Command::new(env!("CARGO_BIN_EXE_mandoline"))
}

#[test]
fn runs_the_cucumber_scene_and_writes_a_glb_and_a_table() {
    let dir = tempfile::tempdir().expect("tmp");
    let out = mandoline()
        .arg(common::root("scenes/cucumber.ron"))
        .args(["--out"])
        .arg(dir.path())
        .arg("--quiet")
        .output()
        .expect("runs");
    let stdout = String::from_utf8_lossy(&out.stdout);
    assert!(out.status.success(), "{stdout}\n{}", String::from_utf8_lossy(&out.stderr));
    assert!(stdout.contains("scene cucumber: 5 fragment(s)"), "{stdout}");
    assert!(stdout.contains("volume cm3"), "{stdout}");
    let glb = std::fs::read(dir.path().join("final.glb")).expect("final.glb");
    let doc = gltf::Gltf::from_slice(&glb).expect("valid glTF");
    // Table, board and five fragments; each fragment has skin and flesh.
    let fragments: Vec<_> =
        doc.nodes().filter(|n| n.name().is_some_and(|s| s.starts_with("fragment"))).collect();
    assert_eq!(fragments.len(), 5);
    for n in fragments {
        let mesh = n.mesh().expect("mesh");
        assert_eq!(mesh.primitives().count(), 2, "skin and flesh primitives");
    }
    let csv = std::fs::read_to_string(dir.path().join("fragments.csv")).expect("csv");
    assert_eq!(csv.lines().count(), 6, "{csv}");
}

#[test]
fn bad_scenes_exit_non_zero_with_a_located_message() {
    let dir = tempfile::tempdir().expect("tmp");
    let path = dir.path().join("bad.ron");
    std::fs::write(&path, common::scene_text(common::CUCUMBER, "Settle(\"x\")")).expect("write");
    let out = mandoline().arg(&path).arg("-q").output().expect("runs");
    assert_eq!(out.status.code(), Some(2));
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(stderr.contains(&format!("{}:7:", path.display())), "{stderr}");
    assert!(!stderr.contains("panicked"), "{stderr}");

    let out = mandoline().arg("no-such-scene.ron").output().expect("runs");
    assert_eq!(out.status.code(), Some(2));
    assert!(String::from_utf8_lossy(&out.stderr).contains("no-such-scene.ron"));
}

#[test]
fn an_infeasible_cut_exits_with_its_reason() {
    let dir = tempfile::tempdir().expect("tmp");
    let path = dir.path().join("miss.ron");
    std::fs::write(&path, common::scene_text(common::CUCUMBER, "Cut((x: 0.15, z: 0.04))")).expect("write");
    let out =
        mandoline().arg(&path).arg("-q").arg("--out").arg(dir.path().join("out")).output().expect("runs");
    assert_eq!(out.status.code(), Some(3));
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(stderr.contains("script[0]: the cut is infeasible: the cut misses every fragment"), "{stderr}");
}

#[test]
fn asking_for_the_gpu_without_an_adapter_names_the_fix() {
    let dir = tempfile::tempdir().expect("tmp");
    let out = mandoline()
        .arg(common::root("scenes/cucumber.ron"))
        .args(["--renderer", "gpu", "-q", "--out"])
        .arg(dir.path())
        // Only Vulkan, with no driver to load: no adapter.
        .env("WGPU_BACKEND", "vulkan")
        .env("VK_ICD_FILENAMES", "/nonexistent.json")
        .env("VK_DRIVER_FILES", "/nonexistent.json")
        .output()
        .expect("runs");
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert_eq!(out.status.code(), Some(2), "{stderr}");
    assert!(stderr.contains("no GPU adapter found") && stderr.contains("--renderer cpu"), "{stderr}");
    assert!(!dir.path().join("final.glb").exists(), "nothing is simulated");
}

#[test]
fn an_unknown_renderer_is_refused() {
    let out = mandoline()
        .arg(common::root("scenes/cucumber.ron"))
        .args(["--renderer", "tpu"])
        .output()
        .expect("runs");
    assert_eq!(out.status.code(), Some(2));
    assert!(String::from_utf8_lossy(&out.stderr).contains("use auto, gpu or cpu"));
}
