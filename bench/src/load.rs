//! Background CPU load for the loaded e2e runs.
//!
//! `procs` child processes (default 2, one per core of this machine), each
//! pinned to core `i % ncpu` and running a duty cycle: busy (a spin loop)
//! for `duty` of every `period_ms`, asleep for the rest. At the default
//! duty 0.5 and period 10 ms each core has 5 ms of competing work every
//! 10 ms at normal priority, like a second application sharing the robot's
//! computer. The bench starts the load before the run and stops (SIGKILL,
//! reaped) after it; each spinner also dies with its parent
//! (`PR_SET_PDEATHSIG`) and after `max_s` at the latest.

use crate::child::SelfCommand;
use anyhow::{bail, Context, Result};
use serde::{Deserialize, Serialize};
use std::process::{Child, Stdio};
use std::time::Instant;
use tandem_pipeline::clock::sleep_until_ns;
use tandem_pipeline::monotonic_ns;

/// Arguments of one spinner process.
#[derive(clap::Args, Debug, Clone)]
pub struct SpinArgs {
    /// Fraction of each period spent spinning, 0..=1.
    #[arg(long, default_value_t = 0.5)]
    pub duty: f64,
    /// Period of the duty cycle, milliseconds.
    #[arg(long, default_value_t = 10.0)]
    pub period_ms: f64,
    /// Core to pin to (none when absent or not present).
    #[arg(long)]
    pub cpu: Option<usize>,
    /// Exit after this many seconds whatever happens.
    #[arg(long, default_value_t = 3600.0)]
    pub max_s: f64,
}

/// How the load is configured, as reported next to the results.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct LoadSpec {
    pub procs: usize,
    pub duty: f64,
    pub period_ms: f64,
}

impl Default for LoadSpec {
    fn default() -> Self {
        Self {
            procs: 2,
            duty: 0.5,
            period_ms: 10.0,
        }
    }
}

impl LoadSpec {
    pub fn validate(&self) -> Result<()> {
        if self.procs == 0 || self.procs > 64 {
            bail!("load procs must be 1..=64, got {}", self.procs);
        }
        if !(self.duty.is_finite() && (0.0..=1.0).contains(&self.duty)) {
            bail!("load duty must be within 0..=1, got {}", self.duty);
        }
        if !(self.period_ms.is_finite() && (0.1..=1000.0).contains(&self.period_ms)) {
            bail!("load period must be 0.1..=1000 ms, got {}", self.period_ms);
        }
        Ok(())
    }
}

/// What the load actually used.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct LoadReport {
    /// CPU time of each spinner per second of its wall time, percent of
    /// one core.
    pub cpu_percent: Vec<f64>,
    pub wall_s: f64,
}

/// Running load processes; stopped on [`Load::stop`] or drop.
pub struct Load {
    children: Vec<Child>,
    started: Instant,
}

impl Load {
    pub fn start(cmd: &SelfCommand, spec: &LoadSpec, max_s: f64) -> Result<Load> {
        spec.validate()?;
        let ncpu = online_cpus();
        let mut children = Vec::new();
        for i in 0..spec.procs {
            let args: Vec<String> = [
                "load-spin".to_string(),
                "--duty".into(),
                spec.duty.to_string(),
                "--period-ms".into(),
                spec.period_ms.to_string(),
                "--cpu".into(),
                (i % ncpu).to_string(),
                "--max-s".into(),
                max_s.to_string(),
            ]
            .into();
            let child = cmd
                .command(&args)
                .stdin(Stdio::null())
                .stdout(Stdio::null())
                .spawn()
                .context("starting a load process")?;
            children.push(child);
        }
        Ok(Load {
            children,
            started: Instant::now(),
        })
    }

    #[cfg(test)]
    pub fn pids(&self) -> Vec<u32> {
        self.children.iter().map(|c| c.id()).collect()
    }

    /// Kills and reaps the spinners; returns the CPU each used.
    pub fn stop(mut self) -> LoadReport {
        let wall_s = self.started.elapsed().as_secs_f64();
        let mut cpu_percent = Vec::new();
        for c in self.children.drain(..) {
            let cpu_s = kill_and_reap(c).unwrap_or(0.0);
            cpu_percent.push(100.0 * cpu_s / wall_s.max(1e-9));
        }
        LoadReport {
            cpu_percent,
            wall_s,
        }
    }
}

