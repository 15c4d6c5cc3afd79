//! Samples as network inputs: frames to `[4, h, w]` states in `[0, 1]`,
//! whole splits held in memory, batches with random-contrast augmentation.

use super::TrainError;
use super::negatives::NegativeStates;
use crate::core::exit::ExitKind;
use crate::core::manipulation::MIRROR_NEGATES;
use crate::engine::dataset::{Dataset, Sample, Split};
use crate::engine::render::Frame;
use crate::learn::model::{DepthRange, MANIPULATION_DIM, STATE_CHANNELS};
use burn::prelude::*;
use rand::Rng;
use rand::seq::SliceRandom;
use rand_chacha::ChaCha8Rng;
use rand_chacha::rand_core::SeedableRng;

/// A frame as a network state: channel-major `[4, h, w]` (R, G, B in
/// `[0, 1]`, then depth normalised by `depth`). A frame larger than
/// `h x w` by a whole factor is averaged down (box filter); any other size
/// is an error that says so.
pub fn frame_to_state(frame: &Frame, h: usize, w: usize, depth: &DepthRange) -> Result<Vec<f32>, TrainError> {
    let (fh, fw) = (frame.height as usize, frame.width as usize);
    if fh % h != 0 || fw % w != 0 || fh / h != fw / w || fh < h {
        return Err(TrainError::Resolution { data: (fh, fw), model: (h, w) });
    }
    let f = fh / h;
    let plane = h * w;
    let mut out = vec![0.0f32; STATE_CHANNELS * plane];
    let inv = 1.0 / (f * f) as f32;
    for i in 0..h {
        for j in 0..w {
            let mut acc = [0.0f32; 4];
            for di in 0..f {
                for dj in 0..f {
                    let p = (i * f + di) * fw + (j * f + dj);
                    for (c, a) in acc.iter_mut().take(3).enumerate() {
                        *a += f32::from(frame.rgb[3 * p + c]) / 255.0;
                    }
                    acc[3] += depth.normalize(frame.depth[p]);
                }
            }
            for (c, a) in acc.iter().enumerate() {
                out[c * plane + i * w + j] = a * inv;
            }
        }
    }
    Ok(out)
}

/// A re-simulated frame as the network sees it, its depth rounded to f16
/// as the shards store it, so re-simulated states and stored ones are alike.
pub fn replayed_state(frame: &Frame, h: usize, w: usize, depth: &DepthRange) -> Result<Vec<f32>, TrainError> {
    let mut f = frame.clone();
    f.depth.iter_mut().for_each(|d| *d = half::f16::from_f32(*d).to_f32());
    frame_to_state(&f, h, w, depth)
}

/// Every sample of one split, as states, in memory.
#[derive(Clone, Debug, Default)]
pub struct Pairs {
    /// Rows of the states.
    pub height: usize,
    /// Columns.
    pub width: usize,
    /// States before the cut, `len * 4 * h * w`.
    pub pre: Vec<f32>,
    /// States after the cut.
    pub post: Vec<f32>,
    /// Normalised manipulations, `len * 8`.
    pub manipulation: Vec<f32>,
    /// Sample ids.
    pub ids: Vec<u64>,
    /// Earlier cuts of each sample (0: a single cut).
    pub earlier_cuts: Vec<u32>,
    /// Simulated negatives of each sample, for the margin loss (none: no
    /// negatives; see [`super::negatives`]).
    pub negatives: Option<NegativeStates>,
}

/// A batch as tensors: the states, the cuts and, where the samples have
/// them, each negative slot `[b, 4, h, w]` with its validity `[b]` (1: the
/// negative exists).
pub struct Batch {
    /// States before the cut.
    pub s0: Tensor<4>,
    /// States after it.
    pub s1: Tensor<4>,
    /// Normalised cuts.
    pub m: Tensor<2>,
    /// One (states, validity) per negative slot; empty without negatives.
    pub negatives: Vec<(Tensor<4>, Tensor<1>)>,
}

impl Pairs {
    /// Reads `split` of `data` at `h x w`.
    pub fn load(
        data: &Dataset,
        split: Split,
        h: usize,
        w: usize,
        depth: &DepthRange,
    ) -> Result<Self, TrainError> {
        Self::load_limited(data, split, h, w, depth, None)
    }

    /// Reads the first `limit` samples of `split` (all with `None`).
    pub fn load_limited(
        data: &Dataset,
        split: Split,
        h: usize,
        w: usize,
        depth: &DepthRange,
        limit: Option<usize>,
    ) -> Result<Self, TrainError> {
        let mut pairs = Pairs { height: h, width: w, ..Default::default() };
        for sample in data.samples(Some(split)).take(limit.unwrap_or(usize::MAX)) {
            pairs.push(&sample?, depth)?;
        }
        Ok(pairs)
    }

