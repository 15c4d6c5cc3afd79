//! Making the negatives of the margin loss: each sample of a split
//! re-simulated under the distractors' shifted cuts, the outcomes written
//! as the network sees them, in parts (the format and its reader are
//! [`crate::learn::train::negatives`]). A stopped run keeps its finished
//! parts and the next run continues after them; the same data set, split,
//! limit and shifts give the same bytes whatever the thread count.

use crate::core::exit::ExitKind;
use crate::core::manipulation::{Manipulation, distractor_cuts};
use crate::engine::dataset::Sample;
use crate::engine::dataset::{Dataset, Split};
use crate::engine::render::{Lighting, RendererChoice, create_renderer, on_renderers};
use crate::lab::generate::{Counterfactual, DrawError, resimulate};
use crate::learn::model::{DepthRange, STATE_CHANNELS};
use crate::learn::train::negatives::{FORMAT, NegativesInfo, PART_SIZE, part_name, read_info, read_part};
use crate::learn::train::{TrainError, replayed_state};
use half::f16;
use safetensors::tensor::{Dtype, TensorView};
use serde::Serialize;
use std::path::{Path, PathBuf};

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
) -> Result<NegativesReport, NegativesError> {
    let NegativesSpec { split, limit, ref shifts_m, size, ref depth, renderer, jobs } = *spec;
    if shifts_m.is_empty() || shifts_m.iter().any(|d| !(d.is_finite() && *d > 0.0)) {
        return Err(bad(out, format!("shifts {shifts_m:?}: give one or more positive shifts in metres")));
    }
    let gen_cfg = data.generate_config().map_err(TrainError::from)?;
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
    claim_folder(out, &info)?;
    let mut report = NegativesReport { samples: samples.len(), ..Default::default() };
    let parts = samples.len().div_ceil(PART_SIZE);
    let mut renderers = (0..jobs.max(1))
        .map(|_| create_renderer(renderer, Lighting::default()).map(Some))
        .collect::<Result<Vec<_>, _>>()
        .map_err(|e| file_err(out, NegativesFileError::Renderer(e)))?;
    // Asked to stop (SIGINT, SIGTERM): the parts written so far are kept
    // and a run with the same settings continues after them.
    let stopped =
        || bad(out, "interrupted: the finished parts are kept; the same command continues after them");
    for (p, chunk) in samples.chunks(PART_SIZE).enumerate() {
        if crate::core::files::interrupted() {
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
            if crate::core::files::interrupted() {
                return Ok(None);
            }
            let m = Manipulation::from_array(s.meta.cut.unwrap_or(s.manipulation.map(f64::from)));
            resimulate(&gen_cfg, &s.meta, &distractor_cuts(&m, shifts_m), r).map(Some)
        });
        if crate::core::files::interrupted() {
            return Err(stopped());
        }
        let (states, valid) = part_states(chunk, outcomes, &info, depth, out, &mut report)?;
        let bytes = encode_part(&ids, &states, &valid, &info)
            .map_err(|e| file_err(&path, NegativesFileError::Encode(e)))?;
        crate::core::files::write_atomic(&path, &bytes)
            .map_err(|e| file_err(&path, NegativesFileError::Write(e)))?;
        report.parts_written += 1;
        on_part(p + 1, parts);
    }
    Ok(report)
}

