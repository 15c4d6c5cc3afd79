//! Helpers shared by the integration tests.
#![allow(dead_code)]

use mandoline::core::scene::Scene;
use mandoline::engine::run::{RunReport, SceneRun};
use std::path::{Path, PathBuf};

/// A file under the crate root.
pub fn root(rel: &str) -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join(rel)
}

/// Loads a shipped scene.
pub fn scene(name: &str) -> Scene {
    Scene::load(root(&format!("scenes/{name}.ron"))).unwrap_or_else(|e| panic!("{e}"))
}

/// Runs a scene to the end of its script, exporting into a fresh temp dir.
pub fn run(scene: Scene) -> (RunReport, tempfile::TempDir) {
    let dir = tempfile::tempdir().expect("temp dir");
    let report = SceneRun::new(scene, dir.path()).run(|_, _| {}).unwrap_or_else(|e| panic!("{e}"));
    (report, dir)
}

/// A minimal valid scene in RON with `ingredient` and `script` spliced in.
pub fn scene_text(ingredient: &str, script: &str) -> String {
    format!(
        "Scene(\n    name: \"t\",\n    ingredients: [\n        {ingredient}\n    ],\n    script: [\n        {script}\n    ],\n)\n"
    )
}

/// A cucumber ingredient in RON.
pub const CUCUMBER: &str = "(shape: Cucumber(length: 0.2, radius: 0.02), skin: (0.2, 0.4, 0.1), flesh: (0.8, 0.9, 0.6), pose: (x: 0.0, y: 0.0, yaw: 0.0)),";
