//! The shell's clocks.
//!
//! The core never reads a clock; the actors read these and pass the
//! result in. The wall clock is read only where a peer speaks in it (the
//! detection feed's `seen_unix_ms`, a map object's times). It is tokio's clock, so tests that pause tokio time control
//! the executor's notion of `now` too.

use mxd_core::time::MonoTime;
use std::time::{SystemTime, UNIX_EPOCH};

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

/// The wall clock, Unix milliseconds.
pub fn unix_now_ms() -> u64 {
    SystemTime::now()
        .duration_since(UNIX_EPOCH)
        .map_or(0, |d| u64::try_from(d.as_millis()).unwrap_or(u64::MAX))
}
