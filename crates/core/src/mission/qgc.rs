//! QGroundControl `.plan` files: import, so missions planned in QGC fly
//! unchanged, and export, so a mission can be reviewed and edited in QGC.
//!
//! A plan holds three parts: `mission` (a MAVLink item list), `geoFence`
//! (polygons and circles) and `rallyPoints`. QGC writes positions as
//! `[lat, lon]` (and `[lat, lon, alt]`), the reverse of GeoJSON, and writes a
//! `null` param for NaN. Only simple items with the commands listed below are
//! read; anything else is refused with the item's index and command number
//! rather than dropped, because a silently skipped item changes the flight.
//! Fields this module does not need (`groundStation`, `breachReturn`, ...)
//! are ignored, since QGC adds new ones over its versions.
//!
//! | QGC item                  | mission                                                   |
//! |---------------------------|-----------------------------------------------------------|
//! | NAV_TAKEOFF (22)          | `takeoff_alt_m` (param 7)                                 |
//! | NAV_WAYPOINT (16)         | fly-through waypoint; param 1 = hold, s                   |
//! | NAV_LOITER_TIME (19)      | loiter waypoint; param 1 = hold, s                        |
//! | NAV_LAND (21)             | last waypoint, action land (no position: previous one's)  |
//! | NAV_RETURN_TO_LAUNCH (20) | ends the route                                            |
//! | DO_CHANGE_SPEED (178)     | `speed_m_s` of the next waypoint (types 0 and 1)          |
//! | frame 3 / 0 / 10          | relative / AMSL / terrain altitude                        |
//! | first rally point         | return point (relative altitude)                          |
//! | else plannedHomePosition  | return point, at the take-off altitude above home         |
//!
//! The export gives QGC back what it wrote: a complex item goes back as
//! QGC saved it while the mission still flies the items it generated, so it
//! is edited as a survey again rather than as loose waypoints, and the
//! plan's firmware, vehicle and speeds go back so QGC plans for the same
//! vehicle.
//!
//! Waypoint ids are numbered 1, 2, ... in route order. Fences come in the
//! order polygons, then circles. Problems found by validation are reported at
//! the plan's own paths (`mission.items[4].params[4]`), though fence numbers
//! in reasons (`geofences[1]`) count in that polygons-then-circles order.

use serde_json::{Map, Value, json};

use super::error::{MissionError, MissionErrorKind as K, MissionErrors, PlanImportError as P};
use super::item::{MissionItem, Nav, alt_frame_of, cmd};
use super::json::{as_array, as_number, as_object, type_name};
use super::model::waypoints_of;
use super::model::{Fence, FenceKind, FenceShape, Mission, PlanMeta, PlannedArea, WaypointAction};
use super::structure::{StructureScan, StructureScanError};
use super::validate::{Draft, MissionLimits, Terrain, check_nan_params};
use crate::position::{AltFrame, LatLon, Location};

const CMD_NAV_WAYPOINT: u64 = cmd::NAV_WAYPOINT as u64;
const CMD_NAV_LOITER_TIME: u64 = cmd::NAV_LOITER_TIME as u64;
const CMD_NAV_RETURN_TO_LAUNCH: u64 = cmd::NAV_RETURN_TO_LAUNCH as u64;
const CMD_NAV_LAND: u64 = cmd::NAV_LAND as u64;
const CMD_NAV_TAKEOFF: u64 = cmd::NAV_TAKEOFF as u64;
const CMD_DO_CHANGE_SPEED: u64 = cmd::DO_CHANGE_SPEED as u64;

const FRAME_GLOBAL: u8 = 0;
const FRAME_MISSION: u8 = 2;
const FRAME_GLOBAL_RELATIVE_ALT: u8 = 3;
const FRAME_GLOBAL_TERRAIN_ALT: u8 = 10;
/// `firmwareType` of a PX4 plan (MAV_AUTOPILOT_PX4).
const FIRMWARE_PX4: u64 = 12;
/// `mission.firmwareType` of a plan made for ArduPilot.
const FIRMWARE_ARDUPILOT: u64 = 3;
/// QGC's AltitudeMode for "calculated above terrain" (written as AMSL).
const ALTITUDE_MODE_CALC_ABOVE_TERRAIN: u64 = 3;

/// `firmwareType` written on export: MAV_AUTOPILOT_ARDUPILOTMEGA.
pub const EXPORT_FIRMWARE_TYPE: u64 = 3;
/// `vehicleType` written on export: MAV_TYPE_QUADROTOR.
pub const EXPORT_VEHICLE_TYPE: u64 = 2;

/// Where each part of the mission came from in the plan, to report
/// validation problems at the plan's own paths.
#[derive(Default)]
struct Origins {
    /// Index into the mission's items of the take-off item.
    takeoff_item: Option<usize>,
    /// Per mission item: its path in the plan (complex items' generated
    /// items are under their complex item).
    item_paths: Vec<String>,
    /// Per waypoint: the index of its item.
    waypoint_items: Vec<usize>,
    /// Per fence: its path in the plan.
    fences: Vec<String>,
    return_point: &'static str,
}

