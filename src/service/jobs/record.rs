//! What a job is, as kept in memory and on disk (`jobs/<id>.json`, see [`super::stored`]): its
//! case, what it was asked to do ([`JobSpec`]: the settings, which hold everything it needs to
//! run), where it is in its life, and its output as library values ([`JobOutput`]), which the
//! routes turn into views when read.

use serde::{Deserialize, Serialize};
use utoipa::ToSchema;
use uuid::Uuid;

use crate::service::classifiers::StoredClassifier;
use crate::service::dto::{DesignSettings, TrainingSettings};
use afdi_core::design::optimize::DesignResult;
use afdi_core::diagnosis::assessment::Assessment;

/// What a job computes.
#[derive(
    Debug, Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord, Serialize, Deserialize, ToSchema,
)]
#[serde(rename_all = "snake_case")]
pub enum JobKind {
    /// An optimal test design (`/designs`).
    Design,
    /// A classifier training (`/trainings`).
    Training,
}

impl JobKind {
    /// The collection URL of this kind.
    pub fn collection(self) -> &'static str {
        match self {
            Self::Design => "/designs",
            Self::Training => "/trainings",
        }
    }

    /// `design` or `training`.
    pub fn as_str(self) -> &'static str {
        match self {
            Self::Design => "design",
            Self::Training => "training",
        }
    }
}

/// Where a job is in its life.
#[derive(
    Debug, Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord, Serialize, Deserialize, ToSchema,
)]
#[serde(rename_all = "snake_case")]
pub enum JobStatus {
    /// Waiting for a free slot.
    Queued,
    /// Computing.
    Running,
    /// Finished with a result.
    Succeeded,
    /// Finished with an error.
    Failed,
    /// Stopped on request.
    Cancelled,
}

impl JobStatus {
    /// Every status.
    pub const ALL: [JobStatus; 5] = [
        Self::Queued,
        Self::Running,
        Self::Succeeded,
        Self::Failed,
        Self::Cancelled,
    ];

    /// Whether the job has finished.
    pub fn is_terminal(self) -> bool {
        matches!(self, Self::Succeeded | Self::Failed | Self::Cancelled)
    }

    /// The serde name.
    pub fn as_str(self) -> &'static str {
        match self {
            Self::Queued => "queued",
            Self::Running => "running",
            Self::Succeeded => "succeeded",
            Self::Failed => "failed",
            Self::Cancelled => "cancelled",
        }
    }
}

/// Why a job failed.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, ToSchema)]
#[serde(rename_all = "snake_case")]
pub enum FailureReason {
    /// The computation returned an error (e.g. no feasible design, too many failed runs).
    Failed,
    /// The computation panicked (a bug; the message is in `message`).
    Panicked,
    /// The server stopped while the job was queued or running.
    Interrupted,
    /// The result could not be written to the data directory.
    Storage,
    /// The job ran longer than the server's `--job-timeout-secs` and was stopped.
    TimedOut,
}

/// The error of a failed job.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, ToSchema)]
pub struct JobError {
    /// Why it failed.
    pub reason: FailureReason,
    /// What happened.
    pub message: String,
}

/// What a job was asked to do: the settings with every default filled in, which is all it
/// needs to run ([`JobSpec::run`]) besides its case.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(tag = "kind", rename_all = "snake_case")]
pub enum JobSpec {
    /// A design.
    Design(DesignSettings),
    /// A training.
    Training(TrainingSettings),
}

impl JobSpec {
    /// The kind.
    pub fn kind(&self) -> JobKind {
        match self {
            Self::Design(_) => JobKind::Design,
            Self::Training(_) => JobKind::Training,
        }
    }
}

/// What a succeeded job produced, as library values.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(tag = "kind", rename_all = "snake_case")]
pub enum JobOutput {
    /// The optimal design.
    Design(DesignResult),
    /// The classifier a training stored, and its assessment.
    Training(TrainingOutput),
}

