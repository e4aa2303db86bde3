//! The dead-man rule: the beam is on only while an unexpired, authentic ENABLE is held.
//! Silence, an expired message, an INHIBIT, a forged or undecodable message all mean off.
//!
//! An ENABLE expires at its `valid_until_ns` (the arbiter's realtime clock) and, whatever
//! that says, `max_hold_ns` after it arrived (this process's monotonic clock): a jump of
//! either realtime clock cannot stretch an ENABLE.

use messages::Gate;

/// An ENABLE produced further ahead of our clock than this is refused.
pub const MAX_AHEAD_NS: i64 = 2_000_000;
/// A step of our realtime clock against our monotonic one beyond this is a clock jump.
pub const MAX_CLOCK_STEP_NS: i64 = 2_000_000;

#[derive(Debug, PartialEq)]
pub struct BeamChange {
    pub beam_on: bool,
    /// Capture of the frame behind the deciding gate -> this switch, when known.
    pub latency_from_capture_ns: Option<i64>,
    pub why: String,
}

/// The clocks of one instant: realtime (the arbiter's validity) and monotonic (ours).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Now {
    pub real_ns: i64,
    pub mono_ns: i64,
}

/// The beam side's rule. Its inputs were verified by the bus (signed by the arbiter, in
/// order); it checks again what it can on its own clock, and nothing it refuses changes
/// what it holds: an ordering mark is never lowered.
pub struct DeadMan {
    max_hold_ns: i64,
    /// The newest accepted gate, its arbiter run and arrival (monotonic).
    latest: Option<(Gate, u64, i64)>,
    /// The highest (arbiter run, seq) accepted: never lowered by anything refused.
    mark: Option<(u64, u64)>,
    /// Our realtime - monotonic offset, to see our own clock jump.
    clock_offset_ns: Option<i64>,
    /// After a jump: the arbiter run that was current; nothing is accepted until another.
    jumped_in_run: Option<u64>,
    /// Why the beam must stay off, when a refusal or jump says so.
    refusing: Option<String>,
    beam_on: bool,
    on_since_ns: i64,
    on_total_ns: i64,
    started_ns: Option<i64>,
    pub gates_received: u64,
    pub refused: u64,
    pub garbage: u64,
    pub clock_jumps: u64,
}

impl DeadMan {
    pub fn new(max_hold_ns: i64) -> DeadMan {
        DeadMan {
            max_hold_ns,
            latest: None,
            mark: None,
            clock_offset_ns: None,
            jumped_in_run: None,
            refusing: None,
            beam_on: false,
            on_since_ns: 0,
            on_total_ns: 0,
            started_ns: None,
            gates_received: 0,
            refused: 0,
            garbage: 0,
            clock_jumps: 0,
        }
    }

    pub fn beam_on(&self) -> bool {
        self.beam_on
    }

    /// Fraction of the time since the first call that the beam was on.
    pub fn on_fraction(&self, now: Now) -> f64 {
        let Some(start) = self.started_ns else {
            return 0.0;
        };
        let total = (now.mono_ns - start).max(1);
        let on = self.on_total_ns
            + if self.beam_on {
                now.mono_ns - self.on_since_ns
            } else {
                0
            };
        on as f64 / total as f64
    }

    /// A gate the bus accepted from the arbiter's run `run_id`.
    pub fn on_gate(&mut self, gate: Gate, run_id: u64, now: Now) -> Option<BeamChange> {
        self.gates_received += 1;
        self.watch_clock(now);
        if let Some(run) = self.jumped_in_run {
            if run == run_id {
                self.refused += 1;
                return self.check(now);
            }
            // A new arbiter run after our clock jumped: its verdicts stand again.
            self.jumped_in_run = None;
            self.mark = None;
        }
        // Never older than what we hold, whatever arrives late (or again).
        if let Some((run, seq)) = self.mark
            && run == run_id
            && gate.seq <= seq
        {
            self.refused += 1;
            return self.check(now);
        }
        if gate.produced_ns > now.real_ns + MAX_AHEAD_NS {
            self.refused += 1;
            self.refusing = Some(format!(
                "refused gate seq {} produced {:.1} ms ahead of this clock",
                gate.seq,
                (gate.produced_ns - now.real_ns) as f64 / 1e6
            ));
            return self.check(now);
        }
        self.mark = Some((run_id, gate.seq));
        self.latest = Some((gate, run_id, now.mono_ns));
        self.refusing = None;
        self.check(now)
    }

    /// A payload on `gate` the bus refused (forged, replayed, undecodable): counted; what
    /// we hold stands (its expiry still switches the beam off).
    pub fn on_refused(&mut self, what: &str, now: Now) -> Option<BeamChange> {
        self.garbage += 1;
        let _ = what;
        self.check(now)
    }

