//! Diesel case tests: the test vectors of docs/diesel-test-vectors.md, the closed-form oxygen
//! fractions against the integrated ODE, the steady state against long simulations from the
//! reference start (grids and seeded Monte Carlo draws), convergence over the design box and the
//! ±3σ boxes, sensitivities (AD through the steady state vs central differences) and timing.
//!
//! Full-size runs are `#\[ignore\]`d: `cargo test --release --lib model::diesel -- --ignored
//! --nocapture`.

use rand::SeedableRng;
use rayon::prelude::*;

use super::*;
use crate::model::Plant;
use crate::numerics::ode::{OdeOptions, integrate};
use crate::numerics::{OdeSystem, Problem, SteadySystem};

fn plant() -> Diesel {
    Diesel::new()
}

const RPM: f64 = std::f64::consts::PI / 30.0;

/// A design from the model's own inputs: u_δ \[mg/cycle\], EGR \[%\], VGT \[%\], speed \[rpm\].
fn design_from_model_inputs(u_delta: f64, egr: f64, vgt: f64, n_e: f64) -> [f64; 4] {
    [
        1e-6 * u_delta * n_e * 6.0 / 120.0,
        egr / 100.0,
        vgt / 100.0,
        n_e,
    ]
}

/// Outputs `[p_im, p_em, ω_t, W_c, x_egr]` and the steady point at `(u, ξ)`.
fn outputs_at(d: &Diesel, u: &[f64], xi: &[f64]) -> ([f64; 5], SteadyPoint) {
    let x = d.steady_state(u, xi).expect("steady state");
    let mut y = [0.0; 5];
    d.outputs(&x, u, xi, &mut y);
    (y, d.steady_point(u, xi).expect("steady point"))
}

/// `got` within 1 % of `want`, or within half a unit of the table's last printed digit
/// (`printed`) where that is coarser.
fn close(got: f64, want: f64, printed: f64, what: &str) {
    let tol = (0.01 * want.abs()).max(0.5 * printed);
    assert!(
        (got - want).abs() <= tol,
        "{what}: {got} vs table {want} (tolerance {tol})"
    );
}

/// Checks `[p_im bar, p_em bar, ω_t rad/s, W_c kg/s, x_egr]` against a table row.
fn check_row(y: &[f64; 5], row: [f64; 5], what: &str) {
    let printed = [1e-3, 1e-3, 1.0, 1e-4, 1e-3];
    let got = [y[0] / 1e5, y[1] / 1e5, y[2], y[3], y[4]];
    let names = ["p_im", "p_em", "omega_t", "w_c", "x_egr"];
    for i in 0..5 {
        close(got[i], row[i], printed[i], &format!("{what} {}", names[i]));
    }
}

#[test]
fn spec_is_consistent() {
    let d = plant();
    let spec = d.spec();
    spec.validate().expect("valid spec");
    assert_eq!(spec.id, "diesel");
    assert_eq!(spec.n_faults(), 4);
    assert_eq!(spec.anticipated(), ANTICIPATED_XI.to_vec());
    let ids: Vec<&str> = spec.scenarios.iter().map(|s| s.id.as_str()).collect();
    assert_eq!(
        ids,
        [
            "healthy",
            "intake_leak",
            "exhaust_leak",
            "vgt_drift",
            "egr_drift"
        ]
    );
    let names: Vec<&str> = spec.outputs.iter().map(|o| o.name.as_str()).collect();
    assert_eq!(names, ["p_im", "p_em", "omega_t", "w_c", "x_egr"]);
    // σ from Table 6's variances; ω_t's is 9.0e6 rpm² = 3000 rpm
    assert!((spec.outputs[2].noise_sd - 3000.0 * RPM).abs() < 1e-9);
    assert!((spec.outputs[0].noise_sd - 5.8e7_f64.sqrt()).abs() < 1e-9);
    assert_eq!(spec.states[0].upper, Some(2.5e5));
    assert_eq!(spec.states[1].upper, Some(2.75e5));
    assert_eq!(spec.inputs[3].unit, "rpm");
    assert_eq!(spec.test, TestSpec::Steady { samples: 10 });
    // leak radius variance in m² (0.40 mm²), drift variance 0.014
    assert_eq!(
        spec.scenarios[1].xi[0],
        Distribution::Normal {
            mean: 6.32e-3,
            variance: 0.40e-6
        }
    );
    assert_eq!(
        spec.scenarios[3].xi[2],
        Distribution::Normal {
            mean: 0.40,
            variance: 0.014
        }
    );
    assert!(crate::model::cases::builtin("diesel").is_some());
    assert!(crate::model::cases::CASE_IDS.contains(&"diesel"));
}

