//! Training, checkpoints and evaluation end to end on a tiny generated data
//! set and a tiny network: a resumed run takes the steps the uninterrupted
//! one takes, the best checkpoint and the figures are written, the
//! evaluation's replay of the simulator reproduces the data exactly, and
//! bad configs are named.

use mandoline::engine::dataset::{Dataset, GenerateConfig, Split};

use mandoline::engine::render::RendererChoice;
use mandoline::lab::eval::{Baseline, EvalOptions, Spread, eval_predict};
use mandoline::lab::generate::{GenerateOptions, ShardSelection, generate};
use mandoline::learn::train::{TrainConfig, TrainEvent, TrainOptions, load_model, train};
use std::path::Path;
use std::process::Command;
use std::sync::OnceLock;

/// 40 samples at 16x32, single and sequential cuts.
const DATA: &str = r#"Generate(
    name: "tiny_train",
    seed: 5,
    samples: 40,
    shard_size: 20,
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
        let cfg = GenerateConfig::parse(DATA, "tiny_train.ron").expect("valid");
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

/// The paper network at the tiny sizes.
const PAPER: &str =
    "model: (height: 16, width: 32, channels: [8, 8, 16, 16], strides: [1, 2, 2, 2], manipulation_layers: 2)";
/// The compositing network at the tiny sizes, with the change-weighted loss.
const COMPOSE: &str = "network: Compose((height: 16, width: 32, channels: [8, 12, 16])),
    loss_weights: (change: 10.0)";
/// The same with mirror augmentation.
const COMPOSE_MIRROR: &str = "network: Compose((height: 16, width: 32, channels: [8, 12, 16])),
    loss_weights: (change: 10.0),
    mirror: true";

fn config(out: &Path, max_steps: u64) -> String {
    config_of(out, max_steps, PAPER)
}

fn config_of(out: &Path, max_steps: u64, network: &str) -> String {
    format!(
        r#"Train(
    name: "tiny",
    data: "{}",
    out: "{}",
    seed: 3,
    {network},
    batch_size: 4,
    learning_rate: 0.001,
    max_steps: {max_steps},
    validate_every: 3,
)"#,
        data().display(),
        out.display()
    )
}

fn run(text: &str, fresh: bool) -> mandoline::learn::train::TrainReport {
    let cfg = TrainConfig::parse(text, "tiny.ron").unwrap_or_else(|e| panic!("{e}"));
    let mut validations = 0;
    let report = train(&cfg, text, &TrainOptions { fresh }, &mut |e| {
        if let TrainEvent::Validated { .. } = e {
            validations += 1;
        }
    })
    .unwrap_or_else(|e| panic!("{e}"));
    assert!(validations >= 1, "no validation ran");
    report
}

/// `mandoline eval-plan ARGS` on the tiny data set, its JSON report
/// (written to `json`).
fn eval_plan_json(args: &[&str], json: &Path) -> serde_json::Value {
    let o = Command::new(env!("CARGO_BIN_EXE_mandoline"))
        .arg("eval-plan")
        .args(args)
        .arg("--data")
        .arg(data())
        .arg("--json")
        .arg(json)
        .output()
        .expect("runs");
    assert!(o.status.success(), "{args:?}: {}", String::from_utf8_lossy(&o.stderr));
    serde_json::from_str(&std::fs::read_to_string(json).expect("json")).expect("json")
}

fn csv_rows(dir: &Path) -> Vec<String> {
    let text = std::fs::read_to_string(dir.join("losses.csv")).expect("csv");
    // Wall times differ from run to run: compare everything else.
    text.lines().map(|l| l.rsplit_once(',').map_or(l, |(a, _)| a).to_string()).collect()
}

fn predictions(run: &Path, sub: &str) -> Vec<u32> {
    use burn::prelude::*;
    let device = Device::flex();
    let (model, cfg, _) = load_model(&run.join(sub), &device).expect("loads");
    let data = Dataset::open(data()).expect("opens");
    let [h, w] = cfg.image_size();
    let pairs = mandoline::learn::train::Pairs::load(&data, Split::Train, h, w, &cfg.depth()).expect("loads");
    let idx: Vec<usize> = (0..4).collect();
    mandoline::lab::eval::predict_states(&model, &pairs, &idx, &device)
        .into_iter()
        .flatten()
        .map(f32::to_bits)
        .collect()
}

