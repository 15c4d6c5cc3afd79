//! The learner in the schedule: [`LearnerPlugin`] records the cuts a
//! world makes as training pairs, keeps them in a bounded
//! [`ReplayBuffer`], and trains a [`Learner`] on them on a thread of its
//! own, so that a training step never holds up the physics step.
//!
//! - **Recording.** A pair is the last `FrameCaptured` before a
//!   `RequestCut`, the cut (normalised by the scene's ranges), and the first
//!   `FrameCaptured` after the cut was performed (`CutPerformed`), as a
//!   script's `Capture, Cut, Settle, Capture` makes them. The frames become
//!   states as stored samples do ([`replayed_state`]); each pair's post-state
//!   is also the next pair's pre-state when no capture comes between.
//! - **Training.** Each update, when the worker is idle and the buffer
//!   holds at least `min_samples`, the schedule draws the next batch as
//!   `train` draws it (the learner's seeded draws over the buffer's
//!   length), copies its rows and hands them to the worker; the worker's
//!   [`StepReport`]s come back as [`LearnerStepped`] messages. Steps are the
//!   same [`Learner::step`] offline training takes, so the same batches give
//!   the same weights (`tests/learner_plugin.rs`).
//! - **Checkpoints.** Every `checkpoint_every` steps the worker saves the
//!   learner into `<dir>/last/` as `train` does ([`Learner::save`]).
//!
//! - **Weights.** After every step the worker publishes the network in
//!   the [`LearnerWeights`] resource, for a planner of the same app to plan
//!   through.
//!
//! The buffer can be seeded from a data set ([`ReplayBuffer::extend`] with
//! [`Pairs::load`]'s pairs) before the first update.

use super::model::{DepthRange, Network, NetworkConfig};
use super::train::{
    CheckpointInfo, Learner, LossValues, Pairs, StepBatch, StepReport, TrainError, replayed_state,
};
use crate::core::exit::ExitKind;
use crate::core::manipulation::Manipulation;
use crate::engine::capture::FrameCaptured;
use crate::engine::cut::CutPerformed;
use crate::engine::knife::RequestCut;
use crate::engine::render::Frame;
use crate::engine::schedule::{MandolineStep, MandolineSystems};
use crate::engine::stage::ActiveScene;
use bevy_app::{App, Plugin};
use bevy_ecs::prelude::*;
use std::path::PathBuf;
use std::sync::mpsc::{Receiver, Sender, TryRecvError, channel};
use std::sync::{Arc, Mutex};

/// How the plugin records and trains.
#[derive(Clone, Debug)]
pub struct LearnerSettings {
    /// Most pairs the buffer keeps; the oldest go first.
    pub capacity: usize,
    /// Pairs the buffer must hold before the first step.
    pub min_samples: usize,
    /// Steps to take at most (`None`: no end).
    pub max_steps: Option<u64>,
    /// Save the learner into `<dir>/last/` every this many steps.
    pub checkpoint: Option<(PathBuf, u64)>,
    /// The training config as written, for the checkpoints' record.
    pub config_text: String,
    /// Threads of the learner's steps: a rayon pool of its own (`None`:
    /// rayon's global pool, shared with the ray caster). One thread leaves
    /// the other cores to the physics.
    pub threads: Option<usize>,
}

impl Default for LearnerSettings {
    fn default() -> Self {
        Self {
            capacity: 4096,
            min_samples: 16,
            max_steps: None,
            checkpoint: None,
            config_text: String::new(),
            threads: None,
        }
    }
}

/// Trains `learner` on the pairs the world makes (see the module doc).
pub struct LearnerPlugin {
    learner: Mutex<Option<Learner>>,
    settings: LearnerSettings,
}

impl LearnerPlugin {
    /// The plugin for `learner` (fresh, loaded or resumed), with `settings`.
    pub fn new(learner: Learner, settings: LearnerSettings) -> Self {
        Self { learner: Mutex::new(Some(learner)), settings }
    }
}

