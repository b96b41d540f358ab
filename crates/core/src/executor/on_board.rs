//! Which mission the vehicle holds, across an executor restart.
//!
//! After a middle-waypoint patch the vehicle flies a list that is not the
//! mission as loaded, and a fresh executor (actor panic, daemon SIGKILL)
//! that read MISSION_CURRENT against the loaded plan would count progress
//! on the wrong items and could miss or invent the landing. So the shell
//! keeps a [`FlightRecord`] under the daemon's state directory, fsync'd:
//! the plan the vehicle holds as far as the executor knows (`on_board`,
//! written once an upload is verified), and the plan being uploaded
//! (`uploading`, written *before* the upload is sent, so it is durable
//! before the vehicle can see a single item of it).
//!
//! Why this and not a download every time: with that write order the
//! record alone is exact whenever no upload was under way, and adoption
//! then needs no transfer over a possibly lossy link before progress and
//! the landing check can run. Only when it cannot be exact, an upload was
//! under way (the vehicle holds the old list, the new one, or for a patch
//! already flies the new one) or the record cannot be read, is the
//! vehicle's mission downloaded and compared with each candidate plan
//! ([`Resume::Uncertain`]); a corrupt record is then only a warning, the
//! loaded mission is one of the candidates.

use serde::{Deserialize, Serialize};

use crate::mission::{Mission, MissionId, MissionPlan, PlanItem};

/// The record format; another number is read as unreadable.
pub const RECORD_VERSION: u32 = 1;

/// One mission as the executor flies it: what progress indexes.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct OnBoard {
    /// The mission progress is counted against (`Executor::mission`).
    pub mission: Mission,
    /// The mission as flown so far, for the report (`Executor::flown`).
    pub flown: Mission,
    /// The item list on the vehicle.
    pub plan: MissionPlan,
}

/// What the shell persists for the flight of one mission.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct FlightRecord {
    pub version: u32,
    pub mission_id: MissionId,
    /// The last plan the vehicle verifiably took.
    pub on_board: Option<OnBoard>,
    /// An upload sent and not yet verified: the vehicle may hold this.
    pub uploading: Option<OnBoard>,
}

/// What a starting executor is told about the vehicle's mission.
#[derive(Clone, Debug, Default, PartialEq)]
pub enum Resume {
    /// Nothing recorded for this mission: the loaded one is all we flew.
    #[default]
    Loaded,
    /// No upload was under way: the vehicle holds exactly this.
    Known(Box<OnBoard>),
    /// The vehicle holds one of these or the loaded mission; which one is
    /// read from the vehicle.
    Uncertain {
        candidates: Vec<OnBoard>,
        why: String,
    },
}

/// What to resume with, from the record as read (`Err`: unreadable, with
/// why) for the mission `loaded`.
pub fn resume(record: Result<Option<FlightRecord>, String>, loaded: &Mission) -> Resume {
    let record = match record {
        Ok(None) => return Resume::Loaded,
        Ok(Some(r)) if r.version != RECORD_VERSION => {
            return Resume::Uncertain {
                candidates: Vec::new(),
                why: format!("the flight record has version {}", r.version),
            };
        }
        Ok(Some(r)) => r,
        Err(why) => {
            return Resume::Uncertain {
                candidates: Vec::new(),
                why: format!("the flight record is unreadable: {why}"),
            };
        }
    };
    if record.mission_id != loaded.id {
        return Resume::Loaded;
    }
    match (record.on_board, record.uploading) {
        (None, None) => Resume::Loaded,
        (Some(known), None) => Resume::Known(Box::new(known)),
        (on_board, Some(uploading)) => Resume::Uncertain {
            candidates: on_board.into_iter().chain([uploading]).collect(),
            why: "an upload was under way when the executor stopped".to_string(),
        },
    }
}

