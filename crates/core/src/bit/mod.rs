//! The pre-flight built-in test (F9): one report, one line per dependency,
//! each PASS, DEGRADED or FAIL with a reason.
//!
//! The executor runs it before ARMED (multirotor) or WAIT_AUTO (fixed
//! wing). FAIL blocks the transition; DEGRADED waits for a signed operator
//! acknowledgement. As in PX4's HealthAndArmingChecks, every item is its own
//! small function over the same inputs (grouped by subject in the files
//! below) and [`evaluate`] runs them all, so adding a check is adding a
//! function, and each can be tested alone. Everything the core cannot know by
//! itself (free disk space, wall clock, other actors' readiness) is gathered
//! by the shell into a [`BitEnvironment`] first.

mod components;
mod links;
mod mission;
pub mod params;
mod system;
mod vehicle;

use std::fmt;
use std::time::Duration;

use serde::{Deserialize, Serialize};
use thiserror::Error;

use crate::failsafe::BatteryConfig;
use crate::mission::{Mission, MissionLimits, MissionPlan};
use crate::telemetry::{GpsFixType, Telemetry};
use crate::time::MonoTime;
use crate::vocab::AutopilotKind;

/// One item's outcome. `Ord` puts the worst last: Pass < Degraded < Fail.
#[derive(Copy, Clone, Debug, PartialEq, Eq, PartialOrd, Ord, Hash, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum BitVerdict {
    Pass,
    /// Flyable only after a signed operator acknowledgement.
    Degraded,
    /// Blocks the transition.
    Fail,
}

impl fmt::Display for BitVerdict {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(match self {
            BitVerdict::Pass => "PASS",
            BitVerdict::Degraded => "DEGRADED",
            BitVerdict::Fail => "FAIL",
        })
    }
}

/// The items of the BIT, in report order.
#[derive(Copy, Clone, Debug, PartialEq, Eq, PartialOrd, Ord, Hash, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum BitItemId {
    FcLink,
    AutopilotSensors,
    AutopilotParams,
    Gps,
    Battery,
    Mission,
    MapObjects,
    StoreFreeSpace,
    WallClock,
    OperatorLink,
    ScanController,
    TelemetryStream,
}

impl BitItemId {
    pub const ALL: [BitItemId; 12] = [
        BitItemId::FcLink,
        BitItemId::AutopilotSensors,
        BitItemId::AutopilotParams,
        BitItemId::Gps,
        BitItemId::Battery,
        BitItemId::Mission,
        BitItemId::MapObjects,
        BitItemId::StoreFreeSpace,
        BitItemId::WallClock,
        BitItemId::OperatorLink,
        BitItemId::ScanController,
        BitItemId::TelemetryStream,
    ];

    /// The snake_case name used in the report and in JSON.
    pub fn name(self) -> &'static str {
        match self {
            BitItemId::FcLink => "fc_link",
            BitItemId::AutopilotSensors => "autopilot_sensors",
            BitItemId::AutopilotParams => "autopilot_params",
            BitItemId::Gps => "gps",
            BitItemId::Battery => "battery",
            BitItemId::Mission => "mission",
            BitItemId::MapObjects => "map_objects",
            BitItemId::StoreFreeSpace => "store_free_space",
            BitItemId::WallClock => "wall_clock",
            BitItemId::OperatorLink => "operator_link",
            BitItemId::ScanController => "scan_controller",
            BitItemId::TelemetryStream => "telemetry_stream",
        }
    }
}

impl fmt::Display for BitItemId {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.name())
    }
}

/// One line of the report.
#[derive(Clone, Debug, PartialEq, Eq, Serialize, Deserialize)]
pub struct BitItem {
    pub id: BitItemId,
    pub verdict: BitVerdict,
    pub reason: String,
}

impl BitItem {
    pub fn pass(id: BitItemId, reason: impl Into<String>) -> Self {
        BitItem {
            id,
            verdict: BitVerdict::Pass,
            reason: reason.into(),
        }
    }

    pub fn degraded(id: BitItemId, reason: impl Into<String>) -> Self {
        BitItem {
            id,
            verdict: BitVerdict::Degraded,
            reason: reason.into(),
        }
    }

