//! The embedding examples run at tiny sizes (`cargo test` builds them
//! beside the test binaries).

use std::path::PathBuf;
use std::process::Command;

/// `target/<profile>/examples/<name>`, built by `cargo test`.
fn example(name: &str) -> PathBuf {
    let exe = std::env::current_exe().expect("the test binary's path");
    let profile = exe.parent().and_then(|deps| deps.parent()).expect("target/<profile>/deps");
    profile.join("examples").join(name)
}

#[test]
fn online_learning_learns_as_it_cuts() {
    let out = Command::new(example("online_learning")).arg("2").output().expect("the example runs");
    let text = String::from_utf8_lossy(&out.stdout);
    assert!(out.status.success(), "{text}\n{}", String::from_utf8_lossy(&out.stderr));
    assert!(text.contains("learner: 40 training steps"), "{text}");
    let losses: Vec<f64> = text
        .lines()
        .find_map(|l| l.strip_prefix("loss: first "))
        .map(|l| l.split(", last ").filter_map(|v| v.trim().parse().ok()).collect())
        .unwrap_or_default();
    assert_eq!(losses.len(), 2, "{text}");
    assert!(losses[1] < losses[0], "the loss did not fall: {text}");
}

#[test]
fn embed_planner_plans_with_the_default_model_and_executes() {
    let out = Command::new(example("embed_planner")).args(["cem", "4"]).output().expect("the example runs");
    let text = String::from_utf8_lossy(&out.stdout);
    assert!(out.status.success(), "{text}\n{}", String::from_utf8_lossy(&out.stderr));
    for line in [
        "model: assets/models/default",
        "planner: cem",
        "plan:     x",
        "executed: MSE to the goal",
        "timing: planned in",
    ] {
        assert!(text.contains(line), "no {line:?} in:\n{text}");
    }
}
