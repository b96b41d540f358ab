//! A report from tlogs alone: `mxd report FLIGHT.tlog`, and the daemon at
//! the end of each flight from its own.
//!
//! Everything comes from what crossed the link (`mxd_link::flight_log`): the
//! track (GLOBAL_POSITION_INT, never a (0, 0) sample), the autopilot's modes
//! and armed state, the items it reported reached, and the mission, fence
//! and rally lists, when they were uploaded or downloaded while the tlog
//! was recording. A tlog without them takes the mission from `--mission`.
//! A reached item is placed by the mission the vehicle held when it said so
//! (a patch renumbers the items), and a planned waypoint counts as reached
//! when a reached item stands on it. mxd's own record
//! (`flight-events.jsonl`, next to its tlogs) adds its states and says why
//! each failsafe fired; without it the timeline is the autopilot's modes.

use std::path::{Path, PathBuf};

use anyhow::{Context, Result, bail};
use mxd_core::executor::state::Variant;
use mxd_core::executor::{AlertKind, FlightState};
use mxd_core::mission::item::MissionItem;
use mxd_core::mission::waypoints_of;
use mxd_core::mission::{Fence, FenceKind, FenceShape, Mission, MissionId};
use mxd_core::position::{AltFrame, LatLon, Location};
use mxd_core::safety::{SafetyLimits, Sent, Verdict};
use mxd_core::telemetry::FlightMode;
use mxd_link::flight_log::{FlightLog, LoggedList, LoggedMode, flight_log};
use mxd_link::mission::MissionKind;
use mxd_link::tlog::read_tlog_torn_tail;
use mxd_link::wire_record::{WireRecord, wire_record};
use serde_json::{Value, json};

use super::events::{FlightEvent, What};
use super::{
    Annotations, FlightRecord, Marker, SafetyInputs, TimelineEntry, TrackPoint,
    judge_tlogs_and_states, write_annotated_report,
};

/// What a report from tlogs is made of.
#[derive(Debug, Default)]
pub struct TlogReportInput<'a> {
    /// Read as one flight, in this order.
    pub tlogs: Vec<PathBuf>,
    /// The mission as planned, when the tlog does not carry it (or to draw
    /// the plan rather than what was uploaded).
    pub mission: Option<&'a Mission>,
    /// mxd's own record of the flight.
    pub events: Option<Vec<FlightEvent>>,
    /// The safety judge's limits; by default the vehicle's variant's.
    pub limits: Option<SafetyLimits>,
}

/// What was written, and a line saying what the report holds.
#[derive(Debug)]
pub struct TlogReport {
    pub written: Vec<PathBuf>,
    pub summary: String,
    pub verdicts: Vec<Verdict>,
}

/// A sample is kept when the vehicle moved this far or this long passed.
const TRACK_STEP_M: f64 = 1.0;
const TRACK_STEP_MS: u64 = 1000;
/// A reached item stands on a planned waypoint within this.
const SAME_PLACE_M: f64 = 1.0;
/// How far apart in time a mode change and the command or alert behind it
/// may be.
const CAUSE_WINDOW_US: u64 = 3_000_000;

