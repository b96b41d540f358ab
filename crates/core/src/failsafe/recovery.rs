//! After a failsafe RTL or Land: is the autopilot flying it, has someone
//! else taken over, and is anything getting worse?
//!
//! A mode mxd did not command, seen *after* the autopilot showed the
//! failsafe's mode, is a takeover: a pilot at another ground station or on
//! RC, or the autopilot's own failsafe (ArduCopter's fence BRAKE, PX4's
//! fence HOLD). Only the mode is seen, and a pilot's BRAKE and the fence's
//! BRAKE are the same number, so both are treated alike: neither is fought
//! (setting RTL again over either ping-pongs the vehicle between modes), the
//! operator is told once, and mxd acts again only on something worse. From
//! the failsafe ladders that is a more severe action (the battery floor's
//! Land); from here, a breach `backup_distance_m` further out than the
//! vehicle was at the takeover (inside then: that far outside), as
//! ArduPilot's own fence moves its trigger out for a pilot who takes over.
//! Coming back inside does not pull the trigger in again: real PX4 holding
//! a vehicle on the fence line read 0.3 m outside a second after it read
//! inside, and that is no reason to overrule the pilot. A mode change before the autopilot ever showed the command is a
//! refusal, which the executor re-sends, bounded.
//!
//! While an obeyed RTL is flown the distance outside the allowed area is
//! watched: growing for `worsening_for`, by the vehicle's own velocity and
//! its positions, or `worsening_by_m` beyond the least it has been since,
//! the RTL is taking it further out (a return point beyond the fence, a
//! wind it cannot beat) and the executor lands it where it is, as
//! ArduCopter's fence lands a copter that gets 100 m out. A turning plane
//! swings out before it comes back, so for a plane both distances are at
//! least two of its turn radii.
//!
//! Pure: the executor hands in what it sees and `now`, and acts on the
//! [`Verdict`].

use std::time::Duration;

use serde::{Deserialize, Serialize};
use thiserror::Error;

use crate::geofence::FenceSet;
use crate::position::LatLon;
use crate::telemetry::{FlightMode, GlobalPosition};
use crate::time::MonoTime;

/// Slower than this outward, the distance outside is not growing: GPS and
/// the estimator's velocity wander by a few tenths of a m/s in a hover.
pub const GROWING_M_S: f64 = 0.5;

/// The executor's `failsafe_recovery` section.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct RecoveryConfig {
    /// After a takeover, how much further outside than at the takeover
    /// the vehicle may go before mxd commands the failsafe again
    /// (ArduPilot's backup fence is 20 m out). A plane gets at least two
    /// turn radii.
    pub backup_distance_m: f64,
    /// An obeyed RTL whose distance outside keeps growing this long is
    /// escalated to Land.
    #[serde(with = "humantime_serde")]
    pub worsening_for: Duration,
    /// ... as is one that gets this much further outside than the least it
    /// has been since it was obeyed. Above a fast copter's stopping
    /// distance (10 m/s stops in 20 m). A plane gets at least two turn
    /// radii.
    pub worsening_by_m: f64,
}

impl Default for RecoveryConfig {
    fn default() -> Self {
        RecoveryConfig {
            backup_distance_m: 20.0,
            worsening_for: Duration::from_secs(10),
            worsening_by_m: 50.0,
        }
    }
}

/// What is wrong with a [`RecoveryConfig`].
#[derive(Clone, Debug, PartialEq, Error)]
pub enum RecoveryConfigError {
    #[error("failsafe_recovery.{field} ({value}) must be a finite number of metres above zero")]
    BadDistance { field: &'static str, value: f64 },
    #[error("failsafe_recovery.worsening_for must be greater than zero")]
    ZeroWorseningFor,
}

impl RecoveryConfig {
    pub fn validate(&self) -> Result<(), RecoveryConfigError> {
        for (field, value) in [
            ("backup_distance_m", self.backup_distance_m),
            ("worsening_by_m", self.worsening_by_m),
        ] {
            if !(value.is_finite() && value > 0.0) {
                return Err(RecoveryConfigError::BadDistance { field, value });
            }
        }
        if self.worsening_for.is_zero() {
            return Err(RecoveryConfigError::ZeroWorseningFor);
        }
        Ok(())
    }

