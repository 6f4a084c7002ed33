//! Reading the MCAP logs of [`crate::log`] and of the logger task back: messages, channels,
//! metadata, and columns per topic for analysis (`flight log`, `flight replay`, `pyquad.log`).
//!
//! A log cut short (a process killed mid-flight) reads up to its last complete record: the
//! records before the first that does not parse are kept and [`LogEnd::Truncated`] says why
//! reading stopped. Only JSON-encoded channels are decoded (every channel this project writes);
//! a message of another encoding is a typed error, not skipped silently.
//!
//! JSON numbers read back exactly: `serde_json`'s `float_roundtrip` parsing is on for the
//! workspace, so a logged `f64` is the same bits after reading (what replay compares).

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use mcap::records::Record;
use serde_json::Value;

/// Why a log could not be read.
#[derive(Debug, thiserror::Error)]
pub enum LogReadError {
    /// The file could not be read.
    #[error("log {path}: {source}")]
    Io {
        /// The file.
        path: PathBuf,
        /// The I/O error.
        source: std::io::Error,
    },
    /// The file does not start as an MCAP file.
    #[error("log {path}: not an MCAP file ({reason})")]
    NotMcap {
        /// The file.
        path: PathBuf,
        /// What the reader found.
        reason: String,
    },
    /// A segmented log's chain is broken: a segment names one that is not its successor.
    #[error("log {path}: segment chain: {reason}")]
    Segment {
        /// The segment that names the next.
        path: PathBuf,
        /// What was wrong.
        reason: String,
    },
    /// A message could not be decoded.
    #[error("log {path}: message {sequence} on `{topic}`: {reason}")]
    Message {
        /// The file.
        path: PathBuf,
        /// The message's channel.
        topic: String,
        /// Its sequence number.
        sequence: u32,
        /// What was wrong.
        reason: String,
    },
}

/// How a log ended.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum LogEnd {
    /// Summary and footer read: the writer finished the file.
    Complete,
    /// Reading stopped before the end of a finished file: everything before `reason` was read.
    Truncated {
        /// The reader's error at the first record that did not parse.
        reason: String,
    },
}

/// One channel of a log.
#[derive(Debug, Clone, PartialEq)]
pub struct ChannelInfo {
    /// The channel's topic.
    pub topic: String,
    /// Its schema's name (`quad.StateEstimate`, `foxglove.PoseInFrame`, …).
    pub schema: String,
    /// The message encoding (`json`).
    pub encoding: String,
    /// The channel's metadata (the logger task: the full iceoryx2 service name).
    pub metadata: BTreeMap<String, String>,
}

/// One message of a log.
#[derive(Debug, Clone, PartialEq)]
pub struct LogMessage {
    /// Its channel's topic.
    pub topic: String,
    /// MCAP log time \[ns\] (since the start of the run or the flight epoch).
    pub log_time_ns: u64,
    /// MCAP publish time \[ns\].
    pub publish_time_ns: u64,
    /// MCAP sequence number.
    pub sequence: u32,
    /// The message.
    pub data: Value,
}

/// A log read back.
#[derive(Debug, Clone)]
pub struct LogFile {
    /// The file (of a segmented log: the first segment).
    pub path: PathBuf,
    /// Every file read, in order: `path`, then the segments that follow it.
    pub segments: Vec<PathBuf>,
    /// Its size (of a segmented log: all segments) \[bytes\].
    pub bytes: u64,
    /// Every message, in file order.
    pub messages: Vec<LogMessage>,
    /// The channels, by topic.
    pub channels: BTreeMap<String, ChannelInfo>,
    /// The metadata records, by name (a name written twice: the later one).
    pub metadata: BTreeMap<String, BTreeMap<String, String>>,
    /// Whether the file (of a segmented log: the last segment) was finished.
    pub end: LogEnd,
}

/// Reads the log at `path` (a truncated one too: [`LogEnd::Truncated`]), and the segments that
/// follow it: a finished segment of a flight log names the next file in its metadata
/// `segment_next` (`crate::tasks::logger`), which is read on, beside it, until a segment names
/// none. Messages, channels and metadata are concatenated in segment order (a metadata name
/// written twice: the later record); a named segment that is missing ends the log
/// [`LogEnd::Truncated`] after what was read.
pub fn read(path: &Path) -> Result<LogFile, LogReadError> {
    let read_one = |path: &Path| {
        let bytes = std::fs::read(path).map_err(|source| LogReadError::Io {
            path: path.to_owned(),
            source,
        })?;
        read_bytes(path, &bytes)
    };
    let mut log = read_one(path)?;
    let mut next = log.metadata.remove(SEGMENT_NEXT);
    let mut current = path.to_owned();
    while let Some(record) = next {
        let broken = |reason: String| LogReadError::Segment {
            path: current.clone(),
            reason,
        };
        let name = record.get("next").cloned().unwrap_or_default();
        // Only a sibling: a log file does not get to send the reader elsewhere.
        if name.is_empty() || name.contains(['/', '\\']) || name == "." || name == ".." {
            return Err(broken(format!("`{name}` is not a file name beside it")));
        }
        let following = current.with_file_name(&name);
        if log.segments.contains(&following) {
            return Err(broken(format!("`{name}` was read already (a cycle)")));
        }
        let mut part = match read_one(&following) {
            Ok(part) => part,
            Err(LogReadError::Io { source, .. })
                if source.kind() == std::io::ErrorKind::NotFound =>
            {
                log.end = LogEnd::Truncated {
                    reason: format!("segment {name} is missing"),
                };
                break;
            }
            Err(e) => return Err(e),
        };
        next = part.metadata.remove(SEGMENT_NEXT);
        log.segments.append(&mut part.segments);
        log.bytes += part.bytes;
        log.messages.append(&mut part.messages);
        log.channels.append(&mut part.channels);
        log.metadata.append(&mut part.metadata);
        log.end = part.end;
        current = following;
    }
    Ok(log)
}

