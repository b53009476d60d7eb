//! Reader for a folder of pyulog `ulog2csv` output: one CSV per topic instance named
//! `<log>_<topic>_<instance>.csv`, a `timestamp` column in microseconds, array fields
//! as `control[0]`. Topics and fields are matched by name.
//!
//! `ulog2csv` writes no parameters. If the folder also holds the output of pyulog's
//! `ulog_params` (a file whose name ends in `params.csv` or `params.txt`, lines
//! `NAME,VALUE`), those are read as the initial parameters; otherwise the control mapping
//! must come from an airframe file.
//!
//! Values are read at float32 precision: every field the importer uses is a float32 or
//! a small integer in PX4's messages, and pyulog prints float32 values with the shortest
//! text that round-trips, so the values are bit-identical to those read from the `.ulg`.

use std::collections::{BTreeMap, BTreeSet, HashMap};
use std::path::{Path, PathBuf};

use super::{Column, Log, LogFormat, TopicData, TopicRequest};
use crate::{Completeness, ImportError};

/// Largest CSV file read (bytes). A ulog2csv file of a 2-hour log at 200 Hz is far below.
pub const MAX_CSV_BYTES: u64 = 4 << 30;

fn parse_value(s: &str) -> Option<f64> {
    let s = s.trim();
    match s {
        "True" | "true" => return Some(1.0),
        "False" | "false" => return Some(0.0),
        _ => {}
    }
    if let Ok(i) = s.parse::<i64>() {
        return Some(i as f64);
    }
    s.parse::<f32>().ok().map(|v| v as f64)
}

/// Splits `<log>_<topic>_<instance>` into (stem, instance) with stem `<log>_<topic>`.
fn split_instance(stem: &str) -> Option<(&str, u8)> {
    let (rest, inst) = stem.rsplit_once('_')?;
    Some((rest, inst.parse().ok()?))
}

/// Largest parameter file read, bytes (a PX4 parameter dump is some 100 KB).
const MAX_PARAMS_BYTES: u64 = 16 << 20;

/// Reads the folder. Files of topics not requested are skipped (their names are still
/// listed in [`Log::all_topics`] when the log prefix can be recognised).
pub fn read_folder(dir: &Path, requests: &[TopicRequest]) -> Result<Log, ImportError> {
    let io = |p: &Path, e| ImportError::Io {
        path: p.to_path_buf(),
        source: e,
    };
    let mut csvs: Vec<(PathBuf, String, u8)> = Vec::new();
    let mut param_file = None;
    for entry in std::fs::read_dir(dir).map_err(|e| io(dir, e))? {
        let entry = entry.map_err(|e| io(dir, e))?;
        let p = entry.path();
        let name = entry.file_name().to_string_lossy().into_owned();
        if name.ends_with("params.csv") || name.ends_with("params.txt") {
            param_file = Some(p);
            continue;
        }
        let Some(stem) = name.strip_suffix(".csv") else {
            continue;
        };
        if let Some((rest, inst)) = split_instance(stem) {
            csvs.push((p, rest.to_string(), inst));
        }
    }
    csvs.sort();
    if csvs.is_empty() {
        return Err(ImportError::NotALog {
            path: dir.into(),
            reason: "folder holds no `<log>_<topic>_<instance>.csv` files".into(),
        });
    }
    // The log prefix: the most common `<log>_` before a requested topic name.
    let mut prefix_votes: HashMap<String, usize> = HashMap::new();
    for (_, rest, _) in &csvs {
        for r in requests {
            if let Some(pre) = rest.strip_suffix(r.topic) {
                if pre.ends_with('_') || pre.is_empty() {
                    *prefix_votes.entry(pre.to_string()).or_default() += 1;
                }
            }
        }
    }
    let prefix = prefix_votes
        .into_iter()
        .max_by(|a, b| a.1.cmp(&b.1).then(b.0.len().cmp(&a.0.len())))
        .map(|(p, _)| p)
        .unwrap_or_default();
    let mut all_topics = BTreeSet::new();
    let mut topics = Vec::new();
    let mut warnings = Vec::new();
    let mut bytes = 0u64;
    let by_name: HashMap<&str, &TopicRequest> = requests.iter().map(|r| (r.topic, r)).collect();
    for (p, rest, inst) in &csvs {
        let Some(topic) = rest.strip_prefix(prefix.as_str()) else {
            continue;
        };
        all_topics.insert(topic.to_string());
        let Some(req) = by_name.get(topic) else {
            continue;
        };
        let len = std::fs::metadata(p).map_err(|e| io(p, e))?.len();
        if len > MAX_CSV_BYTES {
            return Err(ImportError::Csv {
                path: p.clone(),
                topic: topic.into(),
                reason: format!("{len} bytes, more than the {MAX_CSV_BYTES}-byte limit"),
            });
        }
        bytes += len;
        let text = ustar_episode::paths::read_capped(p, MAX_CSV_BYTES).map_err(|e| io(p, e))?;
        let (t, w) = read_topic_csv(p, topic, *inst, &text, req)?;
        warnings.extend(w);
        topics.push(t);
    }
    topics.sort_by(|a, b| (a.topic.as_str(), a.instance).cmp(&(b.topic.as_str(), b.instance)));
    let mut params = BTreeMap::new();
    if let Some(pf) = &param_file {
        let bytes =
            ustar_episode::paths::read_capped(pf, MAX_PARAMS_BYTES).map_err(|e| io(pf, e))?;
        let text = String::from_utf8(bytes).map_err(|e| {
            io(
                pf,
                std::io::Error::new(std::io::ErrorKind::InvalidData, e.utf8_error()),
            )
        })?;
        for (i, line) in text.lines().enumerate() {
            if line.trim().is_empty() || line.starts_with('#') {
                continue;
            }
            let mut it = line.split(',');
            let (Some(k), Some(v)) = (it.next(), it.next()) else {
                return Err(ImportError::Csv {
                    path: pf.clone(),
                    topic: "parameters".into(),
                    reason: format!("line {}: expected NAME,VALUE", i + 1),
                });
            };
            match v.trim().parse::<f64>() {
                Ok(x) => {
                    params.insert(k.trim().to_string(), x);
                }
                Err(_) => {
                    return Err(ImportError::Csv {
                        path: pf.clone(),
                        topic: "parameters".into(),
                        reason: format!("line {}: cannot parse {v:?} as a number", i + 1),
                    })
                }
            }
        }
    } else {
        warnings.push(
            "ulog2csv folder has no parameter file (ulog_params output `*params.csv`): the control mapping needs an airframe file"
                .into(),
        );
    }
    Ok(Log {
        path: dir.to_path_buf(),
        format: LogFormat::Ulog2Csv,
        bytes,
        params,
        param_changes: Vec::new(),
        info: BTreeMap::new(),
        topics,
        all_topics: all_topics.into_iter().collect(),
        dropouts: 0,
        dropout_ms: 0,
        completeness: Completeness::Complete,
        warnings,
    })
}

