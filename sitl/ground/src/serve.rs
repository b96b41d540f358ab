//! Accept loops: our own instead of `axum::serve`, for two faults it cannot
//! play. `Down` must refuse connections, so the listening socket is closed
//! and every open connection dropped (a pooled keep-alive connection would
//! otherwise keep working), and the same port bound again when the fault is
//! lifted. The drop faults must close one connection without answering, so
//! every connection carries a [`ConnKill`] that a handler can pull.

use std::net::SocketAddr;
use std::sync::Arc;
use std::time::Duration;

use axum::Router;
use hyper::body::Incoming;
use hyper_util::rt::TokioIo;
use tokio::net::TcpListener;
use tokio::sync::{Notify, watch};
use tokio::task::JoinSet;
use tower::ServiceExt;

use crate::Fault;

/// Pulled by a handler to close its connection without an answer.
#[derive(Clone, Debug)]
pub(crate) struct ConnKill(pub Arc<Notify>);

async fn serve_connection(stream: tokio::net::TcpStream, router: Router) {
    let kill = Arc::new(Notify::new());
    let conn_kill = ConnKill(kill.clone());
    let service = hyper::service::service_fn(move |mut req: hyper::Request<Incoming>| {
        req.extensions_mut().insert(conn_kill.clone());
        router.clone().oneshot(req)
    });
    let conn = hyper::server::conn::http1::Builder::new()
        .keep_alive(true)
        .serve_connection(TokioIo::new(stream), service);
    tokio::select! {
        result = conn => {
            if let Err(e) = result {
                tracing::debug!("connection ended: {e}");
            }
        }
        () = kill.notified() => tracing::debug!("connection dropped by a fault switch"),
    }
}

/// The API: serves until `stop`, going down and up with the fault switch.
pub(crate) async fn serve_api(
    listener: TcpListener,
    addr: SocketAddr,
    router: Router,
    mut requested: watch::Receiver<(u64, Fault)>,
    applied: watch::Sender<u64>,
    mut stop: watch::Receiver<bool>,
) {
    let mut listener = Some(listener);
    let mut conns = JoinSet::new();
    loop {
        let (generation, fault) = requested.borrow_and_update().clone();
        if fault == Fault::Down {
            listener = None;
            conns.abort_all();
            while conns.join_next().await.is_some() {}
        } else if listener.is_none() {
            match rebind(addr, &mut stop).await {
                Some(l) => listener = Some(l),
                None => return,
            }
        }
        let _ = applied.send(generation);
        loop {
            tokio::select! {
                accepted = async { listener.as_ref().unwrap().accept().await }, if listener.is_some() => {
                    match accepted {
                        Ok((stream, _)) => {
                            let _ = stream.set_nodelay(true);
                            conns.spawn(serve_connection(stream, router.clone()));
                        }
                        Err(e) => {
                            tracing::warn!("accept failed: {e}");
                            tokio::time::sleep(Duration::from_millis(10)).await;
                        }
                    }
                }
                Some(_) = conns.join_next(), if !conns.is_empty() => {}
                changed = requested.changed() => {
                    if changed.is_err() {
                        return;
                    }
                    break;
                }
                () = stopped(&mut stop) => {
                    conns.abort_all();
                    while conns.join_next().await.is_some() {}
                    return;
                }
            }
        }
    }
}

/// Binds `addr` again after `Down`, trying until it works; `None` if the
/// server stops first.
async fn rebind(addr: SocketAddr, stop: &mut watch::Receiver<bool>) -> Option<TcpListener> {
    loop {
        if *stop.borrow() {
            return None;
        }
        match TcpListener::bind(addr).await {
            Ok(l) => return Some(l),
            Err(e) => {
                tracing::warn!("binding {addr} again: {e}; retrying");
                tokio::select! {
                    () = tokio::time::sleep(Duration::from_millis(50)) => {}
                    _ = stop.changed() => {}
                }
            }
        }
    }
}

/// A plain accept loop (the admin endpoint) until `stop`.
pub(crate) async fn serve_plain(
    listener: TcpListener,
    router: Router,
    mut stop: watch::Receiver<bool>,
) {
    let mut conns = JoinSet::new();
    loop {
        tokio::select! {
            accepted = listener.accept() => {
                if let Ok((stream, _)) = accepted {
                    conns.spawn(serve_connection(stream, router.clone()));
                }
            }
            Some(_) = conns.join_next(), if !conns.is_empty() => {}
            () = stopped(&mut stop) => {
                conns.abort_all();
                return;
            }
        }
    }
}

/// Resolves once `stop` says true (or its sender is gone).
async fn stopped(stop: &mut watch::Receiver<bool>) {
    let _ = stop.wait_for(|s| *s).await;
}
