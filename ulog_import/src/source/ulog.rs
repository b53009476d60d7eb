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
//! Data records of topics already seen are decoded directly at the field offsets
//! px4-ulog computed from the formats (or skipped when not needed), which is where the
//! speed comes from; px4-ulog parses everything else. The file is streamed through a
//! fixed window, so memory use is the decoded columns of the requested topics, not the
//! file size.

use std::cell::RefCell;
use std::collections::{BTreeMap, BTreeSet, HashMap};
use std::fs::File;
use std::path::Path;

use px4_ulog::stream_parser::model::{
    DataMessage, DropoutMessage, FlattenedFieldType, InfoMessage, LogStage, ParameterMessage,
};
use px4_ulog::stream_parser::LogParser;

use super::{Column, Log, LogFormat, TopicData, TopicRequest};
use crate::{Completeness, ImportError};

/// The 7 magic bytes of a ULog header ("ULog", 0x01, 0x12, 0x35).
pub const MAGIC: [u8; 7] = [0x55, 0x4c, 0x6f, 0x67, 0x01, 0x12, 0x35];
/// Header length: magic, version byte, start timestamp.
pub const HEADER_LEN: usize = 16;
/// Upper bound on the flattened fields of all message formats together. A real PX4 log
/// has some 10^4; px4-ulog builds a named entry for each, so this bounds its memory.
pub const MAX_FLATTENED_FIELDS: u64 = 1 << 19;
/// Most values reserved per column before decoding (8 MB each).
const MAX_RESERVE: usize = 1 << 20;

/// Longest parser detail kept in an error or a completeness reason, characters.
pub(crate) const MAX_DETAIL_CHARS: usize = 300;

/// A px4-ulog error description as one line of at most [`MAX_DETAIL_CHARS`]: its
/// descriptions can embed the pretty Debug of a `FlattenedFormat` (a concatenated log gave
/// 15 KB on 493 lines), which then travels into summary.json and every report.
pub(crate) fn one_line(s: &str) -> String {
    let flat: String = s.split_whitespace().collect::<Vec<_>>().join(" ");
    let n = flat.chars().count();
    if n <= MAX_DETAIL_CHARS {
        return flat;
    }
    let head: String = flat.chars().take(MAX_DETAIL_CHARS).collect();
    format!("{head}... ({} more characters)", n - MAX_DETAIL_CHARS)
}

/// Reads a ULog file, streaming it through a window of [`WINDOW`] bytes.
pub fn read_file(path: &Path, requests: &[TopicRequest]) -> Result<Log, ImportError> {
    read_file_narrowed(path, requests, None, false)
}

/// Narrows the requested fields once the initial parameters are known (before the first
/// data record): returns, per topic, the subset of its requested fields to decode.
/// Topics it leaves out keep their full request.
pub(crate) type Narrow<'a> =
    &'a dyn Fn(&BTreeMap<String, f64>) -> Vec<(&'static str, Vec<&'static str>)>;

/// [`read_file`], decoding only the fields `narrow` keeps; with `read_ahead`, a file of
/// more than [`READ_AHEAD_MIN_BYTES`] is read by a second thread while this one parses.
pub(crate) fn read_file_narrowed(
    path: &Path,
    requests: &[TopicRequest],
    narrow: Option<Narrow>,
    read_ahead: bool,
) -> Result<Log, ImportError> {
    let io = |e| ImportError::Io {
        path: path.to_path_buf(),
        source: e,
    };
    // A FIFO would block in open, a device never ends: regular files only.
    ustar_episode::paths::check_regular_file(path).map_err(io)?;
    let file = File::open(path).map_err(io)?;
    let len = file.metadata().map_err(io)?.len();
    if read_ahead && len > READ_AHEAD_MIN_BYTES {
        return read_file_ahead(path, file, len, requests, narrow, AHEAD_CHUNK);
    }
    let mut src = FileSource::new(file, len);
    let log = read_source(path, &mut src, requests, narrow);
    if let Some(e) = src.err {
        return Err(io(e));
    }
    log
}

