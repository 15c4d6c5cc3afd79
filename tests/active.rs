//! `mandoline active` at tiny sizes (32x64 images, a tiny compositing
//! network, a few rounds): every criterion writes the same data set and the
//! same weights whatever `--jobs` is; a run killed part-way (by hand in
//! the middle of a round, and by SIGKILL through the binary) resumes and
//! ends with the bytes of an uninterrupted run; and an ensemble's
//! disagreement scores inputs unlike its training data above its training
//! inputs.

use mandoline::engine::render::RendererChoice;
use mandoline::lab::active::{ActiveOptions, ActiveSpec, active, disagreement};
use mandoline::learn::train::{Pairs, load_model};
use std::path::{Path, PathBuf};
use std::process::Command;

const GENERATE: &str = r#"Generate(
    name: "tiny_active",
    samples: 1,
    camera: (resolution: (height: 32, width: 64)),
    physics: (dt: 0.008333333, sleep_time: 0.15),
    manipulation_ranges: (x: (-0.19, 0.19), y: (-0.12, 0.12), z: (0.0, 0.1), roll: (-0.5, 0.5),
        pitch: (-0.1, 0.1), yaw: (-1.5708, 1.5708), a: (-0.02, 0.02), b: (-0.03, 0.03)),
    earlier_cuts: (0, 1),
    settle_seconds: 1.0,
)"#;

const TRAIN: &str = r#"Train(
    name: "tiny_active",
    data: "replaced by the run's",
    out: "replaced by the run's",
    network: Compose((height: 32, width: 64, channels: [8, 12, 16])),
    loss_weights: (change: 10.0),
    batch_size: 4,
    learning_rate: 0.001,
    max_steps: 1,
)"#;

/// A run's config in `dir` (beside its generation and training configs).
fn config(dir: &Path, name: &str, criterion: &str, rounds: u64, steps: u64) -> PathBuf {
    std::fs::write(dir.join("generate.ron"), GENERATE).expect("write");
    std::fs::write(dir.join("train.ron"), TRAIN).expect("write");
    let text = format!(
        r#"Active(
    name: "{name}",
    generate: "generate.ron",
    train: "train.ron",
    criterion: {criterion},
    random_fraction: 0.25,
    rounds: {rounds},
    pool: 8,
    per_round: 4,
    steps_per_round: {steps},
    seed: 5,
    cem: (population: 8, elites: 2, iterations: 2),
)"#
    );
    let path = dir.join(format!("{name}.ron"));
    std::fs::write(&path, text).expect("write");
    path
}

fn run(config: &Path, out: &Path, jobs: usize, stop_after: Option<u64>) {
    let spec = ActiveSpec::load(config).unwrap_or_else(|e| panic!("{e}"));
    let opts = ActiveOptions { out: out.to_path_buf(), jobs, renderer: RendererChoice::Cpu, stop_after };
    active(&spec, &opts, &mut |_| {}).unwrap_or_else(|e| panic!("{e}"));
}

/// The files whose bytes a run fixes: the data set and every network's
/// weights after the last round. (burn writes Adam's state in the order of
/// a hash map, so `optim.bpk` differs in its bytes between processes; a
/// resumed run reads it, and its later weights show it held the same
/// state.)
fn fixed_files(out: &Path, rounds: u64, heads: usize) -> Vec<String> {
    let mut files: Vec<String> = vec!["data/manifest.json".into()];
    for r in 0..rounds {
        files.push(format!("data/shard-{r:05}.safetensors"));
        files.push(format!("data/shard-{r:05}.safetensors.json"));
    }
    let last = format!("checkpoints/round-{:05}", rounds - 1);
    files.push(format!("{last}/model/model.bpk"));
    for k in 1..heads {
        files.push(format!("{last}/head-{k}/model.bpk"));
    }
    for f in &files {
        assert!(out.join(f).is_file(), "{} is missing", out.join(f).display());
    }
    files
}

