//! Command verification: a pure function of (verifier state, message
//! bytes, now).
//!
//! [`Verifier::verify`] changes nothing; only [`Verifier::commit`] raises
//! an operator's counter, and the server makes the raised counter durable
//! before the command goes anywhere (its fsync'd audit line; [`ReplayStore`]
//! is the checkpoint the audit log is read on top of at start), so a
//! restart cannot reopen a counter for a replay. Checks run cheapest and
//! most basic first: size (before parsing), JSON, version, shape, operator,
//! signature, vehicle, key expiry, role, time window, counter reset,
//! counter, arguments, the battery override's floor. What an operator may
//! do is read from the operator's [`Role`] alone (`permits`), so the table
//! in `docs/operator-protocol.md` is this one function.
//!
//! A replay file that does not read back must neither ground the drone nor
//! reopen the counters. [`ReplayStore::load_or_quarantine`] keeps the bad
//! file aside and starts from no counters with a fence: every command
//! stamped at or before the moment the counters were lost is refused
//! (`before_counter_reset`), whatever its counter. Any command accepted
//! before the loss was stamped before it, so none can be replayed; a command
//! signed afterwards is checked against the counters from then on. The
//! fence is persisted with the counters, so a second restart keeps it, and
//! once `max_age` has passed it refuses nothing the time window would not.

use std::collections::BTreeMap;
use std::fs;
use std::path::{Path, PathBuf};
use std::time::Duration;

use base64::Engine;
use base64::engine::general_purpose::STANDARD as BASE64;
use ed25519_dalek::{Signature, VerifyingKey};
use serde::{Deserialize, Serialize};
use thiserror::Error;

use crate::command::{
    Action, CommandId, MAX_RATIONALE_BYTES, SignedCommand, canonical_bytes, validate_operator_id,
};
use crate::disk::{Disk, quarantine_path, write_atomically};
use crate::keys::{AuthorizedOperator, KeyError, Role, parse_public_key};
use crate::wire::{ClientMessage, FrameError, parse_client_message, peek_envelope};

/// The limits a command is held to.
#[derive(Clone, Debug, PartialEq)]
pub struct VerifyPolicy {
    /// This vehicle: a command signed for any other is refused.
    pub vehicle_id: String,
    /// No battery override may lower the floor below this percentage.
    pub battery_override_floor_pct: f64,
    /// A command stamped longer ago than this is stale.
    pub max_age: Duration,
    /// A command stamped further ahead of our clock than this is refused.
    pub max_future: Duration,
    /// Messages longer than this are refused before parsing.
    pub max_message_bytes: usize,
}

impl Default for VerifyPolicy {
    fn default() -> Self {
        VerifyPolicy {
            vehicle_id: String::new(),
            battery_override_floor_pct: DEFAULT_BATTERY_OVERRIDE_FLOOR_PCT,
            max_age: Duration::from_secs(30),
            max_future: Duration::from_secs(5),
            max_message_bytes: 16 * 1024,
        }
    }
}

/// `operator.battery_override_floor_pct` unless configured.
pub const DEFAULT_BATTERY_OVERRIDE_FLOOR_PCT: f64 = 10.0;

/// The lowest role that may take `action`: the role table of
/// `docs/operator-protocol.md`.
pub fn required_role(action: &Action) -> Role {
    match action {
        Action::AcknowledgeDegradedBit { .. } | Action::OverrideBattery { .. } => Role::Command,
        Action::Launch { .. }
        | Action::ConfirmTarget { .. }
        | Action::RejectTarget { .. }
        | Action::Follow { .. }
        | Action::Release
        | Action::Rtl
        | Action::Abort => Role::Pilot,
    }
}

/// Whether `role` may take `action`.
pub fn permits(role: Role, action: &Action) -> bool {
    role >= required_role(action)
}

/// A command whose signature, operator, counter and time were checked.
/// Only [`Verifier::verify`] makes one.
#[derive(Clone, Debug, PartialEq)]
pub struct VerifiedCommand {
    id: CommandId,
    timestamp_ms: u64,
    action: Action,
    rationale: String,
}

impl VerifiedCommand {
    pub fn id(&self) -> &CommandId {
        &self.id
    }
    pub fn operator_id(&self) -> &str {
        &self.id.operator_id
    }
    pub fn counter(&self) -> u64 {
        self.id.counter
    }
    pub fn timestamp_ms(&self) -> u64 {
        self.timestamp_ms
    }
    pub fn action(&self) -> &Action {
        &self.action
    }
    pub fn rationale(&self) -> &str {
        &self.rationale
    }
}

