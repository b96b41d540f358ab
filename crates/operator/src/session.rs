//! Authenticated sessions: what a ground station signs to open one and to
//! keep it.
//!
//! Operator ids are not secrets, so a `hello` naming one proves nothing.
//! The daemon opens every connection with a fresh 32-byte challenge and its
//! vehicle id; the hello is signed with the operator's command key over
//! both, the operator id and the session's options, so it cannot be
//! replayed on another connection or another vehicle. Heartbeats and acks
//! are signed too, over the challenge and a per-session number that only
//! goes up: without TLS an attacker on the path could otherwise inject
//! heartbeats into an authenticated connection and hold the lost-link
//! failsafe green after the operator has gone. The bytes are
//! length-prefixed and domain-separated per message type, so no signature
//! for one kind of message is valid as another, or as a command.

use base64::Engine;
use base64::engine::general_purpose::STANDARD as BASE64;
use ed25519_dalek::{Signature, Signer as _, SigningKey, VerifyingKey};

/// A challenge's random bytes.
pub const NONCE_BYTES: usize = 32;

/// One connection's challenge.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Nonce(pub [u8; NONCE_BYTES]);

impl Nonce {
    /// Fresh bytes from the operating system's random source.
    pub fn fresh() -> Result<Nonce, getrandom::Error> {
        let mut bytes = [0u8; NONCE_BYTES];
        getrandom::fill(&mut bytes)?;
        Ok(Nonce(bytes))
    }

    /// The wire spelling: 64 lower-case hex digits.
    pub fn to_text(&self) -> String {
        crate::keys::hex_encode(&self.0)
    }

    pub fn from_text(text: &str) -> Result<Nonce, String> {
        let bytes = crate::keys::hex_decode(text)?;
        let bytes: [u8; NONCE_BYTES] = bytes
            .try_into()
            .map_err(|b: Vec<u8>| format!("{} bytes, a challenge has {NONCE_BYTES}", b.len()))?;
        Ok(Nonce(bytes))
    }
}

fn put(out: &mut Vec<u8>, field: &[u8]) {
    out.extend_from_slice(&(field.len() as u32).to_be_bytes());
    out.extend_from_slice(field);
}

/// What a `hello` signature covers.
pub fn hello_bytes(
    nonce: &Nonce,
    vehicle_id: &str,
    operator_id: &str,
    last_seq: Option<u64>,
    subscribe: bool,
) -> Vec<u8> {
    let mut out = Vec::with_capacity(128);
    put(&mut out, b"mxd-operator-hello-v1");
    put(&mut out, &nonce.0);
    put(&mut out, vehicle_id.as_bytes());
    put(&mut out, operator_id.as_bytes());
    match last_seq {
        Some(s) => {
            out.push(1);
            out.extend_from_slice(&s.to_be_bytes());
        }
        None => out.push(0),
    }
    out.push(u8::from(subscribe));
    out
}

/// What a heartbeat's (`seq: None`) or an ack's signature covers.
pub fn beat_bytes(nonce: &Nonce, n: u64, ack_seq: Option<u64>) -> Vec<u8> {
    let mut out = Vec::with_capacity(80);
    match ack_seq {
        None => put(&mut out, b"mxd-operator-heartbeat-v1"),
        Some(_) => put(&mut out, b"mxd-operator-ack-v1"),
    }
    put(&mut out, &nonce.0);
    out.extend_from_slice(&n.to_be_bytes());
    if let Some(seq) = ack_seq {
        out.extend_from_slice(&seq.to_be_bytes());
    }
    out
}

/// A signature in its wire spelling (base64).
pub fn sign(key: &SigningKey, bytes: &[u8]) -> String {
    BASE64.encode(key.sign(bytes).to_bytes())
}

/// Checks a wire signature strictly (no malleable or small-order forms).
pub fn verify(key: &VerifyingKey, bytes: &[u8], signature: &str) -> Result<(), String> {
    let raw = BASE64
        .decode(signature.trim())
        .map_err(|e| format!("signature is not base64 ({e})"))?;
    let raw: [u8; 64] = raw
        .try_into()
        .map_err(|b: Vec<u8>| format!("signature has {} bytes, not 64", b.len()))?;
    key.verify_strict(bytes, &Signature::from_bytes(&raw))
        .map_err(|_| "signature does not verify".to_string())
}

/// The session state a client keeps after its welcome, to sign what it sends.
#[derive(Clone, Debug)]
pub struct SessionKey {
    key: SigningKey,
    nonce: Nonce,
    next: u64,
}

impl SessionKey {
    pub fn new(key: SigningKey, nonce: Nonce) -> SessionKey {
        SessionKey {
            key,
            nonce,
            next: 1,
        }
    }

    /// The next message number and its signature; `ack_seq` for an ack.
    pub fn next(&mut self, ack_seq: Option<u64>) -> (u64, String) {
        let n = self.next;
        self.next += 1;
        (n, sign(&self.key, &beat_bytes(&self.nonce, n, ack_seq)))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_signature_covers_every_field_and_its_kind() {
        let key = SigningKey::from_bytes(&[3u8; 32]);
        let public = key.verifying_key();
        let nonce = Nonce([9u8; 32]);
        let hello = hello_bytes(&nonce, "drone-1", "alice", Some(4), true);
        let sig = sign(&key, &hello);
        assert!(verify(&public, &hello, &sig).is_ok());
        for other in [
            hello_bytes(&Nonce([8u8; 32]), "drone-1", "alice", Some(4), true),
            hello_bytes(&nonce, "drone-2", "alice", Some(4), true),
            hello_bytes(&nonce, "drone-1", "alicf", Some(4), true),
            hello_bytes(&nonce, "drone-1", "alice", None, true),
            hello_bytes(&nonce, "drone-1", "alice", Some(4), false),
        ] {
            assert!(verify(&public, &other, &sig).is_err());
        }
        let beat = sign(&key, &beat_bytes(&nonce, 1, None));
        assert!(verify(&public, &beat_bytes(&nonce, 1, None), &beat).is_ok());
        assert!(verify(&public, &beat_bytes(&nonce, 2, None), &beat).is_err());
        assert!(verify(&public, &beat_bytes(&nonce, 1, Some(0)), &beat).is_err());
        assert!(verify(&public, &hello, "AAAA").is_err());
        assert_eq!(
            Nonce::from_text(&nonce.to_text()).unwrap(),
            nonce,
            "nonce round-trips"
        );
    }
}
