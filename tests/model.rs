//! The EMD-net on synthetic tensors (tiny configuration): shapes of each
//! module, a tiny model overfitting 32 samples, bit-identical checkpoints,
//! and a usable gradient with respect to the manipulation.

use burn::module::Module;
use burn::optim::{AdamConfig, GradientsParams};
use burn::prelude::*;
use mandoline::learn::model::{EmdConfig, LossWeights, MANIPULATION_DIM, STATE_CHANNELS};

fn device() -> Device {
    Device::flex().autodiff()
}

/// 32 synthetic cuts at 16x32: a bar across the image; the cut opens a gap
/// in it at the column `m[0]` names, and darkens the depth there.
fn synthetic(n: usize, device: &Device) -> (Tensor<4>, Tensor<4>, Tensor<2>) {
    let (h, w) = (16, 32);
    let plane = h * w;
    let mut s0 = vec![0.2f32; n * STATE_CHANNELS * plane];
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
        Tensor::from_data(TensorData::new(s0, [n, STATE_CHANNELS, h, w]), device),
        Tensor::from_data(TensorData::new(s1, [n, STATE_CHANNELS, h, w]), device),
        Tensor::from_data(TensorData::new(m, [n, MANIPULATION_DIM]), device),
    )
}

#[test]
fn each_module_has_the_configured_shapes() {
    let d = device();
    for cfg in [EmdConfig::tiny(), EmdConfig::tiny().with_manipulation_hidden(Some(24))] {
        let model = cfg.init(&d).expect("valid");
        let (s0, _, m) = synthetic(3, &d);
        let c = model.encode(s0.clone());
        assert_eq!(c.dims(), [3, cfg.latent_dim()]);
        assert_eq!(cfg.latent_dim(), 16 * 2 * 4);
        let z = model.manipulate(c.clone(), m.clone());
        assert_eq!(z.dims(), c.dims());
        let x = model.decode(z);
        assert_eq!(x.dims(), [3, STATE_CHANNELS, 16, 32]);
        let v = x.into_data().try_to_vec::<f32>().expect("f32");
        assert!(v.iter().all(|p| (0.0..=1.0).contains(p)), "decoder output must be in [0, 1]");
        assert_eq!(model.predict(s0.clone(), m.clone()).dims(), [3, 4, 16, 32]);
        model.check_states("s0", &s0).expect("right shape");
        assert!(model.check_manipulations(&m, 4).is_err());
    }
    // The paper's sizes: 64x128 gives a 1x2x512 latent, 128x256 a 2x4x512 one.
    assert_eq!(EmdConfig::new().with_height(64).with_width(128).latent_shape(), [512, 1, 2]);
    assert_eq!(EmdConfig::new().latent_shape(), [512, 2, 4]);
}

#[test]
fn a_tiny_model_overfits_32_samples() {
    let d = device();
    d.seed(3);
    let mut model = EmdConfig::tiny().init(&d).expect("valid");
    let mut optim = AdamConfig::new().init();
    let (s0, s1, m) = synthetic(32, &d);
    let w = LossWeights::new();
    let first = model.losses(s0.clone(), s1.clone(), m.clone(), &w).loss_s.into_scalar::<f32>();
    let mut last = first;
    for step in 0..400 {
        let l = model.losses(s0.clone(), s1.clone(), m.clone(), &w);
        last = l.loss_s.clone().into_scalar::<f32>();
        assert!(last.is_finite(), "loss_s became {last} at step {step}");
        if last < first / 10.0 {
            break;
        }
        let grads = GradientsParams::from_grads(l.total.backward(), &model);
        model = optim.step(3e-3, model, grads);
    }
    assert!(last < first / 10.0, "loss_s fell from {first} only to {last} in 400 steps");
}

