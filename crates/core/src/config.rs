//! The daemon's configuration: one TOML file, parsed then validated.
//!
//! Parsing and validation are separate steps so that a typo and a dangerous
//! value fail differently: serde rejects unknown keys and malformed values
//! by name (`unknown field `rtl_treshold_pct``), then [`Config::validate`]
//! checks the relations between values (`hard_floor_pct` below
//! `rtl_threshold_pct`). Every default is the seed's number, so an empty
//! file is a working configuration. The text comes in as a string: reading
//! the file is the shell's job.

use std::path::PathBuf;
use std::time::Duration;

use serde::{Deserialize, Serialize};
use thiserror::Error;

use crate::executor::{ExecutorConfig, ExecutorConfigError};
use crate::restart::{RestartPolicy, RestartPolicyError};

/// The whole daemon configuration.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct Config {
    /// The state machine, its retry budget and its failsafe ladders.
    pub executor: ExecutorConfig,
    pub mission: MissionSection,
    pub link: LinkSection,
    pub flight_log: FlightLogSection,
    /// How the daemon's supervisor restarts a failed component.
    pub supervisor: RestartPolicy,
    /// The health aggregator and its HTTP endpoints.
    pub health: HealthSection,
    /// The telemetry stream's operator overlay.
    pub telemetry: TelemetrySection,
    /// The operator link (`[operator]`), kept as TOML here: its keys are
    /// the operator link crate's to parse and validate (by name, like
    /// these).
    pub operator: Option<toml::Table>,
    /// The scan controller (`[scan]`); absent: this airframe flies
    /// without one.
    pub scan: Option<ScanSection>,
    /// The mission client (`[mission_client]`: `server`, `state_dir`,
    /// timeouts, `push_retry`), kept as TOML here like `[operator]`: its
    /// keys are the mission client crate's to parse; absent: map objects
    /// come from the `--map-objects` file and diffs stay pending on disk.
    pub mission_client: Option<toml::Table>,
}

/// The scan controller.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct ScanSection {
    /// The detection feed's UDP address (`docs/detection-feed.md`); empty:
    /// no feed socket.
    pub feed: String,
    /// Confidence floor, de-duplication radius, follow limits.
    pub rules: crate::scan::ScanConfig,
}

impl Default for ScanSection {
    fn default() -> Self {
        ScanSection {
            feed: "127.0.0.1:14590".into(),
            rules: crate::scan::ScanConfig::default(),
        }
    }
}

/// The health aggregator.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct HealthSection {
    /// `/health` (JSON) and `/metrics` (Prometheus text) are served here;
    /// empty: not served.
    pub listen: String,
    /// How often every component is asked for its health.
    #[serde(with = "humantime_serde")]
    pub poll: Duration,
    /// A component silent this long turns yellow; twice as long, red.
    #[serde(with = "humantime_serde")]
    pub report_deadline: Duration,
}

impl Default for HealthSection {
    fn default() -> Self {
        HealthSection {
            listen: "127.0.0.1:9464".into(),
            poll: Duration::from_secs(1),
            report_deadline: Duration::from_secs(3),
        }
    }
}

/// The telemetry stream.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct TelemetrySection {
    /// Rate of the telemetry overlay sent over the operator link.
    pub overlay_rate_hz: f64,
}

impl Default for TelemetrySection {
    fn default() -> Self {
        TelemetrySection {
            overlay_rate_hz: 5.0,
        }
    }
}

/// Where the mission comes from.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct MissionSection {
    /// A mission JSON file, or a QGroundControl `.plan` file (by extension).
    /// Relative paths are relative to the configuration file's folder.
    pub path: PathBuf,
    /// Upload plan items whose command mxd does not know unchanged, instead
    /// of refusing the plan. mxd then cannot tell what such an item does to
    /// the route, so the fence checks do not cover it.
    pub pass_through_unknown: bool,
    /// What is known of the ground: `none` (terrain-relative items are
    /// refused) or `flat` (the operator declares the ground flat at home's
    /// height; mxd also serves that height to the autopilot's terrain requests).
    pub terrain: crate::mission::Terrain,
}

impl Config {
    /// The limits missions are checked against, with the mission section's
    /// pass-through choice.
    pub fn mission_limits(&self) -> crate::mission::MissionLimits {
        crate::mission::MissionLimits {
            pass_through_unknown: self.mission.pass_through_unknown,
            terrain: self.mission.terrain,
            ..self.executor.mission_limits.clone()
        }
    }
}

