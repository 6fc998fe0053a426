//! Replicas on one PostgreSQL store stay in step: every change of a case, a classifier or the
//! active choice is announced by the database (LISTEN/NOTIFY) and re-read here, so a classifier
//! trained on one replica answers `/diagnose` on every other within a notification's latency;
//! every [`RESYNC`] (and after a lost connection) everything is compared again, in case a
//! notification was missed. `/diagnose` answers from memory all along, whether or not the
//! database is reachable. The data directory has one server, which follows nothing.

use std::sync::Arc;
use std::time::Duration;

use super::cases::Cases;
use super::classifiers::Classifiers;
use super::store::{Collection, Event, Store};

/// The period of the fallback re-read.
pub const RESYNC: Duration = Duration::from_secs(5);

/// Follows `store`'s changes into `cases` and `classifiers` (for as long as they live); whether
/// the store is shared (else nothing is followed).
pub fn follow(store: &Store, cases: &Arc<Cases>, classifiers: &Arc<Classifiers>) -> bool {
    let cases = Arc::downgrade(cases);
    let classifiers = Arc::downgrade(classifiers);
    store.follow(
        RESYNC,
        Box::new(move |event| {
            let (Some(cases), Some(classifiers)) = (cases.upgrade(), classifiers.upgrade()) else {
                return false;
            };
            match event {
                Event::Changed(change) => match change.collection {
                    Collection::Cases => cases.refresh(&change.name),
                    Collection::Classifiers => classifiers.refresh(&change.name, &cases),
                    Collection::Active => classifiers.refresh_active(&cases),
                    // job records are the business of the replica that runs the job
                    Collection::Jobs => {}
                },
                Event::Resync => {
                    cases.refresh_all();
                    classifiers.refresh_all(&cases);
                }
            }
            true
        }),
    )
}
