//! The executor's section of the daemon configuration.
//!
//! Every limit the state machine applies is here with the seed's default, so
//! a test can shrink a timeout and the daemon's TOML can name any of them.
//! The config module composes this section with the others; unknown keys
//! are refused by name.

use std::time::Duration;

use serde::{Deserialize, Serialize};
use thiserror::Error;

use crate::bit::{BitConfig, BitConfigError};
use crate::executor::state::Variant;
use crate::failsafe::{
    BatteryConfig, BatteryConfigError, FailsafeConfig, LostLinkConfig, LostLinkConfigError,
    RecoveryConfig, RecoveryConfigError,
};
use crate::mission::MissionLimits;
use crate::mission::landing::{LandingConfig, LandingConfigError};
use crate::retry::{RetryPolicy, RetryPolicyError};

/// Who decides when a multirotor arms and takes off.
#[derive(Copy, Clone, Debug, Default, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum LaunchPolicy {
    /// Wait for a signed operator `Launch` command after BIT_OK.
    #[default]
    Operator,
    /// Arm and take off as soon as BIT_OK is reached (SITL scenarios).
    Auto,
}

/// Configuration of one executor.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct ExecutorConfig {
    pub variant: Variant,
    pub launch: LaunchPolicy,
    /// Retry budget and backoff of every command-sending transition.
    pub retry: RetryPolicy,
    pub lost_link: LostLinkConfig,
    pub battery: BatteryConfig,
    pub bit: BitConfig,
    pub mission_limits: MissionLimits,
    /// The wind a plane's added landing is flown into, and the tailwind
    /// the BIT accepts.
    pub landing: LandingConfig,
    /// How long to wait for COMMAND_ACK, and after an accepted arm or mode
    /// change for telemetry to show it. The daemon's configuration requires
    /// it to exceed the link's ACK timeout times its sends, so the link has
    /// answered an attempt before the executor makes the next one.
    #[serde(with = "humantime_serde")]
    pub command_timeout: Duration,
    /// How long a whole upload (with set-current and read-back) may take.
    #[serde(with = "humantime_serde")]
    pub upload_timeout: Duration,
    /// How long the shell may take to answer `RequestBitEnvironment`.
    #[serde(with = "humantime_serde")]
    pub bit_timeout: Duration,
    /// How long an accepted take-off may take to reach its altitude.
    #[serde(with = "humantime_serde")]
    pub takeoff_timeout: Duration,
    /// Take-off is complete at `takeoff_alt_m - takeoff_alt_tolerance_m`.
    pub takeoff_alt_tolerance_m: f64,
    /// How long POST_FLIGHT_SYNC waits for the MapObjects push before DONE.
    #[serde(with = "humantime_serde")]
    pub post_flight_sync_timeout: Duration,
    /// Above this relative altitude an armed vehicle with no landed state
    /// counts as airborne (adoption, failsafe activation).
    pub airborne_alt_m: f64,
    /// How long a failsafe command has to show in the autopilot's mode
    /// before it is sent again.
    #[serde(with = "humantime_serde")]
    pub failsafe_resend_after: Duration,
    /// How many times a failsafe command is sent again at most.
    pub failsafe_max_resends: u32,
    /// How an upload's timeout grows with its items and the link
    /// (`[executor.upload]`; `upload_timeout` is its fixed part).
    pub upload: UploadTiming,
    /// After an obeyed failsafe: when a takeover is followed by mxd acting
    /// again, and when an RTL getting further out becomes a Land
    /// (`failsafe::recovery`).
    pub failsafe_recovery: RecoveryConfig,
}

// --- upload timing -----------------------------------------------------------

/// What an upload's timeout is made of besides `upload_timeout`: every
/// item is one exchange up and one in the read-back, and an exchange a
/// lossy link breaks costs the vehicle's (or our) resend interval. At 20 %
/// loss each way an exchange succeeds with p = 0.64, costing on average
/// (1/p - 1) x 1 s = 0.56 s more: a fixed 30 s was too short for a
/// 50-item mission on such a link, and every late success meant an RTL.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct UploadTiming {
    /// Per item at least this (a clean link's exchanges and storage).
    #[serde(with = "humantime_serde")]
    pub per_item_min: Duration,
    /// How long a lost request or item waits to be sent again (ArduPilot
    /// asks again every second).
    #[serde(with = "humantime_serde")]
    pub resend_interval: Duration,
    /// Each way, until the link has measured its own.
    pub assumed_loss: f64,
    /// The mean per-item cost is multiplied by this: an unlucky upload's
    /// room over the mean.
    pub margin: f64,
    /// The longest any upload is given.
    #[serde(with = "humantime_serde")]
    pub max: Duration,
    /// The configuration is refused when the largest mission the limits
    /// allow would need more than `max` at this loss.
    pub design_loss: f64,
}