/// A list read back from the vehicle (no waypoint ids on the wire) with
/// each item that flies to one of `mission`'s waypoints named after it,
/// matched by position to the wire's 1e-7° and a decimetre: progress can
/// then count the operator's waypoints on a list mxd has no record of.
pub fn name_waypoints(mut plan: MissionPlan, mission: &Mission) -> MissionPlan {
    let same = |a: &crate::position::Location, lat: f64, lon: f64, alt: f64| {
        (a.lat_deg - lat).abs() < 2e-7
            && (a.lon_deg - lon).abs() < 2e-7
            && (a.alt_m - alt).abs() < 0.1
    };
    let id_at = |lat: f64, lon: f64, alt: f64| {
        mission
            .waypoints
            .iter()
            .find(|w| same(&w.location, lat, lon, alt))
            .map(|w| w.id)
    };
    for item in &mut plan.items {
        match item {
            PlanItem::Waypoint {
                waypoint_id,
                location,
                ..
            }
            | PlanItem::LoiterTime {
                waypoint_id,
                location,
                ..
            } if waypoint_id.is_none() => {
                *waypoint_id = id_at(location.lat_deg, location.lon_deg, location.alt_m);
            }
            PlanItem::Planned { waypoint_id, item } if waypoint_id.is_none() => {
                let [.., lat, lon, alt] = item.params;
                *waypoint_id = id_at(lat, lon, alt);
            }
            _ => {}
        }
    }
    plan
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::mission::{Waypoint, WaypointAction};
    use crate::position::{AltFrame, Location};

    fn mission(id: &str) -> Mission {
        let at = Location::new(-35.36, 149.16, 20.0, AltFrame::Relative);
        Mission {
            id: MissionId(id.to_string()),
            takeoff_alt_m: 20.0,
            waypoints: vec![Waypoint {
                id: 1,
                location: at,
                speed_m_s: None,
                hold: std::time::Duration::ZERO,
                action: WaypointAction::FlyThrough,
            }],
            fences: Vec::new(),
            return_point: at,
            items: Vec::new(),
            areas: Vec::new(),
            planned_home: None,
            plan_meta: None,
        }
    }

    fn on_board(m: &Mission) -> OnBoard {
        OnBoard {
            mission: m.clone(),
            flown: m.clone(),
            plan: crate::mission::build::build_plan(m, crate::executor::Variant::Multirotor),
        }
    }

    fn record(on: Option<OnBoard>, up: Option<OnBoard>) -> FlightRecord {
        FlightRecord {
            version: RECORD_VERSION,
            mission_id: MissionId("m".into()),
            on_board: on,
            uploading: up,
        }
    }

    #[test]
    fn only_an_upload_under_way_or_an_unreadable_record_needs_the_vehicle_read() {
        let m = mission("m");
        assert_eq!(resume(Ok(None), &m), Resume::Loaded);
        let known = on_board(&m);
        assert_eq!(
            resume(Ok(Some(record(Some(known.clone()), None))), &m),
            Resume::Known(Box::new(known.clone()))
        );
        let Resume::Uncertain { candidates, .. } = resume(
            Ok(Some(record(Some(known.clone()), Some(known.clone())))),
            &m,
        ) else {
            panic!("an upload under way is uncertain");
        };
        assert_eq!(candidates.len(), 2);
        assert!(matches!(
            resume(Err("expected value at line 1".into()), &m),
            Resume::Uncertain { candidates, .. } if candidates.is_empty()
        ));
        let other = mission("other");
        assert_eq!(
            resume(Ok(Some(record(Some(known), None))), &other),
            Resume::Loaded
        );
    }

    #[test]
    fn a_record_reads_back_the_same_nan_params_included() {
        let mut m = mission("m");
        m.items = vec![crate::mission::item::MissionItem {
            command: 16,
            frame: 3,
            params: [0.0, f64::NAN, 0.0, f64::NAN, -35.0, 149.0, 20.0],
            autocontinue: true,
        }];
        let r = record(Some(on_board(&m)), None);
        let text = serde_json::to_string(&r).unwrap();
        let back: FlightRecord = serde_json::from_str(&text).unwrap();
        assert_eq!(back, r);
    }
}
