//! The compositing network (`Compose`, the default): a U-Net that sees the
//! cut plane in image space and paints only what changes.
//!
//! Built for spatial precision on a CPU budget, from what works in
//! action-conditioned video prediction:
//!
//! - **Compose, don't redraw.** The decoder outputs an RGB-D image `c` and
//!   a mask `alpha`; the prediction is `(1 - alpha) s0 + alpha c`, so
//!   whatever the cut leaves alone is copied from s0 pixel for pixel
//!   (Finn et al. 2016 keep such a copy-the-background channel).
//! - **Skips** from each encoder scale into the decoder (U-Net), so the
//!   decoder need not rebuild the scene from the bottleneck.
//! - **The cut in image space.** s0's depth and the camera put each pixel
//!   in board coordinates; that point's signed distance `d` to the cut
//!   plane of `m` is computed with tensor ops, so it stays differentiable
//!   in `m` (the planner's gradient flows through it). `tanh(d / s)`,
//!   `exp(-(d / w)^2)` and the side `tanh(d / s)` times each slide (a, b)
//!   enter at the input and at every decoder scale, beside CoordConv-style
//!   channels (the pixel's board x, y, z).
//! - **M acts on the latent**: residual blocks at the bottleneck see the
//!   latent, the tiled manipulation and the plane channels there.
//!
//! Every channel group can be switched off in the config (the ablation
//! table of docs/experiments/ablation.md); the weights' layout follows the
//! switches.

use super::{DepthRange, MANIPULATION_DIM, ModelError, STATE_CHANNELS, kaiming};
use crate::core::camera::CameraModel;
use crate::core::manipulation::Ranges;
use crate::core::scene::{CameraSpec, Kitchen};
use burn::nn::PaddingConfig2d;
use burn::nn::conv::{Conv2d, Conv2dConfig};
use burn::nn::{Linear, LinearConfig};
use burn::prelude::*;
use burn::tensor::activation::{leaky_relu, sigmoid, tanh};
use burn::tensor::ops::{GridSampleOptions, GridSamplePaddingMode, InterpolateMode};
use serde::{Deserialize, Serialize};

/// Plane channels per scale: tanh(d/s), exp(-(d/w)^2), side * a, side * b.
pub const PLANE_CHANNELS: usize = 4;
/// Coordinate channels per scale: the pixel's board x, y, z (scaled).
pub const COORD_CHANNELS: usize = 3;
/// Board coordinates are divided by this before they enter as channels
/// (metres), so the board spans about [-1, 1].
const COORD_SCALE_M: f32 = 0.2;
/// Flow channels of the output when the network warps: dx, dy (pixels).
pub const FLOW_CHANNELS: usize = 2;
/// The flow's pre-activation is scaled by this, so a fresh network starts
/// with displacements of a small fraction of a pixel.
const FLOW_GAIN: f64 = 0.1;
/// Pixels with no return (depth channel 1) are placed this deep, metres.
const NO_HIT_CLAMP_M: f32 = 0.5;

/// The camera and the manipulation ranges: what the network needs to put
/// each pixel in board coordinates and the cut plane of `m` beside it.
/// Taken from the data set's manifest when training starts.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct PlaneGeometry {
    /// Camera centre in board coordinates, metres.
    pub eye_m: [f32; 3],
    /// Unit optical axis (z-depth is measured along it).
    pub forward: [f32; 3],
    /// Unit image-right direction.
    pub right: [f32; 3],
    /// Unit image-up direction.
    pub up: [f32; 3],
    /// tan of half the horizontal and vertical fields of view.
    pub tan_half: [f32; 2],
    /// `(min, max)` of each manipulation parameter in
    /// [`crate::core::manipulation::NAMES`] order (metres, radians): how the
    /// network's `[-1, 1]` maps back to a plane.
    pub ranges: [[f32; 2]; MANIPULATION_DIM],
}

impl Default for PlaneGeometry {
    /// The paper's camera over the default kitchen, default ranges.
    fn default() -> Self {
        Self::new(
            &CameraModel::from_spec(&CameraSpec::default(), &Kitchen::default()),
            &Kitchen::default(),
            &Ranges::default(),
        )
    }
}

