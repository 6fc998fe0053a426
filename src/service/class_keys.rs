//! A classifier's class ids as the keys of a JSON object, made once per loaded classifier
//! instead of on every `/diagnose` answer (issue 12): each id quoted and escaped as `serde_json`
//! writes a string, and the order of a map keyed by them.

use std::borrow::Cow;
use std::fmt;
use std::sync::OnceLock;

/// Class ids as JSON keys: see the module documentation.
#[derive(Debug, Clone, PartialEq)]
pub struct ClassKeys {
    /// `quoted[j]`: class `j`'s id as `serde_json` writes a string.
    quoted: Vec<Box<[u8]>>,
    /// [`map_order`] of the ids.
    order: Vec<usize>,
}

impl ClassKeys {
    /// The keys of `ids` (in class order).
    ///
    /// # Errors
    /// What `serde_json` reports writing a string (nothing it writes into memory fails).
    pub fn new(ids: &[&str]) -> serde_json::Result<Self> {
        let quoted = ids
            .iter()
            .map(|id| serde_json::to_vec(id).map(Vec::into_boxed_slice))
            .collect::<serde_json::Result<_>>()?;
        let order = map_order(ids.len(), |j| Cow::Borrowed(ids[j]));
        Ok(Self { quoted, order })
    }

    /// Number of classes.
    pub fn len(&self) -> usize {
        self.quoted.len()
    }

    /// Whether there are no classes.
    pub fn is_empty(&self) -> bool {
        self.quoted.is_empty()
    }

    /// Class `j`'s id, quoted and escaped.
    pub fn quoted(&self, j: usize) -> Option<&[u8]> {
        self.quoted.get(j).map(|q| &q[..])
    }

    /// The members of a map of all the classes keyed by id, in its order ([`map_order`]).
    pub fn order(&self) -> &[usize] {
        &self.order
    }
}

/// The members `0..n` of a map keyed by `id(j)` in a `BTreeMap`'s order: sorted by id, and for
/// a repeated id the last class (whose value a `BTreeMap` keeps).
pub fn map_order<'a>(n: usize, id: impl Fn(usize) -> Cow<'a, str>) -> Vec<usize> {
    let mut order: Vec<usize> = (0..n).collect();
    // stable: equal ids keep class order, so the last of each run is the kept one
    order.sort_by(|&a, &b| id(a).cmp(&id(b)));
    let mut kept = Vec::with_capacity(n);
    for (i, &j) in order.iter().enumerate() {
        if order.get(i + 1).is_none_or(|&next| id(next) != id(j)) {
            kept.push(j);
        }
    }
    kept
}

/// A value derived from the record that holds it, made on first use and kept: it is not stored,
/// takes no part in the record's equality (equal records derive equal values) and a clone
/// starts without it.
pub struct Derived<T>(OnceLock<T>);

impl<T> Derived<T> {
    /// The value, made by `make` the first time.
    pub fn get_or_init(&self, make: impl FnOnce() -> T) -> &T {
        self.0.get_or_init(make)
    }
}

impl<T> Default for Derived<T> {
    fn default() -> Self {
        Self(OnceLock::new())
    }
}

impl<T> Clone for Derived<T> {
    fn clone(&self) -> Self {
        Self::default()
    }
}

impl<T> PartialEq for Derived<T> {
    fn eq(&self, _: &Self) -> bool {
        true
    }
}

impl<T> fmt::Debug for Derived<T> {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(if self.0.get().is_some() {
            "Derived(made)"
        } else {
            "Derived(not yet)"
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn keys_are_serde_jsons_strings_in_a_btreemaps_order() {
        let ids = ["p_leak", "healthy", "tank \"3\"\n", "c1", "healthy", "é/ü"];
        let keys = ClassKeys::new(&ids).expect("writes");
        assert_eq!(keys.len(), ids.len());
        for (j, id) in ids.iter().enumerate() {
            assert_eq!(
                keys.quoted(j),
                Some(&serde_json::to_vec(id).expect("writes")[..])
            );
        }
        assert_eq!(keys.quoted(ids.len()), None);
        // a BTreeMap of class j → j keeps the last of a repeated id
        let map: std::collections::BTreeMap<&str, usize> =
            ids.iter().enumerate().map(|(j, &id)| (id, j)).collect();
        assert_eq!(keys.order(), map.values().copied().collect::<Vec<_>>());
    }

    #[test]
    fn a_derived_value_is_made_once_and_not_part_of_equality_or_clones() {
        let d = Derived::default();
        let mut made = 0;
        for _ in 0..3 {
            assert_eq!(
                *d.get_or_init(|| {
                    made += 1;
                    7
                }),
                7
            );
        }
        assert_eq!(made, 1);
        assert!(d == Derived::default());
        assert_eq!(format!("{:?}", d.clone()), "Derived(not yet)");
        assert_eq!(format!("{d:?}"), "Derived(made)");
    }
}