impl Default for UploadTiming {
    fn default() -> Self {
        UploadTiming {
            per_item_min: Duration::from_millis(100),
            resend_interval: Duration::from_secs(1),
            assumed_loss: 0.2,
            margin: 1.5,
            max: Duration::from_secs(45 * 60),
            design_loss: 0.2,
        }
    }
}

/// What the link measured: the last command's round trip and the share of
/// the vehicle's frames that did not arrive.
#[derive(Copy, Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct LinkQuality {
    pub rtt: Duration,
    pub loss: f64,
}

/// Exchanges one mission item costs: its upload and its read-back.
const EXCHANGES_PER_ITEM: f64 = 2.0;

/// The highest loss the rule takes (past it nothing gets through anyway).
const MAX_LOSS: f64 = 0.9;

impl UploadTiming {
    /// What one item is given, over a link like `link` (or the assumed one).
    pub fn per_item(&self, link: Option<LinkQuality>) -> Duration {
        let (rtt, loss) = link.map_or((Duration::ZERO, self.assumed_loss), |q| (q.rtt, q.loss));
        let loss = if loss.is_finite() {
            loss.clamp(0.0, MAX_LOSS)
        } else {
            MAX_LOSS
        };
        let retries = 1.0 / ((1.0 - loss) * (1.0 - loss)) - 1.0;
        let exchange = rtt.as_secs_f64() + retries * self.resend_interval.as_secs_f64();
        let mean = EXCHANGES_PER_ITEM * exchange * self.margin;
        Duration::from_secs_f64(mean).max(self.per_item_min)
    }
}

/// How long an upload of `items` items may take: `base` plus each item's
/// share for the link, at most `timing.max`.
pub fn upload_timeout(
    base: Duration,
    timing: &UploadTiming,
    items: usize,
    link: Option<LinkQuality>,
) -> Duration {
    let items = u32::try_from(items).unwrap_or(u32::MAX);
    base.saturating_add(timing.per_item(link).saturating_mul(items))
        .min(timing.max)
}

/// The most items a mission within `limits` can put on the vehicle: each
/// waypoint and a speed change before it, take-off, return and landing.
pub fn max_plan_items(limits: &MissionLimits) -> usize {
    limits.max_waypoints.saturating_mul(2).saturating_add(4)
}

impl Default for ExecutorConfig {
    fn default() -> Self {
        ExecutorConfig {
            variant: Variant::Multirotor,
            launch: LaunchPolicy::Operator,
            retry: RetryPolicy::default(),
            lost_link: LostLinkConfig::default(),
            battery: BatteryConfig::default(),
            bit: BitConfig::default(),
            mission_limits: MissionLimits::default(),
            landing: LandingConfig::default(),
            command_timeout: Duration::from_secs(5),
            upload_timeout: Duration::from_secs(30),
            bit_timeout: Duration::from_secs(10),
            takeoff_timeout: Duration::from_secs(60),
            takeoff_alt_tolerance_m: 1.0,
            post_flight_sync_timeout: Duration::from_secs(60),
            airborne_alt_m: 2.0,
            failsafe_resend_after: Duration::from_secs(3),
            failsafe_max_resends: 3,
            upload: UploadTiming::default(),
            failsafe_recovery: RecoveryConfig::default(),
        }
    }
}

