//! QGroundControl plans: what a QGC user planned is what the mission flies,
//! the [lat, lon] order is kept, a plan survives export and re-import, and an
//! item the executor cannot fly is refused by index and command number.

use std::path::Path;
use std::time::Duration;

use mxd_core::mission::{
    FenceKind, FenceShape, MissionLimits, WaypointAction, export_plan, import_plan, parse_json,
    validate,
};
use mxd_core::position::{AltFrame, LatLon, Location};
use serde_json::{Value, json};

fn fixture(name: &str) -> String {
    let path = Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("tests/fixtures")
        .join(name);
    std::fs::read_to_string(&path).unwrap_or_else(|e| panic!("{}: {e}", path.display()))
}

fn limits() -> MissionLimits {
    MissionLimits::default()
}

#[test]
fn an_ardupilot_copter_plan_imports_item_by_item() {
    let m = import_plan(
        &fixture("qgc-copter-ardupilot.plan"),
        "qgc-copter",
        &limits(),
    )
    .unwrap();
    assert_eq!(m.id.0, "qgc-copter");
    assert_eq!(m.takeoff_alt_m, 15.0);
    let ids: Vec<u32> = m.waypoints.iter().map(|w| w.id).collect();
    assert_eq!(ids, [1, 2, 3, 4, 5, 6]);
    // DO_CHANGE_SPEED applies from the next waypoint on, so it lands on that one only.
    let speeds: Vec<Option<f64>> = m.waypoints.iter().map(|w| w.speed_m_s).collect();
    assert_eq!(speeds, [Some(5.0), None, None, Some(7.5), None, None]);
    assert_eq!(m.waypoints[2].hold, Duration::from_secs(3));
    assert_eq!(m.waypoints[2].action, WaypointAction::FlyThrough);
    assert_eq!(m.waypoints[5].action, WaypointAction::Loiter);
    assert_eq!(m.waypoints[5].hold, Duration::from_secs(12));
    assert_eq!(
        m.waypoints[0].location,
        Location::new(-35.3628113, 149.1656711, 25.0, AltFrame::Relative)
    );
    // The first rally point is the return point.
    assert_eq!(
        m.return_point,
        Location::new(-35.3634409, 149.1650094, 25.0, AltFrame::Relative)
    );
    assert_eq!(m.fences.len(), 2);
    assert_eq!(m.fences[0].kind, FenceKind::Inclusion);
    assert!(matches!(&m.fences[0].shape, FenceShape::Polygon { vertices } if vertices.len() == 4));
    assert_eq!(m.fences[1].kind, FenceKind::Exclusion);
    assert_eq!(
        m.fences[1].shape,
        FenceShape::Circle {
            center: LatLon::new(-35.3618221, 149.1665533),
            radius_m: 20.0
        }
    );
    assert_eq!(validate(&m, &limits()), Ok(()));
}

#[test]
fn positions_are_read_lat_first() {
    // Southern-hemisphere latitudes and longitudes near 149°: swapped, every
    // latitude would be out of range and the import would fail.
    let m = import_plan(&fixture("qgc-copter-ardupilot.plan"), "order", &limits()).unwrap();
    for wp in &m.waypoints {
        assert!((-35.37..-35.36).contains(&wp.location.lat_deg), "{wp:?}");
        assert!((149.16..149.17).contains(&wp.location.lon_deg), "{wp:?}");
    }
    let FenceShape::Polygon { vertices } = &m.fences[0].shape else {
        panic!()
    };
    assert!(
        vertices
            .iter()
            .all(|v| v.lat_deg < 0.0 && v.lon_deg > 149.0)
    );

    // And a plan written lon-first is refused, at the plan's own paths.
    let mut plan: Value = serde_json::from_str(&fixture("qgc-copter-ardupilot.plan")).unwrap();
    let params = plan["mission"]["items"][2]["params"]
        .as_array_mut()
        .unwrap();
    params.swap(4, 5);
    let point = plan["rallyPoints"]["points"][0].as_array_mut().unwrap();
    point.swap(0, 1);
    let errors = import_plan(&plan.to_string(), "swapped", &limits()).unwrap_err();
    let lines: Vec<String> = errors.to_string().lines().map(str::to_string).collect();
    assert_eq!(
        lines,
        [
            "rallyPoints.points[0][0]: 149.1650094 is outside -90..=90",
            "mission.items[2].params[4]: 149.1656711 is outside -90..=90",
        ]
    );
}

#[test]
fn a_px4_plan_with_mixed_frames_and_a_landing_imports() {
    let m = import_plan(&fixture("qgc-px4-land.plan"), "px4-land", &limits()).unwrap();
    let frames: Vec<AltFrame> = m.waypoints.iter().map(|w| w.location.frame).collect();
    assert_eq!(
        frames,
        [
            AltFrame::Amsl,
            AltFrame::Terrain,
            AltFrame::Relative,
            AltFrame::Relative
        ]
    );
    let last = m.waypoints.last().unwrap();
    assert_eq!(last.action, WaypointAction::Land);
    // NAV_LAND without a position lands where the previous waypoint was.
    assert_eq!(last.location.lat_lon(), m.waypoints[2].location.lat_lon());
    assert_eq!(last.location.alt_m, 0.0);
    // No rally point: home, at the take-off altitude.
    assert_eq!(
        m.return_point,
        Location::new(-35.363261, 149.16523, 20.0, AltFrame::Relative)
    );
    assert!(m.fences.is_empty());
}

