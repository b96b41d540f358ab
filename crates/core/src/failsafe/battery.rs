//! The battery ladder: remaining charge turned into RTL or land-now.
//!
//! The rule is the seed's: at or below `rtl_threshold_pct` the vehicle
//! returns, at or below `hard_floor_pct` it lands where it is. The ladder
//! latches on its own: a pack that sags under load and reads higher a moment
//! later has not recovered, so once it asked for RTL or Land it keeps asking
//! until [`BatteryLadder::reset_for_new_flight`]. Readings that are missing,
//! NaN or outside 0..=100 carry no information and change nothing. The only
//! way to fly on past a threshold is a [`BatteryOverride`], which the
//! executor builds from a verified, audited signed operator command.

use std::time::Duration;

use serde::{Deserialize, Serialize};
use thiserror::Error;

use super::FailsafeAction;
use crate::time::MonoTime;

/// Battery thresholds, in percent of capacity remaining.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct BatteryConfig {
    /// At or below this: RTL. Seed default 25 %.
    pub rtl_threshold_pct: f64,
    /// At or below this: land now. Seed default 15 %.
    pub hard_floor_pct: f64,
    /// The pre-flight BIT refuses take-off below this. The seed gives no
    /// number; 50 % leaves a full half of the pack for the mission above the
    /// RTL reserve. Must be above `rtl_threshold_pct`.
    pub takeoff_min_pct: f64,
    /// How long a reading must stay at or below a threshold before the
    /// ladder acts (ArduPilot's BATT_LOW_TIMER idea). Default 0 s: act on
    /// the first sample, because the autopilot's percentage is already
    /// filtered (coulomb counting, not raw voltage) and the seed says
    /// "trigger at ≤ threshold". Set e.g. "10s" for noisy, voltage-derived
    /// readings.
    #[serde(with = "humantime_serde")]
    pub low_for: Duration,
}

impl Default for BatteryConfig {
    fn default() -> Self {
        BatteryConfig {
            rtl_threshold_pct: 25.0,
            hard_floor_pct: 15.0,
            takeoff_min_pct: 50.0,
            low_for: Duration::ZERO,
        }
    }
}

/// What is wrong with a [`BatteryConfig`].
#[derive(Clone, Debug, PartialEq, Error)]
pub enum BatteryConfigError {
    #[error("battery.{field} ({value}) must be a percentage between 0 and 100")]
    NotAPercentage { field: &'static str, value: f64 },
    #[error(
        "battery.hard_floor_pct ({hard_floor_pct}) must be below rtl_threshold_pct ({rtl_threshold_pct})"
    )]
    HardFloorNotBelowRtl {
        hard_floor_pct: f64,
        rtl_threshold_pct: f64,
    },
    #[error(
        "battery.takeoff_min_pct ({takeoff_min_pct}) must be above rtl_threshold_pct ({rtl_threshold_pct})"
    )]
    TakeoffMinNotAboveRtl {
        takeoff_min_pct: f64,
        rtl_threshold_pct: f64,
    },
}

fn is_percentage(value: f64) -> bool {
    (0.0..=100.0).contains(&value)
}

impl BatteryConfig {
    pub fn validate(&self) -> Result<(), BatteryConfigError> {
        for (field, value) in [
            ("rtl_threshold_pct", self.rtl_threshold_pct),
            ("hard_floor_pct", self.hard_floor_pct),
            ("takeoff_min_pct", self.takeoff_min_pct),
        ] {
            if !is_percentage(value) {
                return Err(BatteryConfigError::NotAPercentage { field, value });
            }
        }
        if self.hard_floor_pct >= self.rtl_threshold_pct {
            return Err(BatteryConfigError::HardFloorNotBelowRtl {
                hard_floor_pct: self.hard_floor_pct,
                rtl_threshold_pct: self.rtl_threshold_pct,
            });
        }
        if self.takeoff_min_pct <= self.rtl_threshold_pct {
            return Err(BatteryConfigError::TakeoffMinNotAboveRtl {
                takeoff_min_pct: self.takeoff_min_pct,
                rtl_threshold_pct: self.rtl_threshold_pct,
            });
        }
        Ok(())
    }
}

