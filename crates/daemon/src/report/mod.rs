//! The flight report folder, written after every flight: by `mxd-sitl fly`
//! from what its runner saw, by the daemon (`mxd run`) at the end of each
//! flight from its own tlog, and by `mxd report` from any tlog.
//!
//! A flight is judged afterwards by people, so the report is plain files a
//! reviewer can open without our tools: a state timeline (JSON lines), the
//! tlog (written by the link), a GeoJSON of mission, fences, planned survey
//! areas and flown track for any GIS viewer, a self-contained SVG map (with
//! a scale bar, north, the failsafes and an altitude and speed profile), and
//! the flown mission as a QGroundControl plan (`flown.plan`) that QGC opens. Output is deterministic
//! for the same inputs (fixed float formatting, no timestamps of its own), so
//! two runs of the same seeded flight can be compared byte for byte.
//!
//! - [`map`]: the GeoJSON and the SVG.
//! - [`from_tlog`]: a report from tlogs (`mxd report`, the daemon).
//! - [`events`]: the daemon's own record of its states and alerts.

pub mod events;
pub mod from_tlog;
mod map;

use std::fs;
use std::io::Write as _;
use std::path::{Path, PathBuf};

use anyhow::{Context, Result};
use mxd_core::executor::FlightState;
use mxd_core::mission::{Mission, export_plan};
use mxd_core::position::LatLon;
use mxd_core::safety::{self, FlightRecord as SafetyRecord, SafetyLimits, Verdict};
use mxd_link::tlog::read_tlog_torn_tail;
use mxd_link::wire_record::wire_record;
use serde::Serialize;
use serde_json::{Value, json};

/// One sample of the flown track.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct TrackPoint {
    pub t_ms: u64,
    pub lat_deg: f64,
    pub lon_deg: f64,
    pub alt_rel_m: f64,
}

/// One state transition, as the executor reported it.
#[derive(Clone, Debug, PartialEq)]
pub struct TimelineEntry {
    pub t_ms: u64,
    pub state: FlightState,
}

/// Everything the report is made from.
#[derive(Debug)]
pub struct FlightRecord<'a> {
    /// The mission as planned: the map's route and waypoints.
    pub mission: &'a Mission,
    /// The mission as flown, in-flight patches worked in: `flown.plan`.
    pub flown: &'a Mission,
    pub home: Option<LatLon>,
    pub timeline: &'a [TimelineEntry],
    pub track: &'a [TrackPoint],
    pub waypoints_reached: &'a [u32],
    pub outcome: &'a str,
    /// The safety judge's verdicts, when the flight had a tlog to judge.
    pub safety: Option<&'a [Verdict]>,
}

/// Where a failsafe fired, for the map.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct Marker {
    /// On the record's clock, as the track's `t_ms`.
    pub t_ms: u64,
    pub at: LatLon,
    /// What happened: "RTL", "LAND", "geofence breach".
    pub label: String,
    /// Who acted: "mxd" or "autopilot".
    pub by: String,
    /// Why, as mxd's alert or the autopilot's message said it, when known.
    pub reason: Option<String>,
}

impl Marker {
    fn title(&self) -> String {
        let mut t = format!(
            "{} by {} at {:.1} s",
            self.label,
            self.by,
            self.t_ms as f64 / 1000.0
        );
        if let Some(r) = &self.reason {
            t.push_str(": ");
            t.push_str(r);
        }
        t
    }
}

/// What a report from a tlog adds to the record.
#[derive(Clone, Debug, Default)]
pub struct Annotations {
    pub failsafes: Vec<Marker>,
    pub rally: Vec<LatLon>,
    /// The ground speed logged at each track sample (else derived).
    pub speed_m_s: Option<Vec<f64>>,
    /// `timeline.jsonl`'s lines instead of the record's timeline.
    pub timeline: Option<Vec<Value>>,
    /// More fields for `summary.json`.
    pub summary: serde_json::Map<String, Value>,
}

/// Writes `timeline.jsonl`, `flight.geojson`, `map.svg`, `summary.json`,
/// `safety.json` (when judged) and `flown.plan` into `dir` (created if needed) and returns the paths
/// written.
pub fn write_report(dir: &Path, record: &FlightRecord<'_>) -> Result<Vec<PathBuf>> {
    write_annotated_report(dir, record, &Annotations::default())
}