#[test]
fn a_saved_and_reloaded_checkpoint_predicts_bit_identically() {
    let d = device();
    d.seed(5);
    let cfg = EmdConfig::tiny();
    let mut model = cfg.init(&d).expect("valid");
    let mut optim = AdamConfig::new().init();
    let (s0, s1, m) = synthetic(8, &d);
    // Train a few steps so the weights are not the initial ones.
    for _ in 0..3 {
        let l = model.losses(s0.clone(), s1.clone(), m.clone(), &LossWeights::new());
        let grads = GradientsParams::from_grads(l.total.backward(), &model);
        model = optim.step(1e-3, model, grads);
    }
    let dir = tempfile::tempdir().expect("tmp");
    let path = dir.path().join("model.bpk");
    model.clone().save_file(&path).expect("saves");
    let loaded = cfg.init(&d).expect("valid").try_load_file(&path).expect("loads");
    let a = model.valid().predict(s0.clone().inner(), m.clone().inner()).into_data();
    let b = loaded.valid().predict(s0.inner(), m.inner()).into_data();
    let (a, b) = (a.try_to_vec::<f32>().expect("f32"), b.try_to_vec::<f32>().expect("f32"));
    assert_eq!(a.len(), 8 * 4 * 16 * 32);
    assert!(a.iter().zip(&b).all(|(x, y)| x.to_bits() == y.to_bits()), "predictions differ after reload");
    // A network of other sizes refuses the file instead of loading garbage.
    let other = EmdConfig::tiny().with_channels(vec![8, 8, 16, 32]).init(&d).expect("valid");
    assert!(other.try_load_file(&path).is_err(), "a mismatched network must not load");
}

#[test]
fn the_prediction_loss_has_a_finite_nonzero_gradient_wrt_the_manipulation() {
    let d = device();
    d.seed(9);
    let model = EmdConfig::tiny().init(&d).expect("valid");
    let (s0, s1, m) = synthetic(4, &d);
    // One forward pass first: parameters initialise lazily (FACTS.md).
    let _ = model.predict(s0.clone(), m.clone());
    let c0 = model.encode(s0).detach();
    let (losses, g) = model.manipulation_gradient(c0.clone(), m.clone(), s1.clone()).expect("gradient");
    assert_eq!(losses.len(), 4);
    assert_eq!(g.dims(), [4, MANIPULATION_DIM]);
    let gv = g.clone().into_data().try_to_vec::<f32>().expect("f32");
    assert!(gv.iter().all(|v| v.is_finite()), "gradient {gv:?}");
    assert!(gv.iter().any(|v| *v != 0.0), "gradient is zero");
    // It is the gradient: a small step against it lowers each loss
    // (checked against a central difference on one coordinate as well).
    let eps = 1e-2f32;
    let mv = m.clone().into_data().try_to_vec::<f32>().expect("f32");
    let shift = |sign: f32| {
        let mut v = mv.clone();
        v[0] += sign * eps;
        Tensor::<2>::from_data(TensorData::new(v, [4, MANIPULATION_DIM]), &d)
    };
    let (lp, _) = model.manipulation_gradient(c0.clone(), shift(1.0), s1.clone()).expect("gradient");
    let (lm, _) = model.manipulation_gradient(c0.clone(), shift(-1.0), s1.clone()).expect("gradient");
    let numeric = (lp[0] - lm[0]) / (2.0 * eps);
    let analytic = gv[0];
    assert!(
        (numeric - analytic).abs() <= 0.05 * analytic.abs().max(numeric.abs()) + 1e-7,
        "d loss / d m[0]: analytic {analytic:e}, central difference {numeric:e}"
    );
    // Planning froze a copy only: the model itself still trains (burn's
    // lazy parameters share state between clones, FACTS.md).
    let (s0, s1, m) = synthetic(4, &d);
    let l = model.losses(s0, s1, m, &LossWeights::new());
    let grads = GradientsParams::from_grads(l.total.backward(), &model);
    assert!(!grads.is_empty(), "the model lost its gradients after planning");
}

#[test]
fn bad_sizes_are_refused_with_the_field_named() {
    let d = device();
    let e = EmdConfig::tiny().with_width(30).init(&d).expect_err("30 is not a multiple of 8");
    assert!(e.to_string().contains("`width`"), "{e}");
    let e = EmdConfig::tiny().with_manipulation_layers(0).init(&d).expect_err("no layers");
    assert!(e.to_string().contains("manipulation_layers"), "{e}");
}

#[test]
fn the_untrained_paper_network_passes_its_input_through() {
    // With the frameworks' default initialisation the 14 convolutions shrink
    // the signal ~6x each, and the untrained net is a constant function
    // (mean difference ~3e-8 here): training then sits on the mean image.
    use burn::tensor::Distribution;
    let d = Device::flex();
    d.seed(1);
    let model = EmdConfig::new().with_height(64).with_width(128).init(&d).expect("valid");
    let x1 = Tensor::<4>::random([2, 4, 64, 128], Distribution::Uniform(0.0, 1.0), &d);
    let x2 = Tensor::<4>::random([2, 4, 64, 128], Distribution::Uniform(0.0, 1.0), &d);
    let y1 = model.decode(model.encode(x1));
    let y2 = model.decode(model.encode(x2));
    let diff: f32 = (y1 - y2).abs().mean().into_scalar();
    assert!(diff > 1e-3, "the untrained network ignores its input (mean |difference| {diff:e})");
}

