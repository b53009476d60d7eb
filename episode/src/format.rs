//! Read and write the episode CSV of `docs/data-format.md`.
//!
//! Reading validates as it goes: a missing required column, an unparsable number or a
//! file that is not CSV is an error naming the file, row and column. Rows whose required
//! values are not finite, and steps in `t` other than [`DT`], end a segment: the episode
//! is split there and every split is listed in [`ReadReport::warnings`], so partial
//! input is used as far as it is valid and the caller can say so.

use std::collections::HashMap;
use std::fmt;
use std::fs;
use std::io::Write;
use std::path::{Path, PathBuf};

use crate::atomic::write_atomic_with;

/// Sample interval of every episode, seconds.
pub const DT: f64 = 0.02;
/// Tolerance on the step between consecutive `t` values, seconds.
pub const DT_TOLERANCE: f64 = 1e-5;

/// The 12 state names in file and model order.
pub const STATE_NAMES: [&str; 12] = [
    "u", "v", "w", "p", "q", "r", "phi", "theta", "psi", "pn", "pe", "pd",
];
/// The control column names, in model order.
pub const CONTROL_NAMES: [&str; 4] = [
    "ctrl_elevator",
    "ctrl_aileron",
    "ctrl_rudder",
    "ctrl_throttle",
];
/// The wind column names (NED, m/s), in model order.
pub const WIND_NAMES: [&str; 3] = ["wind_n", "wind_e", "wind_d"];
/// The observation column names (`y_` + state name).
pub const OBS_NAMES: [&str; 12] = [
    "y_u", "y_v", "y_w", "y_p", "y_q", "y_r", "y_phi", "y_theta", "y_psi", "y_pn", "y_pe", "y_pd",
];

/// Every column a reader requires, in the order writers put them.
pub const REQUIRED_COLUMNS: [&str; 35] = [
    "episode_id",
    "t",
    "split",
    "ctrl_elevator",
    "ctrl_aileron",
    "ctrl_rudder",
    "ctrl_throttle",
    "wind_n",
    "wind_e",
    "wind_d",
    "obs_mask",
    "u",
    "v",
    "w",
    "p",
    "q",
    "r",
    "phi",
    "theta",
    "psi",
    "pn",
    "pe",
    "pd",
    "y_u",
    "y_v",
    "y_w",
    "y_p",
    "y_q",
    "y_r",
    "y_phi",
    "y_theta",
    "y_psi",
    "y_pn",
    "y_pe",
    "y_pd",
];

/// Further columns a reader keeps (parsed as numbers, stored in [`Episode::extra`]): the
/// generator's JSBSim direct position and applied commands, and the shadow recorder's
/// `pred_<state>` / `pred_std_<state>`. Every other further column is ignored unread
/// (docs/data-format.md).
pub const KNOWN_EXTRA_COLUMNS: [&str; 7] = [
    "pn_direct",
    "pe_direct",
    "pd_direct",
    "applied_elevator",
    "applied_aileron",
    "applied_rudder",
    "applied_throttle",
];

/// True for a further column that readers keep: [`KNOWN_EXTRA_COLUMNS`], `pred_<state>`
/// and `pred_std_<state>` for each of [`STATE_NAMES`].
pub fn is_known_extra(name: &str) -> bool {
    KNOWN_EXTRA_COLUMNS.contains(&name)
        || name
            .strip_prefix("pred_std_")
            .or_else(|| name.strip_prefix("pred_"))
            .is_some_and(|s| STATE_NAMES.contains(&s))
}

/// How far outside their wrapped range an angle state may lie, rad: `phi` and `psi` in
/// (-pi, pi], `theta` in [-pi/2, pi/2], each widened by this much (rounding of the
/// writer, float32 sources). Anything further is refused (docs/data-format.md).
pub const ANGLE_TOLERANCE: f64 = 1e-6;

/// Largest episode CSV read, bytes (larger files are refused before reading).
pub const MAX_EPISODE_FILE_BYTES: u64 = 8 << 30;

/// One contiguous, uniformly sampled flight record.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct Episode {
    /// `episode_id` column.
    pub id: i64,
    /// `split` column (e.g. `id_test`, `real`).
    pub split: String,
    /// Human-readable name: `<file stem>#<id>` (plus `.<segment>` after a split) when read.
    pub name: String,
    /// Sample times, seconds.
    pub t: Vec<f64>,
    /// Controls `[elevator, aileron, rudder, throttle]` per sample.
    pub controls: Vec<[f64; 4]>,
    /// Wind NED m/s per sample.
    pub wind: Vec<[f64; 3]>,
    /// `obs_mask` per sample.
    pub obs_mask: Vec<u8>,
    /// Clean (or estimated) state per sample, order [`STATE_NAMES`].
    pub state: Vec<[f64; 12]>,
    /// Stored noisy observation per sample (may hold NaN where `obs_mask` is 0), or empty
    /// when the episode has no observations at all (every `obs_mask` 0, every `y_*` NaN
    /// in the file), which is what imported flights hold.
    pub obs: Vec<[f64; 12]>,
    /// Names of further columns, in file order.
    pub extra_names: Vec<String>,
    /// Values of the further columns, row by row: `extra[row * extra_names.len() + k]`
    /// for `extra_names[k]` (see [`Episode::extra_row`]).
    pub extra: Vec<f64>,
}

