//! Tests of the diesel case: test vectors, oxygen closed form, branch agreement with simulation,
//! convergence over the design box, sensitivities and timing.

use super::*;
use crate::model::Plant;

fn plant() -> Diesel {
    Diesel::new()
}

/// Design from the model's own inputs: u_δ [mg/cycle], EGR [%], VGT [%], speed [rpm].
fn design_from_model_inputs(u_delta: f64, egr: f64, vgt: f64, n_e: f64) -> [f64; 4] {
    [1e-6 * u_delta * n_e * 6.0 / 120.0, egr / 100.0, vgt / 100.0, n_e]
}

#[test]
fn explore_test_vectors() {
    let d = plant();
    let rows = [
        design_from_model_inputs(110.0, 80.0, 75.0, 1500.0),
        design_from_model_inputs(110.0, 80.0, 30.0, 1500.0),
        [0.0100, 0.55, 0.65, 1250.0],
        [0.0100, 0.55, 0.45, 1500.0],
        [0.0100, 0.80, 0.40, 1500.0],
        [0.0150, 0.50, 0.40, 1800.0],
        [0.0030, 0.50, 0.50, 1000.0],
        [0.0189, 0.10, 0.30, 2000.0],
    ];
    for u in rows {
        let op = d.operating(&u, &NOMINAL_XI);
        let (z, t) = steady::simulate(d.engine(), &op, steady::reference_start(d.engine()), 1e-3, 60.0, 1e-9);
        let s = d.steady_point(&u, &NOMINAL_XI);
        match s {
            Ok(s) => {
                let a = &s.air_path;
                println!(
                    "{u:?}: sim {:.4} {:.4} {:.1} (t={t:.1}) | solve {:.4} {:.4} {:.1} Wc {:.4} Wegr {:.4} xegr {:.3} Tem {:.0} eta_c {:.3} eta_t {:.3} XOim {:.4} XOem {:.4} steps {} evals {}",
                    z[0] / 1e5, z[1] / 1e5, z[2],
                    s.state[0] / 1e5, s.state[1] / 1e5, s.state[4], a.w_c(), a.w_egr, a.x_egr(), a.t_em,
                    a.compressor.efficiency, a.turbine.efficiency, s.state[2], s.state[3], s.steps, s.evaluations
                );
            }
            Err(e) => println!("{u:?}: sim {:.4} {:.4} {:.1} (t={t:.1}) | solve error {e}", z[0] / 1e5, z[1] / 1e5, z[2]),
        }
    }
}

