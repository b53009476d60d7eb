//! Turning command-line inputs (episode CSVs, folders of them, PX4 `.ulg` logs) into
//! flights, keeping every read warning (gaps, dropped rows, short segments) so the
//! reports can say what was left out.

use std::path::{Path, PathBuf};

use ustar_episode::{read_episodes, Episode, ReadOptions};

/// A flight to replay.
#[derive(Debug, Clone)]
pub struct InputFlight {
    /// The file it came from.
    pub source: PathBuf,
    /// The episode (one gap-free segment).
    pub episode: Episode,
}

/// A non-fatal finding about the inputs, for the reports.
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct InputWarning {
    /// File concerned.
    pub source: PathBuf,
    /// `episode_id` concerned, when known.
    pub episode: Option<i64>,
    /// What happened (gap split, rows dropped, segment skipped, ...).
    pub message: String,
}

/// All flights found, with the warnings.
#[derive(Debug, Clone, Default)]
pub struct Inputs {
    /// Usable flights, in input order (folders: sorted by file name).
    pub flights: Vec<InputFlight>,
    /// Warnings from reading.
    pub warnings: Vec<InputWarning>,
}

/// Why the inputs could not be read.
#[derive(Debug, thiserror::Error)]
pub enum InputError {
    /// The path does not exist or cannot be read.
    #[error("{path}: {message}")]
    Unreadable { path: PathBuf, message: String },
    /// A folder holds no `*.csv` or `*.ulg`.
    #[error("{path}: folder holds no episode CSV (*.csv) or PX4 log (*.ulg)")]
    EmptyFolder { path: PathBuf },
    /// An episode CSV is invalid (missing columns, unparsable numbers, ...).
    #[error(transparent)]
    Episode(#[from] ustar_episode::EpisodeError),
    /// The ULog importer failed (its message names the file).
    #[error("{message}")]
    Ulog { path: PathBuf, message: String },
    /// The file is neither `.csv` nor `.ulg`.
    #[error(
        "{path}: unknown input type (expected an episode .csv, a folder of them, or a PX4 .ulg)"
    )]
    UnknownType { path: PathBuf },
    /// Nothing usable remained.
    #[error(
        "no flight with at least {needed} consecutive valid samples (H + 1) in the inputs{detail}"
    )]
    NoFlights { needed: usize, detail: String },
    /// A failure recorded by an earlier run (a `--cache` entry), as it was then.
    #[error("{message}")]
    Recorded { path: PathBuf, message: String },
}

impl InputError {
    /// No usable flight: [`InputError::NoFlights`] with every skipped file's warning.
    pub fn no_flights(needed: usize, warnings: &[InputWarning]) -> InputError {
        let detail = if warnings.is_empty() {
            String::new()
        } else {
            format!(
                ": {}",
                warnings
                    .iter()
                    .map(|w| format!("{}: {}", w.source.display(), w.message))
                    .collect::<Vec<_>>()
                    .join("; ")
            )
        };
        InputError::NoFlights { needed, detail }
    }
}

fn kind(p: &Path) -> Option<&'static str> {
    match p
        .extension()
        .and_then(|e| e.to_str())
        .map(|e| e.to_ascii_lowercase())
    {
        Some(e) if e == "csv" => Some("csv"),
        Some(e) if e == "ulg" => Some("ulg"),
        _ => None,
    }
}

/// True for a folder of pyulog `ulog2csv` output (one ULog input, not episode CSVs): it
/// holds a `*_vehicle_local_position_0.csv` or `*_vehicle_attitude_0.csv`.
pub fn is_ulog2csv_folder(dir: &Path) -> bool {
    std::fs::read_dir(dir).is_ok_and(|rd| {
        rd.flatten().any(|e| {
            let n = e.file_name();
            let n = n.to_string_lossy();
            n.ends_with("_vehicle_local_position_0.csv") || n.ends_with("_vehicle_attitude_0.csv")
        })
    })
}

/// The inputs of one folder, walked recursively: every `*.csv` and `*.ulg`, and every
/// `ulog2csv` folder as one input; sorted by path. Unreadable sub-folders are skipped.
fn walk(dir: &Path, out: &mut Vec<PathBuf>) -> Result<(), std::io::Error> {
    let mut entries: Vec<PathBuf> = std::fs::read_dir(dir)?
        .flatten()
        .map(|e| e.path())
        .collect();
    entries.sort();
    for p in entries {
        if p.is_dir() {
            if is_ulog2csv_folder(&p) {
                out.push(p);
            } else {
                // A sub-folder that cannot be listed holds nothing we can use.
                let _ = walk(&p, out);
            }
        } else if p.is_file() && kind(&p).is_some() {
            out.push(p);
        }
    }
    Ok(())
}

