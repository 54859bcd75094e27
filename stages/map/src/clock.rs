//! The clock an algorithm reads for its own time budget (a solve's
//! deadline, the solve time it reports). It is injected, never
//! `Instant::now()` inside an algorithm: the product passes the process's
//! monotonic clock, a test one it controls (to run out of time where it
//! wants, whatever the machine's speed). Sim time is not read here: it
//! comes in the samples (`t_sim`).

use std::time::{Duration, Instant};

/// A monotonic clock: a function returning the current instant.
#[derive(Clone, Copy)]
pub struct Clock {
    now: fn() -> Instant,
}

impl Clock {
    /// The process's monotonic clock (`CLOCK_MONOTONIC`).
    pub const MONOTONIC: Clock = Clock { now: Instant::now };

    /// A clock reading `now`.
    pub const fn from_fn(now: fn() -> Instant) -> Self {
        Self { now }
    }

    pub fn now(&self) -> Instant {
        (self.now)()
    }

    /// Time since `start` on this clock (zero if `start` is ahead of it).
    pub fn since(&self, start: Instant) -> Duration {
        self.now().saturating_duration_since(start)
    }
}

impl Default for Clock {
    fn default() -> Self {
        Self::MONOTONIC
    }
}

impl std::fmt::Debug for Clock {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str("Clock")
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn an_injected_clock_is_the_one_read() {
        let ahead = Clock::from_fn(|| Instant::now() + Duration::from_secs(3600));
        let start = Clock::MONOTONIC.now();
        assert!(ahead.since(start) >= Duration::from_secs(3600));
        assert_eq!(Clock::MONOTONIC.since(ahead.now()), Duration::ZERO);
    }
}
