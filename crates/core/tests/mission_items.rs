//! Planned items fly as planned: every item kind a QGC plan carries is kept
//! param by param into the uploaded plan, the route the fence checks follow
//! is the one the items fly (loops, loiter circles, splines), terrain frames
//! are refused without terrain data, unknown commands are refused or
//! passed through by configuration, and a plan exports back as QGC wrote
//! it, complex items included.

use std::path::Path;

use mxd_core::executor::Variant;
use mxd_core::mission::build::build_plan;
use mxd_core::mission::item::{ItemKind, MissionItem, Nav, cmd};
use mxd_core::mission::route::{RouteEnd, flown_route};
use mxd_core::mission::{Mission, MissionLimits, PlanItem, export_plan, import_plan, validate};
use mxd_core::position::LatLon;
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

fn lines(text: &str, limits: &MissionLimits) -> Vec<String> {
    import_plan(text, "plan", limits)
        .unwrap_err()
        .to_string()
        .lines()
        .map(str::to_string)
        .collect()
}

/// The plan's simple items as (command, frame, params, autoContinue), nulls as NaN.
fn planned(plan: &Value) -> Vec<MissionItem> {
    plan["mission"]["items"]
        .as_array()
        .unwrap()
        .iter()
        .flat_map(|i| match i["type"].as_str() {
            Some("ComplexItem") => i["TransectStyleComplexItem"]["Items"]
                .as_array()
                .unwrap()
                .clone(),
            _ => vec![i.clone()],
        })
        .map(|i| {
            let p: Vec<f64> = i["params"]
                .as_array()
                .unwrap()
                .iter()
                .map(|v| v.as_f64().unwrap_or(f64::NAN))
                .collect();
            MissionItem {
                command: i["command"].as_u64().unwrap() as u16,
                frame: i["frame"].as_u64().unwrap() as u8,
                params: p.try_into().unwrap(),
                autocontinue: i["autoContinue"].as_bool().unwrap(),
            }
        })
        .collect()
}

#[test]
fn every_item_kind_is_kept_and_uploaded_as_planned() {
    let text = fixture("qgc-every-kind.plan");
    let m = import_plan(&text, "every-kind", &limits()).unwrap();
    let plan: Value = serde_json::from_str(&text).unwrap();
    assert_eq!(m.items, planned(&plan), "every param of every item");
    let kinds: Vec<ItemKind> = m.items.iter().map(MissionItem::kind).collect();
    assert!(kinds.contains(&ItemKind::Jump));
    assert!(kinds.contains(&ItemKind::LandStart));
    assert_eq!(
        kinds
            .iter()
            .filter(|k| **k == ItemKind::PassThrough)
            .count(),
        16
    );
    for nav in [
        Nav::Takeoff,
        Nav::Waypoint,
        Nav::SplineWaypoint,
        Nav::LoiterTurns,
        Nav::LoiterTime,
        Nav::LoiterToAlt,
        Nav::Land,
    ] {
        assert!(kinds.contains(&ItemKind::Navigation(nav)), "{nav:?}");
    }
    assert_eq!(validate(&m, &limits()), Ok(()));
    // Both airframes upload the items unchanged: the plan takes off and
    // lands by itself, so mxd adds nothing.
    for variant in [Variant::Multirotor, Variant::FixedWing] {
        let p = build_plan(&m, variant);
        let uploaded: Vec<MissionItem> = p
            .items
            .iter()
            .map(|i| match i {
                PlanItem::Planned { item, .. } => item.clone(),
                other => panic!("{variant:?}: mxd added {other:?}"),
            })
            .collect();
        assert_eq!(uploaded, m.items, "{variant:?}");
        // Progress names the planned item: waypoint ids are item numbers.
        assert_eq!(p.items[2].waypoint_id(), Some(3));
        assert_eq!(p.items[1].waypoint_id(), None);
    }
}

/// Every plan fixture mxd accepts, and whether it has complex items.
const PLANS: [(&str, bool); 7] = [
    ("qgc-every-kind.plan", false),
    ("qgc-survey.plan", true),
    ("qgc-plane-survey-corridor.plan", true),
    ("qgc-copter-ardupilot.plan", false),
    ("qgc-px4-land.plan", false),
    ("qgc-upstream/ArduPilotSITL-ArduCopter.plan", false),
    ("qgc-upstream/ArduPilotSITL-ArduPlane.plan", false),
];

/// The ground declared flat, for the terrain items of the upstream plans.
fn flat() -> MissionLimits {
    MissionLimits {
        terrain: mxd_core::mission::Terrain::Flat,
        ..limits()
    }
}

