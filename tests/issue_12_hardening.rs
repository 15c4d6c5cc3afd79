//! Issue 12: no panic, abort or hang on any input; no piece inside the
//! board; a `verify` that trusts nothing; bad input is exit 2 everywhere.

mod common;

use mandoline::core::scene::Scene;
use mandoline::engine::physics::BOARD_PENETRATION_TOLERANCE;
use mandoline::engine::run::SceneRun;
use std::path::{Path, PathBuf};
use std::process::{Command, Output};

fn mandoline() -> Command {
    Command::new(env!("CARGO_BIN_EXE_mandoline"))
}

fn text(out: &Output) -> String {
    format!("{}{}", String::from_utf8_lossy(&out.stdout), String::from_utf8_lossy(&out.stderr))
}

fn assert_bad_input(out: &Output, needles: &[&str]) {
    let all = text(out);
    assert_eq!(out.status.code(), Some(2), "{all}");
    assert!(!all.contains("panicked"), "{all}");
    for n in needles {
        assert!(all.contains(n), "expected {n:?} in:\n{all}");
    }
}

#[test]
fn every_bad_scene_exits_2_naming_its_file_and_field() {
    let dir = common::root("tests/bad_scenes");
    let mut files: Vec<PathBuf> = std::fs::read_dir(&dir)
        .expect("corpus")
        .flatten()
        .map(|e| e.path())
        .filter(|p| p.extension().is_some_and(|x| x == "ron"))
        .collect();
    files.sort();
    assert!(files.len() >= 30, "the corpus has {} files", files.len());
    let out_dir = tempfile::tempdir().expect("tmp");
    for file in &files {
        let body = std::fs::read_to_string(file).expect("read");
        let expect = body
            .lines()
            .next()
            .and_then(|l| l.strip_prefix("// expect: "))
            .unwrap_or_else(|| panic!("{} has no '// expect: ' first line", file.display()));
        let started = std::time::Instant::now();
        let out = mandoline().arg(file).arg("-q").arg("--out").arg(out_dir.path()).output().expect("runs");
        let all = text(&out);
        assert_eq!(out.status.code(), Some(2), "{}:\n{all}", file.display());
        assert!(!all.contains("panicked"), "{}:\n{all}", file.display());
        let located = format!("{}{}", file.display(), if expect.starts_with(':') { "" } else { ": " });
        assert!(all.contains(&located), "{} must be named:\n{all}", file.display());
        assert!(all.contains(expect), "{}: expected {expect:?} in:\n{all}", file.display());
        // Refused while validating: nothing is simulated or written.
        assert!(started.elapsed().as_secs() < 20, "{} took {:?}", file.display(), started.elapsed());
    }
    assert_eq!(std::fs::read_dir(out_dir.path()).expect("out").count(), 0, "nothing was written");
}

#[test]
fn a_byte_order_mark_is_accepted() {
    let text = format!("\u{feff}{}", common::scene_text(common::CUCUMBER, "Settle(0.1)"));
    Scene::parse(&text, "bom.ron").unwrap_or_else(|e| panic!("{e}"));
}

/// A minimal generation config at a tiny resolution.
fn tiny_config(dir: &Path, samples: u64) -> PathBuf {
    let path = dir.join("tiny.ron");
    std::fs::write(
        &path,
        format!(
            "Generate(name: \"tiny\", seed: 7, samples: {samples}, shard_size: 2,\n\
             camera: (resolution: (height: 16, width: 32)), earlier_cuts: (0, 1), settle_seconds: 1.0)\n"
        ),
    )
    .expect("write config");
    path
}

fn generate(cfg: &Path, out: &Path, extra: &[&str]) -> Output {
    mandoline()
        .arg("generate")
        .arg(cfg)
        .arg("--out")
        .arg(out)
        .args(["--jobs", "1", "-q", "--renderer", "cpu"])
        .args(extra)
        .output()
        .expect("runs")
}

