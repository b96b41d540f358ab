//! The harness every flight test uses.
//!
//! A flight here is `mxd_sitl_runner::sitl::fly`, the same runner as `mxd-sitl fly`: the
//! simulated vehicle on an ephemeral loopback UDP port, the daemon's link and
//! executor actors against it, the operator console's heartbeats, and the
//! report folder at the end. Tests differ only in vehicle, configuration,
//! scenario and speedup, so they build [`SitlOptions`] here (quiet, bounded,
//! a report folder of their own) and share the assertions, which print the
//! outcome, the timeline and the report folder when they fail.

#![allow(dead_code)]

use std::path::{Path, PathBuf};
use std::sync::OnceLock;
use std::time::{Duration, SystemTime, UNIX_EPOCH};

use mavlink::dialects::ardupilotmega::MavMessage;
use mxd_core::config::Config;
use mxd_core::executor::{Alert, AlertKind, Command, FlightState, Notice, Output, Variant};
use mxd_core::health::HealthColor;
use mxd_core::intent::Intent;
use mxd_core::mission::{Mission, import_plan};
use mxd_core::position::{LatLon, Location};
use mxd_core::safety::Rule;
use mxd_link::frame::FrameParser;
use mxd_link::tlog::read_tlog;
use mxd_sitl::{LandedState, Snapshot, Timing};
use mxd_sitl_runner::sitl::{FlightResult, Outcome, SitlOptions, SitlVehicle};

/// Sim seconds per wall second for most flights: a copter survey takes about
/// 12 s of wall time, and the executor's wall-clock timeouts (5 s commands,
/// 30 s uploads) stay far from anything the sim does at this rate.
pub const SPEEDUP: f64 = 25.0;

/// The runner gives up (Outcome::TimedOut) after this much wall time.
pub const FLIGHT_TIMEOUT: Duration = Duration::from_secs(90);

/// Beyond the runner's own bound: starting and stopping the sim and the
/// actors, and writing the report.
const HARNESS_MARGIN: Duration = Duration::from_secs(30);

/// The repository root, which the runner resolves config and scenario paths against.
pub fn root() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR"))
        .parent()
        .expect("tests/ has a parent")
        .to_path_buf()
}

pub fn fixture(name: &str) -> PathBuf {
    root().join("tests/fixtures").join(name)
}

pub fn scenario(name: &str) -> PathBuf {
    root().join("sitl/scenarios").join(name)
}

