//! The geofence monitor: every position checked against the mission's fences,
//! an INCLUSION exit and an EXCLUSION entry both answered with RTL.
//!
//! There is no debounce. The seed allows 500 ms from the telemetry that shows
//! a breach to the RTL command, and telemetry arrives every 100–250 ms, so the
//! very update that sees the breaching position asks for RTL. The monitor
//! also keeps the diagnostics the seed asks for: how many breach episodes
//! there were and a bounded history of them.

use super::FailsafeAction;
use crate::geofence::{FenceBreach, FenceSet};
use crate::position::LatLon;
use crate::time::MonoTime;

/// How many violations [`GeofenceMonitor::history`] keeps; older ones are
/// dropped first (the count in [`GeofenceMonitor::violations`] is not).
pub const GEOFENCE_HISTORY_LEN: usize = 64;

/// One breach episode: the first position seen outside the allowed area.
#[derive(Clone, Debug, PartialEq)]
pub struct GeofenceViolation {
    pub at: MonoTime,
    pub breach: FenceBreach,
    pub position: LatLon,
}

/// The geofence monitor. See the module documentation.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct GeofenceMonitor {
    current: Option<FenceBreach>,
    violations: u32,
    /// Oldest first; at most [`GEOFENCE_HISTORY_LEN`] (64) long, so dropping
    /// the oldest with `remove(0)` costs nothing worth a ring buffer.
    history: Vec<GeofenceViolation>,
}

impl GeofenceMonitor {
    pub fn new() -> Self {
        GeofenceMonitor::default()
    }

    /// Check the latest position. `Rtl` while the position breaches any
    /// fence, `None` once it is back where the fences allow.
    ///
    /// No position (or a non-finite one) says nothing new: the previous
    /// answer stands, so losing the position while outside the fence does
    /// not cancel the breach.
    pub fn update(
        &mut self,
        fences: &FenceSet,
        position: Option<LatLon>,
        now: MonoTime,
    ) -> FailsafeAction {
        let Some(position) = position.filter(|p| p.lat_deg.is_finite() && p.lon_deg.is_finite())
        else {
            return self.action();
        };
        match fences.check_point(position) {
            Ok(()) => self.current = None,
            Err(breach) => {
                if self.current.is_none() {
                    self.violations = self.violations.saturating_add(1);
                    if self.history.len() == GEOFENCE_HISTORY_LEN {
                        self.history.remove(0);
                    }
                    self.history.push(GeofenceViolation {
                        at: now,
                        breach: breach.clone(),
                        position,
                    });
                }
                self.current = Some(breach);
            }
        }
        self.action()
    }

    /// The action as of the latest update.
    pub fn action(&self) -> FailsafeAction {
        if self.current.is_some() {
            FailsafeAction::Rtl
        } else {
            FailsafeAction::None
        }
    }

    /// The breach of the latest position, if it was outside the allowed area.
    pub fn current_breach(&self) -> Option<&FenceBreach> {
        self.current.as_ref()
    }

    /// Breach episodes so far: entering a breach counts once, however many
    /// samples stay outside.
    pub fn violations(&self) -> u32 {
        self.violations
    }

    /// The latest violations, oldest first, at most [`GEOFENCE_HISTORY_LEN`].
    pub fn history(&self) -> &[GeofenceViolation] {
        &self.history
    }

    /// A new flight: forget the current breach so the first breaching
    /// sample of the new flight counts as a new episode. The count and the
    /// history are diagnostics and survive.
    pub fn reset_for_new_flight(&mut self) {
        self.current = None;
    }
}
