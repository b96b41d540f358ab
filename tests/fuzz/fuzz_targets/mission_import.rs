//! The mission importers (`.plan`, `.waypoints`, the project's JSON; the
//! format told by the content) and what an accepted mission goes on to:
//! the plan built for each variant and its wire items for each autopilot.
#![no_main]

use libfuzzer_sys::fuzz_target;
use mxd_core::executor::Variant;
use mxd_core::mission::{MissionLimits, build::build_plan, import_mission};
use mxd_core::telemetry::AutopilotKind;

fuzz_target!(|data: &[u8]| {
    let Ok(text) = std::str::from_utf8(data) else {
        return;
    };
    let limits = MissionLimits {
        pass_through_unknown: data.len() % 2 == 0,
        ..MissionLimits::default()
    };
    let Ok((_, mission)) = import_mission(text, "fuzz", &limits) else {
        return;
    };
    for variant in [Variant::Multirotor, Variant::FixedWing] {
        let plan = build_plan(&mission, variant);
        for autopilot in [AutopilotKind::ArduPilot, AutopilotKind::Px4] {
            let _ = mxd_link::mission::encode_mission(&plan.items, autopilot, None);
        }
        let _ = mxd_link::mission::encode_fences(&plan.fences);
    }
    let _ = mxd_core::mission::to_json(&mission);
});