impl PlaneGeometry {
    /// The geometry of a camera over a kitchen, with the ranges `m` is
    /// normalised by.
    pub fn new(camera: &CameraModel, kitchen: &Kitchen, ranges: &Ranges) -> Self {
        let o = kitchen.board_origin().as_vec3();
        let (tx, ty) = camera.tan_half();
        Self {
            eye_m: (camera.eye - o).to_array(),
            forward: camera.forward.to_array(),
            right: camera.right.to_array(),
            up: camera.up.to_array(),
            tan_half: [tx, ty],
            ranges: ranges.to_array().map(|r| [r.0 as f32, r.1 as f32]),
        }
    }

    /// What differs between this geometry and `other` (the camera's pose,
    /// its field of view or the manipulation ranges, each to within
    /// `1e-4`), or `None` when they describe the same camera and ranges. A
    /// compositing network reads its plane channels through the geometry it
    /// was trained with, so it predicts only for data seen through it.
    pub fn difference_from(&self, other: &PlaneGeometry) -> Option<String> {
        const TOL: f32 = 1e-4;
        let close = |a: &[f32], b: &[f32]| a.iter().zip(b).all(|(x, y)| (x - y).abs() <= TOL);
        let pose = [
            (&self.eye_m, &other.eye_m),
            (&self.forward, &other.forward),
            (&self.right, &other.right),
            (&self.up, &other.up),
        ];
        if !pose.iter().all(|(a, b)| close(&a[..], &b[..])) {
            return Some(format!(
                "the camera is at {:?} m looking along {:?}, not at {:?} m looking along {:?}",
                self.eye_m, self.forward, other.eye_m, other.forward
            ));
        }
        if !close(&self.tan_half, &other.tan_half) {
            return Some(format!(
                "the field of view's tan(half angle) is {:?}, not {:?}",
                self.tan_half, other.tan_half
            ));
        }
        if !self.ranges.iter().zip(&other.ranges).all(|(a, b)| close(a, b)) {
            return Some(format!("the manipulation ranges are {:?}, not {:?}", self.ranges, other.ranges));
        }
        None
    }

    /// Checks the numbers describe a camera and ranges.
    pub fn validate(&self) -> Result<(), ModelError> {
        let flat = self.eye_m.iter().chain(&self.forward).chain(&self.right).chain(&self.up);
        if !flat.chain(&self.tan_half).all(|v| v.is_finite()) || self.tan_half.iter().any(|t| *t <= 0.0) {
            return Err(ModelError::Config {
                field: "geometry",
                message: "camera numbers must be finite, with positive tan_half".into(),
            });
        }
        if self.ranges.iter().any(|[lo, hi]| !(lo.is_finite() && hi.is_finite() && lo < hi)) {
            return Err(ModelError::Config {
                field: "geometry.ranges",
                message: "each range needs min < max, finite".into(),
            });
        }
        Ok(())
    }

    /// Why mirroring the images left to right (board `x -> -x`, see
    /// [`crate::core::manipulation::Manipulation::mirrored`]) would not show the
    /// same kitchen mirrored, or `None` when it would: the camera's eye must
    /// lie on the board's centre line (`x = 0`) and its image right be the
    /// board's `x` axis. (The ranges are checked by
    /// [`crate::core::manipulation::Ranges::mirror_asymmetry`].)
    pub fn camera_mirror_asymmetry(&self) -> Option<String> {
        const TOL: f32 = 1e-5;
        if self.eye_m[0].abs() > TOL {
            return Some(format!(
                "the camera's eye is {} m off the board's centre line (x = 0)",
                self.eye_m[0]
            ));
        }
        let right_is_x =
            (self.right[0] - 1.0).abs() <= TOL && self.right[1].abs() <= TOL && self.right[2].abs() <= TOL;
        (!right_is_x || self.forward[0].abs() > TOL || self.up[0].abs() > TOL).then(|| {
            format!(
                "the camera's image right {:?} is not the board's x axis (forward {:?}, up {:?})",
                self.right, self.forward, self.up
            )
        })
    }

    /// The ray through each pixel centre, `[1, 3, h, w]`, scaled so its
    /// component along `forward` is 1 (z-depth times it is the offset
    /// from the eye). The same formula as [`CameraModel::pixel_ray`].
    pub fn rays(&self, h: usize, w: usize, device: &Device) -> Tensor<4> {
        let [tx, ty] = self.tan_half;
        let mut out = vec![0.0f32; 3 * h * w];
        for i in 0..h {
            let v = 1.0 - ((i as f32 + 0.5) / h as f32) * 2.0;
            for j in 0..w {
                let u = ((j as f32 + 0.5) / w as f32) * 2.0 - 1.0;
                for c in 0..3 {
                    out[c * h * w + i * w + j] =
                        self.forward[c] + self.right[c] * u * tx + self.up[c] * v * ty;
                }
            }
        }
        Tensor::from_data(TensorData::new(out, [1, 3, h, w]), device)
    }

