//! The training config (RON `Train(...)`).
//!
//! Its paths (`data`, `out`, `negatives`, `expected_targets`,
//! `init_from`) follow the rule of scene files: a relative path is taken
//! from the folder of the config file, an absolute one as it is.

use super::TrainError;
use crate::learn::model::{ComposeConfig, DepthRange, EmdConfig, LossWeights, NetworkConfig};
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

/// The network a training config asks for. The compositing net's
/// `geometry` (camera and ranges) is left out: it comes from the data set.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub enum NetworkSpec {
    /// The paper's EMD-net, `Paper((height: 64, width: 128, ...))`.
    Paper(ModelSpec),
    /// The compositing U-Net, `Compose((channels: [24, 48, 64, 96], ...))`.
    Compose(ComposeConfig),
}

impl Default for NetworkSpec {
    fn default() -> Self {
        Self::Compose(ComposeConfig::default())
    }
}

/// The learning rate's course over a run.
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize, Deserialize)]
pub enum LrSchedule {
    /// `learning_rate` at every step.
    #[default]
    Constant,
    /// A linear warm-up over `warmup_steps`, then a cosine from
    /// `learning_rate` down to `final_fraction` of it at `max_steps`.
    Cosine {
        /// Steps of linear warm-up from 0.
        warmup_steps: u64,
        /// The last step's rate as a fraction of `learning_rate`.
        final_fraction: f64,
    },
}

impl LrSchedule {
    /// The rate of step `step` (0-based) of a run of `max_steps` at base `lr`.
    pub fn rate(&self, lr: f64, step: u64, max_steps: u64) -> f64 {
        match *self {
            Self::Constant => lr,
            Self::Cosine { warmup_steps, final_fraction } => {
                if step < warmup_steps {
                    return lr * (step + 1) as f64 / warmup_steps as f64;
                }
                let span = max_steps.saturating_sub(warmup_steps).max(1) as f64;
                let t = ((step - warmup_steps) as f64 / span).min(1.0);
                let cos = 0.5 * (1.0 + (std::f64::consts::PI * t).cos());
                lr * (final_fraction + (1.0 - final_fraction) * cos)
            }
        }
    }
}

/// Where the network runs. `Flex` (burn's pure-Rust CPU backend) is always
/// built; `Cuda` needs the `cuda` cargo feature, `Wgpu` the `wgpu-train` one,
/// `LibTorch` the `tch` one.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
pub enum DeviceChoice {
    /// CPU, pure Rust.
    #[default]
    Flex,
    /// An NVIDIA GPU, by index.
    Cuda(usize),
    /// Any GPU through wgpu.
    Wgpu,
    /// LibTorch on the CPU (PyTorch's kernels, through burn-tch).
    LibTorch,
}