/// Expands folders (recursively, sorted: [`walk`]; a `ulog2csv` folder named or found is
/// one input) and checks every path exists.
pub fn expand(paths: &[PathBuf]) -> Result<Vec<PathBuf>, InputError> {
    let mut out = Vec::new();
    for p in paths {
        let md = std::fs::metadata(p).map_err(|e| InputError::Unreadable {
            path: p.clone(),
            message: e.to_string(),
        })?;
        if md.is_dir() && is_ulog2csv_folder(p) {
            out.push(p.clone());
        } else if md.is_dir() {
            let mut files = Vec::new();
            walk(p, &mut files).map_err(|e| InputError::Unreadable {
                path: p.clone(),
                message: e.to_string(),
            })?;
            if files.is_empty() {
                return Err(InputError::EmptyFolder { path: p.clone() });
            }
            out.extend(files);
        } else if kind(p).is_some() {
            out.push(p.clone());
        } else {
            return Err(InputError::UnknownType { path: p.clone() });
        }
    }
    Ok(out)
}

/// Reads one expanded input (a `.csv`, a `.ulg` or a `ulog2csv` folder) into `one`.
pub fn read_one(f: &Path, min_samples: usize, one: &mut Inputs) -> Result<(), InputError> {
    if f.is_dir() {
        return read_ulog(f, min_samples, one);
    }
    match kind(f) {
        Some("csv") => read_csv(f, min_samples, one),
        Some("ulg") => read_ulog(f, min_samples, one),
        _ => Err(InputError::UnknownType {
            path: f.to_path_buf(),
        }),
    }
}

/// Reads every input. Segments shorter than `min_samples` (H + 1) are skipped with a
/// warning. A file that cannot be used (invalid CSV, missing columns, a log that is not a
/// fixed-wing flight) is an error naming it when it is the only input, and a skip with a
/// warning naming the reason when there are several (the others are still replayed).
pub fn read_inputs(paths: &[PathBuf], min_samples: usize) -> Result<Inputs, InputError> {
    let files = expand(paths)?;
    let mut inputs = Inputs::default();
    let several = files.len() > 1;
    for f in &files {
        let mut one = Inputs::default();
        let res = read_one(f, min_samples, &mut one);
        match res {
            Ok(()) => {
                inputs.flights.extend(one.flights);
                inputs.warnings.extend(one.warnings);
            }
            Err(e) if several => {
                inputs.warnings.extend(one.warnings);
                inputs.warnings.push(InputWarning {
                    source: f.clone(),
                    episode: None,
                    message: format!("file skipped: {e}"),
                });
            }
            Err(e) => return Err(e),
        }
    }
    if inputs.flights.is_empty() {
        return Err(InputError::no_flights(min_samples, &inputs.warnings));
    }
    Ok(inputs)
}

fn read_csv(f: &Path, min_samples: usize, inputs: &mut Inputs) -> Result<(), InputError> {
    let rep = match read_episodes(f, &ReadOptions { min_samples }) {
        Ok(r) => r,
        // A file whose every segment is too short is a skip, not a failure of the run.
        Err(ustar_episode::EpisodeError::Empty { path, reason }) => {
            inputs.warnings.push(InputWarning {
                source: path,
                episode: None,
                message: format!("no usable flight: {reason}"),
            });
            return Ok(());
        }
        Err(e) => return Err(e.into()),
    };
    for w in &rep.warnings {
        let episode = match w {
            ustar_episode::ReadWarning::TimeGap { episode, .. }
            | ustar_episode::ReadWarning::NonFinite { episode, .. }
            | ustar_episode::ReadWarning::ShortSegment { episode, .. } => Some(*episode),
        };
        inputs.warnings.push(InputWarning {
            source: f.to_path_buf(),
            episode,
            message: w.to_string(),
        });
    }
    for e in rep.episodes {
        inputs.flights.push(InputFlight {
            source: f.to_path_buf(),
            episode: e,
        });
    }
    Ok(())
}

/// An importer error of a truncated log, reworded to lead with the truncation (the likely
/// cause of what follows): `PATH: truncated log: at byte N of M: why; the import then
/// failed: REASON`. Other messages are returned unchanged.
pub fn truncation_first(path: &Path, message: &str) -> String {
    const MARK: &str = " (the file is truncated ";
    let Some(i) = message.find(MARK) else {
        return format!("ULog import failed: {message}");
    };
    let inner = message[i + MARK.len()..].trim_end_matches(')');
    let before = &message[..i];
    let p = format!("{}: ", path.display());
    let reason = before.strip_prefix(&p).unwrap_or(before);
    format!(
        "{}: truncated log: {inner}; the import then failed: {reason}",
        path.display()
    )
}

fn read_ulog(path: &Path, min_samples: usize, inputs: &mut Inputs) -> Result<(), InputError> {
    let imported =
        ulog_import::import_path(path, &ulog_import::ImportOptions::default()).map_err(|e| {
            InputError::Ulog {
                path: path.to_path_buf(),
                message: truncation_first(path, &e.to_string()),
            }
        })?;
    for w in imported.summary.warnings.iter() {
        inputs.warnings.push(InputWarning {
            source: path.to_path_buf(),
            episode: None,
            message: w.to_string(),
        });
    }
    for e in imported.episodes {
        if e.len() < min_samples {
            inputs.warnings.push(InputWarning {
                source: path.to_path_buf(),
                episode: None,
                message: format!(
                    "segment {} has only {} samples (< {min_samples}); skipped",
                    e.name,
                    e.len()
                ),
            });
        } else {
            inputs.flights.push(InputFlight {
                source: path.to_path_buf(),
                episode: e,
            });
        }
    }
    Ok(())
}
