//! The flights of an identification (read once, hashed) and the checkpoint folder it
//! writes: the parent's files with the new `physics.nominal`, `physics.scales` = 1 (and
//! `physics.log_scales` zeroed in `model.safetensors`), `parent_sha256` and an
//! `identification` record (docs/identification.md, "Output").

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use serde::Serialize;
use sha2::{Digest, Sha256};

use super::data::{samples, Sample};
use super::fixed::FlightParams;
use super::{Identification, IdentifyError, IdentifyOptions};
use crate::model::Model;
use crate::replay::input::{expand, read_one, InputError, Inputs};

/// One input file of an identification.
#[derive(Debug, Clone, Serialize)]
pub struct FlightRecord {
    /// File name (no folder, so a committed checkpoint names no machine path).
    pub file: String,
    /// SHA-256 of the file's bytes.
    pub sha256: String,
    /// `fit` or `holdout`.
    pub role: String,
    /// Episodes (airborne segments) read from it.
    pub episodes: usize,
    /// Usable samples it gave.
    pub samples: usize,
    #[serde(skip)]
    /// The path as given.
    pub path: PathBuf,
}

/// The flights of one role, read.
#[derive(Debug, Clone, Default)]
pub struct Flights {
    /// One per file.
    pub records: Vec<FlightRecord>,
    /// Their log parameters.
    pub params: Vec<FlightParams>,
    /// All samples, in file order.
    pub samples: Vec<Sample>,
    /// Read warnings, one line each.
    pub warnings: Vec<String>,
}

fn sha256_file(path: &Path) -> Result<String, IdentifyError> {
    let bytes = std::fs::read(path).map_err(|e| IdentifyError::Parent {
        path: path.into(),
        message: e.to_string(),
    })?;
    Ok(Sha256::digest(&bytes)
        .iter()
        .map(|b| format!("{b:02x}"))
        .collect())
}

/// Reads `paths` (episode CSVs, folders of them, PX4 `.ulg` logs) for `role`. A `.ulg`
/// also gives its initial parameters. With `role` = `fit`, a file giving fewer than
/// `opts.min_excited` usable samples is refused.
pub fn read_flights(
    paths: &[PathBuf],
    role: &str,
    opts: &IdentifyOptions,
) -> Result<Flights, IdentifyInputError> {
    let mut out = Flights::default();
    for f in expand(paths)? {
        let mut one = Inputs::default();
        read_one(&f, opts.smooth + 2, &mut one)?;
        let is_ulog = f.is_dir() || f.extension().is_some_and(|e| e.eq_ignore_ascii_case("ulg"));
        let params = if is_ulog {
            let log = ulog_import::source::read_path(&f, &[]).map_err(|e| InputError::Ulog {
                path: f.clone(),
                message: e.to_string(),
            })?;
            Some(log.params)
        } else {
            None
        };
        let mut n = 0;
        for fl in &one.flights {
            let s = samples(&fl.episode, opts.smooth, opts.min_airspeed);
            n += s.len();
            out.samples.extend(s);
        }
        if role == "fit" && n < opts.min_excited {
            return Err(IdentifyError::TooFewSamples {
                path: f.clone(),
                samples: n,
                needed: opts.min_excited,
            }
            .into());
        }
        out.warnings.extend(
            one.warnings
                .iter()
                .map(|w| format!("{}: {}", w.source.display(), w.message)),
        );
        out.records.push(FlightRecord {
            file: f
                .file_name()
                .map(|n| n.to_string_lossy().into_owned())
                .unwrap_or_default(),
            sha256: sha256_file(&f)?,
            role: role.into(),
            episodes: one.flights.len(),
            samples: n,
            path: f.clone(),
        });
        out.params.push(FlightParams { path: f, params });
    }
    Ok(out)
}