impl Episode {
    /// Number of samples.
    pub fn len(&self) -> usize {
        self.t.len()
    }
    /// True when the episode holds no samples.
    pub fn is_empty(&self) -> bool {
        self.t.is_empty()
    }
    /// Values of a further column by name, if present.
    pub fn extra_column(&self, name: &str) -> Option<Vec<f64>> {
        let k = self.extra_names.iter().position(|n| n == name)?;
        let w = self.extra_names.len();
        Some((0..self.len()).map(|i| self.extra[i * w + k]).collect())
    }
    /// The further-column values of sample `i`, in [`Episode::extra_names`] order.
    pub fn extra_row(&self, i: usize) -> &[f64] {
        let w = self.extra_names.len();
        &self.extra[i * w..(i + 1) * w]
    }
    /// The observation of sample `i` (NaN throughout when the episode has none).
    pub fn obs_row(&self, i: usize) -> [f64; 12] {
        self.obs.get(i).copied().unwrap_or([f64::NAN; 12])
    }
    /// Rows `from..` as an episode of their own (same id, split, name and columns).
    pub fn tail(&self, from: usize) -> Episode {
        let w = self.extra_names.len();
        Episode {
            id: self.id,
            split: self.split.clone(),
            name: self.name.clone(),
            t: self.t[from..].to_vec(),
            controls: self.controls[from..].to_vec(),
            wind: self.wind[from..].to_vec(),
            obs_mask: self.obs_mask[from..].to_vec(),
            state: self.state[from..].to_vec(),
            obs: self.obs.get(from..).map(<[_]>::to_vec).unwrap_or_default(),
            extra_names: self.extra_names.clone(),
            extra: self.extra[from * w..].to_vec(),
        }
    }
}

/// Errors reading or writing episode files.
#[derive(Debug, thiserror::Error)]
pub enum EpisodeError {
    /// The file could not be opened, read, written or renamed.
    #[error("{path}: {source}")]
    Io {
        path: PathBuf,
        source: std::io::Error,
    },
    /// The CSV layer failed (bad quoting, ragged row, not UTF-8).
    #[error("{path}: not a valid episode CSV: {message}")]
    Csv { path: PathBuf, message: String },
    /// A required column is absent.
    #[error("{path}: missing required column(s) {columns:?}")]
    MissingColumns { path: PathBuf, columns: Vec<String> },
    /// A cell does not parse as a number.
    #[error("{path}: row {row}, column `{column}`: cannot parse {value:?} as a number")]
    BadNumber {
        path: PathBuf,
        row: usize,
        column: String,
        value: String,
    },
    /// `t` goes backwards or repeats inside one episode.
    #[error("{path}: row {row}: time {t} does not increase (previous {prev}) in episode {id}")]
    NonIncreasingTime {
        path: PathBuf,
        row: usize,
        id: i64,
        t: f64,
        prev: f64,
    },
    /// The rows of one episode are not contiguous.
    #[error("{path}: row {row}: episode {id} appears again after other episodes")]
    InterleavedEpisode { path: PathBuf, row: usize, id: i64 },
    /// A known column appears more than once in the header.
    #[error("{path}: column `{column}` appears more than once in the header")]
    DuplicateColumn { path: PathBuf, column: String },
    /// The path is not a regular file (a folder, FIFO, device, socket).
    #[error("{path}: not a regular file ({kind})")]
    NotAFile { path: PathBuf, kind: String },
    /// The file is larger than [`MAX_EPISODE_FILE_BYTES`].
    #[error("{path}: {size} bytes, more than the {max} bytes an episode CSV may have")]
    TooLarge { path: PathBuf, size: u64, max: u64 },
    /// An angle state lies outside its wrapped range (see [`ANGLE_TOLERANCE`]).
    #[error("{path}: row {row}, column `{column}`: angle {value} rad is outside {range} (angles must be wrapped)")]
    AngleOutOfRange {
        path: PathBuf,
        row: usize,
        column: String,
        value: f64,
        range: String,
    },
    /// Nothing usable was found.
    #[error("{path}: no usable samples ({reason})")]
    Empty { path: PathBuf, reason: String },
    /// Writing was asked for inconsistent data.
    #[error("{path}: episode {id}: {message}")]
    Inconsistent {
        path: PathBuf,
        id: i64,
        message: String,
    },
}

/// A non-fatal finding while reading: the data were split or rows were dropped.
#[derive(Debug, Clone, PartialEq)]
pub enum ReadWarning {
    /// The time step between two rows was not [`DT`]; the episode was split.
    TimeGap {
        episode: i64,
        row: usize,
        t_before: f64,
        t_after: f64,
    },
    /// Rows with non-finite required values were dropped and the episode was split.
    NonFinite {
        episode: i64,
        first_row: usize,
        rows: usize,
        column: String,
    },
    /// A segment shorter than [`ReadOptions::min_samples`] was dropped.
    ShortSegment {
        episode: i64,
        first_row: usize,
        samples: usize,
    },
}

impl fmt::Display for ReadWarning {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            ReadWarning::TimeGap { episode, row, t_before, t_after } => write!(
                f,
                "episode {episode}: time gap at row {row} ({t_before} s -> {t_after} s); split there"
            ),
            ReadWarning::NonFinite { episode, first_row, rows, column } => write!(
                f,
                "episode {episode}: {rows} row(s) from row {first_row} have non-finite `{column}`; dropped and split there"
            ),
            ReadWarning::ShortSegment { episode, first_row, samples } => write!(
                f,
                "episode {episode}: segment from row {first_row} has only {samples} samples; skipped"
            ),
        }
    }
}

