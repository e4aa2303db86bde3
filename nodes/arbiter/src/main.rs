//! `arbiter`: decides, sample by sample, whether the beam may be on (DESIGN §6).

use std::sync::mpsc;
use std::time::Duration;

use anyhow::Context;
use clap::Parser;

use messages::{
    CameraId, CameraState, Event, EventKind, GateState, Gaze, Health, HealthState, Motion,
    NodeName, OperatorCommand, ReasonSet,
};
use nodekit::{HealthReporter, NodeArgs, NodeContext, Shutdown, monotonic_ns, realtime_ns};

use gate::logic::{self, Notice};

#[derive(Parser, Debug)]
#[command(
    version,
    about = "eyegate gate arbiter: the fail-safe beam gate",
    long_about = "eyegate gate arbiter: the fail-safe beam gate (DESIGN §6).\n\n\
        Reads the treatment plan (--plan: tumour, tolerances, settle time, required nodes), \
        its own key (--key: every gate message is signed with it) and the room's trust file \
        (--trust: every input must be signed by a producer allowed to publish it). Publishes \
        `gate` on every gaze sample and at least every 5 ms; inhibits at once on any \
        violated condition and enables only after the plan's settle time."
)]
struct Cli {
    #[command(flatten)]
    node: NodeArgs,
    /// Camera frame period in ms; the gaze deadline defaults to two of them.
    #[arg(long, default_value_t = 1000.0 / 224.0)]
    frame_period_ms: f64,
    /// Gaze (and each camera's watchdog verdict) older than this inhibits, on the arbiter's
    /// own clock (default two frame periods; at most 15 ms).
    #[arg(long, value_parser = parse_deadline)]
    deadline_ms: Option<f64>,
    /// A sample captured longer ago than this is stale however fresh its delivery.
    #[arg(long, default_value_t = 15.0, value_parser = parse_deadline)]
    max_latency_ms: f64,
    /// Samples averaged into a reference.
    #[arg(long, default_value_t = 50)]
    reference_samples: usize,
    /// A reference is taken only when none of its samples' tumour positions lies further
    /// than this from their mean (mm): the eye must hold still.
    #[arg(long, default_value_t = 0.05)]
    reference_spread_mm: f64,
    /// Arm at start and take the reference from the first stable samples. For the synthetic
    /// rig's demo only: in the clinic, operators arm through authenticated commands.
    #[arg(long)]
    auto_arm: bool,
}

fn parse_deadline(text: &str) -> Result<f64, String> {
    let ms: f64 = text
        .parse()
        .map_err(|_| format!("{text:?} is not a number"))?;
    if ms > 0.0 && ms <= 15.0 {
        Ok(ms)
    } else {
        Err(format!("{ms} ms is outside (0, 15]"))
    }
}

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
    Garbage(String),
}

/// How often the epoch being captured is announced again, for nodes that join meanwhile.
const EPOCH_REPEAT_NS: i64 = 100_000_000;
/// A required node without a signed heartbeat for this long is missing (they report once
/// a second).
const HEARTBEAT_DEADLINE_NS: i64 = 3_000_000_000;

/// A random, non-zero reference epoch.
fn new_epoch() -> anyhow::Result<u64> {
    let bytes = messages::random_bytes()?;
    let mut epoch = [0u8; 8];
    epoch.copy_from_slice(&bytes[..8]);
    Ok(u64::from_le_bytes(epoch).max(1))
}

/// Every producer of the trust file that feeds the gate (cameras, detectors, watchdog,
/// solver) must be a required node: a chain the plan does not watch is no chain.
fn check_required(trust: &messages::Trust, required: &[NodeName]) -> anyhow::Result<()> {
    let feeds = |key: &str| {
        ["camera/", "features/"].iter().any(|p| key.starts_with(p))
            || key == "motion"
            || key == "gaze"
    };
    let mut missing: Vec<&str> = trust
        .producers()
        .filter(|p| p.publishes.iter().any(|k| feeds(k)))
        .map(|p| p.name.as_str())
        .filter(|name| !required.iter().any(|r| r.as_str() == *name))
        .collect();
    missing.sort();
    anyhow::ensure!(
        missing.is_empty(),
        "plan: required_nodes must hold the whole gating chain; missing {missing:?}"
    );
    Ok(())
}

/// At least one gate message every 5 ms; the tick leaves a margin for scheduling.
const HEARTBEAT_NS: i64 = 4_000_000;
const TICK: Duration = Duration::from_millis(1);