#[test]
fn plans_survive_export_and_import() {
    for name in ["qgc-copter-ardupilot.plan", "qgc-px4-land.plan"] {
        let first = import_plan(&fixture(name), "round-trip", &limits()).unwrap();
        let exported = export_plan(&first);
        let second = import_plan(&exported, "round-trip", &limits())
            .unwrap_or_else(|e| panic!("{name}:\n{e}"));
        assert_eq!(second, first, "{name}");
        assert_eq!(
            export_plan(&second),
            exported,
            "{name}: export is deterministic"
        );
    }
}

#[test]
fn the_shipped_json_missions_export_to_plans_that_fly_the_same_route() {
    for name in ["copter-survey.json", "plane-survey.json"] {
        let path = Path::new(env!("CARGO_MANIFEST_DIR"))
            .join("../../config/missions")
            .join(name);
        let m = parse_json(&std::fs::read_to_string(path).unwrap(), &limits()).unwrap();
        let back = import_plan(&export_plan(&m), &m.id.0, &limits()).unwrap();
        // Waypoint ids become 1, 2, ... in QGC; everything else is kept.
        assert_eq!(back.waypoints.len(), m.waypoints.len());
        for (a, b) in m.waypoints.iter().zip(&back.waypoints) {
            assert_eq!(
                (a.location, a.speed_m_s, a.hold, a.action),
                (b.location, b.speed_m_s, b.hold, b.action)
            );
        }
        assert_eq!(
            (back.fences, back.return_point, back.takeoff_alt_m),
            (m.fences, m.return_point, m.takeoff_alt_m)
        );
    }
}

#[test]
fn the_exported_plan_has_qgc_shape() {
    let m = import_plan(&fixture("qgc-copter-ardupilot.plan"), "shape", &limits()).unwrap();
    let plan: Value = serde_json::from_str(&export_plan(&m)).unwrap();
    assert_eq!(plan["fileType"], "Plan");
    assert_eq!(plan["version"], 1);
    assert_eq!(plan["mission"]["version"], 2);
    assert_eq!(plan["geoFence"]["version"], 2);
    assert_eq!(plan["rallyPoints"]["version"], 2);
    let items = plan["mission"]["items"].as_array().unwrap();
    let commands: Vec<u64> = items
        .iter()
        .map(|i| i["command"].as_u64().unwrap())
        .collect();
    assert_eq!(commands, [22, 178, 16, 16, 16, 178, 16, 16, 19, 20]);
    let jump_ids: Vec<u64> = items
        .iter()
        .map(|i| i["doJumpId"].as_u64().unwrap())
        .collect();
    assert_eq!(jump_ids, (1..=10).collect::<Vec<u64>>());
    assert_eq!(
        items[2]["params"],
        json!([0.0, 0, 0, null, -35.3628113, 149.1656711, 25.0])
    );
    assert_eq!(items[2]["frame"], 3);
    assert_eq!(
        plan["geoFence"]["circles"][0]["circle"]["center"],
        json!([-35.3618221, 149.1665533])
    );
}

#[test]
fn items_the_executor_cannot_fly_are_refused_by_index_and_command() {
    let errors = import_plan(&fixture("qgc-bad-items.plan"), "bad", &limits()).unwrap_err();
    let lines: Vec<String> = errors.to_string().lines().map(str::to_string).collect();
    assert_eq!(
        lines,
        [
            "mission.items[2].command: command 183 is not supported (supported: 16, 19, 20, 21, 22, 178)",
            "mission.items[3]: item type \"ComplexItem/survey\" is not supported (only \"SimpleItem\"; convert surveys and other complex items in QGC first)",
            "mission.items[4].frame: frame 6 is not supported (supported: 0 global, 3 relative, 10 terrain)",
            "mission.items[6]: item after NAV_RETURN_TO_LAUNCH or NAV_LAND: the route has ended",
        ]
    );
}

#[test]
fn wrong_files_and_bad_values_are_refused_with_plan_paths() {
    let errors = import_plan(
        r#"{"fileType": "GeoFence", "version": 1, "mission": {"version": 2}}"#,
        "x",
        &limits(),
    )
    .unwrap_err();
    assert_eq!(
        errors.to_string(),
        "fileType: fileType is \"GeoFence\", expected \"Plan\""
    );

    let mut plan: Value = serde_json::from_str(&fixture("qgc-copter-ardupilot.plan")).unwrap();
    plan["mission"]["items"][0]["params"][6] = Value::Null;
    plan["mission"]["items"][4]["params"][0] = json!(-2);
    plan["mission"]["items"][5]["params"][1] = json!(0);
    plan["geoFence"]["circles"][0]["circle"]["radius"] = json!(-5);
    let errors = import_plan(&plan.to_string(), "bad values", &limits()).unwrap_err();
    let lines: Vec<String> = errors.to_string().lines().map(str::to_string).collect();
    assert_eq!(
        lines,
        [
            "mission.items[4].params[0]: -2 is negative",
            "(mission id): \"bad values\" must be 1 to 64 letters, digits, '.', '_' or '-'",
            "mission.items[0].params[6]: NaN is not a finite number",
            "mission.items[5].params[1]: 0 must be greater than 0",
            "geoFence.circles[0].circle.radius: -5 must be greater than 0",
        ]
    );
}

#[test]
fn a_plan_without_a_takeoff_or_a_return_point_is_refused() {
    let mut plan: Value = serde_json::from_str(&fixture("qgc-px4-land.plan")).unwrap();
    plan["mission"]["items"].as_array_mut().unwrap().remove(0);
    plan["mission"]
        .as_object_mut()
        .unwrap()
        .remove("plannedHomePosition");
    let errors = import_plan(&plan.to_string(), "no-takeoff", &limits()).unwrap_err();
    assert_eq!(
        errors.to_string(),
        "mission.items: the mission has no NAV_TAKEOFF (22) item, so its take-off altitude is unknown\n\
         no return point: the file has neither a rally point nor a planned home position"
    );
}
