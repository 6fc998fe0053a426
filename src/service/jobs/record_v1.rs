//! Version-1 job records, as servers before store version 2 wrote them: the same record, with
//! the output stored as the API's view of the time. These shapes are frozen (they describe
//! files on users' disks); [`RecordV1::upgrade`] turns them into today's records, from which the
//! routes make the same views again.

use std::collections::BTreeMap;

use serde::Deserialize;
use uuid::Uuid;

use super::record::{
    JobError, JobKind, JobOutput, JobRecord, JobSpec, JobStatus, TrainingOutput, check_record,
};
use afdi_core::design::constraints::{BoundSide, ConstraintMode, Margin};
use afdi_core::design::criteria::{Criterion, CriterionValue, PacPairs};
use afdi_core::design::information::InformationSummary;
use afdi_core::design::optimize::DesignResult;
use afdi_core::design::sensitivity::SensitivityMethod;
use afdi_core::diagnosis::assessment::{Assessment, RocCurve, RocPoint};
use afdi_core::model::{NamedValue, Plant};

/// A version-1 job record.
#[derive(Debug, Clone, PartialEq, Deserialize)]
pub struct RecordV1 {
    id: Uuid,
    /// Case id.
    pub case: String,
    status: JobStatus,
    progress: f64,
    created_ms: u64,
    started_ms: Option<u64>,
    finished_ms: Option<u64>,
    spec: JobSpec,
    output: Option<OutputV1>,
    error: Option<JobError>,
}

#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(tag = "kind", rename_all = "snake_case")]
enum OutputV1 {
    Design(DesignV1),
    Training(TrainingV1),
}

#[derive(Debug, Clone, PartialEq, Deserialize)]
struct DesignV1 {
    design: BTreeMap<String, f64>,
    criterion: Criterion,
    value: ValueV1,
    information: InformationV1,
    margins: Vec<MarginV1>,
    feasible: bool,
    constraint: ConstraintV1,
    prior_used: bool,
    evaluations: usize,
    seed: u64,
}

#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(tag = "status", rename_all = "snake_case")]
enum ValueV1 {
    Finite {
        value: f64,
        score: f64,
    },
    Singular {
        rank: usize,
        size: usize,
        reason: String,
    },
}

#[derive(Debug, Clone, PartialEq, Deserialize)]
struct InformationV1 {
    rank: usize,
    data_rank: usize,
    size: usize,
    prior_used: bool,
    eigenvalues: Vec<f64>,
    correlations: Option<Vec<Vec<f64>>>,
    /// Null when singular or not finite.
    condition_number: Option<f64>,
}

#[derive(Debug, Clone, Copy, PartialEq, Eq, Deserialize)]
#[serde(rename_all = "snake_case")]
enum SideV1 {
    Lower,
    Upper,
}

/// `satisfied` was derived from `margin` and `strict`, and is again.
#[derive(Debug, Clone, PartialEq, Deserialize)]
struct MarginV1 {
    state: String,
    side: SideV1,
    limit: f64,
    worst: f64,
    margin: f64,
    strict: bool,
}

#[derive(Debug, Clone, Copy, PartialEq, Eq, Deserialize)]
#[serde(rename_all = "snake_case")]
enum ConstraintV1 {
    Robust,
    Anticipated,
}

/// `classifier_url` was derived from the id, and is again.
#[derive(Debug, Clone, PartialEq, Deserialize)]
struct TrainingV1 {
    classifier_id: Uuid,
    components: usize,
    assessment: AssessmentV1,
}

#[derive(Debug, Clone, PartialEq, Deserialize)]
struct AssessmentV1 {
    classes: Vec<String>,
    k: usize,
    confusion: Vec<Vec<f64>>,
    counts: Vec<Vec<usize>>,
    ccr: Vec<f64>,
    accuracy: f64,
    roc: Vec<RocCurveV1>,
}

/// `fault` names the class (a scenario id, or `class_<j>` beyond the class list).
#[derive(Debug, Clone, PartialEq, Deserialize)]
struct RocCurveV1 {
    fault: String,
    points: Vec<RocPointV1>,
    auc: f64,
    auc_ccr: f64,
}

#[derive(Debug, Clone, Copy, PartialEq, Deserialize)]
struct RocPointV1 {
    threshold: f64,
    fpr: f64,
    tpr: f64,
    ccr: f64,
    false_alarm: f64,
}

