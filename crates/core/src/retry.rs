//! Bounded retry with exponential backoff, as one small value per transition.
//!
//! The seed wants every state transition retried with backoff and an
//! explicit maximum, and no infinite retry anywhere. [`RetryPolicy`] says how
//! long to wait before each retry; [`RetryState`] counts the attempts of one
//! transition and, once the budget is spent, answers `GiveUp` for good. Time
//! is passed in, and the jitter comes from a seed rather than a random number
//! generator, so a replayed run waits exactly as long as the original.

use std::time::Duration;

use serde::{Deserialize, Serialize};
use thiserror::Error;

use crate::time::MonoTime;

/// How often and how patiently to retry.
///
/// `max_attempts` counts every attempt, the first included: the default 3 is
/// the first attempt plus two retries (the seed's "default 3 attempts" for
/// mission upload). The delay before retry `n` (n = 1 for the first retry)
/// is `base * factor^(n-1)`, capped at `cap`, then stretched by the jitter.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct RetryPolicy {
    #[serde(with = "humantime_serde")]
    pub base: Duration,
    pub factor: f64,
    #[serde(with = "humantime_serde")]
    pub cap: Duration,
    pub max_attempts: u32,
    /// Up to this many percent are added to every delay. One retry sequence
    /// (one jitter seed) uses the same fraction for all its delays, so the
    /// delays stay monotone, while sequences with different seeds spread
    /// apart.
    pub jitter_pct: u8,
}

impl Default for RetryPolicy {
    fn default() -> Self {
        RetryPolicy {
            base: Duration::from_secs(1),
            factor: 2.0,
            cap: Duration::from_secs(10),
            max_attempts: 3,
            jitter_pct: 0,
        }
    }
}

/// What is wrong with a [`RetryPolicy`].
#[derive(Clone, Debug, PartialEq, Error)]
pub enum RetryPolicyError {
    #[error("retry.max_attempts must be at least 1")]
    NoAttempts,
    #[error("retry.factor ({factor}) must be a finite number of at least 1")]
    BadFactor { factor: f64 },
    #[error("retry.base ({base:?}) must not exceed cap ({cap:?})")]
    BaseExceedsCap { base: Duration, cap: Duration },
    #[error("retry.jitter_pct ({jitter_pct}) must be at most 100")]
    JitterTooLarge { jitter_pct: u8 },
}

impl RetryPolicy {
    pub fn validate(&self) -> Result<(), RetryPolicyError> {
        if self.max_attempts == 0 {
            return Err(RetryPolicyError::NoAttempts);
        }
        if !(self.factor.is_finite() && self.factor >= 1.0) {
            return Err(RetryPolicyError::BadFactor {
                factor: self.factor,
            });
        }
        if self.base > self.cap {
            return Err(RetryPolicyError::BaseExceedsCap {
                base: self.base,
                cap: self.cap,
            });
        }
        if self.jitter_pct > 100 {
            return Err(RetryPolicyError::JitterTooLarge {
                jitter_pct: self.jitter_pct,
            });
        }
        Ok(())
    }

    /// The wait before retry `attempt` (1 = the first retry; 0 = the first
    /// attempt, which does not wait). Never more than `cap` plus
    /// `jitter_pct` percent of it. Total even for a policy that failed
    /// validation: a NaN or sub-1 factor counts as 1.
    pub fn delay_before(&self, attempt: u32, jitter_seed: u64) -> Duration {
        if attempt == 0 {
            return Duration::ZERO;
        }
        let factor = if self.factor.is_finite() && self.factor >= 1.0 {
            self.factor
        } else {
            1.0
        };
        let exponent = i32::try_from(attempt - 1).unwrap_or(i32::MAX);
        let cap_s = self.cap.as_secs_f64();
        let grown_s = self.base.as_secs_f64() * factor.powi(exponent);
        let backoff_s = if grown_s.is_finite() {
            grown_s.min(cap_s)
        } else {
            cap_s
        };
        let jitter = f64::from(self.jitter_pct.min(100)) / 100.0 * unit_fraction(jitter_seed);
        Duration::try_from_secs_f64(backoff_s * (1.0 + jitter)).unwrap_or(self.cap)
    }
}

