use std::sync::atomic::{AtomicBool, Ordering};

static REQUESTED: AtomicBool = AtomicBool::new(false);

extern "C" fn on_signal(_: libc::c_int) {
    REQUESTED.store(true, Ordering::SeqCst);
}

/// The request to stop: SIGTERM or SIGINT for a node process ([`Shutdown::install`]), or a
/// flag of its own for a node loop run inside a test ([`Shutdown::manual`]). Every event loop
/// checks it at least once per tick.
#[derive(Clone, Copy, Debug)]
pub struct Shutdown {
    flag: &'static AtomicBool,
}

impl Shutdown {
    /// Installs the signal handlers. Only an atomic store happens inside the handler.
    pub fn install() -> Shutdown {
        for signal in [libc::SIGTERM, libc::SIGINT] {
            // SAFETY: the handler is async-signal-safe (a single atomic store).
            unsafe { libc::signal(signal, on_signal as *const () as libc::sighandler_t) };
        }
        Shutdown { flag: &REQUESTED }
    }

    /// A shutdown no signal touches, requested by [`Shutdown::request`]. Its flag lives as
    /// long as the process (a few bytes per loop a test runs).
    pub fn manual() -> Shutdown {
        Shutdown {
            flag: Box::leak(Box::new(AtomicBool::new(false))),
        }
    }

    pub fn request(self) {
        self.flag.store(true, Ordering::SeqCst);
    }

    pub fn requested(self) -> bool {
        self.flag.load(Ordering::SeqCst)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_manual_shutdown_is_its_own() {
        let (a, b) = (Shutdown::manual(), Shutdown::manual());
        a.request();
        assert!(a.requested());
        assert!(!b.requested());
    }
}
