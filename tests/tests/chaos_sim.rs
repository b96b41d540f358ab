//! Seeded chaos on the simulated vehicle: the draws are deterministic and
//! valid, and `MXD_CHAOS_SEEDS` (default 1-50) fly and keep every safety
//! rule.

use std::sync::Mutex;

use crate::chaos::{Draw, Fault, judge, seeds, sim_options, sim_vehicle};
use crate::util;
use mxd_sitl_runner::sitl::SitlVehicle;

/// Chaos flights flown at once. A flight on the virtual clock keeps a core
/// busy, and `just test` flies wall-clock flights beside it that need the
/// other one on time (a targets flight through the daemon lost its
/// geometry with two chaos flights beside it on two cores).
const AT_ONCE: usize = 1;

/// Flies one seed on a paused runtime of its own and judges it: the draw,
/// the wall seconds it took, and the judge's complaint if any.
fn fly_seed(seed: u64) -> (Draw, f64, Option<String>) {
    let draw = Draw::new(seed, sim_vehicle(seed), false);
    let runtime = tokio::runtime::Builder::new_current_thread()
        .enable_all()
        .start_paused(true)
        .build()
        .expect("a tokio runtime");
    let flown = runtime.block_on(util::fly_unjudged(sim_options(&draw)));
    let verdict = std::panic::catch_unwind(std::panic::AssertUnwindSafe(|| judge(&draw, &flown)));
    let failed = verdict.err().map(|panic| {
        panic
            .downcast_ref::<String>()
            .cloned()
            .unwrap_or_else(|| "chaos judge failed".into())
    });
    let wall_s = flown.ended_unix_s - flown.started_unix_s;
    (draw, wall_s, failed)
}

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

/// `MXD_CHAOS_SEEDS` (default 1-50) on the simulated vehicle, each on a
/// paused tokio clock of its own (the flights take their CPU, not their sim
/// time), [`AT_ONCE`] at a time; every seed is flown and judged, then the
/// failures are listed.
#[test]
fn seeded_chaos_flights_keep_every_safety_rule() {
    let seeds = seeds("1-50");
    let queue = Mutex::new(seeds.iter().copied());
    let results = Mutex::new(Vec::new());
    std::thread::scope(|scope| {
        for _ in 0..AT_ONCE {
            scope.spawn(|| {
                loop {
                    let next = queue.lock().unwrap().next();
                    let Some(seed) = next else { break };
                    let outcome = fly_seed(seed);
                    results.lock().unwrap().push(outcome);
                }
            });
        }
    });
    let mut failures = Vec::new();
    let mut by_kind = std::collections::BTreeMap::<Fault, usize>::new();
    let mut longest = (0.0, 0);
    for (draw, wall_s, failed) in results.into_inner().unwrap() {
        for f in &draw.faults {
            *by_kind.entry(*f).or_default() += 1;
        }
        if wall_s > longest.0 {
            longest = (wall_s, draw.seed);
        }
        if let Some(text) = failed {
            failures.push(text);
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
