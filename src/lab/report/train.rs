//! `mandoline train`: the progress lines and the summary.

use crate::learn::train::{TrainEvent, TrainReport};
use std::fmt;

/// What a training event shows: a line above the progress bar, or the
/// bar's message.
#[derive(Clone, Debug, PartialEq)]
pub enum ProgressText {
    /// A line printed above the bar (the start, a validation).
    Line(String),
    /// The bar's message (a step's losses, with the last validation's).
    Message(String),
}

/// Turns training events into progress text; remembers the last
/// validation loss for the steps' messages.
#[derive(Clone, Debug)]
pub struct TrainProgress {
    name: String,
    last_val: String,
}

impl TrainProgress {
    /// Progress of the run named `name`.
    pub fn new(name: &str) -> Self {
        Self { name: name.to_string(), last_val: String::new() }
    }

    /// What `e` shows.
    pub fn text(&mut self, e: &TrainEvent) -> ProgressText {
        match e {
            TrainEvent::Started { step, train_samples, validation_samples, parameters, .. } => {
                ProgressText::Line(format!(
                    "training {} ({parameters} parameters) on {train_samples} samples, validating on {validation_samples}{}",
                    self.name,
                    if *step > 0 { format!(", resumed at step {step}") } else { String::new() }
                ))
            }
            TrainEvent::Step { losses, .. } => ProgressText::Message(format!(
                "loss_s {:.5} loss_c {:.5} loss_r {:.5}{}",
                losses.loss_s, losses.loss_c, losses.loss_r, self.last_val
            )),
            TrainEvent::Validated { step, losses, best } => {
                self.last_val = format!("  | val loss_s {:.5}", losses.loss_s);
                ProgressText::Line(format!(
                    "step {step}: validation loss_s {:.6} loss_c {:.6} loss_r {:.6}{}",
                    losses.loss_s,
                    losses.loss_c,
                    losses.loss_r,
                    if *best { "  (best: saved)" } else { "" }
                ))
            }
        }
    }
}

/// What `train` prints when it stops.
#[derive(Clone, Copy, Debug)]
pub struct TrainSummary<'a> {
    /// The run's name.
    pub name: &'a str,
    /// The run.
    pub report: &'a TrainReport,
}

impl fmt::Display for TrainSummary<'_> {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        let report = self.report;
        writeln!(
            f,
            "{}: {} step(s) this run ({} in all), median {:.0} ms a step, {:.1} min; stopped: {}",
            self.name,
            report.steps_this_run,
            report.steps,
            report.median_step_ms,
            report.seconds / 60.0,
            report.stopped
        )?;
        if let Some((step, l)) = report.best {
            writeln!(
                f,
                "best validation at step {step}: loss_s {:.6} loss_c {:.6} loss_r {:.6}",
                l.loss_s, l.loss_c, l.loss_r
            )?;
        }
        for file in ["best", "last", "losses.csv", "loss_curve.png"] {
            writeln!(f, "wrote {}", report.out_dir.join(file).display())?;
        }
        Ok(())
    }
}
