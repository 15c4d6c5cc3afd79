//! The planner's flags as planning options, each bounded by what one plan
//! may cost, and the figures of `plan`.

use super::flags::{bounded, jobs_flag};
use super::{BadInput, PlannerArgs, default_model, require, require_some};
use mandoline::engine::dataset::Dataset;

/// A planning error, with a budget's settings named by their flags.
pub(super) fn plan_error(e: mandoline::lab::eval::EvalError) -> anyhow::Error {
    match &e {
        mandoline::lab::eval::EvalError::Budget(b) => budget_input(b).into(),
        _ => e.into(),
    }
}

/// The model (if any), its config and the planning options of `a`.
pub(super) type Planning = (
    Option<mandoline::learn::model::Network>,
    mandoline::learn::model::NetworkConfig,
    mandoline::plan::solve::PlanOptions,
);

pub(super) fn planning(
    a: &PlannerArgs,
    data: Option<&Dataset>,
    device: &burn::prelude::Device,
) -> anyhow::Result<Planning> {
    use mandoline::core::planner_kind::PlannerKind;
    let needs_model =
        !matches!(a.planner, PlannerKind::SimCem | PlannerKind::Random | PlannerKind::TruthShift(_));
    let model_dir = a.model.clone().or_else(|| needs_model.then(default_model));
    let loaded = match &model_dir {
        Some(path) => Some(mandoline::learn::train::load_model(path, device)?),
        None => None,
    };
    require(
        loaded.is_some() || !needs_model,
        format!(
            "--planner {} plans through a model: give --model (sim-cem and random need none)",
            a.planner.name()
        ),
    )?;
    let mut fix_true = Vec::new();
    for name in &a.fix {
        let i = mandoline::core::manipulation::NAMES.iter().position(|n| n == name);
        let i = require_some(
            i,
            format!("--fix {name}: not a parameter; use {}", mandoline::core::manipulation::NAMES.join(", ")),
        )?;
        fix_true.push(i);
    }
    let config = match (&loaded, data) {
        (Some((_, c, _)), _) => c.clone(),
        (None, Some(data)) => mandoline::learn::model::NetworkConfig::Paper(
            mandoline::learn::model::EmdConfig::new()
                .with_height(data.manifest.height as usize)
                .with_width(data.manifest.width as usize),
        ),
        (None, None) => return Err(BadInput("planning without a model needs --data".into()).into()),
    };
    let mut opts = mandoline::plan::solve::PlanOptions {
        planner: a.planner,
        fix_true,
        seed: a.seed,
        split: a.common.split,
        renderer: a.renderer,
        check_feasibility: !a.no_feasibility,
        replay_each: a.replay_each,
        ..Default::default()
    };
    opts.irprop.restarts = a.restarts;
    opts.irprop.max_iterations = a.iterations;
    let cem = if a.planner == mandoline::core::planner_kind::PlannerKind::SimCem {
        &mut opts.sim_cem
    } else {
        &mut opts.cem
    };
    cem.population = a.population.unwrap_or(cem.population);
    cem.elites = a.elites.unwrap_or(cem.elites);
    cem.first_population = a.first_population.or(cem.first_population);
    cem.iterations = a.cem_iterations.unwrap_or(cem.iterations);
    cem.keep_elites |= a.keep_elites;
    cem.restarts = a.cem_restarts.unwrap_or(cem.restarts);
    opts.jobs = jobs_flag(a.jobs)?;
    opts.sim_loss = a.sim_loss;
    // The data the plans simulate: its frames' size and a simulation's
    // physics steps (captures: the model's size, no simulation).
    let (frame, steps_per_simulation) = match data {
        Some(d) => {
            let gen_cfg = d.generate_config().map_err(|e| BadInput(e.to_string()))?;
            let spp = mandoline::plan::solve::steps_per_simulation(&gen_cfg, 0);
            ([d.manifest.height as usize, d.manifest.width as usize], spp)
        }
        None => (config.image_size(), 0.0),
    };
    check_plan_flags(a, &opts, &config, frame, steps_per_simulation)?;
    opts.cem_config().validate().map_err(|e| BadInput(e.to_string()))?;
    Ok((loaded.map(|(m, _, _)| m), config, opts))
}