#[test]
fn a_resumed_run_takes_the_steps_of_the_uninterrupted_one() {
    for network in [PAPER, COMPOSE, COMPOSE_MIRROR] {
        let tmp = tempfile::tempdir().expect("tmp");
        let (whole, split) = (tmp.path().join("whole"), tmp.path().join("split"));
        let a = run(&config_of(&whole, 6, network), true);
        assert_eq!((a.steps, a.steps_this_run, a.resumed_from), (6, 6, 0));
        let b1 = run(&config_of(&split, 4, network), true);
        assert_eq!(b1.steps, 4);
        let b2 = run(&config_of(&split, 6, network), false);
        assert_eq!((b2.steps, b2.steps_this_run, b2.resumed_from), (6, 2, 4));
        // The same losses at every step (the split run also validated at its stop, step 4).
        let train_rows =
            |d: &Path| csv_rows(d).into_iter().filter(|r| !r.contains(",validation,")).collect::<Vec<_>>();
        assert_eq!(train_rows(&whole), train_rows(&split), "the loss logs differ: {network}");
        assert_eq!(
            predictions(&whole, "last"),
            predictions(&split, "last"),
            "resumed weights differ: {network}"
        );
    }
    let tmp = tempfile::tempdir().expect("tmp");
    let whole = tmp.path().join("whole");
    run(&config(&whole, 6), true);
    // Everything a run leaves behind.
    for f in ["best/model.bpk", "best/model.json", "best/checkpoint.json", "last/optim.bpk", "train.ron"] {
        assert!(whole.join(f).is_file(), "{f} missing");
    }
    let png = image::open(whole.join("loss_curve.png")).expect("loss curve is a PNG");
    assert_eq!((png.width(), png.height()), (960, 540));
    let info: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(whole.join("best/checkpoint.json")).expect("json"))
            .expect("json");
    assert_eq!(info["seed"], 3);
    assert!(info["best_validation"]["loss_s"].as_f64().is_some_and(f64::is_finite));
    // The CSV has one train row per step and a validation row every 3 steps.
    let rows = csv_rows(&whole);
    assert_eq!(rows.iter().filter(|r| r.contains(",train,")).count(), 6);
    assert_eq!(rows.iter().filter(|r| r.contains(",validation,")).count(), 2);
}

#[test]
fn evaluation_replays_the_simulator_exactly_and_counts_every_distractor() {
    let tmp = tempfile::tempdir().expect("tmp");
    let out = tmp.path().join("run");
    run(&config(&out, 3), true);
    let device = burn::prelude::Device::flex();
    let (model, cfg, _) = load_model(&out, &device).expect("loads");
    let data = Dataset::open(data()).expect("opens");
    let spread = Spread { mm: 1.0, n: 2 };
    let opts = EvalOptions {
        split: Split::Train,
        limit: Some(3),
        renderer: RendererChoice::Cpu,
        baselines: vec![Baseline::Truth, Baseline::CopyInitial, Baseline::TruthMean(spread)],
        expected: Some(spread),
        ..Default::default()
    };
    let mut calls = 0;
    let r =
        eval_predict(Some(&model), &cfg, &data, &opts, &device, &mut |_, _| calls += 1).expect("evaluates");
    assert_eq!(r.samples, 3);
    assert_eq!(calls, 3);
    assert_eq!(r.replay_max_mean_abs_diff, 0.0, "the replay must reproduce the stored post-state");
    let left_out: usize = r.distractors_left_out.values().sum();
    assert_eq!(r.distractors_simulated + r.distractors_missed + left_out, 3 * 6, "6 distractors a sample");
    assert_eq!(r.cut_discrimination_1cm.judged + r.samples_without_distractors, 3);
    assert_eq!(r.single_cuts.judged + r.sequential_cuts.judged, r.cut_discrimination_1cm.judged);
    // The |yaw| bands split the judged samples by their cut's yaw.
    let bands = mandoline::lab::eval::YAW_BANDS_RAD;
    assert_eq!(r.by_yaw.iter().map(|b| b.0).collect::<Vec<_>>(), bands.to_vec());
    assert_eq!(r.by_yaw.iter().map(|b| b.1.judged).sum::<usize>(), r.cut_discrimination_1cm.judged);
    assert_eq!(r.by_yaw.iter().map(|b| b.1.correct).sum::<usize>(), r.cut_discrimination_1cm.correct);
    assert_eq!(r.samples_without_distractors, 0, "every tiny sample has distractors, so each is in a band");
    let yaws: Vec<f64> = data
        .samples(Some(Split::Train))
        .take(3)
        .map(|s| {
            mandoline::core::manipulation::Manipulation::from_array(s.expect("sample").meta.cut.expect("cut"))
                .yaw
        })
        .collect();
    for (b, (edge, t)) in r.by_yaw.iter().enumerate() {
        let lower = if b == 0 { -1.0 } else { bands[b - 1] };
        let want = yaws.iter().filter(|y| y.abs() > lower && y.abs() <= *edge).count();
        assert_eq!(t.judged, want, "band up to {edge} rad of yaws {yaws:?}");
    }
    // The ingredient kinds split them by the sample's ingredient.
    let mut kinds = std::collections::BTreeMap::<String, usize>::new();
    for s in data.samples(Some(Split::Train)).take(3) {
        *kinds
            .entry(mandoline::lab::eval::ingredient_kind(&s.expect("sample").meta.ingredient).to_string())
            .or_default() += 1;
    }
    let judged: std::collections::BTreeMap<String, usize> =
        r.by_ingredient.iter().map(|(k, t)| (k.clone(), t.judged)).collect();
    assert_eq!(judged, kinds);
    assert_eq!(r.by_ingredient.values().map(|t| t.correct).sum::<usize>(), r.cut_discrimination_1cm.correct);
    assert!(kinds.keys().all(|k| !k.is_empty() && !k.contains('(')), "{kinds:?}");
    assert!(r.losses.as_ref().is_some_and(|l| l.loss_s.is_finite() && l.loss_s > 0.0));
    // The baselines are judged against the same distractors: the truth is
    // the ceiling under both judgements, the initial state the floor.
    let [truth, copy, mean] = &r.baselines[..] else { panic!("three baselines, got {:?}", r.baselines) };
    assert_eq!(
        (truth.name.as_str(), copy.name.as_str(), mean.name.as_str()),
        ("truth", "copy-initial", "truth-mean:1:2")
    );
    for d in [&truth.whole_image, &truth.blurred] {
        assert_eq!(d.all.judged, r.cut_discrimination_1cm.judged);
        assert_eq!(d.all.correct, d.all.judged, "the truth beats every distractor");
    }
    assert!(copy.whole_image.all.correct < copy.whole_image.all.judged, "copying the initial state fails");
    assert_eq!(copy.whole_image.failed_ids.len(), copy.whole_image.all.judged - copy.whole_image.all.correct);
    assert_eq!(r.blurred.all.judged, r.cut_discrimination_1cm.judged);
    // Against expected outcomes, the mean over the same spread is the
    // expected truth itself, and copying the initial state still fails.
    assert_eq!(r.expected_spread, Some(spread));
    assert_eq!(r.expected.all.judged + r.expected_not_judged, r.cut_discrimination_1cm.judged);
    assert!(mean.expected.all.judged > 0 && mean.not_judged == 0);
    assert_eq!(
        mean.expected.all.correct, mean.expected.all.judged,
        "the expected truth beats every distractor"
    );
    assert!(copy.expected.all.correct < copy.expected.all.judged);
}

