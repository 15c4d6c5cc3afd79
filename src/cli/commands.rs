//! Each command: its flags checked, the library called, its report
//! printed.

use super::flags::{
    self, bounded, check_output, count_bar, jobs_flag, limit_flag, styled_bar, with_threads, write_json,
    write_output,
};
use super::planning::{self, plan_error, planning};
use super::{
    ActiveArgs, BadInput, DEFAULT_MODEL, EXIT_PHYSICS, EXIT_SCRIPT, EvalArgs, EvalPlanArgs, GenerateArgs,
    NegativesArgs, OUT_DIR, PlanArgs, PredictArgs, RunArgs, TrainArgs, default_model, require, require_some,
};
use anyhow::Context;
use mandoline::core::files::write_atomic;
use mandoline::core::scene::Scene;
use mandoline::engine::dataset::{Dataset, GenerateConfig};
use mandoline::lab::generate::GenerateOptions;
use mandoline::lab::report;
use mandoline::learn::train::{TrainConfig, TrainEvent, TrainOptions};
use std::path::Path;
use std::process::ExitCode;

pub(super) fn run(args: &RunArgs) -> anyhow::Result<ExitCode> {
    let Some(path) = &args.scene else {
        return Err(
            BadInput("no scene given; try `mandoline scenes/cucumber.ron` (see --help)".into()).into()
        );
    };
    let scene = Scene::load(path)?;
    // What validation cannot see: the PlanCut models load and fit the scene.
    mandoline::plan::driver::check_scene(&scene)?;
    let out = args.out.clone().unwrap_or_else(|| Path::new("out").join(&scene.file.name));
    let steps = scene.file.script.len();
    tracing::info!(scene = %path.display(), steps, out = %out.display(), "running");
    let started = std::time::Instant::now();
    let mut last = usize::MAX;
    let device = args.device.device()?;
    let mut sim = mandoline::lab::run_scene::scene_run_on(scene, &out, args.renderer, device)?;
    let report = sim.run(|at, total| {
        if at != last && at < total {
            last = at;
            tracing::info!("step {}/{}", at + 1, total);
        }
    })?;
    let wall_seconds = started.elapsed().as_secs_f64();
    // The final state, whatever the script exported.
    let final_glb = out.join("final.glb");
    sim.export(&final_glb)?;
    let csv = out.join("fragments.csv");
    write_atomic(&csv, report::fragments_csv(&report).as_bytes())
        .with_context(|| format!("writing {}", csv.display()))?;
    print!("{}", report::SceneSummary { report: &report, wall_seconds, final_glb: &final_glb, csv: &csv });
    if !report.health.is_ok() {
        eprint!("{}", report::PhysicsFaults(&report));
        return Ok(ExitCode::from(EXIT_PHYSICS));
    }
    Ok(ExitCode::SUCCESS)
}

pub(super) fn generate(
    args: &GenerateArgs,
    profile: Option<&mandoline::core::profile::PhaseProfile>,
) -> anyhow::Result<ExitCode> {
    let (cfg, mut text) = GenerateConfig::load(&args.config)?;
    let cfg = cfg.with_overrides(args.samples, args.seed, &args.config)?;
    // Overrides become part of the recorded config, so the manifest names them.
    if let Some(n) = args.samples {
        text.push_str(&format!("\n// --samples {n}\n"));
    }
    if let Some(s) = args.seed {
        text.push_str(&format!("\n// --seed {s}\n"));
    }
    let jobs = jobs_flag(args.jobs)?;
    require(args.preview <= 64, format!("--preview {}: at most 64 samples in preview.png", args.preview))?;
    let opts = GenerateOptions {
        out_dir: args.out.clone(),
        jobs,
        shard: args.shard,
        renderer: args.renderer,
        preview_samples: args.preview,
    };
    let bar = styled_bar(
        args.quiet,
        0,
        "{spinner} [{elapsed_precise}] {bar:40} {pos}/{len} samples  {per_sec}  ETA {eta}  {msg}",
    )?;
    let report = mandoline::lab::generate::generate(&cfg, &text, &opts, &|p| {
        bar.set_length(p.total);
        bar.set_position(p.done);
        if p.rejected > 0 {
            bar.set_message(format!("{} rejected draws", p.rejected));
        }
    })?;
    bar.finish_and_clear();
    let heading = report::GenerateSummary::profile_heading(report.accepted, jobs);
    let profile = profile.map(|p| report::ProfileTable::new(heading, p, report.accepted));
    let (name, out, shard) = (cfg.name.as_str(), args.out.as_path(), args.shard);
    print!("{}", report::GenerateSummary { name, out, shard, jobs, report: &report, profile });
    Ok(ExitCode::SUCCESS)
}