/// Options for [`read_episodes`].
#[derive(Debug, Clone)]
pub struct ReadOptions {
    /// Segments with fewer samples are dropped with a warning. Default 1.
    pub min_samples: usize,
}

impl Default for ReadOptions {
    fn default() -> Self {
        ReadOptions { min_samples: 1 }
    }
}

/// What [`read_episodes`] found.
#[derive(Debug, Clone, Default)]
pub struct ReadReport {
    /// Usable segments, in file order.
    pub episodes: Vec<Episode>,
    /// Every split, drop and skip, in file order.
    pub warnings: Vec<ReadWarning>,
    /// Data rows in the file.
    pub rows: usize,
}

struct Cols {
    id: usize,
    t: usize,
    split: usize,
    ctrl: [usize; 4],
    wind: [usize; 3],
    mask: usize,
    state: [usize; 12],
    obs: [usize; 12],
    extra: Vec<(usize, String)>,
}

fn parse_num(path: &Path, row: usize, col: &str, s: &str) -> Result<f64, EpisodeError> {
    s.trim()
        .parse::<f64>()
        .map_err(|_| EpisodeError::BadNumber {
            path: path.to_path_buf(),
            row,
            column: col.to_string(),
            value: s.to_string(),
        })
}

/// What a file type is, in words (for "not a regular file" errors).
pub fn file_kind(ft: &fs::FileType) -> &'static str {
    #[cfg(unix)]
    {
        use std::os::unix::fs::FileTypeExt;
        if ft.is_fifo() {
            return "a FIFO";
        }
        if ft.is_char_device() || ft.is_block_device() {
            return "a device";
        }
        if ft.is_socket() {
            return "a socket";
        }
    }
    if ft.is_dir() {
        "a folder"
    } else if ft.is_symlink() {
        "a symbolic link"
    } else if ft.is_file() {
        "a regular file"
    } else {
        "not a regular file"
    }
}

/// Reads a whole regular file of at most `max` bytes. The path is checked before it is
/// opened (a FIFO would block in `open`, a device never ends), and the open file again.
pub(crate) fn read_regular(path: &Path, max: u64) -> Result<Vec<u8>, EpisodeError> {
    use std::io::Read;
    let io = |e| EpisodeError::Io {
        path: path.into(),
        source: e,
    };
    let not_file = |ft: &fs::FileType| EpisodeError::NotAFile {
        path: path.into(),
        kind: file_kind(ft).into(),
    };
    let md = fs::metadata(path).map_err(io)?;
    if !md.is_file() {
        return Err(not_file(&md.file_type()));
    }
    let f = fs::File::open(path).map_err(io)?;
    let md = f.metadata().map_err(io)?;
    if !md.is_file() {
        return Err(not_file(&md.file_type()));
    }
    if md.len() > max {
        return Err(EpisodeError::TooLarge {
            path: path.into(),
            size: md.len(),
            max,
        });
    }
    let mut data = Vec::with_capacity(md.len() as usize);
    // `take` bounds a file that grows while it is read.
    f.take(max + 1).read_to_end(&mut data).map_err(io)?;
    if data.len() as u64 > max {
        return Err(EpisodeError::TooLarge {
            path: path.into(),
            size: data.len() as u64,
            max,
        });
    }
    Ok(data)
}

