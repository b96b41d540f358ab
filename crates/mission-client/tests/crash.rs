//! Crash consistency: the mission client runs in a child process (this
//! test binary again, entering `child_process_entry_point`) doing flights,
//! pushes, pulls and mission loads in a tight loop against the real server,
//! and is SIGKILLed at a random instant, round after round, while the
//! server plays a random fault. A last child settles. Then:
//!
//! - every diff the child reported durable is applied exactly once;
//! - no key is applied twice, and none the child never made;
//! - the server's objects are exactly those of the applied diffs;
//! - nothing is left pending or rejected, no temporary file remains, and
//!   the cache and the last good mission read back whole.
//!
//! Seeded and printed: `MXD_CRASH_SEED=N` replays the same schedule of
//! kill times and faults (the instants the kills land on still depend on
//! the machine), `MXD_CRASH_ROUNDS` sets the number of kills.

use std::collections::{BTreeMap, BTreeSet};
use std::path::{Path, PathBuf};
use std::time::Duration;

use mxd_core::mission::{MissionId, MissionLimits, parse_json};
use mxd_core::retry::RetryPolicy;
use mxd_ground::{Fault, GroundConfig, GroundServer, StoredMission};
use mxd_mission_client::push::Kept;
use mxd_mission_client::{
    MapObject, MapObjectsCache, MissionClient, MissionClientConfig, MissionSource, ObjectStatus,
    Position, PushEvent,
};
use rand::rngs::SmallRng;
use rand::{Rng, SeedableRng};
use tokio::io::AsyncBufReadExt;

const CHILD_ENV: &str = "MXD_CRASH_CHILD";

fn repo() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../..")
}

fn child_config(state: &Path, server: &str) -> MissionClientConfig {
    let mut c = MissionClientConfig::new(state, Some(server.to_string()));
    c.connect_timeout = Duration::from_millis(200);
    c.request_timeout = Duration::from_millis(300);
    c.push_retry = RetryPolicy {
        base: Duration::from_millis(20),
        factor: 2.0,
        cap: Duration::from_millis(100),
        max_attempts: 3,
        jitter_pct: 20,
    };
    c
}

fn print_event(e: &PushEvent) {
    if let PushEvent::Delivered { key, .. } = e {
        println!("DELIVERED {key}");
    }
}

/// Not a test of its own: the child's body, run only when the parent sets
/// `MXD_CRASH_CHILD` (`work <state> <server> <seed>` or `settle <state>
/// <server>`).
#[tokio::test]
async fn child_process_entry_point() {
    let Ok(spec) = std::env::var(CHILD_ENV) else {
        return;
    };
    let args: Vec<&str> = spec.split('|').collect();
    let (mode, state, server) = (args[0], Path::new(args[1]), args[2]);
    // libtest's "test … ... " has no newline yet; start our lines afresh.
    println!();
    let c = MissionClient::open(child_config(state, server))
        .await
        .unwrap();
    println!("OPEN {}", c.recovered().pending.len());
    let source = MissionSource::parse(&format!("{server}/missions/copter-survey")).unwrap();
    if mode == "settle" {
        for e in c.pusher().run_until_settled().await {
            print_event(&e);
        }
        println!("PENDING {}", c.pending().len());
        match c.cached_map_objects() {
            Ok(_) => println!("CACHE ok"),
            Err(e) => println!("CACHE bad {e}"),
        }
        match c.last_good_mission() {
            Ok(_) => println!("MISSION ok"),
            Err(e) => println!("MISSION bad {e}"),
        }
        println!("SETTLED");
        return;
    }
    let seed: u64 = args[3].parse().unwrap();
    let mut rng = SmallRng::seed_from_u64(seed);
    for e in c.retry_due().await {
        print_event(&e);
    }
    let mission = MissionId("copter-survey".into());
    loop {
        let mut flight = c.begin_flight(&mission);
        let key = flight.idempotency_key().to_string();
        for j in 0..rng.random_range(1..4) {
            flight
                .record(MapObject {
                    id: format!("{key}-{j}"),
                    class: "vehicle".into(),
                    position: Position {
                        lat: -35.3625 + rng.random_range(-0.001..0.001),
                        lon: 149.1665 + rng.random_range(-0.001..0.001),
                    },
                    confidence: rng.random_range(0.0..1.0),
                    first_seen_unix_ms: 1_000,
                    last_seen_unix_ms: 2_000,
                    status: ObjectStatus::Candidate,
                    source_mission: mission.0.clone(),
                })
                .unwrap();
        }
        println!("BEGIN {key}");
        if let Ok(Kept::Durable(_)) = c.pusher().enqueue(flight.diff()).await {
            println!("DURABLE {key}");
        }
        if let Some(e) = c.pusher().attempt(&key).await {
            print_event(&e);
        }
        let loaded = c.load_mission(&source).await;
        if let Ok(m) = loaded {
            let pulled = c.pull_map_objects(&m.mission).await;
            println!("PULL {:?}", pulled.pull);
        }
        for e in c.retry_due().await {
            print_event(&e);
        }
    }
}

