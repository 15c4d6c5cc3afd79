//! Data sets: byte-identical across --jobs, resumable after a kill, shard jobs
//! merge into the single-run data set, the loader round-trips, verify names a
//! bad shard, and bad configs are named.

mod common;

use mandoline::engine::dataset::{Dataset, GenerateConfig, Split};

use mandoline::engine::render::RendererChoice;
use mandoline::lab::generate::{Counterfactual, GenerateOptions, ShardSelection, generate};
use std::collections::BTreeMap;
use std::path::Path;
use std::process::Command;

/// A tiny data set: 24x48 images, 10 samples in shards of 4 (the last one short).
const TINY: &str = r#"Generate(
    name: "tiny",
    seed: 11,
    samples: 10,
    shard_size: 4,
    camera: (resolution: (height: 24, width: 48)),
    physics: (dt: 0.008333333, sleep_time: 0.15),
    manipulation_ranges: (x: (-0.19, 0.19), y: (-0.12, 0.12), z: (0.0, 0.1), roll: (-0.5, 0.5),
        pitch: (-0.1, 0.1), yaw: (-1.5708, 1.5708), a: (-0.02, 0.02), b: (-0.03, 0.03)),
    earlier_cuts: (0, 1),
    settle_seconds: 1.0,
)"#;

fn opts(dir: &Path, jobs: usize, shard: ShardSelection) -> GenerateOptions {
    GenerateOptions {
        out_dir: dir.to_path_buf(),
        jobs,
        shard,
        renderer: RendererChoice::Cpu,
        preview_samples: 0,
    }
}

fn make(dir: &Path, jobs: usize, shard: ShardSelection) -> mandoline::lab::generate::GenerateReport {
    let cfg = GenerateConfig::parse(TINY, "tiny.ron").expect("valid config");
    generate(&cfg, TINY, &opts(dir, jobs, shard), &|_| {}).expect("generates")
}

/// Every file of a folder (name -> bytes), temporary files excluded.
fn files(dir: &Path) -> BTreeMap<String, Vec<u8>> {
    std::fs::read_dir(dir)
        .expect("ls")
        .filter_map(Result::ok)
        .filter(|e| e.path().is_file())
        .map(|e| (e.file_name().to_string_lossy().into_owned(), std::fs::read(e.path()).expect("read")))
        .collect()
}

#[test]
fn same_config_and_seed_give_the_same_bytes_whatever_the_jobs() {
    let (a, b) = (tempfile::tempdir().expect("tmp"), tempfile::tempdir().expect("tmp"));
    let ra = make(a.path(), 1, ShardSelection::default());
    let rb = make(b.path(), 2, ShardSelection::default());
    assert_eq!(ra.accepted + ra.missing, 10);
    assert_eq!((ra.accepted, &ra.rejected), (rb.accepted, &rb.rejected));
    let (fa, fb) = (files(a.path()), files(b.path()));
    assert_eq!(fa.keys().collect::<Vec<_>>(), fb.keys().collect::<Vec<_>>());
    assert!(fa.contains_key("manifest.json") && fa.contains_key("shard-00002.safetensors"));
    for (name, bytes) in &fa {
        assert!(bytes == &fb[name], "{name} differs between --jobs 1 and --jobs 2");
    }
}

#[test]
fn the_manifest_records_the_physics_version_and_older_data_is_warned_about() {
    let dir = tempfile::tempdir().expect("tmp");
    make(dir.path(), 1, ShardSelection::default());
    let data = Dataset::open(dir.path()).expect("opens");
    assert_eq!(data.manifest.physics_version, mandoline::engine::physics::PHYSICS_VERSION);
    assert_eq!(data.physics_warning(), None);
    // A manifest written before the field existed reads as version 1.
    let path = dir.path().join("manifest.json");
    let text = std::fs::read_to_string(&path).expect("manifest");
    let old =
        text.replace(&format!("\"physics_version\": {},\n", mandoline::engine::physics::PHYSICS_VERSION), "");
    assert_ne!(old, text, "the manifest names its physics version");
    std::fs::write(&path, old).expect("write");
    let data = Dataset::open(dir.path()).expect("an old data set still opens");
    assert_eq!(data.manifest.physics_version, 0);
    let warning = data.physics_warning().expect("a warning");
    assert!(warning.contains("physics version 1") && warning.contains("generate"), "{warning}");
}

