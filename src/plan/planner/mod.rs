//! Planning a cut: the manipulation `m` (normalised, `[-1, 1]^8`) whose
//! predicted outcome from an initial state is closest to a goal state.
//!
//! - [`irprop_minus`]: the paper's planner, gradient descent with iRprop-
//!   (Igel and Hüsken 2000): each coordinate keeps its own step, grown by
//!   `eta_plus` while its gradient keeps its sign and shrunk by `eta_minus`
//!   when it flips (and that gradient is then ignored once). All restarts
//!   run as one batch; each stops after `patience` iterations without
//!   improvement or `max_iterations` in all, and the batch shrinks to the
//!   restarts still running.
//! - [`cem`]: the cross-entropy method on the same loss with the same
//!   number of loss evaluations: a population drawn from a diagonal
//!   Gaussian, refit to its elites each iteration.
//!
//! Both take the loss as a closure over a batch of candidates, so the same
//! code plans with any network ([`model_loss`], [`model_gradient`]) or
//! with the simulator itself in the loop (the `sim-cem` planner of the
//! command line). Plans are clamped to `[-1, 1]` and any parameter can be
//! held fixed. The module knows the model only; no ECS or physics type.

use crate::core::exit::ExitKind;
use crate::learn::model::{MANIPULATION_DIM, ModelError, Network, Prepared};
use burn::prelude::*;
use rand::Rng;
use rand_chacha::ChaCha8Rng;
use rand_chacha::rand_core::SeedableRng;
use serde::{Deserialize, Serialize};

/// A candidate manipulation, normalised.
pub type Candidate = [f32; MANIPULATION_DIM];

/// Each candidate's loss and gradient.
pub type LossAndGradient = Result<(Vec<f32>, Vec<Candidate>), PlanError>;

/// Each candidate's loss.
pub type Losses = Result<Vec<f32>, PlanError>;

/// Errors of the planner.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum PlanError {
    /// The planner's settings cannot be used.
    #[error("planner setting `{field}`: {message}")]
    Config {
        /// The setting at fault.
        field: &'static str,
        /// What is wrong and how to fix it.
        message: String,
    },
    /// The loss returned the wrong number of values.
    #[error("the loss gave {got} values for {expected} candidates")]
    LossShape {
        /// Candidates evaluated.
        expected: usize,
        /// Values returned.
        got: usize,
    },
    /// The model could not predict or give a gradient.
    #[error("the model: {0}")]
    Model(#[from] ModelError),
    /// The simulator, as a loss, failed.
    #[error("planner setting `sim`: {0}")]
    Sim(SimError),
}

/// Why a simulated loss (sim-cem's) failed.
#[derive(Clone, Debug, thiserror::Error)]
#[non_exhaustive]
pub enum SimError {
    /// The process was asked to stop (SIGINT or SIGTERM).
    #[error("interrupted")]
    Interrupted,
    /// A thread simulating candidates panicked.
    #[error("a simulation thread panicked")]
    Panicked,
    /// A simulation failed: the simulator's own error (a replay's, a
    /// state's), shown as its message.
    #[error("{0}")]
    Failed(std::sync::Arc<dyn std::error::Error + Send + Sync>),
}

impl SimError {
    /// A simulator's error.
    pub fn failed(e: impl std::error::Error + Send + Sync + 'static) -> Self {
        Self::Failed(std::sync::Arc::new(e))
    }

    /// The exit code of a command that this error stops ([`ExitKind`]).
    pub fn exit_kind(&self) -> ExitKind {
        match self {
            Self::Interrupted => ExitKind::Interrupted,
            Self::Panicked | Self::Failed(_) => ExitKind::Failed,
        }
    }
}

impl PlanError {
    /// The exit code of a command that this error stops ([`ExitKind`]).
    pub fn exit_kind(&self) -> ExitKind {
        match self {
            Self::Config { .. } => ExitKind::BadInput,
            Self::LossShape { .. } => ExitKind::Failed,
            Self::Model(e) => e.exit_kind(),
            Self::Sim(e) => e.exit_kind(),
        }
    }
}