fn assert_same(a: &Path, b: &Path, files: &[String], what: &str) {
    for f in files {
        let (x, y) = (std::fs::read(a.join(f)).expect("read"), std::fs::read(b.join(f)).expect("read"));
        assert!(x == y, "{what}: {f} differs");
    }
}

#[test]
fn every_criterion_is_the_same_across_jobs_and_resumes_after_a_kill_mid_round() {
    let tmp = tempfile::tempdir().expect("tmp");
    for (name, criterion, heads) in [
        ("random", "Random", 1),
        ("error", "Error", 1),
        ("progress", "Progress", 1),
        ("progress-probe", "Progress,\n    progress_probe: 6", 1),
        ("ensemble", "Disagreement(heads: 3)", 3),
        ("policy", "OnPolicy", 1),
    ] {
        let cfg = config(tmp.path(), name, criterion, 3, 3);
        let one = tmp.path().join(format!("{name}-jobs1"));
        let three = tmp.path().join(format!("{name}-jobs3"));
        run(&cfg, &one, 1, None);
        run(&cfg, &three, 3, None);
        let files = fixed_files(&one, 3, heads);
        assert_same(&one, &three, &files, &format!("{name}, --jobs 1 and 3"));
        let log = std::fs::read_to_string(one.join("rounds.csv")).expect("log");
        assert_eq!(log.lines().count(), 4, "{log}");
        assert!(log.lines().nth(3).is_some_and(|l| l.starts_with("2,") && l.contains(",12,4,")), "{log}");
        if name.starts_with("progress") {
            // Every round records its regions; the samples chosen from them
            // are the round's samples beside its random share (round 0: all).
            let text = std::fs::read_to_string(one.join("rounds.json")).expect("rounds.json");
            let records: Vec<serde_json::Value> = serde_json::from_str(&text).expect("json");
            for (r, rec) in records.iter().enumerate() {
                let regions = rec["regions"].as_array().unwrap_or_else(|| panic!("round {r}: no regions"));
                assert!(!regions.is_empty(), "round {r}: no regions");
                let chosen: u64 = regions.iter().filter_map(|x| x["chosen"].as_u64()).sum();
                let random = if r == 0 { 0 } else { rec["random"].as_u64().expect("random") };
                assert_eq!(chosen, rec["added"].as_u64().expect("added") - random, "round {r}: {rec}");
                // With a probe every round measures the same probe samples.
                let probe: u64 = regions.iter().filter_map(|x| x["probe"].as_u64()).sum();
                let want = if name == "progress-probe" { probe > 0 && probe <= 6 } else { probe == 0 };
                assert!(want, "round {r}: probe {probe}: {rec}");
            }
            if name == "progress-probe" {
                let counts = |rec: &serde_json::Value| -> Vec<(String, u64)> {
                    let regions = rec["regions"].as_array().cloned().unwrap_or_default();
                    regions
                        .iter()
                        .filter(|x| x["probe"].as_u64().is_some())
                        .map(|x| {
                            (x["region"].as_str().unwrap_or("").to_string(), x["probe"].as_u64().unwrap_or(0))
                        })
                        .collect()
                };
                assert!(records.iter().all(|rec| counts(rec) == counts(&records[0])), "{text}");
            }
        }

        // Killed in round 1: its shard and a checkpoint half written, a
        // round record and a temporary file left behind; state.json still
        // says 1 round is finished.
        let killed = tmp.path().join(format!("{name}-killed"));
        run(&cfg, &killed, 2, Some(1));
        std::fs::write(killed.join("data/shard-00001.safetensors"), b"half a shard").expect("write");
        std::fs::write(killed.join("data/shard-00001.safetensors.json"), b"{").expect("write");
        std::fs::write(killed.join("data/shard-00001.safetensors.4242.tmp"), b"x").expect("write");
        let half = killed.join("checkpoints/round-00001/model.new");
        std::fs::create_dir_all(&half).expect("mkdir");
        std::fs::write(half.join("model.bpk"), b"half").expect("write");
        let log = killed.join("rounds.json");
        let mut records: Vec<serde_json::Value> =
            serde_json::from_str(&std::fs::read_to_string(&log).expect("log")).expect("json");
        records.push(records[0].clone());
        std::fs::write(&log, serde_json::to_string(&records).expect("json")).expect("write");
        run(&cfg, &killed, 2, None);
        assert_same(&one, &killed, &files, &format!("{name}, resumed"));
        assert!(!killed.join("data/shard-00001.safetensors.4242.tmp").exists(), "stale temporary kept");
        let resumed_log = std::fs::read_to_string(killed.join("rounds.csv")).expect("log");
        assert_eq!(resumed_log.lines().count(), 4, "{resumed_log}");
    }
}