/// A fresh, empty report folder for one test (and this process).
pub fn report_dir(test: &str) -> PathBuf {
    let dir = std::env::temp_dir()
        .join("mxd-tests")
        .join(format!("{test}-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    dir
}

/// A MAVLink 2 signing key made from `passphrase` (mode 0600) and a copy of
/// `config/sitl-copter.toml` that flies with it, in a folder of the test's
/// own: (key file, configuration).
pub fn signed_copter_config(test: &str, passphrase: &str) -> (PathBuf, PathBuf) {
    use std::os::unix::fs::PermissionsExt;

    let keys = report_dir(test);
    std::fs::create_dir_all(&keys).expect("key folder");
    let key_file = keys.join("signing.key");
    std::fs::write(&key_file, format!("{passphrase}\n")).expect("key written");
    std::fs::set_permissions(&key_file, std::fs::Permissions::from_mode(0o600)).expect("key mode");
    let config = keys.join("sitl-copter-signed.toml");
    let text = std::fs::read_to_string(root().join("config/sitl-copter.toml"))
        .expect("config/sitl-copter.toml");
    let text = text.replacen(
        "[link]\n",
        &format!(
            "[link]\nsigning_key_file = {:?}\n",
            key_file.display().to_string()
        ),
        1,
    );
    std::fs::write(&config, text).expect("config written");
    (key_file, config)
}

/// Asserts every frame of the flight's tlog, both ways, is MAVLink 2 and
/// signed, and that the link refused none; returns how many were mxd's
/// (component 191) and the vehicle's (component 1).
pub fn assert_all_signed(f: &Flown) -> (usize, usize) {
    let path = f.result.report_dir.join("flight.tlog");
    let records = mxd_link::tlog::read_tlog(&path).expect("flight.tlog");
    let (mut ours, mut vehicle) = (0, 0);
    for r in &records {
        let frame = &r.frame;
        assert!(
            frame[0] == 0xFD && frame[2] & 0x01 != 0,
            "an unsigned frame crossed the link: {frame:02x?}"
        );
        match frame[6] {
            191 => ours += 1,
            1 => vehicle += 1,
            _ => {}
        }
    }
    let stats = &f.result.link_stats;
    assert_eq!(
        (
            stats.rx_unsigned_refused,
            stats.rx_bad_signature,
            stats.rx_replayed
        ),
        (0, 0, 0),
        "{stats:?}"
    );
    (ours, vehicle)
}

/// Quiet, bounded options for `vehicle` at [`SPEEDUP`] with the runner's
/// ArduPilot timing, reporting into a folder named after `test`.
pub fn options(vehicle: SitlVehicle, test: &str) -> SitlOptions {
    let mut opts = SitlOptions::new(vehicle);
    opts.root = Some(root());
    opts.speedup = SPEEDUP;
    opts.timing = Timing::ArduPilot;
    opts.progress = false;
    opts.timeout = FLIGHT_TIMEOUT;
    opts.out_dir = Some(report_dir(test));
    opts
}

/// Sets `opts` up for a test on tokio's paused clock
/// (`#[tokio::test(start_paused = true)]`): the vehicle at speed-up 1
/// steps on that clock with the actors, so the flight's times are exact
/// and it takes only its CPU; the runner's bound is virtual time too.
pub fn on_virtual_clock(opts: &mut SitlOptions) {
    opts.speedup = 1.0;
    opts.timeout = VIRTUAL_FLIGHT_TIMEOUT;
}

/// The runner's bound on a virtual-clock flight: half an hour of the
/// vehicle's time (the longest plain flight here is under six minutes).
pub const VIRTUAL_FLIGHT_TIMEOUT: Duration = Duration::from_secs(1_800);

/// A flight and the wall-clock window it ran in.
#[derive(Debug)]
pub struct Flown {
    pub result: FlightResult,
    pub opts: SitlOptions,
    pub started_unix_s: f64,
    pub ended_unix_s: f64,
}

impl Flown {
    pub fn final_state(&self) -> &Snapshot {
        &self
            .result
            .sim
            .as_ref()
            .expect("the runner flew its own simulated vehicle")
            .final_state
    }

    /// The mission the flight flew, as the runner loaded it.
    pub fn mission(&self) -> Mission {
        self.loaded().mission
    }

    pub fn config(&self) -> Config {
        self.loaded().config
    }

    fn loaded(&self) -> mxd::load::Loaded {
        let config = self.opts.config.clone().unwrap_or_else(|| {
            root().join(match self.opts.vehicle {
                SitlVehicle::Plane => "config/sitl-plane.toml",
                SitlVehicle::Copter | SitlVehicle::Px4 => "config/sitl-copter.toml",
            })
        });
        mxd::load::load(&config, self.opts.mission.as_deref()).expect("the flight's config loads")
    }

    /// Outcome, timeline, last executor commands and the report folder, for
    /// assertion messages.
    pub fn describe(&self) -> String {
        let r = &self.result;
        let tail: Vec<String> = r
            .commands
            .iter()
            .rev()
            .take(12)
            .rev()
            .map(|(t, c)| format!("  {t:>6} ms {}", short(c)))
            .collect();
        format!(
            "outcome {:?}\nstates {}\nreached {:?}\nlast commands:\n{}\nreport {}",
            r.outcome,
            state_names(&r.states()).join(" → "),
            r.waypoints_reached,
            tail.join("\n"),
            r.report_dir.display()
        )
    }

    /// Every command of this kind with its time, in order.
    pub fn commands_where(&self, pick: impl Fn(&Output) -> bool) -> Vec<(u64, &Output)> {
        self.result
            .commands
            .iter()
            .filter(|(_, c)| pick(c))
            .map(|(t, c)| (*t, c))
            .collect()
    }

    /// Every autopilot command `pick` chooses, with its time, in order.
    pub fn sent(&self, pick: impl Fn(&Intent) -> bool) -> Vec<(u64, &Intent)> {
        self.result
            .commands
            .iter()
            .filter_map(|(t, c)| c.intent().filter(|i| pick(i)).map(|i| (*t, i)))
            .collect()
    }

    pub fn uploads(&self) -> Vec<u64> {
        self.commands_where(|c| matches!(c, Output::Command(Command::UploadMission { .. })))
            .into_iter()
            .map(|(t, _)| t)
            .collect()
    }

    pub fn alerts(&self, kind: AlertKind) -> Vec<(u64, &Alert)> {
        self.result
            .commands
            .iter()
            .filter_map(|(t, c)| match c {
                Output::Notice(Notice::Alert(a)) if a.kind == kind => Some((*t, a)),
                _ => None,
            })
            .collect()
    }

    pub fn health_changes(&self) -> Vec<(u64, HealthColor, &str)> {
        self.result
            .commands
            .iter()
            .filter_map(|(t, c)| match c {
                Output::Notice(Notice::HealthChanged { color, reason }) => {
                    Some((*t, *color, reason.as_str()))
                }
                _ => None,
            })
            .collect()
    }
}

fn short(c: &Output) -> String {
    match c {
        Output::Command(Command::UploadMission { id, plan, .. }) => {
            format!("UploadMission {{ {id}, {} items }}", plan.items.len())
        }
        other => format!("{other:?}"),
    }
}

fn unix_now_s() -> f64 {
    SystemTime::now()
        .duration_since(UNIX_EPOCH)
        .map(|d| d.as_secs_f64())
        .unwrap_or(0.0)
}

/// Flies `opts` under the wall bound; panics with the runner's error if the
/// flight could not be flown at all (a judged failure is an `Outcome`).
pub async fn fly(opts: SitlOptions) -> Flown {
    fly_allowing(opts, &[]).await
}

/// As [`fly`], where the test makes the flight break `allowed` on purpose
/// (a vehicle scripted to refuse RTL): every other safety rule must hold.
pub async fn fly_allowing(opts: SitlOptions, allowed: &[Rule]) -> Flown {
    let flown = fly_unjudged(opts).await;
    assert_safe(&flown, allowed);
    flown
}

/// The safety judge's verdicts for the flight (`safety.json`), each rule
/// held or not put to the test, but for `allowed`.
pub fn assert_safe(f: &Flown, allowed: &[Rule]) {
    let verdicts = f
        .result
        .safety
        .as_ref()
        .unwrap_or_else(|| panic!("the flight was not judged (no tlog?)\n{}", f.describe()));
    for v in verdicts {
        eprintln!("  safety {v}");
    }
    let broken = mxd_core::safety::broken(verdicts, allowed);
    assert!(
        broken.is_empty(),
        "the flight broke safety rules:\n  {}\n{}",
        broken.join("\n  "),
        f.describe()
    );
}

pub async fn fly_unjudged(opts: SitlOptions) -> Flown {
    let bound = opts.timeout + HARNESS_MARGIN;
    let started_unix_s = unix_now_s();
    let result = tokio::time::timeout(bound, mxd_sitl_runner::sitl::fly(opts.clone()))
        .await
        .unwrap_or_else(|_| panic!("flight still running after {bound:?} of wall time"))
        .unwrap_or_else(|e| panic!("the runner could not fly: {e:#}"));
    let flown = Flown {
        result,
        opts,
        started_unix_s,
        ended_unix_s: unix_now_s(),
    };
    // Shown with --nocapture (and on failure): what each flight cost.
    eprintln!(
        "flight {} took {:.1} s of wall time: {:?}",
        flown.result.report_dir.display(),
        flown.ended_unix_s - flown.started_unix_s,
        flown.result.outcome
    );
    flown
}

/// The plain copter flight (ArduCopter profile, ArduPilot timing), flown
/// once per test run and shared by the tests that only read it.
pub fn copter_flight() -> &'static Flown {
    static FLIGHT: OnceLock<Result<Flown, String>> = OnceLock::new();
    let flown = FLIGHT.get_or_init(|| {
        let runtime = tokio::runtime::Builder::new_multi_thread()
            .worker_threads(2)
            .enable_all()
            .build()
            .map_err(|e| format!("cannot start a tokio runtime: {e}"))?;
        let flown = runtime.block_on(fly(options(SitlVehicle::Copter, "copter")));
        // The actors and the sim are stopped; nothing of the flight outlives
        // the runtime but its result.
        Ok(flown)
    });
    match flown {
        Ok(flown) => flown,
        Err(e) => panic!("the shared copter flight failed: {e}"),
    }
}

pub fn state_names(states: &[FlightState]) -> Vec<&'static str> {
    states.iter().map(|s| s.as_str()).collect()
}

