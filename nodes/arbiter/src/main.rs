//! `arbiter`: decides, sample by sample, whether the beam may be on (DESIGN §6).

mod logic;

use std::sync::mpsc;
use std::time::Duration;

use anyhow::Context;
use clap::Parser;

use messages::{
    Event, EventKind, GateState, Gaze, HealthState, Motion, NodeName, PlanId, ReasonSet,
};
use nodekit::{HealthReporter, NodeArgs, NodeContext, Shutdown, monotonic_ns, realtime_ns};

#[derive(Parser, Debug)]
#[command(version, about = "eyegate gate arbiter: the fail-safe beam gate")]
struct Cli {
    #[command(flatten)]
    node: NodeArgs,
    /// Camera frame period in ms; the gaze deadline defaults to two of them.
    #[arg(long, default_value_t = 1000.0 / 224.0)]
    frame_period_ms: f64,
    /// Gaze older than this inhibits (default two frame periods; at most 15 ms).
    #[arg(long, value_parser = parse_deadline)]
    deadline_ms: Option<f64>,
    /// Allowed tumour displacement from the reference, mm.
    #[arg(long, default_value_t = 1.0)]
    tolerance_mm: f64,
    /// Conditions must hold this long before the gate enables, ms.
    #[arg(long, default_value_t = 200.0)]
    settle_ms: f64,
    /// Nodes whose liveliness is required (comma-separated names).
    #[arg(
        long,
        value_delimiter = ',',
        default_value = "camera-left,camera-right,detector-left,detector-right,solver,watchdog"
    )]
    require: Vec<String>,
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
    Garbage(String),
}

/// At least one gate message every 5 ms; the tick leaves a margin for scheduling.
const HEARTBEAT_NS: i64 = 4_000_000;
const TICK: Duration = Duration::from_millis(1);

fn main() -> anyhow::Result<()> {
    let cli = Cli::parse();
    let required = cli
        .require
        .iter()
        .map(|n| NodeName::new(n).with_context(|| format!("--require {n:?}")))
        .collect::<anyhow::Result<Vec<_>>>()?;
    if cli.node.check_args {
        return Ok(());
    }
    let shutdown = Shutdown::install();
    let context = NodeContext::open(&cli.node, "arbiter")?;
    let frame_period_ns = (cli.frame_period_ms * 1e6) as i64;
    let deadline_ns = cli
        .deadline_ms
        .map(|ms| (ms * 1e6) as i64)
        .unwrap_or((2 * frame_period_ns).min(15_000_000));
    let mut logic = logic::GateLogic::new(logic::Settings {
        gaze_deadline_ns: deadline_ns,
        motion_deadline_ns: deadline_ns,
        validity_ns: 2 * HEARTBEAT_NS,
        settle_ns: (cli.settle_ms * 1e6) as i64,
        tolerance_mm: cli.tolerance_mm,
        min_confidence: 0.3,
        reference_samples: 50,
        required_nodes: required,
        frame_drop_limit: 10,
        clock_skew_limit_ns: 50_000_000,
        calibration_id: context.calibration_id(),
        plan_id: PlanId::default(),
    });
    if cli.auto_arm {
        logic.arm();
    }

    let (tx, rx) = mpsc::sync_channel::<Input>(1024);
    let names = &context.names;
    let _gaze = context.bus.subscribe(&names.gaze(), {
        let tx = tx.clone();
        move |key, m| {
            let _ = tx.try_send(
                m.map(Input::Gaze)
                    .unwrap_or_else(|e| Input::Garbage(format!("{key}: {e}"))),
            );
        }
    })?;
    let _motion = context.bus.subscribe(&names.motion(), {
        let tx = tx.clone();
        move |key, m| {
            let _ = tx.try_send(
                m.map(Input::Motion)
                    .unwrap_or_else(|e| Input::Garbage(format!("{key}: {e}"))),
            );
        }
    })?;
    let _alive = context.bus.watch_alive({
        let tx = tx.clone();
        move |node, alive| {
            // Liveliness changes are rare and must not be lost: block rather than drop.
            let _ = tx.send(Input::Alive(node, alive));
        }
    })?;
    let gate_publisher = context.bus.publisher(&names.gate())?;
    let events = context.bus.publisher(&names.events())?;
    let mut health = HealthReporter::new(&context.bus, &context.name)?;
    let mut garbage = 0u64;
    let mut last_logged = (ReasonSet::EMPTY, i64::MIN / 2);

    while !shutdown.requested() {
        let input = match rx.recv_timeout(TICK) {
            Ok(input) => Some(input),
            Err(mpsc::RecvTimeoutError::Timeout) => None,
            Err(mpsc::RecvTimeoutError::Disconnected) => break,
        };
        let (mono, real) = (monotonic_ns(), realtime_ns());
        let decided = match input {
            Some(Input::Gaze(gaze)) => {
                let latency = real - gaze.stamp.capture_ns;
                let had_reference = logic.reference_mm().is_some();
                let decided = logic.on_gaze(gaze, mono, real);
                if let (false, Some(r)) = (had_reference, logic.reference_mm()) {
                    eprintln!(
                        "arbiter: reference tumour position [{:.3}, {:.3}, {:.3}] mm",
                        r[0], r[1], r[2]
                    );
                }
                health.handled(latency);
                Some(decided)
            }
            Some(Input::Motion(motion)) => {
                logic.on_motion(motion, mono, real);
                None
            }
            Some(Input::Alive(node, alive)) => {
                if !alive {
                    eprintln!("arbiter: node {node} lost");
                }
                logic.on_alive(node, alive);
                None
            }
            Some(Input::Garbage(what)) => {
                garbage += 1;
                eprintln!("arbiter: refused an undecodable message {what}");
                None
            }
            None => None,
        };
        let decided = decided.or_else(|| logic.on_tick(mono, real, HEARTBEAT_NS));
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
                let text = format!("gate {:?} -> {:?} ({})", t.from, t.to, t.reasons);
                eprintln!("arbiter: {text}");
                events.put(&Event {
                    node: context.name.to_string(),
                    produced_ns: real,
                    kind: EventKind::GateTransition {
                        from: t.from,
                        to: t.to,
                        mode: t.mode,
                        reasons: t.reasons,
                    },
                    text,
                })?;
            }
        }
        let state = if garbage > 0 {
            HealthState::Degraded
        } else {
            HealthState::Ok
        };
        health.maybe_report(real, state, || format!("{garbage} undecodable inputs"))?;
    }
    Ok(())
}