#[test]
fn the_commands_write_a_figure_and_report_the_metrics() {
    let tmp = tempfile::tempdir().expect("tmp");
    let out = tmp.path().join("run");
    let cfg_path = tmp.path().join("tiny.ron");
    std::fs::write(&cfg_path, config(&out, 3)).expect("write");
    let bin = env!("CARGO_BIN_EXE_mandoline");
    let t = Command::new(bin).args(["train", "-q"]).arg(&cfg_path).output().expect("runs");
    assert!(t.status.success(), "{}", String::from_utf8_lossy(&t.stderr));
    let fig = tmp.path().join("fig.png");
    let p = Command::new(bin)
        .args(["predict", "--split", "train", "--n", "3", "--model"])
        .arg(&out)
        .arg("--data")
        .arg(data())
        .arg("--out")
        .arg(&fig)
        .output()
        .expect("runs");
    assert!(p.status.success(), "{}", String::from_utf8_lossy(&p.stderr));
    let img = image::open(&fig).expect("a PNG");
    // Three columns of 256x256 tiles (16x32 scaled by 8, RGB above depth), three rows.
    assert_eq!((img.width(), img.height()), (3 * (256 + 6) + 6, 28 + 3 * (256 + 6) + 6));
    let e = Command::new(bin)
        .args(["eval-predict", "-q", "--split", "train", "--limit", "2", "--renderer", "cpu", "--model"])
        .arg(&out)
        .arg("--data")
        .arg(data())
        .output()
        .expect("runs");
    let stdout = String::from_utf8_lossy(&e.stdout);
    assert!(e.status.success(), "{}", String::from_utf8_lossy(&e.stderr));
    for key in [
        "loss_s",
        "loss_c",
        "loss_r",
        "cut discrimination against expected outcomes @1cm (spread 1:8 mm)",
        "cut-discrimination accuracy @1cm against the one stored settle",
    ] {
        assert!(stdout.contains(key), "{key} missing from:\n{stdout}");
    }
    // The headline comes first.
    let headline = stdout.find("against expected outcomes").expect("the headline");
    assert!(headline < stdout.find("against the one stored settle").expect("one settle"), "{stdout}");
    // Simulated baselines, the judgement against expected outcomes and the
    // figure of lost samples (copying the initial state always loses here).
    let lost = tmp.path().join("lost.png");
    let e = Command::new(bin)
        .args(["eval-predict", "-q", "--split", "train", "--limit", "2", "--renderer", "cpu"])
        .args(["--baseline", "copy-initial", "--baseline", "truth-shift:1", "--expected", "1:2", "--model"])
        .arg(&out)
        .arg("--data")
        .arg(data())
        .arg("--figure")
        .arg(&lost)
        .output()
        .expect("runs");
    let stdout = String::from_utf8_lossy(&e.stdout);
    assert!(e.status.success(), "{}", String::from_utf8_lossy(&e.stderr));
    assert!(stdout.contains("expected, spread 1:2 mm") && stdout.contains("truth-shift:1"), "{stdout}");
    assert!(stdout.contains("settle sensitivity (truth-shift:1): median MSE to the truth"), "{stdout}");
    let img = image::open(&lost).expect("a PNG");
    // initial | truth | model | copy-initial | truth-shift:1 | +1 cm | -1 cm; a row per lost sample.
    assert_eq!(img.width(), 7 * (256 + 6) + 6);
    assert!([1, 2].map(|rows| 28 + rows * (256 + 6) + 6).contains(&img.height()), "{}", img.height());
    // Baselines alone need no model; a bad one is refused with exit 2.
    let b = Command::new(bin)
        .args(["eval-predict", "-q", "--split", "train", "--limit", "2", "--renderer", "cpu"])
        .args(["--baseline", "truth", "--baseline", "truth-blur:1", "--no-expected", "--data"])
        .arg(data())
        .output()
        .expect("runs");
    let stdout = String::from_utf8_lossy(&b.stdout);
    assert!(b.status.success(), "{}", String::from_utf8_lossy(&b.stderr));
    assert!(stdout.contains("baselines only") && stdout.contains("truth-blur:1"), "{stdout}");
    let bad = Command::new(bin).args(["eval-predict", "--baseline", "blurry", "--data"]).arg(data()).output();
    assert_eq!(bad.expect("runs").status.code(), Some(2));
}