/// What a refused command claimed to be (unverified), for the audit log
/// and the reply.
#[derive(Clone, Debug, PartialEq)]
pub struct ClaimedCommand {
    pub operator_id: String,
    pub counter: u64,
    pub timestamp_ms: u64,
    pub action: Action,
    pub rationale: String,
}

impl ClaimedCommand {
    pub fn id(&self) -> CommandId {
        CommandId {
            operator_id: self.operator_id.clone(),
            counter: self.counter,
        }
    }
}

/// A refused command: why, and what it claimed to be when that much parsed.
#[derive(Clone, Debug, PartialEq, Error)]
#[error("{reason}")]
pub struct Rejection {
    pub claimed: Option<Box<ClaimedCommand>>,
    #[source]
    pub reason: RejectReason,
}

impl Rejection {
    fn bare(reason: RejectReason) -> Rejection {
        Rejection {
            claimed: None,
            reason,
        }
    }
}

/// Why a command was refused.
#[derive(Clone, Debug, PartialEq, Error)]
pub enum RejectReason {
    #[error("message of {bytes} bytes exceeds the limit of {limit} bytes")]
    Oversize { bytes: usize, limit: usize },
    #[error("malformed command: {0}")]
    Malformed(String),
    #[error("protocol version {found} is not supported (this daemon speaks 1)")]
    UnsupportedVersion { found: String },
    #[error("operator {operator_id:?} is not authorised")]
    UnknownOperator { operator_id: String },
    #[error("signature does not verify for operator {operator_id:?}: {reason}")]
    BadSignature { operator_id: String, reason: String },
    #[error("signed for vehicle {signed_for:?}; this is {this:?}")]
    WrongVehicle { signed_for: String, this: String },
    #[error("operator {operator_id:?}'s key expired at {expires}")]
    KeyExpired {
        operator_id: String,
        expires: String,
    },
    #[error("operator {operator_id:?} has role {role}; {action} needs {needs}")]
    NotPermitted {
        operator_id: String,
        role: Role,
        action: &'static str,
        needs: Role,
    },
    #[error(
        "battery override to {floor_pct} % is below this vehicle's floor of {floor_min_pct} % (operator.battery_override_floor_pct)"
    )]
    BelowOverrideFloor { floor_pct: f64, floor_min_pct: f64 },
    #[error(
        "command stamped {timestamp_ms} is {age_ms} ms old, more than the {max_age_ms} ms allowed"
    )]
    Stale {
        timestamp_ms: u64,
        age_ms: u64,
        max_age_ms: u64,
    },
    #[error(
        "command stamped {timestamp_ms} is {ahead_ms} ms ahead of the daemon's clock, more than the {max_future_ms} ms allowed"
    )]
    FromTheFuture {
        timestamp_ms: u64,
        ahead_ms: u64,
        max_future_ms: u64,
    },
    #[error(
        "command stamped {timestamp_ms} is not after {not_before_ms}, when the replay counters were lost; sign it again"
    )]
    BeforeCounterReset {
        timestamp_ms: u64,
        not_before_ms: u64,
    },
    #[error(
        "counter {counter} is not above {highest}, the highest accepted from {operator_id:?} (replay?)"
    )]
    Replayed {
        operator_id: String,
        counter: u64,
        highest: u64,
    },
    #[error("{field}: {reason}")]
    InvalidArgument { field: &'static str, reason: String },
    /// Raised by the server, not by `verify`: the raised counter could not
    /// be made durable, so the command is refused rather than risk a replay.
    #[error("the replay counter could not be persisted: {0}")]
    NotPersisted(String),
    /// Raised by the server: too many verified commands wait for the executor.
    #[error("{pending} commands already wait for the executor; try again")]
    Busy { pending: usize },
}

impl RejectReason {
    /// A stable machine-readable name for the reason.
    pub fn code(&self) -> &'static str {
        match self {
            RejectReason::Oversize { .. } => "oversize",
            RejectReason::Malformed(_) => "malformed",
            RejectReason::UnsupportedVersion { .. } => "unsupported_version",
            RejectReason::UnknownOperator { .. } => "unknown_operator",
            RejectReason::BadSignature { .. } => "bad_signature",
            RejectReason::WrongVehicle { .. } => "wrong_vehicle",
            RejectReason::KeyExpired { .. } => "key_expired",
            RejectReason::NotPermitted { .. } => "not_permitted",
            RejectReason::BelowOverrideFloor { .. } => "below_override_floor",
            RejectReason::Stale { .. } => "stale",
            RejectReason::FromTheFuture { .. } => "from_the_future",
            RejectReason::BeforeCounterReset { .. } => "before_counter_reset",
            RejectReason::Replayed { .. } => "replayed",
            RejectReason::InvalidArgument { .. } => "invalid_argument",
            RejectReason::NotPersisted(_) => "not_persisted",
            RejectReason::Busy { .. } => "busy",
        }
    }
}

