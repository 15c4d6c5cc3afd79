//! The EMD-net (the paper's Sec. IV): an encoder E from an RGB-D state to a
//! latent vector, a manipulation module M that moves the latent by a cut,
//! and a decoder D back to an RGB-D image.
//!
//! The module is pure burn: no ECS, physics or rendering type. Tensors are
//! `[batch, 4, height, width]` images with every channel in `[0, 1]` (RGB,
//! then depth normalised by [`DepthRange`]) and `[batch, 8]` manipulations
//! in `[-1, 1]` (the [`crate::core::manipulation::Ranges`] normalisation). The
//! device (and so the backend) is chosen at run time by the caller.
//!
//! Three shapes of batching remove repeated work that a line-by-line port
//! of the paper would do: s0 and s1 are encoded as one batch, the three
//! latents a training step decodes are decoded as one batch, and planning
//! encodes its initial state once ([`Emd::predict_from_latent`]).

use crate::core::exit::ExitKind;
use burn::module::{ModuleVisitor, Param};
use burn::nn::conv::{Conv2d, Conv2dConfig, ConvTranspose2d, ConvTranspose2dConfig};
use burn::nn::{Initializer, Linear, LinearConfig, PaddingConfig2d};
use burn::prelude::*;
use burn::tensor::activation::{leaky_relu, relu, sigmoid};

pub mod compose;
pub mod network;

pub use compose::{ComposeConfig, ComposeNet, PlaneGeometry};
pub use network::{Network, NetworkConfig, Prepared};

/// Manipulation parameters fed to M.
pub const MANIPULATION_DIM: usize = 8;
/// Channels of a state image: R, G, B, depth.
pub const STATE_CHANNELS: usize = 4;

/// Errors of the model module.
#[derive(Debug, thiserror::Error)]
pub enum ModelError {
    /// The configuration cannot describe a network.
    #[error("model config field `{field}`: {message}")]
    Config {
        /// The field at fault.
        field: &'static str,
        /// What is wrong and how to fix it.
        message: String,
    },
    /// A tensor had the wrong shape for this network.
    #[error("{what}: expected shape {expected:?}, got {got:?}")]
    Shape {
        /// Which input.
        what: &'static str,
        /// The shape the network needs.
        expected: Vec<usize>,
        /// The shape it was given.
        got: Vec<usize>,
    },
    /// A prepared initial state of one network kind given to another.
    #[error(
        "a state prepared by the {prepared} network was given to the {network} network: prepare it with the network that predicts from it"
    )]
    PreparedMismatch {
        /// The network asked to predict.
        network: &'static str,
        /// The kind that prepared the state.
        prepared: &'static str,
    },
    /// A tensor's values could not be read back, or the gradient with
    /// respect to the manipulation was not computed.
    #[error("{what}: {message}")]
    Tensor {
        /// Which value.
        what: &'static str,
        /// What went wrong.
        message: String,
    },
    /// A tensor's values could not be read back, by burn's word (shown as
    /// its debug form, as burn gives no message).
    #[error("{what}: {cause:?}")]
    Data {
        /// Which value.
        what: &'static str,
        /// Why.
        cause: burn::tensor::DataError,
    },
    /// The loss weights are unusable (what is wrong, for the user).
    #[error("{0}")]
    LossWeights(String),
}

/// A network's file (`model.json`, its weights) that cannot be read or
/// written. The message shows the cause, which is kept typed (and not as
/// `source()`, which the binary would print a second time).
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum NetworkFileError {
    /// `model.json` cannot be read.
    #[error("{0}")]
    Read(std::io::Error),
    /// It is neither this format nor an old paper config.
    #[error("neither a network config nor an old paper config: {0}")]
    Format(serde_json::Error),
    /// The weights cannot be written or read.
    #[error("{0}")]
    Weights(burn::store::RecordError),
}

