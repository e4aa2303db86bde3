//! The loop both beam-side processes run: `gate` in, the dead-man rule applied at every
//! input and at the held ENABLE's expiry, each switch published on `events`.

use std::time::Duration;

use messages::{Accepted, Event, EventKind, Gate, HealthState};
use nodekit::{
    HealthReporter, Inbox, Next, NodeContext, Shutdown, Throttle, monotonic_ns, realtime_ns,
};

use gate::dead_man::{DeadMan, Now};

/// An ENABLE is held no longer than this after its arrival, on our own clock (the arbiter
/// sends one at least every 5 ms and makes each valid for 8 ms).
pub const MAX_HOLD_NS: i64 = 10_000_000;

/// A test's step of this host's realtime clock: the offset (ns) in this file, re-read
/// every millisecond (`EYEGATE_TEST_CLOCK_OFFSET_FILE`; a time namespace moves only the
/// monotonic clocks). Unset, nothing is read.
struct TestClock {
    file: Option<std::path::PathBuf>,
    offset_ns: i64,
    read_at_ns: i64,
}

impl TestClock {
    fn from_env() -> TestClock {
        TestClock {
            file: std::env::var_os("EYEGATE_TEST_CLOCK_OFFSET_FILE").map(Into::into),
            offset_ns: 0,
            read_at_ns: i64::MIN / 2,
        }
    }

    /// Both clocks read close together: a preemption between the two reads would look
    /// like a step of one against the other.
    fn now(&mut self) -> Now {
        let mut now = Now {
            real_ns: realtime_ns(),
            mono_ns: monotonic_ns(),
        };
        for _ in 0..8 {
            let before = monotonic_ns();
            let real_ns = realtime_ns();
            let mono_ns = monotonic_ns();
            now = Now { real_ns, mono_ns };
            if mono_ns - before < 50_000 {
                break;
            }
        }
        if let Some(file) = &self.file
            && now.mono_ns - self.read_at_ns > 1_000_000
        {
            self.read_at_ns = now.mono_ns;
            if let Ok(text) = std::fs::read_to_string(file) {
                self.offset_ns = text.trim().parse().unwrap_or(self.offset_ns);
            }
        }
        now.real_ns += self.offset_ns;
        now
    }
}

/// The beam side trusts the producer of `gate` alone: the arbiter.
pub fn arbiter_only(producer: &messages::Producer) -> bool {
    producer.publishes.iter().any(|k| k == "gate")
}

/// While the beam is on, the loop wakes at least this often (a step of this host's clock is
/// seen within it); each held ENABLE's expiry wakes it exactly.
const ON_WAKE: Duration = Duration::from_millis(1);
/// With the beam off there is nothing to switch off: a wake for health and shutdown.
const OFF_WAKE: Duration = Duration::from_millis(50);

/// Runs until shutdown; `each_tick(beam_on, mono_ns)` is called at every wake, at least every
/// `max_wake` (the interlock toggles its line there), and its error ends the loop.
pub fn serve(
    context: &NodeContext,
    shutdown: &Shutdown,
    max_wake: Option<Duration>,
    mut each_tick: impl FnMut(bool, i64) -> anyhow::Result<()>,
    detail: impl Fn() -> String,
) -> anyhow::Result<()> {
    let mut dead_man = DeadMan::new(MAX_HOLD_NS);
    let mut clock = TestClock::from_env();
    // Inputs move by value through the bounded inbox: a few hundred bytes copied beat an
    // allocation per sample.
    let inbox = Inbox::<Accepted<Gate>>::new(1024, OFF_WAKE, *shutdown);
    let _gate = inbox.subscribe_accepted(&context.bus, &context.names.gate(), |g| g)?;
    let events = context.bus.publisher(&context.names.events())?;
    let mut health = HealthReporter::new(&context.bus, &context.name)?;
    let name = context.name.as_str();

    let mut wake = Duration::ZERO;
    let (mut out_of_order_log, mut refused_log) = (Throttle::new(), Throttle::new());
    loop {
        let input = match inbox.next_within(wake) {
            Next::Input(gate) => Some(Ok(gate)),
            Next::Garbage(what) => Some(Err(what)),
            Next::Tick => None,
            Next::Stop => break,
        };
        let now = clock.now();
        let change = match input {
            Some(Ok(gate)) => {
                // The health's rate: the arbiter's verdicts as this end hears them.
                health.handled(now.real_ns - gate.message.produced_ns);
                let refused = dead_man.refused;
                let change = dead_man.on_gate(gate.message, gate.run_id, now);
                if dead_man.refused > refused
                    && let Some(n) = out_of_order_log.occurred()
                {
                    eprintln!(
                        "{name}: refused a gate message older than, or ahead of, what it holds ({n} so far)"
                    );
                }
                change
            }
            Some(Err(what)) => {
                if let Some(n) = refused_log.occurred() {
                    eprintln!("{name}: refused a gate message ({n} so far): {what}");
                }
                dead_man.on_refused(&what, now)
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
            events.put(&Event::new(
                context.name.as_str(),
                realtime_ns(),
                EventKind::BeamTransition {
                    beam_on: change.beam_on,
                    latency_from_capture_ns: change.latency_from_capture_ns,
                },
                text,
            ))?;
        }
        each_tick(dead_man.beam_on(), now.mono_ns)?;
        // Until the next input, the held ENABLE's expiry, or the longest wait allowed.
        let base = if dead_man.beam_on() {
            ON_WAKE
        } else {
            OFF_WAKE
        };
        let longest = max_wake.map_or(base, |w| w.min(base));
        wake = dead_man
            .expires_at_mono_ns(now)
            .map(|t| Duration::from_nanos((t - monotonic_ns()).max(0) as u64))
            .map_or(longest, |to_expiry| to_expiry.min(longest));
        let on = dead_man.on_fraction(now);
        let beam = if dead_man.beam_on() { "on" } else { "off" };
        let (received, forged, garbage) =
            (dead_man.gates_received, dead_man.refused, dead_man.garbage);
        let state = HealthState::degraded_if(forged + garbage > 0);
        health.maybe_report(now.real_ns, state, || {
            format!(
                "beam {beam}, on {:.1}% of the time, {received} gates, {forged} out of order, {garbage} refused{}",
                on * 100.0,
                detail()
            )
        })?;
    }
    Ok(())
}