impl From<FrameError> for RejectReason {
    fn from(e: FrameError) -> Self {
        match e {
            FrameError::Oversize { bytes, limit } => RejectReason::Oversize { bytes, limit },
            FrameError::Malformed(m) => RejectReason::Malformed(m),
            FrameError::UnsupportedVersion { found } => RejectReason::UnsupportedVersion { found },
        }
    }
}

/// The highest counter accepted from each operator.
#[derive(Clone, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(from = "ReplayFile", into = "ReplayFile")]
pub struct ReplayState {
    pub highest: BTreeMap<String, u64>,
    /// The counters were lost at this time: commands stamped at or before
    /// it are refused (see the module documentation).
    pub not_before_ms: Option<u64>,
}

/// `replay.json`: the bare map of counters, or, after a loss, the map with
/// its fence.
#[derive(Clone, Serialize, Deserialize)]
#[serde(untagged)]
enum ReplayFile {
    Fenced {
        highest: BTreeMap<String, u64>,
        not_before_ms: u64,
    },
    Counters(BTreeMap<String, u64>),
}

impl From<ReplayFile> for ReplayState {
    fn from(f: ReplayFile) -> ReplayState {
        match f {
            ReplayFile::Fenced {
                highest,
                not_before_ms,
            } => ReplayState {
                highest,
                not_before_ms: Some(not_before_ms),
            },
            ReplayFile::Counters(highest) => ReplayState {
                highest,
                not_before_ms: None,
            },
        }
    }
}

impl From<ReplayState> for ReplayFile {
    fn from(s: ReplayState) -> ReplayFile {
        match s.not_before_ms {
            Some(not_before_ms) => ReplayFile::Fenced {
                highest: s.highest,
                not_before_ms,
            },
            None => ReplayFile::Counters(s.highest),
        }
    }
}

/// One enrolled operator as `verify` reads it.
#[derive(Clone, Debug, PartialEq)]
struct Enrolled {
    key: VerifyingKey,
    role: Role,
    expires_ms: Option<u64>,
    expires: Option<String>,
}

/// The keys, the limits and the replay state: everything `verify` reads.
#[derive(Clone, Debug)]
pub struct Verifier {
    keys: BTreeMap<String, Enrolled>,
    policy: VerifyPolicy,
    replay: ReplayState,
}

impl Verifier {
    /// Parses every authorised key; a bad key, expiry or a duplicate id is
    /// an error naming it.
    pub fn new(
        operators: &[AuthorizedOperator],
        policy: VerifyPolicy,
        replay: ReplayState,
    ) -> Result<Verifier, KeyError> {
        let keys = enrol(operators)?;
        Ok(Verifier {
            keys,
            policy,
            replay,
        })
    }

    /// Replaces the operator list (a reload), keeping the counters; on an
    /// error nothing changes.
    pub fn replace_operators(&mut self, operators: &[AuthorizedOperator]) -> Result<(), KeyError> {
        self.keys = enrol(operators)?;
        Ok(())
    }

    /// The operator's role, if enrolled.
    pub fn role(&self, operator_id: &str) -> Option<Role> {
        self.keys.get(operator_id).map(|e| e.role)
    }

    /// Whether the operator is enrolled and its key has not expired.
    pub fn is_current(&self, operator_id: &str, now_ms: u64) -> bool {
        self.keys
            .get(operator_id)
            .is_some_and(|e| e.expires_ms.is_none_or(|t| now_ms < t))
    }

    pub fn policy(&self) -> &VerifyPolicy {
        &self.policy
    }

    pub fn replay_state(&self) -> &ReplayState {
        &self.replay
    }

    pub fn is_authorised(&self, operator_id: &str) -> bool {
        self.keys.contains_key(operator_id)
    }

    /// The key an authorised operator signs with (sessions sign with it too).
    pub fn public_key(&self, operator_id: &str) -> Option<&VerifyingKey> {
        self.keys.get(operator_id).map(|e| &e.key)
    }