impl NetworkFileError {
    /// The exit code of a command that this error stops ([`ExitKind`]).
    pub fn exit_kind(&self) -> ExitKind {
        match self {
            Self::Read(_) | Self::Format(_) | Self::Weights(_) => ExitKind::BadInput,
        }
    }
}

impl ModelError {
    /// The exit code of a command that this error stops ([`ExitKind`]).
    pub fn exit_kind(&self) -> ExitKind {
        match self {
            Self::Config { .. } | Self::LossWeights(_) => ExitKind::BadInput,
            Self::Shape { .. } | Self::PreparedMismatch { .. } | Self::Tensor { .. } | Self::Data { .. } => {
                ExitKind::Failed
            }
        }
    }
}

/// How metric depth maps to the depth channel: `near_m` to 0, `far_m` to
/// 1, clamped; pixels with no hit (depth 0) map to 1.
#[derive(Config, Debug, PartialEq)]
pub struct DepthRange {
    /// Depth (metres) mapped to 0.
    #[config(default = 0.9)]
    pub near_m: f64,
    /// Depth (metres) mapped to 1.
    #[config(default = 2.1)]
    pub far_m: f64,
}

impl DepthRange {
    /// Metric depth (metres; 0 = no hit) to the network's `[0, 1]`.
    pub fn normalize(&self, depth_m: f32) -> f32 {
        if depth_m <= 0.0 {
            return 1.0;
        }
        ((f64::from(depth_m) - self.near_m) / (self.far_m - self.near_m)).clamp(0.0, 1.0) as f32
    }

    /// The network's `[0, 1]` back to metres.
    pub fn denormalize(&self, v: f32) -> f32 {
        (self.near_m + f64::from(v.clamp(0.0, 1.0)) * (self.far_m - self.near_m)) as f32
    }
}

/// Every size of the network. The defaults are the paper's: 128x256 images,
/// E with feature maps 32, 32, 64, 128, 256, 512, 512 (stride 1 then six
/// stride-2 convolutions, so a 2x4x512 latent), four residual layers in M.
#[derive(Config, Debug, PartialEq)]
pub struct EmdConfig {
    /// Image rows.
    #[config(default = 128)]
    pub height: usize,
    /// Image columns.
    #[config(default = 256)]
    pub width: usize,
    /// Output channels of each encoder convolution (3x3, padding 1).
    #[config(default = "vec![32, 32, 64, 128, 256, 512, 512]")]
    pub channels: Vec<usize>,
    /// Stride of each encoder convolution (1 or 2); D mirrors them.
    #[config(default = "vec![1, 2, 2, 2, 2, 2, 2]")]
    pub strides: Vec<usize>,
    /// Residual layers in M.
    #[config(default = 4)]
    pub manipulation_layers: usize,
    /// Hidden width of each M layer. `None` (the paper): one fully
    /// connected layer `[z; m] -> latent` per residual step. `Some(w)`: two,
    /// `[z; m] -> w -> latent`.
    #[config(default = "None")]
    pub manipulation_hidden: Option<usize>,
    /// Slope of the leaky ReLU between M's layers.
    #[config(default = 0.2)]
    pub leaky_slope: f64,
    /// Depth normalisation.
    #[config(default = "DepthRange::new()")]
    pub depth: DepthRange,
}

impl EmdConfig {
    /// A narrow network for tests: 16x32 images, channels 8, 8, 16, 16 with
    /// strides 1, 2, 2, 2 (a 2x4x16 latent), two M layers.
    pub fn tiny() -> Self {
        Self::new()
            .with_height(16)
            .with_width(32)
            .with_channels(vec![8, 8, 16, 16])
            .with_strides(vec![1, 2, 2, 2])
            .with_manipulation_layers(2)
    }

