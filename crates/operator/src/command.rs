//! Operator commands and the exact bytes an operator signs.
//!
//! JSON is how a command travels, not what is signed: two encoders may
//! order keys, escape strings or print numbers differently, so the
//! signature covers [`canonical_bytes`], a fixed-order, length-prefixed
//! byte string defined in `docs/operator-protocol.md` ("Canonical
//! encoding"). A verifier rebuilds it from the parsed fields, so any change
//! of vehicle, operator, counter, time, action, argument or rationale breaks
//! the signature. The bytes name the vehicle, so a command read off one
//! drone's link means nothing to another that enrols the same key; a launch
//! names the mission (its file's SHA-256) and an acknowledgement the BIT
//! report it accepts, so neither can be spent on a mission or a report the
//! operator never saw.

use std::fmt;

use base64::Engine;
use base64::engine::general_purpose::STANDARD as BASE64;
use ed25519_dalek::{Signer, SigningKey};
use serde::{Deserialize, Serialize};

/// The one protocol version this crate speaks (`"v"` on the wire, a byte
/// of the canonical encoding).
pub const PROTOCOL_VERSION: u64 = 1;

/// The domain-separation prefix of every signed byte string, so a
/// signature made for anything else can never pass as a command.
pub const SIGNING_DOMAIN: &[u8] = b"mxd-operator-command\0";

/// What an operator asks the daemon to do.
///
/// On the wire an object `{"kind": NAME, ...arguments}`; an argument the
/// action does not take, or one missing, is refused by name.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(try_from = "RawAction", into = "RawAction")]
pub enum Action {
    /// Arm and take off (multirotor; needed unless `launch = "auto"`) with
    /// the mission whose file hashes to `mission_sha256` (lower-case hex).
    Launch { mission_sha256: String },
    /// Accept the DEGRADED BIT report `bit_report_id` (the report's
    /// `report_id`) and go on.
    AcknowledgeDegradedBit { bit_report_id: String },
    /// Lower the battery land-now floor to `floor_pct` for this flight.
    OverrideBattery { floor_pct: f64 },
    /// Stop the mission: return to launch and land.
    Abort,
    /// Return to launch now.
    Rtl,
    /// Fly to this target candidate, then resume the route.
    ConfirmTarget { candidate_id: String },
    /// This candidate is not a target.
    RejectTarget { candidate_id: String },
    /// Follow this candidate.
    Follow { candidate_id: String },
    /// Stop following and resume the original mission.
    Release,
}

/// The wire form of an [`Action`], checked by `TryFrom`.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
struct RawAction {
    kind: String,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    floor_pct: Option<f64>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    candidate_id: Option<String>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    mission_sha256: Option<String>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    bit_report_id: Option<String>,
}

impl TryFrom<RawAction> for Action {
    type Error = String;

    fn try_from(raw: RawAction) -> Result<Action, String> {
        let RawAction {
            kind,
            floor_pct,
            candidate_id,
            mission_sha256,
            bit_report_id,
        } = raw;
        // Each action takes exactly its own argument (or none).
        let wants: &[&str] = match kind.as_str() {
            "launch" => &["mission_sha256"],
            "acknowledge_degraded_bit" => &["bit_report_id"],
            "override_battery" => &["floor_pct"],
            "confirm_target" | "reject_target" | "follow" => &["candidate_id"],
            "abort" | "rtl" | "release" => &[],
            other => return Err(format!("unknown action {other:?}")),
        };
        for (name, given) in [
            ("floor_pct", floor_pct.is_some()),
            ("candidate_id", candidate_id.is_some()),
            ("mission_sha256", mission_sha256.is_some()),
            ("bit_report_id", bit_report_id.is_some()),
        ] {
            match (wants.contains(&name), given) {
                (true, false) => return Err(format!("{kind} needs {name}")),
                (false, true) => return Err(format!("{kind} takes no {name}")),
                _ => {}
            }
        }
        let text = |v: Option<String>| v.unwrap_or_default();
        Ok(match kind.as_str() {
            "launch" => Action::Launch {
                mission_sha256: text(mission_sha256),
            },
            "acknowledge_degraded_bit" => Action::AcknowledgeDegradedBit {
                bit_report_id: text(bit_report_id),
            },
            "override_battery" => Action::OverrideBattery {
                floor_pct: floor_pct.unwrap_or(f64::NAN),
            },
            "confirm_target" => Action::ConfirmTarget {
                candidate_id: text(candidate_id),
            },
            "reject_target" => Action::RejectTarget {
                candidate_id: text(candidate_id),
            },
            "follow" => Action::Follow {
                candidate_id: text(candidate_id),
            },
            "abort" => Action::Abort,
            "rtl" => Action::Rtl,
            _ => Action::Release,
        })
    }
}

