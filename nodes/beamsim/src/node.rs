//! The loop both beam-side processes run: `gate` in, the dead-man rule applied every
//! half-millisecond, each switch published on `events`.

use std::sync::mpsc;
use std::time::Duration;

use messages::{Event, EventKind, Gate, HealthState};
use nodekit::{HealthReporter, NodeContext, Shutdown, monotonic_ns, realtime_ns};

use crate::dead_man::{DeadMan, Now};

/// An ENABLE is held no longer than this after its arrival, on our own clock (the arbiter
/// sends one at least every 5 ms and makes each valid for 8 ms).
pub const MAX_HOLD_NS: i64 = 10_000_000;

// Inputs move by value through a bounded channel: a few hundred bytes copied beat an
// allocation per sample.
#[allow(clippy::large_enum_variant)]
enum Input {
    Gate(Gate),
    Garbage(String),
}

const TICK: Duration = Duration::from_micros(250);

/// Runs until shutdown; `each_tick(beam_on, mono_ns)` is called every tick (the interlock
/// toggles its line there) and its error ends the loop.
pub fn serve(
    context: &NodeContext,
    shutdown: &Shutdown,
    mut each_tick: impl FnMut(bool, i64) -> anyhow::Result<()>,
    detail: impl Fn() -> String,
) -> anyhow::Result<()> {
    let key = context.key("gate")?;
    let mut dead_man = DeadMan::new(key, context.names.room().clone(), MAX_HOLD_NS);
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
    let name = context.name.as_str();

    while !shutdown.requested() {
        let input = match rx.recv_timeout(TICK) {
            Ok(input) => Some(input),
            Err(mpsc::RecvTimeoutError::Timeout) => None,
            Err(mpsc::RecvTimeoutError::Disconnected) => break,
        };
        let now = Now {
            real_ns: realtime_ns(),
            mono_ns: monotonic_ns(),
        };
        let change = match input {
            Some(Input::Gate(gate)) => {
                let forged = dead_man.forged;
                let change = dead_man.on_gate(gate, now);
                if dead_man.forged > forged {
                    eprintln!("{name}: refused a gate message that is not the arbiter's");
                }
                change
            }
            Some(Input::Garbage(what)) => {
                eprintln!("{name}: refused an undecodable gate message {what}");
                dead_man.on_garbage(&what, now)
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
            eprintln!("{name}: {text}");
            events.put(&Event {
                node: context.name.to_string(),
                produced_ns: now.real_ns,
                kind: EventKind::BeamTransition {
                    beam_on: change.beam_on,
                    latency_from_capture_ns: change.latency_from_capture_ns,
                },
                text,
            })?;
        }
        each_tick(dead_man.beam_on(), now.mono_ns)?;
        let on = dead_man.on_fraction(now);
        let beam = if dead_man.beam_on() { "on" } else { "off" };
        let (received, forged, garbage) =
            (dead_man.gates_received, dead_man.forged, dead_man.garbage);
        let state = if forged + garbage > 0 {
            HealthState::Degraded
        } else {
            HealthState::Ok
        };
        health.maybe_report(now.real_ns, state, || {
            format!(
                "beam {beam}, on {:.1}% of the time, {received} gates, {forged} forged, {garbage} undecodable{}",
                on * 100.0,
                detail()
            )
        })?;
    }
    Ok(())
}