/// Reads the tlogs and writes the report into `out`.
pub fn write_tlog_report(out: &Path, input: &TlogReportInput<'_>) -> Result<TlogReport> {
    let mut records = Vec::new();
    for tlog in &input.tlogs {
        let (whole, _torn) =
            read_tlog_torn_tail(tlog).with_context(|| format!("reading {}", tlog.display()))?;
        records.extend(whole);
    }
    let name = input
        .tlogs
        .first()
        .and_then(|p| p.file_stem())
        .map_or("flight".to_string(), |s| s.to_string_lossy().into_owned());
    let log = flight_log(&records);
    let wire = wire_record(&records, mxd_link::identity::OUR_COMPONENT_ID);
    if log.positions.is_empty() {
        bail!(
            "{}: no position of the vehicle in {} records: nothing to map",
            name,
            records.len()
        );
    }
    let t0_us = log.span_us.map_or(0, |(a, _)| a);
    let t_ms = |t_us: u64| t_us.saturating_sub(t0_us) / 1000;

    let (track, speeds) = track_of(&log, t0_us);
    let lists = Lists::of(&log);
    let (planned, flown) = lists.missions(input.mission, &name);
    let reached_at = items_reached(&log, &lists.missions, &planned);
    let waypoints_reached = waypoints_reached(&reached_at, &planned);

    // mxd's record spans every flight from that folder: this tlog's part.
    let events: Vec<FlightEvent> = match (&input.events, log.span_us) {
        (Some(events), Some((from, to))) => events
            .iter()
            .filter(|e| e.unix_us + 5_000_000 >= from && e.unix_us <= to + 5_000_000)
            .cloned()
            .collect(),
        _ => Vec::new(),
    };
    let events = events.as_slice();
    let states: Vec<TimelineEntry> = events
        .iter()
        .filter_map(|e| match e.what {
            What::State { state } => Some(TimelineEntry {
                t_ms: t_ms(e.unix_us),
                state,
            }),
            What::Alert { .. } => None,
        })
        .collect();
    let timeline = timeline_lines(&states, &log, t0_us);
    let failsafes = failsafes(&log, &wire, events, &track, t0_us);

    let variant = if log.fixed_wing() {
        Variant::FixedWing
    } else {
        Variant::Multirotor
    };
    let limits = input
        .limits
        .clone()
        .unwrap_or_else(|| SafetyLimits::for_variant(variant, 80.0));
    let verdicts: Vec<Verdict> = judge_tlogs_and_states(
        &input.tlogs,
        &SafetyInputs {
            mission: &planned,
            limits,
            executor: &[],
        },
        &super::recorded_states(events),
    )?;

    let outcome = outcome_of(&states, &log);
    let notes = Annotations {
        failsafes,
        rally: lists.rally,
        speed_m_s: Some(speeds),
        timeline: Some(timeline),
        summary: summary_fields(input, &log, &reached_at, !lists.missions.is_empty(), t0_us),
    };
    let record = FlightRecord {
        mission: &planned,
        flown: &flown,
        home: Some(lists.home),
        timeline: &states,
        track: &track,
        waypoints_reached: &waypoints_reached,
        outcome: &outcome,
        safety: Some(&verdicts),
    };
    let written = write_annotated_report(out, &record, &notes)?;
    let broken = verdicts.iter().filter(|v| v.broken()).count();
    let summary = format!(
        "{} track samples over {:.0} s, {} of {} waypoints reached, {} failsafe(s), safety: {} broken of {} rules; {outcome}",
        track.len(),
        log.span_us.map_or(0.0, |(a, b)| (b - a) as f64 / 1e6),
        waypoints_reached.len(),
        planned.waypoints.len(),
        notes.failsafes.len(),
        broken,
        verdicts.len(),
    );
    Ok(TlogReport {
        written,
        summary,
        verdicts,
    })
}

/// The mission, fence and rally lists the tlog carries, and the home they
/// are flown from.
struct Lists<'a> {
    /// Every non-empty mission list, in the order it crossed.
    missions: Vec<&'a LoggedList>,
    home: LatLon,
    /// The last fence list's.
    fences: Vec<Fence>,
    /// The last rally list's set points.
    rally: Vec<LatLon>,
}