/// Settings of the gradient planner.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct IrpropConfig {
    /// Restarts, all in one batch.
    pub restarts: usize,
    /// Iterations at most per restart.
    pub max_iterations: usize,
    /// A restart stops after this many iterations without improvement.
    pub patience: usize,
    /// Step growth while a gradient keeps its sign.
    pub eta_plus: f32,
    /// Step shrink when it flips.
    pub eta_minus: f32,
    /// First step of every coordinate (normalised units).
    pub step_initial: f32,
    /// Smallest step.
    pub step_min: f32,
    /// Largest step.
    pub step_max: f32,
}

impl Default for IrpropConfig {
    fn default() -> Self {
        Self {
            restarts: 10,
            max_iterations: 100,
            patience: 25,
            eta_plus: 1.2,
            eta_minus: 0.5,
            step_initial: 0.05,
            step_min: 1e-5,
            step_max: 0.5,
        }
    }
}

/// Settings of the cross-entropy method.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct CemConfig {
    /// Candidates drawn per iteration.
    pub population: usize,
    /// Candidates drawn in the first iteration, a broad screening of the
    /// whole box (`None`: `population`).
    pub first_population: Option<usize>,
    /// Best candidates the distribution is refit to.
    pub elites: usize,
    /// Iterations.
    pub iterations: usize,
    /// First standard deviation of every coordinate (normalised units).
    pub std_initial: f32,
    /// The deviation never shrinks below this.
    pub std_min: f32,
    /// A draw the feasibility check refuses is drawn again up to this many
    /// times (cheap: no loss is evaluated); then it is left out unscored.
    pub max_redraws: usize,
    /// Refit each iteration to the best of its population and the last
    /// iteration's elites together (elitism), instead of its population
    /// alone. No loss is evaluated twice: an elite keeps its loss.
    pub keep_elites: bool,
    /// Independent searches, each with its own random stream (the first
    /// with the plan's seed); the plan is the lowest-loss one. Each costs
    /// the whole budget again.
    pub restarts: usize,
}

impl Default for CemConfig {
    /// 50 x 20 = 1,000 loss evaluations: the gradient planner's budget at
    /// its defaults (10 restarts x 100 iterations).
    fn default() -> Self {
        Self {
            population: 50,
            first_population: None,
            elites: 8,
            iterations: 20,
            std_initial: 0.6,
            std_min: 0.01,
            max_redraws: 20,
            keep_elites: false,
            restarts: 1,
        }
    }
}

impl CemConfig {
    /// Checks the settings.
    pub fn validate(&self) -> Result<(), PlanError> {
        let bad = |field, message: String| Err(PlanError::Config { field, message });
        if self.population == 0 || self.iterations == 0 {
            return bad("population", "population and iterations must be at least 1".into());
        }
        if self.restarts == 0 {
            return bad("restarts", "must be at least 1".into());
        }
        if self.elites == 0 || self.elites > self.population {
            return bad("elites", format!("{} must be in 1..={}", self.elites, self.population));
        }
        if self.first_population.is_some_and(|n| n < self.elites) {
            return bad("first_population", format!("must be at least elites = {}", self.elites));
        }
        if !(self.std_initial > 0.0 && self.std_min >= 0.0 && self.std_min <= self.std_initial) {
            return bad("std_initial", "needs std_initial > 0 and 0 <= std_min <= std_initial".into());
        }
        Ok(())
    }
}

impl IrpropConfig {
    /// Checks the settings.
    pub fn validate(&self) -> Result<(), PlanError> {
        let bad = |field, message: String| Err(PlanError::Config { field, message });
        if self.restarts == 0 || self.max_iterations == 0 {
            return bad("restarts", "restarts and max_iterations must be at least 1".into());
        }
        if !(self.eta_plus > 1.0 && self.eta_minus > 0.0 && self.eta_minus < 1.0) {
            return bad(
                "eta_plus",
                format!("needs eta_plus > 1 > eta_minus > 0, got {} and {}", self.eta_plus, self.eta_minus),
            );
        }
        if !(self.step_min > 0.0 && self.step_min <= self.step_initial && self.step_initial <= self.step_max)
        {
            return bad("step_initial", "needs 0 < step_min <= step_initial <= step_max".into());
        }
        Ok(())
    }
}

