//! Log lines of a kind that a participant on the bus can make as often as it likes (a
//! refused input): the first, then one in [`EVERY`]. A node's stderr is a pipe, and a pipe
//! its reader has fallen behind on blocks the writer: on the gating path that would be a
//! stall.

/// After the first line, one line in this many.
pub const EVERY: u64 = 1000;

#[derive(Debug, Default)]
pub struct Throttle {
    seen: u64,
}

impl Throttle {
    pub fn new() -> Throttle {
        Throttle::default()
    }

    /// Counts one occurrence; `Some(count so far)` when it is to be logged.
    pub fn occurred(&mut self) -> Option<u64> {
        self.seen += 1;
        (self.seen == 1 || self.seen.is_multiple_of(EVERY)).then_some(self.seen)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_first_and_then_one_in_every_thousand() {
        let mut t = Throttle::new();
        let logged: Vec<u64> = (0..2500).filter_map(|_| t.occurred()).collect();
        assert_eq!(logged, [1, 1000, 2000]);
    }
}