#[test]
fn bad_command_line_input_exits_2() {
    let dir = tempfile::tempdir().expect("tmp");
    let cfg = tiny_config(dir.path(), 4);
    // No scene at all.
    assert_bad_input(&mandoline().output().expect("runs"), &["no scene given"]);
    let out = dir.path().join("data");
    assert_bad_input(&generate(&cfg, &out, &["--samples", "0"]), &["--samples"]);
    let started = std::time::Instant::now();
    assert_bad_input(
        &generate(&cfg, &out, &["--samples", "18446744073709551615"]),
        &["--samples", "100000000"],
    );
    assert!(started.elapsed().as_secs() < 20, "refused at once, not planned");
    let jobs0 =
        mandoline().arg("generate").arg(&cfg).arg("--out").arg(&out).args(["--jobs", "0", "-q"]).output();
    assert_bad_input(&jobs0.expect("runs"), &["--jobs 0"]);
    let file = dir.path().join("a-file");
    std::fs::write(&file, "x").expect("write");
    assert_bad_input(&generate(&cfg, &file, &[]), &["is a file, not a folder"]);
    assert_bad_input(
        &mandoline().arg("verify").arg(dir.path().join("nothing-here")).output().expect("runs"),
        &["no data set here"],
    );
    // A folder holding another data set.
    let made = generate(&cfg, &out, &["--samples", "2"]);
    assert!(made.status.success(), "{}", text(&made));
    assert_bad_input(&generate(&cfg, &out, &["--samples", "3"]), &["holds data set", "use another --out"]);
}

#[test]
fn a_foreign_manifest_with_non_ascii_text_is_refused_without_a_panic() {
    let dir = tempfile::tempdir().expect("tmp");
    let cfg = tiny_config(dir.path(), 2);
    let out = dir.path().join("data");
    std::fs::create_dir_all(&out).expect("mkdir");
    let manifest = serde_json::json!({
        "format": "mandoline-cuts/1", "name": "x", "seed": 1, "samples": 1, "shard_size": 1,
        "height": 16, "width": 32, "fov_x": 0.45, "config_sha256": "ééééééééééééééé", "config": "",
        "shards": [], "split": "", "tensors": {}
    });
    std::fs::write(out.join("manifest.json"), manifest.to_string()).expect("write");
    assert_bad_input(&generate(&cfg, &out, &[]), &["ééééééééééé…"]);
}

#[test]
fn generate_removes_only_its_own_temporaries() {
    let dir = tempfile::tempdir().expect("tmp");
    let cfg = tiny_config(dir.path(), 2);
    let out = dir.path().join("data");
    std::fs::create_dir_all(&out).expect("mkdir");
    let mine = ["notes.tmp", "shard-00000.tmp", "manifest.tmp", "shard-00000.x1.tmp"];
    for f in mine {
        std::fs::write(out.join(f), "user data").expect("write");
    }
    // Stale temporaries of a killed run (write_atomic's `<stem>.<pid>.tmp`;
    // these pids are above any Linux pid_max, so their writers are gone).
    let stale = [
        "shard-00000.999999942.tmp",
        "shard-00000.safetensors.999999942.tmp",
        "manifest.999999999.tmp",
        // A shard of an earlier, larger plan: our pattern, so ours.
        "shard-00099.safetensors.999999907.tmp",
    ];
    for f in stale {
        std::fs::write(out.join(f), "partial").expect("write");
    }
    // A temporary of a writer still running (another shard job writing
    // into the same folder; this test process stands in for it).
    let live = format!("shard-00005.safetensors.{}.tmp", std::process::id());
    std::fs::write(out.join(&live), "being written").expect("write");
    let made = generate(&cfg, &out, &[]);
    assert!(made.status.success(), "{}", text(&made));
    assert!(out.join(&live).exists(), "{live} belongs to a live writer and was removed");
    for f in mine {
        assert_eq!(std::fs::read_to_string(out.join(f)).expect("kept"), "user data", "{f}");
    }
    for f in stale {
        assert!(!out.join(f).exists(), "{f} is a stale temporary of ours");
    }
}

