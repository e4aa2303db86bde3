//! `info` and `recover`: what a recording holds, and a complete copy of a damaged one.

use std::collections::{BTreeMap, HashMap};
use std::io::BufWriter;
use std::path::{Path, PathBuf};

use mcap::records::{MessageHeader, Metadata};
use mcap::{Attachment, WriteOptions};

use crate::layout::{self, RecorderStats};
use crate::read::{Damage, Entry, Recording};

#[derive(Clone, Debug, Default, PartialEq)]
pub struct TopicInfo {
    pub schema: String,
    pub messages: u64,
    pub bytes: u64,
}

#[derive(Clone, Debug, Default)]
pub struct Info {
    pub bytes: u64,
    pub session: BTreeMap<String, String>,
    pub topics: BTreeMap<String, TopicInfo>,
    pub first_ns: Option<i64>,
    pub last_ns: Option<i64>,
    pub attachments: Vec<(String, usize)>,
    /// The recorder's last counts found in the file.
    pub stats: Option<RecorderStats>,
    /// The file was closed cleanly (summary and footer).
    pub finished: bool,
    pub damage: Vec<Damage>,
}

impl Info {
    pub fn messages(&self) -> u64 {
        self.topics.values().map(|t| t.messages).sum()
    }

    pub fn duration_s(&self) -> f64 {
        match (self.first_ns, self.last_ns) {
            (Some(a), Some(b)) => (b - a) as f64 / 1e9,
            _ => 0.0,
        }
    }
}

/// Reads the whole file once.
pub fn info(recording: &Recording) -> Info {
    let mut info = Info {
        bytes: recording.len(),
        session: recording.session().clone(),
        ..Info::default()
    };
    let stats_topic = layout::Channels::new(recording.names()).stats();
    let mut entries = recording.entries();
    for entry in entries.by_ref() {
        match entry {
            Ok(Entry::Message {
                channel,
                log_ns,
                data,
                ..
            }) => {
                let topic = info
                    .topics
                    .entry(channel.topic.clone())
                    .or_insert_with(|| TopicInfo {
                        schema: channel.schema_name.clone(),
                        ..TopicInfo::default()
                    });
                topic.messages += 1;
                topic.bytes += data.len() as u64;
                info.first_ns = Some(info.first_ns.map_or(log_ns, |f| f.min(log_ns)));
                info.last_ns = Some(info.last_ns.map_or(log_ns, |l| l.max(log_ns)));
                if channel.topic == stats_topic
                    && let Ok(stats) = serde_json::from_slice::<RecorderStats>(&data)
                {
                    info.stats = Some(stats);
                }
            }
            Ok(Entry::Attachment { name, data, .. }) => info.attachments.push((name, data.len())),
            Ok(Entry::Metadata { .. }) => {}
            Err(damage) => info.damage.push(damage),
        }
    }
    info.finished = entries.finished();
    info
}

#[derive(Debug, thiserror::Error)]
pub enum RecoverError {
    /// The file could not be read or written: the I/O or MCAP error is its source.
    #[error("{}", path.display())]
    Io {
        path: PathBuf,
        #[source]
        source: Box<dyn std::error::Error + Send + Sync>,
    },
    #[error("{0} is the file to recover: name another output")]
    SameFile(PathBuf),
}

/// What a recovery kept.
#[derive(Debug)]
pub struct Recovered {
    pub output: PathBuf,
    pub messages: u64,
    pub attachments: usize,
    pub damage: Vec<Damage>,
}

/// Copies every readable record of `recording` into a new, complete file at `output`.
pub fn recover(recording: &Recording, output: &Path) -> Result<Recovered, RecoverError> {
    if output == recording.path() {
        return Err(RecoverError::SameFile(output.to_owned()));
    }
    let io = |source: Box<dyn std::error::Error + Send + Sync>| RecoverError::Io {
        path: output.to_owned(),
        source,
    };
    let partial = output.with_extension("mcap.partial");
    let file = std::fs::File::create(&partial).map_err(|e| io(e.into()))?;
    let mut writer = WriteOptions::new()
        .profile(layout::PROFILE)
        .library("eyegate recording recover")
        .compression(Some(mcap::Compression::Zstd))
        .compression_level(1)
        .create(BufWriter::new(file))
        .map_err(|e| io(e.into()))?;
    let mut channel_ids: HashMap<u16, u16> = HashMap::new();
    let mut recovered = Recovered {
        output: output.to_owned(),
        messages: 0,
        attachments: 0,
        damage: Vec::new(),
    };
    for entry in recording.entries() {
        match entry {
            Ok(Entry::Message {
                channel,
                sequence,
                log_ns,
                publish_ns,
                data,
            }) => {
                let id = match channel_ids.get(&channel.id) {
                    Some(id) => *id,
                    None => {
                        let schema = writer
                            .add_schema(
                                &channel.schema_name,
                                &channel.schema_encoding,
                                &channel.schema,
                            )
                            .map_err(|e| io(e.into()))?;
                        let id = writer
                            .add_channel(
                                schema,
                                &channel.topic,
                                &channel.message_encoding,
                                &BTreeMap::new(),
                            )
                            .map_err(|e| io(e.into()))?;
                        channel_ids.insert(channel.id, id);
                        id
                    }
                };
                writer
                    .write_to_known_channel(
                        &MessageHeader {
                            channel_id: id,
                            sequence,
                            log_time: log_ns.max(0) as u64,
                            publish_time: publish_ns.max(0) as u64,
                        },
                        &data,
                    )
                    .map_err(|e| io(e.into()))?;
                recovered.messages += 1;
            }
            Ok(Entry::Attachment {
                name,
                media_type,
                data,
            }) => {
                writer
                    .attach(&Attachment {
                        log_time: 0,
                        create_time: 0,
                        name,
                        media_type,
                        data,
                    })
                    .map_err(|e| io(e.into()))?;
                recovered.attachments += 1;
            }
            Ok(Entry::Metadata { name, map }) => writer
                .write_metadata(&Metadata {
                    name,
                    metadata: map,
                })
                .map_err(|e| io(e.into()))?,
            Err(damage) => recovered.damage.push(damage),
        }
    }
    let mut note = BTreeMap::new();
    note.insert("source".to_owned(), recording.path().display().to_string());
    note.insert("messages".to_owned(), recovered.messages.to_string());
    note.insert(
        "damage".to_owned(),
        recovered
            .damage
            .iter()
            .map(ToString::to_string)
            .collect::<Vec<_>>()
            .join("; "),
    );
    writer
        .write_metadata(&Metadata {
            name: "eyegate.recovered".into(),
            metadata: note,
        })
        .map_err(|e| io(e.into()))?;
    writer.finish().map_err(|e| io(e.into()))?;
    drop(writer);
    std::fs::rename(&partial, output).map_err(|e| io(e.into()))?;
    Ok(recovered)
}
