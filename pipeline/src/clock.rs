//! Clocks. Stamps are CLOCK_MONOTONIC nanoseconds so they compare across
//! processes; algorithms never read a clock, they use the sim time carried
//! in the samples.

use iceoryx2::prelude::{FileDescriptor, FileDescriptorBased, SynchronousMultiplexing};
use serde::{Deserialize, Serialize};

/// How the sim-driver advances time (DESIGN section 1, Clocks).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize, clap::ValueEnum)]
#[serde(rename_all = "kebab-case")]
pub enum ClockMode {
    /// Tick on the wall clock at the pipeline rate.
    Realtime,
    /// Step frame k+1 only once the command for frame k arrived: as fast as
    /// the machine allows, reproducible for a seed.
    Lockstep,
}

/// CLOCK_MONOTONIC in nanoseconds (the same clock in every process).
pub fn monotonic_ns() -> u64 {
    clock_ns(libc::CLOCK_MONOTONIC)
}

/// A POSIX clock (`libc::CLOCK_*`) in nanoseconds.
pub fn clock_ns(clock: libc::clockid_t) -> u64 {
    let mut ts = libc::timespec {
        tv_sec: 0,
        tv_nsec: 0,
    };
    // SAFETY: clock_gettime writes into the timespec we own.
    unsafe { libc::clock_gettime(clock, &mut ts) };
    ts.tv_sec as u64 * 1_000_000_000 + ts.tv_nsec as u64
}

/// Sleeps until the monotonic clock reaches `t_ns` (absolute), so a
/// periodic loop does not drift.
pub fn sleep_until_ns(t_ns: u64) {
    let ts = libc::timespec {
        tv_sec: (t_ns / 1_000_000_000) as libc::time_t,
        tv_nsec: (t_ns % 1_000_000_000) as libc::c_long,
    };
    // SAFETY: plain syscall on a timespec we own; EINTR just returns early,
    // and the caller re-checks the time.
    unsafe {
        libc::clock_nanosleep(
            libc::CLOCK_MONOTONIC,
            libc::TIMER_ABSTIME,
            &ts,
            std::ptr::null_mut(),
        )
    };
}

/// A timer that wakes an iceoryx2 WaitSet at an absolute monotonic time:
/// a Linux `timerfd` armed with `TFD_TIMER_ABSTIME`, attached with
/// `WaitSet::attach_notification`. The WaitSet's own timeouts are whole
/// milliseconds (epoll), too coarse for a 5-10 ms tick; with this timer a
/// periodic loop blocks until either an input event or its tick, to the
/// microsecond, and burns no CPU polling the last millisecond.
#[derive(Debug)]
pub struct TickTimer {
    fd: FileDescriptor,
    /// `fd`'s number, for the syscalls.
    raw: i32,
}

impl TickTimer {
    pub fn new() -> std::io::Result<Self> {
        // SAFETY: plain syscall; the result is checked below.
        let raw = unsafe {
            libc::timerfd_create(
                libc::CLOCK_MONOTONIC,
                libc::TFD_NONBLOCK | libc::TFD_CLOEXEC,
            )
        };
        if raw < 0 {
            return Err(std::io::Error::last_os_error());
        }
        // The FileDescriptor owns the timerfd and closes it on drop.
        let fd = FileDescriptor::new(raw).ok_or_else(|| std::io::Error::other("timerfd"))?;
        Ok(Self { fd, raw })
    }

    /// Fires once when the monotonic clock reaches `t_ns`, replacing any
    /// earlier arming; a time already past fires at once. Clears an
    /// expiry not yet consumed, so the WaitSet wakes for this one only.
    pub fn arm_at(&self, t_ns: u64) -> std::io::Result<()> {
        self.consume();
        let spec = libc::itimerspec {
            it_interval: libc::timespec {
                tv_sec: 0,
                tv_nsec: 0,
            },
            // A zero it_value disarms: a tick at 0 ns is 1 ns.
            it_value: libc::timespec {
                tv_sec: (t_ns.max(1) / 1_000_000_000) as libc::time_t,
                tv_nsec: (t_ns.max(1) % 1_000_000_000) as libc::c_long,
            },
        };
        // SAFETY: the fd is our open timerfd; the specs are ours.
        let rc = unsafe {
            libc::timerfd_settime(
                self.raw,
                libc::TFD_TIMER_ABSTIME,
                &spec,
                std::ptr::null_mut(),
            )
        };
        if rc < 0 {
            return Err(std::io::Error::last_os_error());
        }
        Ok(())
    }

    /// Reads the expiry count (0 when it has not fired), which also makes
    /// the fd unreadable again.
    pub fn consume(&self) -> u64 {
        let mut n = 0u64;
        // SAFETY: reads 8 bytes into a u64 we own from a non-blocking fd.
        let r = unsafe {
            libc::read(
                self.raw,
                (&mut n as *mut u64).cast(),
                std::mem::size_of::<u64>(),
            )
        };
        if r == 8 {
            n
        } else {
            0
        }
    }
}

impl FileDescriptorBased for TickTimer {
    fn file_descriptor(&self) -> &FileDescriptor {
        &self.fd
    }
}

impl SynchronousMultiplexing for TickTimer {}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn monotonic_never_goes_back_and_sleep_reaches_its_target() {
        let a = monotonic_ns();
        let target = a + 2_000_000;
        sleep_until_ns(target);
        let b = monotonic_ns();
        assert!(b >= target);
    }

    #[test]
    fn the_tick_timer_wakes_a_waitset_at_its_time_and_not_before() {
        use iceoryx2::prelude::*;
        let timer = TickTimer::new().unwrap();
        let waitset = WaitSetBuilder::new()
            .signal_handling_mode(SignalHandlingMode::Disabled)
            .create::<ipc::Service>()
            .unwrap();
        let _guard = waitset.attach_notification(&timer).unwrap();
        assert_eq!(timer.consume(), 0, "fired before it was armed");
        let target = monotonic_ns() + 3_000_000;
        timer.arm_at(target).unwrap();
        let mut woke = false;
        while !woke {
            waitset
                .wait_and_process_once(|_| {
                    woke = true;
                    CallbackProgression::Stop
                })
                .unwrap();
        }
        assert!(monotonic_ns() >= target, "woke early");
        assert_eq!(timer.consume(), 1);
        // Re-arming in the past fires at once; consume then clears it.
        timer.arm_at(1).unwrap();
        std::thread::sleep(std::time::Duration::from_millis(1));
        assert_eq!(timer.consume(), 1);
        assert_eq!(timer.consume(), 0);
    }
}
