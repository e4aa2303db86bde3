//! Writing one recording file: chunked, compressed, flushed on a timer so a killed recorder
//! loses at most the open chunk.

use std::collections::{BTreeMap, HashMap};
use std::fs::File;
use std::io::BufWriter;
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::{Arc, mpsc};
use std::time::Instant;

use mcap::records::{MessageHeader, Metadata};
use mcap::{Attachment, Compression, WriteOptions};

use messages::Names;

use crate::image::{self, ImageCodec};
use crate::layout::{
    self, Channels, Deletion, FrameRecord, JSON, JSON_SCHEMA, PROFILE, RecorderStats, Undecodable,
};

#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Compressor {
    Zstd,
    Lz4,
    None,
}

impl std::str::FromStr for Compressor {
    type Err = String;
    fn from_str(text: &str) -> Result<Self, Self::Err> {
        match text {
            "zstd" => Ok(Compressor::Zstd),
            "lz4" => Ok(Compressor::Lz4),
            "none" => Ok(Compressor::None),
            other => Err(format!(
                "unknown compression {other:?}; expected zstd, lz4 or none"
            )),
        }
    }
}

#[derive(Clone, Debug)]
pub struct WriterOptions {
    pub compression: Compressor,
    /// Uncompressed bytes per chunk: what a crash may lose at most, besides the last second.
    pub chunk_bytes: u64,
    /// Make each flush durable (`fdatasync`), from a thread of its own so that the writer never
    /// waits on the disk: a power cut then loses what was not yet flushed and the sync under
    /// way. A killed process loses only what was not yet flushed, with or without it.
    pub sync: bool,
    /// How frames' pixels are stored.
    pub images: ImageCodec,
}

impl Default for WriterOptions {
    fn default() -> Self {
        WriterOptions {
            compression: Compressor::Zstd,
            chunk_bytes: 4 << 20,
            sync: true,
            images: ImageCodec::Png,
        }
    }
}

/// What making the flushes durable has cost so far.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct SyncCost {
    pub syncs: u64,
    pub failed: u64,
    pub mean_ms: f64,
    pub max_ms: f64,
}

#[derive(Default)]
struct SyncCounts {
    syncs: AtomicU64,
    failed: AtomicU64,
    total_us: AtomicU64,
    max_us: AtomicU64,
}

/// The thread that syncs the file after each flush; requests that come while it syncs are
/// one request (the next sync covers them all).
struct Syncer {
    request: Option<mpsc::SyncSender<()>>,
    counts: Arc<SyncCounts>,
}

impl Syncer {
    fn start(file: File) -> Syncer {
        let (request, requests) = mpsc::sync_channel::<()>(1);
        let counts = Arc::new(SyncCounts::default());
        let counting = counts.clone();
        // Detached: it ends after the last sync once the writer lets go of the file.
        let spawned = std::thread::Builder::new()
            .name("fsync".into())
            .spawn(move || {
                while requests.recv().is_ok() {
                    let started = Instant::now();
                    let synced = file.sync_data();
                    let us = started.elapsed().as_micros() as u64;
                    if synced.is_err() {
                        counting.failed.fetch_add(1, Ordering::Relaxed);
                    }
                    counting.syncs.fetch_add(1, Ordering::Relaxed);
                    counting.total_us.fetch_add(us, Ordering::Relaxed);
                    counting.max_us.fetch_max(us, Ordering::Relaxed);
                }
                // The last one, once the file is complete.
                let _ = file.sync_data();
            });
        Syncer {
            // No thread, no syncs: counted as failed at every flush.
            request: spawned.is_ok().then_some(request),
            counts,
        }
    }

    fn request(&self) {
        match &self.request {
            Some(request) => {
                let _ = request.try_send(());
            }
            None => {
                self.counts.failed.fetch_add(1, Ordering::Relaxed);
            }
        }
    }

