//! Time as the core sees it: a monotonic instant handed in by the caller.
//!
//! Nothing in this crate reads a clock. Shells pass `MonoTime` (milliseconds
//! since the daemon started, or since a test began) into every step, so a
//! recorded event sequence replays identically and tests advance time by
//! arithmetic instead of sleeping.

use std::ops::Add;
use std::time::Duration;

use serde::{Deserialize, Serialize};

/// A point on the caller's monotonic clock, in milliseconds.
#[derive(
    Copy, Clone, Debug, Default, PartialEq, Eq, PartialOrd, Ord, Hash, Serialize, Deserialize,
)]
pub struct MonoTime {
    ms: u64,
}

impl MonoTime {
    pub const ZERO: MonoTime = MonoTime { ms: 0 };

    pub const fn from_ms(ms: u64) -> MonoTime {
        MonoTime { ms }
    }

    pub const fn from_secs(secs: u64) -> MonoTime {
        MonoTime { ms: secs * 1000 }
    }

    pub const fn as_ms(self) -> u64 {
        self.ms
    }

    /// Time elapsed since `earlier`, or zero if `earlier` is in the future.
    pub fn saturating_since(self, earlier: MonoTime) -> Duration {
        Duration::from_millis(self.ms.saturating_sub(earlier.ms))
    }
}

impl Add<Duration> for MonoTime {
    type Output = MonoTime;

    /// Saturates at `u64::MAX` milliseconds rather than wrapping.
    fn add(self, rhs: Duration) -> MonoTime {
        let add_ms = u64::try_from(rhs.as_millis()).unwrap_or(u64::MAX);
        MonoTime {
            ms: self.ms.saturating_add(add_ms),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn since_saturates_instead_of_underflowing() {
        let a = MonoTime::from_ms(100);
        let b = MonoTime::from_ms(250);
        assert_eq!(b.saturating_since(a), Duration::from_millis(150));
        assert_eq!(a.saturating_since(b), Duration::ZERO);
    }

    #[test]
    fn add_saturates() {
        assert_eq!(
            MonoTime::from_ms(u64::MAX) + Duration::from_secs(1),
            MonoTime::from_ms(u64::MAX)
        );
        assert_eq!(
            MonoTime::from_secs(2) + Duration::from_millis(500),
            MonoTime::from_ms(2500)
        );
    }
}