/// Reads a QGroundControl plan into a validated mission called `id`.
pub fn import_plan(text: &str, id: &str, limits: &MissionLimits) -> Result<Mission, MissionErrors> {
    let root: Value = serde_json::from_str(text)
        .map_err(|e| MissionErrors(vec![MissionError::new("", K::Syntax(e.to_string()))]))?;
    let mut errors = Vec::new();
    let mut origins = Origins::default();
    let Some(draft) = read_plan(&root, id, limits, &mut origins, &mut errors) else {
        return Err(MissionErrors(errors));
    };
    let mut checked = Vec::new();
    draft.check(limits, &mut checked);
    errors.extend(checked.into_iter().map(|e| origins.translate(e)));
    if errors.is_empty()
        && let Some(mission) = draft.into_mission()
    {
        return Ok(mission);
    }
    Err(MissionErrors(errors))
}

fn read_plan(
    root: &Value,
    id: &str,
    limits: &MissionLimits,
    origins: &mut Origins,
    errors: &mut Vec<MissionError>,
) -> Option<Draft> {
    let top = as_object(root, "", errors)?;
    match top.get("fileType") {
        Some(Value::String(s)) if s == "Plan" => {}
        Some(other) => errors.push(MissionError::new(
            "fileType",
            K::Plan(P::WrongFileType(type_name(other))),
        )),
        None => errors.push(MissionError::new("", K::MissingField("fileType"))),
    }
    check_version(top, "", 1, errors);
    let mission = field(top, "", "mission", errors).and_then(|v| as_object(v, "mission", errors));
    if let Some(mission) = mission {
        check_version(mission, "mission", 2, errors);
    }
    if !errors.is_empty() {
        return None;
    }
    let mission = mission?;
    let whole = |key: &str| mission.get(key).and_then(Value::as_u64);
    let speed = |key: &str| mission.get(key).and_then(Value::as_f64);
    let meta = PlanMeta {
        firmware_type: whole("firmwareType"),
        vehicle_type: whole("vehicleType"),
        cruise_speed_m_s: speed("cruiseSpeed"),
        hover_speed_m_s: speed("hoverSpeed"),
        altitude_mode: whole("globalPlanAltitudeMode"),
    };
    let mut draft = Draft {
        id: Some(id.to_string()),
        plan_meta: Some(meta),
        ..Draft::default()
    };
    let items = field(mission, "mission", "items", errors)
        .and_then(|v| as_array(v, "mission.items", errors));
    let home = mission
        .get("plannedHomePosition")
        .map(|v| read_position(v, "mission.plannedHomePosition", errors));
    let home_amsl_m = home.flatten().map(|[_, _, alt]| alt);
    draft.home_amsl_m = home_amsl_m;
    draft.planned_home = home
        .flatten()
        .map(|[lat, lon, alt]| Location::new(lat, lon, alt, AltFrame::Amsl));
    if let Some(items) = items {
        // The ground's AMSL height, when the configuration declares it flat.
        let ground = home_amsl_m.filter(|_| limits.terrain == Terrain::Flat);
        read_items(items, ground, &mut draft, origins, errors);
        if meta.firmware_type != Some(FIRMWARE_PX4) {
            for (it, path) in draft.items.iter().zip(&origins.item_paths) {
                check_nan_params(path, it, errors);
            }
        }
        let takeoff = draft
            .items
            .iter()
            .position(|i| matches!(i.nav(), Some(Nav::Takeoff | Nav::VtolTakeoff)));
        match takeoff {
            Some(k) => {
                origins.takeoff_item = Some(k);
                let it = &draft.items[k];
                draft.takeoff_alt_m = match alt_frame_of(it.frame) {
                    Some(AltFrame::Amsl) => home_amsl_m.map(|h| it.params[6] - h),
                    _ => Some(it.params[6]),
                };
            }
            None => errors.push(MissionError::new("mission.items", K::Plan(P::NoTakeoff))),
        }
        let waypoints = waypoints_of(&draft.items);
        origins.waypoint_items = waypoints.iter().map(|w| w.id as usize - 1).collect();
        draft.waypoints = Some(waypoints.into_iter().map(Some).collect());
    }
    if let Some(fence) = top.get("geoFence") {
        draft.fences = read_fences(fence, origins, errors);
    }
    let rally = top
        .get("rallyPoints")
        .and_then(|v| as_object(v, "rallyPoints", errors));
    let first_rally = rally.and_then(|r| r.get("points")).and_then(|points| {
        let points = as_array(points, "rallyPoints.points", errors)?;
        points
            .first()
            .map(|p| read_position(p, "rallyPoints.points[0]", errors))
    });
    draft.return_point = match (first_rally, home) {
        (Some(rally), _) => {
            origins.return_point = "rallyPoints.points[0]";
            let [lat_deg, lon_deg, alt_m] = rally?;
            Some(Location {
                lat_deg,
                lon_deg,
                alt_m,
                frame: AltFrame::Relative,
            })
        }
        (None, Some(home)) => {
            origins.return_point = "mission.plannedHomePosition";
            let [lat_deg, lon_deg, _amsl_m] = home?;
            draft.takeoff_alt_m.map(|alt_m| Location {
                lat_deg,
                lon_deg,
                alt_m,
                frame: AltFrame::Relative,
            })
        }
        (None, None) => {
            errors.push(MissionError::new("", K::Plan(P::NoReturnPoint)));
            None
        }
    };
    Some(draft)
}

