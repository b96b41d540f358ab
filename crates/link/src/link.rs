//! The async shell: one receive loop per link, and a cloneable handle.
//!
//! The receive loop owns the transport and never waits on a caller: it
//! frames bytes, writes the tlog, keeps the heartbeat and stream requests
//! going and folds telemetry into a `watch` channel. Protocol calls
//! (`command`, `upload_plan`, ...) hand one of the pure state machines from
//! `command`/`mission` to the loop, which feeds it every message the moment
//! it is framed and writes its answer in the same poll: a vehicle's
//! MISSION_REQUEST is answered without a task hop, which is what sets the
//! upload rate against ArduPilot (see `docs/mission-upload.md`). The caller
//! awaits the outcome; dropping its future abandons only that call. Calls
//! are serialised per mission_type and per command id, because the
//! protocols cannot tell two concurrent transfers of the same kind apart.

use std::collections::HashMap;
use std::path::PathBuf;
use std::sync::{Arc, Mutex};
use std::time::Duration;

use mavlink::dialects::ardupilotmega::MavMessage;
use mavlink::{MavHeader, Message};
use mxd_core::executor::Identified;
use mxd_core::intent::Intent;
use mxd_core::mission::plan::{MissionPlan, PlanItem};
use mxd_core::telemetry::Telemetry;
use mxd_core::time::MonoTime;
use tokio::sync::{mpsc, oneshot, watch};
use tokio::time::Instant;

use crate::command::{
    CommandConfig, CommandContext, CommandReply, CommandTransaction, Effect, NotSentReason,
    TimeoutStep, plan_command, retry_after_denial,
};
use crate::conn::ConnectionSpec;
use crate::frame::{FrameCounters, FrameEncoder, FrameParser};
use crate::identity::{
    Endpoints, LinkMonitor, LinkTransition, VehicleIdentity, VehicleLock, our_heartbeat,
};
use crate::mission::{
    Clear, Download, MissionConfig, MissionError, MissionKind, Step, Upload, decode_mission,
    encode_fences, encode_mission, encode_rally,
};
use crate::param::{ParamConfig, ParamError, ParamName, ParamRead, ParamValue, ParamWrite};
use crate::signing::{Refusal, Signer, SigningError, SigningSetup, timestamp_now};
use crate::stored::{StorageModel, StoredMismatch, compare_stored};
use crate::telemetry::{
    Carrier, LinkEvent, StreamConfig, StreamRate, StreamRequester, TelemetryFolder,
    armed_position_rate_hz, default_streams,
};
use crate::tlog::{TlogClock, TlogStamp, TlogWriter};
use crate::transport::{MemoryTransport, Received, ReconnectConfig, Transport};

/// Everything the link can be tuned with; defaults follow the MAVLink spec and ArduPilot's behaviour.
#[derive(Clone, Debug)]
pub struct LinkConfig {
    /// Our system id until the vehicle's heartbeat tells us its own.
    pub default_system_id: u8,
    /// Keep `default_system_id` instead of adopting the vehicle's.
    pub fixed_system_id: bool,
    pub component_id: u8,
    pub heartbeat_interval: Duration,
    pub heartbeat_timeout: Duration,
    pub command: CommandConfig,
    pub mission: MissionConfig,
    pub param: ParamConfig,
    pub streams: Vec<StreamRate>,
    pub stream_config: StreamConfig,
    pub reconnect: ReconnectConfig,
    /// Write every frame to this tlog.
    pub tlog_path: Option<PathBuf>,
    pub tlog_flush_interval: Duration,
    /// The tlog's timestamps: the wall clock but for flights on a virtual clock.
    pub tlog_clock: TlogClock,
    /// Events beyond this many unread are dropped (and counted).
    pub event_capacity: usize,
    /// Answer the autopilot's terrain requests with the home's height: the
    /// operator declared the ground flat (`mission.terrain = "flat"`).
    pub flat_terrain: bool,
    /// The vehicle and its UDP address, learned once and kept by every
    /// link opened with a clone of this configuration.
    pub lock: VehicleLock,
    /// MAVLink 2 signing: every frame out signed, only validly signed
    /// frames taken (`signing`).
    pub signing: Option<SigningSetup>,
}

impl Default for LinkConfig {
    /// The daemon's `[link]` defaults (`mxd_core::config::LinkSection`),
    /// and the protocol's for everything `[link]` does not set.
    fn default() -> LinkConfig {
        LinkConfig::from_section(&mxd_core::config::LinkSection::default())
    }
}

impl LinkConfig {
    /// The link as a daemon's `[link]` section configures it; the rest
    /// (stream set, mission and parameter timing) is the protocol's.
    pub fn from_section(section: &mxd_core::config::LinkSection) -> LinkConfig {
        LinkConfig {
            default_system_id: section.system_id.unwrap_or(1),
            fixed_system_id: section.system_id.is_some(),
            component_id: section.component_id,
            heartbeat_interval: Duration::from_secs(1),
            heartbeat_timeout: section.heartbeat_timeout,
            command: CommandConfig {
                ack_timeout: section.command_ack_timeout,
                attempts: u8::try_from(section.command_attempts).unwrap_or(u8::MAX),
                ..CommandConfig::default()
            },
            mission: MissionConfig::default(),
            param: ParamConfig::default(),
            streams: default_streams(),
            stream_config: StreamConfig::default(),
            reconnect: ReconnectConfig::default(),
            tlog_path: None,
            tlog_flush_interval: Duration::from_secs(1),
            tlog_clock: TlogClock::Wall,
            event_capacity: 1024,
            flat_terrain: false,
            lock: VehicleLock::default(),
            signing: section
                .signing_key_file
                .as_ref()
                .map(|key_file| SigningSetup {
                    key_file: key_file.clone(),
                    timestamp_file: section.signing_timestamp_file(key_file),
                }),
        }
        .with_position_rate_hz(section.position_rate_hz)
    }
}