    /// Checks one `command` message. Changes nothing.
    pub fn verify(&self, bytes: &[u8], now_ms: u64) -> Result<VerifiedCommand, Rejection> {
        let kind = peek_envelope(bytes, self.policy.max_message_bytes)
            .map_err(|e| Rejection::bare(e.into()))?;
        if kind != "command" {
            return Err(Rejection::bare(RejectReason::Malformed(format!(
                "a {kind:?} message is not a command"
            ))));
        }
        let command = match parse_client_message(bytes).map_err(|e| Rejection::bare(e.into()))? {
            ClientMessage::Command(c) => c,
            _ => unreachable!("the envelope said command"),
        };
        self.verify_parsed(&command, now_ms)
    }

    /// The checks after parsing, for a command already parsed.
    pub fn verify_parsed(
        &self,
        command: &SignedCommand,
        now_ms: u64,
    ) -> Result<VerifiedCommand, Rejection> {
        let claimed = ClaimedCommand {
            operator_id: command.operator_id.clone(),
            counter: command.counter,
            timestamp_ms: command.timestamp_ms,
            action: command.action.clone(),
            rationale: command.rationale.clone(),
        };
        let reject = |reason| Rejection {
            claimed: Some(Box::new(claimed.clone())),
            reason,
        };
        let operator_id = &command.operator_id;
        let Some(enrolled) = self.keys.get(operator_id) else {
            return Err(reject(RejectReason::UnknownOperator {
                operator_id: operator_id.clone(),
            }));
        };
        let bad_signature = |reason: String| {
            reject(RejectReason::BadSignature {
                operator_id: operator_id.clone(),
                reason,
            })
        };
        let sig_bytes = BASE64
            .decode(&command.signature)
            .map_err(|e| bad_signature(format!("not base64 ({e})")))?;
        let sig_bytes: [u8; 64] = sig_bytes
            .try_into()
            .map_err(|b: Vec<u8>| bad_signature(format!("{} bytes, not 64", b.len())))?;
        let signature = Signature::from_bytes(&sig_bytes);
        let message = canonical_bytes(
            &command.vehicle_id,
            operator_id,
            command.counter,
            command.timestamp_ms,
            &command.action,
            &command.rationale,
        );
        enrolled
            .key
            .verify_strict(&message, &signature)
            .map_err(|_| {
                bad_signature("it was not made by this operator's key over this command".into())
            })?;
        if command.vehicle_id != self.policy.vehicle_id {
            return Err(reject(RejectReason::WrongVehicle {
                signed_for: command.vehicle_id.clone(),
                this: self.policy.vehicle_id.clone(),
            }));
        }
        if let Some(expires_ms) = enrolled.expires_ms
            && now_ms >= expires_ms
        {
            return Err(reject(RejectReason::KeyExpired {
                operator_id: operator_id.clone(),
                expires: enrolled.expires.clone().unwrap_or_default(),
            }));
        }
        if !permits(enrolled.role, &command.action) {
            return Err(reject(RejectReason::NotPermitted {
                operator_id: operator_id.clone(),
                role: enrolled.role,
                action: command.action.name(),
                needs: required_role(&command.action),
            }));
        }

        let max_age_ms = self.policy.max_age.as_millis() as u64;
        let max_future_ms = self.policy.max_future.as_millis() as u64;
        if command.timestamp_ms + max_age_ms < now_ms {
            return Err(reject(RejectReason::Stale {
                timestamp_ms: command.timestamp_ms,
                age_ms: now_ms - command.timestamp_ms,
                max_age_ms,
            }));
        }
        if command.timestamp_ms > now_ms + max_future_ms {
            return Err(reject(RejectReason::FromTheFuture {
                timestamp_ms: command.timestamp_ms,
                ahead_ms: command.timestamp_ms - now_ms,
                max_future_ms,
            }));
        }
        if let Some(not_before_ms) = self.replay.not_before_ms
            && command.timestamp_ms <= not_before_ms
        {
            return Err(reject(RejectReason::BeforeCounterReset {
                timestamp_ms: command.timestamp_ms,
                not_before_ms,
            }));
        }
        let highest = self.replay.highest.get(operator_id).copied().unwrap_or(0);
        if command.counter <= highest {
            return Err(reject(RejectReason::Replayed {
                operator_id: operator_id.clone(),
                counter: command.counter,
                highest,
            }));
        }
        if command.rationale.trim().is_empty() || command.rationale.len() > MAX_RATIONALE_BYTES {
            return Err(reject(RejectReason::InvalidArgument {
                field: "rationale",
                reason: format!(
                    "must be 1..={MAX_RATIONALE_BYTES} bytes and not blank, got {}",
                    command.rationale.len()
                ),
            }));
        }
        command
            .action
            .validate()
            .map_err(|(field, reason)| reject(RejectReason::InvalidArgument { field, reason }))?;
        if let Action::OverrideBattery { floor_pct } = command.action
            && floor_pct < self.policy.battery_override_floor_pct
        {
            return Err(reject(RejectReason::BelowOverrideFloor {
                floor_pct,
                floor_min_pct: self.policy.battery_override_floor_pct,
            }));
        }
        Ok(VerifiedCommand {
            id: command.id(),
            timestamp_ms: command.timestamp_ms,
            action: command.action.clone(),
            rationale: command.rationale.clone(),
        })
    }

