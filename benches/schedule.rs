//! What the learner and the planner add to the schedule: the time of one
//! update (one physics step and everything in the schedule) while a cut
//! falls and settles, at 32x64, with and without them.
//!
//! - `schedule_update/bare`: `MandolinePlugins` alone;
//! - `schedule_update/learner_idle`: with `LearnerPlugin` recording and
//!   never stepping (`max_steps: 0`): its systems' own cost;
//! - `schedule_update/learner_training`: its buffer seeded so that its
//!   thread trains a small network the whole time (the schedule hands it
//!   batches and reads its reports), on rayon's pool; `_1_thread` on a
//!   pool of one thread (`LearnerSettings::threads`);
//! - `schedule_update/planner_idle`: with `PlannerPlugin` and no request;
//! - `schedule_update/planner_planning`: with a sim-cem request in
//!   flight, planned on its thread while the cut settles; `_1_thread` on
//!   a pool of one (`PlannerSettings::threads`).
//!
//! - `schedule_update/bare_beside_a_busy_thread`: the control, the bare
//!   world beside a thread that only streams through 64 MB of floats (no
//!   plugin); `bare_beside_2_busy_threads` beside two.
//!
//! One iteration is a cut and `UPDATES` updates; the time printed is per
//! iteration: divide by `UPDATES` (240) for one update. After each variant
//! the bench prints where the schedule's thread spent the timed updates:
//! on a core, or runnable and waiting for one (`/proc/thread-self/schedstat`),
//! which tells a worker that takes the core away from one that slows the
//! core down. The learner's and
//! the planner's threads share the machine's cores with the physics, so on
//! a 2-core machine their work shows up as contention, not as schedule cost.

use bevy_app::App;
use criterion::{Criterion, criterion_group, criterion_main};
use mandoline::core::manipulation::Manipulation;
use mandoline::core::planner_kind::PlannerKind;
use mandoline::core::scene::Scene;
use mandoline::engine::knife::RequestCut;
use mandoline::engine::plugin::MandolinePlugins;
use mandoline::engine::render::RendererChoice;
use mandoline::learn::model::NetworkConfig;
use mandoline::learn::plugin::{LearnerPlugin, LearnerSettings, LearnerStatus, ReplayBuffer};
use mandoline::learn::train::{Learner, NetworkSpec, TrainConfig};
use mandoline::plan::planner::CemConfig;
use mandoline::plan::plugin::{PlanGoal, PlanRequest, PlannerPlugin, PlannerSettings};
use mandoline::plan::solve::PlanOptions;
use std::time::Duration;

#[global_allocator]
static ALLOC: mimalloc::MiMalloc = mimalloc::MiMalloc;

const SCENE: &str = r#"Scene(
    name: "bench",
    seed: 3,
    camera: (resolution: (height: 32, width: 64)),
    ingredients: [(shape: Cucumber(length: 0.22, radius: 0.02), skin: (0.16, 0.36, 0.10),
        flesh: (0.80, 0.88, 0.62), pose: (x: 0.0, y: 0.0, yaw: 0.3))],
    script: [],
)"#;

/// Updates an iteration times after its cut.
const UPDATES: usize = 240;

const CUT: Manipulation =
    Manipulation { x: 0.04, y: 0.012, z: 0.04, roll: 0.0, pitch: 0.0, yaw: 0.3, a: 0.0, b: 0.012 };

#[derive(Clone, Copy)]
enum With {
    Bare,
    /// The learner's threads (`None`: rayon's pool), and whether it trains.
    Learner(Option<usize>, bool),
    /// The planner's threads, and whether a request is in flight.
    Planner(Option<usize>, bool),
}

fn learner() -> Learner {
    let cfg = TrainConfig::parse(
        r#"Train(name: "b", data: "none", out: "none", seed: 1,
            model: (height: 32, width: 64, channels: [8, 16, 16, 32], strides: [1, 2, 2, 2], manipulation_layers: 2),
            batch_size: 4, learning_rate: 0.001, max_steps: 1000000)"#,
        "bench.ron",
    )
    .expect("the config parses");
    let NetworkSpec::Paper(m) = cfg.network_spec() else { panic!("a paper network") };
    let net = NetworkConfig::Paper(m.to_config());
    Learner::new(&cfg, &net, &cfg.device.device().expect("the CPU").autodiff()).expect("a learner")
}

