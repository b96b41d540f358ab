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
    let text = fixture("qgc-copter-ardupilot.plan");
    let m = import_plan(&text, "qgc-copter", &limits()).unwrap();
    assert_eq!(m.id.0, "qgc-copter");
    assert_eq!(m.takeoff_alt_m, 15.0);
    // Every item is kept as planned: command, frame, all seven params.
    let plan: Value = serde_json::from_str(&text).unwrap();
    let planned = plan["mission"]["items"].as_array().unwrap();
    assert_eq!(m.items.len(), planned.len());
    for (it, p) in m.items.iter().zip(planned) {
        assert_eq!(u64::from(it.command), p["command"].as_u64().unwrap());
        assert_eq!(u64::from(it.frame), p["frame"].as_u64().unwrap());
        for (mine, theirs) in it.params.iter().zip(p["params"].as_array().unwrap()) {
            match theirs.as_f64() {
                Some(v) => assert_eq!(*mine, v),
                None => assert!(mine.is_nan()),
            }
        }
        assert!(it.autocontinue);
    }
    // The waypoints are the positioned navigation items, named by item number.
    let ids: Vec<u32> = m.waypoints.iter().map(|w| w.id).collect();
    assert_eq!(ids, [3, 4, 5, 7, 8, 9]);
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

fn without_terrain(name: &str) -> String {
    let mut plan: Value = serde_json::from_str(&fixture(name)).unwrap();
    for item in plan["mission"]["items"].as_array_mut().unwrap() {
        if item["frame"] == 10 {
            item["frame"] = json!(3);
        }
    }
    plan.to_string()
}

#[test]
fn a_px4_plan_with_mixed_frames_and_a_landing_imports() {
    // mxd has no terrain data: the terrain-relative item is refused, by path.
    let errors = import_plan(&fixture("qgc-px4-land.plan"), "px4-land", &limits()).unwrap_err();
    assert_eq!(
        errors.to_string(),
        "mission.items[2].frame: a terrain-relative altitude (frame 10) needs terrain data, and \
         mxd has none here: the height above ground of this item cannot be checked; plan it \
         relative to home or AMSL, or, where the ground really is flat at home's height (a flat \
         field, a simulator), declare it with `[mission] terrain = \"flat\"` in the daemon's \
         configuration"
    );
    let m = import_plan(&without_terrain("qgc-px4-land.plan"), "px4-land", &limits()).unwrap();
    let frames: Vec<AltFrame> = m.waypoints.iter().map(|w| w.location.frame).collect();
    assert_eq!(
        frames,
        [AltFrame::Amsl, AltFrame::Relative, AltFrame::Relative]
    );
    // NAV_LAND without a position lands where the vehicle is: it stays as
    // planned (null lat/lon), and the route ends where the last waypoint was.
    let land = m.items.last().unwrap();
    assert_eq!(land.command, 21);
    assert!(land.params[4].is_nan() && land.params[5].is_nan());
    assert_eq!(land.location(), None);
    // PX4 reads null params as "unset": a PX4 plan keeps them.
    assert!(m.items[0].params[3].is_nan());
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
        let text = if name.contains("px4") {
            without_terrain(name)
        } else {
            fixture(name)
        };
        let first = import_plan(&text, "round-trip", &limits()).unwrap();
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
        // Waypoint ids become item numbers in QGC, and a speed is the
        // DO_CHANGE_SPEED item before its waypoint; everything else is kept.
        assert_eq!(back.waypoints.len(), m.waypoints.len());
        for (a, b) in m.waypoints.iter().zip(&back.waypoints) {
            assert_eq!(
                (a.location, a.hold, a.action),
                (b.location, b.hold, b.action)
            );
            let k = b.id as usize - 1;
            let speed = (k > 0)
                .then(|| &back.items[k - 1])
                .filter(|i| i.command == 178)
                .map(|i| i.params[1]);
            assert_eq!(speed, a.speed_m_s, "{name}: speed into {}", b.id);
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
    // As planned: the DO_CHANGE_SPEED items stay where they were.
    assert_eq!(commands, [22, 178, 16, 16, 16, 178, 16, 16, 19, 20]);
    let jump_ids: Vec<u64> = items
        .iter()
        .map(|i| i["doJumpId"].as_u64().unwrap())
        .collect();
    assert_eq!(jump_ids, (1..=10).collect::<Vec<u64>>());
    assert_eq!(
        items[2]["params"],
        json!([0.0, 0.0, 0.0, null, -35.3628113, 149.1656711, 25.0])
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
            // DO_SET_SERVO (183) passes through; items after an RTL are kept.
            "mission.items[3]: complex item \"survey\" has no generated items (TransectStyleComplexItem.Items)",
            "mission.items[4].frame: frame 6 is not supported (supported: 0 global, 2 mission, 3 relative, 10 terrain)",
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
            "(mission id): \"bad values\" must be 1 to 64 letters, digits, '.', '_' or '-'",
            "mission.items[0].params[6]: NaN is not a finite number",
            "mission.items[4].params[0]: -2 is negative",
            "mission.items[5].params[1]: 0 must be greater than 0",
            "geoFence.circles[0].circle.radius: -5 must be greater than 0",
        ]
    );
}

#[test]
fn a_plan_without_a_takeoff_or_a_return_point_is_refused() {
    let mut plan: Value = serde_json::from_str(&without_terrain("qgc-px4-land.plan")).unwrap();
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
