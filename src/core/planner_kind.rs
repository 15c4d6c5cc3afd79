//! The planner kinds, named alike by the command line (`--planner
//! backprop|cem|sim-cem|random|truth-shift:<mm>`) and by a scene's
//! `PlanCut` step (`planner: Backprop`, `Cem`, `SimCem`, `Random` or
//! `TruthShift(<micrometres>)`). The planners are in [`crate::plan`].

/// Which planner: the one enum the command line (`--planner`) and a
/// scene's `PlanCut` step (`planner:`) both name.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
pub enum PlannerKind {
    /// Gradient descent through the model with iRprop-, batched restarts.
    #[default]
    Backprop,
    /// The cross-entropy method on the model, the same number of forward passes.
    Cem,
    /// The cross-entropy method with the simulator in the loop: each
    /// candidate is simulated and rendered, no model.
    SimCem,
    /// A baseline: one uniformly random cut (a feasible one when the
    /// feasibility check is on), no model and no search.
    Random,
    /// A ceiling, not a planner: the true cut with its contact point moved
    /// this many micrometres along the cut's normal in the board plane
    /// (`+` for even seeds, `-` for odd ones), to measure how executed
    /// success falls with the plane's error (`truth-shift:<mm>`).
    TruthShift(u32),
}

impl std::str::FromStr for PlannerKind {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, String> {
        match s {
            "backprop" => Ok(Self::Backprop),
            "cem" => Ok(Self::Cem),
            "sim-cem" => Ok(Self::SimCem),
            "random" => Ok(Self::Random),
            _ => match s.strip_prefix("truth-shift:").map(str::parse::<f64>) {
                Some(Ok(mm)) if mm.is_finite() && (0.0..=100.0).contains(&mm) => {
                    Ok(Self::TruthShift((mm * 1000.0).round() as u32))
                }
                Some(_) => Err(format!("{s:?}: give truth-shift:<mm> with 0 <= mm <= 100")),
                None => Err(format!(
                    "unknown planner {s:?}: use backprop, cem, sim-cem, random or truth-shift:<mm>"
                )),
            },
        }
    }
}

impl PlannerKind {
    /// Its name as the command line writes it.
    pub fn name(&self) -> &'static str {
        match self {
            Self::Backprop => "backprop",
            Self::Cem => "cem",
            Self::SimCem => "sim-cem",
            Self::Random => "random",
            Self::TruthShift(_) => "truth-shift",
        }
    }
}
