//! Brute-force k-nearest neighbours in the PCA score space (Appendix B: Algorithm 1, Eq. B.2) and
//! the majority vote (Eq. 20).
//!
//! Distances are Euclidean (the `d` of Appendix B), used squared throughout since the square root
//! does not change the order. The neighbour order is total and deterministic: ascending by
//! squared distance, ties broken by the lower training index; a NaN distance (only possible from
//! non-finite inputs) ranks after every number.
//!
//! [`nearest`] is the hot path (tens of thousands of queries per training, and every
//! `POST /diagnose`): it computes distances for blocks of [`BLOCK`] points into a stack buffer
//! with a loop specialised on the dimension (so the compiler unrolls and vectorises it), then
//! scans the block against the current k-th best, inserting the rare winners into a small sorted
//! list. [`nearest_naive`] computes every distance the same way, sorts and truncates; it exists to
//! test [`nearest`], which must return exactly the same neighbours.

use std::cmp::Ordering;

/// Points per distance block in [`nearest`]: small enough for a stack buffer, large enough to
/// amortise the scan.
pub const BLOCK: usize = 64;

/// Points per branch-free filter group inside a block: only groups holding a candidate are
/// scanned point by point.
const GROUP: usize = 8;

/// One neighbour of a query: its squared Euclidean distance and its row in the training set.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Neighbour {
    /// Squared Euclidean distance `d²` to the query (Appendix B).
    pub distance_sq: f64,
    /// Row index of the neighbour in the training matrix `X`.
    pub index: u32,
}

/// Order key of a squared distance: distances are `≥ +0` or NaN, so the bit pattern of a number
/// orders like the number, and every NaN maps above all of them.
#[inline(always)]
fn key(d: f64) -> u64 {
    if d.is_nan() { u64::MAX } else { d.to_bits() }
}

/// The total neighbour order: by distance key, then by index.
#[inline]
fn cmp_neighbours(a: &Neighbour, b: &Neighbour) -> Ordering {
    key(a.distance_sq)
        .cmp(&key(b.distance_sq))
        .then(a.index.cmp(&b.index))
}

/// `Σ_j (p_j − q_j)²` in index order: the single definition of `d²` shared by both searches, so
/// their distances are bit-for-bit equal.
#[inline(always)]
fn dist_sq(p: &[f64], q: &[f64]) -> f64 {
    let mut s = 0.0;
    for (a, b) in p.iter().zip(q) {
        let t = a - b;
        s += t * t;
    }
    s
}

/// Number of whole rows in `points`, limited so every index fits in a `u32` below `u32::MAX`
/// (which [`nearest`] reserves for its sentinels).
fn row_count(points: &[f64], dim: usize) -> usize {
    (points.len() / dim).min(u32::MAX as usize)
}

/// The `k` nearest rows of `points` (row-major `n × dim`) to `query` (Algorithm 1), sorted
/// ascending by (distance², index): ties in distance go to the lower training index, so the
/// result is deterministic. Writes `min(k, n)` neighbours into `out`, which is cleared first (pass
/// the same `Vec` again to avoid allocating).
///
/// Never panics. Bad input (`dim == 0`, `query.len() != dim`) is `debug_assert`ed and in release
/// leaves `out` empty; a trailing partial row of `points` is ignored. Non-finite coordinates give
/// NaN or ∞ distances, ordered as described in the module docs.
pub fn nearest(points: &[f64], dim: usize, query: &[f64], k: usize, out: &mut Vec<Neighbour>) {
    out.clear();
    debug_assert!(
        dim > 0 && query.len() == dim,
        "query must have length dim > 0"
    );
    if dim == 0 || query.len() != dim {
        return;
    }
    let n = row_count(points, dim);
    let k = k.min(n);
    if k == 0 {
        return;
    }
    let points = &points[..n * dim];
    // Specialise the distance loop on the usual PCA dimensions.
    match dim {
        1 => search::<1>(points, query, k, out),
        2 => search::<2>(points, query, k, out),
        3 => search::<3>(points, query, k, out),
        4 => search::<4>(points, query, k, out),
        5 => search::<5>(points, query, k, out),
        6 => search::<6>(points, query, k, out),
        7 => search::<7>(points, query, k, out),
        8 => search::<8>(points, query, k, out),
        9 => search::<9>(points, query, k, out),
        10 => search::<10>(points, query, k, out),
        _ => search_dyn(points, dim, query, k, out),
    }
}