impl Drop for Load {
    fn drop(&mut self) {
        for c in self.children.drain(..) {
            let _ = kill_and_reap(c);
        }
    }
}

/// SIGKILL then `wait4`; returns the child's user+system CPU seconds.
pub fn kill_and_reap(mut c: Child) -> Option<f64> {
    let _ = c.kill();
    reap_with_rusage(c.id())
}

/// Waits for a child with `wait4` and returns its user+system CPU seconds.
pub fn reap_with_rusage(pid: u32) -> Option<f64> {
    let mut status = 0;
    // SAFETY: rusage is plain data that wait4 fills.
    let mut ru: libc::rusage = unsafe { std::mem::zeroed() };
    // SAFETY: waiting on a pid we spawned and have not reaped.
    let r = unsafe { libc::wait4(pid as i32, &mut status, 0, &mut ru) };
    (r == pid as i32).then(|| timeval_s(ru.ru_utime) + timeval_s(ru.ru_stime))
}

pub fn timeval_s(t: libc::timeval) -> f64 {
    t.tv_sec as f64 + t.tv_usec as f64 * 1e-6
}

pub fn online_cpus() -> usize {
    // SAFETY: sysconf reads a system constant.
    let n = unsafe { libc::sysconf(libc::_SC_NPROCESSORS_ONLN) };
    if n > 0 {
        n as usize
    } else {
        1
    }
}

/// The spinner itself (child side): duty-cycled busy loop until killed.
pub fn spin(a: &SpinArgs) -> Result<()> {
    let spec = LoadSpec {
        procs: 1,
        duty: a.duty,
        period_ms: a.period_ms,
    };
    spec.validate()?;
    if let Some(cpu) = a.cpu.filter(|&c| c < online_cpus()) {
        // SAFETY: cpu_set_t is plain data; sched_setaffinity(0) pins this
        // process only.
        unsafe {
            let mut set: libc::cpu_set_t = std::mem::zeroed();
            libc::CPU_SET(cpu, &mut set);
            libc::sched_setaffinity(0, std::mem::size_of::<libc::cpu_set_t>(), &set);
        }
    }
    let period_ns = (a.period_ms * 1e6) as u64;
    let busy_ns = (a.duty * period_ns as f64) as u64;
    let end = monotonic_ns() + (a.max_s.max(0.0) * 1e9) as u64;
    let mut t = monotonic_ns();
    let mut x = 0u64;
    while t < end {
        while monotonic_ns() < t + busy_ns {
            // Real work the compiler cannot remove, not only `spin_loop`.
            for _ in 0..64 {
                x = std::hint::black_box(x.wrapping_mul(6364136223846793005).wrapping_add(1));
            }
        }
        t += period_ns;
        if busy_ns < period_ns {
            sleep_until_ns(t);
        }
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::time::Duration;

    #[test]
    fn bad_load_specs_are_refused() {
        for spec in [
            LoadSpec {
                procs: 0,
                ..LoadSpec::default()
            },
            LoadSpec {
                duty: 1.5,
                ..LoadSpec::default()
            },
            LoadSpec {
                duty: f64::NAN,
                ..LoadSpec::default()
            },
            LoadSpec {
                period_ms: 0.0,
                ..LoadSpec::default()
            },
        ] {
            assert!(spec.validate().is_err(), "{spec:?}");
        }
        assert!(LoadSpec::default().validate().is_ok());
    }

    #[test]
    fn the_load_uses_cpu_and_is_gone_after_stop() {
        let spec = LoadSpec {
            procs: 2,
            duty: 0.5,
            period_ms: 10.0,
        };
        let load = Load::start(&SelfCommand::for_tests(), &spec, 30.0).unwrap();
        let pids = load.pids();
        assert_eq!(pids.len(), 2);
        std::thread::sleep(Duration::from_millis(800));
        let report = load.stop();
        assert_eq!(report.cpu_percent.len(), 2);
        // The spinners did run (the harness start-up alone uses little).
        assert!(report.cpu_percent.iter().all(|&c| c > 5.0), "{report:?}");
        // A 0.5 duty cycle cannot use more than one core each.
        assert!(report.cpu_percent.iter().all(|&c| c <= 100.0), "{report:?}");
        for pid in pids {
            assert!(!tandem_pipeline::process::pid_alive(pid as i32), "{pid}");
        }
    }
}
