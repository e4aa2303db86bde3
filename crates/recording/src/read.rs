//! Reading a recording record by record, with the byte offset of anything damaged: a killed
//! recorder's file (no summary, a torn last chunk) and a corrupt one still give every message
//! of their intact chunks.

use std::borrow::Cow;
use std::collections::{BTreeMap, HashMap};
use std::path::{Path, PathBuf};
use std::sync::Arc;

use mcap::records::Record;

use messages::{Names, Room, TopicKind, WIRE_VERSION};

use crate::layout;

const MAGIC: &[u8; 8] = b"\x89MCAP0\r\n";
const OP_FOOTER: u8 = 0x02;
const OP_DATA_END: u8 = 0x0F;
/// Opcode (1) and length (8) in front of every record.
const RECORD_HEAD: usize = 9;

#[derive(Debug, thiserror::Error)]
pub enum OpenError {
    /// The file could not be read or written: the I/O or MCAP error is its source.
    #[error("{}", path.display())]
    Io {
        path: PathBuf,
        #[source]
        source: Box<dyn std::error::Error + Send + Sync>,
    },
    #[error("{path}: not an MCAP file (no magic at offset 0)")]
    NotMcap { path: PathBuf },
    #[error(
        "{path}: no eyegate session metadata: not an eyegate recording, or damaged at the start"
    )]
    NoSession { path: PathBuf },
    #[error(
        "{path}: recorded with wire version {found}; this build speaks {WIRE_VERSION} \
         (replay it with the eyegate version that recorded it)"
    )]
    WireVersion { path: PathBuf, found: String },
}

/// Where a file stops being readable, and why.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct Damage {
    pub offset: u64,
    pub what: String,
}

impl std::fmt::Display for Damage {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "offset {}: {}", self.offset, self.what)
    }
}

/// A channel as the file declares it.
#[derive(Debug)]
pub struct ChannelInfo {
    pub id: u16,
    pub topic: String,
    pub message_encoding: String,
    pub schema_name: String,
    pub schema_encoding: String,
    pub schema: Vec<u8>,
    /// What the topic carries, if it is a bus key of the recorded room.
    pub kind: Option<TopicKind>,
}

/// One thing in the file, in file order.
pub enum Entry<'a> {
    Message {
        channel: Arc<ChannelInfo>,
        sequence: u32,
        log_ns: i64,
        publish_ns: i64,
        data: Cow<'a, [u8]>,
    },
    Attachment {
        name: String,
        media_type: String,
        data: Cow<'a, [u8]>,
    },
    Metadata {
        name: String,
        map: BTreeMap<String, String>,
    },
}

/// A recording mapped into memory.
pub struct Recording {
    path: PathBuf,
    map: memmap2::Mmap,
    names: Names,
    session: BTreeMap<String, String>,
}

impl Recording {
    /// Opens a file and reads its session metadata; refuses another wire version.
    pub fn open(path: &Path) -> Result<Recording, OpenError> {
        let io = |source: Box<dyn std::error::Error + Send + Sync>| OpenError::Io {
            path: path.to_owned(),
            source,
        };
        let file = std::fs::File::open(path).map_err(|e| io(e.into()))?;
        // SAFETY: the map is read-only; a recorder still appending to the file only adds
        // bytes past the length mapped here.
        let map = unsafe { memmap2::Mmap::map(&file) }.map_err(|e| io(e.into()))?;
        if map.len() < MAGIC.len() || &map[..MAGIC.len()] != MAGIC {
            return Err(OpenError::NotMcap {
                path: path.to_owned(),
            });
        }
        let placeholder = Names::new(Room::new("unknown").map_err(|e| io(e.into()))?);
        let mut recording = Recording {
            path: path.to_owned(),
            map,
            names: placeholder,
            session: BTreeMap::new(),
        };
        let session = recording
            .entries()
            .take(16)
            .find_map(|entry| match entry {
                Ok(Entry::Metadata { name, map }) if name == layout::SESSION_METADATA => Some(map),
                _ => None,
            })
            .ok_or_else(|| OpenError::NoSession {
                path: path.to_owned(),
            })?;
        let found = session.get("wire_version").cloned().unwrap_or_default();
        if found != WIRE_VERSION.to_string() {
            return Err(OpenError::WireVersion {
                path: path.to_owned(),
                found,
            });
        }
        let room = session
            .get("room")
            .and_then(|r| Room::new(r).ok())
            .ok_or_else(|| OpenError::NoSession {
                path: path.to_owned(),
            })?;
        recording.names = Names::new(room);
        recording.session = session;
        Ok(recording)
    }

