//! What playing and re-processing share: the recording's attachments, the player's side of
//! a graph (publishers per key, frame publishers per camera), its pace and its progress bar.

use std::collections::{BTreeMap, HashMap};
use std::path::Path;
use std::time::{Duration, Instant};

use anyhow::Context;

use messages::{CameraId, FrameFlags, FrameHeader, Names, TopicKind};
use recording::frames::Frames;
use recording::layout;
use recording::{Entry, Recording};
use transport::{Bus, BusConfig, FrameGeometry, FramePublisher, Publisher, RawPayload, ZenohMode};

/// The player's Zenoh session: a client of the graph's router, or (`peer`) a peer that
/// also starts when the router is not up yet and joins it when it comes.
/// With the room's keys it joins as the player, whom a launch file with `playback = true`
/// admits (crate::access).
pub fn open_bus(
    names: &Names,
    connect: Vec<String>,
    peer: bool,
    keys: Option<&crate::keys::KeyDir>,
) -> anyhow::Result<Bus> {
    let credentials = match keys {
        Some(keys) => Some(transport::Credentials {
            user: crate::access::PLAYER.to_owned(),
            password: crate::access::player_password(keys, names.room().as_str())?,
        }),
        None => None,
    };
    Bus::open(
        &BusConfig {
            mode: if peer {
                ZenohMode::Peer
            } else {
                ZenohMode::Client
            },
            listen: Vec::new(),
            connect,
            low_latency: true,
            tls: None,
            remote_links: false,
            credentials,
            policy: None,
            receive_buffer: None,
        },
        names.clone(),
        transport::Identity::default(),
    )
    .context("zenoh session of the player")
}

/// Sleeps so that recorded times pass `speed` times faster than they did.
pub struct Pace {
    speed: f64,
    origin: Option<(i64, Instant)>,
}

impl Pace {
    pub fn new(speed: f64) -> Pace {
        Pace {
            speed,
            origin: None,
        }
    }

    pub fn wait(&mut self, recorded_ns: i64) {
        let (t0, start) = *self.origin.get_or_insert((recorded_ns, Instant::now()));
        let due = Duration::from_secs_f64(((recorded_ns - t0).max(0) as f64 / 1e9) / self.speed);
        let elapsed = start.elapsed();
        if due > elapsed {
            std::thread::sleep(due - elapsed);
        }
    }

    /// After a pause (stepping), recorded time continues from here.
    pub fn restart(&mut self, recorded_ns: i64) {
        self.origin = Some((recorded_ns, Instant::now()));
    }
}

pub use crate::progress::Progress;

/// What one recorded message became.
pub enum Replayed {
    Bus,
    Frame(CameraId, u64),
    Nothing,
}

/// The player's side of the graph: Zenoh publishers per key and a frame publisher per camera.
pub struct Output<'a> {
    bus: &'a Bus,
    names: Names,
    ipc: transport::IpcNode,
    /// Per key and producer: each recorded message goes out signed as its producer.
    publishers: HashMap<(String, String), Publisher<RawPayload>>,
    /// The room's producers whose keys the player holds (its `--keys`).
    signers: HashMap<String, std::sync::Arc<messages::Signer>>,
    trust: Option<messages::Trust>,
    /// Messages not replayed: no key of their producer.
    pub unsigned: u64,
    frames: [Option<FramePublisher>; 2],
    /// The recorded frames rebuilt, in trigger order; made at the first frame (it needs the
    /// recording's names).
    rebuilt: Option<Frames>,
    /// Re-processing runs on today's clock: each frame is captured as long before it is
    /// published now as it was then.
    pub retime: bool,
}

