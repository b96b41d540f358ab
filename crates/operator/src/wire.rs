//! The messages of protocol version 1, as they travel: one JSON object per
//! WebSocket text frame, `"type"` naming the message and `"v"` the
//! protocol version. `docs/operator-protocol.md` is the specification;
//! these types are its executable form.
//!
//! Parsing is two steps so a future version is refused as such rather
//! than as a malformed message: [`peek_envelope`] reads only `v` and
//! `type`, then the full message is parsed with unknown fields refused.

use serde::{Deserialize, Serialize};

use crate::command::{CommandId, SignedCommand};
use crate::events::{CommandStatus, OutboundEvent, Stage, TelemetryOverlay};

/// Defined beside the signed command, whose canonical encoding carries it,
/// so `command` needs nothing from this module.
pub use crate::command::PROTOCOL_VERSION;

/// A point of the chain held outside the daemon: after line `n` the head
/// was `head`. Written `N:HASH`.
#[derive(Clone, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct AuditAnchor {
    pub n: u64,
    pub head: String,
}

impl std::str::FromStr for AuditAnchor {
    type Err = String;

    fn from_str(text: &str) -> Result<AuditAnchor, String> {
        let (n, head) = text.split_once(':').ok_or_else(|| {
            format!("{text:?} is not N:HASH (the line count and head of an event's audit anchor)")
        })?;
        let n = n
            .trim()
            .parse()
            .map_err(|e| format!("{n:?} is not a line count ({e})"))?;
        let head = head.trim().to_ascii_lowercase();
        if head.len() != 64 || !head.bytes().all(|b| b.is_ascii_hexdigit()) {
            return Err(format!("{head:?} is not 64 hex digits"));
        }
        Ok(AuditAnchor { n, head })
    }
}

impl std::fmt::Display for AuditAnchor {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "{}:{}", self.n, self.head)
    }
}

/// Client → daemon.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(tag = "type", rename_all = "snake_case")]
pub enum ClientMessage {
    Hello(HelloMessage),
    Heartbeat(Heartbeat),
    Command(SignedCommand),
    Ack(Ack),
}

/// What a client asks for in its `hello` (the message itself, with its
/// signature, is [`HelloMessage`]).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Hello {
    pub v: u64,
    /// Must be an authorised operator; heartbeats on this connection count
    /// for this operator.
    pub operator_id: String,
    /// The highest event `seq` the client has already processed; events
    /// after it are sent. Absent: every event the daemon still holds.
    #[serde(default)]
    pub last_seq: Option<u64>,
    /// `false` for a connection that only sends commands: no events.
    #[serde(default = "yes")]
    pub subscribe: bool,
}

fn yes() -> bool {
    true
}

/// The first message a client sends: its [`Hello`] signed over the
/// connection's [`Challenge`] (`crate::session::hello_bytes`).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct HelloMessage {
    pub v: u64,
    pub operator_id: String,
    #[serde(default)]
    pub last_seq: Option<u64>,
    #[serde(default = "yes")]
    pub subscribe: bool,
    /// ed25519 (base64) with the operator's command key. A hello without
    /// one is refused as `unauthenticated`.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub signature: Option<String>,
}

impl HelloMessage {
    pub fn unsigned(hello: Hello) -> HelloMessage {
        HelloMessage {
            v: hello.v,
            operator_id: hello.operator_id,
            last_seq: hello.last_seq,
            subscribe: hello.subscribe,
            signature: None,
        }
    }
}

/// "I am still here"; drives the lost-link ladder. Send one every second.
/// `n` is the session's message number (heartbeats and acks share it,
/// from 1, always rising) and `signature` covers it with the challenge
/// (`crate::session::beat_bytes`).
#[derive(Clone, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Heartbeat {
    pub v: u64,
    #[serde(default)]
    pub n: u64,
    #[serde(default)]
    pub signature: String,
}

/// Every event up to and including `seq` has been processed by the client
/// and may be forgotten by the daemon. Signed as a heartbeat is.
#[derive(Clone, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Ack {
    pub v: u64,
    pub seq: u64,
    #[serde(default)]
    pub n: u64,
    #[serde(default)]
    pub signature: String,
}

/// Daemon → client.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(tag = "type", rename_all = "snake_case")]
pub enum ServerMessage {
    Challenge(Challenge),
    Welcome(Welcome),
    Event(EventMessage),
    Telemetry(TelemetryMessage),
    CommandResult(CommandResult),
    Error(ErrorMessage),
}

/// The first message on every connection, before anything else.
#[derive(Clone, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Challenge {
    pub v: u64,
    /// This daemon's vehicle (`[operator] vehicle_id`); the hello signs it.
    pub vehicle_id: String,
    /// 32 fresh random bytes, hex; the hello and every heartbeat sign them.
    pub nonce: String,
}

/// The answer to `hello`.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Welcome {
    pub v: u64,
    pub operator_id: String,
    /// The vehicle that answered: commands must be signed for it.
    pub vehicle_id: String,
    /// The first `seq` this connection will receive, if one is waiting.
    pub resume_from: u64,
    /// The highest `seq` published so far (0: none yet).
    pub last_seq: u64,
    /// The highest `seq` any ground station has acknowledged.
    pub acked: u64,
    /// The client asked to resume after an event the daemon no longer
    /// holds (another ground station acknowledged it): events
    /// `last_seq + 1 .. resume_from` are not re-sent.
    pub skipped: Option<(u64, u64)>,
    /// Events refused while the queue was full, not yet reported by an
    /// `overflow` event.
    pub refused_pending: u64,
    /// At most this many unacknowledged events are in flight per
    /// connection; ack to receive more.
    pub window: u32,
    pub max_message_bytes: u32,
    pub heartbeat_interval_ms: u64,
}

