//! The case catalogue: the built-in plants and the plants users define as data
//! (`POST /cases`). A user case is compiled once when it arrives (or at start) and kept with its
//! definition as posted, the definition's hash and its model report; it is persisted as
//! `cases/<id>.json` like any stored kind. Definitions are immutable: a case id names one
//! definition for as long as the case exists.

use std::collections::HashMap;
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::{Arc, RwLock, RwLockReadGuard, RwLockWriteGuard};

use serde::{Deserialize, Serialize};
use sha2::{Digest, Sha256};

use super::clock;
use super::store::{Collection, Store, StoreError, Stored};
use afdi_core::model::user::UserPlant;
use afdi_core::model::user::definition::ModelDefinition;
use afdi_core::model::{Plant, cases};
use afdi_core::report::ModelReport;

/// Where a case comes from.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Source {
    /// Compiled into afdi (the paper's plants).
    Builtin,
    /// Defined as data by a user.
    User,
}

/// A user case as stored: the definition as posted, its hash and its report.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct StoredCase {
    /// The definition as posted.
    pub definition: ModelDefinition,
    /// [`definition_hash`] of it.
    pub hash: String,
    /// The model report at its nominal design.
    pub report: ModelReport,
    /// When it was posted \[ms since the epoch\].
    pub created_ms: u64,
}

impl Stored for StoredCase {
    const COLLECTION: Collection = Collection::Cases;
    const VERSION: u32 = 1;
    type Read = Self;
    fn decode(_version: u32, payload: &str) -> Result<Self, serde_json::Error> {
        serde_json::from_str(payload)
    }
}

/// A case of the catalogue.
#[derive(Clone)]
pub struct Case {
    /// The plant.
    pub plant: Arc<dyn Plant>,
    /// Built-in or user-defined.
    pub source: Source,
    /// For a user case: its definition, hash and report.
    pub user: Option<StoredCase>,
}

impl std::fmt::Debug for Case {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Case")
            .field("id", &self.plant.spec().id)
            .field("source", &self.source)
            .finish_non_exhaustive()
    }
}

impl Case {
    /// The definition hash a classifier of this case must carry (`None` for a built-in case).
    pub fn hash(&self) -> Option<&str> {
        self.user.as_ref().map(|u| u.hash.as_str())
    }
}

/// The hash of a definition: SHA-256 of its JSON serialisation (members in a fixed order,
/// maps sorted), as `sha256:<hex>`.
pub fn definition_hash(definition: &ModelDefinition) -> String {
    let bytes = serde_json::to_vec(definition).unwrap_or_default();
    let digest = Sha256::digest(&bytes);
    let hex: String = digest.iter().map(|b| format!("{b:02x}")).collect();
    format!("sha256:{hex}")
}

/// What adding a user case did.
#[derive(Debug, Clone)]
pub enum Added {
    /// A new case.
    Created(Arc<Case>),
    /// The identical definition was already there.
    Unchanged(Arc<Case>),
}

/// Why a case cannot be added or removed.
#[derive(Debug, thiserror::Error)]
pub enum CaseError {
    /// The id is a built-in case's.
    #[error("{0:?} is a built-in case")]
    Builtin(String),
    /// Another definition has this id (definitions are immutable: give a new version a new id).
    #[error(
        "case {0:?} exists with another definition; definitions are immutable, so give the new version a new id"
    )]
    Conflict(String),
    /// The store failed.
    #[error(transparent)]
    Store(#[from] StoreError),
}

#[derive(Default)]
struct Index {
    /// Built-in cases first (in `cases::all()` order), then user cases by creation.
    order: Vec<String>,
    by_id: HashMap<String, Arc<Case>>,
}

impl Index {
    fn insert(&mut self, case: Case) -> Arc<Case> {
        let id = case.plant.spec().id.clone();
        let case = Arc::new(case);
        if self.by_id.insert(id.clone(), case.clone()).is_none() {
            self.order.push(id);
        }
        case
    }
}

