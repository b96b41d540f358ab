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
    /// After an obeyed failsafe: when a takeover is followed by mxd acting
    /// again, and when an RTL getting further out becomes a Land
    /// (`failsafe::recovery`).
    pub failsafe_recovery: RecoveryConfig,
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