#[test]
fn negatives_are_the_distractors_and_a_fine_tune_trains_on_them() {
    use mandoline::lab::negatives::{NegativesSpec, make_negatives};
    use mandoline::learn::train::negatives::load_negatives;
    let tmp = tempfile::tempdir().expect("tmp");
    let data_set = Dataset::open(data()).expect("opens");
    let depth = mandoline::learn::model::DepthRange::new();
    let make = |out: &Path, jobs: usize, shifts: &[f64]| {
        let spec = NegativesSpec {
            split: Split::Train,
            limit: Some(6),
            shifts_m: shifts.to_vec(),
            size: [16, 32],
            depth: depth.clone(),
            renderer: RendererChoice::Cpu,
            jobs,
        };
        make_negatives(&data_set, &spec, out, &mut |_, _| {})
    };
    let (a, b) = (tmp.path().join("a"), tmp.path().join("b"));
    let r = make(&a, 1, &[0.01]).expect("makes");
    assert_eq!((r.samples, r.parts_written), (6, 1));
    assert_eq!(r.simulated + r.missed + r.left_out, 6 * 2, "two negatives a sample");
    make(&b, 2, &[0.01]).expect("makes");
    let bytes = |d: &Path| std::fs::read(d.join("part-00000.safetensors")).expect("a part");
    assert_eq!(bytes(&a), bytes(&b), "the same bytes whatever the thread count");
    // A second run keeps the finished part; other settings are refused.
    assert_eq!(make(&a, 2, &[0.01]).expect("resumes").parts_kept, 1);
    let e = make(&a, 1, &[0.02]).expect_err("other shifts");
    assert!(e.to_string().contains("other settings") && e.to_string().contains("negatives.json"), "{e}");
    // Each negative is the re-simulated outcome of the shifted cut, as the
    // evaluation's distractors are.
    let (info, neg) = load_negatives(&a, &data_set, [16, 32], &depth).expect("loads");
    assert_eq!((info.samples, neg.per_sample), (6, 2));
    let cfg = data_set.generate_config().expect("config");
    let samples: Vec<_> = data_set.samples(Some(Split::Train)).take(6).map(|s| s.expect("sample")).collect();
    let mut renderer = Some(
        mandoline::engine::render::create_renderer(RendererChoice::Cpu, Default::default())
            .expect("renderer"),
    );
    for (k, s) in samples.iter().enumerate() {
        assert_eq!(neg.ids[k], s.meta.id);
        let m = mandoline::core::manipulation::Manipulation::from_array(s.meta.cut.expect("the cut"));
        let cut = mandoline::core::manipulation::shifted(&m, -0.01);
        let o = mandoline::lab::generate::resimulate(&cfg, &s.meta, &[cut], &mut renderer).expect("replays");
        let (state, ok) = neg.state(k, 1);
        match &o[0] {
            mandoline::lab::generate::Counterfactual::Outcome(f, _) => {
                let want = mandoline::learn::train::replayed_state(f, 16, 32, &depth).expect("state");
                assert!(ok);
                let worst = want.iter().zip(&state).map(|(x, y)| (x - y).abs()).fold(0.0f32, f32::max);
                assert!(worst < 1e-3, "sample {}: negative differs by {worst}", s.meta.id);
            }
            mandoline::lab::generate::Counterfactual::Missed => assert!(ok),
            mandoline::lab::generate::Counterfactual::Infeasible(..) => assert!(!ok),
        }
    }
    // Expected-outcome targets: each post-state becomes the mean of itself
    // and those of its outcomes that could be made.
    let pairs =
        mandoline::learn::train::Pairs::load_limited(&data_set, Split::Train, 16, 32, &depth, Some(6))
            .expect("pairs");
    let mut expected = pairs.clone();
    let averaged = expected.expect_targets(&neg).expect("covers them");
    assert_eq!(averaged, neg.valid.iter().filter(|v| **v != 0).count());
    for k in 0..6 {
        let mut sum: Vec<f64> = pairs.post_state(k).iter().map(|v| f64::from(*v)).collect();
        let mut n = 1.0;
        for j in 0..2 {
            if let (state, true) = neg.state(k, j) {
                sum.iter_mut().zip(&state).for_each(|(a, v)| *a += f64::from(*v));
                n += 1.0;
            }
        }
        let worst = sum
            .iter()
            .zip(expected.post_state(k))
            .map(|(a, v)| (a / n - f64::from(*v)).abs())
            .fold(0.0, f64::max);
        assert!(worst < 1e-6, "sample {k}: target off by {worst}");
        assert_eq!(pairs.pre_state(k), expected.pre_state(k), "the pre-states stay");
    }
    let mut seven =
        mandoline::learn::train::Pairs::load_limited(&data_set, Split::Train, 16, 32, &depth, Some(7))
            .expect("pairs");
    let e = seven.expect_targets(&neg).expect_err("covers only 6").to_string();
    assert!(e.contains("cover 6 samples") && e.contains("--limit 7"), "{e}");
    // A fine-tune from a trained model on the samples with negatives.
    let base = tmp.path().join("base");
    run(&config_of(&base, 2, COMPOSE), true);
    let tuned = tmp.path().join("tuned");
    let text =
        config_of(&tuned, 2, COMPOSE).replace("change: 10.0", "change: 10.0, margin_negatives: 1.0").replace(
            "validate_every: 3,",
            &format!(
                "validate_every: 3, negatives: \"{}\", expected_targets: \"{}\", init_from: \"{}\",",
                a.display(),
                a.display(),
                base.display()
            ),
        );
    let cfg = TrainConfig::parse(&text, "tuned.ron").unwrap_or_else(|e| panic!("{e}"));
    let mut train_samples = 0;
    train(&cfg, &text, &TrainOptions { fresh: true }, &mut |e| {
        if let TrainEvent::Started { train_samples: n, .. } = e {
            train_samples = *n;
        }
    })
    .unwrap_or_else(|e| panic!("{e}"));
    assert_eq!(train_samples, 6, "only the samples that have negatives");
    // The first step starts from the base model's weights: its loss_s is
    // the base run's last training loss's neighbour, not a fresh net's.
    let first = |d: &Path| -> f64 {
        let text = std::fs::read_to_string(d.join("losses.csv")).expect("csv");
        let row = text.lines().nth(1).expect("a row").to_string();
        row.split(',').nth(3).expect("loss_s").parse().expect("a number")
    };
    let fresh_dir = tmp.path().join("fresh");
    let fresh_text = text
        .replace(&format!("init_from: \"{}\",", base.display()), "")
        .replace(&tuned.display().to_string(), &fresh_dir.display().to_string());
    run(&fresh_text, true);
    assert_ne!(first(&tuned), first(&fresh_dir), "init_from must start from the base weights");
    // The margin against negatives needs them, and says how to make them.
    let no_neg = config_of(&tuned, 2, COMPOSE).replace("change: 10.0", "change: 10.0, margin_negatives: 1.0");
    let e = TrainConfig::parse(&no_neg, "t.ron").expect_err("needs negatives");
    assert!(
        e.to_string().contains("margin_negatives") && e.to_string().contains("mandoline negatives"),
        "{e}"
    );
}

