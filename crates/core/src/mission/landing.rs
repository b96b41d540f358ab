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
//!
//! Which way the leg points is the other half. On the route's last leg the
//! approach stays inside every fence the route was checked against, but it
//! may land downwind, and a tailwind adds its speed to the touchdown and the
//! roll-out. When the wind at the landing site is known (the operator's
//! forecast), [`place`] turns the approach into it, on an extended final
//! long enough for the plane to line up, if that leg and its turn stay
//! inside the fences; otherwise it keeps the last leg and says why.
//!
//! Turning into the wind often means turning back: the last leg had the
//! wind behind it, so the final points back the way the plane came.
//! ArduPlane takes a waypoint early (up to WP_RADIUS before it) and turns
//! through whatever angle the next leg asks; through 180° it swung wide of
//! the final and was still turning at the approach waypoint, 19° off the
//! final, with the glide slope already started. So a turn onto final of
//! more than 90° is flown as a pattern instead, as pilots fly one:
//! downwind beside the final, a base leg square to it, and a 90° turn onto
//! a final that leaves room after the early turn for the plane to settle
//! on the line.

use serde::{Deserialize, Serialize};

use crate::geofence::FenceSet;
use crate::position::LatLon;
use crate::vocab::AutopilotParams;
pub use crate::vocab::Wind;

/// The parameters read for the approach, ArduPlane's names.
pub const TECS_LAND_ARSPD: &str = "TECS_LAND_ARSPD";
pub const AIRSPEED_CRUISE: &str = "AIRSPEED_CRUISE";
pub const AIRSPEED_MIN: &str = "AIRSPEED_MIN";
pub const TECS_SINK_MAX: &str = "TECS_SINK_MAX";
pub const TECS_LAND_SINK: &str = "TECS_LAND_SINK";
pub const LAND_FLARE_ALT: &str = "LAND_FLARE_ALT";
pub const LAND_FLARE_SEC: &str = "LAND_FLARE_SEC";
pub const WP_LOITER_RAD: &str = "WP_LOITER_RAD";
pub const WP_RADIUS: &str = "WP_RADIUS";

/// Every parameter [`approach`] reads.
pub const PARAMS: [&str; 9] = [
    TECS_LAND_ARSPD,
    AIRSPEED_CRUISE,
    AIRSPEED_MIN,
    TECS_SINK_MAX,
    TECS_LAND_SINK,
    LAND_FLARE_ALT,
    LAND_FLARE_SEC,
    WP_LOITER_RAD,
    WP_RADIUS,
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
    /// The radius the plane turns at (WP_LOITER_RAD): an approach turned
    /// into the wind starts with twice this in line before the approach
    /// waypoint, a base leg is twice this long, and every turn keeps this
    /// far from every fence.
    pub turn_radius_m: f64,
    /// How early ArduPlane takes a waypoint it turns 90° or more at
    /// (WP_RADIUS): the final an approach turned into the wind starts
    /// with is this much longer, for the turn onto it starts this early.
    pub acceptance_m: f64,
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
    let loiter_rad = get(WP_LOITER_RAD, 60.0);
    let wp_radius = get(WP_RADIUS, 90.0);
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
    // ArduPlane takes a negative radius as the same circle flown the other way.
    let turn_radius_m = positive(WP_LOITER_RAD, loiter_rad.abs(), "no turn radius")?;
    let acceptance_m = positive(WP_RADIUS, wp_radius, "no waypoint is ever reached")?;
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
        turn_radius_m,
        acceptance_m,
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

/// How a landing mxd adds for a plane takes the wind into account.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct LandingConfig {
    /// The forecast wind at the landing site; without it the approach is
    /// on the route's last leg.
    pub wind: Option<Wind>,
    /// A landing with more tailwind than this needs the operator's
    /// acknowledgement at the BIT.
    pub max_tailwind_m_s: f64,
    /// How long a plane flies its mission before the autopilot's wind
    /// estimate is trusted to re-place the landing in flight.
    #[serde(with = "humantime_serde")]
    pub measured_wind_after: std::time::Duration,
}