#[test]
fn shard_jobs_merge_into_the_single_run_data_set() {
    let (whole, part0, part1) = (
        tempfile::tempdir().expect("tmp"),
        tempfile::tempdir().expect("tmp"),
        tempfile::tempdir().expect("tmp"),
    );
    make(whole.path(), 2, ShardSelection::default());
    make(part0.path(), 1, ShardSelection { index: 0, count: 2 });
    make(part1.path(), 1, ShardSelection { index: 1, count: 2 });
    let mut merged = files(part0.path());
    for (name, bytes) in files(part1.path()) {
        if let Some(existing) = merged.get(&name) {
            assert_eq!(existing, &bytes, "{name} differs between the two shard jobs");
        }
        merged.insert(name, bytes);
    }
    assert_eq!(merged, files(whole.path()), "merged shard jobs differ from one run");
}

#[test]
fn a_damaged_or_partial_data_set_resumes_to_the_uninterrupted_one() {
    let (full, partial) = (tempfile::tempdir().expect("tmp"), tempfile::tempdir().expect("tmp"));
    make(full.path(), 1, ShardSelection::default());
    make(partial.path(), 1, ShardSelection::default());
    // As a kill leaves it: a shard missing, a shard half-written (its sidecar
    // then disagrees), and a stale temporary file.
    std::fs::remove_file(partial.path().join("shard-00001.safetensors")).expect("rm");
    std::fs::remove_file(partial.path().join("shard-00001.safetensors.json")).expect("rm");
    let shard2 = partial.path().join("shard-00002.safetensors");
    let bytes = std::fs::read(&shard2).expect("read");
    std::fs::write(&shard2, &bytes[..bytes.len() / 2]).expect("truncate");
    // (Its writer's pid is above any Linux pid_max, so no process has it.)
    std::fs::write(partial.path().join("shard-00003.safetensors.999999999.tmp"), b"junk").expect("tmp");
    let bad = Dataset::open(partial.path()).expect("open").verify();
    assert_eq!(
        bad.iter().map(|(f, _)| f.as_str()).collect::<Vec<_>>(),
        ["shard-00001.safetensors", "shard-00002.safetensors"]
    );
    let report = make(partial.path(), 2, ShardSelection::default());
    assert_eq!((report.resumed_shards, report.written_shards), (1, 2));
    assert!(report.kept_other_renderer.is_empty(), "{:?}", report.kept_other_renderer);
    assert_eq!(files(partial.path()), files(full.path()));
    assert!(Dataset::open(partial.path()).expect("open").verify().is_empty());
}

#[test]
fn a_resume_counts_kept_shards_drawn_by_another_renderer() {
    let dir = tempfile::tempdir().expect("tmp");
    make(dir.path(), 1, ShardSelection::default());
    // Shard 0 as another machine's renderer would have left it; shard 1 to redo.
    let sidecar = dir.path().join("shard-00000.safetensors.json");
    let text = std::fs::read_to_string(&sidecar).expect("read");
    let mut info: serde_json::Value = serde_json::from_str(&text).expect("json");
    info["renderer"] = "wgpu Gl on another driver".into();
    std::fs::write(&sidecar, info.to_string()).expect("write");
    std::fs::remove_file(dir.path().join("shard-00001.safetensors.json")).expect("rm");
    let report = make(dir.path(), 1, ShardSelection::default());
    assert_eq!(report.written_shards, 1);
    assert_eq!(report.kept_other_renderer, BTreeMap::from([("wgpu Gl on another driver".to_string(), 1)]));
}

#[test]
fn a_killed_run_resumes_without_lost_or_duplicated_samples() {
    let (full, killed) = (tempfile::tempdir().expect("tmp"), tempfile::tempdir().expect("tmp"));
    let config = full.path().join("tiny.ron");
    let text = TINY.replace("samples: 10", "samples: 24");
    std::fs::write(&config, &text).expect("write config");
    let run = |dir: &Path| {
        let mut c = Command::new(env!("CARGO_BIN_EXE_mandoline"));
        c.args(["generate", "-q", "--renderer", "cpu", "--jobs", "1", "--preview", "0", "--out"])
            .arg(dir)
            .arg(&config);
        c
    };
    assert!(run(full.path()).status().expect("runs").success());
    // Kill the second run once its first shard is complete.
    let mut child = run(killed.path()).spawn().expect("spawns");
    let first = killed.path().join("shard-00000.safetensors.json");
    let deadline = std::time::Instant::now() + std::time::Duration::from_secs(60);
    while !first.exists() && std::time::Instant::now() < deadline {
        std::thread::sleep(std::time::Duration::from_millis(5));
    }
    let _ = child.kill();
    let _ = child.wait();
    assert!(run(killed.path()).status().expect("runs").success());
    let (a, b) = (files(full.path()), files(killed.path()));
    let b: BTreeMap<_, _> = b.into_iter().filter(|(k, _)| k != "tiny.ron").collect();
    let a: BTreeMap<_, _> = a.into_iter().filter(|(k, _)| k != "tiny.ron").collect();
    assert_eq!(a, b, "the resumed data set differs from the uninterrupted one");
}

