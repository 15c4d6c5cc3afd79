//! Judging a trained EMD-net against the simulator: test-set losses, the
//! **cut-discrimination accuracy @1cm** (DESIGN.md, "Metrics"), and the
//! prediction figure (the paper's Fig. 6).
//!
//! Cut discrimination: for each test sample the engine re-simulates the
//! sample's initial state under distractor cuts whose contact point is
//! shifted by ±1, ±2 and ±4 cm along the cut's normal in the board plane
//! (along the ingredient). The prediction succeeds when its MSE to the true
//! post-state is below its MSE to every distractor's post-state. A
//! distractor that misses every piece leaves the initial state (that is
//! what such a cut does); one that cannot be made (a sliver, into the
//! board) is left out and counted.

use crate::capture::turbo;
use crate::dataset::{Counterfactual, Dataset, GenerateConfig, Split, resimulate};
use crate::manipulation::Manipulation;
use crate::model::{DepthRange, Emd, EmdConfig, LossWeights};
use crate::render::{Lighting, RendererChoice, create_renderer};
use crate::train::{LossValues, Pairs, TrainError, evaluate_losses, frame_to_state};
use burn::prelude::*;
use image::{Rgb, RgbImage};
use std::collections::BTreeMap;

/// Errors of evaluation.
#[derive(Debug, thiserror::Error)]
pub enum EvalError {
    /// Loading the model or the data failed.
    #[error(transparent)]
    Train(#[from] TrainError),
    /// The data set's generation config cannot be replayed.
    #[error("the data set's manifest config cannot be replayed: {0}")]
    Config(String),
    /// A renderer for the re-simulation could not be made.
    #[error(transparent)]
    Render(#[from] crate::render::RenderError),
    /// A sample could not be re-simulated.
    #[error("re-simulating sample {id}: {message}")]
    Replay {
        /// Sample id.
        id: u64,
        /// Why.
        message: String,
    },
    /// There is nothing to evaluate.
    #[error("the {0} split has no samples")]
    Empty(String),
}

/// How to evaluate.
#[derive(Clone, Debug)]
pub struct EvalOptions {
    /// Which split.
    pub split: Split,
    /// Evaluate only the first `limit` samples of the split.
    pub limit: Option<usize>,
    /// Distractor shifts, metres (each used with both signs).
    pub shifts_m: Vec<f64>,
    /// Renderer of the re-simulation (use the data set's kind).
    pub renderer: RendererChoice,
    /// Batch size of the forward passes.
    pub batch: usize,
}

impl Default for EvalOptions {
    fn default() -> Self {
        Self {
            split: Split::Test,
            limit: None,
            shifts_m: vec![0.01, 0.02, 0.04],
            renderer: RendererChoice::Auto,
            batch: 16,
        }
    }
}

/// Correct out of judged, for one group of samples.
#[derive(Clone, Copy, Debug, Default, PartialEq, serde::Serialize)]
pub struct Tally {
    /// Samples judged.
    pub judged: usize,
    /// Samples whose prediction beat every distractor.
    pub correct: usize,
}

impl Tally {
    /// `correct / judged` (0 when nothing was judged).
    pub fn accuracy(&self) -> f64 {
        if self.judged == 0 { 0.0 } else { self.correct as f64 / self.judged as f64 }
    }
}

/// What `eval-predict` reports.
#[derive(Clone, Debug, Default, serde::Serialize)]
pub struct PredictEval {
    /// Samples evaluated.
    pub samples: usize,
    /// Mean losses over them.
    pub losses: LossValues,
    /// Cut-discrimination @1cm, every sample.
    pub cut_discrimination_1cm: Tally,
    /// The same, single cuts only.
    pub single_cuts: Tally,
    /// The same, cuts made after earlier cuts.
    pub sequential_cuts: Tally,
    /// Per shift (metres): samples whose prediction beat both distractors at that shift.
    pub by_shift: Vec<(f64, Tally)>,
    /// Distractors simulated.
    pub distractors_simulated: usize,
    /// Distractors that missed every piece (judged as the initial state).
    pub distractors_missed: usize,
    /// Distractors left out, by reason.
    pub distractors_left_out: BTreeMap<String, usize>,
    /// Samples with no usable distractor (not judged).
    pub samples_without_distractors: usize,
    /// Largest mean absolute difference between a replayed true cut and
    /// the stored post-state (0: the replay reproduces the data exactly).
    pub replay_max_mean_abs_diff: f64,
    /// Samples whose replayed true cut differed from the stored post-state
    /// at all, and the ids of the first few.
    pub replay_mismatches: usize,
    /// Ids of up to 8 mismatched samples.
    pub replay_mismatch_ids: Vec<u64>,
}

/// The sample's cut with its contact point moved `d` metres along the cut
/// plane's normal projected on the board (along the ingredient).
pub fn shifted(m: &Manipulation, d: f64) -> Manipulation {
    let mut s = *m;
    s.x += d * m.yaw.cos();
    s.y += d * m.yaw.sin();
    s
}

/// A re-simulated frame as the network sees it, its depth rounded to f16
/// as the shards store it, so distractors and the stored truth are alike.
fn replayed_state(
    f: &crate::render::Frame,
    h: usize,
    w: usize,
    depth: &DepthRange,
) -> Result<Vec<f32>, TrainError> {
    let mut f = f.clone();
    f.depth.iter_mut().for_each(|d| *d = half::f16::from_f32(*d).to_f32());
    frame_to_state(&f, h, w, depth)
}

fn mse(a: &[f32], b: &[f32]) -> f64 {
    a.iter().zip(b).map(|(x, y)| f64::from(x - y).powi(2)).sum::<f64>() / a.len().max(1) as f64
}

/// Predictions for `idx` of `pairs`, as flat states.
pub fn predict_states(model: &Emd, pairs: &Pairs, idx: &[usize], device: &Device) -> Vec<Vec<f32>> {
    let model = model.valid();
    let device = device.clone().inner();
    let mut out = Vec::new();
    for chunk in idx.chunks(16) {
        let (s0, _, m) = pairs.batch(chunk, None, &device);
        let p = model.predict(s0, m);
        let v = p.into_data().try_to_vec::<f32>().unwrap_or_default();
        let n = v.len() / chunk.len().max(1);
        out.extend(v.chunks(n.max(1)).map(|c| c.to_vec()));
    }
    out
}

/// Evaluates `model` on `data` as `opts` says. `on_sample` is called after
/// each judged sample with (done, total).
pub fn eval_predict(
    model: &Emd,
    config: &EmdConfig,
    data: &Dataset,
    opts: &EvalOptions,
    device: &Device,
    on_sample: &mut dyn FnMut(usize, usize),
) -> Result<PredictEval, EvalError> {
    let (h, w) = (config.height, config.width);
    let mut gen_cfg = GenerateConfig::parse(&data.manifest.config, "manifest.json")
        .map_err(|e| EvalError::Config(e.to_string()))?;
    gen_cfg.seed = data.manifest.seed;
    let mut pairs = Pairs { height: h, width: w, ..Default::default() };
    let mut metas = Vec::new();
    let mut raw = Vec::new();
    for s in data.samples(Some(opts.split)) {
        let s = s.map_err(TrainError::from)?;
        if opts.limit.is_some_and(|l| metas.len() >= l) {
            break;
        }
        pairs.push(&s, &config.depth)?;
        raw.push(s.manipulation);
        metas.push(s.meta);
    }
    if pairs.is_empty() {
        return Err(EvalError::Empty(format!("{:?}", opts.split).to_lowercase()));
    }
    let mut report = PredictEval {
        samples: pairs.len(),
        losses: evaluate_losses(model, &pairs, opts.batch, &LossWeights::new(), device),
        by_shift: opts.shifts_m.iter().map(|s| (*s, Tally::default())).collect(),
        ..Default::default()
    };
    let idx: Vec<usize> = (0..pairs.len()).collect();
    let predictions = predict_states(model, &pairs, &idx, device);
    let mut renderer = Some(create_renderer(opts.renderer, Lighting::default())?);
    for (k, meta) in metas.iter().enumerate() {
        let m = Manipulation::from_array(meta.cut.unwrap_or(raw[k].map(f64::from)));
        let mut cuts = vec![m];
        for &d in &opts.shifts_m {
            cuts.push(shifted(&m, d));
            cuts.push(shifted(&m, -d));
        }
        let outcomes = resimulate(&gen_cfg, meta, &cuts, &mut renderer)
            .map_err(|message| EvalError::Replay { id: meta.id, message })?;
        let pred = &predictions[k];
        let truth = pairs.post_state(k);
        if let Counterfactual::Outcome(f) = &outcomes[0] {
            let replay = replayed_state(f, h, w, &config.depth)?;
            let diff = replay.iter().zip(truth).map(|(a, b)| f64::from((a - b).abs())).sum::<f64>()
                / truth.len() as f64;
            report.replay_max_mean_abs_diff = report.replay_max_mean_abs_diff.max(diff);
            if diff > 0.0 {
                report.replay_mismatches += 1;
                if report.replay_mismatch_ids.len() < 8 {
                    report.replay_mismatch_ids.push(meta.id);
                }
            }
        }
        let to_truth = mse(pred, truth);
        let mut beaten = Vec::new();
        for (j, o) in outcomes[1..].iter().enumerate() {
            let state = match o {
                Counterfactual::Outcome(f) => {
                    report.distractors_simulated += 1;
                    replayed_state(f, h, w, &config.depth)?
                }
                Counterfactual::Missed => {
                    report.distractors_missed += 1;
                    pairs.pre_state(k).to_vec()
                }
                Counterfactual::Infeasible(kind, _) => {
                    *report.distractors_left_out.entry(kind.to_string()).or_default() += 1;
                    continue;
                }
            };
            beaten.push((j / 2, to_truth < mse(pred, &state)));
        }
        if beaten.is_empty() {
            report.samples_without_distractors += 1;
        } else {
            let ok = beaten.iter().all(|b| b.1);
            for t in [
                &mut report.cut_discrimination_1cm,
                if meta.earlier_cuts == 0 { &mut report.single_cuts } else { &mut report.sequential_cuts },
            ] {
                t.judged += 1;
                t.correct += usize::from(ok);
            }
            for (s, tally) in report.by_shift.iter_mut().enumerate() {
                let at: Vec<bool> = beaten.iter().filter(|b| b.0 == s).map(|b| b.1).collect();
                if !at.is_empty() {
                    tally.1.judged += 1;
                    tally.1.correct += usize::from(at.iter().all(|b| *b));
                }
            }
        }
        on_sample(k + 1, metas.len());
    }
    Ok(report)
}

/// One state as a tile: RGB above colourised depth.
fn tile(state: &[f32], h: usize, w: usize) -> RgbImage {
    let plane = h * w;
    let mut img = RgbImage::new(w as u32, 2 * h as u32);
    for i in 0..h {
        for j in 0..w {
            let p = i * w + j;
            let c = |ch: usize| (state[ch * plane + p].clamp(0.0, 1.0) * 255.0 + 0.5) as u8;
            img.put_pixel(j as u32, i as u32, Rgb([c(0), c(1), c(2)]));
            // Near is red, far blue; the depth channel is already in [0, 1].
            img.put_pixel(j as u32, (h + i) as u32, Rgb(turbo(1.0 - state[3 * plane + p] * 2.0)));
        }
    }
    img
}

/// The prediction figure: one row per sample of `idx`, columns initial |
/// goal | prediction, each RGB above depth (the paper's Fig. 6). Column
/// headings are drawn in the bundled font.
pub fn prediction_figure(model: &Emd, pairs: &Pairs, idx: &[usize], device: &Device) -> RgbImage {
    let (h, w) = (pairs.height, pairs.width);
    let preds = predict_states(model, pairs, idx, device);
    let scale = (256 / w).max(1) as u32;
    let (tw, th) = (w as u32 * scale, 2 * h as u32 * scale);
    let (pad, head) = (6u32, 28u32);
    let mut fig =
        RgbImage::from_pixel(3 * (tw + pad) + pad, head + idx.len() as u32 * (th + pad) + pad, Rgb([255; 3]));
    for (r, (&k, pred)) in idx.iter().zip(&preds).enumerate() {
        for (c, state) in [pairs.pre_state(k), pairs.post_state(k), pred.as_slice()].into_iter().enumerate() {
            let t = image::imageops::resize(&tile(state, h, w), tw, th, image::imageops::FilterType::Nearest);
            let (x, y) = (pad + c as u32 * (tw + pad), head + r as u32 * (th + pad));
            image::imageops::overlay(&mut fig, &t, x as i64, y as i64);
        }
    }
    draw_headings(&mut fig, &["initial", "goal", "prediction"], tw + pad, pad);
    fig
}

fn draw_headings(fig: &mut RgbImage, names: &[&str], step: u32, pad: u32) {
    use plotters::prelude::*;
    crate::train::register_font();
    let (w, h) = fig.dimensions();
    let root = BitMapBackend::with_buffer(fig.as_mut(), (w, h)).into_drawing_area();
    for (i, name) in names.iter().enumerate() {
        let style = ("sans-serif", 20).into_font().color(&BLACK);
        let _ = root.draw_text(name, &style, ((pad + i as u32 * step + 4) as i32, 4));
    }
    let _ = root.present();
}

/// What the depth tiles' colours mean (they are drawn from the normalised
/// channel: red at `near_m`, blue half-way to `far_m`).
pub fn depth_note(d: &DepthRange) -> String {
    format!("depth tiles: red {:.2} m to blue {:.2} m", d.near_m, d.near_m + 0.5 * (d.far_m - d.near_m))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn distractors_move_the_contact_point_across_the_blade() {
        let m = Manipulation::from_array([0.01, -0.02, 0.05, 0.1, 0.0, 0.7, 0.01, 0.0]);
        let s = shifted(&m, 0.02);
        let (dx, dy) = (s.x - m.x, s.y - m.y);
        assert!(((dx * dx + dy * dy).sqrt() - 0.02).abs() < 1e-12);
        // The blade runs along (-sin yaw, cos yaw): the shift is normal to it.
        assert!((dx * -m.yaw.sin() + dy * m.yaw.cos()).abs() < 1e-12);
        assert_eq!((s.z, s.roll, s.pitch, s.yaw, s.a, s.b), (m.z, m.roll, m.pitch, m.yaw, m.a, m.b));
    }

    #[test]
    fn tallies_divide_safely() {
        assert_eq!(Tally::default().accuracy(), 0.0);
        assert_eq!(Tally { judged: 4, correct: 3 }.accuracy(), 0.75);
    }
}