    /// Each pixel's point in board coordinates, metres, `[b, 3, h, w]`,
    /// from the depth channel of `s` (`[b, 4, h, w]`). Pixels with no
    /// return are put at most `NO_HIT_CLAMP_M` (0.5 m) below the board.
    pub fn board_points(&self, s: Tensor<4>, depth: &DepthRange) -> Tensor<4> {
        let [b, _, h, w] = s.dims();
        let device = s.device();
        let z = s.narrow(1, 3, 1).mul_scalar(depth.far_m - depth.near_m).add_scalar(depth.near_m).detach();
        let rays = self.rays(h, w, &device).expand([b, 3, h, w]);
        let eye =
            Tensor::<1>::from_data(TensorData::new(self.eye_m.to_vec(), [3]), &device).reshape([1, 3, 1, 1]);
        let p = rays * z.expand([b, 3, h, w]) + eye;
        // Rays that hit nothing end far below the board; keep them near.
        let x = p.clone().narrow(1, 0, 2);
        let zb = p.narrow(1, 2, 1).clamp_min(-NO_HIT_CLAMP_M);
        Tensor::cat(vec![x, zb], 1)
    }

    /// Normalised manipulations (`[b, 8]` in `[-1, 1]`) to metres and
    /// radians, without clamping (so it stays differentiable everywhere).
    pub fn denormalize(&self, m: Tensor<2>) -> Tensor<2> {
        let device = m.device();
        let lo: Vec<f32> = self.ranges.iter().map(|r| r[0]).collect();
        let half: Vec<f32> = self.ranges.iter().map(|r| 0.5 * (r[1] - r[0])).collect();
        let lo = Tensor::<1>::from_data(TensorData::new(lo, [MANIPULATION_DIM]), &device).unsqueeze::<2>();
        let half =
            Tensor::<1>::from_data(TensorData::new(half, [MANIPULATION_DIM]), &device).unsqueeze::<2>();
        m.add_scalar(1.0) * half + lo
    }

    /// Signed distance (metres) of each point (`[b, 3, h, w]`, board
    /// coordinates) to the cut plane of each raw manipulation (`[b, 8]`),
    /// `[b, 1, h, w]`: positive on the side the plane normal points to.
    /// The normal is `(cos roll cos yaw, cos roll sin yaw, -sin roll)`
    /// ([`crate::core::manipulation::Manipulation::axes`]).
    pub fn plane_distance(points: Tensor<4>, m_raw: Tensor<2>) -> Tensor<4> {
        let [b, _, _, _] = points.dims();
        let col = |i: usize| m_raw.clone().narrow(1, i, 1).reshape([b, 1, 1, 1]);
        let (roll, yaw) = (col(3), col(5));
        let nx = roll.clone().cos() * yaw.clone().cos();
        let ny = roll.clone().cos() * yaw.sin();
        let nz = roll.sin().neg();
        let p = |i: usize| points.clone().narrow(1, i, 1);
        (p(0) - col(0)) * nx + (p(1) - col(1)) * ny + (p(2) - col(2)) * nz
    }
}