#[test]
fn four_shard_processes_at_once_into_one_folder_give_the_single_run_bytes() {
    // docs/datasets.md's scale-out recipe (xargs -P, a Slurm array, an Indexed
    // Job): every job writes into the same folder at the same time. Four
    // shards of independent samples, and four of episodes.
    let episodes = episodes_config().replace("samples: 11", "samples: 24");
    for text in [TINY.replace("samples: 10", "samples: 16"), episodes] {
        let (whole, shared) = (tempfile::tempdir().expect("tmp"), tempfile::tempdir().expect("tmp"));
        let config = whole.path().join("tiny.ron");
        std::fs::write(&config, &text).expect("write config");
        let run = |dir: &Path, shard: &str| {
            let mut c = Command::new(env!("CARGO_BIN_EXE_mandoline"));
            c.args([
                "generate",
                "-q",
                "--renderer",
                "cpu",
                "--jobs",
                "1",
                "--preview",
                "0",
                "--shard",
                shard,
            ])
            .arg("--out")
            .arg(dir)
            .arg(&config)
            .stdout(std::process::Stdio::null());
            c
        };
        assert!(run(whole.path(), "0/1").status().expect("runs").success());
        let children: Vec<_> =
            (0..4).map(|i| run(shared.path(), &format!("{i}/4")).spawn().expect("spawns")).collect();
        for mut child in children {
            assert!(child.wait().expect("waits").success(), "a shard job failed");
        }
        let a: BTreeMap<_, _> = files(whole.path()).into_iter().filter(|(k, _)| k != "tiny.ron").collect();
        let b = files(shared.path());
        assert_eq!(a.keys().collect::<Vec<_>>(), b.keys().collect::<Vec<_>>(), "the same files");
        assert_eq!(a.len(), 1 + 2 * 4, "manifest, 4 shards and their sidecars");
        for (name, bytes) in &a {
            assert!(bytes == &b[name], "{name} differs between one run and four shard jobs at once");
        }
    }
}

#[test]
fn the_loader_round_trips_and_splits_by_id() {
    let dir = tempfile::tempdir().expect("tmp");
    let report = make(dir.path(), 2, ShardSelection::default());
    let ds = Dataset::open(dir.path()).expect("open");
    assert_eq!((ds.manifest.height, ds.manifest.width, ds.manifest.samples), (24, 48, 10));
    let cfg = GenerateConfig::parse(TINY, "tiny.ron").expect("valid");
    let all: Vec<_> = ds.samples(None).collect::<Result<_, _>>().expect("reads");
    assert_eq!(all.len() as u64, report.accepted);
    let ids: Vec<u64> = all.iter().map(|s| s.meta.id).collect();
    let mut sorted = ids.clone();
    sorted.sort_unstable();
    sorted.dedup();
    assert_eq!(ids, sorted, "ids in order, none repeated");
    for s in &all {
        assert_eq!((s.pre.height, s.pre.width, s.pre.rgb.len()), (24, 48, 24 * 48 * 3));
        assert!(s.pre.depth.iter().any(|d| *d > 0.5 && *d < 3.0), "depth in metres");
        assert!(s.normalized.iter().all(|v| (-1.0..=1.0).contains(v)));
        let back = cfg.world.manipulation_ranges.denormalize(s.normalized.map(f64::from)).to_array();
        for (b, r) in back.iter().zip(s.manipulation) {
            assert!((b - f64::from(r)).abs() < 1e-5, "normalised manipulation round trip");
        }
        let (vb, va): (f64, f64) = (s.meta.volumes_before.iter().sum(), s.meta.volumes_after.iter().sum());
        assert!(((va - vb) / vb).abs() < 1e-9 && s.meta.volumes_after.len() > s.meta.volumes_before.len());
        assert!(s.meta.earlier_cuts <= 1 && s.meta.split == Split::of(s.meta.id));
    }
    let by_split: usize =
        [Split::Train, Split::Validation, Split::Test].iter().map(|sp| ds.samples(Some(*sp)).count()).sum();
    assert_eq!(by_split, all.len(), "the splits partition the data set");
    // 80/10/10 over many ids.
    let train = (0..10_000).filter(|id| Split::of(*id) == Split::Train).count();
    assert!((7800..8200).contains(&train), "{train} of 10000 in train");
}

