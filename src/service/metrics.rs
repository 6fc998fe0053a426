//! A small Prometheus registry: request counts and latency histograms per (method, route
//! template, status), and the text exposition with gauges of jobs by state and of classifiers
//! by case (which `GET /metrics` reads from the state, see `routes/metrics.rs`).
//!
//! Hand-rolled instead of the `metrics` crate's global recorder, so that every server (tests
//! start many in one process) has its own registry. The hot path is a read lock, a hash lookup
//! by `&str` and a few relaxed atomic additions. Route labels are route *templates*
//! (`/designs/{id}`) or `unmatched`, so their number is bounded.

use std::collections::{BTreeMap, HashMap};
use std::fmt::Write;
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::{Arc, RwLock};
use std::time::{Duration, Instant};

use axum::extract::{MatchedPath, Request, State};
use axum::http::{Method, StatusCode};
use axum::middleware::Next;
use axum::response::Response;

use super::jobs::{JobKind, JobStatus};

/// Upper bounds of the latency buckets [s].
const BUCKETS: [f64; 15] = [
    0.0001, 0.00025, 0.0005, 0.001, 0.0025, 0.005, 0.01, 0.025, 0.05, 0.1, 0.25, 0.5, 1.0, 2.5,
    10.0,
];

/// Statuses 100..=599 are counted exactly.
const STATUS_MIN: usize = 100;
const STATUS_COUNT: usize = 500;

/// Counters of one (method, route).
struct RouteStats {
    statuses: Box<[AtomicU64]>,
    buckets: [AtomicU64; BUCKETS.len()],
    count: AtomicU64,
    sum_ns: AtomicU64,
}

impl RouteStats {
    fn new() -> Self {
        Self {
            statuses: (0..STATUS_COUNT).map(|_| AtomicU64::new(0)).collect(),
            buckets: std::array::from_fn(|_| AtomicU64::new(0)),
            count: AtomicU64::new(0),
            sum_ns: AtomicU64::new(0),
        }
    }

    fn observe(&self, status: StatusCode, elapsed: Duration) {
        let s = usize::from(status.as_u16()).saturating_sub(STATUS_MIN);
        if let Some(c) = self.statuses.get(s) {
            c.fetch_add(1, Ordering::Relaxed);
        }
        let secs = elapsed.as_secs_f64();
        if let Some(i) = BUCKETS.iter().position(|&b| secs <= b) {
            self.buckets[i].fetch_add(1, Ordering::Relaxed);
        }
        self.count.fetch_add(1, Ordering::Relaxed);
        let ns = u64::try_from(elapsed.as_nanos()).unwrap_or(u64::MAX);
        self.sum_ns.fetch_add(ns, Ordering::Relaxed);
    }
}

type MethodStats = Vec<(Method, Arc<RouteStats>)>;

/// The registry.
pub struct Metrics {
    routes: RwLock<HashMap<String, MethodStats>>,
    started: Instant,
}

impl std::fmt::Debug for Metrics {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Metrics").finish_non_exhaustive()
    }
}

impl Default for Metrics {
    fn default() -> Self {
        Self {
            routes: RwLock::new(HashMap::new()),
            started: Instant::now(),
        }
    }
}

impl Metrics {
    fn stats(&self, method: &Method, route: &str) -> Arc<RouteStats> {
        {
            let routes = self.routes.read().unwrap_or_else(|p| p.into_inner());
            if let Some(s) = routes
                .get(route)
                .and_then(|v| v.iter().find(|(m, _)| m == method))
            {
                return s.1.clone();
            }
        }
        let mut routes = self.routes.write().unwrap_or_else(|p| p.into_inner());
        let entry = routes.entry(route.to_string()).or_default();
        if let Some(s) = entry.iter().find(|(m, _)| m == method) {
            return s.1.clone();
        }
        let s = Arc::new(RouteStats::new());
        entry.push((method.clone(), s.clone()));
        s
    }

