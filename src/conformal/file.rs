//! The calibration file of `ustar calibrate` (JSON, `format: "ustar-calibration"`,
//! `version: 2`, version 1 still read; docs/calibration-format.md): per level and state
//! the split-conformal factor of the one-step conformity score (with its local scale), for one checkpoint (its card's SHA-256), with
//! the flights it came from. Written atomically; never part of the checkpoint folder's
//! contents unless the user puts it there.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use rayon::prelude::*;
use serde::{Deserialize, Serialize};
use sha2::{Digest, Sha256};

use super::local::{localise, LocalScaleParams};
use super::{split_quantile, window_residuals, REPORT_LEVELS};
use crate::model::Model;
use crate::replay::Inputs;

/// `format` of a calibration file.
pub const FORMAT: &str = "ustar-calibration";
/// `version` this build writes (2 added `local_scale`).
pub const VERSION: u32 = 2;
/// Versions this build reads (1: no local scale).
pub const READABLE_VERSIONS: [u32; 2] = [1, 2];

/// Which conformity score the factors are for.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum ScoreKind {
    /// `|e| / σ` (checkpoints with a log-variance head).
    Normalised,
    /// `|e|` (checkpoints without one; the interval is `μ ± q`).
    Absolute,
}

/// One level's factors.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct LevelFactors {
    /// Nominal coverage, in (0, 1).
    pub level: f64,
    /// The conformal quantile of the score per state, in state order (`states`).
    pub factors: Vec<f64>,
}

/// A calibration flight.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct CalibrationFlight {
    /// Flight name (`<file stem>#<id>[.<segment>]`).
    pub name: String,
    /// Input file.
    pub source: String,
    /// SHA-256 (hex) of the input file.
    pub sha256: String,
    /// One-step windows of the flight.
    pub windows: u64,
}

/// A calibration file.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Calibration {
    /// Always [`FORMAT`].
    pub format: String,
    /// Always [`VERSION`].
    pub version: u32,
    /// `name` of the card it was made for.
    pub model_name: String,
    /// SHA-256 (hex) of the model.json it was made for.
    pub card_sha256: String,
    /// The conformity score.
    pub score: ScoreKind,
    /// The local scale of the score ([`super::local`]); absent: none (version 1, or
    /// `ustar calibrate --local-half-life 0`).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub local_scale: Option<LocalScaleParams>,
    /// State names, the order of every `factors` list.
    pub states: Vec<String>,
    /// Levels calibrated, ascending.
    pub levels: Vec<LevelFactors>,
    /// One-step windows used (per state).
    pub windows: u64,
    /// The calibration flights.
    pub flights: Vec<CalibrationFlight>,
    /// The trajectory band (absent when the rollouts were not calibrated).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub trajectory: Option<super::trajectory::TrajectoryCalibration>,
}

