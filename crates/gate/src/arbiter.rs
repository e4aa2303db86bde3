//! The arbiter's step, without I/O: one input (or a tick) in, what to publish and say out.
//! The arbiter node runs it on the bus and its own clocks; re-processing runs it on a
//! recording's times. Both get the same gate messages, events and reference epochs.

use messages::{
    CameraState, Command, Event, EventKind, Gate, GateState, Gaze, Health, Motion, NodeName,
    OperatorCommand, ReasonSet, ReferenceEpoch,
};

use crate::logic::{self, GateLogic, Notice};

/// At least one gate message every 5 ms; the tick leaves a margin for scheduling.
pub const HEARTBEAT_NS: i64 = 4_000_000;
/// The arbiter steps with [`Input::Tick`] when no input came for this long: a deadline that
/// passes between inputs is seen within it.
pub const TICK_NS: i64 = 1_000_000;
/// A required node without a signed heartbeat for this long is missing (they report once
/// a second).
pub const HEARTBEAT_DEADLINE_NS: i64 = 3_000_000_000;
/// How often the epoch being captured is announced again, for nodes that join meanwhile.
pub const EPOCH_REPEAT_NS: i64 = 100_000_000;
/// The arbiter's options (its command line and a launch file's `args`), with their defaults.
#[derive(Clone, Debug, PartialEq, serde::Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct Options {
    /// Camera frame period, ms; the deadlines default to two of them.
    pub frame_period_ms: f64,
    /// Gaze (and each camera's watchdog verdict) older than this inhibits, ms (at most 15).
    pub deadline_ms: Option<f64>,
    /// A sample captured longer ago than this is stale however fresh its delivery, ms.
    pub max_latency_ms: f64,
    /// Samples averaged into a reference.
    pub reference_samples: usize,
    /// Largest distance of a reference sample's tumour from their mean, mm.
    pub reference_spread_mm: f64,
    /// Arm at start and take the reference from the first stable samples (the demo's).
    pub auto_arm: bool,
}

impl Default for Options {
    fn default() -> Options {
        Options {
            frame_period_ms: 1000.0 / 224.0,
            deadline_ms: None,
            max_latency_ms: 15.0,
            reference_samples: 50,
            reference_spread_mm: 0.05,
            auto_arm: false,
        }
    }
}

impl Options {
    /// The gaze and motion deadline, ns: two frame periods unless given, never above 15 ms.
    pub fn deadline_ns(&self) -> i64 {
        let two_periods = (2.0 * self.frame_period_ms * 1e6) as i64;
        self.deadline_ms
            .map(|ms| (ms * 1e6) as i64)
            .unwrap_or(two_periods.min(15_000_000))
    }

    /// The gate's settings for `plan`, with the named thresholds of [`logic`].
    pub fn settings(
        &self,
        plan: &calibration::plan::Plan,
        required_nodes: Vec<NodeName>,
        calibration_id: messages::CalibrationId,
        plan_id: messages::PlanId,
    ) -> logic::Settings {
        let deadline_ns = self.deadline_ns();
        logic::Settings {
            gaze_deadline_ns: deadline_ns,
            motion_deadline_ns: deadline_ns,
            max_latency_ns: (self.max_latency_ms * 1e6) as i64,
            validity_ns: 2 * HEARTBEAT_NS,
            settle_ns: i64::from(plan.settle_ms) * 1_000_000,
            tolerance_mm: plan.tolerance_mm,
            tolerance_deg: plan.tolerance_deg,
            sigmas: logic::SIGMAS,
            min_confidence: logic::MIN_CONFIDENCE,
            reference_samples: self.reference_samples.max(1),
            reference_spread_mm: self.reference_spread_mm,
            required_nodes,
            frame_drop_limit: logic::FRAME_DROP_LIMIT,
            clock_skew_limit_ns: logic::CLOCK_SKEW_LIMIT_NS,
            calibration_id,
            plan_id,
            heartbeat_deadline_ns: HEARTBEAT_DEADLINE_NS,
            allow_uncalibrated_optics: plan.allow_uncalibrated_optics,
        }
    }
}

