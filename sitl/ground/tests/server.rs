//! The reference server over real loopback sockets: missions in both
//! formats, the area query, idempotent diffs, and every fault switch.
//!
//! Index:
//! - missions: `missions_load_at_start_and_serve_in_both_formats`,
//!   `a_bad_mission_is_refused_with_every_error_and_stores_nothing`,
//!   `unchecked_missions_are_served_as_given`
//! - map objects: `the_area_query_returns_what_is_inside`,
//!   `a_repeated_key_gets_the_same_answer_and_applies_once`,
//!   `diffs_are_checked_field_by_field`, `an_older_sighting_does_not_overwrite_a_newer_one`
//! - faults: `down_refuses_connections_and_comes_back_on_the_same_port`,
//!   `status_500_applies_nothing`, `drop_before_commit_applies_nothing`,
//!   `drop_after_commit_applies_but_does_not_answer`,
//!   `slow_answers_late_but_has_applied`, `the_admin_endpoint_switches_faults`

use std::path::PathBuf;
use std::time::Duration;

use mxd_core::mission::{MissionLimits, import_plan, parse_json};
use mxd_ground::{Fault, GroundConfig, GroundHandle, GroundServer};
use serde_json::{Value, json};

fn repo() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../..")
}

async fn start(dir: &tempfile::TempDir) -> GroundHandle {
    GroundServer::start(GroundConfig::loopback(dir.path().join("ground.sqlite")))
        .await
        .unwrap()
}

fn object(id: &str, lat: f64, lon: f64, last_seen: u64) -> Value {
    json!({
        "id": id, "class": "vehicle", "position": {"lat": lat, "lon": lon},
        "confidence": 0.9, "first_seen_unix_ms": 1_000, "last_seen_unix_ms": last_seen,
        "status": "candidate", "source_mission": "copter-survey"
    })
}

fn diff(key: &str, objects: Vec<Value>) -> Value {
    json!({
        "format": "mxd-map-objects-diff", "version": 1, "idempotency_key": key,
        "mission_id": "copter-survey", "created_unix_ms": 5_000, "objects": objects
    })
}

fn http() -> reqwest::Client {
    reqwest::Client::builder()
        .timeout(Duration::from_secs(5))
        .build()
        .unwrap()
}

async fn post_diff(s: &GroundHandle, body: &Value) -> reqwest::Result<reqwest::Response> {
    http()
        .post(format!("{}/map-objects/diffs", s.base_url()))
        .body(body.to_string())
        .send()
        .await
}

#[tokio::test]
async fn missions_load_at_start_and_serve_in_both_formats() {
    let dir = tempfile::tempdir().unwrap();
    let mut config = GroundConfig::loopback(dir.path().join("g.sqlite"));
    config.missions_dir = Some(repo().join("config/missions"));
    let s = GroundServer::start(config).await.unwrap();
    let list: Value = http()
        .get(format!("{}/missions", s.base_url()))
        .send()
        .await
        .unwrap()
        .json()
        .await
        .unwrap();
    assert_eq!(list["missions"], json!(["copter-survey", "plane-survey"]));

    let file = std::fs::read_to_string(repo().join("config/missions/copter-survey.json")).unwrap();
    let expected = parse_json(&file, &MissionLimits::default()).unwrap();
    let as_json = http()
        .get(format!("{}/missions/copter-survey", s.base_url()))
        .header("Accept", "application/json")
        .send()
        .await
        .unwrap();
    assert_eq!(as_json.status(), 200);
    let served = parse_json(&as_json.text().await.unwrap(), &MissionLimits::default()).unwrap();
    assert_eq!(served, expected);

    let as_plan = http()
        .get(format!(
            "{}/missions/copter-survey?format=plan",
            s.base_url()
        ))
        .send()
        .await
        .unwrap();
    assert!(
        as_plan.headers()["content-disposition"]
            .to_str()
            .unwrap()
            .contains("copter-survey.plan")
    );
    let plan = as_plan.text().await.unwrap();
    let imported = import_plan(&plan, "copter-survey", &MissionLimits::default()).unwrap();
    assert_eq!(imported.waypoints.len(), expected.waypoints.len());
    assert_eq!(imported.fences, expected.fences);

    // The .plan goes back in under another id and comes out as JSON.
    let put = http()
        .put(format!("{}/missions/from-qgc", s.base_url()))
        .body(plan)
        .send()
        .await
        .unwrap();
    assert_eq!(put.status(), 200, "{}", put.text().await.unwrap());
    let back = http()
        .get(format!("{}/missions/from-qgc?format=json", s.base_url()))
        .send()
        .await
        .unwrap()
        .text()
        .await
        .unwrap();
    assert_eq!(
        parse_json(&back, &MissionLimits::default()).unwrap().id.0,
        "from-qgc"
    );
    let missing = http()
        .get(format!("{}/missions/nope", s.base_url()))
        .send()
        .await
        .unwrap();
    assert_eq!(missing.status(), 404);
}

