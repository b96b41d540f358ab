//! When a supervised actor that stopped is started again, and when its
//! supervisor gives up on it.
//!
//! Every child of the daemon's supervision tree runs for the daemon's
//! life, so a child that fails (a panic, an error) or stops on its own is
//! restarted, after a backoff that grows with the restarts already made in
//! the window, at most `max_restarts` times in any `window`. One failure
//! more and the supervisor escalates: the child stays down, its health is
//! red and the operator is told. Escalation is final for that child; the
//! next level (the process, then systemd) decides what follows. This file
//! is the whole policy, as a function of `(state, exit, now)`, so the
//! actors' supervisor implements no rule of its own and the rule is
//! property-tested here.

use std::time::Duration;

use serde::{Deserialize, Serialize};
use thiserror::Error;

use crate::time::MonoTime;

/// How patiently a supervisor restarts one child.
///
/// The restart after `n` restarts already made in the window waits
/// `backoff_base × backoff_factor^n`, capped at `backoff_cap`. Validation
/// requires `backoff_cap × max_restarts ≤ window`, so a child that fails
/// right after every start always escalates within one window instead of
/// restarting forever at the capped pace.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct RestartPolicy {
    /// Restarts allowed in any `window`; the failure after them escalates.
    /// 0: never restart, escalate at the first failure.
    pub max_restarts: u32,
    #[serde(with = "humantime_serde")]
    pub window: Duration,
    #[serde(with = "humantime_serde")]
    pub backoff_base: Duration,
    pub backoff_factor: f64,
    #[serde(with = "humantime_serde")]
    pub backoff_cap: Duration,
}

impl Default for RestartPolicy {
    fn default() -> Self {
        RestartPolicy {
            max_restarts: 5,
            window: Duration::from_secs(60),
            backoff_base: Duration::from_millis(200),
            backoff_factor: 2.0,
            backoff_cap: Duration::from_secs(5),
        }
    }
}

/// What is wrong with a [`RestartPolicy`].
#[derive(Clone, Debug, PartialEq, Error)]
pub enum RestartPolicyError {
    #[error("supervisor.window must be greater than zero")]
    ZeroWindow,
    #[error("supervisor.backoff_factor ({0}) must be a finite number of at least 1")]
    BadFactor(f64),
    #[error("supervisor.backoff_base ({base:?}) must not exceed backoff_cap ({cap:?})")]
    BaseExceedsCap { base: Duration, cap: Duration },
    #[error(
        "supervisor.backoff_cap ({cap:?}) x max_restarts ({max_restarts}) must fit in window \
         ({window:?}), or a child failing at every start would restart forever at the capped pace"
    )]
    StormWouldNotEscalate {
        cap: Duration,
        max_restarts: u32,
        window: Duration,
    },
}

impl RestartPolicy {
    pub fn validate(&self) -> Result<(), RestartPolicyError> {
        if self.window.is_zero() {
            return Err(RestartPolicyError::ZeroWindow);
        }
        if !(self.backoff_factor.is_finite() && self.backoff_factor >= 1.0) {
            return Err(RestartPolicyError::BadFactor(self.backoff_factor));
        }
        if self.backoff_base > self.backoff_cap {
            return Err(RestartPolicyError::BaseExceedsCap {
                base: self.backoff_base,
                cap: self.backoff_cap,
            });
        }
        if self.backoff_cap.saturating_mul(self.max_restarts) > self.window {
            return Err(RestartPolicyError::StormWouldNotEscalate {
                cap: self.backoff_cap,
                max_restarts: self.max_restarts,
                window: self.window,
            });
        }
        Ok(())
    }

    /// The wait before a restart when `made` restarts are already in the
    /// window. Total for any policy: a bad factor counts as 1.
    pub fn backoff(&self, made: u32) -> Duration {
        let factor = if self.backoff_factor.is_finite() && self.backoff_factor >= 1.0 {
            self.backoff_factor
        } else {
            1.0
        };
        let exponent = i32::try_from(made).unwrap_or(i32::MAX);
        let grown_s = self.backoff_base.as_secs_f64() * factor.powi(exponent);
        let cap_s = self.backoff_cap.as_secs_f64();
        let s = if grown_s.is_finite() {
            grown_s.min(cap_s)
        } else {
            cap_s
        };
        Duration::try_from_secs_f64(s).unwrap_or(self.backoff_cap)
    }
}

/// How a child ended.
#[derive(Copy, Clone, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum ChildExit {
    /// It panicked, returned an error, or failed to start.
    Failed,
    /// It stopped by itself. A child is meant to run for the daemon's life,
    /// so this is treated like a failure (a supervisor that is shutting
    /// down does not ask).
    Stopped,
}

/// What the supervisor does about an exit.
#[derive(Copy, Clone, Debug, PartialEq, Eq)]
pub enum RestartDecision {
    /// Start the child again after `after`; this is restart number
    /// `restart` within the current window (1 = the first).
    Restart { after: Duration, restart: u32 },
    /// Too many restarts: `restarts` were made within `window`. Leave the
    /// child down, turn its health red, tell the operator.
    Escalate { restarts: u32, window: Duration },
    /// The child was already escalated; nothing more happens.
    AlreadyEscalated,
}