/// The learner's latest network and its config, published by the worker
/// after each step (and at the start): a copy taken with
/// [`LearnerWeights::latest`] plans through the weights of that moment
/// while training goes on.
#[derive(Resource, Clone, Default)]
pub struct LearnerWeights(Arc<Mutex<Option<(Network, NetworkConfig, u64)>>>);

impl LearnerWeights {
    /// The latest network and its config (`None` before the worker
    /// started).
    pub fn latest(&self) -> Option<(Network, NetworkConfig)> {
        self.0.lock().ok()?.as_ref().map(|(n, c, _)| (n.clone(), c.clone()))
    }

    /// The step of the latest weights.
    pub fn step(&self) -> Option<u64> {
        self.0.lock().ok()?.as_ref().map(|(_, _, s)| *s)
    }

    fn publish(&self, learner: &Learner) {
        if let Ok(mut w) = self.0.lock() {
            *w = Some((learner.model().clone(), learner.network().clone(), learner.steps()));
        }
    }
}

/// One training step was taken.
#[derive(Message, Clone, Copy, Debug)]
pub struct LearnerStepped {
    /// Steps taken, this one included.
    pub step: u64,
    /// The batch's losses, before the update.
    pub loss: LossValues,
    /// Wall time of the step on the worker, seconds.
    pub seconds: f64,
    /// Pairs in the buffer when its batch was drawn.
    pub samples: usize,
}

/// The training pairs recorded so far, at most `capacity` (the oldest are
/// replaced first), as the network sees them.
#[derive(Resource, Clone, Debug)]
pub struct ReplayBuffer {
    pairs: Pairs,
    capacity: usize,
    /// Where the next pair goes once the buffer is full.
    next: usize,
    /// Pairs recorded ever (ids of recorded pairs).
    recorded: u64,
}

impl ReplayBuffer {
    /// An empty buffer of `h x w` states holding at most `capacity` pairs.
    pub fn new(h: usize, w: usize, capacity: usize) -> Self {
        Self {
            pairs: Pairs { height: h, width: w, ..Default::default() },
            capacity: capacity.max(1),
            next: 0,
            recorded: 0,
        }
    }

    /// Pairs held.
    pub fn len(&self) -> usize {
        self.pairs.len()
    }

    /// Whether it holds none.
    pub fn is_empty(&self) -> bool {
        self.pairs.is_empty()
    }

    /// The pairs held (in slot order, not the order recorded once full).
    pub fn pairs(&self) -> &Pairs {
        &self.pairs
    }

    /// Pairs recorded since the buffer was made (more than it holds once full).
    pub fn recorded(&self) -> u64 {
        self.recorded
    }

    /// Adds one pair: flat `[4, h, w]` states before and after, the
    /// normalised cut, an id and the cuts made before it. Fails when a
    /// state has another size than the buffer's.
    pub fn push(
        &mut self,
        pre: &[f32],
        post: &[f32],
        m: [f32; 8],
        id: u64,
        earlier: u32,
    ) -> Result<(), ReplayError> {
        let n = 4 * self.pairs.height * self.pairs.width;
        for got in [pre.len(), post.len()] {
            if got != n {
                return Err(ReplayError::Size { got, want: n, h: self.pairs.height, w: self.pairs.width });
            }
        }
        self.recorded += 1;
        if self.pairs.len() < self.capacity {
            self.pairs.pre.extend_from_slice(pre);
            self.pairs.post.extend_from_slice(post);
            self.pairs.manipulation.extend_from_slice(&m);
            self.pairs.ids.push(id);
            self.pairs.earlier_cuts.push(earlier);
            return Ok(());
        }
        let k = self.next;
        self.pairs.pre[k * n..(k + 1) * n].copy_from_slice(pre);
        self.pairs.post[k * n..(k + 1) * n].copy_from_slice(post);
        self.pairs.manipulation[k * 8..(k + 1) * 8].copy_from_slice(&m);
        self.pairs.ids[k] = id;
        self.pairs.earlier_cuts[k] = earlier;
        self.next = (k + 1) % self.capacity;
        Ok(())
    }

