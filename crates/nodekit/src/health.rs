use messages::{Health, HealthState, NodeName};
use transport::{Bus, Publisher};

/// How often every node reports its health: the arbiter's heartbeat.
pub const HEALTH_PERIOD: std::time::Duration = std::time::Duration::from_secs(1);

const PERIOD_NS: i64 = HEALTH_PERIOD.as_nanos() as i64;

/// Stage latencies over one report period, without allocating per sample.
#[derive(Debug)]
pub struct LatencyWindow {
    samples: Vec<i64>,
}

impl LatencyWindow {
    pub fn with_capacity(capacity: usize) -> LatencyWindow {
        LatencyWindow {
            samples: Vec::with_capacity(capacity),
        }
    }

    pub fn push(&mut self, latency_ns: i64) {
        if self.samples.len() < self.samples.capacity() {
            self.samples.push(latency_ns);
        }
    }

    /// (p50, max) and clears the window.
    pub fn take(&mut self) -> (i64, i64) {
        if self.samples.is_empty() {
            return (0, 0);
        }
        let max = self.samples.iter().copied().max().unwrap_or(0);
        let mid = self.samples.len() / 2;
        let (_, p50, _) = self.samples.select_nth_unstable(mid);
        let p50 = *p50;
        self.samples.clear();
        (p50, max)
    }
}

/// Publishes `health/<node>` once a second from the counts the node feeds it.
pub struct HealthReporter {
    node: NodeName,
    publisher: Publisher<Health>,
    last_report_ns: i64,
    handled: u64,
    pub skipped_frames: u64,
    pub latency: LatencyWindow,
}

impl HealthReporter {
    pub fn new(bus: &Bus, node: &NodeName) -> Result<HealthReporter, transport::BusError> {
        Ok(HealthReporter {
            node: node.clone(),
            publisher: bus.publisher(&bus.names().health(node))?,
            last_report_ns: 0,
            handled: 0,
            skipped_frames: 0,
            latency: LatencyWindow::with_capacity(4096),
        })
    }

    pub fn handled(&mut self, latency_ns: i64) {
        self.handled += 1;
        self.latency.push(latency_ns);
    }

    /// Publishes when a period has passed; `detail` is evaluated only then.
    pub fn maybe_report(
        &mut self,
        now_ns: i64,
        state: HealthState,
        detail: impl FnOnce() -> String,
    ) -> Result<(), transport::BusError> {
        // The first report goes out at once: it is the node's first heartbeat.
        let elapsed = now_ns - self.last_report_ns;
        if self.last_report_ns != 0 && elapsed < PERIOD_NS {
            return Ok(());
        }
        let elapsed = elapsed.max(1);
        let (p50, max) = self.latency.take();
        let health = Health {
            node: self.node.to_string(),
            produced_ns: now_ns,
            state,
            rate_hz: (self.handled as f64 * 1e9 / elapsed as f64) as f32,
            skipped_frames: self.skipped_frames,
            latency_p50_ns: p50,
            latency_max_ns: max,
            detail: messages::bounded_text(detail()),
        };
        self.handled = 0;
        self.last_report_ns = now_ns;
        self.publisher.put(&health)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn latency_window_reports_median_and_max() {
        let mut w = LatencyWindow::with_capacity(8);
        for v in [5, 1, 9, 3, 7] {
            w.push(v);
        }
        assert_eq!(w.take(), (5, 9));
        assert_eq!(w.take(), (0, 0));
    }
}
