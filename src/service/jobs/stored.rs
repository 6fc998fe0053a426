//! How job records are stored: store version 1, the record as it is.

use super::record::{JobOutput, JobRecord, check_record};
use crate::service::store::{Collection, Stored};

impl Stored for JobRecord {
    const COLLECTION: Collection = Collection::Jobs;
    const VERSION: u32 = 1;
    type Read = Self;

    fn decode(_version: u32, payload: &str) -> Result<Self, serde_json::Error> {
        serde_json::from_str(payload)
    }
}

impl JobRecord {
    /// Checks a record read from a file against the file's name (see [`check_record`]).
    ///
    /// # Errors
    /// What is inconsistent.
    pub fn check(&self, stem: &str) -> Result<(), String> {
        check_record(
            stem,
            self.id,
            self.progress,
            self.kind(),
            self.output.as_ref().map(JobOutput::kind),
        )
    }
}
