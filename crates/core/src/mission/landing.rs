//! The approach of a landing sequence mxd adds for a plane, sized from the
//! plane's own parameters.
//!
//! ArduPlane flies the last leg of a landing as a straight glide slope from
//! the approach waypoint's altitude, aimed at a point short of the landing
//! point so that its flare ends there; the flare starts `LAND_FLARE_SEC`
//! before the ground at the approach sink rate (at most `2 × LAND_FLARE_ALT`
//! up) and slows the sink to `TECS_LAND_SINK`. It never lets the flare
//! start before half-way along the leg. So a leg that suits the plane is
//! one whose slope it can hold at its approach airspeed without asking TECS
//! for more than half its `TECS_SINK_MAX`, and that is at least twice as
//! long as the flare. A fixed 300 m leg was too shallow for some planes and
//! too short for fast ones; this derives it.

use crate::bit::params::AutopilotParams;

/// The parameters read for the approach, ArduPlane's names.
pub const TECS_LAND_ARSPD: &str = "TECS_LAND_ARSPD";
pub const AIRSPEED_CRUISE: &str = "AIRSPEED_CRUISE";
pub const AIRSPEED_MIN: &str = "AIRSPEED_MIN";
pub const TECS_SINK_MAX: &str = "TECS_SINK_MAX";
pub const TECS_LAND_SINK: &str = "TECS_LAND_SINK";
pub const LAND_FLARE_ALT: &str = "LAND_FLARE_ALT";
pub const LAND_FLARE_SEC: &str = "LAND_FLARE_SEC";

/// Every parameter [`approach`] reads.
pub const PARAMS: [&str; 7] = [
    TECS_LAND_ARSPD,
    AIRSPEED_CRUISE,
    AIRSPEED_MIN,
    TECS_SINK_MAX,
    TECS_LAND_SINK,
    LAND_FLARE_ALT,
    LAND_FLARE_SEC,
];

/// Of `TECS_SINK_MAX`, what the approach may use: the rest is TECS's margin
/// for gusts and the speed it must bleed.
const SINK_SHARE: f64 = 0.5;
/// Glide slopes outside these are not flown: shallower wastes the leg and
/// floats, steeper dives the plane at its flare.
const MIN_SLOPE_DEG: f64 = 3.0;
const MAX_SLOPE_DEG: f64 = 10.0;
/// ArduPlane's LAND_FLARE_AIM default: the flare's sink rate is taken as
/// half-way between the approach's and TECS_LAND_SINK.
const FLARE_AIM: f64 = 0.5;

/// The approach leg for a plane, and what it was derived from.
#[derive(Clone, Debug, PartialEq)]
pub struct Approach {
    /// From the approach waypoint to the landing point.
    pub length_m: f64,
    /// The approach waypoint's height above the landing point.
    pub height_m: f64,
    pub slope_deg: f64,
    pub airspeed_m_s: f64,
    /// Where the flare begins, before the landing point.
    pub flare_distance_m: f64,
    /// TECS_SINK_MAX as read (or defaulted).
    pub sink_max_m_s: f64,
    /// How it was derived, for the BIT report.
    pub reason: String,
}

/// Why no approach could be derived.
#[derive(Clone, Debug, PartialEq, thiserror::Error)]
pub enum LandingError {
    #[error("{name} is {value}: {why}")]
    Param {
        name: &'static str,
        value: f32,
        why: &'static str,
    },
}