pub(super) fn negatives(args: &NegativesArgs) -> anyhow::Result<ExitCode> {
    let data = Dataset::open(&args.data)?;
    require(
        !args.shifts_cm.is_empty() && args.shifts_cm.iter().all(|d| d.is_finite() && *d > 0.0 && *d <= 50.0),
        format!("--shifts-cm {:?}: give shifts in (0, 50] centimetres, e.g. 1,2", args.shifts_cm),
    )?;
    let jobs = jobs_flag(args.jobs)?;
    let limit = limit_flag(args.limit)?;
    let data_size = [data.manifest.height as usize, data.manifest.width as usize];
    let size = flags::negatives_size(args.size.as_deref(), data_size)?;
    flags::negatives_shifts_fit(args.shifts_cm.len(), size, data_size)?;
    let shifts_m: Vec<f64> = args.shifts_cm.iter().map(|d| d / 100.0).collect();
    let out = args
        .out
        .clone()
        .unwrap_or_else(|| mandoline::lab::negatives::default_dir(&data, args.split, limit, &shifts_m));
    let bar = count_bar(args.quiet, "parts")?;
    let spec = mandoline::lab::negatives::NegativesSpec {
        split: args.split,
        limit,
        shifts_m: shifts_m.clone(),
        size,
        depth: flags::negatives_depth(&args.depth_m)?,
        renderer: args.renderer,
        jobs,
    };
    let r = mandoline::lab::negatives::make_negatives(&data, &spec, &out, &mut |done, total| {
        bar.set_length(total as u64);
        bar.set_position(done as u64);
    })?;
    bar.finish_and_clear();
    print!("{}", report::NegativesSummary { out: &out, per_sample: 2 * shifts_m.len(), size, report: &r });
    Ok(ExitCode::SUCCESS)
}

pub(super) fn verify(dir: &Path) -> anyhow::Result<ExitCode> {
    let ds = Dataset::open(dir)?;
    let bad = ds.verify();
    let summary =
        report::VerifySummary { dir, shards: ds.manifest.shards.len(), samples: ds.manifest.samples, bad };
    if summary.is_ok() {
        print!("{summary}");
        return Ok(ExitCode::SUCCESS);
    }
    eprint!("{summary}");
    Ok(ExitCode::from(EXIT_SCRIPT))
}

/// The training config with the flags' overrides, and its text with the
/// overrides that change what is trained noted (the run folder keeps it).
fn train_config(args: &TrainArgs) -> anyhow::Result<(TrainConfig, String)> {
    let (mut cfg, mut text) = TrainConfig::load(&args.config)?;
    let mut note = |s: String| text.push_str(&format!("\n// {s}\n"));
    // The flags' paths are the command line's, from the working directory.
    if let Some(d) = &args.data {
        require(d.is_dir(), format!("--data {}: no such folder", d.display()))?;
        cfg.data = d.clone();
        note(format!("--data {}", d.display()));
    }
    if let Some(o) = &args.out {
        cfg.out = o.clone();
        note(format!("--out {}", o.display()));
    }
    if let Some(n) = args.steps {
        require(n > 0, "--steps 0: give at least 1")?;
        bounded("--steps", n, 1, flags::MAX_TRAIN_STEPS, "a month at the fastest step measured")?;
        cfg.max_steps = n;
        note(format!("--steps {n}"));
    }
    if let Some(m) = args.minutes {
        require(m > 0.0 && m.is_finite(), "--minutes must be a positive number")?;
        bounded("--minutes", m, 0.0, flags::MAX_TRAIN_MINUTES, "a month at most")?;
        cfg.max_minutes = Some(m);
    }
    if let Some(d) = args.device {
        cfg.device = d;
    }
    Ok((cfg, text))
}

