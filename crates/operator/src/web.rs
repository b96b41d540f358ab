//! `mxd-operator console`: the operator's console in a browser, served by a
//! local signer on the ground computer.
//!
//! The process is an ordinary client of the operator link ([`Watcher`] for
//! the events and telemetry, one [`Client`] per command) holding the
//! operator's key file; the page on `http://127.0.0.1:PORT/` only asks.
//! So the key never leaves the ground computer (the browser never sees
//! it, the drone never holds it), the counter file is the CLI's, and the
//! page works with nothing but this process: its HTML, script and style
//! are compiled into the binary, map tiles are optional (a local folder),
//! and without them the map is a metric grid.
//!
//! Because a local server that signs on request is a target for any other
//! page the browser has open, a command needs the per-run token the page
//! was served with, in a header a cross-origin page cannot set without a
//! preflight this server never answers, and the `Host` must be the
//! address it listens on (no DNS rebinding).
//!
//! The page gets one Server-Sent Events stream: on connection the whole
//! picture so far (every event this console received, the command results,
//! the flown track, the newest telemetry), then each new item. The console
//! keeps the events itself because the daemon forgets what any ground
//! station acknowledged.

use std::net::SocketAddr;
use std::path::PathBuf;
use std::sync::{Arc, Mutex};
use std::time::Duration;

use axum::extract::{Path as UrlPath, State};
use axum::http::{HeaderMap, StatusCode, header};
use axum::response::sse::{Event as SseEvent, KeepAlive, Sse};
use axum::response::{IntoResponse, Response};
use axum::routing::{get, post};
use axum::{Json, Router};
use futures_util::stream::{self, Stream, StreamExt};
use serde::Deserialize;
use serde_json::{Value, json};
use thiserror::Error;
use tokio::sync::broadcast;

use crate::client::{Client, ClientError, Signer, WatchItem, Watcher, normalise_url};
use crate::command::Action;
use crate::wire::{Hello, PROTOCOL_VERSION};

const PAGE: &str = include_str!("../web/console.html");
const SCRIPT: &str = include_str!("../web/console.js");
const STYLE: &str = include_str!("../web/console.css");

/// The header a command must carry, with the token the page was served with.
pub const TOKEN_HEADER: &str = "x-mxd-console-token";

/// Track points kept; beyond it every other point is dropped (the shape
/// stays, the detail halves).
const TRACK_MAX: usize = 20_000;

/// How the console runs.
#[derive(Debug)]
pub struct ConsoleConfig {
    /// The daemon's operator link, `ws://HOST:PORT/`.
    pub url: String,
    pub signer: Signer,
    /// Where the page is served (loopback: the page can sign).
    pub listen: SocketAddr,
    /// A folder of map tiles `Z/X/Y.png` (web Mercator), served at
    /// `/tiles/`; none: the map is a metric grid alone.
    pub tiles: Option<PathBuf>,
    /// How long a command waits for its result.
    pub command_timeout: Duration,
}

#[derive(Debug, Error)]
pub enum ConsoleError {
    #[error("cannot listen on {addr}: {source}")]
    Listen {
        addr: SocketAddr,
        source: std::io::Error,
    },
    #[error("no randomness for the page's token: {0}")]
    Random(String),
    #[error("tiles folder {0} is not a folder")]
    Tiles(PathBuf),
}

/// What the console received, for a page that connects later.
#[derive(Debug, Default)]
struct Picture {
    link: Value,
    events: Vec<Value>,
    results: Vec<Value>,
    telemetry: Option<Value>,
    track: Vec<[f64; 4]>,
}

#[derive(Debug)]
struct Shared {
    url: String,
    operator_id: String,
    signer: Arc<Signer>,
    token: String,
    tiles: Option<PathBuf>,
    allowed_hosts: Vec<String>,
    command_timeout: Duration,
    picture: Mutex<Picture>,
    feed: broadcast::Sender<String>,
}

impl Shared {
    /// Records `item` in the picture and sends it to every page, under
    /// one lock so a page joining sees each item once.
    fn tell(&self, item: Value, record: impl FnOnce(&mut Picture, &Value)) {
        let mut p = self.picture.lock().unwrap_or_else(|e| e.into_inner());
        record(&mut p, &item);
        let _ = self.feed.send(item.to_string());
    }
}