/// Each top-level item's `type`, and `complexItemType` for a complex one.
fn item_types(plan: &Value) -> Vec<String> {
    plan["mission"]["items"]
        .as_array()
        .unwrap()
        .iter()
        .map(|i| match i["complexItemType"].as_str() {
            Some(kind) => format!("ComplexItem/{kind}"),
            None => i["type"].as_str().unwrap().to_string(),
        })
        .collect()
}

fn complex_items(plan: &Value) -> Vec<Value> {
    plan["mission"]["items"]
        .as_array()
        .unwrap()
        .iter()
        .filter(|i| i["type"] == "ComplexItem")
        .cloned()
        .collect()
}

/// The plan-level settings QGC reads, as numbers.
fn plan_settings(plan: &Value) -> Vec<Option<f64>> {
    [
        "firmwareType",
        "vehicleType",
        "cruiseSpeed",
        "hoverSpeed",
        "globalPlanAltitudeMode",
    ]
    .iter()
    .map(|k| plan["mission"][k].as_f64())
    .collect()
}

fn doc(text: &str) -> Value {
    serde_json::from_str(text).unwrap()
}

#[test]
fn a_plan_round_trips_through_the_mission_item_by_item() {
    for (name, has_complex) in PLANS {
        let text = fixture(name);
        let original = doc(&text);
        let m = import_plan(&text, "round-trip", &flat()).unwrap_or_else(|e| panic!("{name}: {e}"));
        let exported = export_plan(&m);
        let back = doc(&exported);
        // Every item and param as planned; a null AltitudeMode 3 altitude
        // (the upstream plans) is the one mxd computed and flew, written
        // as AMSL.
        assert_eq!(planned(&back), m.items, "{name}: items and params");
        if !name.starts_with("qgc-upstream") {
            assert_eq!(planned(&original), m.items, "{name}");
        }
        // QGC gets back the plan it wrote: its complex items as it saved
        // them, in their place, and its vehicle and speeds.
        assert_eq!(item_types(&back), item_types(&original), "{name}");
        assert_eq!(complex_items(&back), complex_items(&original), "{name}");
        assert_eq!(complex_items(&back).is_empty(), !has_complex, "{name}");
        assert_eq!(plan_settings(&back), plan_settings(&original), "{name}");
        let again = import_plan(&exported, "round-trip", &flat()).unwrap();
        assert_eq!(again, m, "{name}");
        assert_eq!(export_plan(&again), exported, "{name}: deterministic");
    }
}

#[test]
fn items_after_a_complex_item_are_numbered_as_qgc_numbers_them() {
    let text = fixture("qgc-plane-survey-corridor.plan");
    let m = import_plan(&text, "numbers", &limits()).unwrap();
    let back = doc(&export_plan(&m));
    // The survey's eight items and the corridor's six take a sequence
    // number each, as QGC counts them; the DO_JUMP names its target by it.
    let jump_ids: Vec<u64> = back["mission"]["items"]
        .as_array()
        .unwrap()
        .iter()
        .filter_map(|i| i["doJumpId"].as_u64())
        .collect();
    assert_eq!(jump_ids, [1, 2, 11, 18, 19, 20]);
    assert_eq!(back["mission"]["items"][6]["command"], 177);
    assert_eq!(back["mission"]["items"][6]["params"][0], 11.0);
    assert_eq!(m.items[18].params[0], 11.0, "item 11 is waypoint A");
    assert_eq!(m.items[10].command, 16);
    // One more item before them: the complex items' generated items, and
    // every item after them, number one further on.
    let mut shifted = m.clone();
    shifted.items.insert(1, m.items[1].clone());
    for area in &mut shifted.areas {
        area.first_item += 1;
    }
    shifted.items[19].params[0] = 12.0;
    let back = doc(&export_plan(&shifted));
    let items = back["mission"]["items"].as_array().unwrap();
    let generated_ids = |i: &Value| -> Vec<u64> {
        i["TransectStyleComplexItem"]["Items"]
            .as_array()
            .unwrap()
            .iter()
            .map(|g| g["doJumpId"].as_u64().unwrap())
            .collect()
    };
    assert_eq!(generated_ids(&items[3]), (4..=11).collect::<Vec<_>>());
    assert_eq!(generated_ids(&items[5]), (13..=18).collect::<Vec<_>>());
    let jump_ids: Vec<u64> = items
        .iter()
        .filter_map(|i| i["doJumpId"].as_u64())
        .collect();
    assert_eq!(jump_ids, [1, 2, 3, 12, 19, 20, 21]);
    let again = import_plan(&back.to_string(), "numbers", &limits()).unwrap();
    assert_eq!(again.items, shifted.items);
    let areas = |m: &Mission| -> Vec<(String, usize, usize)> {
        m.areas
            .iter()
            .map(|a| (a.kind.clone(), a.first_item, a.item_count))
            .collect()
    };
    assert_eq!(areas(&again), areas(&shifted));
}

