//! The ground-station side: signing commands, one connection, and a
//! resuming event watcher. The `mxd-operator` CLI, the tests and the SITL
//! runner all use this, so they speak the protocol one way.
//!
//! The signer keeps its counter in a small file next to the key
//! (`KEY.counter`), locked while it is raised and fsync'd before the
//! command is sent, so successive CLI runs count up and a crash never
//! reuses a counter. The next counter is `max(last + 1, unix ms)`, so a lost
//! counter file costs nothing while the clock is sane.

use std::collections::VecDeque;
use std::fs::OpenOptions;
use std::io::{Read, Seek, SeekFrom, Write};
use std::path::{Path, PathBuf};
use std::time::Duration;

use ed25519_dalek::SigningKey;
use futures_util::{SinkExt, StreamExt};
use thiserror::Error;
use tokio::net::TcpStream;
use tokio::time::{Instant, MissedTickBehavior};
use tokio_tungstenite::tungstenite::Message;
use tokio_tungstenite::{MaybeTlsStream, WebSocketStream};

use crate::command::{Action, CommandBody, CommandId, SignedCommand};
use crate::keys::{KeyError, read_key_file};
use crate::server::unix_ms;
use crate::session::{Nonce, SessionKey};
use crate::wire::{
    Ack, ClientMessage, CommandResult, EventMessage, Heartbeat, Hello, HelloMessage,
    PROTOCOL_VERSION, ServerMessage, TelemetryMessage, Welcome,
};

/// What went wrong on the client side.
#[derive(Debug, Error)]
pub enum ClientError {
    #[error("cannot connect to {url}: {reason}")]
    Connect { url: String, reason: String },
    #[error("the daemon refused: {reason} ({code})")]
    Refused { code: String, reason: String },
    #[error("the connection ended: {0}")]
    Closed(String),
    #[error("protocol error: {0}")]
    Protocol(String),
    #[error("no answer within {0:?}")]
    Timeout(Duration),
    #[error(transparent)]
    Key(#[from] KeyError),
    #[error("counter file {path}: {source}")]
    Counter {
        path: PathBuf,
        #[source]
        source: std::io::Error,
    },
}

/// A per-operator counter kept in a file.
#[derive(Clone, Debug)]
pub struct CounterFile {
    path: PathBuf,
}

impl CounterFile {
    pub fn new(path: impl Into<PathBuf>) -> CounterFile {
        CounterFile { path: path.into() }
    }

    /// The counter file next to a key file: `KEY.counter`.
    pub fn next_to(key_path: &Path) -> CounterFile {
        let mut name = key_path.as_os_str().to_owned();
        name.push(".counter");
        CounterFile::new(PathBuf::from(name))
    }

    pub fn path(&self) -> &Path {
        &self.path
    }

    /// Raises the counter and makes it durable before returning it.
    pub fn next(&self, now_ms: u64) -> Result<u64, ClientError> {
        let err = |source| ClientError::Counter {
            path: self.path.clone(),
            source,
        };
        let mut file = OpenOptions::new()
            .read(true)
            .write(true)
            .create(true)
            .truncate(false)
            .open(&self.path)
            .map_err(err)?;
        file.lock().map_err(err)?;
        let mut text = String::new();
        file.read_to_string(&mut text).map_err(err)?;
        let last: u64 = if text.trim().is_empty() {
            0
        } else {
            text.trim().parse().map_err(|e| {
                err(std::io::Error::new(
                    std::io::ErrorKind::InvalidData,
                    format!("{:?} is not a counter ({e})", text.trim()),
                ))
            })?
        };
        let next = (last + 1).max(now_ms);
        file.set_len(0).map_err(err)?;
        file.seek(SeekFrom::Start(0)).map_err(err)?;
        writeln!(file, "{next}").map_err(err)?;
        file.sync_all().map_err(err)?;
        Ok(next)
    }
}

/// Signs commands as one operator, for one vehicle.
#[derive(Clone, Debug)]
pub struct Signer {
    key: SigningKey,
    operator_id: String,
    counter: CounterFile,
    vehicle_id: Option<String>,
}

impl Signer {
    /// A signer with no vehicle yet: [`Signer::with_vehicle`] names it (a
    /// connection's welcome says which vehicle answered).
    pub fn new(key: SigningKey, operator_id: impl Into<String>, counter: CounterFile) -> Signer {
        Signer {
            key,
            operator_id: operator_id.into(),
            counter,
            vehicle_id: None,
        }
    }

    /// Signs for `vehicle_id` from now on.
    pub fn with_vehicle(mut self, vehicle_id: impl Into<String>) -> Signer {
        self.vehicle_id = Some(vehicle_id.into());
        self
    }