/// Files larger than this are read ahead on a second thread when allowed: below it
/// the thread and its chunk copies cost more than they save (measured on 2 cores with
/// the SITL log repeated 1, 2, 4 and 8 times: 18.8, 37.5 and 75 MB imported faster
/// reading in the parsing thread, 150 MB slightly faster read ahead).
pub const READ_AHEAD_MIN_BYTES: u64 = 128 << 20;
/// Bytes of the file each read-ahead chunk starts with.
pub const AHEAD_CHUNK: usize = 512 << 10;

/// Parses `file` while a second thread reads it in chunks of `chunk` bytes (plus the
/// overlap) and hands them over in order.
fn read_file_ahead(
    path: &Path,
    file: File,
    len: u64,
    requests: &[TopicRequest],
    narrow: Option<Narrow>,
    chunk: usize,
) -> Result<Log, ImportError> {
    std::thread::scope(|sc| {
        let (tx, rx) = std::sync::mpsc::sync_channel(2);
        let (back, spare) = std::sync::mpsc::channel();
        sc.spawn(move || read_chunks(file, len, chunk, &tx, &spare));
        let mut src = AheadSource {
            path,
            len,
            chunk,
            rx,
            back,
            cur: None,
            side: None,
            err: None,
        };
        let log = read_source(path, &mut src, requests, narrow);
        let side_err = src.side.as_mut().and_then(|s| s.err.take());
        match src.err.take().or(side_err) {
            Some(e) => Err(ImportError::Io {
                path: path.to_path_buf(),
                source: e,
            }),
            None => log,
        }
    })
}

/// [`read_file_ahead`] with a given chunk size, for the tests of chunk boundaries.
#[cfg(test)]
pub(crate) fn read_file_ahead_chunked(
    path: &Path,
    requests: &[TopicRequest],
    chunk: usize,
) -> Result<Log, ImportError> {
    let file = File::open(path).unwrap();
    let len = file.metadata().unwrap().len();
    read_file_ahead(path, file, len, requests, None, chunk)
}

/// Each chunk also holds this many bytes of the next one, so that a record starting in
/// a chunk lies wholly inside it (a record is at most 3 + 65535 bytes).
const AHEAD_OVERLAP: usize = 3 + u16::MAX as usize;

/// The read-ahead thread: chunk `k` holds bytes `[k C, (k + 1) C + overlap)`, `C` =
/// `chunk`. Stops at the end of the file, at the first error (sent on), or when the
/// parser hangs up.
fn read_chunks(
    mut file: File,
    len: u64,
    chunk: usize,
    tx: &std::sync::mpsc::SyncSender<std::io::Result<(u64, Vec<u8>)>>,
    spare: &std::sync::mpsc::Receiver<Vec<u8>>,
) {
    use std::io::{Read, Seek, SeekFrom};
    let mut off = 0u64;
    while off < len {
        let want = ((chunk + AHEAD_OVERLAP) as u64).min(len - off) as usize;
        let mut buf = spare.try_recv().unwrap_or_default();
        buf.clear();
        buf.reserve_exact(want);
        // `read_to_end` fills the spare capacity without zeroing it first.
        let r = file.seek(SeekFrom::Start(off)).and_then(|_| {
            match (&mut file).take(want as u64).read_to_end(&mut buf)? {
                n if n == want => Ok(()),
                n => Err(std::io::Error::new(
                    std::io::ErrorKind::UnexpectedEof,
                    format!("the file ended {n} bytes into a {want}-byte read at byte {off}"),
                )),
            }
        });
        let failed = r.is_err();
        if tx.send(r.map(|_| (off, buf))).is_err() || failed {
            return;
        }
        off += chunk as u64;
    }
}