/// Parameters held at given values (normalised), by index in
/// [`crate::core::manipulation::NAMES`] order.
pub type Fixed = [Option<f32>; MANIPULATION_DIM];

fn apply(c: &mut Candidate, fixed: &Fixed) {
    for (v, f) in c.iter_mut().zip(fixed) {
        *v = f.unwrap_or(*v).clamp(-1.0, 1.0);
    }
}

/// A plan and how it was found.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct Plan {
    /// The best candidate, normalised.
    pub m: Candidate,
    /// Its loss.
    pub loss: f32,
    /// Whether it passed the feasibility check. When no candidate did, the
    /// plan is the lowest-loss infeasible one and this is `false`.
    pub feasible: bool,
    /// Candidates the feasibility check refused (they are never a restart's
    /// best; CEM draws them again, and never scores them).
    pub infeasible: usize,
    /// Loss evaluations made (candidates scored), all restarts together.
    pub evaluations: usize,
    /// The best loss of each restart (CEM: of each iteration's population)
    /// after each iteration.
    pub traces: Vec<Vec<f32>>,
}

/// Uniform random starts in `[-1, 1]^8` from `seed`, with `fixed` applied.
pub fn random_starts(n: usize, fixed: &Fixed, seed: u64) -> Vec<Candidate> {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    (0..n)
        .map(|_| {
            let mut c: Candidate = std::array::from_fn(|_| rng.random_range(-1.0f32..=1.0));
            apply(&mut c, fixed);
            c
        })
        .collect()
}

/// Accepts every candidate (no feasibility check).
pub fn always(_: &Candidate) -> bool {
    true
}

/// Minimises `f` with iRprop- from `starts` (one restart each, all
/// evaluated as one batch). `f` returns each candidate's loss and gradient.
pub fn irprop_minus(
    f: &mut dyn FnMut(&[Candidate]) -> LossAndGradient,
    starts: Vec<Candidate>,
    fixed: &Fixed,
    cfg: &IrpropConfig,
) -> Result<Plan, PlanError> {
    irprop_minus_feasible(f, &mut always, starts, fixed, cfg)
}

