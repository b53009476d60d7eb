//! The file-format layer: a `.ulg` file or a `ulog2csv` folder becomes a [`Log`] of
//! plain topic tables (microsecond timestamps plus the requested fields, read as `f64`),
//! initial parameters, info strings and a completeness report. Nothing here knows what
//! a topic means; that is [`crate::meaning`].

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use crate::{Completeness, ImportError};

pub mod csv_folder;
pub mod ulog;

/// One topic to read and the flattened field names wanted from it (`q[0]`, `x`, ...).
/// Fields the log lacks are simply absent from the resulting [`TopicData`].
#[derive(Debug, Clone, Copy)]
pub struct TopicRequest {
    /// Topic name as logged, e.g. `vehicle_attitude`.
    pub topic: &'static str,
    /// Flattened field names as pyulog names them.
    pub fields: &'static [&'static str],
}

/// Which reader produced a [`Log`].
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum LogFormat {
    /// A binary PX4 ULog file.
    Ulog,
    /// A folder of pyulog `ulog2csv` CSVs.
    Ulog2Csv,
}

/// The samples of one topic instance, in file order (not sorted).
#[derive(Debug, Clone, PartialEq)]
pub struct TopicData {
    /// Topic name.
    pub topic: String,
    /// Multi-instance id.
    pub instance: u8,
    /// `timestamp` field, microseconds.
    pub timestamp: Vec<u64>,
    /// Names of the decoded fields (the requested ones the log has), parallel to `columns`.
    pub fields: Vec<String>,
    /// One column per field, one value per message.
    pub columns: Vec<Column>,
}

/// The values of one field. Fields that `f32` holds exactly (float32, bool and integers
/// of up to 16 bits: nearly every field PX4 logs) are kept at 4 bytes a value, the rest
/// (doubles, wider integers) at 8: decoded memory is most of an import's memory.
#[derive(Debug, Clone, PartialEq)]
pub enum Column {
    /// Stored as `f32`, exactly.
    F32(Vec<f32>),
    /// Stored as `f64`.
    F64(Vec<f64>),
}

impl Column {
    /// All values.
    pub fn values(&self) -> Values<'_> {
        match self {
            Column::F32(v) => Values::F32(v),
            Column::F64(v) => Values::F64(v),
        }
    }
    /// Appends a value (rounded to `f32` in an `F32` column).
    pub fn push(&mut self, v: f64) {
        match self {
            Column::F32(c) => c.push(v as f32),
            Column::F64(c) => c.push(v),
        }
    }
    /// Gives back unused reserved capacity.
    pub fn shrink_to_fit(&mut self) {
        match self {
            Column::F32(c) => c.shrink_to_fit(),
            Column::F64(c) => c.shrink_to_fit(),
        }
    }
}

/// A borrowed column, or a range of one, read as `f64`.
#[derive(Debug, Clone, Copy)]
pub enum Values<'a> {
    /// Of an `f32` column.
    F32(&'a [f32]),
    /// Of an `f64` column.
    F64(&'a [f64]),
}

impl<'a> Values<'a> {
    /// Value `i`.
    #[inline]
    pub fn get(self, i: usize) -> f64 {
        match self {
            Values::F32(v) => v[i] as f64,
            Values::F64(v) => v[i],
        }
    }
    /// Number of values.
    pub fn len(self) -> usize {
        match self {
            Values::F32(v) => v.len(),
            Values::F64(v) => v.len(),
        }
    }
    /// True when there are none.
    pub fn is_empty(self) -> bool {
        self.len() == 0
    }
    /// Values `r`.
    pub fn slice(self, r: std::ops::Range<usize>) -> Values<'a> {
        match self {
            Values::F32(v) => Values::F32(&v[r]),
            Values::F64(v) => Values::F64(&v[r]),
        }
    }
    /// The values in order.
    pub fn iter(self) -> impl Iterator<Item = f64> + 'a {
        (0..self.len()).map(move |i| self.get(i))
    }
    /// An owned copy, stored as the column it borrows from.
    pub fn to_column(self) -> Column {
        match self {
            Values::F32(v) => Column::F32(v.to_vec()),
            Values::F64(v) => Column::F64(v.to_vec()),
        }
    }
    /// True when some value equals `x`.
    pub fn contains(self, x: f64) -> bool {
        self.iter().any(|v| v == x)
    }
}

impl TopicData {
    /// The column of a field, if the log has it.
    pub fn column(&self, field: &str) -> Option<Values<'_>> {
        self.fields
            .iter()
            .position(|f| f == field)
            .map(|k| self.columns[k].values())
    }
    /// Number of messages.
    pub fn len(&self) -> usize {
        self.timestamp.len()
    }
    /// True when no message was read.
    pub fn is_empty(&self) -> bool {
        self.timestamp.is_empty()
    }
}