/// The flag of a planning setting a budget names.
pub(super) fn plan_flag(s: mandoline::plan::solve::PlanSetting) -> String {
    use mandoline::plan::solve::PlanSetting as S;
    match s {
        S::Population => "--population",
        S::FirstPopulation => "--first-population",
        S::CemIterations => "--cem-iterations",
        S::CemRestarts => "--cem-restarts",
        S::Restarts => "--restarts",
        S::Iterations => "--iterations",
        S::Samples => "--limit",
        S::Steps => "--steps",
    }
    .to_string()
}

/// A budget error with the flags named, as bad input.
pub(super) fn budget_input(e: &mandoline::plan::solve::BudgetError) -> BadInput {
    BadInput(e.render(plan_flag))
}

/// Bounds on the planner's flags, each derived from a budget, and one
/// plan's whole cost: the populations and backprop's batch of restarts
/// must fit [`mandoline::plan::solve::MAX_PLAN_BYTES`] at once (memory per
/// candidate: [`mandoline::plan::solve::candidate_bytes`]); the counts
/// (iterations, restarts) are bounded by what one plan may cost
/// ([`mandoline::plan::solve::MAX_PLAN_PHYSICS_STEPS`] for sim-cem's
/// simulations, [`mandoline::plan::solve::MAX_PLAN_FORWARD_PASSES`] for the
/// model's), the others as given.
pub(super) fn check_plan_flags(
    a: &PlannerArgs,
    opts: &mandoline::plan::solve::PlanOptions,
    config: &mandoline::learn::model::NetworkConfig,
    frame: [usize; 2],
    steps_per_simulation: f64,
) -> anyhow::Result<()> {
    use mandoline::core::planner_kind::PlannerKind;
    use mandoline::plan::solve::{PlanSetting, candidate_bytes, largest_fitting, max_batch};
    let [h, w] = config.image_size();
    let sim = opts.planner == PlannerKind::SimCem;
    let per = candidate_bytes(config, frame, sim, false);
    let most = max_batch(per).max(1);
    let memory = format!("each candidate holds {:.0} kB at {h}x{w}; 2 GB at once", per / 1e3);
    let c = opts.cem_config();
    bounded("--population", c.population, 1, most, &memory)?;
    if let Some(first) = c.first_population {
        bounded("--first-population", first, c.elites.max(1), most, &format!("at least --elites; {memory}"))?;
    }
    bounded("--elites", c.elites, 1, c.population, "at most --population")?;
    let grad = candidate_bytes(config, frame, false, true);
    bounded(
        "--restarts",
        opts.irprop.restarts,
        1,
        max_batch(grad).max(1),
        &format!(
            "one batch; each restart holds {:.0} kB at {h}x{w} with its gradient; 2 GB at once",
            grad / 1e3
        ),
    )?;
    require(a.iterations > 0, "--iterations 0: give at least 1")?;
    require(c.iterations > 0, "--cem-iterations 0: give at least 1")?;
    require(c.restarts > 0, "--cem-restarts 0: give at least 1")?;
    // One plan's cost, each count at most what fits with the others as given.
    let counts: &[(PlanSetting, &str)] = match opts.planner {
        PlannerKind::Backprop => {
            &[(PlanSetting::Iterations, "--iterations"), (PlanSetting::Restarts, "--restarts")]
        }
        PlannerKind::Cem | PlannerKind::SimCem => {
            &[(PlanSetting::CemIterations, "--cem-iterations"), (PlanSetting::CemRestarts, "--cem-restarts")]
        }
        PlannerKind::Random | PlannerKind::TruthShift(_) => &[],
    };
    let limit = if sim {
        format!(
            "one plan's simulations of up to {steps_per_simulation:.0} physics steps each must fit {:.0e} steps",
            mandoline::plan::solve::MAX_PLAN_PHYSICS_STEPS
        )
    } else {
        format!("one plan's forward passes must fit {:.0e}", mandoline::plan::solve::MAX_PLAN_FORWARD_PASSES)
    };
    for (setting, flag) in counts {
        let v = setting.get(opts, 1);
        let most = largest_fitting(opts, 1, steps_per_simulation, config, frame, *setting);
        if most < v {
            bounded(flag, v, 1, most.max(1), &limit)?;
        }
    }
    mandoline::plan::solve::check_budget(opts, 1, steps_per_simulation, config, frame)
        .map_err(|e| budget_input(&e))?;
    Ok(())
}