/// Sizes and switches of the compositing network.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct ComposeConfig {
    /// Image rows (a multiple of 2^(scales - 1)).
    pub height: usize,
    /// Image columns.
    pub width: usize,
    /// Channels of each scale: the first at full resolution, each next one
    /// at half the one before.
    pub channels: Vec<usize>,
    /// Residual blocks of M at the bottleneck.
    pub manipulation_blocks: usize,
    /// Composite over s0 (`false`: the decoder draws the whole image).
    pub compose: bool,
    /// Skip connections from the encoder into the decoder.
    pub skips: bool,
    /// The cut plane per pixel (distance and side channels).
    pub plane_channels: bool,
    /// Each pixel's board coordinates as channels (CoordConv).
    pub coord_channels: bool,
    /// Scale of the tanh distance channel, metres.
    pub plane_scale_m: f64,
    /// Width of the Gaussian distance channel, metres.
    pub plane_width_m: f64,
    /// Copy s0 through a predicted flow (`false`: copy it in place): the
    /// decoder also outputs a displacement per pixel, at most
    /// `warp_max_px` pixels each way, and the copied part of the
    /// prediction is s0 sampled bilinearly there, so pieces can slide
    /// apart without being redrawn. Starts near zero flow.
    pub warp: bool,
    /// Largest displacement of the flow along each image axis, pixels.
    pub warp_max_px: f64,
    /// Slope of the leaky ReLUs.
    pub leaky_slope: f64,
    /// Depth normalisation.
    pub depth: DepthRange,
    /// Camera and ranges; `None` in a training config (filled in from the
    /// data set's manifest), required to build the network.
    pub geometry: Option<PlaneGeometry>,
    /// How the image enters the first scale: at full resolution (`Full`,
    /// the shipped networks), or folded 2x2 into channels
    /// (`SpaceToDepth`), so that every scale of `channels` runs at half the
    /// resolution before it and no convolution runs at full resolution.
    pub stem: Stem,
    /// The 3x3 convolutions of each block: dense (`Dense`, the shipped
    /// networks), `Separable` (a depthwise 3x3, then a 1x1 mixing the
    /// channels) or `Grouped(g)` (the second convolution of each block in
    /// `g` groups).
    pub conv: ConvKind,
    /// How `m` enters the first block and the M blocks: as 8 tiled
    /// channels of their first convolution (`Tiled`, the shipped networks),
    /// or as a per-channel bias of that convolution's output, a linear map
    /// of `m` (`Bias`): the same function away from the image border, with
    /// 8 input channels fewer.
    pub manipulation_input: ManipulationInput,
}

/// How the image enters the compositing network's first scale.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
pub enum Stem {
    /// At full resolution.
    #[default]
    Full,
    /// Each 2x2 block of pixels folded into 4 times the channels
    /// (`pixel_unshuffle`), and the output unfolded back
    /// (`pixel_shuffle`): the first scale runs at half resolution.
    SpaceToDepth,
}

/// The 3x3 convolutions of the compositing network's blocks.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
pub enum ConvKind {
    /// Dense 3x3 convolutions.
    #[default]
    Dense,
    /// A depthwise 3x3 convolution, then a dense 1x1.
    Separable,
    /// The second convolution of each block split into this many groups.
    Grouped(usize),
}

/// How the manipulation enters the first block and the M blocks.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
pub enum ManipulationInput {
    /// As 8 tiled channels of the first convolution's input.
    #[default]
    Tiled,
    /// As a bias of the first convolution's output, linear in `m`.
    Bias,
}

impl Default for ComposeConfig {
    fn default() -> Self {
        Self {
            height: 64,
            width: 128,
            channels: vec![24, 48, 64, 96],
            manipulation_blocks: 1,
            compose: true,
            skips: true,
            plane_channels: true,
            coord_channels: true,
            plane_scale_m: 0.01,
            plane_width_m: 0.006,
            warp: false,
            warp_max_px: 6.0,
            leaky_slope: 0.1,
            depth: DepthRange::new(),
            geometry: None,
            stem: Stem::Full,
            conv: ConvKind::Dense,
            manipulation_input: ManipulationInput::Tiled,
        }
    }
}

impl ComposeConfig {
    /// A narrow network for tests: 16x32 images, channels 8, 12, 16, the
    /// default geometry.
    pub fn tiny() -> Self {
        Self {
            height: 16,
            width: 32,
            channels: vec![8, 12, 16],
            geometry: Some(PlaneGeometry::default()),
            ..Self::default()
        }
    }

    /// The same config with `geometry`.
    pub fn with_geometry(mut self, geometry: PlaneGeometry) -> Self {
        self.geometry = Some(geometry);
        self
    }

