//! The operator lost-link ladder (F10): how long the ground station has been
//! silent, turned into a rung and a failsafe action.
//!
//! The operator bridge reports every operator heartbeat; the executor asks
//! the ladder for its rung on every tick. The ladder only measures silence:
//! it recovers to `LinkOk` on the next heartbeat, while an RTL it already
//! caused stays latched in [`super::Failsafes`]. Loss of the MAVLink link to
//! the autopilot is a different event that this ladder never sees.

use std::time::Duration;

use serde::{Deserialize, Serialize};
use thiserror::Error;

use super::FailsafeAction;
use crate::time::MonoTime;

/// How the lost-link ladder counts silence. Every duration is configurable;
/// the defaults are the seed's (5 s, 30 s, 30 s).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct LostLinkConfig {
    /// Silence longer than this makes the link `LinkDegraded`.
    #[serde(with = "humantime_serde")]
    pub degraded_after: Duration,
    /// Silence longer than this makes the link `LinkLost` (RTL), or
    /// `LinkLostInFollow` during target-follow.
    #[serde(with = "humantime_serde")]
    pub lost_after: Duration,
    /// During target-follow, how much longer than `lost_after` the link may be
    /// silent before RTL.
    #[serde(with = "humantime_serde")]
    pub follow_grace: Duration,
}

impl Default for LostLinkConfig {
    fn default() -> Self {
        LostLinkConfig {
            degraded_after: Duration::from_secs(5),
            lost_after: Duration::from_secs(30),
            follow_grace: Duration::from_secs(30),
        }
    }
}

/// What is wrong with a [`LostLinkConfig`].
#[derive(Clone, Debug, PartialEq, Eq, Error)]
pub enum LostLinkConfigError {
    #[error("lost_link.lost_after must be greater than zero")]
    LostAfterZero,
    #[error(
        "lost_link.degraded_after ({degraded_after:?}) must not exceed lost_after ({lost_after:?})"
    )]
    DegradedAfterExceedsLostAfter {
        degraded_after: Duration,
        lost_after: Duration,
    },
}

impl LostLinkConfig {
    pub fn validate(&self) -> Result<(), LostLinkConfigError> {
        if self.lost_after.is_zero() {
            return Err(LostLinkConfigError::LostAfterZero);
        }
        if self.degraded_after > self.lost_after {
            return Err(LostLinkConfigError::DegradedAfterExceedsLostAfter {
                degraded_after: self.degraded_after,
                lost_after: self.lost_after,
            });
        }
        Ok(())
    }
}

/// The rungs of the F10 ladder, from healthy to lost.
#[derive(Copy, Clone, Debug, PartialEq, Eq, PartialOrd, Ord, Hash, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum LinkRung {
    LinkOk,
    /// Silent for longer than `degraded_after`: health yellow, outgoing
    /// events are queued by the bridge, nothing is dropped.
    LinkDegraded,
    /// Silent for longer than `lost_after` outside target-follow: RTL.
    LinkLost,
    /// Silent for longer than `lost_after` during target-follow: a warning
    /// for `follow_grace`, then RTL.
    LinkLostInFollow,
}

/// The lost-link ladder. See the module documentation.
#[derive(Clone, Debug, PartialEq)]
pub struct LostLinkLadder {
    cfg: LostLinkConfig,
    last_heartbeat: MonoTime,
    /// The latest `now` seen; an update with an earlier time changes nothing.
    last_update: MonoTime,
    following: bool,
    /// The link was lost while not following: starting target-follow during
    /// the same silence does not buy a grace period.
    lost_outside_follow: bool,
    rung: LinkRung,
    action: FailsafeAction,
}

impl LostLinkLadder {
    /// A ladder that counts silence from `now`, as if a heartbeat had just
    /// arrived: a daemon that has never heard the operator gets the full
    /// `lost_after` before it acts.
    pub fn new(cfg: LostLinkConfig, now: MonoTime) -> Self {
        LostLinkLadder {
            cfg,
            last_heartbeat: now,
            last_update: now,
            following: false,
            lost_outside_follow: false,
            rung: LinkRung::LinkOk,
            action: FailsafeAction::None,
        }
    }

    pub fn config(&self) -> &LostLinkConfig {
        &self.cfg
    }

    /// An operator heartbeat arrived: the rung returns to `LinkOk`.
    ///
    /// A heartbeat stamped earlier than the latest one still proves the link
    /// is alive, but never moves the silence counter backwards.
    pub fn heartbeat(&mut self, now: MonoTime) {
        self.last_heartbeat = self.last_heartbeat.max(now);
        self.last_update = self.last_update.max(now);
        self.lost_outside_follow = false;
        self.rung = LinkRung::LinkOk;
        self.action = FailsafeAction::None;
    }