/// Reads every episode of one CSV file (see the module docs for what is split or dropped).
pub fn read_episodes(path: &Path, opts: &ReadOptions) -> Result<ReadReport, EpisodeError> {
    let data = read_regular(path, MAX_EPISODE_FILE_BYTES)?;
    let mut rdr = csv::ReaderBuilder::new()
        .has_headers(true)
        .from_reader(&data[..]);
    let csv_err = |e: csv::Error| EpisodeError::Csv {
        path: path.into(),
        message: e.to_string(),
    };
    let headers = rdr.headers().map_err(csv_err)?.clone();
    // A known column twice is an error (which one would count?); unknown ones are ignored.
    let mut index: HashMap<&str, usize> = HashMap::new();
    for (i, h) in headers.iter().enumerate() {
        if !(REQUIRED_COLUMNS.contains(&h) || is_known_extra(h)) {
            continue;
        }
        if index.insert(h, i).is_some() {
            return Err(EpisodeError::DuplicateColumn {
                path: path.into(),
                column: h.to_string(),
            });
        }
    }
    let missing: Vec<String> = REQUIRED_COLUMNS
        .iter()
        .filter(|c| !index.contains_key(*c))
        .map(|c| c.to_string())
        .collect();
    if !missing.is_empty() {
        return Err(EpisodeError::MissingColumns {
            path: path.into(),
            columns: missing,
        });
    }
    let col = |n: &str| index[n];
    let cols = Cols {
        id: col("episode_id"),
        t: col("t"),
        split: col("split"),
        ctrl: CONTROL_NAMES.map(col),
        wind: WIND_NAMES.map(col),
        mask: col("obs_mask"),
        state: STATE_NAMES.map(col),
        obs: OBS_NAMES.map(col),
        extra: headers
            .iter()
            .enumerate()
            .filter(|(_, h)| !REQUIRED_COLUMNS.contains(h) && is_known_extra(h))
            .map(|(i, h)| (i, h.to_string()))
            .collect(),
    };
    let stem = path
        .file_stem()
        .map(|s| s.to_string_lossy().into_owned())
        .unwrap_or_default();
    let mut report = ReadReport::default();
    let mut finished: std::collections::HashSet<i64> = Default::default();
    let mut cur_id: Option<i64> = None;
    let mut cur: Option<Episode> = None;
    let mut segment = 0usize;
    let mut seg_first_row = 0usize;
    // (first row, count, column) of a run of rows with non-finite required values.
    let mut bad_run: Option<(usize, usize, String)> = None;
    let mut rec = csv::StringRecord::new();
    let mut row = 0usize;
    let mut extra = Vec::with_capacity(cols.extra.len());

    let close = |ep: Option<Episode>, first_row: usize, report: &mut ReadReport| {
        if let Some(mut ep) = ep {
            // No observations at all: stored as none (see `Episode::obs`).
            if ep.obs_mask.iter().all(|&m| m == 0) && ep.obs.iter().flatten().all(|v| v.is_nan()) {
                ep.obs = Vec::new();
            }
            if ep.len() < opts.min_samples {
                report.warnings.push(ReadWarning::ShortSegment {
                    episode: ep.id,
                    first_row,
                    samples: ep.len(),
                });
            } else {
                report.episodes.push(ep);
            }
        }
    };
    let flush_bad = |bad: &mut Option<(usize, usize, String)>, id: i64, report: &mut ReadReport| {
        if let Some((first_row, rows, column)) = bad.take() {
            report.warnings.push(ReadWarning::NonFinite {
                episode: id,
                first_row,
                rows,
                column,
            });
        }
    };

    loop {
        match rdr.read_record(&mut rec) {
            Ok(true) => {}
            Ok(false) => break,
            Err(e) => return Err(csv_err(e)),
        }
        row += 1;
        let id_s = &rec[cols.id];
        let id = id_s
            .trim()
            .parse::<i64>()
            .map_err(|_| EpisodeError::BadNumber {
                path: path.into(),
                row,
                column: "episode_id".into(),
                value: id_s.to_string(),
            })?;
        let t = parse_num(path, row, "t", &rec[cols.t])?;
        let mut ctrl = [0.0; 4];
        for (k, &c) in cols.ctrl.iter().enumerate() {
            ctrl[k] = parse_num(path, row, CONTROL_NAMES[k], &rec[c])?;
        }
        let mut wind = [0.0; 3];
        for (k, &c) in cols.wind.iter().enumerate() {
            wind[k] = parse_num(path, row, WIND_NAMES[k], &rec[c])?;
        }
        let mask = parse_num(path, row, "obs_mask", &rec[cols.mask])?;
        let mut state = [0.0; 12];
        for (k, &c) in cols.state.iter().enumerate() {
            state[k] = parse_num(path, row, STATE_NAMES[k], &rec[c])?;
        }
        let mut obs = [0.0; 12];
        for (k, &c) in cols.obs.iter().enumerate() {
            obs[k] = parse_num(path, row, OBS_NAMES[k], &rec[c])?;
        }
        extra.clear();
        for (c, name) in &cols.extra {
            extra.push(parse_num(path, row, name, &rec[*c])?);
        }

        // A new episode id closes the current one.
        if cur_id != Some(id) {
            if let Some(prev) = cur_id {
                flush_bad(&mut bad_run, prev, &mut report);
                close(cur.take(), seg_first_row, &mut report);
                finished.insert(prev);
            }
            if finished.contains(&id) {
                return Err(EpisodeError::InterleavedEpisode {
                    path: path.into(),
                    row,
                    id,
                });
            }
            cur_id = Some(id);
            segment = 0;
        }

        // Non-finite required values: drop the row, split the episode.
        let bad_col = if !t.is_finite() {
            Some("t")
        } else if let Some(k) = ctrl.iter().position(|v| !v.is_finite()) {
            Some(CONTROL_NAMES[k])
        } else if let Some(k) = wind.iter().position(|v| !v.is_finite()) {
            Some(WIND_NAMES[k])
        } else if let Some(k) = state.iter().position(|v| !v.is_finite()) {
            Some(STATE_NAMES[k])
        } else if !mask.is_finite() {
            Some("obs_mask")
        } else {
            None
        };
        if let Some(c) = bad_col {
            match bad_run.as_mut() {
                Some((_, n, _)) => *n += 1,
                None => bad_run = Some((row, 1, c.to_string())),
            }
            if cur.is_some() {
                close(cur.take(), seg_first_row, &mut report);
                segment += 1;
            }
            continue;
        }
        flush_bad(&mut bad_run, id, &mut report);
        check_angles(path, row, &state)?;

        // Time steps: backwards is an error, a gap splits.
        if let Some(e) = cur.as_ref() {
            let prev = *e.t.last().expect("segments are never empty");
            if t <= prev {
                return Err(EpisodeError::NonIncreasingTime {
                    path: path.into(),
                    row,
                    id,
                    t,
                    prev,
                });
            }
            if (t - prev - DT).abs() > DT_TOLERANCE {
                report.warnings.push(ReadWarning::TimeGap {
                    episode: id,
                    row,
                    t_before: prev,
                    t_after: t,
                });
                close(cur.take(), seg_first_row, &mut report);
                segment += 1;
            }
        }
        let ep = cur.get_or_insert_with(|| {
            seg_first_row = row;
            Episode {
                id,
                split: rec[cols.split].to_string(),
                name: if segment == 0 {
                    format!("{stem}#{id}")
                } else {
                    format!("{stem}#{id}.{segment}")
                },
                extra_names: cols.extra.iter().map(|(_, n)| n.clone()).collect(),
                ..Default::default()
            }
        });
        ep.t.push(t);
        ep.controls.push(ctrl);
        ep.wind.push(wind);
        ep.obs_mask.push(if mask != 0.0 { 1 } else { 0 });
        ep.state.push(state);
        ep.obs.push(obs);
        ep.extra.extend_from_slice(&extra);
    }
    if let Some(id) = cur_id {
        flush_bad(&mut bad_run, id, &mut report);
    }
    close(cur.take(), seg_first_row, &mut report);
    report.rows = row;
    if report.episodes.is_empty() {
        let reason = if row == 0 {
            "no data rows".to_string()
        } else {
            format!(
                "{} row(s), none usable: {}",
                row,
                report
                    .warnings
                    .iter()
                    .map(|w| w.to_string())
                    .collect::<Vec<_>>()
                    .join("; ")
            )
        };
        return Err(EpisodeError::Empty {
            path: path.into(),
            reason,
        });
    }
    Ok(report)
}