impl From<Action> for RawAction {
    fn from(action: Action) -> RawAction {
        let kind = action.name().to_string();
        let mut raw = RawAction {
            kind,
            ..RawAction::default()
        };
        match action {
            Action::OverrideBattery { floor_pct } => raw.floor_pct = Some(floor_pct),
            Action::ConfirmTarget { candidate_id }
            | Action::RejectTarget { candidate_id }
            | Action::Follow { candidate_id } => raw.candidate_id = Some(candidate_id),
            Action::Launch { mission_sha256 } => raw.mission_sha256 = Some(mission_sha256),
            Action::AcknowledgeDegradedBit { bit_report_id } => {
                raw.bit_report_id = Some(bit_report_id)
            }
            Action::Abort | Action::Rtl | Action::Release => {}
        }
        raw
    }
}

impl Action {
    /// The protocol's name of the action, e.g. `"override_battery"`.
    pub fn name(&self) -> &'static str {
        match self {
            Action::Launch { .. } => "launch",
            Action::AcknowledgeDegradedBit { .. } => "acknowledge_degraded_bit",
            Action::OverrideBattery { .. } => "override_battery",
            Action::Abort => "abort",
            Action::Rtl => "rtl",
            Action::ConfirmTarget { .. } => "confirm_target",
            Action::RejectTarget { .. } => "reject_target",
            Action::Follow { .. } => "follow",
            Action::Release => "release",
        }
    }

    /// Checks the arguments; `Err((field, reason))` names the bad one.
    pub fn validate(&self) -> Result<(), (&'static str, String)> {
        match self {
            Action::OverrideBattery { floor_pct } => {
                if !floor_pct.is_finite() || !(0.0..=100.0).contains(floor_pct) {
                    return Err((
                        "action.floor_pct",
                        format!("{floor_pct} is outside 0..=100"),
                    ));
                }
            }
            Action::ConfirmTarget { candidate_id }
            | Action::RejectTarget { candidate_id }
            | Action::Follow { candidate_id } => {
                if candidate_id.is_empty() || candidate_id.len() > MAX_CANDIDATE_ID_BYTES {
                    return Err((
                        "action.candidate_id",
                        format!(
                            "must be 1..={MAX_CANDIDATE_ID_BYTES} bytes, got {}",
                            candidate_id.len()
                        ),
                    ));
                }
            }
            Action::Launch { mission_sha256 } => {
                if mission_sha256.len() != 64
                    || !mission_sha256
                        .bytes()
                        .all(|b| b.is_ascii_digit() || (b'a'..=b'f').contains(&b))
                {
                    return Err((
                        "action.mission_sha256",
                        format!(
                            "{mission_sha256:?} is not 64 lower-case hex digits (the mission file's SHA-256)"
                        ),
                    ));
                }
            }
            Action::AcknowledgeDegradedBit { bit_report_id } => {
                if bit_report_id.is_empty() || bit_report_id.len() > MAX_CANDIDATE_ID_BYTES {
                    return Err((
                        "action.bit_report_id",
                        format!(
                            "must be 1..={MAX_CANDIDATE_ID_BYTES} bytes, got {}",
                            bit_report_id.len()
                        ),
                    ));
                }
            }
            Action::Abort | Action::Rtl | Action::Release => {}
        }
        Ok(())
    }

    fn encode_arguments(&self, out: &mut Vec<u8>) {
        match self {
            Action::OverrideBattery { floor_pct } => {
                // -0.0 and 0.0 are one percentage; sign one of them.
                let value = if *floor_pct == 0.0 { 0.0 } else { *floor_pct };
                out.extend_from_slice(&value.to_bits().to_be_bytes());
            }
            Action::ConfirmTarget { candidate_id }
            | Action::RejectTarget { candidate_id }
            | Action::Follow { candidate_id } => put_field(out, candidate_id.as_bytes()),
            Action::Launch { mission_sha256 } => put_field(out, mission_sha256.as_bytes()),
            Action::AcknowledgeDegradedBit { bit_report_id } => {
                put_field(out, bit_report_id.as_bytes())
            }
            Action::Abort | Action::Rtl | Action::Release => {}
        }
    }
}

