//! The steppable learner: a network, its Adam optimiser, the steps taken
//! and the run's seeded draws, one optimisation step at a time.
//!
//! [`super::train`] is a loop over [`Learner::step`]; a host that trains as
//! it goes (a system in a schedule, a background task) owns a [`Learner`]
//! and hands it batches. The learner owns everything it needs (no borrowed
//! data, no data set: each step borrows its batch for the step alone), and
//! it is `Send` and `Sync`, so it can move onto a worker thread or sit in
//! a bevy resource.
//!
//! A step's randomness is a function of the seed and the step index alone
//! ([`StepRng`]): the batch a run draws at step k, the contrast factors and
//! mirror flags of step k, and the learning rate of step k. So a learner
//! resumed from a checkpoint at step k takes the steps the uninterrupted
//! one would have taken, and a hand loop over [`Learner::step`] on the
//! batches of [`Learner::next_batch`] gives `train`'s weights bit for bit.

use super::checkpoint::{Checkpoint, CheckpointInfo, load_model};
use super::data::{Pairs, step_batch};
use super::{LossValues, TrainConfig, TrainError, evaluate_losses, scalar};
use crate::learn::model::{Network, NetworkConfig};
use burn::optim::{AdamConfig, GradientsParams, ModuleOptimizer};
use burn::prelude::*;
use rand_chacha::ChaCha8Rng;
use rand_chacha::rand_core::SeedableRng;
use std::path::Path;
use std::time::Instant;

/// The seeded draws of a run, keyed by (seed, step): each step's batch,
/// contrast factors and mirror flags come from streams of their own, so
/// none depends on how many draws an earlier step made.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct StepRng {
    seed: u64,
}

impl StepRng {
    /// The draws of a run with seed `seed`.
    pub fn new(seed: u64) -> Self {
        Self { seed }
    }

    /// The run's seed.
    pub fn seed(&self) -> u64 {
        self.seed
    }

    /// The batch of step `step` (0-based) from `samples` samples, `batch`
    /// at a time: its epoch and the sample indices ([`step_batch`]).
    pub fn batch(&self, samples: usize, batch: usize, step: u64) -> (u64, Vec<usize>) {
        step_batch(samples, batch, self.seed, step)
    }

    /// The stream of step `step`'s contrast factors.
    pub fn contrast(&self, step: u64) -> ChaCha8Rng {
        ChaCha8Rng::seed_from_u64(crate::engine::dataset::splitmix(self.seed ^ 0xa06 ^ (step << 8)))
    }

    /// Which of the `n` samples of step `step` are mirrored: each with
    /// probability 1/2, from a stream of its own, so that the contrast
    /// factors stay those of a run without mirroring.
    pub fn mirror_flags(&self, step: u64, n: usize) -> Vec<bool> {
        let mut rng = ChaCha8Rng::seed_from_u64(crate::engine::dataset::splitmix(
            self.seed ^ 0x3177_0000 ^ (step << 8),
        ));
        (0..n).map(|_| rand::Rng::random_bool(&mut rng, 0.5)).collect()
    }
}

/// The samples of one step: rows `indices` of `pairs`, in that order,
/// borrowed for the step only.
#[derive(Clone, Copy, Debug)]
pub struct StepBatch<'a> {
    /// The samples the batch is drawn from (a split, or a replay buffer's
    /// contents).
    pub pairs: &'a Pairs,
    /// Which of them, in order.
    pub indices: &'a [usize],
}

impl<'a> StepBatch<'a> {
    /// Rows `indices` of `pairs`.
    pub fn new(pairs: &'a Pairs, indices: &'a [usize]) -> Self {
        Self { pairs, indices }
    }
}

/// What one step did.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct StepReport {
    /// Steps taken, this one included (the step's 1-based index).
    pub step: u64,
    /// The batch's losses, before the update.
    pub losses: LossValues,
    /// The learning rate the update used.
    pub learning_rate: f64,
    /// Wall time of the step (batch assembly, forward, backward, update),
    /// seconds.
    pub seconds: f64,
}

/// A network being trained: its weights, Adam's state, the steps taken and
/// the run's seeded draws, with the training config it follows (its batch
/// size, learning rate and schedule, loss weights and augmentation).
#[derive(Clone)]
pub struct Learner {
    model: Network,
    optimiser: ModuleOptimizer,
    step: u64,
    rng: StepRng,
    config: TrainConfig,
    network: NetworkConfig,
    device: Device,
}

