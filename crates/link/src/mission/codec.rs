//! `PlanItem`s, fences and rally points to MISSION_ITEM_INT and back, and
//! plan indices to wire seqs. The autopilot quirks live here: ArduPilot
//! keeps HOME at seq 0 (added on upload, stripped on download, offset on
//! every index), PX4 does not and reads 0, 0 as null island.

// The float frames (MAV_FRAME_GLOBAL and kin) are deprecated in the dialect,
// but the autopilots still read and send them.
#![allow(deprecated)]

use std::time::Duration;

use mavlink::dialects::ardupilotmega::{MISSION_ITEM_INT_DATA, MavCmd, MavFrame};
use mxd_core::mission::item::MissionItem;
use mxd_core::mission::model::{Fence, FenceKind, FenceShape};
use mxd_core::mission::plan::{PlanItem, SpeedKind};
use mxd_core::position::{AltFrame, LatLon, Location};
use mxd_core::telemetry::AutopilotKind;

use super::{MissionError, MissionKind};

// ---------------------------------------------------------------------------
// Plan index <-> wire seq

/// Where plan items sit in the vehicle's mission list.
#[derive(Copy, Clone, Debug, PartialEq, Eq)]
pub struct SeqMap {
    /// 1 on ArduPilot (HOME at seq 0), 0 on PX4.
    pub home_offset: u16,
}

impl SeqMap {
    pub fn for_autopilot(autopilot: AutopilotKind) -> SeqMap {
        SeqMap {
            home_offset: u16::from(autopilot == AutopilotKind::ArduPilot),
        }
    }

    pub fn to_wire(self, plan_index: u16) -> u16 {
        plan_index.saturating_add(self.home_offset)
    }

    /// `None` for ArduPilot's HOME item.
    pub fn to_plan(self, seq: u16) -> Option<u16> {
        seq.checked_sub(self.home_offset)
    }
}

// ---------------------------------------------------------------------------
// PlanItem <-> MISSION_ITEM_INT

fn deg_e7(deg: f64) -> i32 {
    (deg * 1e7).round() as i32
}

fn e7_deg(v: i32) -> f64 {
    f64::from(v) / 1e7
}

#[allow(deprecated)]
fn wire_frame(frame: AltFrame) -> MavFrame {
    match frame {
        AltFrame::Relative => MavFrame::MAV_FRAME_GLOBAL_RELATIVE_ALT_INT,
        AltFrame::Amsl => MavFrame::MAV_FRAME_GLOBAL_INT,
        AltFrame::Terrain => MavFrame::MAV_FRAME_GLOBAL_TERRAIN_ALT_INT,
    }
}

#[allow(deprecated)]
fn alt_frame(frame: MavFrame) -> Option<AltFrame> {
    match frame {
        MavFrame::MAV_FRAME_GLOBAL_RELATIVE_ALT_INT | MavFrame::MAV_FRAME_GLOBAL_RELATIVE_ALT => {
            Some(AltFrame::Relative)
        }
        MavFrame::MAV_FRAME_GLOBAL_INT | MavFrame::MAV_FRAME_GLOBAL => Some(AltFrame::Amsl),
        MavFrame::MAV_FRAME_GLOBAL_TERRAIN_ALT_INT | MavFrame::MAV_FRAME_GLOBAL_TERRAIN_ALT => {
            Some(AltFrame::Terrain)
        }
        _ => None,
    }
}

fn item(
    command: MavCmd,
    frame: MavFrame,
    params: [f32; 4],
    x: i32,
    y: i32,
    z: f32,
) -> MISSION_ITEM_INT_DATA {
    MISSION_ITEM_INT_DATA {
        param1: params[0],
        param2: params[1],
        param3: params[2],
        param4: params[3],
        x,
        y,
        z,
        command,
        frame,
        autocontinue: 1,
        ..MISSION_ITEM_INT_DATA::default()
    }
}

fn located(command: MavCmd, params: [f32; 4], loc: &Location) -> MISSION_ITEM_INT_DATA {
    item(
        command,
        wire_frame(loc.frame),
        params,
        deg_e7(loc.lat_deg),
        deg_e7(loc.lon_deg),
        loc.alt_m as f32,
    )
}

fn first_location(items: &[PlanItem]) -> Option<Location> {
    items.iter().find_map(|i| match i {
        PlanItem::Waypoint { location, .. }
        | PlanItem::LoiterTime { location, .. }
        | PlanItem::Land { location } => Some(*location),
        PlanItem::Planned { item, .. } if item.is_navigation() => item.location(),
        _ => None,
    })
}