/// The flight ended as a user would call a success: DONE with every
/// waypoint reported reached, in order.
pub fn assert_completed(f: &Flown) {
    assert_eq!(
        f.result.outcome,
        Outcome::Completed,
        "flight did not complete\n{}",
        f.describe()
    );
    // A landing ends the flight rather than being reached.
    let planned: Vec<u32> = f
        .mission()
        .waypoints
        .iter()
        .filter(|w| w.action != mxd_core::mission::WaypointAction::Land)
        .map(|w| w.id)
        .collect();
    // An operator's middle waypoints are flown on the way; the mission's own
    // must all be reached, in order.
    let mission_reached: Vec<u32> = f
        .result
        .waypoints_reached
        .iter()
        .copied()
        .filter(|id| planned.contains(id))
        .collect();
    assert_eq!(
        mission_reached,
        planned,
        "waypoints not reached in order\n{}",
        f.describe()
    );
}

/// The timeline is exactly the seed's sequence for `variant`, nothing
/// repeated, skipped or reset.
pub fn assert_sequence(f: &Flown, variant: Variant) {
    assert_eq!(
        state_names(&f.result.states()),
        state_names(variant.sequence()),
        "timeline is not the seed's {variant:?} sequence\n{}",
        f.describe()
    );
}

/// How the flight ended for the vehicle: the simulated vehicle's own final
/// state when it was ours, else the last telemetry mxd had of the real one.
#[derive(Debug)]
pub struct VehicleEnd {
    pub on_ground: bool,
    pub armed: bool,
    pub alt_rel_m: f64,
    pub at: Option<LatLon>,
}