impl Default for LandingConfig {
    fn default() -> Self {
        LandingConfig {
            wind: None,
            max_tailwind_m_s: 3.0,
            measured_wind_after: std::time::Duration::from_secs(60),
        }
    }
}

/// What is wrong with a [`LandingConfig`].
#[derive(Clone, Debug, PartialEq, thiserror::Error)]
pub enum LandingConfigError {
    #[error(
        "landing.wind (from {from_deg}°, {speed_m_s} m/s): from_deg must be within 0..360 and \
         speed_m_s a finite speed, zero or more"
    )]
    Wind { from_deg: f64, speed_m_s: f64 },
    #[error("landing.max_tailwind_m_s ({0}) must be a finite speed, zero or more")]
    MaxTailwind(f64),
    #[error("landing.measured_wind_after must be greater than zero")]
    ZeroSettle,
}

impl LandingConfig {
    pub fn validate(&self) -> Result<(), LandingConfigError> {
        if let Some(w) = self.wind
            && !((0.0..360.0).contains(&w.from_deg)
                && w.speed_m_s.is_finite()
                && w.speed_m_s >= 0.0)
        {
            return Err(LandingConfigError::Wind {
                from_deg: w.from_deg,
                speed_m_s: w.speed_m_s,
            });
        }
        if !(self.max_tailwind_m_s.is_finite() && self.max_tailwind_m_s >= 0.0) {
            return Err(LandingConfigError::MaxTailwind(self.max_tailwind_m_s));
        }
        if self.measured_wind_after.is_zero() {
            return Err(LandingConfigError::ZeroSettle);
        }
        Ok(())
    }
}

/// Below this the wind does not choose the landing direction.
const CALM_M_S: f64 = 2.0;
/// A last leg this close to the wind is landed on as it is: the turn onto
/// an into-wind final would buy little headwind.
const ALIGNED_DEG: f64 = 45.0;
/// The most the plane is asked to turn at one waypoint of the pattern.
/// Turning further, ArduPlane swings wide of the next leg.
const MAX_TURN_DEG: f64 = 90.0;
/// The base goes on the side the route comes from, else on the other one
/// if the turn onto it is no more than this: a route a few metres to one
/// side of the centreline turns about 98° onto a base on the other side.
const MAX_BASE_TURN_DEG: f64 = 110.0;

/// Where an added landing's approach goes.
#[derive(Clone, Debug, PartialEq)]
pub struct Placement {
    /// A waypoint abeam the entry, when the plane would otherwise turn
    /// more than 90° onto final there: it flies downwind past the landing
    /// point, turns here onto a base leg square to the final, and turns
    /// 90° onto final at the entry.
    pub base: Option<LatLon>,
    /// A waypoint in line before the approach waypoint, when the approach
    /// is turned into the wind: the plane turns here, not at the approach.
    pub entry: Option<LatLon>,
    pub approach: LatLon,
    /// The heading from the approach waypoint to the landing point.
    pub heading_deg: f64,
    /// Why it points where it does, for the BIT report.
    pub note: String,
}

/// How far a heading turns to reach another, either way round.
pub fn turn_deg(from_deg: f64, to_deg: f64) -> f64 {
    ((to_deg - from_deg + 540.0).rem_euclid(360.0) - 180.0).abs()
}

