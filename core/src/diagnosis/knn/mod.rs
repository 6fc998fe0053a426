//! Exact k-nearest neighbours in the PCA score space (Appendix B: Algorithm 1, Eq. B.2) and the
//! majority vote (Eq. 20).
//!
//! Distances are Euclidean (the `d` of Appendix B), used squared throughout since the square root
//! does not change the order. The neighbour order is total and deterministic: ascending by
//! squared distance, ties broken by the lower training index; a NaN distance (only possible from
//! non-finite inputs) ranks after every number.
//!
//! Every search here returns exactly what [`nearest_naive`] (every distance, a full sort)
//! returns: the same neighbours, the same distances bit for bit (one definition of `d²`, summed
//! in coordinate order), in the same order. Tests hold each to it on random and clustered sets
//! with many exact ties.
//!
//! [`Index`] is the hot path (tens of thousands of queries per training, and every
//! `POST /diagnose`); it is one of two searches, chosen by the dimension `N'`:
//!
//! - [`KdTree`], up to [`TREE_MAX_DIM`] dimensions: a median-split k-d tree with tight boxes,
//!   descended nearer child first, pruning a node only when its box is strictly farther than the
//!   k-th best so far (see its docs for why that is exact, ties included). A 21-NN query among
//!   6000 three-dimensional training points computes a few hundred distances instead of 6000.
//! - [`Columns`] above that dimension (a tree prunes little there) or with non-finite points:
//!   the training points stored column by column, so that the distances of a block of [`BLOCK`]
//!   points are computed with contiguous vector loads, in a loop specialised on the dimension and
//!   compiled for AVX2 when the CPU has it (runtime dispatch). Every point is compared with the
//!   query (brute force); what is saved is the bookkeeping:
//!
//!   1. blocks are visited in interleaved rounds, so the first ones sample every class of the
//!      training set (its rows come grouped by class);
//!   2. every point with `d² ≤ t` is kept, unsorted, where the bound `t` starts at `+∞`; a
//!      vectorised compare over groups of `GROUP` points skips the rest; when the kept points
//!      pile up, a linear-time selection keeps the `k` best and lowers `t` to the k-th best
//!      distance so far (exact: `k` points already lie within `t`, so no point beyond it can be
//!      among the `k` nearest);
//!   3. the kept points are sorted by (distance², index) and the first `k` returned.
//!
//! [`nearest`] does the brute force from row-major points, for one-off queries.

use std::cmp::Ordering;

use multiversion::multiversion;

mod batch;

pub use batch::NeighbourLists;

/// Points per distance block: small enough for a stack buffer, large enough to amortise the
/// filter.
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

/// `(p_0 − q_0)² + (p_1 − q_1)² + …` in index order: the single definition of `d²` shared by
/// every search, so their distances are bit-for-bit equal. (The first term is not added to an
/// initial `0.0`: since a square is never `−0`, `0.0 + t²` is `t²` bit for bit anyway.)
#[inline(always)]
fn dist_sq(p: &[f64], q: &[f64]) -> f64 {
    let mut s = 0.0;
    for (j, (a, b)) in p.iter().zip(q).enumerate() {
        let t = a - b;
        s = if j == 0 { t * t } else { s + t * t };
    }
    s
}

/// Number of whole rows in `points`, limited so every index fits in a `u32`.
fn row_count(points: &[f64], dim: usize) -> usize {
    (points.len() / dim).min(u32::MAX as usize)
}

/// Training points stored column-wise (`data[j * n + i]` is coordinate `j` of point `i`), the
/// layout the vectorised search reads. Build it once per training set with
/// [`Columns::from_rows`], then query it any number of times.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct Columns {
    dim: usize,
    n: usize,
    data: Vec<f64>,
}

/// Reusable buffers of a search (pass the same one to successive queries to avoid allocating).
#[derive(Debug, Clone, Default)]
pub struct Scratch {
    /// Candidates `(key << 32) | index`: ordering these integers is the neighbour order.
    candidates: Vec<u128>,
}

impl Scratch {
    /// Buffers for searches of up to about `k` neighbours.
    pub fn with_capacity(k: usize) -> Self {
        Self {
            candidates: Vec::with_capacity(k),
        }
    }
}

/// Packs a candidate so that integer order is (key, index) order.
#[inline(always)]
fn pack(d: f64, index: usize) -> u128 {
    (u128::from(key(d)) << 32) | index as u128
}

impl Columns {
    /// Transposes row-major `n × dim` points (a trailing partial row is ignored; `dim == 0`
    /// gives an empty set).
    pub fn from_rows(points: &[f64], dim: usize) -> Self {
        if dim == 0 {
            return Self::default();
        }
        let n = row_count(points, dim);
        let mut data = vec![0.0; n * dim];
        for (i, row) in points.chunks_exact(dim).take(n).enumerate() {
            for (j, &v) in row.iter().enumerate() {
                data[j * n + i] = v;
            }
        }
        Self { dim, n, data }
    }

    /// Dimension of the points.
    pub fn dim(&self) -> usize {
        self.dim
    }

    /// Number of points.
    pub fn len(&self) -> usize {
        self.n
    }

    /// Whether there are no points.
    pub fn is_empty(&self) -> bool {
        self.n == 0
    }

    /// The `k` nearest points to `query`, exactly as [`nearest`] (sorted ascending by
    /// (distance², index), `min(k, n)` of them, into `out`, which is cleared first).
    pub fn nearest(
        &self,
        query: &[f64],
        k: usize,
        scratch: &mut Scratch,
        out: &mut Vec<Neighbour>,
    ) {
        out.clear();
        debug_assert!(
            self.dim == 0 || query.len() == self.dim,
            "query must have length dim"
        );
        if self.dim == 0 || query.len() != self.dim {
            return;
        }
        let k = k.min(self.n);
        if k == 0 {
            return;
        }
        match self.dim {
            1 => search::<1>(self, query, k, scratch, out),
            2 => search::<2>(self, query, k, scratch, out),
            3 => search::<3>(self, query, k, scratch, out),
            4 => search::<4>(self, query, k, scratch, out),
            5 => search::<5>(self, query, k, scratch, out),
            6 => search::<6>(self, query, k, scratch, out),
            7 => search::<7>(self, query, k, scratch, out),
            8 => search::<8>(self, query, k, scratch, out),
            9 => search::<9>(self, query, k, scratch, out),
            10 => search::<10>(self, query, k, scratch, out),
            _ => search_dyn(self, query, k, scratch, out),
        }
    }

