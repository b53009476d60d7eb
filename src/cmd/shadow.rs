//! `ustar shadow`: not yet implemented.

use std::process::ExitCode;

/// Flags of `ustar shadow`.
#[derive(clap::Args, Debug)]
pub struct Args {}

/// Runs `ustar shadow`.
pub fn run(_args: Args) -> anyhow::Result<ExitCode> {
    anyhow::bail!("`ustar shadow` is not implemented yet")
}