/// `TINY` as episodes: ids in threes, the successive cuts of one world.
fn episodes_config() -> String {
    TINY.replace("earlier_cuts: (0, 1),", "earlier_cuts: (0, 2),\n    episodes: true,")
        .replace("samples: 10", "samples: 11")
        .replace("shard_size: 4", "shard_size: 6")
}

#[test]
fn episodes_chain_their_states_replay_and_keep_their_bytes_whatever_the_jobs() {
    use mandoline::engine::dataset::draw_seed;
    use mandoline::lab::generate::{make_sample, resimulate};
    let text = episodes_config();
    let cfg = GenerateConfig::parse(&text, "episodes.ron").expect("valid");
    assert_eq!((cfg.episode_len(), cfg.episode_first(7)), (3, 6));
    let (a, b) = (tempfile::tempdir().expect("tmp"), tempfile::tempdir().expect("tmp"));
    let ra =
        generate(&cfg, &text, &opts(a.path(), 1, ShardSelection::default()), &|_| {}).expect("generates");
    let rb =
        generate(&cfg, &text, &opts(b.path(), 2, ShardSelection::default()), &|_| {}).expect("generates");
    assert_eq!(ra.accepted + ra.missing, 11);
    assert_eq!((ra.accepted, &ra.rejected), (rb.accepted, &rb.rejected));
    assert!(files(a.path()) == files(b.path()), "1 and 2 jobs give other bytes");
    let ds = Dataset::open(a.path()).expect("open");
    assert_eq!(ds.verify(), Vec::<(String, String)>::new());
    let all: Vec<_> = ds.samples(None).collect::<Result<_, _>>().expect("reads");
    assert!(all.len() >= 8, "{} of 11 stored", all.len());
    for s in &all {
        let first = s.meta.id - s.meta.id % 3;
        assert_eq!(u64::from(s.meta.earlier_cuts), s.meta.id % 3, "sample {}", s.meta.id);
        assert_eq!(s.meta.split, Split::of(first), "an episode shares its split");
        assert_eq!(s.meta.seed, draw_seed(11, first, s.meta.attempt), "seeded by the episode");
    }
    // Within one draw, a sample starts where its predecessor ended.
    let mut chained = 0;
    for w in all.windows(2) {
        let (p, n) = (&w[0], &w[1]);
        if n.meta.id == p.meta.id + 1 && n.meta.id % 3 != 0 && n.meta.attempt == p.meta.attempt {
            assert!(n.pre == p.post, "sample {}'s pre-state is not {}'s post-state", n.meta.id, p.meta.id);
            assert_eq!(n.meta.volumes_before, p.meta.volumes_after);
            chained += 1;
        }
    }
    assert!(chained >= 4, "only {chained} chained pairs");
    // A replay from the seed reaches each sample's initial state: its
    // recorded cut gives its post-state again, at every position.
    let mut renderer =
        Some(mandoline::engine::render::create_renderer(RendererChoice::Cpu, Default::default()).expect("r"));
    for s in &all {
        let cut = mandoline::core::manipulation::Manipulation::from_array(s.meta.cut.expect("the cut"));
        let o = resimulate(&cfg, &s.meta, &[cut], &mut renderer).expect("replays");
        let Counterfactual::Outcome(f, volumes) = &o[0] else { panic!("sample {}: {:?}", s.meta.id, o[0]) };
        assert!(f.rgb == s.post.rgb, "sample {}: the replayed post-state differs", s.meta.id);
        // Stored depth is f16: within half its spacing, 2^-11 of the value.
        let worst =
            f.depth.iter().zip(&s.post.depth).map(|(x, y)| (x - y).abs() / y.max(0.1)).fold(0.0f32, f32::max);
        assert!(worst <= 4.9e-4, "sample {}: depth off by {worst} of itself", s.meta.id);
        // (The metadata's JSON keeps volumes to about 1e-16 of themselves.)
        assert_eq!(volumes.len(), s.meta.volumes_after.len());
        assert!(volumes.iter().zip(&s.meta.volumes_after).all(|(a, b)| (a - b).abs() <= 1e-12 * b));
    }
    // One sample alone is the stored one.
    let last = all.last().expect("a sample");
    let alone = make_sample(&cfg, last.meta.id, &mut renderer).sample.expect("made");
    assert!(alone.post.rgb == last.post.rgb && alone.meta.attempt == last.meta.attempt);
}