/// Block search with the dimension known at compile time. `points` holds whole rows only and
/// `1 ≤ k ≤ n`.
fn search<const D: usize>(points: &[f64], query: &[f64], k: usize, out: &mut Vec<Neighbour>) {
    let Ok(q) = <[f64; D]>::try_from(query) else {
        return;
    };
    let mut top = Top::new(k, out);
    let mut buf = [0.0f64; BLOCK];
    for (b, chunk) in points.chunks(BLOCK * D).enumerate() {
        let m = chunk.len() / D;
        for (d, p) in buf.iter_mut().zip(chunk.chunks_exact(D)) {
            let mut s = 0.0;
            for j in 0..D {
                let t = p[j] - q[j];
                s += t * t;
            }
            *d = s;
        }
        top.scan(&buf[..m], b * BLOCK);
    }
}

/// Block search for any dimension (same arithmetic as [`search`] and [`dist_sq`]).
fn search_dyn(points: &[f64], dim: usize, query: &[f64], k: usize, out: &mut Vec<Neighbour>) {
    let mut top = Top::new(k, out);
    let mut buf = [0.0f64; BLOCK];
    for (b, chunk) in points.chunks(BLOCK * dim).enumerate() {
        let m = chunk.len() / dim;
        for (d, p) in buf.iter_mut().zip(chunk.chunks_exact(dim)) {
            *d = dist_sq(p, query);
        }
        top.scan(&buf[..m], b * BLOCK);
    }
}

/// The current `k` best neighbours, sorted ascending. Starts full of sentinels (NaN-ranked key,
/// index `u32::MAX`) that every real point beats, so the scan needs no "not yet full" branch;
/// since `k ≤ n`, all sentinels are displaced by the end.
struct Top<'a> {
    list: &'a mut Vec<Neighbour>,
    /// Distance of the current worst entry (NaN while sentinels remain).
    worst: f64,
    worst_key: u64,
    worst_index: u32,
}

impl<'a> Top<'a> {
    fn new(k: usize, list: &'a mut Vec<Neighbour>) -> Self {
        list.clear();
        list.resize(
            k,
            Neighbour {
                distance_sq: f64::NAN,
                index: u32::MAX,
            },
        );
        Top {
            list,
            worst: f64::NAN,
            worst_key: u64::MAX,
            worst_index: u32::MAX,
        }
    }

    /// Offers the distances of rows `base, base+1, …` (indices increase, so a candidate tying the
    /// worst key enters only when the worst is a sentinel).
    #[inline]
    fn scan(&mut self, dists: &[f64], base: usize) {
        let mut groups = dists.chunks_exact(GROUP);
        let mut start = base;
        for group in groups.by_ref() {
            // Branch-free group filter (vectorised): with a non-NaN worst `w`, only `d <= w` can
            // enter (a NaN `d` ranks after `w`). While `w` is NaN, look at every point.
            let w = self.worst;
            if w.is_nan() || group.iter().fold(false, |any, &d| any | (d <= w)) {
                self.scan_points(group, start);
            }
            start += GROUP;
        }
        self.scan_points(groups.remainder(), start);
    }

    /// The exact per-point test of [`Top::scan`].
    #[inline]
    fn scan_points(&mut self, dists: &[f64], base: usize) {
        for (j, &d) in dists.iter().enumerate() {
            // Quick reject (false for NaN on either side, which the exact test below handles).
            if d > self.worst {
                continue;
            }
            let kd = key(d);
            if kd > self.worst_key {
                continue;
            }
            // Row counts are capped below u32::MAX, so this never saturates.
            let index = u32::try_from(base + j).unwrap_or(u32::MAX);
            if kd == self.worst_key && index >= self.worst_index {
                continue;
            }
            self.insert(Neighbour {
                distance_sq: d,
                index,
            });
        }
    }

    /// Replaces the worst entry by `nb` and restores the order (one insertion-sort pass from
    /// the end; `k` is small).
    #[inline(never)]
    fn insert(&mut self, nb: Neighbour) {
        let list = &mut self.list[..];
        let mut i = list.len().saturating_sub(1);
        while i > 0 && cmp_neighbours(&nb, &list[i - 1]) == Ordering::Less {
            list[i] = list[i - 1];
            i -= 1;
        }
        if let Some(slot) = list.get_mut(i) {
            *slot = nb;
        }
        if let Some(w) = self.list.last() {
            self.worst = w.distance_sq;
            self.worst_key = key(w.distance_sq);
            self.worst_index = w.index;
        }
    }
}

