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
