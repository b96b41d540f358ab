//! The SITL workshop around the flight binary (`mxd-sitl`): everything that
//! flies `mxd` against a simulated or SITL autopilot and judges the flight.
//! It lives apart from `crates/daemon` so the binary on the drone carries no
//! simulator, proxy, ground server or scripted operator.
//!
//! - [`sitl`]: `mxd-sitl fly`, one whole flight against the simulated
//!   vehicle or an external autopilot SITL, judged at the end.
//! - [`sitl_daemon`]: `mxd-sitl daemon` (`just sitl`): the `mxd` process,
//!   the simulated vehicle, the ground server and a scripted operator.
//! - [`sitl_scenario`]: the target scenario file of `daemon --scenario`.
//! - [`sitl_targets`]: plays a target scenario (detector, operator
//!   decisions) and judges it.
//! - [`station`]: a scripted ground station over the operator link.
//! - [`ports`]: loopback ports that two flights in one process never share.

pub mod ports;
pub mod sitl;
pub mod sitl_daemon;
pub mod sitl_scenario;
pub mod sitl_targets;
pub mod station;
