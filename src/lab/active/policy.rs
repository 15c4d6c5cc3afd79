//! The on-policy criterion: each goal draw's cut planned by CEM through
//! the current model, the plan executed in the simulator from the draw's
//! initial state, and the executed (state, plan, outcome) kept.

use super::{ActiveError, Chosen, Run};
use crate::core::planner_kind::PlannerKind;
use crate::engine::dataset::{Sample, splitmix};
use crate::engine::render::Renderer;
use crate::lab::generate::{Counterfactual, replay_checker, resimulate};
use crate::learn::train::frame_to_state;
use crate::plan::planner::Candidate;
use crate::plan::solve::{CutPlanner, PlanOptions, PlanProblem, Planner, to_raw};
use std::time::Instant;

/// Simulates `random` and the `goals`, plans and executes each goal, and
/// keeps the random draws and the executed plans (a goal whose plan
/// cannot be executed keeps its own sample, counted as a fallback).
pub(super) fn on_policy(
    run: &Run<'_>,
    random: &[u64],
    goals: &[u64],
    chosen: &mut Chosen,
) -> Result<(), ActiveError> {
    let t = Instant::now();
    let all: Vec<u64> = random.iter().chain(goals).copied().collect();
    let outcomes = run.simulate(&all);
    chosen.simulate_seconds += t.elapsed().as_secs_f64();
    let mut made = chosen.count(outcomes);
    chosen.random = random.iter().filter(|id| made.contains_key(id)).count() as u64;
    let mut renderer = run.lend_renderer();
    let mut executed = Vec::new();
    let mut result = Ok(());
    for id in goals {
        let Some(goal) = made.get(id) else { continue };
        match plan_and_execute(run, goal, &mut renderer, chosen) {
            Ok(Some(sample)) => executed.push((*id, sample)),
            Ok(None) => chosen.fallbacks += 1,
            Err(e) => {
                result = Err(e);
                break;
            }
        }
    }
    run.give_back(renderer);
    result?;
    chosen.simulated += executed.len() as u64;
    for (id, sample) in executed {
        made.insert(id, sample);
    }
    chosen.samples = made.into_values().collect();
    Ok(())
}

/// Plans `goal`'s cut by CEM through the model from its initial state to
/// its post-state, only among cuts the knife can make on the pieces as
/// they lie, and executes the plan from the same initial state. `None`:
/// no feasible plan, or its execution gave no outcome.
fn plan_and_execute(
    run: &Run<'_>,
    goal: &Sample,
    renderer: &mut Option<Box<dyn Renderer>>,
    chosen: &mut Chosen,
) -> Result<Option<Sample>, ActiveError> {
    let t = Instant::now();
    let cfg = &run.spec.config;
    let gen_cfg = &run.spec.generate;
    let id = goal.meta.id;
    let [h, w] = run.network.image_size();
    let depth = run.network.depth();
    let current = frame_to_state(&goal.pre, h, w, &depth)?;
    let target = frame_to_state(&goal.post, h, w, &depth)?;
    let replay = |source| ActiveError::Replay { id, source: Box::new(source) };
    let checker = replay_checker(gen_cfg, &goal.meta, &[], renderer).map_err(replay)?;
    let opts = PlanOptions {
        planner: PlannerKind::Cem,
        cem: cfg.cem.clone(),
        seed: cfg.seed,
        jobs: 1,
        check_feasibility: true,
        ..PlanOptions::default()
    };
    let fixed_at: Candidate = goal.normalized;
    let problem = PlanProblem {
        current: &current,
        goal: &target,
        size: [h, w],
        checker: Some(&checker),
        fixed_at: &fixed_at,
    };
    let plan =
        CutPlanner { opts: &opts, model: Some(run.learners[0].model()), sim: None, device: &run.device }
            .plan(&problem, splitmix(cfg.seed ^ splitmix(id) ^ 0x00b0_11c7))
            .map_err(|source| ActiveError::Plan { id, source: Box::new(source) })?;
    chosen.score_seconds += t.elapsed().as_secs_f64();
    if !plan.feasible {
        return Ok(None);
    }
    let t = Instant::now();
    let ranges = &gen_cfg.world.manipulation_ranges;
    let m = to_raw(ranges, &plan.m);
    let outcome = resimulate(gen_cfg, &goal.meta, &[m], renderer).map_err(replay)?;
    chosen.simulate_seconds += t.elapsed().as_secs_f64();
    let Some(Counterfactual::Outcome(post, volumes_after)) = outcome.into_iter().next() else {
        return Ok(None);
    };
    let mut meta = goal.meta.clone();
    meta.cut = Some(m.to_array());
    meta.volumes_after = volumes_after;
    Ok(Some(Sample {
        meta,
        pre: goal.pre.clone(),
        post,
        manipulation: m.to_array().map(|v| v as f32),
        normalized: ranges.normalize(&m).map(|v| v as f32),
    }))
}
