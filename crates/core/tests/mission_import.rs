//! Mission files told apart by their content, and the one rule for an item
//! at lat/lon 0.

use std::path::Path;

use mxd_core::mission::{
    MissionFormat, MissionLimits, Terrain, detect_format, import_mission, import_waypoints,
};

fn read(path: &str) -> String {
    let path = Path::new(env!("CARGO_MANIFEST_DIR")).join(path);
    std::fs::read_to_string(&path).unwrap_or_else(|e| panic!("{}: {e}", path.display()))
}

const AUTOTEST: &str = "../../tests/fixtures/missions/ardupilot-autotest-do-change-speed.waypoints";
const QGC_COPTER: &str = "tests/fixtures/qgc-upstream/ArduPilotSITL-ArduCopter.plan";

#[test]
fn each_format_is_told_by_what_the_file_holds() {
    assert_eq!(
        detect_format(&read(AUTOTEST)),
        Some(MissionFormat::Waypoints)
    );
    assert_eq!(
        detect_format(&read(QGC_COPTER)),
        Some(MissionFormat::QgcPlan)
    );
    let json = read("../../tests/fixtures/missions/copter-long-leg.json");
    assert_eq!(detect_format(&json), Some(MissionFormat::Json));
    // A byte-order mark and leading blank lines change nothing.
    let bom = format!("\u{feff}\n\n{}", read(AUTOTEST));
    let (format, m) = import_mission(&bom, "autotest", &MissionLimits::default()).unwrap();
    assert_eq!(format, MissionFormat::Waypoints);
    assert_eq!(m.id.0, "autotest");
    let (format, _) = import_mission(&json, "ignored", &MissionLimits::default()).unwrap();
    assert_eq!(format, MissionFormat::Json);
    let flat = MissionLimits {
        terrain: Terrain::Flat,
        ..MissionLimits::default()
    };
    let (format, _) = import_mission(&read(QGC_COPTER), "qgc", &flat).unwrap();
    assert_eq!(format, MissionFormat::QgcPlan);
}

#[test]
fn text_that_is_no_mission_says_what_mxd_reads() {
    let err = import_mission("hello\nworld", "x", &MissionLimits::default())
        .unwrap_err()
        .to_string();
    assert!(err.contains("not a mission file"), "{err}");
    assert!(err.contains("QGC WPL 110"), "{err}");
    assert!(!err.contains("not valid JSON"), "{err}");
}

#[test]
fn a_terrain_refusal_names_the_way_out() {
    let err = import_mission(&read(QGC_COPTER), "qgc", &MissionLimits::default())
        .unwrap_err()
        .to_string();
    assert!(err.contains("frame 10"), "{err}");
    assert!(err.contains("[mission] terrain = \"flat\""), "{err}");
}

/// A home line, a take-off, then `item`, then a landing, in WPL form.
fn wpl_with(item: &str) -> String {
    [
        "QGC WPL 110",
        "0\t1\t0\t16\t0\t0\t0\t0\t-35.363262\t149.165237\t584.09\t1",
        "1\t0\t3\t22\t0\t0\t0\t0\t0\t0\t20\t1",
        "2\t0\t3\t16\t0\t0\t0\t0\t-35.3627\t149.1651\t20\t1",
        item,
        "4\t0\t3\t21\t0\t0\t0\t0\t0\t0\t0\t1",
    ]
    .join("\n")
}

#[test]
fn lat_lon_zero_is_here_only_for_a_take_off_or_a_landing() {
    let limits = MissionLimits::default();
    // Take-off and landing at 0, 0 are "here" on both autopilots.
    let ok = wpl_with("3\t0\t3\t16\t0\t0\t0\t0\t-35.3630\t149.1655\t20\t1");
    import_waypoints(&ok, "ok", &limits).unwrap();
    // Every item the vehicle flies to needs its position, a loiter as much
    // as a waypoint.
    for (command, name) in [
        (16, "NAV_WAYPOINT"),
        (82, "NAV_SPLINE_WAYPOINT"),
        (17, "NAV_LOITER_UNLIM"),
        (18, "NAV_LOITER_TURNS"),
        (19, "NAV_LOITER_TIME"),
    ] {
        let text = wpl_with(&format!("3\t0\t3\t{command}\t1\t0\t0\t0\t0\t0\t20\t1"));
        let err = import_waypoints(&text, "zero", &limits)
            .unwrap_err()
            .to_string();
        assert!(err.contains(name), "{command}: {err}");
        assert!(err.contains("has no position"), "{command}: {err}");
        assert!(
            err.contains("only a take-off or a landing"),
            "{command}: {err}"
        );
    }
}