/// A planned item on the wire, as planned: its command and params, its
/// frame (a global frame as its `_INT` twin, which is what MISSION_ITEM_INT
/// carries; frame MISSION for a command the autopilot keeps no position
/// for, `stored::stores_position`, since PX4 refuses a DO item in a global
/// frame and ArduPilot ignores its frame), its position in 1e-7 degrees,
/// its autocontinue flag. A null
/// (NaN) latitude or longitude is "here" and goes out as 0. PX4 counts a
/// DO_JUMP's target from 0 (it has no home item), ArduPilot from 1 like the plan.
fn planned_item(
    index: usize,
    it: &MissionItem,
    autopilot: AutopilotKind,
) -> Result<MISSION_ITEM_INT_DATA, MissionError> {
    use num_traits::FromPrimitive;
    let command = MavCmd::from_u16(it.command).ok_or_else(|| MissionError::Encode {
        index,
        reason: format!(
            "command {} is not in the MAVLink dialect mxd speaks",
            it.command
        ),
    })?;
    let positioned = crate::stored::stores_position(autopilot, it.command, it.params[0]);
    let wire_frame = match it.frame {
        _ if positioned == Some(false) => mxd_core::mission::item::frame::MISSION,
        mxd_core::mission::item::frame::GLOBAL => mxd_core::mission::item::frame::GLOBAL_INT,
        mxd_core::mission::item::frame::GLOBAL_RELATIVE_ALT => {
            mxd_core::mission::item::frame::GLOBAL_RELATIVE_ALT_INT
        }
        mxd_core::mission::item::frame::GLOBAL_TERRAIN_ALT => {
            mxd_core::mission::item::frame::GLOBAL_TERRAIN_ALT_INT
        }
        other => other,
    };
    let frame = MavFrame::from_u8(wire_frame).ok_or_else(|| MissionError::Encode {
        index,
        reason: format!("frame {} is not a MAVLink frame", it.frame),
    })?;
    let global = alt_frame(frame).is_some();
    let int_param = |x: f64| if x.is_finite() { x.round() as i32 } else { 0 };
    let (x, y) = if global {
        let e7 = |d: f64| if d.is_finite() { deg_e7(d) } else { 0 };
        (e7(it.params[4]), e7(it.params[5]))
    } else {
        (int_param(it.params[4]), int_param(it.params[5]))
    };
    let mut p = [
        it.params[0] as f32,
        it.params[1] as f32,
        it.params[2] as f32,
        it.params[3] as f32,
    ];
    if it.command == mxd_core::mission::item::cmd::DO_JUMP && autopilot == AutopilotKind::Px4 {
        p[0] -= 1.0;
    }
    let mut out = item(command, frame, p, x, y, it.params[6] as f32);
    out.autocontinue = u8::from(it.autocontinue);
    Ok(out)
}

/// A downloaded item the typed plan items do not cover, as a planned item.
fn decoded_planned(it: &MISSION_ITEM_INT_DATA, autopilot: AutopilotKind) -> PlanItem {
    let global = alt_frame(it.frame).is_some();
    let (lat, lon) = if global {
        (e7_deg(it.x), e7_deg(it.y))
    } else {
        (f64::from(it.x), f64::from(it.y))
    };
    let mut params = [
        f64::from(it.param1),
        f64::from(it.param2),
        f64::from(it.param3),
        f64::from(it.param4),
        lat,
        lon,
        f64::from(it.z),
    ];
    if it.command == MavCmd::MAV_CMD_DO_JUMP && autopilot == AutopilotKind::Px4 {
        params[0] += 1.0;
    }
    PlanItem::Planned {
        waypoint_id: None,
        item: MissionItem {
            command: it.command as u16,
            frame: it.frame as u8,
            params,
            autocontinue: it.autocontinue != 0,
        },
    }
}