    /// Adds every pair of `pairs` (a data set's split, say), in order, with
    /// their ids and earlier cuts.
    pub fn extend(&mut self, pairs: &Pairs) -> Result<(), ReplayError> {
        let n = 4 * pairs.height * pairs.width;
        for k in 0..pairs.len() {
            let m: [f32; 8] = std::array::from_fn(|i| pairs.manipulation[k * 8 + i]);
            let (pre, post) = (&pairs.pre[k * n..(k + 1) * n], &pairs.post[k * n..(k + 1) * n]);
            self.push(pre, post, m, pairs.ids[k], pairs.earlier_cuts[k])?;
        }
        Ok(())
    }

    /// Rows `indices`, copied, in that order.
    fn rows(&self, indices: &[usize]) -> Pairs {
        let p = &self.pairs;
        let n = 4 * p.height * p.width;
        let mut out = Pairs { height: p.height, width: p.width, ..Default::default() };
        for &k in indices {
            out.pre.extend_from_slice(&p.pre[k * n..(k + 1) * n]);
            out.post.extend_from_slice(&p.post[k * n..(k + 1) * n]);
            out.manipulation.extend_from_slice(&p.manipulation[k * 8..(k + 1) * 8]);
            out.ids.push(p.ids[k]);
            out.earlier_cuts.push(p.earlier_cuts[k]);
        }
        out
    }
}

/// Why a pair could not go into the [`ReplayBuffer`].
#[derive(Debug, thiserror::Error)]
pub enum ReplayError {
    /// A state has another size than the buffer's.
    #[error(
        "a pair's state holds {got} values, the buffer's {h}x{w} states {want}: give states at the network's size"
    )]
    Size {
        /// Values given.
        got: usize,
        /// Values of a `[4, h, w]` state.
        want: usize,
        /// The buffer's rows.
        h: usize,
        /// Its columns.
        w: usize,
    },
    /// A frame could not be made into a state.
    #[error(transparent)]
    State(#[from] TrainError),
}

impl ReplayError {
    /// The exit code of a command that this error stops ([`ExitKind`]).
    pub fn exit_kind(&self) -> ExitKind {
        match self {
            Self::Size { .. } => ExitKind::BadInput,
            Self::State(e) => e.exit_kind(),
        }
    }
}

/// Where the learner stands, as the schedule sees it.
#[derive(Resource, Clone, Debug, Default)]
pub struct LearnerStatus {
    /// Steps the worker has reported.
    pub steps: u64,
    /// The last step's losses.
    pub last_loss: Option<LossValues>,
    /// Frames that could not be made into states, and cuts recorded with
    /// no frame before them (counted, not hidden).
    pub skipped: u64,
    /// The error that stopped the worker, if one did.
    pub failed: Option<String>,
}

/// The recorder's state between updates.
#[derive(Resource, Default)]
struct Recorder {
    last: Option<Arc<Frame>>,
    /// The frame before the requested cut, the cut and its index.
    requested: Option<(Arc<Frame>, Manipulation, u32)>,
    /// The requested cut was performed: the next capture is its outcome.
    performed: bool,
}

/// The network's view of frames: size and depth range.
#[derive(Resource, Clone)]
struct StateView {
    size: [usize; 2],
    depth: DepthRange,
}

/// A step's batch, sent to the worker.
struct Job {
    pairs: Pairs,
    samples: usize,
}

