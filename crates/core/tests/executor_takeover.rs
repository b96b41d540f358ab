//! After a failsafe the autopilot obeyed: someone else's mode is a
//! takeover mxd leaves alone until something is worse (a breach past the
//! backup distance, the battery floor), a mode change before obedience is
//! still a refusal re-sent, and an RTL that takes the vehicle further out
//! becomes a Land. Virtual time throughout.

mod executor_common;

use std::time::Duration;

use executor_common::*;
use mxd_core::executor::{
    AlertKind, AlertSeverity, Event, ExecutorConfig, FlightState, Notice, Output, Variant,
};
use mxd_core::failsafe::FailsafeAction;
use mxd_core::health::HealthColor;
use mxd_core::intent::Intent;
use mxd_core::telemetry::{AutopilotKind, FlightMode};
use proptest::prelude::*;
use proptest::test_runner::{Config as ProptestConfig, FileFailurePersistence};

/// ArduCopter BRAKE, which mxd has no `FlightMode` of its own for.
const BRAKE: FlightMode = FlightMode::Other { custom_mode: 17 };

fn mode_changes(cmds: &[Output]) -> Vec<Intent> {
    actions(cmds)
        .into_iter()
        .filter(|i| {
            matches!(
                i,
                Intent::SetMode(_) | Intent::ReturnToLaunch | Intent::Land | Intent::StartLanding
            )
        })
        .collect()
}

fn alerts(cmds: &[Output], kind: AlertKind) -> Vec<String> {
    cmds.iter()
        .filter_map(|c| match c {
            Output::Notice(Notice::Alert(a)) if a.kind == kind => Some(a.message.clone()),
            _ => None,
        })
        .collect()
}

/// Flying, then out of the inclusion fence (1 km north) by 50 m: RTL, and
/// the autopilot shows it.
fn rtl_obeyed(variant: Variant) -> Rig {
    let mut r = Rig::new(config(variant));
    r.reach_fly_mission();
    let cmds = r.fly_to(100, 1_050.0, 0.0);
    assert_eq!(actions(&cmds), vec![Intent::ReturnToLaunch]);
    r.tel(200, |t| t.mode = Some(FlightMode::Rtl));
    r
}

/// Keep the operator link alive and feed `mode` at 1 Hz for `secs`.
fn hold_in(r: &mut Rig, mode: FlightMode, secs: u64) -> Vec<Output> {
    let mut all = vec![];
    for _ in 0..secs {
        r.at(0, Event::OperatorHeartbeat);
        all.extend(r.tel(1_000, |t| t.mode = Some(mode)));
    }
    all
}

#[test]
fn a_takeover_after_an_obeyed_rtl_is_left_alone_and_said_once_by_name() {
    let mut r = rtl_obeyed(Variant::Multirotor);
    r.at(0, Event::OperatorHeartbeat);
    let cmds = r.tel(500, |t| t.mode = Some(BRAKE));
    assert_eq!(mode_changes(&cmds), vec![], "no RTL over the pilot's BRAKE");
    let said = alerts(&cmds, AlertKind::FailsafeTakenOver);
    assert_eq!(said.len(), 1, "{cmds:?}");
    assert!(said[0].contains("BRAKE"), "{}", said[0]);
    assert!(!said[0].contains("custom_mode"), "{}", said[0]);
    assert!(said[0].contains("50 m outside"), "{}", said[0]);
    assert_eq!(r.ex.failsafe_taken_over(), Some(BRAKE));
    assert_eq!(r.ex.health(), HealthColor::Yellow);
    assert!(
        r.ex.health_reason().contains("BRAKE"),
        "{}",
        r.ex.health_reason()
    );

    // Well past the re-send interval, in BRAKE and then LOITER, drifting
    // up to 19 m further out: nothing, and nothing said again.
    let mut later = hold_in(&mut r, BRAKE, 10);
    later.extend(r.fly_to(1_000, 1_069.0, 0.0));
    later.extend(hold_in(&mut r, FlightMode::Loiter, 10));
    assert_eq!(mode_changes(&later), vec![], "{later:?}");
    assert!(alerts(&later, AlertKind::FailsafeTakenOver).is_empty());
    assert!(alerts(&later, AlertKind::FailsafeNotObeyed).is_empty());
    assert_eq!(r.ex.metrics().failsafe_resends, 0);
    assert_eq!(r.state(), FlightState::Land);
}

