//! Fault-injection scenarios read from TOML (`sitl/scenarios/*.toml`, format in
//! `sitl/README.md`). A scenario is data, not code, so a failing integration
//! test can be replayed by anyone with the file and the seed. Times are sim time.

use std::time::Duration;

use serde::Deserialize;

/// A parsed scenario. Every field is optional; the default has no faults.
#[derive(Debug, Clone, Default, Deserialize, PartialEq)]
#[serde(deny_unknown_fields)]
pub struct Scenario {
    /// Overrides the timing profile's boot-to-ready time.
    #[serde(default, with = "humantime_serde")]
    pub ready_after: Option<Duration>,
    #[serde(default)]
    pub link: LinkFaultSpec,
    #[serde(default)]
    pub mission_reject: Vec<MissionReject>,
    #[serde(default)]
    pub deny_command: Vec<DenyCommand>,
    #[serde(default)]
    pub command_ack_lost: Vec<CommandAckLost>,
    #[serde(default)]
    pub command_in_progress: Vec<CommandInProgress>,
    #[serde(default)]
    pub mission_request_order: Vec<MissionRequestOrder>,
    #[serde(default)]
    pub gps_loss: Vec<Window>,
    #[serde(default)]
    pub battery: BatterySpec,
    #[serde(default)]
    pub wind: Option<Wind>,
    #[serde(default)]
    pub push: Vec<Push>,
    #[serde(default)]
    pub pilot: Vec<PilotAction>,
    /// Parameters set before boot, as a vehicle's setup would (`RTL_AUTOLAND = 2`).
    #[serde(default)]
    pub params: std::collections::BTreeMap<String, f32>,
}

#[derive(Debug, Clone, Default, Deserialize, PartialEq)]
#[serde(deny_unknown_fields)]
pub struct LinkFaultSpec {
    /// Percentage of datagrams dropped, independently in each direction.
    #[serde(default)]
    pub loss_percent: f64,
    #[serde(default)]
    pub outage: Vec<Window>,
    /// Frames of one message lost on the way (after the random loss), the next `times` of them.
    #[serde(default)]
    pub drop: Vec<DropFrames>,
    /// Downlink frames sent damaged, as a noisy radio or a buggy bridge would pass them on.
    #[serde(default)]
    pub corrupt: Vec<CorruptFrames>,
    /// TCP: the vehicle closes its client's connection at these sim times (and accepts the next).
    #[serde(default)]
    pub disconnect: Vec<At>,
    /// TCP: each frame is written in pieces of this many bytes, each flushed on its own, as a
    /// slow serial bridge passes a stream on.
    pub write_chunk_bytes: Option<usize>,
}

#[derive(Debug, Clone, Copy, Deserialize, PartialEq, Eq)]
#[serde(rename_all = "lowercase")]
pub enum LinkDirection {
    /// Client → vehicle.
    Uplink,
    /// Vehicle → client.
    Downlink,
}

/// Lose the next `times` frames with MAVLink message id `message` going `direction`.
#[derive(Debug, Clone, Deserialize, PartialEq)]
#[serde(deny_unknown_fields)]
pub struct DropFrames {
    pub message: u32,
    pub direction: LinkDirection,
    pub times: u32,
}

#[derive(Debug, Clone, Copy, Deserialize, PartialEq, Eq)]
#[serde(rename_all = "snake_case")]
pub enum Corruption {
    /// One checksum byte flipped.
    Crc,
    /// The message id changed to one no dialect defines (the checksum cannot be checked).
    UnknownId,
    /// Payload byte `byte` set to `value` and the checksum recomputed: a well-formed frame
    /// whose content does not decode (an enum value out of range).
    Payload,
}

/// Damage the next `times` downlink frames with message id `message`.
#[derive(Debug, Clone, Deserialize, PartialEq)]
#[serde(deny_unknown_fields)]
pub struct CorruptFrames {
    pub message: u32,
    pub times: u32,
    pub how: Corruption,
    /// `how = "payload"`: which payload byte, and its new value.
    pub byte: Option<usize>,
    pub value: Option<u8>,
}

/// A moment in sim time.
#[derive(Debug, Clone, Copy, Deserialize, PartialEq)]
#[serde(deny_unknown_fields)]
pub struct At {
    #[serde(with = "humantime_serde")]
    pub at: Duration,
}