/// A running console.
#[derive(Debug)]
pub struct ConsoleServer {
    local_addr: SocketAddr,
    task: tokio::task::JoinHandle<()>,
    watcher: tokio::task::JoinHandle<()>,
}

impl ConsoleServer {
    /// Binds, starts following the daemon and serving the page.
    pub async fn start(config: ConsoleConfig) -> Result<ConsoleServer, ConsoleError> {
        if let Some(t) = &config.tiles
            && !t.is_dir()
        {
            return Err(ConsoleError::Tiles(t.clone()));
        }
        let listener = tokio::net::TcpListener::bind(config.listen)
            .await
            .map_err(|source| ConsoleError::Listen {
                addr: config.listen,
                source,
            })?;
        let local_addr = listener
            .local_addr()
            .map_err(|source| ConsoleError::Listen {
                addr: config.listen,
                source,
            })?;
        let mut raw = [0u8; 16];
        getrandom::fill(&mut raw).map_err(|e| ConsoleError::Random(e.to_string()))?;
        let token: String = raw.iter().map(|b| format!("{b:02x}")).collect();
        let port = local_addr.port();
        let mut allowed_hosts = vec![
            local_addr.to_string(),
            format!("localhost:{port}"),
            format!("127.0.0.1:{port}"),
            format!("[::1]:{port}"),
        ];
        allowed_hosts.dedup();
        let (feed, _) = broadcast::channel(4096);
        let url = normalise_url(&config.url);
        let shared = Arc::new(Shared {
            operator_id: config.signer.operator_id().to_string(),
            url: url.clone(),
            signer: Arc::new(config.signer),
            token,
            tiles: config.tiles,
            allowed_hosts,
            command_timeout: config.command_timeout,
            picture: Mutex::new(Picture {
                link: json!({"type": "link", "connected": false, "reason": "connecting"}),
                ..Picture::default()
            }),
            feed,
        });
        let watcher = tokio::spawn(follow(Arc::clone(&shared)));
        let app = Router::new()
            .route("/", get(page))
            .route("/console.js", get(|| asset(SCRIPT, "text/javascript")))
            .route("/console.css", get(|| asset(STYLE, "text/css")))
            .route("/favicon.ico", get(|| async { StatusCode::NO_CONTENT }))
            .route("/api/stream", get(events_stream))
            .route("/api/link", get(link_now))
            .route("/api/command", post(command))
            .route("/tiles/{z}/{x}/{y}", get(tile))
            .with_state(shared);
        let task = tokio::spawn(async move {
            if let Err(e) = axum::serve(listener, app).await {
                tracing::error!("console server: {e}");
            }
        });
        Ok(ConsoleServer {
            local_addr,
            task,
            watcher,
        })
    }

    pub fn local_addr(&self) -> SocketAddr {
        self.local_addr
    }

    /// Serves until the server fails (it does not end on its own).
    pub async fn wait(self) {
        let _ = self.task.await;
        self.watcher.abort();
    }
}

/// Follows the daemon for as long as the console runs: reconnects and
/// resumes after drops, as `watch` does.
async fn follow(shared: Arc<Shared>) {
    let mut watcher = Watcher::with_key(
        &shared.url,
        &shared.operator_id,
        None,
        shared.signer.signing_key().clone(),
    );
    let mut backoff = Duration::from_millis(250);
    loop {
        match watcher.next().await {
            Ok(item) => {
                backoff = Duration::from_millis(250);
                take(&shared, item);
            }
            Err(e) => {
                let refused = matches!(e, ClientError::Refused { .. });
                shared.tell(
                    json!({"type": "link", "connected": false, "reason": e.to_string(), "refused": refused}),
                    |p, v| p.link = v.clone(),
                );
                tokio::time::sleep(backoff).await;
                backoff = (backoff * 2).min(Duration::from_secs(5));
            }
        }
    }
}

