//! Command-line interface (binary only).

use anyhow::Context;
use clap::{Parser, Subcommand};
use mandoline::core::files::write_atomic;
use mandoline::core::scene::Scene;
use mandoline::engine::dataset::{Dataset, GenerateConfig, Split};
use mandoline::engine::render::RendererChoice;
use mandoline::engine::run::RunReport;
use mandoline::lab::generate::{GenerateOptions, ShardSelection};
use mandoline::learn::train::{DeviceChoice, TrainConfig, TrainEvent, TrainOptions};
use std::path::{Path, PathBuf};
use std::process::ExitCode;

/// The shipped default model (a checkpoint folder), used by `predict`,
/// `plan` and `eval-plan` when no `--model` is given: relative to the
/// working directory, or else to the crate this binary was built from.
pub const DEFAULT_MODEL: &str = "assets/models/default";

/// Where outputs go unless a flag names them: never a tracked folder.
const OUT_DIR: &str = "out";

/// [`DEFAULT_MODEL`] as a path that exists when either place holds it.
fn default_model() -> PathBuf {
    let here = PathBuf::from(DEFAULT_MODEL);
    if here.exists() { here } else { Path::new(env!("CARGO_MANIFEST_DIR")).join(DEFAULT_MODEL) }
}

/// Parses a command line as `mandoline` does, without running it (the
/// documentation tests check every command the docs show with it).
#[allow(dead_code)] // for tests/docs.rs, which includes this file
pub fn parse_only<I, T>(args: I) -> Result<(), clap::Error>
where
    I: IntoIterator<Item = T>,
    T: Into<std::ffi::OsString> + Clone,
{
    Cli::try_parse_from(args).map(|_| ())
}

/// Every subcommand's name with its long flags (`--flag`), for the
/// documentation tests.
#[allow(dead_code)] // for tests/docs.rs, which includes this file
pub fn subcommand_flags() -> Vec<(String, Vec<String>)> {
    use clap::CommandFactory;
    Cli::command()
        .get_subcommands()
        .map(|c| {
            let flags = c.get_arguments().filter_map(|a| a.get_long().map(|l| format!("--{l}"))).collect();
            (c.get_name().to_string(), flags)
        })
        .collect()
}

/// mandoline: simulate a knife cutting food at any plane, headless.
#[derive(Parser, Debug)]
#[command(version, about, args_conflicts_with_subcommands = true)]
struct Cli {
    #[command(subcommand)]
    command: Option<Command>,
    #[command(flatten)]
    run: RunArgs,
}

#[derive(Subcommand, Debug)]
enum Command {
    /// Run a scene's script and report the fragments (the default command).
    Run(RunArgs),
    /// Generate a randomised data set of cuts (sharded, resumable).
    Generate(GenerateArgs),
    /// Check a data set: every shard present, its checksum right, readable.
    Verify {
        /// The data-set folder.
        dir: PathBuf,
    },
    /// Train the EMD-net (resumes from the run folder's last checkpoint).
    Train(TrainArgs),
    /// Write a figure of predictions: one row per sample, initial | goal | prediction.
    Predict(PredictArgs),
    /// Test-set losses and the cut-discrimination accuracy @1cm (re-simulates distractor cuts).
    EvalPredict(EvalArgs),
    /// Simulate negatives for the margin loss: each sample's cut shifted along its normal
    /// (as eval-predict's distractors), stored beside the data set (resumable).
    Negatives(NegativesArgs),
    /// Plan the cut from a sample's initial state to its post-state, execute it, and draw
    /// initial | goal | predicted | executed.
    Plan(PlanArgs),
    /// Plan every sample of a split, execute the plans and print the paper's Table I.
    EvalPlan(EvalPlanArgs),
}

#[derive(clap::Args, Debug)]
struct PlannerArgs {
    /// A run folder of `mandoline train` or a checkpoint folder [default:
    /// assets/models/default for the planners that plan through a model,
    /// backprop and cem; sim-cem, random and truth-shift use none].
    #[arg(long)]
    model: Option<PathBuf>,
    #[command(flatten)]
    common: DataArgs,
    /// backprop (iRprop- through the model), cem (on the model), sim-cem (the
    /// simulator in the loop) or random (a baseline: one random feasible cut).
    #[arg(long, default_value = "backprop")]
    planner: mandoline::plan::solve::PlannerKind,
    /// Restarts of backprop (one batch).
    #[arg(long, default_value_t = 10)]
    restarts: usize,
    /// Iterations at most per backprop restart.
    #[arg(long, default_value_t = 100)]
    iterations: usize,
    /// Candidates per CEM iteration (cem: 50, sim-cem: 24 after a first of 240).
    #[arg(long)]
    population: Option<usize>,
    /// Candidates of the first CEM iteration, a broad screening (cem:
    /// --population, sim-cem: 240).
    #[arg(long)]
    first_population: Option<usize>,
    /// Elites a CEM iteration refits to (cem: 8, sim-cem: 6).
    #[arg(long)]
    elites: Option<usize>,
    /// CEM iterations (cem: 20, sim-cem: 8).
    #[arg(long)]
    cem_iterations: Option<usize>,
    /// How sim-cem compares an outcome with the goal: mse, depth,
    /// blur:<sigma px> (both blurred, then mse), or pieces:<weight> (mse plus
    /// the weight times the L1 distance of the pieces' size fractions).
    #[arg(long, default_value = "mse")]
    sim_loss: mandoline::plan::solve::SimLossKind,
    /// Simulations run at once by sim-cem, each thread with its own world
    /// and renderer [default: the number of cores]; plans do not depend on it.
    #[arg(long)]
    jobs: Option<usize>,
    /// Independent CEM searches (cem and sim-cem), the lowest-loss plan
    /// kept; each costs the whole budget again [default: 1].
    #[arg(long)]
    cem_restarts: Option<usize>,
    /// CEM with elitism: each iteration refits to the best of its
    /// population and the last iteration's elites together.
    #[arg(long)]
    keep_elites: bool,
    /// Hold these parameters at the sample's true values, e.g. z,roll,pitch,a,b.
    #[arg(long, value_delimiter = ',')]
    fix: Vec<String>,
    /// Seed of the starts.
    #[arg(long, default_value_t = 0)]
    seed: u64,
    /// Renderer of the simulations: auto, gpu or cpu.
    #[arg(long, default_value = "auto")]
    renderer: RendererChoice,
    /// Search the whole box of ranges: do not check candidates against the
    /// pieces (infeasible plans then fail when executed).
    #[arg(long)]
    no_feasibility: bool,
    /// sim-cem: replay the initial state for every candidate instead of
    /// branching each from one copied world (slower, the same plans; for
    /// comparing the two).
    #[arg(long)]
    replay_each: bool,
}

#[derive(clap::Args, Debug)]
struct PlanArgs {
    #[command(flatten)]
    planner: PlannerArgs,
    /// The sample's id (with --data).
    #[arg(long)]
    id: Option<u64>,
    /// The initial state as a capture (`<name>.png` beside `<name>_depth.png`),
    /// instead of --data/--id; with --goal.
    #[arg(long, requires = "goal", conflicts_with = "id")]
    initial: Option<PathBuf>,
    /// The goal state as a capture; with --initial.
    #[arg(long, requires = "initial")]
    goal: Option<PathBuf>,
    /// Output PNG [default: out/plan_<id>.png, or out/plan.png from captures].
    #[arg(long)]
    out: Option<PathBuf>,
}

