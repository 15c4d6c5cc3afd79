//! Command-line interface (binary only).

use anyhow::Context;
use clap::{Parser, Subcommand};
use mandoline::export::ExportError;
use mandoline::export::write_atomic;
use mandoline::render::{RenderError, RendererChoice};
use mandoline::run::{RunError, RunReport, SceneRun};
use mandoline::scene::{Scene, SceneError};
use std::path::{Path, PathBuf};
use std::process::ExitCode;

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

/// Exit codes.
const EXIT_BAD_INPUT: u8 = 2;
const EXIT_SCRIPT: u8 = 3;
const EXIT_PHYSICS: u8 = 4;

pub fn main() -> ExitCode {
    private_runtime_dir();
    let cli = Cli::parse();
    let args = match cli.command {
        Some(Command::Run(a)) => a,
        None => cli.run,
    };
    init_logging(args.quiet);
    match run(&args) {
        Ok(code) => code,
        Err(e) => {
            eprintln!("error: {e:#}");
            let code = if e.downcast_ref::<SceneError>().is_some()
                || e.downcast_ref::<RenderError>().is_some()
            {
                EXIT_BAD_INPUT
            } else if e.downcast_ref::<RunError>().is_some() || e.downcast_ref::<ExportError>().is_some() {
                EXIT_SCRIPT
            } else {
                1
            };
            ExitCode::from(code)
        }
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
    let default = if quiet { "warn" } else { "warn,mandoline=info" };
    let filter = tracing_subscriber::EnvFilter::try_from_default_env()
        .unwrap_or_else(|_| tracing_subscriber::EnvFilter::new(default));
    tracing_subscriber::fmt().with_env_filter(filter).with_writer(std::io::stderr).with_target(false).init();
}

fn run(args: &RunArgs) -> anyhow::Result<ExitCode> {
    let Some(path) = &args.scene else {
        anyhow::bail!("no scene given; try `mandoline scenes/cucumber.ron` (see --help)");
    };
    let scene = Scene::load(path)?;
    let out = args.out.clone().unwrap_or_else(|| Path::new("out").join(&scene.file.name));
    let steps = scene.file.script.len();
    tracing::info!(scene = %path.display(), steps, out = %out.display(), "running");
    let started = std::time::Instant::now();
    let mut last = usize::MAX;
    let mut sim = SceneRun::with_renderer(scene, &out, args.renderer)?;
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
