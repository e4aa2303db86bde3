//! `beamsim`: stands in for the beam delivery system. It consumes `gate` and applies the
//! dead-man rule (no unexpired ENABLE = beam off), logging every switch with its latency.

mod dead_man;

use std::sync::mpsc;
use std::time::Duration;

use clap::Parser;

use messages::{Event, EventKind, Gate, HealthState};
use nodekit::{HealthReporter, NodeArgs, NodeContext, Shutdown, realtime_ns};

#[derive(Parser, Debug)]
#[command(
    version,
    about = "eyegate beam simulator: the dead-man consumer of the gate"
)]
struct Cli {
    #[command(flatten)]
    node: NodeArgs,
}

// Inputs move by value through a bounded channel: a few hundred bytes copied beat an
// allocation per sample.
#[allow(clippy::large_enum_variant)]
enum Input {
    Gate(Gate),
    Garbage(String),
}

const TICK: Duration = Duration::from_micros(500);

fn main() -> anyhow::Result<()> {
    let cli = Cli::parse();
    if cli.node.check_args {
        return Ok(());
    }
    let shutdown = Shutdown::install();
    let context = NodeContext::open(&cli.node, "beamsim")?;
    let (tx, rx) = mpsc::sync_channel::<Input>(1024);
    let _gate = context
        .bus
        .subscribe(&context.names.gate(), move |key, m| {
            let input = m
                .map(Input::Gate)
                .unwrap_or_else(|e| Input::Garbage(format!("{key}: {e}")));
            let _ = tx.try_send(input);
        })?;
    let events = context.bus.publisher(&context.names.events())?;
    let mut health = HealthReporter::new(&context.bus, &context.name)?;
    let mut dead_man = dead_man::DeadMan::default();
    let mut garbage = 0u64;

    while !shutdown.requested() {
        let input = match rx.recv_timeout(TICK) {
            Ok(input) => Some(input),
            Err(mpsc::RecvTimeoutError::Timeout) => None,
            Err(mpsc::RecvTimeoutError::Disconnected) => break,
        };
        let now = realtime_ns();
        let change = match input {
            Some(Input::Gate(gate)) => dead_man.on_gate(gate, now),
            Some(Input::Garbage(what)) => {
                garbage += 1;
                eprintln!("beamsim: refused an undecodable gate message {what}");
                dead_man.check(now)
            }
            None => dead_man.check(now),
        };
        if let Some(change) = change {
            let latency = change
                .latency_from_capture_ns
                .map(|ns| format!(", {:.2} ms after capture", ns as f64 / 1e6))
                .unwrap_or_default();
            let text = format!(
                "BEAM {} ({}{latency})",
                if change.beam_on { "ON" } else { "OFF" },
                change.why
            );
            eprintln!("beamsim: {text}");
            events.put(&Event {
                node: context.name.to_string(),
                produced_ns: now,
                kind: EventKind::BeamTransition {
                    beam_on: change.beam_on,
                    latency_from_capture_ns: change.latency_from_capture_ns,
                },
                text,
            })?;
        }
        let on = dead_man.on_fraction(now);
        let beam = if dead_man.beam_on() { "on" } else { "off" };
        let received = dead_man.gates_received;
        health.maybe_report(now, HealthState::Ok, || {
            format!(
                "beam {beam}, on {:.1}% of the time, {received} gates, {garbage} refused",
                on * 100.0
            )
        })?;
    }
    Ok(())
}