/// The approach, `length_m` long, of a landing at `touchdown` that the
/// route reaches from `from` (its last position, if any), for a plane that
/// turns at `turn_radius_m` and takes a waypoint up to `acceptance_m` before
/// it.
///
/// On the last leg, the approach waypoint is `length_m` out along it, never
/// past its midpoint. Into a known wind that is not calm and not already
/// within 45° of that leg, the approach is turned into it: approach
/// waypoint `length_m` downwind of the landing point and an entry waypoint
/// a further `2 × turn_radius_m + acceptance_m` out, so the plane has lined
/// up before the glide slope starts. Where the plane would turn more than
/// 90° at the entry, a base waypoint abeam it, `2 × turn_radius_m` to the
/// side `from` is on, makes that two turns of 90° at most. That is only
/// taken when every leg of it (from `from`, base → entry → approach →
/// landing) is inside `fences` and the base and entry keep `turn_radius_m`
/// from every fence line, for the turns.
pub fn place(
    length_m: f64,
    turn_radius_m: f64,
    acceptance_m: f64,
    from: Option<LatLon>,
    touchdown: LatLon,
    wind: Option<Wind>,
    fences: &FenceSet,
) -> Placement {
    let site = Site {
        length_m,
        turn_radius_m,
        from,
        touchdown,
        fences,
    };
    let Some(w) = wind else {
        return site.last_leg(" (no wind known)".to_string());
    };
    if w.speed_m_s < CALM_M_S {
        return site.last_leg(format!(
            " (wind {:.1} m/s from {:03.0}°: calm)",
            w.speed_m_s, w.from_deg
        ));
    }
    let on_last_leg = site.last_leg(String::new());
    let (headwind, _) = w.components(on_last_leg.heading_deg);
    let off_deg = turn_deg(on_last_leg.heading_deg, w.from_deg);
    if from.is_some() && off_deg <= ALIGNED_DEG {
        return site.last_leg(format!(
            ", {off_deg:.0}° off the {:.1} m/s wind from {:03.0}° ({headwind:.1} m/s of headwind)",
            w.speed_m_s, w.from_deg
        ));
    }
    let heading_deg = w.from_deg.rem_euclid(360.0);
    let downwind = (heading_deg + 180.0).rem_euclid(360.0);
    let approach = touchdown.destination(downwind, length_m);
    let in_line_m = 2.0 * turn_radius_m + acceptance_m;
    let entry = approach.destination(downwind, in_line_m);
    if let Err(why) = site
        .fits(&[
            ("the entry leg", entry, approach),
            ("the approach leg", approach, touchdown),
        ])
        .and_then(|()| site.turn_clear("entry waypoint", entry))
    {
        return site.refused(w, why);
    }
    let final_said = format!(
        "a final of {:.0} m ({in_line_m:.0} m in line before the approach: twice the \
         {turn_radius_m:.0} m turn radius and the {acceptance_m:.0} m the plane takes a waypoint early by)",
        length_m + in_line_m
    );
    let fin = Final {
        entry,
        approach,
        heading_deg,
        into_wind: format!(
            "landing heading {heading_deg:03.0}° into the {:.1} m/s wind",
            w.speed_m_s
        ),
        final_said,
    };
    let Some(from) = from.filter(|f| turn_deg(f.bearing_deg(&entry), heading_deg) > MAX_TURN_DEG)
    else {
        if let Some(f) = from
            && let Err(why) = site.fits(&[("the leg to the entry waypoint", f, entry)])
        {
            return site.refused(w, why);
        }
        return Placement {
            base: None,
            entry: Some(entry),
            approach,
            heading_deg,
            note: format!("{}, on {}", fin.into_wind, fin.final_said),
        };
    };
    site.pattern(w, from, &fin)
}

/// What [`place`] places a landing from, shared by its parts.
struct Site<'a> {
    length_m: f64,
    turn_radius_m: f64,
    from: Option<LatLon>,
    touchdown: LatLon,
    fences: &'a FenceSet,
}

/// An into-wind final: its entry and approach waypoints, its heading, and
/// how the note says the heading and the final.
struct Final {
    entry: LatLon,
    approach: LatLon,
    heading_deg: f64,
    into_wind: String,
    final_said: String,
}