    /// The replay state after accepting `command` (not yet applied). A
    /// counter raised meanwhile (the abort lane commits its own) is kept.
    pub fn state_after(&self, command: &VerifiedCommand) -> ReplayState {
        let mut next = self.replay.clone();
        let highest = next
            .highest
            .entry(command.operator_id().to_string())
            .or_default();
        *highest = (*highest).max(command.counter());
        next
    }

    /// Applies a state computed by [`Verifier::state_after`] once it is durable.
    pub fn commit(&mut self, state: ReplayState) {
        self.replay = state;
    }
}

fn enrol(operators: &[AuthorizedOperator]) -> Result<BTreeMap<String, Enrolled>, KeyError> {
    let mut keys = BTreeMap::new();
    for op in operators {
        validate_operator_id(&op.id).map_err(|reason| KeyError::PublicKey {
            text: op.id.clone(),
            reason: format!("operator id: {reason}"),
        })?;
        let enrolled = Enrolled {
            key: parse_public_key(&op.public_key)?,
            role: op.role,
            expires_ms: op.expires_ms()?,
            expires: op.expires.clone(),
        };
        if keys.insert(op.id.clone(), enrolled).is_some() {
            return Err(KeyError::PublicKey {
                text: op.id.clone(),
                reason: "operator listed twice".into(),
            });
        }
    }
    Ok(keys)
}

/// Where the replay state lives on disk: one JSON object, replaced
/// atomically (write, fsync, rename, fsync the folder).
#[derive(Debug)]
pub struct ReplayStore {
    path: PathBuf,
    disk: Disk,
}

/// The replay state file could not be read or written.
#[derive(Debug, Error)]
pub enum ReplayStoreError {
    #[error("replay state {path}: {source}")]
    Io {
        path: PathBuf,
        #[source]
        source: std::io::Error,
    },
    #[error("replay state {path} is not valid: {reason}")]
    Corrupt { path: PathBuf, reason: String },
}

/// A replay file that did not read back, and what was made of it.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct ReplayRecovery {
    pub reason: String,
    /// Where its bytes were kept (`None`: they could not be copied, the
    /// file was left where it is and is tried again at the next start).
    pub kept_at: Option<PathBuf>,
    /// Commands stamped at or before this are refused.
    pub not_before_ms: u64,
    /// Writing the fenced state failed: the fence holds in memory only.
    pub save_error: Option<String>,
}

impl ReplayStore {
    pub fn new(path: impl Into<PathBuf>) -> ReplayStore {
        Self::with_disk(path, Disk::default())
    }

    pub fn with_disk(path: impl Into<PathBuf>, disk: Disk) -> ReplayStore {
        ReplayStore {
            path: path.into(),
            disk,
        }
    }

    pub fn path(&self) -> &Path {
        &self.path
    }

    /// The stored state; an absent file is the empty state. A corrupt file
    /// is an error, never an empty state, which would reopen every counter.
    pub fn load(&self) -> Result<ReplayState, ReplayStoreError> {
        match fs::read(&self.path) {
            Ok(bytes) => serde_json::from_slice(&bytes).map_err(|e| ReplayStoreError::Corrupt {
                path: self.path.clone(),
                reason: e.to_string(),
            }),
            Err(e) if e.kind() == std::io::ErrorKind::NotFound => Ok(ReplayState::default()),
            Err(source) => Err(ReplayStoreError::Io {
                path: self.path.clone(),
                source,
            }),
        }
    }