#[test]
fn a_run_killed_by_sigkill_resumes_to_the_same_bytes() {
    let tmp = tempfile::tempdir().expect("tmp");
    let cfg = config(tmp.path(), "sigkill", "Disagreement(heads: 3)", 5, 4);
    let whole = tmp.path().join("whole");
    run(&cfg, &whole, 2, None);
    let out = tmp.path().join("killed");
    let bin = env!("CARGO_BIN_EXE_mandoline");
    let args = |out: &Path| {
        let mut c = Command::new(bin);
        c.args(["active", "-q", "--jobs", "2", "--renderer", "cpu", "--out"]).arg(out).arg(&cfg);
        c
    };
    let mut child = args(&out).spawn().expect("spawns");
    let started = std::time::Instant::now();
    // Kill it once a round is finished, in the middle of a later one.
    while !std::fs::read_to_string(out.join("state.json")).is_ok_and(|s| !s.contains("\"rounds\": 0")) {
        assert!(started.elapsed().as_secs() < 120, "no round finished in 2 minutes");
        std::thread::sleep(std::time::Duration::from_millis(5));
    }
    std::thread::sleep(std::time::Duration::from_millis(150));
    child.kill().expect("kill");
    let _ = child.wait();
    let state = std::fs::read_to_string(out.join("state.json")).expect("state");
    let status = args(&out).status().expect("runs");
    assert!(status.success(), "resumed run failed: {status}");
    let files = fixed_files(&whole, 5, 3);
    assert_same(&whole, &out, &files, &format!("killed at {state}, then resumed"));
}

#[test]
fn disagreement_scores_inputs_unlike_the_training_data_above_training_inputs() {
    let tmp = tempfile::tempdir().expect("tmp");
    let cfg = config(tmp.path(), "unlike", "Disagreement(heads: 3)", 2, 40);
    let out = tmp.path().join("run");
    run(&cfg, &out, 2, None);
    let device = burn::prelude::Device::flex();
    let loaded: Vec<_> = ["model", "head-1", "head-2"]
        .iter()
        .map(|h| load_model(&out.join("checkpoints/round-00001").join(h), &device).expect("loads"))
        .collect();
    let depth = loaded[0].1.depth();
    let heads: Vec<_> = loaded.into_iter().map(|(model, _, _)| model).collect();
    let data = mandoline::engine::dataset::Dataset::open(out.join("data")).expect("opens");
    let mut seen = Pairs { height: 32, width: 64, ..Default::default() };
    for s in data.samples(None) {
        seen.push(&s.expect("sample"), &depth).expect("push");
    }
    assert_eq!(seen.len(), 8);
    // Unlike anything trained on: the same scenes upside down, in the
    // colours' negative, cut at the far corner of the box.
    let mut unlike = seen.clone();
    let plane = 32 * 64;
    for state in unlike.pre.chunks_mut(4 * plane) {
        for c in 0..4 {
            let ch = &mut state[c * plane..(c + 1) * plane];
            ch.reverse();
            if c < 3 {
                ch.iter_mut().for_each(|v| *v = 1.0 - *v);
            }
        }
    }
    unlike.manipulation.iter_mut().enumerate().for_each(|(i, m)| *m = if i % 2 == 0 { 1.0 } else { -1.0 });
    let refs: Vec<_> = heads.iter().collect();
    let mean = |v: Vec<f64>| v.iter().sum::<f64>() / v.len() as f64;
    let on_seen = mean(disagreement(&refs, &seen, &device));
    let on_unlike = mean(disagreement(&refs, &unlike, &device));
    assert!(
        on_unlike > on_seen,
        "disagreement {on_unlike:e} on unlike inputs, {on_seen:e} on training inputs"
    );
}

