//! Shard parts (`ustar replay --shard I/N` writes `<out>/part-I-of-N.json`) and their
//! merge (`ustar report merge`). A part holds what the report needs and nothing it could
//! recompute wrongly: the checkpoints' report blocks, the inputs as given, and per file
//! of the shard its warnings and every flight's sums (squared errors, counts, rollout
//! curves; floats as bit patterns, [`super::bits`]). The merge checks that the parts come
//! from one batch and cover every file exactly once, so no flight is counted twice.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use serde::{Deserialize, Serialize};

use super::{Checkpoint, FileResult};

/// `format` of a part.
pub const PART_FORMAT: &str = "ustar-replay-part";
/// Layout version of a part.
pub const PART_VERSION: u32 = 1;

/// What every part of one batch has in common.
#[derive(Debug, Clone, Serialize, Deserialize, PartialEq)]
pub struct Batch {
    /// The inputs as given on the command line.
    pub inputs: Vec<PathBuf>,
    /// Whether the inputs were named (not the default folder): skipped ones set exit 4.
    pub inputs_named: bool,
    /// Files after expanding the inputs.
    pub files_total: usize,
    /// Whether the rollout ran.
    pub rollout: bool,
    /// Minimum segment length (H + 1).
    pub min_samples: usize,
    /// The checkpoints, command-line order.
    pub checkpoints: Vec<Checkpoint>,
    /// Shard count N.
    pub shards: usize,
    /// `ustar` version.
    pub tool_version: String,
    /// SHA-256 of the `--calibration` file (never in parts: shards refuse it).
    #[serde(skip)]
    pub calibration_sha256: Option<String>,
}

/// One part file.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct Part {
    /// [`PART_FORMAT`].
    pub format: String,
    /// [`PART_VERSION`].
    pub version: u32,
    /// This shard, 1-based.
    pub shard: usize,
    /// The batch.
    pub batch: Batch,
    /// Results of this shard's files.
    pub files: Vec<FileResult>,
}

/// Why parts cannot be merged.
#[derive(Debug, thiserror::Error)]
pub enum MergeError {
    /// A part could not be read or parsed.
    #[error("{path}: {message}")]
    Unreadable { path: PathBuf, message: String },
    /// No part given or found.
    #[error("no part-*.json among the PARTS given")]
    NoParts,
    /// Parts of different batches.
    #[error("{path}: part of a different batch than {first} (inputs, checkpoints, options or shard count differ)")]
    Mismatch { path: PathBuf, first: PathBuf },
    /// One file (or shard) present twice.
    #[error("{path}: file {file} (input #{index}) is already in {other}; a flight would be counted twice")]
    Duplicate {
        path: PathBuf,
        other: PathBuf,
        file: String,
        index: usize,
    },
    /// Files missing: some shard not given.
    #[error("{missing} of {total} input files are in no part (missing shard(s) {shards}); every shard of 1..{n} is needed")]
    Missing {
        missing: usize,
        total: usize,
        shards: String,
        n: usize,
    },
}

/// The file name of shard `i` of `n`.
pub fn part_name(i: usize, n: usize) -> String {
    format!("part-{i}-of-{n}.json")
}

/// Part files among `paths`: files as given, folders' `part-*.json`, sorted.
pub fn find_parts(paths: &[PathBuf]) -> Result<Vec<PathBuf>, MergeError> {
    let mut out = Vec::new();
    for p in paths {
        if p.is_dir() {
            let rd = std::fs::read_dir(p).map_err(|e| MergeError::Unreadable {
                path: p.clone(),
                message: e.to_string(),
            })?;
            let mut v: Vec<PathBuf> = rd
                .flatten()
                .map(|e| e.path())
                .filter(|f| {
                    f.file_name().and_then(|n| n.to_str()).is_some_and(|n| {
                        n.starts_with("part-") && n.ends_with(".json") && f.is_file()
                    })
                })
                .collect();
            v.sort();
            out.extend(v);
        } else {
            out.push(p.clone());
        }
    }
    if out.is_empty() {
        return Err(MergeError::NoParts);
    }
    Ok(out)
}

/// Reads one part.
pub fn read_part(path: &Path) -> Result<Part, MergeError> {
    let bad = |message: String| MergeError::Unreadable {
        path: path.to_path_buf(),
        message,
    };
    let bytes = std::fs::read(path).map_err(|e| bad(e.to_string()))?;
    let p: Part =
        serde_json::from_slice(&bytes).map_err(|e| bad(format!("not a shard part: {e}")))?;
    if p.format != PART_FORMAT || p.version != PART_VERSION {
        return Err(bad(format!(
            "format {:?} version {} (expected {PART_FORMAT:?} version {PART_VERSION})",
            p.format, p.version
        )));
    }
    Ok(p)
}

/// Merges parts into the batch and every file result, each file exactly once.
pub fn merge(paths: &[PathBuf]) -> Result<(Batch, Vec<FileResult>), MergeError> {
    let mut batch: Option<(Batch, PathBuf)> = None;
    let mut by_index: BTreeMap<usize, (FileResult, PathBuf)> = BTreeMap::new();
    let mut shards_seen = std::collections::BTreeSet::new();
    for path in paths {
        let part = read_part(path)?;
        match &batch {
            None => batch = Some((part.batch.clone(), path.clone())),
            Some((b, first)) if *b != part.batch => {
                return Err(MergeError::Mismatch {
                    path: path.clone(),
                    first: first.clone(),
                })
            }
            Some(_) => {}
        }
        shards_seen.insert(part.shard);
        for f in part.files {
            if let Some((_, other)) = by_index.get(&f.index) {
                return Err(MergeError::Duplicate {
                    path: path.clone(),
                    other: other.clone(),
                    file: f.source.display().to_string(),
                    index: f.index,
                });
            }
            by_index.insert(f.index, (f, path.clone()));
        }
    }
    let (batch, _) = batch.ok_or(MergeError::NoParts)?;
    if by_index.len() != batch.files_total {
        let missing: Vec<String> = (1..=batch.shards)
            .filter(|s| !shards_seen.contains(s))
            .map(|s| s.to_string())
            .collect();
        return Err(MergeError::Missing {
            missing: batch.files_total - by_index.len().min(batch.files_total),
            total: batch.files_total,
            shards: missing.join(", "),
            n: batch.shards,
        });
    }
    Ok((batch, by_index.into_values().map(|(f, _)| f).collect()))
}