    fn cost(&self) -> SyncCost {
        let c = &self.counts;
        let syncs = c.syncs.load(Ordering::Relaxed);
        SyncCost {
            syncs,
            failed: c.failed.load(Ordering::Relaxed),
            mean_ms: c.total_us.load(Ordering::Relaxed) as f64 / 1e3 / syncs.max(1) as f64,
            max_ms: c.max_us.load(Ordering::Relaxed) as f64 / 1e3,
        }
    }

    /// The thread makes its last sync and ends, without the writer waiting for it: at a
    /// rotation the writer goes straight on with the next file.
    fn finish(&mut self) {
        self.request = None;
    }
}

/// What the session ran with, written at the start of every file.
#[derive(Clone, Debug, Default)]
pub struct Session {
    pub software_version: String,
    pub started_ns: i64,
    pub calibration: Option<Vec<u8>>,
    pub plan: Option<Vec<u8>>,
    pub launch: Option<Vec<u8>>,
    /// More metadata entries (the recorder's settings).
    pub extra: Vec<(String, String)>,
}

#[derive(Debug, thiserror::Error)]
pub enum WriteError {
    /// The file could not be read or written: the I/O or MCAP error is its source.
    #[error("{}", path.display())]
    Io {
        path: PathBuf,
        #[source]
        source: Box<dyn std::error::Error + Send + Sync>,
    },
}

/// One open MCAP file of a room's recording.
pub struct RecordingWriter {
    mcap: mcap::Writer<BufWriter<File>>,
    path: PathBuf,
    names: Names,
    channels: HashMap<String, u16>,
    schemas: HashMap<String, u16>,
    sequences: HashMap<u16, u32>,
    image_schema: u16,
    images: ImageCodec,
    /// Payload bytes handed to the writer (before compression).
    payload_bytes: u64,
    syncer: Option<Syncer>,
}

impl RecordingWriter {
    pub fn create(
        path: &Path,
        names: &Names,
        options: &WriterOptions,
        session: &Session,
    ) -> Result<RecordingWriter, WriteError> {
        let io = |source: Box<dyn std::error::Error + Send + Sync>| WriteError::Io {
            path: path.to_owned(),
            source,
        };
        let file = File::create(path).map_err(|e| io(e.into()))?;
        let syncer = if options.sync {
            Some(Syncer::start(file.try_clone().map_err(|e| io(e.into()))?))
        } else {
            None
        };
        let compression = match options.compression {
            Compressor::Zstd => Some(Compression::Zstd),
            Compressor::Lz4 => Some(Compression::Lz4),
            Compressor::None => None,
        };
        let mut mcap = WriteOptions::new()
            .profile(PROFILE)
            .library(format!("eyegate {}", session.software_version))
            .compression(compression)
            // zstd's fastest level: frames are sensor noise, and level 3 costs twice the CPU
            // for a few percent (BENCHMARKS.md).
            .compression_level(1)
            .chunk_size(Some(options.chunk_bytes))
            .create(BufWriter::with_capacity(1 << 20, file))
            .map_err(|e| io(e.into()))?;
        let mut metadata: BTreeMap<String, String> =
            layout::session_metadata(names, &session.software_version, session.started_ns)
                .into_iter()
                .collect();
        metadata.extend(session.extra.iter().cloned());
        mcap.write_metadata(&Metadata {
            name: layout::SESSION_METADATA.into(),
            metadata,
        })
        .map_err(|e| io(e.into()))?;
        for (name, media_type, data) in [
            (
                layout::CALIBRATION_ATTACHMENT,
                "application/toml",
                &session.calibration,
            ),
            (layout::PLAN_ATTACHMENT, "application/toml", &session.plan),
            (
                layout::LAUNCH_ATTACHMENT,
                "application/toml",
                &session.launch,
            ),
        ] {
            let Some(data) = data else { continue };
            mcap.attach(&Attachment {
                log_time: session.started_ns.max(0) as u64,
                create_time: session.started_ns.max(0) as u64,
                name: name.into(),
                media_type: media_type.into(),
                data: std::borrow::Cow::Borrowed(data),
            })
            .map_err(|e| io(e.into()))?;
        }
        let image_schema = mcap
            .add_schema(
                options.images.schema_name(),
                image::SCHEMA_ENCODING,
                &options.images.schema_descriptor(),
            )
            .map_err(|e| io(e.into()))?;
        let mut writer = RecordingWriter {
            mcap,
            path: path.to_owned(),
            names: names.clone(),
            channels: HashMap::new(),
            schemas: HashMap::new(),
            sequences: HashMap::new(),
            image_schema,
            images: options.images,
            payload_bytes: 0,
            syncer,
        };
        // The file's first chunk holds the session: readable even if the recorder dies now.
        writer.flush()?;
        Ok(writer)
    }