/// [`irprop_minus`] where a restart's best is only ever a candidate that
/// `feasible` accepts (a cut the knife can make on the pieces as they lie).
/// Steps still follow the gradient through infeasible regions. If no
/// candidate was feasible the plan is the lowest-loss one, marked so.
pub fn irprop_minus_feasible(
    f: &mut dyn FnMut(&[Candidate]) -> LossAndGradient,
    feasible: &mut dyn FnMut(&Candidate) -> bool,
    starts: Vec<Candidate>,
    fixed: &Fixed,
    cfg: &IrpropConfig,
) -> Result<Plan, PlanError> {
    cfg.validate()?;
    let n = starts.len();
    let mut m = starts;
    m.iter_mut().for_each(|c| apply(c, fixed));
    let mut step = vec![[cfg.step_initial; MANIPULATION_DIM]; n];
    let mut prev = vec![[0.0f32; MANIPULATION_DIM]; n];
    let mut best: Vec<(f32, Candidate)> = vec![(f32::INFINITY, [0.0; MANIPULATION_DIM]); n];
    // The lowest loss regardless of feasibility, the fallback.
    let mut best_any: (f32, Candidate) =
        (f32::INFINITY, m.first().copied().unwrap_or([0.0; MANIPULATION_DIM]));
    let mut infeasible = 0;
    let mut stale = vec![0usize; n];
    let mut active = vec![true; n];
    let mut traces = vec![Vec::new(); n];
    let mut evaluations = 0;
    for _ in 0..cfg.max_iterations {
        if !active.iter().any(|a| *a) {
            break;
        }
        // Only the restarts still running are evaluated: the batch shrinks
        // as restarts stop (each row's loss depends on that row alone).
        let rows: Vec<usize> = (0..n).filter(|r| active[*r]).collect();
        let batch: Vec<Candidate> = rows.iter().map(|r| m[*r]).collect();
        let (got_loss, got_grad) = f(&batch)?;
        if got_loss.len() != rows.len() || got_grad.len() != rows.len() {
            return Err(PlanError::LossShape {
                expected: rows.len(),
                got: got_loss.len().min(got_grad.len()),
            });
        }
        evaluations += rows.len();
        let mut loss = vec![f32::INFINITY; n];
        let mut grad = vec![[0.0f32; MANIPULATION_DIM]; n];
        for (k, r) in rows.iter().enumerate() {
            (loss[*r], grad[*r]) = (got_loss[k], got_grad[k]);
        }
        for r in rows {
            let l = if loss[r].is_finite() { loss[r] } else { f32::INFINITY };
            if l < best_any.0 {
                best_any = (l, m[r]);
            }
            let ok = feasible(&m[r]);
            infeasible += usize::from(!ok);
            if ok && l < best[r].0 {
                best[r] = (l, m[r]);
                stale[r] = 0;
            } else {
                stale[r] += 1;
            }
            traces[r].push(best[r].0);
            if stale[r] >= cfg.patience {
                active[r] = false;
                continue;
            }
            irprop_step(&mut m[r], &mut step[r], &mut prev[r], &grad[r], fixed, cfg);
        }
    }
    let (loss, m) =
        best.iter().copied().min_by(|a, b| a.0.total_cmp(&b.0)).unwrap_or((f32::INFINITY, [0.0; 8]));
    if loss.is_finite() {
        Ok(Plan { m, loss, feasible: true, infeasible, evaluations, traces })
    } else {
        Ok(Plan { m: best_any.1, loss: best_any.0, feasible: false, infeasible, evaluations, traces })
    }
}

/// One iRprop- step of candidate `m` along the sign of `grad`: each
/// parameter's step grows while its gradient keeps its sign and shrinks
/// (skipping the move) when it flips; fixed parameters do not move.
fn irprop_step(
    m: &mut Candidate,
    step: &mut [f32; MANIPULATION_DIM],
    prev: &mut [f32; MANIPULATION_DIM],
    grad: &[f32; MANIPULATION_DIM],
    fixed: &Fixed,
    cfg: &IrpropConfig,
) {
    for i in 0..MANIPULATION_DIM {
        let mut g = if fixed[i].is_some() || !grad[i].is_finite() { 0.0 } else { grad[i] };
        let s = g * prev[i];
        if s > 0.0 {
            step[i] = (step[i] * cfg.eta_plus).min(cfg.step_max);
        } else if s < 0.0 {
            step[i] = (step[i] * cfg.eta_minus).max(cfg.step_min);
            g = 0.0;
        }
        if g != 0.0 {
            m[i] -= g.signum() * step[i];
        }
        prev[i] = g;
    }
    apply(m, fixed);
}

/// Minimises `f` (each candidate's loss) with the cross-entropy method,
/// seeded by `seed`. The mean starts at the centre of the ranges (or the
/// fixed values).
pub fn cem(
    f: &mut dyn FnMut(&[Candidate]) -> Losses,
    fixed: &Fixed,
    cfg: &CemConfig,
    seed: u64,
) -> Result<Plan, PlanError> {
    cem_feasible(f, &mut always, fixed, cfg, seed)
}

/// [`cem`] where candidates that `feasible` refuses are drawn again (up to
/// `max_redraws` times) and never scored (`f` is not asked about them,
/// which saves a simulation each in sim-cem); one still refused ranks below
/// every feasible one. If none was feasible the plan is the
/// lowest-loss candidate scored, marked so.
pub fn cem_feasible(
    f: &mut dyn FnMut(&[Candidate]) -> Losses,
    feasible: &mut dyn FnMut(&Candidate) -> bool,
    fixed: &Fixed,
    cfg: &CemConfig,
    seed: u64,
) -> Result<Plan, PlanError> {
    cfg.validate()?;
    let mut best = cem_once(f, feasible, fixed, cfg, seed)?;
    for r in 1..cfg.restarts {
        let mut again =
            cem_once(f, feasible, fixed, cfg, seed ^ (r as u64).wrapping_mul(0x9e37_79b9_7f4a_7c15))?;
        let (evaluations, infeasible) =
            (best.evaluations + again.evaluations, best.infeasible + again.infeasible);
        let mut traces = std::mem::take(&mut best.traces);
        traces.append(&mut again.traces);
        // A tie keeps the earlier search's plan.
        if again.loss < best.loss {
            best = again;
        }
        (best.evaluations, best.infeasible, best.traces) = (evaluations, infeasible, traces);
    }
    Ok(best)
}

