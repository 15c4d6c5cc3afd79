//! `mandoline plan` (a data-set sample or two captures) and
//! `mandoline eval-plan`.

use super::pct;
use crate::core::manipulation::NAMES;
use crate::lab::eval::PlanEval;
use crate::lab::eval::plan::PlannedSample;
use std::fmt;
use std::path::Path;

/// What `plan --data --id` prints before its figure: the plan against the
/// truth, and how its execution went.
#[derive(Clone, Copy, Debug)]
pub struct PlanSummary<'a> {
    /// The planner's name.
    pub planner: &'a str,
    /// The planned sample.
    pub sample: &'a PlannedSample,
}

impl fmt::Display for PlanSummary<'_> {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        let s = self.sample;
        writeln!(
            f,
            "sample {} ({} earlier cuts), planner {}: {:.2} s, {} loss evaluations, loss {:.6}",
            s.id, s.earlier_cuts, self.planner, s.seconds, s.evaluations, s.loss
        )?;
        writeln!(f, "{:>6} {:>10} {:>10} {:>10}", "", "plan", "truth", "|error|")?;
        for (name, (p, t)) in NAMES.iter().zip(s.plan.iter().zip(&s.truth)) {
            writeln!(f, "{:>6} {:>10.4} {:>10.4} {:>10.4}", name, p, t, (p - t).abs())?;
        }
        writeln!(f, "(metres and radians, board coordinates)")?;
        match (s.success, s.mse_executed_initial) {
            (Some(ok), Some((e, i))) => writeln!(
                f,
                "executed: {} ({}; MSE to the goal {e:.6}, the initial state's {i:.6})",
                if ok { "success" } else { "failure" },
                s.executed_note
            ),
            _ => writeln!(f, "executed: failure ({})", s.executed_note),
        }
    }
}

/// What `plan --initial --goal` prints before its figure: the plan in
/// board coordinates (there is no truth, and no world to execute it in).
#[derive(Clone, Copy, Debug)]
pub struct CapturePlanSummary<'a> {
    /// The planner's name.
    pub planner: &'a str,
    /// Wall time, seconds.
    pub seconds: f64,
    /// Loss evaluations made.
    pub evaluations: usize,
    /// The loss at the plan.
    pub loss: f32,
    /// The plan (metres, radians).
    pub plan: &'a [f64],
}

impl fmt::Display for CapturePlanSummary<'_> {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        writeln!(
            f,
            "planner {}: {:.2} s, {} loss evaluations, loss {:.6} (no feasibility check: captures carry no pieces)",
            self.planner, self.seconds, self.evaluations, self.loss
        )?;
        for (name, v) in NAMES.iter().zip(self.plan) {
            writeln!(f, "{name:>6} {v:>10.4}")?;
        }
        writeln!(f, "(metres and radians, board coordinates)")
    }
}

/// The report of `eval-plan`: Table I, executed-plan success,
/// feasibility and time per plan.
#[derive(Clone, Copy, Debug)]
pub struct EvalPlanSummary<'a> {
    /// `model PATH`, `model PATH (the default)` or `no model`.
    pub what: &'a str,
    /// The data set's folder.
    pub data: &'a Path,
    /// The split (lower case).
    pub split: &'a str,
    /// The parameters held at their true values (`--fix`), if any.
    pub fixed: &'a [String],
    /// Whether candidates were checked for feasibility.
    pub check_feasibility: bool,
    /// The evaluation.
    pub report: &'a PlanEval,
}

impl fmt::Display for EvalPlanSummary<'_> {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        let r = self.report;
        writeln!(
            f,
            "planner {}, {}, data {}, {} split: {} samples",
            r.planner,
            self.what,
            self.data.display(),
            self.split,
            r.samples
        )?;
        if !self.fixed.is_empty() {
            writeln!(f, "held at the true values: {}", self.fixed.join(", "))?;
        }
        if r.steps > 1 {
            writeln!(
                f,
                "goals of {} cuts, planned and executed one at a time; Table I compares the first plan with the goal's first cut; {} goal(s) could not be made",
                r.steps, r.goals_not_made
            )?;
        }
        writeln!(f)?;
        table_one(f, r)?;
        writeln!(f)?;
        self.execution(f)
    }
}

impl EvalPlanSummary<'_> {
    /// Executed-plan success, feasibility and time per plan.
    fn execution(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        let r = self.report;
        writeln!(f, "executed-plan success: {}", pct(&r.executed_success))?;
        writeln!(f, "  single cuts: {}", pct(&r.executed_success_single))?;
        writeln!(f, "  sequential cuts: {}", pct(&r.executed_success_sequential))?;
        writeln!(f, "  plans that could not be executed: {}", r.not_executable)?;
        if self.check_feasibility {
            writeln!(
                f,
                "  feasibility: {} candidate(s) refused before scoring; {} planning step(s) found no feasible cut",
                r.infeasible_candidates, r.no_feasible_plan
            )?;
        } else {
            writeln!(f, "  feasibility: not checked (--no-feasibility)")?;
        }
        writeln!(f, "time per plan: median {:.2} s, p95 {:.2} s", r.plan_seconds.median, r.plan_seconds.p95)
    }
}

/// Table I: the plans' position and angle errors.
fn table_one(f: &mut fmt::Formatter<'_>, r: &PlanEval) -> fmt::Result {
    writeln!(f, "Table I (plan position error)      min        max       mean")?;
    let p = &r.position_error_m;
    for (n, s) in [
        ("|dx| m", p.x),
        ("|dy| m", p.y),
        ("|dz| m", p.z),
        ("|dyaw| rad", r.yaw_error_rad),
        ("true contact to plan plane m", r.plane_offset_m),
        ("plane angle rad", r.normal_angle_rad),
    ] {
        writeln!(f, "{n:<28} {:>10.4} {:>10.4} {:>10.4}", s.min, s.max, s.mean)?;
    }
    Ok(())
}
