//! The gate: the arbiter's verdict, with the reasons behind an inhibit (docs/design.md §6).

use serde::{Deserialize, Serialize};
use std::fmt;

use crate::ids::{CalibrationId, FrameStamp, PlanId};
use crate::wire::wire_message;

#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize, schemars::JsonSchema)]
pub enum GateState {
    Inhibit,
    Enable,
}

/// The arbiter's mode; `LatchedFault` holds until an operator reset.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize, schemars::JsonSchema)]
pub enum ArbiterMode {
    Disarmed,
    ArmedInhibit,
    Enabled,
    LatchedFault,
}

/// One reason to inhibit. The discriminant is the bit in [`ReasonSet`]: never reorder.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, PartialOrd, Ord)]
#[repr(u8)]
pub enum Reason {
    NotArmed = 0,
    NoReference = 1,
    TumourDisplacement = 2,
    Rotation = 3,
    Blink = 4,
    Saccade = 5,
    LidOcclusion = 6,
    Blur = 7,
    LowConfidence = 8,
    DegenerateGeometry = 9,
    StaleGaze = 10,
    StaleMotion = 11,
    NodeLost = 12,
    FramesDropped = 13,
    CalibrationMismatch = 14,
    PlanMismatch = 15,
    ClockSkew = 16,
    Settling = 17,
    LatchedFault = 18,
    NoGaze = 19,
    /// A camera stalled or reported a fault; clears when its frames flow again.
    CameraFault = 20,
    /// An input that does not decode or does not authenticate (a garbage payload, a forged
    /// or replayed command); clears after the settle time.
    BadInput = 21,
    /// A required node reported itself failed.
    NodeFailed = 22,
    /// The sample was measured against another reference epoch than the arbiter's (a
    /// detector or the solver has not re-based yet).
    OtherReference = 23,
    /// Solved with the population's eye optics, and the plan does not allow that.
    UncalibratedOptics = 24,
}

impl Reason {
    pub const ALL: [Reason; 25] = [
        Reason::NotArmed,
        Reason::NoReference,
        Reason::TumourDisplacement,
        Reason::Rotation,
        Reason::Blink,
        Reason::Saccade,
        Reason::LidOcclusion,
        Reason::Blur,
        Reason::LowConfidence,
        Reason::DegenerateGeometry,
        Reason::StaleGaze,
        Reason::StaleMotion,
        Reason::NodeLost,
        Reason::FramesDropped,
        Reason::CalibrationMismatch,
        Reason::PlanMismatch,
        Reason::ClockSkew,
        Reason::Settling,
        Reason::LatchedFault,
        Reason::NoGaze,
        Reason::CameraFault,
        Reason::BadInput,
        Reason::NodeFailed,
        Reason::OtherReference,
        Reason::UncalibratedOptics,
    ];

    /// Stable snake_case name, used in logs, summaries and the monitor.
    pub fn as_str(self) -> &'static str {
        match self {
            Reason::NotArmed => "not_armed",
            Reason::NoReference => "no_reference",
            Reason::TumourDisplacement => "tumour_displacement",
            Reason::Rotation => "rotation",
            Reason::Blink => "blink",
            Reason::Saccade => "saccade",
            Reason::LidOcclusion => "lid_occlusion",
            Reason::Blur => "blur",
            Reason::LowConfidence => "low_confidence",
            Reason::DegenerateGeometry => "degenerate_geometry",
            Reason::StaleGaze => "stale_gaze",
            Reason::StaleMotion => "stale_motion",
            Reason::NodeLost => "node_lost",
            Reason::FramesDropped => "frames_dropped",
            Reason::CalibrationMismatch => "calibration_mismatch",
            Reason::PlanMismatch => "plan_mismatch",
            Reason::ClockSkew => "clock_skew",
            Reason::Settling => "settling",
            Reason::LatchedFault => "latched_fault",
            Reason::NoGaze => "no_gaze",
            Reason::CameraFault => "camera_fault",
            Reason::BadInput => "bad_input",
            Reason::NodeFailed => "node_failed",
            Reason::OtherReference => "other_reference",
            Reason::UncalibratedOptics => "uncalibrated_optics",
        }
    }

    /// System faults latch until an operator reset; eye-motion reasons clear by themselves.
    pub fn latches(self) -> bool {
        matches!(
            self,
            Reason::NodeLost
                | Reason::NodeFailed
                | Reason::FramesDropped
                | Reason::CalibrationMismatch
                | Reason::PlanMismatch
                | Reason::ClockSkew
        )
    }
}