impl JobOutput {
    /// The kind of job that produces it.
    pub fn kind(&self) -> JobKind {
        match self {
            Self::Design(_) => JobKind::Design,
            Self::Training(_) => JobKind::Training,
        }
    }
}

/// What a training produced: the classifier it stored (in `classifiers/`, where it may be
/// deleted later) and what its job keeps showing of it.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct TrainingOutput {
    /// The classifier.
    pub classifier_id: Uuid,
    /// Principal components kept.
    pub components: usize,
    /// Scenario ids in class order (the assessment's rows and columns).
    pub classes: Vec<String>,
    /// The assessment on the independent test set.
    pub assessment: Assessment,
}

impl TrainingOutput {
    /// The output of the training that stored `c`.
    pub fn of(c: &StoredClassifier) -> Self {
        Self {
            classifier_id: c.id,
            components: c.classifier.pca.n_components,
            classes: c.class_ids(),
            assessment: c.classifier.assessment.clone(),
        }
    }
}

/// A job, as kept in memory and on disk.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct JobRecord {
    /// Id.
    pub id: Uuid,
    /// Case id.
    pub case: String,
    /// Status.
    pub status: JobStatus,
    /// Fraction done, 0..1.
    pub progress: f64,
    /// Submission time [ms since the epoch].
    pub created_ms: u64,
    /// Start time.
    pub started_ms: Option<u64>,
    /// End time.
    pub finished_ms: Option<u64>,
    /// The settings.
    pub spec: JobSpec,
    /// The result, when succeeded.
    pub output: Option<JobOutput>,
    /// The error, when failed.
    pub error: Option<JobError>,
    /// How many times another server took the job over after its server died (its lease ran
    /// out, on a shared store) and ran it again from its spec.
    #[serde(default, skip_serializing_if = "is_zero")]
    pub restarts: u32,
}

/// Whether a count is 0 (left out of records, events and views).
pub fn is_zero(n: &u32) -> bool {
    *n == 0
}

impl JobRecord {
    /// The kind.
    pub fn kind(&self) -> JobKind {
        self.spec.kind()
    }

    /// Its state as an event of its stream.
    pub fn event(&self) -> JobEvent {
        JobEvent {
            id: self.id,
            kind: self.kind(),
            status: self.status,
            progress: self.progress,
            error: self.error.clone(),
            restarts: self.restarts,
        }
    }
}

/// Checks what a record file holds against its name: the id, the progress, an output of the
/// job's kind.
pub(super) fn check_record(
    stem: &str,
    id: Uuid,
    progress: f64,
    kind: JobKind,
    output: Option<JobKind>,
) -> Result<(), String> {
    if id.to_string() != stem {
        return Err(format!("record id {id} does not match its file name"));
    }
    if !(0.0..=1.0).contains(&progress) {
        return Err(format!("progress {progress} outside [0, 1]"));
    }
    if output.is_some_and(|o| o != kind) {
        return Err("output kind differs from the job kind".into());
    }
    Ok(())
}

/// One server-sent event of `GET /jobs/{id}/events`.
#[derive(Debug, Clone, PartialEq, Serialize, ToSchema)]
pub struct JobEvent {
    /// Job id.
    pub id: Uuid,
    /// Kind.
    pub kind: JobKind,
    /// Status (the last event of a stream has a terminal status).
    pub status: JobStatus,
    /// Fraction done, 0..1.
    #[schema(minimum = 0, maximum = 1)]
    pub progress: f64,
    /// The error, when failed.
    pub error: Option<JobError>,
    /// How many times the job was restarted on another server after its server died (left
    /// out while 0): an event whose `restarts` grew announces a restart, the job running again
    /// from its spec (a training reuses the Monte Carlo shards already computed).
    #[serde(skip_serializing_if = "is_zero")]
    #[schema(minimum = 1)]
    pub restarts: u32,
}
