//! The coefficients of the SDIRK method (Hairer & Wanner, *Solving ODEs II*, Table 6.5, γ = 1/4):
//! five stages, stiffly accurate, order 4 with an embedded order-3 solution for the error
//! estimate.

/// The diagonal coefficient γ of every stage.
pub(super) const GAMMA: f64 = 0.25;
/// Number of stages.
pub(super) const STAGES: usize = 5;
/// The coefficients `a_sj`; the last row is also the weights `b` (stiffly accurate).
pub(super) const A: [[f64; STAGES]; STAGES] = [
    [0.25, 0.0, 0.0, 0.0, 0.0],
    [0.5, 0.25, 0.0, 0.0, 0.0],
    [17.0 / 50.0, -1.0 / 25.0, 0.25, 0.0, 0.0],
    [371.0 / 1360.0, -137.0 / 2720.0, 15.0 / 544.0, 0.25, 0.0],
    [25.0 / 24.0, -49.0 / 48.0, 125.0 / 16.0, -85.0 / 12.0, 0.25],
];
/// Order-3 embedded weights.
pub(super) const B_HAT: [f64; STAGES] =
    [59.0 / 48.0, -17.0 / 96.0, 225.0 / 32.0, -85.0 / 12.0, 0.0];

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn tableau_satisfies_the_order_conditions() {
        let b = A[STAGES - 1];
        let c: Vec<f64> = A.iter().map(|r| r.iter().sum()).collect();
        let dot = |p: &[f64], q: &[f64]| p.iter().zip(q).map(|(a, b)| a * b).sum::<f64>();
        let ac: Vec<f64> = A.iter().map(|r| dot(r, &c)).collect();
        let c2: Vec<f64> = c.iter().map(|v| v * v).collect();
        let c3: Vec<f64> = c.iter().map(|v| v * v * v).collect();
        let cac: Vec<f64> = c.iter().zip(&ac).map(|(a, b)| a * b).collect();
        let ac2: Vec<f64> = A.iter().map(|r| dot(r, &c2)).collect();
        let aac: Vec<f64> = A.iter().map(|r| dot(r, &ac)).collect();
        let ones = [1.0; STAGES];
        let order4 = [
            (dot(&b, &ones), 1.0),
            (dot(&b, &c), 0.5),
            (dot(&b, &c2), 1.0 / 3.0),
            (dot(&b, &ac), 1.0 / 6.0),
            (dot(&b, &c3), 0.25),
            (dot(&b, &cac), 0.125),
            (dot(&b, &ac2), 1.0 / 12.0),
            (dot(&b, &aac), 1.0 / 24.0),
        ];
        for (got, want) in order4 {
            assert!((got - want).abs() < 1e-13, "{got} vs {want}");
        }
        let order3 = [
            (dot(&B_HAT, &ones), 1.0),
            (dot(&B_HAT, &c), 0.5),
            (dot(&B_HAT, &c2), 1.0 / 3.0),
            (dot(&B_HAT, &ac), 1.0 / 6.0),
        ];
        for (got, want) in order3 {
            assert!((got - want).abs() < 1e-13, "{got} vs {want}");
        }
    }
}
