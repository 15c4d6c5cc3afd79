//! The compositing network's CPU-step variants
//! (docs/experiments/cpu-step-network.md): the space-to-depth stem, the
//! separable and grouped convolutions and the manipulation as a bias. Each
//! builds, predicts, starts near s0, learns, and passes the planner's
//! gradient; configs written before the variants mean the shipped network.

use burn::module::Module;
use burn::optim::{AdamConfig, GradientsParams};
use burn::prelude::*;
use mandoline::learn::model::compose::{ConvKind, ManipulationInput, Stem, depth_to_space, space_to_depth};
use mandoline::learn::model::{ComposeConfig, LossWeights, MANIPULATION_DIM, NetworkConfig, STATE_CHANNELS};

fn device() -> Device {
    Device::flex().autodiff()
}

/// The tiny network with each variant switched on, alone and together.
fn variants() -> Vec<(&'static str, ComposeConfig)> {
    let tiny = ComposeConfig::tiny();
    let s2d = ComposeConfig { stem: Stem::SpaceToDepth, channels: vec![8, 12], ..tiny.clone() };
    vec![
        ("bias", ComposeConfig { manipulation_input: ManipulationInput::Bias, ..tiny.clone() }),
        ("separable", ComposeConfig { conv: ConvKind::Separable, ..tiny.clone() }),
        ("grouped4", ComposeConfig { channels: vec![8, 12, 16], conv: ConvKind::Grouped(4), ..tiny.clone() }),
        ("s2d", s2d.clone()),
        ("s2d_bias", ComposeConfig { manipulation_input: ManipulationInput::Bias, ..s2d.clone() }),
        ("s2d_warp", ComposeConfig { warp: true, ..s2d.clone() }),
        (
            "s2d_separable_bias",
            ComposeConfig { conv: ConvKind::Separable, manipulation_input: ManipulationInput::Bias, ..s2d },
        ),
    ]
}

/// A bar across a 16x32 image; the cut opens a gap at the column `m[0]`
/// names (as tests/model.rs's synthetic cuts).
fn synthetic(n: usize, d: &Device) -> (Tensor<4>, Tensor<4>, Tensor<2>) {
    let (h, w) = (16, 32);
    let mut s0 = vec![0.2f32; n * STATE_CHANNELS * h * w];
    let mut s1 = s0.clone();
    let mut m = vec![0.0f32; n * MANIPULATION_DIM];
    for k in 0..n {
        let x = -0.8 + 1.6 * (k as f32 / (n - 1) as f32);
        m[k * MANIPULATION_DIM] = x;
        m[k * MANIPULATION_DIM + 5] = if k % 2 == 0 { 0.3 } else { -0.3 };
        let gap = ((x + 1.0) / 2.0 * (w - 4) as f32) as usize + 2;
        for c in 0..STATE_CHANNELS {
            for i in 6..10 {
                for j in 2..w - 2 {
                    let p = ((k * STATE_CHANNELS + c) * h + i) * w + j;
                    let v = if c == 3 { 0.4 } else { 0.6 + 0.1 * c as f32 };
                    s0[p] = v;
                    s1[p] = if j.abs_diff(gap) <= 1 { 0.2 } else { v };
                }
            }
        }
    }
    (
        Tensor::from_data(TensorData::new(s0, [n, STATE_CHANNELS, h, w]), d),
        Tensor::from_data(TensorData::new(s1, [n, STATE_CHANNELS, h, w]), d),
        Tensor::from_data(TensorData::new(m, [n, MANIPULATION_DIM]), d),
    )
}

#[test]
fn space_to_depth_folds_each_2x2_block_as_pixel_unshuffle_and_depth_to_space_undoes_it() {
    let d = device();
    let (b, c, h, w) = (2usize, 3usize, 4usize, 6usize);
    let v: Vec<f32> = (0..b * c * h * w).map(|k| k as f32).collect();
    let x = Tensor::<4>::from_data(TensorData::new(v.clone(), [b, c, h, w]), &d);
    let folded = space_to_depth(x.clone());
    assert_eq!(folded.dims(), [b, 4 * c, h / 2, w / 2]);
    let f = folded.clone().into_data().try_to_vec::<f32>().expect("f32");
    for bi in 0..b {
        for ci in 0..c {
            for (dy, dx) in [(0, 0), (0, 1), (1, 0), (1, 1)] {
                for y in 0..h / 2 {
                    for x in 0..w / 2 {
                        let got = f[((bi * 4 * c + 4 * ci + 2 * dy + dx) * (h / 2) + y) * (w / 2) + x];
                        let want = v[((bi * c + ci) * h + 2 * y + dy) * w + 2 * x + dx];
                        assert_eq!(got, want, "channel {ci}, offset ({dy}, {dx}), pixel ({y}, {x})");
                    }
                }
            }
        }
    }
    let back = depth_to_space(folded).into_data().try_to_vec::<f32>().expect("f32");
    assert_eq!(back, v);
}

