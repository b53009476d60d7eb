//! ULog reader: frames the file record by record and hands each whole record to the
//! `px4-ulog` crate's stream parser (PX4's own Rust parser), decoding only the requested
//! fields of the requested topics.
//!
//! The framing here is only the 3-byte record header (`u16` size, `u8` type). Doing it
//! ourselves gives the exact byte offset where a truncated or corrupt file stops, lets
//! appended-data sections be followed, and lets each record be checked before the
//! parser sees it: px4-ulog 0.6.1 indexes short `A` and `P` records without a length
//! check (a panic on crafted input) and flattens message formats without a size limit,
//! so those records are validated first ([`guard_record`], [`FormatBudget`]).
//! The file is memory-mapped; memory use is the decoded columns of the requested
//! topics, not the file size.

use std::collections::{BTreeMap, BTreeSet, HashMap};
use std::fs::File;
use std::path::Path;

use px4_ulog::stream_parser::model::{
    DataMessage, DropoutMessage, FlattenedFieldType, InfoMessage, LogStage, ParameterMessage,
};
use px4_ulog::stream_parser::LogParser;

use super::{Log, LogFormat, TopicData, TopicRequest};
use crate::{Completeness, ImportError};

/// The 7 magic bytes of a ULog header ("ULog", 0x01, 0x12, 0x35).
pub const MAGIC: [u8; 7] = [0x55, 0x4c, 0x6f, 0x67, 0x01, 0x12, 0x35];
/// Header length: magic, version byte, start timestamp.
pub const HEADER_LEN: usize = 16;
/// Upper bound on the flattened fields of all message formats together. A real PX4 log
/// has some 10^4; px4-ulog builds a named entry for each, so this bounds its memory.
pub const MAX_FLATTENED_FIELDS: u64 = 1 << 19;

/// Reads a ULog file (memory-mapped).
pub fn read_file(path: &Path, requests: &[TopicRequest]) -> Result<Log, ImportError> {
    let io = |e| ImportError::Io { path: path.to_path_buf(), source: e };
    let file = File::open(path).map_err(io)?;
    let len = file.metadata().map_err(io)?.len();
    if len < HEADER_LEN as u64 {
        return Err(ImportError::NotALog {
            path: path.into(),
            reason: format!("{len} bytes, shorter than the 16-byte ULog header"),
        });
    }
    // SAFETY: the map is read-only and lives only inside this call. If another process
    // truncates the file meanwhile the OS may raise SIGBUS; logs are not written to
    // while being imported.
    let map = unsafe { memmap2::Mmap::map(&file) }.map_err(io)?;
    read_bytes(path, &map, requests)
}

/// Outcome of framing a byte buffer without decoding ([`frame_only`]).
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct FrameStats {
    /// Whole records framed.
    pub records: u64,
    /// Of them, data (`D`) records.
    pub data_records: u64,
    /// Offset just past the last whole record.
    pub end: u64,
}

/// Frames a ULog buffer (header + records) without decoding anything: the cost floor of
/// any reader. Used by the benchmark.
pub fn frame_only(bytes: &[u8]) -> FrameStats {
    let mut st = FrameStats { records: 0, data_records: 0, end: 0 };
    if bytes.len() < HEADER_LEN || bytes[..7] != MAGIC {
        return st;
    }
    let mut pos = HEADER_LEN;
    while pos + 3 <= bytes.len() {
        let size = u16::from_le_bytes([bytes[pos], bytes[pos + 1]]) as usize;
        let end = pos + 3 + size;
        if end > bytes.len() {
            break;
        }
        st.records += 1;
        st.data_records += (bytes[pos + 2] == b'D') as u64;
        pos = end;
    }
    st.end = pos as u64;
    st
}

/// How one field is stored in a data record.
#[derive(Debug, Clone, Copy)]
enum Kind {
    I8,
    U8,
    I16,
    U16,
    I32,
    U32,
    I64,
    U64,
    F32,
    F64,
    Bool,
}

