//! `ustar import`: not yet implemented.

use std::process::ExitCode;

/// Flags of `ustar import`.
#[derive(clap::Args, Debug)]
pub struct Args {}

/// Runs `ustar import`.
pub fn run(_args: Args) -> anyhow::Result<ExitCode> {
    anyhow::bail!("`ustar import` is not implemented yet")
}
