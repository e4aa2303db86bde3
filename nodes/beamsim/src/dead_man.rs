//! The dead-man rule: the beam is on only while an unexpired ENABLE is held. Silence,
//! an expired message or an INHIBIT all mean off.

use messages::Gate;

#[derive(Debug, PartialEq)]
pub struct BeamChange {
    pub beam_on: bool,
    /// Capture of the frame behind the deciding gate -> this switch, when known.
    pub latency_from_capture_ns: Option<i64>,
    pub why: String,
}

#[derive(Default)]
pub struct DeadMan {
    latest: Option<Gate>,
    beam_on: bool,
    on_since_ns: i64,
    on_total_ns: i64,
    started_ns: Option<i64>,
    pub gates_received: u64,
}

impl DeadMan {
    pub fn beam_on(&self) -> bool {
        self.beam_on
    }

    /// Fraction of the time since the first call that the beam was on.
    pub fn on_fraction(&self, now_ns: i64) -> f64 {
        let Some(start) = self.started_ns else {
            return 0.0;
        };
        let total = (now_ns - start).max(1);
        let on = self.on_total_ns
            + if self.beam_on {
                now_ns - self.on_since_ns
            } else {
                0
            };
        on as f64 / total as f64
    }

    pub fn on_gate(&mut self, gate: Gate, now_ns: i64) -> Option<BeamChange> {
        self.gates_received += 1;
        // An older message arriving late never overrides a newer verdict.
        if self
            .latest
            .as_ref()
            .is_some_and(|l| gate.seq <= l.seq && gate.produced_ns <= l.produced_ns)
        {
            return self.check(now_ns);
        }
        self.latest = Some(gate);
        self.check(now_ns)
    }

    /// Re-evaluates at `now_ns`; call at least every millisecond.
    pub fn check(&mut self, now_ns: i64) -> Option<BeamChange> {
        self.started_ns.get_or_insert(now_ns);
        let should = self.latest.as_ref().is_some_and(|g| g.enables_at(now_ns));
        if should == self.beam_on {
            return None;
        }
        self.beam_on = should;
        if should {
            self.on_since_ns = now_ns;
        } else {
            self.on_total_ns += now_ns - self.on_since_ns;
        }
        let latest = self.latest.as_ref();
        let why = match latest {
            None => "no gate message yet".to_owned(),
            Some(g) if should => format!("ENABLE seq {}", g.seq),
            Some(g) if g.enables_at(g.produced_ns) => {
                format!("ENABLE seq {} expired: no fresh gate message", g.seq)
            }
            Some(g) => format!("INHIBIT seq {} ({})", g.seq, g.reasons),
        };
        let latency = latest
            .and_then(|g| g.stamp)
            .filter(|_| latest.is_some_and(|g| g.enables_at(g.produced_ns) == should))
            .map(|s| now_ns - s.capture_ns);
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
        }
    }

    #[test]
    fn off_until_an_enable_and_off_again_when_it_expires() {
        let mut d = DeadMan::default();
        assert_eq!(d.check(0), None);
        assert!(!d.beam_on());
        assert!(
            d.on_gate(gate(1, GateState::Enable, MS), MS)
                .unwrap()
                .beam_on
        );
        assert_eq!(d.check(8 * MS), None);
        let off = d.check(9 * MS).unwrap();
        assert!(!off.beam_on);
        assert!(off.why.contains("expired"), "{}", off.why);
    }

    #[test]
    fn an_inhibit_switches_off_at_once() {
        let mut d = DeadMan::default();
        d.on_gate(gate(1, GateState::Enable, 0), 0);
        let off = d.on_gate(gate(2, GateState::Inhibit, MS), MS).unwrap();
        assert!(!off.beam_on);
        assert!(off.why.contains("blink"));
    }

    #[test]
    fn a_stale_enable_arriving_late_does_not_switch_on() {
        let mut d = DeadMan::default();
        d.on_gate(gate(5, GateState::Inhibit, 10 * MS), 10 * MS);
        assert_eq!(d.on_gate(gate(4, GateState::Enable, 9 * MS), 10 * MS), None);
        assert!(!d.beam_on());
    }

    #[test]
    fn on_fraction_counts_time_on() {
        let mut d = DeadMan::default();
        d.check(0);
        d.on_gate(gate(1, GateState::Enable, 0), 0);
        d.on_gate(gate(2, GateState::Inhibit, 5 * MS), 5 * MS);
        assert!((d.on_fraction(10 * MS) - 0.5).abs() < 1e-9);
    }
}