// ---- The compositing network (the default) and the network family ----

use mandoline::learn::model::{ComposeConfig, Network, NetworkConfig, PlaneGeometry};

fn tiny_compose(d: &Device, seed: u64) -> Network {
    NetworkConfig::Compose(ComposeConfig::tiny()).init_seeded(d, seed).expect("valid")
}

/// The tiny compositing network's config with the flow warp on.
fn tiny_warp_config() -> ComposeConfig {
    ComposeConfig { warp: true, ..ComposeConfig::tiny() }
}

/// The tiny compositing network that copies s0 through a predicted flow.
fn tiny_warp(d: &Device, seed: u64) -> Network {
    NetworkConfig::Compose(tiny_warp_config()).init_seeded(d, seed).expect("valid")
}

#[test]
fn a_warp_without_compositing_or_with_a_bad_range_is_refused_with_the_field_named() {
    let d = device();
    let e = ComposeConfig { compose: false, ..tiny_warp_config() }.init(&d).expect_err("nothing to warp");
    assert!(e.to_string().contains("warp") && e.to_string().contains("compose: true"), "{e}");
    let e = ComposeConfig { warp_max_px: 0.0, ..tiny_warp_config() }.init(&d).expect_err("no range");
    assert!(e.to_string().contains("warp_max_px") && e.to_string().contains("pixels"), "{e}");
}

#[test]
fn the_warp_copies_at_zero_flow_and_moves_by_whole_pixels() {
    use mandoline::learn::model::compose::warp;
    let d = device();
    let (b, c, h, w) = (2usize, 4usize, 6usize, 10usize);
    let v: Vec<f32> = (0..b * c * h * w).map(|k| ((k * 37) % 101) as f32 / 100.0).collect();
    let s = Tensor::<4>::from_data(TensorData::new(v.clone(), [b, c, h, w]), &d);
    let zero = Tensor::<4>::zeros([b, 2, h, w], &d);
    let same = warp(s.clone(), zero).into_data().try_to_vec::<f32>().expect("f32");
    let worst = same.iter().zip(&v).map(|(a, b)| (a - b).abs()).fold(0.0f32, f32::max);
    assert!(worst < 1e-6, "zero flow changed the image by {worst}");
    // dx = 2, dy = -1: each pixel takes the value 2 columns right, 1 row up
    // (the border pixel beyond the edge).
    let mut f = vec![0.0f32; b * 2 * h * w];
    for bi in 0..b {
        for k in 0..h * w {
            f[bi * 2 * h * w + k] = 2.0;
            f[bi * 2 * h * w + h * w + k] = -1.0;
        }
    }
    let flow = Tensor::<4>::from_data(TensorData::new(f, [b, 2, h, w]), &d);
    let got = warp(s, flow).into_data().try_to_vec::<f32>().expect("f32");
    for bi in 0..b {
        for ci in 0..c {
            for i in 0..h {
                for j in 0..w {
                    let (si, sj) = (i.saturating_sub(1), (j + 2).min(w - 1));
                    let at = |i: usize, j: usize| ((bi * c + ci) * h + i) * w + j;
                    let (g, e) = (got[at(i, j)], v[at(si, sj)]);
                    assert!((g - e).abs() < 1e-5, "pixel ({bi},{ci},{i},{j}): {g} against {e}");
                }
            }
        }
    }
}

#[test]
fn the_compose_network_overfits_8_samples_to_near_zero_loss() {
    overfits_8_samples(tiny_compose);
}

#[test]
fn the_warping_compose_network_overfits_8_samples_to_near_zero_loss() {
    overfits_8_samples(tiny_warp);
}

