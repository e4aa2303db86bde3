//! The host's CPUs kept awake while the graph runs (`keep_cpus_awake` in the launch file): a
//! CPU that a frame, a gaze sample or a deadline wakes must already be running. A halted CPU
//! takes long to wake, on a virtual machine longest (its host must schedule the virtual CPU
//! again): on the 2-core development VM the gate then inhibited by itself 15 times in 50 s,
//! and not once with the CPUs kept busy (BENCHMARKS.md).
//!
//! Two means, both for the run only: the kernel's power-management latency request of 0
//! (`/dev/cpu_dma_latency`: no deep idle states where the kernel has an idle driver), and
//! on each CPU a spinning thread under SCHED_IDLE, which runs only when nothing else on that
//! CPU wants to and so keeps even a CPU without an idle driver from halting.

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
