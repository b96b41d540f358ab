//! The `[operator]` section of the daemon's TOML, parsed then validated
//! into the [`ServerConfig`] the server runs with.
//!
//! As elsewhere in the daemon, serde refuses unknown keys by name and
//! every default is a working value; [`OperatorSection::validate`] checks
//! what parsing cannot (addresses, keys, limits) and names the key.

use std::net::SocketAddr;
use std::path::PathBuf;
use std::time::Duration;

use serde::{Deserialize, Serialize};
use thiserror::Error;

use crate::command::validate_operator_id;
use crate::keys::{AuthorizedOperator, is_sitl_key, parse_public_key};
use crate::queue::QueueConfig;
use crate::verify::{DEFAULT_BATTERY_OVERRIDE_FLOOR_PCT, ReplayState, Verifier, VerifyPolicy};

/// The section as written.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct OperatorSection {
    /// Where ground stations connect (`ws://ADDR/`).
    pub listen: String,
    /// Holds `replay.json`, `audit.jsonl` and `queue/`.
    pub state_dir: PathBuf,
    /// This vehicle's name, which every signed command carries, so a
    /// command for one drone is refused by another. Empty: the host name.
    pub vehicle_id: String,
    /// Who may command: `[[operator.operators]]` with `id`, `public_key`,
    /// `role` and optionally `expires`. Reloaded on SIGHUP.
    pub operators: Vec<AuthorizedOperator>,
    /// No battery override lowers the floor below this percentage.
    pub battery_override_floor_pct: f64,
    /// The audit log starts a new segment past this size.
    pub audit_segment_bytes: u64,
    /// Set by `mxd run --sitl` only (never from a file): the simulator's
    /// keys, whose private halves are in the repository, may be enrolled.
    #[serde(skip)]
    pub sitl: bool,
    /// A command stamped longer ago than this is refused as stale.
    #[serde(with = "humantime_serde")]
    pub command_max_age: Duration,
    /// A command stamped further ahead of the daemon's clock is refused.
    #[serde(with = "humantime_serde")]
    pub command_max_future: Duration,
    /// Any client message longer than this is refused before parsing.
    pub max_message_bytes: usize,
    /// Unacknowledged events kept at most (telemetry is never queued).
    pub queue_capacity: usize,
    /// Unacknowledged events in flight per connection.
    pub window: u32,
    /// Telemetry overlays go out at most this often per connection.
    #[serde(with = "humantime_serde")]
    pub telemetry_interval: Duration,
    /// How often clients are told to send heartbeats.
    #[serde(with = "humantime_serde")]
    pub heartbeat_interval: Duration,
    /// A connection that sends no `hello` within this is closed.
    #[serde(with = "humantime_serde")]
    pub hello_timeout: Duration,
    /// A connection silent for this long is closed.
    #[serde(with = "humantime_serde")]
    pub idle_timeout: Duration,
    /// Verified commands waiting for the executor's answer, at most.
    pub max_pending_commands: usize,
    /// Web pages (their `Origin` header, e.g. `https://gcs.example`) that
    /// may open the link from a browser; non-browser clients send none.
    /// Empty: no browser page may connect.
    pub allowed_origins: Vec<String>,
    /// Connections not yet authenticated at most; a newer one closes the
    /// oldest, so a flood cannot lock a ground station out.
    pub max_pending_connections: usize,
    /// The same from one IP address.
    pub max_pending_per_address: usize,
    /// Authenticated sessions at most; a hello beyond is refused (`busy`).
    pub max_sessions: usize,
    /// Messages per second one connection may send on average …
    pub message_rate: f64,
    /// … and in one burst; beyond that the connection is closed.
    pub message_burst: u32,
    /// Messages of one connection waiting for the hub at most; beyond that
    /// the connection is closed (abort and RTL are never counted).
    pub max_queued_per_connection: usize,
    /// Frames waiting to be written to one connection at most; a client
    /// that reads slower than that is closed.
    pub outbound_capacity: usize,
    /// A write that does not complete within this closes the connection.
    #[serde(with = "humantime_serde")]
    pub write_timeout: Duration,
    /// One operator's heartbeats reach the executor at most this often.
    #[serde(with = "humantime_serde")]
    pub heartbeat_coalesce: Duration,
    /// Refused input (connections, hellos, messages, unsigned commands) is
    /// counted and written to the audit log as one summary line per interval.
    #[serde(with = "humantime_serde")]
    pub refused_summary_interval: Duration,
}