/// Parses one topic CSV. A last line cut short (an interrupted copy) is dropped with a
/// warning; any other malformed row is an error naming the row and column.
pub fn read_topic_csv(
    path: &Path,
    topic: &str,
    instance: u8,
    text: &[u8],
    req: &TopicRequest,
) -> Result<(TopicData, Vec<String>), ImportError> {
    let err = |reason: String| ImportError::Csv {
        path: path.into(),
        topic: topic.into(),
        reason,
    };
    let text = std::str::from_utf8(text).map_err(|e| err(format!("not UTF-8: {e}")))?;
    let mut lines = text.split('\n');
    let header: Vec<&str> = lines
        .next()
        .unwrap_or("")
        .trim_end_matches('\r')
        .split(',')
        .collect();
    let ts_col = header
        .iter()
        .position(|h| *h == "timestamp")
        .ok_or_else(|| err("no `timestamp` column".into()))?;
    let wanted: Vec<(usize, String)> = req
        .fields
        .iter()
        .filter_map(|f| {
            header
                .iter()
                .position(|h| h == f)
                .map(|c| (c, f.to_string()))
        })
        .collect();
    let mut data = TopicData {
        topic: topic.into(),
        instance,
        timestamp: Vec::new(),
        fields: wanted.iter().map(|w| w.1.clone()).collect(),
        columns: vec![Column::F64(Vec::new()); wanted.len()],
    };
    let mut warnings = Vec::new();
    let rows: Vec<&str> = lines.collect();
    let n = rows.len();
    for (i, line) in rows.iter().enumerate() {
        let line = line.trim_end_matches('\r');
        if line.is_empty() {
            continue;
        }
        let cells: Vec<&str> = line.split(',').collect();
        let last = i + 1 == n || (i + 2 == n && rows[n - 1].is_empty());
        if cells.len() != header.len() {
            if last {
                warnings.push(format!(
                    "{}: last row {} has {} of {} cells (cut short); dropped",
                    path.display(),
                    i + 2,
                    cells.len(),
                    header.len()
                ));
                break;
            }
            return Err(err(format!(
                "row {}: {} cells, header has {}",
                i + 2,
                cells.len(),
                header.len()
            )));
        }
        let ts = cells[ts_col].trim().parse::<u64>().map_err(|_| {
            err(format!(
                "row {}, column `timestamp`: cannot parse {:?}",
                i + 2,
                cells[ts_col]
            ))
        })?;
        data.timestamp.push(ts);
        for (k, (c, name)) in wanted.iter().enumerate() {
            let v = parse_value(cells[*c]).ok_or_else(|| {
                err(format!(
                    "row {}, column `{name}`: cannot parse {:?}",
                    i + 2,
                    cells[*c]
                ))
            })?;
            data.columns[k].push(v);
        }
    }
    Ok((data, warnings))
}