    /// The vehicle commands are signed for, once named.
    pub fn vehicle_id(&self) -> Option<&str> {
        self.vehicle_id.as_deref()
    }

    /// Reads a key file; the counter lives next to it.
    pub fn from_key_file(
        path: &Path,
        operator_id: impl Into<String>,
    ) -> Result<Signer, ClientError> {
        Ok(Signer::new(
            read_key_file(path)?,
            operator_id,
            CounterFile::next_to(path),
        ))
    }

    pub fn operator_id(&self) -> &str {
        &self.operator_id
    }

    /// The key, for [`Client::connect_signed`] and [`Watcher::with_key`].
    pub fn signing_key(&self) -> &SigningKey {
        &self.key
    }

    /// A signed command stamped now with the next counter.
    pub fn sign(&self, action: Action, rationale: &str) -> Result<SignedCommand, ClientError> {
        let now = unix_ms();
        Ok(self.sign_with(self.counter.next(now)?, now, action, rationale))
    }

    /// A signed command with a given counter and time stamp (tests, replays).
    pub fn sign_with(
        &self,
        counter: u64,
        timestamp_ms: u64,
        action: Action,
        rationale: &str,
    ) -> SignedCommand {
        CommandBody {
            vehicle_id: self.vehicle_id.clone().unwrap_or_default(),
            operator_id: self.operator_id.clone(),
            counter,
            timestamp_ms,
            action,
            rationale: rationale.to_string(),
        }
        .sign(&self.key)
    }
}

type Ws = WebSocketStream<MaybeTlsStream<TcpStream>>;

/// One connection to the daemon, past its welcome.
#[derive(Debug)]
pub struct Client {
    ws: Ws,
    welcome: Welcome,
    /// Signs heartbeats and acks; `None` for a session that never
    /// authenticated (the daemon refuses those at the hello).
    session: Option<SessionKey>,
    vehicle_id: String,
    buffered: VecDeque<ServerMessage>,
    heartbeat_interval: Duration,
}

/// `ws://127.0.0.1:7700/` from `127.0.0.1:7700`; URLs pass unchanged.
pub fn normalise_url(url: &str) -> String {
    if url.contains("://") {
        url.to_string()
    } else {
        format!("ws://{url}/")
    }
}

impl Client {
    /// Connects and says an unsigned hello. The daemon refuses it
    /// (`unauthenticated`): use [`Client::connect_signed`]. Kept for tests
    /// of that refusal.
    pub async fn connect(url: &str, hello: Hello) -> Result<Client, ClientError> {
        Client::open(url, hello, None).await
    }

    /// Connects, signs the hello over the daemon's challenge with the
    /// operator's key, and waits for the welcome.
    pub async fn connect_signed(
        url: &str,
        hello: Hello,
        key: &SigningKey,
    ) -> Result<Client, ClientError> {
        Client::open(url, hello, Some(key)).await
    }

    async fn open(
        url: &str,
        hello: Hello,
        key: Option<&SigningKey>,
    ) -> Result<Client, ClientError> {
        let url = normalise_url(url);
        let (mut ws, _) = tokio_tungstenite::connect_async_with_config(url.as_str(), None, true)
            .await
            .map_err(|e| ClientError::Connect {
                url: url.clone(),
                reason: e.to_string(),
            })?;
        let challenge = match read(&mut ws).await? {
            ServerMessage::Challenge(c) => c,
            ServerMessage::Error(e) => {
                return Err(ClientError::Refused {
                    code: e.code,
                    reason: e.reason,
                });
            }
            other => {
                return Err(ClientError::Protocol(format!(
                    "expected the daemon's challenge first, got {other:?}"
                )));
            }
        };
        let nonce = Nonce::from_text(&challenge.nonce)
            .map_err(|e| ClientError::Protocol(format!("challenge nonce: {e}")))?;
        let mut message = HelloMessage::unsigned(hello);
        if let Some(key) = key {
            let bytes = crate::session::hello_bytes(
                &nonce,
                &challenge.vehicle_id,
                &message.operator_id,
                message.last_seq,
                message.subscribe,
            );
            message.signature = Some(crate::session::sign(key, &bytes));
        }
        let text = serde_json::to_string(&ClientMessage::Hello(message)).expect("hello serialises");
        ws.send(Message::text(text))
            .await
            .map_err(|e| ClientError::Closed(e.to_string()))?;
        let mut buffered = VecDeque::new();
        let welcome = loop {
            match read(&mut ws).await? {
                ServerMessage::Welcome(w) => break w,
                ServerMessage::Error(e) => {
                    return Err(ClientError::Refused {
                        code: e.code,
                        reason: e.reason,
                    });
                }
                other => buffered.push_back(other),
            }
        };
        Ok(Client {
            heartbeat_interval: Duration::from_millis(welcome.heartbeat_interval_ms.max(50)),
            ws,
            welcome,
            session: key.map(|k| SessionKey::new(k.clone(), nonce)),
            vehicle_id: challenge.vehicle_id,
            buffered,
        })
    }