fn field<'a>(
    obj: &'a Map<String, Value>,
    path: &str,
    key: &'static str,
    errors: &mut Vec<MissionError>,
) -> Option<&'a Value> {
    let v = obj.get(key);
    if v.is_none() {
        errors.push(MissionError::new(path, K::MissingField(key)));
    }
    v
}

fn check_version(
    obj: &Map<String, Value>,
    path: &str,
    supported: u32,
    errors: &mut Vec<MissionError>,
) {
    let version_path = if path.is_empty() {
        "version".to_string()
    } else {
        format!("{path}.version")
    };
    match obj.get("version") {
        Some(v) if v.as_u64() == Some(u64::from(supported)) => {}
        Some(other) => errors.push(MissionError::new(
            version_path,
            K::UnsupportedVersion {
                found: type_name(other),
                supported,
            },
        )),
        None => errors.push(MissionError::new(path, K::MissingField("version"))),
    }
}

/// `[lat, lon]` or `[lat, lon, alt]`; a missing altitude reads as 0.
fn read_position(v: &Value, path: &str, errors: &mut Vec<MissionError>) -> Option<[f64; 3]> {
    let items = as_array(v, path, errors)?;
    if !(2..=3).contains(&items.len()) {
        errors.push(MissionError::new(
            path,
            K::WrongType {
                expected: "[lat, lon] or [lat, lon, alt]",
                found: type_name(v),
            },
        ));
        return None;
    }
    let lat = as_number(&items[0], &format!("{path}[0]"), errors);
    let lon = as_number(&items[1], &format!("{path}[1]"), errors);
    let alt = items
        .get(2)
        .map_or(Some(0.0), |a| as_number(a, &format!("{path}[2]"), errors));
    Some([lat?, lon?, alt?])
}

/// Params as numbers, `null` read as NaN.
fn read_params(v: Option<&Value>, path: &str, errors: &mut Vec<MissionError>) -> Option<[f64; 7]> {
    let bad = |errors: &mut Vec<MissionError>, found: String| {
        errors.push(MissionError::new(
            format!("{path}.params"),
            K::Plan(P::BadParams(found)),
        ));
        None
    };
    let Some(Value::Array(items)) = v else {
        return bad(errors, v.map_or("nothing".to_string(), type_name));
    };
    if items.len() != 7 {
        return bad(errors, format!("{} values", items.len()));
    }
    let mut params = [f64::NAN; 7];
    for (slot, item) in params.iter_mut().zip(items) {
        match item {
            Value::Null => {}
            Value::Number(n) => *slot = n.as_f64().unwrap_or(f64::NAN),
            other => return bad(errors, type_name(other)),
        }
    }
    Some(params)
}

/// Reads every item of the plan as planned, complex items expanded into the
/// items QGC generated for them.
fn read_items(
    items: &[Value],
    ground: Option<f64>,
    draft: &mut Draft,
    origins: &mut Origins,
    errors: &mut Vec<MissionError>,
) {
    // QGC's DO_JUMP names its target by doJumpId; on the wire it is the
    // target's item number. Top-level simple items are the jump targets.
    let mut jump_ids: Vec<(u64, usize)> = Vec::new();
    for (k, item) in items.iter().enumerate() {
        let path = format!("mission.items[{k}]");
        let Some(obj) = as_object(item, &path, errors) else {
            continue;
        };
        match obj.get("type") {
            Some(Value::String(t)) if t == "SimpleItem" => {
                if let Some(id) = obj.get("doJumpId").and_then(Value::as_u64) {
                    jump_ids.push((id, draft.items.len()));
                }
                if let Some(it) = read_simple(obj, &path, ground, errors) {
                    draft.items.push(it);
                    origins.item_paths.push(path);
                }
            }
            Some(Value::String(t)) if t == "ComplexItem" => {
                read_complex(obj, &path, ground, draft, origins, errors);
            }
            Some(Value::String(t)) => {
                errors.push(MissionError::new(
                    &path,
                    K::Plan(P::UnsupportedItemType(t.clone())),
                ));
            }
            other => {
                let found = other.map_or("nothing".to_string(), type_name);
                errors.push(MissionError::new(
                    format!("{path}.type"),
                    K::WrongType {
                        expected: "\"SimpleItem\" or \"ComplexItem\"",
                        found,
                    },
                ));
            }
        }
    }
    // A target no item has is left as written, for validation to refuse.
    for it in draft.items.iter_mut() {
        if it.command != cmd::DO_JUMP || !it.params[0].is_finite() {
            continue;
        }
        let target = it.params[0];
        if let Some(&(_, index)) = jump_ids.iter().find(|(id, _)| *id as f64 == target) {
            it.params[0] = (index + 1) as f64;
        }
    }
}