/// Generates a tiny data set once per test that needs it.
fn tiny_dataset(dir: &Path) -> PathBuf {
    let cfg = tiny_config(dir, 4);
    let out = dir.join("data");
    let made = generate(&cfg, &out, &[]);
    assert!(made.status.success(), "{}", text(&made));
    out
}

fn verify(dir: &Path) -> Output {
    mandoline().arg("verify").arg(dir).output().expect("runs")
}

fn edit_manifest(dir: &Path, f: impl FnOnce(&mut serde_json::Value)) {
    let path = dir.join("manifest.json");
    let mut v: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(&path).expect("read")).expect("json");
    f(&mut v);
    std::fs::write(&path, serde_json::to_string_pretty(&v).expect("json")).expect("write");
}

fn sha_hex(bytes: &[u8]) -> String {
    mandoline::engine::dataset::sha256_hex(bytes)
}

#[test]
fn verify_trusts_nothing_in_the_manifest() {
    let dir = tempfile::tempdir().expect("tmp");
    let clean = tiny_dataset(dir.path());
    let ok = verify(&clean);
    assert!(ok.status.success(), "{}", text(&ok));
    let original = std::fs::read_to_string(clean.join("manifest.json")).expect("read");

    type Edit = Box<dyn Fn(&mut serde_json::Value)>;
    let cases: Vec<(&str, Edit, &str)> = vec![
        (
            "the seed changed inside the config (hash updated to match)",
            Box::new(|v| {
                let c = v["config"].as_str().expect("config").replace("seed: 7", "seed: 8");
                v["config_sha256"] = sha_hex(c.as_bytes()).into();
                v["config"] = c.into();
            }),
            "seed is 7, but its config gives 8",
        ),
        (
            "the top-level seed changed",
            Box::new(|v| v["seed"] = 8.into()),
            "seed is 8, but its config gives 7",
        ),
        ("config_sha256 changed", Box::new(|v| v["config_sha256"] = "00".repeat(32).into()), "config_sha256"),
        ("height 16 -> 17", Box::new(|v| v["height"] = 17.into()), "height is 17, but its config gives 16"),
        (
            "a shard's entry dropped",
            Box::new(|v| {
                v["shards"].as_array_mut().expect("shards").pop();
            }),
            "is on disk but not in the manifest",
        ),
    ];
    for (what, edit, needle) in cases {
        std::fs::write(clean.join("manifest.json"), &original).expect("restore");
        edit_manifest(&clean, edit);
        let out = verify(&clean);
        let all = text(&out);
        assert!(!out.status.success(), "{what}: verify passed:\n{all}");
        assert!(all.contains(needle), "{what}: expected {needle:?} in:\n{all}");
        assert!(!all.contains("panicked"), "{all}");
    }
    // The sidecar's numbers: both sides of a mismatch are named.
    std::fs::write(clean.join("manifest.json"), &original).expect("restore");
    let sidecar = clean.join("shard-00000.safetensors.json");
    let mut info: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(&sidecar).expect("read")).expect("json");
    info["range"] = 5.into();
    std::fs::write(&sidecar, info.to_string()).expect("write");
    let all = text(&verify(&clean));
    assert!(all.contains("its sidecar's range is 5 ids, the manifest's 2"), "{all}");
}

#[test]
fn a_physics_failure_stops_the_script_with_exit_4_when_it_happens() {
    let dir = tempfile::tempdir().expect("tmp");
    let path = dir.path().join("fault.ron");
    // Any fall is "too fast" at max_speed 1 mm/s; the later cut misses.
    let scene = common::scene_text(common::CUCUMBER, "Settle(0.5),\n        Cut((x: 0.15, z: 0.04)),")
        .replace("name: \"t\",", "name: \"t\",\n    physics: (max_speed: 0.001),");
    std::fs::write(&path, scene).expect("write");
    let out =
        mandoline().arg(&path).arg("-q").arg("--out").arg(dir.path().join("out")).output().expect("runs");
    let all = text(&out);
    assert_eq!(out.status.code(), Some(4), "{all}");
    assert!(
        all.contains("script[0]: physics failed") && all.contains("faster than physics.max_speed"),
        "{all}"
    );
    assert!(!all.contains("misses every fragment"), "the fault is reported, not the later step: {all}");
}