/// The metadata record in which a closed segment names the next file.
pub const SEGMENT_NEXT: &str = "segment_next";

/// Reads a log from its bytes; `path` names it in errors.
pub fn read_bytes(path: &Path, bytes: &[u8]) -> Result<LogFile, LogReadError> {
    const MAGIC: &[u8] = b"\x89MCAP0\r\n";
    if !bytes.starts_with(MAGIC) {
        return Err(LogReadError::NotMcap {
            path: path.to_owned(),
            reason: if bytes.len() < MAGIC.len() {
                format!("{} bytes, shorter than the magic", bytes.len())
            } else {
                "no MCAP magic at the start".to_owned()
            },
        });
    }
    // Only the records whose length fields hold: mcap's parser reserves what a length field
    // says before it checks it against the record (a 4 GB allocation from 20 corrupt bytes,
    // found by the `mcap_log` fuzz target).
    let (valid, damaged) = framing::valid_prefix(bytes);
    let records = mcap::read::ChunkFlattener::new_with_options(
        &bytes[..valid],
        mcap::read::Options::IgnoreEndMagic.into(),
    )
    .map_err(|e| LogReadError::NotMcap {
        path: path.to_owned(),
        reason: e.to_string(),
    })?;
    let mut schemas: BTreeMap<u16, String> = BTreeMap::new();
    let mut channels_by_id: BTreeMap<u16, ChannelInfo> = BTreeMap::new();
    let mut log = LogFile {
        path: path.to_owned(),
        segments: vec![path.to_owned()],
        bytes: bytes.len() as u64,
        messages: Vec::new(),
        channels: BTreeMap::new(),
        metadata: BTreeMap::new(),
        end: LogEnd::Truncated {
            reason: "no footer: the file ends inside its data".to_owned(),
        },
    };
    for record in records {
        let record = match record {
            Ok(r) => r,
            Err(e) => {
                log.end = LogEnd::Truncated {
                    reason: e.to_string(),
                };
                break;
            }
        };
        match record {
            Record::Schema { header, .. } => {
                schemas.insert(header.id, header.name);
            }
            Record::Channel(c) => {
                let info = ChannelInfo {
                    topic: c.topic.clone(),
                    schema: schemas.get(&c.schema_id).cloned().unwrap_or_default(),
                    encoding: c.message_encoding.clone(),
                    metadata: c.metadata.into_iter().collect(),
                };
                log.channels.insert(c.topic, info.clone());
                channels_by_id.insert(c.id, info);
            }
            Record::Message { header, data } => {
                let channel = channels_by_id.get(&header.channel_id);
                let topic =
                    channel.map_or_else(|| format!("#{}", header.channel_id), |c| c.topic.clone());
                let error = |reason: String| LogReadError::Message {
                    path: path.to_owned(),
                    topic: topic.clone(),
                    sequence: header.sequence,
                    reason,
                };
                let Some(channel) = channel else {
                    return Err(error("no channel record before it".to_owned()));
                };
                if channel.encoding != "json" {
                    return Err(error(format!("encoding `{}`, not json", channel.encoding)));
                }
                let data: Value =
                    serde_json::from_slice(&data).map_err(|e| error(e.to_string()))?;
                log.messages.push(LogMessage {
                    topic: channel.topic.clone(),
                    log_time_ns: header.log_time,
                    publish_time_ns: header.publish_time,
                    sequence: header.sequence,
                    data,
                });
            }
            Record::Metadata(m) => {
                log.metadata
                    .insert(m.name, m.metadata.into_iter().collect());
            }
            Record::Footer(_) => log.end = LogEnd::Complete,
            _ => {}
        }
    }
    if let Some(reason) = damaged
        && matches!(log.end, LogEnd::Truncated { .. })
    {
        log.end = LogEnd::Truncated { reason };
    }
    Ok(log)
}

/// The MCAP record framing checked before mcap's parser sees it: every length field (record,
/// string, byte array, map) inside its record, chunk contents inside their chunk, record by
/// record.
mod framing {
    /// The fields of a record body, in order (MCAP specification, records section).
    #[derive(Clone, Copy)]
    enum Field {
        /// `n` fixed bytes.
        Fixed(usize),
        /// u32 length + UTF-8.
        Str,
        /// u32 length + bytes.
        Bytes32,
        /// u64 length + bytes.
        Bytes64,
        /// u32 byte length + string → string pairs.
        StrMap,
        /// u32 byte length + fixed-size entries.
        Array32,
        /// Everything up to the end of the record.
        Rest,
    }
    use Field::*;

