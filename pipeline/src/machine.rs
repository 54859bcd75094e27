//! The machine stall probe: one `SCHED_FIFO` thread per CPU, above every
//! stage, that wakes on an absolute period and records how late it woke.
//! A late wake-up of a thread that nothing in user space can preempt means
//! the CPU itself was unavailable: the hypervisor did not run the vCPU, or
//! the kernel ran a non-preemptible section (this VM's kernel is
//! `PREEMPT_NONE`). On this VM both vCPUs stop together for 10–26 ms a few
//! times a minute even when idle, which no process inside can meet a 20 ms
//! deadline through; the sim-driver uses the probe to tell such late
//! commands from late commands of the pipeline's own making.
//!
//! The probe allocates nothing after start: stalls go into a fixed ring of
//! atomics that the sim-driver reads when (rarely) a command is late.

use std::sync::atomic::{AtomicBool, AtomicU64, AtomicUsize, Ordering};
use std::sync::Arc;
use std::thread::JoinHandle;

/// One interval in which a CPU did not run the probe.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Stall {
    /// When the probe should have woken (CLOCK_MONOTONIC ns). The stall
    /// began at or before this, no earlier than the previous wake-up.
    pub from_ns: u64,
    /// When it did wake.
    pub to_ns: u64,
    pub cpu: u32,
}

impl Stall {
    pub fn len_ns(&self) -> u64 {
        self.to_ns.saturating_sub(self.from_ns)
    }
}

/// Counts over a run.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct StallStats {
    pub count: u64,
    pub max_ms: f64,
    pub total_ms: f64,
}

/// Turns the probe's wake-ups into stalls: a wake-up at least `threshold_ns`
/// after its target is one. Pure, so it is tested without a scheduler.
#[derive(Clone, Copy, Debug)]
pub struct Detector {
    pub threshold_ns: u64,
}

impl Detector {
    pub fn observe(&self, target_ns: u64, woke_ns: u64, cpu: u32) -> Option<Stall> {
        (woke_ns >= target_ns.saturating_add(self.threshold_ns)).then_some(Stall {
            from_ns: target_ns,
            to_ns: woke_ns,
            cpu,
        })
    }

    /// The next target after a wake-up: on the period grid, skipping the
    /// targets a stall swallowed.
    pub fn next_target(target_ns: u64, woke_ns: u64, period_ns: u64) -> u64 {
        let mut next = target_ns + period_ns;
        if next <= woke_ns {
            next += (woke_ns - next) / period_ns * period_ns + period_ns;
        }
        next
    }
}

const RING: usize = 1024;

/// Stalls of all probe threads, newest last; old entries are overwritten.
pub struct StallLog {
    slots: Vec<[AtomicU64; 3]>,
    next: AtomicUsize,
    count: AtomicU64,
    max_ns: AtomicU64,
    total_ns: AtomicU64,
}

impl Default for StallLog {
    fn default() -> Self {
        Self {
            slots: (0..RING)
                .map(|_| [AtomicU64::new(0), AtomicU64::new(0), AtomicU64::new(0)])
                .collect(),
            next: AtomicUsize::new(0),
            count: AtomicU64::new(0),
            max_ns: AtomicU64::new(0),
            total_ns: AtomicU64::new(0),
        }
    }
}

impl StallLog {
    pub fn record(&self, s: Stall) {
        let i = self.next.fetch_add(1, Ordering::Relaxed) % RING;
        let slot = &self.slots[i];
        // A reader sees an entry once its end is stored (last, Release).
        slot[2].store(0, Ordering::Release);
        slot[0].store(s.from_ns, Ordering::Relaxed);
        slot[1].store(u64::from(s.cpu), Ordering::Relaxed);
        slot[2].store(s.to_ns, Ordering::Release);
        self.count.fetch_add(1, Ordering::Relaxed);
        self.max_ns.fetch_max(s.len_ns(), Ordering::Relaxed);
        self.total_ns.fetch_add(s.len_ns(), Ordering::Relaxed);
    }