/// [`write_report`] with what a tlog adds: failsafes, rally points, the
/// autopilot's modes in the timeline.
pub fn write_annotated_report(
    dir: &Path,
    record: &FlightRecord<'_>,
    notes: &Annotations,
) -> Result<Vec<PathBuf>> {
    fs::create_dir_all(dir).with_context(|| format!("creating report folder {}", dir.display()))?;
    let mut written = Vec::new();

    let lines: Vec<Value> = match &notes.timeline {
        Some(lines) => lines.clone(),
        None => record
            .timeline
            .iter()
            .map(|e| json!({ "t_ms": e.t_ms, "state": format!("{:?}", e.state) }))
            .collect(),
    };
    let mut timeline = String::new();
    for line in &lines {
        timeline.push_str(&line.to_string());
        timeline.push('\n');
    }
    written.push(write_file(dir, "timeline.jsonl", timeline.as_bytes())?);

    let geojson =
        serde_json::to_string_pretty(&map::geojson(record, notes)).context("encoding GeoJSON")?;
    written.push(write_file(dir, "flight.geojson", geojson.as_bytes())?);
    written.push(write_file(
        dir,
        "map.svg",
        map::svg_map(record, notes).as_bytes(),
    )?);

    let mut summary = json!({
        "mission_id": record.mission.id.0,
        "outcome": record.outcome,
        "waypoints_planned": record.mission.waypoints.len(),
        "waypoints_reached": record.waypoints_reached,
        "states": record.timeline.iter().map(|e| format!("{:?}", e.state)).collect::<Vec<_>>(),
        "track_points": record.track.len(),
        "failsafes": notes.failsafes,
        "safety": record.safety,
    });
    if let Value::Object(m) = &mut summary {
        m.extend(notes.summary.clone());
    }
    let summary = serde_json::to_string_pretty(&summary).context("encoding summary")?;
    written.push(write_file(dir, "summary.json", summary.as_bytes())?);
    if let Some(verdicts) = record.safety {
        let text = serde_json::to_string_pretty(verdicts).context("encoding safety verdicts")?;
        written.push(write_file(dir, "safety.json", text.as_bytes())?);
    }
    written.push(write_file(
        dir,
        "flown.plan",
        export_plan(record.flown).as_bytes(),
    )?);
    Ok(written)
}

/// What the safety judge needs besides the tlog.
#[derive(Debug)]
pub struct SafetyInputs<'a> {
    pub mission: &'a Mission,
    pub limits: SafetyLimits,
    /// The executor's commands and notifications, in order.
    pub executor: &'a [mxd_core::executor::Output],
}

/// The safety judge's verdicts on the flight `tlog` recorded.
pub fn judge_tlog(tlog: &Path, inputs: &SafetyInputs<'_>) -> Result<Vec<Verdict>> {
    judge_tlogs(&[tlog.to_path_buf()], inputs)
}

/// The same over a daemon's tlogs, one per start, in the order given: a
/// flight interrupted by a restart is judged whole.
pub fn judge_tlogs(tlogs: &[PathBuf], inputs: &SafetyInputs<'_>) -> Result<Vec<Verdict>> {
    judge_tlogs_and_states(tlogs, inputs, &[])
}

/// The daemon's states (its `flight-events.jsonl`) on the tlogs' clock,
/// oldest first: what the arm rule reads when the executor ran in
/// another process.
pub fn recorded_states(events: &[events::FlightEvent]) -> Vec<safety::StateAt> {
    let mut states: Vec<safety::StateAt> = events
        .iter()
        .filter_map(|e| match e.what {
            events::What::State { state } => Some(safety::StateAt {
                t_us: e.unix_us,
                state,
            }),
            events::What::Alert { .. } => None,
        })
        .collect();
    states.sort_by_key(|s| s.t_us);
    states
}

