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
        export::ExportError,
        script::ScriptError,
        run::RunError,
        run::SnapshotError,
        run::SecondWorldError,
        dataset::ShardProblem,
        dataset::SidecarError,
        dataset::DatasetError,
        dataset::ShardError,
        crate::learn::model::ModelError,
        crate::learn::model::NetworkFileError,
        crate::learn::train::TrainError,
        crate::learn::train::OutcomesMismatch,
        crate::plan::planner::PlanError,
        crate::plan::solve::SolveError,
        crate::plan::solve::BudgetError,
        crate::plan::planner::SimError,
        crate::plan::driver::PlanCutError,
        crate::plan::driver::WriteError,
        crate::lab::eval::EvalError,
        crate::lab::generate::DrawError,
        crate::lab::generate::GenerateStepError,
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