/// Refuses an angle state outside its wrapped range (finite values only reach here).
fn check_angles(path: &Path, row: usize, state: &[f64; 12]) -> Result<(), EpisodeError> {
    use std::f64::consts::{FRAC_PI_2, PI};
    let tol = ANGLE_TOLERANCE;
    for (k, lo, hi, range) in [
        (6, -PI, PI, "(-pi, pi]"),
        (7, -FRAC_PI_2, FRAC_PI_2, "[-pi/2, pi/2]"),
        (8, -PI, PI, "(-pi, pi]"),
    ] {
        let v = state[k];
        if v < lo - tol || v > hi + tol {
            return Err(EpisodeError::AngleOutOfRange {
                path: path.into(),
                row,
                column: STATE_NAMES[k].into(),
                value: v,
                range: format!("{range} by more than {tol} rad"),
            });
        }
    }
    Ok(())
}

fn fmt_f64(v: f64, out: &mut String) {
    if v.is_nan() {
        out.push_str("nan");
    } else if v.is_infinite() {
        out.push_str(if v > 0.0 { "inf" } else { "-inf" });
    } else {
        push_display(zmij::Buffer::new().format_finite(v), out);
    }
}

/// Appends a finite number printed by `zmij` (shortest round-trip digits, possibly with
/// an exponent, e.g. `1.5e-7`) in the layout of Rust's `{}` for `f64` (positional, no
/// exponent, no trailing `.0`). The digits are those of Python's `repr`; they equal
/// `{}`'s except that an exact tie in the last digit rounds to even, as in Python. It is
/// several times faster than `{}`, which matters when the importer writes hundreds of
/// thousands of values.
fn push_display(s: &str, out: &mut String) {
    // zmij writes a lowercase `e` only
    if !s.as_bytes().contains(&b'e') {
        // Positional already: only a trailing ".0" differs from `{}`.
        out.push_str(s.strip_suffix(".0").unwrap_or(s));
        return;
    }
    let (neg, s) = match s.strip_prefix('-') {
        Some(rest) => (true, rest),
        None => (false, s),
    };
    let (mant, exp) = s.split_once(['e', 'E']).unwrap_or((s, "0"));
    let exp = exp.parse::<i32>().unwrap_or(0);
    let (int, frac) = mant.split_once('.').unwrap_or((mant, ""));
    // The significant digits, and the decimal point after `point` of them.
    let all: String = int.chars().chain(frac.chars()).collect();
    let lead = all.len() - all.trim_start_matches('0').len();
    let digits = all.trim_start_matches('0').trim_end_matches('0');
    let point = int.len() as i32 + exp - lead as i32;
    if neg {
        out.push('-');
    }
    let n = digits.len() as i32;
    if digits.is_empty() {
        out.push('0');
    } else if point <= 0 {
        out.push_str("0.");
        out.extend(std::iter::repeat_n('0', (-point) as usize));
        out.push_str(digits);
    } else if point >= n {
        out.push_str(digits);
        out.extend(std::iter::repeat_n('0', (point - n) as usize));
    } else {
        out.push_str(&digits[..point as usize]);
        out.push('.');
        out.push_str(&digits[point as usize..]);
    }
}

/// Rows per block when writing; with more than one block, two are formatted at a time
/// on two threads (formatting numbers is most of a write).
const WRITE_BLOCK_ROWS: usize = 8192;

/// Appends row `i` of `e` as one CSV line; `id` is `e.id` as text.
fn push_row(e: &Episode, id: &str, i: usize, line: &mut String) {
    // room for the longest numbers: no growth check has to move the block mid-row
    line.reserve(64 + 25 * (32 + e.extra_names.len()));
    line.push_str(id);
    line.push(',');
    fmt_f64(e.t[i], line);
    line.push(',');
    line.push_str(&e.split);
    for v in e.controls[i].iter().chain(e.wind[i].iter()) {
        line.push(',');
        fmt_f64(*v, line);
    }
    line.push(',');
    line.push_str(if e.obs_mask[i] != 0 { "1" } else { "0" });
    for v in &e.state[i] {
        line.push(',');
        fmt_f64(*v, line);
    }
    match e.obs.get(i) {
        Some(obs) => {
            for v in obs {
                line.push(',');
                fmt_f64(*v, line);
            }
        }
        None => {
            for _ in OBS_NAMES {
                line.push(',');
                fmt_f64(f64::NAN, line);
            }
        }
    }
    for v in e.extra_row(i) {
        line.push(',');
        fmt_f64(*v, line);
    }
    line.push('\n');
}

