//! The supervisor's restart policy under random failure timelines: never
//! more than `max_restarts` restarts in any window, a backoff that only
//! grows with the restarts in the window, and an escalation that is final.
//! `PROPTEST_RNG_SEED` reproduces a run; regressions are kept in
//! `tests/restart.proptest-regressions`.

use std::time::Duration;

use mxd_core::restart::{ChildExit, RestartDecision, RestartPolicy, RestartState, decide};
use mxd_core::time::MonoTime;
use proptest::prelude::*;

/// Valid policies: 0..8 restarts in 1..120 s, backoff 1 ms..2 s, factor
/// 1..4, the cap inside the window.
fn policies() -> impl Strategy<Value = RestartPolicy> {
    (0u32..8, 1_000u64..120_000, 1u64..2_000, 1.0f64..4.0).prop_flat_map(
        |(max_restarts, window_ms, base_ms, factor)| {
            let max_cap = if max_restarts == 0 {
                window_ms
            } else {
                window_ms / u64::from(max_restarts)
            };
            let base_ms = base_ms.min(max_cap.max(1));
            (base_ms..=max_cap.max(base_ms)).prop_map(move |cap_ms| RestartPolicy {
                max_restarts,
                window: Duration::from_millis(window_ms),
                backoff_base: Duration::from_millis(base_ms),
                backoff_factor: factor,
                backoff_cap: Duration::from_millis(cap_ms),
            })
        },
    )
}

/// A child's life: the gaps between it being (re)started and failing.
fn lifetimes() -> impl Strategy<Value = Vec<u64>> {
    prop::collection::vec(prop_oneof![0u64..50, 0u64..5_000, 0u64..200_000], 1..60)
}

struct Run {
    decisions: Vec<(MonoTime, RestartDecision)>,
}

/// Fails the child `lifetimes.len()` times, each failure `gap` after the
/// restart before it took effect.
fn run(policy: &RestartPolicy, lifetimes: &[u64]) -> Run {
    let mut state = RestartState::new();
    let mut now = MonoTime::ZERO;
    let mut decisions = Vec::new();
    for gap in lifetimes {
        now = now + Duration::from_millis(*gap);
        let d = decide(policy, &mut state, ChildExit::Failed, now);
        decisions.push((now, d));
        if let RestartDecision::Restart { after, .. } = d {
            now = now + after;
        }
    }
    Run { decisions }
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(
        std::env::var("PROPTEST_CASES").ok().and_then(|v| v.parse().ok()).unwrap_or(512)
    ))]

    #[test]
    fn never_more_than_max_restarts_in_any_window(policy in policies(), lives in lifetimes()) {
        policy.validate().unwrap();
        let r = run(&policy, &lives);
        let starts: Vec<MonoTime> = r
            .decisions
            .iter()
            .filter_map(|(t, d)| match d {
                RestartDecision::Restart { after, .. } => Some(*t + *after),
                _ => None,
            })
            .collect();
        for (i, first) in starts.iter().enumerate() {
            let within = starts[i..]
                .iter()
                .take_while(|t| t.saturating_since(*first) < policy.window)
                .count();
            prop_assert!(
                within as u32 <= policy.max_restarts,
                "{within} restarts within {:?} from {first:?}: {starts:?}",
                policy.window
            );
        }
    }

    #[test]
    fn backoff_grows_with_the_restarts_in_the_window(policy in policies(), lives in lifetimes()) {
        let r = run(&policy, &lives);
        let mut by_number: Vec<(u32, Duration)> = r
            .decisions
            .iter()
            .filter_map(|(_, d)| match d {
                RestartDecision::Restart { after, restart } => Some((*restart, *after)),
                _ => None,
            })
            .collect();
        by_number.sort();
        for pair in by_number.windows(2) {
            prop_assert!(pair[0].1 <= pair[1].1, "{pair:?}");
        }
        for (_, after) in &by_number {
            prop_assert!(*after <= policy.backoff_cap);
        }
    }

    #[test]
    fn escalation_is_final(policy in policies(), lives in lifetimes()) {
        let r = run(&policy, &lives);
        let first = r
            .decisions
            .iter()
            .position(|(_, d)| matches!(d, RestartDecision::Escalate { .. }));
        if let Some(first) = first {
            for (_, d) in &r.decisions[first + 1..] {
                prop_assert_eq!(*d, RestartDecision::AlreadyEscalated);
            }
        } else {
            let all_restarts = r
                .decisions
                .iter()
                .all(|(_, d)| matches!(d, RestartDecision::Restart { .. }));
            prop_assert!(all_restarts);
        }
    }

    #[test]
    fn a_child_failing_at_every_start_escalates_after_exactly_max_restarts(
        policy in policies(),
    ) {
        let lives = vec![0u64; policy.max_restarts as usize + 5];
        let r = run(&policy, &lives);
        let restarts = r
            .decisions
            .iter()
            .take_while(|(_, d)| matches!(d, RestartDecision::Restart { .. }))
            .count();
        prop_assert_eq!(restarts as u32, policy.max_restarts);
        let escalated = matches!(
            r.decisions[restarts].1,
            RestartDecision::Escalate { .. }
        );
        prop_assert!(escalated);
    }
}
