//! The `mxd-operator` binary against a real `mxd run`: a sighting on the
//! detection feed becomes a candidate `watch` shows, and the target
//! commands reach the daemon's scan controller through its operator bridge,
//! which takes them or says why not.

mod common;

use std::io::{BufRead, BufReader};
use std::path::{Path, PathBuf};
use std::process::{Command, Output, Stdio};
use std::sync::mpsc;
use std::time::{Duration, Instant};

use common::targets::{Detector, free_udp};
use common::{DaemonProcess, free_port, root};
use mxd_core::position::LatLon;

/// Built beside `mxd` by the workspace (`just test`, `cargo test --workspace`).
fn operator_bin() -> PathBuf {
    let bin = Path::new(env!("CARGO_BIN_EXE_mxd")).with_file_name("mxd-operator");
    assert!(
        bin.is_file(),
        "{} is missing: run the workspace's tests (cargo test --workspace)",
        bin.display()
    );
    bin
}

/// The SITL operator's key, copied private into `dir` so the CLI's
/// counter file lands there and not in the checkout.
fn operator_key(dir: &Path) -> String {
    use std::os::unix::fs::PermissionsExt;
    let key = dir.join("sitl-operator.key");
    std::fs::copy(root().join("config/sitl-operator.key"), &key).unwrap();
    std::fs::set_permissions(&key, std::fs::Permissions::from_mode(0o600)).unwrap();
    key.to_str().unwrap().to_string()
}

/// The SITL observer's key, copied private into `dir`.
fn observer_key(dir: &Path) -> String {
    use std::os::unix::fs::PermissionsExt;
    let key = dir.join("sitl-observer.key");
    std::fs::copy(root().join("config/sitl-observer.key"), &key).unwrap();
    std::fs::set_permissions(&key, std::fs::Permissions::from_mode(0o600)).unwrap();
    key.to_str().unwrap().to_string()
}

fn spawn_daemon(dir: &Path, operator_port: u16, feed: std::net::SocketAddr) -> DaemonProcess {
    let log = std::fs::File::create(dir.join("mxd.log")).unwrap();
    // No vehicle answers on this port: the daemon waits DISCONNECTED, and
    // its operator bridge and scan controller run all the same.
    let connect = format!("udpin:127.0.0.1:{}", free_udp().port());
    Command::new(env!("CARGO_BIN_EXE_mxd"))
        .args(["run", "--sitl", "--log-format", "json", "--config"])
        .arg(root().join("config/sitl-daemon.toml"))
        .args(["--connect", &connect])
        .args(["--health-listen", "127.0.0.1:0"])
        .args(["--operator-listen", &format!("127.0.0.1:{operator_port}")])
        .args(["--scan-feed", &feed.to_string()])
        .arg("--data-dir")
        .arg(dir.join("data"))
        .arg("--map-objects")
        .arg(root().join("config/map-objects.json"))
        .stdout(Stdio::null())
        .stderr(log)
        .spawn()
        .map(DaemonProcess)
        .expect("mxd runs")
}