impl std::fmt::Debug for Learner {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Learner")
            .field("network", &self.network.kind())
            .field("step", &self.step)
            .field("rng", &self.rng)
            .field("device", &self.device)
            .finish_non_exhaustive()
    }
}

impl Learner {
    /// A fresh learner at step 0: weights drawn from `cfg.seed` (or those
    /// of `cfg.init_from`, which must hold `network`), a fresh optimiser.
    /// `device` is an autodiff device (`cfg.device.device()?.autodiff()`).
    pub fn new(cfg: &TrainConfig, network: &NetworkConfig, device: &Device) -> Result<Self, TrainError> {
        let model = match &cfg.init_from {
            None => network.init_seeded(device, cfg.seed)?,
            Some(dir) => {
                let (model, config, _) = load_model(dir, device)?;
                if &config != network {
                    return Err(TrainError::Checkpoint {
                        path: dir.clone(),
                        message: "init_from holds a different network than the config asks for: give the same `network` as the model's model.json".into(),
                    });
                }
                tracing::info!(dir = %dir.display(), "starting from the weights of init_from");
                model
            }
        };
        Ok(Self::from_parts(model, AdamConfig::new().init(), 0, cfg, network, device))
    }

    /// The learner saved in checkpoint folder `dir` (one written by
    /// [`Learner::save`]: weights and optimiser state), to go on training
    /// as `cfg` says; `network` must be the network it holds. Also returns
    /// the checkpoint's record.
    pub fn load(
        dir: &Path,
        cfg: &TrainConfig,
        network: &NetworkConfig,
        device: &Device,
    ) -> Result<(Self, CheckpointInfo), TrainError> {
        let ck = Checkpoint { dir: dir.to_path_buf() };
        let (model, optimiser, info) = ck.load_for_training(network, device)?;
        Ok((Self::from_parts(model, optimiser, info.step, cfg, network, device), info))
    }

    /// The learner of run folder `run` at its last checkpoint (`last/`, or
    /// `last.old/` when a save was cut short), as `train` resumes; `None`
    /// when the run has none.
    pub fn resume(
        run: &Path,
        cfg: &TrainConfig,
        network: &NetworkConfig,
        device: &Device,
    ) -> Result<Option<(Self, CheckpointInfo)>, TrainError> {
        let Some(ck) = Checkpoint::find_last(run)? else {
            return Ok(None);
        };
        let (learner, info) = Self::load(&ck.dir, cfg, network, device)?;
        tracing::info!(step = info.step, dir = %ck.dir.display(), "resuming");
        Ok(Some((learner, info)))
    }

    /// A learner of these parts, `step` steps in.
    pub fn from_parts(
        model: Network,
        optimiser: ModuleOptimizer,
        step: u64,
        cfg: &TrainConfig,
        network: &NetworkConfig,
        device: &Device,
    ) -> Self {
        Self {
            model,
            optimiser,
            step,
            rng: StepRng::new(cfg.seed),
            config: cfg.clone(),
            network: network.clone(),
            device: device.clone(),
        }
    }

    /// Writes the weights and the optimiser state into checkpoint folder
    /// `dir` (replacing it only once all is written), with `info`.
    pub fn save(&self, dir: &Path, info: &CheckpointInfo) -> Result<(), TrainError> {
        Checkpoint::save(dir, &self.model, Some(&self.optimiser), &self.network, info)
    }

    /// As [`Learner::save`], the weights only (`train`'s `best/`).
    pub fn save_weights(&self, dir: &Path, info: &CheckpointInfo) -> Result<(), TrainError> {
        Checkpoint::save(dir, &self.model, None, &self.network, info)
    }

    /// The record of a checkpoint at this step: `text` is the training
    /// config as written, `best` the best validation so far.
    pub fn checkpoint_info(&self, text: &str, best: Option<(u64, LossValues)>) -> CheckpointInfo {
        CheckpointInfo::new(&self.config, text, self.step, best)
    }

    /// The batch `train` draws for the next step from a split of `samples`
    /// samples: its epoch and the indices.
    pub fn next_batch(&self, samples: usize) -> (u64, Vec<usize>) {
        self.rng.batch(samples, self.config.batch_size, self.step)
    }