#[test]
fn px4s_hold_is_named_hold() {
    let mut r = rtl_obeyed(Variant::Multirotor);
    r.at(
        0,
        Event::AutopilotLinkUp {
            autopilot: AutopilotKind::Px4,
        },
    );
    let cmds = r.tel(500, |t| t.mode = Some(FlightMode::Loiter));
    let said = alerts(&cmds, AlertKind::FailsafeTakenOver);
    assert_eq!(said.len(), 1);
    assert!(said[0].contains("selected HOLD"), "{}", said[0]);
}

#[test]
fn a_breach_past_the_backup_distance_after_a_takeover_returns_again() {
    let mut r = rtl_obeyed(Variant::Multirotor);
    r.tel(500, |t| t.mode = Some(BRAKE));
    r.at(0, Event::OperatorHeartbeat);
    assert_eq!(mode_changes(&r.fly_to(1_000, 1_069.5, 0.0)), vec![]);
    let cmds = r.fly_to(1_000, 1_070.5, 0.0);
    assert_eq!(actions(&cmds), vec![Intent::ReturnToLaunch], "{cmds:?}");
    assert!(
        cmds.iter()
            .any(|c| matches!(c, Output::Notice(Notice::Alert(a))
            if a.kind == AlertKind::Failsafe && a.severity == AlertSeverity::Critical
                && a.message.contains("backup distance"))),
        "{cmds:?}"
    );
    assert_eq!(r.ex.failsafe_taken_over(), None);

    // That RTL is watched like the first: refused, it is re-sent.
    r.at(0, Event::OperatorHeartbeat);
    let cmds = r.tel(3_000, |_| {});
    assert_eq!(actions(&cmds), vec![Intent::ReturnToLaunch], "{cmds:?}");
    assert!(alerts(&cmds, AlertKind::FailsafeNotObeyed)[0].contains("shows BRAKE"));
}

#[test]
fn hovering_on_the_fence_line_after_a_takeover_is_no_new_breach() {
    // Real PX4 in HOLD on the fence line read 0.3 m outside a second
    // after it read inside.
    let mut r = rtl_obeyed(Variant::Multirotor);
    r.tel(500, |t| t.mode = Some(BRAKE));
    let mut cmds = vec![];
    for north in [990.0, 1_000.3, 999.9, 1_000.5, 1_069.5] {
        r.at(0, Event::OperatorHeartbeat);
        cmds.extend(r.fly_to(1_000, north, 0.0));
    }
    assert_eq!(mode_changes(&cmds), vec![], "{cmds:?}");
    let cmds = r.fly_to(1_000, 1_070.5, 0.0);
    assert_eq!(actions(&cmds), vec![Intent::ReturnToLaunch], "{cmds:?}");
}

#[test]
fn the_battery_floor_after_a_takeover_lands() {
    let mut r = rtl_obeyed(Variant::Multirotor);
    r.tel(500, |t| t.mode = Some(BRAKE));
    r.at(0, Event::OperatorHeartbeat);
    assert_eq!(
        mode_changes(&r.tel(1_000, |t| t.battery_remaining_pct = Some(20.0))),
        vec![],
        "below the RTL threshold is no news: RTL is what was taken over"
    );
    let cmds = r.tel(1_000, |t| t.battery_remaining_pct = Some(15.0));
    assert_eq!(actions(&cmds), vec![Intent::Land]);
    assert_eq!(r.ex.failsafe_commanded(), FailsafeAction::Land);
    assert_eq!(r.ex.health(), HealthColor::Red);
}

#[test]
fn a_mode_change_before_the_rtl_was_ever_shown_is_a_refusal_re_sent() {
    let mut r = Rig::new(config(Variant::Multirotor));
    r.reach_fly_mission();
    r.fly_to(100, 1_050.0, 0.0);
    let mut cmds = vec![];
    for _ in 0..5 {
        r.at(0, Event::OperatorHeartbeat);
        cmds.extend(r.tel(3_000, |t| t.mode = Some(BRAKE)));
    }
    assert_eq!(
        actions(&cmds),
        vec![Intent::ReturnToLaunch; 3],
        "re-sent, bounded"
    );
    assert!(alerts(&cmds, AlertKind::FailsafeTakenOver).is_empty());
    let said = alerts(&cmds, AlertKind::FailsafeNotObeyed);
    assert!(said.iter().all(|m| m.contains("BRAKE")), "{said:?}");
}