#[derive(Debug, thiserror::Error)]
pub enum LinkError {
    #[error("opening {spec}: {source}")]
    Open {
        spec: String,
        source: std::io::Error,
    },
    #[error("creating tlog {path}: {source}")]
    Tlog {
        path: PathBuf,
        source: std::io::Error,
    },
    #[error(transparent)]
    Signing(#[from] SigningError),
    #[error("no vehicle on the link yet")]
    NoVehicle,
    #[error("the link's receive loop has stopped")]
    Closed,
}

/// How many times a read that the vehicle denies while busy is asked
/// again, a second apart: past ArduPilot's 8 s transfer timeout.
const IDENTIFY_BUSY_RETRIES: u32 = 12;

/// Counters for both directions.
#[derive(Copy, Clone, Debug, Default, PartialEq, Eq)]
pub struct LinkStats {
    pub rx: FrameCounters,
    pub tx_frames: u64,
    /// Frames that could not be sent (no peer yet, disconnected, full).
    pub tx_failed: u64,
    pub events_dropped: u64,
    pub connects: u64,
    pub disconnects: u64,
    pub tlog_frames: u64,
    pub tlog_errors: u64,
    /// Frames received, and frames missing by their senders' sequence
    /// numbers: the link's loss on the way in, as an estimate of it both
    /// ways (upload timeouts grow with it).
    pub rx_seq_seen: u64,
    pub rx_seq_lost: u64,
    /// Datagrams from another address than the pinned UDP peer.
    pub rx_refused_datagrams: u64,
    /// Autopilot heartbeats from another vehicle than the locked one.
    pub impostor_heartbeats: u64,
    /// With signing on: frames refused unsigned (MAVLink 1 included), with
    /// a wrong signature, or replayed (a timestamp already used).
    pub rx_unsigned_refused: u64,
    pub rx_bad_signature: u64,
    pub rx_replayed: u64,
}

impl LinkStats {
    /// The share of frames lost on the way in between `earlier` and these
    /// counts; `None` with too few frames to tell.
    pub fn loss_since(&self, earlier: &LinkStats) -> Option<f64> {
        let seen = self.rx_seq_seen.saturating_sub(earlier.rx_seq_seen);
        let lost = self.rx_seq_lost.saturating_sub(earlier.rx_seq_lost);
        let total = seen + lost;
        (total >= MIN_FRAMES_FOR_LOSS).then(|| lost as f64 / total as f64)
    }
}

/// Frames a loss estimate needs at least.
const MIN_FRAMES_FOR_LOSS: u64 = 20;

/// Whether the vehicle is there, and who it is.
#[derive(Copy, Clone, Debug, Default, PartialEq, Eq)]
pub struct LinkState {
    pub up: bool,
    /// The last vehicle seen (kept while the link is lost).
    pub vehicle: Option<VehicleIdentity>,
}

impl LinkConfig {
    /// Sets the rate asked for GLOBAL_POSITION_INT on the ground, the stream
    /// the geofence check runs on, leaving the other streams as they are
    /// (the armed rate is never below it).
    pub fn with_position_rate_hz(mut self, rate_hz: f64) -> LinkConfig {
        use mavlink::MessageData;
        for stream in &mut self.streams {
            if stream.message_id == mavlink::dialects::ardupilotmega::GLOBAL_POSITION_INT_DATA::ID {
                stream.rate_hz = rate_hz;
                stream.armed_rate_hz = stream.armed_rate_hz.map(|hz| hz.max(rate_hz));
            }
        }
        self
    }

    /// Fits the armed GLOBAL_POSITION_INT rate to what `carrier` takes
    /// ([`armed_position_rate_hz`]); `Link::connect` applies it for its spec.
    pub fn for_carrier(mut self, carrier: Carrier) -> LinkConfig {
        use mavlink::MessageData;
        for stream in &mut self.streams {
            if stream.message_id == mavlink::dialects::ardupilotmega::GLOBAL_POSITION_INT_DATA::ID
                && let Some(hz) = &mut stream.armed_rate_hz
            {
                *hz = hz.min(armed_position_rate_hz(carrier, stream.rate_hz));
            }
        }
        self
    }
}

/// What a successful `upload_plan` put on the vehicle.
#[derive(Copy, Clone, Debug, PartialEq, Eq)]
pub struct UploadReport {
    pub mission_items: usize,
    pub fence_items: usize,
    pub rally_items: usize,
    /// The mission was downloaded back and matched.
    pub verified: bool,
}

#[derive(Clone, Debug, PartialEq, thiserror::Error)]
pub enum UploadError {
    #[error(transparent)]
    Transfer(#[from] MissionError),
    /// The read-back differs from the upload in something the vehicle stores.
    #[error("the vehicle's mission differs from the upload: {0}")]
    Mismatch(Box<StoredMismatch>),
}

pub type UploadResult = Result<UploadReport, UploadError>;

/// Events from the link; read them or they are dropped past `event_capacity`.
pub type LinkEvents = mpsc::Receiver<LinkEvent>;

enum Outgoing {
    /// A protocol exchange for the receive loop to drive.
    Drive(Box<dyn Driven>),
    /// One message with no answer.
    Send(Box<MavMessage>),
    MissionReplaced,
    Shutdown,
}

#[derive(Debug)]
struct Shared {
    origin: Instant,
    config: LinkConfig,
    telemetry: watch::Receiver<Telemetry>,
    state: watch::Receiver<LinkState>,
    home: Mutex<Option<mxd_core::position::Location>>,
    stats: Mutex<LinkStats>,
    mission_locks: [tokio::sync::Mutex<()>; 3],
    /// One parameter transaction at a time: answers carry only the name.
    param_lock: tokio::sync::Mutex<()>,
    command_locks: Mutex<HashMap<u32, Arc<tokio::sync::Mutex<()>>>>,
    on_board: Mutex<OnBoard>,
    /// Set once the receive loop has ended and closed its tlog.
    closed: watch::Sender<bool>,
}

/// The fence and rally lists this connection last uploaded and the vehicle
/// acknowledged. An in-flight patch changes only the mission items, so its
/// fences and rally points are these again: sending them once more would
/// only delay the patch's set-current (over a telemetry radio, by a second
/// or more). Forgotten when the link is lost (the vehicle may have
/// rebooted), when another vehicle answers, and before any upload or clear
/// of that list (one that fails leaves it unknown).
#[derive(Debug, Default)]
struct OnBoard {
    vehicle: Option<VehicleIdentity>,
    fence: Option<Vec<mavlink::dialects::ardupilotmega::MISSION_ITEM_INT_DATA>>,
    rally: Option<Vec<mavlink::dialects::ardupilotmega::MISSION_ITEM_INT_DATA>>,
}

impl OnBoard {
    fn list(
        &mut self,
        kind: MissionKind,
    ) -> Option<&mut Option<Vec<mavlink::dialects::ardupilotmega::MISSION_ITEM_INT_DATA>>> {
        match kind {
            MissionKind::Fence => Some(&mut self.fence),
            MissionKind::Rally => Some(&mut self.rally),
            MissionKind::Mission => None,
        }
    }
}

/// `Outgoing` behind a newtype so `Shared` can derive Debug.
struct OutgoingBox(Outgoing);

impl std::fmt::Debug for OutgoingBox {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str("Outgoing")
    }
}

impl Shared {
    fn now(&self) -> MonoTime {
        MonoTime::from_ms(self.origin.elapsed().as_millis() as u64)
    }

