//! The on-disk format: shards of samples as safetensors files (uint8 RGB,
//! f16 metric depth, f32 manipulations), a JSON sidecar per shard with its
//! SHA-256, and a manifest for the whole data set.

use crate::core::exit::ExitKind;
use crate::engine::render::Frame;
use half::f16;
use safetensors::tensor::{Dtype, SafeTensors, TensorView};
use serde::{Deserialize, Serialize};
use sha2::{Digest, Sha256};
use std::collections::{BTreeMap, HashMap};
use std::path::{Path, PathBuf};

/// Format tag written into manifests and shards.
pub const FORMAT: &str = "mandoline-cuts/1";

/// Per-sample metadata (stored in the shard's header).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct SampleMeta {
    /// Global sample id.
    pub id: u64,
    /// Which draw of the sample succeeded (0-based).
    pub attempt: u32,
    /// Seed of that draw.
    pub seed: u64,
    /// Ingredient kind and sizes, as in a scene file.
    pub ingredient: String,
    /// Fragment volumes before the recorded cut, m^3.
    pub volumes_before: Vec<f64>,
    /// Fragment volumes after it, m^3.
    pub volumes_after: Vec<f64>,
    /// Random cuts made before the recorded one.
    pub earlier_cuts: u32,
    /// Which split the sample belongs to.
    pub split: Split,
    /// The recorded cut at full precision (board coordinates, metres,
    /// radians; the shard's tensors hold it as f32). Replaying the sample
    /// in the simulator needs the exact cut. Absent in older data sets.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub cut: Option<[f64; 8]>,
}

/// One generated sample.
#[derive(Clone, Debug, PartialEq)]
pub struct Sample {
    /// Metadata.
    pub meta: SampleMeta,
    /// State before the cut.
    pub pre: Frame,
    /// State after it.
    pub post: Frame,
    /// The cut, raw (board coordinates, metres, radians).
    pub manipulation: [f32; 8],
    /// The cut mapped to [-1, 1]^8 by the config's ranges.
    pub normalized: [f32; 8],
}

/// Train, validation or test: 80 / 10 / 10 by a hash of the sample id.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, PartialOrd, Ord, Serialize, Deserialize)]
pub enum Split {
    /// 80 %.
    Train,
    /// 10 %.
    Validation,
    /// 10 %.
    Test,
}

impl Split {
    /// The split of sample `id` (depends on the id alone, so it is the same
    /// however the data set was sharded).
    pub fn of(id: u64) -> Split {
        match splitmix(id ^ 0x5eed_5eed_5eed_5eed) % 10 {
            0..=7 => Split::Train,
            8 => Split::Validation,
            _ => Split::Test,
        }
    }
}

impl std::str::FromStr for Split {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, String> {
        match s {
            "train" => Ok(Split::Train),
            "validation" | "val" => Ok(Split::Validation),
            "test" => Ok(Split::Test),
            other => Err(format!("unknown split {other:?}; use train, validation or test")),
        }
    }
}

/// A well-mixed 64-bit hash (SplitMix64's finaliser).
pub fn splitmix(mut x: u64) -> u64 {
    x = x.wrapping_add(0x9e37_79b9_7f4a_7c15);
    x = (x ^ (x >> 30)).wrapping_mul(0xbf58_476d_1ce4_e5b9);
    x = (x ^ (x >> 27)).wrapping_mul(0x94d0_49bb_1331_11eb);
    x ^ (x >> 31)
}

/// The seed of draw `attempt` of sample `id` in a data set of seed `seed`:
/// every draw has its own random stream, whichever job makes it.
pub fn draw_seed(seed: u64, id: u64, attempt: u32) -> u64 {
    splitmix(splitmix(seed ^ splitmix(id)) ^ u64::from(attempt))
}

/// What a shard holds, beside it as `<shard>.json`.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct ShardInfo {
    /// Format tag.
    pub format: String,
    /// Shard file name.
    pub file: String,
    /// First sample id of the shard's range.
    pub first_id: u64,
    /// Ids in the range (stored samples plus missing ones).
    pub range: u64,
    /// Samples stored.
    pub stored: u64,
    /// Ids that failed every draw (not stored), with the last reason.
    pub missing: Vec<(u64, String)>,
    /// Rejected draws by reason (each was redrawn).
    pub rejected: BTreeMap<String, u64>,
    /// SHA-256 of the shard file, hex.
    pub sha256: String,
    /// The renderer that drew its frames (shard jobs on other machines may
    /// use another; the manifest holds the camera and resolution).
    pub renderer: String,
}