#[derive(Default, Debug)]
struct Seen {
    begun: BTreeSet<String>,
    durable: BTreeSet<String>,
    delivered: BTreeSet<String>,
    carried_over: usize,
    settled: Vec<String>,
}

async fn run_child(
    spec: String,
    kill_after: Option<Duration>,
    seen: &mut Seen,
) -> std::process::ExitStatus {
    let mut child = tokio::process::Command::new(std::env::current_exe().unwrap())
        .args([
            "child_process_entry_point",
            "--exact",
            "--nocapture",
            "--test-threads=1",
        ])
        .env(CHILD_ENV, spec)
        .stdout(std::process::Stdio::piped())
        .stderr(std::process::Stdio::null())
        .kill_on_drop(true)
        .spawn()
        .unwrap();
    let stdout = child.stdout.take().unwrap();
    let reader = tokio::spawn(async move {
        let mut lines = tokio::io::BufReader::new(stdout).lines();
        let mut out = Vec::new();
        while let Ok(Some(line)) = lines.next_line().await {
            out.push(line);
        }
        out
    });
    let status = match kill_after {
        Some(d) => {
            tokio::select! {
                s = child.wait() => s.unwrap(),
                () = tokio::time::sleep(d) => {
                    child.start_kill().unwrap(); // SIGKILL
                    child.wait().await.unwrap()
                }
            }
        }
        None => tokio::time::timeout(Duration::from_secs(60), child.wait())
            .await
            .expect("the settling child finishes")
            .unwrap(),
    };
    for line in reader.await.unwrap() {
        let (what, rest) = line.split_once(' ').unwrap_or((line.as_str(), ""));
        match what {
            "BEGIN" => {
                seen.begun.insert(rest.to_string());
            }
            "DURABLE" => {
                seen.durable.insert(rest.to_string());
            }
            "DELIVERED" => {
                seen.delivered.insert(rest.to_string());
            }
            "OPEN" => seen.carried_over += rest.parse::<usize>().unwrap_or(0),
            "PENDING" | "CACHE" | "MISSION" | "SETTLED" => seen.settled.push(line.clone()),
            _ => {}
        }
    }
    status
}

