//! Checks of the flags that clap's types cannot express (ranges, sizes,
//! writable outputs), and the progress bars and output files of the
//! commands.

use super::{BadInput, require, require_some};
use mandoline::core::files::write_atomic;
use std::path::Path;

/// Most threads of a command (`--jobs`, `--threads`): each simulation job
/// holds a world and a renderer, as `generate`'s do.
pub(super) const MAX_JOBS: usize = 1024;

/// Most rows of a figure (`predict --n`, `eval-predict --figure-rows`), as
/// `generate --preview`: one PNG, each row a few states wide.
pub(super) const MAX_FIGURE_ROWS: usize = 64;

/// Most training steps (`train --steps`): at the fastest step measured
/// (0.27 s, the compositing network on LibTorch, docs/training.md) a month of
/// training.
pub(super) const MAX_TRAIN_STEPS: u64 = 10_000_000;

/// Longest wall-clock budget of `train --minutes`: a month, as
/// [`MAX_TRAIN_STEPS`].
pub(super) const MAX_TRAIN_MINUTES: f64 = 43_200.0;

/// Most samples a `--limit` can name: a data set's most
/// ([`mandoline::engine::dataset::MAX_SAMPLES`]).
pub(super) const MAX_LIMIT: usize = mandoline::engine::dataset::MAX_SAMPLES as usize;

/// `--flag value`, refused with its range `lo..=hi` (and why) unless within it.
pub(super) fn bounded<T: PartialOrd + std::fmt::Display + Copy>(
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
pub(super) fn jobs_flag(jobs: Option<usize>) -> anyhow::Result<usize> {
    let jobs = jobs.unwrap_or_else(|| std::thread::available_parallelism().map_or(1, |n| n.get()));
    require(jobs > 0, "--jobs 0: give at least 1")?;
    bounded("--jobs", jobs, 1, MAX_JOBS, "each job holds a world and a renderer")
}

/// A `--limit`, refused outside 1..=[`MAX_LIMIT`].
pub(super) fn limit_flag(limit: Option<usize>) -> anyhow::Result<Option<usize>> {
    if let Some(n) = limit {
        require(n > 0, "--limit 0: give at least 1 sample")?;
        bounded("--limit", n, 1, MAX_LIMIT, "a data set holds at most that many samples")?;
    }
    Ok(limit)
}

/// Refuses an output file that cannot be written, before any work: a
/// folder, or a file in a folder that does not exist and cannot be made,
/// or is not writable.
pub(super) fn check_output(flag: &str, path: &Path) -> anyhow::Result<()> {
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
pub(super) fn write_output(flag: &str, path: &Path, bytes: &[u8]) -> anyhow::Result<()> {
    write_atomic(path, bytes).map_err(|e| BadInput(format!("{flag} {}: {e}", path.display())))?;
    Ok(())
}

/// Writes `value` as pretty JSON to `path` (the `--json` flag),
/// atomically, and says so.
pub(super) fn write_json(path: &Path, value: &impl serde::Serialize) -> anyhow::Result<()> {
    let json = serde_json::to_string_pretty(value)?;
    write_output("--json", path, json.as_bytes())?;
    println!("wrote {}", path.display());
    Ok(())
}

/// `--depth-m NEAR,FAR` as a depth range, refused unless 0 <= NEAR < FAR.
pub(super) fn negatives_depth(depth_m: &[f64]) -> anyhow::Result<mandoline::learn::model::DepthRange> {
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
pub(super) fn count_bar(quiet: bool, unit: &str) -> anyhow::Result<indicatif::ProgressBar> {
    let bar = indicatif::ProgressBar::new(0);
    if quiet {
        bar.set_draw_target(indicatif::ProgressDrawTarget::hidden());
    }
    let template = format!("[{{elapsed_precise}}] {{bar:30}} {{pos}}/{{len}} {unit}  ETA {{eta}}");
    bar.set_style(indicatif::ProgressStyle::with_template(&template)?);
    Ok(bar)
}

/// Runs `f` on a rayon pool of `threads` threads (burn's CPU backend uses
/// rayon's current pool).
pub(super) fn with_threads<T: Send>(
    threads: Option<usize>,
    f: impl FnOnce() -> T + Send,
) -> anyhow::Result<T> {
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

/// A progress bar of `len` items drawn with `template` (hidden when `quiet`).
pub(super) fn styled_bar(quiet: bool, len: u64, template: &str) -> anyhow::Result<indicatif::ProgressBar> {
    let bar = indicatif::ProgressBar::new(len);
    if quiet {
        bar.set_draw_target(indicatif::ProgressDrawTarget::hidden());
    }
    bar.set_style(indicatif::ProgressStyle::with_template(template)?.progress_chars("=> "));
    Ok(bar)
}

/// `negatives --size HxW`: the data set's `HxW` when not given, else the
/// data set's size divided by a whole factor.
pub(super) fn negatives_size(size: Option<&str>, [dh, dw]: [usize; 2]) -> anyhow::Result<[usize; 2]> {
    let Some(text) = size else { return Ok([dh, dw]) };
    let parsed = text.split_once('x').and_then(|(h, w)| Some([h.parse().ok()?, w.parse().ok()?]));
    let ok = parsed
        .filter(|[h, w]: &[usize; 2]| *h > 0 && *w > 0 && dh % h == 0 && dw % w == 0 && dh / h == dw / w);
    require_some(ok, format!("--size {text}: give HxW, the data set's {dh}x{dw} divided by a whole factor"))
}

/// Refuses more `--shifts-cm` than fit: a part of PART_SIZE samples is
/// made in memory: for each of its 2 x shifts negatives the rendered frame
/// (7 bytes a pixel at the data set's size `data_size`) and the state (4
/// channels, f32 then f16: 24 bytes a pixel at `size`); at most the 2 GB a
/// data-set shard may take.
pub(super) fn negatives_shifts_fit(
    shifts: usize,
    size: [usize; 2],
    [dh, dw]: [usize; 2],
) -> anyhow::Result<()> {
    use mandoline::learn::train::negatives::PART_SIZE;
    let per_shift = (PART_SIZE * 2) as f64 * (24.0 * (size[0] * size[1]) as f64 + 7.0 * (dh * dw) as f64);
    let most = ((2e9 / per_shift).floor() as usize).max(1);
    bounded(
        "--shifts-cm",
        shifts,
        1,
        most,
        &format!(
            "shifts, each made with both signs: a part of {PART_SIZE} samples at {}x{} must fit 2 GB",
            size[0], size[1]
        ),
    )?;
    Ok(())
}