impl fmt::Display for Reason {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.as_str())
    }
}

/// A set of [`Reason`]s as a bit mask.
#[derive(
    Clone, Copy, Debug, Default, PartialEq, Eq, Hash, Serialize, Deserialize, schemars::JsonSchema,
)]
#[serde(transparent)]
pub struct ReasonSet(pub u32);

impl ReasonSet {
    pub const EMPTY: ReasonSet = ReasonSet(0);

    pub fn insert(&mut self, reason: Reason) {
        self.0 |= 1 << reason as u8;
    }

    pub fn remove(&mut self, reason: Reason) {
        self.0 &= !(1 << reason as u8);
    }

    pub fn contains(self, reason: Reason) -> bool {
        self.0 & (1 << reason as u8) != 0
    }

    pub fn is_empty(self) -> bool {
        self.0 == 0
    }

    pub fn union(self, other: ReasonSet) -> ReasonSet {
        ReasonSet(self.0 | other.0)
    }

    /// The known reasons in the set, in bit order; unknown bits are ignored.
    pub fn iter(self) -> impl Iterator<Item = Reason> {
        Reason::ALL.into_iter().filter(move |r| self.contains(*r))
    }
}

impl FromIterator<Reason> for ReasonSet {
    fn from_iter<I: IntoIterator<Item = Reason>>(iter: I) -> Self {
        let mut set = ReasonSet::EMPTY;
        for reason in iter {
            set.insert(reason);
        }
        set
    }
}

impl fmt::Display for ReasonSet {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        let mut first = true;
        for reason in self.iter() {
            if !first {
                f.write_str(",")?;
            }
            f.write_str(reason.as_str())?;
            first = false;
        }
        if first {
            f.write_str("-")?;
        }
        Ok(())
    }
}

/// The arbiter's verdict, published on `gate` on every gaze sample and at least every 5 ms.
/// A consumer without an unexpired ENABLE treats the beam as inhibited.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize, schemars::JsonSchema)]
pub struct Gate {
    /// Increments by one per gate message of one arbiter run.
    pub seq: u64,
    pub state: GateState,
    pub mode: ArbiterMode,
    pub reasons: ReasonSet,
    pub produced_ns: i64,
    /// After this instant (CLOCK_REALTIME) the message means INHIBIT, whatever it says.
    pub valid_until_ns: i64,
    /// The frame behind the newest gaze sample this verdict used, if any.
    pub stamp: Option<FrameStamp>,
    pub calibration_id: CalibrationId,
    pub plan_id: PlanId,
    /// Per camera (left, right), the newest watchdog verdict this verdict used.
    pub motion: [Option<MotionHeld>; 2],
}

/// A watchdog verdict as the arbiter held it. The motion deadline counts from its receipt,
/// which only the arbiter knows: re-processing a recording takes it from here.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize, schemars::JsonSchema)]
pub struct MotionHeld {
    pub frame_id: u64,
    /// The verdict's own `produced_ns` (a stalled camera's verdicts repeat a frame).
    pub produced_ns: i64,
    /// When the arbiter received it (its CLOCK_REALTIME, as the gate's `produced_ns`).
    pub received_ns: i64,
}

impl Gate {
    /// The dead-man rule: ENABLE counts only while it has not expired.
    pub fn enables_at(&self, now_ns: i64) -> bool {
        self.state == GateState::Enable && now_ns < self.valid_until_ns
    }
}

wire_message!(Gate);
impl crate::wire::Bounded for Gate {}