/// The plane fixture's item types exported with its survey's `flown` items
/// as simple items, the corridor still a complex item.
fn survey_as_simple_items(flown: usize) -> Vec<&'static str> {
    let mut types = vec!["SimpleItem"; 2 + flown];
    types.extend([
        "SimpleItem",
        "ComplexItem/CorridorScan",
        "SimpleItem",
        "SimpleItem",
        "SimpleItem",
    ]);
    types
}

#[test]
fn a_complex_item_whose_items_changed_is_written_as_the_items_flown() {
    let text = fixture("qgc-plane-survey-corridor.plan");
    let mut m = import_plan(&text, "patched", &limits()).unwrap();
    // A transect end moved (as a patch in flight would): the survey no
    // longer describes what is flown; the corridor still does.
    let moved = m.areas[0].first_item + 2;
    m.items[moved].params[4] += 0.0001;
    let back = doc(&export_plan(&m));
    assert_eq!(item_types(&back), survey_as_simple_items(8));
    assert_eq!(complex_items(&back), complex_items(&doc(&text))[1..]);
    let again = import_plan(&back.to_string(), "patched", &limits()).unwrap();
    assert_eq!(again.items, m.items);
    assert_eq!(again.areas.len(), 1);
    assert_eq!(again.areas[0].kind, "CorridorScan");
    assert_eq!(again.areas[0].first_item, m.areas[1].first_item);
}

#[test]
fn a_complex_item_a_do_jump_jumps_into_is_written_as_simple_items() {
    // QGC resolves a jump only to a simple item, so a plan jumping into the
    // corridor's items is written with them as simple items.
    let text = fixture("qgc-plane-survey-corridor.plan");
    let mut m = import_plan(&text, "jump", &limits()).unwrap();
    let corridor = &m.areas[1];
    let target = corridor.first_item + 2;
    let jump = m
        .items
        .iter()
        .position(|i| i.command == cmd::DO_JUMP)
        .unwrap();
    m.items[jump].params[0] = (target + 1) as f64;
    let back = doc(&export_plan(&m));
    let kinds = item_types(&back);
    assert_eq!(
        kinds
            .iter()
            .filter(|k| k.starts_with("ComplexItem"))
            .count(),
        1
    );
    assert_eq!(kinds[2], "ComplexItem/survey");
    let again = import_plan(&back.to_string(), "jump", &limits()).unwrap();
    assert_eq!(again.items, m.items);
}

#[test]
fn an_exported_plan_is_for_the_vehicle_it_was_planned_for() {
    let mut m = import_plan(
        &fixture("qgc-upstream/ArduPilotSITL-ArduPlane.plan"),
        "p",
        &flat(),
    )
    .unwrap();
    let plan = doc(&export_plan(&m));
    assert_eq!(
        plan_settings(&plan),
        [Some(3.0), Some(1.0), Some(15.0), Some(5.0), Some(0.0)]
    );
    m.plan_meta = None;
    let plan = doc(&export_plan(&m));
    assert_eq!(
        plan_settings(&plan),
        [Some(3.0), Some(2.0), Some(15.0), Some(5.0), Some(0.0)]
    );
}

#[test]
fn a_survey_flies_its_generated_items_with_the_camera_and_keeps_its_polygon() {
    let m = import_plan(&fixture("qgc-survey.plan"), "survey", &limits()).unwrap();
    let commands: Vec<u16> = m.items.iter().map(|i| i.command).collect();
    assert_eq!(commands, [22, 178, 206, 16, 16, 16, 16, 16, 16, 206, 21]);
    assert_eq!(m.items[2].params[0], 20.0, "camera triggers every 20 m");
    assert_eq!(
        m.items[9].params[0], 0.0,
        "and stops after the last transect"
    );
    assert_eq!(m.areas.len(), 1);
    let area = &m.areas[0];
    assert_eq!(area.kind, "survey");
    assert_eq!(area.outline.len(), 4);
    assert_eq!((area.first_item, area.item_count), (2, 8));
    assert_eq!(m.waypoints.len(), 7, "six transect ends and the landing");
    // An error inside the survey is reported at its place in the plan.
    let mut plan: Value = serde_json::from_str(&fixture("qgc-survey.plan")).unwrap();
    plan["mission"]["items"][2]["TransectStyleComplexItem"]["Items"][1]["params"][4] = json!(95.0);
    assert_eq!(
        lines(&plan.to_string(), &limits()),
        ["mission.items[2].TransectStyleComplexItem.Items[1].params[4]: 95 is outside -90..=90"]
    );
    // A complex item QGC saved without its items cannot be flown.
    plan["mission"]["items"][2]["TransectStyleComplexItem"]
        .as_object_mut()
        .unwrap()
        .remove("Items");
    assert_eq!(
        lines(&plan.to_string(), &limits()),
        [
            "mission.items[2]: complex item \"survey\" has no generated items (TransectStyleComplexItem.Items)"
        ]
    );
}

