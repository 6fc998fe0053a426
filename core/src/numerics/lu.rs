//! Dense LU factorisation with partial pivoting, for the tiny systems (n ≤ ~10) of plant models.
//! Factorising and solving allocate nothing once the factorisation exists, so the integrator can
//! refactorise in its inner loop.

use crate::Scalar;

/// An LU factorisation `P A = L U` of a square `f64` matrix.
#[derive(Debug, Clone)]
pub struct DenseLu {
    n: usize,
    lu: Vec<f64>,
    /// Row swapped with row k at elimination step k.
    swaps: Vec<usize>,
    /// The reciprocals of the pivots (the diagonal of U): a division each, once per factorisation
    /// instead of once per solve.
    inverse_pivots: Vec<f64>,
}

impl DenseLu {
    /// Factorises the row-major `n × n` matrix `a`.
    ///
    /// Returns `None` when a pivot is zero, non-finite or below `1e-14` times the largest entry
    /// (numerically singular).
    pub fn factor(a: &[f64], n: usize) -> Option<Self> {
        let mut lu = Self {
            n,
            lu: vec![0.0; n * n],
            swaps: vec![0; n],
            inverse_pivots: vec![0.0; n],
        };
        lu.refactor(a).then_some(lu)
    }

    /// Factorises `a` (same size) into this value's storage; `false` when singular (the stored
    /// factorisation is then unusable).
    pub fn refactor(&mut self, a: &[f64]) -> bool {
        let n = self.n;
        debug_assert_eq!(a.len(), n * n);
        self.lu.copy_from_slice(a);
        let lu = &mut self.lu;
        let scale = lu.iter().fold(0.0_f64, |m, v| m.max(v.abs()));
        if !scale.is_finite() || scale == 0.0 {
            return false;
        }
        for k in 0..n {
            let (mut p, mut pivot) = (k, -1.0);
            for i in k..n {
                let v = lu[i * n + k].abs();
                if v > pivot {
                    (p, pivot) = (i, v);
                }
            }
            if !pivot.is_finite() || pivot <= 1e-14 * scale {
                return false;
            }
            self.swaps[k] = p;
            if p != k {
                for j in 0..n {
                    lu.swap(k * n + j, p * n + j);
                }
            }
            let inverse = 1.0 / lu[k * n + k];
            self.inverse_pivots[k] = inverse;
            for i in k + 1..n {
                let f = lu[i * n + k] * inverse;
                lu[i * n + k] = f;
                for j in k + 1..n {
                    lu[i * n + j] -= f * lu[k * n + j];
                }
            }
        }
        true
    }

    /// Solves `A x = b` in place; `b` may carry derivative parts (the matrix is constant).
    pub fn solve<D: Scalar>(&self, b: &mut [D]) {
        let n = self.n;
        debug_assert_eq!(b.len(), n);
        for k in 0..n {
            b.swap(k, self.swaps[k]);
        }
        for i in 0..n {
            for j in 0..i {
                let (l, bj) = (self.lu[i * n + j], b[j]);
                b[i] -= bj * l;
            }
        }
        for i in (0..n).rev() {
            for j in i + 1..n {
                let (u, bj) = (self.lu[i * n + j], b[j]);
                b[i] -= bj * u;
            }
            b[i] *= self.inverse_pivots[i];
        }
    }
}

/// [`DenseLu`] for a matrix whose size is known at compile time: the same algorithm and the same
/// floating-point operations in the same order (so the same results bit for bit), on stack arrays
/// with no bounds checks left in the loops. The integrator's hot path for small plants.
#[derive(Debug, Clone, Copy)]
pub struct FixedLu<const N: usize> {
    lu: [[f64; N]; N],
    /// The row swaps of the elimination composed: row `i` of the pivoted system is row `order[i]` of the original.
    order: [usize; N],
    /// The reciprocals of the pivots, as [`DenseLu`]'s.
    inverse_pivots: [f64; N],
}

impl<const N: usize> Default for FixedLu<N> {
    fn default() -> Self {
        Self {
            lu: [[0.0; N]; N],
            order: std::array::from_fn(|i| i),
            inverse_pivots: [0.0; N],
        }
    }
}

impl<const N: usize> FixedLu<N> {
    /// Factorises `I − c J` for `J` row-major `N × N` (the implicit steps' matrix, `c = γh`);
    /// `false` when singular.
    #[inline]
    pub fn refactor_identity_minus(&mut self, c: f64, jac: &[f64]) -> bool {
        let mut matrix = [[0.0; N]; N];
        for (i, row) in matrix.iter_mut().enumerate() {
            for (j, m) in row.iter_mut().enumerate() {
                *m = -c * jac[i * N + j];
            }
        }
        for i in 0..N {
            matrix[i][i] += 1.0;
        }
        self.refactor(&matrix)
    }

    /// Factorises `a` into this value's storage; `false` when singular, exactly as
    /// [`DenseLu::refactor`] (the stored factorisation is then unusable).
    #[inline]
    pub fn refactor(&mut self, a: &[[f64; N]; N]) -> bool {
        self.lu = *a;
        self.order = std::array::from_fn(|i| i);
        let lu = &mut self.lu;
        let scale = lu.iter().flatten().fold(0.0_f64, |m, v| m.max(v.abs()));
        if !scale.is_finite() || scale == 0.0 {
            return false;
        }
        for k in 0..N {
            let (mut p, mut pivot) = (k, -1.0);
            for i in k..N {
                let v = lu[i][k].abs();
                if v > pivot {
                    (p, pivot) = (i, v);
                }
            }
            if !pivot.is_finite() || pivot <= 1e-14 * scale {
                return false;
            }
            if p != k {
                lu.swap(k, p);
            }
            self.order.swap(k, p);
            let inverse = 1.0 / lu[k][k];
            self.inverse_pivots[k] = inverse;
            let pivot_row = lu[k];
            for row in lu.iter_mut().skip(k + 1) {
                let f = row[k] * inverse;
                row[k] = f;
                for j in k + 1..N {
                    row[j] -= f * pivot_row[j];
                }
            }
        }
        true
    }

