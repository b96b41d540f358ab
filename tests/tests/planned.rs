//! Plans flown as planned: QGroundControl plans with every item kind, a
//! survey and a Mission Planner file fly to DONE on the simulated vehicle,
//! their items uploaded unchanged and verified against what the vehicle
//! stored (one upload: the stored-form check passed for every item), and the
//! report carries the flown plan, item for item, and the survey's polygon.

use std::path::PathBuf;

use mxd::sitl::SitlVehicle;
use mxd_core::executor::Variant;
use mxd_core::mission::{MissionLimits, import_plan};

use crate::util::{self, Flown};

/// A plan's fixture from the core's test data.
pub fn plan_fixture(name: &str) -> PathBuf {
    util::root().join("crates/core/tests/fixtures").join(name)
}

/// The flight flew its plan: DONE with every waypoint in order, one
/// verified upload, and `flown.plan` holding the planned items unchanged.
pub fn flew_the_plan(f: &Flown, variant: Variant, landing_radius_m: f64) {
    util::assert_completed(f);
    util::assert_sequence(f, variant);
    util::assert_landed_disarmed_near_return(f, landing_radius_m);
    util::assert_report(f);
    assert_eq!(f.uploads().len(), 1, "{}", f.describe());
    let mission = f.mission();
    assert!(mission.is_planned(), "the plan's items are what flew");
    let flown = std::fs::read_to_string(f.result.report_dir.join("flown.plan"))
        .expect("flown.plan in the report");
    let back = import_plan(&flown, "flown", &MissionLimits::default())
        .unwrap_or_else(|e| panic!("flown.plan does not import: {e}"));
    assert_eq!(back.items, mission.items, "flown.plan is the plan");
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn copter_flies_every_item_kind_as_planned() {
    let mut opts = util::options(SitlVehicle::Copter, "planned-every-kind");
    opts.mission = Some(plan_fixture("qgc-every-kind.plan"));
    let f = util::fly(opts).await;
    flew_the_plan(&f, Variant::Multirotor, 5.0);
}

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
