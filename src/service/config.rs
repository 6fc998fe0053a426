//! Server configuration: `afdi serve` flags, each with an environment fallback.
//!
//! Every limit the server enforces lives in [`Limits`]; who may do what lives in [`Security`]
//! (the bearer token, which routes need it, whether a server without a token may listen beyond
//! loopback, and the origins allowed by CORS).

use std::net::SocketAddr;
use std::path::PathBuf;
use std::time::Duration;

use clap::Args;

use afdi_core::diagnosis::params::{MAX_RUNS_PER_SCENARIO, MIN_RUNS_PER_SCENARIO, TrainingLimits};

/// `afdi serve`: the HTTP service.
#[derive(Debug, Clone, Args)]
pub struct ServeArgs {
    /// Address to listen on (the Docker image uses 0.0.0.0:8080).
    #[arg(long, env = "AFDI_ADDR", default_value = "127.0.0.1:8080")]
    pub addr: SocketAddr,
    /// Directory of the classifiers and job records (created if missing).
    #[arg(long, env = "AFDI_DATA_DIR", default_value = "./afdi-data")]
    pub data_dir: PathBuf,
    /// A PostgreSQL database to keep them in instead (`postgres://user:password@host:port/db`),
    /// shared by every replica given the same URL; without it, the data directory.
    #[arg(long = "store", env = "AFDI_STORE", value_name = "URL", value_parser = parse_store_url)]
    pub store: Option<String>,
    /// This replica's name in the shared store's job leases and shard records (with
    /// `--store`; a random id is added at every start); without it, a random id alone.
    #[arg(long, env = "AFDI_REPLICA_NAME", value_parser = parse_replica_name)]
    pub replica_name: Option<String>,
    /// How long a job's or a Monte Carlo shard's lease lasts on a shared store [s] (renewed every
    /// third of it): a replica that dies loses its jobs and shards to another this long after.
    #[arg(long, env = "AFDI_JOB_LEASE_SECONDS", default_value_t = 15,
          value_parser = clap::value_parser!(u32).range(1..=3600))]
    pub job_lease_seconds: u32,
    /// Monte Carlo runs per shard on a shared store (a training's runs of each set and scenario
    /// are split into shards of this many, computed by every replica's shard worker).
    #[arg(long, env = "AFDI_RUNS_PER_SHARD", default_value_t = 50,
          value_parser = clap::value_parser!(u32).range(1..=20_000))]
    pub runs_per_shard: u32,
    /// Limits.
    #[command(flatten)]
    pub limits: Limits,
    /// Authentication, bind policy and CORS.
    #[command(flatten)]
    pub security: Security,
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
    /// Wall-clock limit of one job once it runs [s]; a job over it fails with reason
    /// `timed_out`. 0 = no limit.
    #[arg(long, env = "AFDI_JOB_TIMEOUT_SECS", default_value_t = 0,
          value_parser = clap::value_parser!(u32).range(0..=604_800))]
    pub job_timeout_secs: u32,
    /// On SIGTERM or Ctrl-C: how long running jobs get to stop, and then how long in-flight
    /// requests get to finish [s] (each; the process then exits 0 regardless).
    #[arg(long, env = "AFDI_SHUTDOWN_GRACE_SECS", default_value_t = 10,
          value_parser = clap::value_parser!(u32).range(1..=600))]
    pub shutdown_grace_secs: u32,
}

impl Limits {
    /// The training limits these settings impose.
    pub fn training(&self) -> TrainingLimits {
        TrainingLimits {
            max_runs_per_scenario: self.max_runs_per_scenario as usize,
        }
    }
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
            job_timeout_secs: 0,
            shutdown_grace_secs: 10,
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

    /// [`Self::job_timeout_secs`] as a duration (`None`: no limit).
    pub fn job_timeout(&self) -> Option<Duration> {
        (self.job_timeout_secs > 0).then(|| Duration::from_secs(self.job_timeout_secs.into()))
    }

    /// [`Self::shutdown_grace_secs`] as a duration.
    pub fn shutdown_grace(&self) -> Duration {
        Duration::from_secs(self.shutdown_grace_secs.into())
    }
}

/// The fewest characters a token may have.
pub const MIN_TOKEN_LEN: usize = 16;

/// A bearer token. Its `Debug` form is redacted and it has no `Display`, so that it cannot end
/// up in a log by accident; compare it with [`Token::matches`] (constant time).
#[derive(Clone, PartialEq, Eq)]
pub struct Token(String);

impl std::fmt::Debug for Token {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str("Token(<redacted>)")
    }
}

impl std::str::FromStr for Token {
    type Err = String;