/// A half-open interval of sim time `[start, start + duration)`.
#[derive(Debug, Clone, Copy, Deserialize, PartialEq)]
#[serde(deny_unknown_fields)]
pub struct Window {
    #[serde(with = "humantime_serde")]
    pub start: Duration,
    #[serde(with = "humantime_serde")]
    pub duration: Duration,
}

impl Window {
    pub fn contains(&self, now_s: f64) -> bool {
        let start = self.start.as_secs_f64();
        now_s >= start && now_s < start + self.duration.as_secs_f64()
    }
}

#[derive(Debug, Clone, Copy, Deserialize, PartialEq, Eq, Default)]
#[serde(rename_all = "lowercase")]
pub enum MissionKind {
    #[default]
    Mission,
    Fence,
    Rally,
}

#[derive(Debug, Clone, Copy, Deserialize, PartialEq, Eq, Default)]
#[serde(rename_all = "lowercase")]
pub enum RejectStage {
    /// Answer the MISSION_COUNT itself with the code.
    Count,
    /// Ask for every item, then answer the last one with the code (nothing is stored).
    #[default]
    End,
}

/// Reject the next `times` uploads of `kind` with MISSION_ACK `ack` (a MAV_MISSION_RESULT number).
#[derive(Debug, Clone, Deserialize, PartialEq)]
#[serde(deny_unknown_fields)]
pub struct MissionReject {
    #[serde(default)]
    pub kind: MissionKind,
    pub times: u32,
    pub ack: u8,
    #[serde(default)]
    pub stage: RejectStage,
}

#[derive(Debug, Clone, Copy, Deserialize, PartialEq, Eq)]
#[serde(rename_all = "lowercase")]
pub enum DenyResult {
    Denied,
    Failed,
    #[serde(rename = "temporarily_rejected")]
    TemporarilyRejected,
}

/// Answer the next `times` COMMAND_LONG/COMMAND_INT with id `command` by `result`.
#[derive(Debug, Clone, Deserialize, PartialEq)]
#[serde(deny_unknown_fields)]
pub struct DenyCommand {
    pub command: u16,
    pub times: u32,
    pub result: DenyResult,
}

/// The vehicle acts on the next `times` commands with id `command`, but their COMMAND_ACK is
/// lost on the way back.
#[derive(Debug, Clone, Deserialize, PartialEq)]
#[serde(deny_unknown_fields)]
pub struct CommandAckLost {
    pub command: u16,
    pub times: u32,
}

/// The next `times` commands with id `command` are answered IN_PROGRESS at once and carried out
/// `after` later, when their real answer follows (the MAVLink command protocol's long-running
/// commands: IN_PROGRESS, then the final result).
#[derive(Debug, Clone, Deserialize, PartialEq)]
#[serde(deny_unknown_fields)]
pub struct CommandInProgress {
    pub command: u16,
    pub times: u32,
    #[serde(with = "humantime_serde")]
    pub after: Duration,
}

/// Every upload of `kind` with `max(order) + 1` items asks for the items in `order` (repeats
/// allowed, every seq at least once) instead of 0, 1, 2, …; an item it did not ask for next is
/// treated as a wrong seq. Neither recorded autopilot does this on a clean link; it stands for
/// a receiver that asks again for items or asks out of order, which a client must answer
/// whatever it asks for.
#[derive(Debug, Clone, Deserialize, PartialEq)]
#[serde(deny_unknown_fields)]
pub struct MissionRequestOrder {
    #[serde(default)]
    pub kind: MissionKind,
    pub order: Vec<u16>,
}

#[derive(Debug, Clone, Default, Deserialize, PartialEq)]
#[serde(deny_unknown_fields)]
pub struct BatterySpec {
    /// BATT_CAPACITY in mAh (default 3300).
    pub capacity_mah: Option<f64>,
    /// Multiplies the modelled current draw (default 1).
    pub drain_multiplier: Option<f64>,
    /// Charge already consumed at boot, in mAh.
    pub consumed_at_boot_mah: Option<f64>,
    /// Voltage sags with current and depth of discharge when true.
    #[serde(default)]
    pub voltage_sag: bool,
}

/// Steady wind. `from_deg` is where it blows from (meteorological, 0 = north).
#[derive(Debug, Clone, Copy, Deserialize, PartialEq)]
#[serde(deny_unknown_fields)]
pub struct Wind {
    pub speed_m_s: f64,
    pub from_deg: f64,
}

