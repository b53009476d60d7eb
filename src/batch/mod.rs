//! Batches of flights for `ustar replay`: every input file is read once and replayed by
//! every checkpoint; a file that cannot be used is recorded (warning, skipped) and the
//! batch goes on; `--cache DIR` keeps each file's results per checkpoint ([`cache`]);
//! `--shard I/N` replays every N-th file and writes a part with the sufficient statistics
//! (sums of squares, counts, per-flight sums: [`part`]) that `ustar report merge` turns
//! into the same report bytes as one run.
//!
//! The per-flight engine is [`crate::replay::replay_flight`]; this module only decides
//! which files to read, which (file, checkpoint) results to compute, and puts them back
//! in input order.

pub mod bits;
pub mod cache;
pub mod part;

use std::path::{Path, PathBuf};

use rayon::prelude::*;
use serde::{Deserialize, Serialize};

use crate::model::Model;
use crate::replay::{
    input::read_one, replay_flight, FlightResult, InputError, InputFlight, InputWarning, Inputs,
    ReplayOptions, ReplayResult,
};
use crate::report::{compare, ModelInfo, Report};

/// What a report needs of a checkpoint (a part keeps it, so merging loads no model).
#[derive(Debug, Clone, Serialize, Deserialize, PartialEq)]
pub struct Checkpoint {
    /// report.json `model` block.
    pub info: ModelInfo,
    /// The card's `training` object (the verdict reads the airframe from it).
    pub training: serde_json::Value,
}

impl Checkpoint {
    /// Of a loaded model.
    pub fn of(model: &Model) -> Checkpoint {
        Checkpoint {
            info: ModelInfo::of(model),
            training: model.card().training.clone(),
        }
    }
}

/// Everything one input file gave: its warnings, or why it was skipped, and its flights
/// per checkpoint.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct FileResult {
    /// Position in the expanded input list (all shards together).
    pub index: usize,
    /// The file (or ulog2csv folder).
    pub source: PathBuf,
    /// Read warnings of this file (including the "file skipped" one).
    pub warnings: Vec<InputWarning>,
    /// Why the file gave no flight, when it could not be used.
    pub error: Option<String>,
    /// Flights per checkpoint (`flights[m]` for checkpoint m; same flights for each).
    pub flights: Vec<Vec<FlightResult>>,
    /// Whether every checkpoint's result came from the cache (not serialised).
    #[serde(skip)]
    pub cached: bool,
}

/// Options of [`replay_files`].
#[derive(Debug, Clone, Default)]
pub struct BatchOptions {
    /// Replay options (rollout, traces).
    pub replay: ReplayOptions,
    /// Per checkpoint, the switch it stands for (the checkpoint is then the switch's
    /// nominal expert; `ReplayOptions::switch` is set for it); missing or None: none.
    pub switches: Vec<Option<std::sync::Arc<crate::model::switch::Switch>>>,
    /// Cache folder (`--cache DIR`), when given.
    pub cache: Option<PathBuf>,
    /// More than one input file in the whole batch: a failing file is skipped with a
    /// warning; with exactly one, its error is the run's error (as `read_inputs`).
    pub several: bool,
}

