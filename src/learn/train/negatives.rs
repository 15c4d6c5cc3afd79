//! Negatives for the margin loss: the simulated post-states of the cuts the
//! evaluation's distractors make (the sample's cut with its contact point
//! shifted by ±d along the cut's normal), stored beside a data set.
//!
//! This is their format and reader. `mandoline negatives`
//! ([`crate::lab::negatives`]) re-simulates each sample of a split under the
//! shifted cuts and writes the outcomes as the network sees them (the
//! training resolution, f16) in parts of [`PART_SIZE`] samples, each
//! written atomically.
//!
//! Training reads them with `negatives: "<folder>"` in its config; the
//! margin loss `loss_weights.margin_negatives` then asks each prediction to
//! be nearer the true post-state than every simulated negative.

use super::{TrainError, io_err};
use crate::engine::dataset::{Dataset, Split};
use crate::learn::model::{DepthRange, STATE_CHANNELS};
use half::f16;
use safetensors::tensor::{Dtype, SafeTensors};
use serde::{Deserialize, Serialize};
use std::path::Path;

/// Format tag of the folder's `negatives.json`.
pub const FORMAT: &str = "mandoline-negatives/1";

/// Samples per part file.
pub const PART_SIZE: usize = 256;

/// What a negatives folder holds (`negatives.json`).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct NegativesInfo {
    /// Format tag.
    pub format: String,
    /// Name of the data set they were made from.
    pub data_name: String,
    /// SHA-256 of that data set's generation config.
    pub data_config_sha256: String,
    /// The split.
    pub split: Split,
    /// The first this many samples of the split (in id order).
    pub samples: usize,
    /// Shifts, metres; each is used with both signs, `+d` then `-d`, so a
    /// sample has `2 * shifts_m.len()` negatives.
    pub shifts_m: Vec<f64>,
    /// State rows and columns.
    pub height: usize,
    /// Columns.
    pub width: usize,
    /// Depth mapped to 0 in the states, metres (the network's depth range).
    pub depth_near_m: f64,
    /// Depth mapped to 1, metres.
    pub depth_far_m: f64,
}

impl NegativesInfo {
    /// Negatives per sample.
    pub fn per_sample(&self) -> usize {
        2 * self.shifts_m.len()
    }
}

/// Negatives in memory: for each sample (in the order of `ids`) its
/// `per_sample` states, f16, and whether each could be made.
#[derive(Clone, Debug, Default)]
pub struct NegativeStates {
    /// Sample ids.
    pub ids: Vec<u64>,
    /// Negatives per sample.
    pub per_sample: usize,
    /// `ids.len() * per_sample * 4 * h * w` values.
    pub states: Vec<f16>,
    /// 1 where the negative exists (a shifted cut that cannot be made, into
    /// the board or a sliver, leaves 0 and a blank state).
    pub valid: Vec<u8>,
    /// Values per state.
    pub state_len: usize,
}

impl NegativeStates {
    /// Appends negative `j` of sample `k` to `out` as f32; whether it exists.
    pub fn append_state(&self, k: usize, j: usize, out: &mut Vec<f32>) -> bool {
        let at = (k * self.per_sample + j) * self.state_len;
        out.extend(self.states[at..at + self.state_len].iter().map(|h| h.to_f32()));
        self.valid[k * self.per_sample + j] != 0
    }

    /// Negative `j` of sample `k`, as f32, and whether it exists.
    pub fn state(&self, k: usize, j: usize) -> (Vec<f32>, bool) {
        let mut v = Vec::with_capacity(self.state_len);
        let ok = self.append_state(k, j, &mut v);
        (v, ok)
    }
}

/// The file name of part `k`.
pub fn part_name(k: usize) -> String {
    format!("part-{k:05}.safetensors")
}

/// A negatives folder that is not what it should be, at `path`.
pub fn bad(path: &Path, message: impl Into<String>) -> TrainError {
    TrainError::Negatives { path: path.to_path_buf(), message: message.into() }
}

/// One part as stored: sample ids, states (f16) and validity flags.
pub type Part = (Vec<u64>, Vec<f16>, Vec<u8>);

