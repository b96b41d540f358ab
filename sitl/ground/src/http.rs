//! Routes, handlers and the fault middleware. Formats and status codes are
//! those of `docs/ground-server.md`.

use std::collections::HashMap;
use std::sync::Arc;

use axum::Router;
use axum::body::Bytes;
use axum::extract::{DefaultBodyLimit, Path, Query, Request, State};
use axum::http::{HeaderMap, HeaderValue, StatusCode, header};
use axum::middleware::{self, Next};
use axum::response::{IntoResponse, Response};
use axum::routing::{get, post};
use mxd_core::mission::{Mission, MissionErrors, export_plan, import_plan, parse_json, to_json};
use serde_json::{Value, json};

use crate::db::{ApplyOutcome, MissionFormat, StoredMission};
use crate::model::{self, Bbox, FieldError, MapObjectsDiff, ObjectsInArea};
use crate::serve::ConnKill;
use crate::{Fault, FaultSwitch, Shared};

/// Largest request body accepted.
const BODY_LIMIT_BYTES: usize = 16 * 1024 * 1024;
pub const IDEMPOTENCY_KEY: &str = "idempotency-key";
pub const REPLAYED: &str = "idempotent-replayed";

pub(crate) fn api_router(shared: Arc<Shared>) -> Router {
    Router::new()
        .route("/health", get(|| async { "ok\n" }))
        .route("/missions", get(list_missions).post(post_mission))
        .route("/missions/{id}", get(get_mission).put(put_mission))
        .route("/map-objects", get(get_objects))
        .route("/map-objects/diffs", post(post_diff))
        .route("/map-objects/diffs/{key}", get(get_key))
        .layer(middleware::from_fn_with_state(shared.clone(), faults))
        .layer(DefaultBodyLimit::max(BODY_LIMIT_BYTES))
        .with_state(shared)
}

pub(crate) fn admin_router(switch: FaultSwitch) -> Router {
    Router::new()
        .route("/fault", get(get_fault).put(put_fault))
        .with_state(switch)
}

fn error(status: StatusCode, message: impl Into<String>, errors: Vec<FieldError>) -> Response {
    (
        status,
        axum::Json(json!({ "error": message.into(), "errors": errors })),
    )
        .into_response()
}

fn internal(e: impl std::fmt::Display) -> Response {
    error(StatusCode::INTERNAL_SERVER_ERROR, e.to_string(), Vec::new())
}

fn mission_errors(errors: &MissionErrors) -> Vec<FieldError> {
    errors
        .iter()
        .map(|e| FieldError {
            path: e.path.clone(),
            reason: e.reason.to_string(),
        })
        .collect()
}

async fn faults(State(shared): State<Arc<Shared>>, req: Request, next: Next) -> Response {
    let kill = req.extensions().get::<ConnKill>().cloned();
    match shared.fault() {
        Fault::None | Fault::Down => next.run(req).await,
        Fault::Slow { delay } => {
            let response = next.run(req).await;
            tokio::time::sleep(delay).await;
            response
        }
        Fault::Status500 => error(
            StatusCode::INTERNAL_SERVER_ERROR,
            "fault switch: status_500",
            Vec::new(),
        ),
        Fault::DropBeforeCommit => {
            let _ = axum::body::to_bytes(req.into_body(), BODY_LIMIT_BYTES).await;
            drop_connection(kill).await
        }
        Fault::DropAfterCommit => {
            let _ = next.run(req).await;
            drop_connection(kill).await
        }
    }
}

async fn drop_connection(kill: Option<ConnKill>) -> Response {
    match kill {
        Some(ConnKill(notify)) => {
            notify.notify_one();
            std::future::pending().await
        }
        None => internal("fault switch: no connection to drop"),
    }
}

async fn list_missions(State(s): State<Arc<Shared>>) -> Response {
    let db = s.db.clone();
    match tokio::task::spawn_blocking(move || db.mission_ids()).await {
        Ok(Ok(ids)) => axum::Json(json!({ "missions": ids })).into_response(),
        Ok(Err(e)) => internal(e),
        Err(e) => internal(e),
    }
}

fn wanted_format(q: &HashMap<String, String>) -> Result<Option<MissionFormat>, Response> {
    match q.get("format").map(String::as_str) {
        None => Ok(None),
        Some("json") => Ok(Some(MissionFormat::Json)),
        Some("plan") => Ok(Some(MissionFormat::Plan)),
        Some(other) => Err(error(
            StatusCode::BAD_REQUEST,
            format!("format={other:?}: expected \"json\" or \"plan\""),
            Vec::new(),
        )),
    }
}