    pub fn path(&self) -> &Path {
        &self.path
    }

    pub fn len(&self) -> u64 {
        self.map.len() as u64
    }

    pub fn is_empty(&self) -> bool {
        self.map.is_empty()
    }

    /// The names of the recorded room.
    pub fn names(&self) -> &Names {
        &self.names
    }

    pub fn session(&self) -> &BTreeMap<String, String> {
        &self.session
    }

    /// Every entry in file order; a damaged record gives one `Err` with its offset, and the
    /// reading goes on after it where its length allows, or ends.
    pub fn entries(&self) -> Entries<'_> {
        Entries {
            bytes: &self.map,
            at: MAGIC.len(),
            names: &self.names,
            channels: HashMap::new(),
            schemas: HashMap::new(),
            pending: Vec::new(),
            done: false,
            finished: false,
        }
    }
}

/// Entries read ahead, per chunk, by [`Recording::entries_ahead`]'s reader thread.
const AHEAD_CHUNKS: usize = 4;

/// One chunk's entries (or a record outside chunks), and the offset reached after them.
struct Batch<'a> {
    entries: Vec<Result<Entry<'a>, Damage>>,
    offset: u64,
    finished: bool,
}

impl Recording {
    /// [`Recording::entries`], read and decompressed by a thread of its own up to
    /// [`AHEAD_CHUNKS`] chunks ahead of `consume`: on a machine with a core to spare the
    /// decompression and copies overlap what `consume` does with the entries. The same
    /// entries in the same order as [`Recording::entries`].
    pub fn entries_ahead<R>(&self, consume: impl FnOnce(&mut Ahead<'_>) -> R) -> R {
        std::thread::scope(|scope| {
            let (tx, rx) = std::sync::mpsc::sync_channel::<Batch<'_>>(AHEAD_CHUNKS);
            scope.spawn(move || {
                let mut entries = self.entries();
                loop {
                    let mut batch = Vec::new();
                    // A chunk's entries come out of `pending` one by one: one batch.
                    while let Some(entry) = entries.next() {
                        batch.push(entry);
                        if entries.pending.is_empty() {
                            break;
                        }
                    }
                    let end = batch.is_empty();
                    let sent = tx.send(Batch {
                        entries: batch,
                        offset: entries.offset(),
                        finished: entries.finished(),
                    });
                    if end || sent.is_err() {
                        return;
                    }
                }
            });
            let mut ahead = Ahead {
                rx,
                batch: Vec::new().into_iter(),
                offset: MAGIC.len() as u64,
                finished: false,
            };
            consume(&mut ahead)
        })
    }
}

/// The iterator of [`Recording::entries_ahead`].
pub struct Ahead<'a> {
    rx: std::sync::mpsc::Receiver<Batch<'a>>,
    batch: std::vec::IntoIter<Result<Entry<'a>, Damage>>,
    offset: u64,
    finished: bool,
}

impl Ahead<'_> {
    /// Byte offset the reader thread had reached at the batch being handed out.
    pub fn offset(&self) -> u64 {
        self.offset
    }

    /// True once the file's footer (or data end) was reached: the file was closed cleanly.
    pub fn finished(&self) -> bool {
        self.finished
    }
}

impl<'a> Iterator for Ahead<'a> {
    type Item = Result<Entry<'a>, Damage>;

    fn next(&mut self) -> Option<Self::Item> {
        loop {
            if let Some(entry) = self.batch.next() {
                return Some(entry);
            }
            let batch = self.rx.recv().ok()?;
            self.offset = batch.offset;
            self.finished = batch.finished;
            if batch.entries.is_empty() {
                return None;
            }
            self.batch = batch.entries.into_iter();
        }
    }
}

/// The iterator of [`Recording::entries`].
pub struct Entries<'a> {
    bytes: &'a [u8],
    at: usize,
    names: &'a Names,
    channels: HashMap<u16, Arc<ChannelInfo>>,
    schemas: HashMap<u16, (String, String, Vec<u8>)>,
    /// Entries of the chunk being read, reversed.
    pending: Vec<Result<Entry<'a>, Damage>>,
    done: bool,
    finished: bool,
}

impl<'a> Entries<'a> {
    /// True once the file's footer (or data end) was reached: the file was closed cleanly.
    pub fn finished(&self) -> bool {
        self.finished
    }

    /// Byte offset reached.
    pub fn offset(&self) -> u64 {
        self.at as u64
    }