/// What a verified signed operator command grants: permission to fly on
/// below `rtl_threshold_pct`, down to `floor_pct`.
///
/// While an override is active the ladder's thresholds become:
/// - RTL at or below `floor_pct` (instead of `rtl_threshold_pct`);
/// - land at or below `min(hard_floor_pct, floor_pct)`.
///
/// So a floor at or above the hard floor only moves the RTL point, and the
/// hard floor still lands the vehicle; a floor below the hard floor is the
/// operator explicitly accepting to fly below it, and the vehicle lands at
/// `floor_pct` (RTL is no longer asked for: below the hard floor there is no
/// charge to spare for the way home). An override lasts until
/// [`BatteryLadder::reset_for_new_flight`]; a later one replaces it.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct BatteryOverride {
    pub operator_id: String,
    pub rationale: String,
    pub granted_at: MonoTime,
    pub floor_pct: f64,
}

/// Why an override was not applied. The ladder is unchanged.
#[derive(Clone, Debug, PartialEq, Error)]
pub enum OverrideRejected {
    #[error("battery override has no operator id")]
    EmptyOperatorId,
    #[error("battery override from {operator_id} has no rationale")]
    EmptyRationale { operator_id: String },
    #[error("battery override floor_pct ({floor_pct}) must be a percentage between 0 and 100")]
    FloorNotAPercentage { floor_pct: f64 },
    #[error(
        "battery override floor_pct ({floor_pct}) must be below rtl_threshold_pct ({rtl_threshold_pct})"
    )]
    FloorNotBelowRtlThreshold {
        floor_pct: f64,
        rtl_threshold_pct: f64,
    },
    #[error("battery override refused: RTL was already commanded for low battery this flight")]
    RtlAlreadyCommanded,
    #[error("battery override refused: land-now was already commanded for low battery this flight")]
    AlreadyLanding,
}

/// The battery ladder. See the module documentation.
#[derive(Clone, Debug, PartialEq)]
pub struct BatteryLadder {
    cfg: BatteryConfig,
    override_granted: Option<BatteryOverride>,
    /// Since when valid readings have been at or below the RTL point.
    low_since: Option<MonoTime>,
    /// Since when valid readings have been at or below the land point.
    critical_since: Option<MonoTime>,
    last_reading_pct: Option<f64>,
    /// Latched: never decreases until `reset_for_new_flight`.
    action: FailsafeAction,
}

impl BatteryLadder {
    pub fn new(cfg: BatteryConfig) -> Self {
        BatteryLadder {
            cfg,
            override_granted: None,
            low_since: None,
            critical_since: None,
            last_reading_pct: None,
            action: FailsafeAction::None,
        }
    }

    pub fn config(&self) -> &BatteryConfig {
        &self.cfg
    }

    /// The thresholds in force: `(rtl_at_pct, land_at_pct)`, moved by an
    /// active override as described on [`BatteryOverride`].
    pub fn effective_thresholds(&self) -> (f64, f64) {
        match &self.override_granted {
            None => (self.cfg.rtl_threshold_pct, self.cfg.hard_floor_pct),
            Some(o) => (o.floor_pct, self.cfg.hard_floor_pct.min(o.floor_pct)),
        }
    }

    /// Feed the latest remaining-charge reading. `None`, NaN and values
    /// outside 0..=100 are ignored: they neither start, stop nor lower
    /// anything, but a timer already running still runs out.
    pub fn update(&mut self, remaining_pct: Option<f64>, now: MonoTime) -> FailsafeAction {
        if let Some(pct) = remaining_pct.filter(|p| is_percentage(*p)) {
            self.last_reading_pct = Some(pct);
            self.track(pct, now);
        }
        let held_for = |since: Option<MonoTime>| {
            since.is_some_and(|s| now.saturating_since(s) >= self.cfg.low_for)
        };
        let wanted = if held_for(self.critical_since) {
            FailsafeAction::Land
        } else if held_for(self.low_since) {
            FailsafeAction::Rtl
        } else {
            FailsafeAction::None
        };
        self.action = self.action.max(wanted);
        self.action
    }