    /// Renders the request metrics (the caller adds the gauges).
    fn render_requests(&self, out: &mut String) {
        let routes = self.routes.read().unwrap_or_else(|p| p.into_inner());
        let mut rows: Vec<(&str, &Method, &Arc<RouteStats>)> = routes
            .iter()
            .flat_map(|(r, v)| v.iter().map(move |(m, s)| (r.as_str(), m, s)))
            .collect();
        rows.sort_by(|a, b| a.0.cmp(b.0).then(a.1.as_str().cmp(b.1.as_str())));
        out.push_str(
            "# HELP afdi_http_requests_total HTTP requests by method, route template and status.\n",
        );
        out.push_str("# TYPE afdi_http_requests_total counter\n");
        for (route, method, s) in &rows {
            for (i, c) in s.statuses.iter().enumerate() {
                let n = c.load(Ordering::Relaxed);
                if n > 0 {
                    let _ = writeln!(
                        out,
                        "afdi_http_requests_total{{method=\"{}\",route=\"{}\",status=\"{}\"}} {n}",
                        escape(method.as_str()),
                        escape(route),
                        i + STATUS_MIN
                    );
                }
            }
        }
        out.push_str("# HELP afdi_http_request_duration_seconds Time to the response head, by method and route template.\n");
        out.push_str("# TYPE afdi_http_request_duration_seconds histogram\n");
        for (route, method, s) in &rows {
            let labels = format!(
                "method=\"{}\",route=\"{}\"",
                escape(method.as_str()),
                escape(route)
            );
            let mut cumulative = 0;
            for (b, c) in BUCKETS.iter().zip(&s.buckets) {
                cumulative += c.load(Ordering::Relaxed);
                let _ = writeln!(
                    out,
                    "afdi_http_request_duration_seconds_bucket{{{labels},le=\"{b}\"}} {cumulative}"
                );
            }
            let count = s.count.load(Ordering::Relaxed);
            let _ = writeln!(
                out,
                "afdi_http_request_duration_seconds_bucket{{{labels},le=\"+Inf\"}} {count}"
            );
            let sum = s.sum_ns.load(Ordering::Relaxed) as f64 * 1e-9;
            let _ = writeln!(
                out,
                "afdi_http_request_duration_seconds_sum{{{labels}}} {sum}"
            );
            let _ = writeln!(
                out,
                "afdi_http_request_duration_seconds_count{{{labels}}} {count}"
            );
        }
    }
}

fn escape(s: &str) -> String {
    s.replace('\\', "\\\\")
        .replace('"', "\\\"")
        .replace('\n', "\\n")
}

/// Middleware: counts and times every request under its route template.
pub async fn track(State(metrics): State<Arc<Metrics>>, req: Request, next: Next) -> Response {
    let route = req
        .extensions()
        .get::<MatchedPath>()
        .map_or("unmatched", MatchedPath::as_str);
    let stats = metrics.stats(req.method(), route);
    let start = Instant::now();
    let response = next.run(req).await;
    stats.observe(response.status(), start.elapsed());
    response
}

/// The state the gauges show.
#[derive(Debug, Clone, Default)]
pub struct Gauges {
    /// Jobs per (kind, status); missing pairs count 0.
    pub jobs: HashMap<(JobKind, JobStatus), usize>,
    /// Classifiers per case (every case, with 0 when it has none).
    pub classifiers: BTreeMap<String, usize>,
}

impl Metrics {
    /// The Prometheus text exposition of the request metrics and `gauges`.
    pub fn render(&self, gauges: &Gauges) -> String {
        let mut out = String::with_capacity(4096);
        self.render_requests(&mut out);
        out.push_str("# HELP afdi_jobs Jobs held by the server, by kind and status.\n");
        out.push_str("# TYPE afdi_jobs gauge\n");
        for kind in [JobKind::Design, JobKind::Training] {
            for status in JobStatus::ALL {
                let n = gauges.jobs.get(&(kind, status)).copied().unwrap_or(0);
                let _ = writeln!(
                    out,
                    "afdi_jobs{{kind=\"{}\",status=\"{}\"}} {n}",
                    kind.as_str(),
                    status.as_str()
                );
            }
        }
        out.push_str("# HELP afdi_classifiers Trained classifiers, by case.\n");
        out.push_str("# TYPE afdi_classifiers gauge\n");
        for (case, n) in &gauges.classifiers {
            let _ = writeln!(out, "afdi_classifiers{{case=\"{}\"}} {n}", escape(case));
        }
        out.push_str("# HELP afdi_uptime_seconds Seconds since the server started.\n");
        out.push_str("# TYPE afdi_uptime_seconds gauge\n");
        let _ = writeln!(
            out,
            "afdi_uptime_seconds {}",
            self.started.elapsed().as_secs_f64()
        );
        out.push_str("# HELP afdi_build_info The running version.\n");
        out.push_str("# TYPE afdi_build_info gauge\n");
        let _ = writeln!(
            out,
            "afdi_build_info{{version=\"{}\"}} 1",
            env!("CARGO_PKG_VERSION")
        );
        out
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn histogram_is_cumulative_and_counts_match() {
        let m = Metrics::default();
        let s = m.stats(&Method::POST, "/diagnose");
        s.observe(StatusCode::OK, Duration::from_micros(50));
        s.observe(StatusCode::OK, Duration::from_millis(3));
        s.observe(StatusCode::UNPROCESSABLE_ENTITY, Duration::from_secs(60));
        let mut out = String::new();
        m.render_requests(&mut out);
        assert!(out.contains(
            "afdi_http_requests_total{method=\"POST\",route=\"/diagnose\",status=\"200\"} 2"
        ));
        assert!(out.contains("status=\"422\"} 1"));
        assert!(out.contains("le=\"0.0001\"} 1"));
        assert!(out.contains("le=\"0.005\"} 2"));
        assert!(out.contains("le=\"10\"} 2"));
        assert!(out.contains("le=\"+Inf\"} 3"));
        assert!(out.contains(
            "afdi_http_request_duration_seconds_count{method=\"POST\",route=\"/diagnose\"} 3"
        ));
    }
}