    fn instant(&self, t: MonoTime) -> Instant {
        self.origin + Duration::from_millis(t.as_ms())
    }
}

/// Opens links.
#[derive(Debug)]
pub struct Link;

impl Link {
    /// Opens `spec` and starts the receive loop. Must be called inside a tokio runtime.
    pub async fn connect(
        spec: &ConnectionSpec,
        config: LinkConfig,
    ) -> Result<(LinkHandle, LinkEvents), LinkError> {
        let transport = Transport::open(spec, config.reconnect)
            .await
            .map_err(|source| LinkError::Open {
                spec: spec.to_string(),
                source,
            })?;
        Link::start(transport, config.for_carrier(Carrier::of(spec)))
    }

    /// Starts the receive loop on an in-memory transport (tests, simulations).
    pub fn connect_memory(
        link: MemoryTransport,
        config: LinkConfig,
    ) -> Result<(LinkHandle, LinkEvents), LinkError> {
        Link::start(Transport::memory(link), config)
    }

    /// Starts the receive loop on an already open transport.
    pub fn start(
        transport: Transport,
        config: LinkConfig,
    ) -> Result<(LinkHandle, LinkEvents), LinkError> {
        let tlog = match &config.tlog_path {
            Some(path) => Some(
                TlogWriter::create(path, config.tlog_flush_interval).map_err(|source| {
                    LinkError::Tlog {
                        path: path.clone(),
                        source,
                    }
                })?,
            ),
            None => None,
        };
        let signer = config.signing.as_ref().map(Signer::open).transpose()?;
        let (out_tx, out_rx) = mpsc::channel(256);
        let (events_tx, events_rx) = mpsc::channel(config.event_capacity.max(1));
        let (telemetry_tx, telemetry_rx) = watch::channel(Telemetry::default());
        let (state_tx, state_rx) = watch::channel(LinkState::default());
        let shared = Arc::new(Shared {
            origin: Instant::now(),
            config: config.clone(),
            telemetry: telemetry_rx,
            state: state_rx,
            home: Mutex::new(None),
            stats: Mutex::new(LinkStats::default()),
            mission_locks: Default::default(),
            param_lock: Default::default(),
            command_locks: Mutex::new(HashMap::new()),
            on_board: Mutex::new(OnBoard::default()),
            closed: watch::channel(false).0,
        });
        let io = IoLoop {
            shared: Arc::clone(&shared),
            transport,
            parser: FrameParser::new(),
            encoder: FrameEncoder::new(),
            monitor: {
                let m = LinkMonitor::new(config.heartbeat_timeout, config.default_system_id)
                    .with_lock(config.lock.clone());
                if config.fixed_system_id {
                    m.with_fixed_system_id()
                } else {
                    m
                }
            },
            folder: TelemetryFolder::new(),
            streams: StreamRequester::new(config.streams.clone(), config.stream_config),
            tlog,
            tlog_stamp: TlogStamp::start(config.tlog_clock),
            events: events_tx,
            active: Vec::new(),
            last_seq: HashMap::new(),
            refused_said: std::collections::HashSet::new(),
            signer,
            telemetry: telemetry_tx,
            state: state_tx,
        };
        let mut io = io;
        if let Some(addr) = config.lock.udp_peer() {
            io.transport.pin_udp_peer(addr);
        }
        tokio::spawn(io.run(out_rx));
        Ok((
            LinkHandle {
                shared,
                out: out_tx,
            },
            events_rx,
        ))
    }
}

struct IoLoop {
    shared: Arc<Shared>,
    transport: Transport,
    parser: FrameParser,
    encoder: FrameEncoder,
    monitor: LinkMonitor,
    folder: TelemetryFolder,
    streams: StreamRequester,
    tlog: Option<TlogWriter>,
    tlog_stamp: TlogStamp,
    events: mpsc::Sender<LinkEvent>,
    /// Protocol exchanges in progress, fed every message in arrival order.
    active: Vec<Box<dyn Driven>>,
    /// The last sequence number from each (system, component): gaps count
    /// as frames lost.
    last_seq: HashMap<(u32, u8), u8>,
    /// Sources already reported as refused (each is said once).
    refused_said: std::collections::HashSet<String>,
    signer: Option<Signer>,
    telemetry: watch::Sender<Telemetry>,
    state: watch::Sender<LinkState>,
}

impl IoLoop {
    async fn run(mut self, mut out_rx: mpsc::Receiver<OutgoingBox>) {
        let mut buf = vec![0u8; 64 * 1024];
        let mut next_heartbeat = self.shared.now();
        loop {
            self.active.retain(|a| !a.abandoned());
            let now = self.shared.now();
            let mut wake = next_heartbeat;
            for t in [self.monitor.deadline(), self.streams.deadline()]
                .into_iter()
                .flatten()
                .chain(self.active.iter().map(|a| a.deadline()))
            {
                wake = wake.min(t);
            }
            let wake_at = self.shared.instant(wake.max(now));
            // In this order, not at random, so a flight on a virtual clock
            // replays: what arrived first, then what we send, then the timers
            // (tokio's task budget keeps a flood from starving the last two).
            tokio::select! {
                biased;
                got = self.transport.recv(&mut buf) => self.on_received(got, &buf).await,
                out = out_rx.recv() => match out {
                    Some(OutgoingBox(Outgoing::Drive(mut d))) => {
                        let first = d.start(self.shared.now());
                        self.send(&first).await;
                        self.active.push(d);
                    }
                    Some(OutgoingBox(Outgoing::Send(m))) => self.send(&m).await,
                    Some(OutgoingBox(Outgoing::MissionReplaced)) => self.folder.on_mission_replaced(),
                    Some(OutgoingBox(Outgoing::Shutdown)) | None => break,
                },
                _ = tokio::time::sleep_until(wake_at) => {
                    let now = self.shared.now();
                    if now >= next_heartbeat {
                        self.send(&our_heartbeat()).await;
                        next_heartbeat = now + self.shared.config.heartbeat_interval;
                        if let Some(signer) = &mut self.signer
                            && let Err(e) = signer.save_received(false)
                        {
                            tracing::warn!("saving the signing timestamps: {e}");
                        }
                    }
                    if let Some(LinkTransition::Lost) = self.monitor.tick(now) {
                        tracing::warn!("autopilot heartbeat lost");
                        self.streams.on_link_lost();
                        self.state.send_modify(|s| s.up = false);
                        *self.shared.on_board.lock().expect("on-board lists") =
                            OnBoard::default();
                        self.emit(LinkEvent::Lost);
                    }
                    for cmd in self.streams.tick(now) {
                        self.send_command(cmd).await;
                    }
                    let mut replies = Vec::new();
                    let telemetry = self.folder.telemetry();
                    for a in &mut self.active {
                        if a.deadline() <= now {
                            replies.extend(a.on_timeout(now, telemetry));
                        }
                    }
                    self.active.retain(|a| !a.finished());
                    for m in replies {
                        self.send(&m).await;
                    }
                }
            }
        }
        if let Some(signer) = &mut self.signer
            && let Err(e) = signer.save_received(true)
        {
            tracing::warn!("saving the signing timestamps: {e}");
        }
        if let Some(tlog) = self.tlog.take()
            && let Err(e) = tlog.close()
        {
            tracing::warn!("closing tlog: {e}");
        }
        self.shared.closed.send_replace(true);
    }