fn take(shared: &Shared, item: WatchItem) {
    match item {
        WatchItem::Connected(w) => shared.tell(
            json!({"type": "link", "connected": true, "welcome": w}),
            |p, v| p.link = v.clone(),
        ),
        WatchItem::Disconnected(reason) => shared.tell(
            json!({"type": "link", "connected": false, "reason": reason}),
            |p, v| p.link = v.clone(),
        ),
        WatchItem::Event(e) => {
            let mut v = serde_json::to_value(&e).unwrap_or(Value::Null);
            v["type"] = "event".into();
            shared.tell(v, |p, v| p.events.push(v.clone()));
        }
        WatchItem::Telemetry(t) => {
            let mut v = serde_json::to_value(&t).unwrap_or(Value::Null);
            v["type"] = "telemetry".into();
            shared.tell(v, |p, v| {
                p.telemetry = Some(v.clone());
                if let (Some(lat), Some(lon)) = (t.overlay.lat_deg, t.overlay.lon_deg) {
                    let alt = t.overlay.alt_rel_m.unwrap_or(f64::NAN);
                    let moved = p
                        .track
                        .last()
                        .is_none_or(|l| l[0] != lat || l[1] != lon || l[2] != alt);
                    if moved {
                        p.track.push([lat, lon, alt, t.time_ms as f64]);
                        if p.track.len() > TRACK_MAX {
                            let kept = p.track.iter().step_by(2).copied().collect();
                            p.track = kept;
                        }
                    }
                }
            });
        }
        // Results of commands sent on other connections come as events.
        WatchItem::CommandResult(_) => {}
    }
}

/// A page in no cache: the token changes with every run.
fn no_store(content_type: &'static str, body: String) -> Response {
    (
        [
            (header::CONTENT_TYPE, content_type),
            (header::CACHE_CONTROL, "no-store"),
            (
                header::CONTENT_SECURITY_POLICY,
                "default-src 'self'; img-src 'self' data:; connect-src 'self'; frame-ancestors 'none'",
            ),
            (header::X_FRAME_OPTIONS, "DENY"),
        ],
        body,
    )
        .into_response()
}

async fn asset(body: &'static str, content_type: &'static str) -> Response {
    no_store(content_type, body.to_string())
}

async fn page(State(shared): State<Arc<Shared>>, headers: HeaderMap) -> Response {
    if let Err(r) = check_host(&shared, &headers) {
        return r;
    }
    let body = PAGE
        .replace("{{TOKEN}}", &shared.token)
        .replace("{{OPERATOR}}", &html_escape(&shared.operator_id))
        .replace("{{DAEMON}}", &html_escape(&shared.url))
        .replace(
            "{{TILES}}",
            if shared.tiles.is_some() { "yes" } else { "no" },
        );
    no_store("text/html; charset=utf-8", body)
}

fn html_escape(s: &str) -> String {
    s.replace('&', "&amp;")
        .replace('<', "&lt;")
        .replace('>', "&gt;")
        .replace('"', "&quot;")
}

fn check_host(shared: &Shared, headers: &HeaderMap) -> Result<(), Response> {
    let host = headers
        .get(header::HOST)
        .and_then(|h| h.to_str().ok())
        .unwrap_or("");
    if shared.allowed_hosts.iter().any(|a| a == host) {
        Ok(())
    } else {
        Err((
            StatusCode::MISDIRECTED_REQUEST,
            format!("this console answers to {} only", shared.allowed_hosts[0]),
        )
            .into_response())
    }
}

/// Whether the console is connected to the daemon, and since when.
async fn link_now(State(shared): State<Arc<Shared>>, headers: HeaderMap) -> Response {
    if let Err(r) = check_host(&shared, &headers) {
        return r;
    }
    let p = shared.picture.lock().unwrap_or_else(|e| e.into_inner());
    Json(p.link.clone()).into_response()
}

async fn events_stream(
    State(shared): State<Arc<Shared>>,
    headers: HeaderMap,
) -> Result<Sse<impl Stream<Item = Result<SseEvent, std::convert::Infallible>>>, Response> {
    check_host(&shared, &headers)?;
    let (first, rx) = {
        let p = shared.picture.lock().unwrap_or_else(|e| e.into_inner());
        let mut first = vec![
            json!({
                "type": "hello",
                "operator_id": shared.operator_id,
                "daemon": shared.url,
                "tiles": shared.tiles.is_some(),
            })
            .to_string(),
            p.link.to_string(),
        ];
        first.extend(p.events.iter().map(Value::to_string));
        first.extend(p.results.iter().map(Value::to_string));
        first.push(json!({"type": "track", "points": p.track}).to_string());
        if let Some(t) = &p.telemetry {
            first.push(t.to_string());
        }
        (first, shared.feed.subscribe())
    };
    // A page that falls behind the broadcast is cut off; its EventSource
    // reconnects and gets the whole picture again.
    let live = stream::unfold(rx, |mut rx| async move {
        match rx.recv().await {
            Ok(text) => Some((text, rx)),
            Err(_) => None,
        }
    });
    let all = stream::iter(first)
        .chain(live)
        .map(|text| Ok(SseEvent::default().data(text)));
    Ok(Sse::new(all).keep_alive(KeepAlive::default()))
}

