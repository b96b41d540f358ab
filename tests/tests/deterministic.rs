//! Whole flights on one virtual clock: the simulated vehicle at speed-up 1
//! and the daemon's actors under a paused tokio clock, so sim time and the
//! executor's time are the same clock, a flight takes what its CPU costs
//! rather than its sim time, and two flights with one seed are one flight.

use std::time::{Duration, Instant};

use mxd_core::executor::{Notice, Output, Variant};
use mxd_sitl_runner::sitl::{SitlOptions, SitlVehicle};

use crate::util::{
    Flown, assert_completed, assert_landed_disarmed_near_return, assert_report, assert_safe,
    assert_sequence, fly_unjudged, on_virtual_clock, options,
};

/// Everything a flight's observer can time: the executor's states and what
/// it commanded (each with its virtual time), the waypoints in the order
/// reached, and where and when the vehicle ended.
#[derive(Debug, PartialEq)]
struct Timeline {
    states: Vec<(u64, String)>,
    commands: Vec<(u64, String)>,
    reached: Vec<u32>,
    track: Vec<(u64, f64, f64, f64)>,
    vehicle_end: String,
    sim_time_s: f64,
}

fn timeline(f: &Flown) -> Timeline {
    let sim = f.result.sim.as_ref().expect("our simulated vehicle");
    Timeline {
        states: f
            .result
            .timeline
            .iter()
            .map(|e| (e.t_ms, e.state.as_str().to_string()))
            .collect(),
        commands: f
            .result
            .commands
            .iter()
            .map(|(t, c)| (*t, decision(c)))
            .collect(),
        reached: f.result.waypoints_reached.clone(),
        track: f
            .result
            .track
            .iter()
            .map(|p| (p.t_ms, p.lat_deg, p.lon_deg, p.alt_rel_m))
            .collect(),
        vehicle_end: format!("{:?}", sim.final_state),
        sim_time_s: sim.sim_time_s,
    }
}

/// A command as the timeline compares it: in full, but for the words of
/// the BIT's lines and alerts, which quote this machine (free disk space,
/// the wall clock against GPS time) rather than the flight.
fn decision(c: &Output) -> String {
    match c {
        Output::Notice(Notice::Alert(a)) => format!("Alert {:?} {:?}", a.severity, a.kind),
        Output::Notice(Notice::BitReported(report)) => {
            let verdicts: Vec<String> = report
                .items
                .iter()
                .map(|i| format!("{:?} {:?}", i.id, i.verdict))
                .collect();
            format!("BitReported {}", verdicts.join(", "))
        }
        other => format!("{other:?}"),
    }
}

/// Fails at the first entry where the two runs part, showing both.
fn assert_same<T: PartialEq + std::fmt::Debug>(what: &str, a: &[T], b: &[T]) {
    if let Some(i) = (0..a.len().max(b.len())).find(|&i| a.get(i) != b.get(i)) {
        panic!(
            "{what} differ from entry {i} of {}/{}:\n  first run  {:?}\n  second run {:?}",
            a.len(),
            b.len(),
            a.get(i),
            b.get(i)
        );
    }
}

/// `vehicle` on the virtual clock: speed-up 1 (the sim steps on tokio's
/// clock) and a bound in virtual time.
fn virtual_options(vehicle: SitlVehicle, test: &str) -> SitlOptions {
    let mut opts = options(vehicle, test);
    on_virtual_clock(&mut opts);
    opts.seed = 7;
    opts
}

/// Flies `opts` on a fresh paused runtime of its own, judged as every
/// flight is; returns it and the wall time it took.
fn fly_on_virtual_clock(opts: SitlOptions) -> (Flown, Duration) {
    let runtime = tokio::runtime::Builder::new_current_thread()
        .enable_all()
        .start_paused(true)
        .build()
        .expect("a tokio runtime");
    let wall = Instant::now();
    let flown = runtime.block_on(fly_unjudged(opts));
    (flown, wall.elapsed())
}

/// Flies `vehicle` twice with one seed on the virtual clock, each flight
/// held to what every flight here is (DONE with every waypoint, the seed's
/// sequence, landed and disarmed within `landing_radius_m` of the return
/// point, the safety rules, the report), and the two to one timeline.
fn flies_the_same_twice(vehicle: SitlVehicle, variant: Variant, landing_radius_m: f64, test: &str) {
    let (first, first_wall) = fly_on_virtual_clock(virtual_options(vehicle, &format!("{test}-1")));
    let (second, second_wall) =
        fly_on_virtual_clock(virtual_options(vehicle, &format!("{test}-2")));
    for (f, wall) in [(&first, first_wall), (&second, second_wall)] {
        eprintln!(
            "{test}: {:.0} s of flight in {:.1} s of wall time",
            f.result.sim.as_ref().map_or(0.0, |s| s.sim_time_s),
            wall.as_secs_f64()
        );
        assert_completed(f);
        assert_sequence(f, variant);
        assert_landed_disarmed_near_return(f, landing_radius_m);
        assert_safe(f, &[]);
        assert_report(f);
    }
    let (a, b) = (timeline(&first), timeline(&second));
    assert_same("state changes", &a.states, &b.states);
    assert_same("waypoints reached", &a.reached, &b.reached);
    assert_same("the flown track", &a.track, &b.track);
    assert_same("the executor's commands", &a.commands, &b.commands);
    assert_eq!(a.vehicle_end, b.vehicle_end, "the vehicle ended elsewhere");
    assert_eq!(a.sim_time_s, b.sim_time_s, "the vehicle's clock differs");
}

#[test]
fn a_copter_mission_on_the_virtual_clock_flies_the_same_twice() {
    flies_the_same_twice(
        SitlVehicle::Copter,
        Variant::Multirotor,
        5.0,
        "virtual-copter",
    );
}

/// ArduPlane with its scripted pilot (arm and AUTO after the upload) and
/// the landing mxd adds; a plane rolls out past or short of the point.
#[test]
fn a_plane_mission_on_the_virtual_clock_flies_the_same_twice() {
    flies_the_same_twice(
        SitlVehicle::Plane,
        Variant::FixedWing,
        50.0,
        "virtual-plane",
    );
}