/// Reads a file through the chunks [`read_chunks`] delivers, in order. A request the
/// current chunk cannot serve (one going backwards, which the parser does not make)
/// is read directly from the file (`side`, whose read error is its own `err`).
struct AheadSource<'p> {
    path: &'p Path,
    len: u64,
    chunk: usize,
    rx: std::sync::mpsc::Receiver<std::io::Result<(u64, Vec<u8>)>>,
    /// Used chunks go back to the reader for reuse.
    back: std::sync::mpsc::Sender<Vec<u8>>,
    cur: Option<(u64, Vec<u8>)>,
    side: Option<FileSource>,
    err: Option<std::io::Error>,
}

impl Source for AheadSource<'_> {
    fn len(&self) -> u64 {
        self.len
    }
    fn get(&mut self, off: u64, len: usize) -> Option<&[u8]> {
        if off.checked_add(len as u64)? > self.len || self.err.is_some() {
            return None;
        }
        let covers = |c: &Option<(u64, Vec<u8>)>| {
            c.as_ref()
                .is_some_and(|(o, b)| off >= *o && off + len as u64 <= o + b.len() as u64)
        };
        // Move on while `off` is past the current chunk's own part.
        while !covers(&self.cur)
            && self
                .cur
                .as_ref()
                .is_none_or(|(o, _)| off >= o + self.chunk as u64)
        {
            if let Some((_, b)) = self.cur.take() {
                let _ = self.back.send(b);
            }
            match self.rx.recv() {
                Ok(Ok(c)) => self.cur = Some(c),
                Ok(Err(e)) => {
                    self.err = Some(e);
                    return None;
                }
                // The reader stopped at the end of the file.
                Err(_) => break,
            }
        }
        if covers(&self.cur) {
            let (o, b) = self.cur.as_ref()?;
            let i = (off - o) as usize;
            return Some(&b[i..i + len]);
        }
        if self.side.is_none() {
            match File::open(self.path) {
                Ok(file) => self.side = Some(FileSource::new(file, self.len)),
                Err(e) => {
                    self.err = Some(e);
                    return None;
                }
            }
        }
        self.side.as_mut()?.get(off, len)
    }
    fn window(&mut self, off: u64) -> &[u8] {
        // Only the current chunk: `get` moves on to the next one.
        match &self.cur {
            Some((o, b)) if off >= *o && off < o + b.len() as u64 => &b[(off - o) as usize..],
            _ => &[],
        }
    }
}

/// Parses a ULog held in memory (the fuzz target's and the tests' entry point).
pub fn read_bytes(
    path: &Path,
    bytes: &[u8],
    requests: &[TopicRequest],
) -> Result<Log, ImportError> {
    read_source(path, &mut SliceSource(bytes), requests, None)
}

/// [`read_bytes`], decoding only the fields `narrow` keeps.
pub(crate) fn read_bytes_narrowed(
    path: &Path,
    bytes: &[u8],
    requests: &[TopicRequest],
    narrow: Option<Narrow>,
) -> Result<Log, ImportError> {
    read_source(path, &mut SliceSource(bytes), requests, narrow)
}

/// Size of the read window when streaming a file: memory stays at this plus the
/// decoded columns, whatever the file size.
pub const WINDOW: usize = 256 << 10;

/// Random access to the log's bytes by absolute offset.
trait Source {
    /// Total length.
    fn len(&self) -> u64;
    /// `len` bytes at `off`, or `None` if the input ends first (or a read failed).
    fn get(&mut self, off: u64, len: usize) -> Option<&[u8]>;
    /// The bytes from `off` that are at hand without copying (possibly none), for the
    /// data-record loop ([`fast_data`]).
    fn window(&mut self, off: u64) -> &[u8];
}

struct SliceSource<'a>(&'a [u8]);