async fn get_mission(
    State(s): State<Arc<Shared>>,
    Path(id): Path<String>,
    Query(q): Query<HashMap<String, String>>,
) -> Response {
    let format = match wanted_format(&q) {
        Ok(f) => f.unwrap_or(MissionFormat::Json),
        Err(r) => return r,
    };
    let db = s.db.clone();
    let key = id.clone();
    let stored = match tokio::task::spawn_blocking(move || db.get_mission(&key)).await {
        Ok(Ok(Some(m))) => m,
        Ok(Ok(None)) => {
            return error(
                StatusCode::NOT_FOUND,
                format!("no mission {id:?}"),
                Vec::new(),
            );
        }
        Ok(Err(e)) => return internal(e),
        Err(e) => return internal(e),
    };
    let (body, served_format, unchecked) = match stored {
        StoredMission::Checked(m) => match format {
            MissionFormat::Json => (to_json(&m), MissionFormat::Json, false),
            MissionFormat::Plan => (export_plan(&m), MissionFormat::Plan, false),
        },
        StoredMission::Unchecked { body, format } => (body, format, true),
    };
    let mut headers = HeaderMap::new();
    headers.insert(
        header::CONTENT_TYPE,
        HeaderValue::from_static("application/json"),
    );
    if served_format == MissionFormat::Plan
        && let Ok(v) = HeaderValue::from_str(&format!("attachment; filename=\"{id}.plan\""))
    {
        headers.insert(header::CONTENT_DISPOSITION, v);
    }
    if unchecked {
        headers.insert("x-mxd-unchecked", HeaderValue::from_static("true"));
    }
    (StatusCode::OK, headers, body).into_response()
}

fn sniff_format(body: &str) -> MissionFormat {
    match serde_json::from_str::<Value>(body) {
        Ok(v) if v.get("fileType").is_some() => MissionFormat::Plan,
        _ => MissionFormat::Json,
    }
}

/// Reads and stores a mission body; `path_id` is the id from the URL (PUT)
/// or `?id=` (POST).
fn store_mission(
    s: &Shared,
    path_id: Option<&str>,
    q: &HashMap<String, String>,
    body: &str,
) -> Result<(StatusCode, Value), Response> {
    let format = wanted_format(q)?.unwrap_or_else(|| sniff_format(body));
    let unchecked = q.get("unchecked").is_some_and(|v| v == "true" || v == "1");
    if unchecked {
        let Some(id) = path_id else {
            return Err(error(
                StatusCode::BAD_REQUEST,
                "an unchecked mission needs its id in the URL",
                Vec::new(),
            ));
        };
        s.db.put_mission(
            id,
            &StoredMission::Unchecked {
                body: body.to_string(),
                format,
            },
        )
        .map_err(internal)?;
        return Ok((StatusCode::OK, json!({ "id": id, "checked": false })));
    }
    let parsed: Result<Mission, MissionErrors> = match format {
        MissionFormat::Json => parse_json(body, &s.limits),
        MissionFormat::Plan => {
            let Some(id) = path_id else {
                return Err(error(
                    StatusCode::BAD_REQUEST,
                    "a .plan has no mission id: PUT /missions/{id} or POST /missions?id=…",
                    Vec::new(),
                ));
            };
            import_plan(body, id, &s.limits)
        }
    };
    let mission = parsed.map_err(|errors| {
        error(
            StatusCode::UNPROCESSABLE_ENTITY,
            format!("mission is not valid ({} problems)", errors.len()),
            mission_errors(&errors),
        )
    })?;
    if let Some(id) = path_id
        && mission.id.0 != id
    {
        return Err(error(
            StatusCode::BAD_REQUEST,
            format!(
                "the document's id {:?} is not the URL's {id:?}",
                mission.id.0
            ),
            vec![FieldError {
                path: "id".into(),
                reason: format!("is {:?}, the URL says {id:?}", mission.id.0),
            }],
        ));
    }
    let id = mission.id.0.clone();
    let summary = json!({
        "id": id,
        "checked": true,
        "waypoints": mission.waypoints.len(),
        "geofences": mission.fences.len(),
    });
    s.db.put_mission(&id, &StoredMission::Checked(Box::new(mission)))
        .map_err(internal)?;
    Ok((StatusCode::OK, summary))
}

async fn put_mission(
    State(s): State<Arc<Shared>>,
    Path(id): Path<String>,
    Query(q): Query<HashMap<String, String>>,
    body: String,
) -> Response {
    let result = tokio::task::spawn_blocking(move || store_mission(&s, Some(&id), &q, &body)).await;
    match result {
        Ok(Ok((status, v))) => (status, axum::Json(v)).into_response(),
        Ok(Err(r)) => r,
        Err(e) => internal(e),
    }
}

async fn post_mission(
    State(s): State<Arc<Shared>>,
    Query(q): Query<HashMap<String, String>>,
    body: String,
) -> Response {
    let result = tokio::task::spawn_blocking(move || {
        let id = q.get("id").cloned();
        store_mission(&s, id.as_deref(), &q, &body)
    })
    .await;
    match result {
        Ok(Ok((_, v))) => (StatusCode::CREATED, axum::Json(v)).into_response(),
        Ok(Err(r)) => r,
        Err(e) => internal(e),
    }
}