#[test]
fn reference_and_mid_points_match_the_test_vectors() {
    let d = plant();
    let rows: [([f64; 4], [f64; 5]); 7] = [
        (
            design_from_model_inputs(110.0, 80.0, 75.0, 1500.0),
            [1.496, 1.536, 6260.0, 0.2445, 0.054],
        ),
        (
            design_from_model_inputs(110.0, 80.0, 30.0, 1500.0),
            [1.850, 2.124, 7152.0, 0.2345, 0.259],
        ),
        (
            [0.0100, 0.55, 0.65, 1250.0],
            [1.727, 1.688, 6938.0, 0.2501, 0.0],
        ),
        (
            [0.0100, 0.55, 0.45, 1500.0],
            [1.957, 2.104, 7730.0, 0.2914, 0.127],
        ),
        (
            [0.0100, 0.80, 0.40, 1500.0],
            [1.986, 2.168, 7731.0, 0.2815, 0.168],
        ),
        (
            [0.0150, 0.50, 0.40, 1800.0],
            [2.815, 3.277, 10218.0, 0.4442, 0.202],
        ),
        (
            [0.0030, 0.50, 0.50, 1000.0],
            [1.067, 1.134, 2795.0, 0.1067, 0.165],
        ),
    ];
    for (u, row) in rows {
        let (y, _) = outputs_at(&d, &u, &NOMINAL_XI);
        check_row(&y, row, &format!("{u:?}"));
    }
    // the box centre has p_im > p_em: no EGR flow at all
    let (y, _) = outputs_at(&d, &[0.0100, 0.55, 0.65, 1250.0], &NOMINAL_XI);
    assert_eq!(y[4], 0.0);
    // extreme corner: only pressures and speed are tabulated
    let (y, _) = outputs_at(&d, &[0.0189, 0.10, 0.30, 2000.0], &NOMINAL_XI);
    close(y[0] / 1e5, 3.53, 0.01, "extreme p_im");
    close(y[1] / 1e5, 6.13, 0.01, "extreme p_em");
    close(y[2], 12537.0, 1.0, "extreme omega_t");
    // oxygen fractions at reference B and at the mid point with EGR at 80 %
    // (docs/diesel-test-vectors.md §1)
    let (_, b) = outputs_at(&d, &rows[1].0, &NOMINAL_XI);
    close(b.state[2], 0.1997, 1e-4, "B X_Oim");
    close(b.state[3], 0.1090, 1e-4, "B X_Oem");
    let (_, m) = outputs_at(&d, &rows[4].0, &NOMINAL_XI);
    close(m.state[2], 0.2106, 1e-4, "mid X_Oim");
    close(m.state[3], 0.1078, 1e-4, "mid X_Oem");
    close(m.air_path.w_egr, 0.0570, 1e-4, "mid W_egr");
}

#[test]
fn fault_table_at_the_mid_point() {
    let d = plant();
    let u = [0.0100, 0.80, 0.40, 1500.0];
    let with = |k: usize, v: f64| {
        let mut xi = NOMINAL_XI;
        xi[k] = v;
        xi
    };
    let (nominal, _) = outputs_at(&d, &u, &NOMINAL_XI);
    // (ξ, [p_im, p_em, ω_t, W_c, x_egr], W_egr, W_leak)
    type Row = ([f64; 6], [f64; 5], f64, Option<f64>);
    let rows: [Row; 7] = [
        (
            with(0, 6.32e-3),
            [1.420, 1.669, 5825.0, 0.2197, 0.226],
            0.0643,
            Some(0.0383),
        ),
        (
            with(1, 6.32e-3),
            [1.455, 1.625, 5833.0, 0.2035, 0.191],
            0.0480,
            Some(0.0272),
        ),
        (
            with(2, 0.40),
            [1.688, 1.703, 7080.0, 0.2850, 0.018],
            0.0051,
            None,
        ),
        (
            with(2, -0.40),
            [2.075, 2.649, 7568.0, 0.2135, 0.395],
            0.1394,
            None,
        ),
        (
            with(3, -0.40),
            [2.047, 2.264, 7958.0, 0.2981, 0.144],
            0.0503,
            None,
        ),
        (
            with(4, NOMINAL_XI[4] - 0.05),
            [1.702, 1.914, 6759.0, 0.2312, 0.209],
            0.0612,
            None,
        ),
        (
            with(5, NOMINAL_XI[5] - 0.05),
            [1.584, 1.810, 6297.0, 0.2103, 0.229],
            0.0626,
            None,
        ),
    ];
    for (xi, row, w_egr, leak) in rows {
        let (y, p) = outputs_at(&d, &u, &xi);
        check_row(&y, row, &format!("xi {xi:?}"));
        close(p.air_path.w_egr, w_egr, 1e-4, "W_egr");
        if let Some(w) = leak {
            let got = p.air_path.w_leak_im + p.air_path.w_leak_em;
            close(got, w, 1e-4, "W_leak");
        }
    }
    // EGR +0.40 saturates beyond the vertex of f_egr (80.06 %; 80 % is just below it):
    // unchanged to 1e-6
    let (y, _) = outputs_at(&d, &u, &with(3, 0.40));
    for i in 0..5 {
        assert!(
            (y[i] - nominal[i]).abs() <= 1e-6 * nominal[i].abs(),
            "{y:?} vs {nominal:?}"
        );
    }
}