/// Writes episodes to `path` atomically (a fresh temporary sibling, then rename; see [`crate::atomic`]). All episodes must share
/// the same further columns.
pub fn write_episodes(path: &Path, episodes: &[Episode]) -> Result<(), EpisodeError> {
    write_episodes_threads(path, episodes, 2)
}

/// [`write_episodes`] formatting on at most `threads` threads (1 or 2); the bytes written
/// do not depend on it.
pub fn write_episodes_threads(
    path: &Path,
    episodes: &[Episode],
    threads: usize,
) -> Result<(), EpisodeError> {
    let extra_names: &[String] = episodes.first().map(|e| &e.extra_names[..]).unwrap_or(&[]);
    for e in episodes {
        let n = e.t.len();
        let ok = e.controls.len() == n
            && e.wind.len() == n
            && e.obs_mask.len() == n
            && e.state.len() == n
            && (e.obs.len() == n || (e.obs.is_empty() && e.obs_mask.iter().all(|&m| m == 0)))
            && e.extra.len() == n * e.extra_names.len();
        if !ok || e.extra_names != extra_names {
            return Err(EpisodeError::Inconsistent {
                path: path.into(),
                id: e.id,
                message: "column lengths or further-column names differ".into(),
            });
        }
        if e.split.contains(',') || e.split.contains('\n') {
            return Err(EpisodeError::Inconsistent {
                path: path.into(),
                id: e.id,
                message: "split label contains a comma or newline".into(),
            });
        }
    }
    let mut line = REQUIRED_COLUMNS.join(",");
    for n in extra_names {
        line.push(',');
        line.push_str(n);
    }
    line.push('\n');
    // Blocks of rows, formatted two at a time on two threads when there are several.
    let blocks: Vec<(&Episode, usize, usize)> = episodes
        .iter()
        .flat_map(|e| {
            (0..e.t.len())
                .step_by(WRITE_BLOCK_ROWS)
                .map(move |lo| (e, lo, (lo + WRITE_BLOCK_ROWS).min(e.t.len())))
        })
        .collect();
    let format = |(e, lo, hi): (&Episode, usize, usize), out: &mut String| {
        out.clear();
        let id = e.id.to_string();
        for i in lo..hi {
            push_row(e, &id, i, out);
        }
    };
    write_atomic_with(path, |w| {
        w.write_all(line.as_bytes())?;
        let (mut a, mut b) = (String::new(), String::new());
        for pair in blocks.chunks(if threads > 1 { 2 } else { 1 }) {
            if let [first, second] = pair {
                std::thread::scope(|sc| {
                    let h = sc.spawn(|| format(*second, &mut b));
                    format(*first, &mut a);
                    h.join().unwrap_or_else(|e| std::panic::resume_unwind(e));
                });
                w.write_all(a.as_bytes())?;
                w.write_all(b.as_bytes())?;
            } else {
                format(pair[0], &mut a);
                w.write_all(a.as_bytes())?;
            }
        }
        Ok(())
    })
    .map_err(|e| EpisodeError::Io {
        path: e.path,
        source: e.source,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    fn episode(id: i64, n: usize, t0: f64) -> Episode {
        Episode {
            id,
            split: "id_test".into(),
            name: String::new(),
            t: (0..n).map(|k| t0 + k as f64 * DT).collect(),
            controls: (0..n)
                .map(|k| [0.1, -0.2, 0.0, 0.6 + k as f64 * 1e-3])
                .collect(),
            wind: vec![[0.5, -0.25, 0.0]; n],
            obs_mask: vec![1; n],
            state: (0..n)
                .map(|k| {
                    let mut s = [0.0; 12];
                    for (j, v) in s.iter_mut().enumerate() {
                        *v = (j as f64 + 1.0) * 0.1 + k as f64 * 1e-2 + 1.0 / 3.0;
                    }
                    s
                })
                .collect(),
            obs: vec![[f64::NAN; 12]; n],
            extra_names: vec!["pn_direct".into()],
            extra: (0..n).map(|k| k as f64).collect(),
        }
    }

    /// Formatting blocks on two threads writes the same bytes as one thread, with
    /// episodes shorter than, equal to and longer than a block.
    #[test]
    fn two_thread_write_gives_the_same_bytes_as_one() {
        let dir = tempfile::tempdir().unwrap();
        let n = WRITE_BLOCK_ROWS;
        let eps = vec![
            episode(1, 5, 0.0),
            episode(2, n, 10.0),
            episode(3, 2 * n + 17, 1000.0),
            episode(4, n - 1, 5000.0),
        ];
        let (p1, p2) = (dir.path().join("one.csv"), dir.path().join("two.csv"));
        write_episodes_threads(&p1, &eps, 1).unwrap();
        write_episodes_threads(&p2, &eps, 2).unwrap();
        let (a, b) = (fs::read(&p1).unwrap(), fs::read(&p2).unwrap());
        assert_eq!(a.len(), b.len());
        assert!(a == b);
        let rows = a.iter().filter(|&&c| c == b'\n').count();
        assert_eq!(rows, 1 + eps.iter().map(|e| e.len()).sum::<usize>());
    }

    #[test]
    fn fast_number_text_equals_rust_display() {
        // The writer's formatter must give exactly the bytes of `{}` (the documented format).
        let mut x: u64 = 0x9e37_79b9_7f4a_7c15;
        let mut vals = vec![
            0.0,
            -0.0,
            1.0,
            -1.0,
            0.1,
            1e-7,
            1.5e-300,
            1e21,
            1e22,
            123456789.0,
            5e-324,
            f64::MAX,
            f64::MIN_POSITIVE,
            0.02,
            12.74,
            405.456_008_911_132_87,
            -27.251,
        ];
        for _ in 0..200_000 {
            x ^= x << 13;
            x ^= x >> 7;
            x ^= x << 17;
            vals.push(f64::from_bits(x));
            vals.push(f32::from_bits(x as u32) as f64);
            vals.push((x % 2_000_000) as f64 * 0.02 - 20_000.0);
        }
        let mut ties = 0;
        for v in vals.into_iter().filter(|v| v.is_finite()) {
            let mut fast = String::new();
            fmt_f64(v, &mut fast);
            let std = format!("{v}");
            // Same value back, same (shortest) length, same layout; only an exact tie in
            // the last digit may round the other way (Python's repr rounds such ties to
            // even, as zmij does; Rust's `{}` rounds them up).
            assert_eq!(
                fast.parse::<f64>().unwrap().to_bits(),
                v.to_bits(),
                "{fast} for {std}"
            );
            assert_eq!(fast.len(), std.len(), "{fast} vs {std}");
            if fast != std {
                assert_eq!(
                    fast[..fast.len() - 1],
                    std[..std.len() - 1],
                    "{fast} vs {std}"
                );
                ties += 1;
            }
        }
        assert!(ties < 2000, "{ties} last-digit ties");
    }

    #[test]
    fn write_then_read_round_trips_exactly() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("eps.csv");
        let eps = vec![episode(3, 10, 0.0), episode(4, 5, 100.0)];
        write_episodes(&path, &eps).unwrap();
        let rep = read_episodes(&path, &ReadOptions::default()).unwrap();
        assert!(rep.warnings.is_empty());
        assert_eq!(rep.episodes.len(), 2);
        for (a, b) in rep.episodes.iter().zip(&eps) {
            assert_eq!(a.t, b.t);
            assert_eq!(a.state, b.state);
            assert_eq!(a.controls, b.controls);
            assert_eq!(a.extra, b.extra);
            assert!(a.obs[0][0].is_nan());
        }
        assert_eq!(rep.episodes[0].name, "eps#3");
        assert!(!dir.path().join("eps.csv.tmp").exists());
    }

    /// An episode without observations (what the importer makes) is written with NaN
    /// observations and read back as one without; one claiming a masked observation it
    /// does not hold is refused.
    #[test]
    fn episode_without_observations_round_trips() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("noobs.csv");
        let mut e = episode(7, 12, 0.0);
        e.obs = Vec::new();
        e.obs_mask = vec![0; 12];
        write_episodes(&path, std::slice::from_ref(&e)).unwrap();
        let text = fs::read_to_string(&path).unwrap();
        assert!(text
            .lines()
            .nth(1)
            .unwrap()
            .contains(",nan,nan,nan,nan,nan,nan,nan,nan,nan,nan,nan,nan,0"));
        let rep = read_episodes(&path, &ReadOptions::default()).unwrap();
        let mut back = rep.episodes[0].clone();
        back.name.clear();
        assert_eq!(back, e);
        assert!(back.obs_row(3).iter().all(|v| v.is_nan()));
        assert_eq!(back.extra_row(3), &[3.0]);
        e.obs_mask[5] = 1;
        assert!(matches!(
            write_episodes(&path, &[e]),
            Err(EpisodeError::Inconsistent { .. })
        ));
    }

    #[test]
    fn missing_column_is_named() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("bad.csv");
        std::fs::write(&path, "episode_id,t,split\n0,0,id_test\n").unwrap();
        let err = read_episodes(&path, &ReadOptions::default())
            .unwrap_err()
            .to_string();
        assert!(
            err.contains("bad.csv") && err.contains("ctrl_elevator"),
            "{err}"
        );
    }

    #[test]
    fn time_gap_splits_and_is_reported() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("gap.csv");
        let mut e = episode(1, 20, 0.0);
        for k in 10..20 {
            e.t[k] += 1.0;
        }
        write_episodes(&path, &[e]).unwrap();
        let rep = read_episodes(&path, &ReadOptions::default()).unwrap();
        assert_eq!(rep.episodes.len(), 2);
        assert_eq!(rep.episodes[1].name, "gap#1.1");
        assert!(matches!(
            rep.warnings[0],
            ReadWarning::TimeGap { row: 11, .. }
        ));
    }

    #[test]
    fn nan_state_rows_are_dropped_split_and_reported() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("nan.csv");
        let mut e = episode(2, 30, 0.0);
        e.state[10][4] = f64::NAN;
        e.state[11][4] = f64::NAN;
        write_episodes(&path, &[e, episode(5, 4, 0.0)]).unwrap();
        let rep = read_episodes(&path, &ReadOptions { min_samples: 5 }).unwrap();
        // 10 good rows, 2 dropped (a gap follows them too), 18 good rows; episode 5 too short.
        assert_eq!(rep.episodes.len(), 2);
        assert_eq!(rep.episodes[0].len(), 10);
        assert_eq!(rep.episodes[1].len(), 18);
        assert!(rep
            .warnings
            .iter()
            .any(|w| matches!(w, ReadWarning::NonFinite { rows: 2, column, .. } if column == "q")));
        assert!(rep
            .warnings
            .iter()
            .any(|w| matches!(w, ReadWarning::ShortSegment { episode: 5, .. })));
    }

    #[test]
    fn bad_number_and_backwards_time_are_errors() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("e.csv");
        write_episodes(&path, &[episode(1, 3, 0.0)]).unwrap();
        let text =
            std::fs::read_to_string(&path)
                .unwrap()
                .replacen("0.02,id_test", "abc,id_test", 1);
        std::fs::write(&path, text).unwrap();
        let err = read_episodes(&path, &ReadOptions::default())
            .unwrap_err()
            .to_string();
        assert!(err.contains("row 2") && err.contains("`t`"), "{err}");
        let mut e = episode(1, 3, 0.0);
        e.t[2] = 0.0;
        write_episodes(&path, &[e]).unwrap();
        assert!(matches!(
            read_episodes(&path, &ReadOptions::default()),
            Err(EpisodeError::NonIncreasingTime { .. })
        ));
    }

    /// Issue 20 item 8: an unknown further column is ignored unread (a text value is no
    /// error, nothing is stored); the documented ones (`pn_direct`, `pred_<state>`) are kept.
    #[test]
    fn unknown_extra_text_column_is_ignored_and_known_extras_are_kept() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("x.csv");
        write_episodes(&path, &[episode(1, 4, 0.0)]).unwrap();
        let text = std::fs::read_to_string(&path).unwrap();
        let mut out = String::new();
        for (i, l) in text.lines().enumerate() {
            out.push_str(l);
            out.push_str(if i == 0 {
                ",note,pred_u\n"
            } else {
                ",hello,1.5\n"
            });
        }
        std::fs::write(&path, out).unwrap();
        let rep = read_episodes(&path, &ReadOptions::default()).unwrap();
        let e = &rep.episodes[0];
        assert_eq!(e.extra_names, vec!["pn_direct", "pred_u"]);
        assert_eq!(e.extra_row(2), &[2.0, 1.5]);
        assert!(e.extra_column("note").is_none());
    }

    /// Issue 20 item 9: a known column twice in the header is an error naming it; an
    /// unknown one twice is ignored like any unknown column.
    #[test]
    fn duplicate_known_column_is_an_error_naming_it() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("d.csv");
        write_episodes(&path, &[episode(1, 4, 0.0)]).unwrap();
        let text = std::fs::read_to_string(&path).unwrap();
        let dup = |extra_head: &str, extra_cell: &str| {
            let mut out = String::new();
            for (i, l) in text.lines().enumerate() {
                out.push_str(l);
                out.push_str(if i == 0 { extra_head } else { extra_cell });
                out.push('\n');
            }
            std::fs::write(&path, out).unwrap();
            read_episodes(&path, &ReadOptions::default())
        };
        let err = dup(",psi", ",0.1").unwrap_err();
        assert!(
            matches!(&err, EpisodeError::DuplicateColumn { column, .. } if column == "psi"),
            "{err}"
        );
        assert!(
            err.to_string().contains("`psi` appears more than once"),
            "{err}"
        );
        assert!(dup(",zz,zz", ",a,b").is_ok());
    }

    /// Issue 20 "Also": an angle far outside its wrapped range (psi = 1e300) is refused
    /// naming file, row and column; one within ANGLE_TOLERANCE of pi is accepted.
    #[test]
    fn angle_far_outside_wrapped_range_is_refused_naming_row_and_column() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("a.csv");
        let mut e = episode(1, 5, 0.0);
        e.state[3][8] = 1e300;
        write_episodes(&path, &[e]).unwrap();
        let err = read_episodes(&path, &ReadOptions::default())
            .unwrap_err()
            .to_string();
        assert!(
            err.contains("a.csv") && err.contains("row 4") && err.contains("`psi`"),
            "{err}"
        );
        let mut e = episode(1, 5, 0.0);
        e.state[3][8] = std::f64::consts::PI + 0.5 * ANGLE_TOLERANCE;
        e.state[2][6] = -std::f64::consts::PI;
        write_episodes(&path, &[e]).unwrap();
        assert!(read_episodes(&path, &ReadOptions::default()).is_ok());
    }

    /// Issue 20 item 7: a FIFO, a folder or a symlink to /dev/zero is refused up front
    /// (no hang in open, no unbounded read).
    #[cfg(unix)]
    #[test]
    fn non_regular_episode_input_is_refused_up_front() {
        let dir = tempfile::tempdir().unwrap();
        let fifo = dir.path().join("f.csv");
        let ok = std::process::Command::new("mkfifo")
            .arg(&fifo)
            .status()
            .map(|s| s.success())
            .unwrap_or(false);
        if ok {
            let err = read_episodes(&fifo, &ReadOptions::default()).unwrap_err();
            assert!(
                err.to_string().contains("not a regular file (a FIFO)"),
                "{err}"
            );
        }
        let zero = dir.path().join("z.csv");
        std::os::unix::fs::symlink("/dev/zero", &zero).unwrap();
        let err = read_episodes(&zero, &ReadOptions::default()).unwrap_err();
        assert!(err.to_string().contains("a device"), "{err}");
        let err = read_episodes(dir.path(), &ReadOptions::default()).unwrap_err();
        assert!(err.to_string().contains("a folder"), "{err}");
    }
}
