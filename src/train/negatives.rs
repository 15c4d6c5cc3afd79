//! Negatives for the margin loss: the simulated post-states of the cuts the
//! evaluation's distractors make (the sample's cut with its contact point
//! shifted by ±d along the cut's normal), stored beside a data set.
//!
//! `mandoline negatives` re-simulates each sample of a split under the
//! shifted cuts and writes the outcomes as the network sees them (the
//! training resolution, f16) in parts of [`PART_SIZE`] samples, each
//! written atomically: a run that is stopped keeps its finished parts and
//! the next run continues after them. The same data set, split, limit and
//! shifts give the same bytes whatever the thread count.
//!
//! Training reads them with `negatives: "<folder>"` in its config; the
//! margin loss `loss_weights.margin_negatives` then asks each prediction to
//! be nearer the true post-state than every simulated negative.

use super::{TrainError, io_err, replayed_state};
use crate::dataset::{Counterfactual, Dataset, Split, resimulate};
use crate::manipulation::{Manipulation, distractor_cuts};
use crate::model::{DepthRange, STATE_CHANNELS};
use crate::render::{Lighting, RendererChoice, create_renderer, on_renderers};
use half::f16;
use safetensors::tensor::{Dtype, SafeTensors, TensorView};
use serde::{Deserialize, Serialize};
use std::path::{Path, PathBuf};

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

/// What making negatives did.
#[derive(Clone, Debug, Default, PartialEq, Serialize)]
pub struct NegativesReport {
    /// Samples covered.
    pub samples: usize,
    /// Parts already present from an earlier run, kept.
    pub parts_kept: usize,
    /// Parts written by this run.
    pub parts_written: usize,
    /// Negatives simulated.
    pub simulated: usize,
    /// Shifted cuts that missed every piece (the negative is the initial state).
    pub missed: usize,
    /// Shifted cuts that could not be made (no negative).
    pub left_out: usize,
}

fn part_name(k: usize) -> String {
    format!("part-{k:05}.safetensors")
}

fn bad(path: &Path, message: impl Into<String>) -> TrainError {
    TrainError::Negatives { path: path.to_path_buf(), message: message.into() }
}

/// What `mandoline negatives` makes: which samples, which shifted cuts,
/// at what size, on how many threads.
#[derive(Clone, Debug)]
pub struct NegativesSpec {
    /// The split.
    pub split: Split,
    /// Only its first this many samples (all with `None`).
    pub limit: Option<usize>,
    /// Shifts of the contact point along the cut's normal, metres; each is
    /// used with both signs.
    pub shifts_m: Vec<f64>,
    /// State rows and columns (the network's size).
    pub size: [usize; 2],
    /// Depth normalisation of the states (the network's).
    pub depth: DepthRange,
    /// Renderer of the re-simulations.
    pub renderer: RendererChoice,
    /// Simulation threads.
    pub jobs: usize,
}

