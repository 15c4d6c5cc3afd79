//! The run folder:
//!
//! - `active.ron`: the config the run was started with (a folder holds one
//!   run);
//! - `data/`: the data set, in `generate`'s format: `manifest.json` and one
//!   shard per finished round (`shard-RRRRR.safetensors` holding the
//!   samples round `R` chose from its pool, ids `R * pool ..`, with its
//!   sidecar);
//! - `checkpoints/round-RRRRR/`: the last finished round's networks,
//!   `model/` (a checkpoint folder that `--model` takes) and, for an
//!   ensemble, `head-K/`;
//! - `rounds.json` and `rounds.csv`: one record per finished round;
//! - `state.json`: the rounds finished, written last in a round, so a run
//!   killed at any point resumes from the last round it finished.

use super::{ActiveError, RoundRecord};
use crate::core::files::write_atomic;
use crate::engine::dataset::{
    Dataset, FORMAT, GenerateConfig, Sample, ShardInfo, read_info, sha256_hex, shard_name,
};
use crate::learn::train::Pairs;
use serde::{Deserialize, Serialize};
use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

/// What `state.json` records.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct ActiveState {
    /// Rounds finished.
    pub rounds: u64,
    /// Training steps taken (of each network).
    pub steps: u64,
    /// Samples in the data set.
    pub samples: u64,
}

/// A run's folder.
#[derive(Clone, Debug)]
pub struct RunFolder {
    /// The folder.
    pub out: PathBuf,
}

fn json_err(path: &Path) -> impl FnOnce(serde_json::Error) -> ActiveError + '_ {
    move |cause| ActiveError::Json { path: path.to_path_buf(), cause }
}

impl RunFolder {
    /// The data set's folder.
    pub fn data(&self) -> PathBuf {
        self.out.join("data")
    }

    /// The checkpoint folder of round `round` (0-based).
    pub fn round_dir(&self, round: u64) -> PathBuf {
        self.out.join("checkpoints").join(format!("round-{round:05}"))
    }

    /// Network `k`'s checkpoint in round `round`'s folder: `model` for the
    /// model, `head-K` for an ensemble's other heads.
    pub fn network_dir(&self, round: u64, k: usize) -> PathBuf {
        self.round_dir(round).join(if k == 0 { "model".to_string() } else { format!("head-{k}") })
    }

    /// Makes the folder, or checks that it holds this run (its
    /// `active.ron` is `text`), and writes `active.ron`.
    pub fn claim(out: &Path, text: &str) -> Result<Self, ActiveError> {
        let folder = Self { out: out.to_path_buf() };
        crate::lab::generate::make_out_dir(&folder.data())?;
        crate::lab::generate::remove_stale_temporaries(&folder.data());
        let path = out.join("active.ron");
        match std::fs::read_to_string(&path) {
            Ok(old) if old != text => {
                return Err(ActiveError::OtherRun {
                    path,
                    message: "it holds another active-learning run (its active.ron differs from this config)"
                        .into(),
                });
            }
            Ok(_) => {}
            Err(_) => write_atomic(&path, text.as_bytes())?,
        }
        Ok(folder)
    }

    /// The state, `None` for a fresh folder.
    pub fn state(&self) -> Result<Option<ActiveState>, ActiveError> {
        let path = self.out.join("state.json");
        match std::fs::read_to_string(&path) {
            Err(_) => Ok(None),
            Ok(text) => serde_json::from_str(&text).map(Some).map_err(json_err(&path)),
        }
    }

    /// Writes the state (the last write of a round).
    pub fn write_state(&self, state: &ActiveState) -> Result<(), ActiveError> {
        let path = self.out.join("state.json");
        let text = serde_json::to_string_pretty(state).map_err(json_err(&path))? + "\n";
        Ok(write_atomic(&path, text.as_bytes())?)
    }

    /// Removes the checkpoints of every round but `keep`.
    pub fn prune_checkpoints(&self, keep: u64) {
        let keep = self.round_dir(keep);
        if let Ok(entries) = std::fs::read_dir(self.out.join("checkpoints")) {
            for e in entries.flatten() {
                if e.path() != keep && e.file_name().to_string_lossy().starts_with("round-") {
                    let _ = std::fs::remove_dir_all(e.path());
                }
            }
        }
    }

    /// Writes the manifest of a data set of `rounds` finished rounds of
    /// `pool` draws from `cfg` (written as `text`).
    pub fn write_manifest(
        &self,
        cfg: &GenerateConfig,
        text: &str,
        pool: u64,
        rounds: u64,
    ) -> Result<(), ActiveError> {
        let mut cfg = cfg.clone();
        cfg.samples = rounds * pool;
        cfg.shard_size = pool;
        let shards: Vec<(String, u64, u64)> = (0..rounds).map(|r| (shard_name(r), r * pool, pool)).collect();
        // Recorded as `generate` records its overrides, so that `verify`
        // checks the shards against the rounds' layout.
        let text = format!("{text}\n// --samples {}\n// --shard-size {pool}\n", cfg.samples);
        let manifest = crate::lab::generate::manifest_for(&cfg, &text, &shards);
        let path = self.data().join("manifest.json");
        let json = serde_json::to_string_pretty(&manifest).map_err(json_err(&path))? + "\n";
        Ok(write_atomic(&path, json.as_bytes())?)
    }