/// The schedule's side of the worker thread.
#[derive(Resource)]
struct Worker {
    jobs: Option<Sender<Job>>,
    /// Behind a mutex so that the resource is `Sync`; only the schedule reads it.
    reports: Mutex<Receiver<(Result<StepReport, TrainError>, usize)>>,
    thread: Option<std::thread::JoinHandle<Learner>>,
    busy: bool,
    sent: u64,
    rng: super::train::StepRng,
    batch_size: usize,
    settings: LearnerSettings,
}

impl Drop for Worker {
    /// Ends the worker's loop (its job channel closes) and waits for its
    /// current step, so that no training thread outlives the app.
    fn drop(&mut self) {
        self.jobs = None;
        if let Some(thread) = self.thread.take()
            && thread.join().is_err()
        {
            tracing::error!("the learner's thread panicked");
        }
    }
}

impl Plugin for LearnerPlugin {
    fn build(&self, app: &mut App) {
        let Some(learner) = self.learner.lock().ok().and_then(|mut l| l.take()) else {
            tracing::error!("LearnerPlugin was built twice: its learner went to the first app");
            return;
        };
        let [h, w] = learner.network().image_size();
        let view = StateView { size: [h, w], depth: learner.network().depth() };
        let (rng, batch_size, sent) = (learner.rng(), learner.config().batch_size, learner.steps());
        let (jobs, job_rx) = channel::<Job>();
        let (report_tx, reports) = channel();
        let settings = self.settings.clone();
        let weights = LearnerWeights::default();
        weights.publish(&learner);
        let published = weights.clone();
        let pool = match self.settings.threads.map(|n| rayon::ThreadPoolBuilder::new().num_threads(n).build())
        {
            Some(Ok(p)) => Some(p),
            Some(Err(e)) => {
                tracing::error!("the learner's thread pool could not be made: {e}");
                None
            }
            None => None,
        };
        let thread = std::thread::Builder::new()
            .name("mandoline-learner".into())
            .spawn(move || match pool {
                Some(p) => p.install(|| work(learner, job_rx, report_tx, settings, published)),
                None => work(learner, job_rx, report_tx, settings, published),
            })
            .ok();
        app.add_message::<LearnerStepped>()
            .insert_resource(ReplayBuffer::new(h, w, self.settings.capacity))
            .insert_resource(view)
            .init_resource::<Recorder>()
            .init_resource::<LearnerStatus>()
            .insert_resource(weights)
            .insert_resource(Worker {
                jobs: Some(jobs),
                reports: Mutex::new(reports),
                thread,
                busy: false,
                sent,
                rng,
                batch_size,
                settings: self.settings.clone(),
            })
            .add_systems(
                MandolineStep,
                (record_pairs, step_learner).chain().after(MandolineSystems::Capture),
            );
    }
}

/// The worker: steps the learner on each job and reports; saves every
/// `checkpoint_every` steps. Returns the learner when the schedule hangs up.
fn work(
    mut learner: Learner,
    jobs: Receiver<Job>,
    reports: Sender<(Result<StepReport, TrainError>, usize)>,
    settings: LearnerSettings,
    weights: LearnerWeights,
) -> Learner {
    for job in jobs {
        let indices: Vec<usize> = (0..job.pairs.len()).collect();
        let mut report = learner.step(StepBatch::new(&job.pairs, &indices));
        if report.is_ok() {
            weights.publish(&learner);
        }
        if let (Ok(r), Some((dir, every))) = (&report, &settings.checkpoint)
            && *every > 0
            && r.step % every == 0
        {
            let info: CheckpointInfo = learner.checkpoint_info(&settings.config_text, None);
            if let Err(e) = learner.save(&dir.join("last"), &info) {
                report = Err(e);
            }
        }
        let failed = report.is_err();
        if reports.send((report, job.samples)).is_err() || failed {
            break;
        }
    }
    learner
}

