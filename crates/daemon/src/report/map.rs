//! The report's two maps: a GeoJSON for GIS tools and a self-contained SVG
//! for a person. The SVG carries what reading a map needs without a basemap:
//! a scale bar, north, where each failsafe fired, and below the map the
//! altitude and speed along the track against time.

use std::fmt::Write as _;

use mxd_core::mission::route::flown_route;
use mxd_core::mission::{FenceKind, FenceShape, Mission};
use mxd_core::position::LatLon;
use serde_json::{Value, json};

use super::{Annotations, FlightRecord, TrackPoint};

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

fn round2(v: f64) -> f64 {
    (v * 100.0).round() / 100.0
}

fn lon_lat(p: LatLon) -> Value {
    json!([round7(p.lon_deg), round7(p.lat_deg)])
}

/// A position ArduPilot reports before it has an origin, or a mission item
/// without one: never drawn.
fn unset(p: LatLon) -> bool {
    p.lat_deg == 0.0 && p.lon_deg == 0.0
}

/// The route the mission flies: a planned mission's items walked as the
/// autopilot flies them (loops, loiter circles, splines), else the
/// waypoints and the way home.
fn planned_route(mission: &Mission) -> Vec<LatLon> {
    let home = mission.return_point.lat_lon();
    let route: Vec<LatLon> = if mission.is_planned()
        && let Ok(route) = flown_route(&mission.items, home, home)
    {
        route.points.iter().map(|p| p.position).collect()
    } else {
        let mut route: Vec<LatLon> = mission
            .waypoints
            .iter()
            .map(|w| w.location.lat_lon())
            .collect();
        route.push(home);
        route
    };
    route.into_iter().filter(|p| !unset(*p)).collect()
}

/// The ground speed at each track sample: the logged one when the record
/// has it, else the distance flown over the samples of the last second.
pub(super) fn speeds(track: &[TrackPoint], notes: &Annotations) -> Vec<f64> {
    if let Some(s) = &notes.speed_m_s
        && s.len() == track.len()
    {
        return s.clone();
    }
    let mut out = Vec::with_capacity(track.len());
    let mut from = 0;
    for (i, p) in track.iter().enumerate() {
        while from + 1 < i && p.t_ms.saturating_sub(track[from + 1].t_ms) >= 1000 {
            from += 1;
        }
        let a = &track[from];
        let dt_s = p.t_ms.saturating_sub(a.t_ms) as f64 / 1000.0;
        let d = LatLon::new(a.lat_deg, a.lon_deg).distance_m(&LatLon::new(p.lat_deg, p.lon_deg));
        out.push(if dt_s > 0.0 { d / dt_s } else { 0.0 });
    }
    out
}