#[tokio::test]
async fn a_bad_mission_is_refused_with_every_error_and_stores_nothing() {
    let dir = tempfile::tempdir().unwrap();
    let s = start(&dir).await;
    let file = std::fs::read_to_string(repo().join("config/missions/copter-survey.json")).unwrap();
    let mut doc: Value = serde_json::from_str(&file).unwrap();
    doc["waypoints"][0]["lat"] = json!(123.0);
    doc["takeoff_alt_m"] = json!(-5);
    let r = http()
        .put(format!("{}/missions/copter-survey", s.base_url()))
        .body(doc.to_string())
        .send()
        .await
        .unwrap();
    assert_eq!(r.status(), 422);
    let body: Value = r.json().await.unwrap();
    let paths: Vec<&str> = body["errors"]
        .as_array()
        .unwrap()
        .iter()
        .map(|e| e["path"].as_str().unwrap())
        .collect();
    assert!(paths.contains(&"waypoints[0].lat"), "{body}");
    assert!(paths.contains(&"takeoff_alt_m"), "{body}");
    let get = http()
        .get(format!("{}/missions/copter-survey", s.base_url()))
        .send()
        .await
        .unwrap();
    assert_eq!(get.status(), 404);

    // The URL's id and the document's must agree.
    let r = http()
        .put(format!("{}/missions/other", s.base_url()))
        .body(file)
        .send()
        .await
        .unwrap();
    assert_eq!(r.status(), 400);
}

#[tokio::test]
async fn unchecked_missions_are_served_as_given() {
    let dir = tempfile::tempdir().unwrap();
    let s = start(&dir).await;
    let r = http()
        .put(format!("{}/missions/broken?unchecked=true", s.base_url()))
        .body("{\"format\": \"mxd-mission\", \"version\": 1, \"id\": ")
        .send()
        .await
        .unwrap();
    assert_eq!(r.status(), 200);
    let get = http()
        .get(format!("{}/missions/broken", s.base_url()))
        .send()
        .await
        .unwrap();
    assert_eq!(get.headers()["x-mxd-unchecked"], "true");
    assert_eq!(
        get.text().await.unwrap(),
        "{\"format\": \"mxd-mission\", \"version\": 1, \"id\": "
    );
}

#[tokio::test]
async fn the_area_query_returns_what_is_inside() {
    let dir = tempfile::tempdir().unwrap();
    let s = start(&dir).await;
    let r = post_diff(
        &s,
        &diff(
            "k1",
            vec![
                object("inside", -35.3627, 149.1660, 2_000),
                object("outside", -35.0, 149.0, 2_000),
            ],
        ),
    )
    .await
    .unwrap();
    assert_eq!(r.status(), 200);
    let area: Value = http()
        .get(format!(
            "{}/map-objects?bbox=-35.364,149.164,-35.360,149.169",
            s.base_url()
        ))
        .send()
        .await
        .unwrap()
        .json()
        .await
        .unwrap();
    assert_eq!(area["format"], "mxd-map-objects");
    let ids: Vec<&str> = area["objects"]
        .as_array()
        .unwrap()
        .iter()
        .map(|o| o["id"].as_str().unwrap())
        .collect();
    assert_eq!(ids, ["inside"]);
    assert_eq!(
        area["objects"][0],
        object("inside", -35.3627, 149.1660, 2_000)
    );
    let bad = http()
        .get(format!("{}/map-objects?bbox=1,2,3", s.base_url()))
        .send()
        .await
        .unwrap();
    assert_eq!(bad.status(), 400);
}