    /// Appends one sample.
    pub fn push(&mut self, s: &Sample, depth: &DepthRange) -> Result<(), TrainError> {
        self.pre.extend(frame_to_state(&s.pre, self.height, self.width, depth)?);
        self.post.extend(frame_to_state(&s.post, self.height, self.width, depth)?);
        self.manipulation.extend_from_slice(&s.normalized);
        self.ids.push(s.meta.id);
        self.earlier_cuts.push(s.meta.earlier_cuts);
        Ok(())
    }

    /// Number of samples.
    pub fn len(&self) -> usize {
        self.ids.len()
    }

    /// Whether there are none.
    pub fn is_empty(&self) -> bool {
        self.ids.is_empty()
    }

    fn state_len(&self) -> usize {
        STATE_CHANNELS * self.height * self.width
    }

    /// State `k` before the cut.
    pub fn pre_state(&self, k: usize) -> &[f32] {
        let n = self.state_len();
        &self.pre[k * n..(k + 1) * n]
    }

    /// State `k` after the cut.
    pub fn post_state(&self, k: usize) -> &[f32] {
        let n = self.state_len();
        &self.post[k * n..(k + 1) * n]
    }

    /// Samples `idx` as tensors on `device`: (s0, s1, m). With `contrast`,
    /// each sample's RGB channels (of both states alike) are scaled about
    /// their mean by a factor drawn from `contrast.0..=contrast.1`.
    pub fn batch(
        &self,
        idx: &[usize],
        contrast: Option<((f32, f32), &mut ChaCha8Rng)>,
        device: &Device,
    ) -> (Tensor<4>, Tensor<4>, Tensor<2>) {
        let b = self.augmented_batch(idx, contrast, &[], device, false);
        (b.s0, b.s1, b.m)
    }

    /// As [`Pairs::batch`], with the samples' negatives (scaled by the same
    /// contrast factor as their sample) when the pairs have them.
    pub fn batch_with_negatives(
        &self,
        idx: &[usize],
        contrast: Option<((f32, f32), &mut ChaCha8Rng)>,
        device: &Device,
    ) -> Batch {
        self.augmented_batch(idx, contrast, &[], device, true)
    }

    /// As [`Pairs::batch_with_negatives`] (negatives only when
    /// `with_negatives`), with the samples whose `mirrored` flag is set
    /// mirrored left to right: their states and negatives column by column
    /// ([`mirror_state`]) and their cuts by
    /// [`crate::core::manipulation::Manipulation::mirrored`] (the normalised
    /// parameters it negates change sign, which is the mirrored cut when
    /// their ranges are symmetric about 0). Flags past the end of
    /// `mirrored` count as unset.
    pub fn augmented_batch(
        &self,
        idx: &[usize],
        contrast: Option<((f32, f32), &mut ChaCha8Rng)>,
        mirrored: &[bool],
        device: &Device,
        with_negatives: bool,
    ) -> Batch {
        let n = self.state_len();
        let (h, w) = (self.height, self.width);
        let mut s0 = Vec::with_capacity(idx.len() * n);
        let mut s1 = Vec::with_capacity(idx.len() * n);
        let mut m = Vec::with_capacity(idx.len() * MANIPULATION_DIM);
        let mut factors = Vec::with_capacity(idx.len());
        let mut contrast = contrast;
        let flip = |i: usize| mirrored.get(i).copied().unwrap_or(false);
        for (i, &k) in idx.iter().enumerate() {
            let (a, b) = (s0.len(), s1.len());
            s0.extend_from_slice(self.pre_state(k));
            s1.extend_from_slice(self.post_state(k));
            let cut = &self.manipulation[k * MANIPULATION_DIM..(k + 1) * MANIPULATION_DIM];
            if flip(i) {
                mirror_state(&mut s0[a..], w);
                mirror_state(&mut s1[b..], w);
                m.extend(cut.iter().zip(MIRROR_NEGATES).map(|(v, neg)| if neg { -v } else { *v }));
            } else {
                m.extend_from_slice(cut);
            }
            if let Some(((lo, hi), rng)) = contrast.as_mut() {
                let factor = if *hi > *lo { rng.random_range(*lo..=*hi) } else { *lo };
                random_contrast(&mut s0[a..a + 3 * h * w], factor);
                random_contrast(&mut s1[b..b + 3 * h * w], factor);
                factors.push(Some(factor));
            } else {
                factors.push(None);
            }
        }
        let b = idx.len();
        let negatives = match self.negatives.as_ref().filter(|_| with_negatives) {
            None => Vec::new(),
            Some(neg) => (0..neg.per_sample)
                .map(|j| {
                    let mut states = Vec::with_capacity(b * n);
                    let mut valid = Vec::with_capacity(b);
                    for (i, (&k, factor)) in idx.iter().zip(&factors).enumerate() {
                        let at = states.len();
                        let ok = neg.append_state(k, j, &mut states);
                        if flip(i) {
                            mirror_state(&mut states[at..], w);
                        }
                        if let Some(f) = factor {
                            random_contrast(&mut states[at..at + 3 * h * w], *f);
                        }
                        valid.push(if ok { 1.0f32 } else { 0.0 });
                    }
                    (
                        Tensor::from_data(TensorData::new(states, [b, STATE_CHANNELS, h, w]), device),
                        Tensor::from_data(TensorData::new(valid, [b]), device),
                    )
                })
                .collect(),
        };
        Batch {
            s0: Tensor::from_data(TensorData::new(s0, [b, STATE_CHANNELS, h, w]), device),
            s1: Tensor::from_data(TensorData::new(s1, [b, STATE_CHANNELS, h, w]), device),
            m: Tensor::from_data(TensorData::new(m, [b, MANIPULATION_DIM]), device),
            negatives,
        }
    }

