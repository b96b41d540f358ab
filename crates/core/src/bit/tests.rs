//! Each BIT item alone: its verdict and its reason text, for every branch.

use std::time::Duration;

use super::*;
use crate::mission::{Fence, FenceKind, FenceShape, MissionId, Waypoint, WaypointAction};
use crate::position::{AltFrame, LatLon, Location};
use crate::telemetry::{GpsStatus, Sensor};

const HOME: LatLon = LatLon::new(-35.363261, 149.165230);

fn square(kind: FenceKind, center: LatLon, half_m: f64) -> Fence {
    let vertices = [45.0, 135.0, 225.0, 315.0]
        .iter()
        .map(|b| center.destination(*b, half_m * std::f64::consts::SQRT_2))
        .collect();
    Fence {
        kind,
        shape: FenceShape::Polygon { vertices },
    }
}

fn waypoint(id: u32, p: LatLon) -> Waypoint {
    Waypoint {
        id,
        location: Location::new(p.lat_deg, p.lon_deg, 30.0, AltFrame::Relative),
        speed_m_s: None,
        hold: Duration::ZERO,
        action: WaypointAction::FlyThrough,
    }
}

fn mission() -> Mission {
    Mission {
        id: MissionId("survey-1".into()),
        takeoff_alt_m: 30.0,
        waypoints: vec![
            waypoint(1, HOME.destination(0.0, 100.0)),
            waypoint(2, HOME.destination(90.0, 100.0)),
        ],
        fences: vec![square(FenceKind::Inclusion, HOME, 500.0)],
        return_point: Location::new(HOME.lat_deg, HOME.lon_deg, 0.0, AltFrame::Relative),
        items: Vec::new(),
        areas: Vec::new(),
        planned_home: None,
        plan_meta: None,
    }
}

fn healthy_telemetry() -> Telemetry {
    Telemetry {
        battery_remaining_pct: Some(87.0),
        gps: Some(GpsStatus {
            fix: GpsFixType::Fix3d,
            satellites_visible: 12,
        }),
        sys_status_seen: true,
        gps_time_unix_ms: Some(1_700_000_000_000),
        ..Telemetry::default()
    }
}

fn autopilot() -> crate::telemetry::AutopilotKind {
    crate::telemetry::AutopilotKind::ArduPilot
}

fn good_env() -> BitEnvironment {
    BitEnvironment {
        map_objects: MapObjectsPull::Fresh,
        store_free_bytes: Some(2 * 1024 * 1024 * 1024),
        wall_clock_offset_ms: Some(120),
        operator_link_up: true,
        scan_controller_ready: true,
        telemetry_stream_ready: true,
        autopilot_params: Default::default(),
        backup_fence_refused: None,
    }
}

/// Runs the whole BIT over a scene and returns one item of it.
struct Scene {
    now: MonoTime,
    heartbeat: Option<MonoTime>,
    telemetry: Telemetry,
    mission: Option<Mission>,
    env: BitEnvironment,
    cfg: BitConfig,
    battery: BatteryConfig,
}

impl Scene {
    fn healthy() -> Scene {
        Scene {
            now: MonoTime::from_secs(100),
            heartbeat: Some(MonoTime::from_ms(99_500)),
            telemetry: healthy_telemetry(),
            mission: Some(mission()),
            env: good_env(),
            cfg: BitConfig::default(),
            battery: BatteryConfig::default(),
        }
    }

    fn report(&self) -> BitReport {
        let limits = MissionLimits::default();
        let inputs = BitInputs {
            now: self.now,
            last_autopilot_heartbeat: self.heartbeat,
            telemetry: &self.telemetry,
            autopilot: Some(autopilot()),
            variant: crate::executor::Variant::Multirotor,
            mission: self.mission.as_ref(),
            plan: None,
            mission_limits: &limits,
            landing: &crate::mission::landing::LandingConfig::default(),
            env: &self.env,
        };
        evaluate(&inputs, &self.cfg, &self.battery)
    }

    fn item(&self, id: BitItemId) -> BitItem {
        self.report().item(id).cloned().unwrap()
    }
}

fn assert_item(item: BitItem, verdict: BitVerdict, reason: &str) {
    assert_eq!(
        (item.verdict, item.reason.as_str()),
        (verdict, reason),
        "{item}"
    );
}