    /// The limits for a vehicle: a plane (`turn_radius_m` given) gets at
    /// least two turn radii for both distances.
    pub fn limits(&self, turn_radius_m: Option<f64>) -> RecoveryLimits {
        let floor = turn_radius_m.map_or(0.0, |r| 2.0 * r.abs());
        RecoveryLimits {
            backup_distance_m: self.backup_distance_m.max(floor),
            worsening_for: self.worsening_for,
            worsening_by_m: self.worsening_by_m.max(floor),
        }
    }
}

/// [`RecoveryConfig`] for one vehicle.
#[derive(Copy, Clone, Debug, PartialEq)]
pub struct RecoveryLimits {
    pub backup_distance_m: f64,
    pub worsening_for: Duration,
    pub worsening_by_m: f64,
}

/// What the executor sees on one telemetry update while a failsafe is
/// commanded.
#[derive(Copy, Clone, Debug, PartialEq)]
pub struct Observation {
    /// The autopilot's mode is the commanded failsafe's (RTL or LAND, a
    /// plane's landing sequence in AUTO).
    pub following: bool,
    pub mode: FlightMode,
    /// [`FenceSet::distance_outside_m`] of the latest position; `None`
    /// without one.
    pub outside_m: Option<f64>,
    /// How fast that distance grows by the vehicle's velocity
    /// ([`outward_speed_m_s`]).
    pub outward_m_s: Option<f64>,
    /// Whether getting further out under this command calls for Land (the
    /// command is RTL; a Land has nothing above it).
    pub watch_worsening: bool,
}

/// What the executor should do about an [`Observation`].
#[derive(Clone, Debug, PartialEq)]
pub enum Verdict {
    /// Nothing new.
    Steady,
    /// The autopilot has not shown the command yet: the re-send rule
    /// applies.
    NotObeyed,
    /// Someone else's mode replaced the obeyed command, just now. Said
    /// once per takeover.
    TakenOver { mode: FlightMode, outside_m: f64 },
    /// Since the takeover the vehicle went past the backup distance:
    /// command the failsafe again.
    FurtherBreach { outside_m: f64, limit_m: f64 },
    /// The obeyed RTL takes the vehicle further out: land.
    Worsening {
        outside_m: f64,
        grew_m: f64,
        over: Duration,
    },
}

#[derive(Clone, Debug, Default, PartialEq)]
enum Phase {
    /// No command, or one sent and not yet shown by the autopilot.
    #[default]
    Waiting,
    /// The autopilot flies the command.
    Obeyed {
        /// The least distance outside since it was obeyed.
        lowest_m: Option<f64>,
        /// Since when, and from which distance, it has been growing.
        growing: Option<(MonoTime, f64)>,
    },
    /// A mode mxd did not command took over from the obeyed command.
    TakenOver {
        mode: FlightMode,
        /// Further outside than this is worse.
        limit_m: f64,
    },
}

/// The recovery watch over one failsafe command. See the module docs.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct Recovery {
    phase: Phase,
}

impl Recovery {
    pub fn new() -> Recovery {
        Recovery::default()
    }

    /// A failsafe command was sent (again): wait for the autopilot to show
    /// it.
    pub fn commanded(&mut self) {
        self.phase = Phase::Waiting;
    }

    /// The mode that took over from the obeyed command, while it is in
    /// charge.
    pub fn taken_over(&self) -> Option<FlightMode> {
        match self.phase {
            Phase::TakenOver { mode, .. } => Some(mode),
            _ => None,
        }
    }

    /// Whether the autopilot has shown the command since it was sent.
    pub fn obeyed(&self) -> bool {
        !matches!(self.phase, Phase::Waiting)
    }