/// The wire items for a plan: ArduPilot gets a HOME item at seq 0 (the
/// current home if known, else the first located item).
pub fn encode_mission(
    items: &[PlanItem],
    autopilot: AutopilotKind,
    home: Option<Location>,
) -> Result<Vec<MISSION_ITEM_INT_DATA>, MissionError> {
    let px4 = autopilot == AutopilotKind::Px4;
    // PX4 reads a 0 yaw as "face north"; NaN keeps its own heading logic.
    let yaw = if px4 { f32::NAN } else { 0.0 };
    let mut out = Vec::with_capacity(items.len() + 1);
    if autopilot == AutopilotKind::ArduPilot {
        let h = home
            .or_else(|| first_location(items))
            .unwrap_or(Location::new(0.0, 0.0, 0.0, AltFrame::Amsl));
        #[allow(deprecated)]
        let home_frame = MavFrame::MAV_FRAME_GLOBAL_INT;
        out.push(item(
            MavCmd::MAV_CMD_NAV_WAYPOINT,
            home_frame,
            [0.0; 4],
            deg_e7(h.lat_deg),
            deg_e7(h.lon_deg),
            h.alt_m as f32,
        ));
    }
    #[allow(deprecated)]
    let mission_frame = MavFrame::MAV_FRAME_MISSION;
    // Where the vehicle is when an item planned "here" comes up. PX4 flies
    // on to a take-off's position: before home is known, the first place
    // the plan goes, never 0, 0.
    let mut last_position = home.map(|h| (h.lat_deg, h.lon_deg));
    let takeoff_here = home.or_else(|| first_location(items));
    for (index, plan_item) in items.iter().enumerate() {
        out.push(match plan_item {
            PlanItem::Planned { item, .. } => {
                let mut wire = planned_item(index, item, autopilot)?;
                // PX4 reads 0, 0 as null island, not "here": a take-off
                // planned here (null or 0, 0) took real PX4 towards it after
                // the climb, and a landing planned here made it refuse a
                // fenced mission ("Geofence violation for waypoint"). Here
                // is home for a take-off, the position before for a landing.
                use mxd_core::mission::item::cmd;
                let here = match item.command {
                    cmd::NAV_TAKEOFF | cmd::NAV_VTOL_TAKEOFF => {
                        takeoff_here.map(|h| (h.lat_deg, h.lon_deg))
                    }
                    cmd::NAV_LAND | cmd::NAV_VTOL_LAND => last_position,
                    _ => None,
                };
                if px4
                    && (wire.x, wire.y) == (0, 0)
                    && alt_frame(wire.frame).is_some()
                    && let Some((lat, lon)) = here
                {
                    (wire.x, wire.y) = (deg_e7(lat), deg_e7(lon));
                }
                wire
            }
            PlanItem::Takeoff { alt_m } => {
                let at = if px4 { takeoff_here } else { home };
                let (x, y) = at.map_or((0, 0), |h| (deg_e7(h.lat_deg), deg_e7(h.lon_deg)));
                #[allow(deprecated)]
                let f = MavFrame::MAV_FRAME_GLOBAL_RELATIVE_ALT_INT;
                item(
                    MavCmd::MAV_CMD_NAV_TAKEOFF,
                    f,
                    [0.0, 0.0, 0.0, yaw],
                    x,
                    y,
                    *alt_m as f32,
                )
            }
            PlanItem::Waypoint {
                location,
                hold,
                acceptance_radius_m,
                ..
            } => located(
                MavCmd::MAV_CMD_NAV_WAYPOINT,
                [hold.as_secs_f32(), *acceptance_radius_m as f32, 0.0, yaw],
                location,
            ),
            PlanItem::LoiterTime { location, hold, .. } => located(
                MavCmd::MAV_CMD_NAV_LOITER_TIME,
                [hold.as_secs_f32(), 0.0, 0.0, 0.0],
                location,
            ),
            PlanItem::ChangeSpeed { speed_m_s, kind } => item(
                MavCmd::MAV_CMD_DO_CHANGE_SPEED,
                mission_frame,
                [
                    match kind {
                        SpeedKind::Airspeed => 0.0,
                        SpeedKind::Groundspeed => 1.0,
                    },
                    *speed_m_s as f32,
                    -1.0,
                    0.0,
                ],
                0,
                0,
                0.0,
            ),
            PlanItem::LandStart => item(
                MavCmd::MAV_CMD_DO_LAND_START,
                mission_frame,
                [0.0; 4],
                0,
                0,
                0.0,
            ),
            PlanItem::Land { location } => {
                located(MavCmd::MAV_CMD_NAV_LAND, [0.0, 0.0, 0.0, yaw], location)
            }
            PlanItem::ReturnToLaunch => item(
                MavCmd::MAV_CMD_NAV_RETURN_TO_LAUNCH,
                mission_frame,
                [0.0; 4],
                0,
                0,
                0.0,
            ),
        });
        if let Some(p) = out
            .last()
            .filter(|p| alt_frame(p.frame).is_some() && (p.x, p.y) != (0, 0))
        {
            last_position = Some((e7_deg(p.x), e7_deg(p.y)));
        }
    }
    Ok(out)
}