    /// [`ReplayStore::load`], except that a corrupt file is copied aside
    /// (`replay.corrupt-TIME.json`) and replaced by the empty state fenced
    /// at `now_ms`. The copy is made before the replacement, so a crash in
    /// between leaves the corrupt file, quarantined again at the next start.
    pub fn load_or_quarantine(
        &self,
        now_ms: u64,
    ) -> Result<(ReplayState, Option<ReplayRecovery>), ReplayStoreError> {
        let reason = match self.load() {
            Err(ReplayStoreError::Corrupt { reason, .. }) => reason,
            other => return other.map(|s| (s, None)),
        };
        let state = ReplayState {
            highest: BTreeMap::new(),
            not_before_ms: Some(now_ms),
        };
        let kept = fs::read(&self.path).and_then(|bytes| {
            let to = quarantine_path(&self.path, "corrupt");
            write_atomically(&to, &bytes, &self.disk)?;
            Ok(to)
        });
        let (kept_at, save_error) = match kept {
            Ok(to) => (Some(to), self.save(&state).err().map(|e| e.to_string())),
            Err(e) => (None, Some(format!("keeping a copy: {e}"))),
        };
        Ok((
            state,
            Some(ReplayRecovery {
                reason,
                kept_at,
                not_before_ms: now_ms,
                save_error,
            }),
        ))
    }