/// One durable event.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct EventMessage {
    pub v: u64,
    pub seq: u64,
    /// Unix time the daemon published it.
    pub time_ms: u64,
    pub event: OutboundEvent,
    /// The audit chain when this was sent: keep it, and `mxd audit verify
    /// --anchor N:HEAD` proves the log the daemon keeps is the one it was.
    pub audit: AuditAnchor,
}

/// The newest telemetry snapshot (not queued, no `seq`).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct TelemetryMessage {
    pub v: u64,
    pub time_ms: u64,
    pub overlay: TelemetryOverlay,
}

/// The fate of a command this connection sent.
#[derive(Clone, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct CommandResult {
    pub v: u64,
    pub command_id: CommandId,
    pub status: CommandStatus,
    pub stage: Stage,
    /// Why it was rejected, or what accepting it did.
    pub reason: String,
    /// Machine-readable reason for a bridge rejection (`"replayed"` …).
    pub code: Option<String>,
    /// SHA-256 (hex) of the audit line that records this decision: an
    /// anchor the ground station keeps to check the log later.
    pub audit_hash: Option<String>,
}

/// A message that could not be taken: what was wrong with it.
#[derive(Clone, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ErrorMessage {
    pub v: u64,
    /// Machine-readable: `"oversize"`, `"malformed"`, `"unsupported_version"`,
    /// `"unauthenticated"`, `"rate_limited"`, `"protocol"`.
    pub code: String,
    pub reason: String,
}

/// The version and type of a message, read before anything else.
#[derive(Debug, Deserialize)]
pub struct Envelope {
    pub v: Option<serde_json::Value>,
    #[serde(rename = "type")]
    pub kind: Option<String>,
}

/// Why an incoming frame is not a message of this protocol.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum FrameError {
    #[error("message of {bytes} bytes exceeds the limit of {limit} bytes")]
    Oversize { bytes: usize, limit: usize },
    #[error("not a JSON object with \"v\" and \"type\": {0}")]
    Malformed(String),
    #[error("protocol version {found} is not supported (this daemon speaks {PROTOCOL_VERSION})")]
    UnsupportedVersion { found: String },
}

impl FrameError {
    pub fn code(&self) -> &'static str {
        match self {
            FrameError::Oversize { .. } => "oversize",
            FrameError::Malformed(_) => "malformed",
            FrameError::UnsupportedVersion { .. } => "unsupported_version",
        }
    }
}

/// Checks size and version and returns the message type. The size is
/// checked before a byte is parsed.
pub fn peek_envelope(bytes: &[u8], limit: usize) -> Result<String, FrameError> {
    if bytes.len() > limit {
        return Err(FrameError::Oversize {
            bytes: bytes.len(),
            limit,
        });
    }
    let envelope: Envelope =
        serde_json::from_slice(bytes).map_err(|e| FrameError::Malformed(e.to_string()))?;
    match envelope.v {
        Some(serde_json::Value::Number(n)) if n.as_u64() == Some(PROTOCOL_VERSION) => {}
        Some(other) => {
            return Err(FrameError::UnsupportedVersion {
                found: other.to_string(),
            });
        }
        None => return Err(FrameError::Malformed("missing \"v\"".into())),
    }
    envelope
        .kind
        .ok_or_else(|| FrameError::Malformed("missing \"type\"".into()))
}

/// Parses a whole client message after [`peek_envelope`] accepted it.
pub fn parse_client_message(bytes: &[u8]) -> Result<ClientMessage, FrameError> {
    serde_json::from_slice(bytes).map_err(|e| FrameError::Malformed(e.to_string()))
}

/// One server message as its text frame.
pub fn encode(message: &ServerMessage) -> String {
    serde_json::to_string(message).expect("server messages always serialise")
}

impl CommandResult {
    pub fn accepted(&self) -> bool {
        self.status == CommandStatus::Accepted
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::command::Action;

    #[test]
    fn a_signed_command_parses_with_its_tag() {
        let text = r#"{"type":"command","v":1,"operator_id":"a","counter":1,"timestamp_ms":2,
            "vehicle_id":"v","action":{"kind":"launch","mission_sha256":"ab"},"rationale":"r","signature":"x"}"#;
        assert_eq!(peek_envelope(text.as_bytes(), 4096).unwrap(), "command");
        let ClientMessage::Command(c) = parse_client_message(text.as_bytes()).unwrap() else {
            panic!("not a command")
        };
        assert_eq!(
            c.action,
            Action::Launch {
                mission_sha256: "ab".into()
            }
        );
    }

    #[test]
    fn unknown_fields_and_versions_are_refused() {
        let extra = r#"{"type":"heartbeat","v":1,"extra":true}"#;
        assert!(parse_client_message(extra.as_bytes()).is_err());
        let v2 = r#"{"type":"heartbeat","v":2}"#;
        assert_eq!(
            peek_envelope(v2.as_bytes(), 4096).unwrap_err().code(),
            "unsupported_version"
        );
        let big = vec![b' '; 5000];
        assert_eq!(peek_envelope(&big, 4096).unwrap_err().code(), "oversize");
    }

    #[test]
    fn events_round_trip() {
        let e = OutboundEvent::TargetCandidate(crate::events::TargetCandidate {
            candidate_id: "c1".into(),
            class: "vehicle".into(),
            lat_deg: 1.0,
            lon_deg: 2.0,
            alt_amsl_m: None,
            confidence: 0.5,
            first_seen_ms: 1,
            last_seen_ms: 2,
            status: "candidate".into(),
        });
        let text = serde_json::to_string(&e).unwrap();
        assert!(text.starts_with(r#"{"kind":"target_candidate""#), "{text}");
        assert_eq!(serde_json::from_str::<OutboundEvent>(&text).unwrap(), e);
    }
}