/// The catalogue, shared by the handlers and the jobs.
pub struct Cases {
    index: RwLock<Index>,
    /// Incremented by every change (the OpenAPI document follows the cases).
    version: AtomicU64,
    store: Arc<Store>,
}

impl std::fmt::Debug for Cases {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Cases")
            .field("ids", &self.read().order)
            .finish()
    }
}

impl Cases {
    /// The built-in cases and the user cases stored in `store`. A user case file that does not
    /// parse, whose hash does not match its definition, that no longer compiles, or whose id
    /// is a built-in one is logged and skipped.
    pub fn load(store: Arc<Store>) -> Self {
        let mut index = Index::default();
        for plant in cases::all() {
            index.insert(Case {
                plant,
                source: Source::Builtin,
                user: None,
            });
        }
        let mut stored: Vec<(String, StoredCase)> = store.load_all::<StoredCase>().items;
        stored.sort_by(|a, b| (a.1.created_ms, &a.0).cmp(&(b.1.created_ms, &b.0)));
        for (stem, s) in stored {
            match check(&stem, &s) {
                Ok(plant) if !index.by_id.contains_key(&stem) => {
                    index.insert(Case {
                        plant,
                        source: Source::User,
                        user: Some(s),
                    });
                }
                Ok(_) => tracing::warn!(file = %stem, "skipping a case file: the id is taken"),
                Err(reason) => tracing::warn!(file = %stem, %reason, "skipping a case file"),
            }
        }
        Self {
            index: RwLock::new(index),
            version: AtomicU64::new(0),
            store,
        }
    }

    fn read(&self) -> RwLockReadGuard<'_, Index> {
        self.index.read().unwrap_or_else(|p| p.into_inner())
    }

    fn write(&self) -> RwLockWriteGuard<'_, Index> {
        self.index.write().unwrap_or_else(|p| p.into_inner())
    }

    /// A case by id.
    pub fn get(&self, id: &str) -> Option<Arc<Case>> {
        self.read().by_id.get(id).cloned()
    }

    /// A case's plant by id.
    pub fn plant(&self, id: &str) -> Option<Arc<dyn Plant>> {
        self.get(id).map(|c| c.plant.clone())
    }

    /// Every case: built-in first, then user cases by creation.
    pub fn list(&self) -> Vec<Arc<Case>> {
        let index = self.read();
        index
            .order
            .iter()
            .filter_map(|id| index.by_id.get(id).cloned())
            .collect()
    }

    /// Every case's plant, in [`Self::list`] order.
    pub fn plants(&self) -> Vec<Arc<dyn Plant>> {
        self.list().into_iter().map(|c| c.plant.clone()).collect()
    }

    /// Every case id, in [`Self::list`] order.
    pub fn ids(&self) -> Vec<String> {
        self.read().order.clone()
    }

    /// A number that changes whenever a case is added or removed.
    pub fn version(&self) -> u64 {
        self.version.load(Ordering::Acquire)
    }

    /// Adds a compiled user case (blocking: it writes its file first).
    ///
    /// # Errors
    /// [`CaseError::Builtin`] for a built-in id, [`CaseError::Conflict`] for an id with another
    /// definition, [`CaseError::Store`] when the file cannot be written.
    pub fn add(
        &self,
        plant: UserPlant,
        definition: ModelDefinition,
        report: ModelReport,
    ) -> Result<Added, CaseError> {
        let id = definition.id.clone();
        let hash = definition_hash(&definition);
        let mut index = self.write();
        if let Some(existing) = index.by_id.get(&id) {
            return match existing.hash() {
                None => Err(CaseError::Builtin(id)),
                Some(h) if h == hash => Ok(Added::Unchanged(existing.clone())),
                Some(_) => Err(CaseError::Conflict(id)),
            };
        }
        let stored = StoredCase {
            definition,
            hash,
            report,
            created_ms: clock::now_ms(),
        };
        self.store.write(&id, &stored)?;
        let case = index.insert(Case {
            plant: Arc::new(plant),
            source: Source::User,
            user: Some(stored),
        });
        self.version.fetch_add(1, Ordering::AcqRel);
        Ok(Added::Created(case))
    }

    /// Removes a user case and its file (blocking); `None` when there is no such case.
    ///
    /// # Errors
    /// [`CaseError::Builtin`] for a built-in case, [`CaseError::Store`] when the file cannot
    /// be removed.
    pub fn remove(&self, id: &str) -> Result<Option<Arc<Case>>, CaseError> {
        let mut index = self.write();
        match index.by_id.get(id) {
            None => return Ok(None),
            Some(c) if c.source == Source::Builtin => return Err(CaseError::Builtin(id.into())),
            Some(_) => {}
        }
        self.store.remove(Collection::Cases, id)?;
        let removed = index.by_id.remove(id);
        index.order.retain(|o| o != id);
        self.version.fetch_add(1, Ordering::AcqRel);
        Ok(removed)
    }
}

