//! How a command ends when an error stops it. Each error type of the
//! crate says which [`ExitKind`] it is, variant by variant, through its
//! `exit_kind` method (an exhaustive match, so a new variant must be
//! placed); the binary asks the first of the crate's errors in a failure's
//! chain and exits with [`ExitKind::code`].

/// What kind of failure stopped a command, and so its exit code.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub enum ExitKind {
    /// Anything else: an I/O error while writing, a bug (exit 1).
    Failed,
    /// Bad input: a file, a flag, a folder, a config (exit 2).
    BadInput,
    /// A script step or a data set failed (exit 3).
    Script,
    /// The physics failed (exit 4).
    Physics,
    /// Stopped by SIGINT or SIGTERM (exit 130, 128 + SIGINT, as shells
    /// report it).
    Interrupted,
}

impl ExitKind {
    /// The process exit code.
    pub const fn code(self) -> u8 {
        match self {
            Self::Failed => 1,
            Self::BadInput => 2,
            Self::Script => 3,
            Self::Physics => 4,
            Self::Interrupted => 130,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::ExitKind;

    #[test]
    fn the_codes_are_the_documented_ones() {
        let all = [
            (ExitKind::Failed, 1),
            (ExitKind::BadInput, 2),
            (ExitKind::Script, 3),
            (ExitKind::Physics, 4),
            (ExitKind::Interrupted, 130),
        ];
        for (kind, code) in all {
            assert_eq!(kind.code(), code, "{kind:?}");
        }
    }
}