/// The approach at `height_m` above the landing point for the plane whose
/// parameters were `read` (ArduPlane's defaults for any not read).
pub fn approach(read: &AutopilotParams, height_m: f64) -> Result<Approach, LandingError> {
    let mut defaulted = Vec::new();
    let mut get = |name: &'static str, default: f32| match read.get(name).copied().flatten() {
        Some(v) => v,
        None => {
            defaulted.push(name);
            default
        }
    };
    let land_arspd = get(TECS_LAND_ARSPD, -1.0);
    let cruise = get(AIRSPEED_CRUISE, 22.0);
    let min = get(AIRSPEED_MIN, 9.0);
    let sink_max = get(TECS_SINK_MAX, 5.0);
    let land_sink = get(TECS_LAND_SINK, 0.25);
    let flare_alt = get(LAND_FLARE_ALT, 3.0);
    let flare_sec = get(LAND_FLARE_SEC, 2.0);
    let positive = |name, value: f32, why| {
        if value > 0.0 && value.is_finite() {
            Ok(f64::from(value))
        } else {
            Err(LandingError::Param { name, value, why })
        }
    };
    let sink_max = positive(
        TECS_SINK_MAX,
        sink_max,
        "the plane could not descend on the approach",
    )?;
    let cruise = positive(AIRSPEED_CRUISE, cruise, "no approach airspeed")?;
    // ArduPlane's approach airspeed: TECS_LAND_ARSPD, else half-way between
    // cruise and minimum.
    let (airspeed, from) = if land_arspd >= 0.0 && land_arspd.is_finite() {
        (f64::from(land_arspd), "TECS_LAND_ARSPD".to_string())
    } else {
        (
            0.5 * (cruise + f64::from(min.max(0.0))),
            format!("half-way between AIRSPEED_CRUISE {cruise} and AIRSPEED_MIN {min}"),
        )
    };
    let airspeed = positive(TECS_LAND_ARSPD, airspeed as f32, "no approach airspeed")?;
    let sink = sink_max * SINK_SHARE;
    let slope = (sink / airspeed)
        .atan()
        .clamp(MIN_SLOPE_DEG.to_radians(), MAX_SLOPE_DEG.to_radians());
    let approach_sink = airspeed * slope.tan();
    let aim_height = (f64::from(flare_sec.max(0.0)) * approach_sink)
        .min(2.0 * f64::from(flare_alt.max(0.0)))
        .max(f64::from(flare_alt.max(0.0)));
    let flare_sink =
        (FLARE_AIM * f64::from(land_sink.max(0.0)) + (1.0 - FLARE_AIM) * approach_sink).max(0.1);
    let flare_distance_m = airspeed * aim_height / flare_sink;
    let mut length_m = height_m / slope.tan();
    let mut note = String::new();
    if length_m < 2.0 * flare_distance_m {
        length_m = 2.0 * flare_distance_m;
        note = format!(", lengthened to twice the {flare_distance_m:.0} m flare");
    }
    let slope_deg = (height_m / length_m).atan().to_degrees();
    let mut reason = format!(
        "approach {length_m:.0} m at {slope_deg:.1}° from {height_m:.0} m: {airspeed:.1} m/s ({from}), \
         sinking {:.1} m/s (half of TECS_SINK_MAX {sink_max}){note}; flare from {flare_distance_m:.0} m out \
         (LAND_FLARE_SEC {flare_sec}, LAND_FLARE_ALT {flare_alt}, TECS_LAND_SINK {land_sink})",
        airspeed * (height_m / length_m),
    );
    if !defaulted.is_empty() {
        reason.push_str(&format!(
            "; ArduPlane defaults for {} (not read)",
            defaulted.join(", ")
        ));
    }
    Ok(Approach {
        length_m,
        height_m,
        slope_deg,
        airspeed_m_s: airspeed,
        flare_distance_m,
        sink_max_m_s: sink_max,
        reason,
    })
}

