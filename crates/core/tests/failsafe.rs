//! The combined failsafe ladders as the executor drives them: scripted
//! timelines (advance the clock, feed a sample, assert the decision) and a
//! property test that the combined action never de-escalates while latched.

use std::time::Duration;

use mxd_core::failsafe::{
    BatteryOverride, FailsafeAction, FailsafeCause, FailsafeConfig, FailsafeInputs, Failsafes,
    LinkRung, OverrideRejected, most_severe,
};
use mxd_core::geofence::FenceSet;
use mxd_core::mission::{Fence, FenceKind, FenceShape};
use mxd_core::position::LatLon;
use mxd_core::time::MonoTime;
use proptest::prelude::*;

const HOME: LatLon = LatLon::new(-35.363261, 149.165230);

fn t(ms: u64) -> MonoTime {
    MonoTime::from_ms(ms)
}

/// A 1 km inclusion square around home and a 50 m exclusion circle 200 m
/// north of it.
fn fences() -> FenceSet {
    let square = [45.0, 135.0, 225.0, 315.0]
        .iter()
        .map(|b| HOME.destination(*b, 500.0 * 2f64.sqrt()))
        .collect();
    FenceSet::new(&[
        Fence {
            kind: FenceKind::Inclusion,
            shape: FenceShape::Polygon { vertices: square },
        },
        Fence {
            kind: FenceKind::Exclusion,
            shape: FenceShape::Circle {
                center: HOME.destination(0.0, 200.0),
                radius_m: 50.0,
            },
        },
    ])
}

/// Drives a `Failsafes` through a flight: each step sets what the vehicle
/// reports and ticks at a time.
struct Flight {
    failsafes: Failsafes,
    fences: FenceSet,
    battery_pct: Option<f64>,
    position: Option<LatLon>,
}

impl Flight {
    fn new() -> Flight {
        Flight {
            failsafes: Failsafes::new(FailsafeConfig::default(), t(0)),
            fences: fences(),
            battery_pct: Some(90.0),
            position: Some(HOME),
        }
    }

    fn tick(&mut self, now_ms: u64) -> mxd_core::failsafe::FailsafeDecision {
        let inputs = FailsafeInputs {
            battery_remaining_pct: self.battery_pct,
            position: self.position,
            fences: &self.fences,
        };
        self.failsafes.update(&inputs, t(now_ms))
    }

    fn beat(&mut self, now_ms: u64) {
        self.failsafes.operator_heartbeat(t(now_ms));
    }
}

#[test]
fn more_severe_always_wins() {
    use FailsafeAction::*;
    assert!(None < Warn && Warn < Rtl && Rtl < Land);
    assert_eq!(most_severe([Warn, Land, Rtl]), Land);
    assert_eq!(most_severe([]), None);
    assert!(Rtl.latches() && Land.latches() && !Warn.latches());
}

#[test]
fn quiet_flight_asks_for_nothing() {
    let mut f = Flight::new();
    for s in 0..60 {
        f.beat(s * 1_000);
        let d = f.tick(s * 1_000 + 500);
        assert_eq!(d.action, FailsafeAction::None, "at {s} s: {d:?}");
        assert!(d.causes.is_empty());
    }
}

#[test]
fn link_degraded_warns_without_latching() {
    let mut f = Flight::new();
    assert_eq!(f.tick(5_000).action, FailsafeAction::None);
    let d = f.tick(5_001);
    assert_eq!(
        (d.action, d.causes.as_slice()),
        (
            FailsafeAction::Warn,
            [FailsafeCause::OperatorLinkDegraded].as_slice()
        )
    );
    assert!(d.escalated);
    f.beat(6_000);
    let d = f.tick(6_000);
    assert_eq!(
        d.action,
        FailsafeAction::None,
        "warn lasts only as long as its cause"
    );
    assert!(d.causes.is_empty());
}

#[test]
fn link_lost_rtl_latches_after_the_link_returns() {
    let mut f = Flight::new();
    assert_eq!(f.tick(30_000).action, FailsafeAction::Warn);
    let d = f.tick(30_001);
    assert_eq!(d.action, FailsafeAction::Rtl);
    assert!(d.escalated);
    assert_eq!(d.causes, [FailsafeCause::OperatorLinkLost]);
    f.beat(31_000);
    let d = f.tick(31_000);
    assert_eq!(
        f.failsafes.lost_link().rung(),
        LinkRung::LinkOk,
        "the rung recovers"
    );
    assert_eq!(d.action, FailsafeAction::Rtl, "the RTL it caused does not");
    assert!(!d.escalated);
    assert_eq!(d.causes, [FailsafeCause::OperatorLinkLost]);
    assert_eq!(f.failsafes.latched(), FailsafeAction::Rtl);
}

