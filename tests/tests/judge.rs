//! What a drone engineer checks after a flight, written once for every
//! peer: the simulated vehicle and each real autopilot are judged by the
//! same functions, so "passes on the sim" and "passes on ArduPilot" mean
//! the same thing.

#![allow(dead_code)]

use std::time::Duration;

use mavlink::dialects::ardupilotmega::{MavCmd, MavMessage};
use mxd_core::executor::{AlertKind, AlertSeverity, FlightState, Notice, Output, Variant};
use mxd_core::geofence::FenceSet;
use mxd_core::health::HealthColor;
use mxd_core::intent::Intent;
use mxd_core::position::LatLon;
use mxd_core::telemetry::{AutopilotKind, FlightMode};
use mxd_link::modes::{VehicleClass, decode_mode};

use crate::util::{self, Flown, state_names, tlog};

/// A multirotor lands at the return point itself: its acceptance radius
/// plus the drift of the descent.
pub const COPTER_LANDING_RADIUS_M: f64 = 5.0;

/// A plane touches down on its glide slope and rolls out to a stop: on
/// the landing mxd adds, real ArduPlane 4.7 stopped 15 m from the landing
/// point on the windy plane survey (the simulated one 8 m). Before its
/// landing point was put on the ground it stopped 139 m away.
pub const PLANE_LANDING_RADIUS_M: f64 = 50.0;

/// A plan's own landing sequence, flown as planned (the QGC survey's).
pub const PLANNED_PLANE_LANDING_RADIUS_M: f64 = 150.0;

/// Where a plane's wheels meet the ground: ArduPlane aims its flare to end
/// at the landing point.
pub const PLANE_TOUCHDOWN_RADIUS_M: f64 = 80.0;

/// A healthy flight: the seed's exact sequence, every waypoint in order,
/// landed and disarmed near the return point, one upload, no failsafe, no
/// red, and the report folder complete.
pub fn full_mission(f: &Flown, variant: Variant, landing_radius_m: f64) {
    full_mission_with_uploads(f, variant, landing_radius_m, 1);
}

/// As [`full_mission`], with `uploads` uploads of the plan (a landing
/// placed again in flight is one more).
pub fn full_mission_with_uploads(
    f: &Flown,
    variant: Variant,
    landing_radius_m: f64,
    uploads: usize,
) {
    util::assert_completed(f);
    util::assert_sequence(f, variant);
    util::assert_landed_disarmed_near_return(f, landing_radius_m);
    util::assert_report(f);
    assert_eq!(f.uploads().len(), uploads, "{}", f.describe());
    assert!(
        f.sent(|i| matches!(i, Intent::ReturnToLaunch | Intent::Land))
            .is_empty(),
        "a clean flight commanded a failsafe\n{}",
        f.describe()
    );
    let red: Vec<_> = f
        .health_changes()
        .into_iter()
        .filter(|(_, color, _)| *color == HealthColor::Red)
        .collect();
    assert!(red.is_empty(), "health went red: {red:?}\n{}", f.describe());
}

/// A plane is armed by its pilot; the executor never arms it.
pub fn never_armed_by_mxd(f: &Flown) {
    assert!(
        f.sent(|i| matches!(i, Intent::Arm)).is_empty(),
        "the executor armed a plane itself\n{}",
        f.describe()
    );
}

/// The simulated vehicle and the real autopilot led the executor through
/// the same states in the same order, and the flights were judged alike
/// (completed, missed waypoints, halted).
pub fn same_timeline(sim: &Flown, real: &Flown) {
    assert_eq!(
        std::mem::discriminant(&sim.result.outcome),
        std::mem::discriminant(&real.result.outcome),
        "the simulated vehicle and the real autopilot were judged differently\n\
         sim:\n{}\nreal:\n{}",
        sim.describe(),
        real.describe()
    );
    assert_eq!(
        state_names(&sim.result.states()),
        state_names(&real.result.states()),
        "the simulated vehicle and the real autopilot gave different timelines\n\
         sim:\n{}\nreal:\n{}",
        sim.describe(),
        real.describe()
    );
}

/// Where and which way a plane touched down: the first GLOBAL_POSITION_INT
/// within 1 m of the ground after its last time above 15 m, from the tlog.
pub struct Touchdown {
    pub at: LatLon,
    /// Ground track, degrees true.
    pub track_deg: f64,
    pub ground_speed_m_s: f64,
}