/// Re-simulates the samples `spec` names under each sample's cut shifted
/// by each of `spec.shifts_m` (both signs) and writes the outcomes into
/// `out`. Finished parts of an earlier run with the same settings are
/// kept; a folder made with other settings is refused. `on_part(done,
/// total)` reports progress.
pub fn make_negatives(
    data: &Dataset,
    spec: &NegativesSpec,
    out: &Path,
    on_part: &mut dyn FnMut(usize, usize),
) -> Result<NegativesReport, TrainError> {
    let NegativesSpec { split, limit, ref shifts_m, size, ref depth, renderer, jobs } = *spec;
    if shifts_m.is_empty() || shifts_m.iter().any(|d| !(d.is_finite() && *d > 0.0)) {
        return Err(bad(out, format!("shifts {shifts_m:?}: give one or more positive shifts in metres")));
    }
    let gen_cfg = data.generate_config()?;
    let samples: Vec<_> = data
        .samples(Some(split))
        .take(limit.unwrap_or(usize::MAX))
        .collect::<Result<Vec<_>, _>>()
        .map_err(TrainError::from)?;
    let [h, w] = size;
    let info = NegativesInfo {
        format: FORMAT.into(),
        data_name: data.manifest.name.clone(),
        data_config_sha256: data.manifest.config_sha256.clone(),
        split,
        samples: samples.len(),
        shifts_m: shifts_m.clone(),
        height: h,
        width: w,
        depth_near_m: depth.near_m,
        depth_far_m: depth.far_m,
    };
    let info_path = out.join("negatives.json");
    if info_path.exists() {
        let old = read_info(out)?;
        if old != info {
            return Err(bad(
                &info_path,
                format!(
                    "was made with other settings ({old:?}); give another --out or delete the folder to start over"
                ),
            ));
        }
    }
    let text = serde_json::to_string_pretty(&info).map_err(|e| bad(&info_path, e.to_string()))?;
    crate::files::write_atomic(&info_path, text.as_bytes()).map_err(|e| bad(&info_path, e.to_string()))?;
    let mut report = NegativesReport { samples: samples.len(), ..Default::default() };
    let parts = samples.len().div_ceil(PART_SIZE);
    let mut renderers = (0..jobs.max(1))
        .map(|_| create_renderer(renderer, Lighting::default()).map(Some))
        .collect::<Result<Vec<_>, _>>()
        .map_err(|e| bad(out, format!("renderer: {e}")))?;
    // Asked to stop (SIGINT, SIGTERM): the parts written so far are kept
    // and a run with the same settings continues after them.
    let stopped =
        || bad(out, "interrupted: the finished parts are kept; the same command continues after them");
    for (p, chunk) in samples.chunks(PART_SIZE).enumerate() {
        if crate::files::interrupted() {
            return Err(stopped());
        }
        let path = out.join(part_name(p));
        let ids: Vec<u64> = chunk.iter().map(|s| s.meta.id).collect();
        if path.exists() && read_part(&path, &info).is_ok_and(|(got, _, _)| got == ids) {
            report.parts_kept += 1;
            on_part(p + 1, parts);
            continue;
        }
        let outcomes = on_renderers(chunk, renderers.iter_mut().collect(), |s, r| {
            if crate::files::interrupted() {
                return Ok(None);
            }
            let m = Manipulation::from_array(s.meta.cut.unwrap_or(s.manipulation.map(f64::from)));
            resimulate(&gen_cfg, &s.meta, &distractor_cuts(&m, shifts_m), r).map(Some)
        });
        if crate::files::interrupted() {
            return Err(stopped());
        }
        let mut states: Vec<f32> =
            Vec::with_capacity(chunk.len() * info.per_sample() * STATE_CHANNELS * h * w);
        let mut valid = Vec::with_capacity(chunk.len() * info.per_sample());
        for (s, o) in chunk.iter().zip(outcomes) {
            let o = o
                .ok_or_else(|| bad(out, format!("sample {}: a simulation thread panicked", s.meta.id)))?
                .map_err(|e| bad(out, format!("sample {}: {e}", s.meta.id)))?
                .ok_or_else(stopped)?;
            for c in o {
                let (state, ok) = match c {
                    Counterfactual::Outcome(f, _) => {
                        report.simulated += 1;
                        (replayed_state(&f, h, w, depth)?, 1u8)
                    }
                    Counterfactual::Missed => {
                        report.missed += 1;
                        (super::frame_to_state(&s.pre, h, w, depth)?, 1)
                    }
                    Counterfactual::Infeasible(..) => {
                        report.left_out += 1;
                        (vec![0.0; STATE_CHANNELS * h * w], 0)
                    }
                };
                states.extend(state);
                valid.push(ok);
            }
        }
        let bytes = encode_part(&ids, &states, &valid, &info).map_err(|e| bad(&path, e))?;
        crate::files::write_atomic(&path, &bytes).map_err(|e| bad(&path, e.to_string()))?;
        report.parts_written += 1;
        on_part(p + 1, parts);
    }
    Ok(report)
}

fn encode_part(ids: &[u64], states: &[f32], valid: &[u8], info: &NegativesInfo) -> Result<Vec<u8>, String> {
    use half::slice::HalfFloatSliceExt;
    let n = ids.len();
    let k = info.per_sample();
    let id_bytes: Vec<u8> = ids.iter().flat_map(|i| i.to_le_bytes()).collect();
    let mut halves = vec![f16::ZERO; states.len()];
    halves.convert_from_f32_slice(states);
    let state_bytes: Vec<u8> = halves.iter().flat_map(|v| v.to_le_bytes()).collect();
    let shape = vec![n, k, STATE_CHANNELS, info.height, info.width];
    let e = |e: safetensors::SafeTensorError| e.to_string();
    let tensors = vec![
        ("id", TensorView::new(Dtype::U64, vec![n], &id_bytes).map_err(e)?),
        ("states", TensorView::new(Dtype::F16, shape, &state_bytes).map_err(e)?),
        ("valid", TensorView::new(Dtype::U8, vec![n, k], valid).map_err(e)?),
    ];
    safetensors::serialize(tensors, None).map_err(e)
}

type Part = (Vec<u64>, Vec<f16>, Vec<u8>);

fn read_part(path: &Path, info: &NegativesInfo) -> Result<Part, TrainError> {
    let bytes = std::fs::read(path).map_err(io_err(path))?;
    let st =
        SafeTensors::deserialize(&bytes).map_err(|e| bad(path, format!("not a safetensors file: {e}")))?;
    let get = |name: &str, dtype: Dtype| {
        let t = st.tensor(name).map_err(|e| bad(path, format!("{name}: {e}")))?;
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
    let info: NegativesInfo = serde_json::from_str(&text)
        .map_err(|e| bad(&p, format!("not a negatives file ({e}): make it with `mandoline negatives`")))?;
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

/// The folder `mandoline negatives` writes by default: beside the data
/// set's shards, named by split, limit and shifts.
pub fn default_dir(data: &Dataset, split: Split, limit: Option<usize>, shifts_m: &[f64]) -> PathBuf {
    // Whole millimetres as integers (`10_20mm`), finer shifts to the micrometre (`0.5_1mm`).
    let shifts: Vec<String> = shifts_m.iter().map(|d| format!("{}", (d * 1e6).round() / 1000.0)).collect();
    let split = format!("{split:?}").to_lowercase();
    let n = limit.map_or("all".to_string(), |n| n.to_string());
    data.dir().join(format!("negatives_{split}_{n}_{}mm", shifts.join("_")))
}
