//! Geofence breach -> RTL through the whole daemon against real ArduCopter
//! SITL: each sample is one flight of the breach scenario (a ground station
//! repositions the copter out of the inclusion fence between waypoints 3
//! and 4), measured on the wire from the flight's tlog: the first
//! GLOBAL_POSITION_INT that shows the vehicle outside the fence to the
//! first RTL COMMAND_LONG mxd sent after it (both logged as they crossed
//! mxd's socket). Run by `just bench-ardupilot`; `BENCH_BREACH_FLIGHTS`
//! flights (default 3), at SITL speed-up 4.

#[path = "../tests/util.rs"]
mod util;

#[path = "../tests/autopilots.rs"]
mod autopilots;

#[path = "../tests/scenarios.rs"]
mod scenarios;

#[path = "../tests/judge.rs"]
mod judge;

use std::time::Duration;

use mxd::sitl::SitlVehicle;
use mxd_core::position::LatLon;

use autopilots::RealVehicle;
use scenarios::{Peer, PushOut, Scenario, fly_on};

fn main() {
    let flights: usize = std::env::var("BENCH_BREACH_FLIGHTS")
        .ok()
        .and_then(|v| v.parse().ok())
        .unwrap_or(3);
    let runtime = tokio::runtime::Builder::new_multi_thread()
        .worker_threads(2)
        .enable_all()
        .build()
        .expect("a tokio runtime");
    let mut s = Scenario::new("bench-breach", SitlVehicle::Copter);
    s.push_out = Some(PushOut {
        when_current: 4,
        to: LatLon::new(-35.3585, 149.1667),
        alt_rel_m: 30.0,
    });
    let mut samples: Vec<Duration> = Vec::new();
    for n in 0..flights {
        let flown = runtime.block_on(fly_on(&s, Peer::Real(RealVehicle::ArduCopter)));
        let latency = judge::breach_to_rtl_on_the_wire(&flown);
        println!("breach -> RTL, flight {}: {latency:?}", n + 1);
        samples.push(latency);
    }
    samples.sort();
    let median = samples[samples.len() / 2];
    println!(
        "geofence breach -> RTL on the wire through the daemon, real ArduCopter SITL (speedup {}), \
         {} flights: min {:?}, median {:?}, max {:?} (seed target: 500 ms)",
        autopilots::SPEEDUP,
        samples.len(),
        samples[0],
        median,
        samples[samples.len() - 1]
    );
}