    /// The recorded stalls, in ring order (no allocation).
    fn entries(&self) -> impl Iterator<Item = Stall> + '_ {
        self.slots.iter().filter_map(|slot| {
            let end = slot[2].load(Ordering::Acquire);
            (end != 0).then(|| Stall {
                from_ns: slot[0].load(Ordering::Relaxed),
                to_ns: end,
                cpu: slot[1].load(Ordering::Relaxed) as u32,
            })
        })
    }

    /// The longest recorded stall that overlaps `[from_ns, to_ns]`.
    pub fn longest_overlapping(&self, from_ns: u64, to_ns: u64) -> Option<Stall> {
        self.entries()
            .filter(|s| s.from_ns <= to_ns && s.to_ns >= from_ns)
            .max_by_key(Stall::len_ns)
    }

    /// Every stall still in the ring (the newest `RING`), oldest first.
    pub fn all(&self) -> Vec<Stall> {
        let mut v: Vec<Stall> = self.entries().collect();
        v.sort_by_key(|s| s.from_ns);
        v
    }

    pub fn stats(&self) -> StallStats {
        StallStats {
            count: self.count.load(Ordering::Relaxed),
            max_ms: self.max_ns.load(Ordering::Relaxed) as f64 / 1e6,
            total_ms: self.total_ns.load(Ordering::Relaxed) as f64 / 1e6,
        }
    }
}

/// The running probe; stops its threads on drop.
pub struct StallProbe {
    pub log: Arc<StallLog>,
    stop: Arc<AtomicBool>,
    threads: Vec<JoinHandle<()>>,
    pub cpus: Vec<u32>,
}

impl StallProbe {
    /// Starts one thread per CPU this process may run on, pinned to it, at
    /// `SCHED_FIFO` `priority`, waking every `period_ns` and recording
    /// wake-ups at least `threshold_ns` late. Fails (starting nothing) if a
    /// thread cannot be pinned or prioritised: a probe that user space can
    /// preempt would measure the pipeline, not the machine.
    pub fn start(priority: u8, period_ns: u64, threshold_ns: u64) -> Result<Self, String> {
        let cpus = allowed_cpus()?;
        let log = Arc::new(StallLog::default());
        let stop = Arc::new(AtomicBool::new(false));
        let (tx, rx) = std::sync::mpsc::channel::<Result<(), String>>();
        let mut threads = Vec::new();
        for &cpu in &cpus {
            let (log, halt, tx) = (Arc::clone(&log), Arc::clone(&stop), tx.clone());
            let spawned = std::thread::Builder::new()
                .name(format!("stall-probe-{cpu}"))
                .spawn(move || {
                    let ready =
                        pin_to(cpu).and_then(|()| crate::runtime::realtime_priority(priority));
                    let ok = ready.is_ok();
                    let _ = tx.send(ready);
                    if ok {
                        probe_loop(cpu, period_ns, Detector { threshold_ns }, &log, &halt);
                    }
                });
            match spawned {
                Ok(t) => threads.push(t),
                Err(e) => {
                    stop.store(true, Ordering::Relaxed);
                    return Err(format!("spawning the stall probe: {e}"));
                }
            }
        }
        let mut probe = Self {
            log,
            stop,
            threads,
            cpus,
        };
        for _ in 0..probe.threads.len() {
            match rx.recv() {
                Ok(Ok(())) => {}
                Ok(Err(e)) => {
                    probe.halt();
                    return Err(e);
                }
                Err(_) => {
                    probe.halt();
                    return Err("a stall probe thread ended at start".into());
                }
            }
        }
        Ok(probe)
    }

    fn halt(&mut self) {
        self.stop.store(true, Ordering::Relaxed);
        for t in self.threads.drain(..) {
            let _ = t.join();
        }
    }
}

impl Drop for StallProbe {
    fn drop(&mut self) {
        self.halt();
    }
}

