//! Server configuration: `afdi serve` flags, each with an environment fallback.
//!
//! Every limit the server enforces lives in [`Limits`], so that tests and later hardening
//! (authentication, CORS, load limits) extend one struct instead of scattering constants.

use std::net::SocketAddr;
use std::path::PathBuf;
use std::time::Duration;

use clap::Args;

use crate::diagnosis::training::{MAX_RUNS_PER_SCENARIO, MIN_RUNS_PER_SCENARIO};

/// `afdi serve`: the HTTP service.
#[derive(Debug, Clone, Args)]
pub struct ServeArgs {
    /// Address to listen on (the Docker image uses 0.0.0.0:8080).
    #[arg(long, env = "AFDI_ADDR", default_value = "127.0.0.1:8080")]
    pub addr: SocketAddr,
    /// Directory of the classifiers and job records (created if missing).
    #[arg(long, env = "AFDI_DATA_DIR", default_value = "./afdi-data")]
    pub data_dir: PathBuf,
    /// Limits.
    #[command(flatten)]
    pub limits: Limits,
}

/// What the server accepts and how much work it takes on.
#[derive(Debug, Clone, Args)]
pub struct Limits {
    /// Jobs (designs and trainings) that run at the same time.
    #[arg(long, env = "AFDI_MAX_RUNNING_JOBS", default_value_t = 2,
          value_parser = clap::value_parser!(u32).range(1..=64))]
    pub max_running_jobs: u32,
    /// Threads computing jobs (a rayon pool shared by the running jobs); 0 = one less than the
    /// cores (at least 1), so that one core stays with the HTTP workers and `/diagnose`.
    #[arg(long, env = "AFDI_JOB_THREADS", default_value_t = 0,
          value_parser = clap::value_parser!(u32).range(0..=1024))]
    pub job_threads: u32,
    /// Jobs that may wait for a free slot; beyond them a submission answers 429.
    #[arg(long, env = "AFDI_MAX_QUEUED_JOBS", default_value_t = 16,
          value_parser = clap::value_parser!(u32).range(0..=10_000))]
    pub max_queued_jobs: u32,
    /// Finished job records kept (oldest removed first, from memory and disk).
    #[arg(long, env = "AFDI_MAX_JOB_HISTORY", default_value_t = 1000,
          value_parser = clap::value_parser!(u32).range(1..=1_000_000))]
    pub max_job_history: u32,
    /// Largest Monte Carlo runs per scenario a training may ask for (at most the library's
    /// maximum, 20000).
    #[arg(long, env = "AFDI_MAX_RUNS_PER_SCENARIO", default_value_t = MAX_RUNS_PER_SCENARIO as u32,
          value_parser = clap::value_parser!(u32).range(MIN_RUNS_PER_SCENARIO as i64..=MAX_RUNS_PER_SCENARIO as i64))]
    pub max_runs_per_scenario: u32,
    /// Largest request body [bytes].
    #[arg(long, env = "AFDI_MAX_BODY_BYTES", default_value_t = 1 << 20,
          value_parser = clap::value_parser!(u32).range(1024..=(64 << 20)))]
    pub max_body_bytes: u32,
    /// Time limit to produce a response head [s] (event streams are not cut by it).
    #[arg(long, env = "AFDI_REQUEST_TIMEOUT_SECS", default_value_t = 30,
          value_parser = clap::value_parser!(u32).range(1..=3600))]
    pub request_timeout_secs: u32,
    /// `Retry-After` sent with a 429 (full job queue) [s].
    #[arg(long, env = "AFDI_RETRY_AFTER_SECS", default_value_t = 5,
          value_parser = clap::value_parser!(u32).range(1..=3600))]
    pub retry_after_secs: u32,
    /// Interval of keep-alive comments on event streams [s].
    #[arg(long, env = "AFDI_SSE_KEEPALIVE_SECS", default_value_t = 15,
          value_parser = clap::value_parser!(u32).range(1..=3600))]
    pub sse_keepalive_secs: u32,
}

impl Default for Limits {
    fn default() -> Self {
        Self {
            max_running_jobs: 2,
            job_threads: 0,
            max_queued_jobs: 16,
            max_job_history: 1000,
            max_runs_per_scenario: MAX_RUNS_PER_SCENARIO as u32,
            max_body_bytes: 1 << 20,
            request_timeout_secs: 30,
            retry_after_secs: 5,
            sse_keepalive_secs: 15,
        }
    }
}

impl Limits {
    /// The job threads: [`Self::job_threads`], or one less than the cores (at least 1).
    pub fn job_threads(&self) -> usize {
        match self.job_threads {
            0 => std::thread::available_parallelism()
                .map_or(1, |n| n.get().saturating_sub(1))
                .max(1),
            n => n as usize,
        }
    }

    /// [`Self::request_timeout_secs`] as a duration.
    pub fn request_timeout(&self) -> Duration {
        Duration::from_secs(self.request_timeout_secs.into())
    }
}

impl ServeArgs {
    /// Defaults (as `afdi serve` without flags or environment) with another data directory.
    pub fn with_data_dir(data_dir: impl Into<PathBuf>) -> Self {
        Self {
            addr: SocketAddr::from(([127, 0, 0, 1], 8080)),
            data_dir: data_dir.into(),
            limits: Limits::default(),
        }
    }
}

#[cfg(test)]
mod tests {
    use clap::Parser;

    use super::*;

    #[derive(Parser)]
    struct Wrapper {
        #[command(flatten)]
        args: ServeArgs,
    }

    #[test]
    fn defaults_match_the_cli() {
        let parsed = Wrapper::try_parse_from(["afdi"]).expect("defaults parse");
        let d = ServeArgs::with_data_dir("./afdi-data");
        assert_eq!(parsed.args.addr, d.addr);
        assert_eq!(parsed.args.data_dir, d.data_dir);
        let (a, b) = (parsed.args.limits, d.limits);
        assert_eq!(a.max_running_jobs, b.max_running_jobs);
        assert_eq!(a.job_threads, b.job_threads);
        assert_eq!(a.max_queued_jobs, b.max_queued_jobs);
        assert_eq!(a.max_job_history, b.max_job_history);
        assert_eq!(a.max_runs_per_scenario, b.max_runs_per_scenario);
        assert_eq!(a.max_body_bytes, b.max_body_bytes);
        assert_eq!(a.request_timeout_secs, b.request_timeout_secs);
        assert_eq!(a.retry_after_secs, b.retry_after_secs);
        assert_eq!(a.sse_keepalive_secs, b.sse_keepalive_secs);
    }

    #[test]
    fn rejects_zero_running_jobs() {
        assert!(Wrapper::try_parse_from(["afdi", "--max-running-jobs", "0"]).is_err());
    }
}
