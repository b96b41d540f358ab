//! What the executor counts for its metrics (`ExecutorMetrics`): failed
//! transitions, retries, the latest failure of each, failsafe re-sends and
//! late answers. Rules only add to them; nothing decides on them.

use std::collections::BTreeMap;

use crate::executor::metrics::Transition;
use crate::executor::state::FlightState;

#[derive(Clone, Debug, Default)]
pub(super) struct Counters {
    pub(super) transition_failures_by_state: BTreeMap<FlightState, u32>,
    pub(super) retry_counts: BTreeMap<Transition, u32>,
    pub(super) last_failure: BTreeMap<Transition, String>,
    pub(super) failsafe_resends: u32,
    pub(super) late_outcomes: u32,
}

impl Counters {
    /// An outcome that answers no attempt the executor waits for.
    pub(super) fn late(&mut self) {
        self.late_outcomes = self.late_outcomes.saturating_add(1);
    }

    /// Transition `t` in `state` failed an attempt for `reason`.
    pub(super) fn failed(&mut self, state: FlightState, t: Transition, reason: &str) {
        *self.transition_failures_by_state.entry(state).or_insert(0) += 1;
        self.last_failure.insert(t, reason.to_string());
    }

    pub(super) fn retried(&mut self, t: Transition) {
        *self.retry_counts.entry(t).or_insert(0) += 1;
    }

    pub(super) fn failsafe_resent(&mut self) {
        self.failsafe_resends = self.failsafe_resends.saturating_add(1);
    }
}