    /// `d²` of point `i` (same arithmetic as [`dist_sq`]).
    #[inline(always)]
    fn dist_of(&self, i: usize, query: &[f64]) -> f64 {
        let mut s = 0.0;
        for (j, q) in query.iter().enumerate() {
            let t = self.data[j * self.n + i] - q;
            s = if j == 0 { t * t } else { s + t * t };
        }
        s
    }
}

/// The `k` nearest rows of `points` (row-major `n × dim`) to `query` (Algorithm 1), sorted
/// ascending by (distance², index): ties in distance go to the lower training index, so the
/// result is deterministic. Writes `min(k, n)` neighbours into `out`, which is cleared first (pass
/// the same `Vec` again to avoid allocating). For many queries against the same points, build
/// [`Columns`] once instead (this transposes the points on every call).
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
    let mut scratch = Scratch::default();
    macro_rules! rows {
        ($($d:literal)*) => {
            match dim {
                $($d => {
                    let Ok(q) = <[f64; $d]>::try_from(query) else {
                        return;
                    };
                    rows_pass::<$d>(points, n, &q, k, &mut scratch.candidates);
                })*
                _ => {
                    // any other dimension: through the column layout
                    Columns::from_rows(points, dim).nearest(query, k, &mut scratch, out);
                    return;
                }
            }
        };
    }
    rows!(1 2 3 4 5 6 7 8 9 10);
    finish(
        &|i| dist_sq(&points[i * dim..(i + 1) * dim], query),
        n,
        k,
        &mut scratch.candidates,
        out,
    );
}

/// [`full_pass`] on row-major points: each block is first gathered into columns on the stack
/// (one query: no transposed copy of the whole set is worth making).
#[multiversion(targets("x86_64+avx2+fma"))]
fn rows_pass<const D: usize>(
    points: &[f64],
    n: usize,
    q: &[f64; D],
    k: usize,
    candidates: &mut Vec<u128>,
) {
    let cap = capacity(k);
    let mut bound = f64::INFINITY;
    let mut dist = [0.0f64; BLOCK];
    let mut cols = [[0.0f64; BLOCK]; D];
    let full = n / BLOCK;
    for round in 0..ROUNDS.min(full) {
        for b in (round..full).step_by(ROUNDS) {
            let start = b * BLOCK;
            let Some(block) = points.get(start * D..(start + BLOCK) * D) else {
                return;
            };
            for (i, row) in block.chunks_exact(D).enumerate() {
                for (j, &v) in row.iter().enumerate() {
                    cols[j][i] = v;
                }
            }
            let refs: [&[f64; BLOCK]; D] = std::array::from_fn(|j| &cols[j]);
            scan_block(&refs, q, bound, start, &mut dist, candidates);
            if candidates.len() >= cap {
                bound = compact(candidates, k);
            }
        }
    }
    let start = full * BLOCK;
    let Some(rest) = points.get(start * D..n * D) else {
        return;
    };
    for (i, row) in rest.chunks_exact(D).enumerate() {
        dist[i] = dist_sq(row, q);
    }
    filter(&dist[..n - start], start, bound, candidates);
}

/// One full block, held column by column: squared distances to `q` in groups of [`GROUP`],
/// and every point within `bound` pushed onto `candidates` (a group with none is skipped
/// whole). Inlined into both passes, so it is compiled with their target features.
#[inline(always)]
fn scan_block<const D: usize>(
    cols: &[&[f64; BLOCK]; D],
    q: &[f64; D],
    bound: f64,
    start: usize,
    dist: &mut [f64; BLOCK],
    candidates: &mut Vec<u128>,
) {
    for (g, group) in dist.chunks_exact_mut(GROUP).enumerate() {
        let base = g * GROUP;
        let mut hit = false;
        for (i, d) in group.iter_mut().enumerate() {
            let t = cols[0][base + i] - q[0];
            let mut s = t * t;
            for j in 1..D {
                let t = cols[j][base + i] - q[j];
                s += t * t;
            }
            *d = s;
            hit |= s <= bound;
        }
        if hit {
            for (i, &d) in group.iter().enumerate() {
                if d <= bound {
                    candidates.push(pack(d, start + base + i));
                }
            }
        }
    }
}

/// Keeps the `k` best candidates; returns the new bound (the k-th best distance).
#[inline(never)]
fn compact(candidates: &mut Vec<u128>, k: usize) -> f64 {
    candidates.select_nth_unstable(k - 1);
    candidates.truncate(k);
    let worst = candidates.iter().copied().max().unwrap_or(u128::MAX);
    let bits = (worst >> 32) as u64;
    if bits == u64::MAX {
        f64::INFINITY
    } else {
        f64::from_bits(bits)
    }
}

/// Offers the distances of points `base, base + 1, …`: keeps those with `d ≤ bound`.
#[inline(always)]
fn filter(dists: &[f64], base: usize, bound: f64, candidates: &mut Vec<u128>) {
    for (j, &d) in dists.iter().enumerate() {
        if d <= bound {
            candidates.push(pack(d, base + j));
        }
    }
}