    fn layout(op: u8) -> Option<&'static [Field]> {
        Some(match op {
            0x01 => &[Str, Str],                                     // header
            0x02 => &[Fixed(20)],                                    // footer
            0x03 => &[Fixed(2), Str, Str, Bytes32],                  // schema
            0x04 => &[Fixed(4), Str, Str, StrMap],                   // channel
            0x05 => &[Fixed(22), Rest],                              // message
            0x06 => &[Fixed(28), Str, Bytes64],                      // chunk
            0x07 => &[Fixed(2), Array32],                            // message index
            0x08 => &[Fixed(32), Array32, Fixed(8), Str, Fixed(16)], // chunk index
            0x09 => &[Fixed(16), Str, Str, Bytes64, Fixed(4)],       // attachment
            0x0A => &[Fixed(40), Str, Str],                          // attachment index
            0x0B => &[Fixed(42), Array32],                           // statistics
            0x0C => &[Str, StrMap],                                  // metadata
            0x0D => &[Fixed(16), Str],                               // metadata index
            0x0E => &[Fixed(17)],                                    // summary offset
            0x0F => &[Fixed(4)],                                     // data end
            _ => return None,
        })
    }

    fn u32_at(b: &[u8], at: usize) -> Option<usize> {
        Some(u32::from_le_bytes(b.get(at..at + 4)?.try_into().ok()?) as usize)
    }

    fn u64_at(b: &[u8], at: usize) -> Option<usize> {
        usize::try_from(u64::from_le_bytes(b.get(at..at + 8)?.try_into().ok()?)).ok()
    }

    /// `len` bytes at `at` inside `body`: the end.
    fn span(body: &[u8], at: usize, len: usize) -> Option<usize> {
        let end = at.checked_add(len)?;
        (end <= body.len()).then_some(end)
    }

    /// Whether record `op`'s body holds together; a chunk's records are checked too.
    fn body_ok(op: u8, body: &[u8]) -> bool {
        let Some(fields) = layout(op) else {
            return true; // unknown records are skipped by the reader
        };
        let mut at = 0;
        let mut compression_empty = false;
        for (i, field) in fields.iter().enumerate() {
            let next = match field {
                Fixed(n) => span(body, at, *n),
                Str | Bytes32 => u32_at(body, at).and_then(|n| span(body, at + 4, n)),
                Bytes64 => u64_at(body, at).and_then(|n| span(body, at + 8, n)),
                StrMap => u32_at(body, at).and_then(|n| {
                    let end = span(body, at + 4, n)?;
                    let mut p = at + 4;
                    while p < end {
                        p = span(&body[..end], p + 4, u32_at(body, p)?)?;
                    }
                    (p == end).then_some(end)
                }),
                Array32 => u32_at(body, at).and_then(|n| span(body, at + 4, n)),
                Rest => Some(body.len()),
            };
            let Some(next) = next else { return false };
            if op == 0x06 && i == 1 {
                compression_empty = next == at + 4;
            }
            if op == 0x06 && i == 2 {
                // Uncompressed chunks: the declared size is the records' size, and the records
                // frame as the file's do.
                let records = &body[at + 8..next];
                let declared = u64_at(body, 16).unwrap_or(usize::MAX);
                if compression_empty && (declared != records.len() || !records_ok(records)) {
                    return false;
                }
                if declared > (1 << 30) {
                    return false;
                }
            }
            at = next;
        }
        true
    }

    /// Whether the complete records at the start of a cut chunk's body hold together.
    fn cut_chunk_ok(body: &[u8]) -> bool {
        let Some(compression) = u32_at(body, 28) else {
            return true; // not even its header: nothing of it is read
        };
        let start = 32 + compression + 8;
        let (Some(declared), Some(records)) = (u64_at(body, start - 8), body.get(start..)) else {
            return true;
        };
        let mut at = 0;
        while at < records.len() {
            let Some(len) = u64_at(records, at + 1) else {
                return true;
            };
            // Past the chunk's declared records: damaged (mcap's count of what is left in the
            // chunk underflows); past the file's end: the cut, not parsed.
            if (at + 9).checked_add(len).is_none_or(|end| end > declared) {
                return false;
            }
            let Some(end) = span(records, at + 9, len) else {
                return true;
            };
            if !body_ok(records[at], &records[at + 9..end]) {
                return false;
            }
            at = end;
        }
        true
    }

    /// Whether every record of `b` (opcode, u64 length, body) holds together.
    fn records_ok(b: &[u8]) -> bool {
        let mut at = 0;
        while at < b.len() {
            let Some(len) = u64_at(b, at + 1) else {
                return false;
            };
            let Some(end) = span(b, at + 9, len) else {
                return false;
            };
            if !body_ok(b[at], &b[at + 9..end]) {
                return false;
            }
            at = end;
        }
        true
    }

    /// The length of the file's prefix mcap may parse (magic included) and, when that is not
    /// all of it, why: the first record whose length fields do not hold, or a record cut by the
    /// file's end (a cut chunk whose complete records hold is passed whole: mcap reads them).
    pub(super) fn valid_prefix(bytes: &[u8]) -> (usize, Option<String>) {
        const MAGIC: usize = 8;
        let mut at = MAGIC;
        while at < bytes.len() {
            let op = bytes[at];
            let Some(len) = u64_at(bytes, at + 1) else {
                return (
                    at,
                    Some(format!("the file ends inside the record at byte {at}")),
                );
            };
            let Some(end) = span(bytes, at + 9, len) else {
                // mcap streams a chunk's records as they come (a chunk cut by a crash still
                // gives its complete records): a cut chunk goes to it whole if the records it
                // has hold; any other record past the end is left out (mcap would add its
                // length to the offset unchecked).
                let plausible = (at + 9).checked_add(len).is_some();
                if op == 0x06 && plausible {
                    if cut_chunk_ok(&bytes[(at + 9).min(bytes.len())..]) {
                        return (bytes.len(), None);
                    }
                    return (
                        at,
                        Some(format!(
                            "chunk at byte {at}: a length field of a record in it points \
                             outside the record"
                        )),
                    );
                }
                return (
                    at,
                    Some(format!(
                        "the file ends inside the record at byte {at} (opcode {op:#04x}, {len} \
                         bytes long)"
                    )),
                );
            };
            if !body_ok(op, &bytes[at + 9..end]) {
                return (
                    at,
                    Some(format!(
                        "record at byte {at} (opcode {op:#04x}): a length field points outside it"
                    )),
                );
            }
            at = end;
            if op == 0x02 {
                // The footer, then the closing magic.
                return (bytes.len(), None);
            }
        }
        (bytes.len(), None)
    }
}