    /// Target-follow started or ended. Ending it while the link is lost
    /// turns `LinkLostInFollow` into `LinkLost` (RTL) at once.
    pub fn set_target_follow(&mut self, following: bool, now: MonoTime) {
        self.following = following;
        self.update(now);
    }

    pub fn following(&self) -> bool {
        self.following
    }

    /// How long the operator has been silent at `now` (zero if `now` is
    /// before the latest heartbeat).
    pub fn silence(&self, now: MonoTime) -> Duration {
        now.saturating_since(self.last_heartbeat)
    }

    pub fn last_heartbeat(&self) -> MonoTime {
        self.last_heartbeat
    }

    /// Re-evaluate the rung at `now`. A `now` earlier than a previous update
    /// leaves the ladder as it is: a clock that steps back neither escalates
    /// nor recovers the link.
    pub fn update(&mut self, now: MonoTime) -> LinkRung {
        if now < self.last_update {
            return self.rung;
        }
        self.last_update = now;
        let silence = self.silence(now);
        let lost = silence > self.cfg.lost_after;
        if lost && !self.following {
            self.lost_outside_follow = true;
        }
        (self.rung, self.action) = if lost && self.following && !self.lost_outside_follow {
            let grace_over = silence > self.cfg.lost_after.saturating_add(self.cfg.follow_grace);
            let action = if grace_over {
                FailsafeAction::Rtl
            } else {
                FailsafeAction::Warn
            };
            (LinkRung::LinkLostInFollow, action)
        } else if lost {
            (LinkRung::LinkLost, FailsafeAction::Rtl)
        } else if silence > self.cfg.degraded_after {
            (LinkRung::LinkDegraded, FailsafeAction::Warn)
        } else {
            (LinkRung::LinkOk, FailsafeAction::None)
        };
        self.rung
    }

    /// The rung as of the latest update or heartbeat.
    pub fn rung(&self) -> LinkRung {
        self.rung
    }