    /// Checks the sizes fit together.
    pub fn validate(&self) -> Result<(), ModelError> {
        let bad = |field, message: String| Err(ModelError::Config { field, message });
        if self.channels.is_empty() {
            return bad("channels", "needs at least one convolution".into());
        }
        if self.channels.contains(&0) {
            return bad("channels", "every convolution needs at least one channel".into());
        }
        if self.strides.len() != self.channels.len() {
            return bad(
                "strides",
                format!(
                    "has {} entries, `channels` has {}: give one per layer",
                    self.strides.len(),
                    self.channels.len()
                ),
            );
        }
        if self.strides.iter().any(|s| *s != 1 && *s != 2) {
            return bad("strides", format!("{:?}: each must be 1 or 2", self.strides));
        }
        let f = self.downsampling();
        for (field, v) in [("height", self.height), ("width", self.width)] {
            if v == 0 || v % f != 0 {
                return bad(
                    field,
                    format!("{v} is not a positive multiple of {f}, the product of `strides`"),
                );
            }
        }
        if self.manipulation_layers == 0 {
            return bad("manipulation_layers", "needs at least one layer".into());
        }
        if self.manipulation_hidden == Some(0) {
            return bad("manipulation_hidden", "must be positive (or None)".into());
        }
        if !(self.depth.far_m > self.depth.near_m && self.depth.near_m >= 0.0) {
            return bad("depth", format!("needs 0 <= near_m < far_m, got {:?}", self.depth));
        }
        Ok(())
    }

    /// Total downsampling of E (the product of its strides).
    pub fn downsampling(&self) -> usize {
        self.strides.iter().product()
    }

    /// Latent grid `[channels, rows, columns]`.
    pub fn latent_shape(&self) -> [usize; 3] {
        let f = self.downsampling();
        [*self.channels.last().unwrap_or(&1), self.height / f, self.width / f]
    }

    /// Length of the latent vector.
    pub fn latent_dim(&self) -> usize {
        self.latent_shape().iter().product()
    }

    /// Builds the network with weights drawn from `seed` alone: the
    /// device's random stream is seeded and every parameter drawn at once,
    /// under a lock (burn draws parameters lazily from one stream per
    /// device, so two networks made at the same time in one process would
    /// otherwise take each other's numbers).
    pub fn init_seeded(&self, device: &Device, seed: u64) -> Result<Emd, ModelError> {
        seeded(device, seed, || self.init(device))
    }

    /// Builds the network on `device`, checking the sizes first. Its
    /// parameters are drawn when first used (see [`EmdConfig::init_seeded`]).
    pub fn init(&self, device: &Device) -> Result<Emd, ModelError> {
        self.validate()?;
        let pad = PaddingConfig2d::Explicit(1, 1, 1, 1);
        let mut encoder = Vec::new();
        let mut decoder = Vec::new();
        let mut c_in = STATE_CHANNELS;
        for (i, (&c_out, &s)) in self.channels.iter().zip(&self.strides).enumerate() {
            // He initialisation (variance kept through the ReLUs). The
            // frameworks' default (burn's and PyTorch's) shrinks the signal
            // about 6x a layer, so through 14 convolutions the untrained
            // net outputs its biases and training sat for thousands of
            // steps on the mean image.
            encoder.push(
                Conv2dConfig::new([c_in, c_out], [3, 3])
                    .with_stride([s, s])
                    .with_padding(pad.clone())
                    .with_initializer(kaiming(2f64.sqrt()))
                    .init(device),
            );
            let out_pad = if s == 2 { 1 } else { 0 };
            // A transposed convolution's output sums about c_out_of_E * 9 /
            // s^2 taps, while burn's fan-in for it is c_in_of_E * 9: scale the
            // gain so the decoder keeps the variance too. Its last layer (the
            // first here, decoder runs in reverse) feeds the sigmoid: default.
            let gain =
                if i == 0 { 1.0 / 3f64.sqrt() } else { (2.0 * (s * s * c_in) as f64 / c_out as f64).sqrt() };
            decoder.push(
                ConvTranspose2dConfig::new([c_out, c_in], [3, 3])
                    .with_stride([s, s])
                    .with_padding([1, 1])
                    .with_padding_out([out_pad, out_pad])
                    .with_initializer(kaiming(gain))
                    .init(device),
            );
            c_in = c_out;
        }
        decoder.reverse();
        let latent = self.latent_dim();
        let manipulation = (0..self.manipulation_layers)
            .map(|_| match self.manipulation_hidden {
                None => ManipulationLayer {
                    first: LinearConfig::new(latent + MANIPULATION_DIM, latent).init(device),
                    second: None,
                },
                Some(w) => ManipulationLayer {
                    first: LinearConfig::new(latent + MANIPULATION_DIM, w).init(device),
                    second: Some(LinearConfig::new(w, latent).init(device)),
                },
            })
            .collect();
        let [lc, lh, lw] = self.latent_shape();
        Ok(Emd {
            encoder,
            manipulation,
            decoder,
            latent_grid: [lc, lh, lw],
            image: [self.height, self.width],
            leaky_slope: self.leaky_slope,
        })
    }
}

