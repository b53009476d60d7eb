//! One module per subcommand: flag parsing and validation, then a call into the library.

pub mod calibrate;
pub mod identify;
pub mod import;
pub mod replay;
pub mod report;
pub mod shadow;

use std::path::{Path, PathBuf};

/// Reads an `--airframe` argument: a path, or the bare name of a file in `./airframes/` or
/// the source checkout's `airframes/`. Notices (an old layout read) go to stderr once.
pub fn read_airframe(arg: &Path) -> anyhow::Result<ustar_airframe::AirframeFile> {
    let dirs = [PathBuf::from("airframes"), ustar_airframe::bundled_dir()];
    let f = ustar_airframe::AirframeFile::read(&ustar_airframe::resolve(arg, &dirs))?;
    for n in &f.notices {
        eprintln!("ustar: notice: {n}");
    }
    Ok(f)
}