    /// Writes round `round`'s shard: `samples` (in id order) chosen from the
    /// pool `first..first + pool`, with `left.0` the ids simulated that
    /// failed every draw and `left.1` the rejected draws by reason (the
    /// sidecar's `missing` lists those ids and every id not chosen); the
    /// frames are `size` (rows, columns), drawn by `renderer`.
    pub fn write_shard(
        &self,
        round: u64,
        pool: (u64, u64),
        samples: Vec<Sample>,
        left: (Vec<(u64, String)>, BTreeMap<String, u64>),
        renderer: &str,
        size: (u32, u32),
    ) -> Result<ShardInfo, ActiveError> {
        let (mut missing, rejected) = left;
        // The pool's ids that are not stored and did not fail: not chosen.
        // Listed with the failed ones, so that the shard holds exactly its
        // range less `missing`, as `verify` checks a generated shard.
        let held: std::collections::BTreeSet<u64> =
            samples.iter().map(|s| s.meta.id).chain(missing.iter().map(|(id, _)| *id)).collect();
        missing.extend(
            (pool.0..pool.0 + pool.1)
                .filter(|id| !held.contains(id))
                .map(|id| (id, "not chosen by the round's criterion (active learning)".to_string())),
        );
        missing.sort_by_key(|(id, _)| *id);
        let info = ShardInfo {
            format: FORMAT.into(),
            file: shard_name(round),
            first_id: pool.0,
            range: pool.1,
            stored: samples.len() as u64,
            missing,
            rejected,
            sha256: String::new(),
            renderer: renderer.to_string(),
        };
        Ok(crate::lab::generate::write_shard(&self.data(), samples, info, size.0, size.1)?)
    }

    /// The samples of the first `rounds` rounds' shards as pairs at
    /// `h x w`, each shard checked against its sidecar's checksum.
    pub fn pairs(
        &self,
        rounds: u64,
        h: usize,
        w: usize,
        depth: &crate::learn::model::DepthRange,
    ) -> Result<Pairs, ActiveError> {
        let mut pairs = Pairs { height: h, width: w, ..Default::default() };
        for round in 0..rounds {
            self.push_shard(round, &mut pairs, depth)?;
        }
        Ok(pairs)
    }

    /// Appends round `round`'s samples to `pairs` as its shard holds them
    /// (depth in f16, as every reader of the data set sees it), the shard
    /// checked against its sidecar's checksum.
    pub fn push_shard(
        &self,
        round: u64,
        pairs: &mut Pairs,
        depth: &crate::learn::model::DepthRange,
    ) -> Result<(), ActiveError> {
        let dir = self.data();
        let file = shard_name(round);
        let damaged = |message: String| ActiveError::Damaged { path: dir.join(&file), message };
        let info = read_info(&dir, &file).map_err(|e| damaged(e.to_string()))?;
        let bytes = std::fs::read(dir.join(&file)).map_err(|e| damaged(e.to_string()))?;
        if sha256_hex(&bytes) != info.sha256 {
            return Err(damaged("its checksum differs from its sidecar's".into()));
        }
        let reader = crate::engine::dataset::ShardReader::from_bytes(dir.join(&file), bytes)
            .map_err(crate::engine::dataset::DatasetError::Shard)?;
        for k in 0..reader.len() {
            let sample = reader.sample(k).map_err(crate::engine::dataset::DatasetError::Shard)?;
            pairs.push(&sample, depth)?;
        }
        Ok(())
    }

    /// Opens the data set (its manifest must be written).
    pub fn dataset(&self) -> Result<Dataset, ActiveError> {
        Ok(Dataset::open(self.data())?)
    }

    /// The round records of `rounds.json`, the first `rounds` of them (a
    /// run killed after writing a round's records and before its state
    /// redoes that round).
    pub fn records(&self, rounds: u64) -> Result<Vec<RoundRecord>, ActiveError> {
        let path = self.out.join("rounds.json");
        let mut records: Vec<RoundRecord> = match std::fs::read_to_string(&path) {
            Err(_) => Vec::new(),
            Ok(text) => serde_json::from_str(&text).map_err(json_err(&path))?,
        };
        records.truncate(rounds as usize);
        if (records.len() as u64) < rounds {
            return Err(ActiveError::Damaged {
                path,
                message: format!(
                    "it records {} rounds, state.json says {rounds} are finished",
                    records.len()
                ),
            });
        }
        Ok(records)
    }

    /// Writes `rounds.json` and `rounds.csv`.
    pub fn write_records(&self, records: &[RoundRecord]) -> Result<(), ActiveError> {
        let path = self.out.join("rounds.json");
        let json = serde_json::to_string_pretty(records).map_err(json_err(&path))? + "\n";
        write_atomic(&path, json.as_bytes())?;
        let mut csv = String::from(RoundRecord::CSV_HEADER);
        csv.push('\n');
        for r in records {
            csv.push_str(&r.csv_row());
            csv.push('\n');
        }
        Ok(write_atomic(&self.out.join("rounds.csv"), csv.as_bytes())?)
    }
}