/// Why a calibration could not be made, read or used.
#[derive(Debug, thiserror::Error)]
pub enum CalibrationError {
    /// The file could not be read.
    #[error("{path}: {source}")]
    Io {
        /// The file.
        path: PathBuf,
        /// What failed.
        source: std::io::Error,
    },
    /// Not JSON of the expected shape.
    #[error("{path}: not a ustar calibration file: {message}")]
    Parse {
        /// The file.
        path: PathBuf,
        /// The JSON error.
        message: String,
    },
    /// A field holds an impossible value.
    #[error("{path}: {message}")]
    Invalid {
        /// The file.
        path: PathBuf,
        /// What is wrong.
        message: String,
    },
    /// Made for another checkpoint.
    #[error("{path}: made for model.json sha256 {file_sha} ({file_name}), but the checkpoint's model.json has sha256 {model_sha}; calibrate this checkpoint with `ustar calibrate`")]
    OtherCard {
        /// The file.
        path: PathBuf,
        /// Its card hash.
        file_sha: String,
        /// Its model name.
        file_name: String,
        /// The loaded checkpoint's card hash.
        model_sha: String,
    },
    /// The local-scale settings are unusable.
    #[error("--local-half-life: {0}")]
    LocalScale(String),
    /// A requested level is not in (0, 1).
    #[error("--levels: {0} is not in (0, 1)")]
    Level(f64),
    /// Too few windows for a level.
    #[error("{windows} calibration windows are too few for level {level}: the conformal rank ceil((n + 1) level) exceeds n; add flights or lower the level")]
    TooFew {
        /// Windows.
        windows: u64,
        /// Level.
        level: f64,
    },
    /// A score was not finite (a non-finite prediction or σ).
    #[error("{flight}: the model's one-step prediction or σ is not finite at window {window}; cannot calibrate on it")]
    NonFinite {
        /// Flight.
        flight: String,
        /// Window index.
        window: usize,
    },
    /// Writing the file failed.
    #[error(transparent)]
    Write(#[from] ustar_episode::atomic::AtomicWriteError),
    /// An input file could not be hashed.
    #[error("{path}: {source}")]
    Hash {
        /// The file.
        path: PathBuf,
        /// What failed.
        source: std::io::Error,
    },
}

/// SHA-256 (hex) of a file's bytes.
pub fn sha256_file(path: &Path) -> std::io::Result<String> {
    let bytes = std::fs::read(path)?;
    Ok(hex(&Sha256::digest(&bytes)))
}

/// SHA-256 (hex) of bytes.
pub fn sha256_bytes(bytes: &[u8]) -> String {
    hex(&Sha256::digest(bytes))
}

fn hex(d: &[u8]) -> String {
    d.iter().map(|b| format!("{b:02x}")).collect()
}

impl Calibration {
    /// The factors of `level`, when calibrated.
    pub fn factors(&self, level: f64) -> Option<[f64; 12]> {
        self.levels
            .iter()
            .find(|l| (l.level - level).abs() < 1e-12)
            .map(|l| std::array::from_fn(|j| l.factors[j]))
    }
    /// The factors at [`REPORT_LEVELS`] (a file without both is refused by
    /// [`Calibration::read`]; a calibration built in memory without one gets infinite
    /// factors there).
    pub fn report_factors(&self) -> [[f64; 12]; 2] {
        REPORT_LEVELS.map(|l| self.factors(l).unwrap_or([f64::INFINITY; 12]))
    }
    /// Reads and checks a calibration file for the checkpoint whose card hash is
    /// `card_sha256`.
    pub fn read(path: &Path, card_sha256: &str) -> Result<Calibration, CalibrationError> {
        Ok(LoadedCalibration::read(path, card_sha256)?.calibration)
    }
    /// Parses and checks calibration bytes (`path` names them in errors).
    fn parse(
        bytes: &[u8],
        path: &Path,
        card_sha256: &str,
    ) -> Result<Calibration, CalibrationError> {
        let c: Calibration =
            serde_json::from_slice(bytes).map_err(|e| CalibrationError::Parse {
                path: path.into(),
                message: e.to_string(),
            })?;
        let bad = |message: String| CalibrationError::Invalid {
            path: path.into(),
            message,
        };
        if c.format != FORMAT {
            return Err(bad(format!(
                "format is {:?}, expected {FORMAT:?}",
                c.format
            )));
        }
        if !READABLE_VERSIONS.contains(&c.version) {
            return Err(bad(format!(
                "version {} is not supported (this ustar reads versions {READABLE_VERSIONS:?})",
                c.version
            )));
        }
        if c.version == 1 && c.local_scale.is_some() {
            return Err(bad("version 1 has no local_scale".into()));
        }
        if let Some(l) = &c.local_scale {
            l.check().map_err(bad)?;
        }
        if c.card_sha256 != card_sha256 {
            return Err(CalibrationError::OtherCard {
                path: path.into(),
                file_sha: c.card_sha256.clone(),
                file_name: c.model_name.clone(),
                model_sha: card_sha256.to_string(),
            });
        }
        if c.states != ustar_episode::STATE_NAMES {
            return Err(bad(format!(
                "states {:?} are not the 12 states in order {:?}",
                c.states,
                ustar_episode::STATE_NAMES
            )));
        }
        for l in &c.levels {
            if !(l.level > 0.0 && l.level < 1.0) {
                return Err(bad(format!("level {} is not in (0, 1)", l.level)));
            }
            if l.factors.len() != 12 || l.factors.iter().any(|f| !(f.is_finite() && *f > 0.0)) {
                return Err(bad(format!(
                    "level {}: factors must be 12 finite positive numbers, got {:?}",
                    l.level, l.factors
                )));
            }
        }
        for l in REPORT_LEVELS {
            if c.factors(l).is_none() {
                return Err(bad(format!(
                    "has no level {l}; the reports need 0.9 and 0.95 (calibrate with --levels 0.9,0.95)"
                )));
            }
        }
        if let Some(t) = &c.trajectory {
            t.check().map_err(bad)?;
        }
        Ok(c)
    }
    /// Writes the file atomically (pretty JSON).
    pub fn write(&self, path: &Path) -> Result<(), CalibrationError> {
        let mut s = serde_json::to_string_pretty(self).map_err(|e| CalibrationError::Parse {
            path: path.into(),
            message: e.to_string(),
        })?;
        s.push('\n');
        ustar_episode::atomic::write_atomic(path, s.as_bytes())?;
        Ok(())
    }
}

/// A calibration read from a file, with the file's SHA-256 (report.json
/// `model.calibration_sha256`).
#[derive(Debug, Clone, PartialEq)]
pub struct LoadedCalibration {
    /// The calibration.
    pub calibration: Calibration,
    /// SHA-256 (hex) of the file's bytes.
    pub sha256: String,
    /// The file as given.
    pub path: PathBuf,
}

impl LoadedCalibration {
    /// Reads and checks `path` for the checkpoint whose card hash is `card_sha256`.
    pub fn read(path: &Path, card_sha256: &str) -> Result<LoadedCalibration, CalibrationError> {
        let bytes = std::fs::read(path).map_err(|source| CalibrationError::Io {
            path: path.into(),
            source,
        })?;
        Ok(LoadedCalibration {
            calibration: Calibration::parse(&bytes, path, card_sha256)?,
            sha256: sha256_bytes(&bytes),
            path: path.into(),
        })
    }
}

/// Calibrates `model` on the one-step windows of `inputs` at each of `levels`
/// (split conformal, finite-sample corrected, per state), with the score's local scale
/// `local` (None: the plain score).
pub fn calibrate(
    model: &Model,
    inputs: &Inputs,
    levels: &[f64],
    local: Option<LocalScaleParams>,
) -> Result<Calibration, CalibrationError> {
    if let Some(l) = &local {
        l.check().map_err(CalibrationError::LocalScale)?;
    }
    let mut levels: Vec<f64> = levels.to_vec();
    for &l in &levels {
        if !(l > 0.0 && l < 1.0) {
            return Err(CalibrationError::Level(l));
        }
    }
    levels.sort_by(f64::total_cmp);
    levels.dedup();
    let h = model.history();
    let per_flight: Vec<Vec<([f64; 12], [f64; 12])>> = inputs
        .flights
        .par_iter()
        .map(|f| {
            let ep = &f.episode;
            let os = model.one_step_flight(&ep.state, &ep.controls, &ep.wind);
            let res = window_residuals(&ep.state, h, &os);
            match &local {
                Some(l) => localise(&res, l),
                None => res,
            }
        })
        .collect();
    let mut scores: Vec<Vec<f64>> = vec![Vec::new(); 12];
    for (f, res) in inputs.flights.iter().zip(&per_flight) {
        for (i, (e, s)) in res.iter().enumerate() {
            for j in 0..12 {
                let v = e[j].abs() / s[j];
                if !v.is_finite() {
                    return Err(CalibrationError::NonFinite {
                        flight: f.episode.name.clone(),
                        window: i,
                    });
                }
                scores[j].push(v);
            }
        }
    }
    let n = scores[0].len() as u64;
    let mut out = Vec::new();
    for &l in &levels {
        let mut factors = Vec::with_capacity(12);
        for sj in scores.iter_mut() {
            // A zero quantile (a state predicted exactly) would give an empty interval
            // that still covers exact predictions; keep it positive for the log tracker.
            let q = split_quantile(sj, l).ok_or(CalibrationError::TooFew {
                windows: n,
                level: l,
            })?;
            factors.push(q.max(f64::MIN_POSITIVE));
        }
        out.push(LevelFactors { level: l, factors });
    }
    let mut hashes: BTreeMap<PathBuf, String> = BTreeMap::new();
    let mut flights = Vec::new();
    for (f, res) in inputs.flights.iter().zip(&per_flight) {
        let sha = match hashes.get(&f.source) {
            Some(s) => s.clone(),
            None => {
                let s = sha256_file(&f.source).map_err(|source| CalibrationError::Hash {
                    path: f.source.clone(),
                    source,
                })?;
                hashes.insert(f.source.clone(), s.clone());
                s
            }
        };
        flights.push(CalibrationFlight {
            name: f.episode.name.clone(),
            source: f.source.display().to_string(),
            sha256: sha,
            windows: res.len() as u64,
        });
    }
    Ok(Calibration {
        format: FORMAT.into(),
        version: VERSION,
        model_name: model.card().name.clone(),
        card_sha256: model.card_sha256().to_string(),
        score: if model.has_logvar() {
            ScoreKind::Normalised
        } else {
            ScoreKind::Absolute
        },
        local_scale: local,
        states: ustar_episode::STATE_NAMES
            .iter()
            .map(|s| s.to_string())
            .collect(),
        levels: out,
        windows: n,
        flights,
        trajectory: None,
    })
}