fn overfits_8_samples(net: fn(&Device, u64) -> Network) {
    let d = device();
    let mut model = net(&d, 4);
    let mut optim = AdamConfig::new().init();
    let (s0, s1, m) = synthetic(8, &d);
    let w = LossWeights { change: 10.0, ..LossWeights::new() };
    let copy: f32 = (s0.clone() - s1.clone()).square().mean().into_scalar();
    let mut last = f32::INFINITY;
    for _ in 0..600 {
        let l = model.losses(s0.clone(), s1.clone(), m.clone(), &w);
        last = l.loss_s.clone().into_scalar::<f32>();
        assert!(last.is_finite());
        if last < copy / 100.0 {
            break;
        }
        let grads = GradientsParams::from_grads(l.total.backward(), &model);
        model = optim.step(3e-3, model, grads);
    }
    assert!(last < copy / 100.0, "loss_s {last:e}: copying s0 scores {copy:e}, near zero is 1 % of it");
    // Untrained, it copies s0 almost exactly where nothing changes.
    let fresh = net(&d, 4);
    let p = fresh.predict(s0.clone(), m.clone());
    let off: f32 = (p - s0).abs().mean().into_scalar();
    assert!(off < 0.1, "the untrained compositing net should start near s0, mean |pred - s0| {off}");
}

/// A depth image over the default camera at 16x32 (depths 1.0 to 1.6 m),
/// as a state batch of one.
fn depth_state(d: &Device) -> (Tensor<4>, Vec<f32>) {
    let (h, w) = (16, 32);
    let depth = mandoline::learn::model::DepthRange::new();
    let z: Vec<f32> = (0..h * w).map(|k| 1.0 + 0.6 * ((k * 7919 % 97) as f32 / 96.0)).collect();
    let mut s = vec![0.5f32; 4 * h * w];
    for (k, zk) in z.iter().enumerate() {
        s[3 * h * w + k] = depth.normalize(*zk);
    }
    (Tensor::from_data(TensorData::new(s, [1, 4, h, w]), d), z)
}

#[test]
fn the_plane_distance_channel_matches_a_direct_per_pixel_computation() {
    use mandoline::core::manipulation::Ranges;
    use mandoline::core::scene::{CameraSpec, Kitchen};
    use mandoline::engine::render::CameraModel;
    let d = Device::flex();
    let (h, w) = (16usize, 32usize);
    let kitchen = Kitchen::default();
    let camera = CameraModel::from_spec(&CameraSpec::default(), &kitchen).with_resolution(h as u32, w as u32);
    let ranges = Ranges::default();
    let geometry = PlaneGeometry::new(&camera, &kitchen, &ranges);
    let (s0, z) = depth_state(&d);
    let depth = mandoline::learn::model::DepthRange::new();
    let points = geometry.board_points(s0, &depth);
    for mv in [[0.1f64, -0.2, 0.3, 0.5, 0.0, -0.7, 0.2, 0.4], [-0.6, 0.4, -1.0, -0.9, 0.3, 0.95, -1.0, 0.0]] {
        let m = Tensor::<2>::from_data(TensorData::new(mv.map(|v| v as f32).to_vec(), [1, 8]), &d);
        let dist = PlaneGeometry::plane_distance(points.clone(), geometry.denormalize(m));
        let got = dist.into_data().try_to_vec::<f32>().expect("f32");
        let plane = ranges.denormalize(mv).plane();
        let origin = kitchen.board_origin();
        let mut worst = 0.0f64;
        for i in 0..h {
            for j in 0..w {
                let k = i * w + j;
                // The depth channel is stored normalised in f32: undo it as the network does.
                let zk = f64::from(depth.denormalize(depth.normalize(z[k])));
                let p = camera.eye.as_dvec3() + camera.pixel_ray(i as u32, j as u32).as_dvec3() * zk - origin;
                worst = worst.max((plane.distance(p) - f64::from(got[k])).abs());
            }
        }
        assert!(worst < 1e-5, "plane distance off by {worst} m for m = {mv:?}");
    }
}

/// `t` (`[b, c, h, w]`) mirrored left to right, each channel times `signs`.
fn mirrored_with_signs(t: Tensor<4>, signs: &[f32]) -> Vec<f32> {
    let [_, c, h, w] = t.dims();
    let mut v = t.into_data().try_to_vec::<f32>().expect("f32");
    mandoline::learn::train::mirror_state(&mut v, w);
    for (k, x) in v.iter_mut().enumerate() {
        *x *= signs[(k / (h * w)) % c];
    }
    v
}

fn worst_difference(a: Tensor<4>, b: &[f32]) -> f32 {
    let a = a.into_data().try_to_vec::<f32>().expect("f32");
    assert_eq!(a.len(), b.len());
    a.iter().zip(b).map(|(x, y)| (x - y).abs()).fold(0.0, f32::max)
}