#[test]
fn a_healthy_vehicle_passes_every_item_in_order() {
    let report = Scene::healthy().report();
    assert_eq!(
        report.items.iter().map(|i| i.id).collect::<Vec<_>>(),
        BitItemId::ALL
    );
    assert_eq!(report.overall(), BitVerdict::Pass, "{report}");
    assert_eq!(report.failures().count(), 0);
    assert_eq!(
        report.to_string(),
        "PASS  fc_link: heartbeat 0.5 s ago, unsigned (no link.signing_key_file)\n\
         PASS  autopilot_sensors: all sensors the flight needs are healthy\n\
         PASS  autopilot_params: no plan, nothing to check\n\
         PASS  gps: 3D fix, 12 satellites\n\
         PASS  battery: 87% remaining (take-off needs 50%)\n\
         PASS  mission: mission survey-1: 2 waypoints, 1 fences\n\
         PASS  map_objects: pulled for this mission\n\
         PASS  store_free_space: 2048.0 MiB free\n\
         PASS  wall_clock: 0.1 s ahead of GPS time\n\
         PASS  operator_link: operator link up\n\
         PASS  scan_controller: ready\n\
         PASS  telemetry_stream: ready"
    );
}

#[test]
fn overall_is_the_worst_item_and_an_empty_report_fails() {
    let mut s = Scene::healthy();
    s.env.map_objects = MapObjectsPull::Cached {
        age: Duration::from_secs(600),
    };
    assert_eq!(s.report().overall(), BitVerdict::Degraded);
    assert_eq!(
        s.report().degraded().map(|i| i.id).collect::<Vec<_>>(),
        [BitItemId::MapObjects]
    );
    s.env.operator_link_up = false;
    assert_eq!(s.report().overall(), BitVerdict::Fail);
    assert_eq!(
        s.report().failures().map(|i| i.id).collect::<Vec<_>>(),
        [BitItemId::OperatorLink]
    );
    assert_eq!(BitReport { items: vec![] }.overall(), BitVerdict::Fail);
}

#[test]
fn fc_link_needs_a_fresh_heartbeat() {
    let mut s = Scene::healthy();
    s.heartbeat = None;
    assert_item(
        s.item(BitItemId::FcLink),
        BitVerdict::Fail,
        "no heartbeat from the flight controller yet",
    );
    s.heartbeat = Some(MonoTime::from_secs(97));
    assert_item(
        s.item(BitItemId::FcLink),
        BitVerdict::Pass,
        "heartbeat 3.0 s ago, unsigned (no link.signing_key_file)",
    );
    s.heartbeat = Some(MonoTime::from_ms(96_999));
    assert_item(
        s.item(BitItemId::FcLink),
        BitVerdict::Fail,
        "last heartbeat 3.0 s ago, limit 3.0 s",
    );
    s.heartbeat = Some(MonoTime::from_secs(200));
    assert_item(
        s.item(BitItemId::FcLink),
        BitVerdict::Pass,
        "heartbeat 0.0 s ago, unsigned (no link.signing_key_file)",
    );
}

#[test]
fn fc_link_says_whether_the_link_is_signed() {
    use crate::telemetry::LinkSigning;
    let mut s = Scene::healthy();
    s.telemetry.link_signing = LinkSigning::Signed;
    assert_item(
        s.item(BitItemId::FcLink),
        BitVerdict::Pass,
        "heartbeat 0.5 s ago, signed",
    );
    s.telemetry.link_signing = LinkSigning::AutopilotUnsigned;
    let item = s.item(BitItemId::FcLink);
    assert_eq!(item.verdict, BitVerdict::Fail, "{item}");
    assert!(
        item.reason
            .starts_with("the autopilot does not sign its frames"),
        "{item}"
    );
}

#[test]
fn sensors_need_sys_status_and_every_sensor_healthy() {
    let mut s = Scene::healthy();
    s.telemetry.sys_status_seen = false;
    assert_item(
        s.item(BitItemId::AutopilotSensors),
        BitVerdict::Fail,
        "no SYS_STATUS from the autopilot yet",
    );
    s.telemetry.sys_status_seen = true;
    s.telemetry.unhealthy_sensors = vec![Sensor::Mag, Sensor::Ekf, Sensor::Mag];
    assert_item(
        s.item(BitItemId::AutopilotSensors),
        BitVerdict::Fail,
        "unhealthy: ekf, mag",
    );
}