/// A long simulation of the full 5-state model with the framework's adaptive SDIRK4, from `x0`;
/// returns the state at the first of the output times where the scaled residual is below 1e-7
/// (or at 5000 s).
fn simulate_full(d: &Diesel, u: &[f64], xi: &[f64], x0: &[f64]) -> Vec<f64> {
    let mut x = x0.to_vec();
    let mut t = 0.0;
    let mut options = OdeOptions::new(1e-7, 1e-9);
    options.atol = vec![1e-2, 1e-2, 1e-9, 1e-9, 1e-4];
    for t_next in [5.0, 20.0, 50.0, 100.0, 200.0, 500.0, 1000.0, 2000.0, 5000.0] {
        let run =
            integrate(&Problem::new(d, u, xi), &x, t, &[t_next], &options).expect("integrates");
        x = run.states[0].clone();
        t = t_next;
        let mut dx = [0.0; 5];
        d.rhs(&x, u, xi, &mut dx);
        if steady::scaled_norm5(&dx) < 1e-7 {
            break;
        }
    }
    x
}

/// `(p_im, p_em, ω_t)` at the end of a long simulation from `start` with zero oxygen fractions.
fn reference_simulation(d: &Diesel, u: &[f64], xi: &[f64], start: [f64; 3]) -> [f64; 3] {
    let x = simulate_full(d, u, xi, &[start[0], start[1], 0.0, 0.0, start[2]]);
    [x[0], x[1], x[4]]
}

/// The reference initial state of the Simulink model (p_amb, p_amb, 50 000 rpm).
fn reference_start() -> [f64; 3] {
    steady::reference_start(plant().engine())
}

/// A low start (near ambient pressures, 19 000 rpm), which reaches the low branch where there is one.
const LOW_START: [f64; 3] = [1.02e5, 1.03e5, 2000.0];

#[test]
fn oxygen_closed_form_matches_the_integrated_ode() {
    let d = plant();
    let cases: [([f64; 4], [f64; 6]); 5] = [
        ([0.0100, 0.80, 0.40, 1500.0], NOMINAL_XI),
        ([0.0150, 0.50, 0.40, 1800.0], NOMINAL_XI),
        // intake leak
        (
            [0.0010, 0.85, 1.00, 500.0],
            [6.32e-3, 0.0, 0.0, 0.0, 0.736, 0.818],
        ),
        // exhaust leak
        (
            [0.0100, 0.80, 0.40, 1500.0],
            [0.0, 6.32e-3, 0.0, 0.0, 0.736, 0.818],
        ),
        // rich (X_Oe clipped at 0), low branch of design D with an intake leak
        (
            [0.0162, 0.83, 0.51, 1193.0],
            [6.11e-3, 0.0, 0.0, 0.0, 0.75, 0.7907],
        ),
    ];
    let mut rich = false;
    for (u, xi) in cases {
        let p = d.steady_point(&u, &xi).expect("steady");
        rich |= p.state[3] == 0.0;
        // start the oxygen states from zero at the steady air path and integrate
        let x0 = [p.state[0], p.state[1], 0.0, 0.0, p.state[4]];
        let x = simulate_full(&d, &u, &xi, &x0);
        for i in [2, 3] {
            assert!(
                (x[i] - p.state[i]).abs() <= 1e-6 * p.state[i].abs().max(1e-3),
                "{u:?} {xi:?}: X_O[{i}] integrated {} vs closed form {}",
                x[i],
                p.state[i]
            );
        }
        // and the air path stays put
        assert!((x[0] / p.state[0] - 1.0).abs() < 1e-7);
    }
    assert!(rich, "no case with X_Oe clipped at zero");
}

/// Reversed leaks (fresh air flowing in) do not occur at steady state in the design box (the
/// compressor keeps p_im above ambient even at idle with the VGT open), so the closed form with
/// inflows is checked against the oxygen balances alone, at a real air path with the leak flows
/// reversed by hand.
#[test]
fn oxygen_closed_form_with_reversed_leaks_matches_the_oxygen_balances() {
    let d = plant();
    let p = d.params();
    for (u, leak_im, leak_em) in [
        ([0.0100, 0.80, 0.40, 1500.0], -0.03, 0.0),
        ([0.0100, 0.80, 0.40, 1500.0], 0.0, -0.02),
        ([0.0162, 0.83, 0.51, 1193.0], -0.01, -0.01),
    ] {
        let x = d.steady_state(&u, &NOMINAL_XI).expect("steady");
        let mut a = d.air_path(&x, &u, &NOMINAL_XI);
        a.w_leak_im = leak_im;
        a.w_leak_em = leak_em;
        let (x_im, x_em) = manifolds::steady_oxygen(p, &a);
        // integrate the two oxygen balances (RK4, 1 ms) for 30 s from zero
        let (mut xi_, mut xe_) = (0.0_f64, 0.0_f64);
        let f = |xi_: f64, xe_: f64| {
            let [di, de] = manifolds::oxygen_derivatives(p, &a, xi_, xe_);
            (di, de)
        };
        let h = 1e-3;
        for _ in 0..30_000 {
            let k1 = f(xi_, xe_);
            let k2 = f(xi_ + 0.5 * h * k1.0, xe_ + 0.5 * h * k1.1);
            let k3 = f(xi_ + 0.5 * h * k2.0, xe_ + 0.5 * h * k2.1);
            let k4 = f(xi_ + h * k3.0, xe_ + h * k3.1);
            xi_ += h / 6.0 * (k1.0 + 2.0 * k2.0 + 2.0 * k3.0 + k4.0);
            xe_ += h / 6.0 * (k1.1 + 2.0 * k2.1 + 2.0 * k3.1 + k4.1);
        }
        assert!((xi_ - x_im).abs() < 1e-9, "{u:?}: X_Oim {xi_} vs {x_im}");
        assert!((xe_ - x_em).abs() < 1e-9, "{u:?}: X_Oem {xe_} vs {x_em}");
    }
}