    /// Our realtime clock against our monotonic one: a step means every validity we hold
    /// is measured on a clock we cannot trust. Off, until a new arbiter run.
    fn watch_clock(&mut self, now: Now) {
        let offset = now.real_ns - now.mono_ns;
        if let Some(previous) = self.clock_offset_ns
            && (offset - previous).abs() > MAX_CLOCK_STEP_NS
        {
            self.clock_jumps += 1;
            // The run we last accepted: kept across jumps (the mark is never lowered).
            let run = self.mark.map_or(0, |(run, _)| run);
            self.jumped_in_run = Some(run);
            self.latest = None;
            self.refusing = Some(format!(
                "this host's realtime clock jumped by {:.1} ms: refusing the arbiter's run until it restarts",
                (offset - previous) as f64 / 1e6
            ));
        }
        self.clock_offset_ns = Some(offset);
    }

    fn enables(&self, now: Now) -> bool {
        self.jumped_in_run.is_none()
            && self.latest.as_ref().is_some_and(|(g, _, at)| {
                g.enables_at(now.real_ns) && now.mono_ns - at <= self.max_hold_ns
            })
    }

    /// When (our monotonic clock) the ENABLE held now expires, if one does: its validity on
    /// the arbiter's clock or our hold limit, whichever comes first.
    pub fn expires_at_mono_ns(&self, now: Now) -> Option<i64> {
        if !self.enables(now) {
            return None;
        }
        let (gate, _, at) = self.latest.as_ref()?;
        let by_validity = now.mono_ns + (gate.valid_until_ns - now.real_ns);
        Some(by_validity.min(at + self.max_hold_ns))
    }