impl Kind {
    fn of(t: &FlattenedFieldType) -> Option<Kind> {
        Some(match t {
            FlattenedFieldType::Int8 => Kind::I8,
            FlattenedFieldType::UInt8 => Kind::U8,
            FlattenedFieldType::Int16 => Kind::I16,
            FlattenedFieldType::UInt16 => Kind::U16,
            FlattenedFieldType::Int32 => Kind::I32,
            FlattenedFieldType::UInt32 => Kind::U32,
            FlattenedFieldType::Int64 => Kind::I64,
            FlattenedFieldType::UInt64 => Kind::U64,
            FlattenedFieldType::Float => Kind::F32,
            FlattenedFieldType::Double => Kind::F64,
            FlattenedFieldType::Bool => Kind::Bool,
            FlattenedFieldType::Char => return None,
        })
    }

    /// Reads the value at `off`; NaN if the record is too short (cannot happen for
    /// records px4-ulog accepted, whose size equals the format size).
    #[inline]
    fn read(self, d: &[u8], off: usize) -> f64 {
        fn arr<const N: usize>(d: &[u8], off: usize) -> Option<[u8; N]> {
            d.get(off..off + N).and_then(|s| s.try_into().ok())
        }
        let v = match self {
            Kind::I8 => arr::<1>(d, off).map(|b| b[0] as i8 as f64),
            Kind::U8 => arr::<1>(d, off).map(|b| b[0] as f64),
            Kind::Bool => arr::<1>(d, off).map(|b| (b[0] != 0) as u8 as f64),
            Kind::I16 => arr(d, off).map(|b| i16::from_le_bytes(b) as f64),
            Kind::U16 => arr(d, off).map(|b| u16::from_le_bytes(b) as f64),
            Kind::I32 => arr(d, off).map(|b| i32::from_le_bytes(b) as f64),
            Kind::U32 => arr(d, off).map(|b| u32::from_le_bytes(b) as f64),
            Kind::I64 => arr(d, off).map(|b| i64::from_le_bytes(b) as f64),
            Kind::U64 => arr(d, off).map(|b| u64::from_le_bytes(b) as f64),
            Kind::F32 => arr(d, off).map(|b| f32::from_le_bytes(b) as f64),
            Kind::F64 => arr(d, off).map(f64::from_le_bytes),
        };
        v.unwrap_or(f64::NAN)
    }
}

/// What to do with the data records of one msg_id.
enum Slot {
    Unseen,
    Skip,
    Decode { topic: usize, ts_off: usize, fields: Vec<(usize, Kind)> },
}

struct Decoder<'r> {
    requests: HashMap<&'static str, &'r TopicRequest>,
    slots: Vec<Slot>,
    topics: Vec<TopicData>,
    index: HashMap<(String, u8), usize>,
}