    /// The vehicle id the daemon named in its challenge.
    pub fn vehicle_id(&self) -> &str {
        &self.vehicle_id
    }

    pub fn welcome(&self) -> &Welcome {
        &self.welcome
    }

    pub async fn send(&mut self, message: &ClientMessage) -> Result<(), ClientError> {
        let text = serde_json::to_string(message).expect("client messages serialise");
        self.send_text(text).await
    }

    /// Sends any text frame as it is (for testing the daemon's defences).
    pub async fn send_text(&mut self, text: String) -> Result<(), ClientError> {
        self.ws
            .send(Message::text(text))
            .await
            .map_err(|e| ClientError::Closed(e.to_string()))
    }

    /// The next message number and its signature (unsigned without a key).
    fn next_signed(&mut self, ack_seq: Option<u64>) -> (u64, String) {
        match self.session.as_mut() {
            Some(s) => s.next(ack_seq),
            None => (0, String::new()),
        }
    }

    pub async fn heartbeat(&mut self) -> Result<(), ClientError> {
        let (n, signature) = self.next_signed(None);
        self.send(&ClientMessage::Heartbeat(Heartbeat {
            v: PROTOCOL_VERSION,
            n,
            signature,
        }))
        .await
    }

    pub async fn ack(&mut self, seq: u64) -> Result<(), ClientError> {
        let (n, signature) = self.next_signed(Some(seq));
        self.send(&ClientMessage::Ack(Ack {
            v: PROTOCOL_VERSION,
            seq,
            n,
            signature,
        }))
        .await
    }

    /// The next message from the daemon.
    pub async fn recv(&mut self) -> Result<ServerMessage, ClientError> {
        if let Some(m) = self.buffered.pop_front() {
            return Ok(m);
        }
        read(&mut self.ws).await
    }

    /// The next message, or `None` after `timeout`.
    pub async fn recv_timeout(
        &mut self,
        timeout: Duration,
    ) -> Result<Option<ServerMessage>, ClientError> {
        match tokio::time::timeout(timeout, self.recv()).await {
            Ok(m) => m.map(Some),
            Err(_) => Ok(None),
        }
    }

    /// Sends a signed command and waits for its result, heartbeating
    /// meanwhile; anything else that arrives is kept for [`Client::recv`].
    pub async fn command(
        &mut self,
        command: &SignedCommand,
        timeout: Duration,
    ) -> Result<CommandResult, ClientError> {
        self.send(&ClientMessage::Command(command.clone())).await?;
        self.wait_result(&command.id(), timeout).await
    }

    /// Waits for the result of a command sent earlier.
    pub async fn wait_result(
        &mut self,
        id: &CommandId,
        timeout: Duration,
    ) -> Result<CommandResult, ClientError> {
        if let Some(i) = self
            .buffered
            .iter()
            .position(|m| matches!(m, ServerMessage::CommandResult(r) if &r.command_id == id))
        {
            let Some(ServerMessage::CommandResult(r)) = self.buffered.remove(i) else {
                unreachable!()
            };
            return Ok(r);
        }
        let deadline = Instant::now() + timeout;
        let mut beat = tokio::time::interval(self.heartbeat_interval);
        beat.set_missed_tick_behavior(MissedTickBehavior::Delay);
        loop {
            tokio::select! {
                m = read(&mut self.ws) => match m? {
                    ServerMessage::CommandResult(r) if &r.command_id == id => return Ok(r),
                    ServerMessage::Error(e) => {
                        return Err(ClientError::Refused { code: e.code, reason: e.reason });
                    }
                    other => self.buffered.push_back(other),
                },
                _ = beat.tick() => self.heartbeat().await?,
                _ = tokio::time::sleep_until(deadline) => return Err(ClientError::Timeout(timeout)),
            }
        }
    }

