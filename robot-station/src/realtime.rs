//! Real-time scheduling for the control thread: SCHED_FIFO and pinning to one CPU, where the
//! OS allows it (root, `CAP_SYS_NICE`, or an `rtprio` limit), with a clear line when it does
//! not. The loop runs correctly either way; only its timing figures differ.
//!
//! Also the loop's clock: absolute-time sleeps on CLOCK_MONOTONIC (`clock_nanosleep` with
//! `TIMER_ABSTIME`), so the wake-up target never shifts by a preemption between reading
//! the clock and going to sleep.
//!
//! The only `unsafe` of the station: four system calls on the calling thread, with plain
//! data arguments.
#![allow(unsafe_code)]

/// What the calling thread got.
#[derive(Clone, Debug, PartialEq, Eq, serde::Serialize)]
pub struct Realtime {
    /// SCHED_FIFO priority, when granted.
    pub fifo_priority: Option<i32>,
    /// CPU the thread is pinned to, when granted.
    pub cpu: Option<usize>,
    /// Human-readable account, one line.
    pub line: String,
}

/// Ask for SCHED_FIFO at `priority` (1-99) and pinning to `cpu` (default: the last CPU) for
/// the calling thread.
pub fn apply(priority: i32, cpu: Option<usize>) -> Realtime {
    let cpus = std::thread::available_parallelism().map_or(1, |n| n.get());
    let cpu = cpu.unwrap_or(cpus.saturating_sub(1));
    let fifo = set_fifo(priority);
    let pin = pin_to(cpu);
    let mut line = String::from("control thread: ");
    match &fifo {
        Ok(()) => line.push_str(&format!("SCHED_FIFO priority {priority}")),
        Err(e) => line.push_str(&format!(
            "SCHED_FIFO refused ({e}; needs root, CAP_SYS_NICE or an rtprio limit), normal priority"
        )),
    }
    match &pin {
        Ok(()) => line.push_str(&format!(", pinned to CPU {cpu} of {cpus}")),
        Err(e) => line.push_str(&format!(", not pinned ({e})")),
    }
    Realtime {
        fifo_priority: fifo.is_ok().then_some(priority),
        cpu: pin.is_ok().then_some(cpu),
        line,
    }
}

/// Pin the calling thread to `cpu` (no priority change): a measurement that should not
/// migrate between CPUs.
pub fn pin_only(cpu: usize) -> std::io::Result<()> {
    pin_to(cpu)
}

/// SCHED_FIFO at `priority` for the calling thread, not pinned (a helper thread that must
/// not wait behind ordinary threads but must yield to the control thread); `Err` where
/// the OS refuses (no root, CAP_SYS_NICE or rtprio limit).
pub fn fifo_unpinned(priority: i32) -> std::io::Result<()> {
    set_fifo(priority)
}

#[cfg(target_os = "linux")]
fn set_fifo(priority: i32) -> std::io::Result<()> {
    let param = libc::sched_param {
        sched_priority: priority,
    };
    // SAFETY: `param` is a valid, initialised sched_param that outlives the call; pid 0 is
    // the calling thread.
    let r = unsafe { libc::sched_setscheduler(0, libc::SCHED_FIFO, &param) };
    if r == 0 {
        Ok(())
    } else {
        Err(std::io::Error::last_os_error())
    }
}

#[cfg(target_os = "linux")]
fn pin_to(cpu: usize) -> std::io::Result<()> {
    if cpu >= libc::CPU_SETSIZE as usize {
        return Err(std::io::Error::other(format!("no CPU {cpu}")));
    }
    // SAFETY: cpu_set_t is a plain bit array; all-zero is the empty set; `cpu` is within
    // it (checked above), which is all CPU_SET needs.
    let mut set: libc::cpu_set_t = unsafe { std::mem::zeroed() };
    unsafe { libc::CPU_SET(cpu, &mut set) };
    // SAFETY: `set` is initialised and its size is passed; pid 0 is the calling thread.
    let r = unsafe { libc::sched_setaffinity(0, std::mem::size_of::<libc::cpu_set_t>(), &set) };
    if r == 0 {
        Ok(())
    } else {
        Err(std::io::Error::last_os_error())
    }
}

/// CLOCK_MONOTONIC, ns.
#[cfg(target_os = "linux")]
pub fn monotonic_ns() -> u64 {
    let mut ts = libc::timespec {
        tv_sec: 0,
        tv_nsec: 0,
    };
    // SAFETY: `ts` is a valid timespec for the call to fill in.
    unsafe { libc::clock_gettime(libc::CLOCK_MONOTONIC, &mut ts) };
    ts.tv_sec as u64 * 1_000_000_000 + ts.tv_nsec as u64
}

