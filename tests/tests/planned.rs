//! Plans flown as planned: QGroundControl plans with every item kind, a
//! survey and a Mission Planner file fly to DONE on the simulated vehicle,
//! their items uploaded unchanged and verified against what the vehicle
//! stored (one upload: the stored-form check passed for every item), and the
//! report carries the flown plan, item for item, and the survey's polygon.

use mxd::sitl::SitlVehicle;
use mxd_core::executor::Variant;

use crate::util::{self, flew_the_plan, plan_fixture};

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