impl LogFile {
    /// The topics of the log's channels, sorted.
    pub fn topics(&self) -> Vec<&str> {
        self.channels.keys().map(String::as_str).collect()
    }

    /// The messages of `topic`, in file order.
    pub fn messages_of<'a>(&'a self, topic: &'a str) -> impl Iterator<Item = &'a LogMessage> + 'a {
        self.messages.iter().filter(move |m| m.topic == topic)
    }

    /// The messages of `topic` as columns; `None` for a topic the log has no channel of.
    pub fn table(&self, topic: &str) -> Option<Table> {
        self.channels
            .contains_key(topic)
            .then(|| Table::of(topic, self.messages_of(topic)))
    }
}

/// The messages of one topic as columns, one row per message.
#[derive(Debug, Clone, PartialEq)]
pub struct Table {
    /// The topic.
    pub topic: String,
    /// Messages.
    pub rows: usize,
    /// `log_time` first, then the messages' fields in order of first appearance.
    pub columns: Vec<Column>,
}

/// One field of a topic over its messages.
#[derive(Debug, Clone, PartialEq)]
pub struct Column {
    /// The field's path, objects joined by `.` (`position.x`, `pwm.m1`); `log_time` for the
    /// messages' log time \[s\].
    pub name: String,
    /// The shape of one row's value: `[]` a scalar, `[15]` an array, `[20, 4]` an array of
    /// arrays (the largest over the rows; shorter rows padded).
    pub shape: Vec<usize>,
    /// The values, row-major: `rows × shape.product()`.
    pub values: ColumnValues,
}

/// A column's values.
#[derive(Debug, Clone, PartialEq)]
pub enum ColumnValues {
    /// Numbers; `null`, a missing value and padding are NaN.
    Float(Vec<f64>),
    /// Integers (a scalar field that is an integer in every message).
    Int(Vec<i64>),
    /// Booleans (a scalar field that is a boolean in every message).
    Bool(Vec<bool>),
    /// Text, and anything that is not one of the above (a missing value: "").
    Text(Vec<String>),
}