impl Decoder<'_> {
    fn on_data(&mut self, m: &DataMessage) {
        let id = m.msg_id as usize;
        if id >= self.slots.len() {
            self.slots.resize_with(id + 1, || Slot::Unseen);
        }
        if let Slot::Unseen = self.slots[id] {
            self.slots[id] = self.make_slot(m);
        }
        if let Slot::Decode { topic, ts_off, fields } = &self.slots[id] {
            let t = &mut self.topics[*topic];
            let ts = Kind::U64.read(m.data, *ts_off);
            t.timestamp.push(if ts.is_finite() { ts as u64 } else { 0 });
            for (k, (off, kind)) in fields.iter().enumerate() {
                t.columns[k].push(kind.read(m.data, *off));
            }
        }
    }

    fn make_slot(&mut self, m: &DataMessage) -> Slot {
        let fmt = m.flattened_format;
        let Some(req) = self.requests.get(fmt.message_name()) else { return Slot::Skip };
        let Some(ts) = &fmt.timestamp_field else { return Slot::Skip };
        let key = (fmt.message_name().to_string(), m.multi_id.value());
        let topic = match self.index.get(&key) {
            Some(&i) => i,
            None => {
                let mut names = Vec::new();
                for want in req.fields {
                    if fmt.field_iter().any(|f| f.flattened_field_name == *want && Kind::of(&f.field_type).is_some()) {
                        names.push(want.to_string());
                    }
                }
                let n = names.len();
                self.topics.push(TopicData {
                    topic: key.0.clone(),
                    instance: key.1,
                    timestamp: Vec::new(),
                    fields: names,
                    columns: vec![Vec::new(); n],
                });
                self.index.insert(key, self.topics.len() - 1);
                self.topics.len() - 1
            }
        };
        // A second msg_id for the same (topic, instance) must have the same fields.
        let names = self.topics[topic].fields.clone();
        let mut fields = Vec::with_capacity(names.len());
        for name in &names {
            match fmt.field_iter().find(|f| &f.flattened_field_name == name) {
                Some(f) => match Kind::of(&f.field_type) {
                    Some(k) => fields.push((f.offset as usize, k)),
                    None => return Slot::Skip,
                },
                None => return Slot::Skip,
            }
        }
        Slot::Decode { topic, ts_off: ts.offset as usize, fields }
    }
}

/// Checks the records px4-ulog would index without a length check. `Err` is the reason.
pub fn guard_record(typ: u8, payload: &[u8]) -> Result<(), String> {
    match typ {
        b'A' if payload.len() < 3 => Err(format!("subscription record of {} bytes (need 3 or more)", payload.len())),
        b'P' => {
            let key_len = *payload.first().ok_or("empty parameter record")? as usize;
            if 1 + key_len > payload.len() {
                return Err(format!("parameter key length {key_len} exceeds the record ({} bytes)", payload.len()));
            }
            Ok(())
        }
        _ => Ok(()),
    }
}

/// Counts the flattened fields the `F` records will expand to, so that a crafted log
/// cannot make the parser build an unbounded format table.
#[derive(Default)]
pub struct FormatBudget {
    formats: HashMap<String, Vec<(String, u64)>>,
}

impl FormatBudget {
    /// Records one format definition (`name:type field;type field;...`).
    pub fn add(&mut self, payload: &[u8]) {
        let Ok(s) = std::str::from_utf8(payload) else { return };
        let Some((name, body)) = s.split_once(':') else { return };
        let mut fields = Vec::new();
        for tf in body.split(';').filter(|x| !x.is_empty()) {
            let ty = tf.split(' ').next().unwrap_or("");
            let (base, n) = match ty.split_once('[') {
                Some((b, rest)) => (b, rest.trim_end_matches(']').parse::<i64>().unwrap_or(0).max(0) as u64),
                None => (ty, 1),
            };
            fields.push((base.to_string(), n));
        }
        self.formats.insert(name.to_string(), fields);
    }

    /// Total flattened fields over all formats (saturating; cycles count as over budget).
    pub fn total(&self) -> u64 {
        let mut memo: HashMap<&str, u64> = HashMap::new();
        let mut total = 0u64;
        for name in self.formats.keys() {
            total = total.saturating_add(self.cost(name, 0, &mut memo));
        }
        total
    }

    fn cost<'a>(&'a self, name: &'a str, depth: usize, memo: &mut HashMap<&'a str, u64>) -> u64 {
        if let Some(&c) = memo.get(name) {
            return c;
        }
        if depth > 32 {
            return u64::MAX;
        }
        let Some(fields) = self.formats.get(name) else { return 1 };
        let mut c = 0u64;
        for (ty, n) in fields {
            let sub = if is_primitive(ty) { 1 } else { self.cost(ty, depth + 1, memo).saturating_add(1) };
            c = c.saturating_add(sub.saturating_mul(*n));
        }
        memo.insert(name, c);
        c
    }
}