    /// At least [`MIN_TOKEN_LEN`] visible ASCII characters (no spaces), as an
    /// `Authorization: Bearer` value can carry them.
    fn from_str(s: &str) -> Result<Self, String> {
        let s = s.trim();
        if s.len() < MIN_TOKEN_LEN {
            return Err(format!(
                "the token must have at least {MIN_TOKEN_LEN} characters"
            ));
        }
        if !s.bytes().all(|b| b.is_ascii_graphic()) {
            return Err("the token may only hold visible ASCII characters (no spaces)".into());
        }
        Ok(Self(s.to_string()))
    }
}

impl Token {
    /// Whether `candidate` is this token, in time that depends only on the two lengths, never
    /// on where they differ.
    pub fn matches(&self, candidate: &[u8]) -> bool {
        constant_time_eq(self.0.as_bytes(), candidate)
    }
}

/// Byte-string equality whose running time depends on the lengths only: every byte pair of the
/// longer length is compared, and differences are accumulated without branching.
pub fn constant_time_eq(a: &[u8], b: &[u8]) -> bool {
    let n = a.len().max(b.len());
    let mut diff = u8::from(a.len() != b.len());
    for i in 0..n {
        let x = a.get(i).copied().unwrap_or(0);
        let y = b.get(i).copied().unwrap_or(0);
        diff |= x ^ y;
    }
    std::hint::black_box(diff) == 0
}

/// Who may do what, where the server listens without a token, and CORS.
#[derive(Debug, Clone, Default, Args)]
pub struct Security {
    /// Bearer token: when set, everything that changes state (designs and trainings: start,
    /// cancel, delete; classifiers: delete, activate) needs `Authorization: Bearer <token>`
    /// (at least 16 visible ASCII characters). Never
    /// logged. Prefer `--token-file` or the environment over the command line, which other
    /// users of the machine can read.
    #[arg(
        long,
        env = "AFDI_TOKEN",
        hide_env_values = true,
        conflicts_with = "token_file"
    )]
    pub token: Option<Token>,
    /// Reads the bearer token from this file (its first line), e.g. a container secret.
    #[arg(long, env = "AFDI_TOKEN_FILE")]
    pub token_file: Option<PathBuf>,
    /// With a token: the reads (`GET` of cases, designs, trainings, classifiers, job events
    /// and metrics) need it too. `/health`, `/openapi.json`, `/docs` and the page stay open.
    #[arg(long, env = "AFDI_PROTECT_READS", value_parser = clap::builder::BoolishValueParser::new(),
          action = clap::ArgAction::SetTrue)]
    pub protect_reads: bool,
    /// With a token: `POST /diagnose` needs it too.
    #[arg(long, env = "AFDI_PROTECT_DIAGNOSE", value_parser = clap::builder::BoolishValueParser::new(),
          action = clap::ArgAction::SetTrue)]
    pub protect_diagnose: bool,
    /// Without a token the server listens on loopback only (the port of `--addr` on
    /// 127.0.0.1 or ::1); this flag lets it listen on `--addr` as given, unauthenticated.
    #[arg(long, env = "AFDI_ALLOW_UNAUTHENTICATED_REMOTE",
          value_parser = clap::builder::BoolishValueParser::new(),
          action = clap::ArgAction::SetTrue)]
    pub allow_unauthenticated_remote: bool,
    /// An origin allowed to call the API from a browser (CORS), e.g. `https://plant.example`;
    /// repeat the flag (or separate by commas in the environment) for several, `*` for any.
    /// None (the default): no CORS headers, so browsers only let pages of this server call it.
    #[arg(long = "cors-origin", env = "AFDI_CORS_ORIGINS", value_delimiter = ',',
          value_parser = parse_origin)]
    pub cors_origins: Vec<String>,
}

/// An origin: `*`, or `scheme://host[:port]` without a path.
fn parse_origin(s: &str) -> Result<String, String> {
    let s = s.trim();
    if s == "*" {
        return Ok(s.into());
    }
    let Some((scheme, rest)) = s.split_once("://") else {
        return Err(format!(
            "{s:?} is not an origin such as https://plant.example:8443"
        ));
    };
    let scheme_ok = !scheme.is_empty()
        && scheme
            .bytes()
            .all(|b| b.is_ascii_alphanumeric() || b"+-.".contains(&b));
    let host_ok = !rest.is_empty()
        && !rest.contains('/')
        && rest
            .bytes()
            .all(|b| b.is_ascii_alphanumeric() || b"-.:[]_".contains(&b));
    if scheme_ok && host_ok {
        Ok(s.to_ascii_lowercase())
    } else {
        Err(format!(
            "{s:?} is not an origin such as https://plant.example:8443 (scheme://host[:port], no path)"
        ))
    }
}

