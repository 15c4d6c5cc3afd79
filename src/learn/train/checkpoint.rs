//! Checkpoint folders: `model.bpk` (burnpack weights, parameter ids kept so
//! the optimizer state matches them), `optim.bpk` (Adam's state; `last/`
//! only), `model.json` (the network config, [`NetworkConfig`]; a bare paper
//! config in checkpoints from before the network family, which still load)
//! and `checkpoint.json` (step, seed, validation losses, the training
//! config).
//!
//! A checkpoint is written into `<dir>.new`, then swapped in, so a run
//! killed mid-save keeps its previous checkpoint.

use super::{LossValues, TrainConfig, TrainError, io_err};
use crate::core::exit::ExitKind;
use crate::learn::model::{Network, NetworkConfig, NetworkFileError};
use burn::optim::{AdamConfig, ModuleOptimizer, OptimizerRecord};
use burn::prelude::Device;
use serde::{Deserialize, Serialize};
use std::path::{Path, PathBuf};

/// What `checkpoint.json` records.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct CheckpointInfo {
    /// Training steps taken.
    pub step: u64,
    /// The run's seed.
    pub seed: u64,
    /// Step of the best validation so far.
    pub best_step: Option<u64>,
    /// Its losses.
    pub best_validation: Option<LossValues>,
    /// The data set it was trained on.
    pub data: PathBuf,
    /// The training config, as written.
    pub train_config: String,
}

impl CheckpointInfo {
    /// The record of a run at `step`.
    pub fn new(cfg: &TrainConfig, text: &str, step: u64, best: Option<(u64, LossValues)>) -> Self {
        Self {
            step,
            seed: cfg.seed,
            best_step: best.map(|b| b.0),
            best_validation: best.map(|b| b.1),
            data: cfg.data.clone(),
            train_config: text.to_string(),
        }
    }
}

/// A checkpoint folder.
#[derive(Clone, Debug)]
pub struct Checkpoint {
    /// The folder.
    pub dir: PathBuf,
}

fn bad(path: &Path, message: impl Into<String>) -> TrainError {
    TrainError::Checkpoint { path: path.to_path_buf(), message: message.into() }
}

/// A checkpoint's file that could not be written or read.
fn file_err(path: &Path) -> impl FnOnce(CheckpointFileError) -> TrainError + '_ {
    move |cause| TrainError::CheckpointFile { path: path.to_path_buf(), cause }
}

/// Why a checkpoint's file could not be written or read.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum CheckpointFileError {
    /// The weights could not be written.
    #[error("cannot write weights: {0}")]
    WriteWeights(NetworkFileError),
    /// The optimizer's state could not be written.
    #[error("cannot write optimizer state: {0}")]
    WriteOptimizer(burn::store::RecordError),
    /// `checkpoint.json` could not be encoded.
    #[error("{0}")]
    Encode(serde_json::Error),
    /// `checkpoint.json` does not read.
    #[error("unreadable: {0}")]
    Unreadable(serde_json::Error),
    /// `model.json` does not read.
    #[error("unreadable network config: {0}")]
    Config(NetworkFileError),
    /// The weights do not load.
    #[error("cannot load weights: {0}")]
    LoadWeights(NetworkFileError),
    /// The optimizer's state does not load.
    #[error("cannot load optimizer state: {0}")]
    LoadOptimizer(burn::store::RecordError),
}

impl CheckpointFileError {
    /// The exit code of a command that this error stops ([`ExitKind`]).
    pub fn exit_kind(&self) -> ExitKind {
        match self {
            // As every checkpoint that does not fit: bad input.
            Self::WriteWeights(_)
            | Self::WriteOptimizer(_)
            | Self::Encode(_)
            | Self::Unreadable(_)
            | Self::Config(_)
            | Self::LoadWeights(_)
            | Self::LoadOptimizer(_) => ExitKind::BadInput,
        }
    }
}

