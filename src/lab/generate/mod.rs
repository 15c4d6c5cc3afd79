//! Data-set generation: drawing samples, making them in the simulator,
//! writing shards, and replaying a sample's world to branch other cuts
//! from it (the what-if replays of negatives, distractors and sim-cem).

mod plugin;

pub use plugin::{DatasetPlugin, GenerateFailure, GenerateFinished, GenerateStepError, RequestGenerate};

use crate::core::exit::ExitKind;
use crate::core::files::{is_temporary_name, write_atomic};
use crate::core::manipulation::{
    CutChecker, FragmentView, Infeasible, InfeasibleKind, Manipulation, Range, plan_cut,
};
use crate::core::mesh::Shape;
use crate::core::scene::{BoardPose, IngredientSpec, Rgb, Scene, SceneFile};
use crate::engine::capture::{CaptureSettings, preview};
use crate::engine::dataset::{
    ColourRange, DatasetError, EncodeError, FORMAT, GenerateConfig, Kind, Manifest, Sample, SampleMeta,
    ShardInfo, ShardReader, Split, draw_seed, encode_shard, plan_shards, read_info, sha256_hex,
};
use crate::engine::physics::PhysicsHealth;
use crate::engine::render::{Frame, Lighting, Renderer, RendererChoice, create_renderer};
use crate::engine::run::SceneRun;
use crate::engine::run::what_if::WhatIf;
use crate::engine::script::ScriptError;
use glam::DVec3;
use image::RgbImage;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use std::collections::BTreeMap;
use std::path::PathBuf;
use std::sync::Mutex;
use std::sync::atomic::{AtomicU64, Ordering};

/// Which part of the data set this run makes: shard job `index` of `count`.
/// The shard files are divided into `count` contiguous groups; this run
/// makes group `index`.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct ShardSelection {
    /// 0-based job index.
    pub index: u64,
    /// Number of jobs.
    pub count: u64,
}

impl Default for ShardSelection {
    fn default() -> Self {
        Self { index: 0, count: 1 }
    }
}

impl std::str::FromStr for ShardSelection {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, String> {
        let (i, n) = s.split_once('/').ok_or_else(|| format!("{s:?} is not I/N (for example 0/4)"))?;
        let index: u64 = i.trim().parse().map_err(|_| format!("{i:?} in {s:?} is not a shard index"))?;
        let count: u64 = n.trim().parse().map_err(|_| format!("{n:?} in {s:?} is not a shard count"))?;
        if count == 0 || index >= count {
            return Err(format!(
                "shard {index}/{count}: the index must be in 0..{count}, and the count at least 1"
            ));
        }
        Ok(Self { index, count })
    }
}

/// How to run a generation.
#[derive(Clone, Debug)]
pub struct GenerateOptions {
    /// Output folder.
    pub out_dir: PathBuf,
    /// Worker threads (each with its own world and renderer).
    pub jobs: usize,
    /// Which shard files to make.
    pub shard: ShardSelection,
    /// Renderer for the captures.
    pub renderer: RendererChoice,
    /// Samples shown in the preview image (0: no preview).
    pub preview_samples: usize,
}

/// Progress after each sample.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Progress {
    /// Sample ids finished (stored or given up) by this run.
    pub done: u64,
    /// Sample ids this run makes (excluding resumed shards).
    pub total: u64,
    /// Rejected draws so far.
    pub rejected: u64,
}

/// What a generation did.
#[derive(Clone, Debug, PartialEq)]
pub struct GenerateReport {
    /// Samples stored by this run.
    pub accepted: u64,
    /// Sample ids that failed every draw (not stored).
    pub missing: u64,
    /// Rejected draws by reason (each was redrawn).
    pub rejected: BTreeMap<DrawKind, u64>,
    /// Stored samples in whose draw a piece was lifted back out of the
    /// board, and the number of such corrections in all.
    pub depenetrated: (u64, u64),
    /// Shards this run found complete and kept.
    pub resumed_shards: u64,
    /// Shards this run wrote.
    pub written_shards: u64,
    /// Wall time, seconds.
    pub seconds: f64,
    /// The renderer used.
    pub renderer: String,
    /// Kept shards whose sidecar names another renderer than this run's,
    /// counted by that renderer. Renderers (and wgpu's GL and Vulkan
    /// backends of one driver) can differ in a few bytes, so such a data set
    /// is not byte for byte the one a single run makes.
    pub kept_other_renderer: BTreeMap<String, u64>,
    /// The preview image, if one was made.
    pub preview: Option<PathBuf>,
}

impl GenerateReport {
    /// Counts a shard this run wrote.
    fn add_written(&mut self, info: ShardInfo) {
        self.accepted += info.stored;
        self.missing += info.missing.len() as u64;
        self.written_shards += 1;
    }

    /// Stored samples per second of wall time.
    pub fn samples_per_second(&self) -> f64 {
        if self.seconds > 0.0 { self.accepted as f64 / self.seconds } else { 0.0 }
    }
}