    /// Checks the sizes fit together.
    pub fn validate(&self) -> Result<(), ModelError> {
        let bad = |field, message: String| Err(ModelError::Config { field, message });
        if self.channels.len() < 2 || self.channels.contains(&0) {
            return bad(
                "channels",
                format!("{:?}: give at least two scales, each with channels", self.channels),
            );
        }
        let f = 1usize << (self.channels.len() - 1 + usize::from(self.stem == Stem::SpaceToDepth));
        for (field, v) in [("height", self.height), ("width", self.width)] {
            if v == 0 || v % f != 0 {
                return bad(
                    field,
                    format!(
                        "{v} is not a positive multiple of {f} (2 to the number of scales less one, once more with `stem: SpaceToDepth`)"
                    ),
                );
            }
        }
        for (field, v, unit) in [
            ("plane_scale_m", self.plane_scale_m, "metres"),
            ("plane_width_m", self.plane_width_m, "metres"),
            ("warp_max_px", self.warp_max_px, "pixels"),
        ] {
            if !(v.is_finite() && v > 0.0) {
                return bad(field, format!("{v} must be positive, {unit}"));
            }
        }
        if self.warp && !self.compose {
            return bad(
                "warp",
                "the flow moves the copy of s0 that compositing keeps: set `compose: true` or `warp: false`"
                    .into(),
            );
        }
        if let ConvKind::Grouped(g) = self.conv
            && (g == 0 || self.channels.iter().any(|c| c % g != 0))
        {
            return bad(
                "conv",
                format!("Grouped({g}): every scale's channels {:?} must be a multiple of it", self.channels),
            );
        }
        if !(self.depth.far_m > self.depth.near_m && self.depth.near_m >= 0.0) {
            return bad("depth", format!("needs 0 <= near_m < far_m, got {:?}", self.depth));
        }
        match &self.geometry {
            None => bad("geometry", "missing: take it from the data set (PlaneGeometry::new)".into()),
            Some(g) => g.validate(),
        }
    }

    /// Extra channels entering each scale (plane and coordinates).
    fn extra_channels(&self) -> usize {
        PLANE_CHANNELS * usize::from(self.plane_channels) + COORD_CHANNELS * usize::from(self.coord_channels)
    }

    /// Builds the network on `device` (parameters drawn when first used).
    pub fn init(&self, device: &Device) -> Result<ComposeNet, ModelError> {
        self.validate()?;
        let geometry = self.geometry.clone().unwrap_or_default();
        let extra = self.extra_channels();
        // Channels a full-resolution map has at the first scale.
        let fold = if self.stem == Stem::SpaceToDepth { 4 } else { 1 };
        let tiled = self.manipulation_input == ManipulationInput::Tiled;
        let m_in = if tiled { MANIPULATION_DIM } else { 0 };
        let c = &self.channels;
        let n = c.len();
        let kind = self.conv;
        let mut encoder = Vec::with_capacity(n);
        let mut c_in = fold * (STATE_CHANNELS + extra) + m_in;
        for (k, &c_out) in c.iter().enumerate() {
            let bias_m = k == 0 && !tiled;
            encoder.push(Block::new(c_in, c_out, if k == 0 { 1 } else { 2 }, kind, bias_m, device));
            c_in = c_out;
        }
        let latent = c[n - 1];
        let manipulation = (0..self.manipulation_blocks)
            .map(|_| Block::new(latent + m_in + extra, latent, 1, kind, !tiled, device))
            .collect();
        let mut decoder = Vec::with_capacity(n - 1);
        for k in (0..n - 1).rev() {
            let skip = if self.skips { c[k] } else { 0 };
            let e = if k == 0 { fold * extra } else { extra };
            decoder.push(Block::new(c[k + 1] + skip + e, c[k], 1, kind, false, device));
        }
        let flow = if self.warp { FLOW_CHANNELS } else { 0 };
        let out = Conv2dConfig::new([c[0], fold * (STATE_CHANNELS + 1 + flow)], [3, 3])
            .with_padding(PaddingConfig2d::Explicit(1, 1, 1, 1))
            .with_initializer(kaiming(1.0 / 3f64.sqrt()))
            .init(device);
        Ok(ComposeNet {
            encoder,
            manipulation,
            decoder,
            out,
            image: [self.height, self.width],
            switches: [self.compose, self.skips, self.plane_channels, self.coord_channels],
            leaky_slope: self.leaky_slope,
            plane: [self.plane_scale_m, self.plane_width_m],
            warp_px: if self.warp { self.warp_max_px } else { 0.0 },
            geometry,
            depth: [self.depth.near_m, self.depth.far_m],
            layout: [self.stem == Stem::SpaceToDepth, tiled],
        })
    }
}

/// Two 3x3 convolutions, each followed by a leaky ReLU; the first may have
/// stride 2. A separable block's 3x3 convolutions are depthwise, each
/// followed by a 1x1 (`*_point`); a block fed `m` as a bias adds `bias_m(m)`
/// to its first convolution's output.
#[derive(Module, Debug)]
pub struct Block {
    first: Conv2d,
    second: Conv2d,
    first_point: Option<Conv2d>,
    second_point: Option<Conv2d>,
    bias_m: Option<Linear>,
}

