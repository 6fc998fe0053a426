//! The trained classifiers, in memory and in `classifiers/<id>.json`, and the active one of each
//! case in `active.json`.
//!
//! Invariant: a case has an active classifier exactly when it has at least one classifier.
//! Which one is the operator's choice: a succeeded training makes its classifier active only
//! when its case has none or when the training asked for it ([`Classifiers::add`]), and
//! [`Classifiers::set_active`] promotes any classifier of the case. Deleting the active one hands
//! the role to the newest remaining classifier of the case. `active.json` only chooses among
//! several; when it is missing, corrupt or names a classifier that is gone, the newest classifier
//! of the case is active.
//!
//! Readers (`/diagnose`) take the read lock only to clone an `Arc` out; no lock is held while
//! computing or writing files.

use std::collections::{BTreeMap, HashMap};
use std::sync::{Arc, RwLock, RwLockReadGuard, RwLockWriteGuard};

use serde::{Deserialize, Serialize};
use uuid::Uuid;

use super::cases::{Case, Cases};
use super::class_keys::{ClassKeys, Derived};
use super::store::{Collection, Store, StoreError, Stored};
use afdi_core::diagnosis::classifier::Classifier;

/// A classifier with its identity, as stored.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct StoredClassifier {
    /// Id.
    pub id: Uuid,
    /// Case id.
    pub case: String,
    /// Creation time [ms since the epoch].
    pub created_ms: u64,
    /// The training job that produced it.
    pub job_id: Option<Uuid>,
    /// For a user case: the hash of the definition it was trained on (a classifier whose hash
    /// differs from its case's is not loaded). Absent for built-in cases.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub definition_hash: Option<String>,
    /// The classifier.
    pub classifier: Classifier,
    /// Its class ids as JSON keys, made on the first `/diagnose` answer (not stored).
    #[serde(skip)]
    pub class_keys: Derived<Option<ClassKeys>>,
}

impl StoredClassifier {
    /// The class ids as JSON keys (see [`ClassKeys`]); `None` if they could not be written.
    pub fn class_keys(&self) -> Option<&ClassKeys> {
        self.class_keys
            .get_or_init(|| {
                let ids: Vec<&str> = self
                    .classifier
                    .classes
                    .iter()
                    .map(|c| c.id.as_str())
                    .collect();
                ClassKeys::new(&ids).ok()
            })
            .as_ref()
    }

    /// Scenario ids in class order.
    pub fn class_ids(&self) -> Vec<String> {
        self.classifier
            .classes
            .iter()
            .map(|c| c.id.clone())
            .collect()
    }

    fn check(&self, stem: &str, case: Option<&Case>) -> Result<(), String> {
        if self.id.to_string() != stem {
            return Err(format!("id {} does not match its file name", self.id));
        }
        if self.classifier.case != self.case {
            return Err(format!(
                "classifier case {:?} differs from the record's {:?}",
                self.classifier.case, self.case
            ));
        }
        self.classifier.validate().map_err(|e| e.to_string())?;
        let Some(case) = case else {
            return Err(format!("unknown case {:?}", self.case));
        };
        if case.hash() != self.definition_hash.as_deref() {
            return Err(format!(
                "trained on another definition of case {:?} (hash {:?}, the case's {:?})",
                self.case,
                self.definition_hash,
                case.hash()
            ));
        }
        let spec = case.plant.spec();
        let outputs: Vec<&str> = spec.outputs.iter().map(|o| o.name.as_str()).collect();
        let layout = &self.classifier.layout;
        // a classifier of several tests has their samples (each test's checked by the
        // classifier's own validation); one of one test, the case's
        let samples_fit = if layout.tests.is_empty() {
            layout.samples == spec.test.samples()
        } else {
            layout.tests.len() <= afdi_core::model::multi_test::MAX_TESTS
        };
        if !samples_fit
            || layout
                .outputs
                .iter()
                .map(String::as_str)
                .ne(outputs.iter().copied())
        {
            return Err("its measurement layout differs from the case's".into());
        }
        let scenarios = spec.scenarios.iter().map(|s| s.id.as_str());
        if self
            .classifier
            .classes
            .iter()
            .map(|c| c.id.as_str())
            .ne(scenarios)
        {
            return Err("its classes differ from the case's scenarios".into());
        }
        Ok(())
    }
}

