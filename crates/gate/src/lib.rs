//! The gate's two decisions, pure: no I/O and no clock of their own, every call gets the time
//! (docs/design.md §6).
//!
//! [`logic`]: the arbiter's [`GateLogic`], sample by sample, with its safety thresholds as
//! named constants ([`SIGMAS`], [`MIN_CONFIDENCE`], [`FRAME_DROP_LIMIT`],
//! [`CLOCK_SKEW_LIMIT_NS`]). [`dead_man`]: the beam side's [`DeadMan`], on only while an
//! unexpired, authentic ENABLE is held. [`arbiter`]: the arbiter's whole step around
//! `GateLogic` (auto-arming, reference epochs, command checks, events), which the node and
//! re-processing share.

pub mod arbiter;
pub mod dead_man;
pub mod logic;

pub use arbiter::{Arbiter, Options};
pub use dead_man::{DeadMan, Now};
pub use logic::{
    CLOCK_SKEW_LIMIT_NS, FRAME_DROP_LIMIT, GateLogic, HOST_CLOCK_LIMIT_NS, MIN_CONFIDENCE, Notice,
    SIGMAS, Settings,
};