async fn get_objects(
    State(s): State<Arc<Shared>>,
    Query(q): Query<HashMap<String, String>>,
) -> Response {
    let Some(text) = q.get("bbox") else {
        return error(
            StatusCode::BAD_REQUEST,
            "missing ?bbox=min_lat,min_lon,max_lat,max_lon",
            Vec::new(),
        );
    };
    let bbox = match Bbox::parse(text) {
        Ok(b) => b,
        Err(reason) => return error(StatusCode::BAD_REQUEST, reason, Vec::new()),
    };
    let db = s.db.clone();
    match tokio::task::spawn_blocking(move || db.objects_in(&bbox)).await {
        Ok(Ok(objects)) => axum::Json(ObjectsInArea {
            format: model::OBJECTS_FORMAT.to_string(),
            version: model::VERSION,
            bbox,
            objects,
        })
        .into_response(),
        Ok(Err(e)) => internal(e),
        Err(e) => internal(e),
    }
}

async fn post_diff(State(s): State<Arc<Shared>>, headers: HeaderMap, body: Bytes) -> Response {
    let diff: MapObjectsDiff = match serde_json::from_slice(&body) {
        Ok(d) => d,
        Err(e) => {
            return error(
                StatusCode::BAD_REQUEST,
                format!("not a MapObjects diff: {e}"),
                Vec::new(),
            );
        }
    };
    let header_key = match headers.get(IDEMPOTENCY_KEY).map(|v| v.to_str()) {
        None => None,
        Some(Ok(k)) => Some(k.trim().to_string()),
        Some(Err(_)) => {
            return error(
                StatusCode::BAD_REQUEST,
                "Idempotency-Key header is not visible ASCII",
                Vec::new(),
            );
        }
    };
    let key = match (header_key, diff.idempotency_key.clone()) {
        (Some(h), Some(b)) if h != b => {
            return error(
                StatusCode::BAD_REQUEST,
                format!(
                    "Idempotency-Key header {h:?} differs from the body's idempotency_key {b:?}"
                ),
                Vec::new(),
            );
        }
        (Some(k), _) | (None, Some(k)) => k,
        (None, None) => {
            return error(
                StatusCode::BAD_REQUEST,
                "no idempotency key: send the Idempotency-Key header or the body's idempotency_key",
                Vec::new(),
            );
        }
    };
    if let Err(reason) = model::check_key(&key) {
        return error(StatusCode::BAD_REQUEST, reason, Vec::new());
    }
    let db = s.db.clone();
    // Blocking and detached: once the body has arrived the diff is applied
    // (or refused) whether or not the client is still there to hear it.
    let outcome = tokio::task::spawn_blocking(move || {
        db.count_request(&key)?;
        let problems = diff.check();
        if !problems.is_empty() {
            return Ok(Err(problems));
        }
        db.apply_diff(&key, &diff).map(Ok)
    })
    .await;
    let replayed = |r: &model::DiffReceipt, replayed: bool| {
        let mut response = axum::Json(r).into_response();
        response.headers_mut().insert(
            REPLAYED,
            HeaderValue::from_static(if replayed { "true" } else { "false" }),
        );
        response
    };
    match outcome {
        Ok(Ok(Ok(ApplyOutcome::Applied(r)))) => replayed(&r, false),
        Ok(Ok(Ok(ApplyOutcome::Replayed(r)))) => replayed(&r, true),
        Ok(Ok(Ok(ApplyOutcome::Conflict { key }))) => error(
            StatusCode::CONFLICT,
            format!("idempotency key {key:?} was already used for a different diff"),
            Vec::new(),
        ),
        Ok(Ok(Err(problems))) => error(
            StatusCode::UNPROCESSABLE_ENTITY,
            format!("diff is not valid ({} problems)", problems.len()),
            problems,
        ),
        Ok(Err(e)) => internal(e),
        Err(e) => internal(e),
    }
}

async fn get_key(State(s): State<Arc<Shared>>, Path(key): Path<String>) -> Response {
    let db = s.db.clone();
    let k = key.clone();
    match tokio::task::spawn_blocking(move || db.key_record(&k)).await {
        Ok(Ok(Some(r))) => axum::Json(r).into_response(),
        Ok(Ok(None)) => error(
            StatusCode::NOT_FOUND,
            format!("idempotency key {key:?} never seen"),
            Vec::new(),
        ),
        Ok(Err(e)) => internal(e),
        Err(e) => internal(e),
    }
}

async fn get_fault(State(switch): State<FaultSwitch>) -> Response {
    axum::Json(switch.shared.fault()).into_response()
}

async fn put_fault(State(switch): State<FaultSwitch>, body: Bytes) -> Response {
    let fault: Fault = match serde_json::from_slice(&body) {
        Ok(f) => f,
        Err(e) => {
            return error(
                StatusCode::BAD_REQUEST,
                format!(
                    "not a fault: {e} (expected {{\"fault\": \"none\" | \"down\" | \"slow\" (with \"delay\": \"2s\") | \"status_500\" | \"drop_before_commit\" | \"drop_after_commit\"}})"
                ),
                Vec::new(),
            );
        }
    };
    match switch.set(fault.clone()).await {
        Ok(()) => axum::Json(fault).into_response(),
        Err(e) => internal(e),
    }
}