impl Security {
    /// Reads `--token-file` into `token` (first line, trimmed).
    ///
    /// # Errors
    /// When the file cannot be read or does not hold a valid token.
    pub fn resolve_token_file(&mut self) -> Result<(), String> {
        if let Some(path) = &self.token_file {
            let text = std::fs::read_to_string(path)
                .map_err(|e| format!("token file {}: {e}", path.display()))?;
            let first = text.lines().next().unwrap_or("");
            self.token = Some(
                first
                    .parse()
                    .map_err(|e| format!("token file {}: {e}", path.display()))?,
            );
        }
        Ok(())
    }
}

/// A replica name: 1 to 64 letters, digits, `-`, `_` or `.`.
fn parse_replica_name(s: &str) -> Result<String, String> {
    if (1..=64).contains(&s.len())
        && s.chars()
            .all(|c| c.is_ascii_alphanumeric() || matches!(c, '-' | '_' | '.'))
    {
        Ok(s.to_string())
    } else {
        Err("1 to 64 letters, digits, '-', '_' or '.'".into())
    }
}

impl ServeArgs {
    /// The lease of jobs and shards on a shared store.
    pub fn job_lease(&self) -> Duration {
        Duration::from_secs(self.job_lease_seconds.into())
    }

    /// This server's name as a lease holder: `<replica name>/<random id>`, or the random id.
    pub fn lease_owner(&self) -> String {
        let id = uuid::Uuid::new_v4().simple().to_string();
        match &self.replica_name {
            Some(name) => format!("{name}/{id}"),
            None => id,
        }
    }
}

/// Accepts a PostgreSQL URL only (`postgres://…` or `postgresql://…`).
fn parse_store_url(s: &str) -> Result<String, String> {
    if s.starts_with("postgres://") || s.starts_with("postgresql://") {
        Ok(s.to_string())
    } else {
        Err("a PostgreSQL URL, postgres://user:password@host:port/database (without --store, the data directory is used)".into())
    }
}

impl ServeArgs {
    /// Defaults (as `afdi serve` without flags or environment) with another data directory.
    pub fn with_data_dir(data_dir: impl Into<PathBuf>) -> Self {
        Self {
            addr: SocketAddr::from(([127, 0, 0, 1], 8080)),
            data_dir: data_dir.into(),
            store: None,
            replica_name: None,
            job_lease_seconds: 15,
            runs_per_shard: 50,
            limits: Limits::default(),
            security: Security::default(),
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
        assert_eq!(parsed.args.replica_name, d.replica_name);
        assert_eq!(parsed.args.job_lease_seconds, d.job_lease_seconds);
        assert_eq!(parsed.args.runs_per_shard, d.runs_per_shard);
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
        assert_eq!(a.job_timeout_secs, b.job_timeout_secs);
        assert_eq!(a.shutdown_grace_secs, b.shutdown_grace_secs);
        let (s, t) = (parsed.args.security, d.security);
        assert_eq!(s.token, t.token);
        assert_eq!(s.protect_reads, t.protect_reads);
        assert_eq!(s.protect_diagnose, t.protect_diagnose);
        assert_eq!(
            s.allow_unauthenticated_remote,
            t.allow_unauthenticated_remote
        );
        assert_eq!(s.cors_origins, t.cors_origins);
    }

    #[test]
    fn tokens_are_redacted_and_compared_exactly() {
        let t: Token = "0123456789abcdef-secret".parse().expect("token");
        assert_eq!(format!("{t:?}"), "Token(<redacted>)");
        assert!(t.matches(b"0123456789abcdef-secret"));
        assert!(!t.matches(b"0123456789abcdef-secreT"));
        assert!(!t.matches(b"0123456789abcdef-secre"));
        assert!(!t.matches(b"0123456789abcdef-secrett"));
        assert!(!t.matches(b""));
        assert!("short".parse::<Token>().is_err());
        assert!("0123456789abcdef with space".parse::<Token>().is_err());
        assert!(constant_time_eq(b"", b""));
    }

    #[test]
    fn flags_and_origins_parse() {
        let parsed = Wrapper::try_parse_from([
            "afdi",
            "--token",
            "0123456789abcdef",
            "--protect-reads",
            "--cors-origin",
            "https://Plant.example:8443",
            "--cors-origin",
            "http://localhost:3000",
        ])
        .expect("parses");
        let s = parsed.args.security;
        assert!(s.token.is_some() && s.protect_reads && !s.protect_diagnose);
        assert_eq!(
            s.cors_origins,
            ["https://plant.example:8443", "http://localhost:3000"]
        );
        for bad in ["plant.example", "https://plant.example/path", "https://"] {
            assert!(
                Wrapper::try_parse_from(["afdi", "--cors-origin", bad]).is_err(),
                "{bad}"
            );
        }
    }

    #[test]
    fn rejects_zero_running_jobs() {
        assert!(Wrapper::try_parse_from(["afdi", "--max-running-jobs", "0"]).is_err());
    }
}
