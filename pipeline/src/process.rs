//! Child processes for the launcher: spawn, watch, stop, restart with a
//! policy, and clean the iceoryx2 resources a dead process left behind.

use crate::ipc::{RunContext, Svc};
use iceoryx2::node::{NodeState, NodeView};
use iceoryx2::prelude::*;
use std::path::{Path, PathBuf};
use std::process::{Child, Command, ExitStatus, Stdio};
use std::time::{Duration, Instant};

#[derive(Debug, thiserror::Error)]
pub enum ProcessError {
    #[error("stage binary '{name}' not found; looked in: {looked}")]
    NotFound { name: String, looked: String },
    #[error("starting {name} ({path}): {source}")]
    Spawn {
        name: String,
        path: String,
        source: std::io::Error,
    },
}

/// Makes the child `cmd` starts die with the process that starts it: the
/// kernel sends it SIGTERM when the spawning thread ends, however that
/// ends (`kill -9` of the launcher included), so no stage keeps running
/// under `SCHED_FIFO` without its launcher. A stage stops on SIGTERM as on
/// Ctrl-C; the sim-driver brakes the robots to rest first. A parent that
/// died between fork and `prctl` is caught by comparing the parent pid.
/// The launcher spawns from its one thread, so "thread" is "process" here.
pub fn die_with_parent(cmd: &mut Command) {
    use std::os::unix::process::CommandExt;
    // SAFETY: getpid before the fork; in the child only async-signal-safe
    // syscalls (prctl, getppid, kill) run before exec.
    let parent = unsafe { libc::getpid() };
    unsafe {
        cmd.pre_exec(move || {
            if libc::prctl(libc::PR_SET_PDEATHSIG, libc::SIGTERM) != 0 {
                return Err(std::io::Error::last_os_error());
            }
            if libc::getppid() != parent {
                libc::kill(libc::getpid(), libc::SIGTERM);
            }
            Ok(())
        });
    }
}

/// Finds a sibling binary of the running executable, then on `PATH`.
pub fn find_binary(name: &str) -> Result<PathBuf, ProcessError> {
    let mut looked = Vec::new();
    if let Ok(exe) = std::env::current_exe() {
        if let Some(dir) = exe.parent() {
            for d in [Some(dir), dir.parent()].into_iter().flatten() {
                let p = d.join(name);
                looked.push(d.display().to_string());
                if p.is_file() {
                    return Ok(p);
                }
            }
        }
    }
    if let Some(path) = std::env::var_os("PATH") {
        for d in std::env::split_paths(&path) {
            let p = d.join(name);
            if p.is_file() {
                return Ok(p);
            }
            looked.push(d.display().to_string());
        }
    }
    Err(ProcessError::NotFound {
        name: name.to_string(),
        looked: looked.join(", "),
    })
}

/// Restart policy of a supervised child.
#[derive(Clone, Copy, Debug)]
pub struct RestartPolicy {
    pub max_restarts: u32,
    /// First backoff; doubles per restart within `window`.
    pub backoff: Duration,
    pub max_backoff: Duration,
}

impl Default for RestartPolicy {
    fn default() -> Self {
        Self {
            max_restarts: 20,
            backoff: Duration::from_millis(50),
            max_backoff: Duration::from_secs(2),
        }
    }
}

/// One supervised process.
pub struct Supervised {
    pub name: String,
    pub path: PathBuf,
    pub args: Vec<String>,
    pub child: Option<Child>,
    pub restarts: u32,
    pub started: Instant,
    pub epoch: u32,
    /// Set while a restart is scheduled.
    pub restart_at: Option<Instant>,
    pub log: Option<PathBuf>,
    /// CPUs the process runs on (`affinity::pin_child`); empty: any.
    pub cpus: Vec<u32>,
}

impl Supervised {
    pub fn new(name: &str, path: PathBuf, args: Vec<String>, log: Option<PathBuf>) -> Self {
        Self {
            name: name.to_string(),
            path,
            args,
            child: None,
            restarts: 0,
            started: Instant::now(),
            epoch: 0,
            restart_at: None,
            log,
            cpus: Vec::new(),
        }
    }