    pub async fn close(mut self) {
        let _ = self.ws.close(None).await;
    }
}

async fn read(ws: &mut Ws) -> Result<ServerMessage, ClientError> {
    loop {
        match ws.next().await {
            Some(Ok(Message::Text(t))) => {
                return serde_json::from_str(t.as_str()).map_err(|e| {
                    ClientError::Protocol(format!("unreadable message {:?}: {e}", t.as_str()))
                });
            }
            Some(Ok(Message::Close(frame))) => {
                return Err(ClientError::Closed(
                    frame.map_or("closed by the daemon".into(), |f| f.reason.to_string()),
                ));
            }
            Some(Ok(_)) => continue,
            Some(Err(e)) => return Err(ClientError::Closed(e.to_string())),
            None => return Err(ClientError::Closed("connection closed".into())),
        }
    }
}

/// What a [`Watcher`] saw.
#[derive(Clone, Debug, PartialEq)]
pub enum WatchItem {
    Connected(Welcome),
    Event(EventMessage),
    Telemetry(TelemetryMessage),
    CommandResult(CommandResult),
    Disconnected(String),
}

/// Follows the event stream across drops: reconnects with the last `seq`
/// it handed out, skips anything at or below it, and acknowledges an event
/// when asked for the next item (the caller has processed it by then).
#[derive(Debug)]
pub struct Watcher {
    url: String,
    operator_id: String,
    key: Option<SigningKey>,
    last_seq: Option<u64>,
    to_ack: Option<u64>,
    client: Option<Client>,
    beat: Option<tokio::time::Interval>,
    /// Events received again at or below `last_seq` (should stay 0).
    pub duplicates: u64,
}

impl Watcher {
    /// A watcher without a key: the daemon refuses its hello. Use
    /// [`Watcher::with_key`].
    pub fn new(url: &str, operator_id: &str, last_seq: Option<u64>) -> Watcher {
        Watcher {
            url: url.to_string(),
            operator_id: operator_id.to_string(),
            key: None,
            last_seq,
            to_ack: None,
            client: None,
            beat: None,
            duplicates: 0,
        }
    }

    /// A watcher whose sessions are signed with the operator's key.
    pub fn with_key(
        url: &str,
        operator_id: &str,
        last_seq: Option<u64>,
        key: SigningKey,
    ) -> Watcher {
        Watcher {
            key: Some(key),
            ..Watcher::new(url, operator_id, last_seq)
        }
    }

    /// The highest `seq` handed out.
    pub fn last_seq(&self) -> Option<u64> {
        self.last_seq
    }

    pub fn is_connected(&self) -> bool {
        self.client.is_some()
    }

    /// Drops the connection (as a failing link would).
    pub fn disconnect(&mut self) {
        self.client = None;
        self.beat = None;
        self.to_ack = None;
    }

    /// The next item; connects first when not connected (an error means
    /// the connection failed: call again to retry).
    pub async fn next(&mut self) -> Result<WatchItem, ClientError> {
        let Some(client) = self.client.as_mut() else {
            let hello = Hello {
                v: PROTOCOL_VERSION,
                operator_id: self.operator_id.clone(),
                last_seq: self.last_seq,
                subscribe: true,
            };
            let client = Client::open(&self.url, hello, self.key.as_ref()).await?;
            let welcome = client.welcome().clone();
            if self.last_seq.is_some_and(|s| s > welcome.last_seq) {
                // The daemon's queue started again: follow its numbering.
                self.last_seq = Some(welcome.resume_from - 1);
            }
            let mut beat = tokio::time::interval(client.heartbeat_interval);
            beat.set_missed_tick_behavior(MissedTickBehavior::Delay);
            self.beat = Some(beat);
            self.client = Some(client);
            return Ok(WatchItem::Connected(welcome));
        };
        if let Some(seq) = self.to_ack.take()
            && let Err(e) = client.ack(seq).await
        {
            self.disconnect();
            return Ok(WatchItem::Disconnected(e.to_string()));
        }
        let beat = self.beat.as_mut().expect("a connected watcher heartbeats");
        loop {
            let received = tokio::select! {
                m = client.recv() => m,
                _ = beat.tick() => match client.heartbeat().await {
                    Ok(()) => continue,
                    Err(e) => Err(e),
                },
            };
            match received {
                Ok(ServerMessage::Event(e)) => {
                    if self.last_seq.is_some_and(|s| e.seq <= s) {
                        self.duplicates += 1;
                        continue;
                    }
                    self.last_seq = Some(e.seq);
                    self.to_ack = Some(e.seq);
                    return Ok(WatchItem::Event(e));
                }
                Ok(ServerMessage::Telemetry(t)) => return Ok(WatchItem::Telemetry(t)),
                Ok(ServerMessage::CommandResult(r)) => return Ok(WatchItem::CommandResult(r)),
                Ok(ServerMessage::Welcome(_) | ServerMessage::Challenge(_)) => {
                    return Err(ClientError::Protocol(
                        "a second welcome or challenge".into(),
                    ));
                }
                Ok(ServerMessage::Error(e)) => {
                    return Err(ClientError::Refused {
                        code: e.code,
                        reason: e.reason,
                    });
                }
                Err(e) => {
                    self.disconnect();
                    return Ok(WatchItem::Disconnected(e.to_string()));
                }
            }
        }
    }
}