impl Default for OperatorSection {
    fn default() -> Self {
        OperatorSection {
            listen: "127.0.0.1:7700".into(),
            state_dir: PathBuf::from("/var/lib/mxd/operator"),
            vehicle_id: String::new(),
            operators: Vec::new(),
            battery_override_floor_pct: DEFAULT_BATTERY_OVERRIDE_FLOOR_PCT,
            audit_segment_bytes: DEFAULT_AUDIT_SEGMENT_BYTES,
            sitl: false,
            command_max_age: Duration::from_secs(30),
            command_max_future: Duration::from_secs(5),
            max_message_bytes: 16 * 1024,
            queue_capacity: 10_000,
            window: 64,
            telemetry_interval: Duration::from_secs(1),
            heartbeat_interval: Duration::from_secs(1),
            hello_timeout: Duration::from_secs(5),
            idle_timeout: Duration::from_secs(10),
            max_pending_commands: 64,
            allowed_origins: Vec::new(),
            max_pending_connections: 16,
            max_pending_per_address: 4,
            max_sessions: 8,
            message_rate: 20.0,
            message_burst: 100,
            max_queued_per_connection: 32,
            outbound_capacity: 256,
            write_timeout: Duration::from_secs(5),
            heartbeat_coalesce: Duration::from_millis(200),
            refused_summary_interval: Duration::from_secs(10),
        }
    }
}

/// What the server runs with.
#[derive(Clone, Debug, PartialEq)]
pub struct ServerConfig {
    pub listen: SocketAddr,
    pub state_dir: PathBuf,
    pub operators: Vec<AuthorizedOperator>,
    pub policy: VerifyPolicy,
    pub queue: QueueConfig,
    pub window: u32,
    pub telemetry_interval: Duration,
    pub heartbeat_interval: Duration,
    pub hello_timeout: Duration,
    pub idle_timeout: Duration,
    pub max_pending_commands: usize,
    /// The audit log starts a new segment past this size.
    pub audit_segment_bytes: u64,
    /// Capacity of the `Inbound` channel.
    pub inbound_capacity: usize,
    /// What the state folder is written through; a test fills it.
    pub disk: crate::disk::Disk,
    pub vehicle_id: String,
    pub allowed_origins: Vec<String>,
    pub limits: Limits,
}

/// What one peer may cost the daemon (the `[operator]` keys of the same names).
#[derive(Clone, Debug, PartialEq)]
pub struct Limits {
    pub max_pending_connections: usize,
    pub max_pending_per_address: usize,
    pub max_sessions: usize,
    pub message_rate: f64,
    pub message_burst: u32,
    pub max_queued_per_connection: usize,
    pub outbound_capacity: usize,
    pub write_timeout: Duration,
    pub heartbeat_coalesce: Duration,
    pub refused_summary_interval: Duration,
}

/// The host name, the default vehicle id.
fn host_name() -> String {
    std::fs::read_to_string("/proc/sys/kernel/hostname")
        .or_else(|_| std::fs::read_to_string("/etc/hostname"))
        .map(|s| s.trim().to_string())
        .ok()
        .filter(|s| !s.is_empty())
        .unwrap_or_else(|| "mxd".to_string())
}

/// `operator.audit_segment_bytes` unless configured.
pub const DEFAULT_AUDIT_SEGMENT_BYTES: u64 = 4 << 20;

/// The vehicle id [`ServerConfig::new`] gives.
pub const TEST_VEHICLE: &str = "test-vehicle";