    pub fn spawn(&mut self, extra: &[String]) -> Result<u32, ProcessError> {
        let mut cmd = Command::new(&self.path);
        cmd.args(&self.args).args(extra).stdin(Stdio::null());
        die_with_parent(&mut cmd);
        if !self.cpus.is_empty() {
            crate::affinity::pin_child(&mut cmd, &self.cpus);
        }
        if let Some(log) = &self.log {
            if let Ok(f) = std::fs::OpenOptions::new()
                .create(true)
                .append(true)
                .open(log)
            {
                if let Ok(f2) = f.try_clone() {
                    cmd.stdout(f).stderr(f2);
                }
            }
        }
        let child = cmd.spawn().map_err(|source| ProcessError::Spawn {
            name: self.name.clone(),
            path: self.path.display().to_string(),
            source,
        })?;
        let pid = child.id();
        self.child = Some(child);
        self.started = Instant::now();
        Ok(pid)
    }

    pub fn pid(&self) -> Option<u32> {
        self.child.as_ref().map(|c| c.id())
    }

    /// `Some(status)` once the child exited (reaped).
    pub fn poll_exit(&mut self) -> Option<ExitStatus> {
        let c = self.child.as_mut()?;
        match c.try_wait() {
            Ok(Some(s)) => {
                self.child = None;
                Some(s)
            }
            _ => None,
        }
    }

    pub fn signal(&self, sig: i32) {
        if let Some(pid) = self.pid() {
            // SAFETY: kill on a pid we spawned and have not reaped.
            unsafe { libc::kill(pid as i32, sig) };
        }
    }

    /// SIGTERM, then SIGKILL after `grace`; reaps the child.
    pub fn stop(&mut self, grace: Duration) -> Option<ExitStatus> {
        self.signal(libc::SIGTERM);
        let t0 = Instant::now();
        while t0.elapsed() < grace {
            if let Some(s) = self.poll_exit() {
                return Some(s);
            }
            std::thread::sleep(Duration::from_millis(5));
        }
        self.signal(libc::SIGKILL);
        let c = self.child.as_mut()?;
        let s = c.wait().ok();
        self.child = None;
        s
    }

    /// Next backoff for the restart policy; `None` when exhausted.
    pub fn schedule_restart(&mut self, policy: &RestartPolicy) -> Option<Duration> {
        if self.restarts >= policy.max_restarts {
            return None;
        }
        let factor = 1u32 << self.restarts.min(6);
        let d = (policy.backoff * factor).min(policy.max_backoff);
        self.restarts += 1;
        self.restart_at = Some(Instant::now() + d);
        Some(d)
    }
}

/// Describes an exit for logs: `exit code 3` or `killed by signal 9`.
pub fn describe_exit(s: &ExitStatus) -> String {
    use std::os::unix::process::ExitStatusExt;
    match (s.code(), s.signal()) {
        (Some(c), _) => format!("exit code {c}"),
        (None, Some(sig)) => format!("killed by signal {sig}"),
        _ => "unknown exit".to_string(),
    }
}

/// A dead node found and cleaned.
#[derive(Clone, Debug, PartialEq)]
pub struct CleanedNode {
    pub name: String,
    pub pid: i32,
}

/// Finds nodes of this run whose process died and removes their stale
/// resources (iceoryx2 dead-node detection). Returns what was cleaned.
pub fn clean_dead_nodes(ctx: &RunContext) -> Vec<CleanedNode> {
    let mut dead = Vec::new();
    let _ = Node::<Svc>::list(&ctx.config, |state| {
        if let NodeState::Dead(view) = state {
            let (name, pid) = match view.details() {
                Some(d) => (d.name().as_str().to_string(), d.process_id().value()),
                None => ("<unnamed>".to_string(), -1),
            };
            dead.push((view, name, pid));
        }
        CallbackProgression::Continue
    });
    let mut cleaned = Vec::new();
    for (view, name, pid) in dead {
        if view.try_remove_stale_resources().is_ok() {
            cleaned.push(CleanedNode { name, pid });
        }
    }
    cleaned
}