#[derive(clap::Args, Debug)]
struct EvalPlanArgs {
    #[command(flatten)]
    planner: PlannerArgs,
    /// Plan only the first N samples of the split.
    #[arg(long)]
    limit: Option<usize>,
    /// Cuts per goal: 1 (the sample's own cut), or k > 1 (it and k - 1 more, planned and
    /// executed one at a time, each from the state the last one left).
    #[arg(long, default_value_t = 1)]
    steps: usize,
    /// Also write the report as JSON here.
    #[arg(long)]
    json: Option<PathBuf>,
    /// No progress bar.
    #[arg(long, short)]
    quiet: bool,
    /// Print where the time went: wall and CPU ms per planned sample, by phase.
    #[arg(long)]
    profile: bool,
}

#[derive(clap::Args, Debug)]
struct TrainArgs {
    /// Training config (RON), e.g. configs/train/train_compose_64x128.ron.
    config: PathBuf,
    /// Data-set folder (overrides the config's `data`).
    #[arg(long)]
    data: Option<PathBuf>,
    /// Run folder (overrides the config's `out`).
    #[arg(long)]
    out: Option<PathBuf>,
    /// Total steps (overrides `max_steps`).
    #[arg(long)]
    steps: Option<u64>,
    /// Wall-clock budget of this invocation, minutes (overrides `max_minutes`).
    #[arg(long)]
    minutes: Option<f64>,
    /// Device: flex (CPU), tch (LibTorch on the CPU), cuda, cuda:N or wgpu (overrides `device`).
    #[arg(long)]
    device: Option<DeviceChoice>,
    /// Threads of the CPU backend [default: the number of cores].
    #[arg(long)]
    threads: Option<usize>,
    /// Ignore the run folder's checkpoint and start from step 0.
    #[arg(long)]
    fresh: bool,
    /// No progress bar.
    #[arg(long, short)]
    quiet: bool,
}

/// The data a model is judged on, shared by `predict` and `eval-predict`.
#[derive(clap::Args, Debug)]
struct DataArgs {
    /// Data-set folder.
    #[arg(long)]
    data: Option<PathBuf>,
    /// Split: train, validation or test.
    #[arg(long, default_value = "test")]
    split: Split,
    /// Device: flex (CPU), tch (LibTorch on the CPU), cuda, cuda:N or wgpu.
    #[arg(long, default_value = "flex")]
    device: DeviceChoice,
}

impl DataArgs {
    /// The data-set folder, which every command but `plan --initial/--goal` needs.
    fn data(&self) -> anyhow::Result<&Path> {
        require_some(self.data.as_deref(), "give the data-set folder with --data <folder>")
    }
}

#[derive(clap::Args, Debug)]
struct PredictArgs {
    /// A run folder of `mandoline train` (uses its best/ checkpoint) or a
    /// checkpoint folder [default: assets/models/default].
    #[arg(long)]
    model: Option<PathBuf>,
    #[command(flatten)]
    common: DataArgs,
    /// Samples (rows) in the figure.
    #[arg(long, default_value_t = 8)]
    n: usize,
    /// Output PNG [default: out/<model folder name>/predictions_<split>.png].
    #[arg(long)]
    out: Option<PathBuf>,
}

#[derive(clap::Args, Debug)]
struct EvalArgs {
    /// A run folder of `mandoline train` (its best/ checkpoint) or a checkpoint folder;
    /// optional when only baselines are scored.
    #[arg(long)]
    model: Option<PathBuf>,
    #[command(flatten)]
    common: DataArgs,
    /// Also score a stand-in prediction with the same distractors:
    /// copy-initial, truth, truth-blur:<sigma_px>, truth-shift:<mm> (the
    /// true cut moved mm along its normal, simulated) or truth-mean:<mm>[:<n>]
    /// (the mean outcome of the true cut moved by n shifts over ±mm, default
    /// 4: ±mm/2 and ±mm); repeat for several.
    #[arg(long = "baseline")]
    baselines: Vec<mandoline::lab::eval::Baseline>,
    /// Evaluate only the first N samples of the split.
    #[arg(long)]
    limit: Option<usize>,
    /// The headline judgement, against expected outcomes: the truth and
    /// every distractor replaced by the mean outcome of its cut moved by N
    /// shifts over [-MM, +MM] millimetres along its normal (MM or MM:N, N
    /// even, 4 when not given). The settle after a cut is chaotic: one
    /// settle is one draw of it, and the mean is what a predictor can know.
    #[arg(long, value_name = "MM[:N]", default_value = "1:8")]
    expected: mandoline::lab::eval::Spread,
    /// Judge only against the one stored settle (no expected outcomes:
    /// 9x fewer simulations).
    #[arg(long)]
    no_expected: bool,
    /// Write a figure (PNG) of samples where the model or a baseline lost:
    /// initial | truth | model | each baseline | the ±1 cm distractors.
    #[arg(long)]
    figure: Option<PathBuf>,
    /// Rows of --figure.
    #[arg(long, default_value_t = 6)]
    figure_rows: usize,
    /// Blur (pixels) applied alike to prediction, truth and distractors in
    /// the second judgement.
    #[arg(long, default_value_t = 2.0)]
    blur_px: f64,
    /// Renderer of the re-simulated distractors: auto, gpu or cpu.
    #[arg(long, default_value = "auto")]
    renderer: RendererChoice,
    /// Judge the model by the mean of its prediction and the mirror image
    /// of its prediction for the mirrored sample (states mirrored left to
    /// right, the cut's x, roll, yaw and b negated), as `mirror: true`
    /// trains on.
    #[arg(long)]
    mirror_average: bool,
    /// Also write the report as JSON here.
    #[arg(long)]
    json: Option<PathBuf>,
    /// No progress bar.
    #[arg(long, short)]
    quiet: bool,
}

#[derive(clap::Args, Debug)]
struct NegativesArgs {
    /// Data-set folder.
    #[arg(long)]
    data: PathBuf,
    /// Split: train, validation or test.
    #[arg(long, default_value = "train")]
    split: Split,
    /// Only the first N samples of the split.
    #[arg(long)]
    limit: Option<usize>,
    /// Shifts of the contact point along the cut's normal, centimetres, each
    /// used with both signs (comma-separated).
    #[arg(long, value_delimiter = ',', default_value = "1,2")]
    shifts_cm: Vec<f64>,
    /// State size HxW [default: the data set's resolution]; a whole divisor
    /// of it (the frames are averaged down, as training does).
    #[arg(long)]
    size: Option<String>,
    /// Output folder [default: <data>/negatives_<split>_<limit>_<shifts>mm].
    #[arg(long)]
    out: Option<PathBuf>,
    /// Simulation threads [default: the number of cores].
    #[arg(long)]
    jobs: Option<usize>,
    /// Renderer: auto, gpu or cpu.
    #[arg(long, default_value = "auto")]
    renderer: RendererChoice,
    /// The network's depth range NEAR,FAR in metres (its `depth` field):
    /// the stored states' depth is normalised by it, and training refuses
    /// negatives made for another range.
    #[arg(long, value_delimiter = ',', default_values_t = [0.9, 2.1])]
    depth_m: Vec<f64>,
    /// No progress bar.
    #[arg(long, short)]
    quiet: bool,
}

