//! What the latency benches share: the clock their processes agree on, real-time
//! scheduling of the process that measures, percentiles and a one-producer identity.
// Each bench uses its part.
#![allow(dead_code)]

/// CLOCK_REALTIME, ns: both ends of a hop read it.
pub fn now_ns() -> i64 {
    let mut ts = libc::timespec {
        tv_sec: 0,
        tv_nsec: 0,
    };
    // SAFETY: valid timespec.
    unsafe { libc::clock_gettime(libc::CLOCK_REALTIME, &mut ts) };
    ts.tv_sec * 1_000_000_000 + ts.tv_nsec
}

/// SCHED_FIFO for this process at `priority`; false when the machine refuses it.
pub fn set_fifo(priority: i32) -> bool {
    let param = libc::sched_param {
        sched_priority: priority,
    };
    // SAFETY: plain syscall on ourselves.
    unsafe { libc::sched_setscheduler(0, libc::SCHED_FIFO, &param) == 0 }
}

/// `us` as percentiles, in one line.
pub fn percentiles(mut us: Vec<f64>) -> String {
    us.sort_by(f64::total_cmp);
    let at = |p: f64| us[((p / 100.0) * (us.len() - 1) as f64).round() as usize];
    format!(
        "n={} p50 {:.0} us, p99 {:.0} us, p99.9 {:.0} us, max {:.0} us",
        us.len(),
        at(50.0),
        at(99.0),
        at(99.9),
        at(100.0)
    )
}

/// Both processes' identity: the sender signs as `producer`, which may publish `key`, and
/// the receiver verifies it, as on the gating path.
pub fn identity(names: &messages::Names, producer: &str, key: &str) -> transport::Identity {
    let secret = messages::SecretKey::from_bytes([1; 32]);
    let signer = messages::Signer::new(producer, names.room().clone(), &secret, 7);
    let mut trust = messages::Trust::new(names.room().clone());
    trust.add(
        producer,
        messages::Role::Node,
        signer.public_key(),
        vec![key.into()],
    );
    transport::Identity::new(Some(signer), Some(trust))
}