/// Alive nodes of this run: `(name, pid)`.
pub fn alive_nodes(ctx: &RunContext) -> Vec<(String, i32)> {
    let mut out = Vec::new();
    let _ = Node::<Svc>::list(&ctx.config, |state| {
        if let NodeState::Alive(view) = state {
            if let Some(d) = view.details() {
                out.push((d.name().as_str().to_string(), d.process_id().value()));
            }
        }
        CallbackProgression::Continue
    });
    out
}

/// This process's user+system CPU time (all its threads), nanoseconds.
pub fn self_cpu_ns() -> u64 {
    // SAFETY: rusage is plain data that getrusage fills.
    let mut ru: libc::rusage = unsafe { std::mem::zeroed() };
    // SAFETY: RUSAGE_SELF with a struct we own.
    unsafe { libc::getrusage(libc::RUSAGE_SELF, &mut ru) };
    let ns = |t: libc::timeval| t.tv_sec as u64 * 1_000_000_000 + t.tv_usec as u64 * 1000;
    ns(ru.ru_utime) + ns(ru.ru_stime)
}

/// The calling thread's CPU time, nanoseconds (CLOCK_THREAD_CPUTIME_ID).
pub fn thread_cpu_ns() -> u64 {
    crate::clock::clock_ns(libc::CLOCK_THREAD_CPUTIME_ID)
}

/// True when a process with this pid exists.
pub fn pid_alive(pid: i32) -> bool {
    // SAFETY: signal 0 only checks for existence.
    pid > 0 && unsafe { libc::kill(pid, 0) } == 0
}

/// Shared memory one run needs, bytes: the services of a run measured at
/// 18.8 MiB (apparent size of its `/dev/shm` files, realtime nominal with
/// the recorder; the `Forecast` segment of 14 slots of 1.31 MB is 18.4 of
/// it), doubled for a swap's second publisher and rounded up.
pub const RUN_SHM_BYTES: u64 = 40 << 20;

/// Why shared memory cannot host a run.
#[derive(Debug, thiserror::Error, PartialEq)]
pub enum ShmError {
    #[error("{dir} does not exist or is not a directory: iceoryx2 needs a tmpfs there (mount -t tmpfs tmpfs {dir})")]
    Missing { dir: String },
    #[error("{dir} is not writable by this user: iceoryx2 creates its shared memory there")]
    NotWritable { dir: String },
    #[error("{dir} has {free_mib:.1} MiB free, a run needs about {need_mib:.1} MiB of shared memory: free some (leftovers of other programs?) or enlarge it (mount -o remount,size=256m {dir})")]
    Full {
        dir: String,
        free_mib: f64,
        need_mib: f64,
    },
}

/// Checks before a run starts that `dir` (`/dev/shm`) exists, is writable
/// and has `need` bytes free, so a full or missing shared-memory mount is
/// one clear message instead of every stage failing to create its services.
pub fn check_shm(dir: &Path, need: u64) -> Result<(), ShmError> {
    let name = dir.display().to_string();
    if !dir.is_dir() {
        return Err(ShmError::Missing { dir: name });
    }
    let c = std::ffi::CString::new(dir.as_os_str().as_encoded_bytes())
        .map_err(|_| ShmError::Missing { dir: name.clone() })?;
    // SAFETY: `c` is a valid NUL-terminated path for the duration of both calls.
    if unsafe { libc::access(c.as_ptr(), libc::W_OK) } != 0 {
        return Err(ShmError::NotWritable { dir: name });
    }
    let mut st: libc::statvfs = unsafe { std::mem::zeroed() };
    // SAFETY: as above; `st` is a valid out-pointer.
    if unsafe { libc::statvfs(c.as_ptr(), &mut st) } != 0 {
        return Err(ShmError::Missing { dir: name });
    }
    let free = st.f_bavail as u64 * st.f_frsize as u64;
    if free < need {
        return Err(ShmError::Full {
            dir: name,
            free_mib: free as f64 / (1 << 20) as f64,
            need_mib: need as f64 / (1 << 20) as f64,
        });
    }
    Ok(())
}