#[test]
fn link_lost_in_follow_gets_the_grace_then_rtl() {
    let mut f = Flight::new();
    f.failsafes.set_target_follow(true, t(0));
    let d = f.tick(30_001);
    assert_eq!(
        (d.action, d.causes.as_slice()),
        (
            FailsafeAction::Warn,
            [FailsafeCause::OperatorLinkLostInFollow].as_slice()
        )
    );
    assert_eq!(f.tick(60_000).action, FailsafeAction::Warn);
    let d = f.tick(60_001);
    assert_eq!(d.action, FailsafeAction::Rtl);
    assert!(d.escalated);
}

#[test]
fn battery_rtl_survives_sag_recovery_and_land_wins_over_it() {
    let mut f = Flight::new();
    f.battery_pct = Some(25.1);
    assert_eq!(f.tick(1_000).action, FailsafeAction::None);
    f.battery_pct = Some(25.0);
    let d = f.tick(2_000);
    assert_eq!((d.action, d.escalated), (FailsafeAction::Rtl, true));
    assert_eq!(d.causes, [FailsafeCause::BatteryLow]);
    f.battery_pct = Some(29.0);
    f.beat(3_000);
    assert_eq!(
        f.tick(3_000).action,
        FailsafeAction::Rtl,
        "sag recovery does not cancel RTL"
    );
    f.battery_pct = Some(15.0);
    let d = f.tick(4_000);
    assert_eq!((d.action, d.escalated), (FailsafeAction::Land, true));
    assert_eq!(d.causes, [FailsafeCause::BatteryCritical]);
    f.battery_pct = Some(40.0);
    f.beat(5_000);
    assert_eq!(
        f.tick(5_000).action,
        FailsafeAction::Land,
        "land stays land"
    );
    f.battery_pct = None;
    assert_eq!(f.tick(6_000).action, FailsafeAction::Land);
}

#[test]
fn geofence_exclusion_entry_is_rtl_in_the_same_update_and_latches() {
    let mut f = Flight::new();
    f.position = Some(HOME.destination(0.0, 140.0));
    f.beat(900);
    assert_eq!(f.tick(1_000).action, FailsafeAction::None);
    f.position = Some(HOME.destination(0.0, 155.0));
    let d = f.tick(1_100);
    assert_eq!((d.action, d.escalated), (FailsafeAction::Rtl, true));
    assert!(
        matches!(d.causes.as_slice(), [FailsafeCause::GeofenceBreach(b)] if b.kind == FenceKind::Exclusion)
    );
    f.position = Some(HOME);
    let d = f.tick(1_200);
    assert_eq!(
        d.action,
        FailsafeAction::Rtl,
        "back outside the exclusion fence, still returning"
    );
    assert!(matches!(
        d.causes.as_slice(),
        [FailsafeCause::GeofenceBreach(_)]
    ));
    assert_eq!(f.failsafes.geofence().violations(), 1);
}

#[test]
fn geofence_inclusion_exit_is_rtl_in_the_same_update() {
    let mut f = Flight::new();
    f.position = Some(HOME.destination(270.0, 501.0));
    let d = f.tick(100);
    assert_eq!(d.action, FailsafeAction::Rtl);
    assert!(
        matches!(d.causes.as_slice(), [FailsafeCause::GeofenceBreach(b)] if b.kind == FenceKind::Inclusion)
    );
}

#[test]
fn causes_list_every_ladder_and_land_wins() {
    let mut f = Flight::new();
    f.position = Some(HOME.destination(0.0, 200.0));
    f.battery_pct = Some(10.0);
    let d = f.tick(31_000);
    assert_eq!(d.action, FailsafeAction::Land);
    let names: Vec<&str> = d.causes.iter().map(FailsafeCause::name).collect();
    assert_eq!(
        names,
        ["operator_link_lost", "battery_critical", "geofence_breach"]
    );
}

#[test]
fn escalated_is_true_only_on_the_update_that_raised_the_action() {
    let mut f = Flight::new();
    f.battery_pct = Some(20.0);
    assert!(f.tick(100).escalated);
    assert!(!f.tick(200).escalated);
    f.position = Some(HOME.destination(0.0, 200.0));
    assert!(
        !f.tick(300).escalated,
        "a second RTL cause is not an escalation"
    );
    f.battery_pct = Some(5.0);
    assert!(f.tick(400).escalated);
}