/// Home, and a point `north_m`, `east_m` from it.
fn offset(north_m: f64, east_m: f64) -> LatLon {
    let home = LatLon::new(-35.363261, 149.16523);
    let p = home.destination(0.0, north_m);
    p.destination(90.0, east_m)
}

fn waypoint(jump_id: usize, north_m: f64, east_m: f64) -> Value {
    let p = offset(north_m, east_m);
    json!({"type": "SimpleItem", "command": 16, "frame": 3, "doJumpId": jump_id, "autoContinue": true,
           "params": [0, 0, 0, null, p.lat_deg, p.lon_deg, 30]})
}

fn plan_with(items: Vec<Value>, circles: Vec<Value>, polygons: Vec<Value>) -> String {
    let mut all = vec![
        json!({"type": "SimpleItem", "command": 22, "frame": 3, "doJumpId": 0,
        "autoContinue": true, "params": [0, 0, 0, null, 0, 0, 30]}),
    ];
    all.extend(items);
    json!({"fileType": "Plan", "version": 1,
           "geoFence": {"version": 2, "circles": circles, "polygons": polygons},
           "mission": {"version": 2, "firmwareType": 3, "items": all,
                       "plannedHomePosition": [-35.363261, 149.16523, 584.0]},
           "rallyPoints": {"version": 2, "points": []}})
    .to_string()
}

fn exclusion(center: LatLon, radius_m: f64) -> Value {
    json!({"inclusion": false, "version": 1,
           "circle": {"center": [center.lat_deg, center.lon_deg], "radius": radius_m}})
}

#[test]
fn a_do_jump_loop_is_checked_on_the_leg_only_the_jump_flies() {
    // A, B, C then back to A: the C→A diagonal crosses the circle, the
    // legs in item order (A→B, B→C, C→D) do not.
    let loop_plan = |repeat: i64| {
        plan_with(
            vec![
                waypoint(1, 200.0, 0.0),
                waypoint(2, 200.0, 200.0),
                waypoint(3, 0.0, 200.0),
                json!({"type": "SimpleItem", "command": 177, "frame": 2, "doJumpId": 4,
                       "autoContinue": true, "params": [1, repeat, 0, 0, 0, 0, 0]}),
                waypoint(5, 0.0, 250.0),
            ],
            vec![exclusion(offset(100.0, 100.0), 20.0)],
            vec![],
        )
    };
    assert_eq!(
        lines(&loop_plan(2), &limits()),
        [
            "mission.items[1]: the leg from mission.items[3] crosses the exclusion fence geofences[0]"
        ]
    );
    // Zero repeats: the jump is never taken, and the route is fine.
    let m = import_plan(&loop_plan(0), "no-loop", &limits()).unwrap();
    // The jump target became the item number on the wire (doJumpId 1 is item 2).
    assert_eq!(m.items[4].params[0], 2.0);
    let route = flown_route(&m.items, offset(0.0, 0.0), offset(0.0, 0.0)).unwrap();
    assert_eq!(route.end, RouteEnd::Finished);
    // A jump to an item that is not there is refused.
    let mut bad: Value = serde_json::from_str(&loop_plan(1)).unwrap();
    bad["mission"]["items"][4]["params"][0] = json!(42);
    assert_eq!(
        lines(&bad.to_string(), &limits()),
        ["mission.items[4].params[0]: DO_JUMP to item 42, but the mission has items 1..=6"]
    );
}