/// Runs `init` with the device's random stream seeded by `seed`, and draws
/// every parameter at once, under a lock: burn draws parameters lazily
/// from one stream per device, so two networks made at the same time in
/// one process would otherwise take each other's numbers.
pub(crate) fn seeded<M: Module>(
    device: &Device,
    seed: u64,
    init: impl FnOnce() -> Result<M, ModelError>,
) -> Result<M, ModelError> {
    static LOCK: std::sync::Mutex<()> = std::sync::Mutex::new(());
    let _guard = LOCK.lock().unwrap_or_else(|poisoned| poisoned.into_inner());
    device.seed(seed);
    let model = init()?;
    model.visit(&mut Materialize);
    Ok(model)
}

/// Draws every lazily initialised parameter.
struct Materialize;

impl ModuleVisitor for Materialize {
    fn visit_float<const D: usize>(&mut self, param: &Param<Tensor<D>>) {
        let _ = param.val();
    }
}

fn kaiming(gain: f64) -> Initializer {
    Initializer::KaimingUniform { gain, fan_out_only: false }
}

/// One residual step of M: `z + f(W [z; m] + b)`.
#[derive(Module, Debug)]
pub struct ManipulationLayer {
    first: Linear,
    second: Option<Linear>,
}

/// The EMD-net.
#[derive(Module, Debug)]
pub struct Emd {
    encoder: Vec<Conv2d>,
    manipulation: Vec<ManipulationLayer>,
    decoder: Vec<ConvTranspose2d>,
    latent_grid: [usize; 3],
    image: [usize; 2],
    leaky_slope: f64,
}

/// The three losses of one batch (and their weighted sum).
#[derive(Clone, Debug)]
pub struct Losses {
    /// MSE(D(M(E(s0), m)), s1): the prediction.
    pub loss_s: Tensor<1>,
    /// MSE(M(E(s0), m), E(s1)): the latent transition.
    pub loss_c: Tensor<1>,
    /// MSE(D(E(s)), s), averaged over s in {s0, s1}: reconstruction.
    pub loss_r: Tensor<1>,
    /// `w_s loss_s + w_c loss_c + w_r loss_r` (`loss_r` counted for both
    /// s0 and s1, as the paper's sum does).
    pub total: Tensor<1>,
}