    /// Replaces each post-state by the mean of it and its sample's outcomes
    /// in `spread` that could be made (see `TrainConfig::expected_targets`).
    /// `spread` must cover every sample of the pairs, first to last; the
    /// number of outcomes averaged in is returned.
    pub fn expect_targets(&mut self, spread: &NegativeStates) -> Result<usize, OutcomesMismatch> {
        let n = self.len();
        if spread.ids.len() < n || spread.ids[..n] != self.ids[..] {
            return Err(OutcomesMismatch::TargetsCover { covered: spread.ids.len(), trained: n });
        }
        if spread.state_len != self.state_len() {
            return Err(OutcomesMismatch::TargetsStateLen { got: spread.state_len, pairs: self.state_len() });
        }
        let s = self.state_len();
        let mut averaged = 0;
        let mut state = Vec::with_capacity(s);
        for k in 0..n {
            let post = &mut self.post[k * s..(k + 1) * s];
            let mut sum: Vec<f64> = post.iter().map(|v| f64::from(*v)).collect();
            let mut count = 1usize;
            for j in 0..spread.per_sample {
                state.clear();
                if spread.append_state(k, j, &mut state) {
                    for (a, v) in sum.iter_mut().zip(&state) {
                        *a += f64::from(*v);
                    }
                    count += 1;
                }
            }
            for (p, a) in post.iter_mut().zip(&sum) {
                *p = (a / count as f64) as f32;
            }
            averaged += count - 1;
        }
        Ok(averaged)
    }

    /// Attaches `negatives` (made for the first samples of the same split):
    /// the pairs are cut to the samples that have them, which must be the
    /// pairs' first samples, in order.
    pub fn attach_negatives(&mut self, negatives: NegativeStates) -> Result<(), OutcomesMismatch> {
        let n = negatives.ids.len();
        if n > self.len() || self.ids[..n] != negatives.ids[..] {
            return Err(OutcomesMismatch::NegativesNotFirst { n });
        }
        if negatives.state_len != self.state_len() {
            return Err(OutcomesMismatch::NegativesStateLen {
                got: negatives.state_len,
                pairs: self.state_len(),
            });
        }
        let s = self.state_len();
        self.pre.truncate(n * s);
        self.post.truncate(n * s);
        self.manipulation.truncate(n * MANIPULATION_DIM);
        self.ids.truncate(n);
        self.earlier_cuts.truncate(n);
        self.negatives = Some(negatives);
        Ok(())
    }
}

/// Simulated outcomes (negatives, expected-outcome targets) that do not fit
/// the pairs they are given to.
#[derive(Clone, Debug, PartialEq, thiserror::Error)]
#[non_exhaustive]
pub enum OutcomesMismatch {
    /// The expected-outcome targets do not cover the samples trained on.
    #[error(
        "the expected-outcome targets cover {covered} samples, not the {trained} trained on (first to last): make them with `mandoline negatives --limit {trained}` or more"
    )]
    TargetsCover {
        /// Samples the targets cover.
        covered: usize,
        /// Samples trained on.
        trained: usize,
    },
    /// The targets' states are of another size than the pairs'.
    #[error("states hold {got} values, the pairs' {pairs}")]
    TargetsStateLen {
        /// Values in a target state.
        got: usize,
        /// Values in a pair's state.
        pairs: usize,
    },
    /// The negatives are not for the split's first samples.
    #[error(
        "the negatives are for {n} samples that are not the first {n} of the split: make them from this data set's split"
    )]
    NegativesNotFirst {
        /// Samples the negatives are for.
        n: usize,
    },
    /// The negatives' states are of another size than the pairs'.
    #[error("negative states hold {got} values, the pairs' {pairs}")]
    NegativesStateLen {
        /// Values in a negative state.
        got: usize,
        /// Values in a pair's state.
        pairs: usize,
    },
}