/// `plan --data --id`'s figure: initial | goal | predicted | executed,
/// blank where the planner has no model or the plan no execution.
pub(super) fn sample_figure(
    data: &Dataset,
    config: &mandoline::learn::model::NetworkConfig,
    model: Option<&mandoline::learn::model::Network>,
    s: &mandoline::lab::eval::plan::PlannedSample,
    device: &burn::prelude::Device,
) -> anyhow::Result<image::RgbImage> {
    let [h, w] = config.image_size();
    let mut pairs = mandoline::learn::train::Pairs { height: h, width: w, ..Default::default() };
    for sample in data.samples(None) {
        let sample = sample?;
        if sample.meta.id == s.id {
            pairs.push(&sample, &config.depth())?;
            break;
        }
    }
    let ranges = data.generate_config()?.world.manipulation_ranges;
    let planned: [f32; 8] =
        ranges.normalize(&mandoline::core::manipulation::Manipulation::from_array(s.plan)).map(|v| v as f32);
    let predicted = match model {
        Some(m) => {
            Some(mandoline::plan::solve::predict_one(m, pairs.pre_state(0), &planned, [h, w], device)?)
        }
        None => None,
    };
    let blank = vec![1.0f32; pairs.pre_state(0).len()];
    let states = [
        pairs.pre_state(0),
        pairs.post_state(0),
        predicted.as_deref().unwrap_or(&blank),
        s.executed_state.as_deref().unwrap_or(&blank),
    ];
    Ok(mandoline::learn::state::state_row_figure(
        &states,
        &["initial", "goal", "predicted", "executed"],
        h,
        w,
    ))
}

/// What `plan --initial PRE --goal POST` plans with: the model, its
/// config, the options, the manipulation ranges its checkpoint records,
/// and the two captures as states at the model's size.
pub(super) struct CapturePlanning {
    pub(super) model: mandoline::learn::model::Network,
    pub(super) config: mandoline::learn::model::NetworkConfig,
    pub(super) opts: mandoline::plan::solve::PlanOptions,
    pub(super) ranges: [[f32; 2]; 8],
    pub(super) initial: Vec<f32>,
    pub(super) goal: Vec<f32>,
}

/// Checks the flags for planning between two captures (a model's planner,
/// no `--fix`, a model that records its ranges, captures its camera took)
/// and reads the captures.
pub(super) fn capture_planning(
    a: &PlannerArgs,
    initial: &std::path::Path,
    goal: &std::path::Path,
    device: &burn::prelude::Device,
) -> anyhow::Result<CapturePlanning> {
    use mandoline::core::planner_kind::PlannerKind;
    require(
        matches!(a.planner, PlannerKind::Backprop | PlannerKind::Cem),
        format!(
            "--planner {} needs a world to simulate: plan captures with backprop or cem, or plan a data-set sample (--data, --id) or a scene's PlanCut step",
            a.planner.name()
        ),
    )?;
    require(a.fix.is_empty(), "--fix holds parameters at a sample's true cut: captures have none")?;
    let (model, config, opts) = planning(a, None, device)?;
    let model = require_some(model, "give --model")?;
    let ranges = match &config {
        mandoline::learn::model::NetworkConfig::Compose(c) => c.geometry.as_ref().map(|g| g.ranges),
        mandoline::learn::model::NetworkConfig::Paper(_) => None,
    };
    let ranges = require_some(
        ranges,
        "this model's checkpoint records no manipulation ranges (a paper-network checkpoint): plan a data-set sample with --data and --id",
    )?;
    let [h, w] = config.image_size();
    let read = |p: &std::path::Path| -> anyhow::Result<Vec<f32>> {
        let frame = mandoline::engine::capture::read_capture(p).map_err(|e| BadInput(e.to_string()))?;
        mandoline::lab::eval::replayed_state(&frame, h, w, &config.depth())
            .map_err(|e| BadInput(format!("{}: {e}", p.display())).into())
    };
    let (s0, s1) = (read(initial)?, read(goal)?);
    // A model plans only what its camera sees: each capture's record says
    // which camera took it.
    for capture in [initial, goal] {
        mandoline::lab::eval::plan::check_capture_camera(&config, capture)
            .map_err(|e| BadInput(e.to_string()))?;
    }
    Ok(CapturePlanning { model, config, opts, ranges, initial: s0, goal: s1 })
}
