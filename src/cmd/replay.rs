//! `ustar replay`: not yet implemented.

use std::process::ExitCode;

/// Flags of `ustar replay`.
#[derive(clap::Args, Debug)]
pub struct Args {}

/// Runs `ustar replay`.
pub fn run(_args: Args) -> anyhow::Result<ExitCode> {
    anyhow::bail!("`ustar replay` is not implemented yet")
}