/// A button press: the action (`{"kind": …}` as on the wire) and why.
#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct Press {
    action: Action,
    rationale: String,
}

async fn command(
    State(shared): State<Arc<Shared>>,
    headers: HeaderMap,
    body: axum::body::Bytes,
) -> Response {
    if let Err(r) = check_host(&shared, &headers) {
        return r;
    }
    let token_ok = headers
        .get(TOKEN_HEADER)
        .and_then(|h| h.to_str().ok())
        .is_some_and(|t| t == shared.token);
    if !token_ok {
        return (
            StatusCode::FORBIDDEN,
            Json(json!({"error": "no console token: reload the page"})),
        )
            .into_response();
    }
    let json_body = headers
        .get(header::CONTENT_TYPE)
        .and_then(|h| h.to_str().ok())
        .is_some_and(|t| t.starts_with("application/json"));
    if !json_body {
        return (
            StatusCode::UNSUPPORTED_MEDIA_TYPE,
            Json(json!({"error": "send application/json"})),
        )
            .into_response();
    }
    let press: Press = match serde_json::from_slice(&body) {
        Ok(p) => p,
        Err(e) => {
            return (
                StatusCode::BAD_REQUEST,
                Json(json!({"error": format!("not a command: {e}")})),
            )
                .into_response();
        }
    };
    let outcome = sign_and_send(&shared, press.action.clone(), &press.rationale).await;
    let item = match outcome {
        Ok(result) => json!({
            "type": "result",
            "action": press.action,
            "rationale": press.rationale,
            "result": result,
        }),
        Err(e) => json!({
            "type": "result",
            "action": press.action,
            "rationale": press.rationale,
            "error": e.to_string(),
        }),
    };
    shared.tell(item.clone(), |p, v| p.results.push(v.clone()));
    Json(item).into_response()
}

/// Connects, signs (after connecting, so the time stamp is fresh) and
/// waits for the result, as `mxd-operator launch` does.
async fn sign_and_send(
    shared: &Shared,
    action: Action,
    rationale: &str,
) -> Result<crate::wire::CommandResult, ClientError> {
    let hello = Hello {
        v: PROTOCOL_VERSION,
        operator_id: shared.operator_id.clone(),
        last_seq: None,
        subscribe: false,
    };
    let mut client =
        Client::connect_signed(&shared.url, hello, shared.signer.signing_key()).await?;
    // Signs for the vehicle that answered unless the key was given one.
    let signer = match shared.signer.vehicle_id() {
        Some(_) => (*shared.signer).clone(),
        None => (*shared.signer)
            .clone()
            .with_vehicle(client.welcome().vehicle_id.clone()),
    };
    let rationale = rationale.to_string();
    let signed = tokio::task::spawn_blocking(move || signer.sign(action, &rationale))
        .await
        .map_err(|e| ClientError::Protocol(format!("signing task: {e}")))??;
    let result = client.command(&signed, shared.command_timeout).await;
    client.close().await;
    result
}

