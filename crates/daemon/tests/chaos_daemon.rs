//! Seeded chaos at the level of the whole daemon: `mxd run` flies the
//! simulated copter with a mission client and a ground server, and each
//! seed draws what a test would not script: SIGKILL at a moment of the
//! flight (take-off, the upload, the route, the landing) with a new daemon
//! started at once, the operator's link dropped for a while, the ground
//! server down for a while. Whatever the draw, the flight ends in DONE, the
//! restarted daemon never arms or takes off again, the events reach the
//! operator gapless and once, the audit chain verifies, the map diff is
//! applied at most once (or waits on disk), and the safety judge holds over
//! every start's tlog.
//!
//! `MXD_DAEMON_CHAOS_SEEDS` (`1-4` by default, `7`, `1,5,9`) picks the
//! seeds; a failing seed prints the command that flies it again
//! (`just chaos-daemon N`).

use std::time::Duration;

use mxd_ground::{Fault, GroundConfig, GroundServer};
use mxd_sitl_runner::station::{Station, accepted};
use rand::rngs::SmallRng;
use rand::{Rng, SeedableRng};

mod common;
use common::ardupilot::Vehicle;
use common::targets::{free_udp, spawn, write_config};
use common::{DaemonProcess, free_port, signer, simulated_copter};

/// The simulated copter's clock against the wall's.
const SPEEDUP: f64 = 20.0;

/// When the first daemon dies: on entering `state`, after `delay`.
#[derive(Clone, Copy, Debug)]
struct Kill {
    state: &'static str,
    delay: Duration,
}

/// One seed's faults.
#[derive(Clone, Copy, Debug)]
struct Draw {
    seed: u64,
    kill: Option<Kill>,
    /// The operator goes silent `after` FLY_MISSION, for `for_`.
    operator_outage: Option<(Duration, Duration)>,
    /// The ground server is down from `after` FLY_MISSION, for `for_`.
    ground_outage: Option<(Duration, Duration)>,
}

impl Draw {
    fn new(seed: u64) -> Draw {
        let mut rng = SmallRng::seed_from_u64(seed ^ 0x6d78_645f_6368_616f);
        let ms =
            |rng: &mut SmallRng, lo: u64, hi: u64| Duration::from_millis(rng.random_range(lo..hi));
        let kill = rng.random_bool(0.8).then(|| Kill {
            state: ["TAKE_OFF", "MISSION_UPLOADED", "FLY_MISSION", "LAND"][rng.random_range(0..4)],
            delay: ms(&mut rng, 0, 1_500),
        });
        let operator_outage = rng
            .random_bool(0.5)
            .then(|| (ms(&mut rng, 0, 3_000), ms(&mut rng, 1_000, 8_000)));
        let ground_outage = rng
            .random_bool(0.5)
            .then(|| (ms(&mut rng, 0, 8_000), ms(&mut rng, 2_000, 30_000)));
        Draw {
            seed,
            kill,
            operator_outage,
            ground_outage,
        }
    }
}

fn seeds() -> Vec<u64> {
    let text = std::env::var("MXD_DAEMON_CHAOS_SEEDS").unwrap_or_else(|_| "1-4".into());
    text.split(',')
        .flat_map(|part| match part.trim().split_once('-') {
            Some((a, b)) => (a.parse::<u64>().unwrap()..=b.parse::<u64>().unwrap()).collect(),
            None => vec![part.trim().parse::<u64>().unwrap()],
        })
        .collect()
}

#[tokio::test(flavor = "multi_thread", worker_threads = 4)]
async fn seeded_daemon_chaos_flights_end_done_and_keep_every_rule() {
    for seed in seeds() {
        let draw = Draw::new(seed);
        eprintln!("daemon chaos seed {seed}: {draw:?}");
        fly(draw).await;
    }
}

#[test]
fn a_seed_is_one_draw() {
    for seed in 0..50 {
        assert_eq!(
            format!("{:?}", Draw::new(seed)),
            format!("{:?}", Draw::new(seed))
        );
    }
    let kinds: std::collections::BTreeSet<&str> = (0..50)
        .filter_map(|s| Draw::new(s).kill.map(|k| k.state))
        .collect();
    assert_eq!(
        kinds.len(),
        4,
        "every kill moment drawn among 50 seeds: {kinds:?}"
    );
}