#[test]
fn a_mirrored_training_sample_is_the_mirrored_kitchen_s_sample() {
    use mandoline::core::manipulation::{MIRROR_NEGATES, Ranges};
    use mandoline::learn::train::Pairs;
    use mandoline::learn::train::negatives::NegativeStates;
    let d = Device::flex();
    let (h, w) = (16usize, 32usize);
    let geometry = PlaneGeometry::default();
    assert_eq!(geometry.camera_mirror_asymmetry(), None, "the paper's camera is on the board's centre line");
    let (s0, _) = depth_state(&d);
    let pre = s0.into_data().try_to_vec::<f32>().expect("f32");
    // A post-state and a negative that differ from the pre-state and are not symmetric themselves.
    let post: Vec<f32> = pre.iter().enumerate().map(|(k, v)| v * (0.5 + (k % 13) as f32 / 26.0)).collect();
    let negative: Vec<f32> =
        pre.iter().enumerate().map(|(k, v)| v * (0.7 + (k % 11) as f32 / 40.0)).collect();
    let mv = [0.3f64, -0.2, 0.4, 0.5, 0.2, -0.7, 0.6, -0.4];
    let pairs = Pairs {
        height: h,
        width: w,
        pre: pre.clone(),
        post: post.clone(),
        manipulation: mv.map(|v| v as f32).to_vec(),
        ids: vec![0],
        earlier_cuts: vec![0],
        negatives: Some(NegativeStates {
            ids: vec![0],
            per_sample: 1,
            states: negative.iter().map(|v| half::f16::from_f32(*v)).collect(),
            valid: vec![1],
            state_len: 4 * h * w,
        }),
    };
    let plain = pairs.augmented_batch(&[0], None, &[false], &d, true);
    let mirrored = pairs.augmented_batch(&[0], None, &[true], &d, true);
    // The states and the negative, column by column; the cut, as Manipulation::mirrored says.
    let same = [1.0f32; 4];
    assert_eq!(worst_difference(mirrored.s0.clone(), &mirrored_with_signs(plain.s0.clone(), &same)), 0.0);
    assert_eq!(worst_difference(mirrored.s1.clone(), &mirrored_with_signs(plain.s1.clone(), &same)), 0.0);
    let (n0, n1) = (plain.negatives[0].0.clone(), mirrored.negatives[0].0.clone());
    assert_eq!(worst_difference(n1, &mirrored_with_signs(n0, &same)), 0.0);
    let ranges = Ranges::default();
    let want = ranges.normalize(&ranges.denormalize(mv).mirrored());
    let got = mirrored.m.clone().into_data().try_to_vec::<f32>().expect("f32");
    for (i, (g, t)) in got.iter().zip(want).enumerate() {
        assert!((f64::from(*g) - t).abs() < 1e-6, "parameter {i}: {g} against {t}");
        assert_eq!(*g != mv[i] as f32, MIRROR_NEGATES[i] && mv[i] != 0.0);
    }
    // What the network sees of the mirrored sample is the mirror of what it
    // sees of the sample: board x negated, y and z kept; the plane's side
    // (and side times a) negated, its nearness and side times b kept.
    let net = ComposeConfig::tiny().init(&d).expect("valid");
    let (p0, p1) = (net.prepare(plain.s0).points, net.prepare(mirrored.s0).points);
    let worst = worst_difference(p1.clone(), &mirrored_with_signs(p0.clone(), &[-1.0, 1.0, 1.0]));
    assert!(worst < 1e-5, "board points of the mirrored state off by {worst} m");
    let (f0, f1) = (net.plane_features(p0, plain.m), net.plane_features(p1, mirrored.m));
    let worst = worst_difference(f1, &mirrored_with_signs(f0, &[-1.0, 1.0, -1.0, 1.0]));
    assert!(worst < 1e-4, "plane channels of the mirrored sample off by {worst}");
    // Unset flags (or none given) leave the batch as it was.
    let none = pairs.augmented_batch(&[0], None, &[], &d, true);
    assert_eq!(worst_difference(none.s0, &pre), 0.0);
    assert_eq!(worst_difference(none.s1, &post), 0.0);
}