#[tokio::test]
async fn a_repeated_key_gets_the_same_answer_and_applies_once() {
    let dir = tempfile::tempdir().unwrap();
    let s = start(&dir).await;
    let d = diff("flight-1", vec![object("a", -35.36, 149.16, 2_000)]);
    let first = post_diff(&s, &d).await.unwrap();
    assert_eq!(first.status(), 200);
    assert_eq!(first.headers()["idempotent-replayed"], "false");
    let first: Value = first.json().await.unwrap();
    assert_eq!(first["created"], 1);
    let again = post_diff(&s, &d).await.unwrap();
    assert_eq!(again.status(), 200);
    assert_eq!(again.headers()["idempotent-replayed"], "true");
    assert_eq!(again.json::<Value>().await.unwrap(), first);

    // The key may come as a header instead of in the body.
    let mut no_body_key = d.clone();
    no_body_key
        .as_object_mut()
        .unwrap()
        .remove("idempotency_key");
    let by_header = http()
        .post(format!("{}/map-objects/diffs", s.base_url()))
        .header("Idempotency-Key", "flight-1")
        .body(no_body_key.to_string())
        .send()
        .await
        .unwrap();
    assert_eq!(by_header.headers()["idempotent-replayed"], "true");

    let record = s.key_record("flight-1").unwrap().unwrap();
    assert_eq!((record.requests, record.applications), (3, 1));
    let via_http: Value = http()
        .get(format!("{}/map-objects/diffs/flight-1", s.base_url()))
        .send()
        .await
        .unwrap()
        .json()
        .await
        .unwrap();
    assert_eq!(via_http["applications"], 1);

    // Same key, different diff: refused, nothing changes.
    let other = diff("flight-1", vec![object("b", -35.36, 149.16, 2_000)]);
    assert_eq!(post_diff(&s, &other).await.unwrap().status(), 409);
    assert_eq!(s.key_record("flight-1").unwrap().unwrap().applications, 1);
}

#[tokio::test]
async fn diffs_are_checked_field_by_field() {
    let dir = tempfile::tempdir().unwrap();
    let s = start(&dir).await;
    let mut bad = object("a", 95.0, 149.16, 2_000);
    bad["confidence"] = json!(1.5);
    let r = post_diff(&s, &diff("k-bad", vec![bad])).await.unwrap();
    assert_eq!(r.status(), 422);
    let body: Value = r.json().await.unwrap();
    let paths: Vec<&str> = body["errors"]
        .as_array()
        .unwrap()
        .iter()
        .map(|e| e["path"].as_str().unwrap())
        .collect();
    assert_eq!(
        paths,
        ["objects[0].position.lat", "objects[0].confidence"],
        "{body}"
    );
    assert_eq!(s.key_record("k-bad").unwrap().unwrap().applications, 0);

    let mut unknown = diff("k-x", vec![]);
    unknown["colour"] = json!("red");
    assert_eq!(post_diff(&s, &unknown).await.unwrap().status(), 400);
    let mut no_key = diff("k", vec![]);
    no_key.as_object_mut().unwrap().remove("idempotency_key");
    assert_eq!(post_diff(&s, &no_key).await.unwrap().status(), 400);
    let mismatch = http()
        .post(format!("{}/map-objects/diffs", s.base_url()))
        .header("Idempotency-Key", "other")
        .body(diff("k", vec![]).to_string())
        .send()
        .await
        .unwrap();
    assert_eq!(mismatch.status(), 400);
}

#[tokio::test]
async fn an_older_sighting_does_not_overwrite_a_newer_one() {
    let dir = tempfile::tempdir().unwrap();
    let s = start(&dir).await;
    let mut newer = object("a", -35.36, 149.16, 9_000);
    newer["status"] = json!("confirmed");
    post_diff(&s, &diff("new", vec![newer.clone()]))
        .await
        .unwrap();
    let mut older = object("a", -35.37, 149.17, 3_000);
    older["first_seen_unix_ms"] = json!(500);
    let r: Value = post_diff(&s, &diff("old", vec![older]))
        .await
        .unwrap()
        .json()
        .await
        .unwrap();
    assert_eq!(
        (r["created"].clone(), r["stale"].clone()),
        (json!(0), json!(1))
    );
    let area: Value = http()
        .get(format!("{}/map-objects?bbox=-36,149,-35,150", s.base_url()))
        .send()
        .await
        .unwrap()
        .json()
        .await
        .unwrap();
    let mut expected = newer;
    expected["first_seen_unix_ms"] = json!(500);
    assert_eq!(area["objects"], json!([expected]));
}

#[tokio::test]
async fn down_refuses_connections_and_comes_back_on_the_same_port() {
    let dir = tempfile::tempdir().unwrap();
    let s = start(&dir).await;
    // A pooled keep-alive connection must not survive the fault either.
    let client = http();
    let health = format!("{}/health", s.base_url());
    assert_eq!(client.get(&health).send().await.unwrap().status(), 200);
    s.set_fault(Fault::Down).await.unwrap();
    let refused = tokio::net::TcpStream::connect(s.local_addr()).await;
    assert_eq!(
        refused.unwrap_err().kind(),
        std::io::ErrorKind::ConnectionRefused
    );
    assert!(client.get(&health).send().await.is_err());
    s.set_fault(Fault::None).await.unwrap();
    assert_eq!(client.get(&health).send().await.unwrap().status(), 200);
}