async fn tile(
    State(shared): State<Arc<Shared>>,
    UrlPath((z, x, y)): UrlPath<(u32, u32, String)>,
) -> Response {
    let Some(dir) = &shared.tiles else {
        return StatusCode::NOT_FOUND.into_response();
    };
    let Some(y) = y.strip_suffix(".png").and_then(|y| y.parse::<u32>().ok()) else {
        return StatusCode::NOT_FOUND.into_response();
    };
    match tokio::fs::read(dir.join(format!("{z}/{x}/{y}.png"))).await {
        Ok(bytes) => ([(header::CONTENT_TYPE, "image/png")], bytes).into_response(),
        Err(_) => StatusCode::NOT_FOUND.into_response(),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_press_is_the_wire_action_and_a_rationale() {
        let p: Press = serde_json::from_str(
            r#"{"action":{"kind":"confirm_target","candidate_id":"c1"},"rationale":"seen"}"#,
        )
        .unwrap();
        assert_eq!(
            p.action,
            Action::ConfirmTarget {
                candidate_id: "c1".into()
            }
        );
        assert!(
            serde_json::from_str::<Press>(
                r#"{"action":{"kind":"launch"},"rationale":"r","key":"x"}"#
            )
            .is_err()
        );
    }

    /// One HTTP/1.1 request over a fresh connection; the status and body.
    async fn http(addr: SocketAddr, request: String) -> (u16, String) {
        use tokio::io::{AsyncReadExt, AsyncWriteExt};
        let mut s = tokio::net::TcpStream::connect(addr).await.unwrap();
        s.write_all(request.as_bytes()).await.unwrap();
        let mut text = String::new();
        s.read_to_string(&mut text).await.unwrap();
        let status = text[9..12].parse().unwrap();
        let body = text
            .split_once("\r\n\r\n")
            .map_or("", |(_, b)| b)
            .to_string();
        (status, body)
    }

    fn post(host: &str, token: Option<&str>, body: &str) -> String {
        let token = token.map_or(String::new(), |t| format!("{TOKEN_HEADER}: {t}\r\n"));
        format!(
            "POST /api/command HTTP/1.1\r\nHost: {host}\r\n{token}content-type: application/json\r\ncontent-length: {}\r\nconnection: close\r\n\r\n{body}",
            body.len()
        )
    }

    #[tokio::test]
    async fn only_the_served_page_can_ask_for_a_signature() {
        let dir = tempfile::tempdir().unwrap();
        let key = ed25519_dalek::SigningKey::from_bytes(&[7; 32]);
        let signer = Signer::new(
            key,
            "alice",
            crate::client::CounterFile::new(dir.path().join("counter")),
        );
        // No daemon there: the console keeps trying, the page is served all the same.
        let server = ConsoleServer::start(ConsoleConfig {
            url: "ws://127.0.0.1:9/".into(),
            signer,
            listen: "127.0.0.1:0".parse().unwrap(),
            tiles: None,
            command_timeout: Duration::from_secs(1),
        })
        .await
        .unwrap();
        let addr = server.local_addr();
        let host = addr.to_string();
        let get =
            |host: &str| format!("GET / HTTP/1.1\r\nHost: {host}\r\nconnection: close\r\n\r\n");
        let (status, page) = http(addr, get(&host)).await;
        assert_eq!(status, 200);
        let token = page
            .split("name=\"mxd-token\" content=\"")
            .nth(1)
            .and_then(|t| t.split('"').next())
            .unwrap()
            .to_string();
        assert_eq!(token.len(), 32, "{page}");
        // Another name for this address (DNS rebinding) gets nothing.
        assert_eq!(http(addr, get("mxd.example.com")).await.0, 421);
        let press = r#"{"action":{"kind":"rtl"},"rationale":"now"}"#;
        // Without the token, with a wrong one, or from another host: refused
        // before anything is signed (the counter file is never written).
        assert_eq!(http(addr, post(&host, None, press)).await.0, 403);
        assert_eq!(http(addr, post(&host, Some("00"), press)).await.0, 403);
        assert_eq!(
            http(addr, post("mxd.example.com", Some(&token), press))
                .await
                .0,
            421
        );
        assert!(!dir.path().join("counter").exists());
        // With it: signed and sent, and the failure to reach the daemon said.
        let (status, body) = http(addr, post(&host, Some(&token), press)).await;
        assert_eq!(status, 200);
        assert!(body.contains("cannot connect"), "{body}");
    }

    #[test]
    fn the_page_holds_no_outside_address() {
        for (name, text) in [("html", PAGE), ("js", SCRIPT), ("css", STYLE)] {
            for outside in ["http://", "https://", "//cdn", "@import"] {
                let hits: Vec<&str> = text
                    .lines()
                    .filter(|l| l.contains(outside) && !l.contains("www.w3.org/2000/svg"))
                    .collect();
                assert!(hits.is_empty(), "{name} loads from outside: {hits:?}");
            }
        }
    }
}