#[test]
fn a_landing_taken_over_is_left_alone_and_sent_again_only_past_the_backup_distance() {
    let mut r = Rig::new(config(Variant::Multirotor));
    r.reach_fly_mission();
    r.fly_to(100, 900.0, 0.0);
    assert_eq!(
        actions(&r.tel(100, |t| t.battery_remaining_pct = Some(14.0))),
        vec![Intent::Land]
    );
    r.tel(200, |t| t.mode = Some(FlightMode::Land));
    let cmds = r.tel(500, |t| t.mode = Some(FlightMode::Loiter));
    let said = alerts(&cmds, AlertKind::FailsafeTakenOver);
    assert!(said[0].contains("failsafe land, then"), "{}", said[0]);
    assert!(
        said[0].contains("inside the fences; acting again 20 m outside them"),
        "{}",
        said[0]
    );
    assert!(!said[0].contains("battery floor"), "{}", said[0]);
    assert_eq!(r.ex.health(), HealthColor::Red);
    assert_eq!(
        mode_changes(&hold_in(&mut r, FlightMode::Loiter, 10)),
        vec![]
    );
    // Inside at the takeover: 20 m outside the fences is the worse event.
    r.at(0, Event::OperatorHeartbeat);
    assert_eq!(mode_changes(&r.fly_to(1_000, 1_019.0, 0.0)), vec![]);
    let cmds = r.fly_to(1_000, 1_021.0, 0.0);
    assert_eq!(actions(&cmds), vec![Intent::Land], "{cmds:?}");
}

/// Telemetry at `north_m`, moving north at `vn`.
fn moving(r: &mut Rig, ms: u64, north_m: f64, vn: f64) -> Vec<Output> {
    r.at(0, Event::OperatorHeartbeat);
    r.tel(ms, |t| {
        let mut p = position(offset(north_m, 0.0), 40.0);
        p.vel_north_m_s = vn;
        t.position = Some(p);
        t.mode = Some(FlightMode::Rtl);
    })
}

#[test]
fn an_rtl_that_keeps_taking_the_vehicle_further_out_lands_after_the_bound() {
    let mut r = rtl_obeyed(Variant::Multirotor);
    // Drifting out at 2 m/s in RTL: the return point is beyond the fence,
    // or a wind it cannot beat.
    let mut cmds = vec![];
    for s in 1..=10 {
        cmds.extend(moving(&mut r, 1_000, 1_050.0 + 2.0 * s as f64, 2.0));
    }
    assert_eq!(mode_changes(&cmds), vec![], "9 s of growth is not enough");
    let cmds = moving(&mut r, 1_000, 1_072.0, 2.0);
    assert_eq!(actions(&cmds), vec![Intent::Land], "{cmds:?}");
    assert!(
        cmds.iter()
            .any(|c| matches!(c, Output::Notice(Notice::Alert(a))
            if a.severity == AlertSeverity::Critical && a.message.contains("further outside"))),
        "{cmds:?}"
    );
    assert_eq!(r.ex.failsafe_commanded(), FailsafeAction::Land);
    // Never the RTL again, however far it goes.
    let mut later = vec![];
    for s in 1..=20 {
        later.extend(r.tel(1_000, |t| {
            t.mode = Some(FlightMode::Land);
            t.position = Some(position(offset(1_072.0 + 3.0 * s as f64, 0.0), 40.0));
        }));
    }
    assert_eq!(mode_changes(&later), vec![]);
}

#[test]
fn an_rtl_that_stops_climbs_and_comes_back_is_left_alone() {
    let mut r = rtl_obeyed(Variant::Multirotor);
    let mut cmds = vec![];
    // Stopping from 10 m/s: 20 m further out over 4 s.
    for s in 1..=4u32 {
        let v = 10.0 - 2.5 * f64::from(s);
        let d = 10.0 * f64::from(s) - 1.25 * f64::from(s * s);
        cmds.extend(moving(&mut r, 1_000, 1_050.0 + d, v));
    }
    // Climbing in place for 8 s, then flying home.
    for _ in 0..8 {
        cmds.extend(moving(&mut r, 1_000, 1_070.0, 0.0));
    }
    for s in 1..=10 {
        cmds.extend(moving(&mut r, 1_000, 1_070.0 - 8.0 * s as f64, -8.0));
    }
    assert_eq!(mode_changes(&cmds), vec![], "{cmds:?}");
    assert_eq!(r.ex.failsafe_commanded(), FailsafeAction::Rtl);
}

