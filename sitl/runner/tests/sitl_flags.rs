//! What a new user types, through the real binaries: `mxd-sitl fly
//! --acknowledge-degraded` flying QGroundControl's own ArduCopter SITL test
//! plan (no fence, so the BIT is DEGRADED) to DONE, the hint it gives
//! without the flag, and `mxd check-mission` reading ArduPilot's own
//! `QGC WPL 110` mission saved as `mission.txt`.

use std::path::{Path, PathBuf};
use std::process::Output;

fn root() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("../..")
}

fn run_dir(name: &str) -> PathBuf {
    let dir = std::env::temp_dir().join(format!(
        "mxd-tests/sitl-flags-{name}-{}",
        std::process::id()
    ));
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).unwrap();
    dir
}

/// The flight binary, built beside `mxd-sitl` by the workspace (`just test`,
/// `cargo test --workspace`).
fn mxd_bin() -> PathBuf {
    let bin = Path::new(env!("CARGO_BIN_EXE_mxd-sitl")).with_file_name("mxd");
    assert!(
        bin.is_file(),
        "{} is missing: run the workspace's tests (cargo test --workspace)",
        bin.display()
    );
    bin
}

fn mxd_sitl(args: &[&str]) -> (Output, String) {
    run(Path::new(env!("CARGO_BIN_EXE_mxd-sitl")), args)
}

fn run(bin: &Path, args: &[&str]) -> (Output, String) {
    let out = std::process::Command::new(bin)
        .current_dir(root())
        .args(args)
        .output()
        .expect("the binary runs");
    let text = format!(
        "{}{}",
        String::from_utf8_lossy(&out.stdout),
        String::from_utf8_lossy(&out.stderr)
    );
    (out, text)
}

const QGC_COPTER_PLAN: &str =
    "crates/core/tests/fixtures/qgc-upstream/ArduPilotSITL-ArduCopter.plan";
/// The flat field declared, so the plan's terrain-relative items are flown.
const FLAT_CONFIG: &str = "tests/fixtures/sitl-copter-flat-terrain.toml";

/// `mxd-sitl fly copter` with QGC's plan; some 20 km of route at 10 m/s.
fn sitl_args<'a>(out: &'a str, timeout: &'a str) -> Vec<&'a str> {
    vec![
        "fly",
        "copter",
        "--config",
        FLAT_CONFIG,
        "--mission",
        QGC_COPTER_PLAN,
        "--speedup",
        "60",
        "--timing",
        "fast",
        "--timeout",
        timeout,
        "--param",
        "BATT_CAPACITY=60000",
        "--out",
        out,
    ]
}

#[test]
fn acknowledge_degraded_flies_qgroundcontrols_own_plan_to_done() {
    let dir = run_dir("ack");
    let out = dir.to_str().unwrap();
    let mut args = sitl_args(out, "3m");
    args.push("--acknowledge-degraded");
    let started = std::time::Instant::now();
    let (status, text) = mxd_sitl(&args);
    assert!(status.status.success(), "{text}");
    assert!(
        text.contains("state BitDegraded") || text.contains("DEGRADED"),
        "{text}"
    );
    assert!(text.contains("state Done"), "{text}");
    assert!(
        !text.contains("run again with --acknowledge-degraded"),
        "{text}"
    );
    eprintln!(
        "flew to DONE in {:.1} s wall",
        started.elapsed().as_secs_f64()
    );
}

#[test]
fn without_the_flag_a_degraded_bit_names_the_flag_and_the_operator_command() {
    let dir = run_dir("noack");
    let (status, text) = mxd_sitl(&sitl_args(dir.to_str().unwrap(), "15s"));
    assert!(!status.status.success(), "{text}");
    assert!(text.contains("--acknowledge-degraded"), "{text}");
    assert!(text.contains("mxd-operator ack-bit"), "{text}");
    assert!(!text.contains("state Done"), "{text}");
}

#[test]
fn check_mission_reads_a_qgc_wpl_file_whatever_its_name() {
    let dir = run_dir("check");
    let txt = dir.join("mission.txt");
    std::fs::copy(
        root().join("tests/fixtures/missions/ardupilot-autotest-do-change-speed.waypoints"),
        &txt,
    )
    .unwrap();
    let (status, text) = run(
        &mxd_bin(),
        &[
            "check-mission",
            txt.to_str().unwrap(),
            "--config",
            "config/mxd.toml",
        ],
    );
    assert!(status.status.success(), "{text}");
    assert!(text.contains("is valid"), "{text}");
    assert!(!text.contains("not valid JSON"), "{text}");
}