/// Runs `scene` step by step and returns the lowest any piece's lowest
/// point came to the board's top surface, metres (negative: inside it).
fn lowest_over_run(scene: Scene) -> (f64, mandoline::engine::run::RunReport) {
    let dir = tempfile::tempdir().expect("tmp");
    let mut sim = SceneRun::new(scene, dir.path());
    let mut lowest = f64::INFINITY;
    let report = loop {
        sim.step();
        let report = sim.report();
        for f in &report.fragments {
            lowest = lowest.min(f.lowest);
        }
        let status = sim.app().world().resource::<mandoline::engine::script::ScriptRunner>().status.clone();
        match status {
            mandoline::engine::script::ScriptStatus::Running => {}
            mandoline::engine::script::ScriptStatus::Finished => break report,
            mandoline::engine::script::ScriptStatus::Failed(e) => panic!("{e}"),
        }
        assert!(report.clock.steps < 20_000, "the script did not finish");
    };
    (lowest, report)
}

#[test]
fn slices_pushed_toward_their_neighbours_stay_on_the_board() {
    // The two reproductions: a bar cut three times from one end, each
    // slide pushing the new slice toward the previous one; a potato cut
    // three times in a cross-hatch. Before the fix the bar's second slice
    // went 21 mm into the board (and was then reported as off the board).
    let bar = "(shape: Cuboid(size: (0.16, 0.04, 0.02)), skin: (0.7, 0.3, 0.2), flesh: (0.95, 0.85, 0.7)),";
    let bar_script = "Settle(0.5), Cut((x: -0.068, z: 0.025, b: -0.008)), Settle(0.5), \
                      Cut((x: -0.058, z: 0.025, b: -0.008)), Settle(0.5), Cut((x: -0.048, z: 0.025, b: -0.008)), Settle(3.0),";
    let potato =
        "(shape: Potato(size: (0.09, 0.07, 0.05)), skin: (0.6, 0.45, 0.25), flesh: (0.95, 0.9, 0.7)),";
    let potato_script = "Settle(0.5), Cut((x: -0.035, z: 0.06, yaw: 1.5707963, b: 0.006)), Settle(0.5), \
                         Cut((x: -0.01, z: 0.06, b: -0.008)), Settle(0.5), \
                         Cut((x: 0.015, z: 0.06, b: 0.008)), Settle(3.0),";
    for (name, ing, script) in [("bar", bar, bar_script), ("potato", potato, potato_script)] {
        let scene = Scene::parse(&common::scene_text(ing, script), format!("{name}.ron")).expect("valid");
        let (lowest, report) = lowest_over_run(scene);
        assert!(report.health.is_ok(), "{name}: {:?}", report.health.notes);
        assert!(
            lowest >= -BOARD_PENETRATION_TOLERANCE,
            "{name}: a piece went {:.2} mm into the board",
            -lowest * 1e3
        );
        assert!(report.fragments.iter().all(|f| f.on_board), "{name}: {:?}", report.fragments);
        assert_eq!(report.cuts.splits, 3, "{name}");
    }
}

mod properties {
    use super::*;
    use mandoline::core::mesh::{MIN_EDGE, Mesh, Plane, SplitOptions, SplitResult, split, split_into_pieces};
    use mandoline::engine::physics::support_penetration;
    use proptest::prelude::*;
    use proptest::test_runner::RngSeed;

