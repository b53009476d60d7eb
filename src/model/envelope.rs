//! The `envelope` block of `model.json` (format version 2, optional): the training
//! envelope that `ustar-train export` / `ustar-train envelope` write (docs/metrics.md
//! "Training envelope"). Parsed here and checked field by field; the replay compares
//! flights with it in `crate::diagnose::envelope`.

use std::collections::BTreeMap;
use std::path::Path;

use serde::{Deserialize, Serialize};

use super::ModelError;

/// Range of one quantity over the current samples of the training windows.
#[derive(Debug, Clone, Copy, PartialEq, Deserialize, Serialize)]
pub struct EnvelopeRange {
    /// 0.5 % quantile.
    pub q005: f64,
    /// Median.
    pub q50: f64,
    /// 99.5 % quantile.
    pub q995: f64,
    /// Smallest value.
    pub min: f64,
    /// Largest value.
    pub max: f64,
}

/// One quantity: its unit and range.
#[derive(Debug, Clone, PartialEq, Deserialize, Serialize)]
pub struct EnvelopeQuantity {
    /// SI unit (`1` for the normalised controls).
    #[serde(default)]
    pub unit: String,
    /// The range.
    #[serde(flatten)]
    pub range: EnvelopeRange,
}

/// `envelope` of the card.
#[derive(Debug, Clone, PartialEq, Deserialize, Serialize)]
pub struct EnvelopeCard {
    /// Block version (1).
    pub version: u64,
    /// Split it was taken over (`id_train`).
    #[serde(default)]
    pub split: String,
    /// Number of samples.
    #[serde(default)]
    pub samples: u64,
    /// Manifest sha256 of the data it was taken from.
    #[serde(default)]
    pub data_manifest_sha256: Option<String>,
    /// Quantity name -> range (names: `crate::diagnose::envelope::QUANTITIES`; other
    /// names are kept and ignored).
    pub quantities: BTreeMap<String, EnvelopeQuantity>,
}

impl EnvelopeCard {
    /// Checks every range is finite and ordered `min <= q005 <= q50 <= q995 <= max`.
    pub fn check(&self, path: &Path) -> Result<(), ModelError> {
        for (name, q) in &self.quantities {
            let r = q.range;
            let v = [r.min, r.q005, r.q50, r.q995, r.max];
            let bad = if v.iter().any(|x| !x.is_finite()) {
                Some("holds a non-finite value")
            } else if v.windows(2).any(|w| w[0] > w[1]) {
                Some("is not ordered min <= q005 <= q50 <= q995 <= max")
            } else {
                None
            };
            if let Some(why) = bad {
                return Err(ModelError::Card {
                    path: path.to_path_buf(),
                    field: format!("envelope.quantities.{name}"),
                    message: why.to_string(),
                });
            }
        }
        Ok(())
    }
}
