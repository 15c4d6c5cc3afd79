//! `mandoline predict` and `mandoline eval-predict`.

use super::pct;
use crate::lab::eval::{Discrimination, PredictEval};
use std::fmt;
use std::path::Path;

/// What `predict` prints after writing its figure.
#[derive(Clone, Copy, Debug)]
pub struct PredictSummary<'a> {
    /// Samples in the figure.
    pub samples: usize,
    /// The split they came from (lower case).
    pub split: &'a str,
    /// The model's training step.
    pub step: u64,
    /// The figure.
    pub out: &'a Path,
    /// How the depth tiles are coloured ([`crate::lab::eval::depth_note`]).
    pub depth_note: &'a str,
}

impl fmt::Display for PredictSummary<'_> {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        writeln!(
            f,
            "{} sample(s) of the {} split, model at step {} : wrote {}",
            self.samples,
            self.split,
            self.step,
            self.out.display()
        )?;
        writeln!(
            f,
            "rows: samples; columns: initial | goal | prediction; RGB above depth ({})",
            self.depth_note
        )
    }
}

/// The report of `eval-predict`: the model's losses and cut
/// discrimination, the table of every predictor, the distractors and the
/// replay check.
#[derive(Clone, Copy, Debug)]
pub struct EvalPredictSummary<'a> {
    /// `model PATH (step N)` or `baselines only`.
    pub what: &'a str,
    /// The data set's folder.
    pub data: &'a Path,
    /// The split (lower case).
    pub split: &'a str,
    /// Whether a model was judged.
    pub with_model: bool,
    /// The evaluation.
    pub report: &'a PredictEval,
}

impl fmt::Display for EvalPredictSummary<'_> {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        let r = self.report;
        writeln!(
            f,
            "{}, data {}, {} split: {} samples",
            self.what,
            self.data.display(),
            self.split,
            r.samples
        )?;
        if let Some(l) = &r.losses {
            writeln!(f, "loss_s {:.6}", l.loss_s)?;
            writeln!(f, "loss_c {:.6}", l.loss_c)?;
            writeln!(f, "loss_r {:.6}", l.loss_r)?;
        }
        if let Some(l) = r.mirror_averaged_loss_s {
            writeln!(f, "judged by the mirror-averaged prediction: its loss_s {l:.6}")?;
        }
        if self.with_model {
            model_discrimination(f, r)?;
        }
        writeln!(f)?;
        predictor_table(f, r, self.with_model)?;
        baseline_notes(f, r)?;
        writeln!(f)?;
        distractors_and_replay(f, r)
    }
}

/// The model's cut discrimination, whole and by shift, yaw and ingredient.
fn model_discrimination(f: &mut fmt::Formatter<'_>, r: &PredictEval) -> fmt::Result {
    if let Some(spread) = r.expected_spread {
        writeln!(
            f,
            "cut discrimination against expected outcomes @1cm (spread {} mm): {}",
            spread.name(),
            pct(&r.cut_discrimination_expected_1cm)
        )?;
        writeln!(
            f,
            "  single cuts: {}, sequential cuts: {}",
            pct(&r.expected.single_cuts),
            pct(&r.expected.sequential_cuts)
        )?;
    }
    writeln!(
        f,
        "cut-discrimination accuracy @1cm against the one stored settle: {}",
        pct(&r.cut_discrimination_1cm)
    )?;
    writeln!(f, "  single cuts: {}", pct(&r.single_cuts))?;
    writeln!(f, "  sequential cuts: {}", pct(&r.sequential_cuts))?;
    for (shift, t) in &r.by_shift {
        writeln!(f, "  beats both distractors at +-{:.0} cm: {}", shift * 100.0, pct(t))?;
    }
    let mut lower = 0.0;
    for (edge, t) in &r.by_yaw {
        writeln!(f, "  |yaw| {lower:.2}-{edge:.2} rad: {}", pct(t))?;
        lower = *edge;
    }
    for (kind, t) in &r.by_ingredient {
        writeln!(f, "  {kind}: {}", pct(t))?;
    }
    Ok(())
}

