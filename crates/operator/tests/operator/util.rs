//! The harness: a server on a loopback port with a test double of the
//! executor that answers every verified command at once, and operators
//! with fixed keys.

use std::path::{Path, PathBuf};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use ed25519_dalek::SigningKey;
use mxd_operator::client::{Client, CounterFile, Signer};
use mxd_operator::command::SignedCommand;
use mxd_operator::config::ServerConfig;
use mxd_operator::config::TEST_VEHICLE;
use mxd_operator::keys::{AuthorizedOperator, Role, public_key_text};
use mxd_operator::server::{Inbound, OperatorHandle, OperatorServer};
use mxd_operator::verify::VerifiedCommand;
use mxd_operator::wire::{Hello, PROTOCOL_VERSION};
use mxd_operator::{Action, server::unix_ms};

pub fn key(seed: u8) -> SigningKey {
    SigningKey::from_bytes(&[seed; 32])
}

pub const ALICE: u8 = 1;
pub const BOB: u8 = 2;
pub const MALLORY: u8 = 3;

pub const OLGA: u8 = 4;

/// Alice and Bob may command; Olga only observes; Mallory is not enrolled.
pub fn authorised() -> Vec<AuthorizedOperator> {
    vec![
        AuthorizedOperator::new(
            "alice",
            public_key_text(&key(ALICE).verifying_key()),
            Role::Command,
        ),
        AuthorizedOperator::new(
            "bob",
            public_key_text(&key(BOB).verifying_key()),
            Role::Command,
        ),
        AuthorizedOperator::new(
            "olga",
            public_key_text(&key(OLGA).verifying_key()),
            Role::Observe,
        ),
    ]
}

/// The fixed key of a test operator by name (Mallory's for anyone else).
pub fn key_of(operator: &str) -> SigningKey {
    key(match operator {
        "alice" => ALICE,
        "bob" => BOB,
        "olga" => OLGA,
        _ => MALLORY,
    })
}

/// A signer for `id` with key `seed`, its counter in `dir`, signing for
/// the test server's vehicle.
pub fn signer(dir: &Path, id: &str, seed: u8) -> Signer {
    Signer::new(
        key(seed),
        id,
        CounterFile::new(dir.join(format!("{id}-{seed}.counter"))),
    )
    .with_vehicle(TEST_VEHICLE)
}

/// The mission hash the tests launch with (the server does not check it;
/// the daemon's bridge does).
pub const MISSION: &str = "5a6f0c1d2e3f405162738495a6b7c8d9eafb0c1d2e3f405162738495a6b7c8d9";

pub fn launch() -> Action {
    Action::Launch {
        mission_sha256: MISSION.into(),
    }
}

pub fn ack_bit() -> Action {
    Action::AcknowledgeDegradedBit {
        bit_report_id: "report-1".into(),
    }
}

/// A signed command with explicit counter, stamped now.
pub fn signed(s: &Signer, counter: u64, action: Action) -> SignedCommand {
    s.sign_with(counter, unix_ms(), action, "test rationale")
}

pub fn config(state_dir: &Path) -> ServerConfig {
    ServerConfig::new("127.0.0.1:0".parse().unwrap(), state_dir, authorised())
}

/// How the executor double answers.
pub type Answer = fn(&VerifiedCommand) -> Result<String, String>;

pub fn accept_all(c: &VerifiedCommand) -> Result<String, String> {
    Ok(format!("{} done", c.action().name()))
}

/// A running server and what reached its `Inbound` channel.
pub struct Daemon {
    pub handle: OperatorHandle,
    pub inbound: Arc<Mutex<Vec<Inbound>>>,
    pub state_dir: PathBuf,
    executor: tokio::task::JoinHandle<()>,
}

impl Daemon {
    pub async fn start(config: ServerConfig, answer: Answer) -> Daemon {
        let state_dir = config.state_dir.clone();
        let (handle, mut rx) = OperatorServer::start(config).await.expect("server starts");
        let inbound = Arc::new(Mutex::new(Vec::new()));
        let seen = inbound.clone();
        let h = handle.clone();
        let executor = tokio::spawn(async move {
            while let Some(msg) = rx.recv().await {
                // Seen before answered, so a test that has the answer finds
                // the command here.
                seen.lock().unwrap().push(msg.clone());
                if let Inbound::Command(c) = &msg {
                    let _ = h.command_result(c.id().clone(), answer(c));
                }
            }
        });
        Daemon {
            handle,
            inbound,
            state_dir,
            executor,
        }
    }

    pub fn url(&self) -> String {
        self.handle.url()
    }

    pub fn commands(&self) -> Vec<VerifiedCommand> {
        self.inbound
            .lock()
            .unwrap()
            .iter()
            .filter_map(|m| match m {
                Inbound::Command(c) => Some(c.clone()),
                _ => None,
            })
            .collect()
    }

    pub fn heartbeats(&self, operator: &str) -> usize {
        self.inbound
            .lock()
            .unwrap()
            .iter()
            .filter(|m| matches!(m, Inbound::Heartbeat { operator_id } if operator_id == operator))
            .count()
    }

    /// Connects as a command-only client, the session signed with the
    /// operator's key.
    pub async fn client(&self, operator: &str) -> Client {
        Client::connect_signed(
            &self.url(),
            Hello {
                v: PROTOCOL_VERSION,
                operator_id: operator.into(),
                last_seq: None,
                subscribe: false,
            },
            &key_of(operator),
        )
        .await
        .expect("client connects")
    }

    /// Stops the server and releases its state directory.
    pub async fn stop(self) {
        self.handle.shutdown().await;
        drop(self.handle);
        let _ = self.executor.await;
    }
}

/// Polls `done` until it holds, failing after 5 s with `what`.
pub async fn wait_until(what: &str, done: impl Fn() -> bool) {
    let start = Instant::now();
    while !done() {
        assert!(
            start.elapsed() < Duration::from_secs(5),
            "timed out waiting for {what}"
        );
        tokio::time::sleep(Duration::from_millis(5)).await;
    }
}

pub const RESULT_TIMEOUT: Duration = Duration::from_secs(5);
