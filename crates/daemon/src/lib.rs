//! The `mxd` daemon: configuration loading, the services the executor
//! needs from the machine, and the flight report. This is what runs on the
//! drone; the SITL runner, the scripted station and the judges that fly it
//! on the bench are `mxd-sitl` (`sitl/runner`).
//!
//! - [`daemon`]: `mxd run`, the configuration as a running supervision
//!   tree, stopped in order on a signal.
//! - [`load`]: the TOML configuration and the mission it names.
//! - [`notify`]: systemd's readiness, watchdog and stopping notifications.
//! - [`systemd`]: the unit's drop-in from the configuration (`mxd systemd-drop-in`).
//! - [`services`]: BIT facts from this machine and the post-flight push.
//! - [`report`]: the flight report folder, from a flight or from tlogs.

pub mod daemon;
pub mod load;
pub mod notify;
pub mod report;
pub mod services;
pub mod systemd;
