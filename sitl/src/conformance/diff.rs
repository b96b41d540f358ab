//! Comparing two recordings. Values compare exactly, except numbers under a key whose name ends
//! in a measured unit (`_s`, `_hz`, `_m`, `_m_s`): those compare within the tolerance the
//! expected recording states in `meta.tolerances`. `meta` and keys starting with `info` are not
//! compared. Differences the simulated vehicle is allowed to have are listed, each with its
//! reason, in `sitl/conformance/known_differences.toml`.

use serde::Deserialize;
use serde_json::Value;

/// One place where two recordings disagree.
#[derive(Debug, Clone, PartialEq)]
pub struct Difference {
    /// `section.key[index].key`, e.g. `flight.reached` or `items.every_kind.items[3].got.p2`.
    pub path: String,
    /// `None` when the expected recording has no such value.
    pub expected: Option<Value>,
    pub actual: Option<Value>,
}

impl std::fmt::Display for Difference {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        let show = |v: &Option<Value>| {
            v.as_ref()
                .map_or_else(|| "(missing)".to_string(), |v| v.to_string())
        };
        write!(
            f,
            "{}: expected {} got {}",
            self.path,
            show(&self.expected),
            show(&self.actual)
        )
    }
}

#[derive(Debug, Clone, Copy, PartialEq)]
struct Tolerance {
    abs: f64,
    rel: f64,
}

fn tolerances(expected: &Value) -> Vec<(String, Tolerance)> {
    let mut out: Vec<(String, Tolerance)> = expected["meta"]["tolerances"]
        .as_object()
        .map(|m| {
            m.iter()
                .map(|(k, v)| {
                    (
                        k.clone(),
                        Tolerance {
                            abs: v["abs"].as_f64().unwrap_or(0.0),
                            rel: v["rel"].as_f64().unwrap_or(0.0),
                        },
                    )
                })
                .collect()
        })
        .unwrap_or_default();
    // Longest suffix first, so `_m_s` wins over `_s`.
    out.sort_by_key(|t| std::cmp::Reverse(t.0.len()));
    out
}

/// Every difference between `expected` and `actual` outside `meta` and `info*` keys.
pub fn diff(expected: &Value, actual: &Value) -> Vec<Difference> {
    let tol = tolerances(expected);
    let mut out = Vec::new();
    let (Some(e), Some(a)) = (expected.as_object(), actual.as_object()) else {
        out.push(Difference {
            path: String::new(),
            expected: Some(expected.clone()),
            actual: Some(actual.clone()),
        });
        return out;
    };
    let mut keys: Vec<&String> = e.keys().chain(a.keys()).collect();
    keys.sort();
    keys.dedup();
    for k in keys {
        if k == "meta" {
            continue;
        }
        walk(k, &mut vec![k.clone()], e.get(k), a.get(k), &tol, &mut out);
    }
    out
}

fn walk(
    path: &str,
    segments: &mut Vec<String>,
    e: Option<&Value>,
    a: Option<&Value>,
    tol: &[(String, Tolerance)],
    out: &mut Vec<Difference>,
) {
    if segments.last().is_some_and(|s| s.starts_with("info")) {
        return;
    }
    match (e, a) {
        (Some(Value::Object(eo)), Some(Value::Object(ao))) => {
            let mut keys: Vec<&String> = eo.keys().chain(ao.keys()).collect();
            keys.sort();
            keys.dedup();
            for k in keys {
                segments.push(k.clone());
                walk(
                    &format!("{path}.{k}"),
                    segments,
                    eo.get(k),
                    ao.get(k),
                    tol,
                    out,
                );
                segments.pop();
            }
        }
        (Some(Value::Array(ea)), Some(Value::Array(aa))) if scalar_list(ea) && scalar_list(aa) => {
            // A list of plain values is one fact (a sequence), shown whole.
            if !lists_equal(ea, aa, tolerance_for(segments, tol)) {
                out.push(Difference {
                    path: path.to_string(),
                    expected: e.cloned(),
                    actual: a.cloned(),
                });
            }
        }
        (Some(Value::Array(ea)), Some(Value::Array(aa))) => {
            if ea.len() != aa.len() {
                out.push(Difference {
                    path: format!("{path}.length"),
                    expected: Some(Value::from(ea.len())),
                    actual: Some(Value::from(aa.len())),
                });
            }
            for i in 0..ea.len().max(aa.len()) {
                segments.push(format!("[{i}]"));
                walk(
                    &format!("{path}[{i}]"),
                    segments,
                    ea.get(i),
                    aa.get(i),
                    tol,
                    out,
                );
                segments.pop();
            }
        }
        (Some(ev), Some(av)) => {
            if !values_equal(ev, av, tolerance_for(segments, tol)) {
                out.push(Difference {
                    path: path.to_string(),
                    expected: Some(ev.clone()),
                    actual: Some(av.clone()),
                });
            }
        }
        (None, None) => {}
        (e, a) => out.push(Difference {
            path: path.to_string(),
            expected: e.cloned(),
            actual: a.cloned(),
        }),
    }
}