fn grid(n: usize) -> Vec<[f64; 4]> {
    let lin = |i: usize, k: usize| {
        DESIGN_LOWER[k] + (DESIGN_UPPER[k] - DESIGN_LOWER[k]) * i as f64 / (n - 1) as f64
    };
    let mut out = Vec::new();
    for a in 0..n {
        for b in 0..n {
            for c in 0..n {
                for e in 0..n {
                    out.push([lin(a, 0), lin(b, 1), lin(c, 2), lin(e, 3)]);
                }
            }
        }
    }
    out
}

/// The corners of the ±3σ box of every scenario (fixed elements stay fixed), with the scenario.
fn corners(spec: &PlantSpec) -> Vec<(usize, Vec<f64>)> {
    let mut out = Vec::new();
    for (k, s) in spec.scenarios.iter().enumerate() {
        let mut set: Vec<Vec<f64>> = vec![Vec::new()];
        for dist in &s.xi {
            let (lo, hi) = dist.interval(3.0);
            let values = if lo == hi { vec![lo] } else { vec![lo, hi] };
            set = set
                .into_iter()
                .flat_map(|p| {
                    values.iter().map(move |v| {
                        let mut q = p.clone();
                        q.push(*v);
                        q
                    })
                })
                .collect();
        }
        out.extend(set.into_iter().map(|x| (k, x)));
    }
    out
}

fn draw(spec: &PlantSpec, scenario: usize, rng: &mut impl rand::Rng) -> Vec<f64> {
    use rand_distr::{Distribution as _, Normal};
    spec.scenarios[scenario]
        .xi
        .iter()
        .map(|dist| match *dist {
            Distribution::Fixed { value } => value,
            Distribution::Normal { mean, variance } => Normal::new(mean, variance.sqrt())
                .expect("normal")
                .sample(rng),
        })
        .collect()
}

/// The paper's designs (Table 7 as recovered: D, Ds, E, PAC) and the nominal.
const PAPER_DESIGNS: [[f64; 4]; 5] = [
    [0.0162, 0.83, 0.51, 1193.0],
    [0.0048, 0.41, 0.48, 1905.0],
    [0.0173, 0.63, 0.54, 982.0],
    [0.0062, 0.37, 0.99, 777.0],
    DEFAULT_NOMINAL,
];

/// Outcome of comparing the solver with long simulations over a set of `(u, ξ)` points.
#[derive(Debug, Default)]
struct Agreement {
    points: usize,
    /// Points where the low start reaches another steady state than the reference start.
    bistable: usize,
    mismatches: Vec<String>,
    failures: Vec<String>,
}

fn agreement(d: &Diesel, points: &[([f64; 4], Vec<f64>)]) -> Agreement {
    let results: Vec<(bool, Option<String>, Option<String>)> = points
        .par_iter()
        .map(|(u, xi)| {
            let z = reference_simulation(d, u, xi, reference_start());
            let low = reference_simulation(d, u, xi, LOW_START);
            let two = ((z[0] - low[0]) / z[0]).abs() > 1e-3;
            match d.steady_state(u, xi) {
                Ok(x) => {
                    let rel = ((x[0] - z[0]) / z[0])
                        .abs()
                        .max(((x[1] - z[1]) / z[1]).abs())
                        .max(((x[4] - z[2]) / z[2]).abs());
                    let m = (rel > 1e-5)
                        .then(|| format!("{u:?} {xi:?}: simulation {z:?}, solver {x:?}"));
                    (two, m, None)
                }
                Err(e) => (two, None, Some(format!("{u:?} {xi:?}: {e}"))),
            }
        })
        .collect();
    let mut a = Agreement {
        points: points.len(),
        ..Agreement::default()
    };
    for (two, m, f) in results {
        a.bistable += usize::from(two);
        a.mismatches.extend(m);
        a.failures.extend(f);
    }
    a
}

fn assert_agreement(a: &Agreement, what: &str) {
    println!(
        "{what}: {} points, {} bistable, {} mismatches, {} failures",
        a.points,
        a.bistable,
        a.mismatches.len(),
        a.failures.len()
    );
    assert!(
        a.failures.is_empty(),
        "{what}: {:?}",
        &a.failures[..a.failures.len().min(5)]
    );
    assert!(
        a.mismatches.is_empty(),
        "{what}: {:?}",
        &a.mismatches[..a.mismatches.len().min(5)]
    );
}

#[test]
fn steady_state_agrees_with_long_simulation_over_a_design_grid() {
    let d = plant();
    let points: Vec<([f64; 4], Vec<f64>)> = grid(4)
        .into_iter()
        .flat_map(|u| [(u, NOMINAL_XI.to_vec()), (u, ANTICIPATED_XI.to_vec())])
        .collect();
    assert_agreement(
        &agreement(&d, &points),
        "4^4 grid at nominal and anticipated xi",
    );
}