    /// A gap of under half the sequence space is frames lost; a larger one
    /// is a reordering or the sender's restart and counts nothing.
    fn count_sequence(&mut self, system: u32, component: u8, seq: u8) {
        let last = self.last_seq.insert((system, component), seq);
        let gap = last.map_or(0, |l| seq.wrapping_sub(l).wrapping_sub(1));
        let mut stats = self.stats();
        stats.rx_seq_seen += 1;
        if gap < 128 {
            stats.rx_seq_lost += u64::from(gap);
        }
    }

    fn stats(&self) -> std::sync::MutexGuard<'_, LinkStats> {
        self.shared.stats.lock().unwrap_or_else(|p| p.into_inner())
    }

    fn emit(&self, event: LinkEvent) {
        if self.events.try_send(event).is_err() {
            self.stats().events_dropped += 1;
        }
    }

    fn log_frame(&mut self, frame: &[u8]) {
        let Some(tlog) = &mut self.tlog else { return };
        let ok = tlog.write_frame(self.tlog_stamp.now_us(), frame).is_ok();
        let mut stats = self.shared.stats.lock().unwrap_or_else(|p| p.into_inner());
        if ok {
            stats.tlog_frames += 1
        } else {
            stats.tlog_errors += 1
        }
    }

    async fn send(&mut self, msg: &MavMessage) {
        let sysid = self.monitor.our_system_id();
        let mut bytes = self
            .encoder
            .encode(sysid, self.shared.config.component_id, msg)
            .to_vec();
        if let Some(signer) = &mut self.signer {
            match signer.sign(&bytes, timestamp_now()) {
                Ok(signed) => bytes = signed,
                Err(e) => {
                    // Never unsigned, never with a timestamp a restart could reuse.
                    tracing::error!("not sending {}: {e}", msg.message_name());
                    self.stats().tx_failed += 1;
                    return;
                }
            }
        }
        let ok = self.transport.send(&bytes).await;
        self.log_frame(&bytes);
        let mut stats = self.stats();
        if ok {
            stats.tx_frames += 1
        } else {
            stats.tx_failed += 1
        }
    }

    async fn send_command(&mut self, cmd: crate::command::OutgoingCommand) {
        let Some(v) = self.monitor.vehicle() else {
            return;
        };
        self.send(&cmd.to_message(v.system_id, v.component_id, 0))
            .await;
    }

    async fn on_received(&mut self, got: Received, buf: &[u8]) {
        let (n, datagram) = match got {
            Received::Bytes { n, datagram } => (n, datagram),
            Received::Connected => {
                self.stats().connects += 1;
                return;
            }
            Received::Disconnected => {
                self.stats().disconnects += 1;
                return;
            }
            Received::Refused { from } => {
                self.stats().rx_refused_datagrams += 1;
                let pinned = self.transport.udp_peer();
                self.refuse(
                    format!("udp {from}"),
                    format!(
                        "a datagram from {from}: the autopilot link is pinned to {} since the \
                         autopilot's first heartbeat (to move it, configure `udpout:{from}`)",
                        pinned.map_or_else(|| "?".to_string(), |p| p.to_string())
                    ),
                );
                return;
            }
        };
        self.parser.push(&buf[..n]);
        let mut messages = Vec::new();
        let mut raws: Vec<Vec<u8>> = Vec::new();
        let mut refusals = Vec::new();
        while let Some(frame) = self.parser.next_frame() {
            if let (Some(signer), Ok((header, _))) = (&mut self.signer, &frame.result)
                && let Err(refusal) = signer.check(frame.raw)
            {
                refusals.push((*header, refusal));
                continue;
            }
            if self.tlog.is_some() {
                raws.push(frame.raw.to_vec());
            }
            if let Ok(hm) = frame.result {
                messages.push(hm);
            }
        }
        if datagram {
            self.parser.end_of_datagram();
        }
        for raw in raws {
            self.log_frame(&raw);
        }
        self.stats().rx = self.parser.counters();
        for (header, refusal) in refusals {
            self.on_refused_frame(&header, refusal);
        }
        if self.signer.is_some() && messages.iter().any(|(h, _)| self.is_the_autopilot(h)) {
            self.set_signing(mxd_core::telemetry::LinkSigning::Signed);
        }
        for (header, _) in &messages {
            self.count_sequence(header.system_id, header.component_id, header.sequence);
        }
        for (header, msg) in messages {
            // Protocol answers first: the vehicle is waiting for them.
            let now = self.shared.now();
            let mut replies = Vec::new();
            for a in &mut self.active {
                replies.extend(a.on_message(&header, &msg, now));
            }
            if !replies.is_empty() {
                self.active.retain(|a| !a.finished());
            }
            for m in replies {
                self.send(&m).await;
            }
            if self.shared.config.flat_terrain
                && let MavMessage::TERRAIN_REQUEST(request) = &msg
                && let Some(height) = self.folder.home_amsl_m()
            {
                for m in crate::terrain::flat_answers(request, height) {
                    self.send(&m).await;
                }
            }
            for cmd in self.on_message(header, msg) {
                self.send_command(cmd).await;
            }
        }
    }

    /// Whether a frame's header is the autopilot's (the locked vehicle's, or
    /// any autopilot component before one is known).
    fn is_the_autopilot(&self, header: &MavHeader) -> bool {
        header.component_id == crate::identity::AUTOPILOT_COMPONENT_ID
            && self
                .monitor
                .vehicle()
                .is_none_or(|v| header.system_id == u32::from(v.system_id))
    }

    fn set_signing(&mut self, signing: mxd_core::telemetry::LinkSigning) {
        if self.folder.set_signing(signing) {
            self.telemetry.send_replace(self.folder.telemetry().clone());
        }
    }

    fn on_refused_frame(&mut self, header: &MavHeader, refusal: Refusal) {
        let who = format!(
            "system {} component {}",
            header.system_id, header.component_id
        );
        let autopilot = self.is_the_autopilot(header);
        let what = match refusal {
            Refusal::Unsigned => {
                self.stats().rx_unsigned_refused += 1;
                if autopilot {
                    self.set_signing(mxd_core::telemetry::LinkSigning::AutopilotUnsigned);
                    format!(
                        "unsigned frames from the autopilot ({who}): link signing is on, so \
                         nothing it sends is taken. Set mxd's key on the autopilot \
                         (SETUP_SIGNING: Mission Planner, MAVProxy `signing setup`, ArduPilot \
                         only; PX4 does not sign) or remove link.signing_key_file"
                    )
                } else {
                    format!("unsigned frames from {who} (link signing is on)")
                }
            }
            Refusal::BadSignature => {
                self.stats().rx_bad_signature += 1;
                format!("frames from {who} with a wrong signature (another key, or forged)")
            }
            Refusal::Replayed => {
                self.stats().rx_replayed += 1;
                format!("frames from {who} with a signing timestamp already used (a replay)")
            }
        };
        self.refuse(format!("{refusal:?} {who}"), what);
    }

