//! `mandoline generate`: what a generation stored, rejected and kept.

use super::ProfileTable;
use crate::lab::generate::{GenerateReport, ShardSelection};
use std::fmt;
use std::path::Path;

/// What `generate` prints.
#[derive(Clone, Debug)]
pub struct GenerateSummary<'a> {
    /// The data set's name.
    pub name: &'a str,
    /// Its folder.
    pub out: &'a Path,
    /// This run's shard job.
    pub shard: ShardSelection,
    /// Worker jobs.
    pub jobs: usize,
    /// The generation.
    pub report: &'a GenerateReport,
    /// Where the time went (`--profile`).
    pub profile: Option<ProfileTable>,
}

impl fmt::Display for GenerateSummary<'_> {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        let (report, jobs) = (self.report, self.jobs);
        writeln!(
            f,
            "data set {} in {}: shard job {}/{} with {jobs} job(s), renderer {}",
            self.name,
            self.out.display(),
            self.shard.index,
            self.shard.count,
            report.renderer
        )?;
        writeln!(
            f,
            "accepted {} sample(s) in {} new shard(s) ({} kept from an earlier run); {:.1} samples/s ({:.1} s)",
            report.accepted,
            report.written_shards,
            report.resumed_shards,
            report.samples_per_second(),
            report.seconds
        )?;
        for (other, n) in &report.kept_other_renderer {
            writeln!(
                f,
                "warning: {n} kept shard(s) were rendered by {other}, this run by {}: renderers (and wgpu's GL and \
                 Vulkan backends) can differ in a few bytes, so the data set is not byte for byte one run's; to match \
                 them, set WGPU_BACKEND (gl or vulkan) or --renderer to theirs",
                report.renderer
            )?;
        }
        let total_rejected: u64 = report.rejected.values().sum();
        writeln!(f, "rejected draws (each redrawn): {total_rejected}")?;
        for (reason, n) in &report.rejected {
            writeln!(f, "  {reason}: {n}")?;
        }
        if report.missing > 0 {
            writeln!(f, "sample ids that failed every draw (not stored): {}", report.missing)?;
        }
        let (samples, lifts) = report.depenetrated;
        writeln!(
            f,
            "stored samples in which a piece was lifted back out of the board: {samples} ({lifts} correction(s))"
        )?;
        if let Some(p) = &report.preview {
            writeln!(f, "preview: {}", p.display())?;
        }
        if let Some(profile) = &self.profile {
            write!(f, "{profile}")?;
        }
        Ok(())
    }
}

impl GenerateSummary<'_> {
    /// The heading of `generate --profile`'s table.
    pub fn profile_heading(accepted: u64, jobs: usize) -> String {
        format!(
            "where the time went, ms per stored sample ({accepted} stored, {jobs} job(s); wall is summed over jobs):"
        )
    }
}