/// A `SimpleItem`: command, frame, params (`null` is NaN), autoContinue.
fn read_simple(
    obj: &Map<String, Value>,
    path: &str,
    ground: Option<f64>,
    errors: &mut Vec<MissionError>,
) -> Option<MissionItem> {
    let command = match obj.get("command").and_then(Value::as_u64) {
        Some(c) => u16::try_from(c).ok().or_else(|| {
            errors.push(MissionError::new(
                format!("{path}.command"),
                K::Plan(P::UnsupportedCommand { command: c }),
            ));
            None
        }),
        None => {
            let found = obj.get("command").map_or("nothing".to_string(), type_name);
            errors.push(MissionError::new(
                format!("{path}.command"),
                K::WrongType {
                    expected: "a command number",
                    found,
                },
            ));
            None
        }
    };
    let frame = match obj.get("frame").and_then(Value::as_u64) {
        Some(f) => match u8::try_from(f) {
            Ok(f)
                if matches!(
                    f,
                    FRAME_GLOBAL
                        | FRAME_MISSION
                        | FRAME_GLOBAL_RELATIVE_ALT
                        | FRAME_GLOBAL_TERRAIN_ALT
                ) =>
            {
                Some(f)
            }
            _ => {
                errors.push(MissionError::new(
                    format!("{path}.frame"),
                    K::Plan(P::UnsupportedFrame { frame: f }),
                ));
                None
            }
        },
        None => {
            let found = obj.get("frame").map_or("nothing".to_string(), type_name);
            errors.push(MissionError::new(
                format!("{path}.frame"),
                K::WrongType {
                    expected: "a frame number",
                    found,
                },
            ));
            None
        }
    };
    let autocontinue = match obj.get("autoContinue") {
        None => true,
        Some(Value::Bool(b)) => *b,
        Some(other) => {
            errors.push(MissionError::new(
                format!("{path}.autoContinue"),
                K::WrongType {
                    expected: "true or false",
                    found: type_name(other),
                },
            ));
            true
        }
    };
    let mut params = read_params(obj.get("params"), path, errors);
    // AltitudeMode 3: QGC computes the AMSL altitude (param 7) from its
    // terrain data and the height above ground (`Altitude`); null means it
    // had none. With the ground known, mxd computes it the same way.
    if obj.get("AltitudeMode").and_then(Value::as_u64) == Some(ALTITUDE_MODE_CALC_ABOVE_TERRAIN)
        && let Some(p) = params.as_mut()
        && p[6].is_nan()
    {
        let above_ground = obj.get("Altitude").and_then(Value::as_f64);
        match (ground, above_ground) {
            (Some(ground), Some(above)) => p[6] = ground + above,
            _ => {
                errors.push(MissionError::new(
                    format!("{path}.params[6]"),
                    K::Plan(P::TerrainAltitudeNotComputed),
                ));
                return None;
            }
        }
    }
    Some(MissionItem {
        command: command?,
        frame: frame?,
        params: params?,
        autocontinue,
    })
}

/// A `ComplexItem` (survey, corridor or structure scan): the items QGC
/// generated (`TransectStyleComplexItem.Items`) and the area for the report.
fn read_complex(
    obj: &Map<String, Value>,
    path: &str,
    ground: Option<f64>,
    draft: &mut Draft,
    origins: &mut Origins,
    errors: &mut Vec<MissionError>,
) {
    let kind = obj
        .get("complexItemType")
        .and_then(Value::as_str)
        .unwrap_or("")
        .to_string();
    if !matches!(kind.as_str(), "survey" | "CorridorScan" | "StructureScan") {
        errors.push(MissionError::new(
            path,
            K::Plan(P::UnsupportedItemType(format!("ComplexItem/{kind}"))),
        ));
        return;
    }
    let outline_key = if kind == "CorridorScan" {
        "polyline"
    } else {
        "polygon"
    };
    let before = errors.len();
    let mut outline = Vec::new();
    if let Some(points) = obj.get(outline_key).and_then(Value::as_array) {
        for (i, p) in points.iter().enumerate() {
            if let Some([lat, lon, _]) =
                read_position(p, &format!("{path}.{outline_key}[{i}]"), errors)
            {
                outline.push(LatLon::new(lat, lon));
            }
        }
    }
    let generated = if kind == "StructureScan" {
        if errors.len() > before {
            return;
        }
        match structure_items(obj, &outline, draft.plan_meta) {
            Ok(items) => items
                .into_iter()
                .enumerate()
                .map(|(j, it)| (it, format!("{path}.generated[{j}]")))
                .collect(),
            Err(e) => {
                errors.push(MissionError::new(path, K::Plan(P::StructureScan(e))));
                return;
            }
        }
    } else {
        let items = obj
            .get("TransectStyleComplexItem")
            .and_then(Value::as_object)
            .and_then(|t| t.get("Items"))
            .and_then(Value::as_array);
        let Some(items) = items.filter(|g| !g.is_empty()) else {
            errors.push(MissionError::new(
                path,
                K::Plan(P::ComplexWithoutItems(kind)),
            ));
            return;
        };
        read_generated(items, path, ground, errors)
    };
    let first_item = draft.items.len();
    for (it, item_path) in generated {
        draft.items.push(it);
        origins.item_paths.push(item_path);
    }
    draft.areas.push(PlannedArea {
        kind,
        outline,
        first_item,
        item_count: draft.items.len() - first_item,
        plan_item: Value::Object(obj.clone()),
    });
}