#[test]
fn branches_from_one_copied_world_equal_replays_from_scratch() {
    use mandoline::core::manipulation::{Manipulation, shifted};
    use mandoline::lab::generate::{replay_branches, replay_sequence};
    let dir = tempfile::tempdir().expect("tmp");
    make(dir.path(), 2, ShardSelection::default());
    let ds = Dataset::open(dir.path()).expect("open");
    let cfg = ds.generate_config().expect("config");
    let mut renderer =
        Some(mandoline::engine::render::create_renderer(RendererChoice::Cpu, Default::default()).expect("r"));
    let samples: Vec<_> = ds.samples(None).take(4).collect::<Result<_, _>>().expect("reads");
    let mut compared = 0;
    for s in &samples {
        let m = Manipulation::from_array(s.meta.cut.expect("the cut"));
        // The recorded cut among shifted ones, then a prefix of one cut.
        let branches = [shifted(&m, 0.01), m, shifted(&m, -0.004), m];
        for prefix in [vec![], vec![shifted(&m, 0.02)]] {
            let got = replay_branches(&cfg, &s.meta, &prefix, &branches, &mut renderer).expect("branches");
            assert_eq!(got.len(), branches.len());
            for (b, g) in branches.iter().zip(&got) {
                let mut all = prefix.clone();
                all.push(*b);
                let want = replay_sequence(&cfg, &s.meta, &all, &mut renderer).expect("replays");
                match (g, &want) {
                    (Counterfactual::Outcome(f, v), Counterfactual::Outcome(wf, wv)) => {
                        assert!(f == wf && v == wv, "sample {}: a branch differs from its replay", s.meta.id);
                        compared += 1;
                    }
                    (g, w) => assert_eq!(format!("{g:?}"), format!("{w:?}"), "sample {}", s.meta.id),
                }
            }
        }
        // The recorded cut from the copy gives the stored post-state.
        let got = replay_branches(&cfg, &s.meta, &[], &[m, m], &mut renderer).expect("branches");
        for g in &got {
            let Counterfactual::Outcome(f, _) = g else { panic!("sample {}: {g:?}", s.meta.id) };
            assert!(f.rgb == s.post.rgb, "sample {}: the recorded cut from the copy differs", s.meta.id);
        }
    }
    assert!(compared >= 8, "only {compared} outcomes compared");
}

#[test]
fn verify_names_a_corrupted_shard() {
    let dir = tempfile::tempdir().expect("tmp");
    make(dir.path(), 2, ShardSelection::default());
    let shard = dir.path().join("shard-00001.safetensors");
    let mut bytes = std::fs::read(&shard).expect("read");
    let k = bytes.len() - 10;
    bytes[k] ^= 0xff;
    std::fs::write(&shard, bytes).expect("write");
    let out =
        Command::new(env!("CARGO_BIN_EXE_mandoline")).arg("verify").arg(dir.path()).output().expect("runs");
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert_eq!(out.status.code(), Some(3), "{stderr}");
    assert!(
        stderr.contains("bad shard")
            && stderr.contains("shard-00001.safetensors")
            && stderr.contains("checksum"),
        "{stderr}"
    );
    assert!(!stderr.contains("shard-00000"), "{stderr}");
}

#[test]
fn a_different_data_set_in_the_same_folder_is_refused() {
    let dir = tempfile::tempdir().expect("tmp");
    make(dir.path(), 1, ShardSelection::default());
    let other = TINY.replace("seed: 11", "seed: 12");
    let cfg = GenerateConfig::parse(&other, "other.ron").expect("valid");
    let err = generate(&cfg, &other, &opts(dir.path(), 1, ShardSelection::default()), &|_| {})
        .expect_err("refused");
    assert!(err.to_string().contains("use another --out folder"), "{err}");
}

