//! Switches (`ustar replay --model DIR`, DIR holding `switch.json`): a nominal and a robust
//! checkpoint and the rule that picks one of them per flight from its warm start alone.
//!
//! The rule's features are, per dynamic component, the mean and the population standard
//! deviation of the nominal expert's scaled innovation over the warm start's H - 1 steps,
//! and the mean wind speed over its H samples (13 values); the score is their squared Mahalanobis distance from the calibration
//! flights' (`rule.mean`, `rule.inv_cov`); score <= `rule.threshold` keeps the nominal
//! expert. `ustar-train switch` (training/ustar_train/switch.py) fits the rule; the file is
//! in docs/checkpoint-format.md, "Switch".

use std::path::{Path, PathBuf};

use serde::{Deserialize, Serialize};

use super::{Model, ModelError};

/// The file that makes a folder a switch.
pub const SWITCH_FILE: &str = "switch.json";
/// `format` of switch.json.
pub const SWITCH_FORMAT: &str = "ustar-switch";
/// The `format_version` this reader knows.
pub const SWITCH_VERSION: u64 = 1;
/// Number of features of the rule.
pub const FEATURES: usize = 13;

/// True when `dir` is a switch folder (holds switch.json).
pub fn is_switch(dir: &Path) -> bool {
    dir.join(SWITCH_FILE).is_file()
}

/// Why a switch folder cannot be used.
#[derive(Debug, thiserror::Error)]
pub enum SwitchError {
    /// switch.json could not be read.
    #[error("{path}: {source}")]
    Io {
        /// The file.
        path: PathBuf,
        /// The cause.
        source: std::io::Error,
    },
    /// switch.json is not valid JSON of the switch layout.
    #[error("{path}: invalid switch file: {message}")]
    Json {
        /// The file.
        path: PathBuf,
        /// What the parser said.
        message: String,
    },
    /// A field has an invalid value.
    #[error("{path}: field `{field}`: {message}")]
    Field {
        /// The file.
        path: PathBuf,
        /// The field.
        field: String,
        /// What is wrong.
        message: String,
    },
    /// An expert checkpoint does not load.
    #[error("{path}: expert `{expert}`: {source}")]
    Expert {
        /// switch.json.
        path: PathBuf,
        /// `nominal` or `robust`.
        expert: &'static str,
        /// The loader's error (boxed: it is large).
        source: Box<ModelError>,
    },
}

/// The expert a flight was replayed by.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Expert {
    /// The checkpoint of the airframe and wind it was trained on.
    Nominal,
    /// The checkpoint trained for the shifts.
    Robust,
}

impl Expert {
    /// `nominal` or `robust`, as the file and the reports name it.
    pub fn as_str(self) -> &'static str {
        match self {
            Expert::Nominal => "nominal",
            Expert::Robust => "robust",
        }
    }
}

/// A flight's choice: the expert and the score that chose it.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct SwitchChoice {
    /// The expert that replayed the flight.
    pub expert: Expert,
    /// The rule's score of the flight's warm start.
    pub score: f64,
}

/// One expert as report.json's `model.switch.experts` lists it.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ExpertInfo {
    /// Checkpoint name from the card.
    pub name: String,
    /// SHA-256 of the expert's model.json.
    pub card_sha256: String,
    /// Checkpoint folder.
    pub dir: String,
}

/// report.json's `model.switch`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct SwitchInfo {
    /// The switch's name.
    pub name: String,
    /// The switch folder.
    pub dir: String,
    /// SHA-256 of switch.json.
    pub switch_sha256: String,
    /// The rule's threshold.
    pub threshold: f64,
    /// The nominal expert.
    pub nominal: ExpertInfo,
    /// The robust expert.
    pub robust: ExpertInfo,
}

#[derive(Deserialize)]
struct CardRef {
    card_sha256: String,
}

#[derive(Deserialize)]
struct Rule {
    mean: Vec<f64>,
    inv_cov: Vec<Vec<f64>>,
    threshold: f64,
}

#[derive(Deserialize)]
struct Golden {
    scores: Vec<f64>,
}

#[derive(Deserialize)]
struct File {
    format: String,
    format_version: u64,
    #[serde(default)]
    name: Option<String>,
    experts: std::collections::BTreeMap<String, String>,
    #[serde(default)]
    expert_cards: std::collections::BTreeMap<String, CardRef>,
    rule: Rule,
    #[serde(default)]
    golden: Option<Golden>,
}

/// A nominal and a robust checkpoint with the rule that picks one per flight.
#[derive(Debug, Clone)]
pub struct Switch {
    info: SwitchInfo,
    nominal: Model,
    robust: Model,
    mean: [f64; FEATURES],
    inv_cov: [[f64; FEATURES]; FEATURES],
    threshold: f64,
    golden: Option<Vec<f64>>,
}

