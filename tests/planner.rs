//! The planners on known losses: iRprop- reaches a quadratic's minimum,
//! batched restarts do not interact, clamping and fixed parameters hold,
//! the same seed gives the same plan, and the planners run through a tiny
//! compositing network.

use mandoline::planner::{
    Candidate, CemConfig, Fixed, IrpropConfig, LossAndGradient, cem, irprop_minus, random_starts,
};

const TARGET: Candidate = [0.3, -0.7, 0.1, 0.9, -0.2, 0.55, -0.95, 0.0];
const WEIGHTS: [f32; 8] = [1.0, 3.0, 0.5, 2.0, 1.5, 0.7, 4.0, 1.0];

/// sum_i w_i (m_i - t_i)^2 and its gradient, recording every candidate.
fn quadratic(
    target: Candidate,
    seen: &mut Vec<Candidate>,
) -> impl FnMut(&[Candidate]) -> LossAndGradient + '_ {
    move |c: &[Candidate]| {
        seen.extend_from_slice(c);
        let loss = c.iter().map(|m| (0..8).map(|i| WEIGHTS[i] * (m[i] - target[i]).powi(2)).sum()).collect();
        let grad = c.iter().map(|m| std::array::from_fn(|i| 2.0 * WEIGHTS[i] * (m[i] - target[i]))).collect();
        Ok((loss, grad))
    }
}

#[test]
fn irprop_minimises_a_quadratic_to_1e_6() {
    let mut seen = Vec::new();
    let starts = random_starts(10, &[None; 8], 1);
    let plan = irprop_minus(&mut quadratic(TARGET, &mut seen), starts, &[None; 8], &IrpropConfig::default())
        .expect("plans");
    assert!(plan.loss < 1e-6, "loss {:e} at {:?}", plan.loss, plan.m);
    assert!(plan.m.iter().zip(&TARGET).all(|(a, b)| (a - b).abs() < 1e-3), "{:?}", plan.m);
    assert_eq!(plan.traces.len(), 10);
    assert!(plan.evaluations <= 10 * 100 && plan.evaluations == seen.len());
    // Each restart's best loss never rises.
    for t in &plan.traces {
        assert!(t.windows(2).all(|w| w[1] <= w[0]), "{t:?}");
    }
}

#[test]
fn restarts_in_one_batch_do_not_interact() {
    let starts = random_starts(3, &[None; 8], 7);
    let cfg = IrpropConfig { max_iterations: 30, ..Default::default() };
    let mut seen = Vec::new();
    let together =
        irprop_minus(&mut quadratic(TARGET, &mut seen), starts.clone(), &[None; 8], &cfg).expect("plans");
    for (r, start) in starts.iter().enumerate() {
        let mut seen = Vec::new();
        let alone =
            irprop_minus(&mut quadratic(TARGET, &mut seen), vec![*start], &[None; 8], &cfg).expect("plans");
        assert_eq!(alone.traces[0], together.traces[r], "restart {r} changed when run beside others");
    }
}

#[test]
fn plans_stay_in_range_and_fixed_parameters_hold() {
    // The minimum lies outside [-1, 1] in x and y; z is held at 0.25.
    let outside: Candidate = [1.6, -2.0, 0.1, 0.9, -0.2, 0.55, -0.95, 0.0];
    let mut fixed: Fixed = [None; 8];
    fixed[2] = Some(0.25);
    let mut seen = Vec::new();
    let plan = irprop_minus(
        &mut quadratic(outside, &mut seen),
        random_starts(4, &fixed, 3),
        &fixed,
        &IrpropConfig::default(),
    )
    .expect("plans");
    assert!(seen.iter().all(|c| c.iter().all(|v| (-1.0..=1.0).contains(v))), "a candidate left [-1, 1]");
    assert!(seen.iter().all(|c| c[2] == 0.25), "the fixed parameter moved");
    assert!((plan.m[0] - 1.0).abs() < 1e-4 && (plan.m[1] + 1.0).abs() < 1e-4, "{:?}", plan.m);
    let mut seen = Vec::new();
    let mut loss = |c: &[Candidate]| quadratic(outside, &mut seen)(c).map(|(l, _)| l);
    let plan = cem(&mut loss, &fixed, &CemConfig::default(), 5).expect("plans");
    assert_eq!(plan.m[2], 0.25);
    assert!(plan.m.iter().all(|v| (-1.0..=1.0).contains(v)));
}

#[test]
fn the_same_seed_gives_the_same_plan_and_cem_finds_the_minimum() {
    let run = |seed| {
        let mut seen = Vec::new();
        let mut loss = |c: &[Candidate]| quadratic(TARGET, &mut seen)(c).map(|(l, _)| l);
        cem(&mut loss, &[None; 8], &CemConfig::default(), seed).expect("plans")
    };
    let (a, b, c) = (run(4), run(4), run(5));
    assert_eq!(a, b);
    assert_ne!(a.m, c.m);
    assert!(a.loss < 1e-2, "CEM reached only {:e}", a.loss);
    assert_eq!(a.evaluations, 50 * 20);
    assert_eq!(random_starts(5, &[None; 8], 9), random_starts(5, &[None; 8], 9));
}

#[test]
fn the_gradient_planner_runs_through_a_tiny_compositing_network() {
    use burn::prelude::*;
    use mandoline::model::{ComposeConfig, NetworkConfig};
    use mandoline::planner::model_gradient;
    let d = Device::flex().autodiff();
    let model = NetworkConfig::Compose(ComposeConfig::tiny()).init_seeded(&d, 1).expect("valid");
    let s0 = Tensor::<4>::ones([1, 4, 16, 32], &d).mul_scalar(0.5);
    let truth = Tensor::<2>::from_data(TensorData::new(TARGET.to_vec(), [1, 8]), &d);
    let goal = model.predict(s0.clone(), truth).detach();
    let prepared = model.prepare(s0).detach().repeat(4);
    let mut f = model_gradient(&model, &prepared, &goal, &d);
    let cfg = IrpropConfig { restarts: 4, max_iterations: 30, ..Default::default() };
    let plan = irprop_minus(&mut f, random_starts(4, &[None; 8], 2), &[None; 8], &cfg).expect("plans");
    let first = plan.traces.iter().map(|t| t[0]).fold(f32::INFINITY, f32::min);
    assert!(plan.loss.is_finite() && plan.loss < first, "no progress: {} from {first}", plan.loss);
}