impl Site<'_> {
    /// The approach on the route's last leg; `why` ends the note.
    fn last_leg(&self, why: String) -> Placement {
        let touchdown = self.touchdown;
        let approach = match self.from {
            Some(from) => {
                let back_m = self.length_m.min(from.distance_m(&touchdown) / 2.0);
                touchdown.destination(touchdown.bearing_deg(&from), back_m)
            }
            None => touchdown,
        };
        let heading_deg = if approach.distance_m(&touchdown) > 1.0 {
            approach.bearing_deg(&touchdown)
        } else {
            0.0
        };
        Placement {
            base: None,
            entry: None,
            approach,
            heading_deg,
            note: format!("landing heading {heading_deg:03.0}° on the route's last leg{why}"),
        }
    }

    /// The last-leg approach, saying the wind on it and why the approach
    /// into the wind was not taken.
    fn refused(&self, w: Wind, why: String) -> Placement {
        let mut p = self.last_leg(String::new());
        let (hw, _) = w.components(p.heading_deg);
        let wind_said = if hw < 0.0 {
            format!("a {:.1} m/s tailwind", -hw)
        } else {
            format!("{hw:.1} m/s of headwind")
        };
        p.note.push_str(&format!(
            " with {wind_said}: an approach into the wind from {:03.0}° does not fit, {why}",
            w.from_deg
        ));
        p
    }

    /// A turn at `at` keeps the turn radius from every fence line.
    fn turn_clear(&self, name: &str, at: LatLon) -> Result<(), String> {
        let turn_radius_m = self.turn_radius_m;
        match self.fences.distance_to_boundary_m(at) {
            Some(clear) if clear < turn_radius_m => Err(format!(
                "the turn at the {name} would come within {clear:.0} m of a fence \
                 (turn radius {turn_radius_m:.0} m)"
            )),
            _ => Ok(()),
        }
    }

    /// Every one of the named legs is inside the fences.
    fn fits(&self, legs: &[(&str, LatLon, LatLon)]) -> Result<(), String> {
        legs.iter().try_for_each(|(name, a, b)| {
            self.fences
                .check_leg(*a, *b)
                .map_err(|breach| format!("{name}: {breach}"))
        })
    }

    /// The final flown as a pattern from `from`, which would turn more
    /// than 90° onto it: a base waypoint abeam the entry, on the side
    /// `from` is on, else on the other; refused when neither fits.
    fn pattern(&self, w: Wind, from: LatLon, f: &Final) -> Placement {
        let (entry, heading_deg) = (f.entry, f.heading_deg);
        let reversal_deg = turn_deg(from.bearing_deg(&entry), heading_deg);
        // Positive: `from` is to the right of the final, looking along it.
        let cross_m = self.touchdown.distance_m(&from)
            * (self.touchdown.bearing_deg(&from) - heading_deg)
                .to_radians()
                .sin();
        let right = (heading_deg + 90.0, "right");
        let left = (heading_deg - 90.0, "left");
        let sides = if cross_m >= 0.0 {
            [right, left]
        } else {
            [left, right]
        };
        let mut refusals = Vec::new();
        for (side_deg, side) in sides {
            let base = entry.destination(side_deg.rem_euclid(360.0), 2.0 * self.turn_radius_m);
            let onto_base_deg = turn_deg(from.bearing_deg(&base), base.bearing_deg(&entry));
            let fitted = if onto_base_deg > MAX_BASE_TURN_DEG {
                Err(format!("the turn onto base would be {onto_base_deg:.0}°"))
            } else {
                self.fits(&[
                    ("the leg to the base waypoint", from, base),
                    ("the base leg", base, entry),
                ])
                .and_then(|()| self.turn_clear("base waypoint", base))
            };
            match fitted {
                Ok(()) => {
                    return Placement {
                        base: Some(base),
                        entry: Some(entry),
                        approach: f.approach,
                        heading_deg,
                        note: format!(
                            "{}, flown as a pattern (not a {reversal_deg:.0}° turn onto final): \
                             downwind, a base leg {:.0} m to the {side} of the final (twice the turn \
                             radius), turning 90° onto {}",
                            f.into_wind,
                            2.0 * self.turn_radius_m,
                            f.final_said,
                        ),
                    };
                }
                Err(why) => refusals.push(format!("on the {side} {why}")),
            }
        }
        self.refused(
            w,
            format!(
                "a {reversal_deg:.0}° turn onto final needs a base waypoint, and {}",
                refusals.join("; ")
            ),
        )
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

    mod into_the_wind {
        use super::super::*;
        use crate::mission::{Fence, FenceKind, FenceShape};

        const TOUCHDOWN: LatLon = LatLon {
            lat_deg: -35.363261,
            lon_deg: 149.16523,
        };
        const LENGTH_M: f64 = 192.0;
        const TURN_M: f64 = 80.0;
        const ACCEPT_M: f64 = 50.0;
        /// From the landing point to the entry waypoint, into the wind.
        const FINAL_M: f64 = LENGTH_M + 2.0 * TURN_M + ACCEPT_M;

        /// `north_m` and `east_m` from the landing point.
        fn at(north_m: f64, east_m: f64) -> LatLon {
            TOUCHDOWN
                .destination(0.0, north_m)
                .destination(90.0, east_m)
        }

        /// The last route position, 1 km south: the last leg lands heading north.
        fn from_south() -> Option<LatLon> {
            Some(TOUCHDOWN.destination(180.0, 1000.0))
        }

        fn circle(kind: FenceKind, center: LatLon, radius_m: f64) -> Fence {
            Fence {
                kind,
                shape: FenceShape::Circle { center, radius_m },
            }
        }

        fn inside(radius_m: f64) -> FenceSet {
            FenceSet::new(&[circle(FenceKind::Inclusion, TOUCHDOWN, radius_m)])
        }

        fn wind(from_deg: f64, speed_m_s: f64) -> Option<Wind> {
            Some(Wind {
                from_deg,
                speed_m_s,
            })
        }

        fn heading_close(p: &Placement, deg: f64) {
            let off = (p.heading_deg - deg + 540.0).rem_euclid(360.0) - 180.0;
            assert!(
                off.abs() < 0.5,
                "heading {} not {deg}: {p:?}",
                p.heading_deg
            );
        }

        #[test]
        fn without_a_wind_or_in_a_calm_the_approach_stays_on_the_last_leg() {
            for (w, said) in [(None, "no wind known"), (wind(180.0, 1.5), "calm")] {
                let p = place(
                    LENGTH_M,
                    TURN_M,
                    ACCEPT_M,
                    from_south(),
                    TOUCHDOWN,
                    w,
                    &inside(5000.0),
                );
                assert_eq!(p.entry, None, "{p:?}");
                heading_close(&p, 0.0);
                assert!((p.approach.distance_m(&TOUCHDOWN) - LENGTH_M).abs() < 0.5);
                assert!(p.note.contains(said), "{}", p.note);
            }
        }

        #[test]
        fn a_last_leg_within_45_degrees_of_the_wind_is_kept() {
            let p = place(
                LENGTH_M,
                TURN_M,
                ACCEPT_M,
                from_south(),
                TOUCHDOWN,
                wind(30.0, 6.0),
                &inside(5000.0),
            );
            assert_eq!(p.entry, None);
            heading_close(&p, 0.0);
            assert!(p.note.contains("30° off the 6.0 m/s wind"), "{}", p.note);
        }

        /// Into a wind from the south (a final heading south, the entry
        /// north of the landing point) from `from`.
        fn from_the_south_wind(from: LatLon, fences: &FenceSet) -> Placement {
            place(
                LENGTH_M,
                TURN_M,
                ACCEPT_M,
                Some(from),
                TOUCHDOWN,
                wind(180.0, 6.0),
                fences,
            )
        }

        #[test]
        fn a_turn_of_90_degrees_or_less_onto_final_needs_no_base() {
            // The route ends north-east, beyond the entry: from there to the
            // entry is 79° off the final heading south.
            let p = from_the_south_wind(at(600.0, 1000.0), &inside(5000.0));
            heading_close(&p, 180.0);
            assert_eq!(p.base, None, "{p:?}");
            let entry = p.entry.expect("an entry waypoint");
            // Approach waypoint north of the landing point, the entry a
            // further two turn radii and the waypoint radius out, all three
            // in a line.
            assert!(
                (p.approach.distance_m(&TOUCHDOWN) - LENGTH_M).abs() < 0.5,
                "{p:?}"
            );
            assert!((TOUCHDOWN.bearing_deg(&p.approach) - 0.0).abs() < 0.5);
            assert!((entry.distance_m(&TOUCHDOWN) - FINAL_M).abs() < 0.5);
            assert!((entry.bearing_deg(&p.approach) - 180.0).abs() < 0.5);
            let (headwind, crosswind) = wind(180.0, 6.0).unwrap().components(p.heading_deg);
            assert!((headwind - 6.0).abs() < 1e-6 && crosswind < 1e-6);
            assert!(p.note.contains("into the 6.0 m/s wind"), "{}", p.note);
            assert!(p.note.contains("a final of 402 m"), "{}", p.note);
        }

        #[test]
        fn a_reversal_onto_final_gets_a_base_on_the_side_the_route_comes_from() {
            // From 1 km south and 100 m east: a tailwind on the last leg, a
            // 174° turn at the entry. Looking along the final (south), east
            // is the left.
            let p = from_the_south_wind(at(-1000.0, 100.0), &inside(5000.0));
            heading_close(&p, 180.0);
            let entry = p.entry.expect("an entry waypoint");
            let base = p.base.expect("a base waypoint");
            assert!((entry.distance_m(&TOUCHDOWN) - FINAL_M).abs() < 0.5);
            assert!(
                (base.distance_m(&entry) - 2.0 * TURN_M).abs() < 0.5,
                "{p:?}"
            );
            assert!((base.bearing_deg(&entry) - 270.0).abs() < 0.5, "{p:?}");
            assert!(
                p.note.contains("not a 176° turn onto final")
                    && p.note.contains("160 m to the left of the final"),
                "{}",
                p.note
            );
            // The same from the west: the base is on the right.
            let p = from_the_south_wind(at(-1000.0, -100.0), &inside(5000.0));
            let base = p.base.expect("a base waypoint");
            assert!((base.bearing_deg(&p.entry.unwrap()) - 90.0).abs() < 0.5);
            assert!(p.note.contains("to the right"), "{}", p.note);
        }

        #[test]
        fn from_on_the_centreline_the_base_goes_on_the_side_that_fits() {
            let p = from_the_south_wind(at(-1000.0, 0.0), &inside(5000.0));
            assert!(p.base.is_some(), "{p:?}");
            // An exclusion west of the entry: the base goes east.
            let fences = FenceSet::new(&[
                circle(FenceKind::Inclusion, TOUCHDOWN, 5000.0),
                circle(FenceKind::Exclusion, at(FINAL_M, -2.0 * TURN_M), 40.0),
            ]);
            let p = from_the_south_wind(at(-1000.0, 0.0), &fences);
            let base = p.base.expect("a base waypoint");
            assert!((base.bearing_deg(&p.entry.unwrap()) - 270.0).abs() < 0.5);
            assert!(p.note.contains("to the left"), "{}", p.note);
        }

        #[test]
        fn a_base_that_does_not_fit_on_the_routes_side_goes_on_the_other() {
            // The route comes 20 m east of the centreline (the left, looking
            // south); the fence's east side leaves no room for a base there.
            // Real ArduPlane's wind estimate put its route this way round.
            let fences = FenceSet::new(&[Fence {
                kind: FenceKind::Inclusion,
                shape: FenceShape::Polygon {
                    vertices: vec![
                        at(-1500.0, -1000.0),
                        at(-1500.0, 100.0),
                        at(1000.0, 100.0),
                        at(1000.0, -1000.0),
                    ],
                },
            }]);
            let p = from_the_south_wind(at(-1000.0, 20.0), &fences);
            let base = p.base.expect("a base on the right");
            assert!(
                (base.bearing_deg(&p.entry.unwrap()) - 90.0).abs() < 0.5,
                "{p:?}"
            );
            assert!(p.note.contains("to the right"), "{}", p.note);
            // Far off to the left, the turn onto a base on the right is too
            // sharp: the pattern is not flown.
            let p = from_the_south_wind(at(-200.0, 95.0), &fences);
            assert_eq!(p.base, None, "{p:?}");
            assert!(
                p.note.contains("on the right the turn onto base would be"),
                "{}",
                p.note
            );
        }

        #[test]
        fn a_base_that_would_leave_the_fence_falls_back_to_the_last_leg_and_says_why() {
            // The fence's east side is 100 m east of the centreline: the
            // entry turns 100 m from it, the base would be 60 m outside.
            let corridor = |half_width_m: f64| {
                FenceSet::new(&[Fence {
                    kind: FenceKind::Inclusion,
                    shape: FenceShape::Polygon {
                        vertices: vec![
                            at(-1500.0, -half_width_m),
                            at(-1500.0, half_width_m),
                            at(1000.0, half_width_m),
                            at(1000.0, -half_width_m),
                        ],
                    },
                }])
            };
            // 100 m either side of the centreline: no base fits on either.
            let p = from_the_south_wind(at(-1000.0, 50.0), &corridor(100.0));
            assert_eq!((p.base, p.entry), (None, None), "{p:?}");
            assert!(p.note.contains("on the route's last leg"), "{}", p.note);
            assert!(p.note.contains("a 6.0 m/s tailwind"), "{}", p.note);
            assert!(
                p.note.contains(
                    "a 178° turn onto final needs a base waypoint, and on the left \
                     the leg to the base waypoint: leg leaves the inclusion fence"
                ),
                "{}",
                p.note
            );
            assert!(
                p.note
                    .contains("; on the right the leg to the base waypoint"),
                "{}",
                p.note
            );
            // Inside, but too close to the fence lines to turn there.
            let p = from_the_south_wind(at(-1000.0, 50.0), &corridor(200.0));
            assert_eq!(p.base, None, "{p:?}");
            assert!(
                p.note
                    .contains("the turn at the base waypoint would come within 40 m of a fence"),
                "{}",
                p.note
            );
        }

        #[test]
        fn an_into_wind_final_that_leaves_the_fence_is_not_flown_and_says_why() {
            // 402 m of final from the landing point; the fence is 300 m round it.
            let p = from_the_south_wind(at(-250.0, 0.0), &inside(300.0));
            assert_eq!(p.entry, None, "{p:?}");
            heading_close(&p, 0.0);
            assert!(p.note.contains("a 6.0 m/s tailwind"), "{}", p.note);
            assert!(
                p.note
                    .contains("the entry leg: leg leaves the inclusion fence"),
                "{}",
                p.note
            );
            // Inside, but too close to the fence line to turn onto final.
            let p = from_the_south_wind(at(-250.0, 0.0), &inside(450.0));
            assert_eq!(p.entry, None, "{p:?}");
            assert!(
                p.note
                    .contains("the turn at the entry waypoint would come within 48 m of a fence"),
                "{}",
                p.note
            );
            // An exclusion on the final.
            let fences = FenceSet::new(&[
                circle(FenceKind::Inclusion, TOUCHDOWN, 5000.0),
                circle(FenceKind::Exclusion, at(300.0, 0.0), 40.0),
            ]);
            let p = from_the_south_wind(at(0.0, 1000.0), &fences);
            assert_eq!(p.entry, None, "{p:?}");
            assert!(
                p.note
                    .contains("the entry leg: leg crosses exclusion fence geofences[1]"),
                "{}",
                p.note
            );
        }

        #[test]
        fn a_wind_the_configuration_cannot_mean_is_refused_by_name() {
            let bad = |w: Wind| LandingConfig {
                wind: Some(w),
                ..LandingConfig::default()
            };
            for w in [
                Wind {
                    from_deg: 360.0,
                    speed_m_s: 5.0,
                },
                Wind {
                    from_deg: -10.0,
                    speed_m_s: 5.0,
                },
                Wind {
                    from_deg: 90.0,
                    speed_m_s: -1.0,
                },
                Wind {
                    from_deg: 90.0,
                    speed_m_s: f64::NAN,
                },
            ] {
                let e = bad(w).validate().unwrap_err();
                assert!(e.to_string().starts_with("landing.wind"), "{e}");
            }
            assert!(
                bad(Wind {
                    from_deg: 0.0,
                    speed_m_s: 0.0
                })
                .validate()
                .is_ok()
            );
            let e = LandingConfig {
                max_tailwind_m_s: -1.0,
                ..LandingConfig::default()
            }
            .validate()
            .unwrap_err();
            assert!(e.to_string().contains("max_tailwind_m_s"), "{e}");
        }
    }
}