/// A number in `[0, 1)` from a seed (splitmix64's finaliser).
fn unit_fraction(seed: u64) -> f64 {
    let mut z = seed.wrapping_add(0x9E37_79B9_7F4A_7C15);
    z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
    z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
    z ^= z >> 31;
    // The top 53 bits fill an f64 mantissa exactly.
    (z >> 11) as f64 / (1u64 << 53) as f64
}

/// What to do after a failed attempt.
#[derive(Copy, Clone, Debug, PartialEq, Eq)]
pub enum RetryDecision {
    /// Try again at this time.
    RetryAt(MonoTime),
    /// The budget is spent; `attempts` were made. Surface the failure.
    GiveUp { attempts: u32 },
}

/// The retry bookkeeping of one transition: attempts made, the last failure
/// and when the next attempt is due. `R` is the failure reason, a typed
/// error or a `String`.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct RetryState<R = String> {
    attempts: u32,
    last_failure: Option<R>,
    next_attempt_at: Option<MonoTime>,
    gave_up: bool,
    jitter_seed: u64,
}

impl<R> Default for RetryState<R> {
    fn default() -> Self {
        RetryState::with_seed(0)
    }
}

impl RetryState<String> {
    /// A fresh state with `String` reasons and jitter seed 0.
    pub fn new() -> Self {
        RetryState::with_seed(0)
    }
}

impl<R> RetryState<R> {
    /// A fresh state whose jitter comes from `jitter_seed` (e.g. a hash of
    /// the transition's name and the daemon's run seed).
    pub fn with_seed(jitter_seed: u64) -> Self {
        RetryState {
            attempts: 0,
            last_failure: None,
            next_attempt_at: None,
            gave_up: false,
            jitter_seed,
        }
    }

    /// An attempt begins now. After a `GiveUp` this changes nothing: check
    /// [`RetryState::exhausted`] before attempting. Every started attempt is
    /// expected to end in `failed` or `reset` (success); the budget is
    /// enforced in `failed`, which is the only place that knows the policy.
    pub fn attempt_started(&mut self, _now: MonoTime) {
        if self.gave_up {
            return;
        }
        self.attempts = self.attempts.saturating_add(1);
        self.next_attempt_at = None;
    }

    /// The attempt failed with `reason`. Answers when to retry, or `GiveUp`
    /// once `policy.max_attempts` attempts have failed; after that every
    /// further call answers `GiveUp` and schedules nothing. A failure
    /// reported without `attempt_started` counts as an attempt.
    pub fn failed(
        &mut self,
        policy: &RetryPolicy,
        reason: impl Into<R>,
        now: MonoTime,
    ) -> RetryDecision {
        self.last_failure = Some(reason.into());
        if self.gave_up {
            return RetryDecision::GiveUp {
                attempts: self.attempts,
            };
        }
        if self.attempts == 0 || self.next_attempt_at.is_some() {
            self.attempts = self.attempts.saturating_add(1);
        }
        if self.attempts >= policy.max_attempts.max(1) {
            self.gave_up = true;
            self.next_attempt_at = None;
            return RetryDecision::GiveUp {
                attempts: self.attempts,
            };
        }
        let at = now + policy.delay_before(self.attempts, self.jitter_seed);
        self.next_attempt_at = Some(at);
        RetryDecision::RetryAt(at)
    }

    /// Attempts started (or failed) so far.
    pub fn attempts(&self) -> u32 {
        self.attempts
    }

    /// True once a `GiveUp` has been answered.
    pub fn exhausted(&self) -> bool {
        self.gave_up
    }

    pub fn last_failure(&self) -> Option<&R> {
        self.last_failure.as_ref()
    }