/// [`judge_tlogs`] with the daemon's recorded states ([`recorded_states`]).
pub fn judge_tlogs_and_states(
    tlogs: &[PathBuf],
    inputs: &SafetyInputs<'_>,
    states: &[safety::StateAt],
) -> Result<Vec<Verdict>> {
    use mxd_core::executor::{AlertKind, Notice, OperatorAction, Output};
    let mut records = Vec::new();
    for tlog in tlogs {
        // A daemon killed mid-write leaves a torn last record.
        let (whole, _torn) =
            read_tlog_torn_tail(tlog).with_context(|| format!("reading {}", tlog.display()))?;
        records.extend(whole);
    }
    let wire = wire_record(&records, mxd_link::identity::OUR_COMPONENT_ID);
    let fences = mxd_core::geofence::FenceSet::new(&inputs.mission.fences);
    let adopted = inputs
        .executor
        .iter()
        .any(|c| matches!(c, Output::Notice(Notice::Alert(a)) if a.kind == AlertKind::Adopted));
    let battery_overridden = inputs.executor.iter().any(|c| {
        matches!(c, Output::Notice(Notice::Audit(a))
            if a.accepted && matches!(a.command, OperatorAction::OverrideBattery { .. }))
    });
    Ok(safety::judge(
        &SafetyRecord {
            fences: &fences,
            reports: &wire.reports,
            sent: &wire.sent,
            executor: inputs.executor,
            states,
            adopted,
            battery_overridden,
        },
        &inputs.limits,
    ))
}

/// The safety judge over a daemon's flight folder: every start's tlog,
/// oldest first, judged as one flight.
pub fn judge_daemon_flight(flight_dir: &Path, inputs: &SafetyInputs<'_>) -> Result<Vec<Verdict>> {
    let tlogs = daemon_tlogs(flight_dir)?;
    if tlogs.is_empty() {
        anyhow::bail!("no tlog in {}", flight_dir.display());
    }
    let states = events::read(flight_dir)
        .map(|e| recorded_states(&e))
        .unwrap_or_default();
    judge_tlogs_and_states(&tlogs, inputs, &states)
}

/// The daemon's tlogs in `flight_dir` (`flight-<ms>.tlog`, one per
/// start), oldest first.
pub fn daemon_tlogs(flight_dir: &Path) -> Result<Vec<PathBuf>> {
    let mut tlogs: Vec<PathBuf> = fs::read_dir(flight_dir)
        .with_context(|| format!("reading {}", flight_dir.display()))?
        .filter_map(|e| e.ok().map(|e| e.path()))
        .filter(|p| {
            p.extension().is_some_and(|x| x == "tlog")
                && p.file_name()
                    .and_then(|n| n.to_str())
                    .is_some_and(|n| n.starts_with("flight-"))
        })
        .collect();
    tlogs.sort_by_key(|p| {
        p.file_stem()
            .and_then(|s| s.to_str())
            .and_then(|s| s.trim_start_matches("flight-").parse::<u128>().ok())
    });
    Ok(tlogs)
}

fn write_file(dir: &Path, name: &str, bytes: &[u8]) -> Result<PathBuf> {
    let path = dir.join(name);
    let mut file =
        fs::File::create(&path).with_context(|| format!("creating {}", path.display()))?;
    file.write_all(bytes)
        .with_context(|| format!("writing {}", path.display()))?;
    file.sync_all()
        .with_context(|| format!("syncing {}", path.display()))?;
    Ok(path)
}

/// The safety judge's bounds for a flight under `config`: the variant's
/// margins (a plane's from ArduPlane's autotest WP_LOITER_RAD, 80 m) and the
/// configured battery thresholds, acted on within their `low_for` and a
/// second and a half of telemetry and command round trip.
pub fn safety_limits(config: &mxd_core::config::Config) -> mxd_core::safety::SafetyLimits {
    let battery = &config.executor.battery;
    mxd_core::safety::SafetyLimits {
        vehicle_time_scale: 1.0,
        battery_rtl_pct: battery.rtl_threshold_pct,
        battery_floor_pct: battery.hard_floor_pct,
        battery_response: battery.low_for + std::time::Duration::from_millis(1500),
        ..mxd_core::safety::SafetyLimits::for_variant(config.executor.variant, 80.0)
    }
}