impl RecordV1 {
    /// Checks it against its file name, as a current record is checked.
    ///
    /// # Errors
    /// What is inconsistent.
    pub fn check(&self, stem: &str) -> Result<(), String> {
        let output = self.output.as_ref().map(|o| match o {
            OutputV1::Design(_) => JobKind::Design,
            OutputV1::Training(_) => JobKind::Training,
        });
        check_record(stem, self.id, self.progress, self.spec.kind(), output)
    }

    /// Today's record of this one; `plant` is its case (whose inputs name the design's values
    /// and give their order and units).
    ///
    /// # Errors
    /// When the output does not fit the case or the job (an input it does not have, a class
    /// the assessment does not list).
    pub fn upgrade(self, plant: &dyn Plant) -> Result<JobRecord, String> {
        let output = match self.output {
            None => None,
            Some(OutputV1::Design(d)) => {
                let JobSpec::Design(settings) = &self.spec else {
                    return Err("output kind differs from the job kind".into());
                };
                let options = settings.options();
                Some(JobOutput::Design(d.upgrade(
                    plant,
                    &self.case,
                    options.pac_pairs,
                    options.sensitivity,
                )?))
            }
            Some(OutputV1::Training(t)) => Some(JobOutput::Training(t.upgrade()?)),
        };
        Ok(JobRecord {
            id: self.id,
            case: self.case,
            status: self.status,
            progress: self.progress,
            created_ms: self.created_ms,
            started_ms: self.started_ms,
            finished_ms: self.finished_ms,
            spec: self.spec,
            output,
            error: self.error,
            restarts: 0,
        })
    }
}

impl DesignV1 {
    fn upgrade(
        self,
        plant: &dyn Plant,
        case: &str,
        pac_pairs: PacPairs,
        sensitivity: SensitivityMethod,
    ) -> Result<DesignResult, String> {
        let spec = plant.spec();
        if let Some(name) = self
            .design
            .keys()
            .find(|n| spec.inputs.iter().all(|i| &i.name != *n))
        {
            return Err(format!("design input {name:?} is not an input of {case:?}"));
        }
        let design = spec
            .inputs
            .iter()
            .map(|i| {
                self.design
                    .get(&i.name)
                    .map(|&value| NamedValue {
                        name: i.name.clone(),
                        value,
                        unit: i.unit.clone(),
                    })
                    .ok_or_else(|| format!("design input {:?} is missing", i.name))
            })
            .collect::<Result<Vec<_>, _>>()?;
        let i = self.information;
        Ok(DesignResult {
            case: case.to_string(),
            criterion: self.criterion,
            design,
            value: match self.value {
                ValueV1::Finite { value, score } => CriterionValue::Finite { value, score },
                ValueV1::Singular { rank, size, reason } => {
                    CriterionValue::Singular { rank, size, reason }
                }
            },
            information: InformationSummary {
                rank: i.rank,
                data_rank: i.data_rank,
                size: i.size,
                prior_used: i.prior_used,
                eigenvalues: i.eigenvalues,
                correlations: i.correlations,
                condition_number: i.condition_number,
            },
            margins: self
                .margins
                .into_iter()
                .map(|m| Margin {
                    state: m.state,
                    side: match m.side {
                        SideV1::Lower => BoundSide::Lower,
                        SideV1::Upper => BoundSide::Upper,
                    },
                    limit: m.limit,
                    worst: m.worst,
                    margin: m.margin,
                    strict: m.strict,
                })
                .collect(),
            feasible: self.feasible,
            constraint: match self.constraint {
                ConstraintV1::Robust => ConstraintMode::Robust,
                ConstraintV1::Anticipated => ConstraintMode::Anticipated,
            },
            // version-1 records predate the monotone reduction: all corners
            robust_points: None,
            // nor did they record the input profile
            profiles: Vec::new(),
            prior_used: self.prior_used,
            // version-1 records predate the uncertain-only prior: theirs covered every element
            prior: None,
            pac_pairs,
            sensitivity,
            evaluations: self.evaluations,
            seed: self.seed,
            fault_data_information: None,
            rejected: None,
        })
    }
}