#[test]
fn sensors_the_autopilot_flies_without_are_named_and_do_not_fail() {
    // Real ArduPlane SITL reports terrain unhealthy (no terrain data) and arms.
    let mut s = Scene::healthy();
    s.telemetry.unhealthy_sensors = vec![Sensor::Terrain, Sensor::Logging];
    assert_item(
        s.item(BitItemId::AutopilotSensors),
        BitVerdict::Pass,
        "all sensors the flight needs are healthy (also reported unhealthy, not needed for flight: logging, terrain)",
    );
    s.telemetry.unhealthy_sensors = vec![Sensor::Terrain, Sensor::PreArm];
    assert_item(
        s.item(BitItemId::AutopilotSensors),
        BitVerdict::Fail,
        "unhealthy: pre_arm (also reported unhealthy, not needed for flight: terrain)",
    );
}

#[test]
fn gps_needs_the_fix_and_the_satellites() {
    let mut s = Scene::healthy();
    s.telemetry.gps = None;
    assert_item(
        s.item(BitItemId::Gps),
        BitVerdict::Fail,
        "no GPS report yet",
    );
    s.telemetry.gps = Some(GpsStatus {
        fix: GpsFixType::Fix2d,
        satellites_visible: 6,
    });
    assert_item(
        s.item(BitItemId::Gps),
        BitVerdict::Fail,
        "3D fix needed, have 2D (6 satellites)",
    );
    s.telemetry.gps = Some(GpsStatus {
        fix: GpsFixType::NoFix,
        satellites_visible: 0,
    });
    assert_item(
        s.item(BitItemId::Gps),
        BitVerdict::Fail,
        "3D fix needed, have no fix (0 satellites)",
    );
    s.telemetry.gps = Some(GpsStatus {
        fix: GpsFixType::RtkFixed,
        satellites_visible: 5,
    });
    assert_item(
        s.item(BitItemId::Gps),
        BitVerdict::Fail,
        "6 satellites needed, have 5 (RTK fixed fix)",
    );
    s.telemetry.gps = Some(GpsStatus {
        fix: GpsFixType::Fix3d,
        satellites_visible: 6,
    });
    assert_item(
        s.item(BitItemId::Gps),
        BitVerdict::Pass,
        "3D fix, 6 satellites",
    );
}

#[test]
fn battery_needs_the_takeoff_minimum() {
    let mut s = Scene::healthy();
    s.telemetry.battery_remaining_pct = Some(50.0);
    assert_item(
        s.item(BitItemId::Battery),
        BitVerdict::Pass,
        "50% remaining (take-off needs 50%)",
    );
    s.telemetry.battery_remaining_pct = Some(49.0);
    assert_item(
        s.item(BitItemId::Battery),
        BitVerdict::Fail,
        "49% remaining, take-off needs 50%",
    );
    s.telemetry.battery_remaining_pct = None;
    assert_item(
        s.item(BitItemId::Battery),
        BitVerdict::Fail,
        "battery remaining not reported",
    );
    s.telemetry.battery_remaining_pct = Some(f64::NAN);
    assert_item(
        s.item(BitItemId::Battery),
        BitVerdict::Fail,
        "battery remaining reads NaN, not a percentage",
    );
    s.battery.takeoff_min_pct = 80.0;
    s.telemetry.battery_remaining_pct = Some(79.0);
    assert_item(
        s.item(BitItemId::Battery),
        BitVerdict::Fail,
        "79% remaining, take-off needs 80%",
    );
}

#[test]
fn mission_must_be_loaded_and_valid() {
    let mut s = Scene::healthy();
    s.mission = None;
    assert_item(
        s.item(BitItemId::Mission),
        BitVerdict::Fail,
        "no mission loaded",
    );

    let mut m = mission();
    m.waypoints
        .push(waypoint(3, HOME.destination(0.0, 2_000.0)));
    s.mission = Some(m);
    let item = s.item(BitItemId::Mission);
    assert_eq!(item.verdict, BitVerdict::Fail);
    assert!(
        item.reason
            .starts_with("mission survey-1 is invalid: waypoints[2]"),
        "{item}"
    );
}