impl Checkpoint {
    /// Writes `model` (and `optim`) into `dir`, replacing what was there
    /// only once everything is written.
    pub fn save(
        dir: &Path,
        model: &Network,
        optim: Option<&ModuleOptimizer>,
        config: &NetworkConfig,
        info: &CheckpointInfo,
    ) -> Result<(), TrainError> {
        let name = dir.file_name().map(|n| n.to_string_lossy().to_string()).unwrap_or_else(|| "ckpt".into());
        let new = dir.with_file_name(format!("{name}.new"));
        let old = dir.with_file_name(format!("{name}.old"));
        let _ = std::fs::remove_dir_all(&new);
        std::fs::create_dir_all(&new).map_err(io_err(&new))?;
        model
            .save_weights(&new.join("model.bpk"))
            .map_err(|e| file_err(&new)(CheckpointFileError::WriteWeights(e)))?;
        if let Some(o) = optim {
            o.save(new.join("optim.bpk"))
                .map_err(|e| file_err(&new)(CheckpointFileError::WriteOptimizer(e)))?;
        }
        config.save(&new.join("model.json")).map_err(io_err(&new.join("model.json")))?;
        let json =
            serde_json::to_string_pretty(info).map_err(|e| file_err(&new)(CheckpointFileError::Encode(e)))?;
        std::fs::write(new.join("checkpoint.json"), json).map_err(io_err(&new.join("checkpoint.json")))?;
        let _ = std::fs::remove_dir_all(&old);
        if dir.exists() {
            std::fs::rename(dir, &old).map_err(io_err(dir))?;
        }
        std::fs::rename(&new, dir).map_err(io_err(dir))?;
        let _ = std::fs::remove_dir_all(&old);
        Ok(())
    }

    /// The run's last checkpoint (`last/`, or `last.old/` if a save was
    /// cut short), if it has one.
    pub fn find_last(run: &Path) -> Result<Option<Checkpoint>, TrainError> {
        for name in ["last", "last.old"] {
            let dir = run.join(name);
            if dir.join("checkpoint.json").exists() {
                return Ok(Some(Checkpoint { dir }));
            }
        }
        Ok(None)
    }

    /// Its `checkpoint.json`.
    pub fn info(&self) -> Result<CheckpointInfo, TrainError> {
        let p = self.dir.join("checkpoint.json");
        let text = std::fs::read_to_string(&p).map_err(io_err(&p))?;
        serde_json::from_str(&text).map_err(|e| file_err(&p)(CheckpointFileError::Unreadable(e)))
    }

    /// Its `model.json`.
    pub fn config(&self) -> Result<NetworkConfig, TrainError> {
        let p = self.dir.join("model.json");
        NetworkConfig::load(&p).map_err(|e| file_err(&p)(CheckpointFileError::Config(e)))
    }

    /// Its network, built from `model.json` and loaded on `device`.
    pub fn load_model(&self, device: &Device) -> Result<(Network, NetworkConfig), TrainError> {
        let config = self.config()?;
        // Drawn under the init lock (and then overwritten), so a load never
        // takes random numbers from a network being initialised elsewhere.
        let model = config.init_seeded(device, 0)?;
        let p = self.dir.join("model.bpk");
        let model = model.load_weights(&p).map_err(|e| file_err(&p)(CheckpointFileError::LoadWeights(e)))?;
        Ok((model, config))
    }

    /// Network, optimizer and record to resume training; `expected` must be
    /// the network it was trained as.
    pub fn load_for_training(
        &self,
        expected: &NetworkConfig,
        device: &Device,
    ) -> Result<(Network, ModuleOptimizer, CheckpointInfo), TrainError> {
        let config = self.config()?;
        if &config != expected {
            return Err(bad(
                &self.dir,
                "holds a different network than the config asks for: train into another `out` folder, or pass --fresh to start over",
            ));
        }
        let (model, _) = self.load_model(device)?;
        let p = self.dir.join("optim.bpk");
        let record =
            OptimizerRecord::load(&p).map_err(|e| file_err(&p)(CheckpointFileError::LoadOptimizer(e)))?;
        let optim = AdamConfig::new().init().load_record(record);
        Ok((model, optim, self.info()?))
    }
}

/// Loads a network for inference from a run folder (its `best/`, else its
/// `last/`) or from a checkpoint folder itself.
pub fn load_model(
    dir: &Path,
    device: &Device,
) -> Result<(Network, NetworkConfig, CheckpointInfo), TrainError> {
    let candidates = [dir.join("best"), dir.join("last"), dir.to_path_buf()];
    let ck = candidates
        .iter()
        .find(|d| d.join("model.bpk").exists())
        .map(|d| Checkpoint { dir: d.clone() })
        .ok_or_else(|| {
            bad(
                dir,
                "no model.bpk here or in best/ or last/: point --model at a run folder of `mandoline train`",
            )
        })?;
    let (model, config) = ck.load_model(device)?;
    Ok((model, config, ck.info()?))
}
