//! Plans flown as planned: QGroundControl plans with every item kind, a
//! survey and a Mission Planner file fly to DONE on the simulated vehicle,
//! their items uploaded unchanged and verified against what the vehicle
//! stored (one upload: the stored-form check passed for every item), and the
//! report carries the flown plan, item for item, and the survey's polygon.

use mxd_core::executor::Variant;
use mxd_core::position::{AltFrame, Location};
use mxd_sitl_runner::sitl::{ScriptedHint, SitlVehicle};

use crate::util::{self, flew_the_plan, flew_the_plan_with_a_middle_waypoint, plan_fixture};

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn copter_flies_every_item_kind_as_planned() {
    let mut opts = util::options(SitlVehicle::Copter, "planned-every-kind");
    opts.mission = Some(plan_fixture("qgc-every-kind.plan"));
    let f = util::fly(opts).await;
    flew_the_plan(&f, Variant::Multirotor, 5.0);
}

/// An operator's middle waypoint once the spline (item 4) is reached: it
/// goes in before the loiter (item 5) as one more item, the DO_JUMP loop
/// after it keeps jumping to its own item, and `flown.plan` shows it.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn copter_takes_a_middle_waypoint_into_its_plan_as_one_more_item() {
    let mut opts = util::options(SitlVehicle::Copter, "planned-hint");
    opts.mission = Some(plan_fixture("qgc-every-kind.plan"));
    opts.hints = vec![ScriptedHint {
        after_waypoint: 4,
        target: EVERY_KIND_HINT,
    }];
    let f = util::fly(opts).await;
    flew_the_plan_with_a_middle_waypoint(&f, Variant::Multirotor, 5.0, EVERY_KIND_HINT);
}

/// A QGC structure scan, saved (as QGC saves it) without its items: the
/// copter flies the items mxd builds as QGC does, two orbits round the
/// building, and `flown.plan` gives the scan back as saved.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn copter_flies_a_qgc_structure_scan_round_the_building() {
    let mut opts = util::options(SitlVehicle::Copter, "planned-structure");
    opts.mission = Some(plan_fixture("qgc-structure-scan.plan"));
    let f = util::fly(opts).await;
    util::flew_a_structure_scan(&f);
}

/// Where the operator sends the copter flying `qgc-every-kind.plan`: 140 m
/// north-east of the loiter it was heading for, inside the fence.
pub const EVERY_KIND_HINT: Location = Location::new(-35.36180, 149.16760, 25.0, AltFrame::Relative);

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn plane_flies_a_qgc_survey_and_the_report_shows_its_polygon() {
    let mut opts = util::options(SitlVehicle::Plane, "planned-survey");
    opts.mission = Some(plan_fixture("qgc-survey.plan"));
    let f = util::fly(opts).await;
    flew_the_plan(&f, Variant::FixedWing, 150.0);
    let geojson: serde_json::Value = serde_json::from_str(
        &std::fs::read_to_string(f.result.report_dir.join("flight.geojson")).unwrap(),
    )
    .unwrap();
    let areas: Vec<&serde_json::Value> = geojson["features"]
        .as_array()
        .unwrap()
        .iter()
        .filter(|x| x["properties"]["layer"] == "planned_area")
        .collect();
    assert_eq!(areas.len(), 1, "the survey polygon is in the report");
    assert_eq!(areas[0]["properties"]["kind"], "survey");
    // Four corners, closed.
    assert_eq!(
        areas[0]["geometry"]["coordinates"][0]
            .as_array()
            .unwrap()
            .len(),
        5
    );
}

/// How far from the QGC plane plan's landing point the plane may stop.
pub const QGC_PLANE_LANDING_RADIUS_M: f64 = 300.0;

/// QGroundControl's own ArduPilot SITL test plans, with the ground declared
/// flat (their terrain-relative items need terrain data) and a scripted
/// operator accepting that they have no fence.
pub fn qgc_sitl_plan(vehicle: SitlVehicle, test: &str) -> mxd_sitl_runner::sitl::SitlOptions {
    let mut opts = util::options(vehicle, test);
    let (config, plan) = match vehicle {
        SitlVehicle::Plane => (
            "sitl-plane-flat-terrain.toml",
            "ArduPilotSITL-ArduPlane.plan",
        ),
        _ => (
            "sitl-copter-flat-terrain.toml",
            "ArduPilotSITL-ArduCopter.plan",
        ),
    };
    opts.config = Some(util::fixture(config));
    opts.mission = Some(plan_fixture(&format!("qgc-upstream/{plan}")));
    opts.acknowledge_degraded = true;
    // On the virtual clock (`#[tokio::test(start_paused = true)]`): some 40
    // min of copter flight at 10 m/s take a minute of wall time at 25x, and
    // the bound is the vehicle's time, longer than the usual one.
    util::on_virtual_clock(&mut opts);
    opts.timeout = std::time::Duration::from_secs(2 * 3_600);
    // Some 20 km of route: a battery that lasts it.
    opts.vehicle_params
        .extend([("BATT_CAPACITY".to_string(), 60_000.0)]);
    opts
}

#[tokio::test(start_paused = true)]
async fn copter_flies_qgroundcontrols_own_sitl_test_plan() {
    let f = util::fly(qgc_sitl_plan(SitlVehicle::Copter, "qgc-sitl-copter")).await;
    flew_the_plan(&f, Variant::Multirotor, 5.0);
}

#[tokio::test(start_paused = true)]
async fn plane_flies_qgroundcontrols_own_sitl_test_plan() {
    let f = util::fly(qgc_sitl_plan(SitlVehicle::Plane, "qgc-sitl-plane")).await;
    // The plan lands straight from its last waypoint, 3.3 km out at 40 m:
    // a 0.7° glide that touches down (and rolls out) short of or past the point.
    flew_the_plan(&f, Variant::FixedWing, QGC_PLANE_LANDING_RADIUS_M);
}