#[test]
fn a_spline_route_is_checked_along_its_curve() {
    let spline = |command: u16| {
        let p = offset(0.0, 300.0);
        let route = vec![
            waypoint(1, 300.0, 0.0),
            json!({"type": "SimpleItem", "command": command, "frame": 3, "doJumpId": 2,
                   "autoContinue": true, "params": [0, 0, 0, 0, p.lat_deg, p.lon_deg, 30]}),
            waypoint(3, -300.0, 300.0),
        ];
        (route, p)
    };
    // Where the curve bulges out from the straight leg.
    let (route, _) = spline(cmd::NAV_SPLINE_WAYPOINT);
    let m = import_plan(&plan_with(route.clone(), vec![], vec![]), "s", &limits()).unwrap();
    let flown = flown_route(&m.items, offset(0.0, 0.0), offset(0.0, 0.0)).unwrap();
    let bulge = flown
        .points
        .iter()
        .filter(|p| p.item == Some(2))
        .map(|p| p.position)
        .nth(3)
        .unwrap();
    let chord_mid = offset(150.0, 150.0);
    assert!(
        bulge.distance_m(&chord_mid) > 20.0,
        "the curve leaves the chord"
    );
    let fence = vec![exclusion(bulge, 8.0)];
    assert_eq!(
        lines(&plan_with(route, fence.clone(), vec![]), &limits()),
        ["mission.items[2]: inside the exclusion fence geofences[0]"]
    );
    // The same positions as straight waypoints pass by the circle.
    let (straight, _) = spline(cmd::NAV_WAYPOINT);
    assert!(import_plan(&plan_with(straight, fence, vec![]), "w", &limits()).is_ok());
}

#[test]
fn a_loiter_circle_must_fit_inside_the_fence() {
    let square = |half_m: f64| {
        json!({"inclusion": true, "version": 1, "polygon": [
            [offset(-half_m, -half_m).lat_deg, offset(-half_m, -half_m).lon_deg],
            [offset(-half_m, half_m).lat_deg, offset(-half_m, half_m).lon_deg],
            [offset(half_m, half_m).lat_deg, offset(half_m, half_m).lon_deg],
            [offset(half_m, -half_m).lat_deg, offset(half_m, -half_m).lon_deg]]})
    };
    let loiter = |radius_m: f64| {
        let c = offset(100.0, 0.0);
        plan_with(
            vec![
                json!({"type": "SimpleItem", "command": 18, "frame": 3, "doJumpId": 1,
                "autoContinue": true, "params": [2, 0, radius_m, 1, c.lat_deg, c.lon_deg, 30]}),
            ],
            vec![],
            vec![square(150.0)],
        )
    };
    assert!(import_plan(&loiter(30.0), "small", &limits()).is_ok());
    assert_eq!(
        lines(&loiter(80.0), &limits()),
        ["mission.items[1]: outside the inclusion fence geofences[0]"]
    );
}

#[test]
fn terrain_relative_items_are_refused_without_terrain_data() {
    assert_eq!(
        lines(
            &fixture("qgc-upstream/ArduPilotSITL-ArduCopter.plan"),
            &limits()
        ),
        [
            "mission.items[5].params[6]: AltitudeMode 3 (calculated above terrain) with a null altitude: QGC had no terrain data to compute the AMSL altitude, and mxd has none either; where the ground is flat at home's height, declare it with `[mission] terrain = \"flat\"` in the daemon's configuration, else plan the item relative to home or AMSL",
            "mission.items[7].frame: a terrain-relative altitude (frame 10) needs terrain data, and mxd has none here: the height above ground of this item cannot be checked; plan it relative to home or AMSL, or, where the ground really is flat at home's height (a flat field, a simulator), declare it with `[mission] terrain = \"flat\"` in the daemon's configuration",
        ]
    );
    assert_eq!(
        lines(
            &fixture("qgc-upstream/ArduPilotSITL-ArduPlane.plan"),
            &limits()
        ),
        [
            "mission.items[3].params[6]: AltitudeMode 3 (calculated above terrain) with a null altitude: QGC had no terrain data to compute the AMSL altitude, and mxd has none either; where the ground is flat at home's height, declare it with `[mission] terrain = \"flat\"` in the daemon's configuration, else plan the item relative to home or AMSL",
            "mission.items[4].frame: a terrain-relative altitude (frame 10) needs terrain data, and mxd has none here: the height above ground of this item cannot be checked; plan it relative to home or AMSL, or, where the ground really is flat at home's height (a flat field, a simulator), declare it with `[mission] terrain = \"flat\"` in the daemon's configuration",
        ]
    );
}

#[test]
fn amsl_altitudes_are_checked_above_the_planned_home() {
    let p = offset(100.0, 0.0);
    let amsl = |alt: f64| {
        plan_with(
            vec![
                json!({"type": "SimpleItem", "command": 16, "frame": 0, "doJumpId": 1,
                "autoContinue": true, "params": [0, 0, 0, null, p.lat_deg, p.lon_deg, alt]}),
            ],
            vec![],
            vec![],
        )
    };
    assert!(import_plan(&amsl(634.0), "ok", &limits()).is_ok());
    assert_eq!(
        lines(&amsl(570.0), &limits()),
        ["mission.items[1].params[6]: 570 m AMSL is -14 m above the planned home; allowed 0..=500"]
    );
}