/// Weights of the losses in the total, and the change weighting of the
/// prediction loss.
#[derive(Clone, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct LossWeights {
    /// Weight of the prediction loss.
    pub s: f64,
    /// Weight of `loss_c` (the paper network only).
    pub c: f64,
    /// Weight of `loss_r` (for each of s0 and s1; the paper network only).
    pub r: f64,
    /// Change weighting: the prediction's squared error counts `1 + change`
    /// times on pixels where s0 and s1 differ (dilated by
    /// `change_dilate_px`), once elsewhere. 0 (the default): plain MSE.
    pub change: f64,
    /// Dilation of the changed-pixel mask, pixels.
    pub change_dilate_px: usize,
    /// A pixel has changed when some channel moved more than this (the
    /// channels are in `[0, 1]`).
    pub change_threshold: f64,
    /// Weight of the margin loss against the initial state ([`margin_loss`]);
    /// 0 (the default): off.
    pub margin: f64,
    /// Its margin, in units of the sample's own change (see [`margin_loss`]).
    pub margin_width: f64,
    /// Weight of the margin loss against simulated negatives (the outcomes
    /// of the sample's cut shifted along its normal, as the evaluation's
    /// distractors are made; [`negatives_margin_loss`]), with the same
    /// `margin_width`; 0 (the default): off. It needs negatives in the
    /// batch (the training config's `negatives`).
    pub margin_negatives: f64,
}

impl Default for LossWeights {
    fn default() -> Self {
        Self {
            s: 1.0,
            c: 1.0,
            r: 1.0,
            change: 0.0,
            change_dilate_px: 2,
            change_threshold: 0.02,
            margin: 0.0,
            margin_width: 0.5,
            margin_negatives: 0.0,
        }
    }
}

impl LossWeights {
    /// The paper's: every weight 1, no change weighting.
    pub fn new() -> Self {
        Self::default()
    }

    /// Checks every weight is finite and non-negative.
    pub fn validate(&self) -> Result<(), ModelError> {
        let all = [
            self.s,
            self.c,
            self.r,
            self.change,
            self.change_threshold,
            self.margin,
            self.margin_width,
            self.margin_negatives,
        ];
        if all.iter().any(|v| !(v.is_finite() && *v >= 0.0)) {
            return Err(ModelError::LossWeights(format!(
                "{self:?}: weights and threshold must be finite and non-negative"
            )));
        }
        if self.change_dilate_px > 16 {
            return Err(ModelError::LossWeights(format!(
                "change_dilate_px = {} is more than 16",
                self.change_dilate_px
            )));
        }
        Ok(())
    }
}

/// The margin loss against the initial state: a cut that misses every
/// piece leaves s0, so the evaluation's distractors include s0 itself, and
/// a prediction that hedges between s0 and s1 loses to it. Per sample,
/// `x = (MSE(pred, s1) - MSE(pred, s0)) / MSE(s0, s1)` is -1 for the truth,
/// +1 for a copy of s0 and 0 half-way (only changed pixels count: the
/// others add the same to both distances); the loss is the batch mean of
/// `relu(x + margin_width)`. Samples whose cut changed nothing are skipped.
pub fn margin_loss(pred: Tensor<4>, s0: Tensor<4>, s1: Tensor<4>, margin_width: f64) -> Tensor<1> {
    let b = pred.dims()[0] as i32;
    let per = |t: Tensor<4>| t.square().reshape([b, -1]).mean_dim(1);
    let change = per(s1.clone() - s0.clone()).detach();
    let to_truth = per(pred.clone() - s1);
    let to_initial = per(pred - s0);
    let valid = change.clone().greater_elem(1e-9).float();
    let x = (to_truth - to_initial) / change.clamp_min(1e-9);
    let hinge = burn::tensor::activation::relu(x.add_scalar(margin_width)) * valid.clone();
    hinge.sum() / valid.sum().clamp_min(1.0)
}