#[derive(clap::Args, Debug)]
struct GenerateArgs {
    /// Generation config (RON), e.g. configs/generate/cuts_64x128.ron.
    config: PathBuf,
    /// Output folder.
    #[arg(long)]
    out: PathBuf,
    /// Number of samples (overrides the config's `samples`).
    #[arg(long)]
    samples: Option<u64>,
    /// Make only shard job I of N (I in 0..N), e.g. 3/8.
    #[arg(long, default_value = "0/1")]
    shard: ShardSelection,
    /// Worker threads [default: the number of cores].
    #[arg(long)]
    jobs: Option<usize>,
    /// Seed (overrides the config's `seed`).
    #[arg(long)]
    seed: Option<u64>,
    /// Renderer: auto, gpu or cpu.
    #[arg(long, default_value = "auto")]
    renderer: RendererChoice,
    /// Samples shown in preview.png.
    #[arg(long, default_value_t = 8)]
    preview: usize,
    /// Print where the time went: wall and CPU ms per stored sample for
    /// each phase (world build, settle, knife stroke, physics step, split,
    /// render, shard encoding, hashing, writing).
    #[arg(long)]
    profile: bool,
    /// No progress bar.
    #[arg(long, short)]
    quiet: bool,
}

#[derive(clap::Args, Debug)]
struct RunArgs {
    /// Scene file (RON), e.g. scenes/cucumber.ron.
    scene: Option<PathBuf>,
    /// Output folder [default: out/<scene name>/].
    #[arg(long)]
    out: Option<PathBuf>,
    /// Renderer for captures: auto (GPU when an adapter exists, else the CPU ray caster), gpu, or cpu.
    #[arg(long, default_value = "auto")]
    renderer: RendererChoice,
    /// Print less (warnings and errors only).
    #[arg(long, short)]
    quiet: bool,
}

/// Exit codes of the commands that end on a report rather than an error
/// (an error's own comes from its `exit_kind`).
const EXIT_SCRIPT: u8 = mandoline::lab::exit::ExitKind::Script.code();
const EXIT_PHYSICS: u8 = mandoline::lab::exit::ExitKind::Physics.code();
/// Stopped by SIGINT or SIGTERM (128 + SIGINT, as shells report it).
const EXIT_INTERRUPTED: u8 = mandoline::lab::exit::ExitKind::Interrupted.code();

/// Most threads of a command (`--jobs`, `--threads`): each simulation job
/// holds a world and a renderer, as `generate`'s do.
const MAX_JOBS: usize = 1024;

/// Most rows of a figure (`predict --n`, `eval-predict --figure-rows`), as
/// `generate --preview`: one PNG, each row a few states wide.
const MAX_FIGURE_ROWS: usize = 64;

/// Most training steps (`train --steps`): at the fastest step measured
/// (0.27 s, the compositing network on LibTorch, docs/training.md) a month of
/// training.
const MAX_TRAIN_STEPS: u64 = 10_000_000;

/// Longest wall-clock budget of `train --minutes`: a month, as
/// [`MAX_TRAIN_STEPS`].
const MAX_TRAIN_MINUTES: f64 = 43_200.0;

/// Most samples a `--limit` can name: a data set's most
/// ([`mandoline::engine::dataset::MAX_SAMPLES`]).
const MAX_LIMIT: usize = mandoline::engine::dataset::MAX_SAMPLES as usize;

/// `--flag value`, refused with its range `lo..=hi` (and why) unless within it.
fn bounded<T: PartialOrd + std::fmt::Display + Copy>(
    flag: &str,
    v: T,
    lo: T,
    hi: T,
    why: &str,
) -> anyhow::Result<T> {
    require(
        v >= lo && v <= hi,
        format!(
            "{flag} {v}: give {lo} to {hi}{}",
            if why.is_empty() { String::new() } else { format!(" ({why})") }
        ),
    )?;
    Ok(v)
}

/// `--jobs`: the number of cores when not given, refused outside 1..=[`MAX_JOBS`].
fn jobs_flag(jobs: Option<usize>) -> anyhow::Result<usize> {
    let jobs = jobs.unwrap_or_else(|| std::thread::available_parallelism().map_or(1, |n| n.get()));
    require(jobs > 0, "--jobs 0: give at least 1")?;
    bounded("--jobs", jobs, 1, MAX_JOBS, "each job holds a world and a renderer")
}

/// A `--limit`, refused outside 1..=[`MAX_LIMIT`].
fn limit_flag(limit: Option<usize>) -> anyhow::Result<Option<usize>> {
    if let Some(n) = limit {
        require(n > 0, "--limit 0: give at least 1 sample")?;
        bounded("--limit", n, 1, MAX_LIMIT, "a data set holds at most that many samples")?;
    }
    Ok(limit)
}

/// Refuses an output file that cannot be written, before any work: a
/// folder, or a file in a folder that does not exist and cannot be made,
/// or is not writable.
fn check_output(flag: &str, path: &Path) -> anyhow::Result<()> {
    use std::os::unix::ffi::OsStrExt;
    let bad = |why: &str| BadInput(format!("{flag} {}: {why}", path.display()));
    if path.is_dir() {
        return Err(bad("is a folder; give a file name").into());
    }
    if path.file_name().is_none() {
        return Err(bad("names no file; give a file name").into());
    }
    // The nearest folder that exists must let us write (write_atomic makes
    // the missing ones).
    let mut dir = path.parent().filter(|d| !d.as_os_str().is_empty()).unwrap_or(Path::new("."));
    while !dir.exists() {
        match dir.parent() {
            Some(p) if !p.as_os_str().is_empty() => dir = p,
            _ => {
                dir = Path::new(".");
                break;
            }
        }
    }
    if !dir.is_dir() {
        return Err(bad(&format!("{} is a file, not a folder", dir.display())).into());
    }
    let c = std::ffi::CString::new(dir.as_os_str().as_bytes()).map_err(|_| bad("contains a NUL byte"))?;
    // SAFETY: `c` is a valid NUL-terminated path.
    let writable = unsafe { libc::access(c.as_ptr(), libc::W_OK | libc::X_OK) } == 0;
    if !writable {
        return Err(bad(&format!("the folder {} is not writable", dir.display())).into());
    }
    Ok(())
}

/// Writes an output file atomically; a failure is bad input naming `flag`.
fn write_output(flag: &str, path: &Path, bytes: &[u8]) -> anyhow::Result<()> {
    write_atomic(path, bytes).map_err(|e| BadInput(format!("{flag} {}: {e}", path.display())))?;
    Ok(())
}