    /// A random valid one-ingredient scene in RON.
    fn scene_for(kind: u8, size: (f64, f64, f64), pose: (f64, f64, f64)) -> String {
        let (l, w, h) = size;
        let shape = match kind % 5 {
            0 => format!("Cuboid(size: ({l}, {w}, {h}))"),
            1 => format!("Cylinder(length: {l}, radius: {})", 0.5 * w),
            2 => format!("Cucumber(length: {l}, radius: {})", 0.5 * w),
            3 => format!("Carrot(length: {l}, radius: {}, tip_radius: {})", 0.5 * w, 0.15 * w),
            _ => format!("Potato(size: ({l}, {w}, {h}))"),
        };
        let ing = format!(
            "(shape: {shape}, skin: (0.5, 0.4, 0.2), flesh: (0.9, 0.9, 0.8), pose: (x: {}, y: {}, yaw: {})),",
            pose.0, pose.1, pose.2
        );
        common::scene_text(&ing, "Settle(0.5),")
    }

    proptest! {
        #![proptest_config(ProptestConfig {
            cases: 16,
            failure_persistence: None,
            rng_seed: RngSeed::Fixed(12),
            ..ProptestConfig::default()
        })]

        /// After any cut of a random valid scene, at every physics step, no
        /// piece reaches more than BOARD_PENETRATION_TOLERANCE into the board.
        #[test]
        fn no_piece_is_ever_inside_the_board(
            kind in 0u8..5,
            size in (0.07f64..0.14, 0.025f64..0.045, 0.02f64..0.04),
            pose in (-0.03f64..0.03, -0.02f64..0.02, -0.5f64..0.5),
            cuts in prop::collection::vec((0.2f64..0.8, -0.4f64..0.4, -1.2f64..1.2, -0.02f64..0.02), 1..4),
        ) {
            let scene = Scene::parse(&scene_for(kind, size, pose), "random.ron").expect("valid scene");
            let k = scene.file.world.kitchen;
            let origin = k.board_origin();
            let dir = tempfile::tempdir().expect("tmp");
            let mut sim = SceneRun::new(scene, dir.path());
            let mut deepest = f64::NEG_INFINITY;
            let mut track = |sim: &mut SceneRun| {
                let world = sim.app().world_mut();
                let mut q = world.query::<(&mandoline::engine::fragment::Fragment, &mandoline::engine::fragment::Pose)>();
                for (f, p) in q.iter(world) {
                    let d = support_penetration(&k, f.mesh.positions.iter().map(|v| p.transform_point(*v) - origin));
                    deepest = deepest.max(d);
                }
            };
            for _ in 0..120 {
                sim.step();
                track(&mut sim);
            }
            let mut made = 0;
            for (along, roll, yaw, b) in cuts {
                // Aim at the largest piece: its centre along its long side.
                let frags = sim.fragments_on_board();
                let Some((_, _, mesh)) = frags.iter().max_by(|a, b| a.1.total_cmp(&b.1)) else { break };
                let (lo, hi) = mesh.bounds();
                let target = lo + (hi - lo) * glam::DVec3::new(along, 0.5, 1.0);
                let reach = 0.5 * 0.13 - 0.03;
                let m = mandoline::core::manipulation::Manipulation {
                    x: target.x - yaw.sin() * reach,
                    y: target.y + yaw.cos() * reach,
                    z: hi.z + 0.002,
                    roll,
                    pitch: 0.0,
                    yaw,
                    a: 0.0,
                    b,
                };
                if sim.cut(m, 0.0).is_ok() {
                    made += 1;
                }
                for _ in 0..240 {
                    sim.step();
                    track(&mut sim);
                }
            }
            let report = sim.report();
            // A case whose random cuts were all infeasible judges nothing.
            prop_assume!(made >= 1);
            prop_assert!(report.health.below_board == 0, "{:?}", report.health.notes);
            prop_assert!(
                deepest <= BOARD_PENETRATION_TOLERANCE,
                "a piece reached {:.2} mm into the board after {made} cut(s)",
                deepest * 1e3
            );
        }

        /// Scene text mutated at random (bytes replaced, numbers swapped for
        /// extreme ones) parses, validates and runs a few steps without a
        /// panic; a refusal names the file.
        #[test]
        fn mutated_scenes_never_panic(
            which in 0usize..3,
            edits in prop::collection::vec((0.0f64..1.0, 0usize..12), 1..4),
        ) {
            let name = ["cucumber", "carrot_and_potato", "block_and_cylinder"][which];
            let mut text = std::fs::read_to_string(common::root(&format!("scenes/{name}.ron"))).expect("read");
            const SUBST: [&str; 12] =
                ["1e20", "-1e20", "0.0", "1e-300", "NaN", "inf", "-0.0", "4e-9", "30000", "\"..\"", ")", "(("];
            for (at, what) in edits {
                // Replace the number (or the character) at a random place.
                let mut i = ((text.len() as f64) * at) as usize;
                while !text.is_char_boundary(i) {
                    i -= 1;
                }
                let bytes = text.as_bytes();
                let mut j = i;
                while j < bytes.len() && (bytes[j].is_ascii_digit() || bytes[j] == b'.' || bytes[j] == b'-' || bytes[j] == b'e') {
                    j += 1;
                }
                let j = if j == i { (i + 1).min(text.len()) } else { j };
                let j = (j..=text.len()).find(|&j| text.is_char_boundary(j)).unwrap_or(text.len());
                text.replace_range(i..j, SUBST[what]);
            }
            let outcome = std::panic::catch_unwind(|| match Scene::parse(&text, "mutated.ron") {
                Err(e) => {
                    let msg = e.to_string();
                    assert!(msg.starts_with("mutated.ron"), "{msg}");
                }
                Ok(scene) => {
                    let dir = tempfile::tempdir().expect("tmp");
                    let mut sim = SceneRun::new(scene, dir.path());
                    for _ in 0..60 {
                        sim.step();
                    }
                }
            });
            prop_assert!(outcome.is_ok(), "panicked on:\n{text}");
        }

        /// Random convex meshes cut by random planes, many of them through
        /// or a hair from a vertex: never a panic; every pair is closed, keeps
        /// the volume, and keeps no collapsible edge under MIN_EDGE.
        #[test]
        fn the_splitter_survives_planes_through_and_near_vertices(
            points in prop::collection::vec((-0.05f64..0.05, -0.05f64..0.05, -0.05f64..0.05), 8..40),
            vertex in 0usize..40,
            offset_exp in -14i32..-3,
            normal in (-1.0f64..1.0, -1.0f64..1.0, -1.0f64..1.0),
        ) {
            let pts: Vec<glam::Vec3> = points.iter().map(|p| glam::Vec3::new(p.0 as f32, p.1 as f32, p.2 as f32)).collect();
            let (v, t) = mandoline::rapier::parry::transformation::convex_hull(&pts);
            prop_assume!(v.len() >= 4);
            let mut mesh = Mesh::default();
            mesh.positions = v.iter().map(|p| p.as_dvec3()).collect();
            mesh.triangles = t.clone();
            mesh.tags = vec![mandoline::core::mesh::FaceTag::Skin; t.len()];
            prop_assume!(mesh.check_closed().is_ok());
            let n = glam::DVec3::new(normal.0, normal.1, normal.2);
            prop_assume!(n.length() > 0.1);
            let through = mesh.positions[vertex % mesh.positions.len()];
            let plane = Plane::from_point_normal(through + n.normalize() * 10f64.powi(offset_exp), n);
            let opts = SplitOptions { epsilon: 1e-9, min_thickness: 1e-4, min_volume: 1e-12 };
            let parent = mesh.volume();
            let split_result = std::panic::catch_unwind(|| split(&mesh, &plane, &opts));
            prop_assert!(split_result.is_ok(), "split panicked");
            if let Ok(Ok(SplitResult::Pair { negative, positive })) = split_result {
                for half in [&negative, &positive] {
                    prop_assert!(half.check_closed().is_ok(), "{:?}", half.check_closed());
                }
                let sum = negative.volume() + positive.volume();
                prop_assert!(((sum - parent) / parent).abs() < 1e-9, "volumes {sum} vs {parent}");
                for half in [negative, positive] {
                    prop_assert!(half.clone().collapse_short_edges(MIN_EDGE) == 0, "a collapsible edge under MIN_EDGE was left");
                }
            }
            prop_assert!(std::panic::catch_unwind(|| split_into_pieces(&mesh, &plane, &opts)).is_ok());
        }
    }
}

