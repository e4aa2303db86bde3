//! The host's CPUs kept awake while the graph runs (`keep_cpus_awake` in the launch file): a
//! CPU that a frame, a gaze sample or a deadline wakes must already be running. A halted CPU
//! takes long to wake, on a virtual machine longest (its host must schedule the virtual CPU
//! again): on the 2-core development VM the gate then inhibited by itself 15 times in 50 s,
//! and not once with the CPUs kept busy (BENCHMARKS.md).
//!
//! Two means, both for the run only: the kernel's power-management latency request of 0
//! (`/dev/cpu_dma_latency`), which where the kernel has an idle driver (`haltpoll` on a KVM
//! guest, `intel_idle`, `acpi_idle`) makes the idle loop poll instead of halting; and, only
//! where there is none or the request was refused, on each CPU a spinning thread under
//! SCHED_IDLE, which runs only when nothing else on that CPU wants to.
//!
//! The spinners are the last resort because they are tasks of the fair class, always
//! runnable: when the real-time work takes a CPU whole, the kernel's fair server (50 ms of
//! every second for fair tasks since Linux 6.12) preempts every real-time thread of that
//! CPU for up to 50 ms at once to run them, and a camera then misses 11 frames. An idle loop
//! that polls is no task, and asks nothing of the fair server.

use std::fs::File;
use std::io::Write;
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::thread::JoinHandle;

pub struct Awake {
    stop: Arc<AtomicBool>,
    spinners: Vec<JoinHandle<()>>,
    /// The latency request holds while the file is open.
    _latency_request: Option<File>,
}

impl Awake {
    /// Starts keeping the CPUs awake; `log` hears what could not be done (the run goes on:
    /// the gate stays safe, only its deadlines are met less often).
    pub fn start(log: &mut dyn FnMut(String)) -> Awake {
        let latency_request = File::options()
            .write(true)
            .open("/dev/cpu_dma_latency")
            .and_then(|mut f| f.write_all(&0i32.to_ne_bytes()).map(|()| f));
        let latency_request = match latency_request {
            Ok(f) => Some(f),
            Err(e) => {
                log(format!(
                    "[eyegate] warning: keep_cpus_awake: no latency request (/dev/cpu_dma_latency: {e})"
                ));
                None
            }
        };
        let stop = Arc::new(AtomicBool::new(false));
        let driver = std::fs::read_to_string("/sys/devices/system/cpu/cpuidle/current_driver")
            .map(|d| d.trim().to_owned())
            .unwrap_or_default();
        if latency_request.is_some() && !matches!(driver.as_str(), "" | "none") {
            log(format!(
                "[eyegate] keep_cpus_awake: idle CPUs poll (idle driver {driver}, latency request 0)"
            ));
            return Awake {
                stop,
                spinners: Vec::new(),
                _latency_request: latency_request,
            };
        }
        let cpus = nodekit::sched::allowed_cpus().unwrap_or_else(|e| {
            log(format!(
                "[eyegate] warning: keep_cpus_awake: the CPUs are unknown ({e})"
            ));
            Vec::new()
        });
        let (started, outcomes) = std::sync::mpsc::channel();
        let spinners: Vec<JoinHandle<()>> = cpus
            .iter()
            .filter_map(|&cpu| {
                let (stop, started) = (stop.clone(), started.clone());
                std::thread::Builder::new()
                    .name(format!("awake-{cpu}"))
                    .spawn(move || {
                        let placed = nodekit::sched::this_thread_idle_on(cpu);
                        let ok = placed.is_ok();
                        let _ = started.send((cpu, placed));
                        // Not idle-priority, or not on its CPU: spinning would take time from
                        // the nodes.
                        while ok && !stop.load(Ordering::Relaxed) {
                            std::hint::spin_loop();
                        }
                    })
                    .ok()
            })
            .collect();
        drop(started);
        for (cpu, placed) in outcomes.iter().take(spinners.len()) {
            if let Err(e) = placed {
                log(format!(
                    "[eyegate] warning: keep_cpus_awake: CPU {cpu} not kept awake ({e})"
                ));
            }
        }
        Awake {
            stop,
            spinners,
            _latency_request: latency_request,
        }
    }
}

impl Drop for Awake {
    fn drop(&mut self) {
        self.stop.store(true, Ordering::Relaxed);
        for spinner in self.spinners.drain(..) {
            let _ = spinner.join();
        }
    }
}
