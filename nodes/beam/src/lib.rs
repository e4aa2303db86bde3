//! The beam side of the gate: the dead-man consumer (`beamsim`, which stands in for the beam
//! delivery system) and the interlock output (`interlock`, a GPIO heartbeat for a
//! retriggerable watchdog relay).

pub mod interlock;
pub mod node;