/// One child's restart history.
#[derive(Clone, Debug, Default, PartialEq, Eq)]
pub struct RestartState {
    /// When the restarts in the window happen (decision time + backoff).
    restarts: Vec<MonoTime>,
    escalated: bool,
    total_restarts: u64,
}

impl RestartState {
    pub fn new() -> RestartState {
        RestartState::default()
    }

    pub fn escalated(&self) -> bool {
        self.escalated
    }

    /// Restarts granted over the child's whole life.
    pub fn total_restarts(&self) -> u64 {
        self.total_restarts
    }

    /// Restarts whose time lies within `window` before `now`.
    pub fn restarts_in_window(&self, policy: &RestartPolicy, now: MonoTime) -> u32 {
        let n = self
            .restarts
            .iter()
            .filter(|t| in_window(**t, now, policy.window))
            .count();
        u32::try_from(n).unwrap_or(u32::MAX)
    }

    /// The child exited at `now`: restart it (when), or escalate.
    pub fn on_exit(
        &mut self,
        policy: &RestartPolicy,
        _exit: ChildExit,
        now: MonoTime,
    ) -> RestartDecision {
        if self.escalated {
            return RestartDecision::AlreadyEscalated;
        }
        self.restarts.retain(|t| in_window(*t, now, policy.window));
        let made = u32::try_from(self.restarts.len()).unwrap_or(u32::MAX);
        if made >= policy.max_restarts {
            self.escalated = true;
            return RestartDecision::Escalate {
                restarts: made,
                window: policy.window,
            };
        }
        let after = policy.backoff(made);
        self.restarts.push(now + after);
        self.total_restarts += 1;
        RestartDecision::Restart {
            after,
            restart: made + 1,
        }
    }
}

/// `t` is within `window` before `now` (a restart scheduled after `now`
/// counts too: it is about to happen).
fn in_window(t: MonoTime, now: MonoTime, window: Duration) -> bool {
    now.saturating_since(t) < window
}

/// The policy as one function: `(state, exit, now) -> decision`.
pub fn decide(
    policy: &RestartPolicy,
    state: &mut RestartState,
    exit: ChildExit,
    now: MonoTime,
) -> RestartDecision {
    state.on_exit(policy, exit, now)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn at(ms: u64) -> MonoTime {
        MonoTime::from_ms(ms)
    }

    #[test]
    fn a_storm_restarts_with_growing_backoff_then_escalates() {
        let p = RestartPolicy::default();
        let mut s = RestartState::new();
        let mut now = at(0);
        let mut waits = Vec::new();
        loop {
            match decide(&p, &mut s, ChildExit::Failed, now) {
                RestartDecision::Restart { after, restart } => {
                    assert_eq!(restart as usize, waits.len() + 1);
                    waits.push(after);
                    // Fails again right after starting.
                    now = now + after;
                }
                RestartDecision::Escalate { restarts, window } => {
                    assert_eq!(restarts, 5);
                    assert_eq!(window, Duration::from_secs(60));
                    break;
                }
                RestartDecision::AlreadyEscalated => panic!("escalated twice"),
            }
        }
        let ms: Vec<u128> = waits.iter().map(Duration::as_millis).collect();
        assert_eq!(ms, vec![200, 400, 800, 1600, 3200]);
        assert_eq!(
            decide(
                &p,
                &mut s,
                ChildExit::Failed,
                now + Duration::from_secs(3600)
            ),
            RestartDecision::AlreadyEscalated,
            "escalation is final, even an hour later"
        );
        assert_eq!(s.total_restarts(), 5);
    }

    #[test]
    fn failures_further_apart_than_the_window_always_restart_at_the_base() {
        let p = RestartPolicy::default();
        let mut s = RestartState::new();
        for n in 0..100u64 {
            let d = decide(&p, &mut s, ChildExit::Stopped, at(n * 61_000));
            assert_eq!(
                d,
                RestartDecision::Restart {
                    after: Duration::from_millis(200),
                    restart: 1
                }
            );
        }
    }

    #[test]
    fn zero_restarts_escalates_at_once() {
        let p = RestartPolicy {
            max_restarts: 0,
            ..RestartPolicy::default()
        };
        let mut s = RestartState::new();
        assert!(matches!(
            decide(&p, &mut s, ChildExit::Failed, at(5)),
            RestartDecision::Escalate { restarts: 0, .. }
        ));
    }

    #[test]
    fn validation_names_the_key() {
        let slow = RestartPolicy {
            backoff_cap: Duration::from_secs(20),
            ..RestartPolicy::default()
        };
        let e = slow.validate().unwrap_err().to_string();
        assert!(
            e.contains("backoff_cap") && e.contains("max_restarts") && e.contains("window"),
            "{e}"
        );
        let bad = RestartPolicy {
            backoff_factor: 0.5,
            ..RestartPolicy::default()
        };
        assert!(bad.validate().unwrap_err().to_string().contains("factor"));
        RestartPolicy::default().validate().unwrap();
    }
}