/// The last step: NaN distances if fewer than `k` numbers were found (they rank last, by index),
/// then the sort and the output.
fn finish(
    dist_of: &dyn Fn(usize) -> f64,
    n: usize,
    k: usize,
    candidates: &mut Vec<u128>,
    out: &mut Vec<Neighbour>,
) {
    if candidates.len() < k {
        // only when fewer than k finite-or-infinite distances exist: the bound stayed +∞, so
        // every number is already a candidate, and NaNs fill up in index order
        for i in 0..n {
            if candidates.len() >= k {
                break;
            }
            if dist_of(i).is_nan() {
                candidates.push(pack(f64::NAN, i));
            }
        }
    }
    if candidates.len() > k {
        candidates.select_nth_unstable(k - 1);
        candidates.truncate(k);
    }
    candidates.sort_unstable();
    out.extend(candidates.iter().map(|&c| {
        let index = (c & u128::from(u32::MAX)) as usize;
        let bits = (c >> 32) as u64;
        let distance_sq = if bits == u64::MAX {
            dist_of(index)
        } else {
            f64::from_bits(bits)
        };
        Neighbour {
            distance_sq,
            index: index as u32,
        }
    }));
}

/// Most candidates kept before a selection tightens the bound.
fn capacity(k: usize) -> usize {
    k + (3 * k).max(BLOCK)
}

/// Blocks are visited in this many interleaved rounds (blocks `0, R, 2R, …`, then `1, R + 1, …`),
/// so the first ones sample the whole training set, whose rows come grouped by class: the bound
/// tightens early whatever the order of the data.
const ROUNDS: usize = 8;

/// The search with the dimension known at compile time (`1 ≤ k ≤ n`).
fn search<const D: usize>(
    cols: &Columns,
    query: &[f64],
    k: usize,
    scratch: &mut Scratch,
    out: &mut Vec<Neighbour>,
) {
    let Ok(q) = <[f64; D]>::try_from(query) else {
        return;
    };
    scratch.candidates.clear();
    full_pass::<D>(&cols.data, cols.n, &q, k, &mut scratch.candidates);
    finish(
        &|i| cols.dist_of(i, query),
        cols.n,
        k,
        &mut scratch.candidates,
        out,
    );
}

/// The pass of [`search`]: distances block by block (rounds of interleaved blocks, then the
/// partial last block), each group of [`GROUP`] filtered against the bound as it is computed.
#[multiversion(targets("x86_64+avx2+fma"))]
fn full_pass<const D: usize>(
    data: &[f64],
    n: usize,
    q: &[f64; D],
    k: usize,
    candidates: &mut Vec<u128>,
) {
    const ZERO: [f64; BLOCK] = [0.0; BLOCK];
    let cap = capacity(k);
    let mut bound = f64::INFINITY;
    let mut dist = [0.0f64; BLOCK];
    let full = n / BLOCK;
    for round in 0..ROUNDS.min(full) {
        for b in (round..full).step_by(ROUNDS) {
            let start = b * BLOCK;
            let mut cols = [&ZERO; D];
            for (j, col) in cols.iter_mut().enumerate() {
                let Some(Ok(c)) = data
                    .get(j * n + start..j * n + start + BLOCK)
                    .map(<&[f64; BLOCK]>::try_from)
                else {
                    return;
                };
                *col = c;
            }
            scan_block(&cols, q, bound, start, &mut dist, candidates);
            if candidates.len() >= cap {
                bound = compact(candidates, k);
            }
        }
    }
    let start = full * BLOCK;
    let m = n - start;
    for (j, &qj) in q.iter().enumerate() {
        let Some(col) = data.get(j * n + start..j * n + n) else {
            return;
        };
        for (d, &p) in dist[..m].iter_mut().zip(col) {
            let t = p - qj;
            *d = if j == 0 { t * t } else { *d + t * t };
        }
    }
    filter(&dist[..m], start, bound, candidates);
}

/// [`search`] for any dimension (same arithmetic and visiting order, not specialised).
fn search_dyn(
    cols: &Columns,
    query: &[f64],
    k: usize,
    scratch: &mut Scratch,
    out: &mut Vec<Neighbour>,
) {
    let cap = capacity(k);
    let mut bound = f64::INFINITY;
    let candidates = &mut scratch.candidates;
    candidates.clear();
    let mut dist = [0.0f64; BLOCK];
    let full = cols.n / BLOCK;
    let starts = (0..ROUNDS.min(full))
        .flat_map(|round| (round..full).step_by(ROUNDS))
        .map(|b| b * BLOCK)
        .chain(std::iter::once(full * BLOCK));
    for start in starts {
        let m = BLOCK.min(cols.n - start);
        for (i, d) in dist[..m].iter_mut().enumerate() {
            *d = cols.dist_of(start + i, query);
        }
        filter(&dist[..m], start, bound, candidates);
        if candidates.len() >= cap {
            bound = compact(candidates, k);
        }
    }
    finish(&|i| cols.dist_of(i, query), cols.n, k, candidates, out);
}

/// Most points in a leaf of a [`KdTree`].
const LEAF: usize = 12;

/// Highest dimension for which [`Index::new`] builds a [`KdTree`]; above it the brute-force
/// [`Columns`] scan is faster (measured on training sets, see `benches/core.rs`).
pub const TREE_MAX_DIM: usize = 8;

/// The bits of `x` as an unsigned integer ordered as [`f64::total_cmp`] orders the numbers.
#[inline(always)]
fn total_order_bits(x: f64) -> u64 {
    let b = x.to_bits();
    // negative numbers: every bit flipped (larger magnitude, smaller); others: the sign set
    if b >> 63 == 1 { !b } else { b | (1 << 63) }
}

/// One node of a [`KdTree`]: the points `start..end` of the tree order, and its children (none
/// for a leaf).
#[derive(Debug, Clone, Copy, PartialEq)]
struct Node {
    start: u32,
    end: u32,
    /// Children `(left, right)`; `left == 0` for a leaf (the root is node 0, never a child).
    left: u32,
    right: u32,
    /// The coordinate the node is split on (left: the lower half).
    axis: u32,
}