impl Cases {
    /// Brings user case `id` in memory in step with the store (another replica added or removed
    /// it): loads it when it is stored and unknown here, forgets it when it is gone.
    pub fn refresh(&self, id: &str) {
        if cases::builtin(id).is_some() {
            return;
        }
        match self.store.read_one::<StoredCase>(id) {
            Ok(Some(stored)) => {
                if self.get(id).is_some() {
                    return;
                }
                match check(id, &stored) {
                    Ok(plant) => {
                        let mut index = self.write();
                        if !index.by_id.contains_key(id) {
                            index.insert(Case {
                                plant,
                                source: Source::User,
                                user: Some(stored),
                            });
                            self.version.fetch_add(1, Ordering::AcqRel);
                            tracing::info!(case = id, "user case added by another server");
                        }
                    }
                    Err(reason) => tracing::warn!(case = id, %reason, "skipping a stored case"),
                }
            }
            Ok(None) => {
                let mut index = self.write();
                if index
                    .by_id
                    .get(id)
                    .is_some_and(|c| c.source == Source::User)
                {
                    index.by_id.remove(id);
                    index.order.retain(|o| o != id);
                    self.version.fetch_add(1, Ordering::AcqRel);
                    tracing::info!(case = id, "user case removed by another server");
                }
            }
            Err(e) => tracing::warn!(case = id, error = %e, "cannot re-read a case"),
        }
    }

    /// [`Self::refresh`] of every user case stored or known here.
    pub fn refresh_all(&self) {
        let stored = match self.store.names(Collection::Cases) {
            Ok(names) => names,
            Err(e) => {
                tracing::warn!(error = %e, "cannot list the stored cases");
                return;
            }
        };
        let known: Vec<String> = self
            .list()
            .iter()
            .filter(|c| c.source == Source::User)
            .map(|c| c.plant.spec().id.clone())
            .collect();
        for id in stored.iter().filter(|s| !known.contains(s)) {
            self.refresh(id);
        }
        for id in known.iter().filter(|k| !stored.contains(k)) {
            self.refresh(id);
        }
    }
}

/// A stored case that is consistent: named by its id, hashed as stored, compiling.
fn check(stem: &str, s: &StoredCase) -> Result<Arc<dyn Plant>, String> {
    if s.definition.id != stem {
        return Err(format!(
            "id {:?} does not match its file name",
            s.definition.id
        ));
    }
    if definition_hash(&s.definition) != s.hash {
        return Err("the definition does not match its hash".into());
    }
    if cases::builtin(stem).is_some() {
        return Err(format!("{stem:?} is a built-in case"));
    }
    let plant = UserPlant::new(s.definition.clone()).map_err(|e| e.to_string())?;
    Ok(Arc::new(plant))
}

#[cfg(test)]
mod tests {
    use super::*;
    use afdi_core::report::model_report;

