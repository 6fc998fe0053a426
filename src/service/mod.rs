//! The HTTP service (`afdi serve`): the only module that knows HTTP, files or tokio. It calls the
//! library; the library never calls it.
//!
//! - [`config`]: flags and environment, limits;
//! - [`app`]: state, router, middleware; [`routes`]: one file per resource;
//! - [`jobs`]: the design/training queue; [`classifiers`]: trained classifiers per case;
//! - [`store`]: atomic, versioned, checksummed files in the data directory;
//! - [`error`] and [`extract`]: every error as `application/problem+json`;
//! - [`dto`]: the JSON shapes of library values; [`openapi`]: the generated document;
//! - [`metrics`]: Prometheus text.
//!
//! [`start`] binds and serves in the background (tests bind port 0); [`run`] serves until
//! Ctrl-C or SIGTERM, then shuts down gracefully.

pub mod app;
pub mod classifiers;
pub mod clock;
pub mod config;
pub mod dto;
pub mod error;
pub mod extract;
pub mod jobs;
pub mod metrics;
pub mod openapi;
pub mod routes;
pub mod store;

use std::io::{Read, Write};
use std::net::{SocketAddr, TcpStream};
use std::time::Duration;

use anyhow::Context;
use axum::serve::ListenerExt;
use tokio::net::TcpListener;
use tokio::task::JoinHandle;
use tokio_util::sync::CancellationToken;

pub use app::AppState;
pub use config::{Limits, ServeArgs};

/// How long a shutdown waits for running jobs to stop.
pub const SHUTDOWN_GRACE: Duration = Duration::from_secs(10);

/// A server serving in the background.
pub struct RunningServer {
    addr: SocketAddr,
    state: AppState,
    stop: CancellationToken,
    task: Option<JoinHandle<std::io::Result<()>>>,
}

impl RunningServer {
    /// The bound address.
    pub fn addr(&self) -> SocketAddr {
        self.addr
    }

    /// `http://<addr>`.
    pub fn url(&self) -> String {
        format!("http://{}", self.addr)
    }

    /// The shared state.
    pub fn state(&self) -> &AppState {
        &self.state
    }

    /// Ends event streams, stops accepting, stops running jobs (recorded as failed with reason
    /// `interrupted`, waiting up to [`SHUTDOWN_GRACE`]), waits for in-flight requests, and
    /// returns.
    ///
    /// # Errors
    /// When the server task failed.
    pub async fn shutdown(mut self) -> anyhow::Result<()> {
        // end event streams (they would hold their connections open), stop accepting
        self.state.shutdown.cancel();
        self.stop.cancel();
        // meanwhile in-flight requests finish; stop the jobs and write their records
        self.state.jobs.shutdown(SHUTDOWN_GRACE).await;
        if let Some(task) = self.task.take() {
            task.await.context("server task")?.context("serving")?;
        }
        Ok(())
    }
}

impl Drop for RunningServer {
    fn drop(&mut self) {
        // without an orderly shutdown, at least stop the computations
        self.state.shutdown.cancel();
        self.state.jobs.stop_now();
        self.stop.cancel();
    }
}

/// Loads the data directory, binds `args.addr` and serves in the background.
///
/// # Errors
/// When the data directory cannot be opened or the address cannot be bound.
pub async fn start(args: ServeArgs) -> anyhow::Result<RunningServer> {
    let state = tokio::task::spawn_blocking(move || AppState::load(args))
        .await
        .context("loading the data directory")??;
    let listener = TcpListener::bind(state.config.addr)
        .await
        .with_context(|| format!("binding {}", state.config.addr))?;
    let addr = listener.local_addr().context("local address")?;
    let router = app::router(state.clone());
    let stop = CancellationToken::new();
    let graceful = stop.clone();
    // answers are small single writes; Nagle's algorithm would only delay them
    let listener = listener.tap_io(|tcp| {
        if let Err(e) = tcp.set_nodelay(true) {
            tracing::debug!(error = %e, "cannot set TCP_NODELAY");
        }
    });
    let task = tokio::spawn(async move {
        axum::serve(listener, router)
            .with_graceful_shutdown(async move { graceful.cancelled().await })
            .await
    });
    Ok(RunningServer {
        addr,
        state,
        stop,
        task: Some(task),
    })
}

async fn stop_signal() {
    let ctrl_c = async {
        if let Err(e) = tokio::signal::ctrl_c().await {
            tracing::error!(error = %e, "cannot listen for Ctrl-C");
            std::future::pending::<()>().await;
        }
    };
    #[cfg(unix)]
    let terminate = async {
        match tokio::signal::unix::signal(tokio::signal::unix::SignalKind::terminate()) {
            Ok(mut s) => {
                s.recv().await;
            }
            Err(e) => {
                tracing::error!(error = %e, "cannot listen for SIGTERM");
                std::future::pending::<()>().await;
            }
        }
    };
    #[cfg(not(unix))]
    let terminate = std::future::pending::<()>();
    tokio::select! {
        () = ctrl_c => {},
        () = terminate => {},
    }
}

/// Serves until Ctrl-C or SIGTERM, then shuts down gracefully.
///
/// # Errors
/// When the server cannot start or fails.
pub async fn run(args: ServeArgs) -> anyhow::Result<()> {
    let data_dir = args.data_dir.clone();
    let limits = args.limits.clone();
    let server = start(args).await?;
    let state = server.state();
    tracing::info!(
        data_dir = %data_dir.display(),
        classifiers = state.classifiers.len(),
        cases = state.cases.len(),
        max_running_jobs = limits.max_running_jobs,
        job_threads = limits.job_threads(),
        max_queued_jobs = limits.max_queued_jobs,
        max_runs_per_scenario = limits.max_runs_per_scenario,
        max_body_bytes = limits.max_body_bytes,
        "afdi {} ready",
        env!("CARGO_PKG_VERSION")
    );
    tracing::info!("listening on {}", server.url());
    stop_signal().await;
    tracing::info!("shutting down");
    server.shutdown().await?;
    tracing::info!("stopped");
    Ok(())
}

/// `GET /health` on `addr` (an unspecified address means loopback), for container health
/// checks without curl.
///
/// # Errors
/// When the server does not answer 200 within `timeout`.
pub fn healthcheck(addr: SocketAddr, timeout: Duration) -> Result<(), String> {
    let mut addr = addr;
    if addr.ip().is_unspecified() {
        addr.set_ip(if addr.is_ipv4() {
            std::net::Ipv4Addr::LOCALHOST.into()
        } else {
            std::net::Ipv6Addr::LOCALHOST.into()
        });
    }
    let mut stream =
        TcpStream::connect_timeout(&addr, timeout).map_err(|e| format!("{addr}: {e}"))?;
    stream
        .set_read_timeout(Some(timeout))
        .and_then(|()| stream.set_write_timeout(Some(timeout)))
        .map_err(|e| e.to_string())?;
    write!(
        stream,
        "GET /health HTTP/1.1\r\nHost: {addr}\r\nConnection: close\r\n\r\n"
    )
    .map_err(|e| e.to_string())?;
    let mut head = [0u8; 12];
    stream.read_exact(&mut head).map_err(|e| e.to_string())?;
    if head.starts_with(b"HTTP/1.1 200") {
        Ok(())
    } else {
        Err(format!(
            "unhealthy: {}",
            String::from_utf8_lossy(&head).trim()
        ))
    }
}
