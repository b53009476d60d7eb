//! `--cache DIR`: each input file's results per checkpoint, one JSON file per entry named
//! by the SHA-256 of its key. The key is the checkpoint (model.json and model.safetensors
//! SHA-256), the input (its path as given and the SHA-256 of its bytes; a ulog2csv folder:
//! of every file name and its bytes), and every option that changes a result (rollout on
//! or off, the minimum segment length H + 1, the ustar version). Anything else changed
//! gives another key, so a stale entry is never read; an entry that cannot be read is
//! recomputed. Entries are written atomically, so an interrupted batch leaves whole
//! entries only and the next run computes just what is missing.

use std::path::{Path, PathBuf};

use serde::{Deserialize, Serialize};
use sha2::{Digest, Sha256};

use super::BatchError;
use crate::model::Model;
use crate::replay::{FlightResult, InputWarning, ReplayOptions};

/// Version of the entry layout (part of every key).
const ENTRY_VERSION: u32 = 1;

/// What identifies a checkpoint in a key.
#[derive(Debug, Clone)]
pub struct ModelKey {
    /// SHA-256 of model.json.
    pub card_sha256: String,
    /// SHA-256 of model.safetensors (empty when unreadable).
    pub weights_sha256: String,
    /// The model's [`Precision`](crate::model::Precision) (keyed only when not float64,
    /// so float64 entries keep their keys).
    pub precision: crate::model::Precision,
}

impl ModelKey {
    /// Of a loaded model.
    pub fn of(model: &Model) -> ModelKey {
        ModelKey {
            card_sha256: model.card_sha256().to_string(),
            weights_sha256: std::fs::read(model.dir().join("model.safetensors"))
                .map(|b| hex(&Sha256::digest(&b)))
                .unwrap_or_default(),
            precision: model.precision(),
        }
    }
}

/// One cache entry: the read outcome of the file and one checkpoint's flights.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct Entry {
    /// The key text (checked on read).
    pub key: String,
    /// Read warnings of the file.
    pub warnings: Vec<InputWarning>,
    /// Why the file was skipped.
    pub error: Option<String>,
    /// The checkpoint's flights of this file.
    pub flights: Vec<FlightResult>,
}

/// The cache as seen for one input file.
pub struct Store {
    dir: PathBuf,
    input: PathBuf,
    input_sha256: String,
    options: String,
}

fn hex(b: &[u8]) -> String {
    b.iter().map(|x| format!("{x:02x}")).collect()
}

fn cache_err(dir: &Path, e: impl std::fmt::Display) -> BatchError {
    BatchError::Cache {
        path: dir.to_path_buf(),
        message: e.to_string(),
    }
}

/// SHA-256 of an input: a file's bytes, or a folder's sorted (name, bytes) pairs.
pub fn input_sha256(path: &Path) -> std::io::Result<String> {
    let mut h = Sha256::new();
    if path.is_dir() {
        let mut files: Vec<PathBuf> = std::fs::read_dir(path)?
            .flatten()
            .map(|e| e.path())
            .filter(|p| p.is_file())
            .collect();
        files.sort();
        for f in files {
            h.update(f.file_name().unwrap_or_default().as_encoded_bytes());
            h.update([0]);
            let b = std::fs::read(&f)?;
            h.update((b.len() as u64).to_le_bytes());
            h.update(&b);
        }
    } else {
        h.update(std::fs::read(path)?);
    }
    Ok(hex(&h.finalize()))
}

impl Store {
    /// Opens `dir` (created if missing) for `input`, hashing the input.
    pub fn open(
        dir: &Path,
        input: &Path,
        min_samples: usize,
        opts: &ReplayOptions,
    ) -> Result<Store, BatchError> {
        std::fs::create_dir_all(dir).map_err(|e| cache_err(dir, e))?;
        // An input that cannot be hashed cannot be read either: an empty hash never
        // matches a stored entry's, and the read reports the error.
        let input_sha256 = input_sha256(input).unwrap_or_default();
        Ok(Store {
            dir: dir.to_path_buf(),
            input: input.to_path_buf(),
            input_sha256,
            options: format!(
                "rollout={} min_samples={min_samples} ustar={}",
                opts.rollout,
                env!("CARGO_PKG_VERSION")
            ),
        })
    }

    fn key(&self, m: &ModelKey) -> String {
        format!(
            "ustar-replay-cache v{ENTRY_VERSION}\ncard {}\nweights {}{}\ninput {}\ninput_sha256 {}\n{}\n",
            m.card_sha256,
            m.weights_sha256,
            match m.precision {
                crate::model::Precision::F64 => String::new(),
                p => format!("\nprecision {}", p.as_str()),
            },
            self.input.display(),
            self.input_sha256,
            self.options
        )
    }

    fn path(&self, key: &str) -> PathBuf {
        self.dir
            .join(format!("{}.json", hex(&Sha256::digest(key.as_bytes()))))
    }

    /// The entry of checkpoint `m` for this input, when stored and readable.
    pub fn get(&self, m: &ModelKey) -> Option<Entry> {
        if self.input_sha256.is_empty() {
            return None;
        }
        let key = self.key(m);
        let bytes = std::fs::read(self.path(&key)).ok()?;
        let e: Entry = serde_json::from_slice(&bytes).ok()?;
        (e.key == key).then_some(e)
    }

    /// Stores checkpoint `m`'s results for this input (atomically).
    pub fn put(
        &self,
        m: &ModelKey,
        warnings: &[InputWarning],
        error: &Option<String>,
        flights: &[FlightResult],
    ) -> Result<(), BatchError> {
        if self.input_sha256.is_empty() {
            return Ok(());
        }
        let key = self.key(m);
        let e = Entry {
            key: key.clone(),
            warnings: warnings.to_vec(),
            error: error.clone(),
            flights: flights.to_vec(),
        };
        let bytes = serde_json::to_vec(&e).map_err(|e| cache_err(&self.dir, e))?;
        ustar_episode::atomic::write_atomic(&self.path(&key), &bytes)
            .map_err(|e| cache_err(&self.dir, e))
    }
}
