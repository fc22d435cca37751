//! The few operating-system calls of the real-time processes that no safe crate offers
//! (`rustix` has neither `getrusage` nor `sched_setscheduler`): CPU time of this process, of
//! its waited-for children and of the calling thread, and real-time scheduling. They live here
//! because this is the one crate of the workspace allowed `unsafe`.

/// CPU time (user + system) [ns] of whom `who` names.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Usage {
    /// This process, all threads.
    Process,
    /// The calling thread.
    Thread,
    /// The children of this process that have ended and been waited for.
    Children,
}

/// CPU time used (user + system) [ns], from `getrusage(2)`; also the peak resident set size
/// [bytes] (for [`Usage::Children`]: of the largest waited-for child).
#[allow(unsafe_code)]
pub fn cpu_and_peak_rss(who: Usage) -> std::io::Result<(u64, u64)> {
    let w = match who {
        Usage::Process => libc::RUSAGE_SELF,
        Usage::Thread => libc::RUSAGE_THREAD,
        Usage::Children => libc::RUSAGE_CHILDREN,
    };
    let mut ru = core::mem::MaybeUninit::<libc::rusage>::zeroed();
    // SAFETY: `ru` is a valid, writable `rusage`; getrusage writes it entirely on success.
    let rc = unsafe { libc::getrusage(w, ru.as_mut_ptr()) };
    if rc != 0 {
        return Err(std::io::Error::last_os_error());
    }
    // SAFETY: initialised by the successful call (and zeroed before it).
    let ru = unsafe { ru.assume_init() };
    let ns = |t: libc::timeval| t.tv_sec as u64 * 1_000_000_000 + t.tv_usec as u64 * 1000;
    Ok((
        ns(ru.ru_utime) + ns(ru.ru_stime),
        ru.ru_maxrss.max(0) as u64 * 1024,
    ))
}

/// Run the calling thread under `SCHED_FIFO` at `priority` (1-99). Fails without the
/// privilege (CAP_SYS_NICE or an RLIMIT_RTPRIO allowance); the caller reports it.
#[allow(unsafe_code)]
pub fn set_fifo(priority: i32) -> std::io::Result<()> {
    let param = libc::sched_param {
        sched_priority: priority,
    };
    // SAFETY: `param` is a valid sched_param for the duration of the call; pid 0 is the caller.
    let rc = unsafe { libc::sched_setscheduler(0, libc::SCHED_FIFO, &param) };
    if rc != 0 {
        return Err(std::io::Error::last_os_error());
    }
    Ok(())
}

/// Lock all current and future pages of the process in memory (`mlockall(2)`), so that no
/// page fault stalls the real-time loop. Fails without the privilege or above
/// RLIMIT_MEMLOCK; the caller reports it.
#[allow(unsafe_code)]
pub fn lock_memory() -> std::io::Result<()> {
    // SAFETY: mlockall takes only flags and touches no memory of ours.
    let rc = unsafe { libc::mlockall(libc::MCL_CURRENT | libc::MCL_FUTURE) };
    if rc != 0 {
        return Err(std::io::Error::last_os_error());
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn cpu_time_grows_with_work() {
        let (a, rss) = cpu_and_peak_rss(Usage::Thread).unwrap();
        // Spin until the thread's CPU time has grown by 5 ms, for at most 10 s of wall time (on
        // a loaded machine the thread gets only part of the wall time; a fixed 20 ms spin once
        // gave 4.9 ms of CPU under CI beside other tests). A clock that does not count this
        // thread's work never gets there.
        let t0 = std::time::Instant::now();
        let mut x = 0u64;
        let mut b = a;
        while b <= a + 5_000_000 && t0.elapsed() < std::time::Duration::from_secs(10) {
            for _ in 0..100_000 {
                x = x.wrapping_mul(6364136223846793005).wrapping_add(1);
            }
            b = cpu_and_peak_rss(Usage::Thread).unwrap().0;
        }
        std::hint::black_box(x);
        assert!(b > a + 5_000_000, "{a} -> {b} ns in {:?}", t0.elapsed());
        assert!(rss > 1 << 20, "peak RSS {rss} bytes");
    }
}
