//! The interlock output: a dynamic heartbeat, never a static level (docs/design.md §6). The line
//! toggles at a fixed rate only while the dead-man holds a fresh, authentic ENABLE; an
//! external retriggerable watchdog relay (a monostable retriggered by each edge, its
//! timeout a few half-periods) permits the beam only while the edges keep coming. A process
//! that dies, hangs or loses its ENABLE leaves the line still, whatever its last level, and
//! the relay drops.

use std::io;

/// One output line.
pub trait Line {
    fn set(&mut self, high: bool) -> io::Result<()>;
}

/// A GPIO line on the Linux GPIO character device (uAPI v2 through `gpiocdev`).
pub struct GpioLine {
    request: gpiocdev::Request,
}

impl GpioLine {
    /// Requests `offset` on `chip` (e.g. /dev/gpiochip0) as an output, low.
    pub fn open(chip: &std::path::Path, offset: u32, consumer: &str) -> io::Result<GpioLine> {
        let request = gpiocdev::Request::builder()
            .on_chip(chip)
            .with_consumer(consumer)
            .with_line(offset)
            .as_output(gpiocdev::line::Value::Inactive)
            .request()
            .map_err(|e| io::Error::other(format!("{}: line {offset}: {e}", chip.display())))?;
        Ok(GpioLine { request })
    }
}

impl Line for GpioLine {
    fn set(&mut self, high: bool) -> io::Result<()> {
        let value = if high {
            gpiocdev::line::Value::Active
        } else {
            gpiocdev::line::Value::Inactive
        };
        self.request.set_lone_value(value).map_err(io::Error::other)
    }
}

/// Toggles a line every half period while enabled; holds it low otherwise.
pub struct Heartbeat<L: Line> {
    line: L,
    half_period_ns: i64,
    high: bool,
    next_edge_ns: Option<i64>,
    pub edges: u64,
}

impl<L: Line> Heartbeat<L> {
    pub fn new(line: L, rate_hz: f64) -> Heartbeat<L> {
        Heartbeat {
            line,
            half_period_ns: (0.5e9 / rate_hz) as i64,
            high: false,
            next_edge_ns: None,
            edges: 0,
        }
    }

    pub fn half_period_ns(&self) -> i64 {
        self.half_period_ns
    }

    /// Call at least every half period. Returns whether the line is toggling.
    pub fn tick(&mut self, enabled: bool, mono_ns: i64) -> io::Result<bool> {
        if !enabled {
            if self.next_edge_ns.take().is_some() || self.high {
                self.high = false;
                self.line.set(false)?;
            }
            return Ok(false);
        }
        let next = *self.next_edge_ns.get_or_insert(mono_ns);
        if mono_ns >= next {
            self.high = !self.high;
            self.line.set(self.high)?;
            self.edges += 1;
            // Late ticks do not bunch edges up: the next one is a half period from now.
            self.next_edge_ns = Some(mono_ns.max(next) + self.half_period_ns);
        }
        Ok(true)
    }

    pub fn line(&self) -> &L {
        &self.line
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A stand-in line that records its edges.
    #[derive(Default)]
    struct Recorded(Vec<(bool, usize)>, usize);

    impl Line for Recorded {
        fn set(&mut self, high: bool) -> io::Result<()> {
            self.0.push((high, self.1));
            Ok(())
        }
    }

    #[test]
    fn toggles_only_while_enabled_and_rests_low() {
        let mut beat = Heartbeat::new(Recorded::default(), 500.0);
        let half = beat.half_period_ns();
        assert_eq!(half, 1_000_000);
        let mut t = 0;
        // 20 ms enabled at a 0.25 ms tick: 20 edges.
        while t < 20_000_000 {
            beat.line.1 = t as usize;
            beat.tick(true, t).unwrap();
            t += 250_000;
        }
        assert_eq!(beat.edges, 20);
        let levels: Vec<bool> = beat.line().0.iter().map(|e| e.0).collect();
        assert!(levels.windows(2).all(|w| w[0] != w[1]), "alternating edges");
        // Disabled: one move to low at most, then nothing.
        let before = beat.line().0.len();
        for _ in 0..40 {
            beat.tick(false, t).unwrap();
            t += 250_000;
        }
        let after = &beat.line().0[before..];
        assert!(after.len() <= 1 && after.iter().all(|e| !e.0), "{after:?}");
    }
}