/// The items a structure scan flies, built as QGC builds them (QGC saves
/// none; `mission::structure`), for the autopilot the plan was made for.
fn structure_items(
    obj: &Map<String, Value>,
    outline: &[LatLon],
    meta: Option<PlanMeta>,
) -> Result<Vec<MissionItem>, StructureScanError> {
    let ardupilot = meta.and_then(|m| m.firmware_type) == Some(FIRMWARE_ARDUPILOT);
    StructureScan::read(obj, outline.to_vec())?.items(ardupilot)
}

/// A complex item's generated items (`TransectStyleComplexItem.Items`),
/// each with its path in the plan.
fn read_generated(
    generated: &[Value],
    path: &str,
    ground: Option<f64>,
    errors: &mut Vec<MissionError>,
) -> Vec<(MissionItem, String)> {
    let mut items = Vec::new();
    for (j, item) in generated.iter().enumerate() {
        let item_path = format!("{path}.TransectStyleComplexItem.Items[{j}]");
        let Some(inner) = as_object(item, &item_path, errors) else {
            continue;
        };
        if let Some(it) = read_simple(inner, &item_path, ground, errors) {
            items.push((it, item_path));
        }
    }
    items
}

fn read_fences(
    v: &Value,
    origins: &mut Origins,
    errors: &mut Vec<MissionError>,
) -> Vec<Option<Fence>> {
    let Some(fence) = as_object(v, "geoFence", errors) else {
        return vec![None];
    };
    check_version(fence, "geoFence", 2, errors);
    let mut fences = Vec::new();
    let kind_of = |obj: &Map<String, Value>, path: &str, errors: &mut Vec<MissionError>| match obj
        .get("inclusion")
    {
        Some(Value::Bool(true)) => Some(FenceKind::Inclusion),
        Some(Value::Bool(false)) => Some(FenceKind::Exclusion),
        other => {
            let found = other.map_or("nothing".to_string(), type_name);
            errors.push(MissionError::new(
                format!("{path}.inclusion"),
                K::WrongType {
                    expected: "true or false",
                    found,
                },
            ));
            None
        }
    };
    if let Some(polygons) = fence
        .get("polygons")
        .and_then(|p| as_array(p, "geoFence.polygons", errors))
    {
        for (j, item) in polygons.iter().enumerate() {
            let path = format!("geoFence.polygons[{j}]");
            origins.fences.push(path.clone());
            let fence = (|| {
                let obj = as_object(item, &path, errors)?;
                let kind = kind_of(obj, &path, errors);
                let ring_path = format!("{path}.polygon");
                let ring = field(obj, &path, "polygon", errors)
                    .and_then(|r| as_array(r, &ring_path, errors));
                let mut vertices = Vec::new();
                let mut ok = true;
                for (i, vertex) in ring?.iter().enumerate() {
                    match read_position(vertex, &format!("{ring_path}[{i}]"), errors) {
                        Some([lat, lon, _]) => vertices.push(LatLon::new(lat, lon)),
                        None => ok = false,
                    }
                }
                if vertices.len() > 3 && vertices.first() == vertices.last() {
                    vertices.pop();
                }
                ok.then_some(Fence {
                    kind: kind?,
                    shape: FenceShape::Polygon { vertices },
                })
            })();
            fences.push(fence);
        }
    }
    if let Some(circles) = fence
        .get("circles")
        .and_then(|c| as_array(c, "geoFence.circles", errors))
    {
        for (j, item) in circles.iter().enumerate() {
            let path = format!("geoFence.circles[{j}]");
            origins.fences.push(path.clone());
            let fence = (|| {
                let obj = as_object(item, &path, errors)?;
                let kind = kind_of(obj, &path, errors);
                let circle_path = format!("{path}.circle");
                let circle = field(obj, &path, "circle", errors)
                    .and_then(|c| as_object(c, &circle_path, errors))?;
                let center = field(circle, &circle_path, "center", errors)
                    .and_then(|c| read_position(c, &format!("{circle_path}.center"), errors));
                let radius_m = field(circle, &circle_path, "radius", errors)
                    .and_then(|r| as_number(r, &format!("{circle_path}.radius"), errors));
                let [lat, lon, _] = center?;
                Some(Fence {
                    kind: kind?,
                    shape: FenceShape::Circle {
                        center: LatLon::new(lat, lon),
                        radius_m: radius_m?,
                    },
                })
            })();
            fences.push(fence);
        }
    }
    fences
}

impl Origins {
    /// Rewrites a validation problem's paths from the mission's names to the plan's.
    fn translate(&self, mut e: MissionError) -> MissionError {
        e.path = self.translate_path(&e.path);
        match &mut e.reason {
            K::LegLeavesInclusion { from, .. } | K::LegCrossesExclusion { from, .. } => {
                *from = self.translate_path(from)
            }
            _ => {}
        }
        e
    }

