//! The shell's monotonic clock.
//!
//! The core never reads a clock; the actors read this one and pass the
//! result in. It is tokio's clock, so tests that pause tokio time control
//! the executor's notion of `now` too.

use mxd_core::time::MonoTime;
use tokio::time::Instant;

/// Milliseconds since the flight started, as `MonoTime`.
#[derive(Clone, Copy, Debug)]
pub struct ShellClock {
    origin: Instant,
}

impl ShellClock {
    pub fn start() -> ShellClock {
        ShellClock {
            origin: Instant::now(),
        }
    }

    pub fn now(&self) -> MonoTime {
        MonoTime::from_ms(u64::try_from(self.origin.elapsed().as_millis()).unwrap_or(u64::MAX))
    }
}

impl Default for ShellClock {
    fn default() -> Self {
        ShellClock::start()
    }
}
