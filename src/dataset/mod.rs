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

pub use config::{
    ColourRange, ConfigError, GenerateConfig, IngredientRanges, Kind, MAX_EARLIER_CUTS, MAX_SAMPLES,
    MAX_SHARDS,
};
pub use generate::{
    Counterfactual, DatasetError, DrawError, GenerateOptions, GenerateReport, Progress, SampleOutcome,
    ShardSelection, generate, goal_cuts, make_sample, preview_image, replay_checker, replay_sequence,
    resimulate,
};
pub use plugin::{DatasetPlugin, GenerateFinished, RequestGenerate};
pub use shard::{
    FORMAT, Manifest, Sample, SampleMeta, ShardError, ShardInfo, ShardReader, Split, draw_seed, encode_shard,
    plan_shards, sha256_hex, shard_name, splitmix,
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
            .map_err(|source| DatasetError::NoDataset { path: path.clone(), source })?;
        let manifest: Manifest = serde_json::from_str(&text).map_err(|e| DatasetError::BadManifest {
            path: path.clone(),
            message: format!("not a mandoline manifest: {e}"),
        })?;
        if manifest.format != FORMAT {
            return Err(DatasetError::BadManifest {
                path,
                message: format!("format {:?}, expected {FORMAT:?}", manifest.format),
            });
        }
        Ok(Self { dir, manifest })
    }

    /// Every stored sample of `split` (all splits when `None`), in id order,
    /// The data set's folder.
    pub fn dir(&self) -> &Path {
        &self.dir
    }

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

    /// Checks the data set and trusts nothing in it: the manifest against
    /// itself (its config's hash, the config's seed, size, resolution and
    /// shard plan against the manifest's own fields), the shard files on
    /// disk against the manifest's list, and every listed shard (present,
    /// its checksum equal to its sidecar's, readable, its frames at the
    /// manifest's resolution, holding the ids it should, each drawn with the
    /// seed the manifest's seed gives). Returns the problems found, each
    /// with the file it is about (empty: the data set is sound).
    pub fn verify(&self) -> Vec<(String, String)> {
        let mut bad: Vec<(String, String)> =
            self.verify_manifest().into_iter().map(|p| ("manifest.json".to_string(), p)).collect();
        for (file, first, range) in &self.manifest.shards {
            if let Err(problem) = self.verify_shard(file, *first, *range) {
                bad.push((file.clone(), problem));
            }
        }
        let listed: std::collections::BTreeSet<&str> =
            self.manifest.shards.iter().map(|(f, _, _)| f.as_str()).collect();
        if let Ok(entries) = std::fs::read_dir(&self.dir) {
            let mut extra: Vec<String> = entries
                .flatten()
                .map(|e| e.file_name().to_string_lossy().into_owned())
                .filter(|n| {
                    n.starts_with("shard-") && n.ends_with(".safetensors") && !listed.contains(n.as_str())
                })
                .collect();
            extra.sort();
            for f in extra {
                bad.push((f, "is on disk but not in the manifest's shard list".into()));
            }
        }
        bad
    }

    /// The manifest's own consistency; one message per problem.
    fn verify_manifest(&self) -> Vec<String> {
        let m = &self.manifest;
        let mut bad = Vec::new();
        let sha = sha256_hex(m.config.as_bytes());
        if sha != m.config_sha256 {
            bad.push(format!(
                "config_sha256 {:?} is not the SHA-256 of its config ({sha}): the manifest was edited",
                m.config_sha256
            ));
        }
        let cfg = match GenerateConfig::parse(&m.config, "manifest.json config") {
            Ok(c) => c,
            Err(e) => {
                bad.push(format!("its config does not parse: {e}"));
                return bad;
            }
        };
        // `generate --samples N --seed S` records its overrides as comments.
        let overridden = |flag: &str| {
            m.config.lines().rev().find_map(|l| l.trim().strip_prefix(flag)?.trim().parse::<u64>().ok())
        };
        let seed = overridden("// --seed").unwrap_or(cfg.seed);
        let samples = overridden("// --samples").unwrap_or(cfg.samples);
        let r = cfg.camera.resolution;
        let pairs: [(&str, String, String); 6] = [
            ("name", m.name.clone(), cfg.name.clone()),
            ("seed", m.seed.to_string(), seed.to_string()),
            ("samples", m.samples.to_string(), samples.to_string()),
            ("shard_size", m.shard_size.to_string(), cfg.shard_size.to_string()),
            ("height", m.height.to_string(), r.height.to_string()),
            ("width", m.width.to_string(), r.width.to_string()),
        ];
        for (field, have, want) in pairs {
            if have != want {
                bad.push(format!("{field} is {have}, but its config gives {want}"));
            }
        }
        if (m.fov_x - cfg.camera.fov.horizontal()).abs() > 1e-12 {
            bad.push(format!("fov_x is {}, but its config gives {}", m.fov_x, cfg.camera.fov.horizontal()));
        }
        if samples <= config::MAX_SAMPLES && cfg.shard_size > 0 {
            let plan = plan_shards(samples, cfg.shard_size);
            if plan.len() != m.shards.len() {
                bad.push(format!(
                    "it lists {} shard(s), but {samples} samples in shards of {} make {}",
                    m.shards.len(),
                    cfg.shard_size,
                    plan.len()
                ));
            }
            for (listed, planned) in m.shards.iter().zip(&plan) {
                if listed != planned {
                    bad.push(format!("it lists shard {listed:?} where {planned:?} belongs"));
                    break;
                }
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
        if info.first_id != first {
            return Err(format!("its sidecar's first id is {}, the manifest's {first}", info.first_id));
        }
        if info.range != range {
            return Err(format!("its sidecar's range is {} ids, the manifest's {range}", info.range));
        }
        if reader.len() as u64 != info.stored {
            return Err(format!(
                "it holds {} samples, its sidecar says {} are stored",
                reader.len(),
                info.stored
            ));
        }
        let (h, w) = reader.resolution();
        let (mh, mw) = (self.manifest.height as usize, self.manifest.width as usize);
        if (h, w) != (mh, mw) {
            return Err(format!("its frames are {h}x{w} (H x W), the manifest says {mh}x{mw}"));
        }
        let missing: std::collections::BTreeSet<u64> = info.missing.iter().map(|(id, _)| *id).collect();
        let expected: Vec<u64> = (first..first + range).filter(|id| !missing.contains(id)).collect();
        let ids: Vec<u64> = reader.metas().iter().map(|m| m.id).collect();
        if ids != expected {
            return Err("its sample ids are not the ids of its range".into());
        }
        for meta in reader.metas() {
            let seed = draw_seed(self.manifest.seed, meta.id, meta.attempt);
            if meta.seed != seed {
                return Err(format!(
                    "sample {} was drawn with seed {}, but the manifest's seed {} gives {seed}: the seed was changed, or the shard is from another data set",
                    meta.id, meta.seed, self.manifest.seed
                ));
            }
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
