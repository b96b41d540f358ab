//! The simulated vehicle held to the real autopilots: the conformance probes run against the pure
//! `Sim` in-process (ArduPilot/PX4 boot timing, seed 1, stepped as fast as the CPU allows) and
//! the recording is diffed against the real autopilots' fixtures in `sitl/conformance/fixtures`.
//! Any difference not listed, with its reason, in `sitl/conformance/known_differences.toml`
//! fails; so does a listed difference that no longer occurs. The simulated recording is written to
//! `$CARGO_TARGET_TMPDIR/conformance/<profile>/recording.json` for `mxd-conformance diff`.

use mxd_sitl::Profile;
use mxd_sitl::conformance::{self, diff};

fn check(profile: Profile) {
    let key = conformance::profile_key(profile);
    let fixture = conformance::load_fixture(profile).expect("fixture");
    let known = conformance::known_differences().expect("known differences");
    let rec = conformance::record_sim(profile);
    let out = std::path::Path::new(env!("CARGO_TARGET_TMPDIR"))
        .join("conformance")
        .join(key);
    std::fs::create_dir_all(&out).expect("output dir");
    std::fs::write(out.join("recording.json"), conformance::to_pretty(&rec)).expect("write");
    let verdict = diff::judge(key, diff::diff(&fixture, &rec), &known);
    assert!(
        verdict.ok(),
        "{key}: the simulated vehicle differs from the real autopilot ({} unexplained, {} stale):\n{verdict}\
         simulated recording: {}",
        verdict.unexplained.len(),
        verdict.stale.len(),
        out.join("recording.json").display()
    );
}

#[test]
fn arducopter_matches_real_arducopter() {
    check(Profile::ArduCopter);
}

#[test]
fn arduplane_matches_real_arduplane() {
    check(Profile::ArduPlane);
}

#[test]
fn px4_matches_real_px4() {
    check(Profile::Px4Quad);
}

/// The committed fixtures are real recordings: every section ran without a link error.
#[test]
fn fixtures_are_complete_recordings() {
    for p in conformance::PROFILES {
        let f = conformance::load_fixture(p).expect("fixture");
        assert_eq!(f["meta"]["profile"], conformance::profile_key(p));
        assert!(
            f["meta"]["vehicle"]
                .as_str()
                .unwrap_or("")
                .starts_with("real "),
            "{p:?} fixture was not recorded from a real autopilot"
        );
        for s in conformance::probes::SECTIONS {
            assert!(f[s].is_object(), "{p:?}: section {s} missing");
            assert!(
                f[s].get("error").is_none(),
                "{p:?}: section {s} failed: {}",
                f[s]["error"]
            );
        }
    }
}
