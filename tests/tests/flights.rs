//! Whole-system tests: the daemon's flight actors fly whole missions against
//! the simulated vehicle (`mxd-sitl`) over real loopback UDP, in accelerated
//! sim time, exactly as `mxd-sitl fly` does. Each test runs one flight (or reads
//! the shared copter flight) under a wall-clock bound, and judges it by what a
//! drone engineer would check afterwards: the state timeline, what the
//! executor commanded, where the vehicle ended up, and the report folder.
//!
//! One test binary, so the workspace links it once and cargo runs the
//! flights concurrently. The index:

/// The one harness: flight options with unique report folders, the wall
/// bound, the shared copter flight, and the assertions every module uses.
mod util;

/// ArduCopter and PX4 multirotors: the seed's multirotor sequence, every
/// waypoint in order, landed and disarmed at the return point, and the
/// report folder's files.
mod copter;

/// ArduPlane with its pilot (arm and AUTO after the upload): the seed's
/// fixed-wing sequence through WAIT_AUTO.
mod plane;

/// Plans flown as planned: every QGC item kind, a survey, the flown plan in
/// the report.
mod planned;

/// Fault injection: 20 % packet loss, rejected mission uploads within and
/// beyond the retry budget, a mid-flight MAVLink link outage, and a pilot
/// taking over from mxd's fence RTL.
mod faults;

/// The judgements the real-autopilot tests share, for the flights here
/// that match theirs.
mod judge;

/// A second, independent MAVLink implementation (pymavlink) reads the
/// flight's tlog.
mod interop;

/// The whole daemon tree (`mxd run`'s) with a scripted ground station on the
/// real operator link: signed launch, operator-link outage and loss, BIT
/// FAIL and DEGRADED with signed and forged acknowledgements, battery
/// thresholds and the signed override, injected panics, restart storms.
mod tree;

/// Targets through the whole daemon: the detection feed, candidates to the
/// ground station, a signed confirm to a middle waypoint (confirm →
/// MISSION_CURRENT on it, measured), signed follow and release, the
/// confirmed target in the post-flight diff, delivered exactly once to the
/// reference ground server after it was down at landing.
mod targets;

/// Whole flights on the virtual clock (the sim at speed-up 1 under a
/// paused tokio clock): the same seed flies the same timeline twice.
mod deterministic;

/// Seeded chaos: a plan and faults drawn from each seed, the generator
/// shared with the real-autopilot binaries.
mod chaos;

/// `MXD_CHAOS_SEEDS` (default 1-50) flown on the simulated vehicle and held
/// to the safety judge; a failure prints `just chaos SEED`.
mod chaos_sim;