#[test]
fn unknown_commands_are_refused_unless_passed_through() {
    let text = plan_with(
        vec![
            waypoint(1, 100.0, 0.0),
            json!({"type": "SimpleItem", "command": 31010, "frame": 2, "doJumpId": 2,
                   "autoContinue": false, "params": [1, 2, 3, 4, 5, 6, 7]}),
        ],
        vec![],
        vec![],
    );
    assert_eq!(
        lines(&text, &limits()),
        [
            "mission.items[2].command: command 31010 is not known to mxd; set mission.pass_through_unknown = true to upload it unchanged"
        ]
    );
    let open = MissionLimits {
        pass_through_unknown: true,
        ..limits()
    };
    let m = import_plan(&text, "open", &open).unwrap();
    assert_eq!(
        m.items[2],
        MissionItem {
            command: 31010,
            frame: 2,
            params: [1.0, 2.0, 3.0, 4.0, 5.0, 6.0, 7.0],
            autocontinue: false,
        }
    );
    assert!(matches!(
        build_plan(&m, Variant::Multirotor).items[2],
        PlanItem::Planned { .. }
    ));
    // The configuration key is `mission.pass_through_unknown`.
    let config =
        mxd_core::config::Config::from_toml_str("[mission]\npass_through_unknown = true\n")
            .unwrap();
    assert!(config.executor.mission_limits.pass_through_unknown);
}

#[test]
fn null_params_the_autopilot_cannot_store_are_refused_for_ardupilot() {
    let p = offset(100.0, 0.0);
    let text = plan_with(
        vec![
            json!({"type": "SimpleItem", "command": 19, "frame": 3, "doJumpId": 1,
            "autoContinue": true, "params": [10, 0, 0, null, p.lat_deg, p.lon_deg, 30]}),
        ],
        vec![],
        vec![],
    );
    assert_eq!(
        lines(&text, &limits()),
        [
            "mission.items[1].params[3]: param 4 of NAV_LOITER_TIME (19) is null (NaN), which the autopilot cannot store"
        ]
    );
    // PX4 reads null as "unset".
    let mut px4: Value = serde_json::from_str(&text).unwrap();
    px4["mission"]["firmwareType"] = json!(12);
    assert!(import_plan(&px4.to_string(), "px4", &limits()).is_ok());
}

#[test]
fn vtol_rtl_and_endless_loiter_items_import_and_end_the_route() {
    let p = offset(100.0, 0.0);
    let item = |id: usize, command: u16, frame: u8, pos: bool| {
        let (lat, lon) = if pos {
            (p.lat_deg, p.lon_deg)
        } else {
            (0.0, 0.0)
        };
        json!({"type": "SimpleItem", "command": command, "frame": frame, "doJumpId": id,
               "autoContinue": true, "params": [0, 0, 0, 0, lat, lon, 30]})
    };
    let text = plan_with(
        vec![
            item(1, cmd::NAV_VTOL_TAKEOFF, 3, true),
            item(2, cmd::NAV_LOITER_UNLIM, 3, true),
        ],
        vec![],
        vec![],
    );
    let m = import_plan(&text, "vtol", &limits()).unwrap();
    let route = flown_route(&m.items, offset(0.0, 0.0), offset(0.0, 0.0)).unwrap();
    assert_eq!(route.end, RouteEnd::LoiterForever);
    let text = plan_with(
        vec![
            item(1, cmd::NAV_RETURN_TO_LAUNCH, 2, false),
            item(2, cmd::NAV_VTOL_LAND, 3, true),
        ],
        vec![],
        vec![],
    );
    let m = import_plan(&text, "rtl", &limits()).unwrap();
    let route = flown_route(&m.items, offset(0.0, 0.0), offset(0.0, 0.0)).unwrap();
    assert_eq!(route.end, RouteEnd::ReturnToLaunch);
    assert_eq!(m.items[2].nav(), Some(Nav::VtolLand));
}

#[test]
fn with_the_ground_declared_flat_the_qgc_test_plans_import() {
    let flat = MissionLimits {
        terrain: mxd_core::mission::Terrain::Flat,
        ..limits()
    };
    for (name, item, above_ground_m) in [
        ("qgc-upstream/ArduPilotSITL-ArduCopter.plan", 5, 80.0),
        ("qgc-upstream/ArduPilotSITL-ArduPlane.plan", 3, 150.0),
    ] {
        let text = fixture(name);
        let m = import_plan(&text, "qgc-sitl", &flat).unwrap_or_else(|e| panic!("{name}: {e}"));
        // Every item as planned, but the AMSL altitude QGC could not compute
        // without terrain data: the flat ground's height plus the planned
        // height above it, as QGC would have written it.
        let mut expected = planned(&serde_json::from_str(&text).unwrap());
        assert!(expected[item].params[6].is_nan());
        expected[item].params[6] = 584.0 + above_ground_m;
        assert_eq!(m.items, expected, "{name}");
        assert_eq!(validate(&m, &flat), Ok(()), "{name}");
    }
    let config =
        mxd_core::config::Config::from_toml_str("[mission]\nterrain = \"flat\"\n").unwrap();
    assert_eq!(
        config.mission_limits().terrain,
        mxd_core::mission::Terrain::Flat
    );
    assert_eq!(
        config.executor.mission_limits.terrain,
        mxd_core::mission::Terrain::Flat
    );
}

