//! EMD-net timings at the paper's sizes, to set beside
//! `../shared/reference/emd_torch.py` run in the same window with the same
//! thread count (docs/benchmarks.md):
//!
//! - `emd_train_step/<HxW>`: one Adam step on batch 16 with
//!   `loss_s + loss_c + 2 loss_r` (the reference's `train` mode);
//! - `emd_train_step_unbatched/64x128`: the same step with s0 and s1
//!   encoded apart and the three latents decoded apart, as the reference
//!   does;
//! - `emd_forward/<HxW>`: one prediction D(M(E(s0), m)) of batch 16, no
//!   gradients;
//! - `emd_plan_iteration/<HxW>`: one planning iteration for 10 candidates:
//!   M and D forward from a latent encoded once, the loss to the goal, and
//!   the gradient with respect to the manipulation only (the reference's
//!   `plan` mode).
//!
//! - `compose_train_step/64x128` and `compose_plan_iteration/64x128`: the
//!   same two for the compositing network (the default,
//!   `configs/train/train_compose_64x128.ron`'s sizes, change-weighted loss), to set
//!   beside `benches/compose_torch.py`, its PyTorch mirror.
//!
//! Threads: rayon's pool (`RAYON_NUM_THREADS`, default all cores).
//!
//! `MANDOLINE_BENCH_DEVICE=tch` runs the two compositing benches on burn's
//! LibTorch backend instead of flex (built with `--features tch`;
//! docs/training.md, "Backends"); LibTorch's threads follow `OMP_NUM_THREADS`.

use burn::optim::{AdamConfig, GradientsParams};
use burn::prelude::*;
use burn::tensor::Distribution;
use criterion::{Criterion, criterion_group, criterion_main};
use mandoline::learn::model::compose::{ConvKind, ManipulationInput, Stem};
use mandoline::learn::model::{
    ComposeConfig, EmdConfig, LossWeights, MANIPULATION_DIM, NetworkConfig, PlaneGeometry,
};
use std::time::Duration;

// As in the binary: glibc's malloc maps and unmaps every tensor over 32 MB
// afresh (page faults were a fifth of a training step); mimalloc reuses them.
#[global_allocator]
static ALLOC: mimalloc::MiMalloc = mimalloc::MiMalloc;

const SIZES: [(usize, usize); 2] = [(64, 128), (128, 256)];

fn inputs(b: usize, h: usize, w: usize, device: &Device) -> (Tensor<4>, Tensor<4>, Tensor<2>) {
    (
        Tensor::random([b, 4, h, w], Distribution::Uniform(0.0, 1.0), device),
        Tensor::random([b, 4, h, w], Distribution::Uniform(0.0, 1.0), device),
        Tensor::random([b, MANIPULATION_DIM], Distribution::Uniform(-1.0, 1.0), device),
    )
}

fn train_step(c: &mut Criterion) {
    let mut g = c.benchmark_group("emd_train_step");
    g.sample_size(10).warm_up_time(Duration::from_secs(1)).measurement_time(Duration::from_secs(20));
    for (h, w) in SIZES {
        let device = Device::flex().autodiff();
        device.seed(0);
        let mut model = Some(EmdConfig::new().with_height(h).with_width(w).init(&device).expect("valid"));
        let mut optim = AdamConfig::new().init();
        let (s0, s1, m) = inputs(16, h, w, &device);
        let weights = LossWeights::new();
        g.bench_function(format!("{h}x{w}"), |b| {
            b.iter(|| {
                let net = model.take().expect("model");
                let l = net.losses(s0.clone(), s1.clone(), m.clone(), &weights);
                let grads = GradientsParams::from_grads(l.total.backward(), &net);
                model = Some(optim.step(1e-4, net, grads));
                l.loss_s.into_scalar::<f32>()
            })
        });
    }
    g.finish();
}

/// The same step written as the reference writes it (two encoder passes,
/// three decoder passes), to show what batching them saves.
fn train_step_unbatched(c: &mut Criterion) {
    let mut g = c.benchmark_group("emd_train_step_unbatched");
    g.sample_size(10).warm_up_time(Duration::from_secs(1)).measurement_time(Duration::from_secs(20));
    let (h, w) = (64, 128);
    let device = Device::flex().autodiff();
    device.seed(0);
    let mut model = Some(EmdConfig::new().with_height(h).with_width(w).init(&device).expect("valid"));
    let mut optim = AdamConfig::new().init();
    let (s0, s1, m) = inputs(16, h, w, &device);
    g.bench_function(format!("{h}x{w}"), |b| {
        b.iter(|| {
            let net = model.take().expect("model");
            let c0 = net.encode(s0.clone());
            let c1 = net.encode(s1.clone());
            let c1p = net.manipulate(c0.clone(), m.clone());
            let mse4 = |a: Tensor<4>, b: Tensor<4>| (a - b).square().mean();
            let loss = mse4(net.decode(c1p.clone()), s1.clone())
                + (c1p - c1.clone()).square().mean()
                + mse4(net.decode(c0), s0.clone())
                + mse4(net.decode(c1), s1.clone());
            let grads = GradientsParams::from_grads(loss.backward(), &net);
            model = Some(optim.step(1e-4, net, grads));
        })
    });
    g.finish();
}