fn secs_to_duration(secs: f32) -> Duration {
    Duration::from_millis((f64::from(secs.max(0.0)) * 1000.0).round() as u64)
}

fn location_of(kind: MissionKind, item: &MISSION_ITEM_INT_DATA) -> Result<Location, MissionError> {
    let frame = alt_frame(item.frame).ok_or_else(|| MissionError::Decode {
        kind,
        seq: item.seq,
        reason: format!("frame {:?} is not a global frame", item.frame),
    })?;
    Ok(Location::new(
        e7_deg(item.x),
        e7_deg(item.y),
        f64::from(item.z),
        frame,
    ))
}

/// Downloaded wire items back to a plan (ArduPilot's HOME stripped).
pub fn decode_mission(
    items: &[MISSION_ITEM_INT_DATA],
    autopilot: AutopilotKind,
) -> Result<Vec<PlanItem>, MissionError> {
    let kind = MissionKind::Mission;
    let skip = usize::from(SeqMap::for_autopilot(autopilot).home_offset).min(items.len());
    items[skip..]
        .iter()
        .map(|it| {
            Ok(match it.command {
                MavCmd::MAV_CMD_NAV_TAKEOFF => PlanItem::Takeoff {
                    alt_m: f64::from(it.z),
                },
                MavCmd::MAV_CMD_NAV_WAYPOINT => PlanItem::Waypoint {
                    waypoint_id: None,
                    location: location_of(kind, it)?,
                    hold: secs_to_duration(it.param1),
                    acceptance_radius_m: f64::from(it.param2),
                },
                MavCmd::MAV_CMD_NAV_LOITER_TIME => PlanItem::LoiterTime {
                    waypoint_id: None,
                    location: location_of(kind, it)?,
                    hold: secs_to_duration(it.param1),
                },
                MavCmd::MAV_CMD_DO_CHANGE_SPEED => PlanItem::ChangeSpeed {
                    speed_m_s: f64::from(it.param2),
                    kind: if it.param1 == 0.0 {
                        SpeedKind::Airspeed
                    } else {
                        SpeedKind::Groundspeed
                    },
                },
                MavCmd::MAV_CMD_DO_LAND_START => PlanItem::LandStart,
                MavCmd::MAV_CMD_NAV_LAND => PlanItem::Land {
                    location: location_of(kind, it)?,
                },
                MavCmd::MAV_CMD_NAV_RETURN_TO_LAUNCH => PlanItem::ReturnToLaunch,
                _ => decoded_planned(it, autopilot),
            })
        })
        .collect()
}

/// Fence items: one per polygon vertex (param1 = vertex count), one per circle (param1 = radius).
pub fn encode_fences(fences: &[Fence]) -> Vec<MISSION_ITEM_INT_DATA> {
    #[allow(deprecated)]
    let frame = MavFrame::MAV_FRAME_GLOBAL_INT;
    let mut out = Vec::new();
    for fence in fences {
        match &fence.shape {
            FenceShape::Polygon { vertices } => {
                let command = match fence.kind {
                    FenceKind::Inclusion => MavCmd::MAV_CMD_NAV_FENCE_POLYGON_VERTEX_INCLUSION,
                    FenceKind::Exclusion => MavCmd::MAV_CMD_NAV_FENCE_POLYGON_VERTEX_EXCLUSION,
                };
                for v in vertices {
                    out.push(item(
                        command,
                        frame,
                        [vertices.len() as f32, 0.0, 0.0, 0.0],
                        deg_e7(v.lat_deg),
                        deg_e7(v.lon_deg),
                        0.0,
                    ));
                }
            }
            FenceShape::Circle { center, radius_m } => {
                let command = match fence.kind {
                    FenceKind::Inclusion => MavCmd::MAV_CMD_NAV_FENCE_CIRCLE_INCLUSION,
                    FenceKind::Exclusion => MavCmd::MAV_CMD_NAV_FENCE_CIRCLE_EXCLUSION,
                };
                out.push(item(
                    command,
                    frame,
                    [*radius_m as f32, 0.0, 0.0, 0.0],
                    deg_e7(center.lat_deg),
                    deg_e7(center.lon_deg),
                    0.0,
                ));
            }
        }
    }
    out
}