/// A middle waypoint patched in flight into the plane plan: `next` is the
/// waypoint it goes before, the target half way along the leg to it.
fn patched_before(m: &Mission, next: usize) -> Result<Mission, mxd_core::patch::PatchRejected> {
    let (from, to) = (m.waypoints[next - 1].location, m.waypoints[next].location);
    let target = mxd_core::position::Location {
        lat_deg: (from.lat_deg + to.lat_deg) / 2.0,
        lon_deg: (from.lon_deg + to.lon_deg) / 2.0,
        ..to
    };
    let fences = mxd_core::geofence::FenceSet::new(&m.fences);
    mxd_core::patch::insert_middle_waypoint(m, next, from, target, &fences, &limits())
}

#[test]
fn a_middle_waypoint_between_complex_items_exports_both_as_qgc_planned_them() {
    let text = fixture("qgc-plane-survey-corridor.plan");
    let m = import_plan(&text, "patched", &limits()).unwrap();
    // Before item 11, the waypoint between the survey and the corridor.
    let patched = patched_before(&m, 6).unwrap();
    assert_eq!(patched.items.len(), m.items.len() + 1);
    assert_eq!(patched.items[10].command, cmd::NAV_WAYPOINT);
    assert_eq!(patched.items[11], m.items[10]);
    assert_eq!(
        patched.items[19].params[0], 12.0,
        "the DO_JUMP still jumps to item 11's"
    );
    let back = doc(&export_plan(&patched));
    assert_eq!(
        item_types(&back),
        [
            "SimpleItem",
            "SimpleItem",
            "ComplexItem/survey",
            "SimpleItem",
            "SimpleItem",
            "ComplexItem/CorridorScan",
            "SimpleItem",
            "SimpleItem",
            "SimpleItem",
        ]
    );
    assert_eq!(complex_items(&back).len(), 2);
    let again = import_plan(&back.to_string(), "patched", &limits()).unwrap();
    assert_eq!(again.items, patched.items);
    assert_eq!(again.areas[1].first_item, 12);
}

#[test]
fn a_middle_waypoint_inside_a_survey_exports_the_survey_as_the_items_flown() {
    let text = fixture("qgc-plane-survey-corridor.plan");
    let m = import_plan(&text, "patched", &limits()).unwrap();
    // Before item 6, the survey's third waypoint.
    let patched = patched_before(&m, 2).unwrap();
    assert_eq!(patched.areas[0].item_count, 9);
    let back = doc(&export_plan(&patched));
    assert_eq!(item_types(&back), survey_as_simple_items(9));
    // Inside the DO_JUMP loop (items 11-19) it would be flown on every pass.
    assert_eq!(
        patched_before(&m, 8).unwrap_err(),
        mxd_core::patch::PatchRejected::InsideJumpLoop { jump_item: 19 }
    );
}