async fn fly(draw: Draw) {
    let replay = format!("replay: just chaos-daemon {}", draw.seed);
    let dir = std::env::temp_dir().join(format!(
        "mxd-daemon-chaos-{}-{}",
        draw.seed,
        std::process::id()
    ));
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).unwrap();
    let ground = GroundServer::start(GroundConfig::loopback(dir.join("ground.sqlite")))
        .await
        .expect("ground server starts");
    let config = write_config(&dir, Vehicle::Copter, "250ms", "3s");
    let sim = simulated_copter(SPEEDUP, draw.seed).await;
    let connect = format!("udpout:{}", sim.local_addr());
    let feed = free_udp();
    let port = free_port();
    let base = ground.base_url();
    let start = |n: u32| -> DaemonProcess {
        let d = spawn(&dir, &config, &connect, port, feed, &base);
        let _ = std::fs::rename(dir.join("mxd.log"), dir.join(format!("mxd-{n}.log")));
        d
    };
    let mut first = start(1);
    let url = format!("ws://127.0.0.1:{port}/");
    let station = loop {
        match Station::connect(&url, signer(&dir)).await {
            Ok(s) => break s,
            Err(_) => tokio::time::sleep(Duration::from_millis(200)).await,
        }
    };
    let bit = station.wait_state("BIT_OK", Duration::from_secs(90)).await;
    assert!(bit.is_ok(), "{bit:?}; {replay}; logs in {}", dir.display());
    let r = station.launch("chaos").await.unwrap();
    assert!(accepted(&r), "{r:?}");

    let killer = async {
        let k = draw.kill?;
        station
            .wait_state(k.state, Duration::from_secs(120))
            .await
            .ok()?;
        tokio::time::sleep(k.delay).await;
        first.kill().unwrap();
        first.wait().unwrap();
        let before = station.log.lock().unwrap().events.len();
        eprintln!(
            "seed {}: daemon killed {:?} after {}",
            draw.seed, k.delay, k.state
        );
        Some((start(2), before))
    };
    let flapper = async {
        let Some((after, for_)) = draw.operator_outage else {
            return;
        };
        if station
            .wait_state("FLY_MISSION", Duration::from_secs(120))
            .await
            .is_ok()
        {
            tokio::time::sleep(after).await;
            let _ = station.outage(for_).await;
        }
    };
    let grounder = async {
        let Some((after, for_)) = draw.ground_outage else {
            return;
        };
        if station
            .wait_state("FLY_MISSION", Duration::from_secs(120))
            .await
            .is_ok()
        {
            tokio::time::sleep(after).await;
            ground.set_fault(Fault::Down).await.unwrap();
            tokio::time::sleep(for_).await;
            ground.set_fault(Fault::None).await.unwrap();
        }
    };
    let (second, (), ()) = tokio::join!(killer, flapper, grounder);

    let done = station.wait_state("DONE", Duration::from_secs(240)).await;
    assert!(
        done.is_ok(),
        "{done:?}; {replay}; logs in {}",
        dir.display()
    );
    {
        let log = station.log.lock().unwrap();
        assert!(
            log.gapless(),
            "events with a gap: {:?}; {replay}",
            log.events.iter().map(|r| r.seq).collect::<Vec<_>>()
        );
        assert_eq!(log.duplicates, 0, "{replay}");
        if let Some((_, before)) = &second {
            let again: Vec<String> = log.events[*before..]
                .iter()
                .filter_map(|r| match &r.event {
                    mxd_operator::OutboundEvent::StateChanged { to, .. } => Some(to.clone()),
                    _ => None,
                })
                .filter(|s| s == "ARMED" || s == "TAKE_OFF")
                .collect();
            assert!(
                again.is_empty(),
                "armed or took off after the restart: {again:?}; {replay}"
            );
        }
    }
    station.stop().await;
    let mut last = match second {
        Some((d, _)) => d,
        None => first,
    };
    std::process::Command::new("kill")
        .args(["-TERM", &last.id().to_string()])
        .status()
        .unwrap();
    assert_eq!(last.wait().unwrap().code(), Some(0), "{replay}");
    mxd_operator::verify_audit(&dir.join("data/operator/audit.jsonl"))
        .unwrap_or_else(|e| panic!("audit chain: {e}; {replay}"));
    let records = ground.key_records().unwrap();
    assert!(
        records.iter().all(|r| r.applications <= 1),
        "a map diff applied twice: {records:?}; {replay}"
    );
    assert!(
        records.iter().any(|r| r.applications == 1) || !common::pending_diffs(&dir).is_empty(),
        "the map diff neither delivered nor kept: {records:?}; {replay}"
    );
    common::assert_flight_safe(&dir.join("data"), &config, SPEEDUP);
    let _ = sim.stop().await;
    ground.stop().await;
}
