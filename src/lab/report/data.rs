//! `mandoline verify` and `mandoline negatives`.

use crate::lab::negatives::NegativesReport;
use std::fmt;
use std::path::Path;

/// What `verify` found: every shard good (printed to stdout), or the bad
/// ones (printed to stderr; the command exits 3).
#[derive(Clone, Debug)]
pub struct VerifySummary<'a> {
    /// The data set's folder.
    pub dir: &'a Path,
    /// Its shards.
    pub shards: usize,
    /// Its sample ids.
    pub samples: u64,
    /// Each bad shard's file and problem.
    pub bad: Vec<(String, String)>,
}

impl VerifySummary<'_> {
    /// Whether every shard verified.
    pub fn is_ok(&self) -> bool {
        self.bad.is_empty()
    }
}

impl fmt::Display for VerifySummary<'_> {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        if self.is_ok() {
            return writeln!(
                f,
                "{}: {} shard(s) verified ({} sample ids)",
                self.dir.display(),
                self.shards,
                self.samples
            );
        }
        for (file, problem) in &self.bad {
            writeln!(f, "bad shard {}: {problem}", self.dir.join(file).display())?;
        }
        writeln!(f, "{} of {} shard(s) are bad", self.bad.len(), self.shards)
    }
}

/// What `negatives` made.
#[derive(Clone, Copy, Debug)]
pub struct NegativesSummary<'a> {
    /// The negatives' folder.
    pub out: &'a Path,
    /// Negatives per sample (two signs of each shift).
    pub per_sample: usize,
    /// Their size, height and width.
    pub size: [usize; 2],
    /// The run.
    pub report: &'a NegativesReport,
}

impl fmt::Display for NegativesSummary<'_> {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        let r = self.report;
        writeln!(
            f,
            "{}: negatives of {} samples ({} per sample, {}x{}): {} simulated, {} missed every piece (the initial state), {} could not be made; {} part(s) written, {} kept",
            self.out.display(),
            r.samples,
            self.per_sample,
            self.size[0],
            self.size[1],
            r.simulated,
            r.missed,
            r.left_out,
            r.parts_written,
            r.parts_kept
        )
    }
}