proptest::proptest! {
    #![proptest_config(proptest::test_runner::Config::default())]

    /// A middle waypoint patched into a planned mission, anywhere along its
    /// route, changes no planned item: taking it out again (and moving the
    /// DO_JUMP targets back) gives the plan's items, the planned waypoints
    /// keep their ids, the new item sits just before the next waypoint's,
    /// and the patched mission validates. Or the patch is refused.
    #[test]
    fn a_planned_patch_changes_no_planned_item(
        plan in proptest::sample::select(vec!["qgc-every-kind.plan", "qgc-plane-survey-corridor.plan"]),
        pick in 0.0f64..1.0,
        along in 0.0f64..1.0,
        aside_m in -60.0f64..60.0,
    ) {
        let m = import_plan(&fixture(plan), "prop", &flat()).unwrap();
        let next = 1 + ((m.waypoints.len() - 1) as f64 * pick) as usize;
        let from = m.waypoints[next - 1].location;
        let to = m.waypoints.get(next).map_or(m.return_point, |w| w.location);
        let on_leg = LatLon::new(
            from.lat_deg + (to.lat_deg - from.lat_deg) * along,
            from.lon_deg + (to.lon_deg - from.lon_deg) * along,
        );
        let aside = on_leg.destination(from.lat_lon().bearing_deg(&to.lat_lon()) + 90.0, aside_m);
        let target = mxd_core::position::Location {
            lat_deg: aside.lat_deg,
            lon_deg: aside.lon_deg,
            ..to
        };
        let fences = mxd_core::geofence::FenceSet::new(&m.fences);
        let Ok(patched) =
            mxd_core::patch::insert_middle_waypoint(&m, next, from, target, &fences, &flat())
        else {
            return Ok(());
        };
        proptest::prop_assert!(validate(&patched, &flat()).is_ok());
        let middle = patched.waypoints[next].id;
        let at = patched
            .items
            .iter()
            .position(|i| i.command == cmd::NAV_WAYPOINT && i.params[4] == target.lat_deg)
            .unwrap();
        let mut undone = patched.items.clone();
        undone.remove(at);
        for it in &mut undone {
            if it.command == cmd::DO_JUMP && it.params[0] > (at + 1) as f64 {
                it.params[0] -= 1.0;
            }
        }
        proptest::prop_assert_eq!(&undone, &m.items);
        let kept: Vec<_> = patched.waypoints.iter().filter(|w| w.id != middle).cloned().collect();
        proptest::prop_assert_eq!(&kept, &m.waypoints);
        proptest::prop_assert!(middle as usize > m.items.len());
        if let Some(w) = m.waypoints.get(next) {
            proptest::prop_assert_eq!(Some(&m.items[w.id as usize - 1]), patched.items.get(at + 1));
        }
    }
}

/// QGC saves a structure scan without its items; mxd builds the ones QGC
/// builds (`mission::structure`): 4 + 2 layers × (4 corners + 3) between
/// the take-off and the RTL, flown round the building 8 m out, and exports
/// the scan back as QGC saved it.
#[test]
fn a_structure_scan_flies_the_items_qgc_builds_for_it_and_exports_as_saved() {
    let text = fixture("qgc-structure-scan.plan");
    let m = import_plan(&text, "structure", &limits()).unwrap();
    assert_eq!(m.items.len(), 1 + 18 + 1);
    assert_eq!(m.areas.len(), 1);
    assert_eq!(m.areas[0].kind, "StructureScan");
    assert_eq!((m.areas[0].first_item, m.areas[0].item_count), (1, 18));
    assert_eq!(m.areas[0].outline.len(), 4);
    assert_eq!(
        m.items[2].command,
        cmd::DO_SET_ROI_LOCATION,
        "an ArduPilot plan points the camera by location"
    );
    let building = &m.areas[0].outline;
    let orbit: Vec<LatLon> = m.items[3..17]
        .iter()
        .filter(|i| i.command == cmd::NAV_WAYPOINT)
        .map(|i| LatLon::new(i.params[4], i.params[5]))
        .collect();
    assert_eq!(orbit.len(), 10);
    for p in &orbit {
        let nearest = building
            .iter()
            .map(|b| b.distance_m(p))
            .fold(f64::MAX, f64::min);
        assert!(
            (nearest - 8.0 * 2f64.sqrt()).abs() < 0.1,
            "a corner 8 m out on both edges: {nearest}"
        );
    }
    let back = doc(&export_plan(&m));
    assert_eq!(
        item_types(&back),
        ["SimpleItem", "ComplexItem/StructureScan", "SimpleItem"]
    );
    assert_eq!(complex_items(&back), complex_items(&doc(&text)));
    assert_eq!(back["mission"]["items"][2]["doJumpId"], 20);
    let again = import_plan(&back.to_string(), "structure", &limits()).unwrap();
    assert_eq!(again, m);
}

#[test]
fn a_structure_scan_planned_for_px4_points_the_camera_as_qgc_does() {
    let mut plan = doc(&fixture("qgc-structure-scan.plan"));
    plan["mission"]["firmwareType"] = json!(12);
    let m = import_plan(&plan.to_string(), "structure", &limits()).unwrap();
    assert_eq!(m.items[2].command, cmd::DO_SET_ROI_WPNEXT_OFFSET);
    assert_eq!(m.items[2].params, [0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 90.0]);
    plan["mission"]["items"][1]["Layers"] = json!(3);
    let refused = lines(&plan.to_string(), &limits());
    assert_eq!(
        refused[..1],
        [
            "mission.items[1]: StructureScan: Layers is 3, but StructureHeight, ScanBottomAlt and CameraCalc.AdjustedFootprintFrontal give 2 layers, which is what QGC shows on loading it"
        ]
    );
}