/// The data set's manifest (`manifest.json`), the same for every shard job.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Manifest {
    /// Format tag.
    pub format: String,
    /// The [`crate::engine::physics::PHYSICS_VERSION`] the samples were simulated
    /// with (0: made before the manifest recorded it, i.e. version 1).
    #[serde(default)]
    pub physics_version: u32,
    /// Data-set name.
    pub name: String,
    /// Seed.
    pub seed: u64,
    /// Total sample ids.
    pub samples: u64,
    /// Ids per shard.
    pub shard_size: u64,
    /// Image rows.
    pub height: u32,
    /// Image columns.
    pub width: u32,
    /// Horizontal field of view, radians.
    pub fov_x: f64,
    /// SHA-256 of the config text, hex (with the seed and sample count it fixes the data).
    pub config_sha256: String,
    /// The config, as written.
    pub config: String,
    /// Shard files in id order: `(file, first_id, range)`.
    pub shards: Vec<(String, u64, u64)>,
    /// How the split is made.
    pub split: String,
    /// Tensor names and layouts.
    pub tensors: BTreeMap<String, String>,
}

/// Shard file name of shard `index`.
pub fn shard_name(index: u64) -> String {
    format!("shard-{index:05}.safetensors")
}

/// The shard files of a data set of `samples` ids in shards of
/// `shard_size`: `(file, first_id, range)` in id order.
pub fn plan_shards(samples: u64, shard_size: u64) -> Vec<(String, u64, u64)> {
    let shard_size = shard_size.max(1);
    (0..samples.div_ceil(shard_size))
        .map(|k| {
            let first = k * shard_size;
            (shard_name(k), first, shard_size.min(samples - first))
        })
        .collect()
}

/// Hex SHA-256.
pub fn sha256_hex(bytes: &[u8]) -> String {
    Sha256::digest(bytes).iter().map(|b| format!("{b:02x}")).collect()
}

