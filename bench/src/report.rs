//! What the latency benches share: percentile formatting, HdrHistogram
//! percentile plots, and CPU time of processes.

use hdrhistogram::Histogram;
use std::collections::BTreeMap;
use tandem_pipeline::latency::PercentileTable;

/// Microseconds with one decimal, from nanoseconds.
pub fn us(ns: u64) -> String {
    format!("{:.1}", ns as f64 / 1000.0)
}

/// `p50 | p99 | p99.9 | p99.99 | max` in µs.
pub fn percentile_cells(t: &PercentileTable) -> String {
    format!(
        "{} | {} | {} | {} | {}",
        us(t.p50),
        us(t.p99),
        us(t.p999),
        us(t.p9999),
        us(t.max)
    )
}

/// True when the table's percentiles never decrease.
#[cfg(test)]
pub fn monotonic(t: &PercentileTable) -> bool {
    t.p50 <= t.p90 && t.p90 <= t.p99 && t.p99 <= t.p999 && t.p999 <= t.p9999 && t.p9999 <= t.max
}

pub fn new_histogram() -> Histogram<u64> {
    Histogram::new_with_bounds(1, 60_000_000_000, 3).expect("static bounds are valid")
}

pub use tandem_launcher::plots::percentile_png;

/// The first three fields of `/proc/loadavg` (1, 5, 15 minutes).
pub fn loadavg() -> String {
    std::fs::read_to_string("/proc/loadavg")
        .map(|s| s.split_whitespace().take(3).collect::<Vec<_>>().join(" "))
        .unwrap_or_else(|_| "?".into())
}

pub use tandem_pipeline::process::self_cpu_ns;

/// One line of `/proc/<pid>/stat`: parent pid and user+system clock ticks.
#[derive(Clone, Debug, PartialEq)]
pub struct ProcStat {
    pub ppid: u32,
    pub ticks: u64,
}

/// Parses `/proc/<pid>/stat` (the command name may hold spaces and
/// parentheses, so fields are counted after the last `)`).
pub fn parse_stat(line: &str) -> Option<ProcStat> {
    let rest = &line[line.rfind(')')? + 1..];
    let f: Vec<&str> = rest.split_whitespace().collect();
    // After the name: state(3) ppid(4) ... utime(14) stime(15).
    let ppid = f.get(1)?.parse().ok()?;
    let utime: u64 = f.get(11)?.parse().ok()?;
    let stime: u64 = f.get(12)?.parse().ok()?;
    Some(ProcStat {
        ppid,
        ticks: utime + stime,
    })
}

pub fn clock_ticks_per_s() -> f64 {
    // SAFETY: sysconf reads a system constant.
    let t = unsafe { libc::sysconf(libc::_SC_CLK_TCK) };
    if t > 0 {
        t as f64
    } else {
        100.0
    }
}

/// The executable's file name from `/proc/<pid>/cmdline` (the `comm` field
/// is cut at 15 bytes: `tandem-percepti`).
fn exe_name(pid: u32) -> Option<String> {
    let raw = std::fs::read(format!("/proc/{pid}/cmdline")).ok()?;
    let argv0 = raw.split(|&b| b == 0).next()?;
    let s = String::from_utf8_lossy(argv0);
    Some(s.rsplit('/').next().unwrap_or(&s).to_string())
}

#[derive(Clone, Debug)]
struct Seen {
    name: String,
    first_s: f64,
    last_s: f64,
    ticks: u64,
}

/// Follows a process and all its descendants by polling `/proc`, keeping
/// the last CPU ticks seen of each (a process's final ≤ one poll interval
/// is missed, since it is reaped by its parent, not by us).
pub struct CpuTracker {
    root: u32,
    t0: std::time::Instant,
    seen: BTreeMap<u32, Seen>,
}

/// CPU of the processes of one executable name over a run.
#[derive(Clone, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct ProcCpu {
    pub name: String,
    pub pids: Vec<u32>,
    pub cpu_s: f64,
    /// CPU seconds per wall second they were seen alive, percent of one
    /// core.
    pub cpu_percent: f64,
}

impl CpuTracker {
    pub fn new(root: u32) -> Self {
        Self {
            root,
            t0: std::time::Instant::now(),
            seen: BTreeMap::new(),
        }
    }