#[test]
fn bad_training_input_is_named_and_exits_2() {
    let tmp = tempfile::tempdir().expect("tmp");
    let out = tmp.path().join("run");
    let good = config(&out, 3);
    let cases = [
        (good.replace("batch_size: 4", "batch_sise: 4"), "tiny.ron:7:"),
        (good.replace("height: 16", "height: 20"), "model.height"),
        (good.replace("learning_rate: 0.001", "learning_rate: -1.0"), "learning_rate"),
        (good.replace("height: 16, width: 32", "height: 32, width: 64"), "16x32"),
        (good.replace(&data().display().to_string(), "/nonexistent/data"), "/nonexistent/data"),
        (good.replace("model: (", "network: Compose(()),\n    model: ("), "both `model` and `network`"),
        (config_of(&out, 3, COMPOSE).replace("[8, 12, 16]", "[8]"), "network.channels"),
        (config_of(&out, 3, COMPOSE).replace("width: 32,", "width: 30,"), "network.width"),
        (config_of(&out, 3, COMPOSE).replace("change: 10.0", "change: -1.0"), "loss_weights"),
        (
            config_of(&out, 3, COMPOSE).replace(
                "max_steps: 3",
                "max_steps: 3, lr_schedule: Cosine(warmup_steps: 5, final_fraction: 0.1)",
            ),
            "lr_schedule",
        ),
        // The tiny data set's board and pieces are about 1.0-1.4 m away: a
        // 3-4 m range clamps them.
        (
            config_of(&out, 3, COMPOSE)
                .replace("channels: [8, 12, 16]", "channels: [8, 12, 16], depth: (near_m: 3.0, far_m: 4.0)"),
            "nearer than the network's depth range 3–4 m",
        ),
    ];
    let bin = env!("CARGO_BIN_EXE_mandoline");
    for (text, needle) in cases {
        let p = tmp.path().join("tiny.ron");
        std::fs::write(&p, &text).expect("write");
        let o = Command::new(bin).args(["train", "-q"]).arg(&p).output().expect("runs");
        let err = String::from_utf8_lossy(&o.stderr);
        assert_eq!(o.status.code(), Some(2), "expected exit 2 for {needle}: {err}");
        assert!(err.contains(needle), "{needle} not named in: {err}");
        assert!(!err.contains("panicked"), "{err}");
    }
    // Negatives for a depth range that is not one.
    for bad in ["0.7,0.4", "0.5,0.5"] {
        let o = Command::new(bin)
            .args(["negatives", "-q", "--data"])
            .arg(data())
            .args(["--limit", "1", "--depth-m", bad])
            .output()
            .expect("runs");
        let err = String::from_utf8_lossy(&o.stderr);
        assert_eq!(o.status.code(), Some(2), "--depth-m {bad}: {err}");
        assert!(err.contains("--depth-m") && err.contains("NEAR < FAR"), "{err}");
    }
    // Mirroring a data set whose kitchen a mirror does not map to itself.
    let lopsided = tmp.path().join("lopsided");
    let gen_text = DATA.replace("samples: 40", "samples: 4").replace("x: (-0.19, 0.19)", "x: (-0.1, 0.19)");
    let gen_cfg = GenerateConfig::parse(&gen_text, "lopsided.ron").expect("valid");
    let opts = GenerateOptions {
        out_dir: lopsided.clone(),
        jobs: 1,
        shard: ShardSelection::default(),
        renderer: RendererChoice::Cpu,
        preview_samples: 0,
    };
    generate(&gen_cfg, &gen_text, &opts, &|_| {}).expect("generates");
    let text = config_of(&out, 3, COMPOSE_MIRROR)
        .replace(&data().display().to_string(), &lopsided.display().to_string());
    let p = tmp.path().join("mirror.ron");
    std::fs::write(&p, &text).expect("write");
    let o = Command::new(bin).args(["train", "-q"]).arg(&p).output().expect("runs");
    let err = String::from_utf8_lossy(&o.stderr);
    assert_eq!(o.status.code(), Some(2), "{err}");
    for needle in ["mirror: true", "manipulation_ranges.x = (-0.1, 0.19)", "mirror: false"] {
        assert!(err.contains(needle), "{needle} not named in: {err}");
    }
    assert!(!out.join("last").exists(), "a refused run left a checkpoint");
    // A compositing model judged on a data set drawn with other ranges (or
    // seen through another camera) than its own: refused, not mispredicted.
    let compose_run = tmp.path().join("compose_run");
    run(&config_of(&compose_run, 1, COMPOSE), true);
    // plan and eval-plan make the same check (issue 32).
    for cmd in ["eval-predict", "predict", "eval-plan", "plan"] {
        let o = Command::new(bin)
            .arg(cmd)
            .args(if cmd == "plan" { &["--id", "0"][..] } else { &[][..] })
            .arg("--model")
            .arg(&compose_run)
            .arg("--data")
            .arg(&lopsided)
            .output()
            .expect("runs");
        let err = String::from_utf8_lossy(&o.stderr);
        assert_eq!(o.status.code(), Some(2), "{cmd}: {err}");
        for needle in ["another camera", "manipulation ranges are", &lopsided.display().to_string()] {
            assert!(err.contains(needle), "{cmd}: {needle} not named in: {err}");
        }
    }
    // A checkpoint of another network is refused, not overwritten.
    run(&good, true);
    let other = good.replace("channels: [8, 8, 16, 16]", "channels: [8, 8, 16, 32]");
    let cfg = TrainConfig::parse(&other, "other.ron").expect("valid");
    let e = train(&cfg, &other, &TrainOptions::default(), &mut |_| {}).expect_err("another network");
    assert!(e.to_string().contains("--fresh"), "{e}");
    assert!(out.join("last/model.bpk").is_file());
}

