//! What the executor knows of the vehicle and its link: the link's state,
//! the autopilot on it, the latest telemetry and when it came, what the
//! link measured. Every rule reads it; only the vehicle's events
//! (`mod.rs`) write it.

use crate::executor::config::LinkQuality;
use crate::position::{AltFrame, Location};
use crate::telemetry::{AutopilotKind, Telemetry};
use crate::time::MonoTime;

use super::LinkStatus;

#[derive(Clone, Debug)]
pub(super) struct Vehicle {
    pub(super) link: LinkStatus,
    pub(super) autopilot: Option<AutopilotKind>,
    pub(super) telemetry: Telemetry,
    pub(super) telemetry_seen: bool,
    /// When the latest telemetry arrived: the freshness of the autopilot
    /// link for the BIT.
    pub(super) last_telemetry_at: Option<MonoTime>,
    /// What the link last measured, for upload timeouts.
    pub(super) link_quality: Option<LinkQuality>,
    /// The vehicle has been airborne since take-off (or adoption) began.
    pub(super) flew: bool,
}

impl Vehicle {
    /// Where the vehicle is, from the latest telemetry.
    pub(super) fn location(&self) -> Option<Location> {
        let p = self.telemetry.position?;
        Some(Location::new(
            p.lat_deg,
            p.lon_deg,
            p.alt_rel_m,
            AltFrame::Relative,
        ))
    }
}

impl Default for Vehicle {
    fn default() -> Vehicle {
        Vehicle {
            link: LinkStatus::NeverUp,
            autopilot: None,
            telemetry: Telemetry::default(),
            telemetry_seen: false,
            last_telemetry_at: None,
            link_quality: None,
            flew: false,
        }
    }
}
