//! The network family a training config chooses: the paper's EMD-net
//! (`Paper`, kept exactly, so its old checkpoints load) or the compositing
//! U-Net (`Compose`, the default). Training, evaluation and planning go
//! through [`Network`] and never need to know which one they hold.

use super::compose::{self, ComposeConfig, ComposeNet};
use super::{
    DepthRange, Emd, EmdConfig, LossWeights, Losses, ModelError, NetworkFileError, margin_loss,
    negatives_margin_loss, prediction_loss,
};
use burn::module::Module;
use burn::prelude::*;
use serde::{Deserialize, Serialize};
use std::path::Path;

/// A network's config, as `model.json` stores it.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub enum NetworkConfig {
    /// The paper's EMD-net.
    Paper(EmdConfig),
    /// The compositing U-Net.
    Compose(ComposeConfig),
}

impl NetworkConfig {
    /// `paper` or `compose`.
    pub fn kind(&self) -> &'static str {
        match self {
            Self::Paper(_) => "paper",
            Self::Compose(_) => "compose",
        }
    }

    /// Checks the sizes fit together.
    pub fn validate(&self) -> Result<(), ModelError> {
        match self {
            Self::Paper(c) => c.validate(),
            Self::Compose(c) => c.validate(),
        }
    }

    /// `[height, width]` of the images it takes.
    pub fn image_size(&self) -> [usize; 2] {
        match self {
            Self::Paper(c) => [c.height, c.width],
            Self::Compose(c) => [c.height, c.width],
        }
    }

    /// Its depth normalisation.
    pub fn depth(&self) -> DepthRange {
        match self {
            Self::Paper(c) => c.depth.clone(),
            Self::Compose(c) => c.depth.clone(),
        }
    }

    /// Builds the network on `device`; parameters are drawn when first used.
    pub fn init(&self, device: &Device) -> Result<Network, ModelError> {
        Ok(match self {
            Self::Paper(c) => Network::Paper(c.init(device)?),
            Self::Compose(c) => Network::Compose(c.init(device)?),
        })
    }

    /// Builds the network with weights drawn from `seed` alone (see
    /// [`EmdConfig::init_seeded`]).
    pub fn init_seeded(&self, device: &Device, seed: u64) -> Result<Network, ModelError> {
        super::seeded(device, seed, || self.init(device))
    }

    /// Writes `model.json`.
    pub fn save(&self, path: &Path) -> std::io::Result<()> {
        let text = serde_json::to_string_pretty(self).map_err(std::io::Error::other)?;
        std::fs::write(path, text)
    }

    /// Reads `model.json`: this format, or a bare paper config (the format
    /// before the network family, which old checkpoints hold).
    pub fn load(path: &Path) -> Result<Self, NetworkFileError> {
        let text = std::fs::read_to_string(path).map_err(NetworkFileError::Read)?;
        match serde_json::from_str::<Self>(&text) {
            Ok(c) => Ok(c),
            Err(e) => serde_json::from_str::<EmdConfig>(&text)
                .map(Self::Paper)
                .map_err(|_| NetworkFileError::Format(e)),
        }
    }
}

/// The network, either kind. (A process holds one or two: the size
/// difference of the variants does not matter, and burn's `Module` derive
/// needs the modules inline.)
#[derive(Module, Debug)]
#[allow(clippy::large_enum_variant)]
pub enum Network {
    /// The paper's EMD-net.
    Paper(Emd),
    /// The compositing U-Net.
    Compose(ComposeNet),
}

/// What a prediction needs of s0 that does not depend on `m` (the paper's
/// latent E(s0); the compositing net's s0 and board points): a planner
/// computes it once and re-runs only what `m` changes.
#[derive(Clone, Debug)]
#[allow(clippy::large_enum_variant)]
pub enum Prepared {
    /// E(s0), `[b, latent]`.
    Latent(Tensor<2>),
    /// s0 and its board points.
    Compose(compose::Prepared),
}

