//! A scripted ground station: the operator side of the operator link,
//! played by a program (`just sitl`'s operator, the end-to-end tests).
//!
//! It is a real client of the protocol (`mxd_operator::client`): it signs
//! its session with its key (hello, heartbeats, acks), heartbeats at the daemon's interval, acknowledges every event it
//! keeps, signs commands with its key, and can go silent for a while (an
//! operator-link outage: no heartbeats, connection closed) and come back
//! resuming after the last event it saw, as a ground station would. What
//! it received is kept in order so a caller can check that nothing was
//! lost or delivered twice. It signs for the vehicle that answered (unless
//! its signer names one), and launches and acknowledges what the last BIT
//! report names: the mission's hash and the report's id.

use std::sync::{Arc, Mutex};
use std::time::Duration;

use anyhow::{Context, Result, bail};
use mxd_operator::client::{Client, Signer};
use mxd_operator::events::CommandStatus;
use mxd_operator::wire::{CommandResult, Hello, PROTOCOL_VERSION, ServerMessage};
use mxd_operator::{Action, OutboundEvent, SignedCommand, TelemetryOverlay};
use tokio::sync::{mpsc, oneshot};

/// One event as received.
#[derive(Clone, Debug, PartialEq)]
pub struct Received {
    pub seq: u64,
    /// When the daemon published it (unix ms).
    pub time_ms: u64,
    pub event: OutboundEvent,
}

/// What the station saw.
#[derive(Debug, Default)]
pub struct StationLog {
    pub events: Vec<Received>,
    /// Events received again with a seq already seen (must stay 0).
    pub duplicates: u64,
    pub overlays: u64,
    pub last_overlay: Option<TelemetryOverlay>,
    pub connections: u64,
}

impl StationLog {
    /// The state names in order, from `state_changed` events.
    pub fn states(&self) -> Vec<String> {
        self.events
            .iter()
            .filter_map(|r| match &r.event {
                OutboundEvent::StateChanged { to, .. } => Some(to.clone()),
                _ => None,
            })
            .collect()
    }

    /// Whether the seqs are 1, 2, 3 … with no gap.
    pub fn gapless(&self) -> bool {
        self.events.windows(2).all(|w| w[1].seq == w[0].seq + 1)
    }
}

enum Order {
    Send(SignedCommand, oneshot::Sender<Result<CommandResult>>),
    SendText(String),
    Outage(Duration, oneshot::Sender<()>),
    Stop,
}

/// A running scripted ground station.
#[derive(Debug)]
pub struct Station {
    orders: mpsc::UnboundedSender<Order>,
    pub log: Arc<Mutex<StationLog>>,
    signer: Arc<Signer>,
    task: tokio::task::JoinHandle<()>,
}

impl std::fmt::Debug for Order {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(match self {
            Order::Send(..) => "Send",
            Order::SendText(_) => "SendText",
            Order::Outage(..) => "Outage",
            Order::Stop => "Stop",
        })
    }
}

impl Station {
    /// Connects as `signer`'s operator and starts heartbeating.
    pub async fn connect(url: &str, signer: Signer) -> Result<Station> {
        let operator_id = signer.operator_id().to_string();
        let key = signer.clone();
        let client = connect(url, &operator_id, &key, None).await?;
        let signer = match signer.vehicle_id() {
            Some(_) => signer,
            None => signer.with_vehicle(client.welcome().vehicle_id.clone()),
        };
        let log = Arc::new(Mutex::new(StationLog {
            connections: 1,
            ..StationLog::default()
        }));
        let (orders, rx) = mpsc::unbounded_channel();
        let task = tokio::spawn(run(
            url.to_string(),
            operator_id,
            key,
            client,
            rx,
            Arc::clone(&log),
        ));
        Ok(Station {
            orders,
            log,
            signer: Arc::new(signer),
            task,
        })
    }

    /// Signs `action` and waits for its result.
    pub async fn command(&self, action: Action, rationale: &str) -> Result<CommandResult> {
        let signed = self.signer.sign(action, rationale)?;
        self.send(signed).await
    }