    fn track(&mut self, pct: f64, now: MonoTime) {
        let (rtl_at, land_at) = self.effective_thresholds();
        if pct <= land_at {
            self.critical_since.get_or_insert(now);
        } else {
            self.critical_since = None;
        }
        if pct <= rtl_at {
            self.low_since.get_or_insert(now);
        } else {
            self.low_since = None;
        }
    }

    /// The latched action as of the latest update.
    pub fn action(&self) -> FailsafeAction {
        self.action
    }

    pub fn last_reading_pct(&self) -> Option<f64> {
        self.last_reading_pct
    }

    pub fn active_override(&self) -> Option<&BatteryOverride> {
        self.override_granted.as_ref()
    }

    /// Apply an operator override. It only loosens what has not yet
    /// happened: an RTL or land-now already commanded for the battery this
    /// flight stays commanded, and the override is refused so the operator
    /// hears so.
    pub fn apply_override(&mut self, o: BatteryOverride) -> Result<(), OverrideRejected> {
        if o.operator_id.trim().is_empty() {
            return Err(OverrideRejected::EmptyOperatorId);
        }
        if o.rationale.trim().is_empty() {
            return Err(OverrideRejected::EmptyRationale {
                operator_id: o.operator_id,
            });
        }
        if !is_percentage(o.floor_pct) {
            return Err(OverrideRejected::FloorNotAPercentage {
                floor_pct: o.floor_pct,
            });
        }
        if o.floor_pct >= self.cfg.rtl_threshold_pct {
            return Err(OverrideRejected::FloorNotBelowRtlThreshold {
                floor_pct: o.floor_pct,
                rtl_threshold_pct: self.cfg.rtl_threshold_pct,
            });
        }
        match self.action {
            FailsafeAction::Land => return Err(OverrideRejected::AlreadyLanding),
            FailsafeAction::Rtl => return Err(OverrideRejected::RtlAlreadyCommanded),
            _ => {}
        }
        self.override_granted = Some(o);
        let (rtl_at, land_at) = self.effective_thresholds();
        if self.last_reading_pct.is_none_or(|p| p > rtl_at) {
            self.low_since = None;
        }
        if self.last_reading_pct.is_none_or(|p| p > land_at) {
            self.critical_since = None;
        }
        Ok(())
    }

