/// Time as the nodes see it. Logic structs take instants as arguments; only the event loop
/// reads a clock, so tests can drive a scenario faster than real time.
pub trait Clock {
    /// Shared clock (CLOCK_REALTIME, PTP-disciplined across hosts), ns.
    fn realtime_ns(&self) -> i64;
    /// This host's monotonic clock, ns: the one deadlines are measured on.
    fn monotonic_ns(&self) -> i64;
}

#[derive(Clone, Copy, Debug, Default)]
pub struct SystemClock;

impl Clock for SystemClock {
    fn realtime_ns(&self) -> i64 {
        realtime_ns()
    }

    fn monotonic_ns(&self) -> i64 {
        monotonic_ns()
    }
}

fn read(clock: libc::clockid_t) -> i64 {
    let mut ts = libc::timespec {
        tv_sec: 0,
        tv_nsec: 0,
    };
    // SAFETY: `ts` is a valid, writable timespec; both clock ids always exist on Linux.
    unsafe { libc::clock_gettime(clock, &mut ts) };
    ts.tv_sec * 1_000_000_000 + ts.tv_nsec
}

pub fn realtime_ns() -> i64 {
    read(libc::CLOCK_REALTIME)
}

pub fn monotonic_ns() -> i64 {
    read(libc::CLOCK_MONOTONIC)
}