#[test]
fn planned_cuts_are_executed_and_scored() {
    let tmp = tempfile::tempdir().expect("tmp");
    let out = tmp.path().join("run");
    run(&config_of(&out, 3, COMPOSE), true);
    let bin = env!("CARGO_BIN_EXE_mandoline");
    let json = tmp.path().join("plans.json");
    let common = ["--split", "train", "--renderer", "cpu", "--restarts", "2", "--iterations", "4"];
    let e = Command::new(bin)
        .args(["eval-plan", "-q", "--limit", "2"])
        .args(common)
        .arg("--model")
        .arg(&out)
        .arg("--data")
        .arg(data())
        .arg("--json")
        .arg(&json)
        .output()
        .expect("runs");
    let stdout = String::from_utf8_lossy(&e.stdout);
    assert!(e.status.success(), "{}", String::from_utf8_lossy(&e.stderr));
    assert!(stdout.contains("Table I") && stdout.contains("executed-plan success"), "{stdout}");
    let r: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(&json).expect("json")).expect("json");
    for axis in ["x", "y", "z"] {
        for k in ["min", "max", "mean"] {
            let v = r["position_error_m"][axis][k].as_f64().expect("a number");
            assert!(v.is_finite() && v >= 0.0, "{axis}.{k} = {v}");
        }
    }
    assert_eq!(r["executed_success"]["judged"], 2);
    assert!(r["plan_seconds"]["median"].as_f64().is_some_and(|s| s > 0.0));
    // Holding every parameter at the truth plans the true cut, which
    // executes exactly as recorded: a success with zero error.
    let all = "x,y,z,roll,pitch,yaw,a,b";
    let eval_plan = |args: &[&str]| eval_plan_json(args, &json);
    let model = out.display().to_string();
    let r = eval_plan(&[&["-q", "--limit", "1", "--fix", all, "--model", &model][..], &common[..]].concat());
    assert!(r["position_error_m"]["x"]["max"].as_f64().expect("x") < 1e-6, "{r}");
    assert_eq!(r["executed_success"]["correct"], 1, "{r}");
    // The truth-shift ceiling moves the true cut's plane by exactly its
    // shift (no model needed); a shift of 0 is the true cut.
    for (mm, offset) in [("0", 0.0), ("7.5", 0.0075)] {
        let planner = format!("truth-shift:{mm}");
        let r = eval_plan(&[
            "-q",
            "--limit",
            "2",
            "--split",
            "train",
            "--renderer",
            "cpu",
            "--planner",
            &planner,
        ]);
        for row in r["per_sample"].as_array().expect("rows") {
            let got = row["plane_offset_m"].as_f64().expect("offset");
            // Along the board, so a tilted plane (|roll| <= 0.5 rad) is
            // moved by the shift times the cosine of its tilt.
            assert!(
                got <= offset + 1e-5 && got >= 0.87 * offset - 1e-5,
                "truth-shift:{mm}: plane offset {got}"
            );
        }
        if mm == "0" {
            assert_eq!(r["executed_success"]["correct"], 2, "{r}");
        }
    }
    // A goal of two cuts: planned, executed, planned again from the new state.
    let r =
        eval_plan(&[&["-q", "--limit", "2", "--steps", "2", "--model", &model][..], &common[..]].concat());
    assert_eq!(r["steps"], 2);
    let judged = r["executed_success"]["judged"].as_u64().expect("judged");
    assert_eq!(judged + r["goals_not_made"].as_u64().expect("count"), 2, "{r}");
    // `plan` writes initial | goal | predicted | executed.
    let data_set = Dataset::open(data()).expect("opens");
    let id = data_set.samples(Some(Split::Train)).next().expect("a sample").expect("reads").meta.id;
    let fig = tmp.path().join("plan.png");
    let p = Command::new(bin)
        .args(["plan", "--id", &id.to_string()])
        .args(common)
        .arg("--model")
        .arg(&out)
        .arg("--data")
        .arg(data())
        .arg("--out")
        .arg(&fig)
        .output()
        .expect("runs");
    assert!(p.status.success(), "{}", String::from_utf8_lossy(&p.stderr));
    let img = image::open(&fig).expect("a PNG");
    assert_eq!(img.width(), 4 * (256 + 6) + 6);
    // `plan --initial --goal` plans from two captures, as a scene writes them.
    let scene = tmp.path().join("caps.ron");
    std::fs::write(
        &scene,
        r#"Scene(name: "caps", camera: (resolution: (height: 16, width: 32)),
    ingredients: [(shape: Cucumber(length: 0.2, radius: 0.02), skin: (0.2, 0.4, 0.1), flesh: (0.8, 0.9, 0.6))],
    script: [Settle(0.2), Capture("pre"), Cut((x: 0.02, z: 0.04)), Settle(0.5), Capture("post")])"#,
    )
    .expect("write");
    let caps = tmp.path().join("caps");
    let made = Command::new(bin).arg(&scene).arg("-q").arg("--out").arg(&caps).output().expect("runs");
    assert!(made.status.success(), "{}", String::from_utf8_lossy(&made.stderr));
    let fig = tmp.path().join("caps_plan.png");
    let p = Command::new(bin)
        .args(["plan", "--restarts", "2", "--iterations", "3", "--model"])
        .arg(&out)
        .arg("--initial")
        .arg(caps.join("pre"))
        .arg("--goal")
        .arg(caps.join("post.png"))
        .arg("--out")
        .arg(&fig)
        .output()
        .expect("runs");
    let stdout = String::from_utf8_lossy(&p.stdout);
    assert!(p.status.success(), "{}", String::from_utf8_lossy(&p.stderr));
    assert!(stdout.contains("board coordinates") && stdout.contains("yaw"), "{stdout}");
    assert_eq!(image::open(&fig).expect("a PNG").width(), 4 * (256 + 6) + 6);
    // Captures seen through another camera than the model's, or with no
    // record of theirs, are refused (issue 32).
    let far = tmp.path().join("far.ron");
    std::fs::write(
        &far,
        r#"Scene(name: "far", camera: (resolution: (height: 16, width: 32), distance: 1.0),
    ingredients: [(shape: Cucumber(length: 0.2, radius: 0.02), skin: (0.2, 0.4, 0.1), flesh: (0.8, 0.9, 0.6))],
    script: [Settle(0.1), Capture("pre")])"#,
    )
    .expect("write");
    let far_caps = tmp.path().join("far");
    let made = Command::new(bin).arg(&far).arg("-q").arg("--out").arg(&far_caps).output().expect("runs");
    assert!(made.status.success(), "{}", String::from_utf8_lossy(&made.stderr));
    let bare = tmp.path().join("bare");
    std::fs::create_dir_all(&bare).expect("mkdir");
    for f in ["pre.png", "pre_depth.png"] {
        std::fs::copy(caps.join(f), bare.join(f)).expect("copy");
    }
    for (initial, needles) in [
        (far_caps.join("pre"), vec!["far/pre.json", "another camera"]),
        (bare.join("pre.png"), vec!["bare/pre.json", "cannot read the capture's record"]),
    ] {
        let o = Command::new(bin)
            .args(["plan", "--restarts", "2", "--iterations", "3", "--model"])
            .arg(&out)
            .arg("--initial")
            .arg(&initial)
            .arg("--goal")
            .arg(caps.join("post.png"))
            .arg("--out")
            .arg(tmp.path().join("refused.png"))
            .output()
            .expect("runs");
        let err = String::from_utf8_lossy(&o.stderr);
        assert_eq!(o.status.code(), Some(2), "{err}");
        for n in needles {
            assert!(err.contains(n), "{n} not in {err}");
        }
    }
    assert!(!tmp.path().join("refused.png").exists());
    // Bad captures input: a planner that needs a world, a missing goal.
    for (extra, needle) in [(&["--planner", "sim-cem"][..], "needs a world"), (&[][..], "missing.png")] {
        let o = Command::new(bin)
            .arg("plan")
            .args(extra)
            .arg("--model")
            .arg(&out)
            .arg("--initial")
            .arg(caps.join("pre"))
            .arg("--goal")
            .arg(caps.join("missing"))
            .output()
            .expect("runs");
        let err = String::from_utf8_lossy(&o.stderr);
        assert_eq!(o.status.code(), Some(2), "{extra:?}: {err}");
        assert!(err.contains(needle), "{needle} not in {err}");
    }
    // Bad input: an unknown parameter, a missing model, an id not in the data.
    for (args, needle) in [
        (vec!["eval-plan", "--planner", "sim-cem", "--fix", "q"], "--fix q"),
        (vec!["eval-plan", "--planner", "cem", "--model", "no/such/model"], "no/such/model"),
        (vec!["eval-plan", "--planner", "truth-shift:-1"], "truth-shift:<mm>"),
        (vec!["plan", "--planner", "sim-cem", "--id", "999999"], "no sample with id 999999"),
    ] {
        let o = Command::new(bin).args(&args).arg("--data").arg(data()).output().expect("runs");
        let err = String::from_utf8_lossy(&o.stderr);
        assert_eq!(o.status.code(), Some(2), "{args:?}: {err}");
        assert!(err.contains(needle), "{needle} not in {err}");
    }
}