/// Sleep until CLOCK_MONOTONIC reads `deadline_ns` (at once if it already has).
#[cfg(target_os = "linux")]
pub fn sleep_until_ns(deadline_ns: u64) {
    let ts = libc::timespec {
        tv_sec: (deadline_ns / 1_000_000_000) as libc::time_t,
        tv_nsec: (deadline_ns % 1_000_000_000) as libc::c_long,
    };
    loop {
        // SAFETY: `ts` is a valid timespec; the remainder is not used with TIMER_ABSTIME.
        let r = unsafe {
            libc::clock_nanosleep(
                libc::CLOCK_MONOTONIC,
                libc::TIMER_ABSTIME,
                &ts,
                std::ptr::null_mut(),
            )
        };
        // interrupted by a signal: sleep again toward the same absolute deadline
        if r != libc::EINTR {
            return;
        }
    }
}

#[cfg(not(target_os = "linux"))]
pub fn monotonic_ns() -> u64 {
    static START: std::sync::OnceLock<std::time::Instant> = std::sync::OnceLock::new();
    START
        .get_or_init(std::time::Instant::now)
        .elapsed()
        .as_nanos() as u64
}

#[cfg(not(target_os = "linux"))]
pub fn sleep_until_ns(deadline_ns: u64) {
    let now = monotonic_ns();
    if deadline_ns > now {
        std::thread::sleep(std::time::Duration::from_nanos(deadline_ns - now));
    }
}

/// Wake-up lateness of a bare absolute-time sleep loop at `period_ns` for `seconds`, µs per
/// wake-up, on the calling thread as it is scheduled: what the platform alone gives a
/// periodic thread (the bench runs it beside the station's loop, same priority and CPU).
pub fn bare_loop_lateness_us(period_ns: u64, seconds: f64) -> Vec<f64> {
    let n = (seconds * 1e9 / period_ns as f64) as usize;
    let mut out = Vec::with_capacity(n);
    let mut next = monotonic_ns() + period_ns;
    for _ in 0..n {
        sleep_until_ns(next);
        let woke = monotonic_ns();
        out.push(woke.saturating_sub(next) as f64 * 1e-3);
        if woke > next + period_ns {
            next = woke;
        }
        next += period_ns;
    }
    out
}

#[cfg(not(target_os = "linux"))]
fn set_fifo(_priority: i32) -> std::io::Result<()> {
    Err(std::io::Error::other("not supported on this OS"))
}

#[cfg(not(target_os = "linux"))]
fn pin_to(_cpu: usize) -> std::io::Result<()> {
    Err(std::io::Error::other("not supported on this OS"))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn absolute_sleeps_wake_at_or_after_their_deadline() {
        let t0 = monotonic_ns();
        let deadline = t0 + 3_000_000;
        sleep_until_ns(deadline);
        let t1 = monotonic_ns();
        assert!(t1 >= deadline, "woke {} ns early", deadline - t1);
        // a deadline in the past returns at once
        let before = monotonic_ns();
        sleep_until_ns(t0);
        assert!(monotonic_ns() - before < 50_000_000);
        // the clock is the one Instant reads (CLOCK_MONOTONIC): both advance together
        let (a, i) = (monotonic_ns(), std::time::Instant::now());
        std::thread::sleep(std::time::Duration::from_millis(20));
        let (b, di) = (monotonic_ns(), i.elapsed());
        let d = (b - a) as f64 * 1e-9 - di.as_secs_f64();
        assert!(d.abs() < 0.005, "clocks differ by {d} s");
        let v = bare_loop_lateness_us(2_000_000, 0.05);
        assert_eq!(v.len(), 25);
        assert!(v.iter().all(|x| *x >= 0.0));
    }

    /// Whatever the OS grants, the account says it; a CPU that does not exist is refused.
    #[test]
    fn the_line_says_what_was_granted() {
        let h = std::thread::spawn(|| {
            let r = apply(10, Some(0));
            assert_eq!(
                r.fifo_priority.is_some(),
                r.line.contains("SCHED_FIFO priority 10")
            );
            assert_eq!(r.cpu == Some(0), r.line.contains("pinned to CPU 0"));
            let bad = apply(10, Some(100_000));
            assert_eq!(bad.cpu, None);
            assert!(bad.line.contains("not pinned"), "{}", bad.line);
        });
        h.join().unwrap();
    }
}