fn monte_carlo_points(d: &Diesel, per: usize, seed: u64) -> Vec<([f64; 4], Vec<f64>)> {
    let mut rng = rand::rngs::ChaCha8Rng::seed_from_u64(seed);
    let mut points = Vec::new();
    for u in PAPER_DESIGNS {
        for s in 0..d.spec().scenarios.len() {
            for _ in 0..per {
                points.push((u, draw(d.spec(), s, &mut rng)));
            }
        }
    }
    points
}

#[test]
fn steady_state_agrees_with_long_simulation_over_monte_carlo_draws() {
    let d = plant();
    let a = agreement(&d, &monte_carlo_points(&d, 24, 2019));
    assert_agreement(&a, "Monte Carlo draws at the paper's designs");
    // the draws do include engines with two stable steady states
    assert!(a.bistable > 0);
}

#[test]
#[ignore]
fn full_agreement_with_simulation() {
    let d = plant();
    let a = agreement(&d, &monte_carlo_points(&d, 400, 7));
    assert_agreement(&a, "10 000 Monte Carlo draws at the paper's designs");
    let pts = grid(5);
    let points: Vec<([f64; 4], Vec<f64>)> = corners(d.spec())
        .into_iter()
        .flat_map(|(_, xi)| pts.iter().map(move |u| (*u, xi.clone())))
        .collect();
    assert_agreement(
        &agreement(&d, &points),
        "5^4 grid at the 36 corners of the 3-sigma boxes",
    );
    let points: Vec<([f64; 4], Vec<f64>)> = grid(9)
        .into_iter()
        .flat_map(|u| [(u, NOMINAL_XI.to_vec()), (u, ANTICIPATED_XI.to_vec())])
        .collect();
    assert_agreement(
        &agreement(&d, &points),
        "9^4 grid at nominal and anticipated xi",
    );
}

/// Solves every `(u, ξ)` and returns the failures.
fn convergence(d: &Diesel, designs: &[[f64; 4]], xis: &[Vec<f64>]) -> (usize, Vec<String>) {
    let failures: Vec<String> = xis
        .par_iter()
        .flat_map(|xi| {
            designs.par_iter().filter_map(move |u| {
                d.steady_state(u, xi)
                    .err()
                    .map(|e| format!("{u:?} {xi:?}: {e}"))
            })
        })
        .collect();
    (designs.len() * xis.len(), failures)
}

/// Asserts that every solve of [`convergence`] converged, and prints the count under `label`.
fn assert_converges(d: &Diesel, designs: &[[f64; 4]], xis: &[Vec<f64>], label: &str) {
    let (n, failures) = convergence(d, designs, xis);
    println!("{label}: {}/{n} converged", n - failures.len());
    assert!(
        failures.is_empty(),
        "{label}: {:?}",
        &failures[..failures.len().min(5)]
    );
}

#[test]
fn converges_over_the_design_box() {
    let d = plant();
    assert_converges(
        &d,
        &grid(6),
        &[ANTICIPATED_XI.to_vec(), NOMINAL_XI.to_vec()],
        "6^4 grid at anticipated and nominal xi",
    );
}

#[test]
fn converges_at_the_corners_of_every_scenario_box() {
    let d = plant();
    let xis: Vec<Vec<f64>> = corners(d.spec()).into_iter().map(|c| c.1).collect();
    assert_eq!(xis.len(), 4 + 4 * 8);
    assert_converges(&d, &grid(3), &xis, "3^4 grid at the 36 corners");
}

#[test]
#[ignore]
fn converges_over_the_full_grids() {
    let d = plant();
    for (name, xi) in [("anticipated", ANTICIPATED_XI), ("nominal", NOMINAL_XI)] {
        assert_converges(
            &d,
            &grid(9),
            &[xi.to_vec()],
            &format!("9^4 grid at {name} xi"),
        );
    }
    let xis: Vec<Vec<f64>> = corners(d.spec()).into_iter().map(|c| c.1).collect();
    assert_converges(
        &d,
        &grid(6),
        &xis,
        "6^4 grid at the 36 corners of the 3-sigma boxes",
    );
}

