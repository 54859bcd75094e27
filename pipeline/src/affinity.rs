//! CPU affinity: which CPUs this process may run on, pinning a thread or a
//! child process, and a claim on one CPU that concurrent runs share out.
//!
//! A lockstep run is a chain: each frame passes sim-driver → perception →
//! prediction → planner (and supervisor) → sim-driver, one process at a
//! time. On this VM a process woken on the other vCPU, which halted when it
//! went idle, takes 35-45 µs to run; on the vCPU that just handed over, 4-5
//! µs (`shared/notes`, iceoryx2 0.10). So the launcher runs a lockstep
//! chain on one claimed CPU (`[pipeline] lockstep_pin`) and its recorder
//! on the others. The claim is an exclusive `flock` on a file per CPU, so
//! two lockstep runs at once (tests, a soak beside an eval) take different
//! CPUs, and a run that finds every CPU claimed runs unpinned. The kernel
//! drops the lock when the launcher exits, however it exits.

use std::fs::File;
use std::os::fd::AsRawFd;
use std::path::Path;
use std::process::Command;

/// The CPUs the calling thread may run on, in increasing order.
pub fn allowed_cpus() -> std::io::Result<Vec<u32>> {
    // SAFETY: `set` is a plain bitmask we own; sched_getaffinity fills it.
    unsafe {
        let mut set: libc::cpu_set_t = std::mem::zeroed();
        if libc::sched_getaffinity(0, std::mem::size_of::<libc::cpu_set_t>(), &mut set) != 0 {
            return Err(std::io::Error::last_os_error());
        }
        Ok((0..libc::CPU_SETSIZE as usize)
            .filter(|&c| libc::CPU_ISSET(c, &set))
            .map(|c| c as u32)
            .collect())
    }
}

fn cpu_set(cpus: &[u32]) -> libc::cpu_set_t {
    // SAFETY: cpu_set_t is plain data; CPU_SET writes bits within it.
    unsafe {
        let mut set: libc::cpu_set_t = std::mem::zeroed();
        for &c in cpus {
            if (c as usize) < libc::CPU_SETSIZE as usize {
                libc::CPU_SET(c as usize, &mut set);
            }
        }
        set
    }
}

/// Pins the calling thread to `cpus`.
pub fn pin_thread(cpus: &[u32]) -> std::io::Result<()> {
    let set = cpu_set(cpus);
    // SAFETY: a valid set of our own, applied to the calling thread.
    if unsafe { libc::sched_setaffinity(0, std::mem::size_of::<libc::cpu_set_t>(), &set) } != 0 {
        return Err(std::io::Error::last_os_error());
    }
    Ok(())
}

/// Moves every thread of the running process `pid` onto `cpus`.
pub fn pin_process(pid: u32, cpus: &[u32]) -> std::io::Result<()> {
    let set = cpu_set(cpus);
    for task in std::fs::read_dir(format!("/proc/{pid}/task"))? {
        let Some(tid) = task?
            .file_name()
            .to_str()
            .and_then(|t| t.parse::<i32>().ok())
        else {
            continue;
        };
        // SAFETY: a valid set of our own, applied to a thread of our child.
        if unsafe { libc::sched_setaffinity(tid, std::mem::size_of::<libc::cpu_set_t>(), &set) }
            != 0
        {
            return Err(std::io::Error::last_os_error());
        }
    }
    Ok(())
}

/// Makes the child `cmd` starts run on `cpus` only, from before its exec.
pub fn pin_child(cmd: &mut Command, cpus: &[u32]) {
    use std::os::unix::process::CommandExt;
    let set = cpu_set(cpus);
    // SAFETY: the set is computed before the fork; in the child only the
    // async-signal-safe sched_setaffinity runs before exec.
    unsafe {
        cmd.pre_exec(move || {
            if libc::sched_setaffinity(0, std::mem::size_of::<libc::cpu_set_t>(), &set) != 0 {
                return Err(std::io::Error::last_os_error());
            }
            Ok(())
        });
    }
}

/// An exclusive claim on one CPU, held while this value lives.
#[derive(Debug)]
pub struct CpuClaim {
    pub cpu: u32,
    _lock: File,
}

impl CpuClaim {
    /// Claims the first of `candidates` no other process claims, through
    /// lock files `cpu-<n>.lock` in `dir`; `None` when all are claimed.
    pub fn take(dir: &Path, candidates: &[u32]) -> std::io::Result<Option<CpuClaim>> {
        std::fs::create_dir_all(dir)?;
        for &cpu in candidates {
            let file = std::fs::OpenOptions::new()
                .create(true)
                .truncate(false)
                .write(true)
                .open(dir.join(format!("cpu-{cpu}.lock")))?;
            // SAFETY: flock on a descriptor we own.
            if unsafe { libc::flock(file.as_raw_fd(), libc::LOCK_EX | libc::LOCK_NB) } == 0 {
                return Ok(Some(CpuClaim { cpu, _lock: file }));
            }
        }
        Ok(None)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn two_claims_take_two_cpus_and_a_dropped_claim_frees_its_cpu() {
        let dir = std::env::temp_dir().join(format!("tandem-cpu-claims-{}", std::process::id()));
        let a = CpuClaim::take(&dir, &[1, 0])
            .unwrap()
            .expect("CPU 1 is free");
        let b = CpuClaim::take(&dir, &[1, 0])
            .unwrap()
            .expect("CPU 0 is free");
        assert_eq!((a.cpu, b.cpu), (1, 0));
        assert!(CpuClaim::take(&dir, &[1, 0]).unwrap().is_none());
        drop(a);
        let c = CpuClaim::take(&dir, &[1, 0])
            .unwrap()
            .expect("CPU 1 was freed");
        assert_eq!(c.cpu, 1);
        drop((b, c));
        let _ = std::fs::remove_dir_all(&dir);
    }

    #[test]
    fn a_running_child_moved_to_one_cpu_runs_there() {
        let cpus = allowed_cpus().unwrap();
        let first = cpus[0];
        let mut child = Command::new("sleep").arg("5").spawn().unwrap();
        pin_process(child.id(), &[first]).unwrap();
        let status = std::fs::read_to_string(format!("/proc/{}/status", child.id())).unwrap();
        let _ = child.kill();
        let _ = child.wait();
        let line = status
            .lines()
            .find(|l| l.starts_with("Cpus_allowed_list"))
            .unwrap();
        assert_eq!(
            line.split_whitespace().last(),
            Some(first.to_string().as_str()),
            "{line}"
        );
    }

    #[test]
    fn a_child_pinned_to_one_cpu_runs_there() {
        let cpus = allowed_cpus().unwrap();
        let last = *cpus.last().unwrap();
        let mut cmd = Command::new("grep");
        cmd.args(["Cpus_allowed_list", "/proc/self/status"]);
        pin_child(&mut cmd, &[last]);
        let out = cmd.output().unwrap();
        let text = String::from_utf8_lossy(&out.stdout);
        assert_eq!(
            text.split_whitespace().last(),
            Some(last.to_string().as_str()),
            "{text}"
        );
    }
}