/// A world settled for a second, with what `with` adds; a cut requested.
fn world(with: With) -> App {
    let scene = Scene::parse(SCENE, "bench.ron").expect("the scene parses");
    let mut app = App::new();
    app.add_plugins(MandolinePlugins::new(scene).with_renderer(RendererChoice::Cpu));
    match with {
        With::Bare => {}
        With::Learner(threads, trains) => {
            let max_steps = if trains { None } else { Some(0) };
            let settings = LearnerSettings { min_samples: 4, max_steps, threads, ..Default::default() };
            app.add_plugins(LearnerPlugin::new(learner(), settings));
        }
        With::Planner(threads, _) => {
            let small = CemConfig {
                population: 8,
                first_population: Some(64),
                elites: 3,
                iterations: 3,
                ..Default::default()
            };
            let options = PlanOptions {
                planner: PlannerKind::SimCem,
                sim_cem: small,
                renderer: RendererChoice::Cpu,
                ..Default::default()
            };
            let settings = PlannerSettings { options, settle_seconds: 0.3, threads, ..Default::default() };
            app.add_plugins(PlannerPlugin::new(settings));
        }
    }
    app.finish();
    app.cleanup();
    for _ in 0..120 {
        app.update();
    }
    if matches!(with, With::Learner(..)) {
        // Random pairs, so that the learner trains from the first update.
        let mut buffer = app.world_mut().resource_mut::<ReplayBuffer>();
        let n = 4 * 32 * 64;
        for k in 0..8u64 {
            let s: Vec<f32> = (0..n).map(|i| ((i as u64 * 7 + k * 13) % 97) as f32 / 97.0).collect();
            buffer.push(&s, &s, [0.1; 8], k, 0).expect("a pair of the buffer's size");
        }
        if matches!(with, With::Learner(_, true)) {
            // Training in its steady state when the timing starts.
            while app.world().resource::<LearnerStatus>().steps < 2 {
                app.update();
                std::thread::sleep(Duration::from_millis(1));
            }
        }
    }
    if matches!(with, With::Planner(_, true)) {
        let goal = Manipulation { x: -0.05, ..CUT };
        app.world_mut().write_message(PlanRequest { id: 1, goal: PlanGoal::Cut(goal) });
        // Past the planner's wait for rest and its capture: planning now.
        for _ in 0..40 {
            app.update();
        }
        // The planner's thread has the job: planning when the timing starts.
        std::thread::sleep(Duration::from_millis(20));
    }
    app.world_mut().write_message(RequestCut { manipulation: CUT, cut: 0 });
    app
}

/// Where the schedule's thread spent the timed updates: running on a
/// core, or runnable and waiting for one (the kernel's
/// `/proc/thread-self/schedstat`), summed over the timed iterations.
#[derive(Default)]
struct Split {
    iterations: u64,
    wall: Duration,
    on_cpu_ns: u64,
    waiting_ns: u64,
}

/// The calling thread's (time on a core, time waiting for one), ns.
fn schedstat() -> (u64, u64) {
    let text = std::fs::read_to_string("/proc/thread-self/schedstat").unwrap_or_default();
    let mut f = text.split_whitespace().map(|x| x.parse::<u64>().unwrap_or(0));
    (f.next().unwrap_or(0), f.next().unwrap_or(0))
}

impl Split {
    /// Times `iters` iterations (a fresh world each, built untimed).
    fn time(&mut self, iters: u64, with: With) -> Duration {
        let mut total = Duration::ZERO;
        for _ in 0..iters {
            let mut app = world(with);
            let (cpu0, wait0) = schedstat();
            let t = std::time::Instant::now();
            for _ in 0..UPDATES {
                app.update();
            }
            let dt = t.elapsed();
            let (cpu1, wait1) = schedstat();
            total += dt;
            self.iterations += 1;
            self.wall += dt;
            self.on_cpu_ns += cpu1.saturating_sub(cpu0);
            self.waiting_ns += wait1.saturating_sub(wait0);
            drop(app);
        }
        total
    }

    fn print(&self, name: &str) {
        let n = self.iterations.max(1) as f64;
        eprintln!(
            "schedule_update/{name}: the schedule's thread per iteration (mean of {}): {:.2} ms wall, {:.2} ms on a core, {:.2} ms waiting for one",
            self.iterations,
            self.wall.as_secs_f64() * 1e3 / n,
            self.on_cpu_ns as f64 / 1e6 / n,
            self.waiting_ns as f64 / 1e6 / n,
        );
    }
}

fn updates(c: &mut Criterion) {
    let mut g = c.benchmark_group("schedule_update");
    g.sample_size(10).warm_up_time(Duration::from_secs(1)).measurement_time(Duration::from_secs(10));
    for (name, with) in [
        ("bare", With::Bare),
        ("learner_idle", With::Learner(None, false)),
        ("learner_training", With::Learner(None, true)),
        ("learner_training_1_thread", With::Learner(Some(1), true)),
        ("planner_idle", With::Planner(None, false)),
        ("planner_planning", With::Planner(None, true)),
        ("planner_planning_1_thread", With::Planner(Some(1), true)),
    ] {
        let mut split = Split::default();
        g.bench_function(name, |b| b.iter_custom(|iters| split.time(iters, with)));
        split.print(name);
    }
    // The controls: the bare world beside one and two threads that only
    // compute (no plugin), to tell the machine's contention from the
    // plugins' cost. On 2 cores, one busy thread leaves the schedule a core;
    // two leave it none.
    for spinners in [1usize, 2] {
        let name = if spinners == 1 {
            "bare_beside_a_busy_thread".to_string()
        } else {
            format!("bare_beside_{spinners}_busy_threads")
        };
        let stop = std::sync::Arc::new(std::sync::atomic::AtomicBool::new(false));
        let threads: Vec<_> = (0..spinners)
            .map(|_| {
                let busy = stop.clone();
                std::thread::spawn(move || {
                    let mut v = vec![1.0f32; 1 << 24];
                    while !busy.load(std::sync::atomic::Ordering::Relaxed) {
                        for x in v.iter_mut() {
                            *x = (*x * 1.000_001).sqrt() + 0.5;
                        }
                    }
                    v[0]
                })
            })
            .collect();
        let mut split = Split::default();
        g.bench_function(&name, |b| b.iter_custom(|iters| split.time(iters, With::Bare)));
        split.print(&name);
        stop.store(true, std::sync::atomic::Ordering::Relaxed);
        for t in threads {
            let _ = t.join();
        }
    }
    g.finish();
}

criterion_group!(benches, updates);
criterion_main!(benches);