/// One CEM search of [`cem_feasible`].
fn cem_once(
    f: &mut dyn FnMut(&[Candidate]) -> Losses,
    feasible: &mut dyn FnMut(&Candidate) -> bool,
    fixed: &Fixed,
    cfg: &CemConfig,
    seed: u64,
) -> Result<Plan, PlanError> {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let mut mean: Candidate = [0.0; MANIPULATION_DIM];
    apply(&mut mean, fixed);
    let mut std = [cfg.std_initial; MANIPULATION_DIM];
    let mut best = (f32::INFINITY, mean);
    let mut kept: Vec<(f32, Candidate)> = Vec::new();
    let mut trace = Vec::with_capacity(cfg.iterations);
    let mut evaluations = 0;
    let mut infeasible = 0;
    for iteration in 0..cfg.iterations {
        let population = match cfg.first_population {
            Some(n) if iteration == 0 => n,
            _ => cfg.population,
        };
        let (pop, ok) =
            draw_population(&mut rng, (&mean, &std), population, fixed, cfg, feasible, &mut infeasible);
        let scored: Vec<Candidate> = pop.iter().zip(&ok).filter(|(_, o)| **o).map(|(c, _)| *c).collect();
        let got = if scored.is_empty() { Vec::new() } else { f(&scored)? };
        if got.len() != scored.len() {
            return Err(PlanError::LossShape { expected: scored.len(), got: got.len() });
        }
        evaluations += scored.len();
        let mut got = got.into_iter();
        let loss: Vec<f32> =
            ok.iter().map(|o| if *o { got.next().unwrap_or(f32::INFINITY) } else { f32::INFINITY }).collect();
        let mut pool: Vec<(f32, Candidate)> = pop
            .iter()
            .zip(&loss)
            .map(|(c, l)| (if l.is_finite() { *l } else { f32::INFINITY }, *c))
            .collect();
        if cfg.keep_elites {
            // The last elites go first, so that a tie keeps the older one.
            pool.splice(0..0, kept.iter().copied());
        }
        // A stable sort: ties keep their order.
        pool.sort_by(|a, b| a.0.total_cmp(&b.0));
        if pool[0].0 < best.0 {
            best = pool[0];
        }
        trace.push(best.0);
        let elites = &pool[..cfg.elites.min(pool.len())];
        refit(elites, &mut mean, &mut std, cfg.std_min);
        kept = elites.iter().filter(|(l, _)| l.is_finite()).copied().collect();
        apply(&mut mean, fixed);
    }
    Ok(Plan {
        m: best.1,
        loss: best.0,
        feasible: best.0.is_finite(),
        infeasible,
        evaluations,
        traces: vec![trace],
    })
}

/// A CEM population of `population` draws around `mean` with `std`
/// (mean, std), and whether each is feasible. A draw that `feasible`
/// refuses is drawn again, up to `max_redraws` times, so that the budget
/// goes to cuts that can be made; each refusal counts in `infeasible`.
fn draw_population(
    rng: &mut ChaCha8Rng,
    (mean, std): (&Candidate, &[f32; MANIPULATION_DIM]),
    population: usize,
    fixed: &Fixed,
    cfg: &CemConfig,
    feasible: &mut dyn FnMut(&Candidate) -> bool,
    infeasible: &mut usize,
) -> (Vec<Candidate>, Vec<bool>) {
    let mut ok = Vec::with_capacity(population);
    let pop: Vec<Candidate> = (0..population)
        .map(|_| {
            let mut c = [0.0; MANIPULATION_DIM];
            for _ in 0..=cfg.max_redraws {
                c = std::array::from_fn(|i| mean[i] + std[i] * gaussian(rng));
                apply(&mut c, fixed);
                if feasible(&c) {
                    ok.push(true);
                    return c;
                }
                *infeasible += 1;
            }
            ok.push(false);
            c
        })
        .collect();
    (pop, ok)
}