/// One input of the arbiter.
// Inputs move by value through the node's bounded channel: a few hundred bytes copied beat
// an allocation per sample.
#[allow(clippy::large_enum_variant)]
pub enum Input {
    Gaze(Gaze),
    Motion(Motion),
    Alive(NodeName, bool),
    Health(Health),
    Camera(CameraState),
    Command(OperatorCommand),
    /// A host's clock against this host's, as that host's launcher measured it.
    HostClock(messages::ClockOffset),
    /// An input that did not decode or authenticate, and what it was.
    Garbage(String),
    Tick,
}

/// What one step produced, in the order it is to go out.
#[derive(Debug)]
pub enum Output {
    Gate(Gate),
    Event(Event),
    Reference(ReferenceEpoch),
    /// A line for the log.
    Log(String),
    /// A refused input or command, for a throttled log line.
    Refused(String),
}

/// [`GateLogic`] with what the arbiter adds around it: auto-arming, reference epochs,
/// command checks, events.
pub struct Arbiter {
    logic: GateLogic,
    node: String,
    auto_armed: bool,
    epoch_by: String,
    /// The epoch announced last and when (monotonic).
    announced: (u64, i64),
    last_logged: (ReasonSet, i64),
    new_epoch: Box<dyn FnMut() -> u64 + Send>,
    pub garbage: u64,
    pub refused: u64,
}

impl Arbiter {
    /// `new_epoch` makes each new reference epoch (random and non-zero in the node; taken
    /// from the recording when re-processing). With `auto_arm`, arms and starts a reference
    /// at `real_ns`.
    pub fn new(
        logic: GateLogic,
        node: &str,
        auto_arm: bool,
        real_ns: i64,
        mut new_epoch: Box<dyn FnMut() -> u64 + Send>,
    ) -> Arbiter {
        let mut logic = logic;
        if auto_arm {
            logic.arm();
            logic.set_reference(new_epoch(), real_ns);
        }
        Arbiter {
            logic,
            node: node.to_owned(),
            auto_armed: auto_arm,
            epoch_by: "auto_arm".to_owned(),
            announced: (0, i64::MIN / 2),
            last_logged: (ReasonSet::EMPTY, i64::MIN / 2),
            new_epoch,
            garbage: 0,
            refused: 0,
        }
    }

    pub fn logic(&self) -> &GateLogic {
        &self.logic
    }

    /// Whether this run is over: its own realtime clock jumped (see
    /// [`GateLogic::own_clock_jumped`]).
    pub fn clock_jumped(&self) -> bool {
        self.logic.own_clock_jumped()
    }

    fn event(&self, real_ns: i64, kind: EventKind, text: String) -> Output {
        Output::Event(Event::new(&self.node, real_ns, kind, text))
    }