/// An exact k-d tree over fixed, finite training points: the same neighbours as
/// [`nearest_naive`], bit for bit (same distances, same order, ties to the lower training
/// index).
///
/// Every node splits its points at the median of its widest coordinate and keeps their tight
/// bounding box. A query descends nearer child first, keeps the `k` best `(d², index)` pairs
/// seen, and skips a node only when the squared distance from the query to its box exceeds the
/// k-th best distance so far. Both are exact: the box distance is computed with the same
/// operations in the same order as [`dist_sq`], with each coordinate's gap no larger than that
/// of any point in the box, and rounding is monotone, so it never exceeds the computed `d²` of a
/// point inside; and a node whose box distance *equals* the k-th best is still visited, since it
/// may hold a point at that same distance with a lower index.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct KdTree {
    dim: usize,
    /// Points in tree order, row-major.
    points: Vec<f64>,
    /// Training index of each point in tree order.
    index: Vec<u32>,
    nodes: Vec<Node>,
    /// Bounding box of each node: `dim` lower then `dim` upper coordinates.
    boxes: Vec<f64>,
}

impl KdTree {
    /// Builds the tree over row-major `n × dim` points (a trailing partial row is ignored).
    /// `None` when `dim == 0` or a coordinate is not finite (the brute force then applies: its
    /// order of NaN and infinite distances is not a tree's).
    pub fn new(points: &[f64], dim: usize) -> Option<Self> {
        if dim == 0 {
            return None;
        }
        let n = row_count(points, dim);
        let points = &points[..n * dim];
        if points.iter().any(|v| !v.is_finite()) {
            return None;
        }
        let mut order: Vec<u32> = (0..n as u32).collect();
        let mut tree = Self {
            dim,
            points: Vec::new(),
            index: Vec::new(),
            nodes: Vec::with_capacity(2 * n / LEAF + 1),
            boxes: Vec::new(),
        };
        tree.nodes.push(Node {
            start: 0,
            end: n as u32,
            left: 0,
            right: 0,
            axis: 0,
        });
        // breadth-first, with an explicit work list: node `id` covers `order[start..end]`
        let mut next = 0;
        let mut keys: Vec<u128> = Vec::with_capacity(n);
        let (mut lo, mut hi) = (vec![0.0; dim], vec![0.0; dim]);
        while next < tree.nodes.len() {
            let node = tree.nodes[next];
            let (start, end) = (node.start as usize, node.end as usize);
            lo.fill(f64::INFINITY);
            hi.fill(f64::NEG_INFINITY);
            for &i in &order[start..end] {
                let row = &points[i as usize * dim..(i as usize + 1) * dim];
                for j in 0..dim {
                    lo[j] = lo[j].min(row[j]);
                    hi[j] = hi[j].max(row[j]);
                }
            }
            tree.boxes.extend_from_slice(&lo);
            tree.boxes.extend_from_slice(&hi);
            if end - start > LEAF {
                // the widest coordinate (the lowest on a tie), split at the median by
                // (coordinate, index): a total order, so the tree is deterministic
                let mut axis = 0;
                for j in 1..dim {
                    if hi[j] - lo[j] > hi[axis] - lo[axis] {
                        axis = j;
                    }
                }
                let mid = (end - start) / 2;
                // the selection on integers whose order is (coordinate, index)
                keys.clear();
                keys.extend(order[start..end].iter().map(|&i| {
                    let c = points[i as usize * dim + axis];
                    (u128::from(total_order_bits(c)) << 32) | u128::from(i)
                }));
                keys.select_nth_unstable(mid);
                for (o, &key) in order[start..end].iter_mut().zip(&keys) {
                    *o = (key & u128::from(u32::MAX)) as u32;
                }
                let left = tree.nodes.len() as u32;
                tree.nodes.push(Node {
                    start: start as u32,
                    end: (start + mid) as u32,
                    left: 0,
                    right: 0,
                    axis: 0,
                });
                tree.nodes.push(Node {
                    start: (start + mid) as u32,
                    end: end as u32,
                    left: 0,
                    right: 0,
                    axis: 0,
                });
                tree.nodes[next].left = left;
                tree.nodes[next].right = left + 1;
                tree.nodes[next].axis = axis as u32;
            }
            next += 1;
        }
        tree.points = order
            .iter()
            .flat_map(|&i| {
                points[i as usize * dim..(i as usize + 1) * dim]
                    .iter()
                    .copied()
            })
            .collect();
        tree.index = order;
        Some(tree)
    }

    /// Dimension of the points.
    pub fn dim(&self) -> usize {
        self.dim
    }

    /// Number of points.
    pub fn len(&self) -> usize {
        self.index.len()
    }

    /// Whether there are no points.
    pub fn is_empty(&self) -> bool {
        self.index.is_empty()
    }

    /// The `k` nearest points to `query`, exactly as [`nearest_naive`] (sorted ascending by
    /// (distance², index), `min(k, n)` of them, into `out`, which is cleared first). A query with
    /// a non-finite coordinate, or of the wrong length, gives the brute force's answer.
    pub fn nearest(
        &self,
        query: &[f64],
        k: usize,
        scratch: &mut Scratch,
        out: &mut Vec<Neighbour>,
    ) {
        out.clear();
        let k = k.min(self.len());
        if k == 0 || query.len() != self.dim {
            return;
        }
        if query.iter().any(|v| !v.is_finite()) {
            // NaN and ∞ distances: the brute force's order (rare; not worth a tree path)
            let rows = self.rows_in_training_order();
            nearest(&rows, self.dim, query, k, out);
            return;
        }
        let keys = &mut scratch.candidates;
        macro_rules! dims {
            ($($d:literal)*) => {
                match self.dim {
                    $($d => {
                        let Ok(q) = <[f64; $d]>::try_from(query) else {
                            return;
                        };
                        self.descend::<$d>(&q, k, keys);
                    })*
                    _ => self.descend_dyn(0, query, &mut Best::new(keys, k)),
                }
            };
        }
        dims!(1 2 3 4 5 6 7 8);
        out.extend(keys.iter().map(|&c| Neighbour {
            distance_sq: f64::from_bits((c >> 32) as u64),
            index: (c & u128::from(u32::MAX)) as u32,
        }));
    }

