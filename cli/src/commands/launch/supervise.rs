//! Child processes: start with their parameters, prefix their log lines, restart per policy,
//! and stop (TERM, then KILL after a grace period) leaving nothing behind.

use std::io::{BufRead, BufReader, Read};
use std::os::unix::process::{CommandExt, ExitStatusExt};
use std::path::PathBuf;
use std::process::{Child, Command, ExitStatus, Stdio};
use std::sync::mpsc::Sender;
use std::time::{Duration, Instant};

use crate::launchfile::Restart;

/// Everything needed to (re)start one node.
#[derive(Clone, Debug)]
pub struct Plan {
    pub name: String,
    pub binary: PathBuf,
    pub args: Vec<String>,
    pub restart: Restart,
    pub realtime: Option<u8>,
    /// The CPUs it runs on; all of the launcher's when `None`.
    pub cpus: Option<Vec<usize>>,
}

/// A line a child wrote, or its end of output.
pub struct LogLine {
    pub node: String,
    pub line: String,
}

pub struct Supervised {
    pub plan: Plan,
    pub child: Option<Child>,
    pub restarts: u32,
    started: Instant,
    restart_at: Option<Instant>,
    pub gave_up: bool,
}

/// What happened to a node during one poll.
pub enum Happening {
    Started {
        node: String,
        pid: u32,
        realtime_refused: bool,
        /// The CPUs it runs on when they are not its `cpus`.
        cpus_refused: Option<Vec<usize>>,
    },
    Exited {
        node: String,
        status: String,
        will_restart: bool,
    },
}

pub fn describe(status: ExitStatus) -> String {
    if let Some(signal) = status.signal() {
        let name = match signal {
            libc::SIGKILL => "SIGKILL",
            libc::SIGTERM => "SIGTERM",
            libc::SIGINT => "SIGINT",
            libc::SIGSEGV => "SIGSEGV",
            libc::SIGABRT => "SIGABRT",
            libc::SIGBUS => "SIGBUS",
            _ => "signal",
        };
        format!("killed by signal {signal} ({name})")
    } else {
        format!("exit status {}", status.code().unwrap_or(-1))
    }
}

/// Set for a node the launcher restarts after a failure: how many times it has (a node
/// that must not resume by itself, the arbiter, starts latched).
pub const RESTARTS_ENV: &str = "EYEGATE_RESTARTS";

fn spawn(plan: &Plan, restarts: u32, logs: &Sender<LogLine>) -> std::io::Result<Child> {
    let mut command = Command::new(&plan.binary);
    command
        .args(&plan.args)
        .env(RESTARTS_ENV, restarts.to_string())
        .stdin(Stdio::null())
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        // Own process group: a terminal's Ctrl-C reaches the launcher, which stops the
        // children in order, instead of hitting every process at once.
        .process_group(0);
    let realtime = plan.realtime;
    let cpus = plan.cpus.as_deref().map(nodekit::sched::CpuSet::of);
    // SAFETY: only async-signal-safe calls between fork and exec.
    unsafe {
        command.pre_exec(move || {
            // Before exec, like the priority: every thread of the node inherits it. A refusal
            // is detected after spawn and reported.
            if let Some(cpus) = &cpus {
                let _ = cpus.apply_to_this_thread();
            }
            // Dies with the launcher, even if the launcher is SIGKILLed.
            libc::prctl(libc::PR_SET_PDEATHSIG, libc::SIGKILL);
            // Before exec, so every thread the node starts (Zenoh's too) inherits it; a node
            // without a priority must not inherit the launcher's. A refusal is detected after
            // spawn and reported.
            let (policy, priority) = match realtime {
                Some(priority) => (libc::SCHED_FIFO, i32::from(priority)),
                None => (libc::SCHED_OTHER, 0),
            };
            let param = libc::sched_param {
                sched_priority: priority,
            };
            libc::sched_setscheduler(0, policy, &param);
            Ok(())
        });
    }
    let mut child = command.spawn()?;
    if let Some(out) = child.stdout.take() {
        forward(out, plan.name.clone(), logs.clone());
    }
    if let Some(err) = child.stderr.take() {
        forward(err, plan.name.clone(), logs.clone());
    }
    Ok(child)
}

fn forward(stream: impl Read + Send + 'static, node: String, logs: Sender<LogLine>) {
    std::thread::spawn(move || {
        // Bytes, not UTF-8 lines: a stray byte must never stop the draining (the child would
        // then block on a full pipe).
        let mut reader = BufReader::new(stream);
        let mut buffer = Vec::new();
        loop {
            buffer.clear();
            match reader.read_until(b'\n', &mut buffer) {
                Ok(0) | Err(_) => break,
                Ok(_) => {
                    let line = String::from_utf8_lossy(&buffer)
                        .trim_end_matches(['\n', '\r'])
                        .to_owned();
                    if logs
                        .send(LogLine {
                            node: node.clone(),
                            line,
                        })
                        .is_err()
                    {
                        break;
                    }
                }
            }
        }
    });
}