/// Reads and checks one part against the folder's `info`.
pub fn read_part(path: &Path, info: &NegativesInfo) -> Result<Part, TrainError> {
    let bytes = std::fs::read(path).map_err(io_err(path))?;
    let decode =
        |context: String, cause| TrainError::NegativesDecode { path: path.to_path_buf(), context, cause };
    let st = SafeTensors::deserialize(&bytes).map_err(|e| decode("not a safetensors file: ".into(), e))?;
    let get = |name: &str, dtype: Dtype| {
        let t = st.tensor(name).map_err(|e| decode(format!("{name}: "), e))?;
        if t.dtype() != dtype {
            return Err(bad(path, format!("{name} is {:?}, not {dtype:?}", t.dtype())));
        }
        Ok(t)
    };
    let id = get("id", Dtype::U64)?;
    let n = id.shape().first().copied().unwrap_or(0);
    let k = info.per_sample();
    let states = get("states", Dtype::F16)?;
    let want = vec![n, k, STATE_CHANNELS, info.height, info.width];
    if states.shape() != want.as_slice() {
        return Err(bad(
            path,
            format!("states have shape {:?}, negatives.json says {want:?}", states.shape()),
        ));
    }
    let valid = get("valid", Dtype::U8)?;
    if valid.shape() != [n, k] {
        return Err(bad(path, format!("valid has shape {:?}, expected [{n}, {k}]", valid.shape())));
    }
    let ids = id.data().chunks_exact(8).map(|b| u64::from_le_bytes(b.try_into().unwrap_or([0; 8]))).collect();
    let halves = states.data().chunks_exact(2).map(|b| f16::from_le_bytes([b[0], b[1]])).collect();
    Ok((ids, halves, valid.data().to_vec()))
}

/// Reads a folder's `negatives.json`.
pub fn read_info(dir: &Path) -> Result<NegativesInfo, TrainError> {
    let p = dir.join("negatives.json");
    let text = std::fs::read_to_string(&p).map_err(io_err(&p))?;
    let info: NegativesInfo =
        serde_json::from_str(&text).map_err(|cause| TrainError::NotNegatives { path: p.clone(), cause })?;
    if info.format != FORMAT {
        return Err(bad(&p, format!("format {:?}, this build reads {FORMAT:?}", info.format)));
    }
    Ok(info)
}

/// Loads every part of negatives folder `dir`, checked against `data`
/// (made from it) and the network's `size`. An unfinished folder is an
/// error that says how to finish it.
pub fn load_negatives(
    dir: &Path,
    data: &Dataset,
    size: [usize; 2],
    depth: &DepthRange,
) -> Result<(NegativesInfo, NegativeStates), TrainError> {
    let info = read_info(dir)?;
    let p = dir.join("negatives.json");
    if info.data_config_sha256 != data.manifest.config_sha256 || info.data_name != data.manifest.name {
        return Err(bad(
            &p,
            format!("made from data set {:?}, not from {:?}", info.data_name, data.manifest.name),
        ));
    }
    if [info.height, info.width] != size {
        return Err(bad(
            &p,
            format!("states are {}x{}, the network takes {}x{}", info.height, info.width, size[0], size[1]),
        ));
    }
    if (info.depth_near_m, info.depth_far_m) != (depth.near_m, depth.far_m) {
        return Err(bad(
            &p,
            format!(
                "depth maps {}–{} m, the network's {}–{} m: make them again for this network",
                info.depth_near_m, info.depth_far_m, depth.near_m, depth.far_m
            ),
        ));
    }
    let state_len = STATE_CHANNELS * info.height * info.width;
    let mut all = NegativeStates { per_sample: info.per_sample(), state_len, ..Default::default() };
    for k in 0..info.samples.div_ceil(PART_SIZE) {
        let path = dir.join(part_name(k));
        if !path.exists() {
            return Err(bad(
                &path,
                "missing: run `mandoline negatives` again with the same settings to finish",
            ));
        }
        let (ids, states, valid) = read_part(&path, &info)?;
        all.ids.extend(ids);
        all.states.extend(states);
        all.valid.extend(valid);
    }
    if all.ids.len() != info.samples {
        return Err(bad(
            &p,
            format!("{} samples in the parts, {} in negatives.json", all.ids.len(), info.samples),
        ));
    }
    Ok((info, all))
}
