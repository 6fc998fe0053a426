//! What each kind of job computes. A job is data ([`JobSpec`], persisted with its record) and
//! [`JobSpec::run`] computes it with what the server shares ([`JobContext`]), as a background
//! job of a worker queue does: the handler only validates and submits.

use std::sync::Arc;

use uuid::Uuid;

use super::record::{JobOutput, JobRecord, JobSpec, TrainingOutput};
use super::runner::{Runner, WorkError};
use super::shards::ShardWork;
use crate::service::cases::Cases;
use crate::service::classifiers::{Classifiers, StoredClassifier};
use crate::service::clock;
use afdi_core::design::optimize::{DesignError, optimize};
use afdi_core::diagnosis::training::{TrainingError, train, train_on};
use afdi_core::model::Plant;
use afdi_core::progress::Progress;

/// What jobs use while they run: the cases and the classifier registry (where a training
/// stores its classifier).
pub struct JobContext {
    /// The cases.
    pub cases: Arc<Cases>,
    /// Trained classifiers.
    pub classifiers: Arc<Classifiers>,
    /// Where a training's Monte Carlo is split between replicas (a shared store); `None`: it
    /// runs in this process.
    pub shards: Option<Arc<ShardWork>>,
}

impl std::fmt::Debug for JobContext {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("JobContext")
            .field("cases", &self.cases.ids())
            .finish_non_exhaustive()
    }
}

impl JobContext {
    /// The case of this id.
    pub fn plant(&self, case: &str) -> Option<Arc<dyn Plant>> {
        self.cases.plant(case)
    }
}

impl JobSpec {
    /// Computes the job `id` of case `plant` (blocking: on a job thread), reporting to and
    /// polling `progress`. A training stores its classifier, linked to `id`, and makes it the
    /// case's active one when the case has none or its settings say `activate`.
    ///
    /// # Errors
    /// [`WorkError`]: cancelled, failed, or the classifier could not be written.
    pub fn run(
        &self,
        id: Uuid,
        plant: &Arc<dyn Plant>,
        ctx: &JobContext,
        progress: &dyn Progress,
    ) -> Result<JobOutput, WorkError> {
        // the plant with the job's tests (the case itself for one test)
        let tests = match self {
            Self::Design(s) => &s.tests,
            Self::Training(s) => &s.tests,
        };
        let plant = &tests
            .apply(plant.clone())
            .map_err(|e| WorkError::Failed(e.to_string()))?;
        match self {
            Self::Design(settings) => match optimize(plant.as_ref(), &settings.options(), progress)
            {
                Ok(r) => Ok(JobOutput::Design(r)),
                Err(DesignError::Cancelled) => Err(WorkError::Cancelled),
                Err(e) => Err(WorkError::Failed(e.to_string())),
            },
            Self::Training(settings) => {
                let design = settings
                    .design_vector(plant.spec())
                    .map_err(|e| WorkError::Failed(e.to_string()))?;
                let options = settings.options();
                let trained = match &ctx.shards {
                    None => train(plant.as_ref(), &design, &options, progress),
                    Some(shards) => {
                        let job = id.to_string();
                        let sets = shards
                            .simulate(&job, plant.as_ref(), &options, progress)
                            .inspect_err(|_| shards.finished(&job, false))?;
                        train_on(plant.as_ref(), &design, &options, sets, progress)
                    }
                };
                let classifier = trained.map_err(|e| {
                    if let Some(shards) = &ctx.shards {
                        shards.finished(&id.to_string(), false);
                    }
                    match e {
                        TrainingError::Cancelled => WorkError::Cancelled,
                        e => WorkError::Failed(e.to_string()),
                    }
                })?;
                let case = plant.spec().id.clone();
                let stored = StoredClassifier {
                    id: Uuid::new_v4(),
                    definition_hash: ctx
                        .cases
                        .get(&case)
                        .and_then(|c| c.hash().map(String::from)),
                    case,
                    created_ms: clock::now_ms(),
                    job_id: Some(id),
                    classifier,
                    class_keys: Default::default(),
                };
                let (stored, _activated) = ctx
                    .classifiers
                    .add(stored, settings.activate)
                    .map_err(|e| WorkError::Storage(e.to_string()))?;
                if let Some(shards) = &ctx.shards {
                    shards.finished(&id.to_string(), true);
                }
                Ok(JobOutput::Training(TrainingOutput::of(&stored)))
            }
        }
    }

    /// The output of job `id` if it was stored before the server stopped it (a training whose
    /// classifier was written just before a crash).
    pub fn recover(&self, id: Uuid, ctx: &JobContext) -> Option<JobOutput> {
        match self {
            Self::Design(_) => None,
            Self::Training(_) => {
                let c = ctx.classifiers.by_job(id)?;
                Some(JobOutput::Training(TrainingOutput::of(&c)))
            }
        }
    }

    /// The classifier a recovered job's `output` should make active: a training's that asked
    /// for it (a crash may have come before `active.json` was written; a case left without an
    /// active classifier gets its newest one at load anyway).
    pub fn activates(&self, output: &JobOutput) -> Option<Uuid> {
        match (self, output) {
            (Self::Training(settings), JobOutput::Training(t)) if settings.activate => {
                Some(t.classifier_id)
            }
            _ => None,
        }
    }
}

impl Runner for JobContext {
    fn run(&self, record: &JobRecord, progress: &dyn Progress) -> Result<JobOutput, WorkError> {
        let plant = self
            .plant(&record.case)
            .ok_or_else(|| WorkError::Failed(format!("unknown case {:?}", record.case)))?;
        record.spec.run(record.id, &plant, self, progress)
    }
}