    /// Says once per source that something claiming to be the autopilot was refused.
    fn refuse(&mut self, source: String, what: String) {
        if self.refused_said.len() < 64 && self.refused_said.insert(source) {
            tracing::warn!("autopilot link: refused {what}");
            self.emit(LinkEvent::Refused { what });
        }
    }

    /// Folds one message; returns stream requests to send.
    fn on_message(
        &mut self,
        header: MavHeader,
        msg: MavMessage,
    ) -> Vec<crate::command::OutgoingCommand> {
        let now = self.shared.now();
        let mut requests = Vec::new();
        let transition = match &msg {
            MavMessage::HEARTBEAT(hb) => self.monitor.on_heartbeat(&header, hb, now),
            _ => None,
        };
        if let Some(LinkTransition::Impostor(other)) = transition {
            self.stats().impostor_heartbeats += 1;
            let locked = self.monitor.vehicle();
            self.refuse(
                format!("vehicle {other:?}"),
                format!(
                    "a heartbeat from {other:?}: the vehicle is {locked:?} for this daemon's life"
                ),
            );
        }
        if let Some(LinkTransition::Up(v)) = transition {
            if let Some(from) = self.transport.udp_peer() {
                let pinned = self.shared.config.lock.pin_udp_peer(from);
                self.transport.pin_udp_peer(pinned);
            }
            tracing::info!(
                sysid = v.system_id,
                "autopilot {:?} {:?} link up",
                v.autopilot,
                v.vehicle
            );
            self.folder.set_vehicle(Some(v));
            self.state.send_replace(LinkState {
                up: true,
                vehicle: Some(v),
            });
            self.emit(LinkEvent::Up {
                autopilot: v.autopilot,
                vehicle: v.vehicle,
                sysid: v.system_id,
            });
            requests = self.streams.on_link_up(now, v.autopilot);
        }
        if let Some(v) = self.monitor.vehicle()
            && header.system_id == u32::from(v.system_id)
        {
            self.streams.on_message(msg.message_id(), now);
        }
        let (changed, event) = self.folder.on_message(&header, &msg);
        if changed {
            self.telemetry.send_replace(self.folder.telemetry().clone());
            requests.extend(self.streams.on_armed(self.folder.telemetry().armed));
        }
        if matches!(msg, MavMessage::HOME_POSITION(_)) {
            *self.shared.home.lock().unwrap_or_else(|p| p.into_inner()) = self.folder.home();
        }
        if let Some(e) = event {
            self.emit(e);
        }
        requests
    }
}

/// A protocol state machine the handle can drive.
trait Transaction {
    type Output;
    fn start(&mut self, now: MonoTime) -> MavMessage;
    fn deadline(&self) -> MonoTime;
    fn on_message(
        &mut self,
        header: &MavHeader,
        msg: &MavMessage,
        now: MonoTime,
    ) -> Step<Self::Output>;
    fn on_timeout(&mut self, now: MonoTime, telemetry: &Telemetry) -> Step<Self::Output>;
}

/// A transaction with the caller's reply port, as the receive loop holds it.
trait Driven: Send {
    fn start(&mut self, now: MonoTime) -> MavMessage;
    fn deadline(&self) -> MonoTime;
    /// The messages to send, if any.
    fn on_message(
        &mut self,
        header: &MavHeader,
        msg: &MavMessage,
        now: MonoTime,
    ) -> Vec<MavMessage>;
    fn on_timeout(&mut self, now: MonoTime, telemetry: &Telemetry) -> Vec<MavMessage>;
    fn finished(&self) -> bool;
    /// The caller stopped waiting (its future was dropped).
    fn abandoned(&self) -> bool;
}

struct Active<T: Transaction> {
    tx: T,
    reply: Option<oneshot::Sender<T::Output>>,
}

impl<T: Transaction> Active<T> {
    fn apply(&mut self, step: Step<T::Output>) -> Vec<MavMessage> {
        match step {
            Step::Wait => Vec::new(),
            Step::Send(m) => vec![m],
            Step::SendAll(ms) => ms,
            Step::SendAndFinish(m, out) => {
                self.finish(out);
                vec![m]
            }
            Step::Finish(out) => {
                self.finish(out);
                Vec::new()
            }
        }
    }

    fn finish(&mut self, out: T::Output) {
        if let Some(reply) = self.reply.take() {
            let _ = reply.send(out);
        }
    }
}

impl<T> Driven for Active<T>
where
    T: Transaction + Send,
    T::Output: Send,
{
    fn start(&mut self, now: MonoTime) -> MavMessage {
        self.tx.start(now)
    }
    fn deadline(&self) -> MonoTime {
        self.tx.deadline()
    }
    fn on_message(
        &mut self,
        header: &MavHeader,
        msg: &MavMessage,
        now: MonoTime,
    ) -> Vec<MavMessage> {
        if self.finished() {
            return Vec::new();
        }
        let step = self.tx.on_message(header, msg, now);
        self.apply(step)
    }
    fn on_timeout(&mut self, now: MonoTime, telemetry: &Telemetry) -> Vec<MavMessage> {
        if self.finished() {
            return Vec::new();
        }
        let step = self.tx.on_timeout(now, telemetry);
        self.apply(step)
    }
    fn finished(&self) -> bool {
        self.reply.is_none()
    }
    fn abandoned(&self) -> bool {
        self.reply.as_ref().is_some_and(|r| r.is_closed())
    }
}

macro_rules! mission_transaction {
    ($t:ty, $out:ty) => {
        impl Transaction for $t {
            type Output = $out;
            fn start(&mut self, now: MonoTime) -> MavMessage {
                <$t>::start(self, now)
            }
            fn deadline(&self) -> MonoTime {
                <$t>::deadline(self)
            }
            fn on_message(
                &mut self,
                header: &MavHeader,
                msg: &MavMessage,
                now: MonoTime,
            ) -> Step<$out> {
                <$t>::on_message(self, header, msg, now)
            }
            fn on_timeout(&mut self, now: MonoTime, _telemetry: &Telemetry) -> Step<$out> {
                <$t>::on_timeout(self, now)
            }
        }
    };
}

mission_transaction!(Upload, Result<(), MissionError>);
mission_transaction!(
    Download,
    Result<Vec<mavlink::dialects::ardupilotmega::MISSION_ITEM_INT_DATA>, MissionError>
);
mission_transaction!(Clear, Result<(), MissionError>);
mission_transaction!(ParamRead, Result<ParamValue, ParamError>);
mission_transaction!(ParamWrite, Result<ParamValue, ParamError>);

