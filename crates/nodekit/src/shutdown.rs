use std::sync::atomic::{AtomicBool, Ordering};

static REQUESTED: AtomicBool = AtomicBool::new(false);

extern "C" fn on_signal(_: libc::c_int) {
    REQUESTED.store(true, Ordering::SeqCst);
}

/// Set by SIGTERM or SIGINT; every event loop checks it at least once per tick.
#[derive(Clone, Copy, Debug)]
pub struct Shutdown;

impl Shutdown {
    /// Installs the handlers. Only an atomic store happens inside the handler.
    pub fn install() -> Shutdown {
        for signal in [libc::SIGTERM, libc::SIGINT] {
            // SAFETY: the handler is async-signal-safe (a single atomic store).
            unsafe { libc::signal(signal, on_signal as *const () as libc::sighandler_t) };
        }
        Shutdown
    }

    pub fn requested(self) -> bool {
        REQUESTED.load(Ordering::SeqCst)
    }
}