/// Why a batch stopped.
#[derive(Debug, thiserror::Error)]
pub enum BatchError {
    /// The only input could not be used, or nothing usable remained.
    #[error(transparent)]
    Input(#[from] InputError),
    /// The cache folder could not be written.
    #[error("--cache {path}: {message}")]
    Cache { path: PathBuf, message: String },
}

/// Minimum episode length for the checkpoints: H + 1 of the longest history.
pub fn min_samples(models: &[Model]) -> usize {
    models
        .iter()
        .map(|m| m.history().saturating_add(1))
        .max()
        .unwrap_or(1)
}

/// Replays the files `files` (index in the whole batch, path) with every checkpoint,
/// in parallel over files; `on_done` is called after each file. Results in the order of
/// `files`.
pub fn replay_files(
    models: &[Model],
    files: &[(usize, PathBuf)],
    opts: &BatchOptions,
    on_done: &(dyn Fn(&FileResult) + Sync),
) -> Result<Vec<FileResult>, BatchError> {
    let min = min_samples(models);
    let keys: Vec<cache::ModelKey> = models.iter().map(cache::ModelKey::of).collect();
    let res: Vec<Result<FileResult, BatchError>> = files
        .par_iter()
        .map(|(index, path)| {
            let r = one_file(models, &keys, *index, path, min, opts)?;
            on_done(&r);
            Ok(r)
        })
        .collect();
    res.into_iter().collect()
}

fn one_file(
    models: &[Model],
    keys: &[cache::ModelKey],
    index: usize,
    path: &Path,
    min: usize,
    opts: &BatchOptions,
) -> Result<FileResult, BatchError> {
    let store = match &opts.cache {
        Some(dir) => Some(cache::Store::open(dir, path, min, &opts.replay)?),
        None => None,
    };
    let mut hits: Vec<Option<cache::Entry>> = keys
        .iter()
        .map(|k| store.as_ref().and_then(|s| s.get(k)))
        .collect();
    let (warnings, error, read) = if let Some(e) = hits.iter().flatten().next() {
        // Every entry of one file holds the same read outcome.
        (e.warnings.clone(), e.error.clone(), None)
    } else {
        let mut one = Inputs::default();
        let res = read_one(path, min, &mut one);
        let mut warnings = one.warnings;
        let error = match res {
            Ok(()) => None,
            Err(e) => {
                let msg = e.to_string();
                if !opts.several {
                    return Err(e.into());
                }
                warnings.push(InputWarning {
                    source: path.to_path_buf(),
                    episode: None,
                    message: format!("file skipped: {msg}"),
                });
                Some(msg)
            }
        };
        (warnings, error, Some(one.flights))
    };
    if let (Some(msg), false) = (&error, opts.several) {
        return Err(InputError::Recorded {
            path: path.to_path_buf(),
            message: msg.clone(),
        }
        .into());
    }
    let cached = hits.iter().all(Option::is_some);
    // Read once when a checkpoint missed the cache.
    let read: Vec<InputFlight> = match read {
        Some(r) => r,
        None if cached => Vec::new(),
        None => {
            let mut one = Inputs::default();
            // The same file gave an outcome before (a hit for another checkpoint); read
            // it again for the missing ones and keep the recorded warnings.
            let _ = read_one(path, min, &mut one);
            one.flights
        }
    };
    let mut flights = Vec::with_capacity(models.len());
    for (m, model) in models.iter().enumerate() {
        let switched = opts
            .switches
            .get(m)
            .cloned()
            .flatten()
            .map(|sw| ReplayOptions {
                switch: Some(sw),
                ..opts.replay.clone()
            });
        let ro = switched.as_ref().unwrap_or(&opts.replay);
        let fl = match hits[m].take() {
            Some(e) => e.flights,
            None => {
                let fl: Vec<FlightResult> = read
                    .par_iter()
                    .map(|f| replay_flight(model, f, ro))
                    .collect();
                if let Some(s) = &store {
                    s.put(&keys[m], &warnings, &error, &fl)?;
                }
                fl
            }
        };
        flights.push(fl);
    }
    Ok(FileResult {
        index,
        source: path.to_path_buf(),
        warnings,
        error,
        flights,
        cached,
    })
}

/// Puts file results (any order, each index once) back into one [`ReplayResult`] per
/// checkpoint, in input order. Errors as `read_inputs` when no flight remained.
pub fn assemble(
    checkpoints: &[Checkpoint],
    files: &[FileResult],
    min_samples: usize,
) -> Result<Vec<ReplayResult>, InputError> {
    let mut order: Vec<&FileResult> = files.iter().collect();
    order.sort_by_key(|f| f.index);
    let warnings: Vec<InputWarning> = order
        .iter()
        .flat_map(|f| f.warnings.iter().cloned())
        .collect();
    let out: Vec<ReplayResult> = checkpoints
        .iter()
        .enumerate()
        .map(|(m, c)| ReplayResult {
            flights: order
                .iter()
                .flat_map(|f| f.flights.get(m).into_iter().flatten().cloned())
                .collect(),
            warnings: warnings.clone(),
            history: c.info.history,
            dt: c.info.dt,
            calibration_sha256: None,
        })
        .collect();
    if out.first().is_none_or(|r| r.flights.is_empty()) {
        return Err(InputError::no_flights(min_samples, &warnings));
    }
    Ok(out)
}

/// The report of a batch: the first checkpoint's report as with one `--model`, and the
/// comparison of all of them when there are several.
pub fn build_report(
    checkpoints: &[Checkpoint],
    inputs: &[PathBuf],
    results: &[ReplayResult],
    rollout: bool,
) -> Report {
    let mut r = Report::from_info(
        checkpoints[0].info.clone(),
        &checkpoints[0].training,
        inputs,
        &results[0],
        rollout,
    );
    if checkpoints.len() > 1 {
        let infos: Vec<ModelInfo> = checkpoints.iter().map(|c| c.info.clone()).collect();
        let refs: Vec<&ReplayResult> = results.iter().collect();
        r.comparison = Some(compare::compare(&infos, &refs));
    }
    r
}

/// The files of the batch that gave no flight (skipped whole, or nothing long enough).
pub fn files_without_flight(files: &[FileResult]) -> Vec<&FileResult> {
    files
        .iter()
        .filter(|f| f.flights.first().is_none_or(|v| v.is_empty()))
        .collect()
}

/// `--shard I/N`: parsed and checked (1 ≤ I ≤ N).
pub fn parse_shard(s: &str) -> Result<(usize, usize), String> {
    let bad = || format!("--shard {s:?}: expected I/N with 1 <= I <= N (e.g. 2/4)");
    let (i, n) = s.split_once('/').ok_or_else(bad)?;
    let i: usize = i.trim().parse().map_err(|_| bad())?;
    let n: usize = n.trim().parse().map_err(|_| bad())?;
    if i == 0 || n == 0 || i > n {
        return Err(bad());
    }
    Ok((i, n))
}

/// The files of shard `i` of `n` (1-based): every n-th file from the i-th.
pub fn shard_files(files: &[PathBuf], shard: Option<(usize, usize)>) -> Vec<(usize, PathBuf)> {
    files
        .iter()
        .cloned()
        .enumerate()
        .filter(|(k, _)| shard.is_none_or(|(i, n)| k % n == i - 1))
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn shards_partition_the_files() {
        let files: Vec<PathBuf> = (0..10).map(|k| PathBuf::from(format!("{k}.csv"))).collect();
        let mut seen = Vec::new();
        for i in 1..=4 {
            seen.extend(
                shard_files(&files, Some((i, 4)))
                    .into_iter()
                    .map(|(k, _)| k),
            );
        }
        seen.sort();
        assert_eq!(seen, (0..10).collect::<Vec<_>>());
        assert_eq!(shard_files(&files, None).len(), 10);
        assert_eq!(parse_shard("2/4"), Ok((2, 4)));
        for bad in ["0/4", "5/4", "x", "1/0", "1/"] {
            assert!(parse_shard(bad).is_err(), "{bad}");
        }
    }
}