#[test]
fn sensitivities_match_central_differences() {
    use crate::design::sensitivity::{exact, finite_difference};
    let d = plant();
    let xi = ANTICIPATED_XI;
    let sd: Vec<f64> = d.spec().outputs.iter().map(|o| o.noise_sd).collect();
    for u in [
        [0.0100, 0.30, 0.40, 1500.0],
        [0.0150, 0.20, 0.50, 1800.0],
        [0.0080, 0.30, 0.35, 1300.0],
        [0.0120, 0.25, 0.45, 1600.0],
    ] {
        // away from every kink: EGR flowing and unsaturated, VGT unsaturated, efficiencies inside
        let p = d.steady_point(&u, &xi).expect("steady");
        let a = &p.air_path;
        assert!(
            a.w_egr > 0.0 && a.p_im / a.p_em > d.params().pi_egropt,
            "{u:?}"
        );
        assert!(
            a.compressor.efficiency > 0.2 && a.turbine.efficiency > 0.2,
            "{u:?}"
        );
        let ad = exact(&d, &u, &xi).expect("exact");
        let fd = finite_difference(&d, &u, &xi, 1e-5).expect("finite differences");
        for k in 0..6 {
            // noise-normalised columns (one sample: rows repeat)
            let col = |m: &nalgebra::DMatrix<f64>, r: usize| m[(r, k)] / sd[r];
            let scale = (0..5).map(|r| col(&ad.q, r).abs()).fold(0.0, f64::max);
            assert!(scale > 0.0, "{u:?}: column {k} is zero");
            for r in 0..5 {
                let (x, y) = (col(&ad.q, r), col(&fd.q, r));
                assert!(
                    (x - y).abs() <= 1e-6 * scale,
                    "{u:?} d y{r} / d xi{k}: AD {x} vs FD {y} (column scale {scale})"
                );
            }
        }
    }
}

#[test]
fn dual_steady_state_matches_the_implicit_function_theorem_on_the_full_model() {
    let d = plant();
    let u = [0.0100, 0.30, 0.40, 1500.0];
    let xi = ANTICIPATED_XI;
    let x = d.steady_state(&u, &xi).expect("steady");
    for k in 0..6 {
        let xd: Vec<Dual64> = xi
            .iter()
            .enumerate()
            .map(|(j, &v)| Dual64::new(v, if j == k { 1.0 } else { 0.0 }))
            .collect();
        let s = d.steady_state_dual(&u, &xd).expect("dual");
        for i in 0..5 {
            assert_eq!(s[i].re, x[i]);
        }
        // the tangent satisfies ∂f/∂x dx + ∂f/∂ξ dξ = 0
        let mut f = vec![Dual64::from(0.0); 5];
        d.rhs_dual(&s, &u, &xd, &mut f);
        let scales = [1e5, 1e5, 0.2, 0.2, 5000.0];
        for i in 0..5 {
            assert!(
                f[i].eps.abs() / scales[i] < 1e-9,
                "direction {k}: {:?}",
                f[i]
            );
        }
    }
}

#[test]
fn bad_input_is_a_typed_error() {
    let d = plant();
    let bad = |u: &[f64], xi: &[f64]| {
        matches!(
            d.steady_state(u, xi),
            Err(ModelError::InvalidArgument(_) | ModelError::Design(_))
        )
    };
    assert!(bad(&[0.01, 0.5, 0.5], &NOMINAL_XI));
    assert!(bad(&[0.01, 0.5, 0.5, 1500.0], &NOMINAL_XI[..5]));
    assert!(bad(&[0.05, 0.5, 0.5, 1500.0], &NOMINAL_XI));
    assert!(bad(&[0.01, 0.5, 0.2, 1500.0], &NOMINAL_XI));
    assert!(bad(&[0.01, 0.5, 0.5, 3000.0], &NOMINAL_XI));
    assert!(bad(&[f64::NAN, 0.5, 0.5, 1500.0], &NOMINAL_XI));
    let mut xi = NOMINAL_XI;
    xi[4] = f64::NAN;
    assert!(bad(&[0.01, 0.5, 0.5, 1500.0], &xi));
    assert!(d.clone().with_nominal([0.0, 0.5, 0.5, 1500.0]).is_err());
}

#[test]
fn options_change_what_they_say() {
    let steady = |o: DieselOptions, u: [f64; 4], xi: [f64; 6]| {
        Diesel::with_options(o)
            .steady_state(&u, &xi)
            .expect("steady")
    };
    let same = |a: &[f64], b: &[f64]| {
        a.iter()
            .zip(b)
            .all(|(x, y)| (x - y).abs() <= 1e-9 * x.abs().max(1e-6))
    };
    let u = [0.0100, 0.40, 0.45, 1500.0];
    let mut xi = NOMINAL_XI;
    // EGR 40 % → 60 %, VGT 45 % → 54 %, in each drift unit
    let fraction = {
        xi[3] = 0.20;
        xi[2] = 0.09;
        steady(DieselOptions::default(), u, xi)
    };
    let points = {
        xi[3] = 20.0;
        xi[2] = 9.0;
        let o = DieselOptions {
            drift_unit: DriftUnit::PercentagePoints,
            ..DieselOptions::default()
        };
        steady(o, u, xi)
    };
    let relative = {
        xi[3] = 0.5;
        xi[2] = 0.2;
        let o = DieselOptions {
            drift_unit: DriftUnit::RelativeToCommand,
            ..DieselOptions::default()
        };
        steady(o, u, xi)
    };
    assert!(same(&fraction, &points) && same(&fraction, &relative));
    // the fuel saturation: 0.0189 kg/s at 500 rpm is 756 mg/cycle, cut to 250 (0.00625 kg/s)
    let d = plant();
    let op = d.operating(&[0.0189, 0.5, 0.6, 500.0], &NOMINAL_XI);
    assert_eq!(op.u_delta, 250.0);
    assert!((op.w_f - 0.00625).abs() < 1e-15);
    let off = Diesel::with_options(DieselOptions {
        fuel_saturation: false,
        ..DieselOptions::default()
    });
    let op = off.operating(&[0.0189, 0.5, 0.6, 500.0], &NOMINAL_XI);
    assert!((op.u_delta - 756.0).abs() < 1e-9 && (op.w_f - 0.0189).abs() < 1e-15);
    assert!(same(
        &d.steady_state(&[0.0189, 0.5, 0.6, 500.0], &NOMINAL_XI)
            .expect("steady"),
        &d.steady_state(&[0.00625, 0.5, 0.6, 500.0], &NOMINAL_XI)
            .expect("steady"),
    ));
    // discharge coefficient: C_d π r² is what counts; a negative radius is the same hole
    let u = [0.0100, 0.80, 0.40, 1500.0];
    let half = steady(
        DieselOptions {
            leak_discharge_coefficient: 0.5,
            ..DieselOptions::default()
        },
        u,
        [6.32e-3, 0.0, 0.0, 0.0, 0.736, 0.818],
    );
    let scaled = steady(
        DieselOptions::default(),
        u,
        [6.32e-3 / 2f64.sqrt(), 0.0, 0.0, 0.0, 0.736, 0.818],
    );
    let negative = steady(
        DieselOptions::default(),
        u,
        [-6.32e-3 / 2f64.sqrt(), 0.0, 0.0, 0.0, 0.736, 0.818],
    );
    assert!(same(&half, &scaled) && same(&scaled, &negative));
}

