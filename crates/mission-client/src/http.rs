//! The HTTP side: one reqwest client (rustls) with bounded connect and
//! request timeouts, and the diff delivery over it.

use std::time::Duration;

use reqwest::{StatusCode, Url};

use crate::model::{DiffReceipt, human};
use crate::push::{Acknowledged, BoxFuture, Deliver, PendingDiff, PushError};

pub(crate) fn client(connect_timeout: Duration) -> reqwest::Result<reqwest::Client> {
    reqwest::Client::builder()
        .connect_timeout(connect_timeout)
        .pool_idle_timeout(Duration::from_secs(30))
        .build()
}

/// The body of an error answer, cut to something a log line can carry.
pub(crate) async fn body_excerpt(response: reqwest::Response) -> String {
    let text = response.text().await.unwrap_or_default();
    let text = text.trim();
    if text.len() > 300 {
        let mut end = 300;
        while !text.is_char_boundary(end) {
            end -= 1;
        }
        format!("{}…", &text[..end])
    } else {
        text.to_string()
    }
}

/// A reqwest error as the operator should read it.
pub(crate) fn transport_error(url: &Url, timeout: Duration, e: &reqwest::Error) -> PushError {
    let url = url.to_string();
    if e.is_timeout() {
        PushError::Timeout {
            url,
            timeout: human(timeout),
        }
    } else if e.is_connect() {
        PushError::Unreachable {
            url,
            reason: error_chain(e),
        }
    } else {
        PushError::NoAnswer {
            url,
            reason: error_chain(e),
        }
    }
}

pub(crate) fn error_chain(e: &dyn std::error::Error) -> String {
    let mut text = e.to_string();
    let mut source = e.source();
    while let Some(s) = source {
        let s_text = s.to_string();
        if !text.contains(&s_text) {
            text.push_str(": ");
            text.push_str(&s_text);
        }
        source = s.source();
    }
    text
}

/// Delivers diffs to `POST {server}/map-objects/diffs`.
#[derive(Clone, Debug)]
pub struct HttpDelivery {
    client: reqwest::Client,
    url: Option<Url>,
    timeout: Duration,
}

impl HttpDelivery {
    pub(crate) fn new(client: reqwest::Client, server: Option<&Url>, timeout: Duration) -> Self {
        HttpDelivery {
            client,
            url: server.and_then(|s| s.join("map-objects/diffs").ok()),
            timeout,
        }
    }

    async fn send(&self, diff: &PendingDiff) -> Result<Acknowledged, PushError> {
        let Some(url) = &self.url else {
            return Err(PushError::NoServer);
        };
        let response = self
            .client
            .post(url.clone())
            .timeout(self.timeout)
            .header("Idempotency-Key", &diff.key)
            .header(reqwest::header::CONTENT_TYPE, "application/json")
            .body(diff.body.as_ref().clone())
            .send()
            .await
            .map_err(|e| transport_error(url, self.timeout, &e))?;
        let status = response.status();
        let replayed = response
            .headers()
            .get("idempotent-replayed")
            .is_some_and(|v| v.as_bytes() == b"true");
        if status.is_success() {
            let bytes = response
                .bytes()
                .await
                .map_err(|e| transport_error(url, self.timeout, &e))?;
            let receipt: DiffReceipt =
                serde_json::from_slice(&bytes).map_err(|e| PushError::BadReceipt {
                    url: url.to_string(),
                    reason: e.to_string(),
                })?;
            if receipt.idempotency_key != diff.key {
                return Err(PushError::BadReceipt {
                    url: url.to_string(),
                    reason: format!(
                        "the receipt is for key {:?}, the diff's is {:?}",
                        receipt.idempotency_key, diff.key
                    ),
                });
            }
            return Ok(Acknowledged { receipt, replayed });
        }
        let body = body_excerpt(response).await;
        let retryable = status.is_server_error()
            || matches!(
                status,
                StatusCode::REQUEST_TIMEOUT | StatusCode::TOO_EARLY | StatusCode::TOO_MANY_REQUESTS
            );
        if retryable || !status.is_client_error() {
            Err(PushError::ServerError {
                url: url.to_string(),
                status: status.as_u16(),
                body,
            })
        } else {
            Err(PushError::Refused {
                url: url.to_string(),
                status: status.as_u16(),
                body,
            })
        }
    }
}

impl Deliver for HttpDelivery {
    fn deliver<'a>(
        &'a self,
        diff: &'a PendingDiff,
    ) -> BoxFuture<'a, Result<Acknowledged, PushError>> {
        Box::pin(self.send(diff))
    }
}
