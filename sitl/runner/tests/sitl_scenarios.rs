//! `just sitl --scenario …` through the real binaries: `mxd-sitl daemon
//! --scenario NAME` starts the simulated vehicle, the ground server and
//! `mxd run` as a child process, plays the scripted detector and operator,
//! and judges the flight; these tests read its exit code and what it says.
//! Each run has its own folder and free ports, so they run side by side.

use std::path::{Path, PathBuf};
use std::process::Output;

fn root() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("../..")
}

fn run_dir(name: &str) -> PathBuf {
    let dir = std::env::temp_dir().join(format!(
        "mxd-tests/sitl-scenario-{name}-{}",
        std::process::id()
    ));
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(dir.parent().unwrap()).unwrap();
    dir
}

/// `mxd-sitl daemon --scenario SCENARIO` at 20x, from the checkout.
fn fly(scenario: &str, data: &Path) -> (Output, String) {
    let out = std::process::Command::new(env!("CARGO_BIN_EXE_mxd-sitl"))
        .current_dir(root())
        .args(["daemon", "--speedup", "20", "--timeout", "2m"])
        .args(["--scenario", scenario, "--data-dir"])
        .arg(data)
        .output()
        .expect("mxd-sitl runs");
    let text = format!(
        "{}{}",
        String::from_utf8_lossy(&out.stdout),
        String::from_utf8_lossy(&out.stderr)
    );
    (out, text)
}

fn says(text: &str, what: &str) {
    assert!(text.contains(what), "no {what:?} in:\n{text}");
}

#[test]
fn target_follow_follows_the_moving_target_then_resumes_the_route_to_done() {
    let data = run_dir("follow");
    let (out, text) = fly("target-follow", &data);
    assert!(out.status.success(), "{text}");
    says(&text, "target 5 (vehicle) shown as candidate");
    says(&text, "follow of target 5 accepted");
    says(&text, "follow started at");
    says(&text, "during the follow the vehicle came within");
    says(
        &text,
        "(released by the operator); the route resumed in AUTO",
    );
    says(
        &text,
        "after the follow the vehicle flew the rest of the route",
    );
    says(&text, "applied once (1 request(s)), 0 object(s) created");
    says(&text, "scenario passed: DONE");
    says(&text, "POST_FLIGHT_SYNC → DONE");
    assert!(data.join("operator/audit.jsonl").is_file());
    the_daemon_left_a_flight_report(&data, &text);
}

/// The daemon wrote the flight report at DONE into its flight folder,
/// beside its tlog, and `just sitl` said where: a GeoJSON whose track has
/// no (0, 0) sample and every waypoint reached, and a map with a scale
/// bar, north and a profile of the flight.
fn the_daemon_left_a_flight_report(data: &Path, text: &str) {
    says(
        text,
        &format!("flight report {}", data.join("map.svg").display()),
    );
    let tlogs = mxd::report::daemon_tlogs(data).unwrap();
    assert_eq!(tlogs.len(), 1, "{tlogs:?}");
    let geojson: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(data.join("flight.geojson")).unwrap())
            .unwrap();
    let features = geojson["features"].as_array().unwrap();
    let layer = |name: &str| {
        features
            .iter()
            .filter(|f| f["properties"]["layer"] == name)
            .collect::<Vec<_>>()
    };
    let track = layer("flown_track");
    assert_eq!(track.len(), 1);
    let samples = track[0]["geometry"]["coordinates"].as_array().unwrap();
    assert!(samples.len() > 100, "{} samples", samples.len());
    assert!(
        samples
            .iter()
            .all(|c| c[0].as_f64() != Some(0.0) || c[1].as_f64() != Some(0.0)),
        "a (0, 0) sample in the track"
    );
    let waypoints = layer("waypoint");
    assert!(!waypoints.is_empty());
    assert!(
        waypoints.iter().all(|w| w["properties"]["reached"] == true),
        "{waypoints:?}"
    );
    assert_eq!(layer("fence").len(), 2, "the mission's fences on the map");
    let svg = std::fs::read_to_string(data.join("map.svg")).unwrap();
    for part in [
        r#"id="scale-bar""#,
        r#"id="north-arrow""#,
        r#"id="profile""#,
        r#"class="altitude""#,
    ] {
        assert!(svg.contains(part), "no {part} in the map");
    }
    let summary: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(data.join("summary.json")).unwrap()).unwrap();
    assert_eq!(summary["outcome"], "mxd DONE");
    let timeline = std::fs::read_to_string(data.join("timeline.jsonl")).unwrap();
    assert!(timeline.contains(r#""state":"FLY_MISSION""#), "{timeline}");
    assert!(timeline.contains(r#""mode":"AUTO""#), "{timeline}");
}

#[test]
fn inspect_target_flies_the_middle_waypoint_and_pushes_the_confirmed_target_once() {
    let data = run_dir("inspect");
    let (out, text) = fly("inspect-target", &data);
    assert!(out.status.success(), "{text}");
    says(&text, "confirm of target 1 accepted");
    says(&text, "middle waypoint over target 1 reached");
    says(
        &text,
        "after the middle waypoint the vehicle flew the rest of the route",
    );
    says(&text, "reject of target 2 accepted");
    says(&text, "applied once (1 request(s)), 1 object(s) created");
    says(&text, "ground server holds target 1 as map object");
    says(&text, "scenario passed: DONE");
    assert!(!text.contains("FAILED"), "{text}");
}

/// A confirmed target outside the inclusion fence: the executor refuses
/// the middle waypoint, and the run says the vehicle never got there.
#[test]
fn a_middle_waypoint_that_never_happens_fails_the_run_and_says_why() {
    let data = run_dir("outside");
    std::fs::create_dir_all(&data).unwrap();
    let scenario = data.with_extension("toml");
    std::fs::write(
        &scenario,
        r#"
description = "a target south of the inclusion fence, confirmed"
[[target]]
track_id = 8
class = "vehicle"
north_m = -130.0
east_m = 50.0
[[decision]]
track_id = 8
action = "confirm"
"#,
    )
    .unwrap();
    let (out, text) = fly(scenario.to_str().unwrap(), &data);
    assert!(!out.status.success(), "{text}");
    says(&text, "confirm of target 8 accepted");
    says(&text, "daemon alert: hint_rejected");
    says(&text, "outside the inclusion fence");
    says(
        &text,
        "FAILED: the vehicle never came within 10 m of the middle waypoint over target 8",
    );
}

#[test]
fn a_bad_scenario_file_is_refused_naming_the_file_and_the_field() {
    let data = run_dir("bad");
    let scenario = data.with_extension("toml");
    std::fs::write(
        &scenario,
        "description = \"x\"\n[[target]]\ntrack_id = 1\nclass = \"vehicle\"\nnorth_m = 0.0\neast_m = 0.0\nspeed = 3.0\n",
    )
    .unwrap();
    let (out, text) = fly(scenario.to_str().unwrap(), &data);
    assert!(!out.status.success(), "{text}");
    says(&text, &scenario.display().to_string());
    says(&text, "unknown field `speed`");
    assert!(!data.exists(), "nothing started: {text}");
}
