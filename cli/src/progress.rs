//! The one progress bar of the long commands (calibration, detection, playing and
//! re-processing): on stderr, redrawn in place.

use std::io::Write;
use std::time::{Duration, Instant};

const WIDTH: usize = 30;

/// `[#####     ]  45.0 %` for `done` of `total`.
pub fn bar(done: u64, total: u64) -> String {
    let fraction = (done as f64 / total.max(1) as f64).clamp(0.0, 1.0);
    let filled = ((fraction * WIDTH as f64) as usize).min(WIDTH);
    format!(
        "[{}{}] {:5.1} %",
        "#".repeat(filled),
        " ".repeat(WIDTH - filled),
        fraction * 100.0
    )
}

/// Draws `done` of `total` with what is being done; the line ends when `done` reaches
/// `total`.
pub fn line(done: usize, total: usize, what: &str) {
    eprint!(
        "\r{} {done}/{total} {what:<24}",
        bar(done as u64, total as u64)
    );
    if done >= total {
        eprintln!();
    }
    let _ = std::io::stderr().flush();
}

/// A bar redrawn at most five times a second, cleared when the work is done.
pub struct Progress {
    total: u64,
    shown: Option<Instant>,
    visible: bool,
}

impl Progress {
    pub fn new(total: u64) -> Progress {
        Progress {
            total,
            shown: None,
            visible: false,
        }
    }

    pub fn show(&mut self, done: u64, what: &str) {
        if self
            .shown
            .is_some_and(|t| t.elapsed() < Duration::from_millis(200))
        {
            return;
        }
        self.shown = Some(Instant::now());
        eprint!("\r{}  {what}", bar(done, self.total));
        let _ = std::io::stderr().flush();
        self.visible = true;
    }

    pub fn clear(&mut self) {
        if self.visible {
            eprint!("\r{}\r", " ".repeat(WIDTH + 40));
            self.visible = false;
        }
    }
}

#[cfg(test)]
mod tests {
    use super::bar;

    #[test]
    fn the_bar_fills_with_the_work() {
        assert_eq!(bar(0, 10), format!("[{}]   0.0 %", " ".repeat(30)));
        assert_eq!(
            bar(5, 10),
            format!("[{}{}]  50.0 %", "#".repeat(15), " ".repeat(15))
        );
        assert_eq!(bar(12, 10), format!("[{}] 100.0 %", "#".repeat(30)));
        assert_eq!(bar(0, 0), format!("[{}]   0.0 %", " ".repeat(30)));
    }
}