pub fn main() -> ExitCode {
    private_runtime_dir();
    let cli = Cli::parse();
    if matches!(
        cli.command,
        Some(Command::Plan(_) | Command::EvalPlan(_) | Command::EvalPredict(_) | Command::Negatives(_))
    ) {
        stop_on_signals();
    }
    let result = match cli.command {
        Some(Command::Generate(g)) => {
            lavapipe_threads_for(g.jobs);
            no_transparent_huge_pages();
            // Rejected draws are counted in the report; per-event warnings
            // of the worlds would only bury the progress bar.
            let profile = g.profile.then(mandoline::core::profile::PhaseProfile::default);
            init_logging_profiled("error", profile.clone());
            generate(&g, profile.as_ref())
        }
        Some(Command::Verify { dir }) => {
            init_logging(true);
            verify(&dir)
        }
        Some(Command::Train(a)) => {
            init_logging(a.quiet);
            train(&a)
        }
        Some(Command::Predict(a)) => {
            init_logging(false);
            predict(&a)
        }
        Some(Command::EvalPredict(a)) => {
            init_logging_with("error");
            eval_predict(&a)
        }
        Some(Command::Negatives(a)) => {
            lavapipe_threads_for(a.jobs);
            init_logging_with("error");
            negatives(&a)
        }
        Some(Command::Plan(a)) => {
            lavapipe_threads_for(a.planner.jobs);
            init_logging_with("error");
            plan(&a)
        }
        Some(Command::EvalPlan(a)) => {
            lavapipe_threads_for(a.planner.jobs);
            let profile = a.profile.then(mandoline::core::profile::PhaseProfile::default);
            init_logging_profiled("error", profile.clone());
            eval_plan(&a, profile.as_ref())
        }
        Some(Command::Run(a)) => {
            init_logging(a.quiet);
            run(&a)
        }
        None => {
            init_logging(cli.run.quiet);
            run(&cli.run)
        }
    };
    match result {
        Err(e) if mandoline::core::files::interrupted() => {
            eprintln!("error: interrupted: {e:#}");
            ExitCode::from(EXIT_INTERRUPTED)
        }
        Ok(code) => code,
        Err(e) => {
            eprintln!("error: {e:#}");
            ExitCode::from(exit_code(&e))
        }
    }
}

/// The first SIGINT or SIGTERM sets [`mandoline::core::files::INTERRUPT`]: the
/// long loops stop at their next check (within a second), write nothing
/// half-made, and the command exits [`EXIT_INTERRUPTED`]. A second one
/// ends the process at once.
extern "C" fn on_signal(_: libc::c_int) {
    use std::sync::atomic::Ordering;
    if mandoline::core::files::INTERRUPT.swap(true, Ordering::SeqCst) {
        // SAFETY: _exit is async-signal-safe.
        unsafe { libc::_exit(i32::from(EXIT_INTERRUPTED)) };
    }
}

/// Installs [`on_signal`] for SIGINT and SIGTERM.
fn stop_on_signals() {
    let handler: extern "C" fn(libc::c_int) = on_signal;
    for signal in [libc::SIGINT, libc::SIGTERM] {
        // SAFETY: the handler only touches an atomic and calls _exit, both
        // async-signal-safe; sigaction is given a zeroed, then filled, struct.
        let rc = unsafe {
            let mut action: libc::sigaction = std::mem::zeroed();
            action.sa_sigaction = handler as libc::sighandler_t;
            action.sa_flags = libc::SA_RESTART;
            libc::sigemptyset(&mut action.sa_mask);
            libc::sigaction(signal, &action, std::ptr::null_mut())
        };
        if rc != 0 {
            tracing::debug!("sigaction({signal}) failed: {}", std::io::Error::last_os_error());
        }
    }
}

/// Bad input given on the command line (exit 2).
#[derive(Debug, thiserror::Error)]
#[error("{0}")]
struct BadInput(String);

/// Fails with [`BadInput`] unless `ok`.
fn require(ok: bool, message: impl Into<String>) -> anyhow::Result<()> {
    if ok { Ok(()) } else { Err(BadInput(message.into()).into()) }
}

/// Writes `value` as pretty JSON to `path` (the `--json` flag),
/// atomically, and says so.
fn write_json(path: &Path, value: &impl serde::Serialize) -> anyhow::Result<()> {
    let json = serde_json::to_string_pretty(value)?;
    write_output("--json", path, json.as_bytes())?;
    println!("wrote {}", path.display());
    Ok(())
}

/// The value, or a [`BadInput`] failure.
fn require_some<T>(v: Option<T>, message: impl Into<String>) -> anyhow::Result<T> {
    v.ok_or_else(|| BadInput(message.into()).into())
}

/// The exit code of a failure: the first of mandoline's errors in its
/// chain says which it is (2 bad input: a file, a flag, a folder, a config;
/// 4 physics failed; 3 a script step or a data set failed; 130
/// interrupted), 1 when none is (an I/O error while writing, a bug).
fn exit_code(e: &anyhow::Error) -> u8 {
    use mandoline::lab::exit::{ExitKind, exit_kind};
    e.chain()
        .find_map(|cause| if cause.is::<BadInput>() { Some(ExitKind::BadInput) } else { exit_kind(cause) })
        .unwrap_or(ExitKind::Failed)
        .code()
}

/// With a worker per core, each worker's renders are best rasterised on
/// the worker's own frame: lavapipe's rasteriser threads (one per core by
/// default) would fight the other workers for the cores. Sets
/// `LP_NUM_THREADS=0` for such a run unless the user set it (measured at
/// 128x256 with 2 jobs on 2 cores: 75 to 92 samples/s, bytes unchanged).
fn lavapipe_threads_for(jobs: Option<usize>) {
    let cores = std::thread::available_parallelism().map_or(1, |n| n.get());
    if jobs.unwrap_or(cores) >= cores && std::env::var_os("LP_NUM_THREADS").is_none() {
        // SAFETY: called from main before any thread is started (the
        // argument parser starts none).
        unsafe { std::env::set_var("LP_NUM_THREADS", "0") };
    }
}

/// A generation allocates and frees two frames and a shard's tensors per
/// sample; with transparent huge pages each fresh 2 MiB page the allocator
/// touches is zeroed whole (16 % of the CPU time of a 128x256 run went to
/// the kernel's `clear_page_erms`). Turns them off for this process
/// (measured: 12.9-13.4 to 11.0-11.1 ms of CPU per sample; bytes unchanged).
fn no_transparent_huge_pages() {
    // SAFETY: prctl(PR_SET_THP_DISABLE) takes integer arguments only and
    // changes nothing but this process's page-fault policy.
    let rc = unsafe { libc::prctl(libc::PR_SET_THP_DISABLE, 1, 0, 0, 0) };
    if rc != 0 {
        tracing::debug!("prctl(PR_SET_THP_DISABLE) failed: {}", std::io::Error::last_os_error());
    }
}

/// Mesa's drivers complain ("XDG_RUNTIME_DIR is invalid") unless the
/// variable names a mode-700 folder; give them a private one when it is unset.
fn private_runtime_dir() {
    use std::os::unix::fs::PermissionsExt;
    let valid = std::env::var_os("XDG_RUNTIME_DIR")
        .map(std::path::PathBuf::from)
        .and_then(|p| std::fs::metadata(p).ok())
        .is_some_and(|m| m.is_dir() && m.permissions().mode() & 0o777 == 0o700);
    if valid {
        return;
    }
    let dir = std::env::temp_dir().join(format!("mandoline-runtime-{}", std::process::id()));
    if std::fs::create_dir_all(&dir).is_ok()
        && std::fs::set_permissions(&dir, std::fs::Permissions::from_mode(0o700)).is_ok()
    {
        // SAFETY: called first thing in main, before any other thread exists.
        unsafe { std::env::set_var("XDG_RUNTIME_DIR", &dir) };
    }
}