/// The margin loss against simulated negatives: for each negative `n` of a
/// sample (one `[b, 4, h, w]` tensor per slot, with its validity `[b]`),
/// `x = (MSE(pred, s1) - MSE(pred, n)) / MSE(n, s1)` is -1 for the truth
/// and +1 for a copy of the negative; the loss is the mean of
/// `relu(x + margin_width)` over the negatives that exist and differ from
/// s1. With s0 as the only negative it is [`margin_loss`]. 0 without
/// negatives.
pub fn negatives_margin_loss(
    pred: Tensor<4>,
    s1: Tensor<4>,
    negatives: &[(Tensor<4>, Tensor<1>)],
    margin_width: f64,
) -> Tensor<1> {
    let device = pred.device();
    let b = pred.dims()[0] as i32;
    let per = |t: Tensor<4>| t.square().reshape([b, -1]).mean_dim(1).reshape([-1]);
    let to_truth = per(pred.clone() - s1.clone());
    let mut sum = Tensor::<1>::zeros([1], &device);
    let mut count = Tensor::<1>::zeros([1], &device);
    for (n, valid) in negatives {
        let apart = per(n.clone() - s1.clone()).detach();
        let valid = valid.clone() * apart.clone().greater_elem(1e-9).float();
        let x = (to_truth.clone() - per(pred.clone() - n.clone())) / apart.clamp_min(1e-9);
        sum = sum + (burn::tensor::activation::relu(x.add_scalar(margin_width)) * valid.clone()).sum();
        count = count + valid.sum();
    }
    sum / count.clamp_min(1.0)
}

/// The prediction's training loss: MSE, or with `w.change > 0` MSE weighted
/// up on the pixels where s0 and s1 differ (the mask dilated by
/// `w.change_dilate_px` and kept out of the gradient).
pub fn prediction_loss(pred: Tensor<4>, s0: Tensor<4>, s1: Tensor<4>, w: &LossWeights) -> Tensor<1> {
    let err = (pred - s1.clone()).square();
    if w.change <= 0.0 {
        return err.mean();
    }
    let [b, c, h, wd] = err.dims();
    let changed = (s1 - s0).abs().max_dim(1).greater_elem(w.change_threshold).float().detach();
    let r = w.change_dilate_px;
    let mask = if r == 0 {
        changed
    } else {
        burn::nn::pool::MaxPool2dConfig::new([2 * r + 1, 2 * r + 1])
            .with_strides([1, 1])
            .with_padding(PaddingConfig2d::Explicit(r, r, r, r))
            .init()
            .forward(changed)
    };
    let weight = mask.mul_scalar(w.change).add_scalar(1.0).expand([b, c, h, wd]);
    (err * weight).mean()
}

impl Emd {
    /// `[height, width]` of the images it takes.
    pub fn image_size(&self) -> [usize; 2] {
        self.image
    }

    /// Length of its latent vector.
    pub fn latent_dim(&self) -> usize {
        self.latent_grid.iter().product()
    }

    /// Checks an image batch's shape.
    pub fn check_states(&self, what: &'static str, s: &Tensor<4>) -> Result<(), ModelError> {
        let got = s.dims().to_vec();
        let expected = vec![got[0], STATE_CHANNELS, self.image[0], self.image[1]];
        if got != expected {
            return Err(ModelError::Shape { what, expected, got });
        }
        Ok(())
    }

    /// Checks a manipulation batch's shape against `batch` rows.
    pub fn check_manipulations(&self, m: &Tensor<2>, batch: usize) -> Result<(), ModelError> {
        let got = m.dims().to_vec();
        let expected = vec![batch, MANIPULATION_DIM];
        if got != expected {
            return Err(ModelError::Shape { what: "manipulation", expected, got });
        }
        Ok(())
    }

    /// E: `[b, 4, h, w]` to `[b, latent]`. ReLU between layers, none after the last.
    pub fn encode(&self, s: Tensor<4>) -> Tensor<2> {
        let n = self.encoder.len();
        let mut x = s;
        for (i, conv) in self.encoder.iter().enumerate() {
            x = conv.forward(x);
            if i + 1 < n {
                x = relu(x);
            }
        }
        x.flatten(1, 3)
    }

