//! What a recording holds and under which names: one MCAP channel per bus key (JSON with its
//! JSON Schema, so generic readers decode it), frames as `foxglove.RawImage` with a JSON
//! header beside each, the recorder's own counts, and the session's metadata and attachments.

use serde::{Deserialize, Serialize};
use serde_json::Value;

use messages::{
    CameraId, CameraState, ClockOffset, Event, Features, Gate, Gaze, Health, Message, Motion,
    Names, OperatorCommand, Preview, ReferenceEpoch, TopicKind, WIRE_VERSION, WireError, decode,
    encode,
};

/// MCAP profile and library strings of eyegate recordings.
pub const PROFILE: &str = "eyegate";
/// Name of the metadata record describing the session.
pub const SESSION_METADATA: &str = "eyegate.session";
/// Name of the metadata record a cleanly stopped recorder writes last.
pub const FINAL_METADATA: &str = "eyegate.recorder.final";
pub const JSON: &str = "json";
pub const JSON_SCHEMA: &str = "jsonschema";

/// Attachments: the files the graph ran with.
pub const CALIBRATION_ATTACHMENT: &str = "calibration.toml";
pub const PLAN_ATTACHMENT: &str = "plan.toml";
pub const LAUNCH_ATTACHMENT: &str = "launch.toml";

/// How a frame was kept.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize, schemars::JsonSchema)]
#[serde(rename_all = "snake_case")]
pub enum FrameKind {
    /// A fixed-size window around the pupil, every frame.
    Crop,
    /// The whole frame, decimated.
    Full,
}

impl FrameKind {
    pub fn as_str(self) -> &'static str {
        match self {
            FrameKind::Crop => "crop",
            FrameKind::Full => "full",
        }
    }
}

/// The frame header of shared memory, written just before each image on
/// `<room prefix>frames/<camera>/header`.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize, schemars::JsonSchema)]
pub struct FrameRecord {
    pub camera: CameraId,
    pub kind: FrameKind,
    pub frame_id: u64,
    pub capture_ns: i64,
    pub published_ns: i64,
    pub calibration_id: u64,
    pub exposure_us: u32,
    pub gain_cdb: u32,
    pub flags: u32,
    /// Size of the frame in shared memory (the area of interest).
    pub frame_width_px: u32,
    pub frame_height_px: u32,
    /// Where the area of interest starts on the sensor.
    pub offset_x_px: u32,
    pub offset_y_px: u32,
    /// The image's place in the frame: x, y, width, height (the whole frame for `full`).
    pub window_px: [u32; 4],
}

/// The recorder's counts, written into the file every second (a killed recorder leaves them
/// too) and reported in its health.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize, schemars::JsonSchema)]
pub struct RecorderStats {
    pub produced_ns: i64,
    pub file_index: u32,
    pub bus_messages: u64,
    /// Bus payloads that did not decode (kept, as hex, on `undecodable`).
    pub undecodable: u64,
    pub crops_written: u64,
    pub full_frames_written: u64,
    /// Frames not written because the disk fell behind (queue full), per camera.
    pub frames_dropped: [u64; 2],
    /// Results lost before they reached the recorder, as gaps in the gate's sequence numbers.
    pub results_dropped: u64,
    pub bytes_written: u64,
    /// Bus messages not written because the writer fell this far behind (its queue full):
    /// the recorder's memory stays bounded, and the loss is counted rather than hidden.
    #[serde(default)]
    pub bus_dropped: u64,
}

/// A recording the recorder deleted under its retention (`--keep-gb`, `--keep-days`),
/// written into the open file.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize, schemars::JsonSchema)]
pub struct Deletion {
    pub produced_ns: i64,
    pub file: String,
    pub bytes: u64,
    pub why: String,
}

/// A bus payload that did not decode, kept as evidence.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize, schemars::JsonSchema)]
pub struct Undecodable {
    pub key: String,
    pub error: String,
    pub hex: String,
}