    /// The last BIT report received: its id and the mission hash it names.
    pub fn last_bit_report(&self) -> Option<(String, String)> {
        self.log
            .lock()
            .expect("station log")
            .events
            .iter()
            .rev()
            .find_map(|r| match &r.event {
                OutboundEvent::BitReport {
                    report_id,
                    mission_sha256,
                    ..
                } => Some((report_id.clone(), mission_sha256.clone())),
                _ => None,
            })
    }

    /// A launch of the mission the last BIT report names (waits up to 10 s
    /// for one).
    pub async fn launch_action(&self) -> Result<Action> {
        let (_, mission_sha256) = self.bit_report().await?;
        Ok(Action::Launch { mission_sha256 })
    }

    /// An acknowledgement of the last BIT report (waits up to 10 s for one).
    pub async fn acknowledge_action(&self) -> Result<Action> {
        let (bit_report_id, _) = self.bit_report().await?;
        Ok(Action::AcknowledgeDegradedBit { bit_report_id })
    }

    async fn bit_report(&self) -> Result<(String, String)> {
        self.wait_for("BIT report", Duration::from_secs(10), |e| {
            matches!(e, OutboundEvent::BitReport { .. })
        })
        .await?;
        self.last_bit_report()
            .context("a BIT report arrived and was not kept")
    }

    /// Signs a launch of the mission the BIT report named and waits for
    /// its result.
    pub async fn launch(&self, rationale: &str) -> Result<CommandResult> {
        let action = self.launch_action().await?;
        self.command(action, rationale).await
    }

    /// Acknowledges the last BIT report and waits for the result.
    pub async fn acknowledge_bit(&self, rationale: &str) -> Result<CommandResult> {
        let action = self.acknowledge_action().await?;
        self.command(action, rationale).await
    }

    /// Sends a command as it is (forged, replayed …) and waits for its result.
    pub async fn send(&self, command: SignedCommand) -> Result<CommandResult> {
        let (tx, rx) = oneshot::channel();
        self.orders
            .send(Order::Send(command, tx))
            .map_err(|_| anyhow::anyhow!("station stopped"))?;
        tokio::time::timeout(Duration::from_secs(15), rx)
            .await
            .context("no command result within 15 s")?
            .context("station stopped")?
    }

    /// Sends any text frame (malformed JSON, oversize …).
    pub fn send_text(&self, text: String) {
        let _ = self.orders.send(Order::SendText(text));
    }

    /// Goes silent for `d`: no heartbeats, connection closed; then
    /// reconnects, resuming after the last event seen. Returns once back.
    pub async fn outage(&self, d: Duration) -> Result<()> {
        let (tx, rx) = oneshot::channel();
        self.orders
            .send(Order::Outage(d, tx))
            .map_err(|_| anyhow::anyhow!("station stopped"))?;
        rx.await.context("station stopped during the outage")
    }

    pub fn signer(&self) -> &Signer {
        &self.signer
    }

    /// Waits until an event matching `pick` has arrived.
    pub async fn wait_for(
        &self,
        what: &str,
        timeout: Duration,
        pick: impl Fn(&OutboundEvent) -> bool,
    ) -> Result<Received> {
        let deadline = tokio::time::Instant::now() + timeout;
        loop {
            if let Some(r) = self
                .log
                .lock()
                .expect("station log")
                .events
                .iter()
                .find(|r| pick(&r.event))
            {
                return Ok(r.clone());
            }
            if tokio::time::Instant::now() >= deadline {
                bail!("no {what} within {timeout:?}");
            }
            tokio::time::sleep(Duration::from_millis(50)).await;
        }
    }

    /// Waits for the executor to reach `state`.
    pub async fn wait_state(&self, state: &str, timeout: Duration) -> Result<Received> {
        self.wait_for(
            &format!("state {state}"),
            timeout,
            |e| matches!(e, OutboundEvent::StateChanged { to, .. } if to == state),
        )
        .await
    }

