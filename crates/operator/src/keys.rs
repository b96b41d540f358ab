//! Operator keys: the public keys the daemon trusts and the private key
//! files the operator CLI signs with.
//!
//! A public key is written in the configuration as 64 hex digits or as
//! padded standard base64 (44 characters); the two cannot be confused. A
//! private key file holds one line, `ed25519-seed:` followed by the base64
//! of the 32-byte seed, and is created with mode 0600 and refused when it
//! is readable by anyone else.

use std::fs::{self, OpenOptions};
use std::io::Write;
use std::os::unix::fs::{OpenOptionsExt, PermissionsExt};
use std::path::{Path, PathBuf};

use base64::Engine;
use base64::engine::general_purpose::STANDARD as BASE64;
use ed25519_dalek::{SigningKey, VerifyingKey};
use serde::{Deserialize, Serialize};
use thiserror::Error;

/// One operator the daemon accepts commands from.
#[derive(Clone, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct AuthorizedOperator {
    pub id: String,
    /// 64 hex digits or 44 characters of base64.
    pub public_key: String,
    /// What this operator may do (no default: an enrolment says it).
    pub role: Role,
    /// RFC 3339 UTC time (`2027-01-31T00:00:00Z`) after which the key
    /// signs nothing the daemon takes.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub expires: Option<String>,
}

impl AuthorizedOperator {
    /// An enrolment without expiry.
    pub fn new(id: impl Into<String>, public_key: impl Into<String>, role: Role) -> Self {
        AuthorizedOperator {
            id: id.into(),
            public_key: public_key.into(),
            role,
            expires: None,
        }
    }

    /// `expires` as Unix milliseconds.
    pub fn expires_ms(&self) -> Result<Option<u64>, KeyError> {
        let Some(text) = &self.expires else {
            return Ok(None);
        };
        let at = humantime::parse_rfc3339(text).map_err(|e| KeyError::PublicKey {
            text: self.id.clone(),
            reason: format!(
                "expires {text:?} is not an RFC 3339 UTC time like 2027-01-31T00:00:00Z ({e})"
            ),
        })?;
        let ms = at
            .duration_since(std::time::UNIX_EPOCH)
            .map_or(0, |d| d.as_millis() as u64);
        Ok(Some(ms))
    }
}

/// What an operator may do, each role all of the one before it and more
/// (the table is in `docs/operator-protocol.md`, "Roles").
#[derive(Copy, Clone, Debug, PartialEq, Eq, PartialOrd, Ord, Hash, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Role {
    /// Watches events and telemetry; commands nothing.
    Observe,
    /// Flies the mission: launch, target decisions, follow and release,
    /// RTL and abort.
    Pilot,
    /// Also accepts risk for the flight: acknowledges a DEGRADED BIT and
    /// overrides the battery floor.
    Command,
}

impl Role {
    pub fn name(self) -> &'static str {
        match self {
            Role::Observe => "observe",
            Role::Pilot => "pilot",
            Role::Command => "command",
        }
    }
}

impl std::fmt::Display for Role {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(self.name())
    }
}

/// The public halves of the private keys checked in for the simulator
/// (`config/sitl-operator.key`, `config/sitl-observer.key`).
pub const SITL_PUBLIC_KEYS: &[&str] = &[
    "ooSppr4WAXSAEP3Qb9Ns8q2GCGuGRh+4zHZzJXnkfHI=",
    SITL_OBSERVER_PUBLIC_KEY,
];

/// `config/sitl-observer.key`'s public key.
pub const SITL_OBSERVER_PUBLIC_KEY: &str = "hKuiGPaQQbHg2WwdgUP2t7zZgbxiu2LJhZTHMYXpDjY=";

/// Whether `key` is one of [`SITL_PUBLIC_KEYS`].
pub fn is_sitl_key(key: &VerifyingKey) -> bool {
    SITL_PUBLIC_KEYS
        .iter()
        .filter_map(|k| parse_public_key(k).ok())
        .any(|k| &k == key)
}

/// Why a key could not be used.
#[derive(Debug, Error)]
pub enum KeyError {
    #[error("public key {text:?}: {reason}")]
    PublicKey { text: String, reason: String },
    #[error("key file {path}: {reason}")]
    KeyFile { path: PathBuf, reason: String },
    #[error("key file {path}: {source}")]
    Io {
        path: PathBuf,
        #[source]
        source: std::io::Error,
    },
}

/// Parses a public key written as hex or base64.
pub fn parse_public_key(text: &str) -> Result<VerifyingKey, KeyError> {
    let err = |reason: String| KeyError::PublicKey {
        text: text.to_string(),
        reason,
    };
    let text_trimmed = text.trim();
    let bytes = if text_trimmed.len() == 64 {
        hex_decode(text_trimmed).map_err(err)?
    } else {
        BASE64
            .decode(text_trimmed)
            .map_err(|e| err(format!("neither 64 hex digits nor base64 ({e})")))?
    };
    let bytes: [u8; 32] = bytes
        .try_into()
        .map_err(|b: Vec<u8>| err(format!("{} bytes, an ed25519 key has 32", b.len())))?;
    VerifyingKey::from_bytes(&bytes).map_err(|e| err(format!("not an ed25519 point ({e})")))
}