impl Flown {
    pub fn vehicle_end(&self) -> VehicleEnd {
        if let Some(sim) = &self.result.sim {
            let s = &sim.final_state;
            return VehicleEnd {
                on_ground: s.landed == LandedState::OnGround,
                armed: s.armed,
                alt_rel_m: s.alt_rel_m,
                at: Some(LatLon::new(s.lat_deg, s.lon_deg)),
            };
        }
        let t = &self.result.final_telemetry;
        VehicleEnd {
            on_ground: matches!(
                t.landed,
                mxd_core::telemetry::LandedState::OnGround
                    | mxd_core::telemetry::LandedState::Unknown
            ),
            armed: t.armed,
            alt_rel_m: t.position.map_or(f64::NAN, |p| p.alt_rel_m),
            at: t.position.map(|p| LatLon::new(p.lat_deg, p.lon_deg)),
        }
    }
}

/// On the ground, disarmed, within `radius_m` of the mission's return point
/// (the simulated vehicle's own state, or the real one's last telemetry).
pub fn assert_landed_disarmed_near_return(f: &Flown, radius_m: f64) {
    assert_landed_disarmed_near(f, f.mission().return_point.lat_lon(), radius_m);
}

/// On the ground, disarmed, within `radius_m` of `ret`.
pub fn assert_landed_disarmed_near(f: &Flown, ret: LatLon, radius_m: f64) {
    let end = f.vehicle_end();
    assert!(
        end.on_ground,
        "vehicle not on the ground: {end:?}\n{}",
        f.describe()
    );
    assert!(!end.armed, "vehicle still armed: {end:?}\n{}", f.describe());
    assert!(
        end.alt_rel_m.abs() < 2.0,
        "vehicle {:.1} m above home: {end:?}",
        end.alt_rel_m
    );
    let off_m = end
        .at
        .map(|p| ret.distance_m(&p))
        .unwrap_or_else(|| panic!("no final position: {end:?}\n{}", f.describe()));
    eprintln!("landed and disarmed {off_m:.1} m from the landing point");
    assert!(
        off_m <= radius_m,
        "vehicle landed {off_m:.1} m from {ret:?} (allowed {radius_m} m): {end:?}\n{}",
        f.describe()
    );
}