#[test]
fn the_mirror_averaged_prediction_of_a_mirrored_sample_is_the_mirror_of_the_sample_s() {
    use mandoline::core::manipulation::MIRROR_NEGATES;
    use mandoline::lab::eval::{predict_states, predict_states_mirror_averaged};
    use mandoline::learn::train::{Pairs, mirror_state};
    let d = Device::flex();
    let (h, w) = (16usize, 32usize);
    let (s0, _) = depth_state(&d);
    let mut pre = s0.into_data().try_to_vec::<f32>().expect("f32");
    // Colour that is not symmetric, so the mirrored sample is another input.
    for (k, v) in pre.iter_mut().take(3 * h * w).enumerate() {
        *v = (k % w) as f32 / w as f32;
    }
    let mut mirrored = pre.clone();
    mirror_state(&mut mirrored, w);
    let m = [0.3f32, -0.2, 0.4, 0.5, 0.2, -0.7, 0.6, -0.4];
    let m_mirrored: Vec<f32> = m.iter().zip(MIRROR_NEGATES).map(|(v, n)| if n { -v } else { *v }).collect();
    let pairs = Pairs {
        height: h,
        width: w,
        pre: [pre.clone(), mirrored].concat(),
        post: [pre.clone(), pre].concat(),
        manipulation: [m.to_vec(), m_mirrored].concat(),
        ids: vec![0, 1],
        earlier_cuts: vec![0, 0],
        negatives: None,
    };
    let net = tiny_compose(&d, 7);
    let gap = |p: &[Vec<f32>]| {
        let mut back = p[1].clone();
        mirror_state(&mut back, w);
        back.iter().zip(&p[0]).map(|(a, b)| (a - b).abs()).fold(0.0f32, f32::max)
    };
    let plain = gap(&predict_states(&net, &pairs, &[0, 1], &d));
    let averaged = gap(&predict_states_mirror_averaged(&net, &pairs, &[0, 1], &d));
    assert!(
        plain > 1e-3,
        "the untrained network is already symmetric ({plain}): the test would prove nothing"
    );
    assert!(averaged < 1e-5, "the averaged predictions of a sample and its mirror differ by {averaged}");
}

#[test]
fn the_gradient_through_the_plane_channels_matches_central_differences() {
    gradient_matches_central_differences(tiny_compose, false);
}

#[test]
fn the_gradient_through_the_warp_matches_central_differences() {
    gradient_matches_central_differences(tiny_warp, true);
}

fn gradient_matches_central_differences(net: fn(&Device, u64) -> Network, averaged: bool) {
    let d = device();
    let model = net(&d, 11);
    // Real depths, so the pixels lie around the cut planes tried.
    let (s0, _) = depth_state(&d);
    let s0 = s0.repeat_dim(0, 2);
    let m = Tensor::<2>::from_data(
        TensorData::new(
            vec![0.1f32, -0.3, 0.2, 0.4, 0.0, -0.5, 0.3, -0.2, -0.2, 0.1, -0.4, -0.3, 0.1, 0.6, -0.1, 0.5],
            [2, 8],
        ),
        &d,
    );
    let goal = model.predict(s0.clone(), m.clone().add_scalar(0.15)).detach();
    let prepared = model.prepare(s0);
    let (_, g) = model.manipulation_gradient(&prepared, m.clone(), goal.clone()).expect("gradient");
    let gv = g.into_data().try_to_vec::<f32>().expect("f32");
    assert!(gv.iter().all(|v| v.is_finite()), "{gv:?}");
    let mv = m.into_data().try_to_vec::<f32>().expect("f32");
    let eps = 2e-3f32;
    // x, roll and yaw move the plane; a and b the slide channels.
    for coord in [0usize, 3, 5, 6, 7] {
        let at = |sign: f32| {
            let mut v = mv.clone();
            v[coord] += sign * eps;
            let m = Tensor::<2>::from_data(TensorData::new(v, [2, 8]), &d);
            model.manipulation_gradient(&prepared, m, goal.clone()).expect("gradient").0[0]
        };
        let numeric = (at(1.0) - at(-1.0)) / (2.0 * eps);
        // The warp samples s0 bilinearly, which is piecewise linear in the
        // flow: its slope jumps wherever a sample point crosses a pixel
        // centre, and a central difference is the mean slope over the
        // step, not the slope at its middle. So with `averaged`, compare it
        // with the analytic gradient averaged over the step (trapezoid, 9
        // points): by the fundamental theorem of calculus they agree for
        // any piecewise smooth loss, and a wrong gradient fails either way.
        let analytic = if averaged {
            let k = 8;
            let slopes: Vec<f32> = (0..=k)
                .map(|i| {
                    let mut v = mv.clone();
                    v[coord] += eps * (2.0 * i as f32 / k as f32 - 1.0);
                    let m = Tensor::<2>::from_data(TensorData::new(v, [2, 8]), &d);
                    let (_, g) = model.manipulation_gradient(&prepared, m, goal.clone()).expect("gradient");
                    g.into_data().try_to_vec::<f32>().expect("f32")[coord]
                })
                .collect();
            (slopes.iter().sum::<f32>() - 0.5 * (slopes[0] + slopes[k])) / k as f32
        } else {
            gv[coord]
        };
        assert!(analytic != 0.0, "no gradient reaches m[{coord}]");
        assert!(
            (numeric - analytic).abs() <= 0.05 * analytic.abs().max(numeric.abs()),
            "d loss / d m[{coord}]: analytic {analytic:e}, central difference {numeric:e}"
        );
    }
}