    pub fn fail(id: BitItemId, reason: impl Into<String>) -> Self {
        BitItem {
            id,
            verdict: BitVerdict::Fail,
            reason: reason.into(),
        }
    }
}

impl fmt::Display for BitItem {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "{}  {}: {}", self.verdict, self.id, self.reason)
    }
}

/// The whole BIT: every item, in [`BitItemId::ALL`] order.
#[derive(Clone, Debug, PartialEq, Eq, Serialize, Deserialize)]
pub struct BitReport {
    pub items: Vec<BitItem>,
}

impl BitReport {
    /// The worst verdict of any item. A report with no items is a FAIL:
    /// a test that checked nothing proved nothing.
    pub fn overall(&self) -> BitVerdict {
        self.items
            .iter()
            .map(|i| i.verdict)
            .max()
            .unwrap_or(BitVerdict::Fail)
    }

    pub fn failures(&self) -> impl Iterator<Item = &BitItem> {
        self.items.iter().filter(|i| i.verdict == BitVerdict::Fail)
    }

    /// The items an operator must acknowledge before flight.
    pub fn degraded(&self) -> impl Iterator<Item = &BitItem> {
        self.items
            .iter()
            .filter(|i| i.verdict == BitVerdict::Degraded)
    }

    pub fn item(&self, id: BitItemId) -> Option<&BitItem> {
        self.items.iter().find(|i| i.id == id)
    }
}

/// One line per item, e.g. `FAIL  gps: 3D fix needed, have 2D (6 satellites)`.
impl fmt::Display for BitReport {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        for (n, item) in self.items.iter().enumerate() {
            if n > 0 {
                writeln!(f)?;
            }
            write!(f, "{item}")?;
        }
        Ok(())
    }
}

/// How the MapObjects pre-flight pull went (F8).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum MapObjectsPull {
    /// Pulled from the server for this mission.
    Fresh,
    /// The pull failed; the on-disk cache, this old, is used instead.
    Cached {
        #[serde(with = "humantime_serde")]
        age: Duration,
    },
    /// The pull failed and there is no cache.
    Unavailable { reason: String },
}

/// What the shell gathers for the BIT from outside the core.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct BitEnvironment {
    pub map_objects: MapObjectsPull,
    /// Free bytes on the persistent store; `None` if it could not be read.
    pub store_free_bytes: Option<u64>,
    /// System wall clock minus GPS time, in milliseconds; `None` until the
    /// two have been compared.
    pub wall_clock_offset_ms: Option<i64>,
    pub operator_link_up: bool,
    pub scan_controller_ready: bool,
    pub telemetry_stream_ready: bool,
    /// The parameters [`params::wanted`] asked for, as the autopilot
    /// reported them.
    #[serde(default)]
    pub autopilot_params: params::AutopilotParams,
    /// Why the backup fence's lists did not go up, when they were asked for
    /// and did not; the parameters are then left alone.
    #[serde(default)]
    pub backup_fence_refused: Option<String>,
}

/// Everything one BIT run looks at.
#[derive(Clone, Copy, Debug)]
pub struct BitInputs<'a> {
    pub now: MonoTime,
    /// When the latest HEARTBEAT from the autopilot arrived.
    pub last_autopilot_heartbeat: Option<MonoTime>,
    pub telemetry: &'a Telemetry,
    pub autopilot: Option<AutopilotKind>,
    pub variant: crate::executor::Variant,
    pub mission: Option<&'a Mission>,
    /// The plan the mission becomes on this airframe.
    pub plan: Option<&'a MissionPlan>,
    pub mission_limits: &'a MissionLimits,
    /// The wind a plane's added landing was placed for, and the tailwind
    /// it may land with.
    pub landing: &'a crate::mission::landing::LandingConfig,
    pub env: &'a BitEnvironment,
}