pub(super) fn train(args: &TrainArgs) -> anyhow::Result<ExitCode> {
    let (cfg, text) = train_config(args)?;
    let bar = styled_bar(
        args.quiet,
        cfg.max_steps,
        "[{elapsed_precise}] {bar:30} {pos}/{len} steps  {per_sec}  ETA {eta}  {msg}",
    )?;
    let mut progress = report::TrainProgress::new(&cfg.name);
    let opts = TrainOptions { fresh: args.fresh };
    let report = with_threads(args.threads, || {
        mandoline::learn::train::train(&cfg, &text, &opts, &mut |e| {
            match e {
                TrainEvent::Started { step, max_steps, .. } => {
                    bar.set_position(*step);
                    bar.set_length(*max_steps);
                }
                TrainEvent::Step { step, .. } => bar.set_position(*step),
                TrainEvent::Validated { .. } => {}
            }
            match progress.text(e) {
                report::ProgressText::Line(line) => bar.println(line),
                report::ProgressText::Message(message) => bar.set_message(message),
            }
        })
    })??;
    bar.finish_and_clear();
    print!("{}", report::TrainSummary { name: &cfg.name, report: &report });
    Ok(if report.interrupted { ExitCode::from(super::EXIT_INTERRUPTED) } else { ExitCode::SUCCESS })
}

pub(super) fn predict(args: &PredictArgs) -> anyhow::Result<ExitCode> {
    let c = &args.common;
    require(args.n > 0, "--n 0: give at least 1 sample")?;
    bounded("--n", args.n, 1, flags::MAX_FIGURE_ROWS, "rows of one figure, as generate --preview")?;
    if let Some(out) = &args.out {
        check_output("--out", out)?;
    }
    let device = c.device.device()?;
    let model_dir = args.model.clone().unwrap_or_else(default_model);
    let (model, config, info) = mandoline::learn::train::load_model(&model_dir, &device)?;
    let data = Dataset::open(c.data()?)?;
    mandoline::learn::train::check_model_data(&config, &data)?;
    let [height, width] = config.image_size();
    let mut pairs = mandoline::learn::train::Pairs { height, width, ..Default::default() };
    for s in data.samples(Some(c.split)).take(args.n) {
        pairs.push(&s?, &config.depth())?;
    }
    require(!pairs.is_empty(), format!("the {:?} split of {} has no samples", c.split, c.data()?.display()))?;
    let idx: Vec<usize> = (0..pairs.len()).collect();
    let fig = mandoline::lab::eval::prediction_figure(&model, &pairs, &idx, &device);
    let split = format!("{:?}", c.split).to_lowercase();
    let out = args.out.clone().unwrap_or_else(|| {
        // The model folder's own name (a run folder's, or a checkpoint's).
        let name = std::fs::canonicalize(&model_dir)
            .ok()
            .and_then(|p| p.file_name().map(|n| n.to_string_lossy().into_owned()))
            .unwrap_or_else(|| "model".into());
        Path::new(OUT_DIR).join(name).join(format!("predictions_{split}.png"))
    });
    let png = mandoline::engine::capture::encode_png(&fig)?;
    write_output("--out", &out, &png)?;
    let depth_note = mandoline::lab::eval::depth_note(&config.depth());
    let (samples, step) = (pairs.len(), info.step);
    print!("{}", report::PredictSummary { samples, split: &split, step, out: &out, depth_note: &depth_note });
    Ok(ExitCode::SUCCESS)
}

/// `eval-predict`'s options from its flags.
fn eval_options(args: &EvalArgs, limit: Option<usize>) -> mandoline::lab::eval::EvalOptions {
    mandoline::lab::eval::EvalOptions {
        split: args.common.split,
        limit,
        renderer: args.renderer,
        baselines: args.baselines.clone(),
        blur_px: args.blur_px,
        expected: (!args.no_expected).then_some(args.expected),
        figure_rows: if args.figure.is_some() { args.figure_rows } else { 0 },
        mirror_average: args.mirror_average,
        ..Default::default()
    }
}