impl Block {
    fn new(c_in: usize, c_out: usize, stride: usize, kind: ConvKind, bias_m: bool, device: &Device) -> Self {
        let conv = |i, o, s, groups| {
            Conv2dConfig::new([i, o], [3, 3])
                .with_stride([s, s])
                .with_groups(groups)
                .with_padding(PaddingConfig2d::Explicit(1, 1, 1, 1))
                .with_initializer(kaiming(2f64.sqrt()))
                .init(device)
        };
        let point =
            |i, o| Conv2dConfig::new([i, o], [1, 1]).with_initializer(kaiming(2f64.sqrt())).init(device);
        let bias_m = bias_m.then(|| LinearConfig::new(MANIPULATION_DIM, c_out).init(device));
        match kind {
            ConvKind::Dense => Self {
                first: conv(c_in, c_out, stride, 1),
                second: conv(c_out, c_out, 1, 1),
                first_point: None,
                second_point: None,
                bias_m,
            },
            ConvKind::Grouped(g) => Self {
                first: conv(c_in, c_out, stride, 1),
                second: conv(c_out, c_out, 1, g),
                first_point: None,
                second_point: None,
                bias_m,
            },
            ConvKind::Separable => Self {
                first: conv(c_in, c_in, stride, c_in),
                second: conv(c_out, c_out, 1, c_out),
                first_point: Some(point(c_in, c_out)),
                second_point: Some(point(c_out, c_out)),
                bias_m,
            },
        }
    }

    fn forward(&self, x: Tensor<4>, m: &Tensor<2>, slope: f64) -> Tensor<4> {
        let mut x = self.first.forward(x);
        if let Some(p) = &self.first_point {
            x = p.forward(x);
        }
        if let Some(lin) = &self.bias_m {
            let [b, c, _, _] = x.dims();
            x = x + lin.forward(m.clone()).reshape([b, c, 1, 1]);
        }
        let mut x = self.second.forward(leaky_relu(x, slope));
        if let Some(p) = &self.second_point {
            x = p.forward(x);
        }
        leaky_relu(x, slope)
    }
}

/// What a prediction needs of s0 that does not depend on `m`: computed once
/// per initial state, so a planner re-runs only what `m` changes.
#[derive(Clone, Debug)]
pub struct Prepared {
    /// The initial states, `[b, 4, h, w]`.
    pub s0: Tensor<4>,
    /// Each pixel's board point, metres, `[b, 3, h, w]`.
    pub points: Tensor<4>,
}

impl Prepared {
    /// The same states repeated `k` times each along the batch (a planner's
    /// restarts of one initial state).
    pub fn repeat(&self, k: usize) -> Self {
        Self { s0: self.s0.clone().repeat_dim(0, k), points: self.points.clone().repeat_dim(0, k) }
    }

    /// Cut from the autodiff graph.
    pub fn detach(self) -> Self {
        Self { s0: self.s0.detach(), points: self.points.detach() }
    }
}

/// The compositing network; see the module documentation.
#[derive(Module, Debug)]
pub struct ComposeNet {
    encoder: Vec<Block>,
    manipulation: Vec<Block>,
    decoder: Vec<Block>,
    out: Conv2d,
    image: [usize; 2],
    /// compose, skips, plane channels, coordinate channels.
    switches: [bool; 4],
    leaky_slope: f64,
    /// tanh scale and Gaussian width of the distance channels, metres.
    plane: [f64; 2],
    /// Largest flow displacement, pixels; 0 when s0 is copied in place.
    warp_px: f64,
    #[module(skip)]
    geometry: PlaneGeometry,
    /// Depth normalisation (near, far), metres.
    depth: [f64; 2],
    /// Space-to-depth stem; `m` tiled (else a bias).
    layout: [bool; 2],
}

/// 2x2 average pooling.
fn pool2(x: Tensor<4>) -> Tensor<4> {
    let [b, c, h, w] = x.dims();
    x.reshape([b, c, h / 2, 2, w / 2, 2]).mean_dim(5).mean_dim(3).reshape([b, c, h / 2, w / 2])
}

/// Nearest-neighbour 2x upsampling.
fn up2(x: Tensor<4>) -> Tensor<4> {
    let [b, c, h, w] = x.dims();
    x.reshape([b, c, h, 1, w, 1]).expand([b, c, h, 2, w, 2]).reshape([b, c, 2 * h, 2 * w])
}