/// Issue 32: every numeric flag of the planning and evaluation commands is
/// bounded, `--jobs 0` is refused everywhere, a plan's budget is checked
/// before it starts, and an unwritable output is bad input, all before
/// anything is simulated.
#[test]
fn planning_and_evaluation_flags_are_bounded_before_anything_runs() {
    let dir = tempfile::tempdir().expect("tmp");
    let data = tiny_dataset(dir.path());
    let run = |args: &[&str]| {
        let started = std::time::Instant::now();
        let out = mandoline().args(args).arg("--data").arg(&data).output().expect("runs");
        assert!(started.elapsed().as_secs() < 20, "{args:?} took {:?}", started.elapsed());
        out
    };
    let sim = ["--planner", "sim-cem", "--renderer", "cpu", "--split", "train"];
    let with = |cmd: &str, extra: &[&str]| -> Vec<String> {
        let mut v = vec![cmd.to_string()];
        v.extend(sim.iter().chain(extra).map(|s| s.to_string()));
        v
    };
    let cases: Vec<(Vec<String>, Vec<&str>)> = vec![
        (with("plan", &["--id", "0", "--jobs", "0"]), vec!["--jobs 0"]),
        (with("eval-plan", &["--jobs", "0"]), vec!["--jobs 0"]),
        (with("plan", &["--id", "0", "--jobs", "100000"]), vec!["--jobs 100000", "1 to 1024"]),
        (
            with("eval-plan", &["--population", "4000000000"]),
            vec!["--population 4000000000", "give 1 to", "2 GB"],
        ),
        (with("eval-plan", &["--elites", "0"]), vec!["--elites 0", "give 1 to 24"]),
        (with("eval-plan", &["--elites", "30"]), vec!["--elites 30", "give 1 to 24"]),
        (with("eval-plan", &["--first-population", "2"]), vec!["--first-population 2", "give 6 to"]),
        (with("eval-plan", &["--cem-iterations", "0"]), vec!["--cem-iterations 0"]),
        (with("eval-plan", &["--cem-restarts", "0"]), vec!["--cem-restarts 0"]),
        (
            with("eval-plan", &["--cem-iterations", "100000000"]),
            vec!["--cem-iterations 100000000", "give 1 to", "physics steps"],
        ),
        (with("eval-plan", &["--limit", "0"]), vec!["--limit 0"]),
        (with("eval-plan", &["--steps", "9"]), vec!["--steps 9", "1 to 8"]),
        (
            vec!["eval-plan".into(), "--planner".into(), "random".into(), "--restarts".into(), "0".into()],
            vec!["--restarts 0", "give 1 to"],
        ),
        (
            vec!["eval-plan".into(), "--planner".into(), "random".into(), "--iterations".into(), "0".into()],
            vec!["--iterations 0"],
        ),
        (with("eval-plan", &["--json", "/"]), vec!["--json /", "is a folder"]),
        (
            vec!["eval-predict".into(), "--baseline".into(), "truth".into(), "--limit".into(), "0".into()],
            vec!["--limit 0"],
        ),
        (
            vec![
                "eval-predict".into(),
                "--baseline".into(),
                "truth".into(),
                "--figure-rows".into(),
                "1000".into(),
            ],
            vec!["--figure-rows 1000", "1 to 64"],
        ),
        (
            vec!["eval-predict".into(), "--baseline".into(), "truth".into(), "--figure".into(), "/".into()],
            vec!["--figure /", "is a folder"],
        ),
        (vec!["negatives".into(), "--jobs".into(), "0".into()], vec!["--jobs 0"]),
        (vec!["negatives".into(), "--limit".into(), "0".into()], vec!["--limit 0"]),
        (
            vec!["negatives".into(), "--shifts-cm".into(), vec!["1"; 300].join(",")],
            vec!["--shifts-cm 300", "give 1 to 246"],
        ),
        (
            vec!["predict".into(), "--model".into(), "no-model".into(), "--n".into(), "1000".into()],
            vec!["--n 1000", "1 to 64"],
        ),
        (
            vec!["predict".into(), "--model".into(), "no-model".into(), "--out".into(), "/".into()],
            vec!["--out /"],
        ),
    ];
    for (args, needles) in &cases {
        let args: Vec<&str> = args.iter().map(String::as_str).collect();
        assert_bad_input(&run(&args), needles);
    }
    // The whole run's budget: one plan of a million simulations fits, a
    // goal of two such plans does not; the flag to lower is named.
    let big =
        ["--population", "500", "--first-population", "500", "--cem-iterations", "2000", "--limit", "1"];
    assert_bad_input(
        &run(&with("eval-plan", &[&big[..], &["--steps", "2"]].concat())
            .iter()
            .map(String::as_str)
            .collect::<Vec<_>>()),
        &["steps, over the limit of 1e10", "lower --cem-iterations 2000 (to at most", "--steps 2"],
    );
    assert!(!dir.path().join("plan_0.png").exists(), "nothing was written");
}