/// Turns captures around performed cuts into pairs in the buffer.
#[allow(clippy::too_many_arguments)]
fn record_pairs(
    mut frames: MessageReader<FrameCaptured>,
    mut requests: MessageReader<RequestCut>,
    mut performed: MessageReader<CutPerformed>,
    mut recorder: ResMut<Recorder>,
    mut buffer: ResMut<ReplayBuffer>,
    mut status: ResMut<LearnerStatus>,
    view: Res<StateView>,
    scene: Option<Res<ActiveScene>>,
) {
    let [h, w] = view.size;
    for f in frames.read() {
        if recorder.performed
            && let Some((pre, m, _)) = recorder.requested.take()
        {
            recorder.performed = false;
            let ranges = scene.as_ref().map(|s| s.0.file.world.manipulation_ranges).unwrap_or_default();
            let normalised = ranges.normalize(&m).map(|v| v as f32);
            let states = replayed_state(&pre, h, w, &view.depth)
                .and_then(|s0| replayed_state(&f.frame, h, w, &view.depth).map(|s1| (s0, s1)));
            // Recorded pairs are numbered in the order recorded (a data set
            // seeded with `extend` keeps its own ids).
            let id = buffer.recorded();
            let pushed = states
                .map_err(ReplayError::from)
                .and_then(|(s0, s1)| buffer.push(&s0, &s1, normalised, id, 0));
            match pushed {
                Ok(()) => {}
                Err(e) => {
                    status.skipped += 1;
                    tracing::warn!("a recorded pair was left out: {e}");
                }
            }
        }
        recorder.last = Some(f.frame.clone());
    }
    for r in requests.read() {
        match recorder.last.clone() {
            Some(pre) => recorder.requested = Some((pre, r.manipulation, r.cut)),
            None => {
                status.skipped += 1;
                recorder.requested = None;
            }
        }
        recorder.performed = false;
    }
    for c in performed.read() {
        if recorder.requested.as_ref().is_some_and(|(_, _, cut)| *cut == c.cut) {
            recorder.performed = true;
        }
    }
}

/// Reads the worker's reports and hands it the next batch when it is idle.
fn step_learner(
    mut worker: ResMut<Worker>,
    buffer: Res<ReplayBuffer>,
    mut status: ResMut<LearnerStatus>,
    mut stepped: MessageWriter<LearnerStepped>,
) {
    loop {
        let next = match worker.reports.get_mut() {
            Ok(r) => r.try_recv(),
            Err(_) => Err(TryRecvError::Disconnected),
        };
        match next {
            Ok((Ok(r), samples)) => {
                worker.busy = false;
                status.steps = r.step;
                status.last_loss = Some(r.losses);
                stepped.write(LearnerStepped { step: r.step, loss: r.losses, seconds: r.seconds, samples });
            }
            Ok((Err(e), _)) => {
                worker.busy = false;
                tracing::error!("the learner stopped: {e}");
                status.failed = Some(e.to_string());
                worker.jobs = None;
            }
            Err(TryRecvError::Empty) => break,
            Err(TryRecvError::Disconnected) => {
                worker.busy = false;
                worker.jobs = None;
                break;
            }
        }
    }
    let done = worker.settings.max_steps.is_some_and(|m| worker.sent >= m);
    if worker.busy || done || buffer.len() < worker.settings.min_samples.max(1) || worker.jobs.is_none() {
        return;
    }
    let (_, indices) = worker.rng.batch(buffer.len(), worker.batch_size, worker.sent);
    let job = Job { pairs: buffer.rows(&indices), samples: buffer.len() };
    if worker.jobs.as_ref().is_some_and(|j| j.send(job).is_ok()) {
        worker.busy = true;
        worker.sent += 1;
    }
}

/// Stops `world`'s learner worker once its current step is done and hands
/// the learner back (`None` without a [`LearnerPlugin`], or when its thread
/// could not start or panicked).
pub fn take_learner(world: &mut World) -> Option<Learner> {
    let mut worker = world.remove_resource::<Worker>()?;
    worker.jobs = None;
    worker.thread.take()?.join().ok()
}
