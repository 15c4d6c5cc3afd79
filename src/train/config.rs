//! The training config (RON `Train(...)`).

use super::TrainError;
use crate::model::{DepthRange, EmdConfig, LossWeights};
use burn::prelude::Device;
use serde::{Deserialize, Serialize};
use std::path::{Path, PathBuf};

/// The network's sizes as a config file gives them; every field defaults to
/// the paper's value ([`EmdConfig::new`]).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct ModelSpec {
    /// Image rows.
    pub height: usize,
    /// Image columns.
    pub width: usize,
    /// Output channels of each encoder convolution.
    pub channels: Vec<usize>,
    /// Stride (1 or 2) of each encoder convolution.
    pub strides: Vec<usize>,
    /// Residual layers of M.
    pub manipulation_layers: usize,
    /// Hidden width of each M layer (`None`: one layer to the latent, the paper's).
    pub manipulation_hidden: Option<usize>,
    /// Slope of M's leaky ReLU.
    pub leaky_slope: f64,
    /// Depth mapped to 0, metres.
    pub depth_near_m: f64,
    /// Depth mapped to 1, metres.
    pub depth_far_m: f64,
}

impl Default for ModelSpec {
    fn default() -> Self {
        Self::from_config(&EmdConfig::new())
    }
}

impl ModelSpec {
    /// The spec of a network config.
    pub fn from_config(c: &EmdConfig) -> Self {
        Self {
            height: c.height,
            width: c.width,
            channels: c.channels.clone(),
            strides: c.strides.clone(),
            manipulation_layers: c.manipulation_layers,
            manipulation_hidden: c.manipulation_hidden,
            leaky_slope: c.leaky_slope,
            depth_near_m: c.depth.near_m,
            depth_far_m: c.depth.far_m,
        }
    }

    /// The network config.
    pub fn to_config(&self) -> EmdConfig {
        EmdConfig::new()
            .with_height(self.height)
            .with_width(self.width)
            .with_channels(self.channels.clone())
            .with_strides(self.strides.clone())
            .with_manipulation_layers(self.manipulation_layers)
            .with_manipulation_hidden(self.manipulation_hidden)
            .with_leaky_slope(self.leaky_slope)
            .with_depth(DepthRange::new().with_near_m(self.depth_near_m).with_far_m(self.depth_far_m))
    }
}

/// Where the network runs. `Flex` (burn's pure-Rust CPU backend) is always
/// built; `Cuda` needs the `cuda` cargo feature, `Wgpu` the `wgpu-train` one.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
pub enum DeviceChoice {
    /// CPU, pure Rust.
    #[default]
    Flex,
    /// An NVIDIA GPU, by index.
    Cuda(usize),
    /// Any GPU through wgpu.
    Wgpu,
}

impl std::str::FromStr for DeviceChoice {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, String> {
        match s {
            "flex" | "cpu" => Ok(Self::Flex),
            "wgpu" => Ok(Self::Wgpu),
            "cuda" => Ok(Self::Cuda(0)),
            s => s
                .strip_prefix("cuda:")
                .and_then(|i| i.parse().ok())
                .map(Self::Cuda)
                .ok_or_else(|| format!("unknown device {s:?}: use flex, cuda, cuda:N or wgpu")),
        }
    }
}

impl DeviceChoice {
    /// The burn device (without autodiff).
    pub fn device(self) -> Result<Device, TrainError> {
        match self {
            Self::Flex => Ok(Device::flex()),
            #[cfg(feature = "cuda")]
            Self::Cuda(i) => Ok(Device::cuda(i)),
            #[cfg(not(feature = "cuda"))]
            Self::Cuda(_) => Err(TrainError::Device(
                "cuda is not built in: rebuild with `cargo build --release --features cuda`".into(),
            )),
            #[cfg(feature = "wgpu-train")]
            Self::Wgpu => Ok(Device::wgpu(Default::default())),
            #[cfg(not(feature = "wgpu-train"))]
            Self::Wgpu => Err(TrainError::Device(
                "wgpu is not built in: rebuild with `cargo build --release --features wgpu-train`".into(),
            )),
        }
    }
}