    /// When the next attempt is due, if one is scheduled.
    pub fn next_attempt_at(&self) -> Option<MonoTime> {
        self.next_attempt_at
    }

    /// True if a retry is scheduled and due at `now`.
    pub fn due(&self, now: MonoTime) -> bool {
        self.next_attempt_at.is_some_and(|at| now >= at)
    }

    /// Forget everything (the transition succeeded, or a new flight starts);
    /// the jitter seed is kept.
    pub fn reset(&mut self) {
        *self = RetryState::with_seed(self.jitter_seed);
    }
}

#[cfg(test)]
mod tests {
    use proptest::prelude::*;

    use super::*;

    fn t(ms: u64) -> MonoTime {
        MonoTime::from_ms(ms)
    }

    #[test]
    fn default_delays_double_from_one_second_up_to_the_cap() {
        let p = RetryPolicy::default();
        let secs: Vec<u64> = (0..7).map(|n| p.delay_before(n, 42).as_secs()).collect();
        assert_eq!(secs, [0, 1, 2, 4, 8, 10, 10]);
    }

    #[test]
    fn default_budget_is_three_attempts() {
        let p = RetryPolicy::default();
        let mut s = RetryState::new();
        s.attempt_started(t(0));
        assert_eq!(
            s.failed(&p, "MISSION_ACK rejected", t(100)),
            RetryDecision::RetryAt(t(1_100))
        );
        assert!(!s.due(t(1_099)));
        assert!(s.due(t(1_100)));
        s.attempt_started(t(1_100));
        assert_eq!(
            s.failed(&p, "timeout", t(2_000)),
            RetryDecision::RetryAt(t(4_000))
        );
        s.attempt_started(t(4_000));
        assert_eq!(
            s.failed(&p, "timeout again", t(5_000)),
            RetryDecision::GiveUp { attempts: 3 }
        );
        assert!(s.exhausted());
        assert_eq!(s.last_failure().map(String::as_str), Some("timeout again"));
    }

    #[test]
    fn after_give_up_nothing_is_ever_scheduled() {
        let p = RetryPolicy {
            max_attempts: 1,
            ..RetryPolicy::default()
        };
        let mut s = RetryState::new();
        s.attempt_started(t(0));
        assert_eq!(
            s.failed(&p, "no", t(0)),
            RetryDecision::GiveUp { attempts: 1 }
        );
        for i in 1..10 {
            s.attempt_started(t(i * 1_000));
            assert_eq!(
                s.failed(&p, "still no", t(i * 1_000)),
                RetryDecision::GiveUp { attempts: 1 }
            );
            assert_eq!(s.next_attempt_at(), None);
        }
        assert_eq!(s.attempts(), 1);
    }

    #[test]
    fn failures_without_attempt_started_still_count() {
        let p = RetryPolicy::default();
        let mut s: RetryState<&'static str> = RetryState::with_seed(3);
        assert!(matches!(s.failed(&p, "a", t(0)), RetryDecision::RetryAt(_)));
        assert!(matches!(s.failed(&p, "b", t(0)), RetryDecision::RetryAt(_)));
        assert_eq!(
            s.failed(&p, "c", t(0)),
            RetryDecision::GiveUp { attempts: 3 }
        );
    }

    #[test]
    fn reset_starts_the_budget_again() {
        let p = RetryPolicy {
            max_attempts: 1,
            ..RetryPolicy::default()
        };
        let mut s = RetryState::new();
        s.failed(&p, "no", t(0));
        assert!(s.exhausted());
        s.reset();
        assert!(!s.exhausted());
        assert_eq!(s.attempts(), 0);
        assert_eq!(s.last_failure(), None);
    }

    #[test]
    fn jitter_is_deterministic_and_bounded() {
        let p = RetryPolicy {
            jitter_pct: 20,
            ..RetryPolicy::default()
        };
        assert_eq!(p.delay_before(2, 7), p.delay_before(2, 7));
        let spread: std::collections::BTreeSet<Duration> =
            (0..50).map(|seed| p.delay_before(2, seed)).collect();
        assert!(
            spread.len() > 10,
            "different seeds should spread: {spread:?}"
        );
        assert!(
            spread
                .iter()
                .all(|d| *d >= Duration::from_secs(2) && *d < Duration::from_millis(2_400))
        );
    }