/// The configuration spelling of a public key (base64).
pub fn public_key_text(key: &VerifyingKey) -> String {
    BASE64.encode(key.as_bytes())
}

const SEED_PREFIX: &str = "ed25519-seed:";

/// A fresh private key from the operating system's random source.
pub fn generate_key() -> Result<SigningKey, getrandom::Error> {
    let mut seed = [0u8; 32];
    getrandom::fill(&mut seed)?;
    Ok(SigningKey::from_bytes(&seed))
}

/// Writes a new private key file with mode 0600; refuses to overwrite one.
pub fn write_key_file(path: &Path, key: &SigningKey) -> Result<(), KeyError> {
    let io = |source| KeyError::Io {
        path: path.to_path_buf(),
        source,
    };
    let mut file = OpenOptions::new()
        .write(true)
        .create_new(true)
        .mode(0o600)
        .open(path)
        .map_err(io)?;
    writeln!(file, "{SEED_PREFIX}{}", BASE64.encode(key.to_bytes())).map_err(io)?;
    file.sync_all().map_err(io)?;
    Ok(())
}

/// Reads a private key file written by [`write_key_file`].
pub fn read_key_file(path: &Path) -> Result<SigningKey, KeyError> {
    let bad = |reason: String| KeyError::KeyFile {
        path: path.to_path_buf(),
        reason,
    };
    let meta = fs::metadata(path).map_err(|source| KeyError::Io {
        path: path.to_path_buf(),
        source,
    })?;
    let mode = meta.permissions().mode() & 0o777;
    if mode & 0o077 != 0 {
        return Err(bad(format!(
            "mode {mode:o} lets others read the private key; chmod 600 it"
        )));
    }
    let text = fs::read_to_string(path).map_err(|source| KeyError::Io {
        path: path.to_path_buf(),
        source,
    })?;
    let seed = text
        .trim()
        .strip_prefix(SEED_PREFIX)
        .ok_or_else(|| bad(format!("does not start with {SEED_PREFIX:?}")))?;
    let bytes = BASE64
        .decode(seed)
        .map_err(|e| bad(format!("seed is not base64 ({e})")))?;
    let bytes: [u8; 32] = bytes
        .try_into()
        .map_err(|b: Vec<u8>| bad(format!("seed has {} bytes, not 32", b.len())))?;
    Ok(SigningKey::from_bytes(&bytes))
}

/// Lower-case hex of some bytes.
pub fn hex_encode(bytes: &[u8]) -> String {
    const DIGITS: &[u8; 16] = b"0123456789abcdef";
    let mut s = String::with_capacity(bytes.len() * 2);
    for b in bytes {
        s.push(DIGITS[(b >> 4) as usize] as char);
        s.push(DIGITS[(b & 15) as usize] as char);
    }
    s
}

/// Bytes from hex (either case).
pub fn hex_decode(text: &str) -> Result<Vec<u8>, String> {
    if !text.len().is_multiple_of(2) {
        return Err(format!("odd number of hex digits ({})", text.len()));
    }
    let digit = |c: u8| match c {
        b'0'..=b'9' => Ok(c - b'0'),
        b'a'..=b'f' => Ok(c - b'a' + 10),
        b'A'..=b'F' => Ok(c - b'A' + 10),
        _ => Err(format!("{:?} is not a hex digit", c as char)),
    };
    text.as_bytes()
        .chunks(2)
        .map(|p| Ok(digit(p[0])? << 4 | digit(p[1])?))
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn public_keys_parse_as_hex_or_base64() {
        let key = SigningKey::from_bytes(&[7u8; 32]).verifying_key();
        let hex = hex_encode(key.as_bytes());
        assert_eq!(parse_public_key(&hex).unwrap(), key);
        assert_eq!(parse_public_key(&public_key_text(&key)).unwrap(), key);
        let err = parse_public_key("abcd").unwrap_err().to_string();
        assert!(err.contains("abcd"), "{err}");
    }

    #[test]
    fn key_files_are_private_and_round_trip() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("op.key");
        let key = generate_key().unwrap();
        write_key_file(&path, &key).unwrap();
        let mode = fs::metadata(&path).unwrap().permissions().mode() & 0o777;
        assert_eq!(mode, 0o600);
        assert_eq!(read_key_file(&path).unwrap().to_bytes(), key.to_bytes());
        assert!(write_key_file(&path, &key).is_err(), "overwrote a key");
        fs::set_permissions(&path, fs::Permissions::from_mode(0o644)).unwrap();
        let err = read_key_file(&path).unwrap_err().to_string();
        assert!(err.contains("chmod 600"), "{err}");
    }
}
