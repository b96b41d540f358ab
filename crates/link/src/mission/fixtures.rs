//! What the machines' and the codec's unit tests share: a plan with every
//! typed item, the vehicle's ids, and a plan comparison up to wire precision.

use std::time::Duration;

use mavlink::MavHeader;
use mxd_core::mission::plan::{PlanItem, SpeedKind};
use mxd_core::position::{AltFrame, Location};

use super::{Endpoints, same_item};

pub(super) fn plan() -> Vec<PlanItem> {
    let loc = |lat: f64, lon: f64| Location::new(lat, lon, 30.0, AltFrame::Relative);
    vec![
        PlanItem::Takeoff { alt_m: 30.0 },
        PlanItem::ChangeSpeed {
            speed_m_s: 8.5,
            kind: SpeedKind::Groundspeed,
        },
        PlanItem::Waypoint {
            waypoint_id: Some(7),
            location: loc(-35.3632621, 149.1652374),
            hold: Duration::from_millis(2500),
            acceptance_radius_m: 2.0,
        },
        PlanItem::LoiterTime {
            waypoint_id: Some(8),
            location: loc(-35.364, 149.166),
            hold: Duration::from_secs(10),
        },
        PlanItem::LandStart,
        PlanItem::Land {
            location: Location::new(-35.3633, 149.1652, 0.0, AltFrame::Amsl),
        },
        PlanItem::ReturnToLaunch,
    ]
}

pub(super) fn h() -> MavHeader {
    MavHeader {
        system_id: 1,
        component_id: 1,
        sequence: 0,
    }
}

pub(super) fn peers() -> Endpoints {
    Endpoints::new((1, 1), (1, 191))
}

/// The first plan index where the vehicle's mission differs from ours.
#[derive(Clone, Debug, PartialEq)]
pub(super) struct PlanMismatch {
    plan_index: usize,
    expected: Option<PlanItem>,
    found: Option<PlanItem>,
}

pub(super) fn compare_plans(
    uploaded: &[PlanItem],
    downloaded: &[PlanItem],
) -> Result<(), Box<PlanMismatch>> {
    let n = uploaded.len().max(downloaded.len());
    for i in 0..n {
        let (a, b) = (uploaded.get(i), downloaded.get(i));
        let same = match (a, b) {
            (Some(a), Some(b)) => same_item(a, b),
            _ => false,
        };
        if !same {
            return Err(Box::new(PlanMismatch {
                plan_index: i,
                expected: a.cloned(),
                found: b.cloned(),
            }));
        }
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn compare_reports_the_first_different_item() {
        let mut other = plan();
        other[2] = PlanItem::ReturnToLaunch;
        let err = compare_plans(&plan(), &other).unwrap_err();
        assert_eq!(err.plan_index, 2);
        assert_eq!(
            compare_plans(&plan(), &plan()[..3]).unwrap_err().plan_index,
            3
        );
    }
}