/// `s` (`[b, c, h, w]`) sampled bilinearly at each pixel centre moved by
/// `flow` (`[b, 2, h, w]`: dx towards the image's right, dy towards its
/// bottom, pixels); outside the image the border pixel is taken. Zero flow
/// returns `s` exactly. Differentiable in `flow` and in `s`.
pub fn warp(s: Tensor<4>, flow: Tensor<4>) -> Tensor<4> {
    let [b, _, h, w] = s.dims();
    let device = s.device();
    // Pixel centres in grid_sample's [-1, 1] (align_corners = false).
    let mut base = vec![0.0f32; h * w * 2];
    for i in 0..h {
        for j in 0..w {
            base[2 * (i * w + j)] = (2 * j + 1) as f32 / w as f32 - 1.0;
            base[2 * (i * w + j) + 1] = (2 * i + 1) as f32 / h as f32 - 1.0;
        }
    }
    let base = Tensor::<4>::from_data(TensorData::new(base, [1, h, w, 2]), &device);
    let scale = Tensor::<1>::from_data(TensorData::new(vec![2.0 / w as f32, 2.0 / h as f32], [2]), &device)
        .reshape([1, 1, 1, 2]);
    let grid = base.expand([b, h, w, 2]) + flow.permute([0, 2, 3, 1]) * scale;
    let options = GridSampleOptions::new(InterpolateMode::Bilinear)
        .with_padding_mode(GridSamplePaddingMode::Border)
        .with_align_corners(false);
    s.grid_sample_2d(grid, options)
}

/// Each 2x2 block of pixels folded into channels: `[b, c, h, w]` to
/// `[b, 4c, h/2, w/2]`, channel `4 i + 2 dy + dx` holding channel `i`'s
/// pixel `(2 y + dy, 2 x + dx)` (PyTorch's `pixel_unshuffle`).
pub fn space_to_depth(x: Tensor<4>) -> Tensor<4> {
    let [b, c, h, w] = x.dims();
    x.reshape([b, c, h / 2, 2, w / 2, 2]).permute([0, 1, 3, 5, 2, 4]).reshape([b, 4 * c, h / 2, w / 2])
}

/// The inverse of [`space_to_depth`] (PyTorch's `pixel_shuffle`).
pub fn depth_to_space(x: Tensor<4>) -> Tensor<4> {
    let [b, c4, h, w] = x.dims();
    let c = c4 / 4;
    x.reshape([b, c, 2, 2, h, w]).permute([0, 1, 4, 2, 5, 3]).reshape([b, c, 2 * h, 2 * w])
}

/// `m` (`[b, 8]`) tiled over an `h x w` grid.
fn tile(m: Tensor<2>, h: usize, w: usize) -> Tensor<4> {
    let [b, k] = m.dims();
    m.reshape([b, k, 1, 1]).expand([b, k, h, w])
}

impl ComposeNet {
    /// `[height, width]` of the images it takes.
    pub fn image_size(&self) -> [usize; 2] {
        self.image
    }

    /// Its depth normalisation.
    pub fn depth(&self) -> DepthRange {
        DepthRange::new().with_near_m(self.depth[0]).with_far_m(self.depth[1])
    }

    /// Its camera and ranges.
    pub fn geometry(&self) -> &PlaneGeometry {
        &self.geometry
    }

    /// The `m`-independent part of a prediction from `s0`.
    pub fn prepare(&self, s0: Tensor<4>) -> Prepared {
        let points = self.geometry.board_points(s0.clone(), &self.depth());
        Prepared { s0, points }
    }

    /// The plane channels at full resolution, `[b, 4, h, w]`:
    /// tanh(d/s), exp(-(d/w)^2), tanh(d/s) a, tanh(d/s) b (a, b normalised).
    pub fn plane_features(&self, points: Tensor<4>, m: Tensor<2>) -> Tensor<4> {
        let [b, _, h, w] = points.dims();
        let raw = self.geometry.denormalize(m.clone());
        let d = PlaneGeometry::plane_distance(points, raw);
        let side = tanh(d.clone().div_scalar(self.plane[0]));
        let near = d.div_scalar(self.plane[1]).square().neg().exp();
        let slide = |i: usize| m.clone().narrow(1, i, 1).reshape([b, 1, 1, 1]).expand([b, 1, h, w]);
        Tensor::cat(vec![side.clone(), near, side.clone() * slide(6), side * slide(7)], 1)
    }

