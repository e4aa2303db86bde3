//! The dead-man rule: the beam is on only while an unexpired, authentic ENABLE is held.
//! Silence, an expired message, an INHIBIT, a forged or undecodable message all mean off.
//!
//! An ENABLE expires at its `valid_until_ns` (the arbiter's realtime clock) and, whatever
//! that says, `max_hold_ns` after it arrived (this process's monotonic clock): a jump of
//! either realtime clock cannot stretch an ENABLE.

use messages::{AuthKey, Gate, Room};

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

pub struct DeadMan {
    key: AuthKey,
    room: Room,
    max_hold_ns: i64,
    /// The newest authentic gate and its arrival (monotonic).
    latest: Option<(Gate, i64)>,
    /// Why the last held gate was dropped, when it was.
    dropped: Option<String>,
    beam_on: bool,
    on_since_ns: i64,
    on_total_ns: i64,
    started_ns: Option<i64>,
    pub gates_received: u64,
    pub forged: u64,
    pub garbage: u64,
}

impl DeadMan {
    pub fn new(key: AuthKey, room: Room, max_hold_ns: i64) -> DeadMan {
        DeadMan {
            key,
            room,
            max_hold_ns,
            latest: None,
            dropped: None,
            beam_on: false,
            on_since_ns: 0,
            on_total_ns: 0,
            started_ns: None,
            gates_received: 0,
            forged: 0,
            garbage: 0,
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

    pub fn on_gate(&mut self, gate: Gate, now: Now) -> Option<BeamChange> {
        self.gates_received += 1;
        if !gate.verify(&self.key, &self.room) {
            // Someone other than the arbiter speaks on `gate`: hold nothing until the
            // arbiter's next authentic verdict.
            self.forged += 1;
            self.drop_held(format!(
                "refused a forged gate message (seq {}, {:?})",
                gate.seq, gate.state
            ));
            return self.check(now);
        }
        // An older message arriving late never overrides a newer verdict.
        if self
            .latest
            .as_ref()
            .is_some_and(|(l, _)| gate.seq <= l.seq && gate.produced_ns <= l.produced_ns)
        {
            return self.check(now);
        }
        self.latest = Some((gate, now.mono_ns));
        self.dropped = None;
        self.check(now)
    }

    /// A payload on `gate` that does not decode.
    pub fn on_garbage(&mut self, what: &str, now: Now) -> Option<BeamChange> {
        self.garbage += 1;
        self.drop_held(format!("refused an undecodable gate message ({what})"));
        self.check(now)
    }

    fn drop_held(&mut self, why: String) {
        if self.latest.take().is_some() || self.beam_on {
            self.dropped = Some(why);
        }
    }

    fn enables(&self, now: Now) -> bool {
        self.latest.as_ref().is_some_and(|(g, at)| {
            g.enables_at(now.real_ns) && now.mono_ns - at <= self.max_hold_ns
        })
    }

    /// Re-evaluates at `now`; call at least every millisecond.
    pub fn check(&mut self, now: Now) -> Option<BeamChange> {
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
        let latest = self.latest.as_ref().map(|(g, _)| g);
        let why = match (latest, &self.dropped) {
            (_, Some(dropped)) => dropped.clone(),
            (None, None) => "no gate message yet".to_owned(),
            (Some(g), None) if should => format!("ENABLE seq {}", g.seq),
            (Some(g), None) if g.state == messages::GateState::Enable => {
                format!("ENABLE seq {} expired: no fresh gate message", g.seq)
            }
            (Some(g), None) => format!("INHIBIT seq {} ({})", g.seq, g.reasons),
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

    fn key() -> AuthKey {
        AuthKey::from_bytes([5; 32])
    }

    fn room() -> Room {
        Room::new("room1").unwrap()
    }

    fn dead_man() -> DeadMan {
        DeadMan::new(key(), room(), 10 * MS)
    }

    fn at(ns: i64) -> Now {
        Now {
            real_ns: ns,
            mono_ns: ns,
        }
    }

    fn gate(seq: u64, state: GateState, at: i64) -> Gate {
        let mut g = Gate {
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
            mac: [0; 32],
        };
        g.sign(&key(), &room());
        g
    }

    #[test]
    fn off_until_an_enable_and_off_again_when_it_expires() {
        let mut d = dead_man();
        assert_eq!(d.check(at(0)), None);
        assert!(!d.beam_on());
        assert!(
            d.on_gate(gate(1, GateState::Enable, MS), at(MS))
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
        d.on_gate(gate(1, GateState::Enable, 0), at(0));
        let off = d.on_gate(gate(2, GateState::Inhibit, MS), at(MS)).unwrap();
        assert!(!off.beam_on);
        assert!(off.why.contains("blink"));
    }

    #[test]
    fn a_stale_enable_arriving_late_does_not_switch_on() {
        let mut d = dead_man();
        d.on_gate(gate(5, GateState::Inhibit, 10 * MS), at(10 * MS));
        assert_eq!(
            d.on_gate(gate(4, GateState::Enable, 9 * MS), at(10 * MS)),
            None
        );
        assert!(!d.beam_on());
    }

    #[test]
    fn a_forged_enable_never_switches_on_and_drops_the_held_one() {
        let mut d = dead_man();
        let mut forged = gate(1, GateState::Enable, 0);
        forged.mac[0] ^= 1;
        assert_eq!(d.on_gate(forged.clone(), at(0)), None);
        assert!(!d.beam_on());
        d.on_gate(gate(2, GateState::Enable, MS), at(MS));
        assert!(d.beam_on());
        // Signed with another key, a newer seq: refused, and the beam goes off.
        let mut other = gate(3, GateState::Enable, 2 * MS);
        other.sign(&AuthKey::from_bytes([6; 32]), &room());
        let off = d.on_gate(other, at(2 * MS)).unwrap();
        assert!(!off.beam_on);
        assert!(off.why.contains("forged"), "{}", off.why);
        assert_eq!(d.forged, 2);
        // The arbiter's next verdict is honoured again.
        assert!(
            d.on_gate(gate(4, GateState::Enable, 3 * MS), at(3 * MS))
                .unwrap()
                .beam_on
        );
    }

    #[test]
    fn garbage_on_the_gate_topic_switches_off() {
        let mut d = dead_man();
        d.on_gate(gate(1, GateState::Enable, 0), at(0));
        let off = d.on_garbage("3 bytes", at(MS)).unwrap();
        assert!(!off.beam_on);
        assert!(off.why.contains("undecodable"));
    }

    #[test]
    fn a_realtime_jump_cannot_stretch_an_enable() {
        let mut d = dead_man();
        // The arbiter's clock ran 1 s ahead: its validity reaches far into our future.
        let mut g = gate(1, GateState::Enable, 0);
        g.valid_until_ns = 1_000 * MS;
        g.sign(&key(), &room());
        assert!(d.on_gate(g, at(0)).unwrap().beam_on);
        assert_eq!(d.check(at(10 * MS)), None);
        let off = d.check(at(11 * MS)).unwrap();
        assert!(!off.beam_on, "held no longer than 10 ms on our own clock");
    }

    #[test]
    fn on_fraction_counts_time_on() {
        let mut d = dead_man();
        d.check(at(0));
        d.on_gate(gate(1, GateState::Enable, 0), at(0));
        d.on_gate(gate(2, GateState::Inhibit, 5 * MS), at(5 * MS));
        assert!((d.on_fraction(at(10 * MS)) - 0.5).abs() < 1e-9);
    }
}
