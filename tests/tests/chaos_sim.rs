//! Seeded chaos on the simulated vehicle: the draws are deterministic and
//! valid, and `MXD_CHAOS_SEEDS` (default 1-50) fly and keep every safety
//! rule.

use crate::chaos::{Draw, Fault, judge, seeds, sim_options, sim_vehicle};
use crate::util;
use mxd_sitl_runner::sitl::SitlVehicle;

#[test]
fn a_seed_is_one_draw() {
    for seed in [1, 2, 17] {
        let a = Draw::new(seed, sim_vehicle(seed), false);
        let b = Draw::new(seed, sim_vehicle(seed), false);
        assert_eq!(a.mission, b.mission);
        assert_eq!(a.sim_scenario, b.sim_scenario);
        assert_eq!(a.faults, b.faults);
    }
    assert_ne!(
        Draw::new(3, SitlVehicle::Copter, false).mission,
        Draw::new(4, SitlVehicle::Copter, false).mission
    );
}

#[test]
fn every_draw_of_the_first_hundred_seeds_is_a_valid_sim_scenario() {
    for seed in 1..=100 {
        let d = Draw::new(seed, sim_vehicle(seed), false);
        let parsed = mxd_sitl::Scenario::from_toml(&d.sim_scenario);
        assert!(
            parsed.is_ok(),
            "seed {seed}: {parsed:?}\n{}",
            d.sim_scenario
        );
    }
}

/// `MXD_CHAOS_SEEDS` (default 1-50) on the simulated vehicle, three at a
/// time; every seed is flown and judged, then the failures are listed.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn seeded_chaos_flights_keep_every_safety_rule() {
    let seeds = seeds("1-50");
    let mut failures = Vec::new();
    let mut by_kind = std::collections::BTreeMap::<Fault, usize>::new();
    let mut longest = (0.0, 0);
    for chunk in seeds.chunks(3) {
        let mut set = tokio::task::JoinSet::new();
        for &seed in chunk {
            set.spawn(async move {
                let draw = Draw::new(seed, sim_vehicle(seed), false);
                let opts = sim_options(&draw);
                let flown = util::fly_unjudged(opts).await;
                let verdict =
                    std::panic::catch_unwind(std::panic::AssertUnwindSafe(|| judge(&draw, &flown)));
                (
                    draw,
                    flown.ended_unix_s - flown.started_unix_s,
                    verdict.err(),
                )
            });
        }
        while let Some(joined) = set.join_next().await {
            let (draw, wall_s, failed) = joined.expect("a chaos flight task");
            for f in &draw.faults {
                *by_kind.entry(*f).or_default() += 1;
            }
            if wall_s > longest.0 {
                longest = (wall_s, draw.seed);
            }
            if let Some(panic) = failed {
                let text = panic
                    .downcast_ref::<String>()
                    .cloned()
                    .unwrap_or_else(|| "chaos judge failed".into());
                failures.push(text);
            }
        }
    }
    eprintln!(
        "chaos: {} seeds, faults by kind {by_kind:?}, longest {:.1} s (seed {})",
        seeds.len(),
        longest.0,
        longest.1
    );
    assert!(
        failures.is_empty(),
        "{} of {} chaos seeds failed:\n\n{}",
        failures.len(),
        seeds.len(),
        failures.join("\n\n")
    );
}
