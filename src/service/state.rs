//! The state the handlers share ([`AppState`]) and its loading from the configuration and the
//! data directory.

use std::ops::Deref;
use std::sync::{Arc, Mutex};

use anyhow::Context;
use tokio_util::sync::CancellationToken;

use super::auth::Policy;
use super::cases::Cases;
use super::classifiers::Classifiers;
use super::config::ServeArgs;
use super::error::ApiError;
use super::jobs::shards::ShardWork;
use super::jobs::{JobContext, JobLimits, Jobs};
use super::metrics::Metrics;
use super::store::{Location, Store};
use afdi_core::model::Plant;

/// Everything the handlers share.
pub struct AppInner {
    /// The configuration.
    pub config: ServeArgs,
    /// The built-in and user cases.
    pub cases: Arc<Cases>,
    /// The store (data directory or PostgreSQL).
    pub store: Arc<Store>,
    /// Design and training jobs.
    pub jobs: Arc<Jobs>,
    /// Trained classifiers.
    pub classifiers: Arc<Classifiers>,
    /// Request metrics.
    pub metrics: Arc<Metrics>,
    /// Cancelled when the server shuts down (ends event streams).
    pub shutdown: CancellationToken,
    /// Who may do what.
    pub auth: Arc<Policy>,
    /// The OpenAPI document this server serves, with the [`Cases::version`] it was made for
    /// (the document follows the cases; the OpenAPI module makes it).
    pub document: Mutex<Option<(u64, axum::body::Bytes)>>,
}

/// The shared state (cheap to clone).
#[derive(Clone)]
pub struct AppState(pub Arc<AppInner>);

impl Deref for AppState {
    type Target = AppInner;
    fn deref(&self) -> &AppInner {
        &self.0
    }
}

impl AppState {
    /// Opens the data directory and loads the user cases, classifiers and job records in it.
    ///
    /// # Errors
    /// When the data directory cannot be created or listed. Bad files in it are logged and
    /// skipped, never fatal.
    pub fn load(config: ServeArgs) -> anyhow::Result<Self> {
        // --store names a PostgreSQL database; without it, the data directory
        let location = match &config.store {
            Some(url) => Location::Postgres(url.clone()),
            None => Location::Directory(config.data_dir.clone()),
        };
        let store = Arc::new(Store::at(&location).with_context(|| match &location {
            Location::Directory(dir) => format!("opening the data directory {}", dir.display()),
            Location::Postgres(_) => "opening the PostgreSQL store".to_string(),
        })?);
        let cases = Arc::new(Cases::load(store.clone()));
        let classifiers = Arc::new(Classifiers::load(store.clone(), &cases));
        if super::replicas::follow(&store, &cases, &classifiers) {
            tracing::info!(store = %store.describe(), "following the changes of the other replicas");
        }
        let limits = &config.limits;
        let job_limits = JobLimits {
            max_running: limits.max_running_jobs as usize,
            max_queued: limits.max_queued_jobs as usize,
            max_history: limits.max_job_history as usize,
            retry_after_secs: limits.retry_after_secs,
            threads: limits.job_threads(),
            job_timeout: limits.job_timeout(),
            lease: config.job_lease(),
        };
        let owner = config.lease_owner();
        // a shared store splits trainings' Monte Carlo between the replicas
        let shards = ShardWork::new(
            store.clone(),
            owner.clone(),
            config.job_lease(),
            config.runs_per_shard as usize,
        );
        let context = Arc::new(JobContext {
            cases: cases.clone(),
            classifiers: classifiers.clone(),
            shards: shards.clone(),
        });
        let jobs = Arc::new(Jobs::load(store.clone(), job_limits, context, owner));
        jobs.start_background();
        if let Some(shards) = &shards {
            // a pool of its own: the job pool's threads may all be held by trainings waiting
            // for their shards
            let pool = super::jobs::runner::job_pool(limits.job_threads()).map(Arc::new);
            shards.spawn_worker(cases.clone(), pool, jobs.stop_flag());
            tracing::info!(owner = %jobs.owner(), runs_per_shard = config.runs_per_shard, "computing Monte Carlo shards of every replica's trainings");
        }
        let auth = Arc::new(Policy::new(&config.security));
        Ok(Self(Arc::new(AppInner {
            config,
            cases,
            store,
            jobs,
            classifiers,
            metrics: Arc::new(Metrics::default()),
            shutdown: CancellationToken::new(),
            auth,
            document: Mutex::new(None),
        })))
    }

    /// A case by id.
    ///
    /// # Errors
    /// 404 naming `field` when there is no such case.
    pub fn case(&self, id: &str, field: &str) -> Result<Arc<dyn Plant>, ApiError> {
        self.cases.plant(id).ok_or_else(|| {
            ApiError::not_found(format!(
                "unknown case {id:?}; the cases are {}",
                self.cases.ids().join(", ")
            ))
            .with_field(field)
        })
    }
}
