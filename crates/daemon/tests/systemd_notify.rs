//! systemd's side of the daemon, on a real datagram socket as systemd
//! binds it: `mxd run` says READY=1 once its tree is up, pings WATCHDOG=1
//! well inside the period systemd gave it, says STOPPING=1 on SIGTERM and
//! pings no more; a tree whose child escalated or whose root died gets no
//! pings, so systemd's `WatchdogSec=` restarts the daemon.

use std::os::unix::net::UnixDatagram;
use std::path::Path;
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

use mxd::notify::{Notifier, Unhealthy, spawn_watchdog, tree_alive};

mod common;
use common::{DaemonProcess, free_port, root, simulated_copter};

fn fresh_dir(name: &str) -> std::path::PathBuf {
    let dir = std::env::temp_dir().join(format!("mxd-{name}-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).unwrap();
    dir
}

/// Every notification within `for_`, each with when it came.
fn collect(sock: &UnixDatagram, for_: Duration) -> Vec<(Instant, String)> {
    let end = Instant::now() + for_;
    let mut got = Vec::new();
    let mut buf = [0u8; 512];
    while let Some(left) = end.checked_duration_since(Instant::now()) {
        sock.set_read_timeout(Some(left.max(Duration::from_millis(1))))
            .unwrap();
        match sock.recv(&mut buf) {
            Ok(n) => got.push((
                Instant::now(),
                String::from_utf8_lossy(&buf[..n]).into_owned(),
            )),
            Err(_) => break,
        }
    }
    got
}

/// Waits for `what`, returning everything before it too.
fn until(sock: &UnixDatagram, what: &str, within: Duration) -> Vec<(Instant, String)> {
    let end = Instant::now() + within;
    let mut got = Vec::new();
    let mut buf = [0u8; 512];
    loop {
        let left = end
            .checked_duration_since(Instant::now())
            .unwrap_or_else(|| panic!("no {what} within {within:?}; got {got:?}"));
        sock.set_read_timeout(Some(left)).unwrap();
        let n = sock
            .recv(&mut buf)
            .unwrap_or_else(|e| panic!("no {what} within {within:?} ({e}); got {got:?}"));
        let msg = String::from_utf8_lossy(&buf[..n]).into_owned();
        let done = msg.lines().any(|l| l == what);
        got.push((Instant::now(), msg));
        if done {
            return got;
        }
    }
}

fn pings(msgs: &[(Instant, String)]) -> Vec<Instant> {
    msgs.iter()
        .filter(|(_, m)| m == "WATCHDOG=1")
        .map(|(at, _)| *at)
        .collect()
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn mxd_run_says_ready_pings_the_watchdog_and_says_stopping_on_sigterm() {
    let dir = fresh_dir("notify-run");
    let sim = simulated_copter(10.0, 11).await;
    let socket_path = dir.join("notify.sock");
    let sock = UnixDatagram::bind(&socket_path).unwrap();
    let period = Duration::from_millis(1500);
    let log = std::fs::File::create(dir.join("mxd.log")).unwrap();
    let mut daemon = Command::new(env!("CARGO_BIN_EXE_mxd"))
        .args(["run", "--sitl", "--log-format", "json", "--config"])
        .arg(root().join("config/sitl-daemon.toml"))
        .args(["--connect", &format!("udpout:{}", sim.local_addr())])
        .args(["--health-listen", "127.0.0.1:0"])
        .args(["--operator-listen", &format!("127.0.0.1:{}", free_port())])
        .arg("--data-dir")
        .arg(dir.join("data"))
        .arg("--map-objects")
        .arg(root().join("config/map-objects.json"))
        .env("NOTIFY_SOCKET", &socket_path)
        .env("WATCHDOG_USEC", period.as_micros().to_string())
        .stdout(Stdio::null())
        .stderr(log)
        .spawn()
        .map(DaemonProcess)
        .expect("mxd runs");
    let pid = daemon.id().to_string();

    let before = tokio::task::block_in_place(|| until(&sock, "READY=1", Duration::from_secs(60)));
    assert!(
        pings(&before).is_empty(),
        "a watchdog ping before READY=1: {before:?}"
    );
    let ready_at = before.last().unwrap().0;
    let running = tokio::task::block_in_place(|| collect(&sock, Duration::from_secs(4)));
    let mut at = vec![ready_at];
    at.extend(pings(&running));
    let gaps: Vec<Duration> = at.windows(2).map(|w| w[1] - w[0]).collect();
    let widest = gaps.iter().max().copied().unwrap_or(Duration::MAX);
    eprintln!(
        "{} watchdog pings in 4 s for a {period:?} period, widest gap {widest:?}",
        at.len() - 1
    );
    let count = at.len() - 1;
    assert!(count >= 5, "too few pings: {running:?}");
    assert!(
        widest < period,
        "a gap of {widest:?} would trip WatchdogSec={period:?}"
    );

    Command::new("kill").args(["-TERM", &pid]).status().unwrap();
    let stop = tokio::task::block_in_place(|| until(&sock, "STOPPING=1", Duration::from_secs(20)));
    assert!(!stop.is_empty());
    let after = tokio::task::block_in_place(|| collect(&sock, Duration::from_millis(800)));
    assert!(
        pings(&after).is_empty(),
        "watchdog pings after STOPPING=1: {after:?}"
    );
    assert_eq!(daemon.wait().unwrap().code(), Some(0), "exit after SIGTERM");
    let _ = std::fs::remove_dir_all(&dir);
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn an_escalated_child_or_a_dead_root_stops_the_watchdog_pings() {
    let dir = fresh_dir("notify-tree");
    let sim = simulated_copter(10.0, 12).await;
    let config = root().join("config/sitl-daemon.toml");
    let mut loaded = mxd::load::load(&config, None).unwrap();
    // The first failure escalates: the child stays down.
    loaded.config.supervisor.max_restarts = 0;
    let daemon = mxd::daemon::start(
        loaded,
        mxd::daemon::Overrides {
            connect: Some(format!("udpout:{}", sim.local_addr())),
            health_listen: Some("127.0.0.1:0".into()),
            operator_listen: Some("127.0.0.1:0".into()),
            data_dir: Some(dir.join("data")),
            map_objects: Some(root().join("config/map-objects.json")),
            sitl: true,
            ..Default::default()
        },
    )
    .await
    .expect("the tree starts");
    let (tree_root, peers) = (daemon.tree.root.clone(), daemon.tree.peers.clone());
    let deadline = Duration::from_millis(500);
    assert_eq!(tree_alive(&tree_root, &peers, deadline).await, Ok(()));

    let socket_path = dir.join("notify.sock");
    let sock = UnixDatagram::bind(&socket_path).unwrap();
    let notifier = std::sync::Arc::new(Notifier::connect(socket_path.to_str().unwrap()).unwrap());
    let period = Duration::from_millis(900);
    let watchdog = spawn_watchdog(notifier, period, tree_root.clone(), peers.clone());
    let healthy = tokio::task::block_in_place(|| collect(&sock, Duration::from_secs(2)));
    assert!(pings(&healthy).len() >= 3, "{healthy:?}");

    peers
        .executor()
        .unwrap()
        .cast(mxd_actors::executor::ExecutorMsg::Crash(
            "watchdog test".into(),
        ))
        .unwrap();
    let escalated = wait_unhealthy(&tree_root, &peers, deadline).await;
    assert_eq!(escalated, Unhealthy::Escalated("executor".into()));
    // A ping already on its way may land; then none for twice the period.
    tokio::task::block_in_place(|| collect(&sock, period / 2));
    let silent = tokio::task::block_in_place(|| collect(&sock, period * 2));
    assert!(
        pings(&silent).is_empty(),
        "pings with the executor left down: {silent:?}"
    );

    tree_root.kill();
    tokio::time::sleep(Duration::from_millis(200)).await;
    assert_eq!(
        tree_alive(&tree_root, &peers, deadline).await,
        Err(Unhealthy::RootSilent(deadline))
    );
    watchdog.abort();
    drop(daemon);
    let _ = std::fs::remove_dir_all(Path::new(&dir));
}

async fn wait_unhealthy(
    root: &ractor::ActorRef<mxd_actors::tree::TreeMsg>,
    peers: &mxd_actors::peers::Peers,
    deadline: Duration,
) -> Unhealthy {
    let end = Instant::now() + Duration::from_secs(10);
    loop {
        match tree_alive(root, peers, deadline).await {
            Err(why @ Unhealthy::Escalated(_)) => return why,
            other => assert!(
                Instant::now() < end,
                "the crashed executor never escalated: {other:?}"
            ),
        }
        tokio::time::sleep(Duration::from_millis(50)).await;
    }
}