fn forward(c: &mut Criterion) {
    let mut g = c.benchmark_group("emd_forward");
    g.sample_size(10).warm_up_time(Duration::from_secs(1)).measurement_time(Duration::from_secs(5));
    for (h, w) in SIZES {
        let device = Device::flex();
        device.seed(0);
        let model = EmdConfig::new().with_height(h).with_width(w).init(&device).expect("valid");
        let (s0, _, m) = inputs(16, h, w, &device);
        g.bench_function(format!("{h}x{w}"), |b| b.iter(|| model.predict(s0.clone(), m.clone()).into_data()));
    }
    g.finish();
}

fn plan_iteration(c: &mut Criterion) {
    let mut g = c.benchmark_group("emd_plan_iteration");
    g.sample_size(10).warm_up_time(Duration::from_secs(1)).measurement_time(Duration::from_secs(10));
    for (h, w) in SIZES {
        let device = Device::flex().autodiff();
        device.seed(0);
        let model = EmdConfig::new().with_height(h).with_width(w).init(&device).expect("valid");
        let (s_init, goal, _) = inputs(1, h, w, &device);
        let goal = goal.repeat_dim(0, 10);
        // Encode the initial state once and repeat its latent per candidate.
        let c0 = model.encode(s_init).detach().repeat_dim(0, 10);
        let mut m = Tensor::<2>::random([10, MANIPULATION_DIM], Distribution::Uniform(-1.0, 1.0), &device);
        g.bench_function(format!("{h}x{w}_10_candidates"), |b| {
            b.iter(|| {
                let (losses, grad) =
                    model.manipulation_gradient(c0.clone(), m.clone(), goal.clone()).expect("gradient");
                m = (m.clone().inner() - grad.mul_scalar(0.1)).autodiff();
                losses
            })
        });
    }
    g.finish();
}

/// The compositing network at the shipped sizes.
/// The compositing benches' device: flex, or `MANDOLINE_BENCH_DEVICE`.
fn compose_device() -> Device {
    let name = std::env::var("MANDOLINE_BENCH_DEVICE").unwrap_or_else(|_| "flex".into());
    let choice: mandoline::learn::train::DeviceChoice = name.parse().expect("MANDOLINE_BENCH_DEVICE");
    choice.device().expect("MANDOLINE_BENCH_DEVICE is built in").autodiff()
}

fn compose_config() -> NetworkConfig {
    NetworkConfig::Compose(ComposeConfig {
        channels: vec![16, 32, 64, 96],
        geometry: Some(PlaneGeometry::default()),
        ..ComposeConfig::default()
    })
}

fn compose_train_step(c: &mut Criterion) {
    let mut g = c.benchmark_group("compose_train_step");
    g.sample_size(10).warm_up_time(Duration::from_secs(1)).measurement_time(Duration::from_secs(20));
    let (h, w) = (64, 128);
    let device = compose_device();
    let mut model = Some(compose_config().init_seeded(&device, 0).expect("valid"));
    let mut optim = AdamConfig::new().init();
    let (s0, s1, m) = inputs(16, h, w, &device);
    let weights = LossWeights { change: 10.0, ..LossWeights::new() };
    g.bench_function(format!("{h}x{w}"), |b| {
        b.iter(|| {
            let net = model.take().expect("model");
            let l = net.losses(s0.clone(), s1.clone(), m.clone(), &weights);
            let grads = GradientsParams::from_grads(l.total.backward(), &net);
            model = Some(optim.step(1e-3, net, grads));
            l.loss_s.into_scalar::<f32>()
        })
    });
    g.finish();
}

fn compose_plan_iteration(c: &mut Criterion) {
    let mut g = c.benchmark_group("compose_plan_iteration");
    g.sample_size(10).warm_up_time(Duration::from_secs(1)).measurement_time(Duration::from_secs(10));
    let (h, w) = (64, 128);
    let device = compose_device();
    let model = compose_config().init_seeded(&device, 0).expect("valid");
    let (s_init, goal, _) = inputs(1, h, w, &device);
    let goal = goal.repeat_dim(0, 10);
    let prepared = model.prepare(s_init).repeat(10).detach();
    let mut m = Tensor::<2>::random([10, MANIPULATION_DIM], Distribution::Uniform(-1.0, 1.0), &device);
    g.bench_function(format!("{h}x{w}_10_candidates"), |b| {
        b.iter(|| {
            let (losses, grad) =
                model.manipulation_gradient(&prepared, m.clone(), goal.clone()).expect("gradient");
            m = (m.clone().inner() - grad.mul_scalar(0.1)).autodiff();
            losses
        })
    });
    g.finish();
}