/// The flown track passes within `radius_m` (horizontally) of every
/// waypoint, in the mission's order: the vehicle went there, whatever the
/// link reported.
pub fn assert_track_visits_waypoints_in_order(f: &Flown, radius_m: f64) {
    let track = &f.result.track;
    let mut from = 0;
    for waypoint in &f.mission().waypoints {
        let target = waypoint.location.lat_lon();
        let hit = track[from..]
            .iter()
            .position(|p| target.distance_m(&LatLon::new(p.lat_deg, p.lon_deg)) <= radius_m);
        match hit {
            Some(i) => from += i,
            None => panic!(
                "the track ({} samples) does not pass within {radius_m} m of waypoint {} after sample {from}\n{}",
                track.len(),
                waypoint.id,
                f.describe()
            ),
        }
    }
}

/// The report folder holds every file a reviewer opens, and they say what
/// the flight did.
pub fn assert_report(f: &Flown) {
    let dir = &f.result.report_dir;
    let read = |name: &str| {
        std::fs::read_to_string(dir.join(name))
            .unwrap_or_else(|e| panic!("{} in {}: {e}", name, dir.display()))
    };

    let timeline: Vec<String> = read("timeline.jsonl")
        .lines()
        .map(|line| {
            let v: serde_json::Value = serde_json::from_str(line)
                .unwrap_or_else(|e| panic!("timeline line {line:?} is not JSON: {e}"));
            assert!(v["t_ms"].is_u64(), "timeline line without t_ms: {line}");
            v["state"].as_str().unwrap_or_default().to_string()
        })
        .collect();
    let expected: Vec<String> = f.result.states().iter().map(|s| format!("{s:?}")).collect();
    assert_eq!(timeline, expected, "timeline.jsonl differs from the flight");

    let geojson: serde_json::Value =
        serde_json::from_str(&read("flight.geojson")).expect("flight.geojson is JSON");
    assert_eq!(geojson["type"], "FeatureCollection");
    let features = geojson["features"].as_array().expect("features array");
    let layer = |name: &str| {
        features
            .iter()
            .filter(|feature| feature["properties"]["layer"] == name)
            .collect::<Vec<_>>()
    };
    let mission = f.mission();
    let fences = layer("fence");
    assert_eq!(fences.len(), mission.fences.len(), "fence features");
    for fence in &fences {
        assert_eq!(fence["geometry"]["type"], "Polygon");
        let ring = fence["geometry"]["coordinates"][0]
            .as_array()
            .expect("fence ring");
        assert!(ring.len() >= 4, "fence ring too short: {fence}");
        assert_eq!(ring.first(), ring.last(), "fence ring not closed");
    }
    // Every kind of fence the mission has (QGC's test plans have none).
    for (kind, fence_kind) in [
        ("inclusion", mxd_core::mission::FenceKind::Inclusion),
        ("exclusion", mxd_core::mission::FenceKind::Exclusion),
    ] {
        if !mission.fences.iter().any(|f| f.kind == fence_kind) {
            continue;
        }
        assert!(
            fences.iter().any(|x| x["properties"]["kind"] == kind),
            "no {kind} fence in flight.geojson"
        );
    }
    let route = layer("planned_route");
    assert_eq!(route.len(), 1, "one planned route");
    // A planned mission's route is the one its items fly (loops unrolled,
    // loiter circles and splines sampled); a built one's its waypoints and home.
    let route_points = if mission.is_planned() {
        let home = mission.return_point.lat_lon();
        mxd_core::mission::route::flown_route(&mission.items, home, home)
            .expect("the route of a validated mission")
            .points
            .len()
    } else {
        mission.waypoints.len() + 1
    };
    assert_eq!(
        route[0]["geometry"]["coordinates"].as_array().map(Vec::len),
        Some(route_points),
        "route = the flown route"
    );
    let track = layer("flown_track");
    assert_eq!(track.len(), 1, "one flown track");
    let samples = track[0]["geometry"]["coordinates"]
        .as_array()
        .expect("track coordinates");
    assert!(samples.len() > 10, "track has {} samples", samples.len());
    let max_alt_m = samples
        .iter()
        .filter_map(|p| p[2].as_f64())
        .fold(f64::MIN, f64::max);
    assert!(
        max_alt_m >= mission.takeoff_alt_m - 2.0,
        "the track never climbed: max {max_alt_m} m"
    );
    let reached_features = layer("waypoint")
        .iter()
        .filter(|w| w["properties"]["reached"] == true)
        .count();
    let mission_ids: Vec<u32> = mission.waypoints.iter().map(|w| w.id).collect();
    assert_eq!(
        reached_features,
        f.result
            .waypoints_reached
            .iter()
            .filter(|id| mission_ids.contains(id))
            .count()
    );

    let svg = read("map.svg");
    assert!(svg.starts_with("<svg"), "map.svg is not an SVG");
    assert!(svg.trim_end().ends_with("</svg>"), "map.svg is truncated");
    assert!(
        svg.contains(&mission.id.0),
        "map.svg does not name the mission"
    );

    let summary: serde_json::Value =
        serde_json::from_str(&read("summary.json")).expect("summary.json is JSON");
    assert_eq!(summary["mission_id"], mission.id.0.as_str());
    assert_eq!(
        summary["waypoints_reached"]
            .as_array()
            .map(|a| a.iter().filter_map(|v| v.as_u64()).collect::<Vec<_>>()),
        Some(
            f.result
                .waypoints_reached
                .iter()
                .map(|&id| u64::from(id))
                .collect()
        )
    );
    assert_eq!(
        summary["states"].as_array().map(Vec::len),
        Some(expected.len())
    );

    let tlog = std::fs::read(dir.join("flight.tlog")).expect("flight.tlog");
    assert!(tlog.len() > 10_000, "flight.tlog has {} bytes", tlog.len());
    let first_us = u64::from_be_bytes(tlog[..8].try_into().expect("8 bytes"));
    let first_s = first_us as f64 / 1e6;
    assert!(
        (f.started_unix_s - 5.0..=f.ended_unix_s).contains(&first_s),
        "first tlog timestamp {first_s} outside the flight's wall window"
    );
    assert_eq!(tlog[8], 0xFD, "tlog's first frame is not MAVLink 2");
}