impl<'a> Lists<'a> {
    fn of(log: &'a FlightLog) -> Lists<'a> {
        let missions: Vec<&LoggedList> = log
            .lists
            .iter()
            .filter(|l| l.kind == MissionKind::Mission && !l.items.is_empty())
            .collect();
        let home = log
            .home
            .or_else(|| missions.iter().find_map(|l| l.home))
            .unwrap_or(log.positions[0].at);
        let fences = log
            .lists
            .iter()
            .rfind(|l| l.kind == MissionKind::Fence)
            .map(|l| fences_of(&l.items))
            .unwrap_or_default();
        let rally = log
            .lists
            .iter()
            .rfind(|l| l.kind == MissionKind::Rally)
            .map(|l| {
                l.items
                    .iter()
                    .filter(|i| !i.position_unset())
                    .map(|i| LatLon::new(i.params[4], i.params[5]))
                    .collect()
            })
            .unwrap_or_default();
        Lists {
            missions,
            home,
            fences,
            rally,
        }
    }

    /// The mission as planned (`--mission`, else the first list uploaded)
    /// and as flown (the last list, when it differs from the plan).
    fn missions(&self, given: Option<&Mission>, name: &str) -> (Mission, Mission) {
        let mut planned = match (given, self.missions.first()) {
            (Some(m), _) => m.clone(),
            (None, Some(list)) => mission_of(name, &list.items, self.home, self.fences.clone()),
            (None, None) => mission_of(name, &[], self.home, self.fences.clone()),
        };
        if planned.fences.is_empty() {
            planned.fences = self.fences.clone();
        }
        let flown = match self.missions.last() {
            Some(list) if given.is_none() || self.missions.len() > 1 => mission_of(
                &planned.id.0,
                &list.items,
                self.home,
                planned.fences.clone(),
            ),
            _ => planned.clone(),
        };
        (planned, flown)
    }
}

/// Each reached item where it stands, by the list the vehicle then held:
/// (time, plan index, position).
fn items_reached(
    log: &FlightLog,
    missions: &[&LoggedList],
    planned: &Mission,
) -> Vec<(u64, u16, LatLon)> {
    let mut reached_at = Vec::new();
    for r in &log.reached {
        let items = match missions.iter().rfind(|l| l.t_us <= r.t_us) {
            Some(list) => &list.items,
            None => &planned.items,
        };
        if let Some(at) = items
            .get(usize::from(r.plan_index))
            .and_then(MissionItem::location)
            .map(|l| l.lat_lon())
            .filter(|p| p.lat_deg != 0.0 || p.lon_deg != 0.0)
        {
            reached_at.push((r.t_us, r.plan_index, at));
        }
    }
    reached_at
}

/// The planned waypoints a reached item stood on, in the order reached.
fn waypoints_reached(reached_at: &[(u64, u16, LatLon)], planned: &Mission) -> Vec<u32> {
    let mut waypoints_reached = Vec::new();
    for (_, _, at) in reached_at {
        for w in &planned.waypoints {
            if w.location.lat_lon().distance_m(at) <= SAME_PLACE_M
                && !waypoints_reached.contains(&w.id)
            {
                waypoints_reached.push(w.id);
            }
        }
    }
    waypoints_reached
}

/// `timeline.jsonl`: mxd's states and the autopilot's modes, by time.
fn timeline_lines(states: &[TimelineEntry], log: &FlightLog, t0_us: u64) -> Vec<Value> {
    let mut timeline: Vec<(u64, Value)> = states
        .iter()
        .map(|e| (e.t_ms, json!({ "t_ms": e.t_ms, "state": e.state.as_str() })))
        .collect();
    for m in &log.modes {
        let at = m.t_us.saturating_sub(t0_us) / 1000;
        timeline.push((at, json!({ "t_ms": at, "mode": m.name, "armed": m.armed })));
    }
    timeline.sort_by_key(|(t, _)| *t);
    timeline.into_iter().map(|(_, v)| v).collect()
}

/// How the flight ended: mxd's last state, else the autopilot's last mode.
fn outcome_of(states: &[TimelineEntry], log: &FlightLog) -> String {
    match states.last() {
        Some(e) => format!("mxd {}", e.state.as_str()),
        None => match log.modes.last() {
            Some(m) => format!(
                "autopilot {} {}",
                m.name,
                if m.armed { "armed" } else { "disarmed" }
            ),
            None => "no heartbeat".to_string(),
        },
    }
}

/// `summary.json`'s fields a tlog adds: where it came from, the vehicle,
/// the modes, the items reached, where the mission came from.
fn summary_fields(
    input: &TlogReportInput<'_>,
    log: &FlightLog,
    reached_at: &[(u64, u16, LatLon)],
    mission_in_tlog: bool,
    t0_us: u64,
) -> serde_json::Map<String, Value> {
    let vehicle = log.vehicle.map(|v| {
        json!({
            "system_id": v.system_id,
            "autopilot": format!("{:?}", v.autopilot),
            "class": format!("{:?}", v.vehicle),
        })
    });
    let fields = [
        (
            "tlogs",
            json!(
                input
                    .tlogs
                    .iter()
                    .map(|p| p.display().to_string())
                    .collect::<Vec<_>>()
            ),
        ),
        ("vehicle", json!(vehicle)),
        (
            "duration_s",
            json!(log.span_us.map_or(0.0, |(a, b)| (b - a) as f64 / 1e6)),
        ),
        (
            "modes",
            json!(log.modes.iter().map(|m| m.name.clone()).collect::<Vec<_>>()),
        ),
        (
            "items_reached",
            json!(
                reached_at
                    .iter()
                    .map(|(t, i, at)| json!({
                        "t_ms": t.saturating_sub(t0_us) / 1000,
                        "plan_index": i,
                        "lat": at.lat_deg,
                        "lon": at.lon_deg,
                    }))
                    .collect::<Vec<_>>()
            ),
        ),
        (
            "mission_from",
            json!(match (input.mission, mission_in_tlog) {
                (Some(_), _) => "--mission",
                (None, true) => "tlog",
                (None, false) => "none",
            }),
        ),
        ("skipped_frames", json!(log.skipped_frames)),
    ];
    fields
        .into_iter()
        .map(|(k, v)| (k.to_string(), v))
        .collect()
}

/// `mxd report TLOG [--mission PLAN] [--out DIR]`: the report of the
/// flight `tlog` recorded (with mxd's record of it when one lies next to
/// it), into `out` (default `NAME.report/` beside the tlog); returns the
/// folder and a line saying what it holds.
pub fn report_command(
    tlog: &Path,
    mission: Option<&Path>,
    config: Option<&Path>,
    out: Option<PathBuf>,
) -> Result<(PathBuf, TlogReport)> {
    let config = match config {
        Some(path) => crate::load::load_config(path)?,
        None => crate::load::default_daemon_config()
            .and_then(|p| crate::load::load_config(&p))
            .unwrap_or_default(),
    };
    let mission = match mission {
        Some(path) => Some(crate::load::load_mission(path, &config)?),
        None => None,
    };
    let out = out.unwrap_or_else(|| {
        let stem = tlog
            .file_stem()
            .map_or("flight".into(), |s| s.to_string_lossy().into_owned());
        tlog.with_file_name(format!("{stem}.report"))
    });
    let events = tlog.parent().and_then(super::events::read);
    let report = write_tlog_report(
        &out,
        &TlogReportInput {
            tlogs: vec![tlog.to_path_buf()],
            mission: mission.as_ref(),
            events,
            limits: None,
        },
    )?;
    Ok((out, report))
}

/// The daemon's report at the end of a flight: every start's tlog in the
/// flight folder, its own record of states and alerts, the mission as
/// planned; written into the flight folder.
pub fn write_daemon_report(
    flight_dir: &Path,
    mission: &Mission,
    limits: SafetyLimits,
) -> Result<TlogReport> {
    let tlogs = super::daemon_tlogs(flight_dir)?;
    if tlogs.is_empty() {
        bail!("no tlog in {}", flight_dir.display());
    }
    write_tlog_report(
        flight_dir,
        &TlogReportInput {
            tlogs,
            mission: Some(mission),
            events: super::events::read(flight_dir),
            limits: Some(limits),
        },
    )
}

/// The track, thinned to a sample per metre moved or second passed, and
/// the ground speed at each.
fn track_of(log: &FlightLog, t0_us: u64) -> (Vec<TrackPoint>, Vec<f64>) {
    let mut track: Vec<TrackPoint> = Vec::new();
    let mut speeds = Vec::new();
    for (i, p) in log.positions.iter().enumerate() {
        let t_ms = p.t_us.saturating_sub(t0_us) / 1000;
        let last = i + 1 == log.positions.len();
        let keep = last
            || track.last().is_none_or(|l| {
                LatLon::new(l.lat_deg, l.lon_deg).distance_m(&p.at) >= TRACK_STEP_M
                    || t_ms.saturating_sub(l.t_ms) >= TRACK_STEP_MS
            });
        if keep {
            track.push(TrackPoint {
                t_ms,
                lat_deg: p.at.lat_deg,
                lon_deg: p.at.lon_deg,
                alt_rel_m: p.rel_alt_m,
            });
            speeds.push(p.ground_speed_m_s);
        }
    }
    (track, speeds)
}

/// A mission drawn from items that crossed the link: not validated (the
/// report draws what flew, it does not judge the plan).
fn mission_of(name: &str, items: &[MissionItem], home: LatLon, fences: Vec<Fence>) -> Mission {
    Mission {
        id: MissionId(name.to_string()),
        takeoff_alt_m: items
            .iter()
            .find(|i| i.command == mxd_core::mission::item::cmd::NAV_TAKEOFF)
            .map_or(0.0, |i| i.params[6]),
        waypoints: waypoints_of(items),
        fences,
        return_point: Location::new(home.lat_deg, home.lon_deg, 0.0, AltFrame::Relative),
        items: items.to_vec(),
        areas: Vec::new(),
        planned_home: None,
        plan_meta: None,
    }
}

/// Fence items (MAV_CMD_NAV_FENCE_*) back to fences; an incomplete polygon
/// is left out.
fn fences_of(items: &[MissionItem]) -> Vec<Fence> {
    const POLYGON_INCLUSION: u16 = 5001;
    const POLYGON_EXCLUSION: u16 = 5002;
    const CIRCLE_INCLUSION: u16 = 5003;
    const CIRCLE_EXCLUSION: u16 = 5004;
    let mut out = Vec::new();
    let mut i = 0;
    while i < items.len() {
        let it = &items[i];
        let at = |it: &MissionItem| LatLon::new(it.params[4], it.params[5]);
        match it.command {
            POLYGON_INCLUSION | POLYGON_EXCLUSION => {
                let n = (it.params[0].max(0.0) as usize).max(1);
                let vertices: Vec<&MissionItem> = items[i..]
                    .iter()
                    .take(n)
                    .take_while(|v| v.command == it.command)
                    .collect();
                if n >= 3 && vertices.len() == n {
                    out.push(Fence {
                        kind: if it.command == POLYGON_INCLUSION {
                            FenceKind::Inclusion
                        } else {
                            FenceKind::Exclusion
                        },
                        shape: FenceShape::Polygon {
                            vertices: vertices.into_iter().map(at).collect(),
                        },
                    });
                }
                i += n;
            }
            CIRCLE_INCLUSION | CIRCLE_EXCLUSION => {
                out.push(Fence {
                    kind: if it.command == CIRCLE_INCLUSION {
                        FenceKind::Inclusion
                    } else {
                        FenceKind::Exclusion
                    },
                    shape: FenceShape::Circle {
                        center: at(it),
                        radius_m: it.params[0],
                    },
                });
                i += 1;
            }
            _ => i += 1,
        }
    }
    out
}

/// The modes a failsafe switches to.
fn failsafe_mode(m: &LoggedMode, fixed_wing: bool) -> bool {
    matches!(m.mode, FlightMode::Rtl | FlightMode::Land)
        || matches!(
            m.name.as_str(),
            "SMART_RTL" | "BRAKE" | "QRTL" | "QLAND" | "AUTO_RTL"
        ) && !(fixed_wing && m.name == "BRAKE")
}

fn failsafe_alert(kind: AlertKind) -> bool {
    matches!(
        kind,
        AlertKind::GeofenceBreach
            | AlertKind::Battery
            | AlertKind::OperatorLink
            | AlertKind::Failsafe
            | AlertKind::FailsafeTakenOver
    )
}

/// Each switch into a failsafe mode while armed: who asked for it (mxd's
/// command on the wire just before, else the autopilot itself) and why
/// (mxd's alert, else the autopilot's warning). With mxd's record at hand,
/// a mode mxd commanded with no failsafe alert (the end of a mission) is
/// not a failsafe, nor one the autopilot chose right after reaching an
/// item with nothing to say (its mission's own end).
fn failsafes(
    log: &FlightLog,
    wire: &WireRecord,
    events: &[FlightEvent],
    track: &[TrackPoint],
    t0_us: u64,
) -> Vec<Marker> {
    let fixed_wing = log.fixed_wing();
    let near = |a: u64, b: u64| a.abs_diff(b) <= CAUSE_WINDOW_US;
    let mut out = Vec::new();
    let mut previous: Option<&LoggedMode> = None;
    for m in &log.modes {
        let entered = previous.is_none_or(|p| p.mode != m.mode);
        previous = Some(m);
        if !(entered && m.armed && failsafe_mode(m, fixed_wing)) {
            continue;
        }
        let by_mxd = wire.sent.iter().any(|c| {
            c.t_us <= m.t_us
                && near(c.t_us, m.t_us)
                && matches!(
                    c.sent,
                    Sent::ReturnToLaunch | Sent::Land | Sent::StartLanding | Sent::SetMode(_)
                )
        });
        let alert = events.iter().find_map(|e| match &e.what {
            What::Alert { alert, message } if failsafe_alert(*alert) && near(e.unix_us, m.t_us) => {
                Some(message.clone())
            }
            _ => None,
        });
        let done = events.iter().any(|e| {
            e.unix_us <= m.t_us
                && matches!(
                    e.what,
                    What::State {
                        state: FlightState::PostFlightSync | FlightState::Done
                    }
                )
        });
        if (by_mxd && alert.is_none() && !events.is_empty()) || done {
            continue;
        }
        let reason = alert.or_else(|| {
            log.texts
                .iter()
                .rfind(|t| t.severity <= 4 && t.t_us <= m.t_us && near(t.t_us, m.t_us))
                .map(|t| t.text.clone())
        });
        // A mission whose last item hands over to RTL or LAND (PX4 switches
        // mode for it) ends that way: no failsafe.
        let mission_handover = !by_mxd
            && reason.is_none()
            && log
                .reached
                .iter()
                .any(|r| r.t_us <= m.t_us && near(r.t_us, m.t_us));
        if mission_handover {
            continue;
        }
        let t_ms = m.t_us.saturating_sub(t0_us) / 1000;
        let Some(at) = track
            .iter()
            .min_by_key(|p| p.t_ms.abs_diff(t_ms))
            .map(|p| LatLon::new(p.lat_deg, p.lon_deg))
        else {
            continue;
        };
        out.push(Marker {
            t_ms,
            at,
            label: m.name.clone(),
            by: if by_mxd { "mxd" } else { "autopilot" }.to_string(),
            reason,
        });
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    fn item(command: u16, p1: f64, lat: f64, lon: f64) -> MissionItem {
        MissionItem {
            command,
            frame: 0,
            params: [p1, 0.0, 0.0, 0.0, lat, lon, 0.0],
            autocontinue: true,
        }
    }

    #[test]
    fn fence_items_read_back_as_fences_and_an_incomplete_polygon_is_left_out() {
        let items = [
            item(5001, 3.0, 1.0, 1.0),
            item(5001, 3.0, 1.0, 2.0),
            item(5001, 3.0, 2.0, 2.0),
            item(5004, 30.0, 1.5, 1.5),
            item(5002, 4.0, 1.0, 1.0),
            item(5002, 4.0, 1.0, 2.0),
        ];
        let fences = fences_of(&items);
        assert_eq!(fences.len(), 2);
        assert_eq!(fences[0].kind, FenceKind::Inclusion);
        assert!(
            matches!(&fences[0].shape, FenceShape::Polygon { vertices } if vertices.len() == 3)
        );
        assert_eq!(
            fences[1].shape,
            FenceShape::Circle {
                center: LatLon::new(1.5, 1.5),
                radius_m: 30.0
            }
        );
    }

    /// A ground station's tlog (its heartbeats among the copter's, no
    /// upload in it): the mission from `--mission`, the autopilot's own
    /// RTL on a fence breach marked where it fired, with the autopilot's
    /// message as the reason, on the map and in the profile.
    #[test]
    fn the_autopilots_own_rtl_is_marked_where_it_fired_with_its_reason() {
        use mavlink::MavHeader;
        use mavlink::dialects::ardupilotmega::{
            GLOBAL_POSITION_INT_DATA, HEARTBEAT_DATA, MavAutopilot, MavMessage, MavModeFlag,
            MavSeverity, MavType, STATUSTEXT_DATA,
        };
        use mxd_link::frame::encode_frame_v1;

        let dir = std::env::temp_dir().join(format!("mxd-report-fs-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&dir);
        std::fs::create_dir_all(&dir).unwrap();
        let tlog = dir.join("qgc.tlog");
        let mut w =
            mxd_link::tlog::TlogWriter::create(&tlog, std::time::Duration::from_secs(1)).unwrap();
        let mut put = |t_us: u64, sys: u8, comp: u8, msg: MavMessage| {
            let h = MavHeader {
                system_id: sys.into(),
                component_id: comp,
                sequence: 0,
            };
            w.write_frame(t_us, &encode_frame_v1(h, &msg)).unwrap();
        };
        let hb = |mavtype, autopilot, custom_mode, armed: bool| {
            MavMessage::HEARTBEAT(HEARTBEAT_DATA {
                custom_mode,
                mavtype,
                autopilot,
                base_mode: if armed {
                    MavModeFlag::MAV_MODE_FLAG_SAFETY_ARMED
                } else {
                    MavModeFlag::empty()
                },
                ..Default::default()
            })
        };
        let copter = |mode, armed| {
            hb(
                MavType::MAV_TYPE_QUADROTOR,
                MavAutopilot::MAV_AUTOPILOT_ARDUPILOTMEGA,
                mode,
                armed,
            )
        };
        let t0 = 1_700_000_000_000_000u64;
        put(
            t0,
            255,
            190,
            hb(
                MavType::MAV_TYPE_GCS,
                MavAutopilot::MAV_AUTOPILOT_INVALID,
                0,
                false,
            ),
        );
        put(t0 + 1, 1, 1, copter(3, true));
        let start = LatLon::new(-35.363261, 149.165230);
        for k in 0..60u64 {
            let at = start.destination(0.0, k as f64 * 2.0);
            let t = t0 + 10 + k * 200_000;
            if k == 40 {
                put(
                    t,
                    1,
                    1,
                    MavMessage::STATUSTEXT(STATUSTEXT_DATA {
                        severity: MavSeverity::MAV_SEVERITY_CRITICAL,
                        text: "Fence Breach".into(),
                        ..Default::default()
                    }),
                );
                put(t + 1, 1, 1, copter(6, true));
            }
            put(
                t + 2,
                1,
                1,
                MavMessage::GLOBAL_POSITION_INT(GLOBAL_POSITION_INT_DATA {
                    lat: (at.lat_deg * 1e7) as i32,
                    lon: (at.lon_deg * 1e7) as i32,
                    relative_alt: 20_000,
                    ..Default::default()
                }),
            );
            put(
                t + 3,
                255,
                190,
                hb(
                    MavType::MAV_TYPE_GCS,
                    MavAutopilot::MAV_AUTOPILOT_INVALID,
                    0,
                    false,
                ),
            );
        }
        w.close().unwrap();
        let mission = mxd_core::mission::parse_json(
            include_str!("../../../../config/missions/copter-survey.json"),
            &mxd_core::mission::MissionLimits::default(),
        )
        .unwrap();
        let out = dir.join("report");
        let report = write_tlog_report(
            &out,
            &TlogReportInput {
                tlogs: vec![tlog],
                mission: Some(&mission),
                ..Default::default()
            },
        )
        .unwrap();
        assert!(
            report.summary.contains("1 failsafe(s)"),
            "{}",
            report.summary
        );
        let summary: Value =
            serde_json::from_str(&std::fs::read_to_string(out.join("summary.json")).unwrap())
                .unwrap();
        let marker = &summary["failsafes"][0];
        assert_eq!(marker["label"], "RTL");
        assert_eq!(marker["by"], "autopilot");
        assert_eq!(marker["reason"], "Fence Breach");
        assert_eq!(marker["t_ms"], 8000);
        let at = LatLon::new(
            marker["at"]["lat_deg"].as_f64().unwrap(),
            marker["at"]["lon_deg"].as_f64().unwrap(),
        );
        assert!(at.distance_m(&start.destination(0.0, 80.0)) < 2.5);
        assert_eq!(summary["mission_from"], "--mission");
        assert_eq!(summary["vehicle"]["system_id"], 1);
        let svg = std::fs::read_to_string(out.join("map.svg")).unwrap();
        assert!(svg.contains(r#"class="failsafe""#) && svg.contains("Fence Breach"));
        std::fs::remove_dir_all(&dir).ok();
    }
}
