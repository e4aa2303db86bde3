use serde::{Deserialize, Serialize};

use crate::wire::wire_message;

#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize, schemars::JsonSchema)]
pub enum Command {
    Arm,
    Disarm,
    SetReference,
    ResetLatch,
    /// A camera's LED strobe: the pulse (TimerDuration) within each exposure, microseconds;
    /// 0 turns the LED off. Answered by that camera's node, not the arbiter.
    SetStrobe {
        camera: crate::CameraId,
        duration_us: u32,
    },
}

/// An operator's command on `command`, sealed with that operator's own key (signed.rs):
/// the envelope's sequence number makes each single-use, `issued_ns` keeps it fresh.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize, schemars::JsonSchema)]
pub struct OperatorCommand {
    /// The operator's name in the room's trust file: the signer.
    pub operator: String,
    pub command: Command,
    pub issued_ns: i64,
}

wire_message!(OperatorCommand);

/// How far a command's `issued_ns` may be from the receiver's realtime clock: the bus
/// refuses a forged, unknown or replayed command; what is left for the receiver (the
/// arbiter, a camera) is that it was issued within this window of its own clock.
pub const COMMAND_WINDOW_NS: i64 = 2_000_000_000;

impl OperatorCommand {
    /// Ok if issued within ±[`COMMAND_WINDOW_NS`] of `real_ns`, or why it is refused.
    pub fn check_issued(&self, real_ns: i64) -> Result<(), String> {
        let age = real_ns - self.issued_ns;
        if age.abs() > COMMAND_WINDOW_NS {
            return Err(format!(
                "{:?} from {:?}: issued {:.1} s from now, outside ±{} s (a replay, or a clock off)",
                self.command,
                self.operator,
                -age as f64 / 1e9,
                COMMAND_WINDOW_NS / 1_000_000_000
            ));
        }
        Ok(())
    }
}

impl crate::wire::Bounded for OperatorCommand {
    fn check_bounds(&self) -> Result<(), crate::signed::InputError> {
        crate::wire::check_text("operator", &self.operator)
    }
    fn claimed_producer(&self) -> Option<&str> {
        Some(&self.operator)
    }
}

/// The arbiter's reference epoch on `reference`: after an authentic SetReference (or an
/// auto-armed start) every detector and the solver re-base on it and stamp it on their
/// samples; the arbiter enables only on samples of the current epoch.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize, schemars::JsonSchema)]
pub struct ReferenceEpoch {
    /// Random per reference, never 0 (0 on a sample means "no reference").
    pub epoch: u64,
    pub produced_ns: i64,
    /// Who asked for it (`auto_arm` for the synthetic demo).
    pub operator: String,
}

wire_message!(ReferenceEpoch);

impl crate::wire::Bounded for ReferenceEpoch {
    fn check_bounds(&self) -> Result<(), crate::signed::InputError> {
        crate::wire::check_text("operator", &self.operator)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn commands_outside_the_window_are_refused() {
        let c = |issued_ns| OperatorCommand {
            operator: "therapist".into(),
            command: Command::Arm,
            issued_ns,
        };
        let now = 100 * COMMAND_WINDOW_NS;
        assert!(c(now - COMMAND_WINDOW_NS).check_issued(now).is_ok());
        assert!(c(now + COMMAND_WINDOW_NS).check_issued(now).is_ok());
        let old = c(now - 3 * COMMAND_WINDOW_NS / 2)
            .check_issued(now)
            .unwrap_err();
        assert!(old.contains("outside"), "{old}");
        assert!(
            c(now + 3 * COMMAND_WINDOW_NS / 2)
                .check_issued(now)
                .is_err()
        );
    }
}