#[test]
fn fixed_step_rk4_reference_agrees_with_the_solver() {
    let d = plant();
    for u in [
        design_from_model_inputs(110.0, 80.0, 75.0, 1500.0),
        [0.0100, 0.80, 0.40, 1500.0],
    ] {
        let op = d.operating(&u, &NOMINAL_XI);
        let (z, t) = steady::simulate(d.engine(), &op, reference_start(), 1e-3, 100.0, 1e-10);
        assert!(t < 100.0, "{u:?}: not settled");
        let x = d.steady_state(&u, &NOMINAL_XI).expect("steady");
        for (a, b) in [(z[0], x[0]), (z[1], x[1]), (z[2], x[4])] {
            assert!((a / b - 1.0).abs() < 1e-8, "{u:?}: {z:?} vs {x:?}");
        }
    }
}

#[test]
fn the_low_branch_exists_and_is_not_returned() {
    // design D with an intake leak and low efficiencies: two stable steady states
    let d = plant();
    let u = [0.0162, 0.83, 0.51, 1193.0];
    let xi = [
        0.0,
        0.004927922829099271,
        0.0,
        0.0,
        0.7124012002199014,
        0.7865872734667271,
    ];
    let high = reference_simulation(&d, &u, &xi, reference_start());
    let low = reference_simulation(&d, &u, &xi, LOW_START);
    assert!(high[0] > 1.2 * low[0], "{high:?} vs {low:?}");
    let x = d.steady_state(&u, &xi).expect("steady");
    assert!((x[0] / high[0] - 1.0).abs() < 1e-6, "{x:?} vs {high:?}");
    // on the low branch an efficiency sits on its floor (here the turbine's)
    let a = d.air_path(&[low[0], low[1], 0.0, 0.0, low[2]], &u, &xi);
    assert!(
        a.compressor.efficiency == compressor::ETA_C_MIN
            || a.turbine.efficiency == turbine::ETA_TM_LIMITS.0
    );
}

/// The nominal outputs implied by Table 6 (σ = 5 % of nominal).
fn table6_nominal_outputs() -> [f64; 5] {
    let rpm = std::f64::consts::PI / 30.0;
    [
        5.8e7_f64.sqrt() / 0.05,
        6.1e7_f64.sqrt() / 0.05,
        9.0e6_f64.sqrt() * rpm / 0.05,
        1.6e-4_f64.sqrt() / 0.05,
        4.3e-6_f64.sqrt() / 0.05,
    ]
}

fn relative_misfit(d: &Diesel, u: &[f64; 4]) -> Option<[f64; 5]> {
    let target = table6_nominal_outputs();
    let x = d.steady_state(u, &NOMINAL_XI).ok()?;
    let mut y = [0.0; 5];
    d.outputs(&x, u, &NOMINAL_XI, &mut y);
    let mut r = [0.0; 5];
    for i in 0..5 {
        r[i] = (y[i] - target[i]) / target[i];
    }
    Some(r)
}

/// Sum of squared relative residuals against Table 6's implied outputs (`None` off the
/// design bounds or without a steady state).
fn misfit(d: &Diesel, u: &[f64; 4]) -> Option<f64> {
    d.spec().check_design(u).ok()?;
    relative_misfit(d, u).map(|r| r.iter().map(|v| v * v).sum())
}

