//! Real-time scheduling for the control thread: SCHED_FIFO and pinning to one CPU, where the
//! OS allows it (root, `CAP_SYS_NICE`, or an `rtprio` limit), with a clear line when it does
//! not. The loop runs correctly either way; only its timing figures differ.
//!
//! The only `unsafe` of the station: two system calls on the calling thread, with plain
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
