//! The hosts' realtime clocks against the reference host's (the one that runs the arbiter),
//! measured over the bus by each host's launcher (docs/clinic.md, "Clocks").

use serde::{Deserialize, Serialize};

use crate::wire::wire_message;

/// A host's clock against the reference host's, published on `clock/<host>` about once a
/// second by that host's launcher.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize, schemars::JsonSchema)]
pub struct ClockOffset {
    /// The host measured, as the launch file names it.
    pub host: String,
    /// The host's realtime clock minus the reference host's, from the quickest of a burst
    /// of round trips: the midpoint of the host's send and receipt against the reference's
    /// answer, so half the round trip bounds its error.
    pub offset_ns: i64,
    pub round_trip_ns: i64,
    /// The host's realtime clock when it measured.
    pub measured_ns: i64,
}

/// The reference host's answer to a clock query: its realtime clock when it answered (the
/// seal's time), and its name.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize, schemars::JsonSchema)]
pub struct ClockReading {
    pub host: String,
}

wire_message!(ClockOffset, ClockReading);

impl crate::wire::Bounded for ClockOffset {
    fn check_bounds(&self) -> Result<(), crate::signed::InputError> {
        crate::wire::check_text("host", &self.host)
    }
}

impl crate::wire::Bounded for ClockReading {
    fn check_bounds(&self) -> Result<(), crate::signed::InputError> {
        crate::wire::check_text("host", &self.host)
    }
}
