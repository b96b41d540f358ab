//! The whole daemon (`mxd::daemon::start`, the same tree `mxd run`
//! starts) against the simulated vehicle, with a scripted ground station
//! on the real operator link: the §6 rows of the supervision tree, the
//! health aggregator and the operator bridge.

use std::path::{Path, PathBuf};
use std::sync::{Arc, Mutex};
use std::time::Duration;

use mxd::daemon::{Daemon, Overrides};
use mxd_actors::executor::{ExecutorMsg, FlightNotice};
use mxd_actors::link::LinkMsg;
use mxd_actors::telemetry::TelemetryMsg;
use mxd_core::executor::{AlertKind, FlightState, LaunchPolicy, Notice, Output};
use mxd_core::intent::Intent;
use mxd_operator::client::{CounterFile, Signer};
use mxd_operator::keys::read_key_file;
use mxd_operator::{Action, OutboundEvent};
use mxd_sitl::scenario::Scenario;
use mxd_sitl::{Endpoint, SimConfig, SimHandle, Timing};
use mxd_sitl_runner::station::{Station, accepted};

use crate::util::root;

const SPEEDUP: f64 = 20.0;
const OPERATOR: &str = "sitl-operator";

/// One daemon, its simulated vehicle, and a place for its files.
pub(crate) struct Rig {
    sim: Option<SimHandle>,
    daemon: Option<Daemon>,
    dir: PathBuf,
    notices: Arc<Mutex<Vec<FlightNotice>>>,
    collector: tokio::task::JoinHandle<()>,
    /// What the safety judge needs of the daemon's configuration.
    judged: Option<(
        mxd_core::mission::Mission,
        mxd_core::safety::SafetyLimits,
        PathBuf,
    )>,
}

pub(crate) struct Setup {
    pub(crate) scenario: Scenario,
    pub(crate) launch: LaunchPolicy,
    /// `None`: the config's file (`config/map-objects.json`).
    pub(crate) map_objects: Option<PathBuf>,
    pub(crate) tweak: Box<dyn FnOnce(&mut mxd::load::Loaded) + Send>,
}

impl Default for Setup {
    fn default() -> Self {
        Setup {
            scenario: Scenario::default(),
            launch: LaunchPolicy::Operator,
            map_objects: Some(root().join("config/map-objects.json")),
            tweak: Box::new(|_| {}),
        }
    }
}

fn free_port() -> u16 {
    mxd_sitl_runner::ports::port()
}

