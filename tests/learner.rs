//! The steppable learner on a tiny generated data set and tiny networks:
//! `train` is a loop over `Learner::step` (a hand loop on the same batches
//! gives its weights and losses bit for bit, and a learner resumed from its
//! checkpoint goes on as the hand one does), and a training config's
//! relative paths are taken from its own folder.

use burn::module::{Module, ModuleVisitor, Param};
use burn::prelude::*;
use mandoline::engine::dataset::{Dataset, GenerateConfig};
use mandoline::engine::render::RendererChoice;
use mandoline::lab::generate::{GenerateOptions, ShardSelection, generate};
use mandoline::learn::model::Network;
use mandoline::learn::train::{
    Learner, StepBatch, TrainConfig, TrainError, TrainOptions, load_model, load_splits, train,
};
use std::path::Path;
use std::process::Command;
use std::sync::OnceLock;

/// 24 samples at 16x32, single and sequential cuts.
const DATA: &str = r#"Generate(
    name: "tiny_learner",
    seed: 11,
    samples: 24,
    shard_size: 12,
    camera: (resolution: (height: 16, width: 32)),
    physics: (dt: 0.008333333, sleep_time: 0.15),
    manipulation_ranges: (x: (-0.19, 0.19), y: (-0.12, 0.12), z: (0.0, 0.1), roll: (-0.5, 0.5),
        pitch: (-0.1, 0.1), yaw: (-1.5708, 1.5708), a: (-0.02, 0.02), b: (-0.03, 0.03)),
    earlier_cuts: (0, 1),
    settle_seconds: 1.0,
)"#;

/// The data set, made once for every test of this file.
fn data() -> &'static Path {
    static DIR: OnceLock<tempfile::TempDir> = OnceLock::new();
    DIR.get_or_init(|| {
        let dir = tempfile::tempdir().expect("tmp");
        let cfg = GenerateConfig::parse(DATA, "tiny_learner.ron").expect("valid");
        let opts = GenerateOptions {
            out_dir: dir.path().to_path_buf(),
            jobs: 2,
            shard: ShardSelection::default(),
            renderer: RendererChoice::Cpu,
            preview_samples: 0,
        };
        generate(&cfg, DATA, &opts, &|_| {}).expect("generates");
        dir
    })
    .path()
}

/// The networks at the tiny sizes: the paper's, the compositing one with a
/// cosine schedule, and with mirror augmentation.
const NETWORKS: [&str; 3] = [
    "model: (height: 16, width: 32, channels: [8, 8, 16, 16], strides: [1, 2, 2, 2], manipulation_layers: 2)",
    "network: Compose((height: 16, width: 32, channels: [8, 12, 16])), loss_weights: (change: 10.0),
    lr_schedule: Cosine(warmup_steps: 2, final_fraction: 0.1)",
    "network: Compose((height: 16, width: 32, channels: [8, 12, 16])), loss_weights: (change: 10.0), mirror: true",
];

fn config_text(data: &str, out: &str, network: &str, max_steps: u64) -> String {
    format!(
        r#"Train(
    name: "tiny",
    data: "{data}",
    out: "{out}",
    seed: 3,
    {network},
    batch_size: 4,
    learning_rate: 0.001,
    max_steps: {max_steps},
    validate_every: 3,
)"#
    )
}

/// Every parameter's values as bits, in the module's order.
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
    assert!(c.0.len() > 4 && c.0.iter().all(|p| !p.is_empty()), "no weights seen");
    c.0
}

/// The losses of the train rows of a run's `losses.csv` as written.
fn train_losses(run: &Path) -> Vec<String> {
    let text = std::fs::read_to_string(run.join("losses.csv")).expect("csv");
    text.lines()
        .filter(|l| l.contains(",train,"))
        .map(|l| l.split(',').skip(3).take(4).collect::<Vec<_>>().join(","))
        .collect()
}