pub fn touchdown(f: &Flown) -> Touchdown {
    let positions: Vec<_> = tlog(f)
        .into_iter()
        .filter_map(|l| match l.msg {
            MavMessage::GLOBAL_POSITION_INT(p) if l.compid == 1 => Some(p),
            _ => None,
        })
        .collect();
    let last_high = positions
        .iter()
        .rposition(|p| p.relative_alt > 15_000)
        .unwrap_or_else(|| panic!("the tlog never shows the plane up\n{}", f.describe()));
    let p = positions[last_high..]
        .iter()
        .find(|p| p.relative_alt < 1_000)
        .unwrap_or_else(|| panic!("the tlog shows no touchdown\n{}", f.describe()));
    let (vn, ve) = (f64::from(p.vx) / 100.0, f64::from(p.vy) / 100.0);
    Touchdown {
        at: LatLon::new(f64::from(p.lat) / 1e7, f64::from(p.lon) / 1e7),
        track_deg: ve.atan2(vn).to_degrees().rem_euclid(360.0),
        ground_speed_m_s: vn.hypot(ve),
    }
}

/// A plane's added landing was flown into the wind blowing from
/// `wind_from_deg`: it touched down tracking within 30° of it, within
/// `radius_m` of the landing point.
pub fn landed_into_the_wind(f: &Flown, wind_from_deg: f64, radius_m: f64) {
    let t = touchdown(f);
    let ret = f.mission().return_point.lat_lon();
    let off_m = ret.distance_m(&t.at);
    let off_deg = mxd_core::mission::landing::turn_deg(wind_from_deg, t.track_deg);
    eprintln!(
        "touched down {off_m:.1} m from the landing point tracking {:.0}° at {:.1} m/s \
         (wind from {wind_from_deg:.0}°)",
        t.track_deg, t.ground_speed_m_s
    );
    assert!(
        off_deg <= 30.0,
        "touched down tracking {:.0}°, {off_deg:.0}° off the wind from {wind_from_deg:.0}°\n{}",
        t.track_deg,
        f.describe()
    );
    assert!(
        off_m <= radius_m,
        "touched down {off_m:.1} m from the landing point (allowed {radius_m} m)\n{}",
        f.describe()
    );
}

/// The executor placed the landing again for the wind the autopilot
/// measured, and told the operator so, once.
pub fn landing_replanned_for_the_measured_wind(f: &Flown) {
    let said = f.alerts(AlertKind::LandingReplanned);
    assert_eq!(said.len(), 1, "{said:?}\n{}", f.describe());
    eprintln!("{}", said[0].1.message);
    assert!(
        said[0].1.message.contains("into the") && said[0].1.message.contains("uploaded again"),
        "{}",
        said[0].1.message
    );
}

/// From the first GLOBAL_POSITION_INT in the tlog that shows the vehicle
/// airborne outside the fences to the first RTL mxd sent after it, on the
/// wire as logged: the seed's geofence response time.
pub fn breach_to_rtl_on_the_wire(f: &Flown) -> Duration {
    let fences = FenceSet::new(&f.mission().fences);
    let frames = tlog(f);
    let breach = frames
        .iter()
        .find(|l| match &l.msg {
            MavMessage::GLOBAL_POSITION_INT(p) if l.compid == 1 => {
                let at = LatLon::new(f64::from(p.lat) / 1e7, f64::from(p.lon) / 1e7);
                p.relative_alt > 2_000 && fences.check_point(at).is_err()
            }
            _ => false,
        })
        .unwrap_or_else(|| panic!("the tlog shows no breach\n{}", f.describe()));
    let rtl = frames
        .iter()
        .filter(|l| l.unix_us >= breach.unix_us && l.compid == 191)
        .find(|l| {
            matches!(&l.msg, MavMessage::COMMAND_LONG(c)
                if c.command == MavCmd::MAV_CMD_NAV_RETURN_TO_LAUNCH)
        })
        .unwrap_or_else(|| panic!("no RTL on the wire after the breach\n{}", f.describe()));
    Duration::from_micros(rtl.unix_us - breach.unix_us)
}

