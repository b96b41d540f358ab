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

#[cfg(test)]
mod tests {
    use super::*;
    use crate::geofence::BreachKind;
    use crate::mission::{Fence, FenceKind, FenceShape};

    const HOME: LatLon = LatLon::new(-35.363261, 149.165230);

    fn t(ms: u64) -> MonoTime {
        MonoTime::from_ms(ms)
    }

    /// A 1 km inclusion square around home with a 50 m exclusion circle
    /// 200 m north of it.
    fn fences() -> FenceSet {
        let square = [45.0, 135.0, 225.0, 315.0]
            .iter()
            .map(|b| HOME.destination(*b, 500.0 * 2f64.sqrt()))
            .collect();
        FenceSet::new(&[
            Fence {
                kind: FenceKind::Inclusion,
                shape: FenceShape::Polygon { vertices: square },
            },
            Fence {
                kind: FenceKind::Exclusion,
                shape: FenceShape::Circle {
                    center: HOME.destination(0.0, 200.0),
                    radius_m: 50.0,
                },
            },
        ])
    }

    #[test]
    fn exclusion_entry_is_rtl_in_the_same_update() {
        let f = fences();
        let mut m = GeofenceMonitor::new();
        assert_eq!(
            m.update(&f, Some(HOME.destination(0.0, 140.0)), t(0)),
            FailsafeAction::None
        );
        assert_eq!(
            m.update(&f, Some(HOME.destination(0.0, 151.0)), t(200)),
            FailsafeAction::Rtl
        );
        let breach = m.current_breach().unwrap();
        assert_eq!(
            (breach.kind, breach.breach),
            (FenceKind::Exclusion, BreachKind::InsideExclusion)
        );
        assert_eq!(m.violations(), 1);
    }

    #[test]
    fn inclusion_exit_is_rtl_in_the_same_update() {
        let f = fences();
        let mut m = GeofenceMonitor::new();
        assert_eq!(
            m.update(&f, Some(HOME.destination(90.0, 499.0)), t(0)),
            FailsafeAction::None
        );
        assert_eq!(
            m.update(&f, Some(HOME.destination(90.0, 501.0)), t(100)),
            FailsafeAction::Rtl
        );
        let breach = m.current_breach().unwrap();
        assert_eq!(
            (breach.kind, breach.breach),
            (FenceKind::Inclusion, BreachKind::OutsideInclusion)
        );
    }

    #[test]
    fn violations_count_episodes_not_samples() {
        let f = fences();
        let mut m = GeofenceMonitor::new();
        let inside_exclusion = HOME.destination(0.0, 200.0);
        for i in 0..5 {
            m.update(&f, Some(inside_exclusion), t(i * 100));
        }
        assert_eq!(m.violations(), 1);
        m.update(&f, Some(HOME), t(600));
        assert_eq!(m.action(), FailsafeAction::None);
        m.update(&f, Some(inside_exclusion), t(700));
        assert_eq!(m.violations(), 2);
        assert_eq!(
            m.history().iter().map(|v| v.at).collect::<Vec<_>>(),
            [t(0), t(700)]
        );
        assert_eq!(m.history()[0].position, inside_exclusion);
    }

    #[test]
    fn history_keeps_the_latest_sixty_four() {
        let f = fences();
        let mut m = GeofenceMonitor::new();
        for i in 0..100u64 {
            m.update(&f, Some(HOME.destination(0.0, 200.0)), t(i * 2));
            m.update(&f, Some(HOME), t(i * 2 + 1));
        }
        assert_eq!(m.violations(), 100);
        assert_eq!(m.history().len(), GEOFENCE_HISTORY_LEN);
        assert_eq!(m.history().first().map(|v| v.at), Some(t(72)));
        assert_eq!(m.history().last().map(|v| v.at), Some(t(198)));
    }

    #[test]
    fn unknown_or_garbage_positions_keep_the_previous_answer() {
        let f = fences();
        let mut m = GeofenceMonitor::new();
        assert_eq!(m.update(&f, None, t(0)), FailsafeAction::None);
        assert_eq!(
            m.update(&f, Some(LatLon::new(f64::NAN, 149.0)), t(50)),
            FailsafeAction::None
        );
        m.update(&f, Some(HOME.destination(180.0, 800.0)), t(100));
        assert_eq!(m.update(&f, None, t(200)), FailsafeAction::Rtl);
        assert_eq!(
            m.update(&f, Some(LatLon::new(f64::INFINITY, 0.0)), t(300)),
            FailsafeAction::Rtl
        );
        assert_eq!(m.violations(), 1);
    }

    #[test]
    fn no_fences_means_no_breach() {
        let mut m = GeofenceMonitor::new();
        assert_eq!(
            m.update(
                &FenceSet::new(&[]),
                Some(HOME.destination(0.0, 50_000.0)),
                t(0)
            ),
            FailsafeAction::None
        );
    }

    #[test]
    fn reset_for_new_flight_keeps_diagnostics_but_counts_a_new_episode() {
        let f = fences();
        let mut m = GeofenceMonitor::new();
        m.update(&f, Some(HOME.destination(0.0, 200.0)), t(0));
        m.reset_for_new_flight();
        assert_eq!(m.action(), FailsafeAction::None);
        assert_eq!(m.violations(), 1);
        m.update(&f, Some(HOME.destination(0.0, 200.0)), t(100));
        assert_eq!(m.violations(), 2);
    }
}