fn runs_realtime(pid: u32) -> bool {
    // SAFETY: plain syscall on a pid we own.
    unsafe { libc::sched_getscheduler(pid as libc::pid_t) == libc::SCHED_FIFO }
}

impl Supervised {
    pub fn new(plan: Plan) -> Supervised {
        Supervised {
            plan,
            child: None,
            restarts: 0,
            started: Instant::now(),
            restart_at: None,
            gave_up: false,
        }
    }

    pub fn pid(&self) -> Option<u32> {
        self.child.as_ref().map(Child::id)
    }

    pub fn start(&mut self, logs: &Sender<LogLine>) -> std::io::Result<Happening> {
        let child = spawn(&self.plan, self.restarts, logs)?;
        let pid = child.id();
        let realtime_refused = self.plan.realtime.is_some() && !runs_realtime(pid);
        let cpus_refused = self.plan.cpus.as_ref().and_then(|cpus| {
            let running_on = nodekit::sched::allowed_cpus_of(pid).ok()?;
            (running_on != *cpus).then_some(running_on)
        });
        self.child = Some(child);
        self.started = Instant::now();
        self.restart_at = None;
        Ok(Happening::Started {
            node: self.plan.name.clone(),
            pid,
            realtime_refused,
            cpus_refused,
        })
    }

    /// Reaps an exited child, schedules a restart per policy, starts one that is due.
    pub fn poll(&mut self, logs: &Sender<LogLine>, stopping: bool) -> Vec<Happening> {
        let mut out = Vec::new();
        if let Some(child) = &mut self.child
            && let Ok(Some(status)) = child.try_wait()
        {
            self.child = None;
            let failed = !status.success();
            let wanted = match self.plan.restart {
                Restart::Never => false,
                Restart::OnFailure => failed,
                Restart::Always => true,
            };
            // Ran for a while: the earlier restarts are forgiven.
            if self.started.elapsed() > Duration::from_secs(30) {
                self.restarts = 0;
            }
            let will_restart = wanted && !stopping && self.restarts < 5;
            if wanted && !will_restart && !stopping {
                self.gave_up = true;
            }
            if will_restart {
                let backoff = Duration::from_millis(500 << self.restarts.min(3));
                self.restart_at = Some(Instant::now() + backoff);
                self.restarts += 1;
            }
            out.push(Happening::Exited {
                node: self.plan.name.clone(),
                status: describe(status),
                will_restart,
            });
        }
        if let Some(at) = self.restart_at
            && !stopping
            && Instant::now() >= at
        {
            match self.start(logs) {
                Ok(started) => out.push(started),
                Err(e) => {
                    self.restart_at = None;
                    self.gave_up = true;
                    out.push(Happening::Exited {
                        node: self.plan.name.clone(),
                        status: format!("could not restart: {e}"),
                        will_restart: false,
                    });
                }
            }
        }
        out
    }

    pub fn signal(&self, signal: libc::c_int) {
        if let Some(pid) = self.pid() {
            // SAFETY: plain syscall; the group id is the child's pid (own process group).
            unsafe { libc::kill(-(pid as libc::pid_t), signal) };
        }
    }
}

/// Stops every node: SIGTERM to all, then SIGKILL to those still running after `grace`.
/// Returns each node's final status.
pub fn stop_all(nodes: &mut [Supervised], grace: Duration) -> Vec<(String, String)> {
    let mut finished = Vec::new();
    // Reverse start order: consumers go before their producers, so nothing reports a
    // producer's disappearance as a fault during an orderly stop.
    for node in nodes.iter().rev() {
        node.signal(libc::SIGTERM);
    }
    let deadline = Instant::now() + grace;
    loop {
        for node in nodes.iter_mut() {
            if let Some(child) = &mut node.child
                && let Ok(Some(status)) = child.try_wait()
            {
                finished.push((node.plan.name.clone(), describe(status)));
                node.child = None;
            }
        }
        if nodes.iter().all(|n| n.child.is_none()) || Instant::now() >= deadline {
            break;
        }
        std::thread::sleep(Duration::from_millis(10));
    }
    for node in nodes.iter_mut() {
        // Signal before taking the child: the group id comes from it.
        node.signal(libc::SIGKILL);
        if let Some(mut child) = node.child.take() {
            let status = child.wait().map(describe).unwrap_or_else(|e| e.to_string());
            finished.push((
                node.plan.name.clone(),
                format!("{status} after the {grace:?} grace period"),
            ));
        }
    }
    finished
}