    fn definition() -> ModelDefinition {
        serde_json::from_str(include_str!("../../examples/three-tank.json")).expect("parses")
    }

    fn add(cases: &Cases, d: ModelDefinition) -> Result<Added, CaseError> {
        let plant = UserPlant::new(d.clone()).expect("compiles");
        let report = model_report(&plant).expect("report");
        cases.add(plant, d, report)
    }

    #[test]
    fn user_cases_are_immutable_persisted_and_reloaded() {
        let dir = tempfile::tempdir().expect("dir");
        let store = Arc::new(Store::open(dir.path()).expect("store"));
        let cases = Cases::load(store.clone());
        let builtins = cases.ids().len();
        let v0 = cases.version();
        assert!(matches!(add(&cases, definition()), Ok(Added::Created(_))));
        assert!(cases.version() > v0);
        assert!(matches!(add(&cases, definition()), Ok(Added::Unchanged(_))));
        let mut other = definition();
        other.title = "another".into();
        assert!(matches!(add(&cases, other), Err(CaseError::Conflict(_))));
        let mut builtin = definition();
        builtin.id = "three-tank".into();
        assert!(matches!(add(&cases, builtin), Err(CaseError::Builtin(_))));
        drop(cases);
        drop(store);

        let store = Arc::new(Store::open(dir.path()).expect("store"));
        let cases = Cases::load(store);
        assert_eq!(cases.ids().len(), builtins + 1);
        let case = cases.get("three-tank-user").expect("reloaded");
        assert_eq!(case.source, Source::User);
        assert_eq!(case.hash(), Some(definition_hash(&definition()).as_str()));
        assert!(matches!(
            cases.remove("three-tank"),
            Err(CaseError::Builtin(_))
        ));
        assert!(cases.remove("three-tank-user").expect("removed").is_some());
        assert!(cases.get("three-tank-user").is_none());
        assert!(cases.remove("three-tank-user").expect("no error").is_none());
    }

    #[test]
    fn a_tampered_case_file_is_skipped() {
        let dir = tempfile::tempdir().expect("dir");
        let store = Arc::new(Store::open(dir.path()).expect("store"));
        let d = definition();
        let plant = UserPlant::new(d.clone()).expect("compiles");
        let report = model_report(&plant).expect("report");
        let stored = StoredCase {
            hash: "sha256:0".into(),
            definition: d,
            report,
            created_ms: 1,
        };
        store.write("three-tank-user", &stored).expect("written");
        let cases = Cases::load(store);
        assert!(cases.get("three-tank-user").is_none());
    }

    #[test]
    fn a_corrupt_case_file_is_skipped_and_the_others_load() {
        let dir = tempfile::tempdir().expect("dir");
        let store = Arc::new(Store::open(dir.path()).expect("store"));
        let d = definition();
        let plant = UserPlant::new(d.clone()).expect("compiles");
        let stored = StoredCase {
            hash: definition_hash(&d),
            definition: d,
            report: model_report(&plant).expect("report"),
            created_ms: 1,
        };
        store.write("three-tank-user", &stored).expect("written");
        let broken = store
            .file_path(Collection::Cases, "broken")
            .expect("a data directory");
        std::fs::write(&broken, b"{\"hash\": \"sha256:").expect("written");
        let cases = Cases::load(store);
        assert!(cases.get("three-tank-user").is_some());
        assert!(cases.get("broken").is_none());
        assert!(broken.exists(), "a skipped file is left for the operator");
    }

    #[test]
    fn the_hash_is_stable_and_follows_the_definition() {
        let a = definition_hash(&definition());
        assert_eq!(a, definition_hash(&definition()));
        assert!(a.starts_with("sha256:") && a.len() == 7 + 64);
        let mut d = definition();
        d.outputs[0].noise_sd *= 2.0;
        assert_ne!(a, definition_hash(&d));
    }
}