    /// Solves `A x = b` in place (as [`DenseLu::solve`] for `f64`).
    #[inline]
    pub fn solve(&self, b: &mut [f64; N]) {
        *b = self.order.map(|r| b[r]);
        self.solve_ordered(b);
    }

    /// The pivot order: row `i` of the pivoted system is row `order()[i]` of `A`.
    #[inline]
    pub fn order(&self) -> &[usize; N] {
        &self.order
    }

    /// Solves `A x = b` in place, `b` given in [`Self::order`] (`b[i]` is the original row
    /// `order()[i]`): [`Self::solve`] without its gather, for a caller that builds `b` in that
    /// order anyway; `x` comes out in the original order.
    #[inline]
    pub fn solve_ordered(&self, b: &mut [f64; N]) {
        for i in 0..N {
            for j in 0..i {
                let (l, bj) = (self.lu[i][j], b[j]);
                b[i] -= bj * l;
            }
        }
        for i in (0..N).rev() {
            for j in i + 1..N {
                let (u, bj) = (self.lu[i][j], b[j]);
                b[i] -= bj * u;
            }
            b[i] *= self.inverse_pivots[i];
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use num_dual::Dual64;

    #[test]
    fn solves_a_pivoting_system() {
        // needs row swaps: the (0,0) entry is zero
        let a = [0.0, 2.0, 1.0, 1.0, 1.0, 0.0, 2.0, 0.0, 3.0];
        let lu = DenseLu::factor(&a, 3).expect("regular");
        let x = [1.0, -2.0, 0.5];
        let mut b: Vec<f64> = (0..3)
            .map(|i| (0..3).map(|j| a[i * 3 + j] * x[j]).sum())
            .collect();
        lu.solve(&mut b);
        for (bi, xi) in b.iter().zip(x) {
            assert!((bi - xi).abs() < 1e-14);
        }
    }

    #[test]
    fn refactor_reuses_storage() {
        let mut lu = DenseLu::factor(&[2.0, 0.0, 0.0, 4.0], 2).expect("regular");
        assert!(lu.refactor(&[0.0, 1.0, 1.0, 0.0]));
        let mut b = [3.0, 5.0];
        lu.solve(&mut b);
        assert_eq!(b, [5.0, 3.0]);
        assert!(!lu.refactor(&[1.0, 1.0, 1.0, 1.0]));
    }

    #[test]
    fn solves_dual_right_hand_sides_linearly() {
        let a = [4.0, 1.0, 1.0, 3.0];
        let lu = DenseLu::factor(&a, 2).expect("regular");
        let mut b = [Dual64::new(1.0, 2.0), Dual64::new(2.0, -1.0)];
        lu.solve(&mut b);
        // A⁻¹ = 1/11 [3 −1; −1 4]
        assert!((b[0].re - 1.0 / 11.0).abs() < 1e-15);
        assert!((b[1].re - 7.0 / 11.0).abs() < 1e-15);
        assert!((b[0].eps - 7.0 / 11.0).abs() < 1e-15);
        assert!((b[1].eps + 6.0 / 11.0).abs() < 1e-15);
    }

    #[test]
    fn fixed_size_matches_dense_bit_for_bit() {
        let mut state = 0x9E37_79B9_7F4A_7C15u64;
        let mut next = move || {
            state ^= state << 13;
            state ^= state >> 7;
            state ^= state << 17;
            (state >> 11) as f64 / (1u64 << 53) as f64 - 0.5
        };
        let mut pivoted = 0;
        for _ in 0..200 {
            let a: Vec<f64> = (0..16).map(|_| next()).collect();
            let mut fixed = FixedLu::<4>::default();
            let mut rows = [[0.0; 4]; 4];
            for (i, row) in rows.iter_mut().enumerate() {
                row.copy_from_slice(&a[i * 4..i * 4 + 4]);
            }
            let dense = DenseLu::factor(&a, 4);
            assert_eq!(fixed.refactor(&rows), dense.is_some());
            let Some(dense) = dense else { continue };
            let mut b1: Vec<f64> = (0..4).map(|_| next()).collect();
            let mut b2 = [b1[0], b1[1], b1[2], b1[3]];
            // the same right-hand side given in pivot order
            let mut b3 = fixed.order().map(|r| b2[r]);
            pivoted += usize::from(fixed.order() != &[0, 1, 2, 3]);
            dense.solve(&mut b1);
            fixed.solve(&mut b2);
            fixed.solve_ordered(&mut b3);
            for ((x, y), z) in b1.iter().zip(&b2).zip(&b3) {
                assert_eq!(x.to_bits(), y.to_bits());
                assert_eq!(x.to_bits(), z.to_bits());
            }
        }
        assert!(pivoted > 150, "{pivoted} of 200 systems pivoted");
        let mut fixed = FixedLu::<2>::default();
        assert!(!fixed.refactor(&[[1.0, 2.0], [2.0, 4.0]]));
        assert!(!fixed.refactor(&[[0.0; 2]; 2]));
    }

    #[test]
    fn rejects_singular_matrices() {
        assert!(DenseLu::factor(&[1.0, 2.0, 2.0, 4.0], 2).is_none());
        assert!(DenseLu::factor(&[0.0; 4], 2).is_none());
        assert!(DenseLu::factor(&[f64::NAN, 0.0, 0.0, 1.0], 2).is_none());
    }
}