    /// One optimisation step on `batch`: the step's contrast factors and
    /// mirror flags, the losses, one Adam update at the scheduled rate.
    /// A non-finite loss is an error ([`TrainError::NonFinite`]) after the
    /// update, which is then taken: go back to the last checkpoint.
    pub fn step(&mut self, batch: StepBatch<'_>) -> Result<StepReport, TrainError> {
        let t0 = Instant::now();
        check_batch(&batch, &self.network)?;
        let cfg = &self.config;
        let mut contrast_rng = self.rng.contrast(self.step);
        let contrast = ((cfg.contrast.0 as f32, cfg.contrast.1 as f32), &mut contrast_rng);
        let n = batch.indices.len();
        let mirrored = if cfg.mirror { self.rng.mirror_flags(self.step, n) } else { vec![false; n] };
        // Negatives cost a step time only where their loss is on.
        let with_negatives = cfg.loss_weights.margin_negatives > 0.0;
        let b = batch.pairs.augmented_batch(
            batch.indices,
            Some(contrast),
            &mirrored,
            &self.device,
            with_negatives,
        );
        let l = self.model.losses_with_negatives(b.s0, b.s1, b.m, &b.negatives, &cfg.loss_weights);
        let grads = GradientsParams::from_grads(l.total.backward(), &self.model);
        let learning_rate = cfg.lr_schedule.rate(cfg.learning_rate, self.step, cfg.max_steps);
        self.model = self.optimiser.step(learning_rate, self.model.clone(), grads);
        self.step += 1;
        let losses = LossValues {
            loss_s: scalar(l.loss_s),
            loss_c: scalar(l.loss_c),
            loss_r: scalar(l.loss_r),
            total: scalar(l.total),
        };
        if !losses.total.is_finite() {
            return Err(TrainError::NonFinite { step: self.step, value: losses.total });
        }
        Ok(StepReport { step: self.step, losses, learning_rate, seconds: t0.elapsed().as_secs_f64() })
    }

    /// The losses of the current weights on every sample of `pairs` (no
    /// augmentation, no gradients), a batch at a time.
    pub fn evaluate(&self, pairs: &Pairs) -> LossValues {
        evaluate_losses(&self.model, pairs, self.config.batch_size, &self.config.loss_weights, &self.device)
    }

    /// Steps taken.
    pub fn steps(&self) -> u64 {
        self.step
    }

    /// The network being trained (on the autodiff device; `.valid()` for
    /// inference without gradients).
    pub fn model(&self) -> &Network {
        &self.model
    }

    /// Its config.
    pub fn network(&self) -> &NetworkConfig {
        &self.network
    }

    /// The training config it follows.
    pub fn config(&self) -> &TrainConfig {
        &self.config
    }

    /// The run's seeded draws.
    pub fn rng(&self) -> StepRng {
        self.rng
    }

    /// The device it trains on.
    pub fn device(&self) -> &Device {
        &self.device
    }

    /// Its parts: the network, the optimiser and the steps taken.
    pub fn into_parts(self) -> (Network, ModuleOptimizer, u64) {
        (self.model, self.optimiser, self.step)
    }
}

/// Refuses a batch that is empty, names a sample `pairs` does not hold,
/// or holds states of another size than the network takes.
fn check_batch(batch: &StepBatch<'_>, network: &NetworkConfig) -> Result<(), TrainError> {
    let samples = batch.pairs.len();
    if batch.indices.is_empty() {
        return Err(TrainError::BadBatch { index: None, samples });
    }
    if let Some(&index) = batch.indices.iter().find(|&&k| k >= samples) {
        return Err(TrainError::BadBatch { index: Some(index), samples });
    }
    let [h, w] = network.image_size();
    if (batch.pairs.height, batch.pairs.width) != (h, w) {
        return Err(TrainError::Resolution { data: (batch.pairs.height, batch.pairs.width), model: (h, w) });
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    fn assert_send_sync<T: Send + Sync + 'static>() {}

    #[test]
    fn a_learner_can_move_to_another_thread_and_be_a_resource() {
        assert_send_sync::<Learner>();
        assert_send_sync::<StepReport>();
    }

    #[test]
    fn the_draws_depend_on_the_seed_and_step_alone() {
        let rng = StepRng::new(7);
        assert_eq!(rng.batch(80, 16, 3), step_batch(80, 16, 7, 3));
        assert_eq!(rng.mirror_flags(4, 16), StepRng::new(7).mirror_flags(4, 16));
        assert_ne!(rng.mirror_flags(4, 16), rng.mirror_flags(5, 16));
        let draw = |mut r: ChaCha8Rng| rand::Rng::random::<u64>(&mut r);
        assert_eq!(draw(rng.contrast(2)), draw(StepRng::new(7).contrast(2)));
        assert_ne!(draw(rng.contrast(2)), draw(rng.contrast(3)));
    }
}