/// Why a draw of a sample (or a replay of one) gave no sample. Each
/// rejected draw is counted by its [`DrawError::kind`] in the report and
/// the shard's sidecar, and drawn again.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum DrawError {
    /// The drawn ingredient could not be written down for the metadata.
    #[error("cannot describe the ingredient: {0}")]
    Describe(#[source] ron::Error),
    /// The drawn ingredient does not fit on the board.
    #[error("ingredient does not fit on the board")]
    DoesNotFit(#[source] crate::core::scene::SceneError),
    /// No feasible cut for an earlier (unrecorded) cut.
    #[error("no feasible earlier cut")]
    NoEarlierCut,
    /// The knife rejected an earlier cut.
    #[error("earlier cut rejected")]
    EarlierCutRejected(#[source] Infeasible),
    /// An earlier cut would leave a sliver or crumb.
    #[error("earlier cut refused")]
    EarlierCutRefused,
    /// No feasible cut for the recorded cut.
    #[error("no feasible cut")]
    NoCut,
    /// The knife rejected the recorded cut.
    #[error("cut rejected")]
    CutRejected(#[source] Infeasible),
    /// The recorded cut would leave a sliver or crumb.
    #[error("cut refused (a sliver or crumb)")]
    CutRefused,
    /// A capture failed.
    #[error("capture failed: {0}")]
    Capture(#[source] ScriptError),
    /// A pose or velocity became NaN or infinite.
    #[error("physics: non-finite pose or velocity")]
    NonFinite,
    /// A piece moved faster than `physics.max_speed`.
    #[error("physics: exploding velocity")]
    TooFast,
    /// A piece left the board.
    #[error("a piece left the board")]
    LeftBoard,
    /// A piece sank into the board.
    #[error("physics: a piece inside the board")]
    InsideBoard,
    /// A piece's vertices span no volume: it has no collider.
    #[error("physics: degenerate piece")]
    Degenerate,
    /// The pieces' volumes do not add up to the volume cut.
    #[error("volume not conserved")]
    VolumeNotConserved,
    /// A replay made another number of earlier cuts than the sample
    /// records.
    #[error(
        "replay of sample {id} made {made} earlier cuts, the sample records {recorded}: the data set was made with another config or version"
    )]
    ReplayMismatch {
        /// The sample id.
        id: u64,
        /// Earlier cuts the replay made.
        made: u32,
        /// Earlier cuts the sample records.
        recorded: u32,
    },
    /// A cut of a replayed sequence cannot be made.
    #[error("cut {cut:?} of the sequence cannot be made: {source}")]
    SequenceCut {
        /// The cut.
        cut: Manipulation,
        /// Why.
        #[source]
        source: Infeasible,
    },
    /// The sample's recorded cut failed in a goal's replay.
    #[error("the recorded cut failed: {0}")]
    RecordedCut(#[source] Infeasible),
    /// No feasible further cut for a goal of several cuts.
    #[error("no feasible further cut for the goal")]
    NoGoalCut,
    /// A further cut of a goal failed.
    #[error("a goal cut failed: {0}")]
    GoalCut(#[source] Infeasible),
    /// A further cut of a goal would leave a sliver or crumb.
    #[error("a goal cut was refused")]
    GoalCutRefused,
    /// A replayed world could not be copied or put back.
    #[error("cannot branch the replayed world: {0}")]
    Snapshot(#[source] crate::engine::run::SnapshotError),
}

impl DrawError {
    /// The exit code of a command that this error stops ([`ExitKind`]).
    pub fn exit_kind(&self) -> ExitKind {
        match self {
            Self::DoesNotFit(e) => e.exit_kind(),
            // A draw that fails is a sample left out; replayed for an
            // evaluation, a world that does not replay is a failure.
            Self::Describe(_)
            | Self::NoEarlierCut
            | Self::EarlierCutRejected(_)
            | Self::EarlierCutRefused
            | Self::NoCut
            | Self::CutRejected(_)
            | Self::CutRefused
            | Self::Capture(_)
            | Self::NonFinite
            | Self::TooFast
            | Self::LeftBoard
            | Self::InsideBoard
            | Self::Degenerate
            | Self::VolumeNotConserved
            | Self::ReplayMismatch { .. }
            | Self::SequenceCut { .. }
            | Self::RecordedCut(_)
            | Self::NoGoalCut
            | Self::GoalCut(_)
            | Self::GoalCutRefused
            | Self::Snapshot(_) => ExitKind::Failed,
        }
    }
}

crate::core::kind::kinds! {
    /// The kind of a [`DrawError`], for counting rejected draws
    /// ([`GenerateReport::rejected`], the sidecars' `rejected`).
    pub enum DrawKind {
        /// [`DrawError::Describe`].
        Describe => "cannot describe the ingredient",
        /// [`DrawError::DoesNotFit`].
        DoesNotFit => "ingredient does not fit on the board",
        /// [`DrawError::NoEarlierCut`].
        NoEarlierCut => "no feasible earlier cut",
        /// [`DrawError::EarlierCutRejected`].
        EarlierCutRejected => "earlier cut rejected",
        /// [`DrawError::EarlierCutRefused`].
        EarlierCutRefused => "earlier cut refused",
        /// [`DrawError::NoCut`].
        NoCut => "no feasible cut",
        /// [`DrawError::CutRejected`].
        CutRejected => "cut rejected",
        /// [`DrawError::CutRefused`].
        CutRefused => "cut refused (a sliver or crumb)",
        /// [`DrawError::Capture`].
        Capture => "capture failed",
        /// [`DrawError::NonFinite`].
        NonFinite => "physics: non-finite pose or velocity",
        /// [`DrawError::TooFast`].
        TooFast => "physics: exploding velocity",
        /// [`DrawError::LeftBoard`].
        LeftBoard => "a piece left the board",
        /// [`DrawError::InsideBoard`].
        InsideBoard => "physics: a piece inside the board",
        /// [`DrawError::Degenerate`].
        Degenerate => "physics: degenerate piece",
        /// [`DrawError::VolumeNotConserved`].
        VolumeNotConserved => "volume not conserved",
        /// [`DrawError::ReplayMismatch`].
        ReplayMismatch => "replay does not match the sample",
        /// [`DrawError::SequenceCut`].
        SequenceCut => "a cut of the sequence cannot be made",
        /// [`DrawError::RecordedCut`].
        RecordedCut => "the recorded cut failed",
        /// [`DrawError::NoGoalCut`].
        NoGoalCut => "no feasible further cut for the goal",
        /// [`DrawError::GoalCut`].
        GoalCut => "a goal cut failed",
        /// [`DrawError::GoalCutRefused`].
        GoalCutRefused => "a goal cut was refused",
        /// [`DrawError::Snapshot`].
        Snapshot => "cannot branch the replayed world",
    }
}

impl DrawError {
    /// A stable name for counting: the message without its details (the
    /// keys of [`GenerateReport::rejected`] and the sidecars' `rejected`).
    pub fn kind(&self) -> DrawKind {
        match self {
            Self::Describe(_) => DrawKind::Describe,
            Self::DoesNotFit(_) => DrawKind::DoesNotFit,
            Self::NoEarlierCut => DrawKind::NoEarlierCut,
            Self::EarlierCutRejected(_) => DrawKind::EarlierCutRejected,
            Self::EarlierCutRefused => DrawKind::EarlierCutRefused,
            Self::NoCut => DrawKind::NoCut,
            Self::CutRejected(_) => DrawKind::CutRejected,
            Self::CutRefused => DrawKind::CutRefused,
            Self::Capture(_) => DrawKind::Capture,
            Self::NonFinite => DrawKind::NonFinite,
            Self::TooFast => DrawKind::TooFast,
            Self::LeftBoard => DrawKind::LeftBoard,
            Self::InsideBoard => DrawKind::InsideBoard,
            Self::Degenerate => DrawKind::Degenerate,
            Self::VolumeNotConserved => DrawKind::VolumeNotConserved,
            Self::ReplayMismatch { .. } => DrawKind::ReplayMismatch,
            Self::SequenceCut { .. } => DrawKind::SequenceCut,
            Self::RecordedCut(_) => DrawKind::RecordedCut,
            Self::NoGoalCut => DrawKind::NoGoalCut,
            Self::GoalCut(_) => DrawKind::GoalCut,
            Self::GoalCutRefused => DrawKind::GoalCutRefused,
            Self::Snapshot(_) => DrawKind::Snapshot,
        }
    }
}

fn uniform(rng: &mut ChaCha8Rng, r: Range) -> f64 {
    if r.1 > r.0 { rng.random_range(r.0..=r.1) } else { r.0 }
}

/// Draws the ingredient of one sample.
fn draw_ingredient(cfg: &GenerateConfig, rng: &mut ChaCha8Rng) -> IngredientSpec {
    let i = &cfg.ingredients;
    let kind = i.kinds[rng.random_range(0..i.kinds.len())];
    let length = uniform(rng, i.length);
    let radius = uniform(rng, i.radius).min(0.45 * length);
    let cross = uniform(rng, i.cross_fraction);
    let shape = match kind {
        Kind::Cuboid => Shape::Cuboid { size: DVec3::new(length, length * cross, length * cross * 0.8) },
        Kind::Cylinder => Shape::Cylinder { length, radius },
        Kind::Cucumber => Shape::Cucumber { length: length.max(2.0 * radius), radius },
        Kind::Carrot => Shape::Carrot {
            length: length.max(2.0 * radius),
            radius,
            tip_radius: radius * uniform(rng, i.tip_fraction),
        },
        Kind::Potato => Shape::Potato { size: DVec3::new(length, length * cross, length * cross * 0.85) },
    };
    let colour = |rng: &mut ChaCha8Rng, c: ColourRange| {
        let ch = |rng: &mut ChaCha8Rng, a: f32, b: f32| if b > a { rng.random_range(a..=b) } else { a };
        Rgb(ch(rng, c.min.0, c.max.0), ch(rng, c.min.1, c.max.1), ch(rng, c.min.2, c.max.2))
    };
    let skin = colour(rng, i.skin);
    let flesh = colour(rng, i.flesh);
    let pose = BoardPose { x: uniform(rng, i.x), y: uniform(rng, i.y), yaw: uniform(rng, i.yaw) };
    IngredientSpec { name: Some(format!("{kind:?}").to_lowercase()), shape, skin, flesh, pose }
}

/// Draws a feasible cut of one of the fragments on the board, aimed so the
/// blade spans it; `None` after `max_cut_attempts` infeasible draws.
fn draw_cut(cfg: &GenerateConfig, rng: &mut ChaCha8Rng, sim: &mut SceneRun) -> Option<Manipulation> {
    let frags = sim.fragments_on_board();
    let total: f64 = frags.iter().map(|(_, v, _)| v).sum();
    let views: Vec<FragmentView<'_>> =
        frags.iter().map(|(id, _, mesh)| FragmentView { id: id.0 as u64, mesh }).collect();
    let r = &cfg.world.manipulation_ranges;
    let _phase = crate::phase!("draw cut");
    for _ in 0..cfg.max_cut_attempts {
        // A fragment, chosen in proportion to its volume.
        let mut pick = rng.random_range(0.0..total.max(f64::MIN_POSITIVE));
        let (_, _, mesh) = frags
            .iter()
            .find(|(_, v, _)| {
                pick -= v;
                pick <= 0.0
            })
            .or(frags.last())?;
        let (lo, hi) = mesh.bounds();
        let target =
            lo + (hi - lo) * DVec3::new(rng.random_range(0.25..0.75), rng.random_range(0.3..0.7), 1.0);
        let yaw = uniform(rng, r.yaw);
        // The blade reaches `contact_from_tip` beyond the contact point and
        // the rest of its length behind it: centre its reach on the target.
        let reach = 0.5 * cfg.world.knife.blade_length - cfg.world.knife.contact_from_tip;
        let along = DVec3::new(-yaw.sin(), yaw.cos(), 0.0);
        let contact = target + along * reach;
        let m = Manipulation {
            x: contact.x,
            y: contact.y,
            z: hi.z + rng.random_range(0.0..0.005),
            roll: uniform(rng, r.roll),
            pitch: uniform(rng, Range(r.pitch.0.max(-0.02), r.pitch.1.min(0.02))),
            yaw,
            a: uniform(rng, r.a),
            b: uniform(rng, r.b),
        };
        if r.check(&m).is_err() {
            continue;
        }
        if plan_cut(&m, r, &cfg.world.knife, &views, cfg.world.physics.min_piece.thickness).is_ok() {
            return Some(m);
        }
    }
    None
}

/// The outcome of making one sample id.
#[derive(Default)]
pub struct SampleOutcome {
    /// The sample, or `None` if every draw was rejected.
    pub sample: Option<Sample>,
    /// Rejected draws, each with its reason.
    pub rejected: Vec<DrawError>,
    /// Times a piece of the stored draw was lifted back out of the board
    /// ([`PhysicsHealth::depenetrations`]).
    pub depenetrations: u32,
}

/// Draws the samples of a config with one renderer of its own: what one
/// of [`generate`]'s workers runs, and what a host that wants samples
/// without shards (an online learner, say) can drive itself. Sample `id`
/// has the same bytes whichever sampler makes it.
pub struct Sampler<'a> {
    cfg: &'a GenerateConfig,
    renderer: Option<Box<dyn Renderer>>,
}

impl<'a> Sampler<'a> {
    /// A sampler of `cfg`'s samples; `renderer` is lent to each draw's
    /// world (one is made at the first capture when `None`).
    pub fn new(cfg: &'a GenerateConfig, renderer: Option<Box<dyn Renderer>>) -> Self {
        Self { cfg, renderer }
    }

    /// The ids one [`Sampler::draw`] makes: an episode's length, or 1.
    pub fn ids_per_draw(&self) -> u64 {
        self.cfg.episode_len()
    }

    /// The samples from `id` on: with episodes, the episode starting at
    /// `id` (cut short at `end`); without, sample `id` alone.
    pub fn draw(&mut self, id: u64, end: u64) -> Vec<SampleOutcome> {
        if self.cfg.episodes {
            make_episode(
                self.cfg,
                id,
                self.ids_per_draw().min(end.saturating_sub(id)) as usize,
                &mut self.renderer,
            )
        } else {
            vec![make_sample(self.cfg, id, &mut self.renderer)]
        }
    }

    /// The renderer back, for the next sampler.
    pub fn into_renderer(self) -> Option<Box<dyn Renderer>> {
        self.renderer
    }
}

/// Makes sample `id`: draws an ingredient and cuts until one draw passes
/// every check (up to `max_attempts`). `renderer` is lent to each draw's
/// world and handed back.
///
/// With [`GenerateConfig::episodes`] it makes the sample's episode up to
/// `id` (a sample depends only on those before it in its episode) and
/// returns `id`'s outcome.
pub fn make_sample(cfg: &GenerateConfig, id: u64, renderer: &mut Option<Box<dyn Renderer>>) -> SampleOutcome {
    if cfg.episodes {
        let first = cfg.episode_first(id);
        return make_episode(cfg, first, (id - first + 1) as usize, renderer).pop().unwrap_or_default();
    }
    let mut rejected = Vec::new();
    for attempt in 0..cfg.max_attempts {
        let seed = draw_seed(cfg.seed, id, attempt);
        match draw_sample(cfg, id, attempt, seed, renderer) {
            Ok((sample, depenetrations)) => {
                return SampleOutcome { sample: Some(sample), rejected, depenetrations };
            }
            Err(reason) => rejected.push(reason),
        }
    }
    SampleOutcome { sample: None, rejected, depenetrations: 0 }
}

/// Builds the world of draw `seed`: its ingredient placed on the board, the
/// draw's random stream positioned after the ingredient. [`WhatIf::with`]
/// lends it a renderer.
fn build_world(cfg: &GenerateConfig, seed: u64) -> Result<(SceneRun, ChaCha8Rng, String), DrawError> {
    let _phase = crate::phase!("world build");
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let ingredient = draw_ingredient(cfg, &mut rng);
    let description = ron::to_string(&ingredient.shape).map_err(DrawError::Describe)?;
    let file = SceneFile {
        name: "sample".into(),
        seed,
        world: cfg.world,
        ingredients: vec![ingredient],
        script: vec![],
    };
    let scene = Scene::from_file(file).map_err(DrawError::DoesNotFit)?;
    let mut sim = SceneRun::new(scene, std::env::temp_dir());
    sim.app().insert_resource(CaptureSettings { write_files: false, keep_frames: true });
    Ok((sim, rng, description))
}

fn draw_sample(
    cfg: &GenerateConfig,
    id: u64,
    attempt: u32,
    seed: u64,
    renderer: &mut Option<Box<dyn Renderer>>,
) -> Result<(Sample, u32), DrawError> {
    let (sim, mut rng, description) = build_world(cfg, seed)?;
    WhatIf::with(sim, renderer, |w| run_draw(cfg, id, attempt, seed, &mut rng, w.world(), description))
}

/// Settles the world and makes the draw's earlier cuts: the state the
/// recorded cut starts from. Returns the number of earlier cuts.
fn prepare_initial_state(
    cfg: &GenerateConfig,
    rng: &mut ChaCha8Rng,
    sim: &mut SceneRun,
) -> Result<u32, DrawError> {
    let settle = cfg.settle_seconds;
    {
        let _phase = crate::phase!("settle before the cut");
        sim.settle(settle);
    }
    let earlier = rng.random_range(cfg.earlier_cuts.0..=cfg.earlier_cuts.1);
    for _ in 0..earlier {
        let m = draw_cut(cfg, rng, sim).ok_or(DrawError::NoEarlierCut)?;
        let outcome = sim.cut(m, settle).map_err(DrawError::EarlierCutRejected)?;
        if outcome.splits == 0 {
            return Err(DrawError::EarlierCutRefused);
        }
    }
    Ok(earlier)
}

/// What another cut than the recorded one does to a sample's initial state.
#[derive(Clone, Debug)]
pub enum Counterfactual {
    /// The state after the cut has settled, and the volume of each piece
    /// on the board (m^3, in fragment id order).
    Outcome(Frame, Vec<f64>),
    /// The cut misses every piece: the state stays the initial one.
    Missed,
    /// The cut cannot be made (into the board, a sliver, ...): the kind of
    /// reason and the full message.
    Infeasible(LeftOut, String),
}

/// Why a counterfactual cut gave no outcome, for counting
/// (`PredictEval::distractors_left_out`). It shows and serialises as a
/// stable phrase; maps keyed by it iterate in the order of the phrases.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
#[non_exhaustive]
pub enum LeftOut {
    /// The knife cannot make the cut ([`Infeasible::kind`]).
    Cut(InfeasibleKind),
    /// A piece would be a sliver or crumb.
    Refused,
    /// The simulation failed (NaN, exploding speed, a degenerate piece or
    /// a piece inside the board).
    SimulationFailed,
}

impl LeftOut {
    /// The stable phrase.
    pub fn as_str(self) -> &'static str {
        match self {
            Self::Cut(k) => k.as_str(),
            Self::Refused => "a piece would be a sliver or crumb",
            Self::SimulationFailed => {
                "the simulation failed (NaN, exploding speed, a degenerate piece or a piece inside the board)"
            }
        }
    }
}

crate::core::kind::phrase_traits!(LeftOut);

/// Re-simulates sample `meta` (made with `cfg`) from its initial state once
/// per cut in `cuts`, each from a copy of its replayed world, and captures
/// what each cut leaves. The replay is deterministic, so the recorded cut gives
/// the recorded post-state again.
pub fn resimulate(
    cfg: &GenerateConfig,
    meta: &SampleMeta,
    cuts: &[Manipulation],
    renderer: &mut Option<Box<dyn Renderer>>,
) -> Result<Vec<Counterfactual>, DrawError> {
    // One replay, copied, branches into every cut ([`replay_branches`]):
    // the same outcomes as a fresh replay for each.
    replay_branches(cfg, meta, &[], cuts, renderer)
}

/// Re-simulates sample `meta` from its initial state, makes `cuts` one
/// after the other (each settled), and captures what they leave. A cut
/// that misses leaves the state as it was; the first one that cannot be
/// made ends the sequence as [`Counterfactual::Infeasible`]. `Missed`
/// means no cut of the sequence cut anything.
pub fn replay_sequence(
    cfg: &GenerateConfig,
    meta: &SampleMeta,
    cuts: &[Manipulation],
    renderer: &mut Option<Box<dyn Renderer>>,
) -> Result<Counterfactual, DrawError> {
    replay_world(cfg, meta, renderer, |w| {
        let cut_any = match make_cuts(w.world(), cfg, cuts, false) {
            Ok(cut_any) => cut_any,
            Err(ended) => return Ok(ended),
        };
        finish_sequence(w.world(), cut_any)
    })
}

/// What each of `branches` leaves when made after `prefix` from sample
/// `meta`'s initial state: for every branch `b`, the outcome
/// [`replay_sequence`] gives for `prefix` then `b`, with the same bytes.
/// The initial state and the prefix are replayed once, copied, and put
/// back before each branch ([`WhatIf`]), so a branch costs its own cut
/// alone.
pub fn replay_branches(
    cfg: &GenerateConfig,
    meta: &SampleMeta,
    prefix: &[Manipulation],
    branches: &[Manipulation],
    renderer: &mut Option<Box<dyn Renderer>>,
) -> Result<Vec<Counterfactual>, DrawError> {
    if branches.is_empty() {
        return Ok(Vec::new());
    }
    replay_world(cfg, meta, renderer, |w| {
        let cut_any = match make_cuts(w.world(), cfg, prefix, false) {
            Ok(cut_any) => cut_any,
            // The prefix cannot be made: no branch can.
            Err(ended) => return Ok(vec![ended; branches.len()]),
        };
        w.copy_start().map_err(DrawError::Snapshot)?;
        w.branches(branches, |world, b| match make_cuts(world, cfg, std::slice::from_ref(b), cut_any) {
            Ok(cut_any) => finish_sequence(world, cut_any),
            Err(ended) => Ok(ended),
        })
        .map_err(DrawError::Snapshot)?
        .into_iter()
        .collect()
    })
}

/// Runs `f` on the what-if world of sample `meta`: built from its seed and
/// replayed to the state its recorded cut starts from, `renderer` lent.
fn replay_world<R>(
    cfg: &GenerateConfig,
    meta: &SampleMeta,
    renderer: &mut Option<Box<dyn Renderer>>,
    f: impl FnOnce(&mut WhatIf) -> Result<R, DrawError>,
) -> Result<R, DrawError> {
    let (sim, mut rng, _) = build_world(cfg, meta.seed)?;
    WhatIf::with(sim, renderer, |w| {
        replay_initial_state(cfg, meta, &mut rng, w.world())?;
        f(w)
    })
}

/// Makes `cuts` one after the other, each settled. Returns whether any
/// cut (or `cut_before`) cut something, or the outcome that ends the
/// sequence: the first cut that cannot be made.
fn make_cuts(
    sim: &mut SceneRun,
    cfg: &GenerateConfig,
    cuts: &[Manipulation],
    cut_before: bool,
) -> Result<bool, Counterfactual> {
    let mut cut_any = cut_before;
    for m in cuts {
        match sim.cut(*m, cfg.settle_seconds) {
            Err(Infeasible::Misses { .. }) => {}
            Err(e) => return Err(Counterfactual::Infeasible(LeftOut::Cut(e.kind()), e.to_string())),
            Ok(o) if o.splits == 0 || o.refused > 0 => {
                return Err(Counterfactual::Infeasible(
                    LeftOut::Refused,
                    "the cut was refused (a sliver or crumb)".into(),
                ));
            }
            Ok(_) => cut_any = true,
        }
    }
    Ok(cut_any)
}

/// The outcome of a sequence whose cuts were made: missed, failed, or the
/// state captured now with the pieces' volumes.
fn finish_sequence(sim: &mut SceneRun, cut_any: bool) -> Result<Counterfactual, DrawError> {
    if !cut_any {
        return Ok(Counterfactual::Missed);
    }
    let h = sim.report().health;
    // A piece off the board is an outcome; a failed simulation is not.
    if h.non_finite > 0 || h.too_fast > 0 || h.no_collider > 0 || h.below_board > 0 {
        return Ok(Counterfactual::Infeasible(LeftOut::SimulationFailed, format!("{:?}", h.notes)));
    }
    let c = WhatIf::capture(sim, "post").map_err(DrawError::Capture)?;
    Ok(Counterfactual::Outcome((*c.frame).clone(), c.volumes))
}

/// A [`CutChecker`] for the pieces sample `meta` leaves after `cuts` (made
/// as [`replay_sequence`] makes them, each settled): a planner judges its
/// candidates' feasibility on it without simulating them.
pub fn replay_checker(
    cfg: &GenerateConfig,
    meta: &SampleMeta,
    cuts: &[Manipulation],
    renderer: &mut Option<Box<dyn Renderer>>,
) -> Result<CutChecker, DrawError> {
    replay_world(cfg, meta, renderer, |w| {
        let sim = w.world();
        for m in cuts {
            match sim.cut(*m, cfg.settle_seconds) {
                Ok(_) | Err(Infeasible::Misses { .. }) => {}
                Err(e) => return Err(DrawError::SequenceCut { cut: *m, source: e }),
            }
        }
        Ok(sim.cut_checker())
    })
}

/// The world of sample `meta` replayed to the state its recorded cut
/// starts from, captured as the recording captured it.
fn replay_initial_state(
    cfg: &GenerateConfig,
    meta: &SampleMeta,
    rng: &mut ChaCha8Rng,
    sim: &mut SceneRun,
) -> Result<(), DrawError> {
    if cfg.episodes {
        // An episode's sample made `earlier_cuts` cuts before its own in
        // the world its seed builds, each followed by one update.
        episode_state(cfg, rng, sim, meta.earlier_cuts)?;
        return Ok(());
    }
    let earlier = prepare_initial_state(cfg, rng, sim)?;
    if earlier != meta.earlier_cuts {
        return Err(DrawError::ReplayMismatch { id: meta.id, made: earlier, recorded: meta.earlier_cuts });
    }
    // The recording captured the initial state, and a capture is one
    // schedule update (one physics step): so does the replay.
    sim.capture("pre").map_err(DrawError::Capture)?;
    Ok(())
}

/// An episode's world brought to the state after `earlier` cuts: settled
/// after placing, one update, then each cut drawn (as the episode drew it),
/// made, settled and followed by one update. Every update but the last is
/// a plain step; the last is the capture it returns. So the episode's
/// sample `k` starts from the same state whether the episode made it
/// after its recorded predecessors (whose post-state capture is that
/// update) or a replay or a retry makes it from the seed.
fn episode_state(
    cfg: &GenerateConfig,
    rng: &mut ChaCha8Rng,
    sim: &mut SceneRun,
    earlier: u32,
) -> Result<std::sync::Arc<Frame>, DrawError> {
    {
        let _phase = crate::phase!("settle before the cut");
        sim.settle(cfg.settle_seconds);
    }
    for _ in 0..earlier {
        sim.step();
        let m = draw_cut(cfg, rng, sim).ok_or(DrawError::NoEarlierCut)?;
        let outcome = sim.cut(m, cfg.settle_seconds).map_err(DrawError::EarlierCutRejected)?;
        if outcome.splits == 0 {
            return Err(DrawError::EarlierCutRefused);
        }
    }
    sim.capture("pre").map_err(DrawError::Capture)
}

/// Makes the `len` samples of the episode whose first id is `first`
/// ([`GenerateConfig::episodes`]): one world cut again and again, sample
/// `k` recorded after `earlier_cuts.0 + k` cuts. A draw that fails at
/// sample `k` keeps the samples it made before; the next draw (a new world,
/// its seed from `first` and the draw's number) makes `k`'s earlier cuts
/// unrecorded and goes on from `k`. A sample whose draws fail
/// `max_attempts` times is given up (listed as missing), and the episode
/// goes on after it. Returns one outcome per id.
pub fn make_episode(
    cfg: &GenerateConfig,
    first: u64,
    len: usize,
    renderer: &mut Option<Box<dyn Renderer>>,
) -> Vec<SampleOutcome> {
    let mut outcomes: Vec<SampleOutcome> = (0..len).map(|_| SampleOutcome::default()).collect();
    let mut pos = 0;
    let mut attempt = 0u32;
    while pos < len {
        if outcomes[pos].rejected.len() >= cfg.max_attempts as usize {
            pos += 1;
            continue;
        }
        let seed = draw_seed(cfg.seed, first, attempt);
        pos = episode_draw(cfg, first, pos, attempt, seed, renderer, &mut outcomes);
        attempt = attempt.saturating_add(1);
    }
    outcomes
}

/// One draw of an episode from position `from`: fills `outcomes[from..]`
/// until a sample fails (its reason pushed to its outcome) and returns the
/// position to go on from.
fn episode_draw(
    cfg: &GenerateConfig,
    first: u64,
    from: usize,
    attempt: u32,
    seed: u64,
    renderer: &mut Option<Box<dyn Renderer>>,
    outcomes: &mut [SampleOutcome],
) -> usize {
    let (sim, mut rng, description) = match build_world(cfg, seed) {
        Ok(w) => w,
        Err(e) => {
            outcomes[from].rejected.push(e);
            return from;
        }
    };
    let mut at = from;
    let result = WhatIf::with(sim, renderer, |w| -> Result<(), DrawError> {
        let sim = w.world();
        let mut pre = episode_state(cfg, &mut rng, sim, cfg.earlier_cuts.0 + from as u32)?;
        // The health counts are the world's: a sample's share is the rise.
        let mut depenetrated = sim.report().health.depenetrations;
        while at < outcomes.len() {
            let draw = Draw {
                id: first + at as u64,
                attempt,
                seed,
                earlier: cfg.earlier_cuts.0 + at as u32,
                split: Split::of(first),
            };
            let (sample, post, total) = record_cut(cfg, &draw, &mut rng, sim, &description, &pre)?;
            outcomes[at].sample = Some(sample);
            outcomes[at].depenetrations = total.saturating_sub(depenetrated);
            depenetrated = total;
            pre = post;
            at += 1;
        }
        Ok(())
    });
    if let Err(e) = result {
        outcomes[at].rejected.push(e);
    }
    at
}

/// A goal made by `k` cuts from sample `meta`'s initial state: its
/// recorded cut, then `k - 1` more drawn as the data set draws cuts (a
/// piece chosen by volume, the plane through its middle), seeded by
/// `seed`. Returns the cuts; replay them with [`replay_sequence`].
pub fn goal_cuts(
    cfg: &GenerateConfig,
    meta: &SampleMeta,
    recorded: Manipulation,
    k: usize,
    seed: u64,
    renderer: &mut Option<Box<dyn Renderer>>,
) -> Result<Vec<Manipulation>, DrawError> {
    replay_world(cfg, meta, renderer, |w| {
        let sim = w.world();
        let mut cuts = vec![recorded];
        sim.cut(recorded, cfg.settle_seconds).map_err(DrawError::RecordedCut)?;
        let mut draw = ChaCha8Rng::seed_from_u64(seed);
        while cuts.len() < k {
            let m = draw_cut(cfg, &mut draw, sim).ok_or(DrawError::NoGoalCut)?;
            let o = sim.cut(m, cfg.settle_seconds).map_err(DrawError::GoalCut)?;
            if o.splits == 0 || o.refused > 0 {
                return Err(DrawError::GoalCutRefused);
            }
            cuts.push(m);
        }
        Ok(cuts)
    })
}

fn run_draw(
    cfg: &GenerateConfig,
    id: u64,
    attempt: u32,
    seed: u64,
    rng: &mut ChaCha8Rng,
    sim: &mut SceneRun,
    ingredient: String,
) -> Result<(Sample, u32), DrawError> {
    let earlier = prepare_initial_state(cfg, rng, sim)?;
    let pre = sim.capture("pre").map_err(DrawError::Capture)?;
    let draw = Draw { id, attempt, seed, earlier, split: Split::of(id) };
    let (sample, _, depenetrations) = record_cut(cfg, &draw, rng, sim, &ingredient, &pre)?;
    Ok((sample, depenetrations))
}

/// What a recorded sample is: its id, draw, seed, earlier cuts and split.
struct Draw {
    id: u64,
    attempt: u32,
    seed: u64,
    earlier: u32,
    split: Split,
}

/// Draws the recorded cut from the state captured as `pre`, makes it,
/// captures what it leaves and checks the world's health. Returns the
/// sample, its post-state frame and the world's depenetration count.
fn record_cut(
    cfg: &GenerateConfig,
    draw: &Draw,
    rng: &mut ChaCha8Rng,
    sim: &mut SceneRun,
    ingredient: &str,
    pre: &Frame,
) -> Result<(Sample, std::sync::Arc<Frame>, u32), DrawError> {
    let volumes_before: Vec<f64> = sim.fragments_on_board().iter().map(|(_, v, _)| *v).collect();
    let m = draw_cut(cfg, rng, sim).ok_or(DrawError::NoCut)?;
    let outcome = sim.cut(m, cfg.settle_seconds).map_err(DrawError::CutRejected)?;
    if outcome.splits == 0 || outcome.refused > 0 {
        return Err(DrawError::CutRefused);
    }
    let post = sim.capture("post").map_err(DrawError::Capture)?;
    let report = sim.report();
    check_health(&report.health)?;
    if report.fragments.iter().any(|f| !f.on_board) {
        return Err(DrawError::LeftBoard);
    }
    let volumes_after: Vec<f64> = report.fragments.iter().map(|f| f.volume).collect();
    let (vb, va): (f64, f64) = (volumes_before.iter().sum(), volumes_after.iter().sum());
    if ((va - vb) / vb).abs() > 1e-9 {
        return Err(DrawError::VolumeNotConserved);
    }
    let raw = m.to_array();
    let norm = cfg.world.manipulation_ranges.normalize(&m);
    let _phase = crate::phase!("sample copy");
    let sample = Sample {
        meta: SampleMeta {
            id: draw.id,
            attempt: draw.attempt,
            seed: draw.seed,
            ingredient: ingredient.to_string(),
            volumes_before,
            volumes_after,
            earlier_cuts: draw.earlier,
            split: draw.split,
            cut: Some(raw),
        },
        pre: pre.clone(),
        post: (*post).clone(),
        manipulation: raw.map(|v| v as f32),
        normalized: norm.map(|v| v as f32),
    };
    Ok((sample, post, report.health.depenetrations))
}

/// Whether `stem` is the stem of a file a data set writes: `manifest`,
/// `preview`, `preview-I-of-N`, `shard-NNNNN` or `shard-NNNNN.safetensors`.
fn is_own_stem(stem: &str) -> bool {
    let digits = |s: &str| !s.is_empty() && s.bytes().all(|b| b.is_ascii_digit());
    if stem == "manifest" || stem == "preview" {
        return true;
    }
    if let Some(rest) = stem.strip_prefix("preview-") {
        return rest.split_once("-of-").is_some_and(|(i, n)| digits(i) && digits(n));
    }
    stem.strip_prefix("shard-")
        .map(|rest| rest.strip_suffix(".safetensors").unwrap_or(rest))
        .is_some_and(|n| n.len() == 5 && digits(n))
}

/// Whether the process that names temporary file `name`
/// (`<stem>.<pid>.tmp`) is alive: this one, or another that `kill(pid, 0)`
/// finds.
fn writer_alive(name: &str) -> bool {
    let pid =
        name.strip_suffix(".tmp").and_then(|r| r.rsplit_once('.')).and_then(|(_, p)| p.parse::<i32>().ok());
    match pid {
        Some(pid) if pid > 0 => {
            if pid as u32 == std::process::id() {
                return true;
            }
            // SAFETY: signal 0 sends nothing; it only asks whether `pid`
            // exists (EPERM: it does, owned by another user).
            let rc = unsafe { libc::kill(pid, 0) };
            rc == 0 || std::io::Error::last_os_error().raw_os_error() == Some(libc::EPERM)
        }
        _ => false,
    }
}

fn check_health(h: &PhysicsHealth) -> Result<(), DrawError> {
    if h.non_finite > 0 {
        Err(DrawError::NonFinite)
    } else if h.too_fast > 0 {
        Err(DrawError::TooFast)
    } else if h.off_board > 0 {
        Err(DrawError::LeftBoard)
    } else if h.below_board > 0 {
        Err(DrawError::InsideBoard)
    } else if h.no_collider > 0 {
        Err(DrawError::Degenerate)
    } else {
        Ok(())
    }
}

/// Makes the output folder (refusing a file in its place).
pub(crate) fn make_out_dir(dir: &PathBuf) -> Result<(), DatasetError> {
    if dir.exists() && !dir.is_dir() {
        return Err(DatasetError::BadOutput {
            path: dir.clone(),
            message: "is a file, not a folder; name a folder (it is made if missing)".into(),
        });
    }
    std::fs::create_dir_all(dir).map_err(|cause| DatasetError::CannotMakeOutput { path: dir.clone(), cause })
}

/// The preview's file name: `preview.png`, or one per shard job.
fn preview_name(sel: ShardSelection) -> String {
    if sel.count == 1 {
        "preview.png".to_string()
    } else {
        format!("preview-{}-of-{}.png", sel.index, sel.count)
    }
}

/// `n` renderers of `choice`, one for each worker.
fn renderer_pool(choice: RendererChoice, n: usize) -> Result<Vec<Option<Box<dyn Renderer>>>, DatasetError> {
    let mut pool: Vec<Option<Box<dyn Renderer>>> = Vec::with_capacity(n);
    for _ in 0..n {
        pool.push(Some(create_renderer(choice, Lighting::default())?));
    }
    Ok(pool)
}

/// The workers of a generation: `jobs` threads sharing a pool of
/// renderers, counting finished and rejected draws for `progress`.
struct Workers<'a> {
    cfg: &'a GenerateConfig,
    jobs: usize,
    pool: Mutex<Vec<Option<Box<dyn Renderer>>>>,
    /// Sample ids this run makes.
    total: u64,
    done: AtomicU64,
    rejected: AtomicU64,
    progress: &'a (dyn Fn(Progress) + Sync),
}

impl Workers<'_> {
    /// Makes sample ids `first..first + range` (one shard's), each id's
    /// outcome in its slot.
    fn make(&self, first: u64, range: u64) -> Vec<Option<SampleOutcome>> {
        let next = AtomicU64::new(first);
        let end = first + range;
        let slots: Mutex<Vec<Option<SampleOutcome>>> = Mutex::new((0..range).map(|_| None).collect());
        std::thread::scope(|s| {
            for _ in 0..self.jobs {
                s.spawn(|| {
                    let renderer = self.pool.lock().ok().and_then(|mut p| p.pop()).flatten();
                    let mut sampler = Sampler::new(self.cfg, renderer);
                    // A worker takes a whole episode (one id without
                    // episodes); shard sizes are multiples of its length.
                    let step = sampler.ids_per_draw();
                    loop {
                        let id = next.fetch_add(step, Ordering::Relaxed);
                        if id >= end {
                            break;
                        }
                        let outcomes = sampler.draw(id, end);
                        let n = outcomes.len() as u64;
                        let r: u64 = outcomes.iter().map(|o| o.rejected.len() as u64).sum();
                        let rej = self.rejected.fetch_add(r, Ordering::Relaxed) + r;
                        if let Ok(mut slots) = slots.lock() {
                            for (k, outcome) in outcomes.into_iter().enumerate() {
                                slots[(id - first) as usize + k] = Some(outcome);
                            }
                        }
                        let d = self.done.fetch_add(n, Ordering::Relaxed) + n;
                        (self.progress)(Progress { done: d, total: self.total, rejected: rej });
                    }
                    if let Ok(mut p) = self.pool.lock() {
                        p.push(sampler.into_renderer());
                    }
                });
            }
        });
        slots.into_inner().unwrap_or_default()
    }
}

/// One shard's samples and its record from the outcomes of its ids
/// (`first..first + range`), its rejections and lift-outs counted in
/// `report` too.
fn collect_shard(
    report: &mut GenerateReport,
    slots: Vec<Option<SampleOutcome>>,
    file: &str,
    first: u64,
    range: u64,
) -> (Vec<Sample>, ShardInfo) {
    let mut samples = Vec::new();
    let mut info = ShardInfo {
        format: FORMAT.into(),
        file: file.to_string(),
        first_id: first,
        range,
        stored: 0,
        missing: Vec::new(),
        rejected: BTreeMap::new(),
        sha256: String::new(),
        renderer: report.renderer.clone(),
    };
    for (k, slot) in slots.into_iter().enumerate() {
        let Some(outcome) = slot else { continue };
        for r in &outcome.rejected {
            *info.rejected.entry(r.kind().to_string()).or_default() += 1;
            *report.rejected.entry(r.kind()).or_default() += 1;
        }
        if outcome.depenetrations > 0 {
            report.depenetrated.0 += 1;
            report.depenetrated.1 += u64::from(outcome.depenetrations);
        }
        match outcome.sample {
            Some(s) => samples.push(s),
            None => {
                let last = outcome.rejected.last().map(|r| r.to_string()).unwrap_or_default();
                tracing::warn!(id = first + k as u64, "sample failed every draw: {last}");
                info.missing.push((first + k as u64, last));
            }
        }
    }
    (samples, info)
}

/// Generates this run's shards of the data set `cfg` into `opts.out_dir`,
/// keeping shards already complete; `progress` is called after each sample.
pub fn generate(
    cfg: &GenerateConfig,
    config_text: &str,
    opts: &GenerateOptions,
    progress: &(dyn Fn(Progress) + Sync),
) -> Result<GenerateReport, DatasetError> {
    let started = std::time::Instant::now();
    let dir = &opts.out_dir;
    make_out_dir(dir)?;
    // The config's validation bounds the shard count (MAX_SHARDS).
    let shards = plan_shards(cfg.samples, cfg.shard_size);
    let files = shards.len() as u64;
    let manifest = manifest_for(cfg, config_text, &shards);
    claim_folder(dir, cfg, &manifest)?;
    remove_stale_temporaries(dir);
    let sel = opts.shard;
    let preview_name = preview_name(sel);

    let mine =
        &shards[(sel.index * files / sel.count) as usize..((sel.index + 1) * files / sel.count) as usize];
    let (todo, mut kept_renderers) = incomplete_shards(dir, mine);
    let resumed: u64 = kept_renderers.values().sum();
    if resumed > 0 {
        tracing::info!(resumed, "kept shards already complete");
    }
    let jobs = opts.jobs.max(1);
    let pool = renderer_pool(opts.renderer, if todo.is_empty() { 0 } else { jobs })?;
    let renderer_name = pool
        .first()
        .and_then(|r| r.as_ref())
        .map_or_else(|| "none (every shard was already complete)".to_string(), |r| r.describe());
    // Only a run that renders can mix renderers.
    kept_renderers.remove(&renderer_name);
    let kept_other_renderer = if todo.is_empty() { BTreeMap::new() } else { kept_renderers };
    let workers = Workers {
        cfg,
        jobs,
        pool: Mutex::new(pool),
        total: todo.iter().map(|s| s.2).sum(),
        done: AtomicU64::new(0),
        rejected: AtomicU64::new(0),
        progress,
    };
    let mut report = GenerateReport {
        accepted: 0,
        missing: 0,
        rejected: BTreeMap::new(),
        depenetrated: (0, 0),
        resumed_shards: resumed,
        written_shards: 0,
        seconds: 0.0,
        renderer: renderer_name,
        kept_other_renderer,
        preview: None,
    };
    // A shard is encoded, hashed and written on its own thread while the
    // workers make the next one: at most one shard waits to be written.
    std::thread::scope(|writers| -> Result<(), DatasetError> {
        let mut writing: Option<std::thread::ScopedJoinHandle<'_, Result<ShardInfo, DatasetError>>> = None;
        for (file, first, range) in &todo {
            let slots = workers.make(*first, *range);
            let (samples, info) = collect_shard(&mut report, slots, file, *first, *range);
            if let Some(previous) = writing.take() {
                report.add_written(join_writer(previous, dir)?);
            }
            let (h, w) = (cfg.world.camera.resolution.height, cfg.world.camera.resolution.width);
            writing = Some(writers.spawn(move || write_shard(dir, samples, info, h, w)));
        }
        if let Some(last) = writing.take() {
            report.add_written(join_writer(last, dir)?);
        }
        Ok(())
    })?;
    report.seconds = started.elapsed().as_secs_f64();

    if opts.preview_samples > 0 {
        report.preview = write_preview(cfg, dir, mine, opts.preview_samples, &preview_name)?;
    }
    Ok(report)
}

/// The manifest of data set `cfg` (written as `config_text`), sharded as
/// `shards`.
pub(crate) fn manifest_for(
    cfg: &GenerateConfig,
    config_text: &str,
    shards: &[(String, u64, u64)],
) -> Manifest {
    Manifest {
        format: FORMAT.into(),
        physics_version: crate::engine::physics::PHYSICS_VERSION,
        name: cfg.name.clone(),
        seed: cfg.seed,
        samples: cfg.samples,
        shard_size: cfg.shard_size,
        height: cfg.world.camera.resolution.height,
        width: cfg.world.camera.resolution.width,
        fov_x: cfg.world.camera.fov.horizontal(),
        config_sha256: sha256_hex(config_text.as_bytes()),
        config: config_text.to_string(),
        shards: shards.to_vec(),
        split: "80/10/10 by splitmix64(id ^ 0x5eed5eed5eed5eed) % 10: 0-7 train, 8 validation, 9 test".into(),
        tensors: BTreeMap::from([
            ("id".into(), "u64 [n]".into()),
            ("pre_rgb".into(), "u8 [n, H, W, 3], sRGB".into()),
            ("post_rgb".into(), "u8 [n, H, W, 3], sRGB".into()),
            ("pre_depth".into(), "f16 [n, H, W], metric z-depth in metres, 0 = no return".into()),
            ("post_depth".into(), "f16 [n, H, W], metric z-depth in metres, 0 = no return".into()),
            (
                "manipulation".into(),
                "f32 [n, 8]: x, y, z, roll, pitch, yaw, a, b (board coordinates, m, rad)".into(),
            ),
            ("manipulation_normalized".into(), "f32 [n, 8] in [-1, 1] by manipulation_ranges".into()),
            ("earlier_cuts".into(), "u32 [n]".into()),
        ]),
    }
}

/// Writes `manifest` into `dir`, or checks that the one there is the same:
/// a folder holds one data set.
fn claim_folder(
    dir: &std::path::Path,
    cfg: &GenerateConfig,
    manifest: &Manifest,
) -> Result<(), DatasetError> {
    let manifest_path = dir.join("manifest.json");
    let manifest_json = serde_json::to_string_pretty(&manifest)
        .map_err(|e| DatasetError::Encode { path: manifest_path.clone(), cause: EncodeError::Json(e) })?
        + "\n";
    match std::fs::read_to_string(&manifest_path) {
        Ok(existing) if existing != manifest_json => {
            let old: Option<Manifest> = serde_json::from_str(&existing).ok();
            // The old manifest is user text: shorten it by characters, never bytes.
            let short = |h: &str| h.chars().take(12).collect::<String>();
            let message = match old {
                Some(o) => format!(
                    "it holds data set {:?} (seed {}, {} samples, config {}…), not this one (seed {}, {} samples, config {}…)",
                    o.name,
                    o.seed,
                    o.samples,
                    short(&o.config_sha256),
                    cfg.seed,
                    cfg.samples,
                    short(&manifest.config_sha256)
                ),
                None => "its manifest.json is not a mandoline manifest".into(),
            };
            return Err(DatasetError::OtherDataset { path: manifest_path, message });
        }
        Ok(_) => {}
        Err(_) => write_atomic(&manifest_path, manifest_json.as_bytes())?,
    }
    Ok(())
}

/// Removes the stale temporary files of a killed run in `dir`.
pub(crate) fn remove_stale_temporaries(dir: &std::path::Path) {
    // Stale temporary files of a killed run: only those `write_atomic`
    // made for a data set's own files (`<stem>.<pid>.tmp` where the stem is
    // `manifest`, `preview…` or `shard-NNNNN[.safetensors]`); anything else
    // in the folder is the user's.
    if let Ok(entries) = std::fs::read_dir(dir) {
        for e in entries.flatten() {
            let name = e.file_name();
            let name = name.to_string_lossy();
            // Shard jobs running at once share the folder: a temporary file
            // of a writer still alive is being written, not stale.
            if is_temporary_name(&name).is_some_and(is_own_stem) && !writer_alive(&name) {
                let _ = std::fs::remove_file(e.path());
            }
        }
    }
}

/// A planned shard: file name, first id, ids in its range ([`crate::engine::dataset::plan_shards`]).
type PlannedShard = (String, u64, u64);

/// Which of `mine` still need making (a shard is complete when its sidecar
/// is there and its checksum matches), and the renderers of the complete
/// ones, each with its count.
fn incomplete_shards(
    dir: &std::path::Path,
    mine: &[PlannedShard],
) -> (Vec<PlannedShard>, BTreeMap<String, u64>) {
    let mut todo = Vec::new();
    let mut kept = BTreeMap::new();
    for shard in mine {
        let complete = read_info(dir, &shard.0)
            .ok()
            .filter(|info| std::fs::read(dir.join(&shard.0)).is_ok_and(|b| sha256_hex(&b) == info.sha256));
        match complete {
            Some(info) => *kept.entry(info.renderer).or_insert(0) += 1,
            None => todo.push(shard.clone()),
        }
    }
    (todo, kept)
}

/// Encodes `samples` as shard `info.file` in `dir`, hashes it, and writes
/// it and its sidecar (`<file>.json`), each atomically. Returns the
/// sidecar's content.
pub(crate) fn write_shard(
    dir: &std::path::Path,
    samples: Vec<Sample>,
    mut info: ShardInfo,
    height: u32,
    width: u32,
) -> Result<ShardInfo, DatasetError> {
    let path = dir.join(&info.file);
    info.stored = samples.len() as u64;
    let bytes = {
        let _phase = crate::phase!("shard encode (f16)");
        encode_shard(&samples, height, width)
            .map_err(|e| DatasetError::Encode { path: path.clone(), cause: EncodeError::Shard(e) })?
    };
    drop(samples);
    info.sha256 = {
        let _phase = crate::phase!("shard hash");
        sha256_hex(&bytes)
    };
    {
        let _phase = crate::phase!("shard write");
        write_atomic(&path, &bytes)?;
    }
    let sidecar = dir.join(format!("{}.json", info.file));
    let json = serde_json::to_string_pretty(&info)
        .map_err(|e| DatasetError::Encode { path: sidecar.clone(), cause: EncodeError::Json(e) })?
        + "\n";
    write_atomic(&sidecar, json.as_bytes())?;
    Ok(info)
}

/// Waits for a shard writer; a writer that panicked is an error naming
/// the folder.
fn join_writer(
    writer: std::thread::ScopedJoinHandle<'_, Result<ShardInfo, DatasetError>>,
    dir: &std::path::Path,
) -> Result<ShardInfo, DatasetError> {
    writer.join().unwrap_or_else(|_| {
        Err(DatasetError::Invalid {
            path: dir.to_path_buf(),
            message: "the shard writer thread panicked".into(),
        })
    })
}

/// Writes `name` in `dir`: `count` samples of the shards `mine`, picked by
/// the data set's seed. Returns its path, or `None` with no samples.
fn write_preview(
    cfg: &GenerateConfig,
    dir: &std::path::Path,
    mine: &[(String, u64, u64)],
    count: usize,
    name: &str,
) -> Result<Option<PathBuf>, DatasetError> {
    let path = dir.join(name);
    let mut rng = ChaCha8Rng::seed_from_u64(cfg.seed);
    let mut picked = Vec::new();
    for (file, _, _) in mine {
        let reader = ShardReader::open(dir.join(file))?;
        for k in 0..reader.len() {
            picked.push((rng.random::<u64>(), file.clone(), k));
        }
    }
    picked.sort();
    picked.truncate(count);
    picked.sort_by(|a, b| (&a.1, a.2).cmp(&(&b.1, b.2)));
    let mut samples = Vec::new();
    for (_, file, k) in picked {
        samples.push(ShardReader::open(dir.join(&file))?.sample(k)?);
    }
    let Some(img) = preview_image(&samples) else { return Ok(None) };
    let bytes = crate::engine::capture::encode_png(&img)
        .map_err(|e| DatasetError::Encode { path: path.clone(), cause: EncodeError::Picture(e) })?;
    write_atomic(&path, &bytes)?;
    Ok(Some(path))
}

/// One row per sample: pre RGB | pre depth | post RGB | post depth.
pub fn preview_image(samples: &[Sample]) -> Option<RgbImage> {
    let first = samples.first()?;
    let (w, h) = (first.pre.width, first.pre.height);
    let pad = 4;
    let mut img =
        RgbImage::from_pixel(4 * w + 3 * pad, samples.len() as u32 * (h + pad), image::Rgb([255, 255, 255]));
    for (n, s) in samples.iter().enumerate() {
        let y = n as u32 * (h + pad);
        image::imageops::overlay(&mut img, &preview(&s.pre), 0, y as i64);
        image::imageops::overlay(&mut img, &preview(&s.post), (2 * w + 2 * pad) as i64, y as i64);
    }
    Some(img)
}
