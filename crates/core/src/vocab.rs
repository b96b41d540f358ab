//! The words every room of the core shares, at its bottom: which airframe,
//! which autopilot, what the autopilot's parameters read, the wind. With
//! [`crate::time`] and [`crate::position`] (locations and their altitude
//! frames) this is the floor the rooms stand on: `bit`, `mission`,
//! `telemetry` and `executor` import these from here, never from each
//! other, so no two of them are tied in a circle
//! (`scripts/check-core-imports.py`, run by `just purity`). Nothing here
//! imports the rest of the crate.

use std::collections::BTreeMap;

use serde::{Deserialize, Serialize};

/// Which kind of airframe the executor flies.
#[derive(
    Copy, Clone, Debug, Default, PartialEq, Eq, Hash, PartialOrd, Ord, Serialize, Deserialize,
)]
#[serde(rename_all = "snake_case")]
pub enum Variant {
    #[default]
    Multirotor,
    FixedWing,
}

/// Which flight stack is on the other end of the link.
#[derive(Copy, Clone, Debug, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum AutopilotKind {
    ArduPilot,
    Px4,
    Other,
}

/// Parameter values as read from the autopilot: `None` where the read got
/// no answer (the autopilot may not have the parameter).
pub type AutopilotParams = BTreeMap<String, Option<f32>>;

/// Wind at the landing site: where it blows from (degrees true, 0 = north,
/// as forecasts and ArduPilot's `SIM_WIND_DIR` give it) and how hard.
#[derive(Copy, Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Wind {
    pub from_deg: f64,
    pub speed_m_s: f64,
}

impl Wind {
    /// Along a landing heading: the headwind (negative: a tailwind) and
    /// the crosswind's size.
    pub fn components(&self, heading_deg: f64) -> (f64, f64) {
        let off = (self.from_deg - heading_deg).to_radians();
        (
            self.speed_m_s * off.cos(),
            (self.speed_m_s * off.sin()).abs(),
        )
    }
}