    /// The points back in training order (row-major), for the brute-force fallback.
    fn rows_in_training_order(&self) -> Vec<f64> {
        let d = self.dim;
        let mut rows = vec![0.0; self.points.len()];
        for (t, &i) in self.index.iter().enumerate() {
            rows[i as usize * d..(i as usize + 1) * d]
                .copy_from_slice(&self.points[t * d..(t + 1) * d]);
        }
        rows
    }

    /// `d²` from `q` to the box of node `id` (see the type's docs for why it is a lower bound of
    /// every computed `d²` inside).
    #[inline(always)]
    fn box_distance<const D: usize>(&self, id: usize, q: &[f64; D]) -> f64 {
        let Some(b) = self.boxes.get(id * 2 * D..(id + 1) * 2 * D) else {
            return 0.0;
        };
        let mut s = 0.0;
        for j in 0..D {
            let (lo, hi) = (b[j], b[D + j]);
            let g = if q[j] < lo {
                lo - q[j]
            } else if q[j] > hi {
                q[j] - hi
            } else {
                0.0
            };
            s = if j == 0 { g * g } else { s + g * g };
        }
        s
    }

    /// The search with the dimension known at compile time: depth first, nearer child first,
    /// with an explicit stack of the farther children still to visit and their box distances.
    fn descend<const D: usize>(&self, q: &[f64; D], k: usize, keys: &mut Vec<u128>) {
        // in one dimension a leaf's points lie in order along the query's line, so which are
        // kept, pruned or merged first follows a pattern the branch predictor learns; in more,
        // those branches are mispredicted about every other time, and branch-free code (always
        // written, kept by advancing a length; selects) is faster (`benches/knn.rs`)
        if D == 1 {
            self.descend_with::<D, true>(q, &mut Best::new(keys, k));
        } else {
            self.descend_with::<D, false>(q, &mut Best::new(keys, k));
        }
    }

    /// [`KdTree::descend`] with branches on the data (`PREDICTABLE`) or without.
    fn descend_with<const D: usize, const PREDICTABLE: bool>(
        &self,
        q: &[f64; D],
        best: &mut Best<'_>,
    ) {
        // a median split halves a node, so the depth is below 32 for any u32 count of points
        let mut stack = [(0u32, 0.0f64); 64];
        let mut top = 1;
        while top > 0 {
            top -= 1;
            let (id, d_box) = stack[top];
            if best.beyond(d_box) {
                continue;
            }
            let mut id = id as usize;
            // down to a leaf, leaving the farther child of every node on the stack
            loop {
                let node = self.nodes[id];
                if node.left == 0 {
                    break;
                }
                let (a, b) = (node.left as usize, node.right as usize);
                // the nearer child along the split: the one whose side of the gap between the
                // two boxes holds the query; the other's box distance is computed
                let axis = node.axis as usize;
                let (Some(&a_hi), Some(&b_lo)) = (
                    self.boxes.get(a * 2 * D + D + axis),
                    self.boxes.get(b * 2 * D + axis),
                ) else {
                    break;
                };
                let a_nearer = q[axis] - a_hi < b_lo - q[axis];
                let (near, far) = (if a_nearer { a } else { b }, if a_nearer { b } else { a });
                let d_far = self.box_distance::<D>(far, q);
                push_if::<_, PREDICTABLE>(
                    &mut stack,
                    &mut top,
                    (far as u32, d_far),
                    !best.beyond(d_far),
                );
                // the near child's box lies in its parent's, so the parent's box distance bounds
                // it from below too (and was checked already)
                id = near;
            }
            let Some(node) = self.nodes.get(id) else {
                continue;
            };
            let (start, end) = (node.start as usize, node.end as usize);
            let (Some(rows), Some(index)) = (
                self.points.get(start * D..end * D),
                self.index.get(start..end),
            ) else {
                continue;
            };
            // the leaf's candidates against the bound it starts with, merged in at once: the
            // same k best as offering them one by one (a point beyond that bound is beyond the
            // k-th best either way), for one pass over the list instead of one per candidate
            let mut batch = [0u128; LEAF];
            let mut m = 0;
            for (row, &index) in rows.chunks_exact(D).zip(index) {
                let t = row[0] - q[0];
                let mut d = t * t;
                for j in 1..D {
                    let t = row[j] - q[j];
                    d += t * t;
                }
                let kept = !best.beyond(d);
                if !push_if::<_, PREDICTABLE>(&mut batch, &mut m, pack(d, index as usize), kept) {
                    // a leaf holds at most LEAF points; never lose one all the same
                    best.offer(d, index);
                }
            }
            best.merge::<PREDICTABLE>(&mut batch[..m]);
        }
    }

    /// [`KdTree::descend`] for any dimension (recursive, not specialised).
    fn descend_dyn(&self, id: usize, q: &[f64], best: &mut Best<'_>) {
        let d = self.dim;
        let node = self.nodes[id];
        if node.left == 0 {
            let (start, end) = (node.start as usize, node.end as usize);
            let rows = &self.points[start * d..end * d];
            for (row, &index) in rows.chunks_exact(d).zip(&self.index[start..end]) {
                best.offer(dist_sq(row, q), index);
            }
            return;
        }
        let box_distance = |id: usize| {
            let b = &self.boxes[id * 2 * d..(id + 1) * 2 * d];
            let mut s = 0.0;
            for (j, &qj) in q.iter().enumerate() {
                let (lo, hi) = (b[j], b[d + j]);
                let g = if qj < lo {
                    lo - qj
                } else if qj > hi {
                    qj - hi
                } else {
                    0.0
                };
                s = if j == 0 { g * g } else { s + g * g };
            }
            s
        };
        let (a, b) = (node.left as usize, node.right as usize);
        let (da, db) = (box_distance(a), box_distance(b));
        let ((near, d_near), (far, d_far)) = if db < da {
            ((b, db), (a, da))
        } else {
            ((a, da), (b, db))
        };
        if !best.beyond(d_near) {
            self.descend_dyn(near, q, best);
        }
        if !best.beyond(d_far) {
            self.descend_dyn(far, q, best);
        }
    }
}

