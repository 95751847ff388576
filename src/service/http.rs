//! The metrics HTTP server: `GET /metrics` (Prometheus text format 0.0.4), `GET /healthz`
//! (liveness: 200 while the process serves) and `GET /readyz` (200 once [`Readiness`] holds,
//! 503 with what is missing before).
//!
//! The listener is bound in [`MetricsServer::bind`], before anything else starts, so a port
//! in use is a clear error at start (exit 1), never a hang. The default bind is
//! `127.0.0.1:9464`; a non-loopback address is allowed (an explicit choice in the config) and
//! logged as a warning.

use std::net::SocketAddr;
use std::sync::Arc;

use axum::Router;
use axum::extract::State;
use axum::http::{StatusCode, header};
use axum::response::IntoResponse;
use axum::routing::get;

use super::metrics::{Metrics, Readiness};
use crate::error::{Classify, ExitCode};

/// The server could not start.
#[derive(Debug, thiserror::Error)]
pub enum HttpError {
    #[error(
        "metrics.bind {addr}: cannot listen: {source} (is another cyclomon or exporter using the port? set metrics.bind or CYCLOMON__METRICS__BIND)"
    )]
    Bind {
        addr: SocketAddr,
        source: std::io::Error,
    },
}

impl Classify for HttpError {
    fn exit_code(&self) -> ExitCode {
        ExitCode::Runtime
    }
}

#[derive(Clone)]
struct AppState {
    metrics: Arc<Metrics>,
    readiness: Arc<Readiness>,
}

/// A bound, not yet serving, metrics server.
pub struct MetricsServer {
    listener: tokio::net::TcpListener,
    state: AppState,
}

impl MetricsServer {
    /// Binds `addr` (port 0 picks a free port). Must run inside a tokio runtime.
    pub async fn bind(
        addr: SocketAddr,
        metrics: Arc<Metrics>,
        readiness: Arc<Readiness>,
    ) -> Result<Self, HttpError> {
        let listener = tokio::net::TcpListener::bind(addr)
            .await
            .map_err(|source| HttpError::Bind { addr, source })?;
        let local = listener.local_addr().unwrap_or(addr);
        if local.ip().is_loopback() {
            tracing::info!(%local, "Metrics server bound.");
        } else {
            tracing::warn!(%local, "Metrics server bound to a non-loopback address, as configured.");
        }
        Ok(Self {
            listener,
            state: AppState { metrics, readiness },
        })
    }

    /// The address actually bound.
    pub fn local_addr(&self) -> Option<SocketAddr> {
        self.listener.local_addr().ok()
    }

    /// Serves until `shutdown` completes.
    pub async fn serve(
        self,
        shutdown: impl std::future::Future<Output = ()> + Send + 'static,
    ) -> std::io::Result<()> {
        let app = Router::new()
            .route("/metrics", get(metrics_handler))
            .route("/healthz", get(|| async { "ok\n" }))
            .route("/readyz", get(ready_handler))
            .with_state(self.state);
        axum::serve(self.listener, app)
            .with_graceful_shutdown(shutdown)
            .await
    }
}

async fn metrics_handler(State(s): State<AppState>) -> impl IntoResponse {
    (
        [(
            header::CONTENT_TYPE,
            "text/plain; version=0.0.4; charset=utf-8",
        )],
        s.metrics.render(),
    )
}

async fn ready_handler(State(s): State<AppState>) -> impl IntoResponse {
    let missing = s.readiness.missing();
    if missing.is_empty() {
        (StatusCode::OK, "ready\n".to_string())
    } else {
        (
            StatusCode::SERVICE_UNAVAILABLE,
            format!("not ready: {}\n", missing.join(", ")),
        )
    }
}