/// Downloaded fence items back to fences.
pub fn decode_fences(items: &[MISSION_ITEM_INT_DATA]) -> Result<Vec<Fence>, MissionError> {
    let kind = MissionKind::Fence;
    let mut out = Vec::new();
    let mut i = 0;
    while i < items.len() {
        let it = &items[i];
        let at = LatLon::new(e7_deg(it.x), e7_deg(it.y));
        let polygon_kind = match it.command {
            MavCmd::MAV_CMD_NAV_FENCE_POLYGON_VERTEX_INCLUSION => Some(FenceKind::Inclusion),
            MavCmd::MAV_CMD_NAV_FENCE_POLYGON_VERTEX_EXCLUSION => Some(FenceKind::Exclusion),
            _ => None,
        };
        if let Some(fk) = polygon_kind {
            let n = it.param1.max(0.0) as usize;
            if n < 3
                || i.checked_add(n).is_none_or(|end| end > items.len())
                || items[i..i + n].iter().any(|v| v.command != it.command)
            {
                return Err(MissionError::Decode {
                    kind,
                    seq: it.seq,
                    reason: format!("polygon of {n} vertices is incomplete"),
                });
            }
            let vertices = items[i..i + n]
                .iter()
                .map(|v| LatLon::new(e7_deg(v.x), e7_deg(v.y)))
                .collect();
            out.push(Fence {
                kind: fk,
                shape: FenceShape::Polygon { vertices },
            });
            i += n;
            continue;
        }
        let circle_kind = match it.command {
            MavCmd::MAV_CMD_NAV_FENCE_CIRCLE_INCLUSION => FenceKind::Inclusion,
            MavCmd::MAV_CMD_NAV_FENCE_CIRCLE_EXCLUSION => FenceKind::Exclusion,
            other => {
                return Err(MissionError::Decode {
                    kind,
                    seq: it.seq,
                    reason: format!("command {other:?} is no fence item"),
                });
            }
        };
        out.push(Fence {
            kind: circle_kind,
            shape: FenceShape::Circle {
                center: at,
                radius_m: f64::from(it.param1),
            },
        });
        i += 1;
    }
    Ok(out)
}

/// Rally points in the float frames (GLOBAL_RELATIVE_ALT 3, GLOBAL 0), in
/// MISSION_ITEM_INT: PX4 keeps a rally point's frame as sent and its RTL
/// reads only frames 0 and 3; with any other ("RTL: unsupported MAV_FRAME")
/// it flies to a destination it never set. ArduPilot's AP_Rally takes 0, 3
/// and 10 alike. A terrain-relative rally point has no form PX4's RTL
/// reads, so it is refused before anything is sent.
pub fn encode_rally(
    points: &[Location],
    autopilot: AutopilotKind,
) -> Result<Vec<MISSION_ITEM_INT_DATA>, MissionError> {
    #[allow(deprecated)]
    points
        .iter()
        .enumerate()
        .map(|(index, p)| {
            let frame = match p.frame {
                AltFrame::Relative => MavFrame::MAV_FRAME_GLOBAL_RELATIVE_ALT,
                AltFrame::Amsl => MavFrame::MAV_FRAME_GLOBAL,
                AltFrame::Terrain if autopilot != AutopilotKind::Px4 => {
                    MavFrame::MAV_FRAME_GLOBAL_TERRAIN_ALT
                }
                AltFrame::Terrain => {
                    return Err(MissionError::Encode {
                        index,
                        reason: "PX4's RTL reads a rally point only relative to home \
                                 or above sea level, not above terrain"
                            .into(),
                    });
                }
            };
            Ok(MISSION_ITEM_INT_DATA {
                frame,
                ..located(MavCmd::MAV_CMD_NAV_RALLY_POINT, [0.0; 4], p)
            })
        })
        .collect()
}

// ---------------------------------------------------------------------------
// Verification

/// Lat/lon tolerance after the 1e-7 degree integer round trip.
const LATLON_TOLERANCE_DEG: f64 = 1.5e-7;
/// Altitude, speed and radius tolerance after the f32 round trip.
const F32_TOLERANCE: f64 = 1e-3;

fn close(a: f64, b: f64, tol: f64) -> bool {
    (a - b).abs() <= tol * a.abs().max(1.0)
}

fn same_location(a: &Location, b: &Location) -> bool {
    a.frame == b.frame
        && (a.lat_deg - b.lat_deg).abs() <= LATLON_TOLERANCE_DEG
        && (a.lon_deg - b.lon_deg).abs() <= LATLON_TOLERANCE_DEG
        && close(a.alt_m, b.alt_m, F32_TOLERANCE)
}

fn same_duration(a: Duration, b: Duration) -> bool {
    a.abs_diff(b) <= Duration::from_millis(1)
}