impl Approach {
    /// Whether the plane can fly this landing down a leg of `length_m`
    /// (the approach waypoint sits closer than [`Approach::length_m`] where
    /// the route's last leg is short): `Err` when the glide slope asks for
    /// more sink than TECS_SINK_MAX, so the plane would arrive high and
    /// float past the landing point; otherwise what changes, if anything.
    /// A leg shorter than twice the flare is flown too: ArduPlane starts
    /// the flare at half-way.
    pub fn check_leg(&self, length_m: f64) -> Result<Option<String>, String> {
        let length_m = length_m.max(1.0);
        if (length_m - self.length_m).abs() <= 1.0 {
            return Ok(None);
        }
        let slope_deg = (self.height_m / length_m).atan().to_degrees();
        let sink = self.airspeed_m_s * self.height_m / length_m;
        let said = format!(
            "the last leg leaves {length_m:.0} m of the {:.0} m approach: {slope_deg:.1}° and \
             {sink:.1} m/s of sink at {:.1} m/s (TECS_SINK_MAX {})",
            self.length_m, self.airspeed_m_s, self.sink_max_m_s
        );
        if sink > self.sink_max_m_s {
            return Err(said);
        }
        let flare = if length_m < 2.0 * self.flare_distance_m {
            format!(
                ", the flare ({:.0} m) starting at half-way",
                self.flare_distance_m
            )
        } else {
            String::new()
        };
        Ok(Some(format!("{said}{flare}")))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn read(pairs: &[(&str, f32)]) -> AutopilotParams {
        pairs
            .iter()
            .map(|(n, v)| (n.to_string(), Some(*v)))
            .collect()
    }

    #[test]
    fn the_default_plane_gets_a_slope_it_can_sink_down() {
        let a = approach(&AutopilotParams::new(), 30.0).unwrap();
        // 15.5 m/s, 2.5 m/s of sink: atan(2.5 / 15.5) = 9.2°.
        assert!((a.airspeed_m_s - 15.5).abs() < 1e-9, "{a:?}");
        assert!((a.slope_deg - 9.16).abs() < 0.05, "{a:?}");
        assert!((a.length_m - 186.0).abs() < 1.0, "{a:?}");
        assert!(a.length_m >= 2.0 * a.flare_distance_m);
        assert!(a.reason.contains("ArduPlane defaults"), "{}", a.reason);
    }

    #[test]
    fn a_plane_that_sinks_slowly_gets_a_longer_shallower_approach() {
        let slow = approach(&read(&[(TECS_SINK_MAX, 2.0)]), 30.0).unwrap();
        let fast = approach(&read(&[(TECS_SINK_MAX, 8.0)]), 30.0).unwrap();
        assert!(slow.length_m > fast.length_m, "{slow:?} {fast:?}");
        assert!(slow.slope_deg < fast.slope_deg);
        // Steep sinkers are held at 10°.
        assert!(fast.slope_deg <= MAX_SLOPE_DEG + 1e-9, "{fast:?}");
    }

    #[test]
    fn the_landing_airspeed_sets_the_approach_and_a_long_flare_lengthens_it() {
        let a = approach(
            &read(&[(TECS_LAND_ARSPD, 12.0), (TECS_SINK_MAX, 5.0)]),
            30.0,
        )
        .unwrap();
        assert!((a.airspeed_m_s - 12.0).abs() < 1e-9);
        assert!(a.reason.contains("TECS_LAND_ARSPD"), "{}", a.reason);
        let long = approach(
            &read(&[
                (LAND_FLARE_SEC, 6.0),
                (LAND_FLARE_ALT, 8.0),
                (TECS_LAND_SINK, 0.1),
            ]),
            30.0,
        )
        .unwrap();
        assert!(
            (long.length_m - 2.0 * long.flare_distance_m).abs() < 1e-6,
            "{long:?}"
        );
        assert!(long.reason.contains("lengthened"), "{}", long.reason);
    }

    #[test]
    fn parameters_that_cannot_make_a_landing_are_named() {
        let e = approach(&read(&[(TECS_SINK_MAX, 0.0)]), 30.0).unwrap_err();
        assert!(e.to_string().starts_with("TECS_SINK_MAX is 0"), "{e}");
        let e = approach(&read(&[(AIRSPEED_CRUISE, -3.0)]), 30.0).unwrap_err();
        assert!(e.to_string().starts_with("AIRSPEED_CRUISE is -3"), "{e}");
    }

    #[test]
    fn a_short_last_leg_is_flown_unless_it_needs_more_sink_than_the_plane_has() {
        // ArduPlane SITL's parameters.
        let a = approach(&read(&[(AIRSPEED_MIN, 10.0), (LAND_FLARE_SEC, 3.0)]), 30.0).unwrap();
        assert_eq!(a.check_leg(a.length_m), Ok(None));
        // 120 m at 16 m/s from 30 m: 4 m/s of sink, within 5.
        let note = a.check_leg(120.0).unwrap().expect("a note");
        assert!(note.contains("leaves 120 m"), "{note}");
        assert!(note.contains("half-way"), "{note}");
        // 80 m: 6 m/s, more than TECS_SINK_MAX.
        let e = a.check_leg(80.0).unwrap_err();
        assert!(e.contains("6.0 m/s of sink"), "{e}");
        assert!(e.contains("TECS_SINK_MAX 5"), "{e}");
    }
}