impl Stored for StoredClassifier {
    const COLLECTION: Collection = Collection::Classifiers;
    const VERSION: u32 = 1;
    type Read = Self;
    fn decode(_version: u32, payload: &str) -> Result<Self, serde_json::Error> {
        serde_json::from_str(payload)
    }
}

#[derive(Debug, Default, Serialize, Deserialize)]
struct ActiveFile {
    /// Case id → classifier id.
    active: BTreeMap<String, Uuid>,
}

impl Stored for ActiveFile {
    const COLLECTION: Collection = Collection::Active;
    const VERSION: u32 = 1;
    type Read = Self;
    fn decode(_version: u32, payload: &str) -> Result<Self, serde_json::Error> {
        serde_json::from_str(payload)
    }
}

#[derive(Default)]
struct Index {
    by_id: HashMap<Uuid, Arc<StoredClassifier>>,
    active: HashMap<String, Uuid>,
}

impl Index {
    fn newest_of(&self, case: &str) -> Option<Uuid> {
        self.by_id
            .values()
            .filter(|c| c.case == case)
            .max_by(|a, b| a.created_ms.cmp(&b.created_ms).then(a.id.cmp(&b.id)))
            .map(|c| c.id)
    }

    fn active_file(&self) -> ActiveFile {
        ActiveFile {
            active: self.active.iter().map(|(k, v)| (k.clone(), *v)).collect(),
        }
    }
}

/// Why a classifier cannot be chosen.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum Lookup {
    /// No classifier with this id.
    UnknownId,
    /// The case has no classifier yet.
    NoClassifier,
}

/// Why a classifier cannot be made its case's active one.
#[derive(Debug, thiserror::Error)]
pub enum ActivateError {
    /// No classifier with this id.
    #[error("no classifier {0}")]
    UnknownId(Uuid),
    /// The classifier is of another case.
    #[error("classifier {id} is of case {case:?}")]
    OtherCase {
        /// The classifier.
        id: Uuid,
        /// Its case.
        case: String,
    },
    /// `active.json` could not be written (nothing changed then).
    #[error(transparent)]
    Storage(#[from] StoreError),
}

/// The classifier registry.
pub struct Classifiers {
    index: RwLock<Index>,
    store: Arc<Store>,
}

impl std::fmt::Debug for Classifiers {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Classifiers").finish_non_exhaustive()
    }
}

impl Classifiers {
    /// Loads every valid classifier of the store; bad files are logged and skipped.
    pub fn load(store: Arc<Store>, cases: &Cases) -> Self {
        let mut index = Index::default();
        for (stem, stored) in store.load_all::<StoredClassifier>().items {
            match stored.check(&stem, cases.get(&stored.case).as_deref()) {
                Ok(()) => {
                    index.by_id.insert(stored.id, Arc::new(stored));
                }
                Err(reason) => {
                    tracing::warn!(file = %stem, %reason, "skipping a classifier file");
                }
            }
        }
        let file = match store.read_one::<ActiveFile>("active") {
            Ok(f) => f.unwrap_or_default(),
            Err(e) => {
                tracing::warn!(error = %e, "ignoring the active-classifier file; the newest classifier of each case is active");
                ActiveFile::default()
            }
        };
        for (case, id) in file.active {
            if index.by_id.get(&id).is_some_and(|c| c.case == case) {
                index.active.insert(case, id);
            }
        }
        let cases_with_classifiers: Vec<String> =
            index.by_id.values().map(|c| c.case.clone()).collect();
        for case in cases_with_classifiers {
            if !index.active.contains_key(&case)
                && let Some(id) = index.newest_of(&case)
            {
                index.active.insert(case, id);
            }
        }
        Self {
            index: RwLock::new(index),
            store,
        }
    }

