//! Every name on the bus (docs/design.md §3), built here and nowhere else.

use std::fmt;
use std::marker::PhantomData;

use crate::camera::CameraState;
use crate::clock::ClockOffset;
use crate::command::{OperatorCommand, ReferenceEpoch};
use crate::event::Event;
use crate::features::Features;
use crate::frame::CameraId;
use crate::gate::Gate;
use crate::gaze::Gaze;
use crate::health::Health;
use crate::motion::Motion;
use crate::preview::Preview;

const ROOT: &str = "eyegate";

#[derive(Debug, thiserror::Error, PartialEq, Eq)]
pub enum NameError {
    #[error("{what} {value:?} is empty or too long (1 to 48 characters)")]
    Length { what: &'static str, value: String },
    #[error("{what} {value:?} may hold only a-z, 0-9, '-' and '_'")]
    Characters { what: &'static str, value: String },
}

fn check(what: &'static str, value: &str) -> Result<(), NameError> {
    if value.is_empty() || value.len() > 48 {
        return Err(NameError::Length {
            what,
            value: value.to_owned(),
        });
    }
    let allowed = |c: char| c.is_ascii_lowercase() || c.is_ascii_digit() || c == '-' || c == '_';
    if !value.chars().all(allowed) {
        return Err(NameError::Characters {
            what,
            value: value.to_owned(),
        });
    }
    Ok(())
}

/// A treatment room: the namespace of one graph on a shared Zenoh network.
#[derive(Clone, Debug, PartialEq, Eq, Hash)]
pub struct Room(String);

impl Room {
    pub fn new(name: &str) -> Result<Room, NameError> {
        check("room", name)?;
        Ok(Room(name.to_owned()))
    }

    pub fn as_str(&self) -> &str {
        &self.0
    }
}

impl fmt::Display for Room {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(&self.0)
    }
}

/// A node's name in its launch file (`camera-left`, `arbiter`).
#[derive(Clone, Debug, PartialEq, Eq, Hash, PartialOrd, Ord)]
pub struct NodeName(String);

impl NodeName {
    pub fn new(name: &str) -> Result<NodeName, NameError> {
        check("node name", name)?;
        Ok(NodeName(name.to_owned()))
    }

    pub fn as_str(&self) -> &str {
        &self.0
    }
}

impl fmt::Display for NodeName {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(&self.0)
    }
}

/// A Zenoh key expression bound to the one message type that travels on it.
#[derive(Debug)]
pub struct Topic<M> {
    key: String,
    message: PhantomData<fn() -> M>,
}

impl<M> Topic<M> {
    fn new(key: String) -> Topic<M> {
        Topic {
            key,
            message: PhantomData,
        }
    }

    pub fn key(&self) -> &str {
        &self.key
    }
}

impl<M> Clone for Topic<M> {
    fn clone(&self) -> Self {
        Topic::new(self.key.clone())
    }
}

/// The names of one room.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct Names {
    room: Room,
}

impl Names {
    pub fn new(room: Room) -> Names {
        Names { room }
    }

    pub fn room(&self) -> &Room {
        &self.room
    }

    fn key(&self, rest: &str) -> String {
        format!("{ROOT}/{}/{rest}", self.room)
    }

    pub fn camera_state(&self, camera: CameraId) -> Topic<CameraState> {
        Topic::new(self.key(&format!("camera/{camera}")))
    }

    pub fn features(&self, camera: CameraId) -> Topic<Features> {
        Topic::new(self.key(&format!("features/{camera}")))
    }

    pub fn motion(&self) -> Topic<Motion> {
        Topic::new(self.key("motion"))
    }

    pub fn gaze(&self) -> Topic<Gaze> {
        Topic::new(self.key("gaze"))
    }

    pub fn gate(&self) -> Topic<Gate> {
        Topic::new(self.key("gate"))
    }

    pub fn health(&self, node: &NodeName) -> Topic<Health> {
        Topic::new(self.key(&format!("health/{node}")))
    }

    /// Every node's health.
    pub fn health_all(&self) -> Topic<Health> {
        Topic::new(self.key("health/*"))
    }

    pub fn preview(&self, camera: CameraId) -> Topic<Preview> {
        Topic::new(self.key(&format!("preview/{camera}")))
    }

    pub fn events(&self) -> Topic<Event> {
        Topic::new(self.key("events"))
    }

    pub fn command(&self) -> Topic<OperatorCommand> {
        Topic::new(self.key("command"))
    }

    /// The arbiter's reference epoch.
    pub fn reference(&self) -> Topic<ReferenceEpoch> {
        Topic::new(self.key("reference"))
    }

    /// A host's clock against the reference host's.
    pub fn clock(&self, host: &NodeName) -> Topic<ClockOffset> {
        Topic::new(self.key(&format!("clock/{host}")))
    }