impl Transaction for CommandTransaction {
    type Output = CommandReply;
    fn start(&mut self, now: MonoTime) -> MavMessage {
        CommandTransaction::start(self, now)
    }
    fn deadline(&self) -> MonoTime {
        CommandTransaction::deadline(self)
    }
    fn on_message(
        &mut self,
        header: &MavHeader,
        msg: &MavMessage,
        now: MonoTime,
    ) -> Step<CommandReply> {
        CommandTransaction::on_message(self, header, msg, now).map_or(Step::Wait, Step::Finish)
    }
    fn on_timeout(&mut self, now: MonoTime, telemetry: &Telemetry) -> Step<CommandReply> {
        match CommandTransaction::on_timeout(self, now, telemetry) {
            TimeoutStep::Resend(m) => Step::Send(m),
            TimeoutStep::Done(r) => Step::Finish(r),
        }
    }
}

/// The cloneable API the link actor wraps.
#[derive(Clone, Debug)]
pub struct LinkHandle {
    shared: Arc<Shared>,
    /// The receive loop stops when the last handle (and so this sender) is dropped.
    out: mpsc::Sender<OutgoingBox>,
}

/// Resolves once the receive loop has ended and its tlog is closed and
/// synced; it does not keep the loop alive, so take it before the last
/// handle goes.
#[derive(Debug)]
pub struct LinkClosed(watch::Receiver<bool>);

impl LinkClosed {
    /// Whether the loop closed within `bound`.
    pub async fn wait(mut self, bound: Duration) -> bool {
        tokio::time::timeout(bound, self.0.wait_for(|closed| *closed))
            .await
            .is_ok_and(|r| r.is_ok())
    }
}

impl LinkHandle {
    /// A signal for the end of the receive loop (see [`LinkClosed`]).
    pub fn closed(&self) -> LinkClosed {
        LinkClosed(self.shared.closed.subscribe())
    }

    /// Runs one transaction in the receive loop; `None` if the loop has stopped.
    async fn run<T>(&self, tx: T) -> Option<T::Output>
    where
        T: Transaction + Send + 'static,
        T::Output: Send + 'static,
    {
        let (reply, outcome) = oneshot::channel();
        let active = Active {
            tx,
            reply: Some(reply),
        };
        self.out
            .send(OutgoingBox(Outgoing::Drive(Box::new(active))))
            .await
            .ok()?;
        outcome.await.ok()
    }

    fn peers(&self, vehicle: VehicleIdentity) -> Endpoints {
        let our_system = if self.shared.config.fixed_system_id {
            self.shared.config.default_system_id
        } else {
            vehicle.system_id
        };
        Endpoints::new(
            (vehicle.system_id, vehicle.component_id),
            (our_system, self.shared.config.component_id),
        )
    }

    fn vehicle(&self) -> Option<VehicleIdentity> {
        self.shared.state.borrow().vehicle
    }

    fn command_context(&self, vehicle: VehicleIdentity) -> CommandContext {
        let telemetry = self.shared.telemetry.borrow();
        let home = *self.shared.home.lock().unwrap_or_else(|p| p.into_inner());
        CommandContext {
            vehicle,
            home_amsl_m: home
                .map(|h| h.alt_m)
                .or_else(|| telemetry.position.map(|p| p.alt_amsl_m - p.alt_rel_m)),
        }
    }

    async fn command_once(&self, intent: Intent, vehicle: VehicleIdentity) -> CommandReply {
        let out = match plan_command(intent, &self.command_context(vehicle)) {
            Ok(out) => out,
            Err(reason) => return CommandReply::NotSent(reason),
        };
        let lock = {
            let mut locks = self
                .shared
                .command_locks
                .lock()
                .unwrap_or_else(|p| p.into_inner());
            Arc::clone(locks.entry(out.command() as u32).or_default())
        };
        let _guard = lock.lock().await;
        let tx = CommandTransaction::new(out, self.peers(vehicle), self.shared.config.command)
            .expecting(Effect::of(&intent));
        self.run(tx)
            .await
            .unwrap_or(CommandReply::NotSent(NotSentReason::LinkClosed))
    }

    /// Sends one command and waits for its final ACK (with resends and, on
    /// PX4, bounded retries of a mission start refused right after an upload).
    pub async fn command(&self, intent: Intent) -> CommandReply {
        let Some(vehicle) = self.vehicle() else {
            return CommandReply::NotSent(NotSentReason::NoVehicle);
        };
        let mut retries = 0;
        loop {
            let result = self.command_once(intent, vehicle).await;
            match retry_after_denial(
                intent,
                vehicle.autopilot,
                &result,
                retries,
                &self.shared.config.command,
            ) {
                Some(wait) => {
                    tracing::info!("{intent:?} refused ({result:?}); retrying in {wait:?}");
                    tokio::time::sleep(wait).await;
                    retries += 1;
                }
                None => return result,
            }
        }
    }

    /// MAV_CMD_DO_SET_MISSION_CURRENT for a plan index (home offset applied).
    pub async fn set_current(&self, plan_index: u16) -> CommandReply {
        self.command(Intent::SetCurrent { plan_index }).await
    }

    async fn upload_list(
        &self,
        kind: MissionKind,
        items: Vec<mavlink::dialects::ardupilotmega::MISSION_ITEM_INT_DATA>,
        vehicle: VehicleIdentity,
    ) -> Result<(), MissionError> {
        let cfg = self.shared.config.mission;
        let _guard = self.shared.mission_locks[kind.index()].lock().await;
        let mut last = Err(MissionError::TimedOut {
            kind,
            stage: crate::mission::MissionStage::Count,
        });
        for attempt in 0..cfg.upload_attempts.max(1) {
            let up = Upload::new(kind, items.clone(), self.peers(vehicle), cfg)?;
            last = self.run(up).await.unwrap_or(Err(MissionError::LinkClosed));
            // What loss can cause is worth a fresh attempt; a typed refusal is not.
            let transient = matches!(
                &last,
                Err(MissionError::TimedOut { .. })
                    | Err(MissionError::Nack {
                        code: crate::mission::MissionAckError::OperationCancelled,
                        ..
                    })
            );
            if !transient {
                break;
            }
            tracing::warn!("{kind:?} upload attempt {} failed: {last:?}", attempt + 1);
        }
        last
    }

    /// Uploads only the mission list (no verification). Never clears first, so it is safe in AUTO.
    pub async fn upload_mission(&self, items: &[PlanItem]) -> Result<(), MissionError> {
        self.upload_mission_wire(items).await.map(|_| ())
    }