    fn read(&self) -> RwLockReadGuard<'_, Index> {
        self.index.read().unwrap_or_else(|p| p.into_inner())
    }

    fn write(&self) -> RwLockWriteGuard<'_, Index> {
        self.index.write().unwrap_or_else(|p| p.into_inner())
    }

    /// Number of classifiers.
    pub fn len(&self) -> usize {
        self.read().by_id.len()
    }

    /// Whether there are none.
    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }

    /// A classifier by id.
    pub fn get(&self, id: Uuid) -> Option<Arc<StoredClassifier>> {
        self.read().by_id.get(&id).cloned()
    }

    /// The classifier a training job produced.
    pub fn by_job(&self, job_id: Uuid) -> Option<Arc<StoredClassifier>> {
        self.read()
            .by_id
            .values()
            .find(|c| c.job_id == Some(job_id))
            .cloned()
    }

    /// The active classifier id of a case.
    pub fn active_id(&self, case: &str) -> Option<Uuid> {
        self.read().active.get(case).copied()
    }

    /// The classifier `id`, or else the active one of `case`.
    ///
    /// # Errors
    /// [`Lookup`] when there is none.
    pub fn resolve(&self, case: &str, id: Option<Uuid>) -> Result<Arc<StoredClassifier>, Lookup> {
        let index = self.read();
        let id = match id {
            Some(id) => id,
            None => *index.active.get(case).ok_or(Lookup::NoClassifier)?,
        };
        index.by_id.get(&id).cloned().ok_or(Lookup::UnknownId)
    }

    /// Every classifier, newest first.
    pub fn list(&self) -> Vec<Arc<StoredClassifier>> {
        let mut v: Vec<_> = self.read().by_id.values().cloned().collect();
        v.sort_by(|a, b| b.created_ms.cmp(&a.created_ms).then(b.id.cmp(&a.id)));
        v
    }

    fn write_active(&self) -> Result<(), StoreError> {
        self.store
            .write_latest("active", || Some(self.read().active_file()))
    }

    /// Writes a new classifier (blocking) and makes it its case's active one when `activate`
    /// is set or the case has none; returns it and whether it became active. The classifier
    /// and the new active choice are written together: in one transaction in PostgreSQL, the
    /// classifier first in the data directory.
    ///
    /// # Errors
    /// [`StoreError`] when they cannot be written (nothing changes in memory then; in the data
    /// directory a classifier file written before a failed `active.json` is loaded at the next
    /// start, and its case's active one stays what `active.json` last recorded).
    pub fn add(
        &self,
        stored: StoredClassifier,
        activate: bool,
    ) -> Result<(Arc<StoredClassifier>, bool), StoreError> {
        let stored = Arc::new(stored);
        let mut activated = false;
        self.store.write_batch(|batch| {
            batch.write(&stored.id.to_string(), stored.as_ref())?;
            let mut file = self.read().active_file();
            activated = activate || !file.active.contains_key(&stored.case);
            if activated {
                file.active.insert(stored.case.clone(), stored.id);
                batch.write("active", &file)?;
            }
            Ok(())
        })?;
        {
            let mut index = self.write();
            index.by_id.insert(stored.id, stored.clone());
            if activated {
                index.active.insert(stored.case.clone(), stored.id);
            }
        }
        Ok((stored, activated))
    }

    /// Makes classifier `id` the active one of `case` (blocking: `active.json` is written
    /// before this returns); returns it.
    ///
    /// # Errors
    /// [`ActivateError`]: no such classifier, one of another case, or `active.json` could not
    /// be written (then the previous choice stands).
    pub fn set_active(&self, case: &str, id: Uuid) -> Result<Arc<StoredClassifier>, ActivateError> {
        let (chosen, previous) = {
            let mut index = self.write();
            let chosen = index
                .by_id
                .get(&id)
                .cloned()
                .ok_or(ActivateError::UnknownId(id))?;
            if chosen.case != case {
                return Err(ActivateError::OtherCase {
                    id,
                    case: chosen.case.clone(),
                });
            }
            let previous = index.active.insert(case.to_string(), id);
            if previous == Some(id) {
                return Ok(chosen);
            }
            (chosen, previous)
        };
        if let Err(e) = self.write_active() {
            // put the previous choice back, unless another change came in meanwhile
            let mut index = self.write();
            if index.active.get(case) == Some(&id)
                && let Some(p) = previous.filter(|p| index.by_id.contains_key(p))
            {
                index.active.insert(case.to_string(), p);
            }
            return Err(e.into());
        }
        tracing::info!(case, classifier = %id, "active classifier chosen");
        Ok(chosen)
    }

    /// Makes `id` the active classifier of its case (blocking; used when recovering a training
    /// interrupted after its classifier was written).
    pub fn activate(&self, id: Uuid) {
        {
            let mut index = self.write();
            let Some(case) = index.by_id.get(&id).map(|c| c.case.clone()) else {
                return;
            };
            index.active.insert(case, id);
        }
        if let Err(e) = self.write_active() {
            tracing::error!(error = %e, "cannot write the active-classifier file");
        }
    }

    /// Brings classifier `name` in memory in step with the store (another replica wrote or
    /// removed it). A new one becomes its case's active one only when the case has none (the
    /// active choice follows the `active` record, [`Self::refresh_active`]).
    pub fn refresh(&self, name: &str, cases: &Cases) {
        let Ok(id) = name.parse::<Uuid>() else {
            return;
        };
        match self.store.read_one::<StoredClassifier>(name) {
            Ok(Some(stored)) => {
                if self.get(id).is_some() {
                    return;
                }
                if let Err(reason) = stored.check(name, cases.get(&stored.case).as_deref()) {
                    tracing::warn!(classifier = name, %reason, "skipping a stored classifier");
                    return;
                }
                let mut index = self.write();
                if !index.active.contains_key(&stored.case) {
                    index.active.insert(stored.case.clone(), id);
                }
                tracing::info!(classifier = name, case = %stored.case, "classifier added by another server");
                index.by_id.insert(id, Arc::new(stored));
            }
            Ok(None) => {
                let mut index = self.write();
                if let Some(c) = index.by_id.remove(&id) {
                    if index.active.get(&c.case) == Some(&id) {
                        match index.newest_of(&c.case) {
                            Some(next) => index.active.insert(c.case.clone(), next),
                            None => index.active.remove(&c.case),
                        };
                    }
                    tracing::info!(classifier = name, "classifier removed by another server");
                }
            }
            Err(e) => tracing::warn!(classifier = name, error = %e, "cannot re-read a classifier"),
        }
    }

    /// Takes the active choice of every case from the store's `active` record (classifiers it
    /// names that are not loaded yet are read first); a case it names none of keeps its newest.
    pub fn refresh_active(&self, cases: &Cases) {
        let file = match self.store.read_one::<ActiveFile>("active") {
            Ok(f) => f.unwrap_or_default(),
            Err(e) => {
                tracing::warn!(error = %e, "cannot re-read the active classifiers");
                return;
            }
        };
        for id in file.active.values() {
            if self.get(*id).is_none() {
                self.refresh(&id.to_string(), cases);
            }
        }
        let mut index = self.write();
        let mut active = HashMap::new();
        for (case, id) in file.active {
            if index.by_id.get(&id).is_some_and(|c| c.case == case) {
                active.insert(case, id);
            }
        }
        let cases_with_classifiers: Vec<String> =
            index.by_id.values().map(|c| c.case.clone()).collect();
        for case in cases_with_classifiers {
            if !active.contains_key(&case)
                && let Some(id) = index.newest_of(&case)
            {
                active.insert(case, id);
            }
        }
        index.active = active;
    }

    /// [`Self::refresh`] of every classifier stored or known here, then
    /// [`Self::refresh_active`].
    pub fn refresh_all(&self, cases: &Cases) {
        match self.store.names(Collection::Classifiers) {
            Ok(stored) => {
                let known: Vec<String> = self.read().by_id.keys().map(Uuid::to_string).collect();
                for name in stored.iter().filter(|s| !known.contains(s)) {
                    self.refresh(name, cases);
                }
                for name in known.iter().filter(|k| !stored.contains(k)) {
                    self.refresh(name, cases);
                }
            }
            Err(e) => tracing::warn!(error = %e, "cannot list the stored classifiers"),
        }
        self.refresh_active(cases);
    }

    /// Removes a classifier (blocking): its file first, so that an acknowledged deletion
    /// survives a crash, then the active role passes to the newest remaining one.
    ///
    /// # Errors
    /// [`StoreError`] when the file cannot be removed (nothing changes then).
    pub fn remove(&self, id: Uuid) -> Result<Option<Arc<StoredClassifier>>, StoreError> {
        if self.get(id).is_none() {
            return Ok(None);
        }
        self.store
            .remove(Collection::Classifiers, &id.to_string())?;
        let removed = {
            let mut index = self.write();
            let removed = index.by_id.remove(&id);
            if let Some(c) = &removed
                && index.active.get(&c.case) == Some(&id)
            {
                match index.newest_of(&c.case) {
                    Some(next) => index.active.insert(c.case.clone(), next),
                    None => index.active.remove(&c.case),
                };
            }
            removed
        };
        if let Err(e) = self.write_active() {
            tracing::error!(error = %e, "cannot write the active-classifier file");
        }
        Ok(removed)
    }
}
