//! The autopilot parameters the mission depends on.
//!
//! Some missions need the autopilot configured for them, and the autopilot
//! only says so at arming time, tersely: ArduPlane refuses to arm with
//! "DO_LAND_START set and RTL_AUTOLAND disabled" when the plan has a landing
//! sequence and `RTL_AUTOLAND` is 0. Reading those parameters before the
//! BIT passes turns that refusal into a report line with the reason and
//! the fix. Which parameters matter is decided here from the plan and the
//! autopilot; the shell reads them and hands back what it got.
//!
//! The backup fence is the one setting mxd makes itself: with
//! `bit.backup_fence` the shell sets [`backup_fence`]'s values before it
//! reads, and this item fails unless every one reads back as set, since
//! without them nothing enforces the fences once mxd is gone.

use super::{BitItem, BitItemId};
use crate::mission::build;
use crate::mission::landing::{self, LandingConfig};
use crate::mission::{Mission, MissionPlan, PlanItem};
use crate::vocab::{AutopilotKind, Variant};

/// ArduPlane: what RTL does when the mission has a DO_LAND_START.
pub const RTL_AUTOLAND: &str = "RTL_AUTOLAND";
/// ArduPilot: whether the autopilot enforces the fence we upload.
pub const FENCE_ENABLE: &str = "FENCE_ENABLE";
/// ArduPilot: which fences: bit 0 altitude, bit 1 the circle round home,
/// bit 2 the uploaded polygons and circles.
pub const FENCE_TYPE: &str = "FENCE_TYPE";
/// ArduPilot: what a breach does; 1 is RTL (Land where RTL cannot fly).
pub const FENCE_ACTION: &str = "FENCE_ACTION";
/// PX4: what a breach does (0 none, 1 warn, 2 hold, 3 return, 5 land).
pub const GF_ACTION: &str = "GF_ACTION";
/// PX4: trigger on a predicted breach, ahead of the line.
pub const GF_PREDICT: &str = "GF_PREDICT";

/// The autopilot's fence as the backup layer: the uploaded fences only
/// (ArduPilot's own altitude limit and home circle are not mxd's rules
/// and would turn a mission back mxd flies legally: FENCE_TYPE 4, not its
/// default 7), and a breach flies home. PX4 triggers at its line, not
/// ahead of it (GF_PREDICT 0), so it stays behind mxd's.
pub fn backup_fence(autopilot: Option<AutopilotKind>) -> Vec<(&'static str, f32)> {
    match autopilot {
        Some(AutopilotKind::ArduPilot) => {
            vec![(FENCE_ENABLE, 1.0), (FENCE_TYPE, 4.0), (FENCE_ACTION, 1.0)]
        }
        Some(AutopilotKind::Px4) => vec![(GF_ACTION, 3.0), (GF_PREDICT, 0.0)],
        _ => Vec::new(),
    }
}

/// What the shell sets before the BIT reads: the backup fence's values
/// when `backup` asks for it and the plan has fences to back up.
pub fn to_set(
    autopilot: Option<AutopilotKind>,
    plan: &MissionPlan,
    backup: bool,
) -> Vec<(&'static str, f32)> {
    if backup && !plan.fences.is_empty() {
        backup_fence(autopilot)
    } else {
        Vec::new()
    }
}

/// The parameters to read for `plan` flown by `autopilot` on `variant`,
/// with the backup fence or not. RTL_AUTOLAND is ArduPlane's: a copter
/// plan's own DO_LAND_START needs nothing.
pub fn wanted(
    autopilot: Option<AutopilotKind>,
    variant: Variant,
    plan: &MissionPlan,
    backup: bool,
) -> Vec<&'static str> {
    let mut names: Vec<&'static str> = to_set(autopilot, plan, backup)
        .into_iter()
        .map(|(n, _)| n)
        .collect();
    if autopilot != Some(AutopilotKind::ArduPilot) {
        return names;
    }
    if variant == Variant::FixedWing && has_landing_sequence(plan) {
        names.push(RTL_AUTOLAND);
    }
    if variant == Variant::FixedWing && build::added_approach_leg(plan).is_some() {
        names.extend(landing::PARAMS);
    }
    if !plan.fences.is_empty() && !names.contains(&FENCE_ENABLE) {
        names.push(FENCE_ENABLE);
    }
    names
}

fn has_landing_sequence(plan: &MissionPlan) -> bool {
    plan.items.iter().any(PlanItem::is_land_start)
}

pub use crate::vocab::AutopilotParams;