impl Source for SliceSource<'_> {
    fn len(&self) -> u64 {
        self.0.len() as u64
    }
    fn get(&mut self, off: u64, len: usize) -> Option<&[u8]> {
        let off = usize::try_from(off).ok()?;
        self.0.get(off..off.checked_add(len)?)
    }
    fn window(&mut self, off: u64) -> &[u8] {
        usize::try_from(off)
            .ok()
            .and_then(|o| self.0.get(o..))
            .unwrap_or(&[])
    }
}

/// A file read in windows; reads are sequential in practice, so each byte is read once.
struct FileSource {
    file: File,
    len: u64,
    start: u64,
    buf: Vec<u8>,
    err: Option<std::io::Error>,
}

impl FileSource {
    fn new(file: File, len: u64) -> FileSource {
        FileSource {
            file,
            len,
            start: 0,
            buf: Vec::new(),
            err: None,
        }
    }
}

impl Source for FileSource {
    fn len(&self) -> u64 {
        self.len
    }
    fn get(&mut self, off: u64, len: usize) -> Option<&[u8]> {
        use std::io::{Read, Seek, SeekFrom};
        if off.checked_add(len as u64)? > self.len {
            return None;
        }
        let have = off >= self.start && off + len as u64 <= self.start + self.buf.len() as u64;
        if !have {
            let want = (WINDOW.max(len) as u64).min(self.len - off) as usize;
            self.buf.resize(want, 0);
            let r = self
                .file
                .seek(SeekFrom::Start(off))
                .and_then(|_| self.file.read_exact(&mut self.buf));
            if let Err(e) = r {
                self.buf.clear();
                self.err = Some(e);
                return None;
            }
            self.start = off;
        }
        let i = (off - self.start) as usize;
        Some(&self.buf[i..i + len])
    }
    fn window(&mut self, off: u64) -> &[u8] {
        let inside = off >= self.start && off < self.start + self.buf.len() as u64;
        if !inside && off < self.len {
            let n = (WINDOW as u64).min(self.len - off) as usize;
            if self.get(off, n).is_none() {
                return &[];
            }
        }
        match off.checked_sub(self.start) {
            Some(i) if i < self.buf.len() as u64 => &self.buf[i as usize..],
            _ => &[],
        }
    }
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
    let mut st = FrameStats {
        records: 0,
        data_records: 0,
        end: 0,
    };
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

    /// True when `f32` holds every value of this type exactly.
    fn exact_in_f32(self) -> bool {
        matches!(
            self,
            Kind::I8 | Kind::U8 | Kind::Bool | Kind::I16 | Kind::U16 | Kind::F32
        )
    }

    /// An empty column of the storage this type gets, with room for `cap` values.
    fn column(self, cap: usize) -> Column {
        if self.exact_in_f32() {
            Column::F32(Vec::with_capacity(cap))
        } else {
            Column::F64(Vec::with_capacity(cap))
        }
    }
}

/// The `N` bytes at `off` of `d`, if it holds them.
#[inline]
fn arr<const N: usize>(d: &[u8], off: usize) -> Option<[u8; N]> {
    d.get(off..off + N).and_then(|s| s.try_into().ok())
}

/// Appends the field of type `kind` at `off` of `d` to `col`, whose storage
/// [`Kind::column`] chose for that type.
#[inline]
fn push_field(col: &mut Column, kind: Kind, d: &[u8], off: usize) {
    match col {
        Column::F32(c) => c.push(match kind {
            Kind::F32 => arr(d, off).map_or(f32::NAN, f32::from_le_bytes),
            // exact: only types `exact_in_f32` get an F32 column
            k => k.read(d, off) as f32,
        }),
        Column::F64(c) => c.push(kind.read(d, off)),
    }
}

/// What to do with the data records of one msg_id.
enum Slot {
    Unseen,
    Skip,
    /// Decode into `topics[topic]`; `size` is the record payload length the format implies.
    Decode {
        topic: usize,
        size: usize,
        ts_off: usize,
        fields: Vec<(usize, Kind)>,
    },
}

