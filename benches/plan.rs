//! Planning timings through the shipped default model
//! (`assets/models/default`, loaded as `predict` loads it; 64x128):
//!
//! - `plan/backprop_10_restarts`: one whole plan, 10 restarts of iRprop- in
//!   one batch, 100 iterations (no early stop: the worst case);
//! - `plan/cem_same_budget`: CEM on the model with the same 1,000 forward
//!   passes (50 x 20), no gradients;
//! - `plan/sim_cem`: one sim-cem plan (240 + 7 x 24 simulated candidates, on as
//!   many threads as cores) of a
//!   sample of a small generated data set at 64x128, each candidate
//!   branched from one copied world;
//! - `plan/sim_cem_replay_each`: the same plan with every candidate's world
//!   replayed from scratch (`PlanOptions::replay_each`), for the ratio.
//!
//! Threads: rayon's pool (`RAYON_NUM_THREADS`, default all cores).
//!
//! `PLAN_BENCH_ITERATIONS=N` runs backprop for N iterations and CEM for N/5
//! (the same 10 x N forward passes) instead of 100 and 20: a whole plan
//! takes about a minute here, and criterion needs 10 of them. The time is
//! linear in N (no early stop), so multiply by 100/N for a whole plan.

use burn::module::Module;
use burn::prelude::*;
use burn::tensor::Distribution;
use criterion::{Criterion, criterion_group, criterion_main};
use mandoline::core::planner_kind::PlannerKind;
use mandoline::engine::dataset::{Dataset, GenerateConfig, Split};
use mandoline::engine::render::RendererChoice;
use mandoline::lab::eval::eval_plan;
use mandoline::lab::generate::{GenerateOptions, ShardSelection, generate};
use mandoline::learn::model::NetworkConfig;
use mandoline::plan::planner::{
    CemConfig, IrpropConfig, cem, irprop_minus, model_gradient, model_loss, random_starts,
};
use mandoline::plan::solve::PlanOptions;
use std::time::Duration;

#[global_allocator]
static ALLOC: mimalloc::MiMalloc = mimalloc::MiMalloc;

fn plans(c: &mut Criterion) {
    let mut g = c.benchmark_group("plan");
    g.sample_size(10).warm_up_time(Duration::from_secs(1)).measurement_time(Duration::from_secs(30));
    let device = Device::flex().autodiff();
    let dir = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("assets/models/default");
    let (model, _, _) =
        mandoline::learn::train::load_model(&dir, &device).expect("the shipped default model");
    let s0 = Tensor::<4>::random([1, 4, 64, 128], Distribution::Uniform(0.0, 1.0), &device);
    let goal = Tensor::<4>::random([1, 4, 64, 128], Distribution::Uniform(0.0, 1.0), &device);
    let prepared = model.prepare(s0.clone()).detach().repeat(10);
    // No early stop: every restart runs all its iterations.
    let iterations: usize =
        std::env::var("PLAN_BENCH_ITERATIONS").ok().and_then(|v| v.parse().ok()).unwrap_or(100).max(5);
    let cfg = IrpropConfig { patience: usize::MAX, max_iterations: iterations, ..IrpropConfig::default() };
    let cem_cfg = CemConfig { iterations: iterations / 5, ..CemConfig::default() };
    g.bench_function("backprop_10_restarts", |b| {
        b.iter(|| {
            let mut f = model_gradient(&model, &prepared, &goal, &device);
            irprop_minus(&mut f, random_starts(10, &[None; 8], 1), &[None; 8], &cfg).expect("plans")
        })
    });
    let valid = model.valid();
    let inner = device.clone().inner();
    let (s0i, goal_i) = (s0.inner(), goal.inner());
    let prepared_i = valid.prepare(s0i);
    g.bench_function("cem_same_budget", |b| {
        b.iter(|| {
            let mut f = model_loss(&valid, &prepared_i, &goal_i, &inner);
            cem(&mut f, &[None; 8], &cem_cfg, 1).expect("plans")
        })
    });
    g.finish();
}

fn sim_cem(c: &mut Criterion) {
    let base =
        std::fs::read_to_string(concat!(env!("CARGO_MANIFEST_DIR"), "/configs/generate/cuts_64x128.ron"))
            .expect("config");
    let text = base.replace("samples: 2048", "samples: 24");
    let cfg = GenerateConfig::parse(&text, "bench.ron").expect("valid");
    let dir = tempfile::tempdir().expect("tmp");
    let opts = GenerateOptions {
        out_dir: dir.path().to_path_buf(),
        jobs: 2,
        shard: ShardSelection::default(),
        renderer: RendererChoice::Auto,
        preview_samples: 0,
    };
    generate(&cfg, &text, &opts, &|_| {}).expect("generates");
    let data = Dataset::open(dir.path()).expect("opens");
    let net = NetworkConfig::Paper(mandoline::learn::model::EmdConfig::new().with_height(64).with_width(128));
    let plan = PlanOptions {
        planner: PlannerKind::SimCem,
        split: Split::Train,
        limit: Some(1),
        ..Default::default()
    };
    let device = Device::flex().autodiff();
    let mut g = c.benchmark_group("plan");
    g.sample_size(10).warm_up_time(Duration::from_secs(1)).measurement_time(Duration::from_secs(30));
    g.bench_function("sim_cem", |b| {
        b.iter(|| eval_plan(None, &net, &data, &plan, &device, &mut |_, _| {}).expect("plans"))
    });
    // The same plan with every candidate replayed from scratch instead of
    // branched from one copied world: the peer in the same window.
    let each = PlanOptions { replay_each: true, ..plan.clone() };
    g.bench_function("sim_cem_replay_each", |b| {
        b.iter(|| eval_plan(None, &net, &data, &each, &device, &mut |_, _| {}).expect("plans"))
    });
    g.finish();
}

criterion_group!(benches, plans, sim_cem);
criterion_main!(benches);