#[test]
fn backprop_through_a_tiny_trained_model_beats_random_plans() {
    let tmp = tempfile::tempdir().expect("tmp");
    let out = tmp.path().join("run");
    let text = config_of(&out, 400, COMPOSE)
        .replace("validate_every: 3", "validate_every: 200")
        .replace("learning_rate: 0.001", "learning_rate: 0.003");
    run(&text, true);
    // x and y are planned (where the blade comes down); the rest is held at
    // the truth, so every error is the planner's placement.
    let model = out.display().to_string();
    let plan = |planner: &str| -> serde_json::Value {
        let json = tmp.path().join(format!("{planner}.json"));
        let args = ["-q", "--split", "train", "--limit", "12", "--renderer", "cpu", "--restarts", "4"];
        let more =
            ["--iterations", "40", "--fix", "z,roll,pitch,yaw,a,b", "--planner", planner, "--model", &model];
        eval_plan_json(&[&args[..], &more[..]].concat(), &json)
    };
    let (bp, random) = (plan("backprop"), plan("random"));
    let offset = |r: &serde_json::Value| r["plane_offset_m"]["mean"].as_f64().expect("mean");
    let dx = |r: &serde_json::Value| r["position_error_m"]["x"]["mean"].as_f64().expect("mean");
    eprintln!(
        "plane offset: backprop {:.4} m, random {:.4} m; |dx|: backprop {:.4} m, random {:.4} m",
        offset(&bp),
        offset(&random),
        dx(&bp),
        dx(&random)
    );
    assert_eq!(bp["samples"], random["samples"]);
    assert!(
        offset(&bp) < 0.6 * offset(&random),
        "backprop places the plane {:.4} m from the true contact on average, random plans {:.4} m",
        offset(&bp),
        offset(&random)
    );
}