pub(super) fn geojson(record: &FlightRecord<'_>, notes: &Annotations) -> Value {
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
        if unset(waypoint.location.lat_lon()) {
            continue;
        }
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
    if !unset(mission.return_point.lat_lon()) {
        features.push(json!({
            "type": "Feature",
            "properties": { "layer": "return_point" },
            "geometry": { "type": "Point", "coordinates": lon_lat(mission.return_point.lat_lon()) },
        }));
    }
    for (index, rally) in notes.rally.iter().enumerate() {
        features.push(json!({
            "type": "Feature",
            "properties": { "layer": "rally_point", "index": index },
            "geometry": { "type": "Point", "coordinates": lon_lat(*rally) },
        }));
    }
    let track: Vec<&TrackPoint> = record
        .track
        .iter()
        .filter(|p| !unset(LatLon::new(p.lat_deg, p.lon_deg)))
        .collect();
    if track.len() >= 2 {
        let coordinates: Vec<Value> = track
            .iter()
            .map(|p| json!([round7(p.lon_deg), round7(p.lat_deg), round2(p.alt_rel_m)]))
            .collect();
        let speeds = speeds(record.track, notes);
        let max_alt = track.iter().map(|p| p.alt_rel_m).fold(f64::MIN, f64::max);
        let max_speed = speeds.iter().copied().fold(0.0, f64::max);
        features.push(json!({
            "type": "Feature",
            "properties": {
                "layer": "flown_track",
                "samples": coordinates.len(),
                "t_ms": track.iter().map(|p| p.t_ms).collect::<Vec<_>>(),
                "max_alt_rel_m": round2(max_alt),
                "max_ground_speed_m_s": round2(max_speed),
            },
            "geometry": { "type": "LineString", "coordinates": coordinates },
        }));
    }
    for marker in &notes.failsafes {
        features.push(json!({
            "type": "Feature",
            "properties": {
                "layer": "failsafe",
                "t_ms": marker.t_ms,
                "label": marker.label,
                "by": marker.by,
                "reason": marker.reason,
            },
            "geometry": { "type": "Point", "coordinates": lon_lat(marker.at) },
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
/// The map keeps clear of the legend and the north arrow above it.
const MAP_TOP_PX: f64 = 90.0;
const MAP_WIDTH_PX: f64 = SVG_SIZE_PX - 2.0 * SVG_MARGIN_PX;
const MAP_HEIGHT_PX: f64 = SVG_SIZE_PX - MAP_TOP_PX - SVG_MARGIN_PX;
/// The profile plot's band below the map.
const PROFILE_TOP_PX: f64 = SVG_SIZE_PX + 10.0;
const PROFILE_HEIGHT_PX: f64 = 180.0;
const SVG_HEIGHT_PX: f64 = PROFILE_TOP_PX + PROFILE_HEIGHT_PX + 40.0;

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
        canvas.min_x_m = min_x;
        canvas.max_y_m = max_y;
        canvas.scale_px_per_m =
            (MAP_WIDTH_PX / (max_x - min_x).max(1.0)).min(MAP_HEIGHT_PX / (max_y - min_y).max(1.0));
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
            MAP_TOP_PX + (self.max_y_m - y) * self.scale_px_per_m,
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

/// The longest 1, 2 or 5 × 10ⁿ metres not over `max_m`.
fn nice_length(max_m: f64) -> f64 {
    let max_m = max_m.max(1e-3);
    let decade = 10f64.powf(max_m.log10().floor());
    [5.0, 2.0, 1.0]
        .into_iter()
        .map(|f| f * decade)
        .find(|l| *l <= max_m)
        .unwrap_or(decade)
}

fn metres_label(m: f64) -> String {
    if m >= 1000.0 {
        format!("{} km", m / 1000.0)
    } else {
        format!("{m} m")
    }
}

pub(super) fn svg_map(record: &FlightRecord<'_>, notes: &Annotations) -> String {
    let mission = record.mission;
    let route = planned_route(mission);
    let track: Vec<LatLon> = record
        .track
        .iter()
        .map(|p| LatLon::new(p.lat_deg, p.lon_deg))
        .filter(|p| !unset(*p))
        .collect();
    let canvas = fit_everything(record, notes, &route, &track);

    let mut svg = String::new();
    let _ = writeln!(
        svg,
        r#"<svg xmlns="http://www.w3.org/2000/svg" width="{w}" height="{h}" viewBox="0 0 {w} {h}" font-family="sans-serif" font-size="12">"#,
        w = SVG_SIZE_PX,
        h = SVG_HEIGHT_PX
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
    fences_and_areas(&mut svg, &canvas, mission);
    route_and_track(&mut svg, &canvas, &route, &track);
    places(&mut svg, &canvas, record, notes);
    failsafe_markers(&mut svg, &canvas, notes);
    legend(&mut svg);
    north_arrow(&mut svg);
    scale_bar(&mut svg, canvas.scale_px_per_m);
    profile(&mut svg, record, notes);
    let _ = writeln!(
        svg,
        r#"<text x="10" y="{:.1}">{} — {}</text>"#,
        SVG_HEIGHT_PX - 12.0,
        xml_escape(&mission.id.0),
        xml_escape(record.outcome)
    );
    svg.push_str("</svg>\n");
    svg
}

/// The projection that fits the route, the fences, the planned areas, the
/// track, home and the rally points.
fn fit_everything(
    record: &FlightRecord<'_>,
    notes: &Annotations,
    route: &[LatLon],
    track: &[LatLon],
) -> Canvas {
    let mission = record.mission;
    let mut all: Vec<LatLon> = route.to_vec();
    for fence in &mission.fences {
        all.extend(fence_ring(&fence.shape));
    }
    for area in &mission.areas {
        all.extend(area.outline.iter().copied());
    }
    all.extend(track.iter().copied());
    all.extend(record.home);
    all.extend(notes.rally.iter().copied());
    all.retain(|p| !unset(*p));
    Canvas::fit(&all)
}

fn fences_and_areas(svg: &mut String, canvas: &Canvas, mission: &Mission) {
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
}

/// The planned route dashed, the flown track solid.
fn route_and_track(svg: &mut String, canvas: &Canvas, route: &[LatLon], track: &[LatLon]) {
    if route.len() >= 2 {
        let _ = writeln!(
            svg,
            r##"<path d="{}" fill="none" stroke="#1565c0" stroke-width="1.5" stroke-dasharray="6 4"/>"##,
            canvas.path(route, false)
        );
    }
    if track.len() >= 2 {
        let _ = writeln!(
            svg,
            r##"<path d="{}" fill="none" stroke="#ef6c00" stroke-width="2"/>"##,
            canvas.path(track, false)
        );
    }
}

/// The waypoints (filled once reached), the rally points and the return
/// point.
fn places(svg: &mut String, canvas: &Canvas, record: &FlightRecord<'_>, notes: &Annotations) {
    let mission = record.mission;
    for waypoint in &mission.waypoints {
        if unset(waypoint.location.lat_lon()) {
            continue;
        }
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
    for rally in &notes.rally {
        let (x, y) = canvas.px(*rally);
        let _ = writeln!(
            svg,
            r##"<circle cx="{x:.1}" cy="{y:.1}" r="5" fill="none" stroke="#6a1b9a" stroke-width="2"/><text x="{:.1}" y="{:.1}">rally</text>"##,
            x + 7.0,
            y + 4.0
        );
    }
    if !unset(mission.return_point.lat_lon()) {
        let (rx, ry) = canvas.px(mission.return_point.lat_lon());
        let _ = writeln!(
            svg,
            r##"<rect x="{:.1}" y="{:.1}" width="10" height="10" fill="#6a1b9a"/><text x="{:.1}" y="{:.1}">return</text>"##,
            rx - 5.0,
            ry - 5.0,
            rx + 8.0,
            ry + 14.0
        );
    }
}

/// A red triangle where each failsafe fired, with who and why.
fn failsafe_markers(svg: &mut String, canvas: &Canvas, notes: &Annotations) {
    for marker in &notes.failsafes {
        let (x, y) = canvas.px(marker.at);
        let _ = writeln!(
            svg,
            r##"<g class="failsafe"><path d="M{:.1},{:.1} L{:.1},{:.1} L{:.1},{:.1} Z" fill="#c62828" stroke="#ffffff"/><text x="{:.1}" y="{:.1}" fill="#c62828" font-weight="bold">{}</text><title>{}</title></g>"##,
            x,
            y - 9.0,
            x - 7.0,
            y + 5.0,
            x + 7.0,
            y + 5.0,
            x + 10.0,
            y + 4.0,
            xml_escape(&marker.label),
            xml_escape(&marker.title())
        );
    }
}

fn legend(svg: &mut String) {
    let entries = [
        ("#2e7d32", "inclusion fence"),
        ("#c62828", "exclusion fence / failsafe"),
        ("#1565c0", "planned route"),
        ("#ef6c00", "flown track"),
    ];
    for (i, (colour, label)) in entries.iter().enumerate() {
        let y = 20.0 + 16.0 * i as f64;
        let _ = writeln!(
            svg,
            r#"<rect x="10" y="{:.1}" width="12" height="4" fill="{colour}"/><text x="28" y="{:.1}">{label}</text>"#,
            y - 4.0,
            y
        );
    }
}

/// North is up: the projection keeps meridians vertical.
fn north_arrow(svg: &mut String) {
    let (x, y) = (SVG_SIZE_PX - 30.0, 20.0);
    let _ = writeln!(
        svg,
        r##"<g id="north-arrow"><path d="M{x:.1},{:.1} L{:.1},{:.1} L{x:.1},{:.1} L{:.1},{:.1} Z" fill="#333333"/><text x="{x:.1}" y="{:.1}" text-anchor="middle" font-weight="bold">N</text></g>"##,
        y + 4.0,
        x + 8.0,
        y + 34.0,
        y + 26.0,
        x - 8.0,
        y + 34.0,
        y + 48.0,
    );
}

/// A bar of a round length, about a quarter of the map's width at most.
fn scale_bar(svg: &mut String, px_per_m: f64) {
    let length_m = nice_length(MAP_WIDTH_PX / 4.0 / px_per_m);
    let length_px = length_m * px_per_m;
    let (x, y) = (SVG_SIZE_PX - SVG_MARGIN_PX - length_px, SVG_SIZE_PX - 20.0);
    let _ = writeln!(
        svg,
        r##"<g id="scale-bar"><path d="M{x:.1},{:.1} L{x:.1},{y:.1} L{:.1},{y:.1} L{:.1},{:.1}" fill="none" stroke="#333333" stroke-width="2"/><text x="{:.1}" y="{:.1}" text-anchor="middle">{}</text></g>"##,
        y - 6.0,
        x + length_px,
        x + length_px,
        y - 6.0,
        x + length_px / 2.0,
        y - 6.0,
        metres_label(length_m)
    );
}

/// Altitude above home and ground speed against time since the first sample,
/// each on its own axis, with a line where each failsafe fired.
fn profile(svg: &mut String, record: &FlightRecord<'_>, notes: &Annotations) {
    let track = record.track;
    let (left, right) = (SVG_MARGIN_PX + 10.0, SVG_SIZE_PX - SVG_MARGIN_PX - 10.0);
    let (top, bottom) = (PROFILE_TOP_PX + 20.0, PROFILE_TOP_PX + PROFILE_HEIGHT_PX);
    let _ = writeln!(
        svg,
        r##"<g id="profile"><rect x="{left:.1}" y="{top:.1}" width="{:.1}" height="{:.1}" fill="#ffffff" stroke="#999999"/>"##,
        right - left,
        bottom - top
    );
    let _ = writeln!(
        svg,
        r##"<text x="{left:.1}" y="{:.1}">profile: <tspan fill="#ef6c00">altitude above home (m)</tspan>, <tspan fill="#1565c0">ground speed (m/s)</tspan> against time (s)</text>"##,
        top - 6.0
    );
    if track.len() < 2 {
        let _ = writeln!(
            svg,
            r#"<text x="{:.1}" y="{:.1}" text-anchor="middle">no track</text></g>"#,
            (left + right) / 2.0,
            (top + bottom) / 2.0
        );
        return;
    }
    let t0 = track[0].t_ms;
    let span_ms = track.last().map_or(1, |p| p.t_ms.saturating_sub(t0)).max(1) as f64;
    let speeds = speeds(track, notes);
    // A tenth of headroom, so neither line runs along the frame.
    let max_alt = track.iter().map(|p| p.alt_rel_m).fold(1.0, f64::max) * 1.1;
    let min_alt = track.iter().map(|p| p.alt_rel_m).fold(0.0, f64::min);
    let max_speed = speeds.iter().copied().fold(1.0, f64::max) * 1.1;
    let x_of = |t_ms: u64| left + (t_ms.saturating_sub(t0) as f64 / span_ms) * (right - left);
    let y_of = |v: f64, lo: f64, hi: f64| bottom - (v - lo) / (hi - lo) * (bottom - top);
    let line = |values: &mut dyn Iterator<Item = (u64, f64)>, lo: f64, hi: f64| {
        let mut d = String::new();
        for (i, (t, v)) in values.enumerate() {
            let _ = write!(
                d,
                "{}{:.1},{:.1} ",
                if i == 0 { "M" } else { "L" },
                x_of(t),
                y_of(v, lo, hi)
            );
        }
        d.trim_end().to_string()
    };
    let alt = line(
        &mut track.iter().map(|p| (p.t_ms, p.alt_rel_m)),
        min_alt,
        max_alt,
    );
    let speed = line(
        &mut track.iter().zip(&speeds).map(|(p, s)| (p.t_ms, *s)),
        0.0,
        max_speed,
    );
    let _ = writeln!(
        svg,
        r##"<path class="altitude" d="{alt}" fill="none" stroke="#ef6c00" stroke-width="1.5"/>"##
    );
    let _ = writeln!(
        svg,
        r##"<path class="speed" d="{speed}" fill="none" stroke="#1565c0" stroke-width="1"/>"##
    );
    for marker in &notes.failsafes {
        let x = x_of(marker.t_ms);
        let _ = writeln!(
            svg,
            r##"<line x1="{x:.1}" y1="{top:.1}" x2="{x:.1}" y2="{bottom:.1}" stroke="#c62828" stroke-dasharray="3 3"><title>{}</title></line>"##,
            xml_escape(&marker.title())
        );
    }
    let _ = writeln!(
        svg,
        r##"<text x="{:.1}" y="{:.1}" fill="#ef6c00" text-anchor="end">{:.0}</text><text x="{:.1}" y="{:.1}" fill="#ef6c00" text-anchor="end">{:.0}</text>"##,
        left - 3.0,
        top + 10.0,
        max_alt,
        left - 3.0,
        bottom,
        min_alt.round() + 0.0
    );
    let _ = writeln!(
        svg,
        r##"<text x="{:.1}" y="{:.1}" fill="#1565c0">{:.1}</text><text x="{:.1}" y="{:.1}" fill="#1565c0">0</text>"##,
        right + 3.0,
        top + 10.0,
        max_speed,
        right + 3.0,
        bottom
    );
    let _ = writeln!(
        svg,
        r#"<text x="{left:.1}" y="{:.1}">0</text><text x="{right:.1}" y="{:.1}" text-anchor="end">{:.0} s</text></g>"#,
        bottom + 14.0,
        bottom + 14.0,
        span_ms / 1000.0
    );
}

fn xml_escape(s: &str) -> String {
    s.replace('&', "&amp;")
        .replace('<', "&lt;")
        .replace('>', "&gt;")
        .replace('"', "&quot;")
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_scale_bar_is_a_round_length() {
        assert_eq!(nice_length(180.0), 100.0);
        assert_eq!(nice_length(260.0), 200.0);
        assert_eq!(nice_length(7.0), 5.0);
        assert_eq!(nice_length(1234.0), 1000.0);
        assert_eq!(metres_label(2000.0), "2 km");
        assert_eq!(metres_label(50.0), "50 m");
    }
}