fn probe_loop(cpu: u32, period_ns: u64, det: Detector, log: &StallLog, stop: &AtomicBool) {
    let mut target = crate::clock::monotonic_ns() + period_ns;
    while !stop.load(Ordering::Relaxed) {
        crate::clock::sleep_until_ns(target);
        let woke = crate::clock::monotonic_ns();
        if woke < target {
            continue; // interrupted early: sleep again
        }
        if let Some(s) = det.observe(target, woke, cpu) {
            log.record(s);
        }
        target = Detector::next_target(target, woke, period_ns);
    }
}

fn allowed_cpus() -> Result<Vec<u32>, String> {
    crate::affinity::allowed_cpus().map_err(|e| format!("sched_getaffinity: {e}"))
}

fn pin_to(cpu: u32) -> Result<(), String> {
    crate::affinity::pin_thread(&[cpu])
        .map_err(|e| format!("pinning the stall probe to CPU {cpu}: {e}"))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_late_wake_up_is_a_stall_and_an_on_time_one_is_not() {
        let d = Detector {
            threshold_ns: 1_000_000,
        };
        assert_eq!(d.observe(10_000_000, 10_050_000, 0), None);
        assert_eq!(d.observe(10_000_000, 10_999_999, 0), None);
        let s = d.observe(10_000_000, 31_000_000, 1).unwrap();
        assert_eq!(
            (s.from_ns, s.to_ns, s.cpu, s.len_ns()),
            (10_000_000, 31_000_000, 1, 21_000_000)
        );
    }

    #[test]
    fn the_next_target_stays_on_the_grid_and_skips_swallowed_ones() {
        let p = 2_000_000;
        assert_eq!(Detector::next_target(10_000_000, 10_100_000, p), 12_000_000);
        // Woke 7.5 ms late: 12, 14 and 16 ms passed inside the stall.
        assert_eq!(Detector::next_target(10_000_000, 17_500_000, p), 18_000_000);
        assert_eq!(Detector::next_target(10_000_000, 18_000_000, p), 20_000_000);
    }

    #[test]
    fn the_log_finds_the_longest_stall_overlapping_a_window() {
        let log = StallLog::default();
        let st = |a: u64, b: u64, cpu| Stall {
            from_ns: a * 1_000_000,
            to_ns: b * 1_000_000,
            cpu,
        };
        log.record(st(100, 103, 0));
        log.record(st(105, 125, 1));
        log.record(st(110, 122, 0));
        log.record(st(300, 301, 0));
        let ms = |x: u64| x * 1_000_000;
        assert_eq!(
            log.longest_overlapping(ms(104), ms(124)),
            Some(st(105, 125, 1))
        );
        assert_eq!(
            log.longest_overlapping(ms(90), ms(100)),
            Some(st(100, 103, 0))
        );
        assert_eq!(log.longest_overlapping(ms(126), ms(299)), None);
        let s = log.stats();
        assert_eq!(s.count, 4);
        assert!((s.max_ms - 20.0).abs() < 1e-9 && (s.total_ms - 36.0).abs() < 1e-9);
    }

    #[test]
    fn the_ring_keeps_the_newest_stalls() {
        let log = StallLog::default();
        for i in 0..(RING as u64 + 10) {
            log.record(Stall {
                from_ns: i * 10,
                to_ns: i * 10 + 5,
                cpu: 0,
            });
        }
        assert!(
            log.longest_overlapping(0, 50).is_none(),
            "oldest overwritten"
        );
        assert!(log
            .longest_overlapping(RING as u64 * 10, RING as u64 * 10 + 1)
            .is_some());
        assert_eq!(log.stats().count, RING as u64 + 10);
    }

    #[test]
    fn every_allowed_cpu_is_listed() {
        let cpus = allowed_cpus().unwrap();
        assert!(!cpus.is_empty());
        assert!(cpus.len() <= std::thread::available_parallelism().map_or(1024, |n| n.get()));
    }
}
