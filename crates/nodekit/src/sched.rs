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

/// The CPUs the calling thread may run on.
pub fn allowed_cpus() -> std::io::Result<Vec<usize>> {
    allowed_cpus_of(0)
}

/// The CPUs process (or thread) `pid` may run on; 0 is the calling thread.
pub fn allowed_cpus_of(pid: u32) -> std::io::Result<Vec<usize>> {
    // SAFETY: a zeroed cpu_set_t is the empty set; the kernel writes at most its size.
    let mut set: libc::cpu_set_t = unsafe { std::mem::zeroed() };
    let pid = libc::pid_t::try_from(pid).map_err(std::io::Error::other)?;
    // SAFETY: plain syscall with a buffer of the size given.
    if unsafe { libc::sched_getaffinity(pid, std::mem::size_of::<libc::cpu_set_t>(), &mut set) }
        != 0
    {
        return Err(std::io::Error::last_os_error());
    }
    // SAFETY: CPU_ISSET reads the set within its bounds (CPU_SETSIZE).
    Ok((0..libc::CPU_SETSIZE as usize)
        .filter(|&cpu| unsafe { libc::CPU_ISSET(cpu, &set) })
        .collect())
}

/// A set of CPUs, made before a fork so that the child only makes the syscall.
pub struct CpuSet(libc::cpu_set_t);

impl CpuSet {
    /// The set of `cpus`; those beyond `CPU_SETSIZE` are left out (the launch file refuses
    /// them).
    pub fn of(cpus: &[usize]) -> CpuSet {
        // SAFETY: a zeroed cpu_set_t is the empty set.
        let mut set: libc::cpu_set_t = unsafe { std::mem::zeroed() };
        for &cpu in cpus.iter().filter(|&&c| c < libc::CPU_SETSIZE as usize) {
            // SAFETY: CPU_SET writes within the set for a CPU below CPU_SETSIZE.
            unsafe { libc::CPU_SET(cpu, &mut set) };
        }
        CpuSet(set)
    }

    /// Restricts the calling thread (and the threads it starts) to this set; async-signal
    /// safe (one syscall), so a child may call it between fork and exec.
    pub fn apply_to_this_thread(&self) -> std::io::Result<()> {
        // SAFETY: plain syscall on the calling thread with a set of the size given.
        if unsafe { libc::sched_setaffinity(0, std::mem::size_of::<libc::cpu_set_t>(), &self.0) }
            == 0
        {
            Ok(())
        } else {
            Err(std::io::Error::last_os_error())
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_cpu_set_holds_the_thread_and_is_read_back_by_pid() {
        let cpus = allowed_cpus().unwrap();
        let first = cpus[0];
        let (own, by_pid) = std::thread::spawn(move || {
            CpuSet::of(&[first]).apply_to_this_thread().unwrap();
            // SAFETY: gettid has no preconditions.
            let tid = unsafe { libc::gettid() } as u32;
            (allowed_cpus().unwrap(), allowed_cpus_of(tid).unwrap())
        })
        .join()
        .unwrap();
        assert_eq!(own, vec![first]);
        assert_eq!(by_pid, vec![first]);
        // An empty set is refused by the kernel, and the caller is told.
        assert!(CpuSet::of(&[]).apply_to_this_thread().is_err());
    }
}