/// Names of the recorder's own channels in a room.
pub struct Channels<'a> {
    names: &'a Names,
}

impl<'a> Channels<'a> {
    pub fn new(names: &'a Names) -> Channels<'a> {
        Channels { names }
    }

    pub fn frame_image(&self, camera: CameraId, kind: FrameKind) -> String {
        format!("{}/{}", self.names.frames_service(camera), kind.as_str())
    }

    pub fn frame_header(&self, camera: CameraId) -> String {
        format!("{}/header", self.names.frames_service(camera))
    }

    pub fn stats(&self) -> String {
        format!("{}recorder/stats", self.names.recording_prefix())
    }

    pub fn undecodable(&self) -> String {
        format!("{}recorder/undecodable", self.names.recording_prefix())
    }

    pub fn retention(&self) -> String {
        format!("{}recorder/retention", self.names.recording_prefix())
    }
}

/// A JSON Schema document for `T`.
pub fn json_schema<T: schemars::JsonSchema>() -> Vec<u8> {
    let schema = schemars::schema_for!(T);
    serde_json::to_vec(&schema).unwrap_or_default()
}

/// Schema name of a bus message type in a recording.
pub fn schema_name(kind: &TopicKind) -> String {
    format!("eyegate.{}", kind.message_name())
}

/// A bus payload turned into a recorded message.
pub struct Transcoded {
    pub json: Vec<u8>,
    /// When its producer made it (the message's own clock), ns; `None` if it has no such time.
    pub produced_ns: Option<i64>,
}

macro_rules! each_kind {
    ($kind:expr, $ty:ident => $body:expr) => {
        match $kind {
            TopicKind::CameraState(_) => {
                type $ty = CameraState;
                $body
            }
            TopicKind::Features(_) => {
                type $ty = Features;
                $body
            }
            TopicKind::Motion => {
                type $ty = Motion;
                $body
            }
            TopicKind::Gaze => {
                type $ty = Gaze;
                $body
            }
            TopicKind::Gate => {
                type $ty = Gate;
                $body
            }
            TopicKind::Reference => {
                type $ty = ReferenceEpoch;
                $body
            }
            TopicKind::Health(_) => {
                type $ty = Health;
                $body
            }
            TopicKind::Preview(_) => {
                type $ty = Preview;
                $body
            }
            TopicKind::Events => {
                type $ty = Event;
                $body
            }
            TopicKind::Command => {
                type $ty = OperatorCommand;
                $body
            }
            TopicKind::Clock(_) => {
                type $ty = ClockOffset;
                $body
            }
        }
    };
}

/// The time a message says it was made.
trait Produced {
    fn produced_ns(&self) -> Option<i64>;
}

macro_rules! produced_field {
    ($($ty:ident),*) => {$(
        impl Produced for $ty {
            fn produced_ns(&self) -> Option<i64> {
                Some(self.produced_ns)
            }
        }
    )*};
}
produced_field!(
    CameraState,
    Features,
    Motion,
    Gaze,
    Gate,
    Health,
    Event,
    ReferenceEpoch
);

impl Produced for Preview {
    fn produced_ns(&self) -> Option<i64> {
        Some(self.stamp.capture_ns)
    }
}

impl Produced for ClockOffset {
    fn produced_ns(&self) -> Option<i64> {
        Some(self.measured_ns)
    }
}

impl Produced for OperatorCommand {
    fn produced_ns(&self) -> Option<i64> {
        Some(self.issued_ns)
    }
}

#[derive(Debug, thiserror::Error)]
pub enum TranscodeError {
    #[error(transparent)]
    Wire(#[from] WireError),
    #[error("{message} in JSON: {source}")]
    Json {
        message: &'static str,
        #[source]
        source: serde_json::Error,
    },
}

/// Wire bytes of `kind` to JSON (for the file).
pub fn wire_to_json(kind: &TopicKind, bytes: &[u8]) -> Result<Transcoded, TranscodeError> {
    fn go<M: Message + Produced>(bytes: &[u8]) -> Result<Transcoded, TranscodeError> {
        let message: M = decode(bytes)?;
        let json = serde_json::to_vec(&message).map_err(|source| TranscodeError::Json {
            message: M::NAME,
            source,
        })?;
        Ok(Transcoded {
            json,
            produced_ns: message.produced_ns(),
        })
    }
    each_kind!(kind, M => go::<M>(bytes))
}

/// Recorded JSON of `kind` back to wire bytes (for the player).
pub fn json_to_wire(kind: &TopicKind, json: &[u8]) -> Result<Vec<u8>, TranscodeError> {
    fn go<M: Message>(json: &[u8]) -> Result<Vec<u8>, TranscodeError> {
        let message: M = serde_json::from_slice(json).map_err(|source| TranscodeError::Json {
            message: M::NAME,
            source,
        })?;
        Ok(encode(&message))
    }
    each_kind!(kind, M => go::<M>(json))
}

/// A recorded JSON message as its type.
pub fn json_to<M: serde::de::DeserializeOwned>(json: &[u8]) -> Result<M, TranscodeError> {
    serde_json::from_slice(json).map_err(|source| TranscodeError::Json {
        message: std::any::type_name::<M>()
            .rsplit("::")
            .next()
            .unwrap_or("message"),
        source,
    })
}

/// The JSON Schema of `kind`'s message type.
pub fn schema_of(kind: &TopicKind) -> Vec<u8> {
    each_kind!(kind, M => json_schema::<M>())
}

/// The session's metadata map.
pub fn session_metadata(names: &Names, version: &str, started_ns: i64) -> Vec<(String, String)> {
    vec![
        ("room".into(), names.room().to_string()),
        ("software_version".into(), version.to_owned()),
        ("wire_version".into(), WIRE_VERSION.to_string()),
        ("frame_header".into(), messages::FRAME_HEADER_TYPE.into()),
        ("started_ns".into(), started_ns.to_string()),
    ]
}

/// A JSON value's numbers and leaves, flattened to `path = value` pairs (for comparison).
pub fn flatten(value: &Value, path: &mut String, out: &mut Vec<(String, Value)>) {
    match value {
        Value::Object(map) => {
            for (key, inner) in map {
                let len = path.len();
                if !path.is_empty() {
                    path.push('.');
                }
                path.push_str(key);
                flatten(inner, path, out);
                path.truncate(len);
            }
        }
        Value::Array(items) => {
            for (i, inner) in items.iter().enumerate() {
                let len = path.len();
                path.push_str(&format!("[{i}]"));
                flatten(inner, path, out);
                path.truncate(len);
            }
        }
        leaf => out.push((path.clone(), leaf.clone())),
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use messages::{Command, Room};

    #[test]
    fn messages_survive_json() {
        let command = OperatorCommand {
            operator: "therapist".into(),
            command: Command::SetReference,
            issued_ns: 1_765_000_000_000_000_123,
        };
        let wire = encode(&command);
        let kind = TopicKind::Command;
        let recorded = wire_to_json(&kind, &wire).unwrap();
        assert_eq!(recorded.produced_ns, Some(command.issued_ns));
        assert_eq!(json_to_wire(&kind, &recorded.json).unwrap(), wire);
        let schema: Value = serde_json::from_slice(&schema_of(&kind)).unwrap();
        assert_eq!(schema["title"], "OperatorCommand");
        let names = Names::new(Room::new("room1").unwrap());
        assert_eq!(
            Channels::new(&names).frame_image(CameraId::Left, FrameKind::Crop),
            "eyegate/room1/frames/left/crop"
        );
    }

    #[test]
    fn garbage_is_refused() {
        assert!(wire_to_json(&TopicKind::Gaze, b"\x02\x00garbage").is_err());
        assert!(json_to_wire(&TopicKind::Gaze, b"{\"seq\": 1}").is_err());
    }
}
