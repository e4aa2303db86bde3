//! The arbiter's loop: every input through the one inbox into [`GateLogic`], every decision
//! out as a signed gate message, every transition, latch, reference and command as an event.

use std::time::Duration;

use gate::logic::{GateLogic, Notice};
use messages::{
    CameraId, CameraState, Event, EventKind, GateState, Gaze, Health, HealthState, Motion,
    NodeName, OperatorCommand, ReasonSet,
};
use nodekit::{HealthReporter, Inbox, Next, NodeContext, Shutdown, monotonic_ns, realtime_ns};

// Inputs move by value through a bounded channel: a few hundred bytes copied beat an
// allocation per sample.
#[allow(clippy::large_enum_variant)]
enum Input {
    Gaze(Gaze),
    Motion(Motion),
    Alive(NodeName, bool),
    Health(Health),
    Camera(CameraState),
    Command(OperatorCommand),
}

/// How often the epoch being captured is announced again, for nodes that join meanwhile.
const EPOCH_REPEAT_NS: i64 = 100_000_000;

/// At least one gate message every 5 ms; the tick leaves a margin for scheduling.
pub const HEARTBEAT_NS: i64 = 4_000_000;
const TICK: Duration = Duration::from_millis(1);

/// A random, non-zero reference epoch.
fn new_epoch() -> anyhow::Result<u64> {
    let bytes = messages::random_bytes()?;
    let mut epoch = [0u8; 8];
    epoch.copy_from_slice(&bytes[..8]);
    Ok(u64::from_le_bytes(epoch).max(1))
}