    pub fn update(&mut self, o: &Observation, limits: &RecoveryLimits, now: MonoTime) -> Verdict {
        match &mut self.phase {
            Phase::Waiting if o.following => {
                self.phase = Phase::Obeyed {
                    lowest_m: o.outside_m,
                    growing: None,
                };
                Verdict::Steady
            }
            Phase::Waiting => Verdict::NotObeyed,
            Phase::Obeyed { .. } if !o.following => {
                let outside_m = o.outside_m.unwrap_or(0.0);
                self.phase = Phase::TakenOver {
                    mode: o.mode,
                    limit_m: outside_m + limits.backup_distance_m,
                };
                Verdict::TakenOver {
                    mode: o.mode,
                    outside_m,
                }
            }
            Phase::Obeyed { lowest_m, growing } => {
                let Some(d) = o.outside_m else {
                    return Verdict::Steady;
                };
                let lowest = lowest_m.map_or(d, |l| l.min(d));
                *lowest_m = Some(lowest);
                if !o.watch_worsening || d <= 0.0 {
                    *growing = None;
                    return Verdict::Steady;
                }
                if d - lowest >= limits.worsening_by_m {
                    return Verdict::Worsening {
                        outside_m: d,
                        grew_m: d - lowest,
                        over: Duration::ZERO,
                    };
                }
                if o.outward_m_s.is_some_and(|v| v >= GROWING_M_S) {
                    let (since, from) = *growing.get_or_insert((now, d));
                    let over = now.saturating_since(since);
                    // The positions must agree with the velocity: half the
                    // slowest growth, over the whole time.
                    let needed = 0.5 * GROWING_M_S * over.as_secs_f64();
                    if over >= limits.worsening_for && d - from >= needed {
                        return Verdict::Worsening {
                            outside_m: d,
                            grew_m: d - from,
                            over,
                        };
                    }
                } else {
                    *growing = None;
                }
                Verdict::Steady
            }
            Phase::TakenOver { .. } if o.following => {
                self.phase = Phase::Obeyed {
                    lowest_m: o.outside_m,
                    growing: None,
                };
                Verdict::Steady
            }
            Phase::TakenOver { mode, limit_m } => {
                *mode = o.mode;
                let Some(d) = o.outside_m else {
                    return Verdict::Steady;
                };
                if d > *limit_m {
                    let limit_m = *limit_m;
                    self.phase = Phase::Waiting;
                    return Verdict::FurtherBreach {
                        outside_m: d,
                        limit_m,
                    };
                }
                Verdict::Steady
            }
        }
    }
}