    /// One input at the arbiter's monotonic `mono_ns` and realtime `real_ns`.
    pub fn step(&mut self, input: Input, mono_ns: i64, real_ns: i64, out: &mut Vec<Output>) {
        let (mono, real) = (mono_ns, real_ns);
        let logic = &mut self.logic;
        let decided = match input {
            Input::Gaze(gaze) => Some(logic.on_gaze(gaze, mono, real)),
            Input::Motion(motion) => logic.on_motion(motion, mono, real),
            Input::Health(h) => logic.on_health(&h, mono, real),
            Input::HostClock(c) => logic.on_host_clock(&c, mono, real),
            Input::Camera(c) => {
                // The demo arms itself; a real camera in the room ends that for good.
                if self.auto_armed && c.backend != "sim" {
                    self.auto_armed = false;
                    out.push(Output::Log(format!(
                        "camera {} is {:?}, not the synthetic rig: auto_arm refused, disarmed",
                        c.camera, c.backend
                    )));
                    logic.on_command("auto_arm", Command::Disarm, mono, real);
                }
                logic.on_camera(&c, mono, real)
            }
            Input::Alive(node, alive) => {
                if !alive {
                    out.push(Output::Log(format!("node {node} lost")));
                }
                logic.on_alive(node, alive, mono, real)
            }
            Input::Command(command) => match command.check_issued(real) {
                Ok(()) => {
                    if command.command == Command::SetReference {
                        logic.set_reference((self.new_epoch)(), real);
                        self.epoch_by = command.operator.clone();
                    }
                    Some(logic.on_command(&command.operator, command.command, mono, real))
                }
                Err(why) => {
                    self.refused += 1;
                    out.push(Output::Refused(format!("refused a command: {why}")));
                    out.push(Output::Event(Event::new(
                        &self.node,
                        real,
                        EventKind::CommandRejected { why: why.clone() },
                        why,
                    )));
                    Some(logic.on_bad_input(mono, real))
                }
            },
            Input::Garbage(what) => {
                self.garbage += 1;
                out.push(Output::Refused(format!("refused an input: {what}")));
                Some(logic.on_bad_input(mono, real))
            }
            Input::Tick => None,
        };
        let decided = decided.or_else(|| self.logic.on_tick(mono, real, HEARTBEAT_NS));
        if let Some(epoch) = self.logic.capturing()
            && (epoch != self.announced.0 || mono - self.announced.1 >= EPOCH_REPEAT_NS)
        {
            out.push(Output::Reference(ReferenceEpoch {
                epoch,
                produced_ns: real,
                operator: self.epoch_by.clone(),
            }));
            if epoch != self.announced.0 {
                out.push(Output::Log(format!("reference epoch {epoch:016x}")));
            }
            self.announced = (epoch, mono);
        }
        if let Some((gate, transition)) = decided {
            // While inhibited, say why now and then: the first thing anyone asks.
            let last = self.last_logged;
            let inhibit_log = gate.state == GateState::Inhibit
                && (gate.reasons != last.0 || mono - last.1 > 5_000_000_000)
                && mono - last.1 > 1_000_000_000;
            if inhibit_log {
                self.last_logged = (gate.reasons, mono);
            }
            let reasons = gate.reasons;
            out.push(Output::Gate(gate));
            if inhibit_log {
                out.push(Output::Log(format!("inhibit ({reasons})")));
            }
            if let Some(t) = transition {
                let text = format!(
                    "gate {:?} -> {:?}, {:?} -> {:?} ({})",
                    t.from, t.to, t.from_mode, t.mode, t.reasons
                );
                out.push(Output::Log(text.clone()));
                out.push(self.event(
                    real,
                    EventKind::GateTransition {
                        from: t.from,
                        to: t.to,
                        mode: t.mode,
                        reasons: t.reasons,
                    },
                    text,
                ));
            }
        }
        for notice in self.logic.take_notices() {
            let (kind, text) = match notice {
                Notice::Latched(reason, why) => (
                    EventKind::Fault {
                        what: reason.to_string(),
                    },
                    format!("latched {reason}: {why}"),
                ),
                Notice::ReferenceSet {
                    tumour_mm: t,
                    samples,
                    spread_mm,
                } => (
                    EventKind::ReferenceSet {
                        tumour_mm: t,
                        samples: samples as u32,
                        spread_mm,
                    },
                    format!(
                        "reference set from {samples} samples: tumour [{:.3}, {:.3}, {:.3}] mm, spread {spread_mm:.4} mm",
                        t[0], t[1], t[2]
                    ),
                ),
                Notice::CommandAccepted(operator, command) => (
                    EventKind::CommandAccepted {
                        operator: operator.clone(),
                    },
                    format!("{command:?} from {operator}"),
                ),
            };
            out.push(Output::Log(text.clone()));
            out.push(self.event(real, kind, text));
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_default_deadline_is_two_frame_periods_and_never_above_15_ms() {
        let at = |fps: f64| Options {
            frame_period_ms: 1000.0 / fps,
            ..Options::default()
        };
        assert_eq!(at(224.0).deadline_ns(), 8_928_571);
        assert_eq!(at(60.0).deadline_ns(), 15_000_000);
        let given = Options {
            deadline_ms: Some(6.0),
            ..Options::default()
        };
        assert_eq!(given.deadline_ns(), 6_000_000);
    }

    #[test]
    fn options_come_from_a_launch_files_args_and_refuse_unknown_ones() {
        let options: Options = toml_like(r#"{"auto_arm": true, "reference_samples": 20}"#);
        assert!(options.auto_arm);
        assert_eq!(options.reference_samples, 20);
        assert_eq!(options.max_latency_ms, 15.0);
        assert!(serde_json::from_str::<Options>(r#"{"auto_armm": true}"#).is_err());
    }

    fn toml_like(json: &str) -> Options {
        serde_json::from_str(json).unwrap()
    }
}