/// [`DEFAULT_NOMINAL`]'s documented residuals against the outputs Table 6's noise is 5 % of.
#[test]
fn the_nominal_reproduces_the_noise_table() {
    // the outputs Table 6's σ are 5 % of: 1.523 bar, 1.562 bar, 60 000 rpm, 0.253 kg/s, 0.0415
    let implied = table6_nominal_outputs();
    let printed = [1.523e5, 1.562e5, 60_000.0 * RPM, 0.253, 0.0415];
    let digit = [100.0, 100.0, 1000.0 * RPM, 1e-3, 1e-4];
    for i in 0..5 {
        assert!(
            (implied[i] - printed[i]).abs() <= 0.5 * digit[i],
            "output {i}: {} vs documented {}",
            implied[i],
            printed[i]
        );
    }
    let r = relative_misfit(&plant(), &DEFAULT_NOMINAL).expect("steady state");
    let documented = [-0.008, -0.00004, 0.013, -0.002, -0.025];
    for (i, (r, want)) in r.iter().zip(documented).enumerate() {
        assert!(
            (r - want).abs() < 1e-3,
            "output {i}: residual {r:.5}, documented {want}"
        );
    }
}

/// The free fit the nominal is rounded from, (0.00817 kg/s, 0.303, 0.745, 1514 rpm), is a
/// minimum of the misfit along every input at the resolution it is quoted with.
#[test]
fn the_free_fit_is_a_coordinatewise_minimum() {
    let d = plant();
    let fit = [0.00817, 0.303, 0.745, 1514.0];
    let step = [0.00002, 0.002, 0.002, 4.0];
    let at_fit = misfit(&d, &fit).expect("feasible");
    // u_δ = 2e7 W_f / n_e: 107.9 mg/cycle, near Wahlström & Eriksson's 110 mg/cycle
    assert!((d.injected_fuel(fit[0], fit[3]) - 107.9).abs() < 0.05);
    // the paper's printed fuel flow is 1.54 times the fit's (and the rounded nominal's)
    assert!((PAPER_NOMINAL_FUEL / fit[0] - 1.54).abs() < 0.005);
    assert!((PAPER_NOMINAL_FUEL / DEFAULT_NOMINAL[0] - 1.54).abs() < 0.005);
    println!(
        "free fit {fit:?}: u_delta {:.1} mg/cycle, residuals {:?}",
        d.injected_fuel(fit[0], fit[3]),
        relative_misfit(&d, &fit)
    );
    for i in 0..4 {
        for sign in [-1.0, 1.0] {
            let mut u = fit;
            u[i] += sign * step[i];
            let m = misfit(&d, &u).expect("feasible");
            assert!(m > at_fit, "input {i} {sign:+}: {m:.4e} ≤ {at_fit:.4e}");
        }
    }
    // and the rounded nominal is nearly as good
    let rounded = misfit(&d, &DEFAULT_NOMINAL).expect("feasible");
    assert!(rounded < 1e-3, "{rounded:.3e} (fit {at_fit:.3e})");
}

/// At the paper's printed fuel flow no (EGR, VGT, speed) on a grid over the design bounds (EGR
/// and VGT in steps of 0.05, speed in steps of 50 rpm) brings every output within 30 % of Table
/// 6's implied outputs (the best grid point's largest residual is 30.3 %), and the least-squares
/// grid point is (0.85, 0.30, 800 rpm) with the residuals [`DEFAULT_NOMINAL`] documents: why the
/// nominal is the free fit.
#[test]
fn no_setting_at_the_printed_fuel_flow_fits_the_noise_table() {
    let d = plant();
    let grid: Vec<[f64; 4]> = (0..=18)
        .flat_map(|i| (0..=14).flat_map(move |j| (0..=30).map(move |k| (i, j, k))))
        .map(|(i, j, k)| {
            [
                PAPER_NOMINAL_FUEL,
                0.10 + 0.05 * f64::from(i),
                0.30 + 0.05 * f64::from(j),
                500.0 + 50.0 * f64::from(k),
            ]
        })
        .collect();
    let residuals: Vec<([f64; 4], [f64; 5])> = grid
        .par_iter()
        .filter_map(|u| relative_misfit(&d, u).map(|r| (*u, r)))
        .collect();
    let largest = |r: &[f64; 5]| r.iter().fold(0.0f64, |m, v| m.max(v.abs()));
    let sum_sq = |r: &[f64; 5]| r.iter().map(|v| v * v).sum::<f64>();
    let best = residuals
        .iter()
        .map(|(_, r)| largest(r))
        .fold(f64::INFINITY, f64::min);
    let least_squares = residuals
        .iter()
        .min_by(|a, b| sum_sq(&a.1).total_cmp(&sum_sq(&b.1)))
        .expect("some steady states");
    println!(
        "at {PAPER_NOMINAL_FUEL} kg/s: best largest residual {best:.3}; least squares at {:?}, residuals {:?}",
        least_squares.0, least_squares.1
    );
    assert!(best.is_finite() && best > 0.30, "{best}");
    assert!(
        (best - 0.303).abs() < 5e-4,
        "best largest residual {best:.4}, documented 0.303"
    );
    let (u, r) = least_squares;
    assert_eq!(*u, [PAPER_NOMINAL_FUEL, 0.85, 0.30, 800.0]);
    let documented = [0.255, 0.238, 0.117, -0.312, -0.078];
    for (i, (r, want)) in r.iter().zip(documented).enumerate() {
        assert!(
            (r - want).abs() < 1e-3,
            "output {i}: residual {r:.4}, documented {want}"
        );
    }
}