impl<'a> Output<'a> {
    pub fn new(bus: &'a Bus, names: &Names, node: &str) -> anyhow::Result<Output<'a>> {
        let ipc = transport::open_ipc_node(node, Some(&names.shm_prefix()))?;
        Ok(Output {
            bus,
            names: names.clone(),
            ipc,
            publishers: HashMap::new(),
            signers: HashMap::new(),
            trust: None,
            unsigned: 0,
            frames: [None, None],
            rebuilt: None,
            retime: false,
        })
    }

    /// Signs as the room's producers whose private keys are in `keys` (every node's and
    /// operator's a room's keys directory holds).
    pub fn sign_with(&mut self, keys: &crate::keys::KeyDir) -> anyhow::Result<()> {
        let trust = keys.load_trust()?;
        anyhow::ensure!(
            trust.room() == self.names.room(),
            "{}: the trust file is room {:?}'s, the player plays into {:?}",
            keys.trust().display(),
            trust.room().as_str(),
            self.names.room().as_str()
        );
        for producer in trust.producers() {
            let path = match producer.role {
                messages::Role::Node => keys.node(&producer.name),
                messages::Role::Operator => keys.operator(&producer.name),
            };
            let Ok(secret) = messages::SecretKey::load(&path) else {
                continue;
            };
            let signer = messages::Signer::new_run(&producer.name, trust.room().clone(), &secret)?;
            self.signers
                .insert(producer.name.clone(), std::sync::Arc::new(signer));
        }
        self.trust = Some(trust);
        Ok(())
    }

    /// Who published a message of `kind` in the room: the one producer allowed to, or the
    /// node or operator the message names.
    fn producer_of(&self, kind: &TopicKind, wire: &[u8]) -> Option<String> {
        let trust = self.trust.as_ref()?;
        let key = self.names.key_of(kind);
        let suffix = key.strip_prefix(&self.names.recording_prefix())?;
        let claimed = match kind {
            TopicKind::Events => messages::decode::<messages::Event>(wire)
                .ok()
                .map(|e| e.node),
            TopicKind::Health(node) => Some(node.to_string()),
            TopicKind::Command => messages::decode::<messages::OperatorCommand>(wire)
                .ok()
                .map(|c| c.operator),
            _ => None,
        };
        if let Some(claimed) = claimed {
            return Some(claimed);
        }
        trust
            .producers()
            .find(|p| p.publishes.iter().any(|k| k == suffix))
            .map(|p| p.name.clone())
    }

    /// Publishes wire bytes on `kind`'s key of the target room, signed as their producer;
    /// without that producer's key the message is counted and left out.
    pub fn publish(&mut self, kind: &TopicKind, wire: Vec<u8>) -> anyhow::Result<()> {
        let key = self.names.key_of(kind);
        let Some(signer) = self
            .producer_of(kind, &wire)
            .and_then(|p| self.signers.get(&p).cloned())
        else {
            self.unsigned += 1;
            return Ok(());
        };
        let id = (key.clone(), signer.producer().to_owned());
        if !self.publishers.contains_key(&id) {
            let publisher = self.bus.raw_publisher_as(&key, signer)?;
            self.publishers.insert(id.clone(), publisher);
        }
        if let Some(publisher) = self.publishers.get(&id) {
            publisher.put_body(&wire)?;
        }
        Ok(())
    }

    /// Replays one recorded message: bus messages as they were, frame headers and images
    /// into shared memory.
    pub fn replay(
        &mut self,
        topic: &str,
        kind: Option<&TopicKind>,
        data: &[u8],
        recorded: &Names,
    ) -> anyhow::Result<Replayed> {
        if let Some(kind) = kind {
            let wire = layout::json_to_wire(kind, data)
                .with_context(|| format!("recorded message on {topic}"))?;
            self.publish(kind, wire)?;
            return Ok(Replayed::Bus);
        }
        self.frame(topic, data, recorded)?;
        Ok(match self.next_frame(false)? {
            Some((camera, frame_id, _)) => Replayed::Frame(camera, frame_id),
            None => Replayed::Nothing,
        })
    }

    /// Frame headers and images, put in trigger order; other recorder channels are
    /// skipped. The recorder writes each camera's frames as they come: within a few frames,
    /// a camera may be ahead of the other, but two frames of one `frame_id` were one trigger.
    pub fn frame(&mut self, topic: &str, data: &[u8], recorded: &Names) -> anyhow::Result<()> {
        self.rebuilt
            .get_or_insert_with(|| Frames::new(recorded))
            .push(topic, data)?;
        Ok(())
    }

    /// The next frame in trigger order, once enough later ones are read (or `all`: at the
    /// end of the file), published into shared memory.
    /// Returns the camera, the frame and when it was published as recorded.
    pub fn next_frame(&mut self, all: bool) -> anyhow::Result<Option<(CameraId, u64, i64)>> {
        let Some(rebuilt) = self.rebuilt.as_mut() else {
            return Ok(None);
        };
        let Some(frame) = rebuilt.next(all)? else {
            return Ok(None);
        };
        let record = &frame.record;
        let camera = record.camera;
        let i = camera.index();
        if self.frames[i].is_none() {
            let geometry = FrameGeometry {
                width_px: record.frame_width_px,
                height_px: record.frame_height_px,
            };
            self.frames[i] = Some(FramePublisher::create(
                &self.ipc,
                &self.names,
                camera,
                geometry,
            )?);
        }
        let shift = if self.retime {
            nodekit::realtime_ns() - record.published_ns
        } else {
            0
        };
        let header = FrameHeader {
            frame_id: record.frame_id,
            capture_ns: record.capture_ns + shift,
            published_ns: 0,
            calibration_id: record.calibration_id,
            exposure_us: record.exposure_us,
            gain_cdb: record.gain_cdb,
            flags: record.flags | FrameFlags::REPLAYED,
            offset_x_px: record.offset_x_px,
            offset_y_px: record.offset_y_px,
            ..FrameHeader::default()
        };
        if let Some(publisher) = &self.frames[i] {
            let pixels = frame.pixels;
            publisher.publish(header, nodekit::realtime_ns, |out| {
                out.copy_from_slice(pixels)
            })?;
        }
        Ok(Some((camera, record.frame_id, record.published_ns)))
    }
}

/// The attachments of a recording, by name.
pub fn attachments(recording: &Recording) -> BTreeMap<String, Vec<u8>> {
    let mut found = BTreeMap::new();
    for entry in recording.entries().take(64).flatten() {
        if let Entry::Attachment { name, data, .. } = entry {
            found.insert(name, data.into_owned());
        }
    }
    found
}

/// The file names of the attachments that re-processing needs, for its error messages.
pub fn need(found: &BTreeMap<String, Vec<u8>>, name: &str, file: &Path) -> anyhow::Result<Vec<u8>> {
    found.get(name).cloned().with_context(|| {
        format!(
            "{}: no {name} attached (recorded without a launcher?): cannot rebuild its graph",
            file.display()
        )
    })
}
