//! The `mandoline` command: parses arguments, installs the logger, calls the
//! library, prints, and maps failures to exit codes.

mod cli;

// glibc's malloc maps and unmaps every block over 32 MB afresh, and the
// EMD-net's activations are that large: page faults took a fifth of a
// training step. mimalloc keeps and reuses them (train step 64x128: 2.2 s
// to 1.2 s on 2 cores).
#[global_allocator]
static ALLOC: mimalloc::MiMalloc = mimalloc::MiMalloc;

fn main() -> std::process::ExitCode {
    cli::main()
}
