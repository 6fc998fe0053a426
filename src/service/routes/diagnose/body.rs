//! The `/diagnose` answer written straight into its buffer: the bytes `serde_json` writes for a
//! [`DiagnoseResponse`], without building one.
//!
//! Building the view cloned every class id into two maps, and serialising it escaped each of
//! its 25 or so member names again for every request (about an eighth of the server's
//! instructions per request, issue 12). Here the member names are written as constant bytes,
//! and the class ids as the loaded classifier keeps them ([`ClassKeys`]: escaped by `serde_json`
//! and sorted once); the other values (the case, numbers, the classifier id) still go through
//! `serde_json`, so escaping, number formatting and `null` for a non-finite number are its own. A
//! test holds the bytes, with and without kept keys, to `serde_json::to_vec` of the view, built
//! as the handler used to build it.

use std::borrow::Cow;

use serde::Serialize;
use uuid::Uuid;

use crate::service::class_keys::{ClassKeys, map_order};
use afdi_core::diagnosis::classifier::Diagnosis;
use afdi_core::diagnosis::monitor::Monitor;

#[cfg(test)]
use super::DiagnoseResponse;

/// What the answer says: the classifier, the diagnosis, and the class ids.
pub(super) struct Answer<'a> {
    /// The classifier used.
    pub classifier_id: Uuid,
    /// Its case.
    pub case: &'a str,
    /// The classifier's class ids (scenario ids), in class order.
    pub ids: &'a [&'a str],
    /// The same ids as JSON keys, when made (used only when they are as many as `ids`).
    pub keys: Option<&'a ClassKeys>,
    /// The diagnosis.
    pub diagnosis: &'a Diagnosis,
    /// The threshold δ used.
    pub threshold: f64,
    /// The classifier's control limits, if it has them.
    pub monitor: Option<&'a Monitor>,
}

impl Answer<'_> {
    /// The id of class `j`: its scenario id, or `class_{j}` past the classifier's classes.
    fn id(&self, j: usize) -> Cow<'_, str> {
        self.ids
            .get(j)
            .map_or_else(|| Cow::Owned(format!("class_{j}")), |&c| Cow::Borrowed(c))
    }

    /// The members `0..n` of a map keyed by class id, in its order: the kept order when `n` is
    /// the number of classes.
    fn map_order(&self, n: usize) -> Cow<'_, [usize]> {
        match self.keys {
            Some(keys) if keys.len() == n => Cow::Borrowed(keys.order()),
            _ => Cow::Owned(map_order(n, |j| self.id(j))),
        }
    }

    /// Writes class `j`'s id as a JSON string: the kept bytes, or through `serde_json`.
    fn write_id(&self, out: &mut Vec<u8>, j: usize) -> serde_json::Result<()> {
        match self.keys.and_then(|k| k.quoted(j)) {
            Some(quoted) => {
                out.extend_from_slice(quoted);
                Ok(())
            }
            None => value(out, &*self.id(j)),
        }
    }

    /// Writes the answer's JSON into `out`.
    pub(super) fn write(&self, out: &mut Vec<u8>) -> serde_json::Result<()> {
        let d = self.diagnosis;
        out.extend_from_slice(b"{\"classifier_id\":");
        value(out, &self.classifier_id)?;
        out.extend_from_slice(b",\"case\":");
        value(out, self.case)?;
        out.extend_from_slice(b",\"probabilities\":{");
        for (i, &j) in self.map_order(d.probabilities.len()).iter().enumerate() {
            if i > 0 {
                out.push(b',');
            }
            self.write_id(out, j)?;
            out.push(b':');
            value(out, &d.probabilities[j])?;
        }
        out.extend_from_slice(b"},\"majority\":");
        self.write_id(out, d.majority)?;
        out.extend_from_slice(b",\"decision\":{\"healthy\":");
        value(out, &d.decision.healthy)?;
        out.extend_from_slice(b",\"fault\":");
        match d.decision.fault {
            Some(f) => self.write_id(out, f)?,
            None => out.extend_from_slice(b"null"),
        }
        out.extend_from_slice(b",\"unknown\":");
        value(out, &d.out_of_distribution)?;
        out.extend_from_slice(b"},\"threshold\":");
        value(out, &self.threshold)?;
        out.extend_from_slice(b",\"monitoring\":");
        match self.monitor.zip(d.statistics.as_ref()) {
            None => out.extend_from_slice(b"null"),
            Some((m, stats)) => {
                out.extend_from_slice(b"{\"confidence\":");
                value(out, &m.confidence)?;
                out.extend_from_slice(b",\"classes\":{");
                let n = m.classes.len().min(stats.len());
                for (i, &j) in self.map_order(n).iter().enumerate() {
                    let (limits, s) = (&m.classes[j], &stats[j]);
                    if i > 0 {
                        out.push(b',');
                    }
                    self.write_id(out, j)?;
                    out.extend_from_slice(b":{\"t2\":");
                    value(out, &s.t2.is_finite().then_some(s.t2))?;
                    out.extend_from_slice(b",\"t2_limit\":");
                    value(out, &limits.t2_limit)?;
                    out.extend_from_slice(b",\"q\":");
                    value(out, &s.q.is_finite().then_some(s.q))?;
                    out.extend_from_slice(b",\"q_limit\":");
                    value(out, &limits.q_limit)?;
                    out.extend_from_slice(b",\"within\":");
                    value(out, &s.within)?;
                    out.push(b'}');
                }
                out.extend_from_slice(b"}}");
            }
        }
        out.push(b'}');
        Ok(())
    }

    /// The view the handler used to build and serialise (the reference of the tests).
    #[cfg(test)]
    pub(super) fn view(&self) -> DiagnoseResponse {
        use super::{ClassMonitorView, DecisionView, MonitoringView};
        let d = self.diagnosis;
        let id_of = |j: usize| self.id(j).into_owned();
        DiagnoseResponse {
            classifier_id: self.classifier_id,
            case: self.case.to_string(),
            probabilities: d
                .probabilities
                .iter()
                .enumerate()
                .map(|(j, &p)| (id_of(j), p))
                .collect(),
            majority: id_of(d.majority),
            decision: DecisionView {
                healthy: d.decision.healthy,
                fault: d.decision.fault.map(id_of),
                unknown: d.out_of_distribution,
            },
            threshold: self.threshold,
            monitoring: self
                .monitor
                .zip(d.statistics.as_ref())
                .map(|(m, stats)| MonitoringView {
                    confidence: m.confidence,
                    classes: m
                        .classes
                        .iter()
                        .zip(stats)
                        .enumerate()
                        .map(|(j, (limits, s))| {
                            (
                                id_of(j),
                                ClassMonitorView {
                                    t2: s.t2.is_finite().then_some(s.t2),
                                    t2_limit: limits.t2_limit,
                                    q: s.q.is_finite().then_some(s.q),
                                    q_limit: limits.q_limit,
                                    within: s.within,
                                },
                            )
                        })
                        .collect(),
                }),
        }
    }
}