    fn damage(&mut self, offset: usize, what: String) -> Option<Result<Entry<'a>, Damage>> {
        Some(Err(Damage {
            offset: offset as u64,
            what,
        }))
    }

    /// Handles one record; chunks expand into `pending`.
    fn record(&mut self, offset: usize, record: Record<'a>) -> Option<Result<Entry<'a>, Damage>> {
        match record {
            Record::Schema { header, data } => {
                self.schemas
                    .insert(header.id, (header.name, header.encoding, data.into_owned()));
                None
            }
            Record::Channel(channel) => {
                let (schema_name, schema_encoding, schema) = self
                    .schemas
                    .get(&channel.schema_id)
                    .cloned()
                    .unwrap_or_default();
                let kind = self.names.classify(&channel.topic);
                self.channels.insert(
                    channel.id,
                    Arc::new(ChannelInfo {
                        id: channel.id,
                        topic: channel.topic,
                        message_encoding: channel.message_encoding,
                        schema_name,
                        schema_encoding,
                        schema,
                        kind,
                    }),
                );
                None
            }
            Record::Message { header, data } => match self.channels.get(&header.channel_id) {
                Some(channel) => Some(Ok(Entry::Message {
                    channel: channel.clone(),
                    sequence: header.sequence,
                    log_ns: header.log_time as i64,
                    publish_ns: header.publish_time as i64,
                    data,
                })),
                None => self.damage(
                    offset,
                    format!("message on undeclared channel {}", header.channel_id),
                ),
            },
            Record::Chunk { header, data } => {
                let reader = match mcap::read::ChunkReader::new(header, &data) {
                    Ok(reader) => reader,
                    Err(e) => return self.damage(offset, format!("chunk: {e}")),
                };
                // The chunk's CRC is checked at its end: nothing of it counts before that,
                // so a damaged chunk is skipped whole rather than read as garbage.
                let mut records = Vec::new();
                for record in reader {
                    match record {
                        Ok(record) => records.push(record.into_owned()),
                        Err(e) => return self.damage(offset, format!("chunk skipped: {e}")),
                    }
                }
                let mut entries = Vec::new();
                for record in records {
                    if let Some(entry) = self.record(offset, record) {
                        entries.push(entry);
                    }
                }
                entries.reverse();
                self.pending = entries;
                None
            }
            Record::Attachment { header, data, .. } => Some(Ok(Entry::Attachment {
                name: header.name,
                media_type: header.media_type,
                data,
            })),
            Record::Metadata(metadata) => Some(Ok(Entry::Metadata {
                name: metadata.name,
                map: metadata.metadata,
            })),
            _ => None,
        }
    }
}

impl<'a> Iterator for Entries<'a> {
    type Item = Result<Entry<'a>, Damage>;

    fn next(&mut self) -> Option<Self::Item> {
        loop {
            if let Some(entry) = self.pending.pop() {
                return Some(entry);
            }
            if self.done {
                return None;
            }
            let offset = self.at;
            let rest = &self.bytes[offset..];
            if rest.is_empty() {
                self.done = true;
                return self.damage(
                    offset,
                    "the file ends without a footer (the recorder did not stop cleanly; \
                     `eyegate recording recover` writes a complete copy)"
                        .into(),
                );
            }
            if rest.len() < RECORD_HEAD {
                self.done = true;
                return self.damage(
                    offset,
                    format!("truncated: {} bytes of a record header", rest.len()),
                );
            }
            let op = rest[0];
            let mut len_bytes = [0u8; 8];
            len_bytes.copy_from_slice(&rest[1..RECORD_HEAD]);
            let len = u64::from_le_bytes(len_bytes);
            let available = (rest.len() - RECORD_HEAD) as u64;
            if len > available {
                self.done = true;
                return self.damage(
                    offset,
                    format!(
                        "truncated: record 0x{op:02x} of {len} bytes, {available} bytes left in \
                         the file"
                    ),
                );
            }
            let body = &rest[RECORD_HEAD..RECORD_HEAD + len as usize];
            self.at = offset + RECORD_HEAD + len as usize;
            if op == OP_FOOTER || op == OP_DATA_END {
                // The summary after the data end repeats what the data section said.
                self.done = true;
                self.finished = true;
                continue;
            }
            match mcap::read::parse_record(op, body) {
                Ok(record) => {
                    if let Some(entry) = self.record(offset, record) {
                        return Some(entry);
                    }
                }
                Err(e) => return self.damage(offset, format!("record 0x{op:02x}: {e}")),
            }
        }
    }
}