#[test]
fn the_shipped_configs_load_and_a_bad_field_is_named() {
    let dir = Path::new(env!("CARGO_MANIFEST_DIR")).join("configs/active");
    let mut n = 0;
    for e in std::fs::read_dir(&dir).expect("configs/active") {
        let path = e.expect("entry").path();
        if path.extension().is_some_and(|x| x == "ron") {
            ActiveSpec::load(&path).unwrap_or_else(|e| panic!("{}: {e}", path.display()));
            n += 1;
        }
    }
    assert!(n >= 4, "{n} configs in configs/active");
    let tmp = tempfile::tempdir().expect("tmp");
    let good =
        std::fs::read_to_string(config(tmp.path(), "bad", "Disagreement(heads: 3)", 2, 1)).expect("read");
    for (from, to, field) in [
        ("heads: 3", "heads: 7", "criterion.heads"),
        ("per_round: 4", "per_round: 9", "per_round"),
        ("random_fraction: 0.25", "random_fraction: 1.5", "random_fraction"),
        ("steps_per_round: 1", "steps_per_round: 0", "steps_per_round"),
        ("seed: 5,", "seed: 5, progress_probe: 8,", "progress_probe"),
    ] {
        let path = tmp.path().join("bad.ron");
        std::fs::write(&path, good.replace(from, to)).expect("write");
        let e = ActiveSpec::load(&path).expect_err("refused");
        assert_eq!(e.exit_kind(), mandoline::core::exit::ExitKind::BadInput, "{e}");
        assert!(e.to_string().contains(field) && e.to_string().contains("bad.ron"), "{e}");
    }
}

#[test]
fn a_held_out_set_is_judged_and_planned_after_every_round() {
    let dir = tempfile::tempdir().expect("tmp");
    // A first run's data set is the second's held-out set.
    let first = config(dir.path(), "first", "Random", 1, 1);
    run(&first, &dir.path().join("first"), 2, None);
    let problems = mandoline::engine::dataset::Dataset::open(dir.path().join("first/data"))
        .expect("the run's data set opens")
        .verify();
    assert!(problems.is_empty(), "verify: {problems:?}");
    let second = config(dir.path(), "second", "Random", 1, 2);
    let text = std::fs::read_to_string(&second).expect("read").replace(
        "\n)",
        "\n    test: (data: \"first/data\", split: Train, limit: 2, expected: \"1:2\", plans: 2),\n)",
    );
    std::fs::write(&second, text).expect("write");
    run(&second, &dir.path().join("second"), 2, None);
    let csv = std::fs::read_to_string(dir.path().join("second/rounds.csv")).expect("rounds.csv");
    let mut lines = csv.lines();
    let header: Vec<&str> = lines.next().expect("a header").split(',').collect();
    let row: Vec<&str> = lines.next().expect("a row").split(',').collect();
    let col = |name: &str| row[header.iter().position(|h| *h == name).expect(name)];
    assert_eq!(col("test_judged"), "2", "{csv}");
    assert_eq!(col("test_plans"), "2", "{csv}");
    let success: f64 = col("test_plan_success").parse().expect("a fraction");
    assert!((0.0..=1.0).contains(&success), "{csv}");
}