/// BIT limits. The battery item uses [`BatteryConfig::takeoff_min_pct`].
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct BitConfig {
    /// The autopilot's latest heartbeat must be at most this old.
    #[serde(with = "humantime_serde")]
    pub fc_link_max_age: Duration,
    pub min_satellites: u8,
    pub min_fix: GpsFixType,
    pub min_free_bytes: u64,
    /// How far the wall clock may be from GPS time.
    #[serde(with = "humantime_serde")]
    pub clock_tolerance: Duration,
    /// The mission needs a scan controller. `false` for an airframe that
    /// flies without one: the item passes, saying so.
    pub require_scan_controller: bool,
    /// The autopilot enforces the fences too, as a second layer should mxd
    /// or the companion computer die: the BIT sets its fence parameters
    /// ([`params::backup_fence`]) and fails if they do not read back.
    pub backup_fence: bool,
    /// How much looser than mxd's the autopilot's copy of the fences is
    /// ([`crate::geofence::backup`]), so mxd's own RTL always acts first.
    pub backup_fence_margin_m: f64,
}

impl Default for BitConfig {
    fn default() -> Self {
        BitConfig {
            fc_link_max_age: Duration::from_secs(3),
            min_satellites: 6,
            min_fix: GpsFixType::Fix3d,
            min_free_bytes: 100 * 1024 * 1024,
            clock_tolerance: Duration::from_secs(2),
            require_scan_controller: true,
            backup_fence: true,
            backup_fence_margin_m: 100.0,
        }
    }
}

/// What is wrong with a [`BitConfig`].
#[derive(Clone, Debug, PartialEq, Error)]
pub enum BitConfigError {
    #[error("bit.{field} must be greater than zero")]
    ZeroDuration { field: &'static str },
    #[error("bit.min_fix must be at least fix2d; no_fix would let a vehicle without GPS take off")]
    MinFixNone,
    #[error(
        "bit.backup_fence_margin_m must be a positive number of metres, not {0}: the autopilot's \
         fence must lie outside mxd's"
    )]
    BackupMargin(f64),
}

impl BitConfig {
    pub fn validate(&self) -> Result<(), BitConfigError> {
        if self.fc_link_max_age.is_zero() {
            return Err(BitConfigError::ZeroDuration {
                field: "fc_link_max_age",
            });
        }
        if self.clock_tolerance.is_zero() {
            return Err(BitConfigError::ZeroDuration {
                field: "clock_tolerance",
            });
        }
        if self.min_fix == GpsFixType::NoFix {
            return Err(BitConfigError::MinFixNone);
        }
        let margin = self.backup_fence_margin_m;
        if self.backup_fence && !(margin.is_finite() && margin > 0.0) {
            return Err(BitConfigError::BackupMargin(margin));
        }
        Ok(())
    }
}

/// Run every check. The report always has one item per [`BitItemId`], in
/// that order.
pub fn evaluate(inputs: &BitInputs<'_>, cfg: &BitConfig, battery: &BatteryConfig) -> BitReport {
    BitReport {
        items: vec![
            links::fc_link(inputs, cfg),
            vehicle::autopilot_sensors(inputs.telemetry),
            params::autopilot_params(
                inputs.autopilot,
                inputs.variant,
                inputs.plan,
                &inputs.env.autopilot_params,
                inputs.mission.map(|m| (m, inputs.landing)),
                cfg.backup_fence,
                inputs.env.backup_fence_refused.as_deref(),
            ),
            vehicle::gps(inputs.telemetry, cfg),
            vehicle::battery(inputs.telemetry, battery),
            mission::mission(inputs.mission, inputs.mission_limits, inputs.autopilot),
            mission::map_objects(&inputs.env.map_objects),
            system::store_free_space(inputs.env.store_free_bytes, cfg),
            system::wall_clock(inputs.env.wall_clock_offset_ms, inputs.telemetry, cfg),
            links::operator_link(inputs.env.operator_link_up),
            components::scan_controller(
                inputs.env.scan_controller_ready,
                cfg.require_scan_controller,
            ),
            components::telemetry_stream(inputs.env.telemetry_stream_ready),
        ],
    }
}

/// `1.5 s`, `42 s`, `12 min`, `3.2 h`: short enough for one report line.
fn human_duration(d: Duration) -> String {
    let secs = d.as_secs_f64();
    if secs < 10.0 {
        format!("{secs:.1} s")
    } else if secs < 120.0 {
        format!("{secs:.0} s")
    } else if secs < 2.0 * 3600.0 {
        format!("{:.0} min", secs / 60.0)
    } else {
        format!("{:.1} h", secs / 3600.0)
    }
}

#[cfg(test)]
mod tests;