    #[test]
    fn policy_validation_names_the_fields() {
        assert_eq!(RetryPolicy::default().validate(), Ok(()));
        let bad = RetryPolicy {
            base: Duration::from_secs(20),
            ..RetryPolicy::default()
        };
        assert_eq!(
            bad.validate().unwrap_err().to_string(),
            "retry.base (20s) must not exceed cap (10s)"
        );
        let bad = RetryPolicy {
            max_attempts: 0,
            ..RetryPolicy::default()
        };
        assert_eq!(bad.validate(), Err(RetryPolicyError::NoAttempts));
        let bad = RetryPolicy {
            factor: 0.5,
            ..RetryPolicy::default()
        };
        assert_eq!(
            bad.validate().unwrap_err().to_string(),
            "retry.factor (0.5) must be a finite number of at least 1"
        );
        let bad = RetryPolicy {
            jitter_pct: 101,
            ..RetryPolicy::default()
        };
        assert_eq!(
            bad.validate(),
            Err(RetryPolicyError::JitterTooLarge { jitter_pct: 101 })
        );
    }

    #[test]
    fn policy_reads_humantime_toml() {
        let p: RetryPolicy = toml::from_str("base = \"500ms\"\nmax_attempts = 5").unwrap();
        assert_eq!(p.base, Duration::from_millis(500));
        assert_eq!(p.max_attempts, 5);
        assert_eq!(p.cap, Duration::from_secs(10));
        assert!(
            toml::from_str::<RetryPolicy>("max_attempt = 5")
                .unwrap_err()
                .to_string()
                .contains("max_attempt")
        );
    }

    fn policy() -> impl Strategy<Value = RetryPolicy> {
        (0u64..5_000, 1.0f64..4.0, 0u64..60_000, 1u32..10, 0u8..=100).prop_map(
            |(base_ms, factor, extra_cap_ms, max_attempts, jitter_pct)| RetryPolicy {
                base: Duration::from_millis(base_ms),
                factor,
                cap: Duration::from_millis(base_ms + extra_cap_ms),
                max_attempts,
                jitter_pct,
            },
        )
    }

    proptest! {
        #![proptest_config(ProptestConfig::default())]

        #[test]
        fn delays_are_monotone_and_capped(p in policy(), seed in any::<u64>()) {
            let ceiling = p.cap.as_secs_f64() * (1.0 + f64::from(p.jitter_pct) / 100.0) + 1e-6;
            let mut previous = Duration::ZERO;
            for attempt in 0..40 {
                let d = p.delay_before(attempt, seed);
                prop_assert!(d >= previous, "attempt {attempt}: {d:?} < {previous:?}");
                prop_assert!(d.as_secs_f64() <= ceiling, "attempt {attempt}: {d:?} above cap");
                previous = d;
            }
        }

        #[test]
        fn attempts_never_exceed_the_budget(
            p in policy(),
            seed in any::<u64>(),
            steps in proptest::collection::vec(any::<bool>(), 0..40),
        ) {
            let mut s: RetryState = RetryState::with_seed(seed);
            let mut now = MonoTime::ZERO;
            let mut gave_up = false;
            for start_first in steps {
                if start_first {
                    s.attempt_started(now);
                }
                match s.failed(&p, "x", now) {
                    RetryDecision::RetryAt(at) => {
                        prop_assert!(!gave_up, "scheduled a retry after giving up");
                        prop_assert!(at >= now);
                        now = at;
                    }
                    RetryDecision::GiveUp { attempts } => {
                        prop_assert_eq!(attempts, p.max_attempts);
                        gave_up = true;
                    }
                }
                prop_assert!(s.attempts() <= p.max_attempts);
            }
        }
    }
}
