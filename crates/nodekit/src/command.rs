//! An operator's command as the command line and the monitor issue it: stamped now (the
//! receiver refuses one outside its window), sealed by the operator's own bus session, put
//! once (a repeat would be a replay, and is refused as one).

use messages::{Command, OperatorCommand};
use transport::{BusError, Publisher};

pub fn issue_command(
    publisher: &Publisher<OperatorCommand>,
    operator: &str,
    command: Command,
) -> Result<OperatorCommand, BusError> {
    let message = OperatorCommand {
        operator: operator.to_owned(),
        command,
        issued_ns: crate::realtime_ns(),
    };
    publisher.put(&message)?;
    Ok(message)
}
