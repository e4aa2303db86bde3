//! The browser tests' kit: a child process (the browser script, a node) whose stdout lines
//! arrive on a channel, and where the suite's Chromium and playwright-core are.

use std::process::{Child, ChildStdin, Command, Stdio};
use std::sync::mpsc::Receiver;
use std::time::{Duration, Instant};

use serde_json::Value;

/// A child process whose stdout lines arrive on a channel.
pub struct Lines {
    pub child: Child,
    lines: Receiver<String>,
    pub seen: Vec<String>,
}

impl Lines {
    pub fn spawn(command: &mut Command) -> Lines {
        let mut child = command
            .stdin(Stdio::piped())
            .stdout(Stdio::piped())
            .stderr(Stdio::inherit())
            .spawn()
            .unwrap_or_else(|e| panic!("cannot start {command:?}: {e}"));
        let lines = crate::lines_of(child.stdout.take().unwrap());
        Lines {
            child,
            lines,
            seen: Vec::new(),
        }
    }

    pub fn wait_for(
        &mut self,
        what: &str,
        timeout: Duration,
        matches: impl Fn(&str) -> bool,
    ) -> String {
        let deadline = Instant::now() + timeout;
        loop {
            let left = deadline.saturating_duration_since(Instant::now());
            match self.lines.recv_timeout(left) {
                Ok(line) => {
                    self.seen.push(line.clone());
                    if matches(&line) {
                        return line;
                    }
                }
                Err(_) => panic!(
                    "no {what} within {timeout:?} (process: {:?}); output so far:\n{}",
                    self.child.try_wait(),
                    self.seen.join("\n")
                ),
            }
        }
    }

    /// The browser script's JSON line of `phase` (its "error" line fails the test).
    pub fn phase(&mut self, phase: &str, timeout: Duration) -> Value {
        let line = self.wait_for(&format!("browser phase {phase:?}"), timeout, |l| {
            l.contains(&format!("\"phase\":\"{phase}\"")) || l.contains("\"phase\":\"error\"")
        });
        let value: Value = serde_json::from_str(&line).unwrap();
        assert_ne!(
            value["phase"], "error",
            "the browser script failed: {}\nthe page showed: {}\nthe page's errors: {}",
            value["error"], value["shown"], value["errors"]
        );
        value
    }

    pub fn stdin(&mut self) -> &mut ChildStdin {
        self.child.stdin.as_mut().unwrap()
    }
}

impl Drop for Lines {
    fn drop(&mut self) {
        let _ = self.child.kill();
        let _ = self.child.wait();
    }
}

pub fn node_modules() -> String {
    std::env::var("EYEGATE_NODE_MODULES").unwrap_or_else(|_| {
        panic!(
            "EYEGATE_NODE_MODULES is not set: run the suite with `cargo xtask test`, which \
             installs Chromium and playwright-core"
        )
    })
}