    /// Uploads the mission list and returns it as it went on the wire: what a later
    /// verification compares with, since the home the encoding used may change meanwhile.
    async fn upload_mission_wire(
        &self,
        items: &[PlanItem],
    ) -> Result<Vec<mavlink::dialects::ardupilotmega::MISSION_ITEM_INT_DATA>, MissionError> {
        let vehicle = self.vehicle().ok_or(MissionError::NoVehicle)?;
        // PX4 has no home item and flies on to a take-off's position: before
        // its home is known, here is where the vehicle is.
        let here = self.home().or_else(|| {
            let px4 = vehicle.autopilot == mxd_core::telemetry::AutopilotKind::Px4;
            let at = self.shared.telemetry.borrow().position;
            at.filter(|_| px4).map(|p| {
                mxd_core::position::Location::new(
                    p.lat_deg,
                    p.lon_deg,
                    p.alt_amsl_m,
                    mxd_core::position::AltFrame::Amsl,
                )
            })
        });
        let wire = encode_mission(items, vehicle.autopilot, here)?;
        self.upload_list(MissionKind::Mission, wire.clone(), vehicle)
            .await?;
        let _ = self.out.send(OutgoingBox(Outgoing::MissionReplaced)).await;
        Ok(wire)
    }

    /// Uploads the mission, the fences (if any) and the rally points (if any),
    /// then downloads the mission back and compares it item by item. Fence
    /// and rally lists this connection already put on this vehicle
    /// (`OnBoard`) are not sent again.
    pub async fn upload_plan(&self, plan: &MissionPlan) -> UploadResult {
        self.upload_plan_current_first(plan, None).await
    }

    /// As [`LinkHandle::upload_plan`]; with `current_first`, that plan
    /// index is made current as soon as the vehicle has acknowledged the
    /// mission, before fences, rally and the read-back: an autopilot flies
    /// a list replaced in AUTO from its ACK on, keeping the old current
    /// seq, which now names another item. A refused set-current is only
    /// logged: the executor sets current after the upload in any case.
    pub async fn upload_plan_current_first(
        &self,
        plan: &MissionPlan,
        current_first: Option<u16>,
    ) -> UploadResult {
        self.vehicle().ok_or(MissionError::NoVehicle)?;
        let uploaded = self.upload_mission_wire(&plan.items).await?;
        if let Some(index) = current_first {
            match self.set_current(index).await {
                CommandReply::Accepted => {}
                other => tracing::warn!(
                    "set-current {index} right after the patch upload: {other:?}; \
                     the executor sets it again"
                ),
            }
        }
        let (fence_items, rally_items) = self.upload_fence_and_rally(plan).await?;
        self.verify_mission(&uploaded).await?;
        Ok(UploadReport {
            mission_items: plan.items.len(),
            fence_items,
            rally_items,
            verified: true,
        })
    }

    /// Puts `plan`'s fence and rally lists on the vehicle, not its mission:
    /// the autopilot's own fence needs its polygons before arming, while a
    /// multirotor's mission goes up after take-off. The later whole upload
    /// finds them already there. The lists' item counts.
    pub async fn upload_fence_and_rally(
        &self,
        plan: &MissionPlan,
    ) -> Result<(usize, usize), MissionError> {
        let vehicle = self.vehicle().ok_or(MissionError::NoVehicle)?;
        let fence = encode_fences(&plan.fences);
        let fence_items = fence.len();
        if !fence.is_empty() {
            self.upload_list_once(MissionKind::Fence, fence, vehicle)
                .await?;
        }
        let rally = encode_rally(&plan.rally, vehicle.autopilot)?;
        let rally_items = rally.len();
        if !rally.is_empty() {
            self.upload_list_once(MissionKind::Rally, rally, vehicle)
                .await?;
        }
        Ok((fence_items, rally_items))
    }

    /// Uploads a fence or rally list unless this connection already put
    /// exactly this list on this vehicle.
    async fn upload_list_once(
        &self,
        kind: MissionKind,
        items: Vec<mavlink::dialects::ardupilotmega::MISSION_ITEM_INT_DATA>,
        vehicle: VehicleIdentity,
    ) -> Result<(), MissionError> {
        {
            let mut on_board = self.shared.on_board.lock().expect("on-board lists");
            if on_board.vehicle != Some(vehicle) {
                *on_board = OnBoard {
                    vehicle: Some(vehicle),
                    ..OnBoard::default()
                };
            }
            if let Some(list) = on_board.list(kind) {
                if list.as_ref() == Some(&items) {
                    return Ok(());
                }
                *list = None;
            }
        }
        self.upload_list(kind, items.clone(), vehicle).await?;
        let mut on_board = self.shared.on_board.lock().expect("on-board lists");
        if on_board.vehicle == Some(vehicle)
            && let Some(list) = on_board.list(kind)
        {
            *list = Some(items);
        }
        Ok(())
    }

    /// Downloads the mission and compares it with what was uploaded, as far
    /// as this autopilot stores each field (`stored`).
    async fn verify_mission(
        &self,
        uploaded: &[mavlink::dialects::ardupilotmega::MISSION_ITEM_INT_DATA],
    ) -> UploadResult {
        let vehicle = self.vehicle().ok_or(MissionError::NoVehicle)?;
        let back = self.download_wire().await?;
        let model = StorageModel::new(vehicle.autopilot, vehicle.vehicle);
        let skip = usize::from(vehicle.mission_home_offset());
        compare_stored(model, uploaded, &back, skip)
            .map_err(|m| UploadError::Mismatch(Box::new(m)))?;
        Ok(UploadReport {
            mission_items: uploaded.len().saturating_sub(skip),
            fence_items: 0,
            rally_items: 0,
            verified: true,
        })
    }

    /// Downloads the mission once and says which of `candidates` it is
    /// (the first that matches as this autopilot stores each field), or
    /// when none, the list itself: a restarted executor's way to tell
    /// which plan it adopts.
    pub async fn identify_mission(
        &self,
        candidates: &[&MissionPlan],
    ) -> Result<Identified, MissionError> {
        let vehicle = self.vehicle().ok_or(MissionError::NoVehicle)?;
        // A vehicle still receiving a list from a ground station that died
        // mid-upload (ours, before the restart) denies the read until its
        // transfer times out (ArduPilot: 8 s without an item).
        let mut busy = 0;
        let back = loop {
            match self.download_wire().await {
                Err(MissionError::Nack {
                    code: crate::mission::MissionAckError::Denied,
                    ..
                }) if busy < IDENTIFY_BUSY_RETRIES => {
                    busy += 1;
                    tracing::info!("mission read denied (a transfer in progress); again in 1 s");
                    tokio::time::sleep(Duration::from_secs(1)).await;
                }
                other => break other?,
            }
        };
        let model = StorageModel::new(vehicle.autopilot, vehicle.vehicle);
        let skip = usize::from(vehicle.mission_home_offset());
        let found = candidates.iter().position(|plan| {
            encode_mission(&plan.items, vehicle.autopilot, self.home())
                .is_ok_and(|wire| compare_stored(model, &wire, &back, skip).is_ok())
        });
        Ok(match found {
            Some(i) => Identified::Candidate(i),
            None => Identified::Other(Box::new(MissionPlan {
                items: decode_mission(&back, vehicle.autopilot)?,
                fences: Vec::new(),
                rally: Vec::new(),
            })),
        })
    }