/// Refits CEM's `mean` and `std` to the `elites` (`std` at least `std_min`).
fn refit(elites: &[(f32, Candidate)], mean: &mut Candidate, std: &mut [f32; MANIPULATION_DIM], std_min: f32) {
    for i in 0..MANIPULATION_DIM {
        let mu = elites.iter().map(|(_, c)| c[i]).sum::<f32>() / elites.len() as f32;
        let var = elites.iter().map(|(_, c)| (c[i] - mu).powi(2)).sum::<f32>() / elites.len() as f32;
        mean[i] = mu;
        std[i] = var.sqrt().max(std_min);
    }
}

/// A standard normal draw (Box-Muller).
fn gaussian(rng: &mut ChaCha8Rng) -> f32 {
    let u1: f32 = rng.random_range(f32::EPSILON..1.0);
    let u2: f32 = rng.random_range(0.0..1.0);
    (-2.0 * u1.ln()).sqrt() * (std::f32::consts::TAU * u2).cos()
}

fn to_tensor(c: &[Candidate], device: &Device) -> Tensor<2> {
    let flat: Vec<f32> = c.iter().flatten().copied().collect();
    Tensor::from_data(TensorData::new(flat, [c.len(), MANIPULATION_DIM]), device)
}

fn rows(t: Tensor<2>) -> Result<Vec<Candidate>, PlanError> {
    let v = t
        .into_data()
        .try_to_vec::<f32>()
        .map_err(|cause| ModelError::Data { what: "planning gradient", cause })?;
    Ok(v.chunks(MANIPULATION_DIM)
        .map(|c| std::array::from_fn(|i| c.get(i).copied().unwrap_or(f32::NAN)))
        .collect())
}

/// `prepared` with one row per candidate: as it is when it has `k` rows,
/// repeated when it has one.
fn rows_for(prepared: &Prepared, k: usize) -> Result<Prepared, PlanError> {
    match prepared.batch() {
        b if b == k => Ok(prepared.clone()),
        1 => Ok(prepared.repeat(k)),
        b => Err(PlanError::LossShape { expected: k, got: b }),
    }
}

/// The model's prediction loss and gradient for a batch of candidates from
/// one initial state: MSE(pred(s0, m), goal). `prepared` is the initial
/// state prepared once ([`Network::prepare`]), one row (repeated for each
/// candidate) or one row per candidate; `goal` is `[1, 4, h, w]`.
/// `device` must be an autodiff device.
pub fn model_gradient<'a>(
    model: &'a Network,
    prepared: &'a Prepared,
    goal: &'a Tensor<4>,
    device: &'a Device,
) -> impl FnMut(&[Candidate]) -> LossAndGradient + 'a {
    move |c: &[Candidate]| {
        let k = c.len();
        let p = rows_for(prepared, k)?;
        let g = goal.clone().repeat_dim(0, k);
        let (loss, grad) = model.manipulation_gradient(&p, to_tensor(c, device), g)?;
        Ok((loss, rows(grad)?))
    }
}