impl fmt::Display for Action {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            Action::OverrideBattery { floor_pct } => {
                write!(f, "override_battery(floor_pct={floor_pct})")
            }
            Action::ConfirmTarget { candidate_id }
            | Action::RejectTarget { candidate_id }
            | Action::Follow { candidate_id } => write!(f, "{}({candidate_id})", self.name()),
            Action::Launch { mission_sha256 } => {
                write!(f, "launch(mission={})", short(mission_sha256))
            }
            Action::AcknowledgeDegradedBit { bit_report_id } => {
                write!(f, "acknowledge_degraded_bit({bit_report_id})")
            }
            other => f.write_str(other.name()),
        }
    }
}

/// What a launch names: the lower-case hex SHA-256 of the mission file's
/// bytes, as `sha256sum` prints it.
pub fn mission_sha256(file_bytes: &[u8]) -> String {
    use sha2::{Digest, Sha256};
    crate::keys::hex_encode(&Sha256::digest(file_bytes))
}

/// The first 12 characters of a hash, for people.
fn short(hash: &str) -> &str {
    hash.get(..12).unwrap_or(hash)
}

/// Longest operator id, in bytes.
pub const MAX_OPERATOR_ID_BYTES: usize = 64;
/// Longest rationale, in bytes.
pub const MAX_RATIONALE_BYTES: usize = 1000;
/// Longest target candidate id, in bytes.
pub const MAX_CANDIDATE_ID_BYTES: usize = 128;

/// Checks an operator or vehicle id: 1..=64 bytes of ASCII letters,
/// digits, `-`, `_`, `.`.
pub fn validate_operator_id(id: &str) -> Result<(), String> {
    if id.is_empty() || id.len() > MAX_OPERATOR_ID_BYTES {
        return Err(format!(
            "must be 1..={MAX_OPERATOR_ID_BYTES} bytes, got {}",
            id.len()
        ));
    }
    if let Some(c) = id
        .chars()
        .find(|c| !(c.is_ascii_alphanumeric() || matches!(c, '-' | '_' | '.')))
    {
        return Err(format!(
            "{c:?} is not allowed (letters, digits, '-', '_', '.')"
        ));
    }
    Ok(())
}

/// A command's identity: the operator and their counter. Counters are per
/// operator, so the pair is unique, and a replay reuses it.
#[derive(Clone, Debug, PartialEq, Eq, Hash, PartialOrd, Ord, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct CommandId {
    pub operator_id: String,
    pub counter: u64,
}

impl fmt::Display for CommandId {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "{}#{}", self.operator_id, self.counter)
    }
}

/// The fields an operator signs, before signing.
#[derive(Clone, Debug, PartialEq)]
pub struct CommandBody {
    /// The vehicle the command is for (the daemon's `operator.vehicle_id`).
    pub vehicle_id: String,
    pub operator_id: String,
    pub counter: u64,
    pub timestamp_ms: u64,
    pub action: Action,
    pub rationale: String,
}

impl CommandBody {
    /// The byte string the signature covers (see the module docs).
    pub fn canonical_bytes(&self) -> Vec<u8> {
        canonical_bytes(
            &self.vehicle_id,
            &self.operator_id,
            self.counter,
            self.timestamp_ms,
            &self.action,
            &self.rationale,
        )
    }

    /// Signs the body into the wire form.
    pub fn sign(self, key: &SigningKey) -> SignedCommand {
        let signature = key.sign(&self.canonical_bytes());
        SignedCommand {
            v: PROTOCOL_VERSION,
            vehicle_id: self.vehicle_id,
            operator_id: self.operator_id,
            counter: self.counter,
            timestamp_ms: self.timestamp_ms,
            action: self.action,
            rationale: self.rationale,
            signature: BASE64.encode(signature.to_bytes()),
        }
    }
}