/// The `k` best candidates of a tree search so far, sorted by (distance², index), and the bound
/// that prunes.
struct Best<'a> {
    /// Packed `(key << 32) | index`, ascending.
    keys: &'a mut Vec<u128>,
    k: usize,
    /// `+∞` until `k` are kept, then the k-th best distance.
    bound: f64,
}

impl<'a> Best<'a> {
    fn new(keys: &'a mut Vec<u128>, k: usize) -> Self {
        keys.clear();
        Self {
            keys,
            k,
            bound: f64::INFINITY,
        }
    }

    /// Whether a node at box distance `d` can hold none of the `k` nearest: strictly beyond the
    /// k-th best (at an equal distance a lower index could still win).
    #[inline(always)]
    fn beyond(&self, d: f64) -> bool {
        d > self.bound
    }

    /// Offers a point: kept when among the `k` best (by distance², then index).
    #[inline(always)]
    fn offer(&mut self, d: f64, index: u32) {
        if d > self.bound {
            return;
        }
        self.insert(pack(d, index as usize));
    }

    /// Merges candidates (packed keys, distinct from the kept ones, in any order; `batch` is
    /// sorted in place) into the `k` best: the list's tail moves once, by up to `batch.len()`
    /// places, from the back, skipping the largest of all that no longer fit. `PREDICTABLE`:
    /// with a comparison sort and branches, else with [`rank_sort`] and selects (the same
    /// result).
    fn merge<const PREDICTABLE: bool>(&mut self, batch: &mut [u128]) {
        match batch {
            [] => return,
            [c] => return self.insert(*c),
            _ if PREDICTABLE => batch.sort_unstable(),
            _ => rank_sort(batch),
        }
        let keys = &mut *self.keys;
        let (kept, m) = (keys.len(), batch.len());
        let n = (kept + m).min(self.k);
        // the largest `drop` of both lists are not written; keys[..i] and batch[..j] remain, and
        // write position w = i + j − drop stays at or after i, so no unread key is overwritten
        let (mut i, mut j, mut w, mut drop) = (kept, m, n, kept + m - n);
        keys.resize(n.max(kept), 0);
        while j > 0 {
            let b = batch[j - 1];
            let v = if PREDICTABLE {
                if i > 0 && keys[i - 1] > b {
                    i -= 1;
                    keys[i]
                } else {
                    j -= 1;
                    b
                }
            } else {
                // by selects; with no key left, 0 (no key is below it), so the batch's is taken
                let a = if i > 0 { keys[i - 1] } else { 0 };
                let from_keys = a > b;
                i -= usize::from(from_keys);
                j -= usize::from(!from_keys);
                if from_keys { a } else { b }
            };
            if drop > 0 {
                drop -= 1;
            } else {
                w -= 1;
                keys[w] = v;
            }
        }
        keys.truncate(n);
        self.refresh_bound();
    }

    /// Inserts a key known to be within the bound.
    #[inline(always)]
    fn insert(&mut self, c: u128) {
        let keys = &mut *self.keys;
        if keys.len() >= self.k {
            match keys.last() {
                Some(&w) if c < w => {
                    keys.pop();
                }
                _ => return,
            }
        }
        // insertion into the sorted list (k is small)
        keys.push(c);
        let mut i = keys.len() - 1;
        while i > 0 && keys[i - 1] > c {
            keys[i] = keys[i - 1];
            i -= 1;
        }
        keys[i] = c;
        self.refresh_bound();
    }

    /// The bound after a change of the list: the k-th best distance once `k` are kept.
    #[inline(always)]
    fn refresh_bound(&mut self) {
        if self.keys.len() >= self.k
            && let Some(&w) = self.keys.last()
        {
            self.bound = f64::from_bits((w >> 32) as u64);
        }
    }
}

/// Appends `value` to `slots[..*len]` when `keep`; `false` when there is no room. `PREDICTABLE`:
/// by a branch on `keep`; else written whatever `keep` and kept by advancing `len` (no branch
/// on the data).
#[inline(always)]
fn push_if<T, const PREDICTABLE: bool>(
    slots: &mut [T],
    len: &mut usize,
    value: T,
    keep: bool,
) -> bool {
    let Some(slot) = slots.get_mut(*len) else {
        return false;
    };
    if PREDICTABLE {
        if keep {
            *slot = value;
            *len += 1;
        }
    } else {
        *slot = value;
        *len += usize::from(keep);
    }
    true
}

/// Sorts up to [`LEAF`] keys by rank: each key's place is the number of keys below it.
/// Compares and additions only, no branch on the data, where a comparison sort's branches are
/// mispredicted about every other time. Distinct keys have the ranks `0..m`, whose sum is
/// `m(m − 1)/2`; equal keys share a rank and lower the sum, and are sorted as usual instead (as
/// are longer slices).
fn rank_sort(batch: &mut [u128]) {
    let m = batch.len();
    if m > LEAF {
        batch.sort_unstable();
        return;
    }
    let mut sorted = [0u128; LEAF];
    let mut rank_sum = 0;
    for &c in batch.iter() {
        let rank: usize = batch.iter().map(|&o| usize::from(o < c)).sum();
        rank_sum += rank;
        if let Some(slot) = sorted.get_mut(rank) {
            *slot = c;
        }
    }
    if rank_sum == m * (m.max(1) - 1) / 2 {
        batch.copy_from_slice(&sorted[..m]);
    } else {
        batch.sort_unstable();
    }
}

/// A k-NN search structure over fixed training points, exact in every case: a [`KdTree`] up to
/// [`TREE_MAX_DIM`] dimensions (when every coordinate is finite), else the brute-force
/// [`Columns`] scan. Both return what [`nearest_naive`] returns, bit for bit.
#[derive(Debug, Clone, PartialEq)]
pub enum Index {
    /// The k-d tree.
    Tree(KdTree),
    /// The brute-force scan.
    Scan(Columns),
}