    /// Forget the latch, the timers and any override: a new flight starts
    /// from the configured thresholds.
    pub fn reset_for_new_flight(&mut self) {
        *self = BatteryLadder::new(self.cfg.clone());
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn t(ms: u64) -> MonoTime {
        MonoTime::from_ms(ms)
    }

    fn grant(floor_pct: f64) -> BatteryOverride {
        BatteryOverride {
            operator_id: "op-7".into(),
            rationale: "finish the target pass, landing site 200 m away".into(),
            granted_at: t(0),
            floor_pct,
        }
    }

    #[test]
    fn rtl_at_or_below_the_threshold_only() {
        let mut b = BatteryLadder::new(BatteryConfig::default());
        assert_eq!(b.update(Some(25.1), t(0)), FailsafeAction::None);
        assert_eq!(b.update(Some(25.0), t(1_000)), FailsafeAction::Rtl);
    }

    #[test]
    fn land_at_or_below_the_hard_floor_only() {
        let mut b = BatteryLadder::new(BatteryConfig::default());
        assert_eq!(b.update(Some(15.1), t(0)), FailsafeAction::Rtl);
        assert_eq!(b.update(Some(15.0), t(1_000)), FailsafeAction::Land);
    }

    #[test]
    fn rtl_latches_through_sag_recovery() {
        let mut b = BatteryLadder::new(BatteryConfig::default());
        b.update(Some(24.0), t(0));
        assert_eq!(b.update(Some(31.0), t(1_000)), FailsafeAction::Rtl);
        assert_eq!(b.update(Some(80.0), t(2_000)), FailsafeAction::Rtl);
    }

    #[test]
    fn land_latches() {
        let mut b = BatteryLadder::new(BatteryConfig::default());
        b.update(Some(14.0), t(0));
        assert_eq!(b.update(Some(22.0), t(1_000)), FailsafeAction::Land);
        assert_eq!(b.update(Some(60.0), t(2_000)), FailsafeAction::Land);
        assert_eq!(b.update(None, t(3_000)), FailsafeAction::Land);
    }

    #[test]
    fn bad_readings_never_lower_or_raise_the_action() {
        let mut b = BatteryLadder::new(BatteryConfig::default());
        for bad in [
            None,
            Some(f64::NAN),
            Some(-1.0),
            Some(101.0),
            Some(f64::NEG_INFINITY),
            Some(f64::INFINITY),
        ] {
            assert_eq!(b.update(bad, t(0)), FailsafeAction::None, "{bad:?}");
        }
        b.update(Some(20.0), t(1_000));
        for bad in [None, Some(f64::NAN), Some(-1.0), Some(101.0)] {
            assert_eq!(b.update(bad, t(2_000)), FailsafeAction::Rtl, "{bad:?}");
        }
        assert_eq!(b.last_reading_pct(), Some(20.0));
    }

    #[test]
    fn low_for_ignores_a_single_low_sample() {
        let cfg = BatteryConfig {
            low_for: Duration::from_secs(10),
            ..BatteryConfig::default()
        };
        let mut b = BatteryLadder::new(cfg);
        assert_eq!(
            b.update(Some(12.0), t(0)),
            FailsafeAction::None,
            "one glitch sample"
        );
        assert_eq!(
            b.update(Some(40.0), t(1_000)),
            FailsafeAction::None,
            "recovered before the timer"
        );
        assert_eq!(b.update(Some(24.0), t(2_000)), FailsafeAction::None);
        assert_eq!(b.update(Some(24.0), t(11_999)), FailsafeAction::None);
        assert_eq!(
            b.update(Some(24.0), t(12_000)),
            FailsafeAction::Rtl,
            "low for the full 10 s"
        );
    }

    #[test]
    fn low_for_timer_runs_out_without_new_readings() {
        let cfg = BatteryConfig {
            low_for: Duration::from_secs(10),
            ..BatteryConfig::default()
        };
        let mut b = BatteryLadder::new(cfg);
        b.update(Some(10.0), t(0));
        assert_eq!(b.update(None, t(9_999)), FailsafeAction::None);
        assert_eq!(b.update(None, t(10_000)), FailsafeAction::Land);
    }

    #[test]
    fn low_for_timers_are_per_threshold() {
        let cfg = BatteryConfig {
            low_for: Duration::from_secs(5),
            ..BatteryConfig::default()
        };
        let mut b = BatteryLadder::new(cfg);
        b.update(Some(20.0), t(0));
        b.update(Some(14.0), t(3_000));
        assert_eq!(
            b.update(Some(14.0), t(5_000)),
            FailsafeAction::Rtl,
            "low for 5 s, critical for 2 s"
        );
        assert_eq!(b.update(Some(14.0), t(8_000)), FailsafeAction::Land);
    }

    #[test]
    fn override_above_the_hard_floor_moves_only_the_rtl_point() {
        let mut b = BatteryLadder::new(BatteryConfig::default());
        b.update(Some(30.0), t(0));
        b.apply_override(grant(18.0)).unwrap();
        assert_eq!(b.effective_thresholds(), (18.0, 15.0));
        assert_eq!(b.update(Some(20.0), t(1_000)), FailsafeAction::None);
        assert_eq!(b.update(Some(18.0), t(2_000)), FailsafeAction::Rtl);
        assert_eq!(
            b.update(Some(15.0), t(3_000)),
            FailsafeAction::Land,
            "hard floor still lands"
        );
    }

    #[test]
    fn override_below_the_hard_floor_must_say_so_and_lands_at_its_floor() {
        let mut b = BatteryLadder::new(BatteryConfig::default());
        b.apply_override(grant(10.0)).unwrap();
        assert_eq!(b.effective_thresholds(), (10.0, 10.0));
        assert_eq!(b.update(Some(12.0), t(1_000)), FailsafeAction::None);
        assert_eq!(b.update(Some(10.0), t(2_000)), FailsafeAction::Land);
    }

    #[test]
    fn override_is_refused_once_the_battery_acted_and_changes_nothing() {
        let mut b = BatteryLadder::new(BatteryConfig::default());
        b.update(Some(24.0), t(0));
        assert_eq!(
            b.apply_override(grant(10.0)),
            Err(OverrideRejected::RtlAlreadyCommanded)
        );
        assert_eq!(b.active_override(), None);
        b.update(Some(14.0), t(1_000));
        assert_eq!(
            b.apply_override(grant(10.0)),
            Err(OverrideRejected::AlreadyLanding)
        );
        assert_eq!(b.action(), FailsafeAction::Land);
    }

    #[test]
    fn malformed_overrides_are_refused_with_the_reason() {
        let mut b = BatteryLadder::new(BatteryConfig::default());
        let no_id = BatteryOverride {
            operator_id: " ".into(),
            ..grant(20.0)
        };
        assert_eq!(
            b.apply_override(no_id),
            Err(OverrideRejected::EmptyOperatorId)
        );
        let no_why = BatteryOverride {
            rationale: String::new(),
            ..grant(20.0)
        };
        assert_eq!(
            b.apply_override(no_why),
            Err(OverrideRejected::EmptyRationale {
                operator_id: "op-7".into()
            })
        );
        assert!(matches!(
            b.apply_override(grant(f64::NAN)),
            Err(OverrideRejected::FloorNotAPercentage { .. })
        ));
        assert!(matches!(
            b.apply_override(grant(-5.0)),
            Err(OverrideRejected::FloorNotAPercentage { .. })
        ));
        let err = b.apply_override(grant(25.0)).unwrap_err();
        assert_eq!(
            err.to_string(),
            "battery override floor_pct (25) must be below rtl_threshold_pct (25)"
        );
        assert_eq!(b.active_override(), None);
        assert_eq!(b.effective_thresholds(), (25.0, 15.0));
    }

    #[test]
    fn reset_for_new_flight_clears_latch_and_override() {
        let mut b = BatteryLadder::new(BatteryConfig::default());
        b.apply_override(grant(20.0)).unwrap();
        b.update(Some(14.0), t(0));
        assert_eq!(b.action(), FailsafeAction::Land);
        b.reset_for_new_flight();
        assert_eq!(b.action(), FailsafeAction::None);
        assert_eq!(b.active_override(), None);
        assert_eq!(b.update(Some(90.0), t(1_000)), FailsafeAction::None);
    }

    #[test]
    fn config_validation_names_the_fields() {
        assert_eq!(BatteryConfig::default().validate(), Ok(()));
        let bad = BatteryConfig {
            hard_floor_pct: 30.0,
            ..BatteryConfig::default()
        };
        assert_eq!(
            bad.validate().unwrap_err().to_string(),
            "battery.hard_floor_pct (30) must be below rtl_threshold_pct (25)"
        );
        let bad = BatteryConfig {
            takeoff_min_pct: 20.0,
            ..BatteryConfig::default()
        };
        assert_eq!(
            bad.validate().unwrap_err().to_string(),
            "battery.takeoff_min_pct (20) must be above rtl_threshold_pct (25)"
        );
        let bad = BatteryConfig {
            rtl_threshold_pct: f64::NAN,
            ..BatteryConfig::default()
        };
        assert_eq!(
            bad.validate().unwrap_err().to_string(),
            "battery.rtl_threshold_pct (NaN) must be a percentage between 0 and 100"
        );
    }

    #[test]
    fn config_reads_toml_with_defaults_and_rejects_unknown_keys() {
        let cfg: BatteryConfig =
            toml::from_str("rtl_threshold_pct = 30.0\nlow_for = \"10s\"").unwrap();
        assert_eq!(cfg.rtl_threshold_pct, 30.0);
        assert_eq!(cfg.hard_floor_pct, 15.0);
        assert_eq!(cfg.low_for, Duration::from_secs(10));
        let err = toml::from_str::<BatteryConfig>("rtl_pct = 30.0").unwrap_err();
        assert!(err.to_string().contains("rtl_pct"), "{err}");
    }
}