    /// Every host's clock.
    pub fn clock_all(&self) -> Topic<ClockOffset> {
        Topic::new(self.key("clock/*"))
    }

    /// Queryable of the reference host's launcher: its realtime clock, sealed.
    pub fn clock_query(&self) -> String {
        self.key("clock")
    }

    /// Queryable serving the calibration file's text.
    pub fn calibration(&self) -> String {
        self.key("calibration")
    }

    /// Queryable serving the treatment plan file's text.
    pub fn plan(&self) -> String {
        self.key("plan")
    }

    /// Queryable of the recorder: its closed recordings, each with its SHA-256, sealed by
    /// the recorder with the asker's `nonce` inside (a replayed answer names another).
    pub fn recordings_index(&self, nonce: &str) -> String {
        self.key(&format!("recordings/index/{nonce}"))
    }

    /// The key the recorder seals its index under (the trust file lists it as the
    /// recorder's).
    pub fn recordings_index_sealed(&self) -> String {
        self.key("recordings/index")
    }

    /// Queryable of the recorder: `bytes` of a closed recording from `offset`.
    pub fn recording_chunk(&self, name: &str, offset: u64) -> String {
        self.key(&format!("recordings/chunk/{name}/{offset}"))
    }

    /// Every query the recorder serves.
    pub fn recordings_all(&self) -> String {
        self.key("recordings/**")
    }

    /// Liveliness token of one node.
    pub fn alive(&self, node: &NodeName) -> String {
        self.key(&format!("alive/{node}"))
    }

    /// Every liveliness token of the room.
    pub fn alive_all(&self) -> String {
        self.key("alive/*")
    }

    /// Node name from a liveliness key of this room.
    pub fn node_of_alive_key(&self, key: &str) -> Option<NodeName> {
        let prefix = self.key("alive/");
        key.strip_prefix(&prefix)
            .and_then(|name| NodeName::new(name).ok())
    }

    /// Every key of the room, for the recorder, the monitor and the launcher's summary.
    pub fn everything(&self) -> String {
        self.key("**")
    }

    /// Prefix of the room's iceoryx2 shared-memory files: isolates rooms (and parallel tests)
    /// on one host and lets the launcher prove that nothing was left behind.
    pub fn shm_prefix(&self) -> String {
        format!("eg_{}_", self.room)
    }

    /// The iceoryx2 service carrying one camera's frames.
    pub fn frames_service(&self, camera: CameraId) -> String {
        self.key(&format!("frames/{camera}"))
    }

    /// The iceoryx2 event service that wakes a camera's frame subscribers.
    pub fn frames_event_service(&self, camera: CameraId) -> String {
        self.key(&format!("frames/{camera}/ready"))
    }
}

/// What travels on a key of the room: the message type, and the camera or node it names.
#[derive(Clone, Debug, PartialEq, Eq, Hash, PartialOrd, Ord)]
pub enum TopicKind {
    CameraState(CameraId),
    Features(CameraId),
    Motion,
    Gaze,
    Gate,
    Health(NodeName),
    Preview(CameraId),
    Events,
    Command,
    Reference,
    Clock(NodeName),
}

impl TopicKind {
    /// The wire type's name ([`crate::Message::NAME`]).
    pub fn message_name(&self) -> &'static str {
        match self {
            TopicKind::CameraState(_) => "CameraState",
            TopicKind::Features(_) => "Features",
            TopicKind::Motion => "Motion",
            TopicKind::Gaze => "Gaze",
            TopicKind::Gate => "Gate",
            TopicKind::Health(_) => "Health",
            TopicKind::Preview(_) => "Preview",
            TopicKind::Events => "Event",
            TopicKind::Command => "OperatorCommand",
            TopicKind::Reference => "ReferenceEpoch",
            TopicKind::Clock(_) => "ClockOffset",
        }
    }
}

impl Names {
    /// What a key of this room carries; `None` for another room's key or an unknown topic.
    pub fn classify(&self, key: &str) -> Option<TopicKind> {
        let rest = key.strip_prefix(&self.key(""))?;
        let (topic, tail) = match rest.split_once('/') {
            Some((topic, tail)) => (topic, Some(tail)),
            None => (rest, None),
        };
        let camera = |tail: Option<&str>| tail.and_then(|t| t.parse::<CameraId>().ok());
        Some(match (topic, tail) {
            ("camera", t) => TopicKind::CameraState(camera(t)?),
            ("features", t) => TopicKind::Features(camera(t)?),
            ("preview", t) => TopicKind::Preview(camera(t)?),
            ("health", Some(node)) => TopicKind::Health(NodeName::new(node).ok()?),
            ("clock", Some(host)) => TopicKind::Clock(NodeName::new(host).ok()?),
            ("motion", None) => TopicKind::Motion,
            ("gaze", None) => TopicKind::Gaze,
            ("gate", None) => TopicKind::Gate,
            ("events", None) => TopicKind::Events,
            ("command", None) => TopicKind::Command,
            ("reference", None) => TopicKind::Reference,
            _ => return None,
        })
    }

