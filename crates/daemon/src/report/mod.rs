//! The flight report folder written after every SITL flight.
//!
//! A flight is judged afterwards by people, so the report is plain files a
//! reviewer can open without our tools: a state timeline (JSON lines), the
//! tlog (written by the link), a GeoJSON of mission, fences, planned survey
//! areas and flown track for any GIS viewer, a self-contained SVG map, and
//! the flown mission as a QGroundControl plan (`flown.plan`) that QGC opens. Output is deterministic
//! for the same inputs (fixed float formatting, no timestamps of its own), so
//! two runs of the same seeded flight can be compared byte for byte.

use std::fmt::Write as _;
use std::fs;
use std::io::Write as _;
use std::path::{Path, PathBuf};

use anyhow::{Context, Result};
use mxd_core::executor::FlightState;
use mxd_core::mission::route::flown_route;
use mxd_core::mission::{FenceKind, FenceShape, Mission, export_plan};
use mxd_core::position::LatLon;
use mxd_core::safety::{self, FlightRecord as SafetyRecord, SafetyLimits, Verdict};
use mxd_link::tlog::read_tlog_torn_tail;
use mxd_link::wire_record::wire_record;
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

/// Writes `timeline.jsonl`, `flight.geojson`, `map.svg`, `summary.json`,
/// `safety.json` (when judged) and `flown.plan` into `dir` (created if needed) and returns the paths
/// written.
pub fn write_report(dir: &Path, record: &FlightRecord<'_>) -> Result<Vec<PathBuf>> {
    fs::create_dir_all(dir).with_context(|| format!("creating report folder {}", dir.display()))?;
    let mut written = Vec::new();

    let mut timeline = String::new();
    for entry in record.timeline {
        let line = json!({ "t_ms": entry.t_ms, "state": format!("{:?}", entry.state) });
        timeline.push_str(&line.to_string());
        timeline.push('\n');
    }
    written.push(write_file(dir, "timeline.jsonl", timeline.as_bytes())?);

    let geojson = serde_json::to_string_pretty(&geojson(record)).context("encoding GeoJSON")?;
    written.push(write_file(dir, "flight.geojson", geojson.as_bytes())?);
    written.push(write_file(dir, "map.svg", svg_map(record).as_bytes())?);

    let summary = json!({
        "mission_id": record.mission.id.0,
        "outcome": record.outcome,
        "waypoints_planned": record.mission.waypoints.len(),
        "waypoints_reached": record.waypoints_reached,
        "states": record.timeline.iter().map(|e| format!("{:?}", e.state)).collect::<Vec<_>>(),
        "track_points": record.track.len(),
        "safety": record.safety,
    });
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
    pub executor: &'a [mxd_core::executor::Command],
}

/// The safety judge's verdicts on the flight `tlog` recorded.
pub fn judge_tlog(tlog: &Path, inputs: &SafetyInputs<'_>) -> Result<Vec<Verdict>> {
    judge_tlogs(&[tlog.to_path_buf()], inputs)
}

