//! Many queries against one index at once (a training's validation and test sets, tens of
//! thousands of queries), searched in parallel: the lists kept in one flat allocation
//! ([`Index::nearest_all`]), or folded chunk by chunk and never kept ([`Index::fold_lists`]).

use rayon::prelude::*;

use super::{Index, Neighbour, Scratch};

/// Queries per unit of parallel work (fixed, so the split never depends on the thread count;
/// the lists would not anyway, each search being exact).
const CHUNK: usize = 256;

/// The neighbour lists of many queries, flat: query `i`'s `per_query` neighbours, sorted as
/// [`Index::nearest`] sorts them, at `i * per_query..`.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct NeighbourLists {
    queries: usize,
    per_query: usize,
    neighbours: Vec<Neighbour>,
}

impl NeighbourLists {
    /// Number of queries.
    pub fn len(&self) -> usize {
        self.queries
    }

    /// Whether there are no queries.
    pub fn is_empty(&self) -> bool {
        self.queries == 0
    }

    /// Query `i`'s neighbours (empty past the last query).
    pub fn get(&self, i: usize) -> &[Neighbour] {
        self.neighbours
            .get(i * self.per_query..(i + 1) * self.per_query)
            .unwrap_or(&[])
    }

    /// Every query's neighbours, in query order.
    pub fn iter(&self) -> impl ExactSizeIterator<Item = &[Neighbour]> + '_ {
        (0..self.queries).map(|i| self.get(i))
    }
}

impl Index {
    /// The `k` nearest training points of every row of `queries` (row-major, [`Index::dim`]
    /// coordinates each; a trailing partial row is ignored): for each, exactly what
    /// [`Index::nearest`] returns (`min(k, n)` neighbours), computed in parallel.
    pub fn nearest_all(&self, queries: &[f64], k: usize) -> NeighbourLists {
        let per_query = k.min(self.len());
        let chunks = self.fold_lists(queries, k, Vec::new, |lists, _, list| {
            lists.extend_from_slice(list);
        });
        NeighbourLists {
            queries: if self.dim() == 0 {
                0
            } else {
                queries.len() / self.dim()
            },
            per_query,
            neighbours: chunks.concat(),
        }
    }

    /// Folds every query's `k` nearest (exactly what [`Index::nearest`] returns) into an
    /// accumulator without keeping the lists: the queries are searched in parallel in fixed
    /// chunks, each folded in query order into its own `init()` as `fold(acc, query index,
    /// list)`; the chunks' accumulators are returned in query order. Nothing depends on the
    /// thread count. (A training's validation and test sets are scored this way: their lists,
    /// megabytes each, were written once and read once.)
    pub fn fold_lists<A: Send>(
        &self,
        queries: &[f64],
        k: usize,
        init: impl Fn() -> A + Sync,
        fold: impl Fn(&mut A, usize, &[Neighbour]) + Sync,
    ) -> Vec<A> {
        let dim = self.dim();
        if dim == 0 {
            return Vec::new();
        }
        let queries = &queries[..queries.len() / dim * dim];
        queries
            .par_chunks(CHUNK * dim)
            .enumerate()
            .map(|(c, block)| {
                let mut acc = init();
                let (mut scratch, mut out) = (Scratch::default(), Vec::with_capacity(k));
                for (i, q) in block.chunks_exact(dim).enumerate() {
                    self.nearest(q, k, &mut scratch, &mut out);
                    fold(&mut acc, c * CHUNK + i, &out);
                }
                acc
            })
            .collect()
    }
}

#[cfg(test)]
mod tests {
    use super::super::{TREE_MAX_DIM, differs_from_naive, nearest_naive};
    use super::*;
    use proptest::prelude::*;

    /// Points (on a coarse grid, so with many exact ties, or continuous) and queries.
    fn sets() -> impl Strategy<Value = (Vec<f64>, Vec<f64>, usize)> {
        (1usize..11, 0usize..700, 0usize..600, any::<bool>()).prop_flat_map(
            |(dim, n, queries, grid)| {
                let coord = if grid {
                    (-3i32..=3).prop_map(f64::from).boxed()
                } else {
                    (-5.0f64..5.0).boxed()
                };
                (
                    prop::collection::vec(coord.clone(), n * dim),
                    prop::collection::vec(coord, queries * dim),
                    Just(dim),
                )
            },
        )
    }

    proptest! {
        #![proptest_config(ProptestConfig::with_cases(300))]

        #[test]
        fn every_list_equals_the_naive_one((points, queries, dim) in sets(), k in 1usize..25) {
            let index = Index::new(&points, dim);
            prop_assert_eq!(matches!(index, Index::Tree(_)), dim <= TREE_MAX_DIM);
            let lists = index.nearest_all(&queries, k);
            prop_assert_eq!(lists.len(), queries.len() / dim);
            for (list, q) in lists.iter().zip(queries.chunks_exact(dim)) {
                let naive = nearest_naive(&points, dim, q, k);
                prop_assert_eq!(differs_from_naive(list, &naive), None);
            }
        }
    }

    #[test]
    fn folds_see_every_list_once_in_query_order() {
        // more queries than one chunk, so several accumulators come back
        let points: Vec<f64> = (0..900).map(|i| ((i * 37) % 101) as f64).collect();
        let queries: Vec<f64> = (0..1400).map(|i| ((i * 53) % 97) as f64 + 0.5).collect();
        for dim in [1, 3, 9] {
            let index = Index::new(&points, dim);
            let parts = index.fold_lists(&queries, 5, Vec::new, |seen, i, list| {
                seen.push((i, list.to_vec()));
            });
            assert_eq!(parts.len(), (queries.len() / dim).div_ceil(CHUNK));
            let seen: Vec<(usize, Vec<Neighbour>)> = parts.concat();
            assert_eq!(seen.len(), queries.len() / dim);
            let (mut scratch, mut out) = (Scratch::default(), Vec::new());
            for (at, ((i, list), q)) in seen.iter().zip(queries.chunks_exact(dim)).enumerate() {
                assert_eq!(*i, at);
                index.nearest(q, 5, &mut scratch, &mut out);
                assert_eq!(list, &out);
            }
        }
    }

    #[test]
    fn non_finite_queries_get_the_brute_force_order() {
        let points = [0.0, 1.0, 2.0, 3.0];
        let index = Index::new(&points, 1);
        let queries = [1.2, f64::NAN, 2.6, f64::INFINITY];
        let lists = index.nearest_all(&queries, 2);
        assert_eq!(lists.len(), 4);
        for (list, q) in lists.iter().zip(queries) {
            let naive = nearest_naive(&points, 1, &[q], 2);
            assert_eq!(list.len(), 2);
            assert_eq!(differs_from_naive(list, &naive), None);
        }
        let empty = Index::new(&[], 2).nearest_all(&[1.0, 2.0], 3);
        assert_eq!(empty.len(), 1);
        assert!(empty.get(0).is_empty());
    }
}
