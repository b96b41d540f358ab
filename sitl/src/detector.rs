//! A scripted detector: the targets a scenario places in the world, seen
//! the way a camera on the vehicle would see them, as lines of the
//! daemon's detection feed (`docs/detection-feed.md`).
//!
//! A target is seen while it is within the detector's range of the vehicle
//! and the scenario says it exists; a moving target moves at its constant
//! velocity from the moment it appears. Each sighting is one feed line.
//! This is data and geometry only: the runner (`mxd-sitl daemon
//! --scenario`) reads the simulated vehicle's position and sim time, calls
//! [`Detector::sightings`] at the detector's rate, and sends the lines over
//! UDP. Its times are the vehicle's sim time, so a target moves at its
//! stated speed next to the vehicle at any speed-up.

use std::time::Duration;

use serde::Deserialize;

use crate::geo::{GeoPoint, dist_m, to_global_deg};

/// One target in the world.
#[derive(Debug, Clone, Deserialize, PartialEq)]
#[serde(deny_unknown_fields)]
pub struct TargetScript {
    pub track_id: u64,
    pub class: String,
    /// Where it is when it appears, from home.
    pub north_m: f64,
    pub east_m: f64,
    #[serde(default)]
    pub velocity_north_m_s: f64,
    #[serde(default)]
    pub velocity_east_m_s: f64,
    #[serde(default = "default_confidence")]
    pub confidence: f64,
    /// Sim time from the detector's start (the runner starts it when the
    /// executor enters FLY_MISSION) before it exists.
    #[serde(default, with = "humantime_serde")]
    pub appears_after: Duration,
    /// And when it is gone again (a target that drives away, or hides).
    #[serde(default, with = "humantime_serde")]
    pub gone_after: Option<Duration>,
}

fn default_confidence() -> f64 {
    0.9
}

/// The detector's own limits.
#[derive(Debug, Clone, Copy, Deserialize, PartialEq)]
#[serde(deny_unknown_fields, default)]
pub struct DetectorSpec {
    /// Targets further than this from the vehicle are not seen.
    pub range_m: f64,
    /// Sightings per second (sim time) of each visible target.
    pub rate_hz: f64,
}

impl Default for DetectorSpec {
    fn default() -> Self {
        DetectorSpec {
            range_m: 150.0,
            rate_hz: 2.0,
        }
    }
}

/// The targets, and where each one is at a given time.
#[derive(Debug, Clone)]
pub struct Detector {
    home: GeoPoint,
    spec: DetectorSpec,
    targets: Vec<TargetScript>,
}

/// One target seen: where, as a feed line would say it.
#[derive(Debug, Clone, PartialEq)]
pub struct Sighting {
    pub track_id: u64,
    pub class: String,
    pub confidence: f64,
    pub lat_deg: f64,
    pub lon_deg: f64,
}

impl Sighting {
    /// The feed line (version 1) for this sighting, seen at `seen_unix_ms`.
    pub fn feed_line(&self, seen_unix_ms: u64) -> String {
        serde_json::json!({
            "v": 1,
            "track_id": self.track_id,
            "class": self.class,
            "confidence": self.confidence,
            "position": {"kind": "at", "lat_deg": self.lat_deg, "lon_deg": self.lon_deg},
            "seen_unix_ms": seen_unix_ms,
        })
        .to_string()
    }
}

impl Detector {
    pub fn new(home: GeoPoint, spec: DetectorSpec, targets: Vec<TargetScript>) -> Detector {
        Detector {
            home,
            spec,
            targets,
        }
    }

    pub fn spec(&self) -> DetectorSpec {
        self.spec
    }

    /// Where target `track_id` is `t` after the detector started, if it
    /// exists then.
    pub fn position(&self, track_id: u64, t: Duration) -> Option<(f64, f64)> {
        let target = self.targets.iter().find(|x| x.track_id == track_id)?;
        self.position_of(target, t)
    }

    fn position_of(&self, target: &TargetScript, t: Duration) -> Option<(f64, f64)> {
        if t < target.appears_after || target.gone_after.is_some_and(|g| t >= g) {
            return None;
        }
        let dt = (t - target.appears_after).as_secs_f64();
        Some((
            target.north_m + target.velocity_north_m_s * dt,
            target.east_m + target.velocity_east_m_s * dt,
        ))
    }

    /// Every target the vehicle at `vehicle` (lat, lon) sees `t` after the
    /// detector started.
    pub fn sightings(&self, t: Duration, vehicle: (f64, f64)) -> Vec<Sighting> {
        let v = crate::geo::to_local_m(&self.home, vehicle.0, vehicle.1);
        self.targets
            .iter()
            .filter_map(|target| {
                let at = self.position_of(target, t)?;
                if dist_m(at, v) > self.spec.range_m {
                    return None;
                }
                let (lat_deg, lon_deg) = to_global_deg(&self.home, at.0, at.1);
                Some(Sighting {
                    track_id: target.track_id,
                    class: target.class.clone(),
                    confidence: target.confidence,
                    lat_deg,
                    lon_deg,
                })
            })
            .collect()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn home() -> GeoPoint {
        GeoPoint {
            lat_deg: -35.363261,
            lon_deg: 149.165230,
            alt_amsl_m: 584.0,
        }
    }

    fn target(appears_s: u64, gone_s: Option<u64>) -> TargetScript {
        TargetScript {
            track_id: 4,
            class: "vehicle".into(),
            north_m: 100.0,
            east_m: 0.0,
            velocity_north_m_s: 0.0,
            velocity_east_m_s: 2.0,
            confidence: 0.8,
            appears_after: Duration::from_secs(appears_s),
            gone_after: gone_s.map(Duration::from_secs),
        }
    }

    #[test]
    fn a_target_is_seen_only_in_range_and_while_it_exists_and_moves_at_its_velocity() {
        let d = Detector::new(
            home(),
            DetectorSpec {
                range_m: 50.0,
                rate_hz: 2.0,
            },
            vec![target(10, Some(60))],
        );
        let at = |n, e| to_global_deg(&home(), n, e);
        assert!(
            d.sightings(Duration::from_secs(5), at(100.0, 0.0))
                .is_empty()
        );
        let seen = d.sightings(Duration::from_secs(20), at(100.0, 0.0));
        assert_eq!(seen.len(), 1);
        let (n, e) = crate::geo::to_local_m(&home(), seen[0].lat_deg, seen[0].lon_deg);
        assert!(
            (n - 100.0).abs() < 0.01 && (e - 20.0).abs() < 0.01,
            "{n} {e}"
        );
        assert!(
            d.sightings(Duration::from_secs(20), at(0.0, 0.0))
                .is_empty(),
            "100 m away, range 50 m"
        );
        assert!(
            d.sightings(Duration::from_secs(61), at(100.0, 100.0))
                .is_empty()
        );
    }

    #[test]
    fn a_sighting_is_a_version_1_feed_line() {
        let s = Sighting {
            track_id: 4,
            class: "vehicle".into(),
            confidence: 0.8,
            lat_deg: -35.36,
            lon_deg: 149.16,
        };
        let v: serde_json::Value = serde_json::from_str(&s.feed_line(1_000)).unwrap();
        assert_eq!(v["v"], 1);
        assert_eq!(v["position"]["kind"], "at");
        assert_eq!(v["seen_unix_ms"], 1_000);
    }
}
