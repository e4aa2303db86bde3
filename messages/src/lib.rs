//! Every type that crosses a process boundary in eyegate, the names it travels under, and the
//! one encode/decode pair (docs/design.md §3, §4).
//!
//! Nodes never format a key expression or a service name themselves: they ask [`Names`].
//! Nodes never call postcard themselves: they call [`encode`] and [`decode`], which add and
//! check [`WIRE_VERSION`] and reject trailing bytes.

mod auth;
mod camera;
mod clock;
mod command;
mod event;
mod features;
mod frame;
mod gate;
mod gaze;
mod health;
mod ids;
mod motion;
mod names;
mod preview;
mod signed;
mod wire;

pub use auth::{KeyError, SecretKey, random_bytes, to_hex};
pub use camera::{CameraState, CameraStatus, StrobeState};
pub use clock::{ClockOffset, ClockReading};
pub use command::{COMMAND_WINDOW_NS, Command, OperatorCommand, ReferenceEpoch};
pub use event::{Event, EventKind};
pub use features::{
    Ellipse, Features, Glint, MAX_BOUNDARY_POINTS, MAX_GLINTS, Missing, MissingReason, Pupil,
    TorsionSample,
};
pub use frame::{CameraId, FRAME_HEADER_TYPE, FrameFlags, FrameHeader, PixelFormat};
pub use gate::{ArbiterMode, Gate, GateState, MotionHeld, Reason, ReasonSet};
pub use gaze::{Conditioning, EyePose, Gaze, GazeSource, PoseUncertainty};
pub use health::{Health, HealthState};
pub use ids::{CalibrationId, FrameStamp, PlanId};
pub use motion::{EyeState, Motion, MotionFlags};
pub use names::{NameError, Names, NodeName, Room, Topic, TopicKind};
pub use preview::{Preview, PreviewEncoding};
pub use signed::{
    Accepted, Freshness, InputError, MAX_SEALED_BYTES, NEW_RUN_WINDOW_NS, Opened, Producer, Role,
    Signer, Trust, TrustError, open,
};
pub use wire::{
    Bounded, MAX_TEXT_BYTES, Message, WIRE_VERSION, WireError, bounded_text, check_text, decode,
    encode,
};