impl ServerConfig {
    /// The defaults, with these essentials (the vehicle is [`TEST_VEHICLE`]).
    pub fn new(
        listen: SocketAddr,
        state_dir: impl Into<PathBuf>,
        operators: Vec<AuthorizedOperator>,
    ) -> ServerConfig {
        let mut section = OperatorSection {
            state_dir: state_dir.into(),
            vehicle_id: TEST_VEHICLE.into(),
            operators,
            ..OperatorSection::default()
        };
        section.listen = listen.to_string();
        section.validate().expect("the defaults are valid")
    }
}

/// Why the section was refused.
#[derive(Debug, Error)]
pub enum ConfigError {
    #[error("operator section is not valid TOML: {0}")]
    Parse(#[from] toml::de::Error),
    #[error("operator.{field}: {reason}")]
    Invalid { field: &'static str, reason: String },
}

fn invalid(field: &'static str, reason: impl Into<String>) -> ConfigError {
    ConfigError::Invalid {
        field,
        reason: reason.into(),
    }
}

impl OperatorSection {
    /// Parses the section's own TOML text (without the `[operator]` header).
    pub fn from_toml_str(text: &str) -> Result<OperatorSection, ConfigError> {
        Ok(toml::from_str(text)?)
    }

    /// The checked configuration, or the first field that is wrong.
    pub fn validate(&self) -> Result<ServerConfig, ConfigError> {
        let listen: SocketAddr = self.listen.parse().map_err(|e| {
            invalid(
                "listen",
                format!("{:?} is not ADDR:PORT ({e})", self.listen),
            )
        })?;
        if self.state_dir.as_os_str().is_empty() {
            return Err(invalid("state_dir", "must not be empty"));
        }
        let policy = self.trust_policy()?;
        self.check_session()?;
        self.check_limits()?;
        Ok(self.server_config(listen, policy))
    }

    /// Who may sign for which vehicle, and what a command is held to (and
    /// the audit log's segment size, the record of it).
    fn trust_policy(&self) -> Result<VerifyPolicy, ConfigError> {
        let vehicle_id = if self.vehicle_id.is_empty() {
            host_name()
        } else {
            self.vehicle_id.clone()
        };
        validate_operator_id(&vehicle_id).map_err(|reason| {
            invalid(
                "vehicle_id",
                format!("{vehicle_id:?}: {reason} (each drone its own name)"),
            )
        })?;
        if !self.sitl
            && let Some(op) = self
                .operators
                .iter()
                .find(|op| parse_public_key(&op.public_key).is_ok_and(|k| is_sitl_key(&k)))
        {
            return Err(invalid(
                "operators",
                format!(
                    "operator {:?} enrols a simulator key (config/sitl-*.key, whose private half is in the repository): anyone could sign as it. Only `mxd run --sitl` takes it; enrol a key from `mxd-operator keygen`",
                    op.id
                ),
            ));
        }
        let floor = self.battery_override_floor_pct;
        if !floor.is_finite() || !(0.0..=100.0).contains(&floor) {
            return Err(invalid(
                "battery_override_floor_pct",
                format!("{floor} is outside 0..=100"),
            ));
        }
        if self.audit_segment_bytes < 4096 {
            return Err(invalid(
                "audit_segment_bytes",
                format!("{} is below 4096", self.audit_segment_bytes),
            ));
        }
        let policy = VerifyPolicy {
            vehicle_id,
            battery_override_floor_pct: floor,
            max_age: self.command_max_age,
            max_future: self.command_max_future,
            max_message_bytes: self.max_message_bytes,
        };
        Verifier::new(&self.operators, policy.clone(), ReplayState::default())
            .map_err(|e| invalid("operators", e.to_string()))?;
        Ok(policy)
    }

    /// Message size, the queue and a session's timing.
    fn check_session(&self) -> Result<(), ConfigError> {
        if !(256..=1 << 20).contains(&self.max_message_bytes) {
            return Err(invalid(
                "max_message_bytes",
                format!("{} is outside 256..=1048576", self.max_message_bytes),
            ));
        }
        if self.command_max_age.is_zero() {
            return Err(invalid("command_max_age", "must be greater than zero"));
        }
        if self.queue_capacity == 0 {
            return Err(invalid("queue_capacity", "must be at least 1"));
        }
        if self.window == 0 {
            return Err(invalid("window", "must be at least 1"));
        }
        for (field, d) in [
            ("telemetry_interval", self.telemetry_interval),
            ("heartbeat_interval", self.heartbeat_interval),
            ("hello_timeout", self.hello_timeout),
            ("idle_timeout", self.idle_timeout),
        ] {
            if d.is_zero() {
                return Err(invalid(field, "must be greater than zero"));
            }
        }
        if self.idle_timeout <= self.heartbeat_interval {
            return Err(invalid(
                "idle_timeout",
                "must be longer than heartbeat_interval, or every client is cut off",
            ));
        }
        if self.max_pending_commands == 0 {
            return Err(invalid("max_pending_commands", "must be at least 1"));
        }
        Ok(())
    }

    /// What one peer may cost the daemon (`docs/operator-protocol.md`, Limits).
    fn check_limits(&self) -> Result<(), ConfigError> {
        for origin in &self.allowed_origins {
            if !(origin.starts_with("http://") || origin.starts_with("https://"))
                || origin.ends_with('/')
            {
                return Err(invalid(
                    "allowed_origins",
                    format!("{origin:?} is not an origin like \"https://gcs.example\""),
                ));
            }
        }
        for (field, n) in [
            ("max_pending_connections", self.max_pending_connections),
            ("max_pending_per_address", self.max_pending_per_address),
            ("max_sessions", self.max_sessions),
            ("max_queued_per_connection", self.max_queued_per_connection),
            ("outbound_capacity", self.outbound_capacity),
            ("message_burst", self.message_burst as usize),
        ] {
            if n == 0 {
                return Err(invalid(field, "must be at least 1"));
            }
        }
        if self.max_pending_per_address > self.max_pending_connections {
            return Err(invalid(
                "max_pending_per_address",
                "must not exceed max_pending_connections",
            ));
        }
        if !(self.message_rate.is_finite() && self.message_rate > 0.0) {
            return Err(invalid("message_rate", "must be a positive number"));
        }
        if (self.window as usize) > self.outbound_capacity / 2 {
            return Err(invalid(
                "outbound_capacity",
                format!(
                    "must be at least twice window ({}), or a client catching up is cut off",
                    self.window
                ),
            ));
        }
        for (field, d) in [
            ("write_timeout", self.write_timeout),
            ("heartbeat_coalesce", self.heartbeat_coalesce),
            ("refused_summary_interval", self.refused_summary_interval),
        ] {
            if d.is_zero() {
                return Err(invalid(field, "must be greater than zero"));
            }
        }
        if self.heartbeat_coalesce >= self.heartbeat_interval {
            return Err(invalid(
                "heartbeat_coalesce",
                "must be shorter than heartbeat_interval, or heartbeats are lost",
            ));
        }
        Ok(())
    }

    fn server_config(&self, listen: SocketAddr, policy: VerifyPolicy) -> ServerConfig {
        let vehicle_id = policy.vehicle_id.clone();
        ServerConfig {
            listen,
            state_dir: self.state_dir.clone(),
            operators: self.operators.clone(),
            policy,
            queue: QueueConfig {
                capacity: self.queue_capacity,
                ..QueueConfig::default()
            },
            window: self.window,
            telemetry_interval: self.telemetry_interval,
            heartbeat_interval: self.heartbeat_interval,
            hello_timeout: self.hello_timeout,
            idle_timeout: self.idle_timeout,
            max_pending_commands: self.max_pending_commands,
            audit_segment_bytes: self.audit_segment_bytes,
            inbound_capacity: 256,
            disk: crate::disk::Disk::default(),
            vehicle_id,
            allowed_origins: self.allowed_origins.clone(),
            limits: Limits {
                max_pending_connections: self.max_pending_connections,
                max_pending_per_address: self.max_pending_per_address,
                max_sessions: self.max_sessions,
                message_rate: self.message_rate,
                message_burst: self.message_burst,
                max_queued_per_connection: self.max_queued_per_connection,
                outbound_capacity: self.outbound_capacity,
                write_timeout: self.write_timeout,
                heartbeat_coalesce: self.heartbeat_coalesce,
                refused_summary_interval: self.refused_summary_interval,
            },
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_section_parses_and_validates() {
        let text = r#"
listen = "127.0.0.1:7701"
state_dir = "/tmp/x"
vehicle_id = "drone-7"
command_max_age = "10s"
[[operators]]
id = "alice"
public_key = "ea4a6c63e29c520abef5507b132ec5f9954776aebebe7b92421eea691446d22c"
role = "pilot"
expires = "2030-01-01T00:00:00Z"
"#;
        let config = OperatorSection::from_toml_str(text)
            .unwrap()
            .validate()
            .unwrap();
        assert_eq!(config.listen.port(), 7701);
        assert_eq!(config.policy.max_age, Duration::from_secs(10));
        assert_eq!(config.operators[0].id, "alice");
        assert_eq!(config.operators[0].role, crate::keys::Role::Pilot);
        assert_eq!(config.policy.vehicle_id, "drone-7");
        // An enrolment without a role says so.
        let err = OperatorSection::from_toml_str(
            "[[operators]]\nid = \"a\"\npublic_key = \"ea4a6c63e29c520abef5507b132ec5f9954776aebebe7b92421eea691446d22c\"\n",
        )
        .unwrap_err()
        .to_string();
        assert!(err.contains("role"), "{err}");
    }

    fn enrolling(public_key: &str) -> OperatorSection {
        OperatorSection {
            vehicle_id: "drone-7".into(),
            operators: vec![AuthorizedOperator::new(
                "sim",
                public_key,
                crate::keys::Role::Command,
            )],
            ..OperatorSection::default()
        }
    }

    #[test]
    fn the_simulator_keys_are_refused_outside_the_simulator() {
        for key in crate::keys::SITL_PUBLIC_KEYS {
            let err = enrolling(key).validate().unwrap_err().to_string();
            assert!(
                err.contains("operator.operators") && err.contains("mxd run --sitl"),
                "{err}"
            );
            let sitl = OperatorSection {
                sitl: true,
                ..enrolling(key)
            };
            assert!(sitl.validate().is_ok());
        }
        let other = "ea4a6c63e29c520abef5507b132ec5f9954776aebebe7b92421eea691446d22c";
        assert!(enrolling(other).validate().is_ok());
    }

    #[test]
    fn the_vehicle_id_is_a_name_and_the_floor_a_percentage() {
        let other = "ea4a6c63e29c520abef5507b132ec5f9954776aebebe7b92421eea691446d22c";
        let bad_vehicle = OperatorSection {
            vehicle_id: "drone 7".into(),
            ..enrolling(other)
        };
        let err = bad_vehicle.validate().unwrap_err().to_string();
        assert!(err.contains("operator.vehicle_id"), "{err}");
        let floor = OperatorSection {
            battery_override_floor_pct: 120.0,
            ..enrolling(other)
        };
        let err = floor.validate().unwrap_err().to_string();
        assert!(err.contains("battery_override_floor_pct"), "{err}");
        let unnamed = OperatorSection {
            vehicle_id: String::new(),
            ..enrolling(other)
        };
        assert!(
            !unnamed.validate().unwrap().policy.vehicle_id.is_empty(),
            "the host name"
        );
    }

    #[test]
    fn unknown_keys_and_bad_keys_are_named() {
        let err = OperatorSection::from_toml_str("lisen = \"x\"")
            .unwrap_err()
            .to_string();
        assert!(err.contains("lisen"), "{err}");
        let section = OperatorSection {
            vehicle_id: "v".into(),
            operators: vec![AuthorizedOperator::new(
                "bob",
                "zz",
                crate::keys::Role::Pilot,
            )],
            ..OperatorSection::default()
        };
        let err = section.validate().unwrap_err().to_string();
        assert!(
            err.contains("operator.operators") && err.contains("zz"),
            "{err}"
        );
    }
}