    /// The extra channels of every scale, the first scale first: at full
    /// resolution and pooled 2x2 for each next scale; with the
    /// space-to-depth stem the first scale's are the full-resolution ones
    /// folded into channels, and each next scale's pooled from them.
    fn extras(&self, p: &Prepared, m: &Tensor<2>) -> Vec<Option<Tensor<4>>> {
        let [_, plane, coords] = [self.switches[0], self.switches[2], self.switches[3]];
        let mut parts = Vec::new();
        if plane {
            parts.push(self.plane_features(p.points.clone(), m.clone()));
        }
        if coords {
            parts.push(p.points.clone().div_scalar(COORD_SCALE_M));
        }
        let mut x = if parts.is_empty() { None } else { Some(Tensor::cat(parts, 1)) };
        let mut out = Vec::with_capacity(self.encoder.len());
        if self.layout[0] {
            out.push(x.clone().map(space_to_depth));
            x = x.map(pool2).map(pool2);
            for _ in 1..self.encoder.len() {
                let next = x.clone().map(pool2);
                out.push(x);
                x = next;
            }
            return out;
        }
        for _ in 0..self.encoder.len() {
            let next = x.clone().map(pool2);
            out.push(x);
            x = next;
        }
        out
    }

    /// The prediction and its mask `alpha` (`[b, 1, h, w]`; all ones when
    /// the network does not composite).
    pub fn predict_with_mask(&self, p: &Prepared, m: Tensor<2>) -> (Tensor<4>, Tensor<4>) {
        let [compose, skips, _, _] = self.switches;
        let [folded, tiled] = self.layout;
        let [b, _, h, w] = p.s0.dims();
        let extras = self.extras(p, &m);
        let with = |x: Tensor<4>, k: usize| match &extras[k] {
            Some(e) => Tensor::cat(vec![x, e.clone()], 1),
            None => x,
        };
        let with_m = |x: Tensor<4>| {
            if tiled {
                let [_, _, h, w] = x.dims();
                Tensor::cat(vec![x, tile(m.clone(), h, w)], 1)
            } else {
                x
            }
        };
        let slope = self.leaky_slope;
        let s0 = if folded { space_to_depth(p.s0.clone()) } else { p.s0.clone() };
        let mut x = with(with_m(s0), 0);
        let mut feats = Vec::with_capacity(self.encoder.len());
        for block in &self.encoder {
            x = block.forward(x, &m, slope);
            feats.push(x.clone());
        }
        let n = self.encoder.len();
        for block in &self.manipulation {
            let input = with(with_m(x.clone()), n - 1);
            x = x + block.forward(input, &m, slope);
        }
        for (i, block) in self.decoder.iter().enumerate() {
            let k = n - 2 - i;
            let mut parts = vec![up2(x)];
            if skips {
                parts.push(feats[k].clone());
            }
            x = block.forward(with(Tensor::cat(parts, 1), k), &m, slope);
        }
        let o = self.out.forward(x);
        let o = if folded { depth_to_space(o) } else { o };
        let c = sigmoid(o.clone().narrow(1, 0, STATE_CHANNELS));
        if compose {
            let copied = if self.warp_px > 0.0 {
                let flow = tanh(o.clone().narrow(1, STATE_CHANNELS + 1, FLOW_CHANNELS).mul_scalar(FLOW_GAIN))
                    .mul_scalar(self.warp_px);
                warp(p.s0.clone(), flow)
            } else {
                p.s0.clone()
            };
            // Biased towards copying s0 at the start.
            let alpha = sigmoid(o.narrow(1, STATE_CHANNELS, 1).sub_scalar(2.0));
            let a4 = alpha.clone().expand([b, STATE_CHANNELS, h, w]);
            let pred = a4.clone().neg().add_scalar(1.0) * copied + a4 * c;
            (pred, alpha)
        } else {
            let device = c.device();
            (c, Tensor::ones([b, 1, h, w], &device))
        }
    }

    /// The predicted state after cut `m` from prepared initial states.
    pub fn predict_prepared(&self, p: &Prepared, m: Tensor<2>) -> Tensor<4> {
        self.predict_with_mask(p, m).0
    }

    /// The predicted state after cut `m` from `s0`.
    pub fn predict(&self, s0: Tensor<4>, m: Tensor<2>) -> Tensor<4> {
        let p = self.prepare(s0);
        self.predict_prepared(&p, m)
    }
}