    /// The action as of the latest update: `LinkOk` None, `LinkDegraded`
    /// Warn, `LinkLost` Rtl, `LinkLostInFollow` Warn during the grace and
    /// Rtl after it.
    pub fn action(&self) -> FailsafeAction {
        self.action
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn t(ms: u64) -> MonoTime {
        MonoTime::from_ms(ms)
    }

    fn ladder() -> LostLinkLadder {
        LostLinkLadder::new(LostLinkConfig::default(), t(0))
    }

    #[test]
    fn degraded_strictly_after_five_seconds_of_silence() {
        let mut l = ladder();
        assert_eq!(l.update(t(4_999)), LinkRung::LinkOk);
        assert_eq!(l.action(), FailsafeAction::None);
        assert_eq!(l.update(t(5_000)), LinkRung::LinkOk);
        assert_eq!(l.update(t(5_001)), LinkRung::LinkDegraded);
        assert_eq!(l.action(), FailsafeAction::Warn);
    }

    #[test]
    fn lost_strictly_after_thirty_seconds_means_rtl() {
        let mut l = ladder();
        assert_eq!(l.update(t(30_000)), LinkRung::LinkDegraded);
        assert_eq!(l.update(t(30_001)), LinkRung::LinkLost);
        assert_eq!(l.action(), FailsafeAction::Rtl);
    }

    #[test]
    fn silence_counts_from_the_latest_heartbeat() {
        let mut l = ladder();
        l.heartbeat(t(20_000));
        assert_eq!(l.update(t(25_000)), LinkRung::LinkOk);
        assert_eq!(l.update(t(25_001)), LinkRung::LinkDegraded);
        assert_eq!(l.update(t(50_001)), LinkRung::LinkLost);
    }

    #[test]
    fn heartbeat_recovers_the_rung() {
        let mut l = ladder();
        l.update(t(31_000));
        assert_eq!(l.rung(), LinkRung::LinkLost);
        l.heartbeat(t(31_500));
        assert_eq!(l.rung(), LinkRung::LinkOk);
        assert_eq!(l.action(), FailsafeAction::None);
        assert_eq!(l.update(t(32_000)), LinkRung::LinkOk);
    }

    #[test]
    fn lost_in_follow_warns_through_the_grace_then_rtl() {
        let mut l = ladder();
        l.set_target_follow(true, t(1_000));
        assert_eq!(l.update(t(30_001)), LinkRung::LinkLostInFollow);
        assert_eq!(l.action(), FailsafeAction::Warn);
        assert_eq!(l.update(t(60_000)), LinkRung::LinkLostInFollow);
        assert_eq!(l.action(), FailsafeAction::Warn);
        assert_eq!(l.update(t(60_001)), LinkRung::LinkLostInFollow);
        assert_eq!(l.action(), FailsafeAction::Rtl);
    }

    #[test]
    fn follow_ending_during_loss_is_rtl_at_once() {
        let mut l = ladder();
        l.set_target_follow(true, t(0));
        l.update(t(40_000));
        assert_eq!(l.action(), FailsafeAction::Warn);
        l.set_target_follow(false, t(40_100));
        assert_eq!(l.rung(), LinkRung::LinkLost);
        assert_eq!(l.action(), FailsafeAction::Rtl);
    }

    #[test]
    fn follow_started_after_the_loss_buys_no_grace() {
        let mut l = ladder();
        l.update(t(31_000));
        assert_eq!(l.action(), FailsafeAction::Rtl);
        l.set_target_follow(true, t(32_000));
        assert_eq!(l.rung(), LinkRung::LinkLost);
        assert_eq!(l.action(), FailsafeAction::Rtl);
    }

    #[test]
    fn follow_started_while_degraded_gets_the_grace() {
        let mut l = ladder();
        l.update(t(10_000));
        l.set_target_follow(true, t(10_000));
        assert_eq!(l.update(t(45_000)), LinkRung::LinkLostInFollow);
        assert_eq!(l.action(), FailsafeAction::Warn);
    }

    #[test]
    fn configured_durations_are_honoured() {
        let cfg = LostLinkConfig {
            degraded_after: Duration::from_secs(1),
            lost_after: Duration::from_secs(2),
            follow_grace: Duration::ZERO,
        };
        let mut l = LostLinkLadder::new(cfg, t(100));
        assert_eq!(l.update(t(1_101)), LinkRung::LinkDegraded);
        assert_eq!(l.update(t(2_101)), LinkRung::LinkLost);
        l.heartbeat(t(2_200));
        l.set_target_follow(true, t(2_200));
        assert_eq!(l.update(t(4_201)), LinkRung::LinkLostInFollow);
        assert_eq!(
            l.action(),
            FailsafeAction::Rtl,
            "zero grace means RTL on loss"
        );
    }

    #[test]
    fn time_going_backwards_neither_panics_nor_changes_the_rung() {
        let mut l = LostLinkLadder::new(LostLinkConfig::default(), t(100_000));
        assert_eq!(l.update(t(0)), LinkRung::LinkOk);
        assert_eq!(l.action(), FailsafeAction::None);
        l.update(t(131_000));
        assert_eq!(l.rung(), LinkRung::LinkLost);
        assert_eq!(
            l.update(t(100_500)),
            LinkRung::LinkLost,
            "a backwards step does not recover"
        );
        l.heartbeat(t(50_000));
        assert_eq!(l.rung(), LinkRung::LinkOk);
        assert_eq!(
            l.last_heartbeat(),
            t(100_000),
            "an old heartbeat never rewinds the counter"
        );
    }

    #[test]
    fn config_validation_names_the_fields() {
        assert_eq!(LostLinkConfig::default().validate(), Ok(()));
        let bad = LostLinkConfig {
            degraded_after: Duration::from_secs(40),
            ..LostLinkConfig::default()
        };
        let err = bad.validate().unwrap_err();
        assert_eq!(
            err.to_string(),
            "lost_link.degraded_after (40s) must not exceed lost_after (30s)"
        );
        let zero = LostLinkConfig {
            lost_after: Duration::ZERO,
            degraded_after: Duration::ZERO,
            ..LostLinkConfig::default()
        };
        assert_eq!(zero.validate(), Err(LostLinkConfigError::LostAfterZero));
    }

    #[test]
    fn config_reads_humantime_toml_and_rejects_unknown_keys() {
        let cfg: LostLinkConfig =
            toml::from_str("lost_after = \"45s\"\nfollow_grace = \"1m\"").unwrap();
        assert_eq!(cfg.lost_after, Duration::from_secs(45));
        assert_eq!(cfg.follow_grace, Duration::from_secs(60));
        assert_eq!(cfg.degraded_after, Duration::from_secs(5));
        let err = toml::from_str::<LostLinkConfig>("lost_afterr = \"45s\"").unwrap_err();
        assert!(err.to_string().contains("lost_afterr"), "{err}");
    }
}