/// Push the vehicle at `speed_m_s` towards (`lat`, `lon`) from sim time `at` until it is there,
/// overriding its own navigation (used to breach a fence), or until someone selects a mode: on
/// real SITL the push is a second ground station's GUIDED reposition, and mxd's RTL after the
/// breach supersedes it there too.
#[derive(Debug, Clone, Copy, Deserialize, PartialEq)]
#[serde(deny_unknown_fields)]
pub struct Push {
    #[serde(with = "humantime_serde")]
    pub at: Duration,
    pub lat: f64,
    pub lon: f64,
    pub speed_m_s: f64,
}

/// When a pilot action fires: an event plus a delay.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Trigger {
    /// Sim time since boot.
    Boot(Duration),
    /// After the vehicle became ready to arm.
    Ready(Duration),
    /// After the vehicle accepted a complete (non-empty) mission upload.
    MissionUploaded(Duration),
    /// After the vehicle armed.
    Armed(Duration),
    /// After the vehicle first entered RTL (a failsafe it was sent into).
    Rtl(Duration),
}

impl Trigger {
    pub fn delay(&self) -> Duration {
        match *self {
            Trigger::Boot(d)
            | Trigger::Ready(d)
            | Trigger::MissionUploaded(d)
            | Trigger::Armed(d)
            | Trigger::Rtl(d) => d,
        }
    }
}

impl<'de> Deserialize<'de> for Trigger {
    fn deserialize<D: serde::Deserializer<'de>>(de: D) -> Result<Self, D::Error> {
        let s = String::deserialize(de)?;
        s.parse().map_err(serde::de::Error::custom)
    }
}

impl std::str::FromStr for Trigger {
    type Err = ScenarioError;
    fn from_str(s: &str) -> Result<Self, Self::Err> {
        let s = s.trim();
        let (event, delay) = match s.split_once('+') {
            Some((e, d)) => (e.trim(), d.trim()),
            None if s.chars().next().is_some_and(|c| c.is_ascii_digit()) => ("boot", s),
            None => (s, "0s"),
        };
        let delay = humantime::parse_duration(delay)
            .map_err(|e| ScenarioError::BadTrigger(s.to_string(), e.to_string()))?;
        match event {
            "boot" => Ok(Trigger::Boot(delay)),
            "ready" => Ok(Trigger::Ready(delay)),
            "mission_uploaded" => Ok(Trigger::MissionUploaded(delay)),
            "armed" => Ok(Trigger::Armed(delay)),
            "rtl" => Ok(Trigger::Rtl(delay)),
            other => Err(ScenarioError::BadTrigger(
                s.to_string(),
                format!(
                    "unknown event {other:?}: expected boot, ready, mission_uploaded, armed or rtl"
                ),
            )),
        }
    }
}

#[derive(Debug, Clone, Copy, Deserialize, PartialEq, Eq)]
#[serde(rename_all = "lowercase")]
pub enum PilotKind {
    Arm,
    Disarm,
    Mode,
}

/// Something a pilot does on the RC transmitter, e.g. switch to AUTO.
#[derive(Debug, Clone, Deserialize, PartialEq)]
#[serde(deny_unknown_fields)]
pub struct PilotAction {
    pub at: Trigger,
    pub action: PilotKind,
    /// Mode name for `action = "mode"` (AUTO, GUIDED, LOITER, RTL, LAND, STABILIZE, MANUAL).
    pub mode: Option<String>,
}

#[derive(Debug, thiserror::Error)]
pub enum ScenarioError {
    #[error("cannot read scenario {path}: {source}")]
    Read {
        path: String,
        source: std::io::Error,
    },
    #[error("bad scenario {path}: {source}")]
    Parse {
        path: String,
        source: toml::de::Error,
    },
    #[error("bad trigger {0:?}: {1}")]
    BadTrigger(String, String),
    #[error("bad scenario: {0}")]
    Invalid(String),
}

impl Scenario {
    pub fn from_toml(text: &str) -> Result<Self, ScenarioError> {
        let sc: Scenario = toml::from_str(text).map_err(|source| ScenarioError::Parse {
            path: "<string>".into(),
            source,
        })?;
        sc.validate()?;
        Ok(sc)
    }

    pub fn from_file(path: &std::path::Path) -> Result<Self, ScenarioError> {
        let text = std::fs::read_to_string(path).map_err(|source| ScenarioError::Read {
            path: path.display().to_string(),
            source,
        })?;
        let sc: Scenario = toml::from_str(&text).map_err(|source| ScenarioError::Parse {
            path: path.display().to_string(),
            source,
        })?;
        sc.validate()?;
        Ok(sc)
    }