impl Switch {
    /// Loads a switch folder: switch.json, both experts, and the checks that the rule was
    /// fitted for this nominal expert and that the experts share what a replay fixes once.
    pub fn load(dir: &Path) -> Result<Switch, SwitchError> {
        let path = dir.join(SWITCH_FILE);
        let bytes = std::fs::read(&path).map_err(|e| SwitchError::Io {
            path: path.clone(),
            source: e,
        })?;
        let field = |field: &str, message: String| SwitchError::Field {
            path: path.clone(),
            field: field.into(),
            message,
        };
        let f: File = serde_json::from_slice(&bytes).map_err(|e| SwitchError::Json {
            path: path.clone(),
            message: e.to_string(),
        })?;
        if f.format != SWITCH_FORMAT {
            return Err(field(
                "format",
                format!("{:?}, expected {SWITCH_FORMAT:?}", f.format),
            ));
        }
        if f.format_version != SWITCH_VERSION {
            return Err(field(
                "format_version",
                format!(
                    "{}; this ustar reads version {SWITCH_VERSION}",
                    f.format_version
                ),
            ));
        }
        let mean: [f64; FEATURES] = f.rule.mean.as_slice().try_into().map_err(|_| {
            field(
                "rule.mean",
                format!("{} values, expected {FEATURES}", f.rule.mean.len()),
            )
        })?;
        if f.rule.inv_cov.len() != FEATURES || f.rule.inv_cov.iter().any(|r| r.len() != FEATURES) {
            return Err(field(
                "rule.inv_cov",
                format!("expected {FEATURES} rows of {FEATURES} values"),
            ));
        }
        let inv_cov: [[f64; FEATURES]; FEATURES] =
            std::array::from_fn(|i| std::array::from_fn(|j| f.rule.inv_cov[i][j]));
        if mean
            .iter()
            .chain(inv_cov.iter().flatten())
            .any(|v| !v.is_finite())
        {
            return Err(field(
                "rule",
                "mean and inv_cov must be finite numbers".into(),
            ));
        }
        if !f.rule.threshold.is_finite() {
            return Err(field(
                "rule.threshold",
                format!("{} is not a finite number", f.rule.threshold),
            ));
        }
        let expert = |e: Expert| -> Result<Model, SwitchError> {
            let key = e.as_str();
            let sub = f.experts.get(key).ok_or_else(|| {
                field(
                    &format!("experts.{key}"),
                    "missing (the expert's sub-folder)".into(),
                )
            })?;
            if sub.is_empty() || sub == "." || sub == ".." || sub.contains(['/', '\\']) {
                return Err(field(
                    &format!("experts.{key}"),
                    format!("{sub:?} is not a sub-folder name"),
                ));
            }
            let m = Model::load(&dir.join(sub)).map_err(|source| SwitchError::Expert {
                path: path.clone(),
                expert: key,
                source: Box::new(source),
            })?;
            if let Some(c) = f.expert_cards.get(key) {
                if c.card_sha256 != m.card_sha256() {
                    return Err(field(
                        &format!("expert_cards.{key}.card_sha256"),
                        format!(
                            "{} but {}/model.json has {}: the rule was fitted for another checkpoint; rebuild the switch (`ustar-train switch`)",
                            c.card_sha256,
                            dir.join(sub).display(),
                            m.card_sha256()
                        ),
                    ));
                }
            }
            Ok(m)
        };
        let nominal = expert(Expert::Nominal)?;
        let robust = expert(Expert::Robust)?;
        if !nominal.has_physics() {
            return Err(field(
                "experts.nominal",
                "the nominal expert has no physics branch; the rule reads its prior's innovation"
                    .into(),
            ));
        }
        if let Some((what, got, want)) = super::ensemble::unshared(&robust, &nominal) {
            return Err(field(
                "experts",
                format!("the robust expert's {what} is {got}, the nominal's {want}; the experts must share history length, dt, integrator and the log-variance head"),
            ));
        }
        let info_of = |m: &Model| ExpertInfo {
            name: m.card().name.clone(),
            card_sha256: m.card_sha256().to_string(),
            dir: m.dir().display().to_string(),
        };
        let info = SwitchInfo {
            name: f.name.clone().unwrap_or_else(|| {
                dir.file_name()
                    .map(|n| n.to_string_lossy().into_owned())
                    .unwrap_or_default()
            }),
            dir: dir.display().to_string(),
            switch_sha256: crate::conformal::file::sha256_bytes(&bytes),
            threshold: f.rule.threshold,
            nominal: info_of(&nominal),
            robust: info_of(&robust),
        };
        Ok(Switch {
            info,
            nominal,
            robust,
            mean,
            inv_cov,
            threshold: f.rule.threshold,
            golden: f.golden.map(|g| g.scores),
        })
    }