/// `landing`: the mission and how its added landing meets the wind, when
/// the plan was built for them.
pub(super) fn autopilot_params(
    autopilot: Option<AutopilotKind>,
    variant: Variant,
    plan: Option<&MissionPlan>,
    read: &AutopilotParams,
    landing: Option<(&Mission, &LandingConfig)>,
    backup: bool,
    refused: Option<&str>,
) -> BitItem {
    let id = BitItemId::AutopilotParams;
    let Some(plan) = plan else {
        return BitItem::pass(id, "no plan, nothing to check");
    };
    let names = wanted(autopilot, variant, plan, backup);
    if names.is_empty() {
        return BitItem::pass(id, "no autopilot parameter to check for this mission");
    }
    let value = |name: &str| read.get(name).copied().flatten();
    let mut notes = Vec::new();
    let set = to_set(autopilot, plan, backup);
    if !set.is_empty()
        && let Some(why) = refused
    {
        return BitItem::fail(
            id,
            format!(
                "the backup fence's lists did not go up to the autopilot ({why}); with \
                 its fence enabled and no polygon ArduCopter refuses to arm, and nothing would \
                 enforce the fences if mxd stopped. Fix the link, or set bit.backup_fence = \
                 false to fly with mxd's fence alone"
            ),
        );
    }
    if !set.is_empty() {
        let wrong: Vec<String> = set
            .iter()
            .filter_map(|&(name, want)| match value(name) {
                Some(v) if v == want => None,
                Some(v) => Some(format!("{name} reads {v}, not {want}")),
                None => Some(format!("{name} could not be read (set to {want})")),
            })
            .collect();
        if !wrong.is_empty() {
            return BitItem::fail(
                id,
                format!(
                    "the autopilot did not take the backup fence: {}; nothing would enforce \
                     the fences if mxd stopped. Fix the autopilot, or set \
                     bit.backup_fence = false to fly with mxd's fence alone",
                    wrong.join(", ")
                ),
            );
        }
        let said: Vec<String> = set.iter().map(|(n, v)| format!("{n} {v}")).collect();
        notes.push(format!(
            "backup fence set ({}): the autopilot turns back at its copy of the fences, \
             outside mxd's",
            said.join(", ")
        ));
    }
    if names.contains(&RTL_AUTOLAND) {
        match value(RTL_AUTOLAND) {
            None => {
                return BitItem::degraded(
                    id,
                    "RTL_AUTOLAND could not be read; ArduPlane refuses to arm with the \
                     mission's DO_LAND_START while it is 0: operator must acknowledge",
                );
            }
            Some(0.0) => {
                return BitItem::fail(
                    id,
                    "RTL_AUTOLAND is 0: ArduPlane refuses to arm with the mission's \
                     DO_LAND_START landing sequence; set RTL_AUTOLAND to 2 (RTL flies the \
                     landing sequence) or 1 (return home first)",
                );
            }
            Some(v) => notes.push(format!(
                "RTL_AUTOLAND {v}: RTL lands by the landing sequence"
            )),
        }
    }
    if names.contains(&FENCE_ENABLE) && set.is_empty() {
        notes.push(match value(FENCE_ENABLE) {
            Some(0.0) => {
                "FENCE_ENABLE 0: the autopilot does not enforce the uploaded fence, mxd does".into()
            }
            Some(v) => format!("FENCE_ENABLE {v}: the autopilot enforces the fence too"),
            None => "FENCE_ENABLE could not be read".into(),
        });
    }
    if names.contains(&landing::TECS_SINK_MAX)
        && let Some(leg) = build::added_approach_leg(plan)
    {
        let a = match landing::approach(read, leg.height_m) {
            Err(e) => {
                return BitItem::fail(
                    id,
                    format!("the landing mxd adds cannot be sized for this plane: {e}"),
                );
            }
            Ok(a) => a,
        };
        match a.check_leg(leg.length_m) {
            Err(why) => {
                return BitItem::degraded(
                    id,
                    format!(
                        "{why}; lengthen the last leg or plan a landing sequence: \
                         operator must acknowledge"
                    ),
                );
            }
            Ok(None) => notes.push(a.reason.clone()),
            Ok(Some(short)) => notes.push(format!("{}; {short}", a.reason)),
        }
        if let Some((mission, cfg)) = landing {
            let said = build::added_landing(mission, variant, Some(&a), cfg.wind)
                .map(|added| added.placement.note)
                .unwrap_or_default();
            if let Some(w) = cfg.wind {
                let (headwind, _) = w.components(leg.heading_deg);
                if -headwind > cfg.max_tailwind_m_s {
                    return BitItem::degraded(
                        id,
                        format!(
                            "{said}: a {:.1} m/s tailwind is more than landing.max_tailwind_m_s \
                             {}; plan a landing into the wind or acknowledge: operator must \
                             acknowledge",
                            -headwind, cfg.max_tailwind_m_s
                        ),
                    );
                }
            }
            if !said.is_empty() {
                notes.push(said);
            }
        }
    }
    BitItem::pass(id, notes.join("; "))
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::mission::PlanItem;
    use crate::position::{AltFrame, Location};

    fn plan(items: Vec<PlanItem>) -> MissionPlan {
        MissionPlan {
            items,
            fences: vec![],
            rally: vec![],
        }
    }

    fn landing_plan() -> MissionPlan {
        plan(vec![
            PlanItem::Takeoff { alt_m: 30.0 },
            PlanItem::LandStart,
            PlanItem::Land {
                location: Location::new(-35.36, 149.16, 0.0, AltFrame::Relative),
            },
        ])
    }

    fn read(pairs: &[(&str, Option<f32>)]) -> AutopilotParams {
        pairs.iter().map(|(n, v)| (n.to_string(), *v)).collect()
    }

    #[test]
    fn the_approach_leg_is_the_waypoint_right_before_nav_land() {
        let at = |lat_deg: f64, alt_m: f64| PlanItem::Waypoint {
            waypoint_id: None,
            location: Location::new(lat_deg, 149.16, alt_m, AltFrame::Relative),
            hold: std::time::Duration::ZERO,
            acceptance_radius_m: 0.0,
        };
        let land = PlanItem::Land {
            location: Location::new(-35.36, 149.16, 0.0, AltFrame::Relative),
        };
        // Approach 0.002° (222 m) south; entry and base further out.
        let approach = at(-35.362, 30.0);
        for before in [vec![], vec![at(-35.364, 30.0)], vec![at(-35.364, 30.0); 2]] {
            let mut items = vec![PlanItem::Takeoff { alt_m: 30.0 }, PlanItem::LandStart];
            items.extend(before.clone());
            items.extend([approach.clone(), land.clone()]);
            let leg = build::added_approach_leg(&plan(items)).expect("an approach leg");
            assert!((leg.length_m - 222.4).abs() < 0.5, "{leg:?}");
            assert!((leg.height_m - 30.0).abs() < 1e-9, "{leg:?}");
            assert!(leg.heading_deg.abs() < 0.5, "{leg:?}");
        }
        // Not a sequence mxd adds: four waypoints, or none.
        let mut items = vec![PlanItem::LandStart];
        items.extend(vec![at(-35.364, 30.0); 3]);
        items.extend([approach, land.clone()]);
        assert_eq!(build::added_approach_leg(&plan(items)), None);
        assert_eq!(
            build::added_approach_leg(&plan(vec![PlanItem::LandStart, land])),
            None
        );
    }

    #[test]
    fn a_landing_sequence_on_arduplane_needs_rtl_autoland() {
        let ap = Some(AutopilotKind::ArduPilot);
        let p = landing_plan();
        assert_eq!(
            wanted(ap, Variant::FixedWing, &p, false),
            vec![RTL_AUTOLAND]
        );
        let item = autopilot_params(
            ap,
            Variant::FixedWing,
            Some(&p),
            &read(&[(RTL_AUTOLAND, Some(0.0))]),
            None,
            false,
            None,
        );
        assert_eq!(item.verdict, super::super::BitVerdict::Fail);
        assert!(item.reason.contains("set RTL_AUTOLAND to 2"), "{item}");
        let item = autopilot_params(
            ap,
            Variant::FixedWing,
            Some(&p),
            &read(&[(RTL_AUTOLAND, None)]),
            None,
            false,
            None,
        );
        assert_eq!(item.verdict, super::super::BitVerdict::Degraded);
        let item = autopilot_params(
            ap,
            Variant::FixedWing,
            Some(&p),
            &read(&[(RTL_AUTOLAND, Some(2.0))]),
            None,
            false,
            None,
        );
        assert_eq!(item.verdict, super::super::BitVerdict::Pass, "{item}");
    }

    #[test]
    fn px4_and_plans_without_a_landing_sequence_need_nothing() {
        assert!(
            wanted(
                Some(AutopilotKind::Px4),
                Variant::FixedWing,
                &landing_plan(),
                false
            )
            .is_empty()
        );
        // A copter's plan may carry a DO_LAND_START of its own.
        assert!(
            wanted(
                Some(AutopilotKind::ArduPilot),
                Variant::Multirotor,
                &landing_plan(),
                false
            )
            .is_empty()
        );
        let route = plan(vec![PlanItem::ReturnToLaunch]);
        assert!(
            wanted(
                Some(AutopilotKind::ArduPilot),
                Variant::FixedWing,
                &route,
                false
            )
            .is_empty()
        );
        let item = autopilot_params(
            Some(AutopilotKind::Px4),
            Variant::FixedWing,
            Some(&landing_plan()),
            &read(&[]),
            None,
            false,
            None,
        );
        assert_eq!(item.verdict, super::super::BitVerdict::Pass);
    }

    fn fenced() -> MissionPlan {
        use crate::mission::{Fence, FenceKind, FenceShape};
        use crate::position::LatLon;
        let mut p = plan(vec![PlanItem::Takeoff { alt_m: 30.0 }]);
        p.fences = vec![Fence {
            kind: FenceKind::Inclusion,
            shape: FenceShape::Circle {
                center: LatLon::new(-35.36, 149.16),
                radius_m: 300.0,
            },
        }];
        p
    }

    fn backup_item(autopilot: AutopilotKind, read_back: &AutopilotParams) -> BitItem {
        autopilot_params(
            Some(autopilot),
            Variant::Multirotor,
            Some(&fenced()),
            read_back,
            None,
            true,
            None,
        )
    }

    #[test]
    fn the_backup_fence_is_set_and_read_back_on_both_autopilots() {
        use super::super::BitVerdict;
        let p = fenced();
        let ap = Some(AutopilotKind::ArduPilot);
        assert_eq!(
            to_set(ap, &p, true),
            vec![(FENCE_ENABLE, 1.0), (FENCE_TYPE, 4.0), (FENCE_ACTION, 1.0)]
        );
        assert_eq!(
            wanted(ap, Variant::Multirotor, &p, true),
            vec![FENCE_ENABLE, FENCE_TYPE, FENCE_ACTION]
        );
        assert_eq!(
            wanted(Some(AutopilotKind::Px4), Variant::Multirotor, &p, true),
            vec![GF_ACTION, GF_PREDICT]
        );
        // Off, or nothing to back up: nothing is set.
        assert!(to_set(ap, &p, false).is_empty());
        assert!(to_set(ap, &plan(vec![]), true).is_empty());
        assert_eq!(
            wanted(ap, Variant::Multirotor, &p, false),
            vec![FENCE_ENABLE]
        );

        let taken = read(&[
            (FENCE_ENABLE, Some(1.0)),
            (FENCE_TYPE, Some(4.0)),
            (FENCE_ACTION, Some(1.0)),
        ]);
        let item = backup_item(AutopilotKind::ArduPilot, &taken);
        assert_eq!(item.verdict, BitVerdict::Pass, "{item}");
        assert!(item.reason.contains("backup fence set"), "{item}");
        let item = backup_item(
            AutopilotKind::Px4,
            &read(&[(GF_ACTION, Some(3.0)), (GF_PREDICT, Some(0.0))]),
        );
        assert_eq!(item.verdict, BitVerdict::Pass, "{item}");
    }

    #[test]
    fn a_backup_fence_whose_lists_did_not_go_up_fails_the_bit_even_with_its_parameters_set() {
        use super::super::BitVerdict;
        let taken = read(&[
            (FENCE_ENABLE, Some(1.0)),
            (FENCE_TYPE, Some(4.0)),
            (FENCE_ACTION, Some(1.0)),
        ]);
        let item = autopilot_params(
            Some(AutopilotKind::ArduPilot),
            Variant::Multirotor,
            Some(&fenced()),
            &taken,
            None,
            true,
            Some("fence upload: no MISSION_ACK"),
        );
        assert_eq!(item.verdict, BitVerdict::Fail, "{item}");
        assert!(item.reason.contains("no MISSION_ACK"), "{item}");
        assert!(item.reason.contains("bit.backup_fence = false"), "{item}");
    }

    #[test]
    fn a_backup_fence_the_autopilot_did_not_take_fails_the_bit() {
        use super::super::BitVerdict;
        // ArduCopter keeping its default FENCE_TYPE 7 (altitude and home circle too).
        let kept = read(&[
            (FENCE_ENABLE, Some(1.0)),
            (FENCE_TYPE, Some(7.0)),
            (FENCE_ACTION, Some(1.0)),
        ]);
        let item = backup_item(AutopilotKind::ArduPilot, &kept);
        assert_eq!(item.verdict, BitVerdict::Fail, "{item}");
        assert!(item.reason.contains("FENCE_TYPE reads 7, not 4"), "{item}");
        assert!(item.reason.contains("bit.backup_fence = false"), "{item}");
        // PX4 that never answered for GF_ACTION, holding instead of returning.
        let item = backup_item(
            AutopilotKind::Px4,
            &read(&[(GF_ACTION, None), (GF_PREDICT, Some(0.0))]),
        );
        assert_eq!(item.verdict, BitVerdict::Fail, "{item}");
        assert!(
            item.reason.contains("GF_ACTION could not be read"),
            "{item}"
        );
        // With the setting off, FENCE_ENABLE 0 is only noted.
        let item = autopilot_params(
            Some(AutopilotKind::ArduPilot),
            Variant::Multirotor,
            Some(&fenced()),
            &read(&[(FENCE_ENABLE, Some(0.0))]),
            None,
            false,
            None,
        );
        assert_eq!(item.verdict, BitVerdict::Pass, "{item}");
        assert!(item.reason.contains("does not enforce"), "{item}");
    }
}