fn scalar_list(v: &[Value]) -> bool {
    v.iter().all(|x| !x.is_object() && !x.is_array())
}

fn lists_equal(e: &[Value], a: &[Value], tol: Option<Tolerance>) -> bool {
    e.len() == a.len() && e.iter().zip(a).all(|(x, y)| values_equal(x, y, tol))
}

/// The tolerance of the nearest enclosing key with a unit suffix.
fn tolerance_for(segments: &[String], tol: &[(String, Tolerance)]) -> Option<Tolerance> {
    segments
        .iter()
        .rev()
        .filter(|s| !s.starts_with('['))
        .find_map(|s| {
            tol.iter()
                .find(|(suffix, _)| s.ends_with(suffix.as_str()))
                .map(|(_, t)| *t)
        })
}

fn values_equal(e: &Value, a: &Value, tol: Option<Tolerance>) -> bool {
    match (e.as_f64(), a.as_f64(), tol) {
        (Some(x), Some(y), Some(t)) => (x - y).abs() <= t.abs.max(t.rel * x.abs()),
        // JSON float parsing may be one ULP off; anything closer than that is the same value.
        (Some(x), Some(y), None) => (x - y).abs() <= 1e-12 * x.abs().max(y.abs()),
        _ => e == a,
    }
}

/// One line of `known_differences.toml`.
#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct KnownDifference {
    /// Profiles it applies to: `arducopter`, `arduplane`, `px4`.
    pub profiles: Vec<String>,
    /// A path pattern; `*` matches any run of characters.
    pub path: String,
    pub reason: String,
}

#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct KnownDifferences {
    #[serde(default)]
    pub difference: Vec<KnownDifference>,
}

#[derive(Debug, thiserror::Error)]
pub enum KnownDifferencesError {
    #[error("known differences: {0}")]
    Toml(#[from] toml::de::Error),
    #[error("known difference {path:?}: empty reason")]
    NoReason { path: String },
    #[error("known difference {path:?}: unknown profile {profile:?} (arducopter, arduplane, px4)")]
    UnknownProfile { path: String, profile: String },
}

impl KnownDifferences {
    pub fn parse(text: &str) -> Result<Self, KnownDifferencesError> {
        let k: KnownDifferences = toml::from_str(text)?;
        for d in &k.difference {
            if d.reason.trim().is_empty() {
                return Err(KnownDifferencesError::NoReason {
                    path: d.path.clone(),
                });
            }
            for p in &d.profiles {
                if !["arducopter", "arduplane", "px4"].contains(&p.as_str()) {
                    return Err(KnownDifferencesError::UnknownProfile {
                        path: d.path.clone(),
                        profile: p.clone(),
                    });
                }
            }
        }
        Ok(k)
    }
}

/// A diff sorted into what the list explains and what it does not.
#[derive(Debug, Default)]
pub struct Verdict {
    pub unexplained: Vec<Difference>,
    pub explained: Vec<(Difference, String)>,
    /// Entries for this profile that explain nothing any more (the sim was fixed: delete them).
    pub stale: Vec<KnownDifference>,
}

impl Verdict {
    pub fn ok(&self) -> bool {
        self.unexplained.is_empty() && self.stale.is_empty()
    }
}

impl std::fmt::Display for Verdict {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        for d in &self.unexplained {
            writeln!(f, "  UNEXPLAINED {d}")?;
        }
        for k in &self.stale {
            writeln!(
                f,
                "  STALE known difference (matches nothing): {} ({})",
                k.path, k.reason
            )?;
        }
        for (d, why) in &self.explained {
            writeln!(f, "  known       {d}  [{why}]")?;
        }
        Ok(())
    }
}

