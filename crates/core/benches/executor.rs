//! How many executor steps per second the pure core sustains.
//!
//! A whole multirotor flight is recorded once against the test harness's
//! obliging vehicle (10 Hz telemetry, operator heartbeats, every command
//! answered), with a 1000-vertex inclusion fence so every in-flight
//! telemetry step pays for a realistic geofence check. The recording is then
//! replayed into fresh executors many times; the figure is the median of
//! five timed runs. Run with
//! `cargo bench -p mxd-core --bench executor`.

#[path = "../tests/executor_common/mod.rs"]
#[allow(clippy::duplicate_mod)]
mod executor_common;

use std::hint::black_box;
use std::time::{Duration, Instant};

use executor_common::*;
use mxd_core::executor::{Event, Executor, FlightState, Variant};
use mxd_core::telemetry::AutopilotKind;
use mxd_core::time::MonoTime;

const FENCE_VERTICES: usize = 1000;
const TELEMETRY_PER_SLICE: usize = 40;

/// One recorded flight: the events and when they happened.
fn record() -> (Executor, Vec<(MonoTime, Event)>) {
    let mission = mission_with_fence_vertices(FENCE_VERTICES);
    let fresh = Executor::new(auto_launch(Variant::Multirotor), mission, MonoTime::ZERO);
    let mut ex = fresh.clone();
    let mut v = FakeVehicle::new(Variant::Multirotor);
    let mut events = Vec::new();
    let mut now = MonoTime::ZERO;
    let mut feed = |ex: &mut Executor, v: &mut FakeVehicle, now: MonoTime, e: Event| {
        let cmds = ex.step(now, e.clone());
        v.react(&cmds);
        events.push((now, e));
    };
    feed(
        &mut ex,
        &mut v,
        now,
        Event::AutopilotLinkUp {
            autopilot: AutopilotKind::ArduPilot,
        },
    );
    for slice in 0..10_000 {
        if ex.state() == FlightState::Done {
            break;
        }
        now = now + Duration::from_millis(100);
        if slice % 10 == 0 {
            feed(&mut ex, &mut v, now, Event::OperatorHeartbeat);
        }
        if let Some(reply) = v.deliver() {
            feed(&mut ex, &mut v, now, reply);
            continue;
        }
        if let Some(reached) = v.fly() {
            feed(&mut ex, &mut v, now, reached);
        }
        for _ in 0..TELEMETRY_PER_SLICE {
            now = now + Duration::from_millis(100);
            let t = tel(&v.t);
            feed(&mut ex, &mut v, now, t);
        }
    }
    assert_eq!(
        ex.state(),
        FlightState::Done,
        "the recorded flight must complete"
    );
    (fresh, events)
}

fn replay(fresh: &Executor, events: &[(MonoTime, Event)], flights: usize) -> Duration {
    let start = Instant::now();
    for _ in 0..flights {
        let mut ex = fresh.clone();
        for (now, e) in events {
            black_box(ex.step(*now, e.clone()));
        }
        black_box(ex.state());
    }
    start.elapsed()
}

fn main() {
    let (fresh, events) = record();
    let flights = 1000;
    replay(&fresh, &events, 5);
    let mut rates: Vec<f64> = (0..5)
        .map(|_| {
            let elapsed = replay(&fresh, &events, flights);
            (events.len() * flights) as f64 / elapsed.as_secs_f64()
        })
        .collect();
    rates.sort_by(f64::total_cmp);
    let median = rates[2];
    let telemetry = events
        .iter()
        .filter(|(_, e)| matches!(e, Event::Telemetry(_)))
        .count();
    println!(
        "executor step: {:.2} M steps/s (N={} steps = {flights} flights x {} events, {telemetry} of them telemetry, \
         median of 5 runs, {FENCE_VERTICES}-vertex inclusion fence); {:.2} µs/step",
        median / 1e6,
        events.len() * flights,
        events.len(),
        1e6 / median,
    );
}
