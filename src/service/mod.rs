//! The HTTP service (`afdi serve`): the only module that knows HTTP, files or tokio. It calls the
//! library; the library never calls it.
//!
//! Layers, each naming only those above it in this list (as the crates.io backend is layered;
//! a test, `layers.rs`, checks it):
//! - foundations: [`clock`], [`config`] (flags and environment, limits), [`panics`], [`dto`]
//!   (the JSON shapes of library values, and the job settings), [`error`] (the one HTTP error,
//!   `application/problem+json`), [`extract`] (request extractors answering it) and
//!   [`class_keys`] (a classifier's class ids as JSON keys, made once);
//! - the domain, which knows no HTTP: [`store`] (one style for every kind, in the data
//!   directory's atomic, versioned, checksummed files or in PostgreSQL), [`cases`] (the
//!   built-in and user-defined cases), [`classifiers`] (trained classifiers per case),
//!   [`replicas`] (following the changes other replicas make to a shared store), [`jobs`] (jobs as data: record, queue, runner, with its own error), [`metrics`]
//!   (the Prometheus registry and its middleware); [`auth`] (bearer authentication);
//! - [`state`]: what the handlers share, and its loading;
//! - [`routes`]: one file per resource, turning stored library values into views;
//! - [`openapi`]: the generated document, on top of the routes;
//! - [`app`]: the router and the middleware; and this module: binding, serving, shutdown.
//!
//! [`start`] binds and serves in the background (tests bind port 0); [`run`] serves until
//! Ctrl-C or SIGTERM, then shuts down gracefully.

pub mod app;
pub mod auth;
pub mod cases;
pub mod class_keys;
pub mod classifiers;
pub mod clock;
pub mod config;
pub mod dto;
pub mod error;
pub mod extract;
pub mod jobs;
#[cfg(test)]
mod layers;
pub mod metrics;
pub mod openapi;
pub mod panics;
pub mod replicas;
pub mod routes;
pub mod state;
pub mod store;

use std::io::{Read, Write};
use std::net::{SocketAddr, TcpStream};
use std::sync::Arc;
use std::time::Duration;

use anyhow::Context;
use axum::serve::ListenerExt;
use tokio::net::TcpListener;
use tokio::task::JoinHandle;
use tokio_util::sync::CancellationToken;

pub use config::{Limits, ServeArgs};
pub use state::AppState;

/// The address a server binds: `requested`, or the loopback address of the same family and
/// port when no token is configured, the address is not loopback and
/// `--allow-unauthenticated-remote` is not given. Returns the address and whether it was
/// narrowed.
pub fn bind_address(
    requested: SocketAddr,
    has_token: bool,
    allow_unauthenticated_remote: bool,
) -> (SocketAddr, bool) {
    if has_token || allow_unauthenticated_remote || requested.ip().is_loopback() {
        return (requested, false);
    }
    let loopback: std::net::IpAddr = if requested.is_ipv4() {
        std::net::Ipv4Addr::LOCALHOST.into()
    } else {
        std::net::Ipv6Addr::LOCALHOST.into()
    };
    (SocketAddr::new(loopback, requested.port()), true)
}

/// A server serving in the background.
pub struct RunningServer {
    addr: SocketAddr,
    state: AppState,
    stop: CancellationToken,
    task: Option<JoinHandle<std::io::Result<()>>>,
    grace: Duration,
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
    /// `interrupted`, waiting up to `--shutdown-grace-secs`, then recording any still running
    /// as interrupted), waits up to the same grace for in-flight requests, and returns once the
    /// data directory is free: its lock goes with the store's last handle (a job thread or a
    /// connection task may hold one for moments after the rest has stopped), waited for up to
    /// the grace once more. So a server started on the same directory right after this
    /// returns finds it unlocked. The whole takes at most three times the grace.
    ///
    /// # Errors
    /// When the server task failed.
    pub async fn shutdown(mut self) -> anyhow::Result<()> {
        // end event streams (they would hold their connections open), stop accepting
        self.state.shutdown.cancel();
        self.stop.cancel();
        // meanwhile in-flight requests finish; stop the jobs and write their records
        self.state.jobs.shutdown(self.grace).await;
        let mut served = Ok(());
        if let Some(mut task) = self.task.take() {
            match tokio::time::timeout(self.grace, &mut task).await {
                Ok(joined) => {
                    served = joined
                        .context("server task")
                        .and_then(|r| r.context("serving"));
                }
                Err(_) => {
                    tracing::warn!(
                        grace_s = self.grace.as_secs(),
                        "requests still in flight after the shutdown grace; closing their connections"
                    );
                    task.abort();
                }
            }
        }
        let (store, grace) = (Arc::downgrade(&self.state.store), self.grace);
        drop(self);
        let deadline = tokio::time::Instant::now() + grace;
        while store.strong_count() > 0 {
            if tokio::time::Instant::now() >= deadline {
                tracing::warn!(
                    grace_s = grace.as_secs(),
                    "the store is still in use after the shutdown grace; its lock stays until then"
                );
                break;
            }
            tokio::time::sleep(Duration::from_millis(10)).await;
        }
        served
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
pub async fn start(mut args: ServeArgs) -> anyhow::Result<RunningServer> {
    args.security
        .resolve_token_file()
        .map_err(anyhow::Error::msg)?;
    let grace = args.limits.shutdown_grace();
    let state = tokio::task::spawn_blocking(move || AppState::load(args))
        .await
        .context("loading the data directory")??;
    let security = &state.config.security;
    let requested = state.config.addr;
    let (bind, narrowed) = bind_address(
        requested,
        state.auth.has_token(),
        security.allow_unauthenticated_remote,
    );
    if narrowed {
        tracing::warn!(
            "no token configured: listening on loopback only ({bind}) instead of {requested}; \
             set --token (AFDI_TOKEN) or --token-file to serve other machines, or \
             --allow-unauthenticated-remote to serve them without authentication"
        );
    } else if !state.auth.has_token() && !requested.ip().is_loopback() {
        tracing::warn!(
            "no token configured and --allow-unauthenticated-remote given: anyone who can reach \
             {requested} may start jobs and delete classifiers"
        );
    }
    tracing::info!("authentication: {}", state.auth.describe());
    if security.cors_origins.is_empty() {
        tracing::info!("CORS: off (browsers only let this server's own pages call it)");
    } else {
        tracing::info!("CORS: allowed origins {}", security.cors_origins.join(", "));
    }
    let listener = TcpListener::bind(bind)
        .await
        .with_context(|| format!("binding {bind}"))?;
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
        grace,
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
    let limits = args.limits.clone();
    let server = start(args).await?;
    let state = server.state();
    tracing::info!(
        store = %state.store.describe(),
        classifiers = state.classifiers.len(),
        cases = state.cases.ids().len(),
        max_running_jobs = limits.max_running_jobs,
        job_threads = limits.job_threads(),
        max_queued_jobs = limits.max_queued_jobs,
        max_runs_per_scenario = limits.max_runs_per_scenario,
        max_body_bytes = limits.max_body_bytes,
        request_timeout_s = limits.request_timeout_secs,
        job_timeout_s = limits.job_timeout_secs,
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
