//! Seeded chaos on a real autopilot: the seed's draw, with what a real
//! SITL can stage (frame loss through the proxy, a push out of the fence by
//! the ground station, wind and a small battery through `SIM_*`), flown
//! through `scenarios::fly_on` and so held to every safety rule.

use std::path::Path;

use crate::chaos::Draw;

/// The scenario that flies `draw` on a real autopilot: what its `SIM_*`
/// parameters, the proxy and the ground station can stage.
pub fn real_scenario(draw: &Draw, dir: &Path) -> crate::scenarios::Scenario {
    let name: &'static str = Box::leak(format!("chaos{}", draw.seed).into_boxed_str());
    let (mission, _) = draw.write(dir);
    let mut s = crate::scenarios::Scenario::new(name, draw.vehicle);
    s.mission = Some(mission);
    s.vehicle_params = draw.vehicle_params.clone();
    s.hints = draw.hints.clone();
    s.link_faults = draw.link_faults.clone();
    s.push_out = draw
        .push
        .map(|(when_current, to)| crate::scenarios::PushOut {
            when_current,
            to,
            alt_rel_m: crate::chaos::scale(draw.vehicle).alt_m.0,
        });
    s
}

/// Flies `seeds` on `real`, one after another, and reports each.
pub async fn fly_real_seeds(
    real: crate::autopilots::RealVehicle,
    vehicle: mxd_sitl_runner::sitl::SitlVehicle,
    seeds: &[u64],
) {
    let dir = std::env::temp_dir().join(format!("mxd-chaos-real-{}", std::process::id()));
    for &seed in seeds {
        let draw = Draw::new(seed, vehicle, true);
        eprintln!(
            "chaos seed {seed} on real {real:?}: faults {:?}",
            draw.faults
        );
        let scenario = real_scenario(&draw, &dir);
        let flown = crate::scenarios::fly_on(&scenario, crate::scenarios::Peer::Real(real)).await;
        crate::chaos::judge(&draw, &flown);
    }
}
