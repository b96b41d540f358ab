//! The mission file as an operator meets it: the shipped missions load and
//! match the published schema, a mission survives a write and a read, and a
//! bad mission is refused with every problem named by path and reason.

use std::path::{Path, PathBuf};
use std::time::Duration;

use mxd_core::mission::{
    Fence, FenceKind, FenceShape, Mission, MissionErrorKind, MissionLimits, WaypointAction,
    parse_json, to_json, validate,
};
use mxd_core::position::LatLon;
use serde_json::{Value, json};

fn repo_root() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("../..")
}

fn read(path: &Path) -> String {
    std::fs::read_to_string(path).unwrap_or_else(|e| panic!("{}: {e}", path.display()))
}

fn json_files(dir: &Path) -> Vec<PathBuf> {
    let mut files: Vec<PathBuf> = std::fs::read_dir(dir)
        .unwrap_or_else(|e| panic!("{}: {e}", dir.display()))
        .map(|entry| entry.unwrap().path())
        .filter(|p| p.extension().is_some_and(|e| e == "json"))
        .collect();
    files.sort();
    files
}

fn schema_validator() -> jsonschema::Validator {
    let schema: Value =
        serde_json::from_str(&read(&repo_root().join("docs/mission.schema.json"))).unwrap();
    jsonschema::draft202012::meta::validate(&schema)
        .expect("the schema is a valid draft 2020-12 schema");
    jsonschema::draft202012::new(&schema).expect("the schema compiles")
}

fn schema_errors(validator: &jsonschema::Validator, doc: &Value) -> Vec<String> {
    validator
        .iter_errors(doc)
        .map(|e| format!("{}: {e}", e.instance_path))
        .collect()
}

fn copter_text() -> String {
    read(&repo_root().join("config/missions/copter-survey.json"))
}

fn copter_value() -> Value {
    serde_json::from_str(&copter_text()).unwrap()
}

/// The problems `doc` is refused for, one line each, in order.
fn problems(doc: &Value) -> Vec<String> {
    problems_with(doc, &MissionLimits::default())
}

fn problems_with(doc: &Value, limits: &MissionLimits) -> Vec<String> {
    match parse_json(&doc.to_string(), limits) {
        Ok(m) => panic!("accepted a bad mission: {m:?}"),
        Err(errors) => errors.to_string().lines().map(str::to_string).collect(),
    }
}