    fn translate_path(&self, path: &str) -> String {
        let (head, rest) = path.split_once('.').map_or((path, ""), |(h, r)| (h, r));
        let indexed = |prefix: &str| {
            head.strip_prefix(prefix)
                .and_then(|s| s.strip_suffix(']'))
                .and_then(|s| s.parse::<usize>().ok())
        };
        if let Some(i) = indexed("waypoints[")
            && let Some(item) = self
                .waypoint_items
                .get(i)
                .and_then(|k| self.item_paths.get(*k))
        {
            return match rest {
                "lat" => format!("{item}.params[4]"),
                "lon" => format!("{item}.params[5]"),
                "alt_m" => format!("{item}.params[6]"),
                "hold_s" => format!("{item}.params[0]"),
                _ => item.clone(),
            };
        }
        if let Some(k) = indexed("items[")
            && let Some(item) = self.item_paths.get(k)
        {
            return if rest.is_empty() {
                item.clone()
            } else {
                format!("{item}.{rest}")
            };
        }
        if let Some(i) = indexed("geofences[")
            && let Some(fence) = self.fences.get(i)
        {
            let rest = match rest {
                "circle.lat" => ".circle.center[0]".to_string(),
                "circle.lon" => ".circle.center[1]".to_string(),
                "circle.radius_m" => ".circle.radius".to_string(),
                "" => String::new(),
                other => format!(".{other}"),
            };
            return format!("{fence}{rest}");
        }
        match (head, rest) {
            ("waypoints" | "items", _) => "mission.items".to_string(),
            ("takeoff_alt_m", _) => self
                .takeoff_item
                .and_then(|k| self.item_paths.get(k))
                .map_or("mission.items".to_string(), |p| format!("{p}.params[6]")),
            ("return_point", field) if !self.return_point.is_empty() => {
                let index = match field {
                    "lat" => "[0]",
                    "lon" => "[1]",
                    "alt_m" if self.return_point.starts_with("rally") => "[2]",
                    _ => "",
                };
                format!("{}{index}", self.return_point)
            }
            ("id", _) => "(mission id)".to_string(),
            _ => path.to_string(),
        }
    }
}

fn simple_item(
    do_jump_id: usize,
    command: u64,
    frame: u8,
    params: [Value; 7],
    alt_mode: Option<(f64, u8)>,
) -> Value {
    let mut item = json!({
        "type": "SimpleItem",
        "autoContinue": true,
        "command": command,
        "doJumpId": do_jump_id,
        "frame": frame,
        "params": params,
    });
    if let (Some((altitude, mode)), Value::Object(map)) = (alt_mode, &mut item) {
        map.insert("AMSLAltAboveTerrain".to_string(), Value::Null);
        map.insert("Altitude".to_string(), json!(altitude));
        map.insert("AltitudeMode".to_string(), json!(mode));
    }
    item
}

/// `x` as a param: NaN (which JSON cannot carry) becomes `null`, as in QGC.
fn param(x: f64) -> Value {
    if x.is_finite() { json!(x) } else { Value::Null }
}

fn located(l: &Location) -> (u8, Option<(f64, u8)>) {
    match l.frame {
        AltFrame::Relative => (FRAME_GLOBAL_RELATIVE_ALT, Some((l.alt_m, 1))),
        AltFrame::Amsl => (FRAME_GLOBAL, Some((l.alt_m, 2))),
        AltFrame::Terrain => (FRAME_GLOBAL_TERRAIN_ALT, Some((l.alt_m, 4))),
    }
}