#[test]
fn bad_configs_are_named() {
    let cases = [
        (TINY.replace("seed: 11,", "seed: 11,\n    ingredients: (kinds: [Cuboid, Tomato]),"), "tiny.ron:4:"),
        (TINY.replace("samples: 10", "samples: 0"), "samples"),
        (TINY.replace("earlier_cuts: (0, 1)", "earlier_cuts: (2, 1)"), "earlier_cuts"),
        (
            TINY.replace("seed: 11,", "seed: 11,\n    ingredients: (length: (0.2, 0.1)),"),
            "ingredients.length",
        ),
        (TINY.replace("seed: 11,", "seed: 11,\n    ingredients: (kinds: []),"), "ingredients.kinds"),
        (TINY.replace("height: 24", "height: 0"), "camera.resolution"),
        (
            episodes_config().replace("shard_size: 6", "shard_size: 4"),
            "not a multiple of the episode length 3",
        ),
    ];
    for (text, needle) in cases {
        let err = GenerateConfig::parse(&text, "tiny.ron").expect_err("invalid");
        assert!(err.to_string().contains(needle), "{needle}: {err}");
    }
    let e = GenerateConfig::parse(
        &TINY.replace("seed: 11,", "seed: 11,\n    ingredients: (kinds: [Cuboid, Tomato]),"),
        "tiny.ron",
    )
    .expect_err("kind");
    assert!(e.to_string().contains("Tomato"), "{e}");
    let out = Command::new(env!("CARGO_BIN_EXE_mandoline"))
        .args(["generate", "no-such-config.ron", "--out", "/tmp/never"])
        .output()
        .expect("runs");
    assert_eq!(out.status.code(), Some(2));
    let out = Command::new(env!("CARGO_BIN_EXE_mandoline"))
        .args(["generate", "x.ron", "--out", "/tmp/never", "--shard", "3/2"])
        .output()
        .expect("runs");
    assert_eq!(out.status.code(), Some(2));
    assert!(String::from_utf8_lossy(&out.stderr).contains("the index must be in 0..2"));
}

#[test]
fn a_generate_step_without_the_dataset_plugin_fails_naming_it() {
    use mandoline::engine::script::{ScriptRunner, ScriptStatus};
    let text = common::scene_text(common::CUCUMBER, "Generate(\"tiny.ron\"),");
    let scene = mandoline::core::scene::Scene::parse(&text, "scene.ron").expect("valid");
    let mut app = bevy_app::App::new();
    app.add_plugins(mandoline::engine::plugin::MandolinePlugins::new(scene));
    app.finish();
    app.cleanup();
    for _ in 0..3 {
        app.update();
    }
    match &app.world().resource::<ScriptRunner>().status {
        ScriptStatus::Failed(e) => {
            let msg = e.to_string();
            assert!(
                msg.starts_with("script[0]: data generation failed") && msg.contains("DatasetPlugin"),
                "{msg}"
            );
        }
        other => panic!("the Generate step should fail without DatasetPlugin: {other:?}"),
    }
}

#[test]
fn a_scene_script_can_generate_a_data_set() {
    let dir = tempfile::tempdir().expect("tmp");
    std::fs::write(dir.path().join("tiny.ron"), TINY.replace("samples: 10", "samples: 3")).expect("config");
    let scene_path = dir.path().join("scene.ron");
    std::fs::write(&scene_path, common::scene_text(common::CUCUMBER, "Generate(\"tiny.ron\"),"))
        .expect("scene");
    let scene = mandoline::core::scene::Scene::load(&scene_path).expect("valid");
    let out = dir.path().join("out");
    mandoline::lab::run_scene::scene_run(scene, &out).run(|_, _| {}).expect("runs");
    let ds = Dataset::open(out.join("tiny")).expect("a data set");
    assert_eq!(ds.manifest.samples, 3);
    assert!(ds.verify().is_empty());

    let missing = dir.path().join("missing.ron");
    std::fs::write(&missing, common::scene_text(common::CUCUMBER, "Generate(\"nope.ron\"),")).expect("scene");
    let err = mandoline::lab::run_scene::scene_run(
        mandoline::core::scene::Scene::load(&missing).expect("valid"),
        &out,
    )
    .run(|_, _| {})
    .expect_err("no config");
    let msg = err.to_string();
    assert!(
        msg.starts_with("script[0]: data generation failed: cannot read") && msg.contains("nope.ron"),
        "{msg}"
    );
}