#[test]
fn train_is_a_loop_over_learner_steps_bit_for_bit() {
    let tmp = tempfile::tempdir().expect("tmp");
    for (k, network) in NETWORKS.iter().enumerate() {
        let out = tmp.path().join(format!("run{k}"));
        let text = config_text(&data().display().to_string(), &out.display().to_string(), network, 6);
        let cfg = TrainConfig::parse(&text, "tiny.ron").unwrap_or_else(|e| panic!("{e}"));
        let report = train(&cfg, &text, &TrainOptions { fresh: true }, &mut |_| {}).expect("trains");
        assert_eq!(report.steps, 6);

        // The same steps by hand, on the batches the learner draws.
        let device = cfg.device.device().expect("flex").autodiff();
        let data = Dataset::open(&cfg.data).expect("opens");
        let net = cfg.network_config(&data).expect("network");
        let (train_set, _) = load_splits(&cfg, &data, &net).expect("splits");
        let mut hand = Learner::new(&cfg, &net, &device).expect("learner");
        let mut losses = Vec::new();
        for step in 1..=6 {
            let (_, idx) = hand.next_batch(train_set.len());
            let r = hand.step(StepBatch::new(&train_set, &idx)).expect("steps");
            assert_eq!(r.step, step);
            assert!(r.seconds > 0.0 && r.learning_rate > 0.0);
            let l = r.losses;
            losses.push(format!("{},{},{},{}", l.loss_s, l.loss_c, l.loss_r, l.total));
        }
        assert_eq!(losses, train_losses(&out), "the losses differ: {network}");
        let (trained, _, _) = load_model(&out.join("last"), &device).expect("loads");
        assert_eq!(weights(hand.model()), weights(&trained), "the weights differ: {network}");

        // Resumed from train's checkpoint, the learner goes on as the hand
        // one does: the optimiser's state came back too.
        let (mut resumed, info) =
            Learner::resume(&out, &cfg, &net, &device).expect("resumes").expect("a checkpoint");
        assert_eq!((resumed.steps(), info.step), (6, 6));
        for _ in 0..2 {
            let (_, idx) = hand.next_batch(train_set.len());
            assert_eq!(resumed.next_batch(train_set.len()).1, idx);
            let a = hand.step(StepBatch::new(&train_set, &idx)).expect("steps");
            let b = resumed.step(StepBatch::new(&train_set, &idx)).expect("steps");
            assert_eq!(a.losses, b.losses, "{network}");
        }
        assert_eq!(weights(hand.model()), weights(resumed.model()), "resumed weights differ: {network}");

        // Saved and loaded, it is the same learner.
        let saved = tmp.path().join(format!("saved{k}"));
        hand.save(&saved, &hand.checkpoint_info(&text, None)).expect("saves");
        let (loaded, info) = Learner::load(&saved, &cfg, &net, &device).expect("loads");
        assert_eq!((loaded.steps(), info.step), (8, 8));
        assert_eq!(weights(loaded.model()), weights(hand.model()));
    }
}

#[test]
fn a_bad_batch_is_an_error_not_a_panic() {
    let tmp = tempfile::tempdir().expect("tmp");
    let out = tmp.path().join("run");
    let text = config_text(&data().display().to_string(), &out.display().to_string(), NETWORKS[0], 6);
    let cfg = TrainConfig::parse(&text, "tiny.ron").expect("valid");
    let device = cfg.device.device().expect("flex").autodiff();
    let data = Dataset::open(&cfg.data).expect("opens");
    let net = cfg.network_config(&data).expect("network");
    let (train_set, _) = load_splits(&cfg, &data, &net).expect("splits");
    let mut learner = Learner::new(&cfg, &net, &device).expect("learner");
    for idx in [vec![], vec![0, train_set.len()]] {
        let e = learner.step(StepBatch::new(&train_set, &idx)).expect_err("a bad batch");
        assert!(matches!(e, TrainError::BadBatch { .. }), "{e}");
    }
    assert_eq!(learner.steps(), 0, "a refused batch took a step");
    assert!(Learner::resume(&out, &cfg, &net, &device).expect("no error").is_none());
}