/// One value, as `serde_json` writes it.
fn value<T: Serialize + ?Sized>(out: &mut Vec<u8>, v: &T) -> serde_json::Result<()> {
    serde_json::to_writer(&mut *out, v)
}

#[cfg(test)]
mod tests {
    use super::*;
    use afdi_core::diagnosis::assessment::Decision;
    use afdi_core::diagnosis::monitor::{ClassLimits, ClassStatistics};
    use afdi_core::diagnosis::pca::Pca;
    use proptest::prelude::*;

    fn pca() -> Pca {
        Pca::fit(&[0.0, 1.0, 1.0, 0.0, 2.0, 2.5], 2, 1, false).expect("fits")
    }

    /// A number, sometimes not finite.
    fn number() -> impl Strategy<Value = f64> {
        prop_oneof![
            8 => any::<f64>(),
            1 => Just(f64::INFINITY),
            1 => Just(f64::NAN),
            2 => 0.0..1.0f64,
        ]
    }

    proptest! {
        #[test]
        fn the_bytes_are_serde_jsons(
            ids in prop::collection::vec(
                prop_oneof!["[a-z_]{1,12}", ".{0,6}", Just("healthy".to_string())],
                0..6,
            ),
            case in ".{0,10}",
            probabilities in prop::collection::vec(number(), 1..8),
            majority in 0usize..9,
            healthy in any::<bool>(),
            fault in prop::option::of(0usize..9),
            unknown in any::<bool>(),
            threshold in number(),
            limits in prop::option::of((number(), prop::collection::vec((number(), number()), 0..8))),
            stats in prop::option::of(prop::collection::vec((number(), number(), any::<bool>()), 0..8)),
            uuid in any::<u128>(),
            with_keys in any::<bool>(),
        ) {
            let ids: Vec<&str> = ids.iter().map(String::as_str).collect();
            // the kept keys (as a loaded classifier has them) or none
            let keys = ClassKeys::new(&ids).expect("writes");
            let monitor = limits.map(|(confidence, classes)| Monitor {
                confidence,
                classes: classes
                    .into_iter()
                    .map(|(t2_limit, q_limit)| ClassLimits { pca: pca(), t2_limit, q_limit })
                    .collect(),
            });
            let diagnosis = Diagnosis {
                probabilities,
                majority,
                decision: Decision { healthy, fault },
                threshold,
                statistics: stats.map(|s| {
                    s.into_iter()
                        .map(|(t2, q, within)| ClassStatistics { t2, q, within })
                        .collect()
                }),
                out_of_distribution: unknown,
            };
            let answer = Answer {
                classifier_id: Uuid::from_u128(uuid),
                case: &case,
                ids: &ids,
                keys: with_keys.then_some(&keys),
                diagnosis: &diagnosis,
                threshold,
                monitor: monitor.as_ref(),
            };
            let mut ours = Vec::new();
            answer.write(&mut ours).expect("writes");
            let reference = serde_json::to_vec(&answer.view()).expect("serialises");
            prop_assert_eq!(
                String::from_utf8_lossy(&ours),
                String::from_utf8_lossy(&reference)
            );
        }
    }

    #[test]
    fn repeated_ids_keep_the_last_class_as_a_map_does() {
        let ids = ["b", "a", "b", "a"];
        let diagnosis = Diagnosis {
            probabilities: vec![0.1, 0.2, 0.3, 0.4],
            majority: 3,
            decision: Decision {
                healthy: false,
                fault: Some(2),
            },
            threshold: 0.5,
            statistics: None,
            out_of_distribution: false,
        };
        let keys = ClassKeys::new(&ids).expect("writes");
        for keys in [None, Some(&keys)] {
            let answer = Answer {
                classifier_id: Uuid::nil(),
                case: "c",
                ids: &ids,
                keys,
                diagnosis: &diagnosis,
                threshold: 0.5,
                monitor: None,
            };
            let mut ours = Vec::new();
            answer.write(&mut ours).expect("writes");
            let text = String::from_utf8(ours).expect("UTF-8");
            assert!(
                text.contains(r#""probabilities":{"a":0.4,"b":0.3}"#),
                "{text}"
            );
            assert_eq!(
                text.as_bytes(),
                serde_json::to_vec(&answer.view()).expect("serialises")
            );
        }
    }
}