/// Everything the format layer read from one input.
#[derive(Debug, Clone)]
pub struct Log {
    /// The input path.
    pub path: PathBuf,
    /// Which reader.
    pub format: LogFormat,
    /// Size of the input in bytes (sum of the CSVs for a folder).
    pub bytes: u64,
    /// Initial parameter values (int32 parameters as exact integers).
    pub params: BTreeMap<String, f64>,
    /// Parameters changed during the log: (timestamp µs if known, name, value).
    pub param_changes: Vec<(String, f64)>,
    /// Info key/values (`sys_name`, `ver_sw`, `ver_sw_release` as decimal...).
    pub info: BTreeMap<String, String>,
    /// Requested topics found, one entry per (topic, instance), ordered by name then instance.
    pub topics: Vec<TopicData>,
    /// Every topic name the log subscribes (requested or not), sorted, deduplicated.
    pub all_topics: Vec<String>,
    /// Dropout records (ULog `O`).
    pub dropouts: usize,
    /// Total milliseconds of the dropouts.
    pub dropout_ms: u64,
    /// Complete or truncated at byte N.
    pub completeness: Completeness,
    /// Non-fatal findings of the format layer.
    pub warnings: Vec<String>,
}

impl Log {
    /// The data of `topic` instance `instance`, if read.
    pub fn topic(&self, topic: &str, instance: u8) -> Option<&TopicData> {
        self.topics
            .iter()
            .find(|t| t.topic == topic && t.instance == instance)
    }
    /// All instances of `topic`, lowest instance first.
    pub fn instances(&self, topic: &str) -> Vec<&TopicData> {
        self.topics.iter().filter(|t| t.topic == topic).collect()
    }
    /// The first instance of `topic` that has messages.
    pub fn first(&self, topic: &str) -> Option<&TopicData> {
        self.topics
            .iter()
            .find(|t| t.topic == topic && !t.is_empty())
    }
    /// A parameter's initial value.
    pub fn param(&self, name: &str) -> Option<f64> {
        self.params.get(name).copied()
    }
    /// The PX4 software version: the info `ver_sw_release` (`0xMMmmppTT`) as
    /// `vMM.mm.pp` plus the release type unless final (`dev`, `alpha`, `beta`, `rc`, with
    /// the type byte), else the `ver_sw` string (a git hash), else `None`.
    pub fn px4_version(&self) -> Option<String> {
        self.info
            .get("ver_sw_release")
            .and_then(|v| v.parse::<u32>().ok())
            .map(|v| {
                let kind = match v & 0xff {
                    0xff => "".to_string(),
                    t if t >= 0xc0 => format!(" rc ({t:#x})"),
                    t if t >= 0x80 => format!(" beta ({t:#x})"),
                    t if t >= 0x40 => format!(" alpha ({t:#x})"),
                    t => format!(" dev ({t:#x})"),
                };
                format!(
                    "v{}.{}.{}{kind}",
                    v >> 24,
                    (v >> 16) & 0xff,
                    (v >> 8) & 0xff
                )
            })
            .or_else(|| self.info.get("ver_sw").cloned())
    }
}

/// Reads `path`: a regular file is parsed as ULog, a folder as `ulog2csv` output.
pub fn read_path(path: &Path, requests: &[TopicRequest]) -> Result<Log, ImportError> {
    read_path_narrowed(path, requests, None, false)
}

/// [`read_path`]; a ULog file decodes only the fields `narrow` keeps (a folder's CSVs
/// are read in full); `read_ahead` lets a large ULog be read on a second thread.
pub(crate) fn read_path_narrowed(
    path: &Path,
    requests: &[TopicRequest],
    narrow: Option<ulog::Narrow>,
    read_ahead: bool,
) -> Result<Log, ImportError> {
    let meta = std::fs::metadata(path).map_err(|e| ImportError::Io {
        path: path.to_path_buf(),
        source: e,
    })?;
    if meta.is_dir() {
        csv_folder::read_folder(path, requests)
    } else {
        ulog::read_file_narrowed(path, requests, narrow, read_ahead)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// `ver_sw_release` is `0xMMmmppTT`; without it, `ver_sw` as is.
    #[test]
    fn px4_version_decodes_ver_sw_release() {
        let log = |info: &[(&str, &str)]| Log {
            path: PathBuf::from("x.ulg"),
            format: LogFormat::Ulog,
            bytes: 0,
            params: BTreeMap::new(),
            param_changes: Vec::new(),
            info: info
                .iter()
                .map(|(k, v)| (k.to_string(), v.to_string()))
                .collect(),
            topics: Vec::new(),
            all_topics: Vec::new(),
            dropouts: 0,
            dropout_ms: 0,
            completeness: Completeness::Complete,
            warnings: Vec::new(),
        };
        let release = |v: u32| log(&[("ver_sw_release", &v.to_string()), ("ver_sw", "abc")]);
        assert_eq!(release(0x010f_02ff).px4_version().unwrap(), "v1.15.2");
        assert_eq!(
            release(0x0111_00c0).px4_version().unwrap(),
            "v1.17.0 rc (0xc0)"
        );
        assert_eq!(
            release(0x010e_0080).px4_version().unwrap(),
            "v1.14.0 beta (0x80)"
        );
        assert_eq!(
            release(0x010d_0040).px4_version().unwrap(),
            "v1.13.0 alpha (0x40)"
        );
        assert_eq!(
            release(0x0106_0000).px4_version().unwrap(),
            "v1.6.0 dev (0x0)"
        );
        assert_eq!(log(&[("ver_sw", "abc")]).px4_version().unwrap(), "abc");
        assert_eq!(log(&[]).px4_version(), None);
    }
}