/// Removes leftover shared-memory files of a run whose processes are all
/// gone (e.g. after `kill -9` of the whole run). Returns the files removed.
pub fn remove_run_leftovers(run_id: &str) -> Vec<PathBuf> {
    let prefix = RunContext::prefix_of(run_id);
    let mut removed = Vec::new();
    for dir in [Path::new("/dev/shm"), Path::new("/tmp/iceoryx2")] {
        remove_matching(dir, &prefix, &mut removed);
    }
    removed
}

fn remove_matching(dir: &Path, prefix: &str, removed: &mut Vec<PathBuf>) {
    let Ok(entries) = std::fs::read_dir(dir) else {
        return;
    };
    for e in entries.flatten() {
        let p = e.path();
        let name = e.file_name().to_string_lossy().to_string();
        if p.is_dir() {
            remove_matching(&p, prefix, removed);
        } else if name.starts_with(prefix) && std::fs::remove_file(&p).is_ok() {
            removed.push(p);
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn shared_memory_that_is_missing_or_too_small_is_refused_with_the_reason() {
        let e = check_shm(Path::new("/no/such/shm"), RUN_SHM_BYTES).unwrap_err();
        assert!(matches!(e, ShmError::Missing { .. }), "{e}");
        assert!(e.to_string().contains("mount -t tmpfs"), "{e}");
        // A file is not a mount point either.
        let f = std::env::temp_dir().join(format!("tandem-shm-file-{}", std::process::id()));
        std::fs::write(&f, b"x").unwrap();
        assert!(matches!(check_shm(&f, 1), Err(ShmError::Missing { .. })));
        std::fs::remove_file(&f).unwrap();
        // Full: more than any filesystem here has free.
        let e = check_shm(&std::env::temp_dir(), u64::MAX / 2).unwrap_err();
        match &e {
            ShmError::Full {
                free_mib, need_mib, ..
            } => {
                assert!(free_mib < need_mib, "{e}")
            }
            other => panic!("{other}"),
        }
        assert!(e.to_string().contains("MiB free"), "{e}");
        // /dev/shm on this machine has room for a run.
        check_shm(Path::new("/dev/shm"), RUN_SHM_BYTES).unwrap();
    }

    #[test]
    fn a_missing_binary_names_where_it_looked() {
        let e = find_binary("tandem-no-such-binary")
            .unwrap_err()
            .to_string();
        assert!(e.contains("tandem-no-such-binary"), "{e}");
        assert!(e.contains("looked in"), "{e}");
    }

    #[test]
    fn children_are_spawned_watched_and_restarted_with_backoff() {
        let mut s = Supervised::new(
            "sleeper",
            PathBuf::from("/bin/sh"),
            vec!["-c".into(), "exit 3".into()],
            None,
        );
        s.spawn(&[]).unwrap();
        let t0 = Instant::now();
        let status = loop {
            if let Some(st) = s.poll_exit() {
                break st;
            }
            assert!(t0.elapsed() < Duration::from_secs(10));
            std::thread::sleep(Duration::from_millis(5));
        };
        assert_eq!(describe_exit(&status), "exit code 3");
        let p = RestartPolicy {
            max_restarts: 2,
            backoff: Duration::from_millis(10),
            max_backoff: Duration::from_millis(15),
        };
        assert_eq!(s.schedule_restart(&p), Some(Duration::from_millis(10)));
        assert_eq!(s.schedule_restart(&p), Some(Duration::from_millis(15)));
        assert_eq!(s.schedule_restart(&p), None);
    }

    #[test]
    fn stop_kills_a_child_that_ignores_sigterm() {
        let mut s = Supervised::new(
            "stubborn",
            PathBuf::from("/bin/sh"),
            vec!["-c".into(), "trap '' TERM; sleep 30".into()],
            None,
        );
        s.spawn(&[]).unwrap();
        std::thread::sleep(Duration::from_millis(50));
        let st = s.stop(Duration::from_millis(100)).unwrap();
        assert!(
            describe_exit(&st).contains("signal 9"),
            "{}",
            describe_exit(&st)
        );
    }
}
