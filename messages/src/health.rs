use serde::{Deserialize, Serialize};

use crate::wire::wire_message;

#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize, schemars::JsonSchema)]
pub enum HealthState {
    Ok,
    Degraded,
    Failed,
}

impl HealthState {
    /// Degraded once anything went wrong (inputs refused, frames dropped), Ok otherwise.
    pub fn degraded_if(faults: bool) -> HealthState {
        if faults {
            HealthState::Degraded
        } else {
            HealthState::Ok
        }
    }
}

/// A node's periodic report of itself, published on `health/<node>` about once a second.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize, schemars::JsonSchema)]
pub struct Health {
    pub node: String,
    pub produced_ns: i64,
    pub state: HealthState,
    /// Inputs handled per second over the last report period.
    pub rate_hz: f32,
    /// Input frames skipped to stay on the newest one, since start.
    pub skipped_frames: u64,
    /// Stage latency over the last report period (capture -> produced), ns.
    pub latency_p50_ns: i64,
    pub latency_max_ns: i64,
    pub detail: String,
}

wire_message!(Health);

impl crate::wire::Bounded for Health {
    fn check_bounds(&self) -> Result<(), crate::signed::InputError> {
        crate::wire::check_text("node", &self.node)?;
        crate::wire::check_text("detail", &self.detail)
    }
    fn claimed_producer(&self) -> Option<&str> {
        Some(&self.node)
    }
}
