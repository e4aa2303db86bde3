//! Keeping up with the camera. When frames come faster than the detector can process them,
//! both cameras' detectors must still process the *same* frames, or the solver (which pairs
//! by `frame_id`) gets no stereo pairs. So instead of each skipping to whatever frame is
//! newest, a detector that falls behind processes only frames whose `frame_id` is a
//! multiple of a power of two chosen from its own processing time: the frames of a coarser
//! choice are a subset of a finer one's, so the two detectors' frames still coincide.

/// Headroom: the processing time may use this fraction of the processed frames' period.
const LOAD: f64 = 0.8;
const MAX_SHIFT: u32 = 6;
/// Processing times the median is taken over: one slow frame (a cold start, a page fault)
/// must not halve the rate.
const RECENT: usize = 16;

pub struct Pace {
    /// The last processing times, ns (a ring).
    recent: Vec<i64>,
    next: usize,
    /// Frame period seen from the capture times, ns.
    period_ns: f64,
    last: Option<(u64, i64)>,
    /// Process frames with frame_id divisible by 2^shift.
    shift: u32,
}

impl Default for Pace {
    fn default() -> Self {
        Self::new()
    }
}

impl Pace {
    pub fn new() -> Pace {
        Pace {
            recent: Vec::with_capacity(RECENT),
            next: 0,
            period_ns: 0.0,
            last: None,
            shift: 0,
        }
    }

    /// Whether to process the frame `frame_id` captured at `capture_ns`.
    pub fn wants(&mut self, frame_id: u64, capture_ns: i64) -> bool {
        if let Some((id, t)) = self.last
            && frame_id > id
        {
            let period = (capture_ns - t) as f64 / (frame_id - id) as f64;
            if period > 0.0 {
                self.period_ns = if self.period_ns == 0.0 {
                    period
                } else {
                    0.9 * self.period_ns + 0.1 * period
                };
            }
        }
        self.last = Some((frame_id, capture_ns));
        frame_id.is_multiple_of(1 << self.shift)
    }

    /// Records the time one processed frame took and adapts the stride.
    pub fn processed(&mut self, processing_ns: i64) {
        if self.recent.len() < RECENT {
            self.recent.push(processing_ns);
        } else {
            self.recent[self.next] = processing_ns;
        }
        self.next = (self.next + 1) % RECENT;
        // Too few times for a median that one slow frame cannot move.
        if self.period_ns <= 0.0 || self.recent.len() < RECENT / 2 {
            return;
        }
        let mut sorted = self.recent.clone();
        sorted.sort_unstable();
        let typical = sorted[sorted.len() / 2] as f64;
        let budget = |shift: u32| LOAD * self.period_ns * f64::from(1u32 << shift);
        // Coarser when over budget; finer only with a margin, so it does not flap.
        while self.shift < MAX_SHIFT && typical > budget(self.shift) {
            self.shift += 1;
        }
        while self.shift > 0 && typical < 0.7 * budget(self.shift - 1) {
            self.shift -= 1;
        }
    }

    /// Every how many frames one is processed.
    pub fn stride(&self) -> u64 {
        1 << self.shift
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn run(pace: &mut Pace, period_ns: i64, cost_ns: i64, frames: u64) -> Vec<u64> {
        let mut taken = Vec::new();
        for id in 0..frames {
            if pace.wants(id, id as i64 * period_ns) {
                pace.processed(cost_ns);
                taken.push(id);
            }
        }
        taken
    }

    #[test]
    fn a_fast_enough_detector_takes_every_frame() {
        let mut pace = Pace::new();
        let taken = run(&mut pace, 4_464_000, 950_000, 500);
        assert_eq!(taken.len(), 500);
        assert_eq!(pace.stride(), 1);
    }

    #[test]
    fn one_slow_frame_does_not_change_the_stride() {
        let mut pace = Pace::new();
        pace.wants(0, 0);
        pace.wants(1, 4_464_000);
        pace.processed(20_000_000);
        let taken = run(&mut pace, 4_464_000, 950_000, 500);
        assert_eq!(taken.len(), 500);
        assert_eq!(pace.stride(), 1);
    }

    #[test]
    fn slow_detectors_take_the_same_frames() {
        // 1000 fps, one detector a little slower than the other.
        let (mut a, mut b) = (Pace::new(), Pace::new());
        let ta = run(&mut a, 1_000_000, 950_000, 2000);
        let tb = run(&mut b, 1_000_000, 1_700_000, 2000);
        assert_eq!((a.stride(), b.stride()), (2, 4));
        // The slower one's frames (after it settled) are all among the faster one's.
        let late: Vec<u64> = tb.iter().copied().filter(|id| *id > 100).collect();
        assert!(late.iter().all(|id| ta.contains(id)));
        assert!(late.len() > 400);
    }

    #[test]
    fn it_speeds_up_again_when_the_load_drops() {
        let mut pace = Pace::new();
        run(&mut pace, 1_000_000, 2_000_000, 500);
        assert_eq!(pace.stride(), 4);
        let mut taken = 0;
        for id in 500..3000u64 {
            if pace.wants(id, id as i64 * 1_000_000) {
                pace.processed(300_000);
                taken += 1;
            }
        }
        assert_eq!(pace.stride(), 1);
        assert!(taken > 2000);
    }
}