    pub fn path(&self) -> &Path {
        &self.path
    }

    /// Payload bytes written so far (before compression): what rotation by size counts.
    pub fn payload_bytes(&self) -> u64 {
        self.payload_bytes
    }

    fn io(&self, error: impl std::error::Error + Send + Sync + 'static) -> WriteError {
        WriteError::Io {
            path: self.path.clone(),
            source: Box::new(error),
        }
    }

    fn json_channel(
        &mut self,
        topic: &str,
        schema_name: &str,
        schema: impl FnOnce() -> Vec<u8>,
    ) -> Result<u16, WriteError> {
        if let Some(id) = self.channels.get(topic) {
            return Ok(*id);
        }
        let schema_id = match self.schemas.get(schema_name) {
            Some(id) => *id,
            None => {
                let id = self
                    .mcap
                    .add_schema(schema_name, JSON_SCHEMA, &schema())
                    .map_err(|e| self.io(e))?;
                self.schemas.insert(schema_name.to_owned(), id);
                id
            }
        };
        let id = self
            .mcap
            .add_channel(schema_id, topic, JSON, &BTreeMap::new())
            .map_err(|e| self.io(e))?;
        self.channels.insert(topic.to_owned(), id);
        Ok(id)
    }

    fn image_channel(&mut self, topic: &str) -> Result<u16, WriteError> {
        if let Some(id) = self.channels.get(topic) {
            return Ok(*id);
        }
        let id = self
            .mcap
            .add_channel(
                self.image_schema,
                topic,
                image::MESSAGE_ENCODING,
                &BTreeMap::new(),
            )
            .map_err(|e| self.io(e))?;
        self.channels.insert(topic.to_owned(), id);
        Ok(id)
    }

    fn put(
        &mut self,
        channel_id: u16,
        log_ns: i64,
        publish_ns: i64,
        data: &[u8],
    ) -> Result<(), WriteError> {
        let sequence = self.sequences.entry(channel_id).or_insert(0);
        *sequence = sequence.wrapping_add(1);
        let header = MessageHeader {
            channel_id,
            sequence: *sequence,
            log_time: log_ns.max(0) as u64,
            publish_time: publish_ns.max(0) as u64,
        };
        self.payload_bytes += data.len() as u64;
        self.mcap
            .write_to_known_channel(&header, data)
            .map_err(|e| self.io(e))
    }

    /// A bus message: `received_ns` on the recorder's clock, its own production time as the
    /// publish time. Undecodable payloads are kept on their own channel.
    pub fn write_bus(
        &mut self,
        key: &str,
        bytes: &[u8],
        received_ns: i64,
    ) -> Result<bool, WriteError> {
        let decoded = self
            .names
            .classify(key)
            .ok_or_else(|| "not a topic of this room".to_owned())
            .and_then(|kind| {
                layout::wire_to_json(&kind, bytes)
                    .map(|t| (kind, t))
                    .map_err(|e| e.to_string())
            });
        match decoded {
            Ok((kind, transcoded)) => {
                let name = layout::schema_name(&kind);
                let id = self.json_channel(key, &name, || layout::schema_of(&kind))?;
                let published = transcoded.produced_ns.unwrap_or(received_ns);
                self.put(id, received_ns, published, &transcoded.json)?;
                Ok(true)
            }
            Err(error) => {
                let record = Undecodable {
                    key: key.to_owned(),
                    error,
                    hex: bytes.iter().map(|b| format!("{b:02x}")).collect(),
                };
                let topic = Channels::new(&self.names).undecodable();
                let id = self.json_channel(&topic, "eyegate.Undecodable", || {
                    layout::json_schema::<Undecodable>()
                })?;
                let json = serde_json::to_vec(&record).map_err(|e| self.io(e))?;
                self.put(id, received_ns, received_ns, &json)?;
                Ok(false)
            }
        }
    }