/// The same over a daemon's tlogs, one per start, in the order given: a
/// flight interrupted by a restart is judged whole.
pub fn judge_tlogs(tlogs: &[PathBuf], inputs: &SafetyInputs<'_>) -> Result<Vec<Verdict>> {
    use mxd_core::executor::{AlertKind, Command, OperatorAction};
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
        .any(|c| matches!(c, Command::Alert(a) if a.kind == AlertKind::Adopted));
    let battery_overridden = inputs.executor.iter().any(|c| {
        matches!(c, Command::Audit(a)
            if a.accepted && matches!(a.command, OperatorAction::OverrideBattery { .. }))
    });
    Ok(safety::judge(
        &SafetyRecord {
            fences: &fences,
            reports: &wire.reports,
            sent: &wire.sent,
            executor: inputs.executor,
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
    judge_tlogs(&tlogs, inputs)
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

/// A circle as a closed ring of `n` vertices, for formats without circles.
fn circle_ring(center: LatLon, radius_m: f64, n: usize) -> Vec<LatLon> {
    (0..n)
        .map(|i| center.destination(360.0 * i as f64 / n as f64, radius_m))
        .collect()
}

fn fence_ring(shape: &FenceShape) -> Vec<LatLon> {
    match shape {
        FenceShape::Polygon { vertices } => vertices.clone(),
        FenceShape::Circle { center, radius_m } => circle_ring(*center, *radius_m, 64),
    }
}

fn kind_name(kind: FenceKind) -> &'static str {
    match kind {
        FenceKind::Inclusion => "inclusion",
        FenceKind::Exclusion => "exclusion",
    }
}

fn round7(v: f64) -> f64 {
    (v * 1e7).round() / 1e7
}

fn lon_lat(p: LatLon) -> Value {
    json!([round7(p.lon_deg), round7(p.lat_deg)])
}

/// The route the mission flies: a planned mission's items walked as the
/// autopilot flies them (loops, loiter circles, splines), else the
/// waypoints and the way home.
fn planned_route(mission: &Mission) -> Vec<LatLon> {
    if mission.is_planned() {
        let home = mission.return_point.lat_lon();
        if let Ok(route) = flown_route(&mission.items, home, home) {
            return route.points.iter().map(|p| p.position).collect();
        }
    }
    let mut route: Vec<LatLon> = mission
        .waypoints
        .iter()
        .map(|w| w.location.lat_lon())
        .collect();
    route.push(mission.return_point.lat_lon());
    route
}

fn geojson(record: &FlightRecord<'_>) -> Value {
    let mission = record.mission;
    let mut features = Vec::new();
    for (index, fence) in mission.fences.iter().enumerate() {
        let mut ring: Vec<Value> = fence_ring(&fence.shape).into_iter().map(lon_lat).collect();
        if let Some(first) = ring.first().cloned() {
            ring.push(first);
        }
        features.push(json!({
            "type": "Feature",
            "properties": { "layer": "fence", "kind": kind_name(fence.kind), "index": index },
            "geometry": { "type": "Polygon", "coordinates": [ring] },
        }));
    }
    for (index, area) in mission.areas.iter().enumerate() {
        let mut ring: Vec<Value> = area.outline.iter().copied().map(lon_lat).collect();
        let geometry = if area.kind == "CorridorScan" {
            json!({ "type": "LineString", "coordinates": ring })
        } else {
            if let Some(first) = ring.first().cloned() {
                ring.push(first);
            }
            json!({ "type": "Polygon", "coordinates": [ring] })
        };
        features.push(json!({
            "type": "Feature",
            "properties": {
                "layer": "planned_area",
                "kind": area.kind,
                "index": index,
                "first_item": area.first_item,
                "item_count": area.item_count,
            },
            "geometry": geometry,
        }));
    }
    let route: Vec<Value> = planned_route(mission).into_iter().map(lon_lat).collect();
    features.push(json!({
        "type": "Feature",
        "properties": { "layer": "planned_route", "mission_id": mission.id.0 },
        "geometry": { "type": "LineString", "coordinates": route },
    }));
    for waypoint in &mission.waypoints {
        features.push(json!({
            "type": "Feature",
            "properties": {
                "layer": "waypoint",
                "id": waypoint.id,
                "alt_m": waypoint.location.alt_m,
                "reached": record.waypoints_reached.contains(&waypoint.id),
            },
            "geometry": { "type": "Point", "coordinates": lon_lat(waypoint.location.lat_lon()) },
        }));
    }
    features.push(json!({
        "type": "Feature",
        "properties": { "layer": "return_point" },
        "geometry": { "type": "Point", "coordinates": lon_lat(mission.return_point.lat_lon()) },
    }));
    let track: Vec<Value> = record
        .track
        .iter()
        .map(|p| {
            json!([
                round7(p.lon_deg),
                round7(p.lat_deg),
                (p.alt_rel_m * 100.0).round() / 100.0
            ])
        })
        .collect();
    if track.len() >= 2 {
        features.push(json!({
            "type": "Feature",
            "properties": { "layer": "flown_track", "samples": track.len() },
            "geometry": { "type": "LineString", "coordinates": track },
        }));
    }
    json!({ "type": "FeatureCollection", "features": features })
}

/// Local equirectangular projection to SVG pixels, fitted to everything drawn.
struct Canvas {
    origin: LatLon,
    min_x_m: f64,
    max_y_m: f64,
    scale_px_per_m: f64,
}

const SVG_SIZE_PX: f64 = 800.0;
const SVG_MARGIN_PX: f64 = 40.0;

impl Canvas {
    fn fit(points: &[LatLon]) -> Canvas {
        let origin = points.first().copied().unwrap_or(LatLon::new(0.0, 0.0));
        let mut canvas = Canvas {
            origin,
            min_x_m: 0.0,
            max_y_m: 0.0,
            scale_px_per_m: 1.0,
        };
        let (mut min_x, mut max_x, mut min_y, mut max_y) = (f64::MAX, f64::MIN, f64::MAX, f64::MIN);
        for p in points {
            let (x, y) = canvas.metres(*p);
            min_x = min_x.min(x);
            max_x = max_x.max(x);
            min_y = min_y.min(y);
            max_y = max_y.max(y);
        }
        if points.is_empty() {
            (min_x, max_x, min_y, max_y) = (0.0, 1.0, 0.0, 1.0);
        }
        let span_m = (max_x - min_x).max(max_y - min_y).max(1.0);
        canvas.min_x_m = min_x;
        canvas.max_y_m = max_y;
        canvas.scale_px_per_m = (SVG_SIZE_PX - 2.0 * SVG_MARGIN_PX) / span_m;
        canvas
    }

    fn metres(&self, p: LatLon) -> (f64, f64) {
        const EARTH_RADIUS_M: f64 = 6_371_008.8;
        let x = (p.lon_deg - self.origin.lon_deg).to_radians()
            * EARTH_RADIUS_M
            * self.origin.lat_deg.to_radians().cos();
        let y = (p.lat_deg - self.origin.lat_deg).to_radians() * EARTH_RADIUS_M;
        (x, y)
    }

    fn px(&self, p: LatLon) -> (f64, f64) {
        let (x, y) = self.metres(p);
        (
            SVG_MARGIN_PX + (x - self.min_x_m) * self.scale_px_per_m,
            SVG_MARGIN_PX + (self.max_y_m - y) * self.scale_px_per_m,
        )
    }

    fn path(&self, points: &[LatLon], close: bool) -> String {
        let mut d = String::new();
        for (i, p) in points.iter().enumerate() {
            let (x, y) = self.px(*p);
            let _ = write!(d, "{}{:.1},{:.1} ", if i == 0 { "M" } else { "L" }, x, y);
        }
        if close {
            d.push('Z');
        }
        d.trim_end().to_string()
    }
}

fn svg_map(record: &FlightRecord<'_>) -> String {
    let mission = record.mission;
    let route = planned_route(mission);
    let track: Vec<LatLon> = record
        .track
        .iter()
        .map(|p| LatLon::new(p.lat_deg, p.lon_deg))
        .collect();
    let mut all: Vec<LatLon> = route.clone();
    for fence in &mission.fences {
        all.extend(fence_ring(&fence.shape));
    }
    for area in &mission.areas {
        all.extend(area.outline.iter().copied());
    }
    all.extend(track.iter().copied());
    all.extend(record.home);
    let canvas = Canvas::fit(&all);

    let mut svg = String::new();
    let _ = writeln!(
        svg,
        r#"<svg xmlns="http://www.w3.org/2000/svg" width="{s}" height="{s}" viewBox="0 0 {s} {s}" font-family="sans-serif" font-size="12">"#,
        s = SVG_SIZE_PX
    );
    let _ = writeln!(
        svg,
        r##"<rect width="100%" height="100%" fill="#fbfbf8"/>"##
    );
    let _ = writeln!(
        svg,
        "<title>Mission {} — {}</title>",
        xml_escape(&mission.id.0),
        xml_escape(record.outcome)
    );
    for fence in &mission.fences {
        let d = canvas.path(&fence_ring(&fence.shape), true);
        let style = match fence.kind {
            FenceKind::Inclusion => r##"fill="none" stroke="#2e7d32" stroke-width="2""##,
            FenceKind::Exclusion => {
                r##"fill="#c62828" fill-opacity="0.2" stroke="#c62828" stroke-width="2""##
            }
        };
        let _ = writeln!(svg, r#"<path d="{d}" {style}/>"#);
    }
    for area in &mission.areas {
        let d = canvas.path(&area.outline, area.kind != "CorridorScan");
        let _ = writeln!(
            svg,
            r##"<path d="{d}" fill="#6a1b9a" fill-opacity="0.08" stroke="#6a1b9a" stroke-width="1"><title>{}</title></path>"##,
            xml_escape(&area.kind)
        );
    }
    let _ = writeln!(
        svg,
        r##"<path d="{}" fill="none" stroke="#1565c0" stroke-width="1.5" stroke-dasharray="6 4"/>"##,
        canvas.path(&route, false)
    );
    if track.len() >= 2 {
        let _ = writeln!(
            svg,
            r##"<path d="{}" fill="none" stroke="#ef6c00" stroke-width="2"/>"##,
            canvas.path(&track, false)
        );
    }
    for waypoint in &mission.waypoints {
        let (x, y) = canvas.px(waypoint.location.lat_lon());
        let fill = if record.waypoints_reached.contains(&waypoint.id) {
            "#1565c0"
        } else {
            "#ffffff"
        };
        let _ = writeln!(
            svg,
            r##"<circle cx="{x:.1}" cy="{y:.1}" r="6" fill="{fill}" stroke="#1565c0"/>"##
        );
        let _ = writeln!(
            svg,
            r#"<text x="{:.1}" y="{:.1}">{}</text>"#,
            x + 8.0,
            y - 8.0,
            waypoint.id
        );
    }
    let (rx, ry) = canvas.px(mission.return_point.lat_lon());
    let _ = writeln!(
        svg,
        r##"<rect x="{:.1}" y="{:.1}" width="10" height="10" fill="#6a1b9a"/><text x="{:.1}" y="{:.1}">return</text>"##,
        rx - 5.0,
        ry - 5.0,
        rx + 8.0,
        ry + 14.0
    );
    let legend = [
        ("#2e7d32", "inclusion fence"),
        ("#c62828", "exclusion fence"),
        ("#1565c0", "planned route"),
        ("#ef6c00", "flown track"),
    ];
    for (i, (colour, label)) in legend.iter().enumerate() {
        let y = 20.0 + 16.0 * i as f64;
        let _ = writeln!(
            svg,
            r#"<rect x="10" y="{:.1}" width="12" height="4" fill="{colour}"/><text x="28" y="{:.1}">{label}</text>"#,
            y - 4.0,
            y
        );
    }
    let _ = writeln!(
        svg,
        r#"<text x="10" y="{:.1}">{} — {}</text>"#,
        SVG_SIZE_PX - 12.0,
        xml_escape(&mission.id.0),
        xml_escape(record.outcome)
    );
    svg.push_str("</svg>\n");
    svg
}

fn xml_escape(s: &str) -> String {
    s.replace('&', "&amp;")
        .replace('<', "&lt;")
        .replace('>', "&gt;")
        .replace('"', "&quot;")
}
