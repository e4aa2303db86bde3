//! The treatment watched: the arbiter's verdicts as they come, with a progress line, the
//! share of ENABLE and the inhibits by reason.

use std::collections::BTreeMap;
use std::sync::mpsc;
use std::time::{Duration, Instant};

use messages::{Gate, GateState};

use super::{Failure, Session};

/// The arbiter silent this long stops the treatment (the beam is off meanwhile: the beam
/// interface's ENABLE expires on its own).
const SILENCE: Duration = Duration::from_secs(2);

/// What the treatment's verdicts came to.
#[derive(Debug, Default)]
pub struct Watched {
    pub seconds: f64,
    pub verdicts: u64,
    pub enabled: u64,
    /// Changes from ENABLE to INHIBIT.
    pub beam_offs: u64,
    /// Inhibiting verdicts that named each reason.
    pub reasons: BTreeMap<String, u64>,
}

impl Watched {
    pub fn enabled_share(&self) -> f64 {
        self.enabled as f64 / self.verdicts.max(1) as f64
    }

    pub fn summary(&self) -> String {
        let reasons: Vec<String> = self
            .reasons
            .iter()
            .map(|(r, n)| format!("{r} {n}"))
            .collect();
        format!(
            "{:.1} s gated: {} verdicts, ENABLE in {:.1} %, {} changes to INHIBIT; inhibiting verdicts by reason: {}",
            self.seconds,
            self.verdicts,
            100.0 * self.enabled_share(),
            self.beam_offs,
            if reasons.is_empty() {
                "none".to_owned()
            } else {
                reasons.join(", ")
            }
        )
    }

    fn add(&mut self, gate: &Gate, last: &mut Option<GateState>) {
        self.verdicts += 1;
        match gate.state {
            GateState::Enable => self.enabled += 1,
            GateState::Inhibit => {
                if *last == Some(GateState::Enable) {
                    self.beam_offs += 1;
                }
                for reason in gate.reasons.iter() {
                    *self.reasons.entry(reason.to_string()).or_default() += 1;
                }
            }
        }
        *last = Some(gate.state);
    }
}

/// The gate for `span`, a progress line every two seconds on stderr.
pub fn gate(s: &Session, span: Duration) -> Result<Watched, Failure> {
    let (_subscription, rx) = s.listen(&s.console.bus.names().gate())?;
    let started = Instant::now();
    let mut watched = Watched::default();
    let mut last = None;
    let mut shown = started;
    while let Some(left) = span.checked_sub(started.elapsed()) {
        match rx.recv_timeout(left.min(SILENCE)) {
            Ok(gate) => watched.add(&gate, &mut last),
            Err(mpsc::RecvTimeoutError::Timeout) if left > SILENCE => {
                return Err(Failure::new(
                    format!(
                        "no verdict from the arbiter for {} s at {:.1} s into the treatment (the beam is off)",
                        SILENCE.as_secs(),
                        started.elapsed().as_secs_f64()
                    ),
                    "the arbiter or its link failed: see its log; treat again once the room is whole",
                ));
            }
            Err(_) => {}
        }
        if shown.elapsed() >= Duration::from_secs(2) {
            shown = Instant::now();
            eprintln!(
                "treatment {:.0}/{:.0} s: ENABLE in {:.1} % of {} verdicts",
                started.elapsed().as_secs_f64(),
                span.as_secs_f64(),
                100.0 * watched.enabled_share(),
                watched.verdicts
            );
        }
    }
    watched.seconds = started.elapsed().as_secs_f64();
    if watched.verdicts == 0 {
        return Err(Failure::new(
            "no verdict from the arbiter during the treatment",
            "the arbiter or its link failed: see its log",
        ));
    }
    Ok(watched)
}

#[cfg(test)]
mod tests {
    use super::*;
    use messages::{ArbiterMode, CalibrationId, PlanId, Reason, ReasonSet};

    fn gate(state: GateState, reasons: &[Reason]) -> Gate {
        Gate {
            seq: 1,
            state,
            mode: ArbiterMode::Enabled,
            reasons: reasons.iter().copied().collect::<ReasonSet>(),
            produced_ns: 0,
            valid_until_ns: 0,
            stamp: None,
            calibration_id: CalibrationId(1),
            plan_id: PlanId(2),
            motion: [None, None],
        }
    }

    #[test]
    fn the_treatments_share_of_enable_and_its_inhibits_by_reason() {
        use GateState::{Enable, Inhibit};
        let mut watched = Watched::default();
        let mut last = None;
        for g in [
            gate(Inhibit, &[Reason::Settling]),
            gate(Enable, &[]),
            gate(Enable, &[]),
            gate(Inhibit, &[Reason::Blink, Reason::Settling]),
            gate(Enable, &[]),
        ] {
            watched.add(&g, &mut last);
        }
        watched.seconds = 1.0;
        assert_eq!(
            (watched.verdicts, watched.enabled, watched.beam_offs),
            (5, 3, 1)
        );
        assert_eq!(watched.reasons["settling"], 2);
        assert_eq!(watched.reasons["blink"], 1);
        let summary = watched.summary();
        assert!(summary.contains("ENABLE in 60.0 %"), "{summary}");
        assert!(summary.contains("blink 1, settling 2"), "{summary}");
    }
}
