//! The host's CPUs kept awake while the graph runs (`keep_cpus_awake` in the launch file): a
//! CPU that a frame, a gaze sample or a deadline wakes should already be running. A halted CPU
//! takes long to wake, on a virtual machine longest (its host must schedule the virtual CPU
//! again).
//!
//! The means is the kernel's power-management latency request of 0 (`/dev/cpu_dma_latency`),
//! held for the run: where the kernel has an idle driver (`haltpoll` on a KVM guest,
//! `intel_idle`, `acpi_idle`) the idle loop then polls instead of halting. Where it has none,
//! idle CPUs halt and the launcher says so; `idle=poll` on the kernel's command line, or an
//! idle driver, keeps them awake.
//!
//! Spinning threads under SCHED_IDLE, the earlier fallback for such hosts, are gone: they are
//! fair-class tasks that are always runnable, so when the real-time work takes a CPU whole,
//! the kernel's fair server (50 ms of every second for fair tasks since Linux 6.12) preempts
//! every real-time thread of that CPU for up to 50 ms at once to run them, and a camera then
//! misses 11 frames (which latches the gate). On the 2-core development VM without an idle
//! driver the cameras missed 10 times more frames with them than without (BENCHMARKS.md).

use std::fs::File;
use std::io::Write;

pub struct Awake {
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
                    "[eyegate] warning: keep_cpus_awake: no latency request (/dev/cpu_dma_latency: {e}): idle CPUs halt"
                ));
                None
            }
        };
        let driver = std::fs::read_to_string("/sys/devices/system/cpu/cpuidle/current_driver")
            .map(|d| d.trim().to_owned())
            .unwrap_or_default();
        if latency_request.is_some() {
            if matches!(driver.as_str(), "" | "none") {
                log(
                    "[eyegate] warning: keep_cpus_awake: the kernel has no idle driver, so idle CPUs halt (boot with idle=poll to keep them awake)"
                        .to_owned(),
                );
            } else {
                log(format!(
                    "[eyegate] keep_cpus_awake: idle CPUs poll (idle driver {driver}, latency request 0)"
                ));
            }
        }
        Awake {
            _latency_request: latency_request,
        }
    }
}