fn grid(n: usize) -> Vec<[f64; 4]> {
    let lin = |i: usize, k: usize| DESIGN_LOWER[k] + (DESIGN_UPPER[k] - DESIGN_LOWER[k]) * i as f64 / (n - 1) as f64;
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

#[test]
#[ignore]
fn explore_grid_against_simulation() {
    use rayon::prelude::*;
    let d = plant();
    let n: usize = std::env::var("GRID").ok().and_then(|v| v.parse().ok()).unwrap_or(5);
    for xi in [NOMINAL_XI, ANTICIPATED_XI] {
        let pts = grid(n);
        let t0 = std::time::Instant::now();
        let solved: Vec<_> = pts.iter().map(|u| d.steady_point(u, &xi)).collect();
        let el = t0.elapsed();
        let ok = solved.iter().filter(|r| r.is_ok()).count();
        let evals: usize = solved.iter().filter_map(|r| r.as_ref().ok()).map(|s| s.evaluations).sum();
        let maxev = solved.iter().filter_map(|r| r.as_ref().ok()).map(|s| s.evaluations).max();
        println!("xi {xi:?}: {ok}/{} converged, {:.1} us/solve, mean evals {:.1}, max {maxev:?}", pts.len(), el.as_secs_f64() * 1e6 / pts.len() as f64, evals as f64 / ok as f64);
        let mism: Vec<_> = pts.par_iter().zip(&solved).filter_map(|(u, s)| {
            let op = d.operating(u, &xi);
            let (z, t) = steady::simulate(d.engine(), &op, steady::reference_start(d.engine()), 1e-3, 120.0, 1e-8);
            match s {
                Ok(s) => {
                    let rel = ((s.state[0] - z[0]) / z[0]).abs().max(((s.state[4] - z[2]) / z[2]).abs());
                    (rel > 1e-3).then(|| format!("{u:?}: sim {z:?} t={t:.1} vs {:?} rel {rel:.2e}", s.state))
                }
                Err(e) => Some(format!("{u:?}: sim {z:?} t={t:.1}, solver error {e}")),
            }
        }).collect();
        println!("{} mismatches", mism.len());
        for m in mism.iter().take(30) {
            println!("  {m}");
        }
    }
}

/// The paper's designs (Table 7 as recovered): D, Ds, E, PAC, and the nominal.
const PAPER_DESIGNS: [[f64; 4]; 5] = [
    [0.0162, 0.83, 0.51, 1193.0],
    [0.0048, 0.41, 0.48, 1905.0],
    [0.0173, 0.63, 0.54, 982.0],
    [0.0062, 0.37, 0.99, 777.0],
    DEFAULT_NOMINAL,
];

fn draw(spec: &PlantSpec, scenario: usize, rng: &mut impl rand::Rng) -> Vec<f64> {
    use rand_distr::{Distribution as _, Normal};
    spec.scenarios[scenario]
        .xi
        .iter()
        .map(|d| match *d {
            Distribution::Fixed { value } => value,
            Distribution::Normal { mean, variance } => Normal::new(mean, variance.sqrt()).unwrap().sample(rng),
        })
        .collect()
}

/// A long, tightly toleranced simulation of the full 5-state model with the framework's adaptive
/// SDIRK4 integrator, from `(p_im, p_em, ω_t)` and zero oxygen; returns `(p_im, p_em, ω_t)` at
/// the first output time where the scaled residual is below 1e-7 (or at 5000 s).
fn reference_simulation(d: &Diesel, u: &[f64], xi: &[f64], start: [f64; 3]) -> [f64; 3] {
    use crate::numerics::ode::{OdeOptions, integrate};
    let mut x = vec![start[0], start[1], 0.0, 0.0, start[2]];
    let mut t = 0.0;
    let mut options = OdeOptions::new(1e-7, 1e-9);
    options.atol = vec![1e-2, 1e-2, 1e-9, 1e-9, 1e-4];
    for t_next in [5.0, 20.0, 50.0, 100.0, 200.0, 500.0, 1000.0, 2000.0, 5000.0] {
        let run = integrate(d, u, xi, &x, t, &[t_next], &options).expect("integrates");
        x = run.states[0].clone();
        t = t_next;
        let mut dx = [0.0; 5];
        d.rhs(&x, u, xi, &mut dx);
        if steady::scaled_norm5(&dx) < 1e-7 {
            break;
        }
    }
    [x[0], x[1], x[4]]
}

#[test]
#[ignore]
fn explore_monte_carlo_against_simulation() {
    use rand::SeedableRng;
    use rayon::prelude::*;
    let d = plant();
    let per: usize = std::env::var("DRAWS").ok().and_then(|v| v.parse().ok()).unwrap_or(40);
    let mut cases = Vec::new();
    let mut rng = rand::rngs::ChaCha8Rng::seed_from_u64(7);
    for u in PAPER_DESIGNS {
        for s in 0..5 {
            for _ in 0..per {
                cases.push((u, s, draw(d.spec(), s, &mut rng)));
            }
        }
    }
    let results: Vec<_> = cases
        .par_iter()
        .map(|(u, s, xi)| {
            let z = reference_simulation(&d, u, xi, [1.0111e5, 1.0111e5, 5235.99]);
            let zl = reference_simulation(&d, u, xi, [1.02e5, 1.03e5, 2000.0]);
            (u, s, xi, z, zl)
        })
        .collect();
    let settings: Vec<Vec<f64>> = std::env::var("SETTINGS")
        .ok()
        .map(|v| {
            v.split(';')
                .map(|t| t.split(',').map(|x| x.parse().unwrap()).collect())
                .collect()
        })
        .unwrap_or_else(|| vec![vec![0.01, 0.05, 1.0, 20.0]]);
    for f in settings {
    let (tr, rt) = (f[0], f[1]);
    let mut o = DieselOptions::default();
    o.steady.transient_rtol = tr;
    o.steady.trajectory_rtol = rt;
    o.steady.extrapolate = f[2] > 0.0;
    o.steady.refinement = f[3];
    let d = Diesel::with_options(o);
    let t0 = std::time::Instant::now();
    let results: Vec<_> = results.iter().map(|(u, s, xi, z, zl)| (*u, *s, *xi, *z, *zl, d.steady_point(*u, xi))).collect();
    let el = t0.elapsed().as_secs_f64() * 1e6 / results.len() as f64;
    let evals: usize = results.iter().filter_map(|r| r.5.as_ref().ok()).map(|s| s.evaluations).sum();
    let refined = results.iter().filter(|r| r.5.as_ref().map(|p| p.refined).unwrap_or(false)).count();
    println!("settings {f:?}: {el:.1} us/solve, {:.1} evals, {refined} refined", evals as f64 / results.len() as f64);
    let mut bistable = 0;
    let mut mism = 0;
    let mut fail = 0;
    for (u, s, xi, z, zl, solved) in &results {
        let two = ((z[0] - zl[0]) / z[0]).abs() > 1e-3;
        if two {
            bistable += 1;
        }
        match solved {
            Ok(p) => {
                let rel = ((p.state[0] - z[0]) / z[0]).abs().max(((p.state[4] - z[2]) / z[2]).abs());
                if rel > 1e-3 {
                    mism += 1;
                    println!("MISMATCH {u:?} s{s} xi {xi:?}: sim {z:?} low {zl:?} solver {:?}", p.state);
                }
            }
            Err(e) => {
                fail += 1;
                println!("FAIL {u:?} s{s} xi {xi:?}: {e}");
            }
        }
        if two && std::env::var("SHOW").is_ok() {
            println!("bistable {u:?} s{s}: ref {z:?} low {zl:?}");
        }
    }
    println!("{} draws, {bistable} bistable, {mism} mismatches, {fail} failures", results.len());
    }
}

#[test]
#[ignore]
fn explore_one_trajectory() {
    let d = plant();
    for (u, xi) in [
        ([0.00995, 0.325, 0.3, 1250.0], [0.0, 0.004422633403898972, 0.0, 0.0, 0.8399230484541327, 0.7457504325272462]),
        ([0.0189, 0.775, 0.3, 2000.0], [0.0, 0.008217366596101028, 0.0, 0.0, 0.6320769515458673, 0.8902495674727537]),
    ] {
        let op = d.operating(&u, &xi);
        let mut z = steady::reference_start(d.engine());
        let mut t = 0.0;
        for k in 0..24 {
            let dt = if k < 10 { 0.02 } else if k < 20 { 0.2 } else { 5.0 };
            let (zn, _) = steady::simulate(d.engine(), &op, z, 1e-4, dt, 0.0);
            z = zn;
            t += dt;
            print!("{t:.2}: {:.0} {:.0} {:.1} | ", z[0], z[1], z[2]);
        }
        println!();
        println!("sdirk {:?}", reference_simulation(&d, &u, &xi, [1.0111e5, 1.0111e5, 5235.99]));
        for ex in [false, true] {
        for rtol in [0.05, 0.01, 0.002, 0.0005] {
            let mut o = SteadyOptions::default();
            o.transient_rtol = rtol;
            o.extrapolate = ex;
            let s = steady::solve(d.engine(), &op, &o).unwrap();
            println!("extrapolate {ex} rtol {rtol}: {:.1} steps {} evals {} refined {}", s.state[4], s.steps, s.evaluations, s.refined);
        }
        }
    }
}

#[test]
#[ignore]
fn explore_eval_cost() {
    use num_dual::DualSVec64;
    let d = plant();
    let u = [0.0100, 0.80, 0.40, 1500.0];
    let op = d.operating(&u, &ANTICIPATED_XI);
    let op3: Operating<DualSVec64<3>> = op.lift();
    let opd: Operating<Dual64> = op.lift();
    let mut mem = CylinderMemory::initial(d.params());
    let n = 200_000;
    let t0 = std::time::Instant::now();
    let mut acc = 0.0;
    for k in 0..n {
        let a = d.engine().evaluate(&op, 1.9e5 + k as f64 * 1e-3, 2.1e5, 7700.0, &mut mem);
        acc += a.w_c();
    }
    println!("f64 warm: {:.3} us", t0.elapsed().as_secs_f64() * 1e6 / n as f64);
    let t0 = std::time::Instant::now();
    for k in 0..n {
        let mut mem = CylinderMemory::initial(d.params());
        let a = d.engine().evaluate(&op, 1.9e5 + k as f64 * 1e-3, 2.1e5, 7700.0, &mut mem);
        acc += a.w_c();
    }
    println!("f64 cold: {:.3} us", t0.elapsed().as_secs_f64() * 1e6 / n as f64);
    let t0 = std::time::Instant::now();
    for k in 0..n {
        let v = |x: f64, i: usize| DualSVec64::<3>::from_re(x).derivative(i);
        let a = d.engine().evaluate(&op3, v(1.9e5 + k as f64 * 1e-3, 0), v(2.1e5, 1), v(7700.0, 2), &mut mem);
        acc += a.w_c().re;
    }
    println!("J3 warm: {:.3} us", t0.elapsed().as_secs_f64() * 1e6 / n as f64);
    let t0 = std::time::Instant::now();
    for k in 0..n {
        let a = d.engine().evaluate(&opd, Dual64::new(1.9e5 + k as f64 * 1e-3, 1.0), Dual64::from(2.1e5), Dual64::from(7700.0), &mut mem);
        acc += a.w_c().re;
    }
    println!("Dual64 warm: {:.3} us {acc}", t0.elapsed().as_secs_f64() * 1e6 / n as f64);
    // eigenvalues of the Jacobian at a few steady states (slow manifold check)
    for u in PAPER_DESIGNS {
        let s = d.steady_point(&u, &NOMINAL_XI).unwrap();
        let x = s.state;
        let jac = crate::numerics::jacobian::state_jacobian(&d, &x, &u, &NOMINAL_XI);
        let m = nalgebra::DMatrix::from_row_slice(5, 5, &jac);
        println!("{u:?}: eig {:?}", m.complex_eigenvalues().iter().map(|c| format!("{:.3}{:+.3}i", c.re, c.im)).collect::<Vec<_>>());
    }
}

/// The corners of the ±3σ box of every scenario (fixed elements stay fixed).
fn corners(spec: &PlantSpec) -> Vec<(usize, Vec<f64>)> {
    let mut out = Vec::new();
    for (k, s) in spec.scenarios.iter().enumerate() {
        let mut set: Vec<Vec<f64>> = vec![Vec::new()];
        for d in &s.xi {
            let (lo, hi) = d.interval(3.0);
            let values = if lo == hi { vec![lo] } else { vec![lo, hi] };
            set = set
                .into_iter()
                .flat_map(|p| values.iter().map(move |v| {
                    let mut q = p.clone();
                    q.push(*v);
                    q
                }))
                .collect();
        }
        out.extend(set.into_iter().map(|x| (k, x)));
    }
    out
}

#[test]
#[ignore]
fn explore_corners() {
    use rayon::prelude::*;
    let mut o = DieselOptions::default();
    if let Ok(v) = std::env::var("STEADY") {
        let f: Vec<f64> = v.split(',').map(|x| x.parse().unwrap()).collect();
        o.steady.transient_rtol = f[0];
        o.steady.trajectory_rtol = f[1];
        o.steady.extrapolate = f[2] > 0.0;
        o.steady.refinement = f[3];
    }
    let d = Diesel::with_options(o);
    let n: usize = std::env::var("GRID").ok().and_then(|v| v.parse().ok()).unwrap_or(5);
    let check_sim = std::env::var("SIM").is_ok();
    let pts = grid(n);
    let cs = corners(d.spec());
    println!("{} corners", cs.len());
    let t0 = std::time::Instant::now();
    let dr = &d;
    let pr = &pts;
    let res: Vec<_> = cs.par_iter().flat_map(|(k, xi)| {
        pr.par_iter().map(move |u| (*k, xi.clone(), *u, dr.steady_state(u, xi)))
    }).collect();
    println!("{} solves in {:.2} s", res.len(), t0.elapsed().as_secs_f64());
    let fails: Vec<_> = res.iter().filter(|r| r.3.is_err()).collect();
    println!("{} failures", fails.len());
    for f in fails.iter().take(20) {
        println!("  s{} xi {:?} u {:?}: {:?}", f.0, f.1, f.2, f.3);
    }
    if check_sim {
        let mism: Vec<_> = res.par_iter().filter_map(|(k, xi, u, r)| {
            let z = reference_simulation(&d, u, xi, [1.0111e5, 1.0111e5, 5235.99]);
            let x = r.as_ref().ok()?;
            let rel = ((x[0] - z[0]) / z[0]).abs().max(((x[4] - z[2]) / z[2]).abs());
            (rel > 1e-3).then(|| format!("s{k} xi {xi:?} u {u:?}: sim {z:?} solver {x:?}"))
        }).collect();
        println!("{} mismatches", mism.len());
        for m in mism.iter().take(20) {
            println!("  {m}");
        }
    }
}