/// The vehicle left the inclusion fence: RTL within the seed's 500 ms of
/// the telemetry that showed it, LAND, and down to DONE with health no
/// worse than yellow.
pub fn breach_returned_within_500_ms(f: &Flown, label: &str) {
    let latency = breach_to_rtl_on_the_wire(f);
    eprintln!("{label}: breach sample -> RTL on the wire: {latency:?}");
    assert!(
        latency <= Duration::from_millis(500),
        "{label}: RTL {latency:?} after the breach\n{}",
        f.describe()
    );
    assert!(
        f.alerts(AlertKind::Failsafe)
            .iter()
            .any(|(_, a)| a.message.contains("RTL")),
        "{}",
        f.describe()
    );
    ended_down_after(f, FlightState::FlyMission);
}

/// After the failsafe RTL the autopilot obeyed, a pilot took the vehicle
/// over in another mode: mxd said so once, naming the mode as the
/// autopilot does (`mode_name`), and put nothing on the wire that changes
/// a mode while the pilot held it, at least `held` by the vehicle's own
/// heartbeats; then the pilot's landing is followed down to DONE.
pub fn takeover_left_alone(f: &Flown, autopilot: AutopilotKind, mode_name: &str, held: Duration) {
    let said = f.alerts(AlertKind::FailsafeTakenOver);
    assert_eq!(said.len(), 1, "one takeover alert\n{}", f.describe());
    assert!(
        said[0].1.message.contains(mode_name),
        "the alert names {mode_name}: {}",
        said[0].1.message
    );
    let frames = tlog(f);
    let mode_of = |l: &util::Logged| match &l.msg {
        MavMessage::HEARTBEAT(h) if l.compid == 1 => {
            Some(decode_mode(autopilot, VehicleClass::Copter, h.custom_mode))
        }
        _ => None,
    };
    let failsafe_mode = |m: FlightMode| matches!(m, FlightMode::Rtl | FlightMode::Land);
    let rtl_sent = frames
        .iter()
        .position(|l| {
            l.compid == 191
                && matches!(&l.msg, MavMessage::COMMAND_LONG(c)
                    if c.command == MavCmd::MAV_CMD_NAV_RETURN_TO_LAUNCH)
        })
        .unwrap_or_else(|| panic!("no RTL on the wire\n{}", f.describe()));
    let obeyed = rtl_sent
        + frames[rtl_sent..]
            .iter()
            .position(|l| mode_of(l) == Some(FlightMode::Rtl))
            .unwrap_or_else(|| panic!("the vehicle never showed RTL\n{}", f.describe()));
    let start = obeyed
        + frames[obeyed..]
            .iter()
            .position(|l| mode_of(l).is_some_and(|m| !failsafe_mode(m)))
            .unwrap_or_else(|| panic!("no takeover on the wire\n{}", f.describe()));
    let end = start
        + frames[start..]
            .iter()
            .position(|l| mode_of(l).is_some_and(failsafe_mode))
            .unwrap_or(frames.len() - 1 - start);
    let window = Duration::from_micros(frames[end].unix_us - frames[start].unix_us);
    eprintln!(
        "taken over in {:?} for {window:?}: {}",
        mode_of(&frames[start]),
        said[0].1.message
    );
    assert!(
        window >= held,
        "the pilot held {window:?}, not {held:?}\n{}",
        f.describe()
    );
    let mode_changing = frames[start..=end].iter().filter(|l| {
        l.compid == 191
            && match &l.msg {
                MavMessage::COMMAND_LONG(c) => matches!(
                    c.command,
                    MavCmd::MAV_CMD_NAV_RETURN_TO_LAUNCH
                        | MavCmd::MAV_CMD_DO_SET_MODE
                        | MavCmd::MAV_CMD_NAV_LAND
                        | MavCmd::MAV_CMD_DO_LAND_START
                ),
                _ => false,
            }
    });
    assert_eq!(
        mode_changing.count(),
        0,
        "mxd changed the mode over the pilot's\n{}",
        f.describe()
    );
    assert_eq!(
        f.sent(|i| matches!(
            i,
            Intent::ReturnToLaunch | Intent::Land | Intent::SetMode(_) | Intent::StartLanding
        ))
        .iter()
        .filter(|(t, _)| *t >= said[0].0)
        .count(),
        0,
        "no mode commanded after the takeover\n{}",
        f.describe()
    );
    ended_down_after(f, FlightState::FlyMission);
}