/// `SIGNING_DOMAIN || u8 version || field(vehicle_id) || field(operator_id)
/// || u64be counter || u64be timestamp_ms || field(action name) || arguments
/// || field(rationale)`, where `field(b) = u32be len(b) || b`, and the
/// arguments are the action's: `override_battery` the IEEE-754 binary64
/// bits of `floor_pct` (big-endian, -0 as +0); `launch`
/// `field(mission_sha256)`; `acknowledge_degraded_bit`
/// `field(bit_report_id)`; `confirm_target`, `reject_target`, `follow`
/// `field(candidate_id)`; the others nothing.
pub fn canonical_bytes(
    vehicle_id: &str,
    operator_id: &str,
    counter: u64,
    timestamp_ms: u64,
    action: &Action,
    rationale: &str,
) -> Vec<u8> {
    let mut out = Vec::with_capacity(
        SIGNING_DOMAIN.len()
            + 1
            + 4
            + vehicle_id.len()
            + 4
            + operator_id.len()
            + 16
            + 4
            + 24
            + 68
            + 4
            + rationale.len(),
    );
    out.extend_from_slice(SIGNING_DOMAIN);
    out.push(PROTOCOL_VERSION as u8);
    put_field(&mut out, vehicle_id.as_bytes());
    put_field(&mut out, operator_id.as_bytes());
    out.extend_from_slice(&counter.to_be_bytes());
    out.extend_from_slice(&timestamp_ms.to_be_bytes());
    put_field(&mut out, action.name().as_bytes());
    action.encode_arguments(&mut out);
    put_field(&mut out, rationale.as_bytes());
    out
}

fn put_field(out: &mut Vec<u8>, bytes: &[u8]) {
    // Every field is bounded far below 4 GiB by the message size limit.
    out.extend_from_slice(&(bytes.len() as u32).to_be_bytes());
    out.extend_from_slice(bytes);
}

/// A signed command as it travels (`"type": "command"`).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SignedCommand {
    pub v: u64,
    /// The vehicle it was signed for.
    pub vehicle_id: String,
    pub operator_id: String,
    pub counter: u64,
    pub timestamp_ms: u64,
    pub action: Action,
    pub rationale: String,
    /// Base64 (standard alphabet, padded) of the 64-byte ed25519 signature.
    pub signature: String,
}

impl SignedCommand {
    pub fn id(&self) -> CommandId {
        CommandId {
            operator_id: self.operator_id.clone(),
            counter: self.counter,
        }
    }