/// A plan's fixture from the core's test data.
pub fn plan_fixture(name: &str) -> PathBuf {
    root().join("crates/core/tests/fixtures").join(name)
}

/// The flight flew its plan: DONE with every waypoint in order, one
/// verified upload, and `flown.plan` holding the planned items unchanged.
pub fn flew_the_plan(f: &Flown, variant: Variant, landing_radius_m: f64) {
    flew_the_plan_with(f, variant, landing_radius_m, None);
}

/// The copter flew `qgc-structure-scan.plan` as planned (see
/// [`flew_the_plan`]), and went round the building at each layer: its
/// track came within 3 m of every orbit corner (a waypoint is taken 2 m out), at the layer's height, and
/// never nearer the building than the scan's 8 m less 2 m. `flown.plan`
/// holds the structure scan as QGC saved it.
pub fn flew_a_structure_scan(f: &Flown) {
    flew_the_plan(f, Variant::Multirotor, 5.0);
    let mission = f.mission();
    let area = &mission.areas[0];
    let corners: Vec<&mxd_core::mission::item::MissionItem> = mission.items
        [area.first_item..area.first_item + area.item_count]
        .iter()
        .filter(|i| i.command == 16)
        .collect();
    let positions = tlog_positions(f);
    for c in &corners {
        let corner = LatLon::new(c.params[4], c.params[5]);
        let closest = positions
            .iter()
            .filter(|(_, alt_rel_m)| (alt_rel_m - c.params[6]).abs() < 1.5)
            .map(|(p, _)| corner.distance_m(p))
            .fold(f64::MAX, f64::min);
        assert!(
            closest < 3.0,
            "never within 3 m of the corner at {corner:?}, {} m up: {closest:.1} m\n{}",
            c.params[6],
            f.describe()
        );
    }
    let building = mxd_core::geofence::FenceSet::new(&[mxd_core::mission::Fence {
        kind: mxd_core::mission::FenceKind::Exclusion,
        shape: mxd_core::mission::FenceShape::Polygon {
            vertices: area.outline.clone(),
        },
    }]);
    let nearest = positions
        .iter()
        .filter(|(_, alt_rel_m)| *alt_rel_m > 2.0)
        .map(|(p, _)| building.distance_to_boundary_m(*p).unwrap_or(f64::MAX))
        .fold(f64::MAX, f64::min);
    assert!(
        nearest > 6.0,
        "flew {nearest:.1} m from the building\n{}",
        f.describe()
    );
    let flown = std::fs::read_to_string(f.result.report_dir.join("flown.plan")).unwrap();
    let flown: serde_json::Value = serde_json::from_str(&flown).unwrap();
    let planned: serde_json::Value = serde_json::from_str(
        &std::fs::read_to_string(plan_fixture("qgc-structure-scan.plan")).unwrap(),
    )
    .unwrap();
    assert_eq!(
        flown["mission"]["items"][1], planned["mission"]["items"][1],
        "flown.plan holds the structure scan as saved"
    );
}