impl OutcomesMismatch {
    /// The exit code of a command that this error stops ([`ExitKind`]).
    pub fn exit_kind(&self) -> ExitKind {
        match self {
            Self::TargetsCover { .. }
            | Self::TargetsStateLen { .. }
            | Self::NegativesNotFirst { .. }
            | Self::NegativesStateLen { .. } => ExitKind::BadInput,
        }
    }
}

/// Mirrors `states` left to right in place: every row of `width` values
/// (of every channel of every state it holds) is reversed, so column `j`
/// becomes column `width - 1 - j`.
pub fn mirror_state(states: &mut [f32], width: usize) {
    if width > 0 {
        states.chunks_exact_mut(width).for_each(<[f32]>::reverse);
    }
}

/// Scales `rgb` (the colour planes of one state) about its mean by `factor`,
/// clamped to `[0, 1]`.
pub fn random_contrast(rgb: &mut [f32], factor: f32) {
    if rgb.is_empty() {
        return;
    }
    let mean = rgb.iter().sum::<f32>() / rgb.len() as f32;
    for v in rgb {
        *v = ((*v - mean) * factor + mean).clamp(0.0, 1.0);
    }
}

/// The order of training samples in `epoch`: a permutation seeded by the
/// run's seed and the epoch, so a resumed run sees the batches an
/// uninterrupted one would.
pub fn epoch_order(len: usize, seed: u64, epoch: u64) -> Vec<usize> {
    let mut order: Vec<usize> = (0..len).collect();
    let mut rng = ChaCha8Rng::seed_from_u64(crate::engine::dataset::splitmix(
        seed ^ crate::engine::dataset::splitmix(epoch),
    ));
    order.shuffle(&mut rng);
    order
}

/// The samples of training step `step` (0-based) with batch size `batch`:
/// consecutive slices of each epoch's permutation; the last partial batch
/// of an epoch is dropped.
pub fn step_batch(len: usize, batch: usize, seed: u64, step: u64) -> (u64, Vec<usize>) {
    let per_epoch = (len / batch).max(1) as u64;
    let epoch = step / per_epoch;
    let k = (step % per_epoch) as usize;
    let order = epoch_order(len, seed, epoch);
    let end = ((k + 1) * batch).min(len);
    (epoch, order[k * batch..end].to_vec())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn frames_downsample_by_whole_factors_only() {
        let mut f = Frame::blank(4, 8);
        f.rgb.iter_mut().enumerate().for_each(|(i, v)| *v = (i % 256) as u8);
        f.depth.iter_mut().for_each(|d| *d = 1.5);
        let d = DepthRange::new();
        let s = frame_to_state(&f, 2, 4, &d).unwrap();
        assert_eq!(s.len(), 4 * 2 * 4);
        // Red of pixels (0,0), (0,1), (1,0), (1,1): bytes 0, 3, 24, 27.
        let expect = (3 + 24 + 27) as f32 / 4.0 / 255.0;
        assert!((s[0] - expect).abs() < 1e-6);
        assert!((s[3 * 8] - d.normalize(1.5)).abs() < 1e-6);
        let e = frame_to_state(&f, 3, 4, &d).unwrap_err();
        assert!(e.to_string().contains("4x8") && e.to_string().contains("3x4"), "{e}");
    }

    #[test]
    fn contrast_keeps_the_mean_and_range() {
        let mut v = vec![0.2, 0.4, 0.6, 0.8];
        random_contrast(&mut v, 1.5);
        assert!((v.iter().sum::<f32>() / 4.0 - 0.5).abs() < 1e-6);
        assert!(v.iter().all(|x| (0.0..=1.0).contains(x)));
        assert!((v[0] - 0.05).abs() < 1e-6);
    }

    #[test]
    fn batches_cover_each_epoch_once() {
        let mut seen: Vec<usize> = (0..5).flat_map(|s| step_batch(80, 16, 3, s).1).collect();
        seen.sort_unstable();
        assert_eq!(seen, (0..80).collect::<Vec<_>>());
        assert_eq!(step_batch(80, 16, 3, 5).0, 1);
        assert_ne!(step_batch(80, 16, 3, 0).1, step_batch(80, 16, 3, 5).1);
    }
}