#[test]
fn a_state_prepared_by_another_network_kind_is_refused() {
    let d = device();
    let (s0, _, m) = synthetic(2, &d);
    let paper = NetworkConfig::Paper(EmdConfig::tiny()).init_seeded(&d, 3).expect("valid");
    let compose = tiny_compose(&d, 3);
    let _ = paper.predict(s0.clone(), m.clone());
    for (net, other) in [(&paper, &compose), (&compose, &paper)] {
        let prepared = other.prepare(s0.clone());
        let e = net.predict_prepared(&prepared, m.clone()).expect_err("mismatch");
        let text = e.to_string();
        assert!(text.contains(other.kind()) && text.contains(net.kind()), "{text}");
        assert!(net.manipulation_gradient(&prepared, m.clone(), s0.clone()).is_err());
        assert!(other.predict_prepared(&prepared, m.clone()).is_ok());
    }
}

#[test]
fn every_network_kind_saves_and_loads_bit_identically() {
    let d = device();
    let (s0, s1, m) = synthetic(4, &d);
    for cfg in [
        NetworkConfig::Paper(EmdConfig::tiny()),
        NetworkConfig::Compose(ComposeConfig::tiny()),
        NetworkConfig::Compose(tiny_warp_config()),
    ] {
        let mut model = cfg.init_seeded(&d, 2).expect("valid");
        let mut optim = AdamConfig::new().init();
        for _ in 0..2 {
            let l = model.losses(s0.clone(), s1.clone(), m.clone(), &LossWeights::new());
            let grads = GradientsParams::from_grads(l.total.backward(), &model);
            model = optim.step(1e-3, model, grads);
        }
        let dir = tempfile::tempdir().expect("tmp");
        let (wp, cp) = (dir.path().join("model.bpk"), dir.path().join("model.json"));
        model.save_weights(&wp).expect("saves");
        cfg.save(&cp).expect("saves");
        let back = NetworkConfig::load(&cp).expect("loads");
        assert_eq!(back, cfg);
        let loaded = back.init_seeded(&d, 99).expect("valid").load_weights(&wp).expect("loads");
        assert_eq!(loaded.kind(), cfg.kind());
        let bits = |n: &Network| {
            let v = n.valid().predict(s0.clone().inner(), m.clone().inner()).into_data();
            v.try_to_vec::<f32>().expect("f32").into_iter().map(f32::to_bits).collect::<Vec<_>>()
        };
        assert_eq!(bits(&model), bits(&loaded), "{} predictions differ after reload", cfg.kind());
        // The other kind refuses the file.
        let other = match cfg {
            NetworkConfig::Paper(_) => NetworkConfig::Compose(ComposeConfig::tiny()),
            NetworkConfig::Compose(_) => NetworkConfig::Paper(EmdConfig::tiny()),
        };
        assert!(other.init(&d).expect("valid").load_weights(&wp).is_err(), "a {} file loaded", cfg.kind());
    }
}

#[test]
fn a_paper_checkpoint_from_before_the_network_family_still_loads() {
    // Written by the code of commit bf2c5ef (EmdConfig::tiny, seed 7): a
    // bare paper `model.json` and its weights.
    let dir = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/fixtures/paper_tiny_v0");
    let d = Device::flex();
    let (model, cfg, info) = mandoline::learn::train::load_model(&dir, &d).expect("the old checkpoint loads");
    assert_eq!(cfg, NetworkConfig::Paper(EmdConfig::tiny()));
    assert_eq!((model.kind(), info.step), ("paper", 3));
    let n = 4 * 16 * 32;
    let s0: Vec<f32> = (0..n).map(|i| ((i * 37 % 101) as f32) / 100.0).collect();
    let m: Vec<f32> = (0..8).map(|i| (i as f32 - 3.5) / 4.0).collect();
    let s0 = Tensor::<4>::from_data(TensorData::new(s0, [1, 4, 16, 32]), &d);
    let m = Tensor::<2>::from_data(TensorData::new(m, [1, 8]), &d);
    let p = model.predict(s0, m).into_data().try_to_vec::<f32>().expect("f32");
    let expected: Vec<f32> =
        serde_json::from_str(&std::fs::read_to_string(dir.join("expected_prediction.json")).expect("json"))
            .expect("json");
    for (k, e) in expected.iter().enumerate() {
        assert!(
            (p[k * 127] - e).abs() < 1e-5,
            "pixel {}: {} now, {e} when it was saved",
            k * 127,
            p[k * 127]
        );
    }
}