/// One decoded tlog frame: when it was logged, who sent it, what it was.
pub struct Logged {
    pub unix_us: u64,
    pub sysid: u8,
    pub compid: u8,
    pub msg: MavMessage,
}

/// Every frame of the flight's tlog, in order.
pub fn tlog(f: &Flown) -> Vec<Logged> {
    let path = f.result.report_dir.join("flight.tlog");
    let records = read_tlog(&path).unwrap_or_else(|e| panic!("{}: {e}", path.display()));
    let mut out = Vec::with_capacity(records.len());
    for r in records {
        let mut parser = FrameParser::new();
        parser.push(&r.frame);
        while let Some(frame) = parser.next_frame() {
            if let Ok((h, msg)) = frame.result {
                out.push(Logged {
                    unix_us: r.unix_us,
                    sysid: h.system_id as u8,
                    compid: h.component_id,
                    msg,
                });
            }
        }
    }
    out
}

/// The vehicle's positions as it reported them (GLOBAL_POSITION_INT in
/// the tlog, at its stream rate rather than the harness's sampling), with
/// the height above home.
fn tlog_positions(f: &Flown) -> Vec<(LatLon, f64)> {
    tlog(f)
        .into_iter()
        .filter_map(|l| match l.msg {
            MavMessage::GLOBAL_POSITION_INT(p) if l.compid == 1 => Some((
                LatLon::new(f64::from(p.lat) / 1e7, f64::from(p.lon) / 1e7),
                f64::from(p.relative_alt) / 1000.0,
            )),
            _ => None,
        })
        .collect()
}

