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
mod shard;

pub use config::{
    ColourRange, ConfigError, GenerateConfig, IngredientRanges, Kind, MAX_EARLIER_CUTS, MAX_SAMPLES,
    MAX_SHARDS,
};
pub use shard::{
    FORMAT, Manifest, Sample, SampleMeta, ShardError, ShardInfo, ShardReader, Split, draw_seed, encode_shard,
    plan_shards, sha256_hex, shard_name, splitmix,
};

use crate::core::exit::ExitKind;
use crate::core::files::FileError;
use crate::engine::render::RenderError;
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
        let manifest: Manifest = serde_json::from_str(&text)
            .map_err(|cause| DatasetError::NotAManifest { path: path.clone(), cause })?;
        if manifest.format != FORMAT {
            return Err(DatasetError::BadManifest {
                path,
                message: format!("format {:?}, expected {FORMAT:?}", manifest.format),
            });
        }
        let data = Self { dir, manifest };
        if let Some(warning) = data.physics_warning() {
            tracing::warn!("{warning}");
        }
        Ok(data)
    }

    /// A warning when the data set was simulated with another physics
    /// version than this build's: its stored outcomes differ from what a
    /// replay (distractors, expected outcomes, planning) now simulates.
    pub fn physics_warning(&self) -> Option<String> {
        let theirs = self.manifest.physics_version.max(1);
        let ours = crate::engine::physics::PHYSICS_VERSION;
        (theirs != ours).then(|| {
            format!(
                "data set {} was simulated with physics version {theirs}, this build simulates version {ours}: its stored outcomes are not what replays of its cuts give now; make it again with `generate` for comparable numbers",
                self.dir.display()
            )
        })
    }

    /// The data set's folder.
    pub fn dir(&self) -> &Path {
        &self.dir
    }

    /// The generation config the data set was made with, as its manifest
    /// records it, with the data set's seed: replaying a sample needs it.
    pub fn generate_config(&self) -> Result<GenerateConfig, ConfigError> {
        let mut cfg = GenerateConfig::parse(&self.manifest.config, self.dir.join("manifest.json"))?;
        cfg.seed = self.manifest.seed;
        Ok(cfg)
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
        // Draws are seeded by their episode's first id; a config that does
        // not parse is reported above, and its shards are checked as
        // samples of their own worlds.
        let episodes = GenerateConfig::parse(&self.manifest.config, "manifest.json config").ok();
        let first_of = |id: u64| episodes.as_ref().map_or(id, |c| c.episode_first(id));
        for (file, first, range) in &self.manifest.shards {
            if let Err(problem) = self.verify_shard(file, *first, *range, &first_of) {
                bad.push((file.clone(), problem.to_string()));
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
        // `active` writes a shard per round, of its pool's size.
        let shard_size = overridden("// --shard-size").unwrap_or(cfg.shard_size);
        let r = cfg.world.camera.resolution;
        let pairs: [(&str, String, String); 6] = [
            ("name", m.name.clone(), cfg.name.clone()),
            ("seed", m.seed.to_string(), seed.to_string()),
            ("samples", m.samples.to_string(), samples.to_string()),
            ("shard_size", m.shard_size.to_string(), shard_size.to_string()),
            ("height", m.height.to_string(), r.height.to_string()),
            ("width", m.width.to_string(), r.width.to_string()),
        ];
        for (field, have, want) in pairs {
            if have != want {
                bad.push(format!("{field} is {have}, but its config gives {want}"));
            }
        }
        if (m.fov_x - cfg.world.camera.fov.horizontal()).abs() > 1e-12 {
            bad.push(format!(
                "fov_x is {}, but its config gives {}",
                m.fov_x,
                cfg.world.camera.fov.horizontal()
            ));
        }
        if samples <= config::MAX_SAMPLES && shard_size > 0 {
            let plan = plan_shards(samples, shard_size);
            if plan.len() != m.shards.len() {
                bad.push(format!(
                    "it lists {} shard(s), but {samples} samples in shards of {} make {}",
                    m.shards.len(),
                    shard_size,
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

    fn verify_shard(
        &self,
        file: &str,
        first: u64,
        range: u64,
        episode_first: &dyn Fn(u64) -> u64,
    ) -> Result<(), ShardProblem> {
        let path = self.dir.join(file);
        let bytes = std::fs::read(&path).map_err(ShardProblem::Read)?;
        let info = read_info(&self.dir, file)?;
        let sha = sha256_hex(&bytes);
        if sha != info.sha256 {
            return Err(ShardProblem::Checksum { file: sha, sidecar: info.sha256 });
        }
        let reader = ShardReader::from_bytes(path, bytes)?;
        if info.first_id != first {
            return Err(ShardProblem::FirstId { sidecar: info.first_id, manifest: first });
        }
        if info.range != range {
            return Err(ShardProblem::Range { sidecar: info.range, manifest: range });
        }
        if reader.len() as u64 != info.stored {
            return Err(ShardProblem::Stored { held: reader.len() as u64, sidecar: info.stored });
        }
        let (h, w) = reader.resolution();
        let (mh, mw) = (self.manifest.height as usize, self.manifest.width as usize);
        if (h, w) != (mh, mw) {
            return Err(ShardProblem::Resolution { frames: [h, w], manifest: [mh, mw] });
        }
        let missing: std::collections::BTreeSet<u64> = info.missing.iter().map(|(id, _)| *id).collect();
        let expected: Vec<u64> = (first..first + range).filter(|id| !missing.contains(id)).collect();
        let ids: Vec<u64> = reader.metas().iter().map(|m| m.id).collect();
        if ids != expected {
            return Err(ShardProblem::Ids);
        }
        for meta in reader.metas() {
            let seed = draw_seed(self.manifest.seed, episode_first(meta.id), meta.attempt);
            if meta.seed != seed {
                return Err(ShardProblem::Seed {
                    id: meta.id,
                    drawn: meta.seed,
                    manifest_seed: self.manifest.seed,
                    expected: seed,
                });
            }
        }
        Ok(())
    }
}

/// What is wrong with one shard of a data set ([`Dataset::verify`] lists
/// these by file).
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum ShardProblem {
    /// The shard file cannot be read.
    #[error("cannot read: {0}")]
    Read(#[source] std::io::Error),
    /// Its sidecar is missing or bad.
    #[error(transparent)]
    Sidecar(#[from] SidecarError),
    /// Its checksum is not its sidecar's.
    #[error("checksum {file} differs from its sidecar's {sidecar}; regenerate it")]
    Checksum {
        /// The file's SHA-256, hex.
        file: String,
        /// The sidecar's.
        sidecar: String,
    },
    /// It does not read as a shard.
    #[error(transparent)]
    Unreadable(#[from] ShardError),
    /// Its sidecar's first id is not the manifest's.
    #[error("its sidecar's first id is {sidecar}, the manifest's {manifest}")]
    FirstId {
        /// The sidecar's.
        sidecar: u64,
        /// The manifest's.
        manifest: u64,
    },
    /// Its sidecar's id range is not the manifest's.
    #[error("its sidecar's range is {sidecar} ids, the manifest's {manifest}")]
    Range {
        /// The sidecar's.
        sidecar: u64,
        /// The manifest's.
        manifest: u64,
    },
    /// It holds another number of samples than its sidecar says.
    #[error("it holds {held} samples, its sidecar says {sidecar} are stored")]
    Stored {
        /// Samples in the file.
        held: u64,
        /// The sidecar's count.
        sidecar: u64,
    },
    /// Its frames are not at the manifest's resolution.
    #[error("its frames are {}x{} (H x W), the manifest says {}x{}", frames[0], frames[1], manifest[0], manifest[1])]
    Resolution {
        /// The frames' rows and columns.
        frames: [usize; 2],
        /// The manifest's.
        manifest: [usize; 2],
    },
    /// Its sample ids are not those of its range.
    #[error("its sample ids are not the ids of its range")]
    Ids,
    /// A sample was drawn with another seed than the manifest's gives.
    #[error(
        "sample {id} was drawn with seed {drawn}, but the manifest's seed {manifest_seed} gives {expected}: the seed was changed, or the shard is from another data set"
    )]
    Seed {
        /// The sample id.
        id: u64,
        /// The seed it records.
        drawn: u64,
        /// The manifest's seed.
        manifest_seed: u64,
        /// The seed that gives for this sample.
        expected: u64,
    },
}

impl ShardProblem {
    /// The exit code of a command that this error stops ([`ExitKind`]).
    pub fn exit_kind(&self) -> ExitKind {
        match self {
            // A damaged or foreign data set.
            Self::Read(_)
            | Self::Sidecar(_)
            | Self::Checksum { .. }
            | Self::Unreadable(_)
            | Self::FirstId { .. }
            | Self::Range { .. }
            | Self::Stored { .. }
            | Self::Resolution { .. }
            | Self::Ids
            | Self::Seed { .. } => ExitKind::Script,
        }
    }
}

/// Why a shard's sidecar (`<shard>.json`) cannot be used.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum SidecarError {
    /// It cannot be read.
    #[error("no sidecar: {0}")]
    Missing(#[source] std::io::Error),
    /// It is not a sidecar.
    #[error("bad sidecar: {0}")]
    Bad(#[source] serde_json::Error),
}

impl SidecarError {
    /// The exit code of a command that this error stops ([`ExitKind`]).
    pub fn exit_kind(&self) -> ExitKind {
        match self {
            Self::Missing(_) | Self::Bad(_) => ExitKind::Script,
        }
    }
}

/// Reads a shard's sidecar.
pub fn read_info(dir: &Path, file: &str) -> Result<ShardInfo, SidecarError> {
    let text = std::fs::read_to_string(dir.join(format!("{file}.json"))).map_err(SidecarError::Missing)?;
    serde_json::from_str(&text).map_err(SidecarError::Bad)
}

/// Why a generation or a data set failed.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum DatasetError {
    /// A file could not be written.
    #[error(transparent)]
    File(#[from] FileError),
    /// A file is not what it should be.
    #[error("{path}: {message}")]
    Invalid {
        /// The file.
        path: PathBuf,
        /// What is wrong.
        message: String,
    },
    /// A file could not be encoded.
    #[error("{path}: {cause}")]
    Encode {
        /// The file.
        path: PathBuf,
        /// Why.
        cause: EncodeError,
    },
    /// The output folder is a file, or cannot be made.
    #[error("--out {path}: {message}")]
    BadOutput {
        /// The folder asked for.
        path: PathBuf,
        /// What is wrong and how to fix it.
        message: String,
    },
    /// The output folder holds another data set (or a foreign manifest).
    #[error("{path}: {message}; use another --out folder")]
    OtherDataset {
        /// Its manifest.
        path: PathBuf,
        /// What it holds.
        message: String,
    },
    /// The folder holds no data set (no readable `manifest.json`).
    #[error("{path}: no data set here ({source}); give the folder that `mandoline generate --out` wrote")]
    NoDataset {
        /// The manifest looked for.
        path: PathBuf,
        /// Why it could not be read.
        #[source]
        source: std::io::Error,
    },
    /// A `manifest.json` that is not a mandoline manifest of this format.
    #[error("{path}: {message}")]
    BadManifest {
        /// The manifest.
        path: PathBuf,
        /// What is wrong.
        message: String,
    },
    /// A `manifest.json` that does not read as a manifest.
    #[error("{path}: not a mandoline manifest: {cause}")]
    NotAManifest {
        /// The manifest.
        path: PathBuf,
        /// Why.
        cause: serde_json::Error,
    },
    /// The output folder cannot be made.
    #[error("--out {path}: cannot make the folder: {cause}")]
    CannotMakeOutput {
        /// The folder asked for.
        path: PathBuf,
        /// Why.
        cause: std::io::Error,
    },
    /// The config is unusable.
    #[error(transparent)]
    Config(#[from] ConfigError),
    /// A shard is unreadable.
    #[error(transparent)]
    Shard(#[from] ShardError),
    /// The renderer could not be made.
    #[error(transparent)]
    Render(#[from] RenderError),
}

/// What a data set's file could not be encoded as.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum EncodeError {
    /// JSON (a manifest, a sidecar).
    #[error("{0}")]
    Json(serde_json::Error),
    /// A shard.
    #[error("{0}")]
    Shard(ShardError),
    /// A PNG (a preview).
    #[error("{0}")]
    Picture(crate::engine::render::images::PictureError),
}

impl EncodeError {
    /// The exit code of a command that this error stops ([`ExitKind`]).
    pub fn exit_kind(&self) -> ExitKind {
        match self {
            Self::Json(_) | Self::Shard(_) | Self::Picture(_) => ExitKind::Failed,
        }
    }
}

impl DatasetError {
    /// The exit code of a command that this error stops ([`ExitKind`]).
    pub fn exit_kind(&self) -> ExitKind {
        match self {
            Self::Config(_)
            | Self::BadOutput { .. }
            | Self::OtherDataset { .. }
            | Self::NoDataset { .. }
            | Self::BadManifest { .. }
            | Self::NotAManifest { .. }
            | Self::CannotMakeOutput { .. } => ExitKind::BadInput,
            // A file that cannot be written, a data set that does not read.
            Self::File(_) | Self::Invalid { .. } | Self::Encode { .. } | Self::Shard(_) => ExitKind::Failed,
            // The renderer's own kind would be bad input; a generation that
            // cannot make one has always exited 1.
            // `--renderer gpu` with no adapter is bad input; a renderer that
            // fails while drawing is not.
            Self::Render(e) => e.exit_kind(),
        }
    }
}