    /// The key of `kind` in this room: [`Names::classify`] backwards, so a recording of one
    /// room can be played into another.
    pub fn key_of(&self, kind: &TopicKind) -> String {
        match kind {
            TopicKind::CameraState(camera) => self.camera_state(*camera).key,
            TopicKind::Features(camera) => self.features(*camera).key,
            TopicKind::Motion => self.motion().key,
            TopicKind::Gaze => self.gaze().key,
            TopicKind::Gate => self.gate().key,
            TopicKind::Health(node) => self.health(node).key,
            TopicKind::Preview(camera) => self.preview(*camera).key,
            TopicKind::Events => self.events().key,
            TopicKind::Command => self.command().key,
            TopicKind::Reference => self.reference().key,
            TopicKind::Clock(host) => self.clock(host).key,
        }
    }

    /// The launch file's text, served by the launcher for the recorder.
    pub fn launch_file(&self) -> String {
        self.key("launch")
    }

    /// Key prefix of the recorder's own channels in a recording (never on the bus).
    pub fn recording_prefix(&self) -> String {
        self.key("")
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn names() -> Names {
        Names::new(Room::new("room1").unwrap())
    }

    #[test]
    fn keys_follow_the_design() {
        let n = names();
        assert_eq!(
            n.features(CameraId::Left).key(),
            "eyegate/room1/features/left"
        );
        assert_eq!(
            n.camera_state(CameraId::Right).key(),
            "eyegate/room1/camera/right"
        );
        assert_eq!(n.gaze().key(), "eyegate/room1/gaze");
        assert_eq!(n.gate().key(), "eyegate/room1/gate");
        assert_eq!(n.motion().key(), "eyegate/room1/motion");
        assert_eq!(n.events().key(), "eyegate/room1/events");
        assert_eq!(n.command().key(), "eyegate/room1/command");
        assert_eq!(
            n.preview(CameraId::Left).key(),
            "eyegate/room1/preview/left"
        );
        let arbiter = NodeName::new("arbiter").unwrap();
        assert_eq!(n.health(&arbiter).key(), "eyegate/room1/health/arbiter");
        assert_eq!(n.alive(&arbiter), "eyegate/room1/alive/arbiter");
        assert_eq!(
            n.node_of_alive_key("eyegate/room1/alive/arbiter"),
            Some(arbiter)
        );
        assert_eq!(n.node_of_alive_key("eyegate/room2/alive/arbiter"), None);
        assert_eq!(n.calibration(), "eyegate/room1/calibration");
        assert_eq!(n.plan(), "eyegate/room1/plan");
        assert_eq!(
            n.frames_service(CameraId::Right),
            "eyegate/room1/frames/right"
        );
        assert_eq!(n.everything(), "eyegate/room1/**");
        assert_eq!(n.shm_prefix(), "eg_room1_");
    }

    #[test]
    fn every_key_classifies_back() {
        let n = names();
        let other = Names::new(Room::new("room2").unwrap());
        let arbiter = NodeName::new("arbiter").unwrap();
        for kind in [
            TopicKind::CameraState(CameraId::Left),
            TopicKind::Features(CameraId::Right),
            TopicKind::Preview(CameraId::Left),
            TopicKind::Health(arbiter),
            TopicKind::Motion,
            TopicKind::Gaze,
            TopicKind::Gate,
            TopicKind::Events,
            TopicKind::Command,
            TopicKind::Reference,
            TopicKind::Clock(NodeName::new("beam").unwrap()),
        ] {
            let key = n.key_of(&kind);
            assert_eq!(n.classify(&key), Some(kind.clone()), "{key}");
            assert_eq!(other.classify(&key), None, "{key}");
            assert_eq!(other.classify(&other.key_of(&kind)), Some(kind));
        }
        assert_eq!(n.classify("eyegate/room1/features/middle"), None);
        assert_eq!(n.classify("eyegate/room1/gaze/left"), None);
        assert_eq!(n.classify("eyegate/room1/calibration"), None);
        assert_eq!(n.classify("eyegate/room1/clock"), None);
    }

    #[test]
    fn bad_names_are_refused() {
        assert!(Room::new("").is_err());
        assert!(Room::new("Room 1").is_err());
        assert!(Room::new("a/b").is_err());
        assert!(Room::new("a*").is_err());
        assert!(NodeName::new(&"x".repeat(49)).is_err());
        assert!(NodeName::new("camera-left").is_ok());
    }
}