pub fn run(
    context: &NodeContext,
    mut logic: GateLogic,
    auto_arm: bool,
    shutdown: Shutdown,
) -> anyhow::Result<()> {
    let mut auto_armed = auto_arm;
    let mut epoch_by = "auto_arm".to_owned();
    if auto_armed {
        logic.arm();
        logic.set_reference(new_epoch()?, realtime_ns());
    }
    let inbox = Inbox::new(1024, TICK, shutdown);
    let (bus, names) = (&context.bus, &context.names);
    // Every input topic: accepted values in, anything else as garbage (it inhibits).
    let _subscriptions = [
        inbox.subscribe(bus, &names.gaze(), Input::Gaze)?,
        inbox.subscribe(bus, &names.motion(), Input::Motion)?,
        inbox.subscribe(bus, &names.health_all(), Input::Health)?,
        inbox.subscribe(bus, &names.camera_state(CameraId::Left), Input::Camera)?,
        inbox.subscribe(bus, &names.camera_state(CameraId::Right), Input::Camera)?,
        inbox.subscribe(bus, &names.command(), Input::Command)?,
        inbox.watch_alive(bus, Input::Alive)?,
    ];
    let gate_publisher = context.bus.publisher(&names.gate())?;
    let events = context.bus.publisher(&names.events())?;
    let reference_publisher = context.bus.publisher(&names.reference())?;
    let mut announced = (0u64, i64::MIN / 2);
    let mut health = HealthReporter::new(&context.bus, &context.name)?;
    let (mut garbage, mut refused) = (0u64, 0u64);
    let (mut input_log, mut command_log) = (nodekit::Throttle::new(), nodekit::Throttle::new());
    let mut last_logged = (ReasonSet::EMPTY, i64::MIN / 2);
    let event = |kind: EventKind, text: String| {
        Event::new(context.name.as_str(), realtime_ns(), kind, text)
    };

    loop {
        let input = match inbox.next() {
            Next::Input(input) => Some(Ok(input)),
            Next::Garbage(what) => Some(Err(what)),
            Next::Tick => None,
            Next::Stop => break,
        };
        let (mono, real) = (monotonic_ns(), realtime_ns());
        let decided = match input {
            Some(Ok(Input::Gaze(gaze))) => {
                health.handled(real - gaze.stamp.capture_ns);
                Some(logic.on_gaze(gaze, mono, real))
            }
            Some(Ok(Input::Motion(motion))) => logic.on_motion(motion, mono, real),
            Some(Ok(Input::Health(h))) => logic.on_health(&h, mono, real),
            Some(Ok(Input::Camera(c))) => {
                // The demo arms itself; a real camera in the room ends that for good.
                if auto_armed && c.backend != "sim" {
                    auto_armed = false;
                    eprintln!(
                        "arbiter: camera {} is {:?}, not the synthetic rig: auto_arm refused, disarmed",
                        c.camera, c.backend
                    );
                    logic.on_command("auto_arm", messages::Command::Disarm, mono, real);
                }
                logic.on_camera(&c, mono, real)
            }
            Some(Ok(Input::Alive(node, alive))) => {
                if !alive {
                    eprintln!("arbiter: node {node} lost");
                }
                logic.on_alive(node, alive, mono, real)
            }
            Some(Ok(Input::Command(command))) => {
                match nodekit::commands::check_issued(&command, real) {
                    Ok(()) => {
                        if command.command == messages::Command::SetReference {
                            logic.set_reference(new_epoch()?, real);
                            epoch_by = command.operator.clone();
                        }
                        Some(logic.on_command(&command.operator, command.command, mono, real))
                    }
                    Err(why) => {
                        refused += 1;
                        if let Some(n) = command_log.occurred() {
                            eprintln!("arbiter: refused a command ({n} so far): {why}");
                        }
                        events.put(&event(EventKind::CommandRejected { why: why.clone() }, why))?;
                        Some(logic.on_bad_input(mono, real))
                    }
                }
            }
            Some(Err(what)) => {
                garbage += 1;
                if let Some(n) = input_log.occurred() {
                    eprintln!("arbiter: refused an input ({n} so far): {what}");
                }
                Some(logic.on_bad_input(mono, real))
            }
            None => None,
        };
        let decided = decided.or_else(|| logic.on_tick(mono, real, HEARTBEAT_NS));
        if let Some(epoch) = logic.capturing()
            && (epoch != announced.0 || mono - announced.1 >= EPOCH_REPEAT_NS)
        {
            reference_publisher.put(&messages::ReferenceEpoch {
                epoch,
                produced_ns: real,
                operator: epoch_by.clone(),
            })?;
            if epoch != announced.0 {
                eprintln!("arbiter: reference epoch {epoch:016x}");
            }
            announced = (epoch, mono);
        }
        if let Some((gate, transition)) = decided {
            gate_publisher.put(&gate)?;
            // While inhibited, say why now and then: the first thing anyone asks.
            if gate.state == GateState::Inhibit
                && (gate.reasons != last_logged.0 || mono - last_logged.1 > 5_000_000_000)
                && mono - last_logged.1 > 1_000_000_000
            {
                eprintln!("arbiter: inhibit ({})", gate.reasons);
                last_logged = (gate.reasons, mono);
            }
            if let Some(t) = transition {
                let text = format!(
                    "gate {:?} -> {:?}, {:?} -> {:?} ({})",
                    t.from, t.to, t.from_mode, t.mode, t.reasons
                );
                eprintln!("arbiter: {text}");
                events.put(&event(
                    EventKind::GateTransition {
                        from: t.from,
                        to: t.to,
                        mode: t.mode,
                        reasons: t.reasons,
                    },
                    text,
                ))?;
            }
        }
        for notice in logic.take_notices() {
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
            eprintln!("arbiter: {text}");
            events.put(&event(kind, text))?;
        }
        if logic.own_clock_jumped() {
            // The INHIBIT that says so is out. This run is over: the beam interface refuses
            // it after the same jump, and our validities are dated on a clock that stepped.
            // The launcher's restart is a new run; the restart latches until an operator
            // reset.
            anyhow::bail!(
                "this host's realtime clock jumped: exiting for a new run (the restart latches)"
            );
        }
        let state = HealthState::degraded_if(garbage + refused > 0);
        health.maybe_report(real, state, || {
            format!("{garbage} refused inputs, {refused} refused commands")
        })?;
    }
    Ok(())
}