fn files_under(dir: &Path) -> Vec<PathBuf> {
    let mut out = Vec::new();
    for entry in std::fs::read_dir(dir).unwrap() {
        let path = entry.unwrap().path();
        if path.is_dir() {
            out.extend(files_under(&path));
        } else {
            out.push(path);
        }
    }
    out
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn sigkill_at_random_points_loses_no_diff_and_applies_none_twice() {
    if std::env::var(CHILD_ENV).is_ok() {
        return;
    }
    let seed: u64 = std::env::var("MXD_CRASH_SEED")
        .ok()
        .and_then(|s| s.parse().ok())
        .unwrap_or_else(|| {
            std::time::SystemTime::now()
                .duration_since(std::time::UNIX_EPOCH)
                .unwrap()
                .as_millis() as u64
        });
    let rounds: usize = std::env::var("MXD_CRASH_ROUNDS")
        .ok()
        .and_then(|s| s.parse().ok())
        .unwrap_or(30);
    eprintln!("crash test: seed {seed}, {rounds} rounds (rerun with MXD_CRASH_SEED={seed})");
    let mut rng = SmallRng::seed_from_u64(seed);

    let dir = tempfile::tempdir().unwrap();
    let server = GroundServer::start(GroundConfig::loopback(dir.path().join("ground.sqlite")))
        .await
        .unwrap();
    let text = std::fs::read_to_string(repo().join("config/missions/copter-survey.json")).unwrap();
    let mission = parse_json(&text, &MissionLimits::default()).unwrap();
    server
        .put_mission(&StoredMission::Checked(Box::new(mission)), "copter-survey")
        .unwrap();
    let state = dir.path().join("state");
    let url = server.base_url();
    let mut seen = Seen::default();
    let mut faults = BTreeMap::<String, usize>::new();

    for _ in 0..rounds {
        let fault = match rng.random_range(0..10) {
            0 => Fault::Down,
            1 => Fault::Status500,
            2 => Fault::DropBeforeCommit,
            3 => Fault::DropAfterCommit,
            4 => Fault::Slow {
                delay: Duration::from_millis(400),
            },
            _ => Fault::None,
        };
        *faults.entry(format!("{fault:?}")).or_default() += 1;
        server.set_fault(fault).await.unwrap();
        let kill_after = Duration::from_millis(rng.random_range(10..500));
        let child_seed: u64 = rng.random();
        let status = run_child(
            format!("work|{}|{url}|{child_seed}", state.display()),
            Some(kill_after),
            &mut seen,
        )
        .await;
        assert!(!status.success(), "a working child only ends by SIGKILL");
    }

    server.set_fault(Fault::None).await.unwrap();
    let status = run_child(format!("settle|{}|{url}", state.display()), None, &mut seen).await;
    assert!(status.success(), "the settling child failed: {seen:?}");
    assert_eq!(
        seen.settled,
        ["PENDING 0", "CACHE ok", "MISSION ok", "SETTLED"],
        "seed {seed}"
    );

    // The server: one application per key, only keys the child made.
    let records = server.key_records().unwrap();
    let mut applied = BTreeSet::new();
    let mut created = 0u32;
    for r in &records {
        assert!(
            r.applications <= 1,
            "seed {seed}: {} applied {} times",
            r.idempotency_key,
            r.applications
        );
        assert!(
            seen.begun.contains(&r.idempotency_key),
            "seed {seed}: the server has a key the child never made: {}",
            r.idempotency_key
        );
        if r.applications == 1 {
            applied.insert(r.idempotency_key.clone());
            created += r.receipt.as_ref().map_or(0, |x| x.created);
        }
    }
    for key in seen.durable.iter().chain(&seen.delivered) {
        assert!(
            applied.contains(key),
            "seed {seed}: {key} was durable (or delivered) but is not applied"
        );
    }

    // The server's objects are exactly those of the applied diffs.
    let area: serde_json::Value = serde_json::from_str(
        &reqwest::get(format!("{url}/map-objects?bbox=-90,-180,90,180"))
            .await
            .unwrap()
            .text()
            .await
            .unwrap(),
    )
    .unwrap();
    let objects = area["objects"].as_array().unwrap();
    assert_eq!(objects.len() as u32, created, "seed {seed}");
    for o in objects {
        let id = o["id"].as_str().unwrap();
        let key = &id[..id.rfind('-').unwrap()];
        assert!(
            applied.contains(key),
            "seed {seed}: object {id} of no applied diff"
        );
    }

    // The client's folder: nothing pending, nothing rejected, no
    // temporary, and the files read back whole.
    for path in files_under(&state) {
        let rel = path
            .strip_prefix(&state)
            .unwrap()
            .to_string_lossy()
            .into_owned();
        assert!(
            rel == "lock" || rel == "mission/last-good.json" || rel == "map-objects/cache.json",
            "seed {seed}: left over: {rel}"
        );
    }
    if let Ok(bytes) = std::fs::read(state.join("map-objects/cache.json")) {
        serde_json::from_slice::<MapObjectsCache>(&bytes).expect("the cache reads back whole");
    }
    if let Ok(text) = std::fs::read_to_string(state.join("mission/last-good.json")) {
        parse_json(&text, &MissionLimits::default()).expect("the last good mission reads back");
    }

    eprintln!(
        "crash test: {} flights begun, {} durable, {} applied, {} carried over a kill, faults {faults:?}",
        seen.begun.len(),
        seen.durable.len(),
        applied.len(),
        seen.carried_over
    );
    // Not vacuous: diffs did cross kills and got delivered after them.
    assert!(seen.durable.len() >= rounds / 2, "seed {seed}: {seen:?}");
    assert!(
        seen.carried_over > 0,
        "seed {seed}: no diff ever crossed a kill"
    );
}