impl TrainingV1 {
    fn upgrade(self) -> Result<TrainingOutput, String> {
        let a = self.assessment;
        let classes = a.classes;
        let index = |name: &str| {
            classes
                .iter()
                .position(|c| c == name)
                .or_else(|| name.strip_prefix("class_")?.parse().ok())
                .ok_or_else(|| format!("the assessment names an unknown class {name:?}"))
        };
        let roc = a
            .roc
            .into_iter()
            .map(|c| {
                Ok(RocCurve {
                    fault: index(&c.fault)?,
                    points: c
                        .points
                        .into_iter()
                        .map(|p| RocPoint {
                            threshold: p.threshold,
                            fpr: p.fpr,
                            tpr: p.tpr,
                            ccr: p.ccr,
                            false_alarm: p.false_alarm,
                        })
                        .collect(),
                    auc: c.auc,
                    auc_ccr: c.auc_ccr,
                })
            })
            .collect::<Result<Vec<_>, String>>()?;
        Ok(TrainingOutput {
            classifier_id: self.classifier_id,
            components: self.components,
            classes,
            assessment: Assessment {
                monitoring: None,
                k: a.k,
                confusion: a.confusion,
                counts: a.counts,
                ccr: a.ccr,
                accuracy: a.accuracy,
                roc,
            },
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::service::dto::{AssessmentView, DesignResultView, TrainingResultView};
    use crate::service::jobs::stored::ReadRecord;
    use crate::service::store::Stored;
    use afdi_core::model::cases;

    /// The job records of the version-1 fixture (`tests/fixtures/store-v1`).
    fn fixture_records() -> Vec<(String, serde_json::Value)> {
        let dir = concat!(
            env!("CARGO_MANIFEST_DIR"),
            "/tests/fixtures/store-v1/data/jobs"
        );
        let mut files: Vec<_> = std::fs::read_dir(dir)
            .expect("fixture")
            .flatten()
            .map(|e| e.path())
            .collect();
        files.sort();
        files
            .into_iter()
            .map(|p| {
                let text = std::fs::read_to_string(&p).expect("read");
                let envelope: serde_json::Value = serde_json::from_str(&text).expect("json");
                assert_eq!(envelope["version"], 1);
                (text, envelope["payload"].clone())
            })
            .collect()
    }

    #[test]
    fn version_1_outputs_become_library_values_whose_views_are_the_stored_ones() {
        let plants = cases::all();
        let mut outputs = 0;
        for (text, payload) in fixture_records() {
            let raw = &text[text.find(r#""payload":"#).expect("payload") + 10..text.len() - 1];
            let Ok(ReadRecord::V1(v1)) = JobRecord::decode(1, raw) else {
                panic!("not read as version 1: {raw}");
            };
            let plant = plants
                .iter()
                .find(|p| p.spec().id == v1.case)
                .expect("a known case");
            let record = v1.upgrade(plant.as_ref()).expect("upgrade");
            let mut stored = payload["output"].clone();
            let view = match &record.output {
                None => {
                    assert!(stored.is_null());
                    continue;
                }
                Some(JobOutput::Design(d)) => serde_json::to_value(DesignResultView::from(d)),
                Some(JobOutput::Training(t)) => serde_json::to_value(TrainingResultView {
                    classifier_id: t.classifier_id,
                    classifier_url: format!("/classifiers/{}", t.classifier_id),
                    components: t.components,
                    assessment: AssessmentView::new(&t.assessment, &t.classes),
                }),
            }
            .expect("view");
            let object = stored.as_object_mut().expect("object");
            object.remove("kind");
            // members the views gained after version 1, as they read for version-1 outputs:
            // the only prior then was every element's; no data share, rejections or limits
            if let Some(used) = object
                .get("prior_used")
                .and_then(serde_json::Value::as_bool)
            {
                object.insert("prior".into(), (if used { "all" } else { "none" }).into());
                object.insert("fault_data_information".into(), serde_json::Value::Null);
                object.insert("rejected".into(), serde_json::Value::Null);
            }
            if let Some(a) = object
                .get_mut("assessment")
                .and_then(serde_json::Value::as_object_mut)
            {
                a.insert("limits".into(), serde_json::Value::Null);
            }
            assert_eq!(view, stored, "{}", record.id);
            outputs += 1;
        }
        assert_eq!(
            outputs, 7,
            "3 designs and 4 trainings of the fixture have outputs"
        );
    }
}