impl Prepared {
    /// Each initial state repeated `k` times along the batch (restarts).
    pub fn repeat(&self, k: usize) -> Self {
        match self {
            Self::Latent(c) => Self::Latent(c.clone().repeat_dim(0, k)),
            Self::Compose(p) => Self::Compose(p.repeat(k)),
        }
    }

    /// Cut from the autodiff graph.
    pub fn detach(self) -> Self {
        match self {
            Self::Latent(c) => Self::Latent(c.detach()),
            Self::Compose(p) => Self::Compose(p.detach()),
        }
    }

    /// The kind of network that prepares this: `paper` or `compose`.
    pub fn kind(&self) -> &'static str {
        match self {
            Self::Latent(_) => "paper",
            Self::Compose(_) => "compose",
        }
    }

    /// Rows in the batch.
    pub fn batch(&self) -> usize {
        match self {
            Self::Latent(c) => c.dims()[0],
            Self::Compose(p) => p.s0.dims()[0],
        }
    }
}

impl Network {
    /// `paper` or `compose`.
    pub fn kind(&self) -> &'static str {
        match self {
            Self::Paper(_) => "paper",
            Self::Compose(_) => "compose",
        }
    }

    /// `[height, width]` of the images it takes.
    pub fn image_size(&self) -> [usize; 2] {
        match self {
            Self::Paper(n) => n.image_size(),
            Self::Compose(n) => n.image_size(),
        }
    }

    /// Checks an image batch's shape.
    pub fn check_states(&self, what: &'static str, s: &Tensor<4>) -> Result<(), ModelError> {
        let got = s.dims().to_vec();
        let [h, w] = self.image_size();
        let expected = vec![got[0], super::STATE_CHANNELS, h, w];
        if got != expected {
            return Err(ModelError::Shape { what, expected, got });
        }
        Ok(())
    }

    /// The predicted state after cut `m` (`[b, 8]`, normalised) from `s0`.
    pub fn predict(&self, s0: Tensor<4>, m: Tensor<2>) -> Tensor<4> {
        match self {
            Self::Paper(n) => n.predict(s0, m),
            Self::Compose(n) => n.predict(s0, m),
        }
    }

    /// The prediction and, for the compositing network, its mask alpha
    /// (`[b, 1, h, w]`: 1 where it painted, 0 where it copied s0).
    pub fn predict_with_mask(&self, s0: Tensor<4>, m: Tensor<2>) -> (Tensor<4>, Option<Tensor<4>>) {
        match self {
            Self::Paper(n) => (n.predict(s0, m), None),
            Self::Compose(n) => {
                let (p, a) = n.predict_with_mask(&n.prepare(s0), m);
                (p, Some(a))
            }
        }
    }

    /// The `m`-independent part of a prediction from `s0`.
    pub fn prepare(&self, s0: Tensor<4>) -> Prepared {
        match self {
            Self::Paper(n) => Prepared::Latent(n.encode(s0)),
            Self::Compose(n) => Prepared::Compose(n.prepare(s0)),
        }
    }

    /// The prediction from a prepared initial state. A `Prepared` made by
    /// the other kind of network is refused.
    pub fn predict_prepared(&self, p: &Prepared, m: Tensor<2>) -> Result<Tensor<4>, ModelError> {
        match (self, p) {
            (Self::Paper(n), Prepared::Latent(c)) => Ok(n.predict_from_latent(c.clone(), m)),
            (Self::Compose(n), Prepared::Compose(p)) => Ok(n.predict_prepared(p, m)),
            (Self::Paper(_), Prepared::Compose(_)) | (Self::Compose(_), Prepared::Latent(_)) => {
                Err(ModelError::PreparedMismatch { network: self.kind(), prepared: p.kind() })
            }
        }
    }

    /// The training losses of a batch. The compositing network has no
    /// latent transition or reconstruction: its `loss_c` and `loss_r` are 0.
    pub fn losses(&self, s0: Tensor<4>, s1: Tensor<4>, m: Tensor<2>, w: &LossWeights) -> Losses {
        self.losses_with_negatives(s0, s1, m, &[], w)
    }

    /// [`Network::losses`], with the margin loss against `negatives` (one
    /// `[b, 4, h, w]` tensor and its validity `[b]` per negative slot;
    /// [`negatives_margin_loss`]) added at `w.margin_negatives`.
    pub fn losses_with_negatives(
        &self,
        s0: Tensor<4>,
        s1: Tensor<4>,
        m: Tensor<2>,
        negatives: &[(Tensor<4>, Tensor<1>)],
        w: &LossWeights,
    ) -> Losses {
        let (mut losses, pred) = match self {
            Self::Paper(n) => n.losses_and_prediction(s0, s1.clone(), m, w),
            Self::Compose(n) => {
                let device = s0.device();
                let pred = n.predict(s0.clone(), m);
                let loss_s = (pred.clone() - s1.clone()).square().mean();
                let mut total = prediction_loss(pred.clone(), s0.clone(), s1.clone(), w).mul_scalar(w.s);
                if w.margin > 0.0 {
                    total = total
                        + margin_loss(pred.clone(), s0, s1.clone(), w.margin_width).mul_scalar(w.margin);
                }
                let zero = Tensor::<1>::zeros([1], &device);
                (Losses { loss_s, loss_c: zero.clone(), loss_r: zero, total }, pred)
            }
        };
        if w.margin_negatives > 0.0 && !negatives.is_empty() {
            losses.total = losses.total
                + negatives_margin_loss(pred, s1, negatives, w.margin_width).mul_scalar(w.margin_negatives);
        }
        losses
    }

    /// One planning step's gradient: the prediction loss MSE(pred(m),
    /// goal) of each candidate and its gradient with respect to `m` only
    /// (the weights are frozen). `prepared` holds one row per candidate
    /// ([`Network::prepare`], then [`Prepared::repeat`]). Returns (loss per
    /// candidate, gradient `[k, 8]`).
    pub fn manipulation_gradient(
        &self,
        prepared: &Prepared,
        m: Tensor<2>,
        goal: Tensor<4>,
    ) -> Result<(Vec<f32>, Tensor<2>), ModelError> {
        let frozen = self.clone().no_grad();
        let m = m.inner().autodiff().require_grad();
        let prepared = prepared.clone().detach();
        let k = m.dims()[0];
        let pred = frozen.predict_prepared(&prepared, m.clone())?;
        let per = (pred - goal.detach()).square().reshape([k as i32, -1]).mean_dim(1);
        let losses = per
            .clone()
            .into_data()
            .try_to_vec::<f32>()
            .map_err(|cause| ModelError::Data { what: "planning loss", cause })?;
        let grads = per.sum().backward();
        let g = m.grad(&grads).ok_or(ModelError::Tensor {
            what: "planning gradient",
            message: "no gradient reached the manipulation (is the device an autodiff device?)".into(),
        })?;
        Ok((losses, g))
    }

    /// Writes the weights (burnpack) of the network it holds: a paper
    /// network's file is the same as before the network family existed.
    pub fn save_weights(&self, path: &Path) -> Result<(), NetworkFileError> {
        match self {
            Self::Paper(n) => n.clone().save_file(path).map_err(NetworkFileError::Weights),
            Self::Compose(n) => n.clone().save_file(path).map_err(NetworkFileError::Weights),
        }
    }

    /// Loads weights written by [`Network::save_weights`] into this network.
    pub fn load_weights(self, path: &Path) -> Result<Self, NetworkFileError> {
        Ok(match self {
            Self::Paper(n) => Self::Paper(n.try_load_file(path).map_err(NetworkFileError::Weights)?),
            Self::Compose(n) => Self::Compose(n.try_load_file(path).map_err(NetworkFileError::Weights)?),
        })
    }
}