fn init_logging(quiet: bool) {
    init_logging_with(if quiet { "warn" } else { "warn,mandoline=info" });
}

fn init_logging_with(default: &str) {
    init_logging_profiled(default, None);
}

/// Logs to stderr at `RUST_LOG` (or `default`), and sums the engine's
/// phase spans into `profile` when one is given.
fn init_logging_profiled(default: &str, profile: Option<mandoline::core::profile::PhaseProfile>) {
    use tracing_subscriber::Layer;
    use tracing_subscriber::layer::SubscriberExt;
    use tracing_subscriber::util::SubscriberInitExt;
    let filter = tracing_subscriber::EnvFilter::try_from_default_env()
        .unwrap_or_else(|_| tracing_subscriber::EnvFilter::new(default));
    let log =
        tracing_subscriber::fmt::layer().with_writer(std::io::stderr).with_target(false).with_filter(filter);
    let phases = profile.map(|p| p.with_filter(mandoline::core::profile::PhaseProfile::filter()));
    tracing_subscriber::registry().with(log).with(phases).init();
}

fn run(args: &RunArgs) -> anyhow::Result<ExitCode> {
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
    let mut sim = mandoline::lab::run_scene::scene_run_with_renderer(scene, &out, args.renderer)?;
    let report = sim.run(|at, total| {
        if at != last && at < total {
            last = at;
            tracing::info!("step {}/{}", at + 1, total);
        }
    })?;
    let wall = started.elapsed().as_secs_f64();
    // The final state, whatever the script exported.
    let final_path = out.join("final.glb");
    sim.export(&final_path)?;
    let csv = out.join("fragments.csv");
    write_atomic(&csv, fragments_csv(&report).as_bytes())
        .with_context(|| format!("writing {}", csv.display()))?;

    print_table(&report);
    println!();
    println!(
        "{} cut(s) split {} fragment(s) into {} piece(s); {} refused; {:.2} s simulated in {} steps ({wall:.2} s wall)",
        report.fragments.iter().filter_map(|f| f.cut).max().map_or(0, |c| c + 1),
        report.cuts.splits,
        report.cuts.pieces,
        report.cuts.refused.values().sum::<u32>(),
        report.clock.time,
        report.clock.steps,
    );
    for (reason, n) in &report.cuts.refused {
        println!("  refused ({reason}): {n}");
    }
    if report.health.depenetrations > 0 {
        println!(
            "pieces lifted back out of the board: {} time(s), deepest {:.2} mm (a solver error, corrected)",
            report.health.depenetrations,
            report.health.deepest_penetration * 1e3
        );
    }
    let drift = (report.final_volume() - report.initial_volume) / report.initial_volume;
    println!(
        "volume: {:.3} cm^3 at start, {:.3} cm^3 at end (relative change {drift:.1e})",
        report.initial_volume * 1e6,
        report.final_volume() * 1e6
    );
    for p in report.exports.iter().chain([&final_path, &csv]) {
        println!("wrote {}", p.display());
    }
    if let Some(r) = &report.renderer {
        println!("captured {} image file(s) with {r}", report.captures.len());
    }
    if !report.health.is_ok() {
        eprintln!("physics faults:");
        for n in &report.health.notes {
            eprintln!("  {n}");
        }
        return Ok(ExitCode::from(EXIT_PHYSICS));
    }
    Ok(ExitCode::SUCCESS)
}

fn generate(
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
    let bar = indicatif::ProgressBar::new(0);
    if args.quiet {
        bar.set_draw_target(indicatif::ProgressDrawTarget::hidden());
    }
    bar.set_style(
        indicatif::ProgressStyle::with_template(
            "{spinner} [{elapsed_precise}] {bar:40} {pos}/{len} samples  {per_sec}  ETA {eta}  {msg}",
        )?
        .progress_chars("=> "),
    );
    let report = mandoline::lab::generate::generate(&cfg, &text, &opts, &|p| {
        bar.set_length(p.total);
        bar.set_position(p.done);
        if p.rejected > 0 {
            bar.set_message(format!("{} rejected draws", p.rejected));
        }
    })?;
    bar.finish_and_clear();
    println!(
        "data set {} in {}: shard job {}/{} with {jobs} job(s), renderer {}",
        cfg.name,
        args.out.display(),
        args.shard.index,
        args.shard.count,
        report.renderer
    );
    println!(
        "accepted {} sample(s) in {} new shard(s) ({} kept from an earlier run); {:.1} samples/s ({:.1} s)",
        report.accepted,
        report.written_shards,
        report.resumed_shards,
        report.samples_per_second(),
        report.seconds
    );
    for (other, n) in &report.kept_other_renderer {
        println!(
            "warning: {n} kept shard(s) were rendered by {other}, this run by {}: renderers (and wgpu's GL and \
             Vulkan backends) can differ in a few bytes, so the data set is not byte for byte one run's; to match \
             them, set WGPU_BACKEND (gl or vulkan) or --renderer to theirs",
            report.renderer
        );
    }
    let total_rejected: u64 = report.rejected.values().sum();
    println!("rejected draws (each redrawn): {total_rejected}");
    for (reason, n) in &report.rejected {
        println!("  {reason}: {n}");
    }
    if report.missing > 0 {
        println!("sample ids that failed every draw (not stored): {}", report.missing);
    }
    let (samples, lifts) = report.depenetrated;
    println!(
        "stored samples in which a piece was lifted back out of the board: {samples} ({lifts} correction(s))"
    );
    if let Some(p) = &report.preview {
        println!("preview: {}", p.display());
    }
    if let Some(profile) = profile {
        println!(
            "\nwhere the time went, ms per stored sample ({} stored, {jobs} job(s); wall is summed over jobs):",
            report.accepted
        );
        print!(
            "{}",
            mandoline::core::profile::table(
                &profile.totals(),
                report.accepted,
                mandoline::core::profile::process_cpu_time()
            )
        );
    }
    Ok(ExitCode::SUCCESS)
}