    /// Downloads the mission as plan items (ArduPilot's home stripped).
    pub async fn download_mission(&self) -> Result<Vec<PlanItem>, MissionError> {
        let vehicle = self.vehicle().ok_or(MissionError::NoVehicle)?;
        let wire = self.download_wire().await?;
        decode_mission(&wire, vehicle.autopilot)
    }

    /// Downloads the mission list as the vehicle sends it, home included.
    pub async fn download_wire(
        &self,
    ) -> Result<Vec<mavlink::dialects::ardupilotmega::MISSION_ITEM_INT_DATA>, MissionError> {
        let vehicle = self.vehicle().ok_or(MissionError::NoVehicle)?;
        {
            let cfg = self.shared.config.mission;
            let _guard = self.shared.mission_locks[MissionKind::Mission.index()]
                .lock()
                .await;
            // A lossy link can defeat one download's per-step retries; like
            // uploads, a timed-out download starts again, a bounded number of times.
            let mut last = Err(MissionError::TimedOut {
                kind: MissionKind::Mission,
                stage: crate::mission::MissionStage::Count,
            });
            let mut cfg = cfg;
            if vehicle.autopilot == mxd_core::telemetry::AutopilotKind::Px4 {
                cfg.download_window = 1;
            }
            for attempt in 0..cfg.upload_attempts.max(1) {
                let dl = Download::new(MissionKind::Mission, self.peers(vehicle), cfg);
                last = self.run(dl).await.unwrap_or(Err(MissionError::LinkClosed));
                if !matches!(last, Err(MissionError::TimedOut { .. })) {
                    break;
                }
                tracing::warn!("mission download attempt {} failed: {last:?}", attempt + 1);
            }
            last
        }
    }

    /// MISSION_CLEAR_ALL for one list. Not for use in flight: ArduPilot refuses it in AUTO.
    pub async fn clear(&self, kind: MissionKind) -> Result<(), MissionError> {
        let vehicle = self.vehicle().ok_or(MissionError::NoVehicle)?;
        let _guard = self.shared.mission_locks[kind.index()].lock().await;
        if let Some(list) = self
            .shared
            .on_board
            .lock()
            .expect("on-board lists")
            .list(kind)
        {
            *list = None;
        }
        let clear = Clear::new(kind, self.peers(vehicle), self.shared.config.mission);
        self.run(clear)
            .await
            .unwrap_or(Err(MissionError::LinkClosed))
    }

    /// Reads one parameter from the autopilot.
    pub async fn read_param(&self, name: &ParamName) -> Result<ParamValue, ParamError> {
        let vehicle = self.vehicle().ok_or(ParamError::NoVehicle)?;
        let _guard = self.shared.param_lock.lock().await;
        let read = ParamRead::new(
            name.clone(),
            vehicle.system_id,
            vehicle.component_id,
            vehicle.autopilot,
            self.shared.config.param,
        );
        self.run(read).await.unwrap_or(Err(ParamError::LinkClosed))
    }

    /// Sets one parameter (its type read from the vehicle first) and returns
    /// the value the vehicle confirmed.
    pub async fn set_param(&self, name: &ParamName, value: f32) -> Result<ParamValue, ParamError> {
        let current = self.read_param(name).await?;
        let vehicle = self.vehicle().ok_or(ParamError::NoVehicle)?;
        let _guard = self.shared.param_lock.lock().await;
        let write = ParamWrite::new(
            name.clone(),
            value,
            current.param_type,
            vehicle.system_id,
            vehicle.component_id,
            vehicle.autopilot,
            self.shared.config.param,
        );
        self.run(write).await.unwrap_or(Err(ParamError::LinkClosed))
    }

    fn home(&self) -> Option<mxd_core::position::Location> {
        *self.shared.home.lock().unwrap_or_else(|p| p.into_inner())
    }

    pub fn telemetry(&self) -> watch::Receiver<Telemetry> {
        self.shared.telemetry.clone()
    }

    pub fn link_state(&self) -> watch::Receiver<LinkState> {
        self.shared.state.clone()
    }

    pub fn stats(&self) -> LinkStats {
        *self.shared.stats.lock().unwrap_or_else(|p| p.into_inner())
    }

    /// Sets `key` on the vehicle (SETUP_SIGNING; ArduPilot keeps it and
    /// signs every link from then on, PX4 ignores it). The protocol has no
    /// answer: the vehicle's next frames are signed, or not. Not while armed:
    /// ArduPilot refuses it then.
    pub async fn setup_signing(&self, key: &crate::signing::SigningKey) -> Result<(), LinkError> {
        use mavlink::dialects::ardupilotmega::SETUP_SIGNING_DATA;
        let vehicle = self.vehicle().ok_or(LinkError::NoVehicle)?;
        let msg = MavMessage::SETUP_SIGNING(SETUP_SIGNING_DATA {
            initial_timestamp: timestamp_now(),
            target_system: vehicle.system_id,
            target_component: vehicle.component_id,
            secret_key: *key.bytes(),
        });
        self.out
            .send(OutgoingBox(Outgoing::Send(Box::new(msg))))
            .await
            .map_err(|_| LinkError::Closed)
    }

    /// Stops the receive loop (and closes the tlog with an fsync).
    pub async fn shutdown(&self) {
        let _ = self.out.send(OutgoingBox(Outgoing::Shutdown)).await;
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn armed_position_hz(config: &LinkConfig) -> Option<f64> {
        config
            .streams
            .iter()
            .find(|s| s.message_id == 33)
            .and_then(|s| s.armed_rate_hz)
    }

    #[test]
    fn a_slow_serial_link_gets_a_lower_armed_position_rate() {
        let config = LinkConfig::default();
        assert_eq!(armed_position_hz(&config), Some(50.0));
        let slow = config.clone().for_carrier(Carrier::Serial { baud: 57_600 });
        assert_eq!(armed_position_hz(&slow), Some(36.0));
        let fast = config.for_carrier(Carrier::Serial { baud: 115_200 });
        assert_eq!(armed_position_hz(&fast), Some(50.0));
    }

    #[test]
    fn the_armed_position_rate_is_never_below_the_configured_ground_rate() {
        let config = LinkConfig::default()
            .with_position_rate_hz(20.0)
            .for_carrier(Carrier::Serial { baud: 9_600 });
        assert_eq!(armed_position_hz(&config), Some(20.0));
    }
}