    pub async fn stop(self) {
        let _ = self.orders.send(Order::Stop);
        let _ = self.task.await;
    }
}

/// Whether a result is an acceptance.
pub fn accepted(r: &CommandResult) -> bool {
    r.status == CommandStatus::Accepted
}

async fn connect(
    url: &str,
    operator_id: &str,
    key: &Signer,
    last_seq: Option<u64>,
) -> Result<Client> {
    Client::connect_signed(
        url,
        Hello {
            v: PROTOCOL_VERSION,
            operator_id: operator_id.to_string(),
            last_seq,
            subscribe: true,
        },
        key.signing_key(),
    )
    .await
    .with_context(|| format!("connecting to {url}"))
}

async fn run(
    url: String,
    operator_id: String,
    key: Signer,
    mut client: Client,
    mut orders: mpsc::UnboundedReceiver<Order>,
    log: Arc<Mutex<StationLog>>,
) {
    let interval = Duration::from_millis(client.welcome().heartbeat_interval_ms.max(50));
    let mut beat = tokio::time::interval(interval);
    let mut waiting: Vec<(
        mxd_operator::CommandId,
        oneshot::Sender<Result<CommandResult>>,
    )> = Vec::new();
    loop {
        tokio::select! {
            _ = beat.tick() => {
                if client.heartbeat().await.is_err() {
                    // Reconnect below on the next message error.
                }
            }
            order = orders.recv() => match order {
                None | Some(Order::Stop) => {
                    client.close().await;
                    return;
                }
                Some(Order::Send(cmd, reply)) => {
                    let id = cmd.id();
                    match client.send(&mxd_operator::wire::ClientMessage::Command(cmd)).await {
                        Ok(()) => waiting.push((id, reply)),
                        Err(e) => { let _ = reply.send(Err(e.into())); }
                    }
                }
                Some(Order::SendText(t)) => { let _ = client.send_text(t).await; }
                Some(Order::Outage(d, done)) => {
                    client.close().await;
                    tokio::time::sleep(d).await;
                    let last = log.lock().expect("station log").events.last().map(|r| r.seq);
                    client = loop {
                        match connect(&url, &operator_id, &key, last).await {
                            Ok(c) => break c,
                            Err(_) => tokio::time::sleep(Duration::from_millis(200)).await,
                        }
                    };
                    log.lock().expect("station log").connections += 1;
                    let _ = done.send(());
                }
            },
            m = client.recv() => match m {
                Ok(ServerMessage::Event(e)) => {
                    let seq = e.seq;
                    {
                        let mut l = log.lock().expect("station log");
                        if l.events.last().is_some_and(|r| r.seq >= seq) {
                            l.duplicates += 1;
                        } else {
                            l.events.push(Received { seq, time_ms: e.time_ms, event: e.event });
                        }
                    }
                    let _ = client.ack(seq).await;
                }
                Ok(ServerMessage::Telemetry(t)) => {
                    let mut l = log.lock().expect("station log");
                    l.overlays += 1;
                    l.last_overlay = Some(t.overlay);
                }
                Ok(ServerMessage::CommandResult(r)) => {
                    if let Some(i) = waiting.iter().position(|(id, _)| *id == r.command_id) {
                        let (_, reply) = waiting.swap_remove(i);
                        let _ = reply.send(Ok(r));
                    }
                }
                Ok(ServerMessage::Error(e)) => {
                    tracing::warn!(code = %e.code, "daemon says: {}", e.reason);
                }
                Ok(ServerMessage::Welcome(_) | ServerMessage::Challenge(_)) => {}
                Err(_) => {
                    // The daemon went away (restart, outage on its side):
                    // come back resuming after the last event.
                    tokio::time::sleep(Duration::from_millis(200)).await;
                    let last = log.lock().expect("station log").events.last().map(|r| r.seq);
                    if let Ok(c) = connect(&url, &operator_id, &key, last).await {
                        client = c;
                        log.lock().expect("station log").connections += 1;
                    }
                }
            },
        }
    }
}