pub fn judge(profile: &str, diffs: Vec<Difference>, known: &KnownDifferences) -> Verdict {
    let mine: Vec<&KnownDifference> = known
        .difference
        .iter()
        .filter(|k| k.profiles.iter().any(|p| p == profile))
        .collect();
    let mut used = vec![false; mine.len()];
    let mut v = Verdict::default();
    for d in diffs {
        match mine.iter().position(|k| glob(&k.path, &d.path)) {
            Some(i) => {
                used[i] = true;
                v.explained.push((d, mine[i].reason.clone()));
            }
            None => v.unexplained.push(d),
        }
    }
    v.stale = mine
        .iter()
        .zip(used)
        .filter(|(_, u)| !u)
        .map(|(k, _)| (*k).clone())
        .collect();
    v
}

/// `*` matches any run of characters (including dots and brackets); everything else literally.
pub fn glob(pattern: &str, s: &str) -> bool {
    fn go(p: &[u8], s: &[u8]) -> bool {
        match p.split_first() {
            None => s.is_empty(),
            Some((b'*', rest)) => (0..=s.len()).any(|i| go(rest, &s[i..])),
            Some((c, rest)) => s.first() == Some(c) && go(rest, &s[1..]),
        }
    }
    go(pattern.as_bytes(), s.as_bytes())
}

#[cfg(test)]
mod tests {
    use super::*;
    use serde_json::json;

    fn meta() -> Value {
        json!({"tolerances": {"_s": {"abs": 2.0, "rel": 0.1}, "_m_s": {"abs": 0.2}}})
    }

    #[test]
    fn times_compare_within_tolerance_and_other_numbers_exactly() {
        let e = json!({"meta": meta(), "boot": {"ready_s": 40.0, "count": 3, "rate_m_s": 1.5}});
        let a = json!({"boot": {"ready_s": 42.5, "count": 3, "rate_m_s": 1.6}});
        assert!(diff(&e, &a).is_empty());
        let a = json!({"boot": {"ready_s": 45.0, "count": 4, "rate_m_s": 2.0}});
        let paths: Vec<String> = diff(&e, &a).into_iter().map(|d| d.path).collect();
        assert_eq!(paths, ["boot.count", "boot.rate_m_s", "boot.ready_s"]);
    }

    #[test]
    fn sequences_are_one_fact_and_missing_keys_are_differences() {
        let e = json!({"meta": meta(), "flight": {"reached": [1, 2, 3], "x": {"y": 1}}});
        let a = json!({"flight": {"reached": [1, 3], "z": true}});
        let d = diff(&e, &a);
        let paths: Vec<&str> = d.iter().map(|d| d.path.as_str()).collect();
        assert_eq!(paths, ["flight.reached", "flight.x", "flight.z"]);
    }

    #[test]
    fn info_keys_are_not_compared() {
        let e = json!({"meta": meta(), "f": {"info_samples": [1, 2]}});
        let a = json!({"f": {"info_samples": [3]}});
        assert!(diff(&e, &a).is_empty());
    }

    #[test]
    fn known_differences_explain_and_go_stale() {
        let known = KnownDifferences::parse(
            "[[difference]]\nprofiles = [\"arducopter\"]\npath = \"boot.*\"\nreason = \"r1\"\n\
             [[difference]]\nprofiles = [\"arducopter\"]\npath = \"flight.x\"\nreason = \"r2\"\n",
        )
        .unwrap();
        let d = vec![Difference {
            path: "boot.a[2].b".into(),
            expected: None,
            actual: None,
        }];
        let v = judge("arducopter", d.clone(), &known);
        assert_eq!(v.explained.len(), 1);
        assert_eq!(v.stale.len(), 1);
        assert!(!v.ok());
        let v = judge("px4", d, &known);
        assert_eq!(v.unexplained.len(), 1);
        assert!(v.stale.is_empty());
    }

    #[test]
    fn a_known_difference_needs_a_reason_and_a_real_profile() {
        assert!(
            KnownDifferences::parse(
                "[[difference]]\nprofiles=[\"copter\"]\npath=\"a\"\nreason=\"x\""
            )
            .is_err()
        );
        assert!(
            KnownDifferences::parse("[[difference]]\nprofiles=[\"px4\"]\npath=\"a\"\nreason=\" \"")
                .is_err()
        );
    }
}