    /// A frame's header and image (a crop or a whole frame: the window's pixels, rows
    /// packed), the image in this file's codec.
    pub fn write_frame(
        &mut self,
        record: &FrameRecord,
        pixels: &[u8],
        received_ns: i64,
    ) -> Result<(), WriteError> {
        let channels = Channels::new(&self.names);
        let header_topic = channels.frame_header(record.camera);
        let image_topic = channels.frame_image(record.camera, record.kind);
        let header_id = self.json_channel(&header_topic, "eyegate.FrameRecord", || {
            layout::json_schema::<FrameRecord>()
        })?;
        let image_id = self.image_channel(&image_topic)?;
        let json = serde_json::to_vec(record).map_err(|e| self.io(e))?;
        self.put(header_id, received_ns, record.published_ns, &json)?;
        let [_, _, width, height] = record.window_px;
        let image = self.images.encode(
            record.capture_ns,
            record.camera.as_str(),
            width,
            height,
            pixels,
        );
        self.put(image_id, received_ns, record.published_ns, &image)
    }

    /// The recorder's counts.
    pub fn write_stats(&mut self, stats: &RecorderStats) -> Result<(), WriteError> {
        let topic = Channels::new(&self.names).stats();
        let id = self.json_channel(&topic, "eyegate.RecorderStats", || {
            layout::json_schema::<RecorderStats>()
        })?;
        let json = serde_json::to_vec(stats).map_err(|e| self.io(e))?;
        self.put(id, stats.produced_ns, stats.produced_ns, &json)
    }

    /// A file the retention deleted.
    pub fn write_deletion(&mut self, deletion: &Deletion) -> Result<(), WriteError> {
        let topic = Channels::new(&self.names).retention();
        let id = self.json_channel(&topic, "eyegate.Deletion", || {
            layout::json_schema::<Deletion>()
        })?;
        let json = serde_json::to_vec(deletion).map_err(|e| self.io(e))?;
        self.put(id, deletion.produced_ns, deletion.produced_ns, &json)
    }

    /// Closes the open chunk and hands everything to the kernel (and, with
    /// [`WriterOptions::sync`], asks for it on the disk).
    pub fn flush(&mut self) -> Result<(), WriteError> {
        self.mcap.flush().map_err(|e| self.io(e))?;
        if let Some(syncer) = &self.syncer {
            syncer.request();
        }
        Ok(())
    }

    /// What making this file's flushes durable has cost (none without [`WriterOptions::sync`]).
    pub fn sync_cost(&self) -> Option<SyncCost> {
        self.syncer.as_ref().map(Syncer::cost)
    }

    /// Writes the final counts, the summary and the footer.
    pub fn finish(mut self, stats: &RecorderStats) -> Result<PathBuf, WriteError> {
        let metadata = serde_json::to_value(stats)
            .ok()
            .and_then(|v| v.as_object().cloned())
            .unwrap_or_default()
            .into_iter()
            .map(|(k, v)| (k, v.to_string()))
            .collect();
        self.mcap
            .write_metadata(&Metadata {
                name: layout::FINAL_METADATA.into(),
                metadata,
            })
            .map_err(|e| self.io(e))?;
        self.mcap.finish().map_err(|e| self.io(e))?;
        if let Some(syncer) = &mut self.syncer {
            syncer.finish();
        }
        Ok(self.path.clone())
    }
}
