//! Command-line interface (binary only): the flags, the dispatch to each
//! command and the exit codes. `commands` runs each command (the library
//! does the work and its reports print through `Display`), `flags` checks
//! what clap's types cannot, `planning` turns the planner's flags into
//! options, `process` sets up the process (signals, logger).

use clap::{Parser, Subcommand};
use mandoline::engine::dataset::Split;
use mandoline::engine::render::RendererChoice;
use mandoline::lab::generate::ShardSelection;
use mandoline::learn::train::DeviceChoice;
use std::path::{Path, PathBuf};
use std::process::ExitCode;

#[path = "cli/commands.rs"]
mod commands;
#[path = "cli/flags.rs"]
mod flags;
#[path = "cli/planning.rs"]
mod planning;
#[path = "cli/process.rs"]
mod process;

use commands::{active, eval_plan, eval_predict, generate, negatives, plan, predict, run, train, verify};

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
    /// Active learning: rounds that choose which cuts to simulate (random, on-policy,
    /// disagreement, error or progress), add them to a data set and train on (resumable).
    Active(ActiveArgs),
}

#[derive(clap::Args, Debug)]
struct ActiveArgs {
    /// Active-learning config (RON), e.g. configs/active/random_32x64.ron.
    config: PathBuf,
    /// Run folder: the data set, the checkpoints and the round log [default: out/active/<name>].
    #[arg(long)]
    out: Option<PathBuf>,
    /// Simulation threads, each with its own world and renderer [default: the number of
    /// cores]; the data and the weights do not depend on it.
    #[arg(long)]
    jobs: Option<usize>,
    /// Threads of the CPU training backend [default: the number of cores].
    #[arg(long)]
    threads: Option<usize>,
    /// Renderer: auto, gpu or cpu.
    #[arg(long, default_value = "auto")]
    renderer: RendererChoice,
    /// Seed (overrides the config's `seed`: the draws, the choices and the networks).
    #[arg(long)]
    seed: Option<u64>,
    /// Stop once this many rounds are finished (the same command goes on later).
    #[arg(long)]
    stop_after: Option<u64>,
    /// No progress bar.
    #[arg(long, short)]
    quiet: bool,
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
    planner: mandoline::core::planner_kind::PlannerKind,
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
    /// Device of the PlanCut steps' models: flex (CPU), tch (LibTorch on the CPU), cuda, cuda:N or wgpu.
    #[arg(long, default_value = "flex")]
    device: DeviceChoice,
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

pub fn main() -> ExitCode {
    process::private_runtime_dir();
    let cli = Cli::parse();
    if matches!(
        cli.command,
        Some(
            Command::Plan(_)
                | Command::EvalPlan(_)
                | Command::EvalPredict(_)
                | Command::Negatives(_)
                | Command::Active(_)
                | Command::Train(_)
        )
    ) {
        process::stop_on_signals();
    }
    match dispatch(cli) {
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

/// Sets up the logger (and the process) as the command needs, and runs it.
fn dispatch(cli: Cli) -> anyhow::Result<ExitCode> {
    use process::{init_logging, init_logging_profiled, init_logging_with, lavapipe_threads_for};
    match cli.command {
        Some(Command::Generate(g)) => {
            lavapipe_threads_for(g.jobs);
            process::no_transparent_huge_pages();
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
        Some(Command::Active(a)) => {
            lavapipe_threads_for(a.jobs);
            init_logging_with("error");
            active(&a)
        }
        Some(Command::Run(a)) => {
            init_logging(a.quiet);
            run(&a)
        }
        None => {
            init_logging(cli.run.quiet);
            run(&cli.run)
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