/// The one middle-waypoint hint was taken and the vehicle came within
/// `radius_m` of its `target`.
pub fn took_the_middle_waypoint(f: &Flown, target: Location, radius_m: f64) {
    let resolved: Vec<_> = f
        .commands_where(|c| matches!(c, Output::Notice(Notice::HintResolved { .. })))
        .into_iter()
        .map(|(t, c)| (t, c.clone()))
        .collect();
    assert!(
        matches!(
            resolved.as_slice(),
            [(
                _,
                Output::Notice(Notice::HintResolved { result: Ok(()), .. })
            )]
        ),
        "{resolved:?}\n{}",
        f.describe()
    );
    let goal = target.lat_lon();
    let closest_m = f
        .result
        .track
        .iter()
        .map(|p| goal.distance_m(&LatLon::new(p.lat_deg, p.lon_deg)))
        .fold(f64::MAX, f64::min);
    assert!(
        closest_m <= radius_m,
        "the vehicle came no closer than {closest_m:.1} m to the middle waypoint\n{}",
        f.describe()
    );
}

/// As [`flew_the_plan`], with an operator's middle waypoint at `target`
/// patched in on the way: the hint taken, a second verified upload, the
/// vehicle within `landing_radius_m` of the target, and `flown.plan` the
/// plan with one NAV_WAYPOINT more there, every planned item kept (a
/// DO_JUMP's target moved with its item).
pub fn flew_the_plan_with_a_middle_waypoint(
    f: &Flown,
    variant: Variant,
    landing_radius_m: f64,
    target: Location,
) {
    flew_the_plan_with(f, variant, landing_radius_m, Some(target));
}

fn flew_the_plan_with(
    f: &Flown,
    variant: Variant,
    landing_radius_m: f64,
    middle: Option<Location>,
) {
    assert_completed(f);
    assert_sequence(f, variant);
    // Where the plan lands: its own landing item's position, else home.
    let mission = f.mission();
    let touchdown = mission
        .items
        .iter()
        .rev()
        .find(|i| i.command == 21)
        .and_then(|i| i.location())
        .map_or(mission.return_point.lat_lon(), |l| l.lat_lon());
    assert_landed_disarmed_near(f, touchdown, landing_radius_m);
    assert_report(f);
    assert_eq!(
        f.uploads().len(),
        1 + usize::from(middle.is_some()),
        "{}",
        f.describe()
    );
    let mission = f.mission();
    assert!(mission.is_planned(), "the plan's items are what flew");
    let flown = std::fs::read_to_string(f.result.report_dir.join("flown.plan"))
        .expect("flown.plan in the report");
    let back = import_plan(&flown, "flown", &f.config().mission_limits())
        .unwrap_or_else(|e| panic!("flown.plan does not import: {e}"));
    let Some(target) = middle else {
        assert_eq!(back.items, mission.items, "flown.plan is the plan");
        return;
    };
    took_the_middle_waypoint(f, target, landing_radius_m);
    let at = back
        .items
        .iter()
        .position(|i| {
            i.command == 16
                && (i.params[4] - target.lat_deg).abs() < 1e-6
                && (i.params[5] - target.lon_deg).abs() < 1e-6
        })
        .unwrap_or_else(|| panic!("no middle waypoint in flown.plan: {:?}", back.items));
    let mut expected = mission.items.clone();
    for it in &mut expected {
        if it.command == 177 && it.params[0] >= (at + 1) as f64 {
            it.params[0] += 1.0;
        }
    }
    expected.insert(at, back.items[at].clone());
    assert_eq!(
        back.items, expected,
        "flown.plan is the plan and the middle waypoint"
    );
}