impl std::str::FromStr for DeviceChoice {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, String> {
        match s {
            "flex" | "cpu" => Ok(Self::Flex),
            "wgpu" => Ok(Self::Wgpu),
            "tch" | "libtorch" => Ok(Self::LibTorch),
            "cuda" => Ok(Self::Cuda(0)),
            s => s
                .strip_prefix("cuda:")
                .and_then(|i| i.parse().ok())
                .map(Self::Cuda)
                .ok_or_else(|| format!("unknown device {s:?}: use flex, tch, cuda, cuda:N or wgpu")),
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
            // burn 0.22 marks its LibTorch backend deprecated; it is still
            // the fastest CPU backend here (docs/training.md, "Backends").
            #[cfg(feature = "tch")]
            #[allow(deprecated)]
            Self::LibTorch => Ok(Device::libtorch()),
            #[cfg(not(feature = "tch"))]
            Self::LibTorch => Err(TrainError::Device(
                "LibTorch is not built in: `pip install torch==2.9.0`, then rebuild with \
                 `LIBTORCH_USE_PYTORCH=1 cargo build --release --features tch`"
                    .into(),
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
    /// The data set folder (a relative path is from the config file's
    /// folder).
    pub data: PathBuf,
    /// The run folder: checkpoints, losses, figures (a relative path is
    /// from the config file's folder).
    pub out: PathBuf,
    /// Seed of the weights, batches and augmentation.
    #[serde(default)]
    pub seed: u64,
    /// The paper network's sizes, the form before network families: a
    /// config that gives `model` trains the paper network. Give `model` or
    /// `network`, not both.
    #[serde(default, deserialize_with = "present")]
    pub model: Option<ModelSpec>,
    /// The network: `Compose((...))` (the default) or `Paper((...))`.
    #[serde(default, deserialize_with = "present")]
    pub network: Option<NetworkSpec>,
    /// Where it runs.
    #[serde(default)]
    pub device: DeviceChoice,
    /// Samples per step.
    #[serde(default = "default_batch")]
    pub batch_size: usize,
    /// Adam's learning rate.
    #[serde(default = "default_lr")]
    pub learning_rate: f64,
    /// How the learning rate changes over the steps (a function of the step
    /// alone, so a resumed run follows the same curve).
    #[serde(default)]
    pub lr_schedule: LrSchedule,
    /// Weights of `loss_s`, `loss_c`, `loss_r` in the total.
    #[serde(default = "LossWeights::new")]
    pub loss_weights: LossWeights,
    /// Random-contrast augmentation: each sample's RGB is scaled about its
    /// mean by a factor drawn from `(min, max)`; `(1.0, 1.0)` turns it off.
    #[serde(default = "default_contrast")]
    pub contrast: (f64, f64),
    /// Mirror augmentation: each training sample is mirrored left to right
    /// with probability 1/2 (drawn from the seed and the step): its states
    /// and negatives column by column, and its cut by
    /// [`crate::core::manipulation::Manipulation::mirrored`]. The mirrored sample
    /// is the mirrored kitchen's cut, so it needs a camera on the board's
    /// centre line and ranges of `x`, `roll`, `yaw` and `b` symmetric about
    /// 0 (checked against the data set when training starts). The light
    /// is not mirrored: mirrored samples are lit from the other side.
    #[serde(default)]
    pub mirror: bool,
    /// Steps to train in all (a resumed run continues to this).
    pub max_steps: u64,
    /// Wall-clock budget of one invocation, minutes (it stops cleanly, with
    /// a checkpoint, and a later invocation resumes).
    #[serde(default)]
    pub max_minutes: Option<f64>,
    /// Validate on only the first this many samples of the validation
    /// split (`None`: all of it); the same samples every time.
    #[serde(default, deserialize_with = "present")]
    pub validation_samples: Option<usize>,
    /// Validate (and checkpoint) every this many steps.
    #[serde(default = "default_validate_every")]
    pub validate_every: u64,
    /// A folder of simulated negatives made by `mandoline negatives` for
    /// the first samples of the training split (a relative path is from
    /// the config file's folder): training then uses only those samples, and
    /// `loss_weights.margin_negatives` weighs the margin loss against them.
    #[serde(default, deserialize_with = "present")]
    pub negatives: Option<PathBuf>,
    /// Expected-outcome targets: a folder made by `mandoline negatives`
    /// with small shifts (e.g. `--shifts-cm 0.05,0.1`: the cut moved by
    /// ±0.5 and ±1 mm) covering every sample trained on. Each training
    /// sample's target becomes the mean of its post-state and those
    /// outcomes that could be made: the settle after a cut is chaotic
    /// (cuts 0.5 mm apart settle differently), and the mean is the outcome
    /// to expect of the cut, which the prediction is judged by. Validation
    /// keeps the stored post-states.
    #[serde(default, deserialize_with = "present")]
    pub expected_targets: Option<PathBuf>,
    /// A fresh run starts from the weights of this model (a run folder or
    /// a checkpoint folder, as `--model` takes) instead of seeded ones,
    /// with a fresh optimiser: fine-tuning. It must hold the network this
    /// config asks for. A run that resumes from its own `last/` ignores it.
    /// A relative path is from the config file's folder.
    #[serde(default, deserialize_with = "present")]
    pub init_from: Option<PathBuf>,
    /// The file it was read from (named by errors about its fields; `None`
    /// for a config made in code). Not a field of the file.
    #[serde(skip)]
    pub file: Option<PathBuf>,
}

/// An optional field written without `Some(...)`.
fn present<'de, D: serde::Deserializer<'de>, T: Deserialize<'de>>(d: D) -> Result<Option<T>, D::Error> {
    T::deserialize(d).map(Some)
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
        let text = crate::core::scene::read_text(path)?;
        Ok((Self::parse(&text, path)?, text))
    }

    /// Parses and validates the text of config file `path`: its relative
    /// paths are taken from `path`'s folder ([`TrainConfig::resolve_paths`])
    /// and `path` is named in messages.
    pub fn parse(text: &str, path: impl AsRef<Path>) -> Result<Self, TrainError> {
        let path = path.as_ref().to_path_buf();
        let mut cfg: TrainConfig = crate::core::scene::parse_ron(text, &path)?;
        cfg.resolve_paths(path.parent().unwrap_or(Path::new("")));
        cfg.file = Some(path.clone());
        let invalid = |field: &str, message: String| {
            TrainError::Config(crate::core::scene::SceneError::Invalid {
                path: path.clone(),
                field: field.into(),
                message,
            })
        };
        if cfg.model.is_some() && cfg.network.is_some() {
            return Err(invalid(
                "model",
                "both `model` and `network` are given: keep `network` (`model` is the paper network's old form)"
                    .into(),
            ));
        }
        if let Some(NetworkSpec::Compose(c)) = &cfg.network
            && c.geometry.is_some()
        {
            return Err(invalid(
                "network.geometry",
                "is taken from the data set's manifest: leave it out".into(),
            ));
        }
        let prefix = if cfg.model.is_some() { "model" } else { "network" };
        let check = match cfg.network_spec() {
            NetworkSpec::Paper(m) => m.to_config().validate(),
            NetworkSpec::Compose(c) => {
                c.clone().with_geometry(crate::learn::model::PlaneGeometry::default()).validate()
            }
        };
        if let Err(crate::learn::model::ModelError::Config { field, message }) = check {
            return Err(invalid(&format!("{prefix}.{field}"), message));
        }
        cfg.check_training(invalid)?;
        Ok(cfg)
    }

    /// The training fields' ranges (batch, learning rate and schedule,
    /// contrast, validation, stopping, loss weights); `invalid` makes the
    /// error naming a field.
    fn check_training(&self, invalid: impl Fn(&str, String) -> TrainError) -> Result<(), TrainError> {
        if self.batch_size == 0 {
            return Err(invalid("batch_size", "must be at least 1".into()));
        }
        if !(self.learning_rate.is_finite() && self.learning_rate > 0.0) {
            return Err(invalid(
                "learning_rate",
                format!("{} must be positive and finite", self.learning_rate),
            ));
        }
        let (lo, hi) = self.contrast;
        if !(lo > 0.0 && lo <= hi && hi.is_finite()) {
            return Err(invalid("contrast", format!("({lo}, {hi}): give (min, max) with 0 < min <= max")));
        }
        if self.validation_samples == Some(0) {
            return Err(invalid(
                "validation_samples",
                "must be at least 1 (or None: the whole split)".into(),
            ));
        }
        if self.validate_every == 0 {
            return Err(invalid("validate_every", "must be at least 1".into()));
        }
        if self.max_steps == 0 {
            return Err(invalid("max_steps", "must be at least 1".into()));
        }
        if self.max_minutes.is_some_and(|m| !(m > 0.0 && m.is_finite())) {
            return Err(invalid("max_minutes", "must be positive (or None)".into()));
        }
        if let LrSchedule::Cosine { warmup_steps, final_fraction } = self.lr_schedule
            && (!(0.0..=1.0).contains(&final_fraction) || warmup_steps >= self.max_steps)
        {
            return Err(invalid(
                "lr_schedule",
                format!(
                    "Cosine(warmup_steps: {warmup_steps}, final_fraction: {final_fraction}): give final_fraction in [0, 1] and warmup_steps below max_steps"
                ),
            ));
        }
        if let Err(e) = self.loss_weights.validate() {
            return Err(invalid("loss_weights", e.to_string()));
        }
        if self.loss_weights.margin_negatives > 0.0 && self.negatives.is_none() {
            return Err(invalid(
                "loss_weights.margin_negatives",
                "needs simulated negatives: make them with `mandoline negatives --data <data> --split train --limit N` and give their folder as `negatives`".into(),
            ));
        }
        Ok(())
    }

    /// Takes each relative path from `dir` (the config file's folder), as
    /// scene files do; absolute paths stay as they are.
    pub fn resolve_paths(&mut self, dir: &Path) {
        let at = |p: &mut PathBuf| {
            if p.is_relative() {
                *p = dir.join(&*p);
            }
        };
        at(&mut self.data);
        at(&mut self.out);
        for p in [&mut self.negatives, &mut self.expected_targets, &mut self.init_from].into_iter().flatten()
        {
            at(p);
        }
    }

    /// The paths training reads, each with its field: `data`, and where
    /// given `negatives`, `expected_targets` and `init_from`.
    pub fn input_paths(&self) -> Vec<(&'static str, &Path)> {
        let mut v = vec![("data", self.data.as_path())];
        for (field, p) in [
            ("negatives", &self.negatives),
            ("expected_targets", &self.expected_targets),
            ("init_from", &self.init_from),
        ] {
            if let Some(p) = p {
                v.push((field, p.as_path()));
            }
        }
        v
    }

    /// Refuses a config whose input paths ([`TrainConfig::input_paths`])
    /// do not exist, naming the config file, the field and the path as
    /// resolved.
    pub fn check_paths(&self) -> Result<(), TrainError> {
        for (field, p) in self.input_paths() {
            if !p.exists() {
                return Err(TrainError::Config(crate::core::scene::SceneError::Invalid {
                    path: self.file.clone().unwrap_or_else(|| PathBuf::from("<training config>")),
                    field: field.into(),
                    message: format!(
                        "{} does not exist (a relative path in a training config is taken from the config file's folder)",
                        p.display()
                    ),
                }));
            }
        }
        Ok(())
    }

    /// The network this config asks for (`model` means the paper network).
    pub fn network_spec(&self) -> NetworkSpec {
        match (&self.model, &self.network) {
            (Some(m), _) => NetworkSpec::Paper(m.clone()),
            (None, Some(n)) => n.clone(),
            (None, None) => NetworkSpec::default(),
        }
    }

    /// The network config for data set `data`: the compositing net takes
    /// the camera and ranges from the data set's manifest.
    pub fn network_config(
        &self,
        data: &crate::engine::dataset::Dataset,
    ) -> Result<NetworkConfig, TrainError> {
        Ok(match self.network_spec() {
            NetworkSpec::Paper(m) => NetworkConfig::Paper(m.to_config()),
            NetworkSpec::Compose(c) => {
                let geometry = super::geometry_of(data, c.height, c.width)?;
                NetworkConfig::Compose(c.with_geometry(geometry))
            }
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_cosine_schedule_warms_up_then_falls_to_its_final_fraction() {
        let s = LrSchedule::Cosine { warmup_steps: 10, final_fraction: 0.1 };
        let lr = 1e-3;
        assert!((s.rate(lr, 0, 110) - 1e-4).abs() < 1e-12, "first warm-up step");
        assert!((s.rate(lr, 9, 110) - lr).abs() < 1e-12, "end of warm-up");
        assert!((s.rate(lr, 10, 110) - lr).abs() < 1e-12, "start of the cosine");
        assert!((s.rate(lr, 60, 110) - 0.55e-3).abs() < 1e-9, "half-way");
        assert!((s.rate(lr, 110, 110) - 1e-4).abs() < 1e-12, "the end");
        assert!((s.rate(lr, 500, 110) - 1e-4).abs() < 1e-12, "past the end it stays");
        let rates: Vec<f64> = (10..=110).map(|k| s.rate(lr, k, 110)).collect();
        assert!(rates.windows(2).all(|w| w[1] <= w[0]), "the cosine never rises");
        assert_eq!(LrSchedule::Constant.rate(lr, 77, 110), lr);
    }

    #[test]
    fn device_names_parse_and_a_backend_not_built_in_says_how_to_build_it() {
        let parse = |s: &str| s.parse::<DeviceChoice>();
        assert_eq!(parse("flex"), Ok(DeviceChoice::Flex));
        assert_eq!(parse("cpu"), Ok(DeviceChoice::Flex));
        assert_eq!(parse("tch"), Ok(DeviceChoice::LibTorch));
        assert_eq!(parse("libtorch"), Ok(DeviceChoice::LibTorch));
        assert_eq!(parse("cuda:3"), Ok(DeviceChoice::Cuda(3)));
        let e = parse("torch").unwrap_err();
        assert!(e.contains("\"torch\"") && e.contains("tch"), "{e}");
        #[cfg(not(feature = "tch"))]
        {
            let e = DeviceChoice::LibTorch.device().unwrap_err().to_string();
            assert!(e.contains("--features tch") && e.contains("torch==2.9.0"), "{e}");
        }
    }
}