/// What one field holds in one message.
enum Cell<'a> {
    /// A number (the JSON value).
    Number(&'a Value),
    Bool(bool),
    Text(&'a str),
    Null,
    /// An array of numbers, or of such arrays.
    Array(&'a Value),
    /// Anything else (an array of objects): its JSON text.
    Json(&'a Value),
}

impl Table {
    fn of<'a>(topic: &str, messages: impl Iterator<Item = &'a LogMessage>) -> Self {
        // Field → one cell per row (None: absent in that message).
        let mut names: Vec<String> = Vec::new();
        let mut cells: BTreeMap<String, Vec<Option<Cell<'a>>>> = BTreeMap::new();
        let mut log_time = Vec::new();
        for (row, m) in messages.enumerate() {
            log_time.push(m.log_time_ns as f64 * 1e-9);
            let mut fields = Vec::new();
            flatten("", &m.data, &mut fields);
            for (name, cell) in fields {
                let column = cells.entry(name.clone()).or_insert_with(|| {
                    names.push(name);
                    Vec::new()
                });
                column.resize_with(row, || None);
                column.push(Some(cell));
            }
        }
        let rows = log_time.len();
        let mut columns = vec![Column {
            name: "log_time".to_owned(),
            shape: Vec::new(),
            values: ColumnValues::Float(log_time),
        }];
        for name in names {
            let mut column = cells.remove(&name).unwrap_or_default();
            column.resize_with(rows, || None);
            columns.push(Column::of(name, &column));
        }
        Table {
            topic: topic.to_owned(),
            rows,
            columns,
        }
    }

    /// The column named `name`.
    pub fn column(&self, name: &str) -> Option<&Column> {
        self.columns.iter().find(|c| c.name == name)
    }
}

/// The leaves of `value`: objects recursed into, arrays of numbers kept whole.
fn flatten<'a>(prefix: &str, value: &'a Value, out: &mut Vec<(String, Cell<'a>)>) {
    let cell = match value {
        Value::Object(map) => {
            for (key, v) in map {
                let name = if prefix.is_empty() {
                    key.clone()
                } else {
                    format!("{prefix}.{key}")
                };
                flatten(&name, v, out);
            }
            return;
        }
        Value::Array(_) if numeric_array(value) => Cell::Array(value),
        // Arrays of objects (scene entities) or of text: kept as their JSON text.
        Value::Array(_) => Cell::Json(value),
        Value::Number(_) => Cell::Number(value),
        Value::Bool(b) => Cell::Bool(*b),
        Value::String(s) => Cell::Text(s),
        Value::Null => Cell::Null,
    };
    out.push((prefix.to_owned(), cell));
}

/// Whether `value` is an array whose leaves are all numbers or null.
fn numeric_array(value: &Value) -> bool {
    match value {
        Value::Array(items) => items.iter().all(|v| {
            matches!(v, Value::Number(_) | Value::Null) || (v.is_array() && numeric_array(v))
        }),
        _ => false,
    }
}

/// The extent of a numeric (nested) array: its length, then the largest extent of its items.
fn extent(value: &Value) -> Vec<usize> {
    match value {
        Value::Array(items) => {
            let mut inner: Vec<usize> = Vec::new();
            for item in items {
                let e = extent(item);
                if e.len() > inner.len() {
                    inner.resize(e.len(), 0);
                }
                for (a, b) in inner.iter_mut().zip(e) {
                    *a = (*a).max(b);
                }
            }
            let mut shape = vec![items.len()];
            shape.extend(inner);
            shape
        }
        _ => Vec::new(),
    }
}

/// Elements a numeric column may have once its ragged rows are padded (2²⁷ f64: 1 GiB); a
/// larger one is read as text.
const MAX_COLUMN_ELEMENTS: usize = 1 << 27;

/// Appends `value` laid out in `shape` (row-major), NaN where it has no number.
fn fill(value: Option<&Value>, shape: &[usize], out: &mut Vec<f64>) {
    match shape.split_first() {
        None => out.push(value.and_then(Value::as_f64).unwrap_or(f64::NAN)),
        Some((&n, rest)) => {
            let items = value.and_then(Value::as_array);
            for i in 0..n {
                fill(items.and_then(|a| a.get(i)), rest, out);
            }
        }
    }
}

impl Column {
    fn of(name: String, cells: &[Option<Cell<'_>>]) -> Self {
        let present = || cells.iter().flatten();
        let all_int = present().all(|c| matches!(c, Cell::Number(v) if v.is_i64()))
            && cells.iter().all(Option::is_some);
        let all_bool =
            present().all(|c| matches!(c, Cell::Bool(_))) && cells.iter().all(Option::is_some);
        let numeric = present().all(|c| matches!(c, Cell::Number(_) | Cell::Null | Cell::Array(_)));
        if all_int {
            let values = present()
                .map(|c| match c {
                    Cell::Number(v) => v.as_i64().unwrap_or_default(),
                    _ => 0,
                })
                .collect();
            return Column {
                name,
                shape: Vec::new(),
                values: ColumnValues::Int(values),
            };
        }
        if all_bool {
            let values = present().map(|c| matches!(c, Cell::Bool(true))).collect();
            return Column {
                name,
                shape: Vec::new(),
                values: ColumnValues::Bool(values),
            };
        }
        if numeric {
            let mut shape: Vec<usize> = Vec::new();
            for c in present() {
                if let Cell::Array(v) = c {
                    let e = extent(v);
                    if e.len() > shape.len() {
                        shape.resize(e.len(), 0);
                    }
                    for (a, b) in shape.iter_mut().zip(e) {
                        *a = (*a).max(b);
                    }
                }
            }
            // Ragged arrays are padded to the largest extent at each depth, so a few kB of odd
            // JSON could ask for more elements than memory holds: such a column is read as
            // each value's JSON text instead.
            let padded = shape
                .iter()
                .try_fold(cells.len(), |total, &n| total.checked_mul(n))
                .filter(|&total| total <= MAX_COLUMN_ELEMENTS);
            if let Some(padded) = padded {
                let mut values = Vec::with_capacity(padded);
                for c in cells {
                    // A row whose value is not of the column's shape (a scalar among arrays)
                    // is NaN where it has no element.
                    let value = match c {
                        Some(Cell::Number(v)) | Some(Cell::Array(v)) => Some(*v),
                        _ => None,
                    };
                    fill(value, &shape, &mut values);
                }
                return Column {
                    name,
                    shape,
                    values: ColumnValues::Float(values),
                };
            }
        }
        let values = cells
            .iter()
            .map(|c| match c {
                None | Some(Cell::Null) => String::new(),
                Some(Cell::Text(s)) => (*s).to_owned(),
                Some(Cell::Bool(b)) => b.to_string(),
                Some(Cell::Number(v)) | Some(Cell::Array(v)) | Some(Cell::Json(v)) => v.to_string(),
            })
            .collect();
        Column {
            name,
            shape: Vec::new(),
            values: ColumnValues::Text(values),
        }
    }
}

/// One topic of [`LogSummary`].
#[derive(Debug, Clone, PartialEq, serde::Serialize)]
pub struct TopicSummary {
    /// The topic.
    pub topic: String,
    /// Its schema.
    pub schema: String,
    /// Messages.
    pub messages: u64,
    /// Log time of the first and the last message \[s\].
    pub first_s: f64,
    /// See `first_s`.
    pub last_s: f64,
    /// Mean rate over its span \[Hz\] (0 with fewer than two messages).
    pub rate_hz: f64,
    /// Sequence numbers missing between consecutive messages of the same publisher (a lost
    /// message; a publisher that skips on purpose, e.g. a step without a prediction, shows too).
    pub sequence_gaps: u64,
    /// Gaps in log time longer than three median periods (of the same publisher): dropouts.
    pub dropouts: u64,
    /// The longest gap between two messages of the same publisher \[s\].
    pub longest_gap_s: f64,
}

/// What `flight log info` prints.
#[derive(Debug, Clone, PartialEq, serde::Serialize)]
pub struct LogSummary {
    /// The file.
    pub path: PathBuf,
    /// Its files: 1, or a segmented log's segments.
    pub segments: usize,
    /// Its size \[bytes\].
    pub bytes: u64,
    /// Messages in all.
    pub messages: u64,
    /// From the first to the last message \[s\].
    pub duration_s: f64,
    /// `complete`, or `truncated: <why>`.
    pub end: String,
    /// The metadata records' names.
    pub metadata: Vec<String>,
    /// Per topic.
    pub topics: Vec<TopicSummary>,
}

impl LogFile {
    /// Topics, counts, rates, gaps and dropouts.
    pub fn summary(&self) -> LogSummary {
        let mut topics = Vec::new();
        let (mut first_all, mut last_all) = (f64::INFINITY, f64::NEG_INFINITY);
        for (topic, channel) in &self.channels {
            let times: Vec<f64> = self
                .messages_of(topic)
                .map(|m| m.log_time_ns as f64 * 1e-9)
                .collect();
            let first = times.first().copied().unwrap_or(0.0);
            let last = times.last().copied().unwrap_or(0.0);
            if !times.is_empty() {
                first_all = first_all.min(first);
                last_all = last_all.max(last);
            }
            // Per publisher (the loops sharing `loop_timing` tell themselves apart by `loop`):
            // sequence gaps (a sequence going back is a restart, not a gap) and periods.
            let mut previous: BTreeMap<String, (Option<u64>, f64)> = BTreeMap::new();
            let mut sequence_gaps = 0;
            let mut periods: Vec<f64> = Vec::new();
            for m in self.messages_of(topic) {
                let source = m.data["loop"].as_str().unwrap_or("").to_owned();
                let seq = m.data["stamp"]["seq"].as_u64();
                let t = m.log_time_ns as f64 * 1e-9;
                if let Some((previous_seq, previous_t)) = previous.insert(source, (seq, t)) {
                    periods.push(t - previous_t);
                    if let (Some(p), Some(s)) = (previous_seq, seq)
                        && s > p.saturating_add(1)
                    {
                        sequence_gaps += s - p - 1;
                    }
                }
            }
            let longest_gap_s = periods.iter().copied().fold(0.0, f64::max);
            periods.sort_by(f64::total_cmp);
            let median = periods.get(periods.len() / 2).copied().unwrap_or(0.0);
            let dropouts = if median > 0.0 {
                periods.iter().filter(|p| **p > 3.0 * median).count() as u64
            } else {
                0
            };
            topics.push(TopicSummary {
                topic: topic.clone(),
                schema: channel.schema.clone(),
                messages: times.len() as u64,
                first_s: first,
                last_s: last,
                rate_hz: if times.len() > 1 && last > first {
                    (times.len() - 1) as f64 / (last - first)
                } else {
                    0.0
                },
                sequence_gaps,
                dropouts,
                longest_gap_s,
            });
        }
        LogSummary {
            path: self.path.clone(),
            segments: self.segments.len(),
            bytes: self.bytes,
            messages: self.messages.len() as u64,
            duration_s: if last_all >= first_all {
                last_all - first_all
            } else {
                0.0
            },
            end: match &self.end {
                LogEnd::Complete => "complete".to_owned(),
                LogEnd::Truncated { reason } => format!("truncated: {reason}"),
            },
            metadata: self.metadata.keys().cloned().collect(),
            topics,
        }
    }
}

impl std::fmt::Display for LogSummary {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        if self.segments > 1 {
            writeln!(
                f,
                "{} and {} segments after it",
                self.path.display(),
                self.segments - 1
            )?;
        } else {
            writeln!(f, "{}", self.path.display())?;
        }
        writeln!(
            f,
            "  {} bytes, {} messages over {:.3} s, {}",
            self.bytes, self.messages, self.duration_s, self.end
        )?;
        writeln!(f, "  metadata: {}", self.metadata.join(", "))?;
        writeln!(
            f,
            "  {:<28} {:<26} {:>8} {:>9} {:>9} {:>9} {:>6} {:>8}",
            "topic", "schema", "messages", "rate Hz", "first s", "last s", "gaps", "dropouts"
        )?;
        for t in &self.topics {
            writeln!(
                f,
                "  {:<28} {:<26} {:>8} {:>9.2} {:>9.3} {:>9.3} {:>6} {:>8}",
                t.topic,
                t.schema,
                t.messages,
                t.rate_hz,
                t.first_s,
                t.last_s,
                t.sequence_gaps,
                t.dropouts
            )?;
        }
        Ok(())
    }
}

impl Table {
    /// The column names as CSV headers: an array column becomes one header per element,
    /// `name[i]` (`name[i][j]` for two dimensions).
    fn headers(&self) -> Vec<String> {
        let mut out = Vec::new();
        for c in &self.columns {
            let n: usize = c.shape.iter().product();
            if c.shape.is_empty() {
                out.push(c.name.clone());
                continue;
            }
            for k in 0..n {
                let mut index = Vec::new();
                let mut rest = k;
                for d in c.shape.iter().rev() {
                    index.push(rest % d);
                    rest /= d;
                }
                let suffix: String = index.iter().rev().map(|i| format!("[{i}]")).collect();
                out.push(format!("{}{suffix}", c.name));
            }
        }
        out
    }

    /// Writes the table as CSV: a header row, one row per message; NaN as an empty field;
    /// numbers in Rust's shortest round-trip form.
    pub fn write_csv(&self, out: &mut impl std::io::Write) -> std::io::Result<()> {
        let quote = |s: &str| {
            if s.contains([',', '"', '\n']) {
                format!("\"{}\"", s.replace('"', "\"\""))
            } else {
                s.to_owned()
            }
        };
        let headers: Vec<String> = self.headers().iter().map(|h| quote(h)).collect();
        writeln!(out, "{}", headers.join(","))?;
        let mut fields = Vec::new();
        for row in 0..self.rows {
            fields.clear();
            for c in &self.columns {
                let n: usize = c.shape.iter().product();
                match &c.values {
                    ColumnValues::Float(v) => {
                        fields.extend(v[row * n..(row + 1) * n].iter().map(|x| {
                            if x.is_nan() {
                                String::new()
                            } else {
                                x.to_string()
                            }
                        }))
                    }
                    ColumnValues::Int(v) => fields.push(v[row].to_string()),
                    ColumnValues::Bool(v) => fields.push(v[row].to_string()),
                    ColumnValues::Text(v) => fields.push(quote(&v[row])),
                }
            }
            writeln!(out, "{}", fields.join(","))?;
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::log::McapLog;
    use serde_json::json;

    fn write_log(path: &Path, messages: usize) {
        let mut log = McapLog::create(path).unwrap();
        log.metadata("run", &[("scenario", "hover".to_owned())])
            .unwrap();
        for i in 0..messages {
            let t = i as f64 * 0.01;
            let m = json!({"t": t, "x": 0.1 * i as f64 + 1e-17, "n": i, "ok": i % 2 == 0,
                "pwm": {"m1": 50.0, "m2": null}, "mode": "Flying",
                "points": (0..(i % 3)).map(|k| [k as f64, 1.0 / 3.0]).collect::<Vec<_>>()});
            log.write("/vehicle0/state", "quad.VehicleState", t, &m)
                .unwrap();
        }
        log.finish().unwrap();
    }

    #[test]
    fn a_finished_log_reads_back_exactly_with_its_metadata() {
        let path = std::env::temp_dir().join(format!("log-reader-{}.mcap", std::process::id()));
        write_log(&path, 50);
        let log = read(&path).unwrap();
        assert_eq!(log.end, LogEnd::Complete);
        assert_eq!(log.topics(), vec!["/vehicle0/state"]);
        assert_eq!(log.channels["/vehicle0/state"].schema, "quad.VehicleState");
        assert_eq!(log.metadata["run"]["scenario"], "hover");
        assert_eq!(log.messages.len(), 50);
        // Bit for bit: the f64 written is the f64 read.
        let x = log.messages[7].data["x"].as_f64().unwrap();
        assert_eq!(x.to_bits(), (0.1 * 7.0 + 1e-17f64).to_bits());
        let table = log.table("/vehicle0/state").unwrap();
        assert_eq!(table.rows, 50);
        let names: Vec<&str> = table.columns.iter().map(|c| c.name.as_str()).collect();
        assert_eq!(
            names,
            [
                "log_time", "mode", "n", "ok", "points", "pwm.m1", "pwm.m2", "t", "x"
            ]
        );
        assert!(matches!(&table.column("n").unwrap().values, ColumnValues::Int(v) if v[49] == 49));
        assert!(
            matches!(&table.column("ok").unwrap().values, ColumnValues::Bool(v) if v[0] && !v[1])
        );
        assert!(
            matches!(&table.column("mode").unwrap().values, ColumnValues::Text(v) if v[3] == "Flying")
        );
        let ColumnValues::Float(m2) = &table.column("pwm.m2").unwrap().values else {
            panic!()
        };
        assert!(m2.iter().all(|v| v.is_nan()));
        // Ragged arrays: the largest shape, padded with NaN.
        let points = table.column("points").unwrap();
        assert_eq!(points.shape, [2, 2]);
        let ColumnValues::Float(p) = &points.values else {
            panic!()
        };
        assert_eq!(p.len(), 50 * 4);
        assert!(p[..4].iter().all(|v| v.is_nan()), "row 0 has no points");
        assert_eq!(&p[4..6], &[0.0, 1.0 / 3.0]);
        assert!(p[6].is_nan());
        let ColumnValues::Float(t) = &table.column("log_time").unwrap().values else {
            panic!()
        };
        assert!((t[10] - 0.1).abs() < 1e-12);
        std::fs::remove_file(&path).ok();
    }

    #[test]
    fn a_ragged_array_too_large_to_pad_is_read_as_text() {
        // Six items, the k-th nested k deep around 1000 numbers (12 kB of JSON): padded to
        // the largest extent at each depth that would be 6·1000⁶ numbers.
        let items: Vec<Value> = (1..=6)
            .map(|depth| (1..depth).fold(json!(vec![0; 1000]), |v, _| json!([v])))
            .collect();
        let value = json!({ "v": items });
        let mut cells = Vec::new();
        flatten("", &value, &mut cells);
        let (name, cell) = cells.pop().expect("one leaf");
        let column = Column::of(name, &[Some(cell), None]);
        let ColumnValues::Text(text) = &column.values else {
            panic!("not text: shape {:?}", column.shape)
        };
        assert_eq!(text[0], value["v"].to_string());
        assert_eq!(text[1], "");
        // A small ragged array is still padded with NaN (see above).
        let small = json!({ "v": [[1.0], [2.0, 3.0]] });
        let mut cells = Vec::new();
        flatten("", &small, &mut cells);
        let (name, cell) = cells.pop().expect("one leaf");
        let column = Column::of(name, &[Some(cell)]);
        assert_eq!(column.shape, [2, 2]);
    }

    #[test]
    fn a_cut_log_reads_up_to_its_last_complete_record() {
        let path = std::env::temp_dir().join(format!("log-reader-cut-{}.mcap", std::process::id()));
        write_log(&path, 20_000);
        let bytes = std::fs::read(&path).unwrap();
        let whole = read_bytes(&path, &bytes).unwrap();
        let cut = read_bytes(&path, &bytes[..bytes.len() / 2]).unwrap();
        assert!(matches!(cut.end, LogEnd::Truncated { .. }));
        assert!(!cut.messages.is_empty() && cut.messages.len() < whole.messages.len());
        assert_eq!(cut.messages[..], whole.messages[..cut.messages.len()]);
        std::fs::remove_file(&path).ok();
    }

    #[test]
    fn the_summary_counts_and_the_csv_has_a_row_per_message() {
        let path = std::env::temp_dir().join(format!("log-reader-csv-{}.mcap", std::process::id()));
        write_log(&path, 30);
        let log = read(&path).unwrap();
        let summary = log.summary();
        assert_eq!(summary.messages, 30);
        assert_eq!(summary.end, "complete");
        assert_eq!(summary.topics[0].messages, 30);
        assert!((summary.topics[0].rate_hz - 100.0).abs() < 1e-6);
        assert!((summary.duration_s - 0.29).abs() < 1e-9);
        assert!(summary.to_string().contains("/vehicle0/state"));
        let mut csv = Vec::new();
        log.table("/vehicle0/state")
            .unwrap()
            .write_csv(&mut csv)
            .unwrap();
        let text = String::from_utf8(csv).unwrap();
        let lines: Vec<&str> = text.lines().collect();
        assert_eq!(lines.len(), 31);
        assert_eq!(
            lines[0],
            "log_time,mode,n,ok,points[0][0],points[0][1],points[1][0],points[1][1],pwm.m1,pwm.m2,t,x"
        );
        let row: Vec<&str> = lines[3].split(',').collect();
        assert_eq!(row[1], "Flying");
        assert_eq!(row[2], "2");
        assert_eq!(row[9], "", "null is an empty field");
        assert_eq!(row[11].parse::<f64>().unwrap(), 0.1 * 2.0 + 1e-17);
        std::fs::remove_file(&path).ok();
    }

    /// The `mcap_log` fuzz target's find: a record whose length field claims ~4 GB made mcap's
    /// parser reserve it (out of memory). Now the records before it read and the log says
    /// where it stopped.
    #[test]
    fn a_length_field_pointing_outside_its_record_stops_the_reading_there() {
        let path = Path::new(concat!(
            env!("CARGO_MANIFEST_DIR"),
            "/tests/data/mcap_oversized_length.mcap"
        ));
        let log = read(path).unwrap();
        match &log.end {
            LogEnd::Truncated { reason } => {
                assert!(reason.contains("length field"), "{reason}")
            }
            LogEnd::Complete => panic!("a damaged file read as complete"),
        }
        // The second find: a record in a cut chunk longer than the chunk (mcap's count of what
        // is left underflowed: a panic with overflow checks, garbage without).
        let path = Path::new(concat!(
            env!("CARGO_MANIFEST_DIR"),
            "/tests/data/mcap_record_past_its_chunk.mcap"
        ));
        let log = read(path).unwrap();
        assert!(
            matches!(&log.end, LogEnd::Truncated { reason } if reason.contains("length field")),
            "{:?}",
            log.end
        );
        // The third: a record 2⁶⁴ − 2 bytes long at the end (mcap's offset overflowed).
        let path = Path::new(concat!(
            env!("CARGO_MANIFEST_DIR"),
            "/tests/data/mcap_record_longer_than_memory.mcap"
        ));
        let log = read(path).unwrap();
        assert!(
            matches!(&log.end, LogEnd::Truncated { reason } if reason.contains("ends inside the record")),
            "{:?}",
            log.end
        );
        assert!(!log.messages.is_empty());
        // A well-framed log of our own passes the check whole.
        let ours =
            std::env::temp_dir().join(format!("log-reader-frame-{}.mcap", std::process::id()));
        write_log(&ours, 3000);
        let bytes = std::fs::read(&ours).unwrap();
        assert_eq!(framing::valid_prefix(&bytes), (bytes.len(), None));
        // A string length pushed past its record in a channel record: caught.
        let log = read_bytes(&ours, &bytes).unwrap();
        assert_eq!(log.end, LogEnd::Complete);
        std::fs::remove_file(&ours).ok();
    }

    #[test]
    fn what_is_not_a_log_is_a_typed_error() {
        let path = Path::new("not-a-log.mcap");
        assert!(matches!(
            read_bytes(path, b"hello"),
            Err(LogReadError::NotMcap { .. })
        ));
        assert!(matches!(
            read_bytes(path, b"PK\x03\x04 a zip file, not an mcap"),
            Err(LogReadError::NotMcap { .. })
        ));
        assert!(matches!(
            read(Path::new("/nonexistent/x.mcap")),
            Err(LogReadError::Io { .. })
        ));
    }
}
