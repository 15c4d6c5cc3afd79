//! Randomised, sharded, resumable data sets of cuts: each sample is the
//! RGB-D state before a cut, the cut, and the state after it.
//!
//! Every sample id has its own random stream (seed, id, draw), so a sample
//! is the same whichever job, thread or machine makes it: the same config
//! and seed give byte-identical shards whatever `--jobs` is, and shard jobs
//! `I/N` run anywhere merge into the data set one run would make. Shard
//! files are written atomically with a checksum beside them; a killed run
//! resumes at the first incomplete shard.

mod config;
mod generate;
mod plugin;
mod shard;

pub use config::{ColourRange, ConfigError, GenerateConfig, IngredientRanges, Kind};
pub use generate::{
    Counterfactual, DatasetError, GenerateOptions, GenerateReport, Progress, SampleOutcome, ShardSelection,
    generate, make_sample, preview_image, resimulate,
};
pub use plugin::{DatasetPlugin, GenerateFinished, RequestGenerate};
pub use shard::{
    FORMAT, Manifest, Sample, SampleMeta, ShardError, ShardInfo, ShardReader, Split, encode_shard,
    sha256_hex, shard_name, splitmix,
};

use std::path::{Path, PathBuf};

/// A data set on disk, read shard by shard.
pub struct Dataset {
    dir: PathBuf,
    /// Its manifest.
    pub manifest: Manifest,
}

impl Dataset {
    /// Opens `dir` (its `manifest.json`).
    pub fn open(dir: impl AsRef<Path>) -> Result<Self, DatasetError> {
        let dir = dir.as_ref().to_path_buf();
        let path = dir.join("manifest.json");
        let text = std::fs::read_to_string(&path)
            .map_err(|source| DatasetError::Io { path: path.clone(), source })?;
        let manifest: Manifest = serde_json::from_str(&text).map_err(|e| DatasetError::Invalid {
            path: path.clone(),
            message: format!("not a mandoline manifest: {e}"),
        })?;
        if manifest.format != FORMAT {
            return Err(DatasetError::Invalid {
                path,
                message: format!("format {:?}, expected {FORMAT:?}", manifest.format),
            });
        }
        Ok(Self { dir, manifest })
    }

    /// Every stored sample of `split` (all splits when `None`), in id order,
    /// streamed one shard at a time. Missing shard files are errors.
    pub fn samples(&self, split: Option<Split>) -> impl Iterator<Item = Result<Sample, DatasetError>> + '_ {
        self.manifest.shards.iter().flat_map(move |(file, _, _)| {
            let reader = ShardReader::open(self.dir.join(file)).map_err(DatasetError::Shard);
            let items: Vec<Result<Sample, DatasetError>> = match reader {
                Err(e) => vec![Err(e)],
                Ok(r) => (0..r.len())
                    .filter(|&k| split.is_none_or(|s| r.metas()[k].split == s))
                    .map(|k| r.sample(k).map_err(DatasetError::Shard))
                    .collect(),
            };
            items
        })
    }

    /// Checks every shard the manifest lists: present, its checksum equal to
    /// its sidecar's, readable, and holding the ids it should. Returns the
    /// problems found, one per bad shard (empty: the data set is sound).
    pub fn verify(&self) -> Vec<(String, String)> {
        let mut bad = Vec::new();
        for (file, first, range) in &self.manifest.shards {
            if let Err(problem) = self.verify_shard(file, *first, *range) {
                bad.push((file.clone(), problem));
            }
        }
        bad
    }

    fn verify_shard(&self, file: &str, first: u64, range: u64) -> Result<(), String> {
        let path = self.dir.join(file);
        let bytes = std::fs::read(&path).map_err(|e| format!("cannot read: {e}"))?;
        let info = read_info(&self.dir, file)?;
        let sha = sha256_hex(&bytes);
        if sha != info.sha256 {
            return Err(format!("checksum {sha} differs from its sidecar's {}; regenerate it", info.sha256));
        }
        let reader = ShardReader::from_bytes(path, bytes).map_err(|e| e.to_string())?;
        if info.first_id != first || info.range != range || reader.len() as u64 != info.stored {
            return Err(format!(
                "holds {} samples of ids {}.., the manifest expects {range} ids from {first}",
                reader.len(),
                info.first_id
            ));
        }
        let missing: std::collections::BTreeSet<u64> = info.missing.iter().map(|(id, _)| *id).collect();
        let expected: Vec<u64> = (first..first + range).filter(|id| !missing.contains(id)).collect();
        let ids: Vec<u64> = reader.metas().iter().map(|m| m.id).collect();
        if ids != expected {
            return Err("its sample ids are not the ids of its range".into());
        }
        Ok(())
    }
}

/// Reads a shard's sidecar.
pub(crate) fn read_info(dir: &Path, file: &str) -> Result<ShardInfo, String> {
    let text =
        std::fs::read_to_string(dir.join(format!("{file}.json"))).map_err(|e| format!("no sidecar: {e}"))?;
    serde_json::from_str(&text).map_err(|e| format!("bad sidecar: {e}"))
}