/// Why a shard could not be written or read.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum ShardError {
    /// A filesystem error.
    #[error("{path}: {source}")]
    Io {
        /// The file.
        path: PathBuf,
        /// Why.
        #[source]
        source: std::io::Error,
    },
    /// The bytes are not a shard of this format.
    #[error("{path}: {message}")]
    Format {
        /// The file.
        path: PathBuf,
        /// What is wrong.
        message: String,
    },
    /// The bytes do not read as safetensors (or lack a tensor).
    #[error("{path}: {context}{cause}")]
    Decode {
        /// The file.
        path: PathBuf,
        /// What was being read, as the message's start (may be empty).
        context: String,
        /// Why.
        cause: safetensors::SafeTensorError,
    },
    /// The per-sample metadata does not read.
    #[error("{path}: bad sample metadata: {cause}")]
    SampleMetadata {
        /// The file.
        path: PathBuf,
        /// Why.
        cause: serde_json::Error,
    },
    /// A sample's frame is not at the data set's resolution.
    #[error("sample {id} has a {}x{} frame in a {}x{} data set", got.0, got.1, want.0, want.1)]
    FrameSize {
        /// The sample.
        id: u64,
        /// Its frame's height and width.
        got: (u32, u32),
        /// The data set's.
        want: (u32, u32),
    },
    /// safetensors could not lay the tensors out.
    #[error("{0}")]
    Encode(#[source] safetensors::SafeTensorError),
    /// The per-sample metadata could not be written.
    #[error("{0}")]
    Metadata(#[source] serde_json::Error),
}

impl ShardError {
    /// The exit code of a command that this error stops ([`ExitKind`]).
    pub fn exit_kind(&self) -> ExitKind {
        match self {
            Self::Io { .. }
            | Self::Format { .. }
            | Self::Decode { .. }
            | Self::SampleMetadata { .. }
            | Self::FrameSize { .. }
            | Self::Encode(_)
            | Self::Metadata(_) => ExitKind::Failed,
        }
    }
}

/// Appends `values` as little-endian f16, rounded to nearest (ties to
/// even). The slice conversion uses the CPU's F16C instructions where it
/// has them, and gives the same bits as `f16::from_f32` one value at a
/// time (a test checks).
fn push_f16_le(out: &mut Vec<u8>, values: &[f32]) {
    use half::slice::HalfFloatSliceExt;
    let mut halves = vec![f16::ZERO; values.len()];
    halves.convert_from_f32_slice(values);
    out.reserve(2 * halves.len());
    for h in halves {
        out.extend_from_slice(&h.to_le_bytes());
    }
}

/// Encodes samples (in id order) as safetensors bytes.
pub fn encode_shard(samples: &[Sample], height: u32, width: u32) -> Result<Vec<u8>, ShardError> {
    let n = samples.len();
    let (h, w) = (height as usize, width as usize);
    let mut ids = Vec::with_capacity(n * 8);
    let mut pre_rgb = Vec::with_capacity(n * h * w * 3);
    let mut post_rgb = Vec::with_capacity(n * h * w * 3);
    let mut pre_depth = Vec::with_capacity(n * h * w * 2);
    let mut post_depth = Vec::with_capacity(n * h * w * 2);
    let mut manip = Vec::with_capacity(n * 32);
    let mut norm = Vec::with_capacity(n * 32);
    let mut earlier = Vec::with_capacity(n * 4);
    for s in samples {
        for f in [&s.pre, &s.post] {
            if f.height != height || f.width != width {
                return Err(ShardError::FrameSize {
                    id: s.meta.id,
                    got: (f.height, f.width),
                    want: (height, width),
                });
            }
        }
        ids.extend_from_slice(&s.meta.id.to_le_bytes());
        pre_rgb.extend_from_slice(&s.pre.rgb);
        post_rgb.extend_from_slice(&s.post.rgb);
        push_f16_le(&mut pre_depth, &s.pre.depth);
        push_f16_le(&mut post_depth, &s.post.depth);
        for v in s.manipulation {
            manip.extend_from_slice(&v.to_le_bytes());
        }
        for v in s.normalized {
            norm.extend_from_slice(&v.to_le_bytes());
        }
        earlier.extend_from_slice(&s.meta.earlier_cuts.to_le_bytes());
    }
    let err = ShardError::Encode;
    let tensors = vec![
        ("id", TensorView::new(Dtype::U64, vec![n], &ids).map_err(err)?),
        ("pre_rgb", TensorView::new(Dtype::U8, vec![n, h, w, 3], &pre_rgb).map_err(err)?),
        ("post_rgb", TensorView::new(Dtype::U8, vec![n, h, w, 3], &post_rgb).map_err(err)?),
        ("pre_depth", TensorView::new(Dtype::F16, vec![n, h, w], &pre_depth).map_err(err)?),
        ("post_depth", TensorView::new(Dtype::F16, vec![n, h, w], &post_depth).map_err(err)?),
        ("manipulation", TensorView::new(Dtype::F32, vec![n, 8], &manip).map_err(err)?),
        ("manipulation_normalized", TensorView::new(Dtype::F32, vec![n, 8], &norm).map_err(err)?),
        ("earlier_cuts", TensorView::new(Dtype::U32, vec![n], &earlier).map_err(err)?),
    ];
    let metas: Vec<&SampleMeta> = samples.iter().map(|s| &s.meta).collect();
    let meta_json = serde_json::to_string(&metas).map_err(ShardError::Metadata)?;
    // One metadata key only: safetensors keeps metadata in a HashMap, and a
    // single key keeps the header bytes deterministic.
    let metadata = HashMap::from([("mandoline".to_string(), meta_json)]);
    safetensors::serialize(tensors, Some(metadata)).map_err(err)
}

/// A shard in memory, read back without decoding any image.
pub struct ShardReader {
    path: PathBuf,
    bytes: Vec<u8>,
    metas: Vec<SampleMeta>,
    height: usize,
    width: usize,
}

impl ShardReader {
    /// Reads and checks a shard file.
    pub fn open(path: impl AsRef<Path>) -> Result<Self, ShardError> {
        let path = path.as_ref().to_path_buf();
        let bytes = std::fs::read(&path).map_err(|source| ShardError::Io { path: path.clone(), source })?;
        Self::from_bytes(path, bytes)
    }

    /// Checks shard bytes; `path` names it in errors.
    pub fn from_bytes(path: PathBuf, bytes: Vec<u8>) -> Result<Self, ShardError> {
        let fmt = |message: String| ShardError::Format { path: path.clone(), message };
        let (height, width, metas) = {
            let decode = |context: &str, cause| ShardError::Decode {
                path: path.clone(),
                context: context.into(),
                cause,
            };
            let st = SafeTensors::deserialize(&bytes).map_err(|e| decode("not a safetensors file: ", e))?;
            let (_, header) = SafeTensors::read_metadata(&bytes).map_err(|e| decode("", e))?;
            let json = header
                .metadata()
                .as_ref()
                .and_then(|m| m.get("mandoline"))
                .ok_or_else(|| fmt("no mandoline metadata in the header".into()))?;
            let metas: Vec<SampleMeta> = serde_json::from_str(json)
                .map_err(|cause| ShardError::SampleMetadata { path: path.clone(), cause })?;
            let rgb = st.tensor("pre_rgb").map_err(|e| decode("pre_rgb: ", e))?;
            let shape = rgb.shape().to_vec();
            if shape.len() != 4 || shape[0] != metas.len() || shape[3] != 3 {
                return Err(fmt(format!("pre_rgb has shape {shape:?} for {} samples", metas.len())));
            }
            for (name, dtype, dims) in [
                ("post_rgb", Dtype::U8, vec![shape[0], shape[1], shape[2], 3]),
                ("pre_depth", Dtype::F16, vec![shape[0], shape[1], shape[2]]),
                ("post_depth", Dtype::F16, vec![shape[0], shape[1], shape[2]]),
                ("manipulation", Dtype::F32, vec![shape[0], 8]),
                ("manipulation_normalized", Dtype::F32, vec![shape[0], 8]),
                ("id", Dtype::U64, vec![shape[0]]),
            ] {
                let t = st.tensor(name).map_err(|e| decode(&format!("{name}: "), e))?;
                if t.dtype() != dtype || t.shape() != dims.as_slice() {
                    return Err(fmt(format!(
                        "{name} is {:?} {:?}, expected {dtype:?} {dims:?}",
                        t.dtype(),
                        t.shape()
                    )));
                }
            }
            (shape[1], shape[2], metas)
        };
        Ok(Self { path, bytes, metas, height, width })
    }

    /// Samples in the shard.
    pub fn len(&self) -> usize {
        self.metas.len()
    }

    /// Whether the shard holds no sample.
    pub fn is_empty(&self) -> bool {
        self.metas.is_empty()
    }

    /// Frame size of its samples: (height, width), pixels.
    pub fn resolution(&self) -> (usize, usize) {
        (self.height, self.width)
    }

    /// Per-sample metadata.
    pub fn metas(&self) -> &[SampleMeta] {
        &self.metas
    }

    /// Sample `k` of the shard, decoded into frames.
    pub fn sample(&self, k: usize) -> Result<Sample, ShardError> {
        let decode = |cause| ShardError::Decode { path: self.path.clone(), context: String::new(), cause };
        let st = SafeTensors::deserialize(&self.bytes).map_err(decode)?;
        let get = |name: &str| st.tensor(name).map(|t| t.data()).map_err(decode);
        let (h, w) = (self.height, self.width);
        let px = h * w;
        let rgb = |name: &str| get(name).map(|d| d[k * px * 3..(k + 1) * px * 3].to_vec());
        let depth = |name: &str| {
            get(name).map(|d| {
                d[k * px * 2..(k + 1) * px * 2]
                    .chunks_exact(2)
                    .map(|c| f16::from_le_bytes([c[0], c[1]]).to_f32())
                    .collect()
            })
        };
        let floats = |name: &str| -> Result<[f32; 8], ShardError> {
            let d = get(name)?;
            Ok(std::array::from_fn(|i| {
                let o = (k * 8 + i) * 4;
                f32::from_le_bytes([d[o], d[o + 1], d[o + 2], d[o + 3]])
            }))
        };
        let frame = |rgb: Vec<u8>, depth: Vec<f32>| Frame { height: h as u32, width: w as u32, rgb, depth };
        Ok(Sample {
            meta: self.metas[k].clone(),
            pre: frame(rgb("pre_rgb")?, depth("pre_depth")?),
            post: frame(rgb("post_rgb")?, depth("post_depth")?),
            manipulation: floats("manipulation")?,
            normalized: floats("manipulation_normalized")?,
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn slice_f16_conversion_gives_the_bits_of_one_at_a_time() {
        // Depths in metres, halfway cases, subnormals, overflow, signs.
        let mut values: Vec<f32> = (0..20_000).map(|i| i as f32 * 1.37e-4).collect();
        values.extend([0.0, -0.0, 1.0, 65504.0, 65520.0, 1e9, -2.5, 6.0e-8, 3.0e-5, f32::INFINITY]);
        // Every f32 whose low bits sit at a half-ulp tie of f16.
        values.extend((0..2000u32).map(|k| f32::from_bits(0x3c00_1000 + (k << 13))));
        let mut fast = Vec::new();
        push_f16_le(&mut fast, &values);
        let slow: Vec<u8> = values.iter().flat_map(|v| f16::from_f32(*v).to_le_bytes()).collect();
        assert_eq!(fast.len(), 2 * values.len());
        let first_bad = fast.chunks(2).zip(slow.chunks(2)).position(|(a, b)| a != b);
        assert_eq!(first_bad, None, "value {:?}", first_bad.map(|i| values[i]));
    }
}