    /// Runs both experts at precision `p` (`--precision`).
    pub fn set_precision(&mut self, p: super::Precision) {
        self.nominal.set_precision(p);
        self.robust.set_precision(p);
    }
    /// The nominal expert (it sets H, dt and the rollout's state scale of a replay).
    pub fn nominal(&self) -> &Model {
        &self.nominal
    }
    /// The robust expert.
    pub fn robust(&self) -> &Model {
        &self.robust
    }
    /// The switch as report.json names it.
    pub fn info(&self) -> &SwitchInfo {
        &self.info
    }

    /// The rule's features of a warm start (its H samples): per dynamic component the mean,
    /// then the population standard deviation, of the nominal expert's scaled innovation,
    /// then the mean wind speed (m/s). None with fewer than two samples.
    pub fn features(
        &self,
        x: &[[f64; 12]],
        u: &[[f64; 4]],
        w: &[[f64; 3]],
    ) -> Option<[f64; FEATURES]> {
        let steps = self.nominal.warm_innovations(x, u, w)?;
        let n = steps.len() as f64;
        let mean: [f64; 6] = std::array::from_fn(|j| steps.iter().map(|i| i[j]).sum::<f64>() / n);
        let sd: [f64; 6] = std::array::from_fn(|j| {
            (steps.iter().map(|i| (i[j] - mean[j]).powi(2)).sum::<f64>() / n).sqrt()
        });
        let wind = w
            .iter()
            .map(|v| v.iter().map(|c| c * c).sum::<f64>().sqrt())
            .sum::<f64>()
            / w.len() as f64;
        Some(std::array::from_fn(|k| match k {
            0..6 => mean[k],
            6..12 => sd[k - 6],
            _ => wind,
        }))
    }

    /// The squared Mahalanobis distance of features `f` from the calibration flights'.
    pub fn score_of(&self, f: &[f64; FEATURES]) -> f64 {
        let z: [f64; FEATURES] = std::array::from_fn(|i| f[i] - self.mean[i]);
        (0..FEATURES)
            .map(|i| {
                z[i] * (0..FEATURES)
                    .map(|j| self.inv_cov[i][j] * z[j])
                    .sum::<f64>()
            })
            .sum()
    }

    /// The expert for a flight (its recorded samples) and the choice; a flight shorter than
    /// H, which no replay scores, goes to the nominal expert with no choice recorded.
    pub fn choose(
        &self,
        x: &[[f64; 12]],
        u: &[[f64; 4]],
        w: &[[f64; 3]],
    ) -> (&Model, Option<SwitchChoice>) {
        let h = self.nominal.history();
        if x.len() < h || u.len() < h || w.len() < h {
            return (&self.nominal, None);
        }
        let Some(f) = self.features(&x[..h], &u[..h], &w[..h]) else {
            return (&self.nominal, None);
        };
        let score = self.score_of(&f);
        // A non-finite score (a warm start the prior cannot follow) is not nominal.
        let expert = if score <= self.threshold {
            Expert::Nominal
        } else {
            Expert::Robust
        };
        let model = match expert {
            Expert::Nominal => &self.nominal,
            Expert::Robust => &self.robust,
        };
        (model, Some(SwitchChoice { expert, score }))
    }

    /// The parity check of the rule: the scores of the nominal expert's golden windows read
    /// as warm starts against switch.json's `golden.scores` (PyTorch's), as
    /// (worst relative error, windows); None when switch.json has no golden scores.
    pub fn check_golden(&self) -> Result<Option<(f64, usize)>, ModelError> {
        let Some(want) = &self.golden else {
            return Ok(None);
        };
        let path = self.nominal.dir().join("golden.safetensors");
        let g = super::golden::Golden::read(&path, self.nominal.history())?;
        if g.x.len() != want.len() {
            return Err(ModelError::Mismatch {
                path,
                field: "switch.json golden.scores".into(),
                tensor: "windows.x".into(),
                message: format!("{} scores for {} windows", want.len(), g.x.len()),
            });
        }
        let mut worst = 0.0f64;
        for (k, s) in want.iter().enumerate() {
            let f = self
                .features(&g.x[k], &g.u[k], &g.w[k])
                .expect("the nominal expert has physics (checked on load)");
            worst = worst.max(super::golden::rel_err(self.score_of(&f), *s, 1e-12));
        }
        Ok(Some((worst, want.len())))
    }
}
