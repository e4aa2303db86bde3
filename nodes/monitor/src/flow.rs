//! How far behind the feed a page is: the page acknowledges what it has handled, and the
//! monitor holds back live updates while the page is behind. Without it, a page
//! slower than the feed (a loaded browser) fell seconds behind with the backlog in the
//! sockets' buffers, where nothing can skip it, and showed a verdict 10 s old as the live
//! one.

use std::collections::VecDeque;
use std::time::{Duration, Instant};

use crate::feed::{Class, Made};

/// Bytes sent and not yet acknowledged above which previews are held back.
pub const BULK_IN_FLIGHT: usize = 64 * 1024;
/// How long the oldest message may wait for the page's acknowledgement (which comes every
/// 50 ms) before previews are held back.
pub const BULK_LAG: Duration = Duration::from_millis(150);
/// ... before every live update is (gate, gaze, motion): the page then turns to NO DATA,
/// which is what it truly has.
pub const LIVE_LAG: Duration = Duration::from_millis(300);

#[derive(Default)]
pub struct InFlight {
    sent: u64,
    acked: u64,
    /// (number, bytes, when) of each message sent and not yet acknowledged.
    unacked: VecDeque<(u64, usize, Instant)>,
    bytes: usize,
}

impl InFlight {
    /// Whether `update` may go at `now`.
    pub fn admits(&self, update: &Made, now: Instant) -> bool {
        let lag = self.unacked.front().map_or(Duration::ZERO, |&(_, _, at)| {
            now.saturating_duration_since(at)
        });
        match update.class {
            Class::State => true,
            Class::Live => lag < LIVE_LAG,
            Class::Bulk => lag < BULK_LAG && self.bytes < BULK_IN_FLIGHT,
        }
    }

    pub fn sent(&mut self, bytes: usize, now: Instant) {
        self.sent += 1;
        self.unacked.push_back((self.sent, bytes, now));
        self.bytes += bytes;
    }

    /// The page has handled the first `n` messages (the hello is the first).
    pub fn acked(&mut self, n: u64) {
        let n = n.min(self.sent);
        if n <= self.acked {
            return;
        }
        self.acked = n;
        while let Some(&(number, bytes, _)) = self.unacked.front() {
            if number > n {
                break;
            }
            self.bytes -= bytes;
            self.unacked.pop_front();
        }
    }

    #[cfg(test)]
    fn bytes(&self) -> usize {
        self.bytes
    }
}

/// The page's acknowledgement, `{"t":"ack","n":N}`; anything else is not one.
pub fn ack_of(text: &str) -> Option<u64> {
    let value: serde_json::Value = serde_json::from_str(text).ok()?;
    (value["t"] == "ack").then(|| value["n"].as_u64())?
}

#[cfg(test)]
mod tests {
    use super::*;

    fn made(class: Class) -> Made {
        Made {
            text: String::new(),
            at: std::time::Instant::now(),
            class,
            produced_ns: None,
        }
    }

    #[test]
    fn previews_wait_first_then_live_updates_and_state_never() {
        let t0 = Instant::now();
        let at = |ms| t0 + Duration::from_millis(ms);
        let mut flight = InFlight::default();
        flight.sent(100, t0); // the hello
        assert!(flight.admits(&made(Class::Bulk), at(10)));
        flight.sent(BULK_IN_FLIGHT, at(10));
        assert!(
            !flight.admits(&made(Class::Bulk), at(20)),
            "too many bytes on the way"
        );
        flight.acked(2);
        assert!(flight.admits(&made(Class::Bulk), at(20)));
        flight.sent(1000, at(20));
        assert!(
            !flight.admits(&made(Class::Bulk), at(20) + BULK_LAG),
            "the page is behind"
        );
        assert!(
            flight.admits(&made(Class::Live), at(20) + BULK_LAG),
            "the gate still goes"
        );
        assert!(
            !flight.admits(&made(Class::Live), at(20) + LIVE_LAG),
            "so far behind: no gate"
        );
        assert!(
            flight.admits(&made(Class::State), at(20) + LIVE_LAG * 10),
            "state always goes"
        );
        flight.acked(3);
        assert_eq!(flight.bytes(), 0);
        assert!(flight.admits(&made(Class::Bulk), at(20) + LIVE_LAG * 10));
    }

    #[test]
    fn an_acknowledgement_past_what_was_sent_or_going_back_changes_nothing() {
        let now = Instant::now();
        let mut flight = InFlight::default();
        flight.sent(10, now);
        flight.sent(20, now);
        flight.acked(99);
        assert_eq!(flight.bytes(), 0);
        flight.sent(30, now);
        flight.acked(1);
        assert_eq!(
            flight.bytes(),
            30,
            "an old acknowledgement does not release the new"
        );
    }

    #[test]
    fn only_an_ack_is_an_ack() {
        assert_eq!(ack_of(r#"{"t":"ack","n":12}"#), Some(12));
        assert_eq!(ack_of(r#"{"t":"ack","n":-1}"#), None);
        assert_eq!(ack_of(r#"{"t":"command"}"#), None);
        assert_eq!(ack_of("garbage"), None);
    }
}