/// One part's negatives as states, with whether each could be made (a
/// missed cut leaves the initial state; one that could not be made is
/// blank and not valid), counted in `report`.
fn part_states(
    chunk: &[Sample],
    outcomes: Vec<Option<Result<Option<Vec<Counterfactual>>, DrawError>>>,
    info: &NegativesInfo,
    depth: &DepthRange,
    out: &Path,
    report: &mut NegativesReport,
) -> Result<(Vec<f32>, Vec<u8>), NegativesError> {
    let (h, w) = (info.height, info.width);
    let stopped =
        || bad(out, "interrupted: the finished parts are kept; the same command continues after them");
    let mut states: Vec<f32> = Vec::with_capacity(chunk.len() * info.per_sample() * STATE_CHANNELS * h * w);
    let mut valid = Vec::with_capacity(chunk.len() * info.per_sample());
    for (s, o) in chunk.iter().zip(outcomes) {
        let o = o
            .ok_or_else(|| bad(out, format!("sample {}: a simulation thread panicked", s.meta.id)))?
            .map_err(|cause| file_err(out, NegativesFileError::Sample { id: s.meta.id, cause }))?
            .ok_or_else(stopped)?;
        for c in o {
            let (state, ok) = match c {
                Counterfactual::Outcome(f, _) => {
                    report.simulated += 1;
                    (replayed_state(&f, h, w, depth)?, 1u8)
                }
                Counterfactual::Missed => {
                    report.missed += 1;
                    (crate::learn::train::frame_to_state(&s.pre, h, w, depth)?, 1)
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
    Ok((states, valid))
}

/// Records `info` in `out/negatives.json`, unless the folder holds
/// negatives made with other settings (refused).
fn claim_folder(out: &Path, info: &NegativesInfo) -> Result<(), NegativesError> {
    let info_path = out.join("negatives.json");
    if info_path.exists() {
        let old = read_info(out)?;
        if old != *info {
            return Err(bad(
                &info_path,
                format!(
                    "was made with other settings ({old:?}); give another --out or delete the folder to start over"
                ),
            ));
        }
    }
    let text =
        serde_json::to_string_pretty(info).map_err(|e| file_err(&info_path, NegativesFileError::Json(e)))?;
    crate::core::files::write_atomic(&info_path, text.as_bytes())
        .map_err(|e| file_err(&info_path, NegativesFileError::Write(e)))?;
    Ok(())
}

fn encode_part(
    ids: &[u64],
    states: &[f32],
    valid: &[u8],
    info: &NegativesInfo,
) -> Result<Vec<u8>, safetensors::SafeTensorError> {
    use half::slice::HalfFloatSliceExt;
    let n = ids.len();
    let k = info.per_sample();
    let id_bytes: Vec<u8> = ids.iter().flat_map(|i| i.to_le_bytes()).collect();
    let mut halves = vec![f16::ZERO; states.len()];
    halves.convert_from_f32_slice(states);
    let state_bytes: Vec<u8> = halves.iter().flat_map(|v| v.to_le_bytes()).collect();
    let shape = vec![n, k, STATE_CHANNELS, info.height, info.width];
    let tensors = vec![
        ("id", TensorView::new(Dtype::U64, vec![n], &id_bytes)?),
        ("states", TensorView::new(Dtype::F16, shape, &state_bytes)?),
        ("valid", TensorView::new(Dtype::U8, vec![n, k], valid)?),
    ];
    safetensors::serialize(tensors, None)
}

/// Why negatives could not be made.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum NegativesError {
    /// The data set, the folder or a state could not be read or made.
    #[error(transparent)]
    Train(#[from] TrainError),
    /// A file of the negatives could not be made or written.
    #[error("negatives {}: {cause}", path.display())]
    File {
        /// The file or folder.
        path: PathBuf,
        /// Why.
        cause: Box<NegativesFileError>,
    },
}

impl NegativesError {
    /// The exit code of a command that this error stops ([`ExitKind`]).
    pub fn exit_kind(&self) -> ExitKind {
        match self {
            Self::Train(e) => e.exit_kind(),
            // As every negatives folder that cannot be made: bad input.
            Self::File { .. } => ExitKind::BadInput,
        }
    }
}

/// Why a file of the negatives could not be made or written.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum NegativesFileError {
    /// `negatives.json` could not be encoded.
    #[error("{0}")]
    Json(serde_json::Error),
    /// A file could not be written.
    #[error("{0}")]
    Write(crate::core::files::FileError),
    /// A renderer could not be made.
    #[error("renderer: {0}")]
    Renderer(crate::engine::render::RenderError),
    /// A sample could not be re-simulated.
    #[error("sample {id}: {cause}")]
    Sample {
        /// The sample.
        id: u64,
        /// Why.
        cause: crate::lab::generate::DrawError,
    },
    /// A part could not be encoded.
    #[error("{0}")]
    Encode(safetensors::SafeTensorError),
}

impl NegativesFileError {
    /// The exit code of a command that this error stops ([`ExitKind`]).
    pub fn exit_kind(&self) -> ExitKind {
        match self {
            Self::Json(_) | Self::Write(_) | Self::Renderer(_) | Self::Sample { .. } | Self::Encode(_) => {
                ExitKind::BadInput
            }
        }
    }
}

fn file_err(path: &Path, cause: NegativesFileError) -> NegativesError {
    NegativesError::File { path: path.to_path_buf(), cause: Box::new(cause) }
}

/// A folder of negatives that cannot be used (what is wrong, for the user).
fn bad(path: &Path, message: impl Into<String>) -> NegativesError {
    crate::learn::train::negatives::bad(path, message).into()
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