fn main() -> anyhow::Result<()> {
    let cli = Cli::parse();
    if cli.node.plan.is_none() {
        anyhow::bail!("the arbiter needs --plan (the launch file's `plan`)");
    }
    if cli.node.key.is_none() || cli.node.trust.is_none() {
        anyhow::bail!("the arbiter needs --key and --trust (the launch file's `keys`)");
    }
    if cli.node.check_args {
        return Ok(());
    }
    let shutdown = Shutdown::install();
    let context = NodeContext::open(&cli.node, "arbiter")?;
    let plan = context.plan.clone().context("--plan")?;
    let required = plan
        .required_nodes
        .iter()
        .map(|n| NodeName::new(n).with_context(|| format!("plan: required node {n:?}")))
        .collect::<anyhow::Result<Vec<_>>>()?;
    if let Some(trust) = context.bus.trust() {
        check_required(trust, &required)?;
    }
    let frame_period_ns = (cli.frame_period_ms * 1e6) as i64;
    let deadline_ns = cli
        .deadline_ms
        .map(|ms| (ms * 1e6) as i64)
        .unwrap_or((2 * frame_period_ns).min(15_000_000));
    let mut logic = logic::GateLogic::new(logic::Settings {
        gaze_deadline_ns: deadline_ns,
        motion_deadline_ns: deadline_ns,
        max_latency_ns: (cli.max_latency_ms * 1e6) as i64,
        validity_ns: 2 * HEARTBEAT_NS,
        settle_ns: i64::from(plan.settle_ms) * 1_000_000,
        tolerance_mm: plan.tolerance_mm,
        tolerance_deg: plan.tolerance_deg,
        sigmas: logic::SIGMAS,
        min_confidence: logic::MIN_CONFIDENCE,
        reference_samples: cli.reference_samples.max(1),
        reference_spread_mm: cli.reference_spread_mm,
        required_nodes: required,
        frame_drop_limit: logic::FRAME_DROP_LIMIT,
        clock_skew_limit_ns: logic::CLOCK_SKEW_LIMIT_NS,
        calibration_id: context.calibration_id(),
        plan_id: context.plan_id(),
        heartbeat_deadline_ns: HEARTBEAT_DEADLINE_NS,
        allow_uncalibrated_optics: plan.allow_uncalibrated_optics,
    });
    eprintln!(
        "arbiter: plan {} (tolerance {} mm, {}°, settle {} ms), calibration {}, gaze deadline {:.2} ms",
        context.plan_id(),
        plan.tolerance_mm,
        plan.tolerance_deg,
        plan.settle_ms,
        context.calibration_id(),
        deadline_ns as f64 / 1e6
    );
    // Restarted by the launcher after a failure: what the arbiter knew died with it (a
    // latch, the operator's arming). It never resumes by itself: latched until a reset.
    let restarts = std::env::var("EYEGATE_RESTARTS")
        .ok()
        .and_then(|n| n.parse::<u32>().ok())
        .unwrap_or(0);
    if restarts > 0 {
        logic.latch_restart(restarts);
    }
    let mut auto_armed = cli.auto_arm;
    let mut epoch_by = "auto_arm".to_owned();
    if auto_armed {
        logic.arm();
        logic.set_reference(new_epoch()?, realtime_ns());
    }

    let (tx, rx) = mpsc::sync_channel::<Input>(1024);
    let names = &context.names;
    // Every input topic: decoded values in, anything else as garbage (it inhibits).
    macro_rules! feed {
        ($topic:expr, $variant:ident) => {{
            let tx = tx.clone();
            context.bus.subscribe(&$topic, move |key, m| {
                let _ = tx.try_send(
                    m.map(Input::$variant)
                        .unwrap_or_else(|e| Input::Garbage(format!("{key}: {e}"))),
                );
            })?
        }};
    }
    let _subscriptions = [
        feed!(names.gaze(), Gaze),
        feed!(names.motion(), Motion),
        feed!(names.health_all(), Health),
        feed!(names.camera_state(CameraId::Left), Camera),
        feed!(names.camera_state(CameraId::Right), Camera),
        feed!(names.command(), Command),
    ];
    let _alive = context.bus.watch_alive({
        let tx = tx.clone();
        move |node, alive| {
            // Liveliness changes are rare and must not be lost: block rather than drop.
            let _ = tx.send(Input::Alive(node, alive));
        }
    })?;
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

    while !shutdown.requested() {
        let input = match rx.recv_timeout(TICK) {
            Ok(input) => Some(input),
            Err(mpsc::RecvTimeoutError::Timeout) => None,
            Err(mpsc::RecvTimeoutError::Disconnected) => break,
        };
        let (mono, real) = (monotonic_ns(), realtime_ns());
        let decided = match input {
            Some(Input::Gaze(gaze)) => {
                health.handled(real - gaze.stamp.capture_ns);
                Some(logic.on_gaze(gaze, mono, real))
            }
            Some(Input::Motion(motion)) => logic.on_motion(motion, mono, real),
            Some(Input::Health(h)) => logic.on_health(&h, mono, real),
            Some(Input::Camera(c)) => {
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
            Some(Input::Alive(node, alive)) => {
                if !alive {
                    eprintln!("arbiter: node {node} lost");
                }
                logic.on_alive(node, alive, mono, real)
            }
            Some(Input::Command(command)) => {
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
            Some(Input::Garbage(what)) => {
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
        let state = if garbage + refused > 0 {
            HealthState::Degraded
        } else {
            HealthState::Ok
        };
        health.maybe_report(real, state, || {
            format!("{garbage} refused inputs, {refused} refused commands")
        })?;
    }
    Ok(())
}
