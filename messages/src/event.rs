use serde::{Deserialize, Serialize};

use crate::gate::{ArbiterMode, GateState, ReasonSet};
use crate::wire::wire_message;

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize, schemars::JsonSchema)]
pub enum EventKind {
    GateTransition {
        from: GateState,
        to: GateState,
        mode: ArbiterMode,
        reasons: ReasonSet,
    },
    BeamTransition {
        beam_on: bool,
        /// Capture -> consumer switch, when the transition followed a frame.
        latency_from_capture_ns: Option<i64>,
    },
    NodeStarted {
        pid: u32,
    },
    NodeExited {
        /// `exit 1`, `signal 9 (SIGKILL)`, ...
        status: String,
    },
    CommandAccepted {
        operator: String,
    },
    /// The arbiter's reference: the mean tumour position of `samples` consecutive good
    /// samples, the largest distance of one from it.
    ReferenceSet {
        tumour_mm: [f64; 3],
        samples: u32,
        spread_mm: f64,
    },
    CommandRejected {
        why: String,
    },
    Fault {
        what: String,
    },
    /// What an operator did at a monitor (signing in or out, a command sent): the audit
    /// trail of the control room. The arbiter's answer to a command is its own event.
    OperatorAction {
        operator: String,
        action: String,
    },
}

/// Something that happened, published on `events` and recorded.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize, schemars::JsonSchema)]
pub struct Event {
    pub node: String,
    pub produced_ns: i64,
    pub kind: EventKind,
    pub text: String,
}

wire_message!(Event);

impl Event {
    /// An event with its text cut to the bound consumers hold it to.
    pub fn new(node: &str, produced_ns: i64, kind: EventKind, text: String) -> Event {
        Event {
            node: node.to_owned(),
            produced_ns,
            kind,
            text: crate::wire::bounded_text(text),
        }
    }
}

impl crate::wire::Bounded for Event {
    const MAX_BYTES: usize = 2048;
    fn check_bounds(&self) -> Result<(), crate::signed::InputError> {
        use crate::wire::check_text;
        check_text("node", &self.node)?;
        check_text("text", &self.text)?;
        match &self.kind {
            EventKind::NodeExited { status: s }
            | EventKind::CommandAccepted { operator: s }
            | EventKind::CommandRejected { why: s }
            | EventKind::Fault { what: s } => check_text("event", s),
            EventKind::OperatorAction { operator, action } => {
                check_text("operator", operator)?;
                check_text("action", action)
            }
            _ => Ok(()),
        }
    }
    fn claimed_producer(&self) -> Option<&str> {
        Some(&self.node)
    }
}