fn negatives(args: &NegativesArgs) -> anyhow::Result<ExitCode> {
    use mandoline::learn::train::negatives;
    let data = Dataset::open(&args.data)?;
    require(
        !args.shifts_cm.is_empty() && args.shifts_cm.iter().all(|d| d.is_finite() && *d > 0.0 && *d <= 50.0),
        format!("--shifts-cm {:?}: give shifts in (0, 50] centimetres, e.g. 1,2", args.shifts_cm),
    )?;
    let jobs = jobs_flag(args.jobs)?;
    let limit = limit_flag(args.limit)?;
    let (dh, dw) = (data.manifest.height as usize, data.manifest.width as usize);
    let size = match &args.size {
        None => [dh, dw],
        Some(text) => {
            let parsed = text.split_once('x').and_then(|(h, w)| Some([h.parse().ok()?, w.parse().ok()?]));
            let ok = parsed.filter(|[h, w]: &[usize; 2]| {
                *h > 0 && *w > 0 && dh % h == 0 && dw % w == 0 && dh / h == dw / w
            });
            require_some(
                ok,
                format!("--size {text}: give HxW, the data set's {dh}x{dw} divided by a whole factor"),
            )?
        }
    };
    // A part of PART_SIZE samples is made in memory: for each of its 2 x
    // shifts negatives the rendered frame (7 bytes a pixel at the data
    // set's size) and the state (4 channels, f32 then f16: 24 bytes a pixel
    // at --size); at most the 2 GB a data-set shard may take.
    let per_shift =
        (negatives::PART_SIZE * 2) as f64 * (24.0 * (size[0] * size[1]) as f64 + 7.0 * (dh * dw) as f64);
    let most = ((2e9 / per_shift).floor() as usize).max(1);
    bounded(
        "--shifts-cm",
        args.shifts_cm.len(),
        1,
        most,
        &format!(
            "shifts, each made with both signs: a part of {} samples at {}x{} must fit 2 GB",
            negatives::PART_SIZE,
            size[0],
            size[1]
        ),
    )?;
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
        depth: negatives_depth(&args.depth_m)?,
        renderer: args.renderer,
        jobs,
    };
    let r = mandoline::lab::negatives::make_negatives(&data, &spec, &out, &mut |done, total| {
        bar.set_length(total as u64);
        bar.set_position(done as u64);
    })?;
    bar.finish_and_clear();
    println!(
        "{}: negatives of {} samples ({} per sample, {}x{}): {} simulated, {} missed every piece (the initial state), {} could not be made; {} part(s) written, {} kept",
        out.display(),
        r.samples,
        2 * shifts_m.len(),
        size[0],
        size[1],
        r.simulated,
        r.missed,
        r.left_out,
        r.parts_written,
        r.parts_kept
    );
    Ok(ExitCode::SUCCESS)
}

/// `--depth-m NEAR,FAR` as a depth range, refused unless 0 <= NEAR < FAR.
fn negatives_depth(depth_m: &[f64]) -> anyhow::Result<mandoline::learn::model::DepthRange> {
    let ok = match *depth_m {
        [near, far] if near.is_finite() && far.is_finite() && 0.0 <= near && near < far => Some((near, far)),
        _ => None,
    };
    let (near, far) = require_some(
        ok,
        format!("--depth-m {depth_m:?}: give NEAR,FAR in metres with 0 <= NEAR < FAR, e.g. 0.4,0.7"),
    )?;
    Ok(mandoline::learn::model::DepthRange::new().with_near_m(near).with_far_m(far))
}

/// A progress bar counting `unit` (hidden when `quiet`); its length is set
/// as the work reports it.
fn count_bar(quiet: bool, unit: &str) -> anyhow::Result<indicatif::ProgressBar> {
    let bar = indicatif::ProgressBar::new(0);
    if quiet {
        bar.set_draw_target(indicatif::ProgressDrawTarget::hidden());
    }
    let template = format!("[{{elapsed_precise}}] {{bar:30}} {{pos}}/{{len}} {unit}  ETA {{eta}}");
    bar.set_style(indicatif::ProgressStyle::with_template(&template)?);
    Ok(bar)
}

fn verify(dir: &Path) -> anyhow::Result<ExitCode> {
    let ds = Dataset::open(dir)?;
    let bad = ds.verify();
    let n = ds.manifest.shards.len();
    if bad.is_empty() {
        println!("{}: {n} shard(s) verified ({} sample ids)", dir.display(), ds.manifest.samples);
        return Ok(ExitCode::SUCCESS);
    }
    for (file, problem) in &bad {
        eprintln!("bad shard {}: {problem}", dir.join(file).display());
    }
    eprintln!("{} of {n} shard(s) are bad", bad.len());
    Ok(ExitCode::from(EXIT_SCRIPT))
}

/// Runs `f` on a rayon pool of `threads` threads (burn's CPU backend uses
/// rayon's current pool).
fn with_threads<T: Send>(threads: Option<usize>, f: impl FnOnce() -> T + Send) -> anyhow::Result<T> {
    match threads {
        None => Ok(f()),
        Some(n) => {
            require(n > 0, "--threads 0: give at least 1")?;
            bounded("--threads", n, 1, MAX_JOBS, "as --jobs")?;
            let pool = rayon::ThreadPoolBuilder::new().num_threads(n).build()?;
            Ok(pool.install(f))
        }
    }
}

fn train(args: &TrainArgs) -> anyhow::Result<ExitCode> {
    let (mut cfg, mut text) = TrainConfig::load(&args.config)?;
    let mut note = |s: String| text.push_str(&format!("\n// {s}\n"));
    if let Some(d) = &args.data {
        cfg.data = d.clone();
        note(format!("--data {}", d.display()));
    }
    if let Some(o) = &args.out {
        cfg.out = o.clone();
        note(format!("--out {}", o.display()));
    }
    if let Some(n) = args.steps {
        require(n > 0, "--steps 0: give at least 1")?;
        bounded("--steps", n, 1, MAX_TRAIN_STEPS, "a month at the fastest step measured")?;
        cfg.max_steps = n;
        note(format!("--steps {n}"));
    }
    if let Some(m) = args.minutes {
        require(m > 0.0 && m.is_finite(), "--minutes must be a positive number")?;
        bounded("--minutes", m, 0.0, MAX_TRAIN_MINUTES, "a month at most")?;
        cfg.max_minutes = Some(m);
    }
    if let Some(d) = args.device {
        cfg.device = d;
    }
    let bar = indicatif::ProgressBar::new(cfg.max_steps);
    if args.quiet {
        bar.set_draw_target(indicatif::ProgressDrawTarget::hidden());
    }
    bar.set_style(
        indicatif::ProgressStyle::with_template(
            "[{elapsed_precise}] {bar:30} {pos}/{len} steps  {per_sec}  ETA {eta}  {msg}",
        )?
        .progress_chars("=> "),
    );
    let mut last_val = String::new();
    let opts = TrainOptions { fresh: args.fresh };
    let report = with_threads(args.threads, || {
        mandoline::learn::train::train(&cfg, &text, &opts, &mut |e| match e {
            TrainEvent::Started { step, max_steps, train_samples, validation_samples, parameters } => {
                bar.set_position(*step);
                bar.set_length(*max_steps);
                bar.println(format!(
                    "training {} ({parameters} parameters) on {train_samples} samples, validating on {validation_samples}{}",
                    cfg.name,
                    if *step > 0 { format!(", resumed at step {step}") } else { String::new() }
                ));
            }
            TrainEvent::Step { step, losses, .. } => {
                bar.set_position(*step);
                bar.set_message(format!(
                    "loss_s {:.5} loss_c {:.5} loss_r {:.5}{last_val}",
                    losses.loss_s, losses.loss_c, losses.loss_r
                ));
            }
            TrainEvent::Validated { step, losses, best } => {
                last_val = format!("  | val loss_s {:.5}", losses.loss_s);
                bar.println(format!(
                    "step {step}: validation loss_s {:.6} loss_c {:.6} loss_r {:.6}{}",
                    losses.loss_s,
                    losses.loss_c,
                    losses.loss_r,
                    if *best { "  (best: saved)" } else { "" }
                ));
            }
        })
    })??;
    bar.finish_and_clear();
    println!(
        "{}: {} step(s) this run ({} in all), median {:.0} ms a step, {:.1} min; stopped: {}",
        cfg.name,
        report.steps_this_run,
        report.steps,
        report.median_step_ms,
        report.seconds / 60.0,
        report.stopped
    );
    if let Some((step, l)) = report.best {
        println!(
            "best validation at step {step}: loss_s {:.6} loss_c {:.6} loss_r {:.6}",
            l.loss_s, l.loss_c, l.loss_r
        );
    }
    let out = &report.out_dir;
    for f in ["best", "last", "losses.csv", "loss_curve.png"] {
        println!("wrote {}", out.join(f).display());
    }
    Ok(ExitCode::SUCCESS)
}