/// Appends the fields of one data record to its topic, if `slot` decodes.
#[inline]
fn push_record(topics: &mut [TopicData], slot: &Slot, data: &[u8]) {
    if let Slot::Decode {
        topic,
        ts_off,
        fields,
        ..
    } = slot
    {
        let t = &mut topics[*topic];
        t.timestamp.push(read_u64(data, *ts_off));
        for ((off, kind), col) in fields.iter().zip(t.columns.iter_mut()) {
            push_field(col, *kind, data, *off);
        }
    }
}

/// What a data record of msg_id `id` with a `size`-byte payload gets: the one rule the
/// record loop of [`read_source`] and [`fast_data`] both apply.
enum DataStep {
    /// Its topic is not wanted.
    Skip,
    /// Decode it (its size is its format's).
    Decode,
    /// Its size is not its format's: the data stop being trustworthy here.
    Mismatch { want: usize, topic: usize },
    /// A msg_id not yet classified: px4-ulog's parser must see it.
    General,
}

#[inline]
fn data_step(slots: &[Slot], id: usize, size: usize) -> DataStep {
    match slots.get(id) {
        Some(Slot::Skip) => DataStep::Skip,
        Some(Slot::Decode { size: want, .. }) if *want == size => DataStep::Decode,
        Some(Slot::Decode {
            size: want, topic, ..
        }) => DataStep::Mismatch {
            want: *want,
            topic: *topic,
        },
        _ => DataStep::General,
    }
}

/// Runs through consecutive data records of msg_ids already classified, in bytes at
/// hand: skips or decodes each and returns the bytes consumed. Stops at the first
/// record the general path must see: another record type, a msg_id not yet classified,
/// a size other than its format's, or a record not wholly in `w`.
fn fast_data(d: &mut Decoder, w: &[u8]) -> usize {
    let (slots, topics) = (&d.slots, &mut d.topics);
    let mut p = 0;
    while p + 5 <= w.len() {
        let size = u16::from_le_bytes([w[p], w[p + 1]]) as usize;
        let end = p + 3 + size;
        if w[p + 2] != b'D' || size < 2 || end > w.len() {
            break;
        }
        let id = u16::from_le_bytes([w[p + 3], w[p + 4]]) as usize;
        match data_step(slots, id, size) {
            DataStep::Skip => {}
            DataStep::Decode => push_record(topics, &slots[id], &w[p + 3..end]),
            DataStep::Mismatch { .. } | DataStep::General => break,
        }
        p = end;
    }
    p
}

fn read_u64(d: &[u8], off: usize) -> u64 {
    arr(d, off).map_or(0, u64::from_le_bytes)
}

struct Decoder {
    /// Fields wanted per topic name.
    requests: HashMap<&'static str, Vec<&'static str>>,
    /// Input length, for sizing the columns up front.
    file_bytes: u64,
    slots: Vec<Slot>,
    topics: Vec<TopicData>,
    index: HashMap<(String, u8), usize>,
}

impl Decoder {
    fn on_data(&mut self, m: &DataMessage) {
        let id = m.msg_id as usize;
        if id >= self.slots.len() {
            self.slots.resize_with(id + 1, || Slot::Unseen);
        }
        if let Slot::Unseen = self.slots[id] {
            self.slots[id] = self.make_slot(m);
        }
        self.decode(id, m.data);
    }

    /// Appends one data record (payload starting with the msg_id) if its slot decodes.
    #[inline]
    fn decode(&mut self, id: usize, data: &[u8]) {
        if let Some(slot) = self.slots.get(id) {
            push_record(&mut self.topics, slot, data);
        }
    }