#[test]
fn a_plane_taken_over_from_its_landing_is_sent_to_land_again_two_turn_radii_further_out() {
    let mut r = Rig::new(config(Variant::FixedWing));
    r.reach_fly_mission();
    let far = 1_040.0;
    assert_eq!(
        actions(&r.fly_to(100, far, 0.0)),
        vec![Intent::ReturnToLaunch]
    );
    assert_eq!(
        actions(&r.accept(100, |i| *i == Intent::ReturnToLaunch)),
        vec![Intent::StartLanding]
    );
    r.accept(100, |i| *i == Intent::StartLanding);
    r.tel(100, |t| t.mode = Some(FlightMode::Auto));
    // The pilot takes it in FBWA (ArduPlane 5).
    let fbwa = FlightMode::Other { custom_mode: 5 };
    let cmds = r.tel(500, |t| t.mode = Some(fbwa));
    assert!(alerts(&cmds, AlertKind::FailsafeTakenOver)[0].contains("FBWA"));
    // ArduPlane's default turn radius (60 m) twice: 120 m further out.
    r.at(0, Event::OperatorHeartbeat);
    assert_eq!(mode_changes(&r.fly_to(1_000, far + 119.0, 0.0)), vec![]);
    let cmds = r.fly_to(1_000, far + 121.0, 0.0);
    assert_eq!(actions(&cmds), vec![Intent::ReturnToLaunch], "{cmds:?}");
    assert_eq!(
        actions(&r.accept(100, |i| *i == Intent::ReturnToLaunch)),
        vec![Intent::StartLanding],
        "the landing sequence is started again"
    );
}

#[test]
fn the_recovery_settings_are_refused_when_nonsense() {
    let mut cfg = ExecutorConfig::default();
    cfg.failsafe_recovery.backup_distance_m = -1.0;
    let err = cfg.validate().unwrap_err().to_string();
    assert!(
        err.contains("executor.failsafe_recovery.backup_distance_m"),
        "{err}"
    );
    cfg.failsafe_recovery.backup_distance_m = 20.0;
    cfg.failsafe_recovery.worsening_for = Duration::ZERO;
    assert!(cfg.validate().is_err());
}

/// Something a pilot in charge does, none of it worse than the takeover.
#[derive(Clone, Debug)]
enum PilotStep {
    Tick,
    Heartbeat,
    /// Another mode mxd did not command.
    Mode(FlightMode),
    /// Metres north of home, moving north at this speed: inside the
    /// backup distance (the takeover was 50 m out, the backup is 20 m).
    Position(f64, f64),
    /// Above the hard floor.
    Battery(f64),
}

fn pilot_step() -> impl Strategy<Value = PilotStep> {
    prop_oneof![
        2 => Just(PilotStep::Tick),
        2 => Just(PilotStep::Heartbeat),
        2 => prop_oneof![
            Just(BRAKE),
            Just(FlightMode::Loiter),
            Just(FlightMode::Manual),
            Just(FlightMode::Guided),
            Just(FlightMode::Auto),
            (0u32..30).prop_map(|custom_mode| FlightMode::Other { custom_mode }),
        ]
        .prop_filter("not the failsafe's own mode", |m| !matches!(
            m,
            FlightMode::Other { custom_mode: 6 | 9 }
        ))
        .prop_map(PilotStep::Mode),
        4 => (300.0f64..1_069.9, -15.0f64..15.0).prop_map(|(n, v)| PilotStep::Position(n, v)),
        1 => (15.5f64..100.0).prop_map(PilotStep::Battery),
    ]
}

fn proptest_config() -> ProptestConfig {
    ProptestConfig {
        failure_persistence: Some(Box::new(FileFailurePersistence::WithSource(
            "proptest-regressions",
        ))),
        ..ProptestConfig::default()
    }
}

proptest! {
    #![proptest_config(proptest_config())]

    /// Once a takeover is seen, nothing short of a worse event makes mxd
    /// command a mode: not time, not another mode, not drifting inside the
    /// backup distance, not a battery above the floor.
    #[test]
    fn after_a_takeover_no_mode_is_commanded_without_a_worse_event(
        steps in prop::collection::vec((0u64..5_000, pilot_step()), 1..200),
    ) {
        let mut r = rtl_obeyed(Variant::Multirotor);
        r.tel(500, |t| t.mode = Some(BRAKE));
        prop_assert!(r.ex.failsafe_taken_over().is_some());
        for (dt, s) in steps {
            let cmds = match s {
                PilotStep::Tick => r.at(dt, Event::Tick),
                PilotStep::Heartbeat => r.at(dt, Event::OperatorHeartbeat),
                PilotStep::Mode(m) => r.tel(dt, |t| t.mode = Some(m)),
                PilotStep::Position(n, v) => {
                    r.tel(dt, |t| {
                        let mut p = position(offset(n, 0.0), 40.0);
                        p.vel_north_m_s = v;
                        t.position = Some(p);
                    })
                }
                PilotStep::Battery(pct) => r.tel(dt, |t| t.battery_remaining_pct = Some(pct)),
            };
            prop_assert_eq!(mode_changes(&cmds), vec![], "after {:?}", cmds);
            prop_assert!(alerts(&cmds, AlertKind::FailsafeTakenOver).is_empty());
        }
    }
}