fn predict(args: &PredictArgs) -> anyhow::Result<ExitCode> {
    let c = &args.common;
    require(args.n > 0, "--n 0: give at least 1 sample")?;
    bounded("--n", args.n, 1, MAX_FIGURE_ROWS, "rows of one figure, as generate --preview")?;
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
    println!(
        "{} sample(s) of the {split} split, model at step {} : wrote {}",
        pairs.len(),
        info.step,
        out.display()
    );
    println!(
        "rows: samples; columns: initial | goal | prediction; RGB above depth ({})",
        mandoline::lab::eval::depth_note(&config.depth())
    );
    Ok(ExitCode::SUCCESS)
}

fn eval_predict(args: &EvalArgs) -> anyhow::Result<ExitCode> {
    use mandoline::lab::eval::{Discrimination, Tally};
    let limit = limit_flag(args.limit)?;
    bounded(
        "--figure-rows",
        args.figure_rows,
        1,
        MAX_FIGURE_ROWS,
        "rows of one figure, as generate --preview",
    )?;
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
    let config = loaded.as_ref().map_or_else(
        || {
            mandoline::learn::model::NetworkConfig::Paper(
                mandoline::learn::model::EmdConfig::new()
                    .with_height(data.manifest.height as usize)
                    .with_width(data.manifest.width as usize),
            )
        },
        |(_, c, _)| c.clone(),
    );
    let opts = mandoline::lab::eval::EvalOptions {
        split: args.common.split,
        limit,
        renderer: args.renderer,
        baselines: args.baselines.clone(),
        blur_px: args.blur_px,
        expected: (!args.no_expected).then_some(args.expected),
        figure_rows: if args.figure.is_some() { args.figure_rows } else { 0 },
        mirror_average: args.mirror_average,
        ..Default::default()
    };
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
    println!("{what}, data {}, {split} split: {} samples", args.common.data()?.display(), r.samples);
    if let Some(l) = &r.losses {
        println!("loss_s {:.6}", l.loss_s);
        println!("loss_c {:.6}", l.loss_c);
        println!("loss_r {:.6}", l.loss_r);
    }
    if let Some(l) = r.mirror_averaged_loss_s {
        println!("judged by the mirror-averaged prediction: its loss_s {l:.6}");
    }
    let pct = |t: &Tally| format!("{:.1} % ({}/{})", 100.0 * t.accuracy(), t.correct, t.judged);
    if loaded.is_some() {
        if let Some(spread) = r.expected_spread {
            println!(
                "cut discrimination against expected outcomes @1cm (spread {} mm): {}",
                spread.name(),
                pct(&r.cut_discrimination_expected_1cm)
            );
            println!(
                "  single cuts: {}, sequential cuts: {}",
                pct(&r.expected.single_cuts),
                pct(&r.expected.sequential_cuts)
            );
        }
        println!(
            "cut-discrimination accuracy @1cm against the one stored settle: {}",
            pct(&r.cut_discrimination_1cm)
        );
        println!("  single cuts: {}", pct(&r.single_cuts));
        println!("  sequential cuts: {}", pct(&r.sequential_cuts));
        for (shift, t) in &r.by_shift {
            println!("  beats both distractors at +-{:.0} cm: {}", shift * 100.0, pct(t));
        }
        let mut lower = 0.0;
        for (edge, t) in &r.by_yaw {
            println!("  |yaw| {lower:.2}-{edge:.2} rad: {}", pct(t));
            lower = *edge;
        }
        for (kind, t) in &r.by_ingredient {
            println!("  {kind}: {}", pct(t));
        }
    }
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
    if loaded.is_some() {
        rows.push(("model", &model_whole, &r.blurred, &r.expected));
    }
    for b in &r.baselines {
        rows.push((b.name.as_str(), &b.whole_image, &b.blurred, &b.expected));
    }
    println!();
    let expected_head = r.expected_spread.map(|e| format!("expected, spread {} mm", e.name()));
    println!(
        "{:<16} {:>24} {:>24} {:>24}{}",
        "cut discrim @1cm",
        "as is",
        format!("both blurred {} px", r.blur_px),
        "blurred: single / seq.",
        expected_head
            .as_ref()
            .map_or(String::new(), |h| format!(" {h:>24} {:>24}", "expected: single / seq."))
    );
    for (name, whole, blurred, expected) in rows {
        println!(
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
        );
    }
    if r.expected_not_judged > 0 {
        println!(
            "expected outcomes: {} samples not judged (no spread of the true cut or of any distractor could be made)",
            r.expected_not_judged
        );
    }
    for b in &r.baselines {
        if let Some(f) = b.settle_sensitivity {
            println!(
                "settle sensitivity ({}): median MSE to the truth {:.2} % of the initial state's, over {} samples",
                b.name,
                100.0 * f,
                b.settle_fractions.len()
            );
        }
    }
    for b in r.baselines.iter().filter(|b| b.not_judged > 0) {
        println!(
            "{}: not judged on {} samples (none of its shifted cuts could be made)",
            b.name, b.not_judged
        );
    }
    println!();
    println!(
        "distractors: {} simulated, {} missed every piece (judged as the initial state), {} left out",
        r.distractors_simulated,
        r.distractors_missed,
        r.distractors_left_out.values().sum::<usize>()
    );
    for (why, n) in &r.distractors_left_out {
        println!("  left out ({why}): {n}");
    }
    if r.samples_without_distractors > 0 {
        println!("samples with no usable distractor (not judged): {}", r.samples_without_distractors);
    }
    println!(
        "replay check: {} of {} true cuts replayed differently from the stored post-state (largest mean |difference| {:.2e}){}",
        r.replay_mismatches,
        r.samples,
        r.replay_max_mean_abs_diff,
        if r.replay_mismatch_ids.is_empty() {
            String::new()
        } else {
            format!("; sample ids {:?}", r.replay_mismatch_ids)
        }
    );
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

/// A planning error, with a budget's settings named by their flags.
fn plan_error(e: mandoline::lab::eval::EvalError) -> anyhow::Error {
    match &e {
        mandoline::lab::eval::EvalError::Budget(b) => budget_input(b).into(),
        _ => e.into(),
    }
}

/// The model (if any), its config and the planning options of `a`.
type Planning = (
    Option<mandoline::learn::model::Network>,
    mandoline::learn::model::NetworkConfig,
    mandoline::plan::solve::PlanOptions,
);

fn planning(
    a: &PlannerArgs,
    data: Option<&Dataset>,
    device: &burn::prelude::Device,
) -> anyhow::Result<Planning> {
    use mandoline::plan::solve::PlannerKind;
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
    let cem = if a.planner == mandoline::plan::solve::PlannerKind::SimCem {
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
fn plan_flag(s: mandoline::plan::solve::PlanSetting) -> String {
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
fn budget_input(e: &mandoline::plan::solve::BudgetError) -> BadInput {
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
fn check_plan_flags(
    a: &PlannerArgs,
    opts: &mandoline::plan::solve::PlanOptions,
    config: &mandoline::learn::model::NetworkConfig,
    frame: [usize; 2],
    steps_per_simulation: f64,
) -> anyhow::Result<()> {
    use mandoline::plan::solve::PlannerKind;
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

fn plan(args: &PlanArgs) -> anyhow::Result<ExitCode> {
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
    let names = mandoline::core::manipulation::NAMES;
    println!(
        "sample {} ({} earlier cuts), planner {}: {:.2} s, {} loss evaluations, loss {:.6}",
        s.id, s.earlier_cuts, r.planner, s.seconds, s.evaluations, s.loss
    );
    println!("{:>6} {:>10} {:>10} {:>10}", "", "plan", "truth", "|error|");
    for (name, (p, t)) in names.iter().zip(s.plan.iter().zip(&s.truth)) {
        println!("{:>6} {:>10.4} {:>10.4} {:>10.4}", name, p, t, (p - t).abs());
    }
    println!("(metres and radians, board coordinates)");
    match (s.success, s.mse_executed_initial) {
        (Some(ok), Some((e, i))) => println!(
            "executed: {} ({}; MSE to the goal {e:.6}, the initial state's {i:.6})",
            if ok { "success" } else { "failure" },
            s.executed_note
        ),
        _ => println!("executed: failure ({})", s.executed_note),
    }
    // The figure: initial | goal | predicted | executed.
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
    let predicted = match model.as_ref() {
        Some(m) => {
            Some(mandoline::plan::solve::predict_one(m, pairs.pre_state(0), &planned, [h, w], &device)?)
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
    let fig = mandoline::learn::state::state_row_figure(
        &states,
        &["initial", "goal", "predicted", "executed"],
        h,
        w,
    );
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
    use mandoline::plan::solve::PlannerKind;
    let a = &args.planner;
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
    let read = |p: &Path| -> anyhow::Result<Vec<f32>> {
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
    let t = std::time::Instant::now();
    let problem = mandoline::plan::solve::PlanProblem {
        current: &s0,
        goal: &s1,
        size: [h, w],
        checker: None,
        fixed_at: &[0.0; 8],
    };
    let plan = mandoline::plan::solve::plan_cut(Some(&model), &problem, None, &opts, a.seed, device)
        .map_err(|e| plan_error(e.into()))?;
    let seconds = t.elapsed().as_secs_f64();
    let raw: Vec<f64> =
        plan.m.iter().zip(&ranges).map(|(v, [lo, hi])| f64::from(lo + (v + 1.0) * 0.5 * (hi - lo))).collect();
    println!(
        "planner {}: {seconds:.2} s, {} loss evaluations, loss {:.6} (no feasibility check: captures carry no pieces)",
        opts.planner.name(),
        plan.evaluations,
        plan.loss
    );
    for (name, v) in mandoline::core::manipulation::NAMES.iter().zip(&raw) {
        println!("{name:>6} {v:>10.4}");
    }
    println!("(metres and radians, board coordinates)");
    let predicted = mandoline::plan::solve::predict_one(&model, &s0, &plan.m, [h, w], device)?;
    let blank = vec![1.0f32; s0.len()];
    let fig = mandoline::learn::state::state_row_figure(
        &[&s0, &s1, &predicted, &blank],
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

fn eval_plan(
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
    println!(
        "planner {}, {what}, data {}, {split} split: {} samples",
        r.planner,
        a.common.data()?.display(),
        r.samples
    );
    if !opts.fix_true.is_empty() {
        println!("held at the true values: {}", a.fix.join(", "));
    }
    if r.steps > 1 {
        println!(
            "goals of {} cuts, planned and executed one at a time; Table I compares the first plan with the goal's first cut; {} goal(s) could not be made",
            r.steps, r.goals_not_made
        );
    }
    println!();
    println!("Table I (plan position error)      min        max       mean");
    let p = &r.position_error_m;
    for (n, s, unit) in [
        ("|dx| m", p.x, ""),
        ("|dy| m", p.y, ""),
        ("|dz| m", p.z, ""),
        ("|dyaw| rad", r.yaw_error_rad, ""),
        ("true contact to plan plane m", r.plane_offset_m, ""),
        ("plane angle rad", r.normal_angle_rad, ""),
    ] {
        println!("{n:<28} {:>10.4} {:>10.4} {:>10.4}{unit}", s.min, s.max, s.mean);
    }
    let pct = |t: &mandoline::lab::eval::Tally| {
        format!("{:.1} % ({}/{})", 100.0 * t.accuracy(), t.correct, t.judged)
    };
    println!();
    println!("executed-plan success: {}", pct(&r.executed_success));
    println!("  single cuts: {}", pct(&r.executed_success_single));
    println!("  sequential cuts: {}", pct(&r.executed_success_sequential));
    println!("  plans that could not be executed: {}", r.not_executable);
    if opts.check_feasibility {
        println!(
            "  feasibility: {} candidate(s) refused before scoring; {} planning step(s) found no feasible cut",
            r.infeasible_candidates, r.no_feasible_plan
        );
    } else {
        println!("  feasibility: not checked (--no-feasibility)");
    }
    println!("time per plan: median {:.2} s, p95 {:.2} s", r.plan_seconds.median, r.plan_seconds.p95);
    if let Some(p) = &args.json {
        write_json(p, &r)?;
    }
    if let Some(profile) = profile {
        println!("\nwhere the time went, ms per planned sample ({} planned):", r.per_sample.len());
        let cpu = mandoline::core::profile::process_cpu_time();
        print!("{}", mandoline::core::profile::table(&profile.totals(), r.per_sample.len() as u64, cpu));
    }
    Ok(ExitCode::SUCCESS)
}

fn print_table(report: &RunReport) {
    println!("scene {}: {} fragment(s)", report.scene, report.fragments.len());
    println!(
        "{:>4} {:>6} {:>4} {:<12} {:>10} {:>8} {:>8} {:>8}  on board",
        "id", "parent", "cut", "ingredient", "volume cm3", "x m", "y m", "z m"
    );
    for f in &report.fragments {
        println!(
            "{:>4} {:>6} {:>4} {:<12} {:>10.3} {:>8.4} {:>8.4} {:>8.4}  {}",
            f.id.0,
            f.parent.map_or("-".to_string(), |p| p.0.to_string()),
            f.cut.map_or("-".to_string(), |c| c.to_string()),
            f.ingredient,
            f.volume * 1e6,
            f.centroid.x,
            f.centroid.y,
            f.centroid.z,
            if f.on_board { "yes" } else { "NO" },
        );
    }
}

fn fragments_csv(report: &RunReport) -> String {
    let mut s = String::from("id,parent,cut,ingredient,volume_m3,x_m,y_m,z_m,on_board\n");
    for f in &report.fragments {
        s.push_str(&format!(
            "{},{},{},{},{:e},{},{},{},{}\n",
            f.id.0,
            f.parent.map_or(String::new(), |p| p.0.to_string()),
            f.cut.map_or(String::new(), |c| c.to_string()),
            f.ingredient,
            f.volume,
            f.centroid.x,
            f.centroid.y,
            f.centroid.z,
            f.on_board
        ));
    }
    s
}