    pub fn poll(&mut self) {
        let now = self.t0.elapsed().as_secs_f64();
        let Ok(entries) = std::fs::read_dir("/proc") else {
            return;
        };
        let mut stats: Vec<(u32, ProcStat)> = Vec::new();
        for e in entries.flatten() {
            let Some(pid) = e.file_name().to_str().and_then(|s| s.parse::<u32>().ok()) else {
                continue;
            };
            if let Some(st) = std::fs::read_to_string(format!("/proc/{pid}/stat"))
                .ok()
                .and_then(|l| parse_stat(&l))
            {
                stats.push((pid, st));
            }
        }
        let mut family = vec![self.root];
        let mut i = 0;
        while i < family.len() {
            let parent = family[i];
            family.extend(
                stats
                    .iter()
                    .filter(|(_, s)| s.ppid == parent)
                    .map(|(p, _)| *p),
            );
            i += 1;
        }
        for (pid, st) in stats.iter().filter(|(p, _)| family.contains(p)) {
            // The name is read on every poll: a child seen between fork and
            // exec still shows its parent's command line, and one seen while
            // exiting shows an empty one (CI once recorded the launcher as
            // "").
            let name = exe_name(*pid).filter(|n| !n.is_empty());
            match self.seen.get_mut(pid) {
                Some(s) => {
                    s.last_s = now;
                    s.ticks = s.ticks.max(st.ticks);
                    if let Some(name) = name {
                        s.name = name;
                    }
                }
                None => {
                    let Some(name) = name else { continue };
                    self.seen.insert(
                        *pid,
                        Seen {
                            name,
                            first_s: now,
                            last_s: now,
                            ticks: st.ticks,
                        },
                    );
                }
            }
        }
    }

    /// Every pid seen so far.
    pub fn pids(&self) -> Vec<u32> {
        self.seen.keys().copied().collect()
    }

    /// Per executable name: CPU seconds and percent of one core.
    pub fn summary(&self) -> Vec<ProcCpu> {
        let hz = clock_ticks_per_s();
        let mut by: BTreeMap<String, (Vec<u32>, f64, f64)> = BTreeMap::new();
        for (pid, s) in &self.seen {
            let e = by.entry(s.name.clone()).or_default();
            e.0.push(*pid);
            e.1 += s.ticks as f64 / hz;
            e.2 += (s.last_s - s.first_s).max(0.0);
        }
        by.into_iter()
            .map(|(name, (pids, cpu_s, alive_s))| ProcCpu {
                name,
                pids,
                cpu_s,
                cpu_percent: if alive_s > 0.0 {
                    100.0 * cpu_s / alive_s
                } else {
                    0.0
                },
            })
            .collect()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn proc_stat_lines_with_odd_names_parse() {
        let line = "4242 (tandem (x) y) S 17 4242 17 0 -1 4194560 100 0 0 0 250 31 0 0 20 0 1 0 555 1000 10 18446744073709551615";
        let s = parse_stat(line).unwrap();
        assert_eq!(s.ppid, 17);
        assert_eq!(s.ticks, 281);
        assert!(parse_stat("garbage").is_none());
    }

    #[test]
    fn the_tracker_sees_a_spinning_grandchild() {
        // sh -> sh -> busy loop: the tracker must follow the whole family.
        let mut child = std::process::Command::new("/bin/sh")
            .args([
                "-c",
                "/bin/sh -c 'i=0; while [ $i -lt 400000 ]; do i=$((i+1)); done'; exit 0",
            ])
            .spawn()
            .unwrap();
        let mut t = CpuTracker::new(child.id());
        while child.try_wait().unwrap().is_none() {
            t.poll();
            std::thread::sleep(std::time::Duration::from_millis(20));
        }
        let s = t.summary();
        let sh = s.iter().find(|p| p.name == "sh").expect("sh seen");
        assert!(sh.pids.len() >= 2, "{s:?}");
        assert!(sh.cpu_s > 0.0, "{s:?}");
    }

    #[test]
    fn curves_rise_and_stop_at_the_sample_count() {
        let mut h = new_histogram();
        for v in 1..=1000u64 {
            h.record(v * 1000).unwrap();
        }
        let c = tandem_launcher::plots::percentile_curve(&h);
        assert!(c.windows(2).all(|w| w[0].0 < w[1].0 && w[0].1 <= w[1].1));
        assert!(c.last().unwrap().0 <= 1000.0);
        assert!((c.last().unwrap().1 - 1000.0).abs() < 2.0);
    }
}