fn scratch(test: &str) -> PathBuf {
    let dir = std::env::temp_dir()
        .join("mxd-tests")
        .join(format!("tree-{test}-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).unwrap();
    dir
}

async fn start_sim(scenario: Scenario) -> SimHandle {
    let cfg = SimConfig {
        profile: mxd_sitl::Profile::ArduCopter,
        timing: Timing::ArduPilot,
        speedup: SPEEDUP,
        seed: 8,
        home: mxd_sitl::GeoPoint::CMAC,
        scenario,
        boot_unix_us: std::time::SystemTime::now()
            .duration_since(std::time::UNIX_EPOCH)
            .unwrap()
            .as_micros() as u64,
    };
    mxd_sitl::spawn(cfg, Endpoint::UdpIn("127.0.0.1:0".parse().unwrap()))
        .await
        .expect("simulated vehicle starts")
}

impl Rig {
    pub(crate) async fn start(test: &str, setup: Setup) -> Rig {
        let dir = scratch(test);
        let sim = start_sim(setup.scenario).await;
        let mut rig = Rig {
            sim: Some(sim),
            daemon: None,
            dir,
            notices: Arc::default(),
            collector: tokio::spawn(async {}),
            judged: None,
        };
        rig.start_daemon(setup.launch, setup.map_objects, setup.tweak)
            .await;
        rig
    }

    async fn start_daemon(
        &mut self,
        launch: LaunchPolicy,
        map_objects: Option<PathBuf>,
        tweak: Box<dyn FnOnce(&mut mxd::load::Loaded) + Send>,
    ) {
        let mut loaded =
            mxd::load::load(&root().join("config/sitl-daemon.toml"), None).expect("config loads");
        loaded.config.executor.launch = launch;
        loaded.config.executor.lost_link.degraded_after = Duration::from_secs(2);
        loaded.config.executor.lost_link.lost_after = Duration::from_secs(6);
        loaded.config.health.poll = Duration::from_millis(250);
        loaded.config.health.report_deadline = Duration::from_millis(750);
        tweak(&mut loaded);
        let limits = mxd_core::safety::SafetyLimits {
            vehicle_time_scale: SPEEDUP,
            ..mxd::report::safety_limits(&loaded.config)
        };
        let mission = loaded.mission.clone();
        let sim = self.sim.as_ref().expect("sim running");
        let overrides = Overrides {
            connect: Some(format!("udpout:{}", sim.local_addr())),
            health_listen: Some("127.0.0.1:0".into()),
            // A fixed port: a restarted bridge listens where the old one did.
            operator_listen: Some(format!("127.0.0.1:{}", free_port())),
            data_dir: Some(self.dir.join("data")),
            map_objects,
            sitl: true,
            ..Overrides::default()
        };
        let mut daemon = mxd::daemon::start(loaded, overrides)
            .await
            .expect("daemon starts");
        self.judged = Some((mission, limits, daemon.flight_dir.clone()));
        let mut rx = std::mem::replace(
            &mut daemon.tree.notices,
            tokio::sync::mpsc::unbounded_channel().1,
        );
        let notices = Arc::clone(&self.notices);
        self.collector = tokio::spawn(async move {
            while let Some(n) = rx.recv().await {
                notices.lock().unwrap().push(n);
            }
        });
        self.daemon = Some(daemon);
    }

    pub(crate) fn daemon(&self) -> &Daemon {
        self.daemon.as_ref().expect("daemon running")
    }

    fn url(&self) -> String {
        self.daemon().operator_url.clone().expect("operator link")
    }

    fn signer(&self) -> Signer {
        let key = read_key_file(&mxd_sitl_runner::sitl_daemon::sitl_operator_key(&root()).unwrap())
            .unwrap();
        Signer::new(key, OPERATOR, CounterFile::new(self.dir.join("counter")))
    }

    /// A key the daemon does not know, claiming to be the same operator.
    fn forger(&self) -> Signer {
        let key = ed25519_dalek::SigningKey::from_bytes(&[0x66; 32]);
        Signer::new(
            key,
            OPERATOR,
            CounterFile::new(self.dir.join("forged-counter")),
        )
    }

    pub(crate) async fn station(&self) -> Station {
        Station::connect(&self.url(), self.signer())
            .await
            .expect("ground station connects")
    }

    pub(crate) fn notices(&self) -> Vec<FlightNotice> {
        self.notices.lock().unwrap().clone()
    }

    pub(crate) fn alerts(&self, kind: AlertKind) -> Vec<String> {
        self.notices()
            .into_iter()
            .filter_map(|n| match n.output {
                Output::Notice(Notice::Alert(a)) if a.kind == kind => Some(a.message),
                _ => None,
            })
            .collect()
    }

    pub(crate) fn intents(&self) -> Vec<Intent> {
        self.notices()
            .into_iter()
            .filter_map(|n| n.output.intent().cloned())
            .collect()
    }

    pub(crate) fn states(&self) -> Vec<FlightState> {
        self.notices()
            .into_iter()
            .filter_map(|n| match n.output {
                Output::Notice(Notice::StateChanged { to, .. }) => Some(to),
                _ => None,
            })
            .collect()
    }

    async fn executor_state(&self) -> FlightState {
        let e = self
            .daemon()
            .tree
            .peers
            .executor()
            .expect("executor running");
        ractor::call_t!(e, ExecutorMsg::State, 2_000).expect("executor answers")
    }

    async fn health_json(&self) -> (u16, serde_json::Value) {
        let addr = self
            .daemon()
            .tree
            .peers
            .health_addr()
            .expect("health served");
        http_get(addr, "/health").await
    }

    pub(crate) async fn stop(mut self) -> PathBuf {
        if let Some(d) = self.daemon.take() {
            d.tree.stop().await;
        }
        if let Some(sim) = self.sim.take() {
            let _ = sim.stop().await;
        }
        self.collector.abort();
        self.assert_safe();
        self.dir.clone()
    }

    /// The safety judge over every tlog the daemon wrote (one per start)
    /// and the executor's notices across restarts: each rule held or not
    /// put to the test.
    fn assert_safe(&self) {
        let Some((mission, limits, flight_dir)) = &self.judged else {
            return;
        };
        let executor: Vec<Output> = self.notices().into_iter().map(|n| n.output).collect();
        let verdicts = mxd::report::judge_daemon_flight(
            flight_dir,
            &mxd::report::SafetyInputs {
                mission,
                limits: limits.clone(),
                executor: &executor,
            },
        )
        .expect("the daemon's tlogs read");
        let broken = mxd_core::safety::broken(&verdicts, &[]);
        assert!(
            broken.is_empty(),
            "the daemon's flight broke safety rules:\n  {}\n(flight folder {})",
            broken.join("\n  "),
            flight_dir.display()
        );
    }
}

/// A plain HTTP/1.1 GET on loopback; status and JSON (or text as a string).
async fn http_get(addr: std::net::SocketAddr, path: &str) -> (u16, serde_json::Value) {
    use tokio::io::{AsyncReadExt, AsyncWriteExt};
    let mut s = tokio::net::TcpStream::connect(addr).await.unwrap();
    s.write_all(format!("GET {path} HTTP/1.1\r\nHost: x\r\nConnection: close\r\n\r\n").as_bytes())
        .await
        .unwrap();
    let mut buf = String::new();
    s.read_to_string(&mut buf).await.unwrap();
    let status: u16 = buf[9..12].parse().unwrap();
    let body = buf.split_once("\r\n\r\n").map_or("", |(_, b)| b);
    let value = serde_json::from_str(body).unwrap_or(serde_json::Value::String(body.into()));
    (status, value)
}

fn component_color(health: &serde_json::Value, component: &str) -> String {
    health["health"]["components"]
        .as_array()
        .unwrap()
        .iter()
        .find(|c| c["component"] == component)
        .map(|c| c["color"].as_str().unwrap().to_string())
        .unwrap_or_default()
}

fn audit_lines(path: &Path) -> Vec<serde_json::Value> {
    std::fs::read_to_string(path)
        .unwrap_or_default()
        .lines()
        .filter_map(|l| serde_json::from_str(l).ok())
        .collect()
}

pub(crate) const FLIGHT: Duration = Duration::from_secs(90);

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn signed_launch_flies_the_mission_through_an_operator_link_outage_and_no_event_is_lost() {
    let rig = Rig::start("launch", Setup::default()).await;
    let station = rig.station().await;
    station
        .wait_state("BIT_OK", Duration::from_secs(60))
        .await
        .unwrap();

    // A forged launch (a key the daemon does not hold) is refused by the
    // bridge, audited, and nothing moves.
    let launch = station.launch_action().await.unwrap();
    let forged = rig.forger().sign(launch.clone(), "forged").unwrap();
    let r = station.send(forged).await.unwrap();
    assert!(!accepted(&r), "{r:?}");
    assert_eq!(r.code.as_deref(), Some("bad_signature"), "{r:?}");
    // The right key, signed for another vehicle (a capture off its link):
    // refused by the bridge.
    let elsewhere = rig
        .signer()
        .with_vehicle("another-drone")
        .sign(launch, "read off another drone's link")
        .unwrap();
    let r = station.send(elsewhere).await.unwrap();
    assert_eq!(r.code.as_deref(), Some("wrong_vehicle"), "{r:?}");
    // The right key and vehicle, signed for another mission: refused.
    let other_mission = Action::Launch {
        mission_sha256: "0".repeat(64),
    };
    let r = station
        .command(other_mission, "another plan")
        .await
        .unwrap();
    assert!(!accepted(&r), "{r:?}");
    assert!(r.reason.contains("this vehicle flies"), "{r:?}");
    tokio::time::sleep(Duration::from_millis(500)).await;
    assert_eq!(rig.executor_state().await, FlightState::BitOk);
    assert!(!rig.intents().contains(&Intent::Arm));

    let r = station.launch("e2e").await.unwrap();
    assert!(accepted(&r), "{r:?}");
    station
        .wait_state("FLY_MISSION", Duration::from_secs(60))
        .await
        .unwrap();

    // Silent longer than degraded_after (2 s), shorter than lost_after (6 s).
    let before = station.log.lock().unwrap().events.len();
    station.outage(Duration::from_secs(4)).await.unwrap();
    station
        .wait_state("DONE", FLIGHT)
        .await
        .unwrap_or_else(|e| panic!("{e}; states {:?}", rig.states()));
    assert!(
        rig.alerts(AlertKind::OperatorLink)
            .iter()
            .any(|m| m.to_lowercase().contains("degraded")),
        "{:?}",
        rig.alerts(AlertKind::OperatorLink)
    );
    assert!(
        !rig.intents()
            .iter()
            .any(|i| matches!(i, Intent::ReturnToLaunch)),
        "a degraded link must not RTL"
    );
    tokio::time::sleep(Duration::from_millis(500)).await;
    {
        let log = station.log.lock().unwrap();
        assert!(log.events.len() > before);
        assert!(
            log.gapless(),
            "seqs with a gap: {:?}",
            log.events.iter().map(|r| r.seq).collect::<Vec<_>>()
        );
        assert_eq!(log.duplicates, 0);
        assert!(log.connections >= 2);
        assert!(log.overlays > 10, "overlays {}", log.overlays);
        // Every state change the executor made reached the ground station, in order.
        let sent: Vec<String> = rig
            .states()
            .iter()
            .map(|s| s.as_str().to_string())
            .collect();
        assert_eq!(log.states(), sent);
    }
    station.stop().await;
    let dir = rig.stop().await;
    let summary = mxd_operator::verify_audit(&dir.join("data/operator/audit.jsonl"))
        .expect("audit chain verifies");
    assert!(
        summary.accepted >= 1 && summary.rejected >= 1,
        "{summary:?}"
    );
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn operator_link_lost_in_flight_returns_to_launch() {
    let rig = Rig::start(
        "lost",
        Setup {
            launch: LaunchPolicy::Auto,
            ..Setup::default()
        },
    )
    .await;
    let station = rig.station().await;
    station
        .wait_state("FLY_MISSION", Duration::from_secs(60))
        .await
        .unwrap();
    let outage = tokio::spawn({
        let s = station;
        async move {
            s.outage(Duration::from_secs(9)).await.unwrap();
            s
        }
    });
    let deadline = tokio::time::Instant::now() + Duration::from_secs(20);
    while !rig
        .intents()
        .iter()
        .any(|i| matches!(i, Intent::ReturnToLaunch))
    {
        assert!(
            tokio::time::Instant::now() < deadline,
            "no RTL after the operator link was lost; alerts {:?}",
            rig.alerts(AlertKind::OperatorLink)
        );
        tokio::time::sleep(Duration::from_millis(100)).await;
    }
    let mut link_alerts = rig.alerts(AlertKind::OperatorLink);
    link_alerts.extend(rig.alerts(AlertKind::Failsafe));
    assert!(
        link_alerts
            .iter()
            .any(|m| m.to_lowercase().contains("degraded"))
            && link_alerts
                .iter()
                .any(|m| m.to_lowercase().contains("lost")),
        "{link_alerts:?}"
    );
    let station = outage.await.unwrap();
    // What was published while nobody listened arrives after the reconnect.
    station
        .wait_for("the RTL alert", Duration::from_secs(5), |e| {
            matches!(e, OutboundEvent::Alert { alert, .. } if alert == "failsafe" || alert == "operator_link")
        })
        .await
        .unwrap();
    assert!(station.log.lock().unwrap().gapless());
    station.stop().await;
    rig.stop().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn injected_panics_restart_the_actor_and_the_flight_goes_on() {
    let rig = Rig::start(
        "panic",
        Setup {
            launch: LaunchPolicy::Auto,
            ..Setup::default()
        },
    )
    .await;
    let station = rig.station().await;
    station
        .wait_state("FLY_MISSION", Duration::from_secs(60))
        .await
        .unwrap();
    let peers = rig.daemon().tree.peers.clone();
    let old_link = peers.link().unwrap().get_id();
    peers
        .link()
        .unwrap()
        .cast(LinkMsg::Crash("e2e".into()))
        .unwrap();
    peers
        .telemetry()
        .unwrap()
        .cast(TelemetryMsg::Crash("e2e".into()))
        .unwrap();
    // The operator bridge too: the ground station reconnects to its
    // successor and misses nothing published in between.
    peers
        .operator()
        .unwrap()
        .cast(mxd_actors::operator::OperatorMsg::Crash("e2e".into()))
        .unwrap();
    tokio::time::sleep(Duration::from_secs(2)).await;
    let new_link = peers.link().expect("link restarted").get_id();
    assert_ne!(old_link, new_link);
    // The executor was paused, not reset: it is still flying the mission.
    assert_eq!(rig.executor_state().await, FlightState::FlyMission);
    // Now the executor itself: a fresh one adopts the airborne vehicle.
    peers
        .executor()
        .unwrap()
        .cast(ExecutorMsg::Crash("e2e".into()))
        .unwrap();
    let deadline = tokio::time::Instant::now() + FLIGHT;
    loop {
        let done = match peers.executor() {
            Some(e) => {
                ractor::call_t!(e, ExecutorMsg::State, 1_000).is_ok_and(|s| s == FlightState::Done)
            }
            None => false,
        };
        if done {
            break;
        }
        assert!(
            tokio::time::Instant::now() < deadline,
            "no DONE; states {:?}",
            rig.states()
        );
        tokio::time::sleep(Duration::from_millis(200)).await;
    }
    let supervision = rig.alerts(AlertKind::Supervision);
    assert_eq!(supervision.len(), 4, "{supervision:?}");
    assert!(
        supervision
            .iter()
            .any(|m| m.contains("mavlink_link") && m.contains("injected fault"))
    );
    assert!(!rig.alerts(AlertKind::Adopted).is_empty());
    let intents = rig.intents();
    let arms = intents.iter().filter(|i| **i == Intent::Arm).count();
    let takeoffs = intents
        .iter()
        .filter(|i| matches!(i, Intent::Takeoff { .. }))
        .count();
    assert_eq!(
        (arms, takeoffs),
        (1, 1),
        "re-armed or re-took off: {intents:?}"
    );
    let sim = rig.sim.as_ref().unwrap().snapshot();
    assert!(!sim.armed, "landed and disarmed at the end");
    let (_, metrics) = http_get(rig.daemon().tree.peers.health_addr().unwrap(), "/metrics").await;
    let text = metrics.as_str().unwrap().to_string();
    assert!(
        text.contains("mxd_supervisor_restarts_total{child=\"mavlink_link\"} 1"),
        "{text}"
    );
    assert!(
        text.contains("mxd_supervisor_restarts_total{child=\"executor\"} 1"),
        "{text}"
    );
    tokio::time::sleep(Duration::from_millis(500)).await;
    {
        let log = station.log.lock().unwrap();
        assert!(
            log.connections >= 2,
            "the station reconnected to the new bridge"
        );
        assert!(
            log.gapless(),
            "{:?}",
            log.events.iter().map(|r| r.seq).collect::<Vec<_>>()
        );
        assert_eq!(log.duplicates, 0);
        let states: Vec<String> = rig
            .states()
            .iter()
            .map(|s| s.as_str().to_string())
            .collect();
        assert_eq!(
            log.states(),
            states,
            "every state change reached the ground station"
        );
    }
    station.stop().await;
    rig.stop().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_restart_storm_escalates_and_the_health_gate_holds_the_vehicle_on_the_ground() {
    let rig = Rig::start(
        "storm",
        Setup {
            launch: LaunchPolicy::Auto,
            tweak: Box::new(|l| {
                l.config.supervisor.max_restarts = 2;
                l.config.supervisor.backoff_base = Duration::from_millis(50);
                l.config.supervisor.backoff_cap = Duration::from_millis(200);
                l.config.supervisor.window = Duration::from_secs(30);
            }),
            ..Setup::default()
        },
    )
    .await;
    let station = rig.station().await;
    let peers = rig.daemon().tree.peers.clone();
    let mut crashed = None;
    for _ in 0..3 {
        // Wait for the restarted one (a new actor id), then crash it too.
        let deadline = tokio::time::Instant::now() + Duration::from_secs(10);
        let t = loop {
            if let Some(t) = peers.telemetry()
                && Some(t.get_id()) != crashed
            {
                break t;
            }
            assert!(
                tokio::time::Instant::now() < deadline,
                "telemetry stream not restarted"
            );
            tokio::time::sleep(Duration::from_millis(20)).await;
        };
        crashed = Some(t.get_id());
        t.cast(TelemetryMsg::Crash("storm".into())).unwrap();
    }
    tokio::time::sleep(Duration::from_secs(2)).await;
    assert!(peers.telemetry().is_none(), "escalated: left down");
    let supervision = rig.alerts(AlertKind::Supervision);
    assert_eq!(
        supervision.len(),
        3,
        "two restarts, then one escalation: {supervision:?}"
    );
    assert!(supervision[2].contains("left down"), "{supervision:?}");
    let (status, health) = rig.health_json().await;
    assert_eq!(status, 503, "{health}");
    assert_eq!(component_color(&health, "telemetry_stream"), "red");
    assert_eq!(health["restarts"]["telemetry_stream"]["escalated"], true);
    station
        .wait_for("the escalation alert", Duration::from_secs(5), |e| {
            matches!(e, OutboundEvent::Alert { alert, message, .. } if alert == "supervision" && message.contains("left down"))
        })
        .await
        .unwrap();
    // A red peer: the gate does not pass, no take-off, however long we wait.
    tokio::time::sleep(Duration::from_secs(8)).await;
    assert_eq!(
        rig.executor_state().await,
        FlightState::Connected,
        "{:?}",
        rig.states()
    );
    assert!(!rig.intents().contains(&Intent::Arm));
    assert!(
        rig.alerts(AlertKind::HealthGate)
            .iter()
            .any(|m| m.contains("telemetry_stream")),
        "{:?}",
        rig.alerts(AlertKind::HealthGate)
    );
    station.stop().await;
    rig.stop().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_degraded_bit_waits_for_a_signed_acknowledgement_and_a_forged_one_does_nothing() {
    let dir = scratch("degraded-cache");
    // The pull fails (no such file) but a cache from an earlier flight is there.
    let rig = Rig::start(
        "degraded",
        Setup {
            map_objects: Some(dir.join("missing.json")),
            tweak: Box::new(|_| {}),
            ..Setup::default()
        },
    )
    .await;
    std::fs::create_dir_all(rig.dir.join("data")).unwrap();
    std::fs::copy(
        root().join("config/map-objects.json"),
        rig.dir.join("data/map-objects-cache.json"),
    )
    .unwrap();
    let station = rig.station().await;
    let report = station
        .wait_for(
            "a DEGRADED BIT report",
            Duration::from_secs(60),
            |e| matches!(e, OutboundEvent::BitReport { overall, .. } if overall == "DEGRADED"),
        )
        .await
        .unwrap();
    let OutboundEvent::BitReport { lines, .. } = &report.event else {
        unreachable!()
    };
    assert!(
        lines
            .iter()
            .any(|l| l.item == "map_objects" && l.verdict == "DEGRADED"),
        "{lines:?}"
    );
    let ack = station.acknowledge_action().await.unwrap();
    let forged = rig.forger().sign(ack, "forged").unwrap();
    let r = station.send(forged).await.unwrap();
    assert!(!accepted(&r));
    // An acknowledgement of another report acknowledges nothing.
    let r = station
        .command(
            Action::AcknowledgeDegradedBit {
                bit_report_id: "0123456789abcdef".into(),
            },
            "some other report",
        )
        .await
        .unwrap();
    assert!(!accepted(&r), "{r:?}");
    assert!(r.reason.contains("the report waiting is"), "{r:?}");
    tokio::time::sleep(Duration::from_secs(1)).await;
    assert_eq!(rig.executor_state().await, FlightState::HealthOk);
    let r = station
        .acknowledge_bit("cache is from this morning")
        .await
        .unwrap();
    assert!(accepted(&r), "{r:?}");
    station
        .wait_state("BIT_OK", Duration::from_secs(10))
        .await
        .unwrap();
    assert!(
        !rig.intents().contains(&Intent::Arm),
        "launch = operator: no arm without Launch"
    );
    station.stop().await;
    let dir = rig.stop().await;
    let lines = audit_lines(&dir.join("data/operator/audit.jsonl"));
    assert!(lines.len() >= 2, "{lines:?}");
    mxd_operator::verify_audit(&dir.join("data/operator/audit.jsonl")).unwrap();
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_failed_bit_moves_nothing() {
    let rig = Rig::start(
        "bitfail",
        Setup {
            map_objects: None,
            ..Setup::default()
        },
    )
    .await;
    let station = rig.station().await;
    station
        .wait_for(
            "a FAIL BIT report",
            Duration::from_secs(60),
            |e| matches!(e, OutboundEvent::BitReport { overall, .. } if overall == "FAIL"),
        )
        .await
        .unwrap();
    let r = station.launch("try anyway").await.unwrap();
    assert!(!accepted(&r), "{r:?}");
    tokio::time::sleep(Duration::from_secs(1)).await;
    assert_eq!(rig.executor_state().await, FlightState::HealthOk);
    assert!(!rig.states().contains(&FlightState::BitOk));
    station.stop().await;
    rig.stop().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn battery_thresholds_and_the_signed_override() {
    // Boots with 60 % left; the flight drains it fast.
    let mut scenario = Scenario::default();
    scenario.battery.consumed_at_boot_mah = Some(3300.0 * 0.40);
    scenario.battery.drain_multiplier = Some(12.0);
    let rig = Rig::start(
        "battery",
        Setup {
            scenario,
            ..Setup::default()
        },
    )
    .await;
    let station = rig.station().await;
    // Before launch, so the fast drain cannot beat the override to 25 %.
    station
        .wait_state("BIT_OK", Duration::from_secs(60))
        .await
        .unwrap();
    // A forged override is refused and counted (one summary audit line, as
    // anyone can send one); a signed one (RTL at 20 % instead of 25 %, the
    // 15 % hard floor unchanged) is accepted and audited.
    let forged = rig
        .forger()
        .sign(Action::OverrideBattery { floor_pct: 5.0 }, "forged")
        .unwrap();
    let r = station.send(forged).await.unwrap();
    assert!(!accepted(&r), "{r:?}");
    let r = station
        .command(Action::OverrideBattery { floor_pct: 20.0 }, "nearly home")
        .await
        .unwrap();
    assert!(accepted(&r), "{r:?}");
    let r = station.launch("battery").await.unwrap();
    assert!(accepted(&r), "{r:?}");
    let deadline = tokio::time::Instant::now() + FLIGHT;
    while !rig
        .intents()
        .iter()
        .any(|i| matches!(i, Intent::ReturnToLaunch))
    {
        assert!(
            tokio::time::Instant::now() < deadline,
            "no RTL on a low battery; alerts {:?}",
            rig.alerts(AlertKind::Battery)
        );
        // The sim's own charge runs ahead of the telemetry the executor
        // decides on: at 20x and this drain 1 % is under 20 ms of wall
        // time, so a busy machine gets 3 % of lag before this counts as
        // no RTL (RTL at 25 % would still fail the check below).
        let pct = f64::from(rig.sim.as_ref().unwrap().snapshot().battery_remaining_pct);
        assert!(pct > 17.0, "battery {pct} % and still no RTL");
        tokio::time::sleep(Duration::from_millis(50)).await;
    }
    let pct = f64::from(rig.sim.as_ref().unwrap().snapshot().battery_remaining_pct);
    assert!(
        pct <= 21.0,
        "RTL at {pct} %: the override moved the RTL point to 20 %"
    );
    // RTL already commanded: a further override is refused by the executor, audited.
    let r = station
        .command(Action::OverrideBattery { floor_pct: 16.0 }, "one more leg")
        .await
        .unwrap();
    assert!(!accepted(&r), "{r:?}");
    // The hard floor still lands the vehicle.
    let deadline = tokio::time::Instant::now() + FLIGHT;
    while !rig.intents().iter().any(|i| matches!(i, Intent::Land)) {
        assert!(
            tokio::time::Instant::now() < deadline,
            "no land-now at the hard floor; battery {} %",
            rig.sim.as_ref().unwrap().snapshot().battery_remaining_pct
        );
        tokio::time::sleep(Duration::from_millis(50)).await;
    }
    let pct = f64::from(rig.sim.as_ref().unwrap().snapshot().battery_remaining_pct);
    assert!(pct <= 16.0, "land-now at {pct} %");
    station.stop().await;
    let dir = rig.stop().await;
    let lines = audit_lines(&dir.join("data/operator/audit.jsonl"));
    let text = serde_json::to_string(&lines).unwrap();
    assert!(
        text.contains("nearly home")
            && text.contains("one more leg")
            && !text.contains("forged")
            && text.contains("refused_summary"),
        "{text}"
    );
    mxd_operator::verify_audit(&dir.join("data/operator/audit.jsonl")).unwrap();
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn mavlink_link_lost_turns_health_red_pauses_the_executor_and_it_resumes() {
    let scenario: Scenario = toml_scenario(
        r#"[link]
outage = [{ start = "100s", duration = "120s" }]"#,
    );
    let rig = Rig::start(
        "mavlost",
        Setup {
            scenario,
            launch: LaunchPolicy::Auto,
            ..Setup::default()
        },
    )
    .await;
    let station = rig.station().await;
    let deadline = tokio::time::Instant::now() + FLIGHT;
    while rig.alerts(AlertKind::AutopilotLink).is_empty() {
        assert!(
            tokio::time::Instant::now() < deadline,
            "no link loss; states {:?}",
            rig.states()
        );
        tokio::time::sleep(Duration::from_millis(50)).await;
    }
    let lost_in = rig.executor_state().await;
    tokio::time::sleep(Duration::from_millis(1_000)).await;
    let (status, health) = rig.health_json().await;
    assert_eq!(component_color(&health, "mavlink_link"), "red", "{health}");
    assert_eq!(component_color(&health, "executor"), "red", "{health}");
    assert_eq!(status, 503);
    // Paused, not reset: the same state, nothing commanded into the void.
    assert_eq!(rig.executor_state().await, lost_in);
    let done = station.wait_state("DONE", FLIGHT).await;
    assert!(done.is_ok(), "{done:?}; states {:?}", rig.states());
    let states = rig.states();
    assert_eq!(
        states
            .iter()
            .filter(|s| **s == FlightState::Connected)
            .count(),
        1,
        "the executor went back to CONNECTED: {states:?}"
    );
    station.stop().await;
    rig.stop().await;
}

fn toml_scenario(text: &str) -> Scenario {
    toml::from_str(text).expect("scenario parses")
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn operator_link_lost_during_target_follow_gets_the_grace_then_rtl() {
    let rig = Rig::start(
        "follow",
        Setup {
            launch: LaunchPolicy::Auto,
            tweak: Box::new(|l| {
                l.config.executor.lost_link.lost_after = Duration::from_secs(3);
                l.config.executor.lost_link.follow_grace = Duration::from_secs(4);
            }),
            ..Setup::default()
        },
    )
    .await;
    let station = rig.station().await;
    station
        .wait_state("FLY_MISSION", Duration::from_secs(60))
        .await
        .unwrap();
    // The scan controller's place in the tree is still empty: its
    // follow-started report goes to the executor directly.
    rig.daemon()
        .tree
        .peers
        .executor()
        .unwrap()
        .cast(ExecutorMsg::Event(mxd_core::executor::Event::TargetFollow(
            mxd_core::executor::TargetFollowEvent::Started,
        )))
        .unwrap();
    let silent_from = tokio::time::Instant::now();
    let outage = tokio::spawn({
        let s = station;
        async move {
            s.outage(Duration::from_secs(12)).await.unwrap();
            s
        }
    });
    let rtl = |rig: &Rig| rig.intents().contains(&Intent::ReturnToLaunch);
    // Past lost_after (3 s) but inside the grace (3 + 4 s): no RTL yet.
    tokio::time::sleep(Duration::from_millis(5_500)).await;
    assert!(
        !rtl(&rig),
        "RTL inside the follow grace; alerts {:?}",
        rig.alerts(AlertKind::OperatorLink)
    );
    while !rtl(&rig) {
        assert!(
            silent_from.elapsed() < Duration::from_secs(11),
            "no RTL after the grace"
        );
        tokio::time::sleep(Duration::from_millis(100)).await;
    }
    // The ladder counts from the last heartbeat, up to one heartbeat
    // interval (1 s) before the outage began.
    let after = silent_from.elapsed();
    assert!(
        after >= Duration::from_secs(6),
        "RTL after {after:?}, before lost_after + follow_grace"
    );
    let station = outage.await.unwrap();
    station.stop().await;
    rig.stop().await;
}