#[test]
fn mission_reason_quotes_two_errors_and_counts_the_rest() {
    let mut s = Scene::healthy();
    let mut m = mission();
    for id in 3..7 {
        m.waypoints.push(waypoint(
            id,
            HOME.destination(0.0, 2_000.0 + f64::from(id) * 10.0),
        ));
    }
    s.mission = Some(m);
    let item = s.item(BitItemId::Mission);
    assert_eq!(item.verdict, BitVerdict::Fail);
    assert!(item.reason.contains("; and "), "{item}");
    assert_eq!(item.reason.matches("waypoints[").count(), 2, "{item}");
}

#[test]
fn mission_inside_an_exclusion_fence_fails() {
    let mut s = Scene::healthy();
    let mut m = mission();
    m.fences.push(Fence {
        kind: FenceKind::Exclusion,
        shape: FenceShape::Circle {
            center: HOME.destination(0.0, 100.0),
            radius_m: 20.0,
        },
    });
    s.mission = Some(m);
    let item = s.item(BitItemId::Mission);
    assert_eq!(item.verdict, BitVerdict::Fail, "{item}");
    assert!(item.reason.contains("exclusion"), "{item}");
}

#[test]
fn a_planned_item_ardupilot_does_not_store_fails_before_take_off() {
    use crate::mission::item::{MissionItem, cmd, frame};
    let mut s = Scene::healthy();
    let mut m = mission();
    let wp = |p: LatLon| {
        MissionItem::located(
            cmd::NAV_WAYPOINT,
            [0.0; 4],
            &Location::new(p.lat_deg, p.lon_deg, 30.0, AltFrame::Relative),
        )
    };
    let mut roi = MissionItem::new(cmd::DO_SET_ROI_WPNEXT_OFFSET, frame::MISSION);
    roi.params[6] = 90.0;
    m.items = vec![
        MissionItem::located(
            cmd::NAV_TAKEOFF,
            [0.0; 4],
            &Location::new(HOME.lat_deg, HOME.lon_deg, 30.0, AltFrame::Relative),
        ),
        wp(HOME.destination(0.0, 100.0)),
        roi,
        wp(HOME.destination(90.0, 100.0)),
    ];
    m.waypoints = crate::mission::waypoints_of(&m.items);
    s.mission = Some(m);
    let item = s.item(BitItemId::Mission);
    assert_eq!(item.verdict, BitVerdict::Fail, "{item}");
    assert!(
        item.reason.starts_with(
            "mission survey-1: items[2] DO_SET_ROI_WPNEXT_OFFSET (196) is not stored by ArduPilot"
        ),
        "{item}"
    );
}

#[test]
fn mission_without_inclusion_fence_is_degraded() {
    let mut s = Scene::healthy();
    let mut m = mission();
    m.fences.clear();
    s.mission = Some(m);
    assert_item(
        s.item(BitItemId::Mission),
        BitVerdict::Degraded,
        "no inclusion fence: operator must acknowledge",
    );
}

#[test]
fn map_objects_cache_is_degraded_and_nothing_is_fail() {
    let mut s = Scene::healthy();
    s.env.map_objects = MapObjectsPull::Cached {
        age: Duration::from_secs(3 * 3600),
    };
    assert_item(
        s.item(BitItemId::MapObjects),
        BitVerdict::Degraded,
        "pull failed; using the cached copy from 3.0 h ago: operator must acknowledge",
    );
    s.env.map_objects = MapObjectsPull::Unavailable {
        reason: "connection refused".into(),
    };
    assert_item(
        s.item(BitItemId::MapObjects),
        BitVerdict::Fail,
        "pull failed and no cache: connection refused",
    );
}

#[test]
fn store_needs_the_minimum_free_space() {
    let mut s = Scene::healthy();
    s.env.store_free_bytes = Some(100 * 1024 * 1024);
    assert_item(
        s.item(BitItemId::StoreFreeSpace),
        BitVerdict::Pass,
        "100.0 MiB free",
    );
    s.env.store_free_bytes = Some(100 * 1024 * 1024 - 1);
    assert_item(
        s.item(BitItemId::StoreFreeSpace),
        BitVerdict::Fail,
        "100.0 MiB free, need 100.0 MiB",
    );
    s.env.store_free_bytes = Some(52 * 1024 * 1024);
    assert_item(
        s.item(BitItemId::StoreFreeSpace),
        BitVerdict::Fail,
        "52.0 MiB free, need 100.0 MiB",
    );
    s.env.store_free_bytes = None;
    assert_item(
        s.item(BitItemId::StoreFreeSpace),
        BitVerdict::Fail,
        "free space on the persistent store could not be read",
    );
}