/// Issue 32: SIGINT during `eval-plan` ends it within a second, with exit
/// 130 and no JSON report, whole or half-written.
#[test]
fn an_interrupted_eval_plan_stops_at_once_and_writes_nothing() {
    let dir = tempfile::tempdir().expect("tmp");
    let data = tiny_dataset(dir.path());
    let out = dir.path().join("report");
    std::fs::create_dir_all(&out).expect("mkdir");
    let json = out.join("plans.json");
    // A long search: many plans of a broad first population.
    let mut child = mandoline()
        .args([
            "eval-plan",
            "-q",
            "--planner",
            "sim-cem",
            "--renderer",
            "cpu",
            "--split",
            "train",
            "--jobs",
            "1",
        ])
        .args(["--first-population", "4000", "--data"])
        .arg(&data)
        .arg("--json")
        .arg(&json)
        .stdout(std::process::Stdio::null())
        .stderr(std::process::Stdio::piped())
        .spawn()
        .expect("starts");
    std::thread::sleep(std::time::Duration::from_millis(2500));
    assert!(child.try_wait().expect("polls").is_none(), "eval-plan ended before it was interrupted");
    // SAFETY: kill() with a child's pid and SIGINT has no memory effects.
    let rc = unsafe { libc::kill(child.id() as libc::pid_t, libc::SIGINT) };
    assert_eq!(rc, 0, "kill");
    let sent = std::time::Instant::now();
    let status = loop {
        if let Some(s) = child.try_wait().expect("polls") {
            break s;
        }
        if sent.elapsed().as_secs() > 20 {
            let _ = child.kill();
            panic!("eval-plan did not stop within 20 s of SIGINT");
        }
        std::thread::sleep(std::time::Duration::from_millis(20));
    };
    let stopped_in = sent.elapsed();
    let stderr = std::io::read_to_string(child.stderr.take().expect("stderr")).expect("reads");
    assert_eq!(status.code(), Some(130), "{stderr}");
    assert!(stderr.contains("interrupted") && !stderr.contains("panicked"), "{stderr}");
    // A second on an idle machine; the 2-core CI machine is shared.
    assert!(stopped_in.as_secs_f64() < 3.0, "stopped {stopped_in:?} after SIGINT");
    let left: Vec<_> = std::fs::read_dir(&out).expect("ls").flatten().map(|e| e.path()).collect();
    assert!(left.is_empty(), "an interrupted eval-plan left {left:?}");
}
