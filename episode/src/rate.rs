//! Whether a model's sample interval (the card's `architecture.dt`) matches the data's.
//! Replay checks the card against the episode interval [`crate::DT`]; the shadow checks
//! it against its assembly rate. One tolerance for both.

use std::fmt;

/// Relative tolerance between a card's dt and the data's sample interval: 0.1 %
/// (0.02 s matches 0.01998-0.02002 s; 0.01 s, 0.025 s or 1e-300 s do not).
pub const DT_MATCH_REL_TOLERANCE: f64 = 1e-3;

/// A model's dt that does not match the data's sample interval.
#[derive(Debug, Clone, Copy, PartialEq, thiserror::Error)]
pub struct DtMismatch {
    /// The model card's `architecture.dt`, seconds.
    pub model_dt: f64,
    /// The data's sample interval, seconds.
    pub data_dt: f64,
}

impl fmt::Display for DtMismatch {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(
            f,
            "the model's dt is {} s ({:.4} Hz) but the data are sampled every {} s ({:.4} Hz); \
             they must agree within {} %",
            self.model_dt,
            1.0 / self.model_dt,
            self.data_dt,
            1.0 / self.data_dt,
            DT_MATCH_REL_TOLERANCE * 100.0
        )
    }
}

/// `Ok` when `model_dt` equals `data_dt` within [`DT_MATCH_REL_TOLERANCE`] (relative to
/// `data_dt`); non-finite or non-positive values never match.
pub fn check_dt(model_dt: f64, data_dt: f64) -> Result<(), DtMismatch> {
    let ok = model_dt.is_finite()
        && data_dt.is_finite()
        && model_dt > 0.0
        && data_dt > 0.0
        && (model_dt - data_dt).abs() <= DT_MATCH_REL_TOLERANCE * data_dt;
    if ok {
        Ok(())
    } else {
        Err(DtMismatch { model_dt, data_dt })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn card_dt_must_match_the_data_interval() {
        assert!(check_dt(0.02, crate::DT).is_ok());
        assert!(check_dt(0.02 * (1.0 + 0.9e-3), crate::DT).is_ok());
        for bad in [0.01, 0.025, 1e-300, f64::NAN, 0.0, -0.02] {
            let e = check_dt(bad, crate::DT).unwrap_err();
            assert!(e.to_string().contains("0.02 s"), "{e}");
        }
    }
}
