//! A plane's added landing held against the wind the autopilot measures.
//!
//! Before take-off only a forecast can say where the wind comes from
//! (`executor.landing.wind`); once the plane has flown a while, ArduPilot's
//! own estimate (WIND) does, and it is the better of the two. When the
//! route's last item becomes current, the executor places the landing
//! again for the measured wind (`build::replace_added_landing`) and, when
//! that turns the final by more than 30°, uploads the plan with the new
//! landing. The items before DO_LAND_START keep their indices, so the
//! vehicle goes on flying the item it is on; ArduPlane restarts that item
//! when its mission changes, which is why this happens as the item begins
//! (a loiter's time would start again) and not later. Once per flight: a
//! wandering estimate must not re-plan the landing over and over.

use std::sync::Arc;

use crate::executor::commands::{AlertKind, AlertSeverity};
use crate::executor::metrics::Transition;
use crate::executor::state::{FlightState, Variant};
use crate::failsafe::FailsafeAction;
use crate::mission::PlanItem;
use crate::mission::build::{added_approach_leg, landing_index, replace_added_landing};
use crate::mission::landing::{Approach, turn_deg};
use crate::time::MonoTime;

use super::ops::{Payload, UploadPurpose};
use super::{Executor, LinkStatus, Out};

/// A plane's landing: its approach, sized from its parameters at the BIT
/// for the landing sequence mxd adds (`mission::landing`), the jump to
/// that sequence after a failsafe RTL, and the once-per-flight wind check.
#[derive(Clone, Debug, Default)]
pub(super) struct Landing {
    pub(super) approach: Option<Approach>,
    /// The added landing was held against the autopilot's wind estimate:
    /// once per flight.
    pub(super) wind_checked: bool,
    /// Fixed-wing: a failsafe RTL was sent; jump to the landing sequence as
    /// soon as the autopilot shows it took the RTL.
    pub(super) fw_pending: bool,
    /// Fixed-wing: the landing sequence is being flown.
    pub(super) started: bool,
}

/// A final turned by less than this is left as uploaded.
const REPLAN_DEG: f64 = 30.0;

impl Executor {
    /// `current_changed`: this step's telemetry made a new item current.
    pub(super) fn consider_landing_wind(
        &mut self,
        now: MonoTime,
        current_changed: bool,
        out: &mut Out,
    ) {
        if !current_changed
            || self.landing.wind_checked
            || self.cfg.variant != Variant::FixedWing
            || self.state != FlightState::FlyMission
            || self.vehicle.link != LinkStatus::Up
            || self.ops.op.is_some()
            || self.patching.following
            || self.ops.halted.is_some()
            || self.failsafe.ladders.latched() > FailsafeAction::Warn
            || now.saturating_since(self.state_since) < self.cfg.landing.measured_wind_after
        {
            return;
        }
        let (Some(current), Some(wind)) =
            (self.progress.mission_current, self.vehicle.telemetry.wind)
        else {
            return;
        };
        let Some(start) = landing_index(&self.progress.plan, self.cfg.variant) else {
            return;
        };
        let last_route_item = self.progress.plan.items[..usize::from(start)]
            .iter()
            .rposition(PlanItem::flies_to_location);
        if last_route_item != Some(usize::from(current)) {
            return;
        }
        self.landing.wind_checked = true;
        let Some(leg) = added_approach_leg(&self.progress.plan) else {
            return;
        };
        let Some((plan, added)) = replace_added_landing(
            &self.progress.plan,
            self.landing.approach.as_ref(),
            Some(wind),
            &self.progress.fences,
        ) else {
            return;
        };
        let turned = turn_deg(leg.heading_deg, added.placement.heading_deg);
        let measured = format!(
            "the autopilot measures {:.1} m/s of wind from {:03.0}°",
            wind.speed_m_s, wind.from_deg
        );
        if turned <= REPLAN_DEG {
            let (headwind, _) = wind.components(leg.heading_deg);
            if -headwind > self.cfg.landing.max_tailwind_m_s {
                self.alert(
                    AlertSeverity::Warning,
                    AlertKind::LandingReplanned,
                    format!(
                        "{measured}, a {:.1} m/s tailwind on the landing as uploaded, which \
                         cannot be turned: {}",
                        -headwind, added.placement.note
                    ),
                    out,
                );
            }
            return;
        }
        self.alert(
            AlertSeverity::Info,
            AlertKind::LandingReplanned,
            format!(
                "{measured}: {}; the landing sequence is uploaded again, the route goes on",
                added.placement.note
            ),
            out,
        );
        self.start_op_with(
            now,
            Transition::UploadMission,
            Payload::Upload {
                plan: Arc::new(plan),
                purpose: UploadPurpose::Patch {
                    set_current: current,
                },
                mission: None,
            },
            out,
        );
    }
}
