//! Operator commands: each is sealed with its operator's own key and single-use (the bus
//! refuses a forged, unknown or replayed one before it gets here); what is left for the
//! receiving node (the arbiter, a camera) is that it was issued within a short window of
//! its own clock.

use messages::OperatorCommand;

/// How far a command's `issued_ns` may be from the receiver's realtime clock.
pub const WINDOW_NS: i64 = 2_000_000_000;

/// The command if it was issued within ±[`WINDOW_NS`] of `real_ns`, or why it is refused.
pub fn check_issued(command: &OperatorCommand, real_ns: i64) -> Result<(), String> {
    let age = real_ns - command.issued_ns;
    if age.abs() > WINDOW_NS {
        return Err(format!(
            "{:?} from {:?}: issued {:.1} s from now, outside ±{} s (a replay, or a clock off)",
            command.command,
            command.operator,
            -age as f64 / 1e9,
            WINDOW_NS / 1_000_000_000
        ));
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;
    use messages::Command;

    #[test]
    fn commands_outside_the_window_are_refused() {
        let c = |issued_ns| OperatorCommand {
            operator: "therapist".into(),
            command: Command::Arm,
            issued_ns,
        };
        let now = 100 * WINDOW_NS;
        assert!(check_issued(&c(now - WINDOW_NS), now).is_ok());
        assert!(check_issued(&c(now + WINDOW_NS), now).is_ok());
        let old = check_issued(&c(now - 3 * WINDOW_NS / 2), now).unwrap_err();
        assert!(old.contains("outside"), "{old}");
        assert!(check_issued(&c(now + 3 * WINDOW_NS / 2), now).is_err());
    }
}