    /// The signed fields, without the signature.
    pub fn body(&self) -> CommandBody {
        CommandBody {
            vehicle_id: self.vehicle_id.clone(),
            operator_id: self.operator_id.clone(),
            counter: self.counter,
            timestamp_ms: self.timestamp_ms,
            action: self.action.clone(),
            rationale: self.rationale.clone(),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn canonical_bytes_are_the_documented_layout() {
        let bytes = canonical_bytes(
            "v1",
            "al",
            1,
            2,
            &Action::OverrideBattery { floor_pct: 10.0 },
            "r",
        );
        let mut want = b"mxd-operator-command\0".to_vec();
        want.push(1);
        want.extend_from_slice(&[0, 0, 0, 2, b'v', b'1']);
        want.extend_from_slice(&[0, 0, 0, 2, b'a', b'l']);
        want.extend_from_slice(&1u64.to_be_bytes());
        want.extend_from_slice(&2u64.to_be_bytes());
        want.extend_from_slice(&16u32.to_be_bytes());
        want.extend_from_slice(b"override_battery");
        want.extend_from_slice(&10.0f64.to_bits().to_be_bytes());
        want.extend_from_slice(&[0, 0, 0, 1, b'r']);
        assert_eq!(bytes, want);
    }

    /// The test vector in `docs/operator-protocol.md`.
    #[test]
    fn the_documented_test_vector_holds() {
        let key = SigningKey::from_bytes(&[1u8; 32]);
        assert_eq!(
            crate::keys::public_key_text(&key.verifying_key()),
            "iojj3XQJ8ZX9UtstPLpdcspnCb8dlBIb83SIAbQPb1w="
        );
        let body = CommandBody {
            vehicle_id: "drone-7".into(),
            operator_id: "alice".into(),
            counter: 17,
            timestamp_ms: 1_767_225_600_000,
            action: Action::OverrideBattery { floor_pct: 12.5 },
            rationale: "hold the survey".into(),
        };
        assert_eq!(
            crate::keys::hex_encode(&body.canonical_bytes()),
            "6d78642d6f70657261746f722d636f6d6d616e640001\
             0000000764726f6e652d37\
             00000005616c696365\
             0000000000000011\
             0000019b76daa800\
             000000106f766572726964655f62617474657279\
             4029000000000000\
             0000000f686f6c642074686520737572766579"
        );
        assert_eq!(
            body.sign(&key).signature,
            "8+T7JzYMvNYS1W2pbv63kcYOdhXPEnckB3BaPsI2/qoTAIXHeDsxyIFHwwMYJ9id4wBDYpvtQCe3lE6YTh/8Cg=="
        );
    }

    /// A launch names its mission and an acknowledgement its report: the
    /// same words signed for another mission, report or vehicle are other
    /// bytes.
    #[test]
    fn bound_fields_are_signed() {
        let launch = |m: &str| Action::Launch {
            mission_sha256: m.into(),
        };
        let a = canonical_bytes("v", "o", 1, 1, &launch(&"a".repeat(64)), "r");
        assert_ne!(
            a,
            canonical_bytes("v", "o", 1, 1, &launch(&"b".repeat(64)), "r")
        );
        assert_ne!(
            a,
            canonical_bytes("w", "o", 1, 1, &launch(&"a".repeat(64)), "r")
        );
        let ack = |id: &str| Action::AcknowledgeDegradedBit {
            bit_report_id: id.into(),
        };
        assert_ne!(
            canonical_bytes("v", "o", 1, 1, &ack("1"), "r"),
            canonical_bytes("v", "o", 1, 1, &ack("2"), "r")
        );
        assert!(launch("ABC").validate().is_err());
        assert!(launch(&"a".repeat(64)).validate().is_ok());
    }

    #[test]
    fn length_prefixes_keep_fields_apart() {
        let a = canonical_bytes("v", "ab", 1, 1, &Action::Release, "c");
        let b = canonical_bytes("v", "a", 1, 1, &Action::Release, "bc");
        assert_ne!(a, b);
        let a = canonical_bytes("va", "b", 1, 1, &Action::Release, "c");
        let b = canonical_bytes("v", "ab", 1, 1, &Action::Release, "c");
        assert_ne!(a, b);
    }

    #[test]
    fn negative_zero_signs_as_zero() {
        let a = canonical_bytes(
            "v",
            "a",
            1,
            1,
            &Action::OverrideBattery { floor_pct: 0.0 },
            "r",
        );
        let b = canonical_bytes(
            "v",
            "a",
            1,
            1,
            &Action::OverrideBattery { floor_pct: -0.0 },
            "r",
        );
        assert_eq!(a, b);
    }

    #[test]
    fn actions_travel_as_tagged_objects() {
        let json = serde_json::to_string(&Action::OverrideBattery { floor_pct: 12.5 }).unwrap();
        assert_eq!(json, r#"{"kind":"override_battery","floor_pct":12.5}"#);
        let back: Action =
            serde_json::from_str(r#"{"kind":"acknowledge_degraded_bit","bit_report_id":"b1"}"#)
                .unwrap();
        assert_eq!(
            back,
            Action::AcknowledgeDegradedBit {
                bit_report_id: "b1".into()
            }
        );
        assert!(serde_json::from_str::<Action>(r#"{"kind":"release","x":1}"#).is_err());
        let err = serde_json::from_str::<Action>(r#"{"kind":"rtl","floor_pct":1}"#)
            .unwrap_err()
            .to_string();
        assert!(err.contains("rtl takes no floor_pct"), "{err}");
        let err = serde_json::from_str::<Action>(r#"{"kind":"launch"}"#)
            .unwrap_err()
            .to_string();
        assert!(err.contains("launch needs mission_sha256"), "{err}");
        assert!(serde_json::from_str::<Action>(r#"{"kind":"override_battery"}"#).is_err());
        assert!(serde_json::from_str::<Action>(r#"{"kind":"fly_away"}"#).is_err());
    }
}