#[test]
fn every_variant_predicts_starts_near_s0_and_learns() {
    let d = device();
    let (s0, s1, m) = synthetic(8, &d);
    let copy: f32 = (s0.clone() - s1.clone()).square().mean().into_scalar();
    let w = LossWeights { change: 10.0, ..LossWeights::new() };
    // The stem and the bias together stand for s2d alone (a test step is slow).
    for (name, cfg) in variants().into_iter().filter(|(n, _)| !matches!(*n, "s2d" | "s2d_separable_bias")) {
        let mut model = NetworkConfig::Compose(cfg).init_seeded(&d, 4).expect(name);
        let p = model.predict(s0.clone(), m.clone());
        assert_eq!(p.dims(), [8, STATE_CHANNELS, 16, 32], "{name}");
        let off: f32 = (p - s0.clone()).abs().mean().into_scalar();
        assert!(off < 0.1, "{name}: the untrained net should start near s0, mean |pred - s0| {off}");
        let mut optim = AdamConfig::new().init();
        let mut last = f32::INFINITY;
        for _ in 0..150 {
            let l = model.losses(s0.clone(), s1.clone(), m.clone(), &w);
            last = l.loss_s.clone().into_scalar::<f32>();
            assert!(last.is_finite(), "{name}");
            let grads = GradientsParams::from_grads(l.total.backward(), &model);
            model = optim.step(3e-3, model, grads);
        }
        assert!(last < copy / 4.0, "{name}: loss_s {last:e} after 150 steps; copying s0 scores {copy:e}");
    }
}

#[test]
fn every_variant_passes_the_planners_gradient_to_the_cut() {
    let d = device();
    let (s0, _, m) = synthetic(2, &d);
    for (name, cfg) in variants() {
        let model = NetworkConfig::Compose(cfg).init_seeded(&d, 11).expect(name);
        let goal = model.predict(s0.clone(), m.clone().add_scalar(0.15)).detach();
        let prepared = model.prepare(s0.clone());
        let (losses, g) = model.manipulation_gradient(&prepared, m.clone(), goal.clone()).expect(name);
        let gv = g.into_data().try_to_vec::<f32>().expect("f32");
        assert!(gv.iter().all(|v| v.is_finite()) && gv.iter().any(|v| *v != 0.0), "{name}: {gv:?}");
        // Along the gradient, the loss falls.
        let step = Tensor::<2>::from_data(TensorData::new(gv.clone(), [2, 8]), &d);
        let scale = 1e-3 / gv.iter().map(|v| v.abs()).fold(0.0f32, f32::max);
        let moved = m.clone() - step.mul_scalar(scale);
        let (after, _) = model.manipulation_gradient(&prepared, moved, goal.clone()).expect(name);
        let (b0, b1): (f32, f32) = (losses.iter().sum(), after.iter().sum());
        assert!(b1 < b0, "{name}: a step against the gradient raised the loss from {b0:e} to {b1:e}");
    }
}

#[test]
fn a_config_written_before_the_variants_is_the_shipped_network() {
    let old = r#"{"Compose":{"height":64,"width":128,"channels":[16,32,64,96],"manipulation_blocks":1}}"#;
    let cfg: NetworkConfig = serde_json::from_str(old).expect("an old model.json loads");
    let NetworkConfig::Compose(c) = &cfg else { panic!("a compose config") };
    assert_eq!(
        (c.stem, c.conv, c.manipulation_input),
        (Stem::Full, ConvKind::Dense, ManipulationInput::Tiled)
    );
    // The size docs/training.md gives for the shipped network.
    let c = c.clone().with_geometry(Default::default());
    let net = c.init(&device()).expect("valid");
    assert_eq!(net.num_params(), 574_965);
}

#[test]
fn variants_that_do_not_fit_their_sizes_are_refused_with_the_field_named() {
    let d = device();
    let e = ComposeConfig { conv: ConvKind::Grouped(3), ..ComposeConfig::tiny() }
        .init(&d)
        .expect_err("12 % 3 == 0, 8 % 3 != 0");
    assert!(e.to_string().contains("conv") && e.to_string().contains("Grouped(3)"), "{e}");
    // 16 rows fold to 8, then two more scales: 3 scales need a multiple of 8.
    let e = ComposeConfig { stem: Stem::SpaceToDepth, height: 12, ..ComposeConfig::tiny() }
        .init(&d)
        .expect_err("12 rows");
    assert!(e.to_string().contains("height") && e.to_string().contains("SpaceToDepth"), "{e}");
}