/// The mission as a QGroundControl plan that [`import_plan`] reads back into
/// the same mission (given the same id), as long as its return point is in
/// the relative frame, its waypoint ids are 1, 2, ... and its polygons come
/// before its circles. A mission imported from a plan keeps that plan's
/// firmware, vehicle, speeds and altitude mode; any other is marked
/// ArduPilot / quadrotor ([`EXPORT_FIRMWARE_TYPE`], [`EXPORT_VEHICLE_TYPE`]).
/// The planned home is the return point at 0 m AMSL, since the mission does
/// not know the ground height.
pub fn export_plan(m: &Mission) -> String {
    if m.is_planned() {
        return export_planned(m);
    }
    let rp = &m.return_point;
    let mut items = Vec::new();
    items.push(simple_item(
        1,
        CMD_NAV_TAKEOFF,
        FRAME_GLOBAL_RELATIVE_ALT,
        [
            json!(0),
            json!(0),
            json!(0),
            Value::Null,
            param(rp.lat_deg),
            param(rp.lon_deg),
            param(m.takeoff_alt_m),
        ],
        Some((m.takeoff_alt_m, 1)),
    ));
    for wp in &m.waypoints {
        if let Some(speed_m_s) = wp.speed_m_s {
            let id = items.len() + 1;
            items.push(simple_item(
                id,
                CMD_DO_CHANGE_SPEED,
                FRAME_MISSION,
                [
                    json!(1),
                    param(speed_m_s),
                    json!(-1),
                    json!(0),
                    json!(0),
                    json!(0),
                    json!(0),
                ],
                None,
            ));
        }
        let command = match wp.action {
            WaypointAction::FlyThrough => CMD_NAV_WAYPOINT,
            WaypointAction::Loiter => CMD_NAV_LOITER_TIME,
            WaypointAction::Land => CMD_NAV_LAND,
        };
        let (frame, alt_mode) = located(&wp.location);
        let l = &wp.location;
        let id = items.len() + 1;
        items.push(simple_item(
            id,
            command,
            frame,
            [
                param(wp.hold.as_secs_f64()),
                json!(0),
                json!(0),
                // ArduPilot takes a null yaw only on waypoints and landings.
                if command == CMD_NAV_LOITER_TIME {
                    json!(0)
                } else {
                    Value::Null
                },
                param(l.lat_deg),
                param(l.lon_deg),
                param(l.alt_m),
            ],
            alt_mode,
        ));
    }
    if m.waypoints
        .last()
        .is_none_or(|wp| wp.action != WaypointAction::Land)
    {
        let id = items.len() + 1;
        items.push(simple_item(
            id,
            CMD_NAV_RETURN_TO_LAUNCH,
            FRAME_MISSION,
            std::array::from_fn(|_| json!(0)),
            None,
        ));
    }
    let (polygons, circles) = fences_json(&m.fences);
    let cruise_speed = m
        .waypoints
        .iter()
        .find_map(|wp| wp.speed_m_s)
        .unwrap_or(15.0);
    let defaults = PlanMeta {
        firmware_type: Some(EXPORT_FIRMWARE_TYPE),
        vehicle_type: Some(EXPORT_VEHICLE_TYPE),
        cruise_speed_m_s: Some(cruise_speed),
        hover_speed_m_s: Some(cruise_speed),
        altitude_mode: Some(1),
    };
    let home = [param(rp.lat_deg), param(rp.lon_deg), json!(0)];
    let rally = vec![json!([
        param(rp.lat_deg),
        param(rp.lon_deg),
        param(rp.alt_m)
    ])];
    plan_text(m, defaults, items, home, (polygons, circles), rally)
}

/// A planned mission as a plan: its items as planned (see
/// [`planned_items`]), the fences, the planned home and, when it is not the
/// planned home, the return point as the only rally point.
fn export_planned(m: &Mission) -> String {
    let rp = &m.return_point;
    let home = m
        .planned_home
        .unwrap_or(Location::new(rp.lat_deg, rp.lon_deg, 0.0, AltFrame::Amsl));
    let return_is_home = m.planned_home.is_some()
        && rp.frame == AltFrame::Relative
        && rp.lat_lon() == home.lat_lon()
        && rp.alt_m == m.takeoff_alt_m;
    let rally: Vec<Value> = if return_is_home {
        Vec::new()
    } else {
        vec![json!([
            param(rp.lat_deg),
            param(rp.lon_deg),
            param(rp.alt_m)
        ])]
    };
    let defaults = PlanMeta {
        firmware_type: Some(EXPORT_FIRMWARE_TYPE),
        vehicle_type: Some(EXPORT_VEHICLE_TYPE),
        cruise_speed_m_s: Some(15.0),
        hover_speed_m_s: Some(5.0),
        altitude_mode: Some(0),
    };
    let home = [param(home.lat_deg), param(home.lon_deg), param(home.alt_m)];
    let fences = fences_json(&m.fences);
    plan_text(m, defaults, planned_items(m), home, fences, rally)
}

/// The plan's text. Its plan-level fields are the ones the mission was
/// imported with (a field that plan lacked stays out, except `firmwareType`,
/// which QGC requires), else `defaults`.
fn plan_text(
    m: &Mission,
    defaults: PlanMeta,
    items: Vec<Value>,
    home: [Value; 3],
    (polygons, circles): (Vec<Value>, Vec<Value>),
    rally: Vec<Value>,
) -> String {
    let meta = m.plan_meta.unwrap_or(defaults);
    let mut mission = Map::new();
    let mut put = |key: &str, v: Option<Value>| {
        if let Some(v) = v {
            mission.insert(key.to_string(), v);
        }
    };
    let firmware_type = meta.firmware_type.or(defaults.firmware_type);
    put("firmwareType", firmware_type.map(|t| json!(t)));
    put("vehicleType", meta.vehicle_type.map(|t| json!(t)));
    put("cruiseSpeed", meta.cruise_speed_m_s.map(param));
    put("hoverSpeed", meta.hover_speed_m_s.map(param));
    put(
        "globalPlanAltitudeMode",
        meta.altitude_mode.map(|a| json!(a)),
    );
    put("items", Some(Value::Array(items)));
    put("plannedHomePosition", Some(json!(home)));
    put("version", Some(json!(2)));
    let plan = json!({
        "fileType": "Plan",
        "geoFence": { "circles": circles, "polygons": polygons, "version": 2 },
        "groundStation": "QGroundControl",
        "mission": mission,
        "rallyPoints": { "points": rally, "version": 2 },
        "version": 1,
    });
    let mut text = serde_json::to_string_pretty(&plan).unwrap_or_default();
    text.push('\n');
    text
}