/// Reference k-NN: every distance (computed exactly as in [`nearest`]), a full sort by
/// (distance², index) and truncation to `min(k, n)`. Same input rules as [`nearest`].
pub fn nearest_naive(points: &[f64], dim: usize, query: &[f64], k: usize) -> Vec<Neighbour> {
    if dim == 0 || query.len() != dim {
        return Vec::new();
    }
    let n = row_count(points, dim);
    let mut all: Vec<Neighbour> = points
        .chunks_exact(dim)
        .take(n)
        .zip(0u32..)
        .map(|(p, index)| Neighbour {
            distance_sq: dist_sq(p, query),
            index,
        })
        .collect();
    all.sort_by(cmp_neighbours);
    all.truncate(k);
    all
}

/// Class probabilities and majority class of one query (Eqs. B.2 and 20).
#[derive(Debug, Clone, PartialEq)]
pub struct Votes {
    /// `p(c_j)` for `j = 0..n_classes`: share of the counted neighbours in class `j` (Eq. B.2).
    pub probabilities: Vec<f64>,
    /// The majority-vote class `ĉ_MV = argmax_j p(c_j)` (Eq. 20).
    pub majority: usize,
}

/// Eq. B.2: `p(c_j)` = share of the first `k` neighbours whose class `labels[index]` is `j`;
/// `majority` (Eq. 20) is the argmax, a tie between classes going to the tied class whose nearest
/// member comes first in the (sorted) neighbour list.
///
/// Shares are taken over the neighbours actually counted, so they sum to 1 even when fewer than
/// `k` neighbours exist (training set smaller than `k`). Never panics: a neighbour whose index has
/// no label, or whose label is `≥ n_classes`, is skipped (`debug_assert`ed); if nothing is
/// counted, every probability is 0 and `majority` is 0.
pub fn vote(neighbours: &[Neighbour], labels: &[u16], n_classes: usize, k: usize) -> Votes {
    let mut counts = vec![0usize; n_classes];
    let mut counted = 0usize;
    for nb in neighbours.iter().take(k) {
        let label = labels.get(nb.index as usize).map(|&l| usize::from(l));
        debug_assert!(
            label.is_some_and(|l| l < n_classes),
            "neighbour {} has no valid label",
            nb.index
        );
        if let Some(c) = label.and_then(|l| counts.get_mut(l)) {
            *c += 1;
            counted += 1;
        }
    }
    let best = counts.iter().copied().max().unwrap_or(0);
    // Among classes with the top count, the one met first in the sorted neighbour list.
    let majority = neighbours
        .iter()
        .take(k)
        .filter_map(|nb| labels.get(nb.index as usize).map(|&l| usize::from(l)))
        .find(|&l| counts.get(l) == Some(&best))
        .unwrap_or(0);
    let probabilities = counts
        .iter()
        .map(|&c| {
            if counted == 0 {
                0.0
            } else {
                c as f64 / counted as f64
            }
        })
        .collect();
    Votes {
        probabilities,
        majority,
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    fn nb(distance_sq: f64, index: u32) -> Neighbour {
        Neighbour { distance_sq, index }
    }

    #[test]
    fn hand_example_with_ties() {
        // 1-D points; query 0. Distances²: 4, 1, 1, 0, 9, 1.
        let pts = [2.0, -1.0, 1.0, 0.0, 3.0, 1.0];
        let mut out = Vec::new();
        nearest(&pts, 1, &[0.0], 4, &mut out);
        assert_eq!(out, vec![nb(0.0, 3), nb(1.0, 1), nb(1.0, 2), nb(1.0, 5)]);
        nearest(&pts, 1, &[0.0], 2, &mut out);
        assert_eq!(out, vec![nb(0.0, 3), nb(1.0, 1)]);
        // k > n returns all n, sorted.
        nearest(&pts, 1, &[0.0], 25, &mut out);
        assert_eq!(out.len(), 6);
        assert_eq!(out[5], nb(9.0, 4));
        assert_eq!(out, nearest_naive(&pts, 1, &[0.0], 25));
    }

    #[test]
    fn hand_example_3d() {
        let pts = [0.0, 0.0, 0.0, 1.0, 2.0, 2.0, 1.0, 0.0, 0.0, 0.0, 0.0, 3.0];
        let mut out = Vec::new();
        nearest(&pts, 3, &[1.0, 0.0, 1.0], 3, &mut out);
        // d²: 2, 5, 1, 5 → rows 2, 0, then 1 (ties with 3, lower index).
        assert_eq!(out, vec![nb(1.0, 2), nb(2.0, 0), nb(5.0, 1)]);
    }

    #[test]
    fn degenerate_inputs_give_empty() {
        let pts = [1.0, 2.0, 3.0, 4.0];
        let mut out = vec![nb(0.0, 0)];
        nearest(&pts, 2, &[0.0, 0.0], 0, &mut out);
        assert!(out.is_empty());
        nearest(&[], 2, &[0.0, 0.0], 3, &mut out);
        assert!(out.is_empty());
        assert!(nearest_naive(&pts, 0, &[], 3).is_empty());
        assert!(nearest_naive(&pts, 2, &[0.0], 3).is_empty());
    }

    #[test]
    fn non_finite_points_rank_last_like_naive() {
        let pts = [
            f64::NAN,
            0.0,
            1.0,
            1.0,
            f64::INFINITY,
            0.0,
            0.5,
            0.5,
            f64::NEG_INFINITY,
            f64::INFINITY,
        ];
        let q = [0.0, 0.0];
        for k in 1..=6 {
            let mut out = Vec::new();
            nearest(&pts, 2, &q, k, &mut out);
            let naive = nearest_naive(&pts, 2, &q, k);
            assert_eq!(out.len(), naive.len());
            for (a, b) in out.iter().zip(&naive) {
                assert_eq!(a.index, b.index);
                assert_eq!(a.distance_sq.to_bits(), b.distance_sq.to_bits());
            }
        }
        let all = nearest_naive(&pts, 2, &q, 5);
        let order: Vec<u32> = all.iter().map(|n| n.index).collect();
        // 0.5, 2, ∞, ∞ (ties by index), then NaN.
        assert_eq!(order, vec![3, 1, 2, 4, 0]);
    }

    #[test]
    fn many_blocks_high_dim() {
        // Exercises full and partial blocks and the generic (dim > 10) path.
        for dim in [3usize, 12] {
            let n = 3 * BLOCK + 17;
            let pts: Vec<f64> = (0..n * dim).map(|i| ((i * 37) % 11) as f64).collect();
            let q: Vec<f64> = (0..dim).map(|j| j as f64 * 0.5).collect();
            let mut out = Vec::new();
            nearest(&pts, dim, &q, 21, &mut out);
            assert_eq!(out, nearest_naive(&pts, dim, &q, 21));
        }
    }

    #[test]
    fn vote_hand_examples() {
        let labels = [0u16, 1, 2, 1, 0, 2];
        // Neighbours 3 (c1), 0 (c0), 4 (c0), 1 (c1), 5 (c2): k = 5 → p = (2, 2, 1)/5.
        let nbs = [nb(0.0, 3), nb(1.0, 0), nb(2.0, 4), nb(3.0, 1), nb(4.0, 5)];
        let v = vote(&nbs, &labels, 3, 5);
        assert_eq!(v.probabilities, vec![0.4, 0.4, 0.2]);
        // c0 and c1 tie; c1's nearest member (row 3) comes first.
        assert_eq!(v.majority, 1);
        // k = 3 uses only the first three: c1, c0, c0 → c0 wins outright.
        let v = vote(&nbs, &labels, 3, 3);
        assert_eq!(v.probabilities, vec![2.0 / 3.0, 1.0 / 3.0, 0.0]);
        assert_eq!(v.majority, 0);
        // Three-way tie: first neighbour's class (c2, row 5).
        let nbs = [nb(0.0, 5), nb(0.0, 0), nb(1.0, 1)];
        let v = vote(&nbs, &labels, 3, 3);
        assert_eq!(v.majority, 2);
        // Fewer neighbours than k: shares over the counted ones.
        let v = vote(&nbs[..2], &labels, 3, 5);
        assert_eq!(v.probabilities, vec![0.5, 0.0, 0.5]);
        assert_eq!(v.majority, 2);
        // Nothing to count.
        let v = vote(&[], &labels, 3, 5);
        assert_eq!(v.probabilities, vec![0.0; 3]);
        assert_eq!(v.majority, 0);
    }

    /// Random training sets with coordinates on a coarse grid (many exact duplicates and equal
    /// distances) or continuous.
    fn cloud() -> impl Strategy<Value = (Vec<f64>, usize, Vec<f64>)> {
        (1usize..8, 0usize..300, any::<bool>()).prop_flat_map(|(dim, n, grid)| {
            let coord = if grid {
                (-2i32..=2).prop_map(f64::from).boxed()
            } else {
                (-5.0f64..5.0).boxed()
            };
            (
                prop::collection::vec(coord.clone(), n * dim),
                Just(dim),
                prop::collection::vec(coord, dim),
            )
        })
    }

    proptest! {
        #![proptest_config(ProptestConfig::with_cases(500))]

        #[test]
        fn nearest_equals_naive((pts, dim, q) in cloud(), k in 1usize..25) {
            let mut out = vec![nb(7.0, 7)];
            nearest(&pts, dim, &q, k, &mut out);
            let naive = nearest_naive(&pts, dim, &q, k);
            prop_assert_eq!(out.len(), k.min(pts.len() / dim));
            prop_assert_eq!(out.len(), naive.len());
            for (a, b) in out.iter().zip(&naive) {
                prop_assert_eq!(a.index, b.index);
                prop_assert_eq!(a.distance_sq.to_bits(), b.distance_sq.to_bits());
            }
            for w in out.windows(2) {
                prop_assert!(
                    w[0].distance_sq < w[1].distance_sq
                        || (w[0].distance_sq == w[1].distance_sq && w[0].index < w[1].index)
                );
            }
        }

        #[test]
        fn vote_probabilities_sum_to_one(
            (pts, dim, q) in cloud(),
            k in 1usize..25,
            n_classes in 2usize..6,
            seed in any::<u64>(),
        ) {
            let n = pts.len() / dim;
            prop_assume!(n > 0);
            let labels: Vec<u16> = (0..n as u64)
                .map(|i| ((i.wrapping_mul(0x9E37_79B9_7F4A_7C15) ^ seed) % n_classes as u64) as u16)
                .collect();
            let mut out = Vec::new();
            nearest(&pts, dim, &q, k, &mut out);
            let v = vote(&out, &labels, n_classes, k);
            prop_assert_eq!(v.probabilities.len(), n_classes);
            prop_assert!((v.probabilities.iter().sum::<f64>() - 1.0).abs() < 1e-12);
            let used = k.min(n) as f64;
            for &p in &v.probabilities {
                // Multiples of 1/min(k, n).
                prop_assert!(((p * used) - (p * used).round()).abs() < 1e-9);
            }
            let best = v.probabilities.iter().copied().fold(0.0, f64::max);
            prop_assert_eq!(v.probabilities[v.majority], best);
        }
    }

    /// Timing note, not a test of speed: 60,000 queries against 6,000 3-D points (a three-tank
    /// training set), plus 10,000 5-D points for a larger model. Run with
    /// `cargo test --release --lib diagnosis::knn::tests::bench_nearest -- --ignored --nocapture`.
    #[test]
    #[ignore]
    fn bench_nearest() {
        let mut state = 0x2545_F491_4F6C_DD1Du64;
        let mut next = move || {
            state ^= state << 13;
            state ^= state >> 7;
            state ^= state << 17;
            (state >> 11) as f64 / (1u64 << 53) as f64 * 2.0 - 1.0
        };
        for (n, dim) in [(6_000usize, 3usize), (10_000, 5)] {
            let pts: Vec<f64> = (0..n * dim).map(|_| next()).collect();
            let queries: Vec<f64> = (0..60_000 * dim).map(|_| next()).collect();
            for k in [3usize, 21] {
                let mut out = Vec::with_capacity(k);
                let mut checksum = 0.0;
                let t0 = std::time::Instant::now();
                for q in queries.chunks_exact(dim) {
                    nearest(&pts, dim, q, k, &mut out);
                    checksum += out[0].distance_sq;
                }
                let dt = t0.elapsed();
                println!(
                    "n = {n}, dim = {dim}, k = {k}: 60000 queries in {dt:?} \
                     ({:.2} µs/query, checksum {checksum})",
                    dt.as_secs_f64() / 60_000.0 * 1e6
                );
            }
            let t0 = std::time::Instant::now();
            for q in queries.chunks_exact(dim).take(2_000) {
                std::hint::black_box(nearest_naive(&pts, dim, q, 21));
            }
            println!(
                "n = {n}, dim = {dim}, naive, k = 21: {:.2} µs/query",
                t0.elapsed().as_secs_f64() / 2_000.0 * 1e6
            );
        }
    }
}