impl Default for Index {
    fn default() -> Self {
        Self::Scan(Columns::default())
    }
}

impl Index {
    /// The index of row-major `n × dim` points (a trailing partial row is ignored).
    pub fn new(points: &[f64], dim: usize) -> Self {
        if dim <= TREE_MAX_DIM
            && let Some(tree) = KdTree::new(points, dim)
        {
            return Self::Tree(tree);
        }
        Self::Scan(Columns::from_rows(points, dim))
    }

    /// Dimension of the points.
    pub fn dim(&self) -> usize {
        match self {
            Self::Tree(t) => t.dim(),
            Self::Scan(c) => c.dim(),
        }
    }

    /// Number of points.
    pub fn len(&self) -> usize {
        match self {
            Self::Tree(t) => t.len(),
            Self::Scan(c) => c.len(),
        }
    }

    /// Whether there are no points.
    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }

    /// The `k` nearest points to `query`, exactly as [`nearest_naive`] (sorted ascending by
    /// (distance², index), `min(k, n)` of them, into `out`, which is cleared first).
    pub fn nearest(
        &self,
        query: &[f64],
        k: usize,
        scratch: &mut Scratch,
        out: &mut Vec<Neighbour>,
    ) {
        match self {
            Self::Tree(t) => t.nearest(query, k, scratch, out),
            Self::Scan(c) => c.nearest(query, k, scratch, out),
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

/// The first difference between a search's neighbours and [`nearest_naive`]'s (length, index or
/// the bits of a distance), or `None`: what every test of a search holds it to.
#[cfg(test)]
pub(crate) fn differs_from_naive(found: &[Neighbour], naive: &[Neighbour]) -> Option<String> {
    if found.len() != naive.len() {
        return Some(format!("{} neighbours, naive {}", found.len(), naive.len()));
    }
    found
        .iter()
        .zip(naive)
        .position(|(a, b)| a.index != b.index || a.distance_sq.to_bits() != b.distance_sq.to_bits())
        .map(|i| format!("neighbour {i}: {:?}, naive {:?}", found[i], naive[i]))
}

/// Class probabilities and majority class of one query (Eqs. B.2 and 20).
#[derive(Debug, Clone, PartialEq)]
pub struct Votes {
    /// `p(c_j)` for `j = 0..n_classes`: share of the counted neighbours in class `j` (Eq. B.2).
    pub probabilities: Vec<f64>,
    /// The majority-vote class `ĉ_MV = argmax_j p(c_j)` (Eq. 20).
    pub majority: usize,
}

/// Eq. B.2: `p(c_j)` = share of the first `k` neighbours whose class `labels\[index\]` is `j`;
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
    fn total_order_bits_order_as_total_cmp() {
        let xs = [
            f64::NEG_INFINITY,
            -1e300,
            -2.5,
            -f64::MIN_POSITIVE,
            -0.0,
            0.0,
            5e-324,
            1.0,
            1.0 + f64::EPSILON,
            f64::MAX,
            f64::INFINITY,
        ];
        for a in xs {
            for b in xs {
                assert_eq!(
                    total_order_bits(a).cmp(&total_order_bits(b)),
                    a.total_cmp(&b),
                    "{a} vs {b}"
                );
            }
        }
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
            assert_eq!(differs_from_naive(&out, &naive), None);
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
    fn tree_hand_examples_and_non_finite_inputs() {
        // the 1-D ties of `hand_example_with_ties`, through the tree
        let pts = [2.0, -1.0, 1.0, 0.0, 3.0, 1.0];
        let tree = KdTree::new(&pts, 1).expect("finite");
        let (mut scratch, mut out) = (Scratch::default(), Vec::new());
        tree.nearest(&[0.0], 4, &mut scratch, &mut out);
        assert_eq!(out, vec![nb(0.0, 3), nb(1.0, 1), nb(1.0, 2), nb(1.0, 5)]);
        tree.nearest(&[0.0], 25, &mut scratch, &mut out);
        assert_eq!(out, nearest_naive(&pts, 1, &[0.0], 25));
        // a non-finite query: the brute force's order
        for q in [f64::NAN, f64::INFINITY] {
            tree.nearest(&[q], 3, &mut scratch, &mut out);
            let naive = nearest_naive(&pts, 1, &[q], 3);
            assert_eq!(differs_from_naive(&out, &naive), None);
        }
        // wrong query length, k = 0, no points: nothing
        tree.nearest(&[0.0, 1.0], 3, &mut scratch, &mut out);
        assert!(out.is_empty());
        tree.nearest(&[0.0], 0, &mut scratch, &mut out);
        assert!(out.is_empty());
        let empty = KdTree::new(&[], 2).expect("no points");
        empty.nearest(&[0.0, 0.0], 3, &mut scratch, &mut out);
        assert!(out.is_empty() && empty.is_empty());
        // non-finite points: no tree; the index scans
        assert!(KdTree::new(&[0.0, f64::NAN], 1).is_none());
        assert!(KdTree::new(&pts, 0).is_none());
        assert!(matches!(Index::new(&[0.0, f64::NAN], 1), Index::Scan(_)));
        assert!(matches!(Index::new(&pts, 1), Index::Tree(_)));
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

    /// `n × dim` points in three shifted clusters, their rows grouped by cluster as a training
    /// set's are by class (on a grid of quarters when `grid`: many exact ties), and the uniform
    /// generator (xorshift from `seed`) that drew them, for the queries.
    fn clustered(n: usize, dim: usize, grid: bool, seed: u64) -> (Vec<f64>, impl FnMut() -> f64) {
        let mut state = seed | 1;
        let mut next = move || {
            state ^= state << 13;
            state ^= state >> 7;
            state ^= state << 17;
            (state >> 11) as f64 / (1u64 << 53) as f64
        };
        let pts = (0..n * dim)
            .map(|i| {
                let v = next() + 3.0 * ((i / dim) * 3 / n.max(1)) as f64;
                if grid { (v * 4.0).round() } else { v }
            })
            .collect();
        (pts, next)
    }

    proptest! {
        #![proptest_config(ProptestConfig::with_cases(500))]

        #[test]
        fn both_pushes_keep_the_same_prefix(values in prop::collection::vec((0u8..9, any::<bool>()), 0..12)) {
            let (mut branchy, mut free) = ([0u8; 8], [0u8; 8]);
            let (mut a, mut b) = (0, 0);
            for &(v, keep) in &values {
                let room = a < 8;
                prop_assert_eq!(push_if::<_, true>(&mut branchy, &mut a, v, keep), room);
                prop_assert_eq!(push_if::<_, false>(&mut free, &mut b, v, keep), room);
                prop_assert_eq!(a, b);
            }
            let kept: Vec<u8> = values.iter().filter(|p| p.1).map(|p| p.0).take(8).collect();
            prop_assert_eq!(&branchy[..a], &kept[..]);
            prop_assert_eq!(&free[..b], &kept[..]);
        }

        #[test]
        fn the_rank_sort_sorts_as_sort_unstable_repeats_included(
            keys in prop::collection::vec(prop_oneof![0u128..6, any::<u128>()], 0..LEAF + 4),
        ) {
            let (mut ranked, mut sorted) = (keys.clone(), keys);
            rank_sort(&mut ranked);
            sorted.sort_unstable();
            prop_assert_eq!(ranked, sorted);
        }

        #[test]
        fn a_merged_batch_keeps_what_one_by_one_offers_keep(
            k in 1usize..25,
            rounds in prop::collection::vec(prop::collection::vec((0u8..20, any::<bool>()), 0..14), 1..8),
        ) {
            // distances from a small set, so ties are common; each point offered once; merged
            // with branches (a) and with selects (c)
            let (mut merged, mut single, mut selected) = (Vec::new(), Vec::new(), Vec::new());
            let mut a = Best::new(&mut merged, k);
            let mut b = Best::new(&mut single, k);
            let mut c = Best::new(&mut selected, k);
            let mut index = 0u32;
            for round in &rounds {
                let mut batch = Vec::new();
                for &(d, _) in round {
                    let d = f64::from(d) * 0.25;
                    // the batch is filtered by the bound it starts with, as the tree's leaves are
                    if !a.beyond(d) {
                        batch.push(pack(d, index as usize));
                    }
                    b.offer(d, index);
                    index += 1;
                }
                // the batch in the order the leaf gave, reversed on a flag
                if round.first().is_some_and(|&(_, reversed)| reversed) {
                    batch.reverse();
                }
                let mut same_batch = batch.clone();
                a.merge::<true>(&mut batch);
                c.merge::<false>(&mut same_batch);
                prop_assert_eq!(&*a.keys, &*b.keys);
                prop_assert_eq!(a.bound.to_bits(), b.bound.to_bits());
                prop_assert_eq!(&*c.keys, &*b.keys);
                prop_assert_eq!(c.bound.to_bits(), b.bound.to_bits());
            }
        }

        #[test]
        fn nearest_equals_naive((pts, dim, q) in cloud(), k in 1usize..25) {
            let mut out = vec![nb(7.0, 7)];
            nearest(&pts, dim, &q, k, &mut out);
            let naive = nearest_naive(&pts, dim, &q, k);
            prop_assert_eq!(out.len(), k.min(pts.len() / dim));
            prop_assert_eq!(differs_from_naive(&out, &naive), None);
            for w in out.windows(2) {
                prop_assert!(
                    w[0].distance_sq < w[1].distance_sq
                        || (w[0].distance_sq == w[1].distance_sq && w[0].index < w[1].index)
                );
            }
        }

        #[test]
        fn columns_equal_naive_on_large_clustered_sets(
            dim in 1usize..12,
            n in 0usize..3000,
            k in 1usize..40,
            grid in any::<bool>(),
            seed in any::<u64>(),
        ) {
            let (pts, mut next) = clustered(n, dim, grid, seed);
            let q: Vec<f64> = (0..dim).map(|_| 3.0 * next() + 1.0).collect();
            let cols = Columns::from_rows(&pts, dim);
            let mut out = Vec::new();
            cols.nearest(&q, k, &mut Scratch::default(), &mut out);
            let naive = nearest_naive(&pts, dim, &q, k);
            prop_assert_eq!(differs_from_naive(&out, &naive), None);
        }

        #[test]
        fn tree_equals_naive((pts, dim, q) in cloud(), k in 1usize..25) {
            let naive = nearest_naive(&pts, dim, &q, k);
            let tree = KdTree::new(&pts, dim).expect("finite points");
            let index = Index::new(&pts, dim);
            prop_assert_eq!(matches!(index, Index::Tree(_)), dim <= TREE_MAX_DIM);
            let mut scratch = Scratch::default();
            for search in [&Index::Tree(tree), &index] {
                let mut out = vec![nb(7.0, 7)];
                search.nearest(&q, k, &mut scratch, &mut out);
                prop_assert_eq!(differs_from_naive(&out, &naive), None);
            }
        }

        #[test]
        fn tree_equals_naive_on_large_clustered_sets(
            dim in 1usize..10,
            n in 0usize..3000,
            k in 1usize..40,
            grid in any::<bool>(),
            seed in any::<u64>(),
        ) {
            let (pts, mut next) = clustered(n, dim, grid, seed);
            let tree = KdTree::new(&pts, dim).expect("finite points");
            let mut scratch = Scratch::default();
            let mut out = Vec::new();
            // several queries per set: inside the clusters, between them, far outside
            for _ in 0..8 {
                let q: Vec<f64> = (0..dim).map(|_| 12.0 * next() - 3.0).collect();
                let q: Vec<f64> = if grid { q.iter().map(|v| v.round()).collect() } else { q };
                tree.nearest(&q, k, &mut scratch, &mut out);
                let naive = nearest_naive(&pts, dim, &q, k);
                prop_assert_eq!(differs_from_naive(&out, &naive), None);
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
}