    pub fn save(&self, state: &ReplayState) -> Result<(), ReplayStoreError> {
        let bytes = serde_json::to_vec(state).expect("replay state serialises");
        write_atomically(&self.path, &bytes, &self.disk).map_err(|source| ReplayStoreError::Io {
            path: self.path.clone(),
            source,
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::command::CommandBody;
    use crate::keys::public_key_text;
    use crate::wire::ClientMessage;
    use ed25519_dalek::SigningKey;

    const NOW: u64 = 1_800_000_000_000;

    fn policy() -> VerifyPolicy {
        VerifyPolicy {
            vehicle_id: "drone-a".into(),
            ..VerifyPolicy::default()
        }
    }

    fn verifier() -> (Verifier, SigningKey) {
        let key = SigningKey::from_bytes(&[5; 32]);
        let ops = [AuthorizedOperator::new(
            "op",
            public_key_text(&key.verifying_key()),
            Role::Command,
        )];
        let v = Verifier::new(&ops, policy(), ReplayState::default()).unwrap();
        (v, key)
    }

    fn signed(
        key: &SigningKey,
        vehicle: &str,
        counter: u64,
        timestamp_ms: u64,
        action: Action,
    ) -> Vec<u8> {
        let signed = CommandBody {
            vehicle_id: vehicle.into(),
            operator_id: "op".into(),
            counter,
            timestamp_ms,
            action,
            rationale: "r".into(),
        }
        .sign(key);
        serde_json::to_vec(&ClientMessage::Command(signed)).unwrap()
    }

    fn bytes(key: &SigningKey, counter: u64, timestamp_ms: u64) -> Vec<u8> {
        signed(key, "drone-a", counter, timestamp_ms, Action::Abort)
    }

    fn code(v: &Verifier, msg: &[u8], now: u64) -> &'static str {
        match v.verify(msg, now) {
            Ok(_) => "accepted",
            Err(e) => e.reason.code(),
        }
    }

    /// A genuine signature for drone A, replayed to drone B that enrols the
    /// same key, is refused by B and still taken by A.
    #[test]
    fn a_command_signed_for_another_vehicle_is_refused() {
        let (a, key) = verifier();
        let b = Verifier {
            policy: VerifyPolicy {
                vehicle_id: "drone-b".into(),
                ..policy()
            },
            ..a.clone()
        };
        let launch = signed(&key, "drone-a", 1, NOW, Action::Abort);
        assert_eq!(code(&a, &launch, NOW), "accepted");
        let err = b.verify(&launch, NOW).unwrap_err();
        assert_eq!(err.reason.code(), "wrong_vehicle");
        assert!(err.to_string().contains("drone-a"), "{err}");
        // Rewriting the vehicle in the JSON breaks the signature instead.
        let mut forged: serde_json::Value = serde_json::from_slice(&launch).unwrap();
        forged["vehicle_id"] = "drone-b".into();
        let forged = serde_json::to_vec(&forged).unwrap();
        assert_eq!(code(&b, &forged, NOW), "bad_signature");
    }

    /// The role table, rule by rule: observe takes nothing, pilot flies,
    /// command also accepts risk.
    #[test]
    fn each_role_may_take_its_actions_only() {
        let key = SigningKey::from_bytes(&[5; 32]);
        let launch = Action::Launch {
            mission_sha256: "a".repeat(64),
        };
        let ack = Action::AcknowledgeDegradedBit {
            bit_report_id: "b".into(),
        };
        let cases: [(Action, [bool; 3]); 9] = [
            (launch, [false, true, true]),
            (ack, [false, false, true]),
            (
                Action::OverrideBattery { floor_pct: 12.0 },
                [false, false, true],
            ),
            (Action::Rtl, [false, true, true]),
            (Action::Abort, [false, true, true]),
            (
                Action::ConfirmTarget {
                    candidate_id: "c".into(),
                },
                [false, true, true],
            ),
            (
                Action::RejectTarget {
                    candidate_id: "c".into(),
                },
                [false, true, true],
            ),
            (
                Action::Follow {
                    candidate_id: "c".into(),
                },
                [false, true, true],
            ),
            (Action::Release, [false, true, true]),
        ];
        for (action, allowed) in cases {
            for (role, allowed) in [Role::Observe, Role::Pilot, Role::Command]
                .into_iter()
                .zip(allowed)
            {
                let ops = [AuthorizedOperator::new(
                    "op",
                    public_key_text(&key.verifying_key()),
                    role,
                )];
                let v = Verifier::new(&ops, policy(), ReplayState::default()).unwrap();
                let got = code(&v, &signed(&key, "drone-a", 1, NOW, action.clone()), NOW);
                let want = if allowed { "accepted" } else { "not_permitted" };
                assert_eq!(got, want, "{role} {action}");
            }
        }
    }

    #[test]
    fn no_battery_override_goes_below_the_configured_floor() {
        let (v, key) = verifier();
        let floor = |pct| {
            signed(
                &key,
                "drone-a",
                1,
                NOW,
                Action::OverrideBattery { floor_pct: pct },
            )
        };
        let err = v.verify(&floor(0.0), NOW).unwrap_err();
        assert_eq!(err.reason.code(), "below_override_floor");
        assert!(err.to_string().contains("10 %"), "{err}");
        assert_eq!(code(&v, &floor(9.99), NOW), "below_override_floor");
        assert_eq!(code(&v, &floor(10.0), NOW), "accepted");
    }

    #[test]
    fn an_expired_key_signs_nothing_and_a_reload_revokes_without_restart() {
        let key = SigningKey::from_bytes(&[5; 32]);
        let mut op =
            AuthorizedOperator::new("op", public_key_text(&key.verifying_key()), Role::Command);
        op.expires = Some("2030-01-01T00:00:00Z".into());
        let expires_ms = op.expires_ms().unwrap().unwrap();
        let mut v = Verifier::new(&[op], policy(), ReplayState::default()).unwrap();
        let at = |t| signed(&key, "drone-a", 1, t, Action::Rtl);
        assert_eq!(code(&v, &at(expires_ms - 1), expires_ms - 1), "accepted");
        assert_eq!(code(&v, &at(expires_ms), expires_ms), "key_expired");
        // A bad list changes nothing; a good one without the operator
        // revokes it.
        let bad = [AuthorizedOperator::new("op", "zz", Role::Pilot)];
        assert!(v.replace_operators(&bad).is_err());
        assert_eq!(code(&v, &at(NOW), NOW), "accepted");
        v.replace_operators(&[]).unwrap();
        assert_eq!(code(&v, &at(NOW), NOW), "unknown_operator");
        let mut bad_time =
            AuthorizedOperator::new("x", public_key_text(&key.verifying_key()), Role::Pilot);
        bad_time.expires = Some("next tuesday".into());
        let err = Verifier::new(&[bad_time], policy(), ReplayState::default()).unwrap_err();
        assert!(err.to_string().contains("RFC 3339"), "{err}");
    }

    #[test]
    fn verifying_changes_nothing_until_the_new_state_is_committed() {
        let (mut v, key) = verifier();
        let msg = bytes(&key, 3, NOW);
        let first = v.verify(&msg, NOW).unwrap();
        assert_eq!(
            v.verify(&msg, NOW).unwrap(),
            first,
            "verify is not repeatable"
        );
        assert_eq!(v.replay_state(), &ReplayState::default());
        v.commit(v.state_after(&first));
        let err = v.verify(&msg, NOW).unwrap_err();
        assert_eq!(err.reason.code(), "replayed");
        assert_eq!(err.claimed.unwrap().counter, 3);
        assert!(v.verify(&bytes(&key, 4, NOW), NOW).is_ok());
    }

    #[test]
    fn the_time_window_is_inclusive_at_both_edges() {
        let (v, key) = verifier();
        let age = VerifyPolicy::default().max_age.as_millis() as u64;
        let ahead = VerifyPolicy::default().max_future.as_millis() as u64;
        assert!(v.verify(&bytes(&key, 1, NOW - age), NOW).is_ok());
        let stale = v.verify(&bytes(&key, 1, NOW - age - 1), NOW).unwrap_err();
        assert_eq!(stale.reason.code(), "stale");
        assert!(v.verify(&bytes(&key, 1, NOW + ahead), NOW).is_ok());
        let early = v.verify(&bytes(&key, 1, NOW + ahead + 1), NOW).unwrap_err();
        assert_eq!(early.reason.code(), "from_the_future");
    }

    #[test]
    fn the_replay_store_round_trips_and_refuses_a_corrupt_file() {
        let dir = tempfile::tempdir().unwrap();
        let store = ReplayStore::new(dir.path().join("replay.json"));
        assert_eq!(store.load().unwrap(), ReplayState::default());
        let state = ReplayState {
            highest: [("op".to_string(), 9)].into(),
            not_before_ms: None,
        };
        store.save(&state).unwrap();
        assert_eq!(store.load().unwrap(), state);
        fs::write(store.path(), b"{\"op\":").unwrap();
        assert!(matches!(
            store.load(),
            Err(ReplayStoreError::Corrupt { .. })
        ));
    }

    fn corrupt_copies(dir: &Path) -> Vec<PathBuf> {
        fs::read_dir(dir)
            .unwrap()
            .map(|e| e.unwrap().path())
            .filter(|p| p.to_string_lossy().contains("replay.corrupt-"))
            .collect()
    }

    #[test]
    fn an_unreadable_replay_file_is_kept_aside_and_replaced_by_a_fence() {
        let good = ReplayState {
            highest: [("op".to_string(), 9), ("other".to_string(), 41)].into(),
            not_before_ms: None,
        };
        let good_bytes = serde_json::to_vec(&good).unwrap();
        let mut flipped = good_bytes.clone();
        let colon = flipped.iter().position(|&b| b == b':').unwrap();
        flipped[colon] ^= 0x01;
        let cases: [(&str, Vec<u8>); 4] = [
            ("flipped byte", flipped),
            ("torn", good_bytes[..good_bytes.len() - 3].to_vec()),
            ("garbage", b"\x00\xff\x13 not json".to_vec()),
            ("empty", Vec::new()),
        ];
        for (what, bytes) in cases {
            let dir = tempfile::tempdir().unwrap();
            let store = ReplayStore::new(dir.path().join("replay.json"));
            fs::write(store.path(), &bytes).unwrap();
            let (state, recovery) = store.load_or_quarantine(NOW).unwrap();
            let r = recovery.unwrap_or_else(|| panic!("{what}: not quarantined"));
            assert_eq!(state.not_before_ms, Some(NOW), "{what}");
            assert!(state.highest.is_empty(), "{what}");
            assert_eq!(r.save_error, None, "{what}");
            let kept = r.kept_at.clone().unwrap();
            assert_eq!(corrupt_copies(dir.path()), vec![kept.clone()], "{what}");
            assert_eq!(fs::read(&kept).unwrap(), bytes, "{what}: kept whole");
            // The fence is on disk: a second start keeps it.
            let (again, none) = store.load_or_quarantine(NOW + 1).unwrap();
            assert!(none.is_none(), "{what}");
            assert_eq!(again, state, "{what}");
        }
        // A readable file, old form or fenced, is taken as it is.
        let dir = tempfile::tempdir().unwrap();
        let store = ReplayStore::new(dir.path().join("replay.json"));
        fs::write(store.path(), br#"{"op":9}"#).unwrap();
        let (state, none) = store.load_or_quarantine(NOW).unwrap();
        assert!(none.is_none());
        assert_eq!(state.highest["op"], 9);
        assert!(corrupt_copies(dir.path()).is_empty());
    }

    #[test]
    fn after_the_counters_were_lost_only_commands_signed_since_are_taken() {
        let (v, key) = verifier();
        let fenced = ReplayState {
            highest: Default::default(),
            not_before_ms: Some(NOW),
        };
        let mut v = Verifier {
            replay: fenced,
            ..v
        };
        // Counter 1 was surely used before: a capture of it is refused.
        let old = v
            .verify(&bytes(&key, 1, NOW - 1_000), NOW + 10)
            .unwrap_err();
        assert_eq!(old.reason.code(), "before_counter_reset");
        let at = v.verify(&bytes(&key, 1, NOW), NOW + 10).unwrap_err();
        assert_eq!(at.reason.code(), "before_counter_reset");
        let fresh = v.verify(&bytes(&key, 1, NOW + 5), NOW + 10).unwrap();
        v.commit(v.state_after(&fresh));
        assert_eq!(v.replay_state().not_before_ms, Some(NOW), "the fence stays");
        let replayed = v.verify(&bytes(&key, 1, NOW + 5), NOW + 10).unwrap_err();
        assert_eq!(replayed.reason.code(), "replayed");
    }
}
