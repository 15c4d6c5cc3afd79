//! Writing files so that a reader never sees half of one: every file the
//! engine writes (exports, captures, shards, checkpoints, figures) goes
//! through [`write_atomic`], and [`FileError`] names the path.

use crate::core::exit::ExitKind;
use std::io::Write;
use std::path::{Path, PathBuf};

/// A file or folder that could not be written.
#[derive(Debug, thiserror::Error)]
#[error("cannot write {path}: {source}")]
pub struct FileError {
    /// The file or folder.
    pub path: PathBuf,
    /// Why.
    #[source]
    pub source: std::io::Error,
}

impl FileError {
    /// The exit code of a command that this error stops ([`ExitKind`]).
    pub fn exit_kind(&self) -> ExitKind {
        ExitKind::Failed
    }
}

/// Writes `bytes` to `path` atomically: a temporary file in the same folder,
/// synced, then renamed over the target.
pub fn write_atomic(path: &Path, bytes: &[u8]) -> Result<(), FileError> {
    let io = |source| FileError { path: path.to_path_buf(), source };
    if let Some(dir) = path.parent().filter(|d| !d.as_os_str().is_empty()) {
        std::fs::create_dir_all(dir).map_err(|source| FileError { path: dir.to_path_buf(), source })?;
    }
    let tmp = temporary_path(path);
    let result = (|| {
        let mut f = std::fs::File::create(&tmp)?;
        f.write_all(bytes)?;
        f.sync_all()?;
        std::fs::rename(&tmp, path)
    })();
    if result.is_err() {
        let _ = std::fs::remove_file(&tmp);
    }
    result.map_err(io)
}

/// The temporary name [`write_atomic`] writes `path` under before the
/// rename: its extension replaced by `<pid>.tmp`.
pub fn temporary_path(path: &Path) -> std::path::PathBuf {
    path.with_extension(format!("{}.tmp", std::process::id()))
}

/// If `name` has the shape of a [`temporary_path`] file name,
/// `<stem>.<pid>.tmp`, its stem.
pub fn is_temporary_name(name: &str) -> Option<&str> {
    let rest = name.strip_suffix(".tmp")?;
    let (stem, pid) = rest.rsplit_once('.')?;
    (!stem.is_empty() && !pid.is_empty() && pid.bytes().all(|b| b.is_ascii_digit())).then_some(stem)
}

/// Set when the process was asked to stop (SIGINT or SIGTERM: the command
/// line's signal handler sets it). Long loops (planning, evaluation,
/// negatives) check [`interrupted`] between units of work and stop with an
/// error, so that no file is left half-written: every output is written by
/// [`write_atomic`] at the end of a unit, or not at all.
pub static INTERRUPT: std::sync::atomic::AtomicBool = std::sync::atomic::AtomicBool::new(false);

/// Whether the process was asked to stop ([`INTERRUPT`]).
pub fn interrupted() -> bool {
    INTERRUPT.load(std::sync::atomic::Ordering::Relaxed)
}