#[test]
fn every_shipped_training_config_parses() {
    let mut seen = 0;
    for dir in ["configs/train", "docs/experiments/configs"] {
        let dir = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join(dir);
        for entry in std::fs::read_dir(&dir).unwrap_or_else(|e| panic!("{}: {e}", dir.display())) {
            let path = entry.expect("entry").path();
            let name = path.file_name().and_then(|n| n.to_str()).unwrap_or_default().to_string();
            if name.starts_with("train") && name.ends_with(".ron") {
                TrainConfig::load(&path).unwrap_or_else(|e| panic!("{name}: {e}"));
                seen += 1;
            }
        }
    }
    assert!(seen >= 17, "found {seen} training configs in configs/train/ and docs/experiments/configs/");
}

#[test]
fn sigint_stops_training_between_steps_and_keeps_every_step() {
    let tmp = tempfile::tempdir().expect("tmp");
    let out = tmp.path().join("run");
    let text = config(&out, 1_000_000).replace("validate_every: 3", "validate_every: 1000000");
    let cfg_path = tmp.path().join("long.ron");
    std::fs::write(&cfg_path, text).expect("write");
    let bin = env!("CARGO_BIN_EXE_mandoline");
    let child = Command::new(bin).args(["train", "-q"]).arg(&cfg_path).spawn().expect("runs");
    // Well into training (the tiny network steps in milliseconds).
    std::thread::sleep(std::time::Duration::from_secs(4));
    // SAFETY: kill only sends a signal to the child's pid.
    assert_eq!(unsafe { libc::kill(child.id() as libc::pid_t, libc::SIGINT) }, 0);
    let o = child.wait_with_output().expect("exits");
    assert_eq!(o.status.code(), Some(130), "exit code after SIGINT");
    let info: serde_json::Value = serde_json::from_str(
        &std::fs::read_to_string(out.join("last/checkpoint.json")).expect("last/ saved"),
    )
    .expect("json");
    let step = info["step"].as_u64().expect("step");
    let trained = csv_rows(&out).iter().filter(|r| r.contains(",train,")).count() as u64;
    assert!(step > 0, "no step was taken before the signal");
    assert_eq!(step, trained, "last/ holds step {step}, the log {trained} steps");
}