    fn make_slot(&mut self, m: &DataMessage) -> Slot {
        let fmt = m.flattened_format;
        let Some(req) = self.requests.get(fmt.message_name()) else {
            return Slot::Skip;
        };
        let Some(ts) = &fmt.timestamp_field else {
            return Slot::Skip;
        };
        let key = (fmt.message_name().to_string(), m.multi_id.value());
        let topic = match self.index.get(&key) {
            Some(&i) => i,
            None => {
                // Reserve for the most records of this size the input can hold (capped):
                // address space only until written, and no copying as the columns grow.
                let cap = ((self.file_bytes / (fmt.size() as u64 + 3)) as usize).min(MAX_RESERVE);
                let (mut names, mut columns) = (Vec::new(), Vec::new());
                for want in req {
                    let kind = fmt
                        .field_iter()
                        .find(|f| f.flattened_field_name == *want)
                        .and_then(|f| Kind::of(&f.field_type));
                    if let Some(k) = kind {
                        names.push(want.to_string());
                        columns.push(k.column(cap));
                    }
                }
                self.topics.push(TopicData {
                    topic: key.0.clone(),
                    instance: key.1,
                    timestamp: Vec::with_capacity(cap),
                    fields: names,
                    columns,
                });
                self.index.insert(key, self.topics.len() - 1);
                self.topics.len() - 1
            }
        };
        // A second msg_id for the same (topic, instance) must have the same fields, each
        // of a type stored as its column is.
        let td = &self.topics[topic];
        let mut fields = Vec::with_capacity(td.fields.len());
        for (name, col) in td.fields.iter().zip(&td.columns) {
            let kind = fmt
                .field_iter()
                .find(|f| &f.flattened_field_name == name)
                .and_then(|f| Some((f.offset as usize, Kind::of(&f.field_type)?)));
            match kind {
                Some((off, k)) if k.exact_in_f32() == matches!(col, Column::F32(_)) => {
                    fields.push((off, k))
                }
                _ => return Slot::Skip,
            }
        }
        Slot::Decode {
            topic,
            size: fmt.size() as usize,
            ts_off: ts.offset as usize,
            fields,
        }
    }
}