impl Default for MissionSection {
    fn default() -> Self {
        MissionSection {
            path: PathBuf::from("missions/copter-survey.json"),
            pass_through_unknown: false,
            terrain: crate::mission::Terrain::None,
        }
    }
}

/// The MAVLink connection to the flight controller.
///
/// These defaults are the only ones: `mxd_link::LinkConfig`'s default is
/// built from them, and `config/mxd.toml`, which says its values are the
/// defaults, is held to them by a test. The connection is the drone's UART
/// (a Raspberry Pi's), not a UDP port open to every interface: an empty
/// file must not leave the autopilot link to whoever on the network
/// speaks first.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct LinkSection {
    /// Connection string: `udpin:0.0.0.0:14550`, `tcpout:127.0.0.1:5760`,
    /// `serial:/dev/ttyACM0:57600`, or MAVSDK's `udp://:14540` forms.
    pub connection: String,
    /// Our system id; `None` adopts the autopilot's.
    pub system_id: Option<u8>,
    /// MAV_COMP_ID_ONBOARD_COMPUTER by default.
    pub component_id: u8,
    /// The autopilot counts as lost after this long without a HEARTBEAT.
    #[serde(with = "humantime_serde")]
    pub heartbeat_timeout: Duration,
    /// How long to wait for a COMMAND_ACK before resending.
    #[serde(with = "humantime_serde")]
    pub command_ack_timeout: Duration,
    /// Sends of one command (the first plus resends) before it times out.
    pub command_attempts: u32,
    /// Rate asked for GLOBAL_POSITION_INT on the ground; while armed the
    /// link asks for what the transport carries (50 Hz on UDP, TCP and fast
    /// serial), since that stream drives the geofence check.
    pub position_rate_hz: f64,
    /// MAVLink 2 signing: the key file (a passphrase, as Mission Planner and
    /// MAVProxy take it, or 64 hex digits; mode 0600, refused if others may
    /// read it). With a key every frame mxd sends is signed and every
    /// unsigned or badly signed frame is refused. Absent: no signing.
    pub signing_key_file: Option<PathBuf>,
    /// Where the signing timestamps are kept across restarts (fsync'd);
    /// absent: next to the key file, `KEY_FILE.timestamps`.
    pub signing_timestamps: Option<PathBuf>,
}

impl LinkSection {
    /// The signing timestamps' file for this key file.
    pub fn signing_timestamp_file(&self, key_file: &std::path::Path) -> PathBuf {
        self.signing_timestamps.clone().unwrap_or_else(|| {
            let mut name = key_file.as_os_str().to_os_string();
            name.push(".timestamps");
            PathBuf::from(name)
        })
    }
}

impl Default for LinkSection {
    fn default() -> Self {
        LinkSection {
            connection: "serial:/dev/ttyAMA0:921600".to_string(),
            system_id: None,
            component_id: 191,
            heartbeat_timeout: Duration::from_secs(3),
            command_ack_timeout: Duration::from_millis(1000),
            command_attempts: 3,
            position_rate_hz: 10.0,
            signing_key_file: None,
            signing_timestamps: None,
        }
    }
}

/// Where flight records (tlog, timeline, report) are written.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct FlightLogSection {
    pub dir: PathBuf,
    /// Record every MAVLink frame in and out as a `.tlog`.
    pub tlog: bool,
}

impl Default for FlightLogSection {
    fn default() -> Self {
        FlightLogSection {
            dir: PathBuf::from("flights"),
            tlog: true,
        }
    }
}