/// A training run.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(rename = "Train", deny_unknown_fields)]
pub struct TrainConfig {
    /// Name of the run (figure titles).
    pub name: String,
    /// The data set folder (relative paths are from the working directory).
    pub data: PathBuf,
    /// The run folder: checkpoints, losses, figures.
    pub out: PathBuf,
    /// Seed of the weights, batches and augmentation.
    #[serde(default)]
    pub seed: u64,
    /// The network.
    #[serde(default)]
    pub model: ModelSpec,
    /// Where it runs.
    #[serde(default)]
    pub device: DeviceChoice,
    /// Samples per step.
    #[serde(default = "default_batch")]
    pub batch_size: usize,
    /// Adam's learning rate.
    #[serde(default = "default_lr")]
    pub learning_rate: f64,
    /// Weights of `loss_s`, `loss_c`, `loss_r` in the total.
    #[serde(default = "LossWeights::new")]
    pub loss_weights: LossWeights,
    /// Random-contrast augmentation: each sample's RGB is scaled about its
    /// mean by a factor drawn from `(min, max)`; `(1.0, 1.0)` turns it off.
    #[serde(default = "default_contrast")]
    pub contrast: (f64, f64),
    /// Steps to train in all (a resumed run continues to this).
    pub max_steps: u64,
    /// Wall-clock budget of one invocation, minutes (it stops cleanly, with
    /// a checkpoint, and a later invocation resumes).
    #[serde(default)]
    pub max_minutes: Option<f64>,
    /// Validate (and checkpoint) every this many steps.
    #[serde(default = "default_validate_every")]
    pub validate_every: u64,
}

fn default_batch() -> usize {
    16
}
fn default_lr() -> f64 {
    1e-4
}
fn default_contrast() -> (f64, f64) {
    (0.8, 1.2)
}
fn default_validate_every() -> u64 {
    500
}

impl TrainConfig {
    /// Reads and validates a config file; returns it and its text.
    pub fn load(path: impl AsRef<Path>) -> Result<(Self, String), TrainError> {
        let path = path.as_ref();
        let text = crate::scene::read_text(path)?;
        Ok((Self::parse(&text, path)?, text))
    }

    /// Parses and validates config text; `path` is only used in messages.
    pub fn parse(text: &str, path: impl AsRef<Path>) -> Result<Self, TrainError> {
        let path = path.as_ref().to_path_buf();
        let cfg: TrainConfig = crate::scene::parse_ron(text, &path)?;
        let invalid = |field: &str, message: String| {
            TrainError::Config(crate::scene::SceneError::Invalid {
                path: path.clone(),
                field: field.into(),
                message,
            })
        };
        if let Err(crate::model::ModelError::Config { field, message }) = cfg.model.to_config().validate() {
            return Err(invalid(&format!("model.{field}"), message));
        }
        if cfg.batch_size == 0 {
            return Err(invalid("batch_size", "must be at least 1".into()));
        }
        if !(cfg.learning_rate.is_finite() && cfg.learning_rate > 0.0) {
            return Err(invalid(
                "learning_rate",
                format!("{} must be positive and finite", cfg.learning_rate),
            ));
        }
        let (lo, hi) = cfg.contrast;
        if !(lo > 0.0 && lo <= hi && hi.is_finite()) {
            return Err(invalid("contrast", format!("({lo}, {hi}): give (min, max) with 0 < min <= max")));
        }
        if cfg.validate_every == 0 {
            return Err(invalid("validate_every", "must be at least 1".into()));
        }
        if cfg.max_steps == 0 {
            return Err(invalid("max_steps", "must be at least 1".into()));
        }
        if cfg.max_minutes.is_some_and(|m| !(m > 0.0 && m.is_finite())) {
            return Err(invalid("max_minutes", "must be positive (or None)".into()));
        }
        let w = &cfg.loss_weights;
        if [w.s, w.c, w.r].iter().any(|v| !(v.is_finite() && *v >= 0.0)) {
            return Err(invalid("loss_weights", "weights must be finite and non-negative".into()));
        }
        Ok(cfg)
    }
}
