//! The process around a command: its runtime folder, its signal handlers,
//! its allocator's and rasteriser's settings, its logger.

use super::EXIT_INTERRUPTED;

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
pub(super) fn stop_on_signals() {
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

/// With a worker per core, each worker's renders are best rasterised on
/// the worker's own frame: lavapipe's rasteriser threads (one per core by
/// default) would fight the other workers for the cores. Sets
/// `LP_NUM_THREADS=0` for such a run unless the user set it (measured at
/// 128x256 with 2 jobs on 2 cores: 75 to 92 samples/s, bytes unchanged).
pub(super) fn lavapipe_threads_for(jobs: Option<usize>) {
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
pub(super) fn no_transparent_huge_pages() {
    // SAFETY: prctl(PR_SET_THP_DISABLE) takes integer arguments only and
    // changes nothing but this process's page-fault policy.
    let rc = unsafe { libc::prctl(libc::PR_SET_THP_DISABLE, 1, 0, 0, 0) };
    if rc != 0 {
        tracing::debug!("prctl(PR_SET_THP_DISABLE) failed: {}", std::io::Error::last_os_error());
    }
}

/// Mesa's drivers complain ("XDG_RUNTIME_DIR is invalid") unless the
/// variable names a mode-700 folder; give them a private one when it is unset.
pub(super) fn private_runtime_dir() {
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

pub(super) fn init_logging(quiet: bool) {
    init_logging_with(if quiet { "warn" } else { "warn,mandoline=info" });
}

pub(super) fn init_logging_with(default: &str) {
    init_logging_profiled(default, None);
}

/// Logs to stderr at `RUST_LOG` (or `default`), and sums the engine's
/// phase spans into `profile` when one is given.
pub(super) fn init_logging_profiled(default: &str, profile: Option<mandoline::core::profile::PhaseProfile>) {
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