pub(super) fn eval_predict(args: &EvalArgs) -> anyhow::Result<ExitCode> {
    let limit = limit_flag(args.limit)?;
    let why = "rows of one figure, as generate --preview";
    bounded("--figure-rows", args.figure_rows, 1, flags::MAX_FIGURE_ROWS, why)?;
    for (flag, path) in [("--json", &args.json), ("--figure", &args.figure)] {
        if let Some(p) = path {
            check_output(flag, p)?;
        }
    }
    let device = args.common.device.device()?;
    let data = Dataset::open(args.common.data()?)?;
    let loaded = match &args.model {
        Some(path) => Some(mandoline::learn::train::load_model(path, &device)?),
        None => None,
    };
    require(
        args.blur_px > 0.0 && args.blur_px <= 20.0,
        format!("--blur-px {}: give a blur in (0, 20] pixels", args.blur_px),
    )?;
    require(
        loaded.is_some() || !args.baselines.is_empty(),
        "give --model, or at least one --baseline (copy-initial, truth, truth-blur:<sigma_px>, truth-shift:<mm>, truth-mean:<mm>)",
    )?;
    let config = match &loaded {
        Some((_, c, _)) => c.clone(),
        None => paper_config(&data),
    };
    let opts = eval_options(args, limit);
    require(
        !args.mirror_average || loaded.is_some(),
        "--mirror-average averages the model's predictions: give --model",
    )?;
    let bar = count_bar(args.quiet, "samples")?;
    let model = loaded.as_ref().map(|(m, _, _)| m);
    let r = mandoline::lab::eval::eval_predict(model, &config, &data, &opts, &device, &mut |done, total| {
        bar.set_length(total as u64);
        bar.set_position(done as u64);
    })?;
    bar.finish_and_clear();
    let split = format!("{:?}", args.common.split).to_lowercase();
    let what = match (&args.model, &loaded) {
        (Some(p), Some((_, _, info))) => format!("model {} (step {})", p.display(), info.step),
        _ => "baselines only".to_string(),
    };
    let (data, with_model) = (args.common.data()?, loaded.is_some());
    print!("{}", report::EvalPredictSummary { what: &what, data, split: &split, with_model, report: &r });
    if let Some(out) = &args.figure {
        match &r.figure {
            Some((fig, ids)) => {
                let png = mandoline::engine::capture::encode_png(fig)?;
                write_output("--figure", out, &png)?;
                println!("wrote {} (sample ids {ids:?})", out.display());
            }
            None => println!("no figure: no predictor lost on any judged sample"),
        }
    }
    if let Some(p) = &args.json {
        write_json(p, &r)?;
    }
    Ok(ExitCode::SUCCESS)
}

/// The paper network's config at a data set's size (what the baselines
/// are judged at without a model).
fn paper_config(data: &Dataset) -> mandoline::learn::model::NetworkConfig {
    mandoline::learn::model::NetworkConfig::Paper(
        mandoline::learn::model::EmdConfig::new()
            .with_height(data.manifest.height as usize)
            .with_width(data.manifest.width as usize),
    )
}

pub(super) fn plan(args: &PlanArgs) -> anyhow::Result<ExitCode> {
    let a = &args.planner;
    if let Some(out) = &args.out {
        check_output("--out", out)?;
    }
    let device = a.common.device.device()?.autodiff();
    if let (Some(initial), Some(goal)) = (&args.initial, &args.goal) {
        return plan_from_captures(args, initial, goal, &device);
    }
    let id = require_some(args.id, "give --data and --id N, or --initial PRE --goal POST (captures)")?;
    let data = Dataset::open(a.common.data()?)?;
    let (model, config, mut opts) = planning(a, Some(&data), &device)?;
    opts.only_id = Some(id);
    let r = mandoline::lab::eval::eval_plan(model.as_ref(), &config, &data, &opts, &device, &mut |_, _| {})
        .map_err(plan_error)?;
    let s = &r.per_sample[0];
    print!("{}", report::PlanSummary { planner: &r.planner, sample: s });
    let fig = planning::sample_figure(&data, &config, model.as_ref(), s, &device)?;
    let out = args.out.clone().unwrap_or_else(|| Path::new(OUT_DIR).join(format!("plan_{}.png", s.id)));
    let png = mandoline::engine::capture::encode_png(&fig)?;
    write_output("--out", &out, &png)?;
    println!("wrote {}", out.display());
    Ok(ExitCode::SUCCESS)
}