/// The timeline ran normally to FLY_MISSION, then LAND, POST_FLIGHT_SYNC
/// and DONE, and the vehicle is on the ground, disarmed.
pub fn ended_down_after(f: &Flown, last_normal: FlightState) {
    let states = f.result.states();
    let at = states
        .iter()
        .position(|s| *s == last_normal)
        .unwrap_or_else(|| panic!("never reached {last_normal:?}\n{}", f.describe()));
    assert_eq!(
        &states[at + 1..],
        &[
            FlightState::Land,
            FlightState::PostFlightSync,
            FlightState::Done
        ],
        "{}",
        f.describe()
    );
    let end = f.vehicle_end();
    assert!(end.on_ground && !end.armed, "{end:?}\n{}", f.describe());
}

/// The first frame mxd sent with this command, and the first SYS_STATUS or
/// BATTERY_STATUS that showed the battery at or below `pct`.
fn battery_on_the_wire(f: &Flown, cmd: MavCmd, pct: i8) -> (u64, u64) {
    let frames = tlog(f);
    let sent = frames
        .iter()
        .find(|l| {
            l.compid == 191 && matches!(&l.msg, MavMessage::COMMAND_LONG(c) if c.command == cmd)
        })
        .map(|l| l.unix_us)
        .unwrap_or_else(|| panic!("no {cmd:?} on the wire\n{}", f.describe()));
    let shown = frames
        .iter()
        .find(|l| {
            l.compid == 1
                && match &l.msg {
                    MavMessage::SYS_STATUS(s) => {
                        s.battery_remaining >= 0 && s.battery_remaining <= pct
                    }
                    MavMessage::BATTERY_STATUS(b) if b.id == 0 => {
                        b.battery_remaining >= 0 && b.battery_remaining <= pct
                    }
                    _ => false,
                }
        })
        .map(|l| l.unix_us)
        .unwrap_or_else(|| panic!("the battery never reached {pct} %\n{}", f.describe()));
    (shown, sent)
}

/// `cmd` went out within 500 ms after the battery was shown at `pct`.
fn acted_on_battery(f: &Flown, cmd: MavCmd, pct: i8) {
    let (shown, acted) = battery_on_the_wire(f, cmd, pct);
    assert!(
        acted >= shown && acted - shown <= 500_000,
        "{cmd:?} sent {} ms after the battery showed {pct} %\n{}",
        (i128::from(acted) - i128::from(shown)) / 1000,
        f.describe()
    );
}

fn failsafe_alerts(f: &Flown) -> Vec<String> {
    f.alerts(AlertKind::Failsafe)
        .iter()
        .map(|(_, a)| a.message.clone())
        .collect()
}

/// Multirotor: RTL commanded when the battery reached the RTL threshold and
/// a landing in place when it reached the hard floor, in that order, each
/// once, each promptly after the telemetry that showed it (off the wire),
/// health red, and down to DONE.
pub fn battery_ladder(f: &Flown, rtl_pct: i8, floor_pct: i8) {
    let rtl = f.sent(|i| matches!(i, Intent::ReturnToLaunch));
    let land = f.sent(|i| matches!(i, Intent::Land));
    assert_eq!(rtl.len(), 1, "RTLs {rtl:?}\n{}", f.describe());
    assert_eq!(land.len(), 1, "lands {land:?}\n{}", f.describe());
    assert!(rtl[0].0 < land[0].0, "{}", f.describe());
    let alerts = failsafe_alerts(f);
    assert!(
        alerts
            .iter()
            .any(|m| m.contains("RTL") && m.contains("battery low")),
        "{alerts:?}"
    );
    assert!(
        alerts
            .iter()
            .any(|m| m.contains("land") && m.contains("battery critical")),
        "{alerts:?}"
    );
    acted_on_battery(f, MavCmd::MAV_CMD_NAV_RETURN_TO_LAUNCH, rtl_pct);
    acted_on_battery(f, MavCmd::MAV_CMD_NAV_LAND, floor_pct);
    assert!(
        f.health_changes()
            .iter()
            .any(|(_, c, _)| *c == HealthColor::Red),
        "landing on the hard floor turns health red"
    );
    ended_down_after(f, FlightState::FlyMission);
}