#[test]
fn override_lets_the_flight_continue_past_the_rtl_threshold_only_before_it_fired() {
    let mut f = Flight::new();
    f.battery_pct = Some(27.0);
    f.tick(100);
    let grant = BatteryOverride {
        operator_id: "op-1".into(),
        rationale: "finish the last pass".into(),
        granted_at: t(150),
        floor_pct: 20.0,
    };
    f.failsafes.apply_battery_override(grant.clone()).unwrap();
    f.battery_pct = Some(22.0);
    f.beat(200);
    assert_eq!(f.tick(200).action, FailsafeAction::None);
    f.battery_pct = Some(20.0);
    assert_eq!(f.tick(300).action, FailsafeAction::Rtl);
    assert_eq!(
        f.failsafes.apply_battery_override(grant),
        Err(OverrideRejected::RtlAlreadyCommanded)
    );
    f.battery_pct = Some(15.0);
    assert_eq!(
        f.tick(400).action,
        FailsafeAction::Land,
        "the hard floor still lands"
    );
}

#[test]
fn reset_for_new_flight_drops_the_latches() {
    let mut f = Flight::new();
    f.battery_pct = Some(10.0);
    f.position = Some(HOME.destination(0.0, 200.0));
    assert_eq!(f.tick(31_000).action, FailsafeAction::Land);
    f.failsafes.reset_for_new_flight();
    assert_eq!(f.failsafes.latched(), FailsafeAction::None);
    f.battery_pct = Some(95.0);
    f.position = Some(HOME);
    f.beat(40_000);
    let d = f.tick(40_000);
    assert_eq!(d.action, FailsafeAction::None, "{d:?}");
    assert_eq!(
        f.failsafes.geofence().violations(),
        1,
        "diagnostics survive"
    );
}

#[test]
fn config_section_parses_and_validates() {
    let cfg: FailsafeConfig = toml::from_str(
        "[lost_link]\nlost_after = \"45s\"\n[battery]\nrtl_threshold_pct = 30.0\nlow_for = \"10s\"",
    )
    .unwrap();
    assert_eq!(cfg.lost_link.lost_after, Duration::from_secs(45));
    assert_eq!(cfg.battery.low_for, Duration::from_secs(10));
    assert_eq!(cfg.validate(), Ok(()));
    let bad: FailsafeConfig = toml::from_str("[battery]\nhard_floor_pct = 30.0").unwrap();
    assert_eq!(
        bad.validate().unwrap_err().to_string(),
        "battery.hard_floor_pct (30) must be below rtl_threshold_pct (25)"
    );
    let err = toml::from_str::<FailsafeConfig>("[lost_links]\nlost_after = \"45s\"").unwrap_err();
    assert!(err.to_string().contains("lost_links"), "{err}");
}

#[derive(Clone, Debug)]
enum Step {
    Advance(u64),
    /// Time steps back this far: a misbehaving clock must not escalate.
    Rewind(u64),
    Heartbeat,
    Battery(Option<f64>),
    /// Metres north of home: 150..250 is inside the exclusion circle, above
    /// 500 is outside the inclusion square.
    Position(Option<f64>),
    Follow(bool),
}

fn step() -> impl Strategy<Value = Step> {
    prop_oneof![
        (0u64..20_000).prop_map(Step::Advance),
        (0u64..5_000).prop_map(Step::Rewind),
        Just(Step::Heartbeat),
        prop_oneof![
            Just(None),
            Just(Some(f64::NAN)),
            (-10.0f64..110.0).prop_map(Some)
        ]
        .prop_map(Step::Battery),
        prop_oneof![Just(None), (0.0f64..700.0).prop_map(Some)].prop_map(Step::Position),
        any::<bool>().prop_map(Step::Follow),
    ]
}

proptest! {
    #![proptest_config(ProptestConfig::default())]

    #[test]
    fn latched_actions_never_de_escalate(steps in proptest::collection::vec(step(), 1..60)) {
        let mut f = Flight::new();
        let mut now = 0u64;
        let mut floor = FailsafeAction::None;
        let mut previous = FailsafeAction::None;
        for s in steps {
            match s {
                Step::Advance(ms) => now += ms,
                Step::Rewind(ms) => now = now.saturating_sub(ms),
                Step::Heartbeat => f.beat(now),
                Step::Battery(pct) => f.battery_pct = pct,
                Step::Position(north_m) => f.position = north_m.map(|m| HOME.destination(0.0, m)),
                Step::Follow(on) => f.failsafes.set_target_follow(on, t(now)),
            }
            let d = f.tick(now);
            prop_assert!(d.action >= floor, "{:?} dropped below latched {:?}", d.action, floor);
            prop_assert_eq!(d.escalated, d.action > previous);
            prop_assert!(d.action >= f.failsafes.battery().action());
            prop_assert!(d.action >= f.failsafes.geofence().action());
            prop_assert!(d.action >= f.failsafes.lost_link().action());
            prop_assert_eq!(d.action == FailsafeAction::None, d.causes.is_empty());
            if d.action.latches() {
                floor = d.action;
            }
            previous = d.action;
        }
    }
}