#[test]
fn the_margin_loss_is_zero_at_the_truth_and_counts_a_copy_of_the_initial_state() {
    use mandoline::learn::model::margin_loss;
    let d = Device::flex();
    let (s0, s1, _) = synthetic(4, &d);
    let at = |pred: Tensor<4>| margin_loss(pred, s0.clone(), s1.clone(), 0.5).into_scalar::<f32>();
    assert!(at(s1.clone()).abs() < 1e-6, "the truth is past the margin");
    assert!((at(s0.clone()) - 1.5).abs() < 1e-4, "a copy of s0 sits at x = +1: relu(1 + 0.5)");
    let half = (s0.clone() + s1.clone()).mul_scalar(0.5);
    assert!((at(half) - 0.5).abs() < 1e-4, "half-way sits at x = 0");
    // A sample the cut did not change is skipped, not divided by zero.
    let same = margin_loss(s0.clone(), s0.clone(), s0.clone(), 0.5).into_scalar::<f32>();
    assert_eq!(same, 0.0);
}

#[test]
fn the_shipped_default_model_loads_and_predicts() {
    // assets/models/default: what `--model` defaults to, so that predict,
    // eval-predict and the planners work on a fresh clone.
    let dir = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("assets/models/default");
    let d = Device::flex();
    let (model, cfg, info) = mandoline::learn::train::load_model(&dir, &d).expect("the shipped model loads");
    assert_eq!((model.kind(), cfg.image_size()), ("compose", [64, 128]));
    assert!(info.step > 0);
    let (s0, _) = {
        let v: Vec<f32> = (0..4 * 64 * 128).map(|i| 0.3 + 0.4 * ((i % 97) as f32 / 96.0)).collect();
        (Tensor::<4>::from_data(TensorData::new(v, [1, 4, 64, 128]), &d), ())
    };
    let m = Tensor::<2>::zeros([1, 8], &d);
    let p = model.predict(s0, m).into_data().try_to_vec::<f32>().expect("f32");
    assert!(p.iter().all(|v| v.is_finite() && (0.0..=1.0).contains(v)));
    let bytes: u64 = std::fs::read_dir(&dir)
        .expect("dir")
        .map(|e| e.expect("entry").metadata().expect("meta").len())
        .sum();
    assert!(bytes < 20 << 20, "the shipped model is {bytes} bytes; keep it under 20 MB");
}

#[test]
fn a_geometry_names_what_differs_from_another_camera_or_ranges() {
    use mandoline::core::manipulation::Ranges;
    use mandoline::core::scene::{CameraSpec, FieldOfView, Kitchen};
    use mandoline::engine::render::CameraModel;
    let kitchen = Kitchen::default();
    let of = |spec: &CameraSpec, ranges: &Ranges| {
        PlaneGeometry::new(&CameraModel::from_spec(spec, &kitchen).with_resolution(64, 128), &kitchen, ranges)
    };
    let (spec, ranges) = (CameraSpec::default(), Ranges::default());
    let paper = of(&spec, &ranges);
    assert_eq!(paper.difference_from(&of(&spec, &ranges)), None, "the same camera differs from itself");
    let above =
        CameraSpec { distance: 0.22, height: 1.275, tilt: 1.156, fov: FieldOfView::Horizontal(0.85), ..spec };
    let pose = paper.difference_from(&of(&above, &ranges)).expect("another pose");
    assert!(pose.contains("camera is at") && pose.contains("not at"), "{pose}");
    let wider = CameraSpec { fov: FieldOfView::Horizontal(0.5), ..CameraSpec::default() };
    let fov = paper.difference_from(&of(&wider, &ranges)).expect("another field of view");
    assert!(fov.contains("field of view"), "{fov}");
    let mut narrower = Ranges::default();
    narrower.x.0 = -0.1;
    let r = paper.difference_from(&of(&spec, &narrower)).expect("other ranges");
    assert!(r.contains("manipulation ranges"), "{r}");
}