    fn validate(&self) -> Result<(), ScenarioError> {
        if !(0.0..=100.0).contains(&self.link.loss_percent) {
            return Err(ScenarioError::Invalid(format!(
                "link.loss_percent {} is not within 0..=100",
                self.link.loss_percent
            )));
        }
        if let Some(c) = self.battery.capacity_mah
            && c <= 0.0
        {
            return Err(ScenarioError::Invalid(format!(
                "battery.capacity_mah {c} must be positive"
            )));
        }
        for name in self.params.keys() {
            if !crate::params::Params::known_anywhere(name) {
                return Err(ScenarioError::Invalid(format!(
                    "params.{name}: no simulated vehicle has this parameter"
                )));
            }
        }
        if self.link.write_chunk_bytes == Some(0) {
            return Err(ScenarioError::Invalid(
                "link.write_chunk_bytes must be at least 1".into(),
            ));
        }
        for c in &self.link.corrupt {
            if c.how == Corruption::Payload && (c.byte.is_none() || c.value.is_none()) {
                return Err(ScenarioError::Invalid(format!(
                    "link.corrupt of message {} with how = \"payload\" needs byte and value",
                    c.message
                )));
            }
        }
        for r in &self.mission_request_order {
            let n = r.order.iter().max().map_or(0, |m| usize::from(*m) + 1);
            if n == 0 || (0..n).any(|s| !r.order.contains(&(s as u16))) {
                return Err(ScenarioError::Invalid(format!(
                    "mission_request_order {:?} must ask for every seq from 0 to its largest",
                    r.order
                )));
            }
        }
        for p in &self.pilot {
            if p.action == PilotKind::Mode && p.mode.is_none() {
                return Err(ScenarioError::Invalid(
                    "pilot action \"mode\" needs a mode = \"...\"".into(),
                ));
            }
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn parses_documented_example() {
        let sc = Scenario::from_toml(
            r#"
ready_after = "3s"
[link]
loss_percent = 5.0
outage = [{ start = "60s", duration = "10s" }]
[[mission_reject]]
times = 2
ack = 1
[[deny_command]]
command = 400
times = 1
result = "failed"
[[pilot]]
at = "mission_uploaded+2s"
action = "mode"
mode = "AUTO"
[[pilot]]
at = "30s"
action = "arm"
"#,
        )
        .unwrap();
        assert_eq!(
            sc.pilot[0].at,
            Trigger::MissionUploaded(Duration::from_secs(2))
        );
        assert_eq!(sc.pilot[1].at, Trigger::Boot(Duration::from_secs(30)));
        assert_eq!(sc.mission_reject[0].stage, RejectStage::End);
    }

    #[test]
    fn the_readme_example_parses() {
        let readme = include_str!("../README.md");
        let from = readme.find("## Scenario format").unwrap();
        let start = from + readme[from..].find("```toml\n").unwrap() + "```toml\n".len();
        let end = start + readme[start..].find("```").unwrap();
        let sc = Scenario::from_toml(&readme[start..end]).unwrap();
        assert_eq!(sc.link.corrupt[0].how, Corruption::Payload);
        assert_eq!(sc.mission_request_order[0].order.len(), 9);
    }

    #[test]
    fn unknown_key_is_named() {
        let err = Scenario::from_toml("lossy = 3").unwrap_err().to_string();
        assert!(err.contains("lossy"), "{err}");
    }

    #[test]
    fn incomplete_faults_are_refused_with_what_is_missing() {
        let err =
            Scenario::from_toml("[[link.corrupt]]\nmessage = 0\ntimes = 1\nhow = \"payload\"\n")
                .unwrap_err()
                .to_string();
        assert!(err.contains("byte and value"), "{err}");
        let err = Scenario::from_toml("[[mission_request_order]]\norder = [0, 2]\n")
            .unwrap_err()
            .to_string();
        assert!(err.contains("every seq"), "{err}");
        assert!(Scenario::from_toml("[[mission_request_order]]\norder = []\n").is_err());
    }

    #[test]
    fn params_are_checked_by_name() {
        let sc = Scenario::from_toml("[params]\nRTL_AUTOLAND = 2\n").unwrap();
        assert_eq!(sc.params.get("RTL_AUTOLAND"), Some(&2.0));
        let err = Scenario::from_toml("[params]\nNO_SUCH_PARAM = 1\n").unwrap_err();
        assert!(err.to_string().contains("NO_SUCH_PARAM"), "{err}");
    }
}