/// Checks the records px4-ulog would index without a length check. `Err` is the reason.
pub fn guard_record(typ: u8, payload: &[u8]) -> Result<(), String> {
    match typ {
        b'A' if payload.len() < 3 => Err(format!(
            "subscription record of {} bytes (need 3 or more)",
            payload.len()
        )),
        b'P' => {
            let key_len = *payload.first().ok_or("empty parameter record")? as usize;
            if 1 + key_len > payload.len() {
                return Err(format!(
                    "parameter key length {key_len} exceeds the record ({} bytes)",
                    payload.len()
                ));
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
        let Ok(s) = std::str::from_utf8(payload) else {
            return;
        };
        let Some((name, body)) = s.split_once(':') else {
            return;
        };
        let mut fields = Vec::new();
        for tf in body.split(';').filter(|x| !x.is_empty()) {
            let ty = tf.split(' ').next().unwrap_or("");
            let (base, n) = match ty.split_once('[') {
                Some((b, rest)) => (
                    b,
                    rest.trim_end_matches(']')
                        .parse::<i64>()
                        .unwrap_or(0)
                        .max(0) as u64,
                ),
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
        let Some(fields) = self.formats.get(name) else {
            return 1;
        };
        let mut c = 0u64;
        for (ty, n) in fields {
            let sub = if is_primitive(ty) {
                1
            } else {
                self.cost(ty, depth + 1, memo).saturating_add(1)
            };
            c = c.saturating_add(sub.saturating_mul(*n));
        }
        memo.insert(name, c);
        c
    }
}

fn is_primitive(t: &str) -> bool {
    matches!(
        t,
        "int8_t"
            | "uint8_t"
            | "int16_t"
            | "uint16_t"
            | "int32_t"
            | "uint32_t"
            | "int64_t"
            | "uint64_t"
            | "float"
            | "double"
            | "bool"
            | "char"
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

/// Parses a ULog from any [`Source`]. Data before the first unreadable record are kept
/// and the stop is reported in [`Log::completeness`]; only an unusable header or
/// definitions section is an error.
fn read_source<S: Source>(
    path: &Path,
    src: &mut S,
    requests: &[TopicRequest],
    narrow: Option<Narrow>,
) -> Result<Log, ImportError> {
    let file_bytes = src.len();
    let header: [u8; HEADER_LEN] = match src.get(0, HEADER_LEN) {
        Some(h) if h[..7] == MAGIC => h.try_into().expect("16 bytes"),
        _ => {
            return Err(ImportError::NotALog {
                path: path.into(),
                reason: if file_bytes < HEADER_LEN as u64 {
                    format!("{file_bytes} bytes, shorter than the 16-byte ULog header")
                } else {
                    "the file does not start with the ULog magic bytes".into()
                },
            })
        }
    };
    let dec = RefCell::new(Decoder {
        requests: requests
            .iter()
            .map(|r| (r.topic, r.fields.to_vec()))
            .collect(),
        slots: Vec::new(),
        topics: Vec::new(),
        index: HashMap::new(),
        file_bytes,
    });
    // Shared by the parameter callback and the narrowing step below.
    let params = RefCell::new(BTreeMap::new());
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
        let mut on_data = |m: &DataMessage| dec.borrow_mut().on_data(m);
        let mut on_param = |p: &ParameterMessage| {
            let (name, v, stage) = match p {
                ParameterMessage::Float(n, v, s) => (*n, *v as f64, s),
                ParameterMessage::Int32(n, v, s) => (*n, *v as f64, s),
            };
            match stage {
                LogStage::Definitions => {
                    params.borrow_mut().insert(name.to_string(), v);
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
        if let Err(e) = parser.consume_bytes(&header) {
            return Err(ImportError::Format {
                path: path.into(),
                offset: 0,
                reason: one_line(&e.to_string()),
            });
        }

        let mut pos = HEADER_LEN as u64;
        // Section ends, popped from the back: appended offsets (once known), then EOF.
        let mut sections: Vec<u64> = Vec::new();
        let mut end = file_bytes;
        loop {
            if saw_data_section {
                let w = src.window(pos);
                let lim = w.len().min((end - pos) as usize);
                pos += fast_data(&mut dec.borrow_mut(), &w[..lim]) as u64;
            }
            let head = if pos + 3 <= end {
                src.get(pos, 3).map(|h| [h[0], h[1], h[2]])
            } else {
                None
            };
            let Some([s0, s1, typ]) =
                head.filter(|h| pos + 3 + u16::from_le_bytes([h[0], h[1]]) as u64 <= end)
            else {
                if end < file_bytes {
                    if pos < end {
                        warnings.push(format!(
                            "{} byte(s) before the appended-data section at byte {end} were an incomplete record; skipped",
                            end - pos
                        ));
                    }
                    pos = end;
                    end = sections.pop().unwrap_or(file_bytes);
                    continue;
                }
                if pos < end {
                    let what = match head {
                        None => format!("{} byte(s) of a record header", end - pos),
                        Some(h) => format!(
                            "a {} record of {} bytes, of which only {} are present",
                            record_name(h[2]),
                            u16::from_le_bytes([h[0], h[1]]) as u64 + 3,
                            end - pos
                        ),
                    };
                    completeness = Completeness::Truncated {
                        at_byte: pos,
                        file_bytes,
                        reason: format!("the file ends inside {what}"),
                    };
                }
                break;
            };
            let size = u16::from_le_bytes([s0, s1]) as usize;
            let rec_end = pos + 3 + size as u64;
            let Some(rec) = src.get(pos, 3 + size) else {
                // Only a failed read gets here (the length was checked above).
                completeness = Completeness::Truncated {
                    at_byte: pos,
                    file_bytes,
                    reason: "read error".into(),
                };
                break;
            };
            let payload = &rec[3..];
            // Fast path: data records of msg_ids already classified skip px4-ulog's
            // per-record dispatch; the first record of each msg_id goes through it.
            if typ == b'D' && saw_data_section && payload.len() >= 2 {
                let mut d = dec.borrow_mut();
                let id = u16::from_le_bytes([payload[0], payload[1]]) as usize;
                match data_step(&d.slots, id, payload.len()) {
                    DataStep::Skip => {
                        pos = rec_end;
                        continue;
                    }
                    DataStep::Decode => {
                        d.decode(id, payload);
                        pos = rec_end;
                        continue;
                    }
                    DataStep::Mismatch { want, topic } => {
                        let reason = format!(
                            "data record of `{}` has {} bytes where its format says {want}",
                            d.topics[topic].topic,
                            payload.len()
                        );
                        completeness = Completeness::Truncated {
                            at_byte: pos,
                            file_bytes,
                            reason,
                        };
                        break;
                    }
                    DataStep::General => {}
                }
            }
            let stop = |reason: String, saw_data: bool| -> Result<Completeness, ImportError> {
                if saw_data {
                    Ok(Completeness::Truncated {
                        at_byte: pos,
                        file_bytes,
                        reason,
                    })
                } else {
                    Err(ImportError::Format {
                        path: path.into(),
                        offset: pos,
                        reason,
                    })
                }
            };
            if let Err(reason) = guard_record(typ, payload) {
                completeness = stop(
                    format!("malformed {} record: {reason}", record_name(typ)),
                    saw_data_section,
                )?;
                break;
            }
            match typ {
                b'F' => budget.add(payload),
                b'A' | b'L' | b'C' | b'O' | b'S' | b'R' | b'D' => {
                    if !budget_checked {
                        budget_checked = true;
                        // The definitions section is over: initial parameters are final.
                        if let Some(narrow) = narrow {
                            let keep = narrow(&params.borrow());
                            let mut d = dec.borrow_mut();
                            for (topic, fields) in keep {
                                if let Some(r) = d.requests.get_mut(topic) {
                                    r.retain(|f| fields.contains(f));
                                }
                            }
                        }
                        let total = budget.total();
                        if total > MAX_FLATTENED_FIELDS {
                            return Err(ImportError::Format {
                                path: path.into(),
                                offset: pos,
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
            if let Err(e) = parser.consume_bytes(rec) {
                let in_data = parser.in_data();
                completeness = stop(
                    format!(
                        "{} record rejected: {}",
                        record_name(typ),
                        one_line(&e.description)
                    ),
                    in_data,
                )?;
                break;
            }
            if typ == b'B' {
                let mut offs: Vec<u64> = parser
                    .appended_offsets()
                    .iter()
                    .copied()
                    .filter(|&o| o != 0)
                    .collect();
                offs.retain(|&o| {
                    let ok = o > rec_end && o <= file_bytes;
                    if !ok {
                        warnings.push(format!(
                            "appended-data offset {o} is outside the file; ignored"
                        ));
                    }
                    ok
                });
                offs.sort_unstable();
                offs.dedup();
                if let Some(&first) = offs.first() {
                    end = first;
                    sections = offs[1..].iter().rev().copied().collect();
                    sections.insert(0, file_bytes);
                }
            }
            saw_data_section = parser.in_data();
            pos = rec_end;
        }
    }
    let mut topics = dec.into_inner().topics;
    for t in topics.iter_mut() {
        t.timestamp.shrink_to_fit();
        t.columns.iter_mut().for_each(|c| c.shrink_to_fit());
    }
    topics.sort_by(|a, b| (a.topic.as_str(), a.instance).cmp(&(b.topic.as_str(), b.instance)));
    Ok(Log {
        path: path.to_path_buf(),
        format: LogFormat::Ulog,
        bytes: file_bytes,
        params: params.into_inner(),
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
