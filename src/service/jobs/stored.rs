//! How job records are stored: store version 2 (outputs as library values) is written, and
//! version 1 (outputs as the API's views of the time, [`super::record_v1`]) is still read.

use super::record::{JobOutput, JobRecord, check_record};
use super::record_v1::RecordV1;
use crate::service::store::{Collection, Stored};
use afdi_core::model::Plant;

impl Stored for JobRecord {
    const COLLECTION: Collection = Collection::Jobs;
    /// 2: outputs are library values. 1: outputs were the API's views.
    const VERSION: u32 = 2;
    const OLDEST_VERSION: u32 = 1;
    type Read = ReadRecord;

    fn decode(version: u32, payload: &str) -> Result<ReadRecord, serde_json::Error> {
        match version {
            1 => serde_json::from_str(payload).map(ReadRecord::V1),
            _ => serde_json::from_str(payload).map(ReadRecord::Current),
        }
    }
}

/// A job record as read from its file.
#[derive(Debug, Clone, PartialEq)]
pub enum ReadRecord {
    /// Written by this version.
    Current(JobRecord),
    /// Written by version 1; its design output needs its case's inputs to become a design
    /// result.
    V1(RecordV1),
}

impl ReadRecord {
    /// The case id.
    pub fn case(&self) -> &str {
        match self {
            Self::Current(r) => &r.case,
            Self::V1(r) => &r.case,
        }
    }

    /// Checks it against its file name (its id, progress and output kind).
    ///
    /// # Errors
    /// What is inconsistent.
    pub fn check(&self, stem: &str) -> Result<(), String> {
        match self {
            Self::Current(r) => check_record(
                stem,
                r.id,
                r.progress,
                r.kind(),
                r.output.as_ref().map(JobOutput::kind),
            ),
            Self::V1(r) => r.check(stem),
        }
    }

    /// The record in this version's form; `plant` is its case.
    ///
    /// # Errors
    /// When a version-1 output does not fit the case.
    pub fn into_current(self, plant: &dyn Plant) -> Result<JobRecord, String> {
        match self {
            Self::Current(r) => Ok(r),
            Self::V1(r) => r.upgrade(plant),
        }
    }
}