/// Why a configuration was refused.
#[derive(Debug, Error)]
pub enum ConfigError {
    /// Not TOML, an unknown key, or a value of the wrong shape; the message
    /// names the key and the line.
    #[error("configuration is not valid TOML for mxd: {0}")]
    Parse(#[from] toml::de::Error),
    #[error(transparent)]
    Executor(#[from] ExecutorConfigError),
    #[error(transparent)]
    Supervisor(#[from] RestartPolicyError),
    #[error("{field}: {reason}")]
    Invalid { field: &'static str, reason: String },
    /// The link would still be resending a command when the executor gives
    /// up on it and sends the next attempt.
    #[error(
        "link.command_ack_timeout ({ack_timeout:?}) × link.command_attempts ({attempts}) = \
         {link_total:?} must be below executor.command_timeout ({command_timeout:?}): \
         the executor would give up on a command the link is still resending"
    )]
    CommandTimeouts {
        ack_timeout: Duration,
        attempts: u32,
        link_total: Duration,
        command_timeout: Duration,
    },
}

impl Config {
    /// Parses and validates a configuration file's text.
    pub fn from_toml_str(text: &str) -> Result<Config, ConfigError> {
        let mut config: Config = toml::from_str(text)?;
        // One switch, read where the mission is named, held where missions
        // are checked (import, BIT, patches).
        config.executor.mission_limits.pass_through_unknown = config.mission.pass_through_unknown;
        config.executor.mission_limits.terrain = config.mission.terrain;
        config.validate()?;
        Ok(config)
    }

    /// Checks the relations between values that parsing alone cannot.
    pub fn validate(&self) -> Result<(), ConfigError> {
        self.executor.validate()?;
        let link = &self.link;
        if link.connection.trim().is_empty() {
            return Err(ConfigError::Invalid {
                field: "link.connection",
                reason: "must not be empty".into(),
            });
        }
        if link.heartbeat_timeout.is_zero() {
            return Err(ConfigError::Invalid {
                field: "link.heartbeat_timeout",
                reason: "must be greater than zero".into(),
            });
        }
        if link.command_ack_timeout.is_zero() {
            return Err(ConfigError::Invalid {
                field: "link.command_ack_timeout",
                reason: "must be greater than zero".into(),
            });
        }
        if link.command_attempts == 0 || link.command_attempts > 10 {
            return Err(ConfigError::Invalid {
                field: "link.command_attempts",
                reason: format!("{} is outside 1..=10", link.command_attempts),
            });
        }
        let link_total = link
            .command_ack_timeout
            .saturating_mul(link.command_attempts);
        if link_total >= self.executor.command_timeout {
            return Err(ConfigError::CommandTimeouts {
                ack_timeout: link.command_ack_timeout,
                attempts: link.command_attempts,
                link_total,
                command_timeout: self.executor.command_timeout,
            });
        }
        if !(link.position_rate_hz.is_finite() && (1.0..=50.0).contains(&link.position_rate_hz)) {
            return Err(ConfigError::Invalid {
                field: "link.position_rate_hz",
                reason: format!(
                    "{} is outside 1..=50 Hz (the geofence check needs at least 1 Hz)",
                    link.position_rate_hz
                ),
            });
        }
        if link.component_id == 0 {
            return Err(ConfigError::Invalid {
                field: "link.component_id",
                reason: "0 is the broadcast id".into(),
            });
        }
        self.supervisor.validate()?;
        if self.health.poll.is_zero() || self.health.report_deadline < self.health.poll {
            return Err(ConfigError::Invalid {
                field: "health.report_deadline",
                reason: format!(
                    "{:?} must be at least health.poll ({:?}), which must be above zero",
                    self.health.report_deadline, self.health.poll
                ),
            });
        }
        let rate = self.telemetry.overlay_rate_hz;
        if !(rate.is_finite() && (0.1..=50.0).contains(&rate)) {
            return Err(ConfigError::Invalid {
                field: "telemetry.overlay_rate_hz",
                reason: format!("{rate} is outside 0.1..=50 Hz"),
            });
        }
        if self.mission.path.as_os_str().is_empty() {
            return Err(ConfigError::Invalid {
                field: "mission.path",
                reason: "must name a mission file".into(),
            });
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::executor::{LaunchPolicy, Variant};

    #[test]
    fn empty_file_gives_the_seed_defaults() {
        let config = Config::from_toml_str("").unwrap();
        assert_eq!(config, Config::default());
        assert_eq!(config.executor.retry.max_attempts, 3);
        assert_eq!(
            config.executor.lost_link.degraded_after,
            Duration::from_secs(5)
        );
        assert_eq!(
            config.executor.lost_link.lost_after,
            Duration::from_secs(30)
        );
        assert_eq!(
            config.executor.lost_link.follow_grace,
            Duration::from_secs(30)
        );
        assert_eq!(config.executor.battery.rtl_threshold_pct, 25.0);
        assert_eq!(config.executor.battery.hard_floor_pct, 15.0);
        assert_eq!(config.executor.launch, LaunchPolicy::Operator);
        assert_eq!(config.link.heartbeat_timeout, Duration::from_secs(3));
        assert_eq!(config.link.component_id, 191);
    }

    #[test]
    fn durations_are_humantime() {
        let config = Config::from_toml_str(
            "[executor.lost_link]\ndegraded_after = \"2s\"\nlost_after = \"1m\"\nfollow_grace = \"45s\"\n",
        )
        .unwrap();
        assert_eq!(
            config.executor.lost_link.degraded_after,
            Duration::from_secs(2)
        );
        assert_eq!(
            config.executor.lost_link.lost_after,
            Duration::from_secs(60)
        );
        assert_eq!(
            config.executor.lost_link.follow_grace,
            Duration::from_secs(45)
        );
    }

    #[test]
    fn unknown_keys_are_rejected_by_name() {
        let err = Config::from_toml_str("[executor.battery]\nrtl_treshold_pct = 30\n").unwrap_err();
        let text = err.to_string();
        assert!(text.contains("rtl_treshold_pct"), "{text}");

        let err =
            Config::from_toml_str("[lnk]\nconnection = \"udpin:0.0.0.0:14550\"\n").unwrap_err();
        assert!(err.to_string().contains("lnk"), "{err}");
    }

    /// `config/mxd.toml` says every value it shows is the default.
    #[test]
    fn the_drone_configurations_link_section_is_the_default() {
        let text = include_str!("../../../config/mxd.toml");
        let file: toml::Table = toml::from_str(text).unwrap();
        let link: LinkSection = file["link"].clone().try_into().unwrap();
        assert_eq!(link, LinkSection::default());
        let shown: Vec<&String> = file["link"].as_table().unwrap().keys().collect();
        let all = toml::Table::try_from(LinkSection::default()).unwrap();
        for key in all.keys() {
            assert!(
                shown.contains(&key),
                "config/mxd.toml does not show link.{key}"
            );
        }
    }

    #[test]
    fn floor_above_threshold_is_rejected_with_both_values() {
        let err = Config::from_toml_str(
            "[executor.battery]\nrtl_threshold_pct = 25\nhard_floor_pct = 30\n",
        )
        .unwrap_err();
        let text = err.to_string();
        assert!(
            text.contains("hard_floor_pct") && text.contains("30") && text.contains("25"),
            "{text}"
        );
    }

    #[test]
    fn link_values_are_checked() {
        let err = Config::from_toml_str("[link]\ncommand_attempts = 0\n").unwrap_err();
        assert!(
            err.to_string().starts_with("link.command_attempts"),
            "{err}"
        );
        let err = Config::from_toml_str("[link]\nposition_rate_hz = 0.2\n").unwrap_err();
        assert!(
            err.to_string().starts_with("link.position_rate_hz"),
            "{err}"
        );
        let err = Config::from_toml_str("[link]\nheartbeat_timeout = \"0s\"\n").unwrap_err();
        assert!(
            err.to_string().starts_with("link.heartbeat_timeout"),
            "{err}"
        );
    }

    #[test]
    fn link_resends_must_end_before_the_executor_gives_up() {
        let err =
            Config::from_toml_str("[link]\ncommand_ack_timeout = \"2s\"\ncommand_attempts = 3\n")
                .unwrap_err();
        let text = err.to_string();
        assert!(
            text.contains("link.command_ack_timeout")
                && text.contains("link.command_attempts")
                && text.contains("executor.command_timeout")
                && text.contains("6s")
                && text.contains("5s"),
            "{text}"
        );
        let err = Config::from_toml_str(
            "[link]\ncommand_attempts = 5\n[executor]\ncommand_timeout = \"5s\"\n",
        )
        .unwrap_err();
        assert!(matches!(err, ConfigError::CommandTimeouts { .. }), "{err}");
        Config::from_toml_str(
            "[link]\ncommand_ack_timeout = \"2s\"\ncommand_attempts = 3\n[executor]\ncommand_timeout = \"7s\"\n",
        )
        .expect("a longer executor timeout covers the link's resends");
    }

    #[test]
    fn checked_in_profiles_load() {
        let daemon = Config::from_toml_str(include_str!("../../../config/mxd.toml")).unwrap();
        assert_eq!(daemon.executor.launch, LaunchPolicy::Operator);
        assert_eq!(daemon.executor.variant, Variant::Multirotor);

        let sitl = Config::from_toml_str(include_str!("../../../config/sitl-copter.toml")).unwrap();
        assert_eq!(sitl.executor.launch, LaunchPolicy::Auto);
        assert_eq!(sitl.executor.variant, Variant::Multirotor);

        let plane = Config::from_toml_str(include_str!("../../../config/sitl-plane.toml")).unwrap();
        assert_eq!(plane.executor.variant, Variant::FixedWing);
    }
}