fn operator(args: &[&str]) -> Output {
    Command::new(operator_bin()).args(args).output().unwrap()
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn target_commands_from_the_cli_reach_the_daemons_scan_controller() {
    let dir = std::env::temp_dir().join(format!("mxd-tests/operator-cli-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).unwrap();
    let key = operator_key(&dir);
    let port = free_port();
    let feed = free_udp();
    let _daemon = spawn_daemon(&dir, port, feed);
    let url = format!("ws://127.0.0.1:{port}/");

    let mut watch = Command::new(operator_bin())
        .args(["watch", &url, "--operator", "sitl-operator", "--key", &key])
        .stdout(Stdio::piped())
        .stderr(Stdio::null())
        .spawn()
        .unwrap();
    let (tx, lines) = mpsc::channel::<String>();
    let out = watch.stdout.take().unwrap();
    std::thread::spawn(move || {
        for line in BufReader::new(out).lines().map_while(Result::ok) {
            if tx.send(line).is_err() {
                break;
            }
        }
    });
    let mut seen = Vec::new();
    let mut wait_for = |needle: &str, timeout: Duration| {
        let deadline = Instant::now() + timeout;
        loop {
            let left = deadline.saturating_duration_since(Instant::now());
            match lines.recv_timeout(left) {
                Ok(l) => {
                    seen.push(l.clone());
                    if l.contains(needle) {
                        return l;
                    }
                }
                Err(_) => panic!("watch never printed {needle}; printed {seen:#?}"),
            }
        }
    };
    wait_for("connected", Duration::from_secs(20));

    // A vehicle and a person some 400 m from the simulated field's home.
    let detector = Detector::new(feed).await;
    let car = LatLon::new(-35.3600, 149.1680);
    let person = LatLon::new(-35.3660, 149.1620);
    let shown = Instant::now();
    let (car_id, person_id) = loop {
        detector.sight(1, "vehicle", car).await;
        detector.sight(2, "person", person).await;
        let line = wait_for("target candidate", Duration::from_secs(20));
        let id = |l: &str| {
            l.split("target candidate ")
                .nth(1)
                .and_then(|r| r.split(':').next())
                .map(str::to_string)
                .unwrap()
        };
        if line.contains("person") {
            let person_id = id(&line);
            let car_line = wait_for("vehicle at", Duration::from_secs(5));
            break (id(&car_line), person_id);
        }
        if line.contains("vehicle at") {
            let car_id = id(&line);
            let person_line = wait_for("person at", Duration::from_secs(5));
            break (car_id, id(&person_line));
        }
        assert!(shown.elapsed() < Duration::from_secs(20), "no candidates");
    };
    let hint = wait_for("confirm-target", Duration::from_secs(5));
    assert!(
        hint.contains(&format!("mxd-operator confirm-target {url} --candidate ")),
        "{hint}"
    );

    let signed = |cmd: &str, candidate: Option<&str>| {
        let mut a = vec![
            cmd.to_string(),
            url.clone(),
            "--key".into(),
            key.clone(),
            "--operator".into(),
            "sitl-operator".into(),
            "--rationale".into(),
            "seen on camera".into(),
        ];
        if let Some(c) = candidate {
            a.extend(["--candidate".to_string(), c.to_string()]);
        }
        let a: Vec<&str> = a.iter().map(String::as_str).collect();
        let out = operator(&a);
        (
            out.status.code(),
            String::from_utf8_lossy(&out.stdout).into_owned(),
        )
    };

    let (code, text) = signed("reject-target", Some(&person_id));
    assert_eq!(code, Some(0), "{text}");
    assert!(text.contains("accepted by the executor"), "{text}");
    let (code, text) = signed("confirm-target", Some(&car_id));
    assert_eq!(code, Some(0), "{text}");
    assert!(text.contains("accepted by the executor"), "{text}");
    // The scan controller's own refusals come back as they are.
    let (code, text) = signed("confirm-target", Some(&person_id));
    assert_eq!(code, Some(1), "{text}");
    assert!(
        text.contains(&format!(
            "candidate {} was rejected",
            person_id.split('/').nth(1).unwrap()
        )),
        "{text}"
    );
    let (code, text) = signed("follow", Some(&car_id));
    assert_eq!(code, Some(1), "{text}");
    assert!(text.contains("only allowed in FLY_MISSION"), "{text}");
    let (code, text) = signed("release", None);
    assert_eq!(code, Some(1), "{text}");
    assert!(text.contains("not following any target"), "{text}");
    let (code, text) = signed("reject-target", Some("not-a-number"));
    assert_eq!(code, Some(1), "{text}");
    assert!(
        text.contains("is not a candidate vehicle \"sitl-copter\" proposed"),
        "{text}"
    );

    // The candidate id names this vehicle and flight: the same number for
    // another vehicle, or another flight of this one, decides nothing.
    assert!(car_id.starts_with("sitl-copter/"), "{car_id}");
    let (flight, n) = car_id["sitl-copter/".len()..].split_once('-').unwrap();
    for other in [
        format!("another-drone/{flight}-{n}"),
        format!("sitl-copter/{}-{n}", flight.parse::<u64>().unwrap() - 1),
    ] {
        let (code, text) = signed("confirm-target", Some(&other));
        assert_eq!(code, Some(1), "{other}: {text}");
        assert!(
            text.contains("another-drone") || text.contains("not this one"),
            "{other}: {text}"
        );
    }

    // A command signed for another vehicle is refused by the bridge, and an
    // observer's battery override by its role.
    let out = operator(&[
        "rtl",
        &url,
        "--key",
        &key,
        "--operator",
        "sitl-operator",
        "--vehicle",
        "another-drone",
        "--rationale",
        "read off another link",
    ]);
    let text = String::from_utf8_lossy(&out.stdout);
    assert_eq!(out.status.code(), Some(1), "{text}");
    assert!(text.contains("[wrong_vehicle]"), "{text}");
    let observer = observer_key(&dir);
    let out = operator(&[
        "override-battery",
        &url,
        "--floor",
        "20",
        "--key",
        &observer,
        "--operator",
        "sitl-observer",
        "--rationale",
        "I only watch",
    ]);
    let text = String::from_utf8_lossy(&out.stdout);
    assert_eq!(out.status.code(), Some(1), "{text}");
    assert!(
        text.contains("[not_permitted]") && text.contains("role observe"),
        "{text}"
    );

    // The watch shows the confirmed candidate again, with follow and release.
    let confirmed = wait_for("; confirmed", Duration::from_secs(10));
    assert!(
        confirmed.contains(&format!("target candidate {car_id}: vehicle")),
        "{confirmed}"
    );
    let _ = watch.kill();
    let _ = watch.wait();
}

/// The SITL configuration enrols the simulator's keys, whose private halves
/// are in the repository: without `--sitl` the daemon refuses to start,
/// naming the operator and why.
#[test]
fn the_simulators_keys_are_refused_outside_the_simulator() {
    let dir = std::env::temp_dir().join(format!("mxd-tests/sitl-key-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).unwrap();
    let out = Command::new(env!("CARGO_BIN_EXE_mxd"))
        .args(["run", "--config"])
        .arg(root().join("config/sitl-daemon.toml"))
        .args([
            "--connect",
            &format!("udpin:127.0.0.1:{}", free_udp().port()),
        ])
        .args(["--health-listen", "127.0.0.1:0"])
        .args(["--operator-listen", &format!("127.0.0.1:{}", free_port())])
        .arg("--data-dir")
        .arg(dir.join("data"))
        .output()
        .unwrap();
    let err = String::from_utf8_lossy(&out.stderr);
    assert_eq!(out.status.code(), Some(78), "{err}");
    assert!(
        err.contains("sitl-operator") && err.contains("simulator key"),
        "{err}"
    );
}

/// SIGHUP reads the operator list again: a file that does not load changes
/// nothing (the operator still commands), one without the operator revokes
/// it without a restart.
#[test]
fn sighup_reloads_the_operator_list_and_a_bad_file_changes_nothing() {
    let dir = std::env::temp_dir().join(format!("mxd-tests/sighup-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).unwrap();
    let key = operator_key(&dir);
    let original = std::fs::read_to_string(root().join("config/sitl-daemon.toml")).unwrap();
    let config = dir.join("mxd.toml");
    std::fs::write(&config, &original).unwrap();
    let port = free_port();
    let log = dir.join("mxd.log");
    let mut daemon = DaemonProcess(
        Command::new(env!("CARGO_BIN_EXE_mxd"))
            .args(["run", "--sitl", "--log-format", "json", "--config"])
            .arg(&config)
            .arg("--mission")
            .arg(root().join("config/missions/copter-survey.json"))
            .args([
                "--connect",
                &format!("udpin:127.0.0.1:{}", free_udp().port()),
            ])
            .args(["--health-listen", "127.0.0.1:0"])
            .args(["--operator-listen", &format!("127.0.0.1:{port}")])
            .arg("--data-dir")
            .arg(dir.join("data"))
            .stdout(Stdio::null())
            .stderr(std::fs::File::create(&log).unwrap())
            .spawn()
            .unwrap(),
    );
    let url = format!("ws://127.0.0.1:{port}/");
    let rtl = || {
        let out = operator(&[
            "rtl",
            &url,
            "--key",
            &key,
            "--operator",
            "sitl-operator",
            "--rationale",
            "checking my key",
        ]);
        (
            out.status.code(),
            format!(
                "{}{}",
                String::from_utf8_lossy(&out.stdout),
                String::from_utf8_lossy(&out.stderr)
            ),
        )
    };
    // The executor answers (the vehicle is not up): the bridge took it.
    let started = Instant::now();
    let text = loop {
        let (code, text) = rtl();
        if code == Some(1) {
            break text;
        }
        assert!(started.elapsed() < Duration::from_secs(20), "{text}");
        std::thread::sleep(Duration::from_millis(200));
    };
    assert!(text.contains("rejected by the executor"), "{text}");
    let hup = |expect: &str| {
        let before = std::fs::read_to_string(&log)
            .unwrap()
            .matches("SIGHUP")
            .count();
        let pid = daemon.id().to_string();
        assert!(
            Command::new("kill")
                .args(["-HUP", &pid])
                .status()
                .unwrap()
                .success()
        );
        let deadline = Instant::now() + Duration::from_secs(10);
        loop {
            let text = std::fs::read_to_string(&log).unwrap();
            if text.matches("SIGHUP").count() > before {
                let line = text
                    .lines()
                    .rfind(|l| l.contains("SIGHUP"))
                    .unwrap()
                    .to_string();
                assert!(line.contains(expect), "{line}");
                return;
            }
            assert!(Instant::now() < deadline, "no SIGHUP line in {text}");
            std::thread::sleep(Duration::from_millis(100));
        }
    };

    std::fs::write(
        &config,
        original.replace("role = \"command\"", "role = \"admiral\""),
    )
    .unwrap();
    hup("the old one stays");
    let (code, text) = rtl();
    assert_eq!(code, Some(1), "{text}");
    assert!(text.contains("rejected by the executor"), "{text}");

    let revoked = original.replace("id = \"sitl-operator\"", "id = \"someone-else\"");
    std::fs::write(&config, revoked).unwrap();
    hup("operator list reloaded");
    let (code, text) = rtl();
    assert_eq!(code, Some(3), "{text}");
    // A revoked key cannot even open a session (one answer for every bad hello).
    assert!(text.contains("unauthenticated"), "{text}");
    assert!(
        daemon.try_wait().unwrap().is_none(),
        "the daemon kept running"
    );
}