#[test]
fn shipped_missions_and_good_fixtures_match_the_schema_and_parse() {
    let validator = schema_validator();
    let mut files = json_files(&repo_root().join("config/missions"));
    files.extend(
        json_files(&Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/fixtures"))
            .into_iter()
            .filter(|p| {
                p.file_name()
                    .unwrap()
                    .to_string_lossy()
                    .starts_with("good-")
            }),
    );
    assert!(files.len() >= 3, "found only {files:?}");
    for path in files {
        let text = read(&path);
        let doc: Value = serde_json::from_str(&text).unwrap();
        let is_bad = path
            .file_name()
            .unwrap()
            .to_string_lossy()
            .starts_with("bad-");
        let result = parse_json(&text, &MissionLimits::default());
        if is_bad {
            assert!(result.is_err(), "{} was accepted", path.display());
        } else {
            assert_eq!(
                schema_errors(&validator, &doc),
                Vec::<String>::new(),
                "{}",
                path.display()
            );
            if let Err(e) = result {
                panic!("{} refused:\n{e}", path.display());
            }
        }
    }
}

#[test]
fn bad_fixtures_are_refused_for_the_right_reason() {
    let dir = Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/fixtures");
    let expected = [
        (
            "bad-leg-through-exclusion.json",
            "waypoints[1]: the leg from waypoints[0] crosses the exclusion fence geofences[0]",
        ),
        (
            "bad-no-waypoints.json",
            "waypoints: the mission has no waypoints",
        ),
        (
            "bad-swapped-lat-lon.json",
            "return_point.lat: 149.16523 is outside -90..=90",
        ),
        (
            "bad-unknown-field.json",
            "waypoints[0].yaw_deg: unknown field `yaw_deg`; expected one of: id, lat, lon, alt_m, frame, speed_m_s, hold_s, action",
        ),
    ];
    let bad: Vec<PathBuf> = json_files(&dir)
        .into_iter()
        .filter(|p| p.file_name().unwrap().to_string_lossy().starts_with("bad-"))
        .collect();
    assert_eq!(
        bad.len(),
        expected.len(),
        "a bad fixture without an expected error: {bad:?}"
    );
    for (name, first_line) in expected {
        let errors = parse_json(&read(&dir.join(name)), &MissionLimits::default()).unwrap_err();
        assert_eq!(
            errors.to_string().lines().next(),
            Some(first_line),
            "{name}"
        );
    }
}

#[test]
fn the_schema_refuses_what_it_can_see() {
    let validator = schema_validator();
    let mut doc = copter_value();
    doc["waypoints"][0]["lat"] = json!(91.2);
    doc["waypoints"][1]["colour"] = json!("red");
    doc["geofences"][1]["circle"]["radius_m"] = json!(0);
    doc["version"] = json!(2);
    let found = schema_errors(&validator, &doc);
    for path in [
        "/waypoints/0/lat",
        "/waypoints/1",
        "/geofences/1/circle/radius_m",
        "/version",
    ] {
        assert!(
            found.iter().any(|e| e.starts_with(&format!("{path}:"))),
            "no schema error at {path}: {found:#?}"
        );
    }
}

#[test]
fn the_copter_mission_reads_as_written() {
    let m = parse_json(&copter_text(), &MissionLimits::default()).unwrap();
    assert_eq!(m.id.0, "copter-survey");
    assert_eq!(m.takeoff_alt_m, 20.0);
    assert_eq!(m.return_point.lat_lon(), LatLon::new(-35.363261, 149.16523));
    assert_eq!(m.waypoints.len(), 6);
    assert_eq!(m.waypoints[0].speed_m_s, Some(6.0));
    assert_eq!(m.waypoints[1].speed_m_s, None);
    assert_eq!(m.waypoints[5].action, WaypointAction::Loiter);
    assert_eq!(m.waypoints[5].hold, Duration::from_secs(10));
    assert_eq!(m.fences.len(), 2);
    assert_eq!(m.fences[0].kind, FenceKind::Inclusion);
    assert!(matches!(m.fences[1].shape, FenceShape::Circle { radius_m, .. } if radius_m == 25.0));
}

#[test]
fn missions_survive_writing_and_reading_back() {
    let validator = schema_validator();
    for name in ["copter-survey.json", "plane-survey.json"] {
        let m = parse_json(
            &read(&repo_root().join("config/missions").join(name)),
            &MissionLimits::default(),
        )
        .unwrap();
        let text = to_json(&m);
        let doc: Value = serde_json::from_str(&text).unwrap();
        assert_eq!(
            schema_errors(&validator, &doc),
            Vec::<String>::new(),
            "{name}"
        );
        assert_eq!(
            parse_json(&text, &MissionLimits::default()).unwrap(),
            m,
            "{name}"
        );
    }
}

#[test]
fn every_problem_is_reported_with_its_path_and_reason() {
    let mut doc = copter_value();
    doc["waypoints"][3]["lat"] = json!(91.2);
    doc["waypoints"][2]["speed_m_s"] = json!(-3);
    doc["waypoints"][1]["colour"] = json!("red");
    doc["waypoints"][4]["id"] = json!(1);
    doc["waypoints"][0]["action"] = json!("land");
    doc["waypoints"][5]["alt_m"] = json!(650);
    doc["geofences"][1]["circle"]["radius_m"] = json!(0);
    assert_eq!(
        problems(&doc),
        [
            "waypoints[1].colour: unknown field `colour`; expected one of: id, lat, lon, alt_m, frame, speed_m_s, hold_s, action",
            "waypoints[0].action: `land` is only allowed on the last waypoint",
            "waypoints[2].speed_m_s: -3 must be greater than 0",
            "waypoints[3].lat: 91.2 is outside -90..=90",
            "waypoints[4].id: waypoint id 1 is already used by waypoints[0]",
            "waypoints[5].alt_m: 650 is outside 0..=500",
            "geofences[1].circle.radius_m: 0 must be greater than 0",
        ]
    );
}

#[test]
fn missing_fields_and_wrong_types_are_all_reported() {
    let mut doc = copter_value();
    doc["waypoints"][0].as_object_mut().unwrap().remove("lat");
    doc["waypoints"][1]["alt_m"] = json!("thirty");
    doc["waypoints"][2]["frame"] = json!("agl");
    doc["return_point"] = json!([1, 2]);
    doc["geofences"][0] = json!({"kind": "inclusion"});
    assert_eq!(
        problems(&doc),
        [
            "return_point: expected an object, found an array",
            "waypoints[0]: missing field `lat`",
            "waypoints[1].alt_m: expected a number, found \"thirty\"",
            "waypoints[2].frame: expected one of \"relative\", \"amsl\", \"terrain\", found \"agl\"",
            "geofences[0]: expected exactly one of `polygon` or `circle`",
        ]
    );
}

#[test]
fn a_wrong_format_or_version_stops_the_reading() {
    let mut doc = copter_value();
    doc["format"] = json!("qgc-plan");
    doc["version"] = json!(2);
    doc["waypoints"][0]["lat"] = json!(99);
    assert_eq!(
        problems(&doc),
        [
            "format: format is \"qgc-plan\", expected \"mxd-mission\"",
            "version: version 2 is not supported; this build reads version 1"
        ]
    );
    let syntax = parse_json("{\"format\": ", &MissionLimits::default()).unwrap_err();
    assert_eq!(syntax.len(), 1);
    assert!(matches!(syntax.0[0].reason, MissionErrorKind::Syntax(_)));
    assert!(
        syntax.to_string().starts_with("not valid JSON: "),
        "{syntax}"
    );
}

#[test]
fn counts_and_limits_are_enforced() {
    let mut doc = copter_value();
    doc["waypoints"] = json!([]);
    assert_eq!(problems(&doc), ["waypoints: the mission has no waypoints"]);

    let limits = MissionLimits {
        max_waypoints: 4,
        max_fence_vertices: 4,
        max_alt_m: 100.0,
        ..MissionLimits::default()
    };
    assert_eq!(
        problems_with(&copter_value(), &limits),
        [
            "waypoints: 6 waypoints exceed the limit of 4",
            "geofences[0].polygon: 5 vertices exceed the limit of 4"
        ]
    );
}

#[test]
fn broken_polygons_are_refused() {
    let mut doc = copter_value();
    doc["geofences"] = json!([
        {"kind": "inclusion", "polygon": [[-35.36, 149.16], [-35.37, 149.16]]},
        {"kind": "exclusion", "polygon": [[-35.36, 149.16], [-35.37, 149.17], [-35.37, 149.16], [-35.36, 149.17]]},
        {"kind": "exclusion", "polygon": [[-35.36, 179.9], [-35.37, 179.9], [-35.37, -179.9]]},
        {"kind": "exclusion", "polygon": [[-35.36, 149.16], [-35.36, 149.16], [-35.37, 149.17], [-35.37, 149.16]]},
        {"kind": "exclusion", "polygon": [[-35.36, 149.16], [-35.37, 149.17], [-35.37, 149.16], 7]},
    ]);
    assert_eq!(
        problems(&doc),
        [
            "geofences[4].polygon[3]: expected a [lat, lon] pair, found 7",
            "geofences[0].polygon: a polygon needs at least 3 vertices, found 2",
            "geofences[1].polygon: the polygon crosses itself: the edge from vertex 0 meets the edge from vertex 2",
            "geofences[2].polygon: the fence spans 359.8° of longitude; fences wider than 180° or across the antimeridian are not supported",
            "geofences[3].polygon[1]: vertex 1 repeats the one before it",
        ]
    );
}

#[test]
fn a_closed_ring_is_accepted_without_its_repeated_vertex() {
    let mut doc = copter_value();
    let mut ring = doc["geofences"][0]["polygon"].as_array().unwrap().clone();
    ring.push(ring[0].clone());
    doc["geofences"][0]["polygon"] = Value::Array(ring);
    let m = parse_json(&doc.to_string(), &MissionLimits::default()).unwrap();
    let FenceShape::Polygon { vertices } = &m.fences[0].shape else {
        panic!()
    };
    assert_eq!(vertices.len(), 5);
}

#[test]
fn waypoints_legs_and_the_return_point_must_keep_to_the_fences() {
    let mut doc = copter_value();
    // Far east, outside the inclusion polygon.
    doc["waypoints"][2]["lon"] = json!(149.175);
    // Moves the exclusion circle onto the leg waypoints[3] → waypoints[4].
    doc["geofences"][1]["circle"]["lat"] = json!(-35.3616426);
    doc["geofences"][1]["circle"]["lon"] = json!(149.1657814);
    assert_eq!(
        problems(&doc),
        [
            "waypoints[2]: outside the inclusion fence geofences[0]",
            "waypoints[4]: the leg from waypoints[3] crosses the exclusion fence geofences[1]",
        ]
    );

    let mut doc = copter_value();
    doc["geofences"][1]["circle"] = json!({"lat": -35.363261, "lon": 149.16523, "radius_m": 10});
    assert_eq!(
        problems(&doc),
        ["return_point: inside the exclusion fence geofences[1]"]
    );
}

#[test]
fn a_leg_cutting_a_concave_corner_is_refused_though_its_ends_are_inside() {
    let mut doc = copter_value();
    // An L-shaped inclusion fence; the leg from waypoints[0] to waypoints[1] cuts its inner corner.
    doc["return_point"] =
        json!({"lat": -35.3630, "lon": 149.1650, "alt_m": 20, "frame": "relative"});
    doc["waypoints"] = json!([
        {"id": 1, "lat": -35.3600, "lon": 149.1650, "alt_m": 30, "frame": "relative"},
        {"id": 2, "lat": -35.3630, "lon": 149.1690, "alt_m": 30, "frame": "relative"},
    ]);
    doc["geofences"] = json!([{"kind": "inclusion", "polygon": [
        [-35.3640, 149.1640], [-35.3640, 149.1700], [-35.3620, 149.1700],
        [-35.3620, 149.1660], [-35.3590, 149.1660], [-35.3590, 149.1640]
    ]}]);
    assert_eq!(
        problems(&doc),
        ["waypoints[1]: the leg from waypoints[0] leaves the inclusion fence geofences[0]"]
    );
}

fn copter_mission() -> Mission {
    parse_json(&copter_text(), &MissionLimits::default()).unwrap()
}

#[test]
fn validate_catches_what_json_cannot_carry() {
    let mut m = copter_mission();
    m.waypoints[1].location.lat_deg = f64::NAN;
    m.waypoints[2].speed_m_s = Some(f64::INFINITY);
    m.fences[1].shape = FenceShape::Circle {
        center: LatLon::new(-35.3620, 149.1660),
        radius_m: f64::NAN,
    };
    m.takeoff_alt_m = 0.0;
    let errors = validate(&m, &MissionLimits::default()).unwrap_err();
    assert_eq!(
        errors.to_string(),
        "takeoff_alt_m: 0 must be greater than 0\n\
         waypoints[1].lat: NaN is not a finite number\n\
         waypoints[2].speed_m_s: inf is not a finite number\n\
         geofences[1].circle.radius_m: NaN is not a finite number"
    );
    assert_eq!(
        validate(&copter_mission(), &MissionLimits::default()),
        Ok(())
    );
}

#[test]
fn validate_checks_a_patched_route_against_the_fences() {
    let mut m = copter_mission();
    let mut middle = m.waypoints[1].clone();
    middle.id = 99;
    // Inside the exclusion circle.
    middle.location.lat_deg = -35.3616426;
    middle.location.lon_deg = 149.1668842;
    m.waypoints.insert(2, middle);
    m.fences.push(Fence {
        kind: FenceKind::Exclusion,
        shape: FenceShape::Polygon {
            vertices: vec![
                LatLon::new(-35.0, 149.0),
                LatLon::new(-35.0, 149.001),
                LatLon::new(-35.001, 149.0),
            ],
        },
    });
    let errors = validate(&m, &MissionLimits::default()).unwrap_err();
    assert_eq!(
        errors.iter().map(|e| e.path.as_str()).collect::<Vec<_>>(),
        ["waypoints[2]"]
    );
    assert_eq!(
        errors.to_string(),
        "waypoints[2]: inside the exclusion fence geofences[1]"
    );
}

#[test]
fn mission_limits_read_from_toml_with_defaults() {
    let limits: MissionLimits = toml::from_str("max_waypoints = 50").unwrap();
    assert_eq!(
        limits,
        MissionLimits {
            max_waypoints: 50,
            ..MissionLimits::default()
        }
    );
    assert_eq!(
        MissionLimits::default(),
        MissionLimits {
            max_waypoints: 500,
            max_fence_vertices: 10_000,
            max_alt_m: 500.0,
            pass_through_unknown: false,
            terrain: mxd_core::mission::Terrain::None,
        }
    );
    assert!(toml::from_str::<MissionLimits>("max_waypionts = 50").is_err());
}
