//! The operator link's decoder and command verification: a text frame from
//! a ground station through the size and version check, the message parse
//! and the signature, operator, counter and time checks. Nothing unsigned
//! may verify, and verifying changes nothing.
#![no_main]

use libfuzzer_sys::fuzz_target;
use mxd_operator::keys::{AuthorizedOperator, Role};
use mxd_operator::verify::{ReplayState, Verifier, VerifyPolicy};
use mxd_operator::wire::{parse_client_message, peek_envelope};

// The SITL operator's public key (`config/sitl-daemon.toml`); the seeds are
// messages it signed.
const SITL_OPERATOR: &str = "ooSppr4WAXSAEP3Qb9Ns8q2GCGuGRh+4zHZzJXnkfHI=";

fuzz_target!(|data: &[u8]| {
    let policy = VerifyPolicy {
        vehicle_id: "sitl-copter".into(),
        ..VerifyPolicy::default()
    };
    if peek_envelope(data, policy.max_message_bytes).is_ok() {
        let _ = parse_client_message(data);
    }
    let verifier = Verifier::new(
        &[AuthorizedOperator::new(
            "sitl-operator",
            SITL_OPERATOR,
            Role::Command,
        )],
        policy,
        ReplayState::default(),
    )
    .unwrap();
    let before = verifier.replay_state().clone();
    // The seeds were signed at 2026-12-25T00:00Z give or take a day; a clock
    // of that day lets the time checks pass for them.
    for now_ms in [0, 1_798_156_800_000, u64::MAX] {
        if let Ok(command) = verifier.verify(data, now_ms) {
            let _ = verifier.state_after(&command);
        }
    }
    assert_eq!(&before, verifier.replay_state());
});