#[tokio::test]
async fn status_500_applies_nothing() {
    let dir = tempfile::tempdir().unwrap();
    let s = start(&dir).await;
    s.set_fault(Fault::Status500).await.unwrap();
    let r = post_diff(&s, &diff("k", vec![object("a", 1.0, 1.0, 2_000)]))
        .await
        .unwrap();
    assert_eq!(r.status(), 500);
    assert_eq!(s.key_record("k").unwrap(), None);
}

#[tokio::test]
async fn drop_before_commit_applies_nothing() {
    let dir = tempfile::tempdir().unwrap();
    let s = start(&dir).await;
    s.set_fault(Fault::DropBeforeCommit).await.unwrap();
    let e = post_diff(&s, &diff("k", vec![object("a", 1.0, 1.0, 2_000)]))
        .await
        .unwrap_err();
    assert!(!e.is_timeout(), "{e}");
    assert_eq!(s.key_record("k").unwrap(), None);
}

#[tokio::test]
async fn drop_after_commit_applies_but_does_not_answer() {
    let dir = tempfile::tempdir().unwrap();
    let s = start(&dir).await;
    s.set_fault(Fault::DropAfterCommit).await.unwrap();
    let d = diff("k", vec![object("a", 1.0, 1.0, 2_000)]);
    assert!(post_diff(&s, &d).await.is_err());
    let record = s.key_record("k").unwrap().unwrap();
    assert_eq!((record.requests, record.applications), (1, 1));
    s.set_fault(Fault::None).await.unwrap();
    let again = post_diff(&s, &d).await.unwrap();
    assert_eq!(again.headers()["idempotent-replayed"], "true");
    assert_eq!(s.key_record("k").unwrap().unwrap().applications, 1);
}

#[tokio::test]
async fn slow_answers_late_but_has_applied() {
    let dir = tempfile::tempdir().unwrap();
    let s = start(&dir).await;
    s.set_fault(Fault::Slow {
        delay: Duration::from_secs(2),
    })
    .await
    .unwrap();
    let impatient = reqwest::Client::builder()
        .timeout(Duration::from_millis(300))
        .build()
        .unwrap();
    let e = impatient
        .post(format!("{}/map-objects/diffs", s.base_url()))
        .body(diff("k", vec![]).to_string())
        .send()
        .await
        .unwrap_err();
    assert!(e.is_timeout(), "{e}");
    assert_eq!(s.key_record("k").unwrap().unwrap().applications, 1);
}

#[tokio::test]
async fn the_admin_endpoint_switches_faults() {
    let dir = tempfile::tempdir().unwrap();
    let mut config = GroundConfig::loopback(dir.path().join("g.sqlite"));
    config.admin_listen = Some(([127, 0, 0, 1], 0).into());
    let s = GroundServer::start(config).await.unwrap();
    let admin = format!("http://{}/fault", s.admin_addr().unwrap());
    let r = http()
        .put(&admin)
        .body(r#"{"fault": "slow", "delay": "1s 500ms"}"#)
        .send()
        .await
        .unwrap();
    assert_eq!(r.status(), 200);
    assert_eq!(
        s.fault(),
        Fault::Slow {
            delay: Duration::from_millis(1_500)
        }
    );
    http()
        .put(&admin)
        .body(r#"{"fault": "down"}"#)
        .send()
        .await
        .unwrap();
    assert!(
        tokio::net::TcpStream::connect(s.local_addr())
            .await
            .is_err()
    );
    let current: Value = http()
        .get(&admin)
        .send()
        .await
        .unwrap()
        .json()
        .await
        .unwrap();
    assert_eq!(current, json!({"fault": "down"}));
    for (text, fault) in [
        (r#"{"fault": "status_500"}"#, Fault::Status500),
        (
            r#"{"fault": "drop_before_commit"}"#,
            Fault::DropBeforeCommit,
        ),
        (r#"{"fault": "drop_after_commit"}"#, Fault::DropAfterCommit),
        (r#"{"fault": "none"}"#, Fault::None),
    ] {
        let r = http().put(&admin).body(text).send().await.unwrap();
        assert_eq!(r.status(), 200, "{text}");
        assert_eq!(s.fault(), fault, "{text}");
    }
    http()
        .put(&admin)
        .body(r#"{"fault": "down"}"#)
        .send()
        .await
        .unwrap();
    let bad = http()
        .put(&admin)
        .body(r#"{"fault": "flaky"}"#)
        .send()
        .await
        .unwrap();
    assert_eq!(bad.status(), 400);
    http()
        .put(&admin)
        .body(r#"{"fault": "none"}"#)
        .send()
        .await
        .unwrap();
    assert!(tokio::net::TcpStream::connect(s.local_addr()).await.is_ok());
    s.stop().await;
}