/// A planned mission's `mission.items`. A complex item whose generated items
/// the mission still flies, unchanged and in their place, is written back as
/// the plan had it, so QGC edits it as a survey (or corridor) again. Its
/// generated items take a sequence number each, as in QGC, so the
/// items after it keep `doJumpId` = item number.
///
/// A complex item falls back to one `SimpleItem` per item it covers when
/// those items are no longer the ones it generated (an in-flight patch
/// changed them: its survey settings no longer describe what was flown), or
/// when a DO_JUMP jumps into them (QGC resolves jumps to simple items only).
/// Every other item is a `SimpleItem` with QGC's altitude fields when it has
/// a position.
fn planned_items(m: &Mission) -> Vec<Value> {
    let ground = m.planned_home.map(|h| h.alt_m);
    let mut items = Vec::new();
    let mut k = 0;
    while let Some(it) = m.items.get(k) {
        let intact = m
            .areas
            .iter()
            .find(|a| a.first_item == k && flies_as_generated(m, a, ground));
        match intact {
            Some(area) => {
                items.push(renumbered(&area.plan_item, k));
                k += area.item_count;
            }
            None => {
                items.push(planned_simple_item(k, it));
                k += 1;
            }
        }
    }
    items
}

/// Whether the mission's items in `area`'s range are the ones its complex
/// item generates, read as the import reads them, and no DO_JUMP targets one
/// of them. The ground is the planned home's height: a null AltitudeMode 3
/// altitude only imports with the ground declared flat there.
fn flies_as_generated(m: &Mission, area: &PlannedArea, ground: Option<f64>) -> bool {
    let range = area.first_item..area.first_item + area.item_count;
    let Some(flown) = m.items.get(range.clone()) else {
        return false;
    };
    let jumped_into = m
        .items
        .iter()
        .any(|it| it.jump_target().is_some_and(|t| range.contains(&t)));
    let regenerated = if area.kind == "StructureScan" {
        let Some(obj) = area.plan_item.as_object() else {
            return false;
        };
        match structure_items(obj, &area.outline, m.plan_meta) {
            Ok(items) => items,
            Err(_) => return false,
        }
    } else {
        let Some(generated) = area
            .plan_item
            .get("TransectStyleComplexItem")
            .and_then(|t| t.get("Items"))
            .and_then(Value::as_array)
        else {
            return false;
        };
        let mut errors = Vec::new();
        let items = read_generated(generated, "", ground, &mut errors);
        if !errors.is_empty() {
            return false;
        }
        items.into_iter().map(|(it, _)| it).collect()
    };
    !flown.is_empty() && !jumped_into && regenerated.as_slice() == flown
}

/// The complex item `plan_item` starting at item `first` (0-based): its
/// generated items' `doJumpId`s are their item numbers, as QGC saves them.
fn renumbered(plan_item: &Value, first: usize) -> Value {
    let mut item = plan_item.clone();
    if let Some(generated) = item
        .get_mut("TransectStyleComplexItem")
        .and_then(|t| t.get_mut("Items"))
        .and_then(Value::as_array_mut)
    {
        for (j, g) in generated.iter_mut().enumerate() {
            if let Some(id) = g.get_mut("doJumpId") {
                *id = json!(first + j + 1);
            }
        }
    }
    item
}

/// Item `k` (0-based) as a `SimpleItem`, `doJumpId` its item number.
fn planned_simple_item(k: usize, it: &MissionItem) -> Value {
    let alt_mode = it.has_position().then(|| match alt_frame_of(it.frame) {
        Some(AltFrame::Amsl) => Some((it.params[6], 2)),
        Some(AltFrame::Relative) => Some((it.params[6], 1)),
        Some(AltFrame::Terrain) => Some((it.params[6], 4)),
        None => None,
    });
    let mut item = simple_item(
        k + 1,
        u64::from(it.command),
        it.frame,
        it.params.map(param),
        alt_mode.flatten(),
    );
    if let Value::Object(map) = &mut item {
        map.insert("autoContinue".to_string(), json!(it.autocontinue));
    }
    item
}

fn fences_json(fences: &[Fence]) -> (Vec<Value>, Vec<Value>) {
    let mut polygons = Vec::new();
    let mut circles = Vec::new();
    for f in fences {
        let inclusion = f.kind == FenceKind::Inclusion;
        match &f.shape {
            FenceShape::Polygon { vertices } => polygons.push(json!({
                "inclusion": inclusion,
                "polygon": vertices.iter().map(|v| [param(v.lat_deg), param(v.lon_deg)]).collect::<Vec<_>>(),
                "version": 1,
            })),
            FenceShape::Circle { center, radius_m } => circles.push(json!({
                "circle": { "center": [param(center.lat_deg), param(center.lon_deg)], "radius": param(*radius_m) },
                "inclusion": inclusion,
                "version": 1,
            })),
        }
    }
    (polygons, circles)
}