fn is_primitive(t: &str) -> bool {
    matches!(
        t,
        "int8_t" | "uint8_t" | "int16_t" | "uint16_t" | "int32_t" | "uint32_t" | "int64_t"
            | "uint64_t" | "float" | "double" | "bool" | "char"
    )
}

fn info_value(type_str: &str, v: &[u8]) -> Option<String> {
    if type_str.starts_with("char[") {
        let s = String::from_utf8_lossy(v);
        return Some(s.trim_end_matches('\0').to_string());
    }
    let four = v.get(..4).and_then(|b| <[u8; 4]>::try_from(b).ok());
    match type_str {
        "uint32_t" => four.map(|b| u32::from_le_bytes(b).to_string()),
        "int32_t" => four.map(|b| i32::from_le_bytes(b).to_string()),
        _ => None,
    }
}

fn record_name(typ: u8) -> String {
    if typ.is_ascii_graphic() {
        format!("'{}'", typ as char)
    } else {
        format!("0x{typ:02x}")
    }
}

/// Parses a ULog held in memory. Data before the first unreadable record are kept and
/// the stop is reported in [`Log::completeness`]; only an unusable header or
/// definitions section is an error.
pub fn read_bytes(path: &Path, bytes: &[u8], requests: &[TopicRequest]) -> Result<Log, ImportError> {
    if bytes.len() < HEADER_LEN || bytes[..7] != MAGIC {
        return Err(ImportError::NotALog {
            path: path.into(),
            reason: "the file does not start with the ULog magic bytes".into(),
        });
    }
    let file_bytes = bytes.len() as u64;
    let mut dec = Decoder {
        requests: requests.iter().map(|r| (r.topic, r)).collect(),
        slots: Vec::new(),
        topics: Vec::new(),
        index: HashMap::new(),
    };
    let mut params = BTreeMap::new();
    let mut param_changes = Vec::new();
    let mut info = BTreeMap::new();
    let (mut dropouts, mut dropout_ms) = (0usize, 0u64);
    let mut all_topics = BTreeSet::new();
    let mut warnings = Vec::new();
    let mut completeness = Completeness::Complete;
    let mut budget = FormatBudget::default();
    let mut budget_checked = false;
    let mut saw_data_section = false;
    {
        let mut on_data = |m: &DataMessage| dec.on_data(m);
        let mut on_param = |p: &ParameterMessage| {
            let (name, v, stage) = match p {
                ParameterMessage::Float(n, v, s) => (*n, *v as f64, s),
                ParameterMessage::Int32(n, v, s) => (*n, *v as f64, s),
            };
            match stage {
                LogStage::Definitions => {
                    params.insert(name.to_string(), v);
                }
                LogStage::Data => param_changes.push((name.to_string(), v)),
            }
        };
        let mut on_info = |m: &InfoMessage| {
            if let Some(v) = info_value(m.type_str, m.value) {
                info.insert(m.key.to_string(), v);
            }
        };
        let mut on_drop = |d: &DropoutMessage| {
            dropouts += 1;
            dropout_ms += d.duration_ms as u64;
        };
        let mut parser = LogParser::default();
        parser.set_data_message_callback(&mut on_data);
        parser.set_parameter_message_callback(&mut on_param);
        parser.set_info_message_callback(&mut on_info);
        parser.set_dropout_message_callback(&mut on_drop);
        if let Err(e) = parser.consume_bytes(&bytes[..HEADER_LEN]) {
            return Err(ImportError::Format { path: path.into(), offset: 0, reason: e.to_string() });
        }

        let mut pos = HEADER_LEN;
        // Section ends: the first appended offset (once known), then each next one, then EOF.
        let mut sections: Vec<usize> = Vec::new();
        let mut end = bytes.len();
        'outer: loop {
            if pos + 3 > end || pos + 3 + u16::from_le_bytes([bytes[pos], bytes[pos + 1]]) as usize > end {
                if end < bytes.len() {
                    if pos < end {
                        warnings.push(format!(
                            "{} byte(s) before the appended-data section at byte {end} were an incomplete record; skipped",
                            end - pos
                        ));
                    }
                    pos = end;
                    end = sections.pop().unwrap_or(bytes.len());
                    continue;
                }
                if pos < end {
                    let what = if pos + 3 > end {
                        format!("{} byte(s) of a record header", end - pos)
                    } else {
                        let size = u16::from_le_bytes([bytes[pos], bytes[pos + 1]]) as usize;
                        format!("a {} record of {} bytes, of which only {} are present", record_name(bytes[pos + 2]), size + 3, end - pos)
                    };
                    completeness = Completeness::Truncated {
                        at_byte: pos as u64,
                        file_bytes,
                        reason: format!("the file ends inside {what}"),
                    };
                }
                break;
            }
            let size = u16::from_le_bytes([bytes[pos], bytes[pos + 1]]) as usize;
            let typ = bytes[pos + 2];
            let rec_end = pos + 3 + size;
            let payload = &bytes[pos + 3..rec_end];
            let stop = |reason: String, saw_data: bool| -> Result<Completeness, ImportError> {
                if saw_data {
                    Ok(Completeness::Truncated { at_byte: pos as u64, file_bytes, reason })
                } else {
                    Err(ImportError::Format { path: path.into(), offset: pos as u64, reason })
                }
            };
            if let Err(reason) = guard_record(typ, payload) {
                completeness = stop(format!("malformed {} record: {reason}", record_name(typ)), saw_data_section)?;
                break;
            }
            match typ {
                b'F' => budget.add(payload),
                b'A' | b'L' | b'C' | b'O' | b'S' | b'R' | b'D' => {
                    if !budget_checked {
                        budget_checked = true;
                        let total = budget.total();
                        if total > MAX_FLATTENED_FIELDS {
                            return Err(ImportError::Format {
                                path: path.into(),
                                offset: pos as u64,
                                reason: format!(
                                    "message formats expand to {total} fields (limit {MAX_FLATTENED_FIELDS}): not a PX4 log"
                                ),
                            });
                        }
                    }
                    if typ == b'A' {
                        all_topics.insert(String::from_utf8_lossy(&payload[3..]).into_owned());
                    }
                }
                _ => {}
            }
            if let Err(e) = parser.consume_bytes(&bytes[pos..rec_end]) {
                let in_data = parser.in_data();
                completeness = stop(format!("{} record rejected: {}", record_name(typ), e.description), in_data)?;
                break 'outer;
            }
            if typ == b'B' {
                let mut offs: Vec<usize> = parser
                    .appended_offsets()
                    .iter()
                    .filter(|&&o| o != 0)
                    .map(|&o| o as usize)
                    .collect();
                offs.retain(|&o| {
                    let ok = o > rec_end && o <= bytes.len();
                    if !ok {
                        warnings.push(format!("appended-data offset {o} is outside the file; ignored"));
                    }
                    ok
                });
                offs.sort_unstable();
                offs.dedup();
                if let Some(&first) = offs.first() {
                    end = first;
                    // remaining section ends, popped from the back: next offsets then EOF
                    sections = offs[1..].iter().rev().copied().collect();
                    sections.insert(0, bytes.len());
                }
            }
            saw_data_section = parser.in_data();
            pos = rec_end;
        }
    }
    let mut topics = dec.topics;
    topics.sort_by(|a, b| (a.topic.as_str(), a.instance).cmp(&(b.topic.as_str(), b.instance)));
    Ok(Log {
        path: path.to_path_buf(),
        format: LogFormat::Ulog,
        bytes: file_bytes,
        params,
        param_changes,
        info,
        topics,
        all_topics: all_topics.into_iter().collect(),
        dropouts,
        dropout_ms,
        completeness,
        warnings,
    })
}
