//! What the commands print: each report a type with a `Display` impl, so
//! that the binary only parses, dispatches and prints them. A report
//! writes whole lines, each ending in a line break.

mod data;
mod generate;
mod plan;
mod predict;
mod scene;
mod train;

pub use data::{NegativesSummary, VerifySummary};
pub use generate::GenerateSummary;
pub use plan::{CapturePlanSummary, EvalPlanSummary, PlanSummary};
pub use predict::{EvalPredictSummary, PredictSummary};
pub use scene::{PhysicsFaults, SceneSummary, fragments_csv};
pub use train::{ProgressText, TrainProgress, TrainSummary};

use crate::core::profile::{PhaseProfile, process_cpu_time, table};
use crate::lab::eval::Tally;
use std::fmt;

/// Where the time went: a heading and the phase table of a profiled run
/// (`--profile`), after a blank line.
#[derive(Clone, Debug)]
pub struct ProfileTable {
    heading: String,
    table: String,
}

impl ProfileTable {
    /// The table of `profile`'s phases per `per` items (samples, plans),
    /// with the process's CPU time so far.
    pub fn new(heading: String, profile: &PhaseProfile, per: u64) -> Self {
        Self { heading, table: table(&profile.totals(), per, process_cpu_time()) }
    }
}

impl fmt::Display for ProfileTable {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        writeln!(f, "\n{}", self.heading)?;
        f.write_str(&self.table)
    }
}

/// A tally as `75.0 % (3/4)`.
fn pct(t: &Tally) -> String {
    format!("{:.1} % ({}/{})", 100.0 * t.accuracy(), t.correct, t.judged)
}