/// `plan --initial PRE --goal POST`: plans through the model from two
/// captures. There is no world to execute the plan in, so the figure's
/// last column says so.
fn plan_from_captures(
    args: &PlanArgs,
    initial: &Path,
    goal: &Path,
    device: &burn::prelude::Device,
) -> anyhow::Result<ExitCode> {
    let a = &args.planner;
    let p = planning::capture_planning(a, initial, goal, device)?;
    let [h, w] = p.config.image_size();
    let t = std::time::Instant::now();
    let problem = mandoline::plan::solve::PlanProblem {
        current: &p.initial,
        goal: &p.goal,
        size: [h, w],
        checker: None,
        fixed_at: &[0.0; 8],
    };
    use mandoline::plan::solve::Planner;
    let plan = mandoline::plan::solve::CutPlanner { opts: &p.opts, model: Some(&p.model), sim: None, device }
        .plan(&problem, a.seed)
        .map_err(|e| plan_error(e.into()))?;
    let seconds = t.elapsed().as_secs_f64();
    let raw: Vec<f64> = plan
        .m
        .iter()
        .zip(&p.ranges)
        .map(|(v, [lo, hi])| f64::from(lo + (v + 1.0) * 0.5 * (hi - lo)))
        .collect();
    print!(
        "{}",
        report::CapturePlanSummary {
            planner: p.opts.planner.name(),
            seconds,
            evaluations: plan.evaluations,
            loss: plan.loss,
            plan: &raw,
        }
    );
    let predicted = mandoline::plan::solve::predict_one(&p.model, &p.initial, &plan.m, [h, w], device)?;
    let blank = vec![1.0f32; p.initial.len()];
    let fig = mandoline::learn::state::state_row_figure(
        &[&p.initial, &p.goal, &predicted, &blank],
        &["initial", "goal", "predicted", "not executed (captures)"],
        h,
        w,
    );
    let out = args.out.clone().unwrap_or_else(|| Path::new(OUT_DIR).join("plan.png"));
    let png = mandoline::engine::capture::encode_png(&fig)?;
    write_output("--out", &out, &png)?;
    println!("wrote {}", out.display());
    Ok(ExitCode::SUCCESS)
}

pub(super) fn eval_plan(
    args: &EvalPlanArgs,
    profile: Option<&mandoline::core::profile::PhaseProfile>,
) -> anyhow::Result<ExitCode> {
    let a = &args.planner;
    if let Some(p) = &args.json {
        check_output("--json", p)?;
    }
    let limit = limit_flag(args.limit)?;
    require(args.steps > 0 && args.steps <= 8, format!("--steps {}: give 1 to 8 cuts per goal", args.steps))?;
    let device = a.common.device.device()?.autodiff();
    let data = Dataset::open(a.common.data()?)?;
    let (model, config, mut opts) = planning(a, Some(&data), &device)?;
    opts.limit = limit;
    opts.steps = args.steps;
    let bar = count_bar(args.quiet, "plans")?;
    let r = mandoline::lab::eval::eval_plan(
        model.as_ref(),
        &config,
        &data,
        &opts,
        &device,
        &mut |done, total| {
            bar.set_length(total as u64);
            bar.set_position(done as u64);
        },
    )
    .map_err(plan_error)?;
    bar.finish_and_clear();
    let split = format!("{:?}", a.common.split).to_lowercase();
    let what = match (&a.model, &model) {
        (Some(p), _) => format!("model {}", p.display()),
        (None, Some(_)) => format!("model {DEFAULT_MODEL} (the default)"),
        (None, None) => "no model".to_string(),
    };
    let fixed: &[String] = if opts.fix_true.is_empty() { &[] } else { &a.fix };
    print!(
        "{}",
        report::EvalPlanSummary {
            what: &what,
            data: a.common.data()?,
            split: &split,
            fixed,
            check_feasibility: opts.check_feasibility,
            report: &r,
        }
    );
    if let Some(p) = &args.json {
        write_json(p, &r)?;
    }
    if let Some(profile) = profile {
        let n = r.per_sample.len();
        let heading = format!("where the time went, ms per planned sample ({n} planned):");
        print!("{}", report::ProfileTable::new(heading, profile, n as u64));
    }
    Ok(ExitCode::SUCCESS)
}

pub(super) fn active(args: &ActiveArgs) -> anyhow::Result<ExitCode> {
    use mandoline::lab::active::{ActiveEvent, ActiveOptions, ActiveSpec};
    let mut spec = ActiveSpec::load(&args.config)?;
    if let Some(seed) = args.seed {
        spec = spec.with_seed(seed);
    }
    let jobs = jobs_flag(args.jobs)?;
    let out = args.out.clone().unwrap_or_else(|| Path::new(OUT_DIR).join("active").join(&spec.config.name));
    let opts = ActiveOptions { out, jobs, renderer: args.renderer, stop_after: args.stop_after };
    let bar = styled_bar(
        args.quiet,
        spec.config.rounds,
        "[{elapsed_precise}] {bar:30} {pos}/{len} rounds  ETA {eta}  {msg}",
    )?;
    let report = with_threads(args.threads, || {
        mandoline::lab::active::active(&spec, &opts, &mut |e| match e {
            ActiveEvent::Started { round, .. } => bar.set_position(*round),
            ActiveEvent::Round(r) => {
                bar.set_position(r.round + 1);
                bar.println(r.to_string());
            }
        })
    })??;
    bar.finish_and_clear();
    print!("{report}");
    Ok(ExitCode::SUCCESS)
}