/// Reading the flights failed.
#[derive(Debug, thiserror::Error)]
pub enum IdentifyInputError {
    /// The input could not be read.
    #[error(transparent)]
    Input(#[from] InputError),
    /// A flight was refused.
    #[error(transparent)]
    Identify(#[from] IdentifyError),
}

/// Zeroes the bytes of tensor `name` in a safetensors file (0.0 in every float dtype).
fn zero_tensor(path: &Path, bytes: &mut [u8], name: &str) -> Result<(), IdentifyError> {
    let bad = |m: String| IdentifyError::Parent {
        path: path.into(),
        message: m,
    };
    if bytes.len() < 8 {
        return Err(bad("shorter than a safetensors header".into()));
    }
    let hlen = u64::from_le_bytes(bytes[..8].try_into().expect("8 bytes")) as usize;
    let end = 8usize
        .checked_add(hlen)
        .filter(|&e| e <= bytes.len())
        .ok_or_else(|| bad("header length past the end of the file".into()))?;
    let header: serde_json::Value = serde_json::from_slice(&bytes[8..end])
        .map_err(|e| bad(format!("header is not JSON: {e}")))?;
    let offs = header
        .get(name)
        .and_then(|t| t.get("data_offsets"))
        .and_then(|o| o.as_array())
        .ok_or_else(|| bad(format!("no tensor {name}")))?;
    let (a, b) = match (
        offs.first().and_then(|v| v.as_u64()),
        offs.get(1).and_then(|v| v.as_u64()),
    ) {
        (Some(a), Some(b)) if a <= b => (a as usize, b as usize),
        _ => return Err(bad(format!("tensor {name}: bad data_offsets"))),
    };
    if end + b > bytes.len() {
        return Err(bad(format!("tensor {name}: data past the end of the file")));
    }
    bytes[end + a..end + b].fill(0);
    Ok(())
}

/// Everything the `identification` record holds beside the result.
#[derive(Debug, Clone, Serialize)]
pub struct Record<'a> {
    /// `ustar identify` and the crate version.
    pub tool: String,
    /// Parent checkpoint name.
    pub parent_name: String,
    /// SHA-256 of the parent's `model.json`.
    pub parent_sha256: String,
    /// Settings.
    pub options: IdentifyOptions,
    /// The airframe file's name, when one was given.
    pub airframe: Option<String>,
    /// Fit and held-out files.
    pub flights: Vec<FlightRecord>,
    /// The result.
    #[serde(flatten)]
    pub result: &'a Identification,
}

/// Writes the identified checkpoint to `out` (published as one folder): `model.json`
/// (parent's card with the new physics, `name`, `parent_sha256`, `identification`,
/// `metrics` emptied), `model.safetensors` (parent's, `physics.log_scales` zeroed) and a
/// short `MODEL_CARD.md`. The parent's `golden.safetensors` is not copied: its PyTorch
/// outputs belong to the parent's physics (`ustar-train finetune` writes a new one).
pub fn write_checkpoint(
    parent: &Model,
    out: &Path,
    name: &str,
    record: &Record<'_>,
) -> Result<(), IdentifyError> {
    let dir = parent.dir();
    let card_path = dir.join("model.json");
    let text = std::fs::read_to_string(&card_path).map_err(|e| IdentifyError::Parent {
        path: card_path.clone(),
        message: e.to_string(),
    })?;
    let mut card: serde_json::Value =
        serde_json::from_str(&text).map_err(|e| IdentifyError::Parent {
            path: card_path.clone(),
            message: e.to_string(),
        })?;
    let nominal: serde_json::Map<String, serde_json::Value> = record
        .result
        .nominal
        .iter()
        .map(|(k, v)| (k.clone(), serde_json::json!(v)))
        .collect();
    let obj = card.as_object_mut().ok_or_else(|| IdentifyError::Parent {
        path: card_path.clone(),
        message: "not a JSON object".into(),
    })?;
    obj.insert("name".into(), serde_json::json!(name));
    obj.insert(
        "parent_sha256".into(),
        serde_json::json!(record.parent_sha256),
    );
    obj.insert("metrics".into(), serde_json::json!({}));
    let physics = obj
        .get_mut("physics")
        .and_then(|p| p.as_object_mut())
        .ok_or_else(|| IdentifyError::NoPhysics { path: dir.into() })?;
    physics.insert("nominal".into(), serde_json::Value::Object(nominal));
    physics.insert("scales".into(), serde_json::json!(vec![1.0f64; 7]));
    physics.insert("log_scales".into(), serde_json::json!(vec![0.0f64; 7]));
    physics.insert(
        "source".into(),
        serde_json::json!(format!(
            "identified by ustar identify from {} fit flight(s) of the target vehicle, starting from {} \
             (its scales folded into the values, scales reset to 1); every value's provenance is in identification.values",
            record.flights.iter().filter(|f| f.role == "fit").count(),
            record.parent_name
        )),
    );
    let mut ident = serde_json::to_value(record).map_err(|e| IdentifyError::Parent {
        path: card_path.clone(),
        message: e.to_string(),
    })?;
    if let Some(o) = ident.as_object_mut() {
        if let Some(p) = o.remove("provenance") {
            o.insert("values".into(), p);
        }
    }
    obj.insert("identification".into(), ident);
    let json = serde_json::to_string_pretty(&card).expect("a JSON value serialises") + "\n";

    let st_path = dir.join("model.safetensors");
    let mut st = std::fs::read(&st_path).map_err(|e| IdentifyError::Parent {
        path: st_path.clone(),
        message: e.to_string(),
    })?;
    zero_tensor(&st_path, &mut st, "physics.log_scales")?;
    let md = model_card_md(name, record);

    let staged = ustar_episode::atomic::StagedDir::new(out)?;
    staged.write("model.json", json.as_bytes())?;
    staged.write("model.safetensors", &st)?;
    staged.write("MODEL_CARD.md", md.as_bytes())?;
    staged.publish()?;
    Ok(())
}

fn model_card_md(name: &str, r: &Record<'_>) -> String {
    let mut s = format!(
        "# {name}\n\nIdentified physics prior (`ustar identify`, docs/identification.md) on top of \
         `{}` (model.json sha256 `{}`). Only `physics.nominal` changed (scales reset to 1); the \
         networks and scalers are the parent's. Fine-tune them with `ustar-train finetune`.\n\n\
         ## Flights\n\n| file | role | samples | sha256 |\n|---|---|---:|---|\n",
        r.parent_name, r.parent_sha256
    );
    for f in &r.flights {
        s += &format!(
            "| {} | {} | {} | `{}` |\n",
            f.file, f.role, f.samples, f.sha256
        );
    }
    let table = |title: &str, sc: &super::AccelScores| {
        let mut t = format!(
            "\n## {title} ({} samples)\n\n| acceleration | R² identified | RMSE identified | R² parent | RMSE parent |\n|---|---:|---:|---:|---:|\n",
            sc.samples
        );
        for k in super::ACCEL_NAMES {
            let (a, b) = (sc.identified[k], sc.parent[k]);
            t += &format!(
                "| {k} | {:.4} | {:.4} | {:.4} | {:.4} |\n",
                a.r2, a.rmse, b.r2, b.rmse
            );
        }
        t
    };
    s += &table("Fit flights", &r.result.fit_scores);
    if let Some(h) = &r.result.holdout_scores {
        s += &table("Held-out flights", h);
    }
    s += "\n## Kept priors\n\n";
    if r.result.kept.is_empty() {
        s += "None: every coefficient was fitted.\n";
    }
    for k in &r.result.kept {
        s += &format!("- {k}\n");
    }
    s
}

/// One line per fixed value and coefficient, for the console.
pub fn summary_lines(ident: &Identification) -> Vec<String> {
    let mut out = Vec::new();
    let prov: &BTreeMap<_, _> = &ident.provenance;
    for (k, v) in &ident.nominal {
        let p = prov.get(k);
        out.push(format!(
            "{k:>10} = {v:<14.6e} {}: {}",
            p.map(|p| p.source.as_str()).unwrap_or("?"),
            p.map(|p| p.detail.as_str()).unwrap_or("")
        ));
    }
    out
}
