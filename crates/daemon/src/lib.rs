//! The `mxd` daemon: configuration loading, the services the executor
//! needs from the machine, the SITL flight runner and its report.
//!
//! - [`daemon`]: `mxd run`, the configuration as a running supervision
//!   tree, stopped in order on a signal.
//! - [`load`]: the TOML configuration and the mission it names.
//! - [`notify`]: systemd's readiness, watchdog and stopping notifications.
//! - [`systemd`]: the unit's drop-in from the configuration (`mxd systemd-drop-in`).
//! - [`services`]: BIT facts from this machine and the post-flight push.
//! - [`sitl`]: `mxd sitl`, one whole flight against the simulated vehicle
//!   or an external autopilot SITL, judged at the end.
//! - [`sitl_daemon`]: `just sitl`: the daemon process, the simulated
//!   vehicle and a scripted operator.
//! - [`sitl_scenario`]: the target scenario file of `sitl-daemon --scenario`.
//! - [`sitl_targets`]: plays a target scenario (detector, operator
//!   decisions) and judges it.
//! - [`report`]: the flight report folder, from a flight or from tlogs.
//! - [`station`]: a scripted ground station over the operator link.

pub mod daemon;
pub mod load;
pub mod notify;
pub mod report;
pub mod services;
pub mod sitl;
pub mod sitl_daemon;
pub mod sitl_scenario;
pub mod sitl_targets;
pub mod station;
pub mod systemd;