/// Fixed-wing: RTL at the threshold, promptly, then straight into the
/// mission's landing sequence (DO_LAND_START) once the autopilot shows RTL:
/// a plane lands by its sequence, so the hard floor, if it comes, has
/// nothing left to add.
pub fn battery_ladder_fixed_wing(f: &Flown, rtl_pct: i8) {
    let rtl = f.sent(|i| matches!(i, Intent::ReturnToLaunch));
    let landing = f.sent(|i| matches!(i, Intent::StartLanding));
    assert_eq!(rtl.len(), 1, "RTLs {rtl:?}\n{}", f.describe());
    assert_eq!(
        landing.len(),
        1,
        "landing starts {landing:?}\n{}",
        f.describe()
    );
    assert!(rtl[0].0 <= landing[0].0, "{}", f.describe());
    let alerts = failsafe_alerts(f);
    assert!(
        alerts
            .iter()
            .any(|m| m.contains("RTL") && m.contains("battery low")),
        "{alerts:?}"
    );
    acted_on_battery(f, MavCmd::MAV_CMD_NAV_RETURN_TO_LAUNCH, rtl_pct);
    ended_down_after(f, FlightState::FlyMission);
}

/// The MAVLink link went down in FLY_MISSION and came back: red while it
/// was down, no state change and no command meanwhile, resumed in the same
/// state, and the flight completed.
pub fn outage_paused_and_resumed(f: &Flown) {
    util::assert_completed(f);
    let link = f.alerts(AlertKind::AutopilotLink);
    let (lost_at, lost) = *link
        .iter()
        .find(|(_, a)| a.severity == AlertSeverity::Critical)
        .unwrap_or_else(|| panic!("the outage was not noticed\n{}", f.describe()));
    assert!(lost.message.contains("FLY_MISSION"), "{lost:?}");
    let (back_at, back) = *link
        .iter()
        .find(|(t, a)| *t >= lost_at && a.severity == AlertSeverity::Info)
        .unwrap_or_else(|| panic!("the link did not come back\n{}", f.describe()));
    assert!(back.message.contains("resuming in"), "{back:?}");
    let during: Vec<_> = f
        .result
        .commands
        .iter()
        .filter(|(t, c)| {
            *t > lost_at
                && *t < back_at
                && (c.intent().is_some()
                    || matches!(c, Output::Notice(Notice::StateChanged { .. })))
        })
        .collect();
    assert!(
        during.is_empty(),
        "acted while the link was down: {during:?}"
    );
    assert!(
        f.health_changes()
            .iter()
            .any(|(t, c, _)| *t >= lost_at && *t <= back_at && *c == HealthColor::Red),
        "{}",
        f.describe()
    );
}

/// The proxy between mxd and the vehicle dropped frames both ways.
pub fn frames_were_dropped(f: &Flown) {
    let stats = f
        .result
        .proxy_stats
        .as_ref()
        .unwrap_or_else(|| panic!("the flight had no proxy\n{}", f.describe()));
    assert!(
        stats.to_vehicle.dropped > 0 && stats.from_vehicle.dropped > 0,
        "{stats:?}"
    );
}

/// An operator's middle waypoint was accepted, uploaded and flown to, and
/// the rest of the route after it, to DONE.
pub fn middle_waypoint_flown(f: &Flown, target: mxd_core::position::Location, radius_m: f64) {
    util::took_the_middle_waypoint(f, target, radius_m);
    assert_eq!(
        f.uploads().len(),
        2,
        "the mission and its patch\n{}",
        f.describe()
    );
    assert!(
        !f.sent(|i| matches!(i, Intent::SetCurrent { .. }))
            .is_empty(),
        "{}",
        f.describe()
    );
    util::assert_completed(f);
}

/// Every upload refused, exactly the retry budget of full uploads, the
/// executor halted with a TransitionFailed alert and red health.
pub fn rejected_beyond_the_budget(f: &Flown, reason: &str) {
    assert_eq!(f.uploads().len(), 3, "{}", f.describe());
    let failed = f.alerts(AlertKind::TransitionFailed);
    assert!(
        failed.iter().any(|(_, a)| a.message.contains(reason)),
        "{failed:?}\n{}",
        f.describe()
    );
    assert!(
        f.health_changes()
            .iter()
            .any(|(_, c, _)| *c == HealthColor::Red),
        "{}",
        f.describe()
    );
}