/// Whether a downloaded item is the uploaded one, up to wire precision: for
/// a caller of [`crate::LinkHandle::download_mission`] comparing what came
/// back with what it sent (upload verification itself compares the wire
/// items as the autopilot stores them, `crate::stored`).
pub fn same_item(uploaded: &PlanItem, downloaded: &PlanItem) -> bool {
    match (uploaded.without_labels(), downloaded.without_labels()) {
        (PlanItem::Takeoff { alt_m: a }, PlanItem::Takeoff { alt_m: b }) => {
            close(a, b, F32_TOLERANCE)
        }
        (
            PlanItem::Waypoint {
                location: la,
                hold: ha,
                acceptance_radius_m: ra,
                ..
            },
            PlanItem::Waypoint {
                location: lb,
                hold: hb,
                acceptance_radius_m: rb,
                ..
            },
        ) => same_location(&la, &lb) && same_duration(ha, hb) && close(ra, rb, F32_TOLERANCE),
        (
            PlanItem::LoiterTime {
                location: la,
                hold: ha,
                ..
            },
            PlanItem::LoiterTime {
                location: lb,
                hold: hb,
                ..
            },
        ) => same_location(&la, &lb) && same_duration(ha, hb),
        (
            PlanItem::ChangeSpeed {
                speed_m_s: a,
                kind: ka,
            },
            PlanItem::ChangeSpeed {
                speed_m_s: b,
                kind: kb,
            },
        ) => ka == kb && close(a, b, F32_TOLERANCE),
        (PlanItem::Land { location: a }, PlanItem::Land { location: b }) => same_location(&a, &b),
        (a, b) => a == b,
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::mission::fixtures::{compare_plans, plan};

    /// A take-off planned "here" goes to PX4 at home, a landing at the
    /// position before it: PX4 reads 0, 0 as null island.
    #[test]
    fn a_takeoff_or_landing_planned_here_goes_to_px4_where_here_is() {
        use mxd_core::mission::item::{MissionItem, cmd, frame};
        let home = Location::new(-35.363261, 149.16523, 584.0, AltFrame::Amsl);
        for (lat, lon) in [(0.0, 0.0), (f64::NAN, f64::NAN)] {
            let mut takeoff = MissionItem::new(cmd::NAV_TAKEOFF, frame::GLOBAL_RELATIVE_ALT);
            takeoff.params = [0.0, 0.0, 0.0, f64::NAN, lat, lon, 20.0];
            let items = [PlanItem::Planned {
                waypoint_id: None,
                item: takeoff,
            }];
            let px4 = encode_mission(&items, AutopilotKind::Px4, Some(home)).unwrap();
            assert_eq!((px4[0].x, px4[0].y), (-353_632_610, 1_491_652_300));
            let ap = encode_mission(&items, AutopilotKind::ArduPilot, Some(home)).unwrap();
            assert_eq!(
                (ap[1].x, ap[1].y),
                (0, 0),
                "ArduPilot takes off where it is"
            );
        }
        // A landing planned here lands where the item before it is.
        let mut wp = MissionItem::new(cmd::NAV_WAYPOINT, frame::GLOBAL_RELATIVE_ALT);
        wp.params = [0.0, 0.0, 0.0, 0.0, -35.3618, 149.1686, 20.0];
        let mut speed = MissionItem::new(cmd::DO_CHANGE_SPEED, frame::MISSION);
        speed.params[1] = 5.0;
        let mut land = MissionItem::new(cmd::NAV_LAND, frame::GLOBAL_RELATIVE_ALT);
        (land.params[4], land.params[5]) = (f64::NAN, f64::NAN);
        let items: Vec<PlanItem> = [wp, speed, land]
            .into_iter()
            .map(|item| PlanItem::Planned {
                waypoint_id: None,
                item,
            })
            .collect();
        let px4 = encode_mission(&items, AutopilotKind::Px4, Some(home)).unwrap();
        assert_eq!((px4[2].x, px4[2].y), (-353_618_000, 1_491_686_000));
        let ap = encode_mission(&items, AutopilotKind::ArduPilot, Some(home)).unwrap();
        assert_eq!((ap[3].x, ap[3].y), (0, 0), "ArduPilot lands where it is");
    }

    /// A Mission Planner file gives DO items a global frame; PX4 refuses a
    /// DO item in one, so it goes out in frame MISSION to both autopilots.
    #[test]
    fn a_do_item_planned_in_a_global_frame_goes_out_in_frame_mission() {
        use mxd_core::mission::item::{MissionItem, cmd, frame};
        let mut speed = MissionItem::new(cmd::DO_CHANGE_SPEED, frame::GLOBAL_RELATIVE_ALT);
        speed.params = [1.0, 15.0, 0.0, 0.0, 0.0, 0.0, 0.0];
        let mut wp = MissionItem::new(cmd::NAV_WAYPOINT, frame::GLOBAL_RELATIVE_ALT);
        wp.params = [0.0, 0.0, 0.0, 0.0, -35.3627, 149.1658, 20.0];
        let mut land_start = MissionItem::new(cmd::DO_LAND_START, frame::GLOBAL_RELATIVE_ALT);
        land_start.params = [0.0, 0.0, 0.0, 0.0, -35.3627, 149.1658, 0.0];
        let items: Vec<PlanItem> = [speed, wp, land_start]
            .into_iter()
            .map(|item| PlanItem::Planned {
                waypoint_id: None,
                item,
            })
            .collect();
        let ap = encode_mission(&items, AutopilotKind::ArduPilot, None).unwrap();
        let px4 = encode_mission(&items, AutopilotKind::Px4, None).unwrap();
        for wire in [&ap[1..], &px4[..]] {
            assert_eq!(wire[0].frame, MavFrame::MAV_FRAME_MISSION);
            assert_eq!((wire[0].param1, wire[0].param2), (1.0, 15.0));
            assert_eq!(wire[1].frame, MavFrame::MAV_FRAME_GLOBAL_RELATIVE_ALT_INT);
        }
        // ArduPilot keeps DO_LAND_START's position, PX4 takes it only in frame MISSION.
        assert_eq!(ap[3].frame, MavFrame::MAV_FRAME_GLOBAL_RELATIVE_ALT_INT);
        assert_eq!(px4[2].frame, MavFrame::MAV_FRAME_MISSION);
    }

    /// PX4's RTL reads a rally point only in frame 0 or 3 (it flew away from
    /// a frame 6 one); ArduPilot reads those too.
    #[test]
    fn rally_points_go_out_in_the_frames_an_rtl_reads() {
        let rel = Location::new(-35.3625, 149.1650, 30.0, AltFrame::Relative);
        let amsl = Location::new(-35.3625, 149.1650, 614.0, AltFrame::Amsl);
        let terrain = Location::new(-35.3625, 149.1650, 30.0, AltFrame::Terrain);
        for autopilot in [AutopilotKind::ArduPilot, AutopilotKind::Px4] {
            let wire = encode_rally(&[rel, amsl], autopilot).unwrap();
            assert_eq!(wire[0].frame, MavFrame::MAV_FRAME_GLOBAL_RELATIVE_ALT);
            assert_eq!(wire[1].frame, MavFrame::MAV_FRAME_GLOBAL);
            assert_eq!(
                (wire[0].x, wire[0].y, wire[0].z),
                (-353_625_000, 1_491_650_000, 30.0)
            );
            assert_eq!(wire[0].command, MavCmd::MAV_CMD_NAV_RALLY_POINT);
        }
        let ap = encode_rally(&[terrain], AutopilotKind::ArduPilot).unwrap();
        assert_eq!(ap[0].frame, MavFrame::MAV_FRAME_GLOBAL_TERRAIN_ALT);
        let err = encode_rally(&[rel, terrain], AutopilotKind::Px4).unwrap_err();
        assert!(
            matches!(err, MissionError::Encode { index: 1, .. }),
            "{err}"
        );
    }

    #[test]
    fn planned_items_go_out_as_planned_and_come_back_the_same() {
        use mxd_core::mission::item::{MissionItem, cmd, frame};
        let mut wp = MissionItem::new(cmd::NAV_WAYPOINT, frame::GLOBAL_RELATIVE_ALT);
        wp.params = [2.0, 1.0, 0.0, f64::NAN, -35.3627, 149.1658, 30.5];
        let mut land = MissionItem::new(cmd::NAV_LAND, frame::GLOBAL_RELATIVE_ALT);
        land.params[4] = f64::NAN;
        land.params[5] = f64::NAN;
        let mut jump = MissionItem::new(cmd::DO_JUMP, frame::MISSION);
        jump.params[0] = 1.0;
        jump.params[1] = 3.0;
        jump.autocontinue = false;
        let items: Vec<PlanItem> = [wp, jump, land]
            .into_iter()
            .map(|item| PlanItem::Planned {
                waypoint_id: None,
                item,
            })
            .collect();
        let ap = encode_mission(&items, AutopilotKind::ArduPilot, None).unwrap();
        let w = &ap[1];
        assert_eq!(w.frame, MavFrame::MAV_FRAME_GLOBAL_RELATIVE_ALT_INT);
        assert_eq!((w.param1, w.param2), (2.0, 1.0));
        assert!(w.param4.is_nan(), "a null yaw goes out as NaN");
        assert_eq!((w.x, w.y, w.z), (-353_627_000, 1_491_658_000, 30.5));
        assert_eq!(
            (ap[2].param1, ap[2].param2, ap[2].autocontinue),
            (1.0, 3.0, 0)
        );
        assert_eq!((ap[3].x, ap[3].y), (0, 0), "a null position is here");
        // PX4 has no home item: the jump's target counts from 0.
        let px4 = encode_mission(&items, AutopilotKind::Px4, None).unwrap();
        assert_eq!(px4[1].param1, 0.0);
        for (wire, autopilot) in [(ap, AutopilotKind::ArduPilot), (px4, AutopilotKind::Px4)] {
            let back = decode_mission(&wire, autopilot).unwrap();
            let PlanItem::Planned { item, .. } = &back[1] else {
                panic!("{:?}", back[1]);
            };
            assert_eq!(
                (item.command, item.params[0], item.autocontinue),
                (177, 1.0, false)
            );
        }
        // A command outside the dialect cannot go on the wire.
        let unknown = vec![PlanItem::Planned {
            waypoint_id: None,
            item: MissionItem::new(31_999, frame::MISSION),
        }];
        assert!(matches!(
            encode_mission(&unknown, AutopilotKind::ArduPilot, None),
            Err(MissionError::Encode { index: 0, .. })
        ));
    }

    #[test]
    fn plan_survives_the_wire_round_trip_on_both_autopilots() {
        let home = Location::new(-35.3632, 149.1652, 584.0, AltFrame::Amsl);
        for ap in [AutopilotKind::ArduPilot, AutopilotKind::Px4] {
            let wire = encode_mission(&plan(), ap, Some(home)).unwrap();
            let offset = usize::from(SeqMap::for_autopilot(ap).home_offset);
            assert_eq!(wire.len(), plan().len() + offset);
            let back = decode_mission(&wire, ap).unwrap();
            assert_eq!(compare_plans(&plan(), &back), Ok(()), "{ap:?}");
        }
        let ap_wire = encode_mission(&plan(), AutopilotKind::ArduPilot, Some(home)).unwrap();
        assert_eq!(
            (ap_wire[0].x, ap_wire[0].z),
            (-353_632_000, 584.0),
            "seq 0 is home"
        );
        assert_eq!(ap_wire[1].command, MavCmd::MAV_CMD_NAV_TAKEOFF);
        assert_eq!(ap_wire[3].param1, 2.5);
    }

    #[test]
    fn ardupilot_home_falls_back_to_first_location() {
        let wire = encode_mission(&plan(), AutopilotKind::ArduPilot, None).unwrap();
        assert_eq!(wire[0].x, deg_e7(-35.3632621));
    }

    #[test]
    fn seq_map_translates_both_ways() {
        let ap = SeqMap::for_autopilot(AutopilotKind::ArduPilot);
        assert_eq!(
            (ap.to_wire(0), ap.to_plan(1), ap.to_plan(0)),
            (1, Some(0), None)
        );
        let px = SeqMap::for_autopilot(AutopilotKind::Px4);
        assert_eq!((px.to_wire(0), px.to_plan(0)), (0, Some(0)));
    }

    #[test]
    fn fences_round_trip() {
        let fences = vec![
            Fence {
                kind: FenceKind::Inclusion,
                shape: FenceShape::Polygon {
                    vertices: vec![
                        LatLon::new(-35.0, 149.0),
                        LatLon::new(-35.0, 149.1),
                        LatLon::new(-35.1, 149.1),
                    ],
                },
            },
            Fence {
                kind: FenceKind::Exclusion,
                shape: FenceShape::Circle {
                    center: LatLon::new(-35.05, 149.05),
                    radius_m: 50.0,
                },
            },
        ];
        let wire = encode_fences(&fences);
        assert_eq!(wire.len(), 4);
        assert_eq!(wire[0].param1, 3.0);
        assert_eq!(wire[3].command, MavCmd::MAV_CMD_NAV_FENCE_CIRCLE_EXCLUSION);
        assert_eq!(decode_fences(&wire).unwrap(), fences);
    }
}