/// One row per predictor (the model, each baseline): as is, blurred and
/// against expected outcomes.
fn predictor_table(f: &mut fmt::Formatter<'_>, r: &PredictEval, with_model: bool) -> fmt::Result {
    let model_whole = Discrimination {
        all: r.cut_discrimination_1cm,
        single_cuts: r.single_cuts,
        sequential_cuts: r.sequential_cuts,
        by_shift: r.by_shift.clone(),
        by_yaw: r.by_yaw.clone(),
        by_ingredient: r.by_ingredient.clone(),
        failed_ids: r.failed_ids.clone(),
    };
    let mut rows: Vec<(&str, &Discrimination, &Discrimination, &Discrimination)> = Vec::new();
    if with_model {
        rows.push(("model", &model_whole, &r.blurred, &r.expected));
    }
    for b in &r.baselines {
        rows.push((b.name.as_str(), &b.whole_image, &b.blurred, &b.expected));
    }
    let expected_head = r.expected_spread.map(|e| format!("expected, spread {} mm", e.name()));
    writeln!(
        f,
        "{:<16} {:>24} {:>24} {:>24}{}",
        "cut discrim @1cm",
        "as is",
        format!("both blurred {} px", r.blur_px),
        "blurred: single / seq.",
        expected_head
            .as_ref()
            .map_or(String::new(), |h| format!(" {h:>24} {:>24}", "expected: single / seq."))
    )?;
    for (name, whole, blurred, expected) in rows {
        writeln!(
            f,
            "{name:<16} {:>24} {:>24} {:>11.1} % / {:.1} %{}",
            pct(&whole.all),
            pct(&blurred.all),
            100.0 * blurred.single_cuts.accuracy(),
            100.0 * blurred.sequential_cuts.accuracy(),
            if expected_head.is_some() {
                format!(
                    " {:>24} {:>11.1} % / {:.1} %",
                    pct(&expected.all),
                    100.0 * expected.single_cuts.accuracy(),
                    100.0 * expected.sequential_cuts.accuracy()
                )
            } else {
                String::new()
            }
        )?;
    }
    Ok(())
}

/// Samples not judged against expected outcomes, and each baseline's
/// settle sensitivity and samples not judged.
fn baseline_notes(f: &mut fmt::Formatter<'_>, r: &PredictEval) -> fmt::Result {
    if r.expected_not_judged > 0 {
        writeln!(
            f,
            "expected outcomes: {} samples not judged (no spread of the true cut or of any distractor could be made)",
            r.expected_not_judged
        )?;
    }
    for b in &r.baselines {
        if let Some(s) = b.settle_sensitivity {
            writeln!(
                f,
                "settle sensitivity ({}): median MSE to the truth {:.2} % of the initial state's, over {} samples",
                b.name,
                100.0 * s,
                b.settle_fractions.len()
            )?;
        }
    }
    for b in r.baselines.iter().filter(|b| b.not_judged > 0) {
        writeln!(
            f,
            "{}: not judged on {} samples (none of its shifted cuts could be made)",
            b.name, b.not_judged
        )?;
    }
    Ok(())
}

/// The distractors made, and whether the true cuts replayed as stored.
fn distractors_and_replay(f: &mut fmt::Formatter<'_>, r: &PredictEval) -> fmt::Result {
    writeln!(
        f,
        "distractors: {} simulated, {} missed every piece (judged as the initial state), {} left out",
        r.distractors_simulated,
        r.distractors_missed,
        r.distractors_left_out.values().sum::<usize>()
    )?;
    for (why, n) in &r.distractors_left_out {
        writeln!(f, "  left out ({why}): {n}")?;
    }
    if r.samples_without_distractors > 0 {
        writeln!(f, "samples with no usable distractor (not judged): {}", r.samples_without_distractors)?;
    }
    writeln!(
        f,
        "replay check: {} of {} true cuts replayed differently from the stored post-state (largest mean |difference| {:.2e}){}",
        r.replay_mismatches,
        r.samples,
        r.replay_max_mean_abs_diff,
        if r.replay_mismatch_ids.is_empty() {
            String::new()
        } else {
            format!("; sample ids {:?}", r.replay_mismatch_ids)
        }
    )
}
