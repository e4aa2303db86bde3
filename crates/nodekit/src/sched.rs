//! Scheduling of the calling thread: the launcher starts the gating path under SCHED_FIFO,
//! and threads that must not compete with it (rendering, compressing) leave it.

/// Puts the calling thread under SCHED_FIFO at `priority`, or back to the normal scheduler
/// with `None`. Raising needs the privilege (root or CAP_SYS_NICE); lowering always works.
pub fn this_thread(priority: Option<u8>) -> std::io::Result<()> {
    let (policy, priority) = match priority {
        Some(p) => (libc::SCHED_FIFO, i32::from(p)),
        None => (libc::SCHED_OTHER, 0),
    };
    let param = libc::sched_param {
        sched_priority: priority,
    };
    // SAFETY: plain syscall on the calling thread (pid 0) with a valid parameter.
    if unsafe { libc::sched_setscheduler(0, policy, &param) } == 0 {
        Ok(())
    } else {
        Err(std::io::Error::last_os_error())
    }
}

/// The calling thread's scheduling policy (`libc::SCHED_OTHER` = 0, `SCHED_FIFO`, ...).
pub fn policy_of_this_thread() -> i32 {
    // SAFETY: plain syscall on the calling thread.
    unsafe { libc::sched_getscheduler(0) }
}