    /// M: the latent after manipulation `m` (`[b, 8]`). Each layer adds
    /// `f(W [z; m] + b)` to the latent it received (leaky ReLU; the last
    /// layer linear).
    pub fn manipulate(&self, c: Tensor<2>, m: Tensor<2>) -> Tensor<2> {
        let n = self.manipulation.len();
        let mut z = c;
        for (i, layer) in self.manipulation.iter().enumerate() {
            let mut h = layer.first.forward(Tensor::cat(vec![z.clone(), m.clone()], 1));
            if let Some(second) = &layer.second {
                h = second.forward(leaky_relu(h, self.leaky_slope));
            }
            if i + 1 < n {
                h = leaky_relu(h, self.leaky_slope);
            }
            z = z + h;
        }
        z
    }

    /// D: `[b, latent]` to `[b, 4, h, w]` in `[0, 1]` (sigmoid output).
    pub fn decode(&self, c: Tensor<2>) -> Tensor<4> {
        let [lc, lh, lw] = self.latent_grid;
        let b = c.dims()[0];
        let mut x = c.reshape([b, lc, lh, lw]);
        let n = self.decoder.len();
        for (i, deconv) in self.decoder.iter().enumerate() {
            x = deconv.forward(x);
            if i + 1 < n {
                x = relu(x);
            }
        }
        sigmoid(x)
    }

    /// The predicted state after cut `m` from state `s0`: D(M(E(s0), m)).
    pub fn predict(&self, s0: Tensor<4>, m: Tensor<2>) -> Tensor<4> {
        self.decode(self.manipulate(self.encode(s0), m))
    }

    /// D(M(c0, m)) for an already encoded state (planning encodes once).
    pub fn predict_from_latent(&self, c0: Tensor<2>, m: Tensor<2>) -> Tensor<4> {
        self.decode(self.manipulate(c0, m))
    }

    /// The training losses of a batch: s0 and s1 encoded as one batch, and
    /// the three latents (prediction, E(s0), E(s1)) decoded as one batch.
    pub fn losses(&self, s0: Tensor<4>, s1: Tensor<4>, m: Tensor<2>, w: &LossWeights) -> Losses {
        self.losses_and_prediction(s0, s1, m, w).0
    }

    /// [`Emd::losses`] and the batch's prediction.
    pub fn losses_and_prediction(
        &self,
        s0: Tensor<4>,
        s1: Tensor<4>,
        m: Tensor<2>,
        w: &LossWeights,
    ) -> (Losses, Tensor<4>) {
        let b = s0.dims()[0];
        let both = Tensor::cat(vec![s0, s1], 0);
        let c = self.encode(both.clone());
        let c0 = c.clone().narrow(0, 0, b);
        let c1 = c.clone().narrow(0, b, b);
        let c1p = self.manipulate(c0, m);
        let decoded = self.decode(Tensor::cat(vec![c1p.clone(), c], 0));
        let pred = decoded.clone().narrow(0, 0, b);
        let recon = decoded.narrow(0, b, 2 * b);
        let s1 = both.clone().narrow(0, b, b);
        let s0 = both.clone().narrow(0, 0, b);
        let loss_s = (pred.clone() - s1.clone()).square().mean();
        let weighted = if w.change > 0.0 {
            prediction_loss(pred.clone(), s0.clone(), s1.clone(), w)
        } else {
            loss_s.clone()
        };
        let loss_c = (c1p - c1).square().mean();
        let loss_r = (recon - both).square().mean();
        let mut total =
            weighted.mul_scalar(w.s) + loss_c.clone().mul_scalar(w.c) + loss_r.clone().mul_scalar(2.0 * w.r);
        if w.margin > 0.0 {
            total = total + margin_loss(pred.clone(), s0, s1, w.margin_width).mul_scalar(w.margin);
        }
        (Losses { loss_s, loss_c, loss_r, total }, pred)
    }

