//! The EMD-net on synthetic tensors (tiny configuration): shapes of each
//! module, a tiny model overfitting 32 samples, bit-identical checkpoints,
//! and a usable gradient with respect to the manipulation.

use burn::module::Module;
use burn::optim::{AdamConfig, GradientsParams};
use burn::prelude::*;
use mandoline::model::{EmdConfig, LossWeights, MANIPULATION_DIM, STATE_CHANNELS};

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
    let (losses, g) = model.manipulation_gradient(c0.clone(), m.clone(), s1.clone());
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
    let (lp, _) = model.manipulation_gradient(c0.clone(), shift(1.0), s1.clone());
    let (lm, _) = model.manipulation_gradient(c0.clone(), shift(-1.0), s1.clone());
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