/// What is wrong with an [`ExecutorConfig`].
#[derive(Clone, Debug, PartialEq, Error)]
pub enum ExecutorConfigError {
    #[error(transparent)]
    Retry(#[from] RetryPolicyError),
    #[error(transparent)]
    LostLink(#[from] LostLinkConfigError),
    #[error(transparent)]
    Battery(#[from] BatteryConfigError),
    #[error(transparent)]
    Bit(#[from] BitConfigError),
    #[error("executor.{0}")]
    Landing(#[from] LandingConfigError),
    #[error("executor.{0}")]
    Recovery(#[from] RecoveryConfigError),
    #[error("executor.{field} must be greater than zero")]
    ZeroDuration { field: &'static str },
    #[error("executor.{field} ({value}) must be a finite number of metres, zero or more")]
    BadDistance { field: &'static str, value: f64 },
    #[error("executor.upload.{field} ({value}) must be a fraction from 0 to {MAX_LOSS}")]
    BadLoss { field: &'static str, value: f64 },
    #[error("executor.upload.margin ({0}) must be 1 or more")]
    BadMargin(f64),
    #[error(
        "executor.upload.max ({max:?}) is too short: the largest mission mission_limits allow \
         ({items} items) needs {needed:?} at executor.upload.design_loss {loss}; raise max, \
         or lower mission_limits.max_waypoints"
    )]
    UploadNeverFits {
        max: Duration,
        items: usize,
        needed: Duration,
        loss: f64,
    },
}

impl ExecutorConfig {
    pub fn validate(&self) -> Result<(), ExecutorConfigError> {
        self.retry.validate()?;
        self.lost_link.validate()?;
        self.battery.validate()?;
        self.bit.validate()?;
        self.landing.validate()?;
        self.failsafe_recovery.validate()?;
        for (field, d) in [
            ("command_timeout", self.command_timeout),
            ("upload_timeout", self.upload_timeout),
            ("bit_timeout", self.bit_timeout),
            ("takeoff_timeout", self.takeoff_timeout),
            ("post_flight_sync_timeout", self.post_flight_sync_timeout),
            ("failsafe_resend_after", self.failsafe_resend_after),
            ("upload.resend_interval", self.upload.resend_interval),
            ("upload.max", self.upload.max),
        ] {
            if d.is_zero() {
                return Err(ExecutorConfigError::ZeroDuration { field });
            }
        }
        for (field, value) in [
            ("takeoff_alt_tolerance_m", self.takeoff_alt_tolerance_m),
            ("airborne_alt_m", self.airborne_alt_m),
        ] {
            if !(value.is_finite() && value >= 0.0) {
                return Err(ExecutorConfigError::BadDistance { field, value });
            }
        }
        self.validate_upload()
    }

    fn validate_upload(&self) -> Result<(), ExecutorConfigError> {
        let u = &self.upload;
        for (field, value) in [
            ("assumed_loss", u.assumed_loss),
            ("design_loss", u.design_loss),
        ] {
            if !(value.is_finite() && (0.0..=MAX_LOSS).contains(&value)) {
                return Err(ExecutorConfigError::BadLoss { field, value });
            }
        }
        if !(u.margin.is_finite() && u.margin >= 1.0) {
            return Err(ExecutorConfigError::BadMargin(u.margin));
        }
        let items = max_plan_items(&self.mission_limits);
        let unbounded = UploadTiming {
            max: Duration::MAX,
            ..u.clone()
        };
        let design = LinkQuality {
            rtt: Duration::ZERO,
            loss: u.design_loss,
        };
        let needed = upload_timeout(self.upload_timeout, &unbounded, items, Some(design));
        if needed > u.max {
            return Err(ExecutorConfigError::UploadNeverFits {
                max: u.max,
                items,
                needed,
                loss: u.design_loss,
            });
        }
        Ok(())
    }

    /// The failsafe ladders' part of this configuration.
    pub fn failsafe(&self) -> FailsafeConfig {
        FailsafeConfig {
            lost_link: self.lost_link.clone(),
            battery: self.battery.clone(),
        }
    }
}

#[cfg(test)]
mod upload_tests {
    use super::*;

    #[test]
    fn the_upload_timeout_grows_with_the_items_and_the_links_loss() {
        let t = UploadTiming::default();
        let base = Duration::from_secs(30);
        let clean = LinkQuality {
            rtt: Duration::from_millis(20),
            loss: 0.0,
        };
        let lossy = LinkQuality {
            rtt: Duration::from_millis(20),
            loss: 0.2,
        };
        // A clean link: the floor-ish cost of the round trips only.
        assert_eq!(t.per_item(Some(clean)), Duration::from_millis(100));
        // 20 % each way: (1/0.64 - 1) s = 0.5625 s more per exchange, two
        // exchanges an item, times the margin.
        let per = t.per_item(Some(lossy)).as_secs_f64();
        assert!((per - 2.0 * (0.02 + 0.5625) * 1.5).abs() < 1e-9, "{per}");
        let fifty = upload_timeout(base, &t, 50, Some(lossy));
        assert!(fifty > Duration::from_secs(30 + 50 * 56 / 100), "{fifty:?}");
        assert!(upload_timeout(base, &t, 5, Some(lossy)) < fifty);
        assert_eq!(upload_timeout(base, &t, 0, Some(lossy)), base);
        // Unmeasured: the assumed loss; never past the ceiling.
        assert_eq!(
            t.per_item(None),
            t.per_item(Some(LinkQuality {
                rtt: Duration::ZERO,
                loss: 0.2
            }))
        );
        assert_eq!(upload_timeout(base, &t, 1_000_000, None), t.max);
        assert_eq!(
            t.per_item(Some(LinkQuality {
                rtt: Duration::ZERO,
                loss: f64::NAN
            })),
            t.per_item(Some(LinkQuality {
                rtt: Duration::ZERO,
                loss: 0.9
            }))
        );
    }

    #[test]
    fn a_ceiling_a_max_size_mission_could_never_fit_is_refused_naming_both() {
        let mut cfg = ExecutorConfig::default();
        cfg.validate().unwrap();
        cfg.upload.max = Duration::from_secs(120);
        let e = cfg.validate().unwrap_err();
        let text = e.to_string();
        assert!(
            matches!(e, ExecutorConfigError::UploadNeverFits { items: 1004, .. }),
            "{e:?}"
        );
        assert!(
            text.contains("executor.upload.max") && text.contains("1004 items"),
            "{text}"
        );
        cfg.mission_limits.max_waypoints = 20;
        cfg.validate().unwrap();
        cfg.upload.design_loss = 0.95;
        assert!(matches!(
            cfg.validate(),
            Err(ExecutorConfigError::BadLoss {
                field: "design_loss",
                ..
            })
        ));
    }
}