#[test]
fn wall_clock_must_be_bound_to_gps_time_within_tolerance() {
    let mut s = Scene::healthy();
    s.env.wall_clock_offset_ms = Some(-2_000);
    assert_item(
        s.item(BitItemId::WallClock),
        BitVerdict::Pass,
        "2.0 s behind GPS time",
    );
    s.env.wall_clock_offset_ms = Some(2_001);
    assert_item(
        s.item(BitItemId::WallClock),
        BitVerdict::Fail,
        "2.0 s ahead of GPS time, tolerance 2.0 s",
    );
    s.env.wall_clock_offset_ms = Some(i64::MIN);
    assert_eq!(s.item(BitItemId::WallClock).verdict, BitVerdict::Fail);
    s.env.wall_clock_offset_ms = None;
    assert_item(
        s.item(BitItemId::WallClock),
        BitVerdict::Fail,
        "not bound: wall clock not yet compared with GPS time",
    );
    s.telemetry.gps_time_unix_ms = None;
    assert_item(
        s.item(BitItemId::WallClock),
        BitVerdict::Fail,
        "not bound: no GPS time from the autopilot yet",
    );
}

#[test]
fn operator_link_down_fails_because_no_one_could_acknowledge() {
    let mut s = Scene::healthy();
    s.env.operator_link_up = false;
    assert_item(
        s.item(BitItemId::OperatorLink),
        BitVerdict::Fail,
        "operator link down: no one can acknowledge or command the flight",
    );
}

#[test]
fn other_actors_must_be_ready() {
    let mut s = Scene::healthy();
    s.env.scan_controller_ready = false;
    s.env.telemetry_stream_ready = false;
    assert_item(
        s.item(BitItemId::ScanController),
        BitVerdict::Fail,
        "scan controller not ready",
    );
    assert_item(
        s.item(BitItemId::TelemetryStream),
        BitVerdict::Fail,
        "telemetry stream to the operator not ready",
    );
    assert_eq!(
        s.report()
            .failures()
            .map(ToString::to_string)
            .collect::<Vec<_>>(),
        [
            "FAIL  scan_controller: scan controller not ready",
            "FAIL  telemetry_stream: telemetry stream to the operator not ready"
        ]
    );
}

#[test]
fn an_airframe_without_a_scan_controller_can_say_so() {
    let mut s = Scene::healthy();
    s.env.scan_controller_ready = false;
    s.cfg.require_scan_controller = false;
    assert_item(
        s.item(BitItemId::ScanController),
        BitVerdict::Pass,
        "not required on this airframe (bit.require_scan_controller = false)",
    );
}

#[test]
fn config_defaults_toml_and_validation() {
    assert_eq!(BitConfig::default().validate(), Ok(()));
    let cfg: BitConfig =
        toml::from_str("fc_link_max_age = \"5s\"\nmin_fix = \"rtk_fixed\"").unwrap();
    assert_eq!(cfg.fc_link_max_age, Duration::from_secs(5));
    assert_eq!(cfg.min_fix, GpsFixType::RtkFixed);
    assert_eq!(cfg.min_free_bytes, 100 * 1024 * 1024);
    assert!(
        toml::from_str::<BitConfig>("min_sats = 4")
            .unwrap_err()
            .to_string()
            .contains("min_sats")
    );
    let bad = BitConfig {
        clock_tolerance: Duration::ZERO,
        ..BitConfig::default()
    };
    assert_eq!(
        bad.validate().unwrap_err().to_string(),
        "bit.clock_tolerance must be greater than zero"
    );
    let bad = BitConfig {
        min_fix: GpsFixType::NoFix,
        ..BitConfig::default()
    };
    assert_eq!(bad.validate(), Err(BitConfigError::MinFixNone));
}

#[test]
fn a_backup_fence_needs_a_positive_margin() {
    let mut cfg = BitConfig {
        backup_fence: true,
        ..BitConfig::default()
    };
    assert_eq!(cfg.validate(), Ok(()));
    for bad in [0.0, -5.0, f64::NAN] {
        cfg.backup_fence_margin_m = bad;
        let err = cfg.validate().unwrap_err();
        assert!(err.to_string().contains("backup_fence_margin_m"), "{err}");
    }
    cfg.backup_fence = false;
    assert_eq!(cfg.validate(), Ok(()), "no margin needed when off");
}