/// How fast the distance outside `fences` grows at the vehicle's reported
/// velocity, m/s (negative when it shrinks): the distance one second along
/// the velocity against the distance now. `None` without a finite position.
pub fn outward_speed_m_s(fences: &FenceSet, p: &GlobalPosition) -> Option<f64> {
    if !(p.lat_deg.is_finite() && p.lon_deg.is_finite()) {
        return None;
    }
    let here = LatLon::new(p.lat_deg, p.lon_deg);
    let speed = p.vel_north_m_s.hypot(p.vel_east_m_s);
    if !speed.is_finite() || speed < 0.05 {
        return Some(0.0);
    }
    let bearing = p.vel_east_m_s.atan2(p.vel_north_m_s).to_degrees();
    let ahead = here.destination(bearing, speed);
    Some(fences.distance_outside_m(ahead) - fences.distance_outside_m(here))
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::mission::{Fence, FenceKind, FenceShape};

    const HOME: LatLon = LatLon::new(-35.363261, 149.165230);

    fn t(ms: u64) -> MonoTime {
        MonoTime::from_ms(ms)
    }

    fn limits() -> RecoveryLimits {
        RecoveryConfig::default().limits(None)
    }

    fn seen(following: bool, mode: FlightMode, outside_m: f64, outward_m_s: f64) -> Observation {
        Observation {
            following,
            mode,
            outside_m: Some(outside_m),
            outward_m_s: Some(outward_m_s),
            watch_worsening: true,
        }
    }

    const BRAKE: FlightMode = FlightMode::Other { custom_mode: 17 };

    #[test]
    fn a_mode_change_before_obedience_is_a_refusal_and_after_it_a_takeover() {
        let mut r = Recovery::new();
        let l = limits();
        assert_eq!(
            r.update(&seen(false, FlightMode::Auto, 5.0, 0.0), &l, t(0)),
            Verdict::NotObeyed
        );
        assert_eq!(
            r.update(&seen(true, FlightMode::Rtl, 5.0, 0.0), &l, t(100)),
            Verdict::Steady
        );
        assert_eq!(
            r.update(&seen(false, BRAKE, 6.0, 0.0), &l, t(200)),
            Verdict::TakenOver {
                mode: BRAKE,
                outside_m: 6.0
            }
        );
        assert_eq!(r.taken_over(), Some(BRAKE));
        // Said once; another mode of the same takeover is no news.
        let loiter = seen(false, FlightMode::Loiter, 25.9, 0.0);
        assert_eq!(r.update(&loiter, &l, t(300)), Verdict::Steady);
        assert_eq!(r.taken_over(), Some(FlightMode::Loiter));
        assert_eq!(
            r.update(&seen(false, FlightMode::Loiter, 26.1, 0.0), &l, t(400)),
            Verdict::FurtherBreach {
                outside_m: 26.1,
                limit_m: 26.0
            }
        );
        assert!(!r.obeyed(), "waits for the command sent again");
    }

    #[test]
    fn coming_back_inside_does_not_pull_the_backup_distance_in() {
        let mut r = Recovery::new();
        let l = limits();
        r.update(&seen(true, FlightMode::Rtl, 10.0, 0.0), &l, t(0));
        r.update(&seen(false, BRAKE, 10.0, 0.0), &l, t(100));
        for (i, d) in [0.0, 0.3, 0.0, 29.9].into_iter().enumerate() {
            assert_eq!(
                r.update(&seen(false, BRAKE, d, 0.0), &l, t(200 + 100 * i as u64)),
                Verdict::Steady,
                "{d} m out"
            );
        }
        assert!(matches!(
            r.update(&seen(false, BRAKE, 30.1, 0.0), &l, t(700)),
            Verdict::FurtherBreach { .. }
        ));
        // Taken over inside: the backup distance outside the fences.
        let mut r = Recovery::new();
        r.update(&seen(true, FlightMode::Rtl, 0.0, 0.0), &l, t(0));
        r.update(&seen(false, BRAKE, 0.0, 0.0), &l, t(100));
        assert_eq!(
            r.update(&seen(false, BRAKE, 19.9, 0.0), &l, t(200)),
            Verdict::Steady
        );
        assert!(matches!(
            r.update(&seen(false, BRAKE, 20.1, 0.0), &l, t(300)),
            Verdict::FurtherBreach { limit_m, .. } if limit_m == 20.0
        ));
    }

    #[test]
    fn an_obeyed_rtl_growing_outward_for_the_bound_is_worsening() {
        let mut r = Recovery::new();
        let l = limits();
        r.update(&seen(true, FlightMode::Rtl, 2.0, 3.0), &l, t(0));
        let mut verdicts = vec![];
        for s in 1..=11u64 {
            let d = 2.0 + 3.0 * s as f64;
            verdicts.push(r.update(&seen(true, FlightMode::Rtl, d, 3.0), &l, t(s * 1_000)));
        }
        assert!(
            verdicts[..10].iter().all(|v| *v == Verdict::Steady),
            "{verdicts:?}"
        );
        assert!(matches!(
            verdicts[10],
            Verdict::Worsening { over, .. } if over == Duration::from_secs(10)
        ));
    }

    #[test]
    fn a_stop_then_a_climb_in_place_is_not_worsening() {
        // A copter at 10 m/s stops 20 m further out in 4 s, then climbs to
        // its return altitude for 8 s before it turns for home.
        let mut r = Recovery::new();
        let l = limits();
        r.update(&seen(true, FlightMode::Rtl, 1.0, 10.0), &l, t(0));
        for s in 1..=4u64 {
            let v = 10.0 - 2.5 * s as f64;
            let d = 1.0 + 10.0 * s as f64 - 1.25 * (s * s) as f64;
            assert_eq!(
                r.update(&seen(true, FlightMode::Rtl, d, v), &l, t(s * 1_000)),
                Verdict::Steady
            );
        }
        for s in 5..=12u64 {
            assert_eq!(
                r.update(&seen(true, FlightMode::Rtl, 21.0, 0.1), &l, t(s * 1_000)),
                Verdict::Steady
            );
        }
    }

    #[test]
    fn far_further_out_than_the_least_since_obeyed_is_worsening_at_once() {
        let mut r = Recovery::new();
        let l = limits();
        r.update(&seen(true, FlightMode::Rtl, 10.0, 0.0), &l, t(0));
        assert_eq!(
            r.update(&seen(true, FlightMode::Rtl, 59.0, 0.0), &l, t(100)),
            Verdict::Steady
        );
        assert!(matches!(
            r.update(&seen(true, FlightMode::Rtl, 60.0, 0.0), &l, t(200)),
            Verdict::Worsening { grew_m, .. } if grew_m == 50.0
        ));
        // A Land has nothing above it.
        let mut r = Recovery::new();
        let land = Observation {
            watch_worsening: false,
            ..seen(true, FlightMode::Land, 10.0, 0.0)
        };
        r.update(&land, &l, t(0));
        let far = Observation {
            outside_m: Some(100.0),
            ..land
        };
        assert_eq!(r.update(&far, &l, t(100)), Verdict::Steady);
    }

    #[test]
    fn a_plane_gets_two_turn_radii() {
        let l = RecoveryConfig::default().limits(Some(60.0));
        assert_eq!(l.backup_distance_m, 120.0);
        assert_eq!(l.worsening_by_m, 120.0);
        let l = RecoveryConfig::default().limits(Some(5.0));
        assert_eq!((l.backup_distance_m, l.worsening_by_m), (20.0, 50.0));
    }

    #[test]
    fn bad_config_is_refused_by_name() {
        let bad = RecoveryConfig {
            backup_distance_m: f64::NAN,
            ..RecoveryConfig::default()
        };
        assert!(
            bad.validate()
                .unwrap_err()
                .to_string()
                .contains("backup_distance_m")
        );
        let bad = RecoveryConfig {
            worsening_for: Duration::ZERO,
            ..RecoveryConfig::default()
        };
        assert_eq!(bad.validate(), Err(RecoveryConfigError::ZeroWorseningFor));
        assert_eq!(RecoveryConfig::default().validate(), Ok(()));
    }

    #[test]
    fn outward_speed_follows_the_velocity_against_the_fence() {
        let square = [45.0, 135.0, 225.0, 315.0]
            .iter()
            .map(|b| HOME.destination(*b, 100.0 * 2f64.sqrt()))
            .collect();
        let fences = FenceSet::new(&[Fence {
            kind: FenceKind::Inclusion,
            shape: FenceShape::Polygon { vertices: square },
        }]);
        let east = HOME.destination(90.0, 110.0);
        let at = |vn: f64, ve: f64| GlobalPosition {
            lat_deg: east.lat_deg,
            lon_deg: east.lon_deg,
            alt_amsl_m: 600.0,
            alt_rel_m: 30.0,
            vel_north_m_s: vn,
            vel_east_m_s: ve,
            vel_down_m_s: 0.0,
            heading_deg: None,
        };
        assert!((fences.distance_outside_m(east) - 10.0).abs() < 0.01);
        let out = outward_speed_m_s(&fences, &at(0.0, 4.0)).unwrap();
        assert!((out - 4.0).abs() < 0.01, "{out}");
        let back = outward_speed_m_s(&fences, &at(0.0, -4.0)).unwrap();
        assert!((back + 4.0).abs() < 0.01, "{back}");
        let along = outward_speed_m_s(&fences, &at(4.0, 0.0)).unwrap();
        assert!(along.abs() < 0.01, "{along}");
        assert_eq!(outward_speed_m_s(&fences, &at(0.0, 0.0)), Some(0.0));
    }
}