    /// One planning step's gradient: the prediction loss MSE(D(M(c0, m)),
    /// goal) of each candidate and its gradient with respect to `m` only
    /// (the weights are frozen and their gradients are not computed).
    /// `c0` is the encoded initial state, one row per candidate (encode it
    /// once, [`Emd::encode`], and repeat it). Returns (loss per candidate,
    /// gradient `[k, 8]`).
    pub fn manipulation_gradient(
        &self,
        c0: Tensor<2>,
        m: Tensor<2>,
        goal: Tensor<4>,
    ) -> Result<(Vec<f32>, Tensor<2>), ModelError> {
        Network::Paper(self.clone()).manipulation_gradient(&Prepared::Latent(c0), m, goal)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn paper_sizes_validate() {
        let c = EmdConfig::new();
        c.validate().unwrap();
        assert_eq!(c.latent_shape(), [512, 2, 4]);
        let small = EmdConfig::new().with_height(64).with_width(128);
        assert_eq!(small.latent_dim(), 1024);
    }

    #[test]
    fn bad_sizes_name_their_field() {
        let e = EmdConfig::new().with_height(100).validate().unwrap_err();
        assert!(e.to_string().contains("`height`") && e.to_string().contains("64"), "{e}");
        let e = EmdConfig::new().with_strides(vec![1, 2]).validate().unwrap_err();
        assert!(e.to_string().contains("`strides`"), "{e}");
        let e = EmdConfig::new().with_strides(vec![1, 3, 2, 2, 2, 2, 2]).validate().unwrap_err();
        assert!(e.to_string().contains("1 or 2"), "{e}");
    }

    #[test]
    fn the_negatives_margin_with_s0_alone_is_the_margin_against_s0() {
        let device = Device::flex();
        let t = |seed: u64| {
            let mut x = seed;
            let v: Vec<f32> = (0..3 * 4 * 2 * 3)
                .map(|_| {
                    x = x.wrapping_mul(6_364_136_223_846_793_005).wrapping_add(1_442_695_040_888_963_407);
                    ((x >> 33) % 1000) as f32 / 1000.0
                })
                .collect();
            Tensor::<4>::from_data(TensorData::new(v, [3, 4, 2, 3]), &device)
        };
        let (pred, s0, s1) = (t(1), t(2), t(3));
        let valid = Tensor::<1>::ones([3], &device);
        for width in [0.0, 0.5, 2.0] {
            let a = margin_loss(pred.clone(), s0.clone(), s1.clone(), width).into_scalar::<f32>();
            let b = negatives_margin_loss(pred.clone(), s1.clone(), &[(s0.clone(), valid.clone())], width)
                .into_scalar::<f32>();
            assert!((a - b).abs() < 1e-6 * a.abs().max(1.0), "width {width}: {a} against {b}");
        }
        // A prediction equal to the truth pays nothing at width < 1; equal to
        // a negative it pays 1 + width; a missing negative counts for nothing.
        let s0_copy = negatives_margin_loss(s0.clone(), s1.clone(), &[(s0.clone(), valid.clone())], 0.5);
        assert!((s0_copy.into_scalar::<f32>() - 1.5).abs() < 1e-5);
        let truth = negatives_margin_loss(s1.clone(), s1.clone(), &[(s0.clone(), valid.clone())], 0.5);
        assert_eq!(truth.into_scalar::<f32>(), 0.0);
        let none = Tensor::<1>::zeros([3], &device);
        let gone = negatives_margin_loss(s0.clone(), s1.clone(), &[(s0, none)], 0.5);
        assert_eq!(gone.into_scalar::<f32>(), 0.0);
    }

    #[test]
    fn depth_range_round_trips_and_clamps() {
        let d = DepthRange::new();
        assert_eq!(d.normalize(0.0), 1.0);
        assert_eq!(d.normalize(0.1), 0.0);
        assert_eq!(d.normalize(9.0), 1.0);
        let v = d.normalize(1.5);
        assert!((d.denormalize(v) - 1.5).abs() < 1e-6);
    }
}