/// The CPU-step variants of the compositing network
/// (docs/experiments/cpu-step-network.md): name, stem, channels, 3x3
/// convolutions, how `m` enters.
const VARIANTS: [(&str, Stem, &[usize], ConvKind, ManipulationInput); 10] = [
    ("default", Stem::Full, &[16, 32, 64, 96], ConvKind::Dense, ManipulationInput::Tiled),
    ("bias", Stem::Full, &[16, 32, 64, 96], ConvKind::Dense, ManipulationInput::Bias),
    ("separable", Stem::Full, &[16, 32, 64, 96], ConvKind::Separable, ManipulationInput::Tiled),
    ("grouped4", Stem::Full, &[16, 32, 64, 96], ConvKind::Grouped(4), ManipulationInput::Tiled),
    ("s2d", Stem::SpaceToDepth, &[32, 64, 96], ConvKind::Dense, ManipulationInput::Tiled),
    ("s2d_bias", Stem::SpaceToDepth, &[32, 64, 96], ConvKind::Dense, ManipulationInput::Bias),
    ("s2d_narrow_bias", Stem::SpaceToDepth, &[24, 48, 96], ConvKind::Dense, ManipulationInput::Bias),
    ("s2d_grouped4_bias", Stem::SpaceToDepth, &[32, 64, 96], ConvKind::Grouped(4), ManipulationInput::Bias),
    ("s2d_separable_bias", Stem::SpaceToDepth, &[32, 64, 96], ConvKind::Separable, ManipulationInput::Bias),
    ("s2d4_bias", Stem::SpaceToDepth, &[32, 64, 96, 128], ConvKind::Dense, ManipulationInput::Bias),
];

/// One training step of each CPU-step variant, batch 16 at 64x128, the
/// change-weighted loss (`compose_cpu_step/<variant>`; filter by name to
/// interleave rounds).
fn compose_cpu_step(c: &mut Criterion) {
    let mut g = c.benchmark_group("compose_cpu_step");
    g.sample_size(10).warm_up_time(Duration::from_secs(2)).measurement_time(Duration::from_secs(15));
    let (h, w) = (64, 128);
    let device = compose_device();
    let (s0, s1, m) = inputs(16, h, w, &device);
    let weights = LossWeights { change: 10.0, ..LossWeights::new() };
    for (name, stem, channels, conv, manipulation_input) in VARIANTS {
        let cfg = NetworkConfig::Compose(ComposeConfig {
            channels: channels.to_vec(),
            geometry: Some(PlaneGeometry::default()),
            stem,
            conv,
            manipulation_input,
            ..ComposeConfig::default()
        });
        let net = cfg.init_seeded(&device, 0).expect("valid");
        // Beside compose_torch.py's "params", to check the mirror.
        eprintln!("compose_cpu_step/{name}: {} parameters", net.num_params());
        let mut model = Some(net);
        let mut optim = AdamConfig::new().init();
        g.bench_function(name, |b| {
            b.iter(|| {
                let net = model.take().expect("model");
                let l = net.losses(s0.clone(), s1.clone(), m.clone(), &weights);
                let grads = GradientsParams::from_grads(l.total.backward(), &net);
                model = Some(optim.step(1e-3, net, grads));
                l.loss_s.into_scalar::<f32>()
            })
        });
    }
    g.finish();
}

/// What caching the input channels could save: the board points and the
/// plane and coordinate channels of a batch of 16 at 64x128, with their
/// 2x2 pools, as a training step builds them.
fn compose_input_channels(c: &mut Criterion) {
    let mut g = c.benchmark_group("compose_input_channels");
    g.sample_size(10).warm_up_time(Duration::from_secs(1)).measurement_time(Duration::from_secs(5));
    let device = compose_device();
    let cfg = ComposeConfig {
        channels: vec![16, 32, 64, 96],
        geometry: Some(PlaneGeometry::default()),
        ..ComposeConfig::default()
    };
    let net = cfg.init(&device).expect("valid");
    let (s0, _, m) = inputs(16, 64, 128, &device);
    g.bench_function("64x128", |b| {
        b.iter(|| {
            let p = net.prepare(s0.clone());
            let plane = net.plane_features(p.points.clone(), m.clone());
            let mut x = Tensor::cat(vec![plane, p.points.div_scalar(0.2)], 1);
            let mut sum = x.clone().sum();
            for _ in 0..3 {
                let [b, c, h, w] = x.dims();
                x = x.reshape([b, c, h / 2, 2, w / 2, 2]).mean_dim(5).mean_dim(3).reshape([
                    b,
                    c,
                    h / 2,
                    w / 2,
                ]);
                sum = sum + x.clone().sum();
            }
            sum.into_scalar::<f32>()
        })
    });
    g.finish();
}

criterion_group!(
    benches,
    compose_cpu_step,
    compose_input_channels,
    train_step,
    train_step_unbatched,
    forward,
    plan_iteration,
    compose_train_step,
    compose_plan_iteration
);
criterion_main!(benches);