#[test]
fn a_config_finds_its_paths_relative_to_its_own_folder() {
    let tmp = tempfile::tempdir().expect("tmp");
    // The data set beside a folder of configs, and a working directory
    // elsewhere.
    let data_dir = tmp.path().join("data");
    std::fs::create_dir_all(&data_dir).expect("mkdir");
    for entry in std::fs::read_dir(data()).expect("data") {
        let p = entry.expect("entry").path();
        std::fs::copy(&p, data_dir.join(p.file_name().expect("name"))).expect("copy");
    }
    let configs = tmp.path().join("configs/train");
    let elsewhere = tmp.path().join("elsewhere");
    std::fs::create_dir_all(&configs).expect("mkdir");
    std::fs::create_dir_all(&elsewhere).expect("mkdir");
    let cfg_path = configs.join("tiny.ron");
    std::fs::write(&cfg_path, config_text("../../data", "../../runs/tiny", NETWORKS[0], 1)).expect("write");

    let (cfg, _) = TrainConfig::load(&cfg_path).expect("loads");
    assert_eq!(cfg.data, configs.join("../../data"));
    assert_eq!(cfg.out, configs.join("../../runs/tiny"));
    let o = Command::new(env!("CARGO_BIN_EXE_mandoline"))
        .current_dir(&elsewhere)
        .args(["train", "-q"])
        .arg(&cfg_path)
        .output()
        .expect("runs");
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    assert!(tmp.path().join("runs/tiny/last/model.bpk").is_file(), "the run is not beside the data");
    assert!(!elsewhere.join("runs").exists() && !elsewhere.join("../../runs").exists());

    // A missing path is named with its config file, its field and the path
    // as resolved.
    let good = config_text("../../data", "../../runs/tiny", NETWORKS[0], 1);
    for (field, rel) in [
        ("data", "../data"),
        ("negatives", "negs"),
        ("expected_targets", "../spread"),
        ("init_from", "../../none"),
    ] {
        let text = if field == "data" {
            good.replace("../../data", rel)
        } else {
            good.replace("seed: 3,", &format!("seed: 3, {field}: \"{rel}\","))
        };
        std::fs::write(&cfg_path, &text).expect("write");
        let (cfg, _) = TrainConfig::load(&cfg_path).expect("parses");
        let e = train(&cfg, &text, &TrainOptions { fresh: true }, &mut |_| {}).expect_err("missing");
        let msg = e.to_string();
        let resolved = configs.join(rel);
        for needle in [cfg_path.display().to_string(), format!(": {field}: "), resolved.display().to_string()]
        {
            assert!(msg.contains(&needle), "{needle} not named in: {msg}");
        }
        let o = Command::new(env!("CARGO_BIN_EXE_mandoline"))
            .current_dir(&elsewhere)
            .args(["train", "-q"])
            .arg(&cfg_path)
            .output()
            .expect("runs");
        let err = String::from_utf8_lossy(&o.stderr);
        assert_eq!(o.status.code(), Some(2), "{field}: {err}");
        assert!(err.contains(&resolved.display().to_string()), "{err}");
    }
}

/// `path` with `.` and `..` taken out, as written (no file system look-up).
fn lexical(path: &Path) -> std::path::PathBuf {
    let mut out = std::path::PathBuf::new();
    for c in path.components() {
        match c {
            std::path::Component::CurDir => {}
            std::path::Component::ParentDir => {
                out.pop();
            }
            c => out.push(c),
        }
    }
    out
}

#[test]
fn the_shipped_configs_paths_lead_where_they_did_from_the_repository_root() {
    let root = Path::new(env!("CARGO_MANIFEST_DIR"));
    let beside = root.parent().expect("the clone's folder");
    let mut seen = 0;
    for dir in ["configs/train", "docs/experiments/configs"] {
        for entry in std::fs::read_dir(root.join(dir)).expect("configs") {
            let path = entry.expect("entry").path();
            let name = path.file_name().and_then(|n| n.to_str()).unwrap_or_default().to_string();
            if !(name.starts_with("train") && name.ends_with(".ron")) {
                continue;
            }
            let (cfg, _) = TrainConfig::load(&path).unwrap_or_else(|e| panic!("{e}"));
            let mut paths = cfg.input_paths();
            paths.push(("out", cfg.out.as_path()));
            for (field, p) in paths {
                let p = lexical(p);
                let ok = ["data", "runs"]
                    .iter()
                    .any(|d| p.starts_with(beside.join(d)) || p.starts_with(root.join(d)))
                    || p.starts_with(root.join("assets/models"));
                assert!(ok, "{name}: {field} leads to {}", p.display());
            }
            seen += 1;
        }
    }
    assert!(seen >= 17, "{seen} configs");
}