/// The model's prediction loss (no gradient) for a batch of candidates.
pub fn model_loss<'a>(
    model: &'a Network,
    prepared: &'a Prepared,
    goal: &'a Tensor<4>,
    device: &'a Device,
) -> impl FnMut(&[Candidate]) -> Losses + 'a {
    move |c: &[Candidate]| {
        let k = c.len();
        let p = rows_for(prepared, k)?;
        let pred = model.predict_prepared(&p, to_tensor(c, device))?;
        let per = (pred - goal.clone().repeat_dim(0, k)).square().reshape([k as i32, -1]).mean_dim(1);
        per.into_data()
            .try_to_vec::<f32>()
            .map_err(|cause| PlanError::Model(ModelError::Data { what: "planning loss", cause }))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn bad_settings_name_their_field() {
        let e = IrpropConfig { eta_plus: 0.9, ..Default::default() }.validate().unwrap_err();
        assert!(e.to_string().contains("eta_plus"), "{e}");
        let e = CemConfig { elites: 60, ..Default::default() }.validate().unwrap_err();
        assert!(e.to_string().contains("elites"), "{e}");
        let e = CemConfig { first_population: Some(3), ..Default::default() }.validate().unwrap_err();
        assert!(e.to_string().contains("first_population"), "{e}");
    }

    #[test]
    fn restarts_keep_the_lowest_loss_search_and_count_every_evaluation() {
        // A loss with two basins: CEM from a narrow start finds one or the other.
        let loss = |c: &[Candidate]| -> Losses {
            Ok(c.iter()
                .map(|m| {
                    let d = |t: f32| m.iter().map(|v| (v - t).powi(2)).sum::<f32>();
                    d(0.6).min(d(-0.6) + 0.05)
                })
                .collect())
        };
        let cfg =
            CemConfig { population: 8, elites: 2, iterations: 3, std_initial: 0.3, ..Default::default() };
        let fixed = [None; MANIPULATION_DIM];
        let one = |seed| cem(&mut |c: &[Candidate]| loss(c), &fixed, &cfg, seed).expect("plans");
        let each =
            [one(11), one(11 ^ 0x9e37_79b9_7f4a_7c15), one(11 ^ 2u64.wrapping_mul(0x9e37_79b9_7f4a_7c15))];
        let three = CemConfig { restarts: 3, ..cfg.clone() };
        let plan = cem(&mut |c: &[Candidate]| loss(c), &fixed, &three, 11).expect("plans");
        let best = each.iter().min_by(|a, b| a.loss.total_cmp(&b.loss)).expect("three");
        assert_eq!((plan.m, plan.loss), (best.m, best.loss), "the lowest-loss search's plan");
        assert_eq!(plan.evaluations, each.iter().map(|p| p.evaluations).sum::<usize>());
        assert_eq!(plan.traces.len(), 3);
        // One restart is the plain search, bit for bit.
        assert_eq!(cem(&mut |c: &[Candidate]| loss(c), &fixed, &cfg, 11).expect("plans"), each[0]);
        let e = CemConfig { restarts: 0, ..cfg }.validate().unwrap_err();
        assert!(e.to_string().contains("restarts"), "{e}");
    }

    #[test]
    fn a_broad_first_iteration_draws_its_own_population_and_elitism_scores_nothing_twice() {
        let target = [0.3f32, -0.2, 0.1, 0.0, 0.5, -0.4, 0.2, 0.0];
        let mut sizes = Vec::new();
        let mut f = |c: &[Candidate]| -> Losses {
            sizes.push(c.len());
            Ok(c.iter().map(|m| m.iter().zip(&target).map(|(a, b)| (a - b).powi(2)).sum()).collect())
        };
        let cfg = CemConfig {
            population: 10,
            first_population: Some(40),
            elites: 4,
            iterations: 5,
            ..Default::default()
        };
        let plan = cem(&mut f, &[None; MANIPULATION_DIM], &cfg, 7).expect("plans");
        assert_eq!(sizes, vec![40, 10, 10, 10, 10]);
        assert_eq!(plan.evaluations, 80);
        // Elitism refits to kept elites without scoring them again.
        let cfg = CemConfig { keep_elites: true, ..cfg };
        let mut f = |c: &[Candidate]| -> Losses {
            Ok(c.iter().map(|m| m.iter().zip(&target).map(|(a, b)| (a - b).powi(2)).sum()).collect())
        };
        let kept = cem(&mut f, &[None; MANIPULATION_DIM], &cfg, 7).expect("plans");
        assert_eq!(kept.evaluations, 80);
        assert!(kept.loss < 0.5 && plan.loss < 0.5, "{} {}", kept.loss, plan.loss);
    }
}