    /// Re-evaluates at `now`; call at every expiry ([`DeadMan::expires_at_mono_ns`]) and, while
    /// the beam is on, at least every millisecond (a step of our clock is seen then).
    pub fn check(&mut self, now: Now) -> Option<BeamChange> {
        self.watch_clock(now);
        self.started_ns.get_or_insert(now.mono_ns);
        let should = self.enables(now);
        if should == self.beam_on {
            return None;
        }
        self.beam_on = should;
        if should {
            self.on_since_ns = now.mono_ns;
        } else {
            self.on_total_ns += now.mono_ns - self.on_since_ns;
        }
        let latest = self.latest.as_ref().map(|(g, _, _)| g);
        let why = match (latest, &self.refusing) {
            (_, Some(refusing)) if !should => refusing.clone(),
            (None, _) => "no gate message yet".to_owned(),
            (Some(g), _) if should => format!("ENABLE seq {}", g.seq),
            (Some(g), _) if g.state == messages::GateState::Enable => {
                format!("ENABLE seq {} expired: no fresh gate message", g.seq)
            }
            (Some(g), _) => format!("INHIBIT seq {} ({})", g.seq, g.reasons),
        };
        let latency = latest
            .filter(|g| (g.state == messages::GateState::Enable) == should)
            .and_then(|g| g.stamp)
            .map(|s| now.real_ns - s.capture_ns);
        Some(BeamChange {
            beam_on: should,
            latency_from_capture_ns: latency,
            why,
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use messages::{ArbiterMode, GateState, Reason, ReasonSet};

    const MS: i64 = 1_000_000;
    const RUN: u64 = 42;

    fn dead_man() -> DeadMan {
        DeadMan::new(10 * MS)
    }

    fn at(ns: i64) -> Now {
        Now {
            real_ns: ns,
            mono_ns: ns,
        }
    }

    fn gate(seq: u64, state: GateState, at: i64) -> Gate {
        Gate {
            seq,
            state,
            mode: ArbiterMode::Enabled,
            reasons: if state == GateState::Enable {
                ReasonSet::EMPTY
            } else {
                [Reason::Blink].into_iter().collect()
            },
            produced_ns: at,
            valid_until_ns: at + 8 * MS,
            stamp: None,
            calibration_id: Default::default(),
            plan_id: Default::default(),
            motion: [None, None],
        }
    }

    #[test]
    fn an_enable_expires_at_its_validity_or_our_hold_whichever_is_first() {
        let mut d = dead_man();
        assert_eq!(d.expires_at_mono_ns(at(0)), None, "nothing held");
        d.on_gate(gate(1, GateState::Enable, MS), RUN, at(MS));
        assert_eq!(
            d.expires_at_mono_ns(at(2 * MS)),
            Some(9 * MS),
            "its validity"
        );
        // Our monotonic clock 5 ms ahead of our realtime one: the same validity is later
        // on it, and the hold (10 ms after arrival) comes first.
        let mut d = dead_man();
        let skewed = |ns: i64| Now {
            real_ns: ns,
            mono_ns: ns + 5 * MS,
        };
        let mut long = gate(1, GateState::Enable, MS);
        long.valid_until_ns = 100 * MS;
        d.on_gate(long, RUN, skewed(MS));
        assert_eq!(
            d.expires_at_mono_ns(skewed(2 * MS)),
            Some(16 * MS),
            "our hold"
        );
        d.on_gate(gate(2, GateState::Inhibit, 3 * MS), RUN, skewed(3 * MS));
        assert_eq!(
            d.expires_at_mono_ns(skewed(3 * MS)),
            None,
            "an INHIBIT holds nothing"
        );
    }

    #[test]
    fn off_until_an_enable_and_off_again_when_it_expires() {
        let mut d = dead_man();
        assert_eq!(d.check(at(0)), None);
        assert!(!d.beam_on());
        assert!(
            d.on_gate(gate(1, GateState::Enable, MS), RUN, at(MS))
                .unwrap()
                .beam_on
        );
        assert_eq!(d.check(at(8 * MS)), None);
        let off = d.check(at(9 * MS)).unwrap();
        assert!(!off.beam_on);
        assert!(off.why.contains("expired"), "{}", off.why);
    }

    #[test]
    fn an_inhibit_switches_off_at_once() {
        let mut d = dead_man();
        d.on_gate(gate(1, GateState::Enable, 0), RUN, at(0));
        let off = d
            .on_gate(gate(2, GateState::Inhibit, MS), RUN, at(MS))
            .unwrap();
        assert!(!off.beam_on);
        assert!(off.why.contains("blink"));
    }

    #[test]
    fn an_older_enable_never_follows_an_inhibit_whatever_came_between() {
        let mut d = dead_man();
        d.on_gate(gate(4, GateState::Enable, 9 * MS), RUN, at(9 * MS));
        d.on_gate(gate(5, GateState::Inhibit, 10 * MS), RUN, at(10 * MS));
        // Garbage and refusals in between erase nothing.
        d.on_refused("2 bytes", at(10 * MS));
        d.on_refused("a forged signature", at(10 * MS));
        assert_eq!(
            d.on_gate(gate(4, GateState::Enable, 9 * MS), RUN, at(10 * MS)),
            None
        );
        assert!(!d.beam_on());
        assert_eq!(d.refused, 1);
        assert_eq!(d.garbage, 2);
        assert!(
            d.on_gate(gate(6, GateState::Enable, 11 * MS), RUN, at(11 * MS))
                .unwrap()
                .beam_on
        );
    }

    #[test]
    fn an_enable_from_our_future_is_refused() {
        let mut d = dead_man();
        assert_eq!(
            d.on_gate(gate(1, GateState::Enable, 3 * MS), RUN, at(0)),
            None
        );
        assert!(!d.beam_on());
        assert!(
            d.on_gate(gate(2, GateState::Enable, 2 * MS), RUN, at(0))
                .unwrap()
                .beam_on
        );
    }

    #[test]
    fn a_step_of_our_clock_refuses_everything_until_a_new_arbiter_run() {
        let mut d = dead_man();
        d.on_gate(gate(1, GateState::Enable, 0), RUN, at(0));
        assert!(d.beam_on());
        // Realtime stepped back 1 s: old ENABLEs would look valid again.
        let stepped = Now {
            real_ns: MS - 1_000 * MS,
            mono_ns: MS,
        };
        let off = d.check(stepped).unwrap();
        assert!(!off.beam_on);
        assert!(off.why.contains("jumped"), "{}", off.why);
        let later = |ms: i64| Now {
            real_ns: ms * MS - 1_000 * MS,
            mono_ns: ms * MS,
        };
        let g = gate(2, GateState::Enable, later(2).real_ns);
        assert_eq!(d.on_gate(g, RUN, later(2)), None, "the same run is refused");
        let g = gate(1, GateState::Enable, later(3).real_ns);
        assert!(
            d.on_gate(g, RUN + 1, later(3)).unwrap().beam_on,
            "a new run stands"
        );
        assert_eq!(d.clock_jumps, 1);
    }

    #[test]
    fn a_realtime_jump_of_the_arbiter_cannot_stretch_an_enable() {
        let mut d = dead_man();
        let mut g = gate(1, GateState::Enable, 0);
        g.valid_until_ns = 1_000 * MS;
        assert!(d.on_gate(g, RUN, at(0)).unwrap().beam_on);
        assert_eq!(d.check(at(10 * MS)), None);
        let off = d.check(at(11 * MS)).unwrap();
        assert!(!off.beam_on, "held no longer than 10 ms on our own clock");
    }

    #[test]
    fn on_fraction_counts_time_on() {
        let mut d = dead_man();
        d.check(at(0));
        d.on_gate(gate(1, GateState::Enable, 0), RUN, at(0));
        d.on_gate(gate(2, GateState::Inhibit, 5 * MS), RUN, at(5 * MS));
        assert!((d.on_fraction(at(10 * MS)) - 0.5).abs() < 1e-9);
    }
}
