//! The exit code of a failure: the first of the crate's errors in its
//! chain says which [`ExitKind`] it is (each error type's `exit_kind`).

pub use crate::core::exit::ExitKind;
use std::error::Error;

/// Calls `$e.exit_kind()` on the first type of the list that `$cause` is.
macro_rules! ask {
    ($cause:expr, $($t:ty),+ $(,)?) => {
        $(
            if let Some(e) = $cause.downcast_ref::<$t>() {
                return Some(e.exit_kind());
            }
        )+
    };
}

/// The exit kind of `cause` when it is one of the crate's errors, `None`
/// for another's (an I/O error, a message added on the way).
pub fn exit_kind(cause: &(dyn Error + 'static)) -> Option<ExitKind> {
    use crate::core::{files, manipulation, mesh, scene};
    use crate::engine::{dataset, export, render, run, script};
    ask!(
        cause,
        files::FileError,
        scene::SceneError,
        mesh::TopologyError,
        mesh::SplitError,
        mesh::ShapeError,
        manipulation::RangeError,
        manipulation::Infeasible,
        render::images::PictureError,
        render::images::ReadCaptureError,
        render::RenderError,
        render::WgpuError,
        export::ExportError,
        crate::engine::capture::CaptureError,
        script::ScriptError,
        run::RunError,
        run::SnapshotError,
        run::SecondWorldError,
        dataset::ShardProblem,
        dataset::SidecarError,
        dataset::DatasetError,
        dataset::ShardError,
        dataset::EncodeError,
        crate::learn::model::ModelError,
        crate::learn::model::NetworkFileError,
        crate::learn::train::TrainError,
        crate::learn::train::OutcomesMismatch,
        crate::learn::train::CheckpointFileError,
        crate::plan::planner::PlanError,
        crate::plan::solve::SolveError,
        crate::plan::solve::BudgetError,
        crate::plan::planner::SimError,
        crate::plan::driver::PlanCutError,
        crate::plan::driver::WriteError,
        crate::lab::eval::EvalError,
        crate::lab::generate::DrawError,
        crate::lab::generate::GenerateStepError,
        crate::lab::negatives::NegativesError,
        crate::lab::negatives::NegativesFileError,
        crate::lab::active::ActiveError,
    );
    None
}

/// The exit kind of a failure and its causes: the first of the crate's
/// errors in the chain decides; [`ExitKind::Failed`] when none is.
pub fn exit_kind_of_chain(error: &(dyn Error + 'static)) -> ExitKind {
    let mut cause = Some(error);
    while let Some(c) = cause {
        if let Some(kind) = exit_kind(c) {
            return kind;
        }
        cause = c.source();
    }
    ExitKind::Failed
}

#[cfg(test)]
mod tests {
    //! Every variant of every error type, with the exit code it gives.

    use super::{ExitKind, exit_kind, exit_kind_of_chain};
    use crate::core::files::FileError;
    use crate::core::manipulation::{Infeasible, Manipulation, RangeError};
    use crate::core::mesh::{CapFailure, ShapeError, Side, SplitError, TopologyError};
    use crate::core::scene::SceneError;
    use crate::core::shared::Shared;
    use crate::engine::capture::CaptureError;
    use crate::engine::dataset::{DatasetError, EncodeError, ShardError, ShardProblem, SidecarError};
    use crate::engine::export::ExportError;
    use crate::engine::render::RenderError;
    use crate::engine::render::images::{PictureError, ReadCaptureError};
    use crate::engine::run::{RunError, SecondWorldError, SnapshotError};
    use crate::engine::script::{ScriptError, StepCause};
    use crate::lab::eval::EvalError;
    use crate::lab::generate::{DrawError, GenerateStepError};
    use crate::lab::negatives::{NegativesError, NegativesFileError};
    use crate::learn::model::{ModelError, NetworkFileError};
    use crate::learn::train::{CheckpointFileError, OutcomesMismatch, TrainError};
    use crate::plan::driver::{PlanCutError, WriteError};
    use crate::plan::planner::{PlanError, SimError};
    use crate::plan::solve::{BudgetError, SolveError};
    use std::error::Error;
    use std::path::PathBuf;

    fn io() -> std::io::Error {
        std::io::Error::other("x")
    }
    fn json() -> serde_json::Error {
        serde_json::from_str::<u8>("x").expect_err("not a number")
    }
    fn p() -> PathBuf {
        PathBuf::from("x")
    }
    fn s() -> String {
        "x".into()
    }
    fn scene() -> SceneError {
        SceneError::Invalid { path: p(), field: s(), message: s() }
    }
    fn file() -> FileError {
        FileError { path: p(), source: io() }
    }
    fn infeasible() -> Infeasible {
        Infeasible::KnifeBusy { busy_with: 0 }
    }
    fn script() -> ScriptError {
        ScriptError::Spawn(s())
    }
    fn render() -> RenderError {
        RenderError::BadChoice(s())
    }
    fn shard() -> ShardError {
        ShardError::Format { path: p(), message: s() }
    }
    fn dataset() -> DatasetError {
        DatasetError::Invalid { path: p(), message: s() }
    }
    fn model() -> ModelError {
        ModelError::Tensor { what: "x", message: s() }
    }
    fn train() -> TrainError {
        TrainError::Device(s())
    }
    fn safetensors() -> safetensors::SafeTensorError {
        safetensors::SafeTensorError::HeaderTooLarge
    }
    fn range() -> RangeError {
        RangeError::BadRange { name: "x", min: 0.0, max: 0.0 }
    }

    /// The codes the cases must give.
    const FAILED: u8 = 1;
    const BAD: u8 = 2;
    const SCRIPT: u8 = 3;
    const PHYSICS: u8 = 4;
    const INTERRUPTED: u8 = 130;

    /// Cases, part 1 of 5.
    fn cases_1() -> Vec<(Box<dyn Error + Send + Sync>, u8)> {
        let b = |e: Box<dyn Error + Send + Sync>, code: u8| (e, code);
        vec![
            b(Box::new(file()), FAILED),
            b(Box::new(SceneError::Read { path: p(), source: io() }), BAD),
            b(Box::new(SceneError::Parse { path: p(), line: 1, col: 1, message: s() }), BAD),
            b(Box::new(scene()), BAD),
            b(Box::new(TopologyError::OpenEdge(0, 1)), BAD),
            b(Box::new(TopologyError::RepeatedEdge(0, 1)), BAD),
            b(Box::new(TopologyError::BadTriangle(0)), BAD),
            b(Box::new(TopologyError::TagCount { tags: 0, triangles: 1 }), BAD),
            b(Box::new(TopologyError::NonPositiveVolume(0.0)), BAD),
            b(Box::new(SplitError::OpenInput(TopologyError::BadTriangle(0))), SCRIPT),
            b(Box::new(SplitError::TooThin { side: Side::Positive, thickness: 0.0, min: 0.0 }), SCRIPT),
            b(Box::new(SplitError::TooSmall { side: Side::Negative, volume: 0.0, min: 0.0 }), SCRIPT),
            b(Box::new(SplitError::Capping(CapFailure::Crossing(1))), SCRIPT),
            b(Box::new(SplitError::BadPlane(glam::DVec3::ZERO)), FAILED),
            b(Box::new(ShapeError::NonPositive { field: "x", value: 0.0 }), BAD),
            b(Box::new(ShapeError::Inconsistent(s())), BAD),
            b(Box::new(ShapeError::TooCoarse { field: "x", value: 0, min: 1 }), BAD),
            b(Box::new(range()), BAD),
            b(Box::new(RangeError::TooWide { name: "x", min: 0.0, max: 3.0, limit: 2.0 }), BAD),
            b(Box::new(RangeError::OutOfRange { name: "x", value: 3.0, min: 0.0, max: 1.0 }), BAD),
            b(Box::new(Infeasible::EntersBoard { z: 0.0, pitch: 0.0, depth: 0.0 }), SCRIPT),
            b(Box::new(Infeasible::EdgeNotDown { edge_z: 0.0, roll: 0.0, pitch: 0.0 }), SCRIPT),
            b(Box::new(Infeasible::Misses { detail: s() }), SCRIPT),
            b(
                Box::new(Infeasible::NotSevered { id: 0, lo: 0.0, hi: 0.0, blade_lo: 0.0, blade_hi: 0.0 }),
                SCRIPT,
            ),
            b(Box::new(Infeasible::TooShallow { id: 0, gap: 0.0, pitch: 0.0 }), SCRIPT),
            b(Box::new(infeasible()), SCRIPT),
            b(Box::new(Infeasible::Range(range())), SCRIPT),
            b(Box::new(PictureError::FrameSize), FAILED),
            b(Box::new(PictureError::Png(image::ImageError::IoError(io()))), FAILED),
            b(Box::new(ReadCaptureError::File { path: p(), message: s() }), BAD),
            b(Box::new(ReadCaptureError::Image { path: p(), cause: image::ImageError::IoError(io()) }), BAD),
            // NoAdapter, Device and Wgpu hold wgpu's errors, which only wgpu makes.
            b(Box::new(RenderError::Gpu(s())), BAD),
            b(Box::new(RenderError::Resolution { height: 0, width: 0, why: s() }), BAD),
            b(Box::new(RenderError::Scene(s())), BAD),
            b(Box::new(render()), BAD),
            b(Box::new(ExportError::File(file())), SCRIPT),
            b(Box::new(ExportError::Json(json())), SCRIPT),
            b(Box::new(ScriptError::Infeasible { step: 0, reason: infeasible() }), SCRIPT),
            b(
                Box::new(ScriptError::Export { step: 0, cause: Shared::new(ExportError::File(file())) }),
                SCRIPT,
            ),
            b(
                Box::new(ScriptError::Capture { step: None, cause: Shared::new(CaptureError::NoFrame) }),
                SCRIPT,
            ),
            b(Box::new(CaptureError::Render(render())), SCRIPT),
            b(Box::new(CaptureError::Picture(PictureError::FrameSize)), SCRIPT),
            b(Box::new(CaptureError::Record(json())), SCRIPT),
            b(Box::new(CaptureError::Write(file())), SCRIPT),
            b(Box::new(CaptureError::NoFrame), SCRIPT),
        ]
    }

    /// Cases, part 2 of 5.
    fn cases_2() -> Vec<(Box<dyn Error + Send + Sync>, u8)> {
        let b = |e: Box<dyn Error + Send + Sync>, code: u8| (e, code);
        vec![
            b(
                Box::new(ScriptError::Plan { step: 0, cause: StepCause::new(PlanCutError::GoalMisses) }),
                SCRIPT,
            ),
            b(Box::new(ScriptError::Generate { step: 0, cause: StepCause::message(s()) }), SCRIPT),
            b(Box::new(script()), SCRIPT),
            b(Box::new(ScriptError::Physics { step: 0, time: 0.0, notes: vec![] }), PHYSICS),
            b(Box::new(RunError::Script(script())), SCRIPT),
            b(
                Box::new(RunError::Script(ScriptError::Physics { step: 0, time: 0.0, notes: vec![] })),
                PHYSICS,
            ),
            b(Box::new(RunError::Stalled { steps: 0, seconds: 0.0 }), SCRIPT),
            b(Box::new(SnapshotError::Scripted), FAILED),
            b(Box::new(SnapshotError::NotStarted), FAILED),
            b(Box::new(SnapshotError::KnifeBusy), FAILED),
            b(Box::new(SecondWorldError::Run(RunError::Stalled { steps: 0, seconds: 0.0 })), SCRIPT),
            b(Box::new(SecondWorldError::Capture(script())), SCRIPT),
            b(Box::new(SecondWorldError::Cut(infeasible())), SCRIPT),
            b(Box::new(SecondWorldError::Render(render())), BAD),
            b(Box::new(SecondWorldError::Thread), FAILED),
            b(Box::new(SecondWorldError::Snapshot(SnapshotError::NotStarted)), FAILED),
            b(Box::new(SecondWorldError::Branch(s())), FAILED),
            b(Box::new(ShardProblem::Read(io())), SCRIPT),
            b(Box::new(ShardProblem::Sidecar(SidecarError::Missing(io()))), SCRIPT),
            b(Box::new(ShardProblem::Checksum { file: s(), sidecar: s() }), SCRIPT),
            b(Box::new(ShardProblem::Unreadable(shard())), SCRIPT),
            b(Box::new(ShardProblem::FirstId { sidecar: 0, manifest: 1 }), SCRIPT),
            b(Box::new(ShardProblem::Range { sidecar: 0, manifest: 1 }), SCRIPT),
            b(Box::new(ShardProblem::Stored { held: 0, sidecar: 1 }), SCRIPT),
            b(Box::new(ShardProblem::Resolution { frames: [1, 1], manifest: [2, 2] }), SCRIPT),
            b(Box::new(ShardProblem::Ids), SCRIPT),
            b(Box::new(ShardProblem::Seed { id: 0, drawn: 0, manifest_seed: 0, expected: 1 }), SCRIPT),
            b(Box::new(SidecarError::Missing(io())), SCRIPT),
            b(Box::new(SidecarError::Bad(json())), SCRIPT),
            b(Box::new(DatasetError::File(file())), FAILED),
            b(Box::new(dataset()), FAILED),
            b(Box::new(DatasetError::Encode { path: p(), cause: EncodeError::Json(json()) }), FAILED),
            b(Box::new(EncodeError::Json(json())), FAILED),
            b(Box::new(EncodeError::Shard(shard())), FAILED),
            b(Box::new(EncodeError::Picture(PictureError::FrameSize)), FAILED),
            b(Box::new(DatasetError::BadOutput { path: p(), message: s() }), BAD),
            b(Box::new(DatasetError::OtherDataset { path: p(), message: s() }), BAD),
            b(Box::new(DatasetError::NoDataset { path: p(), source: io() }), BAD),
            b(Box::new(DatasetError::BadManifest { path: p(), message: s() }), BAD),
            b(Box::new(DatasetError::NotAManifest { path: p(), cause: json() }), BAD),
            b(Box::new(DatasetError::CannotMakeOutput { path: p(), cause: io() }), BAD),
            b(Box::new(DatasetError::Config(scene())), BAD),
            b(Box::new(DatasetError::Shard(shard())), FAILED),
            b(Box::new(DatasetError::Render(render())), BAD),
            b(Box::new(ShardError::Io { path: p(), source: io() }), FAILED),
            b(Box::new(shard()), FAILED),
            b(Box::new(ShardError::Decode { path: p(), context: s(), cause: safetensors() }), FAILED),
            b(Box::new(ShardError::SampleMetadata { path: p(), cause: json() }), FAILED),
            b(Box::new(ShardError::FrameSize { id: 0, got: (1, 1), want: (2, 2) }), FAILED),
            b(Box::new(ShardError::Encode(safetensors())), FAILED),
            b(Box::new(ShardError::Metadata(json())), FAILED),
            b(Box::new(ModelError::Config { field: "x", message: s() }), BAD),
            b(Box::new(ModelError::Shape { what: "x", expected: vec![], got: vec![1] }), FAILED),
            b(Box::new(ModelError::PreparedMismatch { network: "x", prepared: "y" }), FAILED),
        ]
    }

    /// Cases, part 3 of 5.
    fn cases_3() -> Vec<(Box<dyn Error + Send + Sync>, u8)> {
        let b = |e: Box<dyn Error + Send + Sync>, code: u8| (e, code);
        vec![
            b(Box::new(model()), FAILED),
            b(Box::new(ModelError::LossWeights(s())), BAD),
            b(
                Box::new(ModelError::Data {
                    what: "x",
                    cause: burn::tensor::DataError::DTypeMismatch {
                        expected: burn::tensor::DType::F32,
                        actual: burn::tensor::DType::F16,
                    },
                }),
                FAILED,
            ),
            b(Box::new(NetworkFileError::Read(io())), BAD),
            b(Box::new(NetworkFileError::Format(json())), BAD),
            b(Box::new(NetworkFileError::Weights(burn::store::RecordError::Io(s()))), BAD),
            b(Box::new(TrainError::Config(scene())), BAD),
            b(Box::new(TrainError::Model(model())), BAD),
            b(Box::new(TrainError::Data(dataset())), BAD),
            b(Box::new(TrainError::Resolution { data: (1, 1), model: (2, 2) }), BAD),
            b(Box::new(TrainError::TooFewSamples { split: "train", found: 0, needed: 1 }), BAD),
            b(Box::new(TrainError::Io { path: p(), source: io() }), FAILED),
            b(Box::new(TrainError::Checkpoint { path: p(), message: s() }), BAD),
            b(Box::new(TrainError::Negatives { path: p(), message: s() }), BAD),
            b(Box::new(TrainError::NotNegatives { path: p(), cause: json() }), BAD),
            b(Box::new(TrainError::NegativesDecode { path: p(), context: s(), cause: safetensors() }), BAD),
            b(
                Box::new(TrainError::CheckpointFile {
                    path: p(),
                    cause: CheckpointFileError::Encode(json()),
                }),
                BAD,
            ),
            b(Box::new(CheckpointFileError::WriteWeights(NetworkFileError::Read(io()))), BAD),
            b(Box::new(CheckpointFileError::WriteOptimizer(burn::store::RecordError::Io(s()))), BAD),
            b(Box::new(CheckpointFileError::Encode(json())), BAD),
            b(Box::new(CheckpointFileError::Unreadable(json())), BAD),
            b(Box::new(CheckpointFileError::Config(NetworkFileError::Format(json()))), BAD),
            b(Box::new(CheckpointFileError::LoadWeights(NetworkFileError::Read(io()))), BAD),
            b(Box::new(CheckpointFileError::LoadOptimizer(burn::store::RecordError::Io(s()))), BAD),
            b(
                Box::new(TrainError::NegativesFit {
                    path: p(),
                    cause: OutcomesMismatch::NegativesNotFirst { n: 1 },
                }),
                BAD,
            ),
            b(Box::new(train()), BAD),
            b(Box::new(TrainError::NonFinite { step: 0, value: f64::NAN }), FAILED),
            b(Box::new(TrainError::Mirror { data: p(), why: s() }), BAD),
            b(Box::new(TrainError::OtherCamera { data: p(), what: s() }), BAD),
        ]
    }

    /// Cases, part 4 of 5.
    fn cases_4() -> Vec<(Box<dyn Error + Send + Sync>, u8)> {
        let b = |e: Box<dyn Error + Send + Sync>, code: u8| (e, code);
        vec![
            b(
                Box::new(TrainError::DepthRange {
                    data: p(),
                    near_m: 0.0,
                    far_m: 1.0,
                    near_fraction: 0.5,
                    far_fraction: 0.0,
                    seen_m: (0.0, 1.0),
                    suggest_m: (0.0, 1.0),
                    samples: 1,
                }),
                BAD,
            ),
            b(Box::new(TrainError::Plot { path: p(), message: s() }), FAILED),
            b(Box::new(TrainError::Drawing { path: p(), cause: Box::new(io()) }), FAILED),
            b(Box::new(OutcomesMismatch::TargetsCover { covered: 0, trained: 1 }), BAD),
            b(Box::new(OutcomesMismatch::TargetsStateLen { got: 0, pairs: 1 }), BAD),
            b(Box::new(OutcomesMismatch::NegativesNotFirst { n: 1 }), BAD),
            b(Box::new(OutcomesMismatch::NegativesStateLen { got: 0, pairs: 1 }), BAD),
            b(Box::new(PlanError::Config { field: "x", message: s() }), BAD),
            b(Box::new(PlanError::LossShape { expected: 1, got: 0 }), FAILED),
            b(Box::new(PlanError::Model(model())), FAILED),
            b(Box::new(PlanError::Sim(SimError::Panicked)), FAILED),
            b(Box::new(SimError::Interrupted), INTERRUPTED),
            b(Box::new(SimError::Panicked), FAILED),
            b(Box::new(SimError::failed(io())), FAILED),
            b(Box::new(SolveError::Interrupted), INTERRUPTED),
            b(Box::new(SolveError::Config(s())), BAD),
            b(Box::new(SolveError::Plan(PlanError::LossShape { expected: 1, got: 0 })), FAILED),
            b(Box::new(SolveError::Model(ModelError::Config { field: "x", message: s() })), BAD),
            b(Box::new(BudgetError { what: s(), lower: vec![], at_most: 0 }), BAD),
            b(Box::new(PlanCutError::SecondWorld(SecondWorldError::Thread)), SCRIPT),
            b(Box::new(PlanCutError::GoalMisses), SCRIPT),
            b(Box::new(PlanCutError::NotReplayed), SCRIPT),
            b(Box::new(PlanCutError::Model { dir: p(), cause: Box::new(train()) }), SCRIPT),
            b(Box::new(PlanCutError::OtherCamera { what: s() }), SCRIPT),
            b(Box::new(PlanCutError::State(Box::new(train()))), SCRIPT),
            b(Box::new(PlanCutError::Solve(SolveError::Interrupted)), SCRIPT),
            b(Box::new(PlanCutError::Write { path: p(), cause: WriteError::File(file()) }), SCRIPT),
            b(Box::new(WriteError::Picture(PictureError::FrameSize)), SCRIPT),
            b(Box::new(WriteError::Json(json())), SCRIPT),
            b(Box::new(WriteError::File(file())), SCRIPT),
            b(Box::new(EvalError::Train(train())), BAD),
            b(Box::new(EvalError::Train(TrainError::Io { path: p(), source: io() })), FAILED),
            b(Box::new(EvalError::Config(s())), BAD),
            b(Box::new(EvalError::Manifest(scene())), BAD),
            b(Box::new(EvalError::Render(render())), BAD),
            b(Box::new(EvalError::Replay { id: 0, cause: SimError::Panicked }), FAILED),
            b(Box::new(EvalError::Plan(PlanError::LossShape { expected: 1, got: 0 })), BAD),
            b(Box::new(EvalError::Draw { id: 0, source: DrawError::NoCut }), FAILED),
            b(Box::new(EvalError::Draw { id: 0, source: DrawError::DoesNotFit(scene()) }), BAD),
            b(Box::new(EvalError::Empty(s())), BAD),
            b(Box::new(EvalError::Model(ModelError::Config { field: "x", message: s() })), FAILED),
            b(Box::new(EvalError::Capture { path: p(), message: s() }), BAD),
            b(Box::new(EvalError::CaptureRecord { path: p(), cause: io() }), BAD),
            b(Box::new(EvalError::NotACaptureRecord { path: p(), cause: json() }), BAD),
            b(Box::new(EvalError::Budget(BudgetError { what: s(), lower: vec![], at_most: 0 })), BAD),
            b(Box::new(EvalError::Interrupted), INTERRUPTED),
            b(Box::new(DrawError::Describe(ron::Error::Eof)), FAILED),
            b(Box::new(DrawError::DoesNotFit(scene())), BAD),
        ]
    }

    /// Cases, part 5 of 5.
    fn cases_5() -> Vec<(Box<dyn Error + Send + Sync>, u8)> {
        let b = |e: Box<dyn Error + Send + Sync>, code: u8| (e, code);
        vec![
            b(Box::new(DrawError::NoEarlierCut), FAILED),
            b(Box::new(DrawError::EarlierCutRejected(infeasible())), FAILED),
            b(Box::new(DrawError::EarlierCutRefused), FAILED),
            b(Box::new(DrawError::NoCut), FAILED),
            b(Box::new(DrawError::CutRejected(infeasible())), FAILED),
            b(Box::new(DrawError::CutRefused), FAILED),
            b(Box::new(DrawError::Capture(script())), FAILED),
            b(Box::new(DrawError::NonFinite), FAILED),
            b(Box::new(DrawError::TooFast), FAILED),
            b(Box::new(DrawError::LeftBoard), FAILED),
            b(Box::new(DrawError::InsideBoard), FAILED),
            b(Box::new(DrawError::Degenerate), FAILED),
            b(Box::new(DrawError::VolumeNotConserved), FAILED),
            b(Box::new(DrawError::ReplayMismatch { id: 0, made: 0, recorded: 1 }), FAILED),
            b(
                Box::new(DrawError::SequenceCut { cut: Manipulation::default(), source: infeasible() }),
                FAILED,
            ),
            b(Box::new(DrawError::RecordedCut(infeasible())), FAILED),
            b(Box::new(DrawError::NoGoalCut), FAILED),
            b(Box::new(DrawError::GoalCut(infeasible())), FAILED),
            b(Box::new(DrawError::GoalCutRefused), FAILED),
            b(Box::new(DrawError::Snapshot(SnapshotError::KnifeBusy)), FAILED),
            b(Box::new(GenerateStepError::Config(scene())), BAD),
            b(Box::new(NegativesError::Train(train())), BAD),
            b(Box::new(NegativesError::Train(TrainError::Io { path: p(), source: io() })), FAILED),
            b(
                Box::new(NegativesError::File {
                    path: p(),
                    cause: Box::new(NegativesFileError::Json(json())),
                }),
                BAD,
            ),
            b(Box::new(NegativesFileError::Json(json())), BAD),
            b(Box::new(NegativesFileError::Write(file())), BAD),
            b(Box::new(NegativesFileError::Renderer(render())), BAD),
            b(Box::new(NegativesFileError::Sample { id: 0, cause: DrawError::NoCut }), BAD),
            b(Box::new(NegativesFileError::Encode(safetensors())), BAD),
            b(Box::new(GenerateStepError::Generate(dataset())), FAILED),
        ]
    }

    /// Each error, as the binary would meet it, and the code it must give.
    fn cases() -> Vec<(Box<dyn Error + Send + Sync>, u8)> {
        [cases_1(), cases_2(), cases_3(), cases_4(), cases_5()].into_iter().flatten().collect()
    }

    #[test]
    fn every_variant_gives_its_exit_code() {
        for (e, code) in cases() {
            let e: &(dyn Error + 'static) = e.as_ref();
            let kind = exit_kind(e).unwrap_or_else(|| panic!("{e:?} is not one of the crate's errors"));
            assert_eq!(kind.code(), code, "{e:?}");
            assert_eq!(exit_kind_of_chain(e).code(), code, "{e:?}");
        }
    }

    #[test]
    fn the_first_of_the_crates_errors_in_a_chain_decides() {
        #[derive(Debug, thiserror::Error)]
        #[error("while doing it")]
        struct Context(#[source] RunError);
        let e = Context(RunError::Script(ScriptError::Physics { step: 0, time: 0.0, notes: vec![] }));
        assert_eq!(exit_kind(&e), None);
        assert_eq!(exit_kind_of_chain(&e), ExitKind::Physics);
        assert_eq!(exit_kind_of_chain(&io()), ExitKind::Failed);
    }
}
