//! The figures the README and `docs/` state, asserted against the code (issue 9, point 7), where
//! no other test asserts them:
//!
//! - the README's configuration table against `afdi serve --help`, its training limits, its
//!   diagnosis example (the answer of a classifier trained as the README's flow trains it), and
//!   the settings it quotes from the Dockerfile, the schema-fuzzing script, the load bench and
//!   the store; and the arrows of its layout between the modules of `afdi-core`;
//! - `docs/method.md`: the case data of §11-12, the defaults of §6, §7 and §9, and the
//!   reproduction table of §15 against the golden fixtures (which `tests/reproduction.rs` holds
//!   to the code);
//! - `docs/diesel-model.md`: the saturation limits and constants it quotes.

use std::path::Path;

use afdi_core::design::constraints::{ConstraintMode, ROBUST_BOX_SIGMAS};
use afdi_core::design::criteria::{Criterion, PacPairs};
use afdi_core::design::information::{PriorMode, RANK_TOLERANCE};
use afdi_core::design::optimize::{DesignOptions, optimize};
use afdi_core::design::sensitivity::SensitivityMethod;
use afdi_core::diagnosis::assessment::DECISION_TOLERANCE;
use afdi_core::diagnosis::params::{
    MAX_RUNS_PER_SCENARIO, MAX_VALUES_PER_SET, MIN_RUNS_PER_SCENARIO, TrainingParams,
    default_k_candidates,
};
use afdi_core::diagnosis::training::{MAX_FAILED_SHARE, train};
use afdi_core::model::diesel::{self, Diesel, DieselOptions, DriftUnit};
use afdi_core::model::three_tank::{self, ThreeTank};
use afdi_core::model::{
    Components, Distribution, InitialState, Plant, PlantSpec, Role, TestSpec, cases,
};
use afdi_core::numerics::SteadySystem;
use afdi_core::progress::Silent;
use afdi_core::reproduce::paper_accuracy;
use serde_json::Value;

fn read(relative: &str) -> String {
    let path = Path::new(env!("CARGO_MANIFEST_DIR")).join(relative);
    std::fs::read_to_string(&path).unwrap_or_else(|e| panic!("{}: {e}", path.display()))
}

/// The body rows of the first markdown table after the line `heading` (cells trimmed).
fn table_after(text: &str, heading: &str) -> Vec<Vec<String>> {
    let start = text
        .lines()
        .position(|l| l.trim() == heading)
        .unwrap_or_else(|| panic!("no heading {heading:?}"));
    text.lines()
        .skip(start + 1)
        .skip_while(|l| !l.trim_start().starts_with('|'))
        .take_while(|l| l.trim_start().starts_with('|'))
        .skip(2) // header and rule
        .map(|l| {
            let l = l.trim().trim_start_matches('|').trim_end_matches('|');
            l.split(" | ").map(|c| c.trim().to_string()).collect()
        })
        .collect()
}

fn normal(mean: f64, variance: f64) -> Distribution {
    Distribution::Normal { mean, variance }
}

fn fixed(value: f64) -> Distribution {
    Distribution::Fixed { value }
}

fn close(a: f64, b: f64, rel: f64) -> bool {
    (a - b).abs() <= rel * a.abs().max(b.abs())
}

// --- README ----------------------------------------------------------------------------------

/// Every row of the README's configuration table has the flag, environment variable and default
/// of `afdi serve --help`, and every flag of `--help` has a row.
#[test]
fn configuration_table_is_the_binary_s() {
    let out = std::process::Command::new(env!("CARGO_BIN_EXE_afdi"))
        .args(["serve", "--help"])
        .output()
        .expect("runs afdi serve --help");
    assert!(out.status.success());
    let help = String::from_utf8(out.stdout).expect("utf-8");
    // flag → (env, default) from --help: an option line, then its description with
    // `[env: NAME=…]` and, when there is one, `[default: …]`
    let mut options: Vec<(String, String, Option<String>)> = Vec::new();
    let lines: Vec<&str> = help.lines().collect();
    for (i, line) in lines.iter().enumerate() {
        let t = line.trim_start();
        if !t.starts_with("--") || t.starts_with("--help") {
            continue;
        }
        let flag = t.split_whitespace().next().expect("flag").to_string();
        let text: String = lines[i + 1..]
            .iter()
            .take_while(|l| !l.trim_start().starts_with('-'))
            .copied()
            .collect::<Vec<_>>()
            .join(" ");
        let env = text
            .split("[env: ")
            .nth(1)
            .map(|s| s.split(['=', ']']).next().unwrap_or("").to_string())
            .unwrap_or_else(|| panic!("{flag}: no [env: …] in --help"));
        let default = text
            .split("[default: ")
            .nth(1)
            .map(|s| s.split(']').next().unwrap_or("").to_string());
        options.push((flag, env, default));
    }
    let readme = read("README.md");
    let rows = table_after(&readme, "### Configuration");
    assert_eq!(rows.len(), options.len(), "README rows vs --help options");
    for row in &rows {
        let flag = row[0].split('`').nth(1).expect("flag in backticks");
        let env = row[1].split('`').nth(1).expect("env in backticks");
        let documented = row[2].as_str();
        let (_, help_env, help_default) = options
            .iter()
            .find(|(f, _, _)| f == flag)
            .unwrap_or_else(|| panic!("README flag {flag} is not in --help"));
        assert_eq!(env, help_env, "{flag}");
        // the default as the README writes it: `value`, a number, `1 MiB`, or none/off
        let first = if documented.starts_with('`') {
            documented.split('`').nth(1).unwrap_or("").to_string()
        } else {
            documented
                .split([' ', ':', '('])
                .next()
                .unwrap_or("")
                .to_string()
        };
        let expected: Option<String> = match first.as_str() {
            "none" | "off" => None,
            "1" if documented.starts_with("1 MiB") => Some((1u32 << 20).to_string()),
            v => Some(v.to_string()),
        };
        assert_eq!(&expected, help_default, "{flag}: README {documented:?}");
    }
}

/// The README's diagnosis example: a classifier trained at the Ds design with 2000 runs per
/// scenario (and the default seed) answers the README's ten samples as the README shows.
#[test]
fn diagnosis_example_answers_as_shown() {
    let readme = read("README.md");
    let from = readme
        .find("\"samples\": [[")
        .expect("the example's samples")
        + "\"samples\": ".len();
    let to = from + readme[from..].find("]]").expect("end of samples") + 2;
    let samples: Vec<Vec<f64>> = serde_json::from_str(&readme[from..to]).expect("samples parse");
    assert_eq!(samples.len(), 10);
    let answer = &readme[readme
        .find("\"probabilities\": {")
        .expect("the example's answer")..];
    let answer = &answer["\"probabilities\": ".len()..=answer.find('}').expect("end")];
    // e.g. `{"healthy": 0.842…, …}`: the digits before the ellipsis are a prefix of the value
    let shown: Vec<(String, String)> = answer
        .trim_matches(['{', '}'])
        .split(',')
        .map(|pair| {
            let (k, v) = pair.split_once(':').expect("name: value");
            (
                k.trim().trim_matches('"').to_string(),
                v.trim().trim_end_matches('…').to_string(),
            )
        })
        .collect();
    assert!(
        readme.contains("\"runs_per_scenario\\\": 2000")
            && readme.contains("\"criterion\": \"ds\"")
    );

    let plant = ThreeTank::steady();
    let design = optimize(&plant, &DesignOptions::new(Criterion::Ds), &Silent).expect("design");
    let u: Vec<f64> = design.design.iter().map(|v| v.value).collect();
    let options = TrainingParams::default()
        .check(plant.spec())
        .expect("valid");
    assert_eq!(options.runs_per_scenario, 2000);
    let classifier = train(&plant, &u, &options, &Silent).expect("training");
    let d = classifier.diagnose(&samples, 0.5).expect("diagnosis");
    assert_eq!(shown.len(), classifier.classes.len());
    for (name, prefix) in &shown {
        let j = classifier
            .classes
            .iter()
            .position(|c| &c.id == name)
            .unwrap_or_else(|| panic!("class {name}"));
        let p = d.probabilities[j];
        let text = format!("{p:.12}");
        assert!(
            text.starts_with(prefix.as_str()) || (prefix == "0.0" && p == 0.0),
            "{name}: p = {p}, README shows {prefix}…"
        );
    }
    assert_eq!(classifier.classes[d.majority].id, "healthy");
    assert!(d.decision.healthy && d.decision.fault.is_none());
    // inside the healthy class's T² and Q limits, so not unknown
    assert!(!d.out_of_distribution);
    assert!(d.statistics.as_ref().is_some_and(|s| s[0].within));
    assert!(readme.contains(
        "\"majority\": \"healthy\", \"decision\": {\"healthy\": true, \"fault\": null, \"unknown\": false}, \"threshold\": 0.5,"
    ));
}

/// "k chosen among odd 3..21", the run limits (25 to 20000, at most 2·10⁷ measured values per
/// set), at most 100 k candidates, 2000 runs and seed 2019 by default: in the library and in the
/// committed OpenAPI document (which `tests/api/openapi.rs` holds to the server).
#[test]
fn training_limits_and_defaults_are_the_documented_ones() {
    assert_eq!(default_k_candidates(), [3, 5, 7, 9, 11, 13, 15, 17, 19, 21]);
    assert_eq!(MIN_RUNS_PER_SCENARIO, 25);
    assert_eq!(MAX_RUNS_PER_SCENARIO, 20_000);
    assert_eq!(MAX_VALUES_PER_SET, 20_000_000);
    assert_eq!(MAX_FAILED_SHARE, 0.5);
    let t = TrainingParams::default()
        .check(ThreeTank::steady().spec())
        .expect("valid");
    assert_eq!((t.runs_per_scenario, t.seed), (2000, 2019));
    let doc: Value = serde_json::from_str(&read("openapi/openapi.json")).expect("document");
    for id in cases::CASE_IDS {
        let props = &doc["components"]["schemas"][format!("TrainingRequest_{id}")]["properties"];
        assert_eq!(props["k_candidates"]["maxItems"], 100, "{id}");
        assert_eq!(props["runs_per_scenario"]["minimum"], 25, "{id}");
        assert_eq!(props["runs_per_scenario"]["maximum"], 20000, "{id}");
    }
    let readme = read("README.md");
    for phrase in [
        "k chosen among odd 3..21",
        "`runs_per_scenario` (25 to `training_limits.max_runs_per_scenario`: 20000",
        "exceed 2·10⁷ per set",
        "at most 100",
        "runs_per_scenario? (2000)",
    ] {
        assert!(readme.contains(phrase), "README no longer says {phrase:?}");
    }
}

/// What the README quotes from the Dockerfile, `.ci/schemathesis.sh`, the load bench and the
/// store.
#[test]
fn settings_quoted_from_files_are_the_files_s() {
    let dockerfile = read("Dockerfile");
    for line in [
        "ENV AFDI_ADDR=0.0.0.0:8080",
        "AFDI_DATA_DIR=/data",
        "VOLUME [\"/data\"]",
        "EXPOSE 8080",
        "USER afdi:afdi",
        "CMD [\"afdi\", \"healthcheck\"]",
    ] {
        assert!(dockerfile.contains(line), "Dockerfile: {line}");
    }
    let script = read(".ci/schemathesis.sh");
    for setting in [
        "ST_VERSION=4.32.5",
        "AFDI_ST_EXAMPLES:-50",
        "--max-runs-per-scenario 100 --job-timeout-secs 5",
        "--max-running-jobs 2 --max-queued-jobs 4",
    ] {
        assert!(script.contains(setting), ".ci/schemathesis.sh: {setting}");
    }
    let bench = read("benches/diagnose_load.rs");
    for default in ["rate: 20_000.0", "connections: 64"] {
        assert!(
            bench.contains(default),
            "benches/diagnose_load.rs: {default}"
        );
    }
    assert_eq!(afdi::service::store::STORE_FORMAT, "afdi-store");
    {
        use afdi::service::store::Stored;
        assert_eq!(afdi::service::classifiers::StoredClassifier::VERSION, 1);
        assert_eq!(afdi::service::jobs::JobRecord::VERSION, 2);
        assert_eq!(afdi::service::jobs::JobRecord::OLDEST_VERSION, 1);
    }
    let readme = read("README.md");
    for phrase in [
        "from 64 keep-alive connections",
        "open\nloop at 20,000 req/s",
        "{\"format\": \"afdi-store\", \"version\": 1,",
        "installs schemathesis 4.32.5",
        "100 runs per scenario, 5 s per job, 2 running and 4 queued jobs",
        "50\nexamples per operation",
        "listens on `0.0.0.0:8080`, keeps its data in the\n`/data` volume",
    ] {
        assert!(readme.contains(phrase), "README no longer says {phrase:?}");
    }
}

// --- docs/method.md ----------------------------------------------------------------------------

/// docs/method.md §11: the three-tank data.
#[test]
fn three_tank_case_is_the_documented_one() {
    assert_eq!(three_tank::TANK_AREA_M2, 0.0154);
    assert_eq!(three_tank::PIPE_AREA_M2, 5e-5);
    assert_eq!(three_tank::GRAVITY_M_S2, 9.81);
    assert_eq!(three_tank::DEFAULT_REGULARISATION_M, 1e-6);
    // π rf²/Sp at the anticipated 2 mm
    let ratio = std::f64::consts::PI * 2e-3 * 2e-3 / three_tank::PIPE_AREA_M2;
    assert!((ratio - 0.251).abs() < 5e-4, "{ratio}");
    for plant in [ThreeTank::steady(), ThreeTank::dynamic()] {
        let s = plant.spec();
        for (input, nominal) in s.inputs.iter().zip([1e-5, 4e-5]) {
            assert_eq!(
                (input.lower, input.upper, input.nominal),
                (0.0, 1e-4, nominal)
            );
        }
        for state in &s.states {
            assert_eq!(
                (state.lower, state.upper, state.lower_strict),
                (Some(0.0), Some(0.75), true)
            );
        }
        assert!(s.outputs.iter().all(|o| o.noise_sd == 0.001));
        assert_eq!(s.anticipated(), [0.6, 2e-3, 0.95, 0.8, 0.95]);
        assert_eq!(s.n_faults(), 2);
        assert_eq!(s.xi[2].role, Role::Uncertain);
        let c = [
            normal(0.95, 0.0025),
            normal(0.8, 0.0025),
            normal(0.95, 0.0025),
        ];
        let scenarios: Vec<(&str, Vec<Distribution>)> = s
            .scenarios
            .iter()
            .map(|sc| (sc.id.as_str(), sc.xi.clone()))
            .collect();
        let with =
            |a: Distribution, r: Distribution| [a, r].into_iter().chain(c).collect::<Vec<_>>();
        assert_eq!(
            scenarios,
            [
                ("healthy", with(fixed(1.0), fixed(0.0))),
                ("pump1_actuator", with(normal(0.6, 0.0025), fixed(0.0))),
                ("tank2_leak", with(fixed(1.0), normal(2e-3, 1e-6))),
            ]
        );
        assert_eq!(s.diagnosis.components, Components::Fixed { n: 3 });
        assert!(!s.diagnosis.standardise);
        assert_eq!(s.test.samples(), 10);
    }
    let dynamic = ThreeTank::dynamic();
    let TestSpec::Dynamic(d) = &dynamic.spec().test else {
        panic!("dynamic test")
    };
    assert_eq!(d.switch_time_s, 3000.0);
    let times: Vec<f64> = (1..=10).map(|i| 3000.0 + 300.0 * f64::from(i)).collect();
    assert_eq!(d.sample_times_s, times);
    assert_eq!(d.initial, InitialState::SteadyAtNominal);
    assert_eq!((d.ode.rtol, d.ode.atol.as_slice()), (1e-4, &[1e-6][..]));
    assert_eq!(
        (d.ode_design.rtol, d.ode_design.atol.as_slice()),
        (1e-8, &[1e-10][..])
    );
    assert_eq!(
        ThreeTank::steady().spec().test,
        TestSpec::Steady { samples: 10 }
    );
}

/// docs/method.md §12: the diesel data.
#[test]
fn diesel_case_is_the_documented_one() {
    let d = Diesel::new();
    let s: &PlantSpec = d.spec();
    let bounds: Vec<(&str, f64, f64, f64)> = s
        .inputs
        .iter()
        .map(|i| (i.name.as_str(), i.lower, i.upper, i.nominal))
        .collect();
    assert_eq!(
        bounds,
        [
            ("fuel", 0.0010, 0.0189, 0.0082),
            ("egr", 0.10, 1.00, 0.30),
            ("vgt", 0.30, 1.00, 0.75),
            ("speed", 500.0, 2000.0, 1514.0),
        ]
    );
    assert_eq!(s.inputs[3].unit, "rpm");
    assert_eq!(diesel::PAPER_NOMINAL_FUEL, 0.0126);
    let rpm = std::f64::consts::PI / 30.0;
    let sd: Vec<f64> = s.outputs.iter().map(|o| o.noise_sd).collect();
    let expected = [
        5.8e7_f64.sqrt(),
        6.1e7_f64.sqrt(),
        3000.0 * rpm,
        1.6e-4_f64.sqrt(),
        4.3e-6_f64.sqrt(),
    ];
    for (a, b) in sd.iter().zip(expected) {
        assert!(close(*a, b, 1e-12), "{a} vs {b}");
    }
    // 7.6 kPa and 7.8 kPa (docs/method.md §14)
    assert!((sd[0] / 1e3 - 7.6).abs() < 0.05 && (sd[1] / 1e3 - 7.8).abs() < 0.05);
    let upper: Vec<Option<f64>> = s.states.iter().map(|x| x.upper).collect();
    assert_eq!(upper, [Some(2.5e5), Some(2.75e5), None, None, None]);
    assert_eq!(
        s.anticipated(),
        [6.32e-3, 6.32e-3, 0.40, 0.40, 0.736, 0.818]
    );
    assert_eq!(s.n_faults(), 4);
    let eff = [normal(0.736, 1.2e-3), normal(0.818, 5.8e-4)];
    let (leak, drift, zero) = (normal(6.32e-3, 0.40e-6), normal(0.40, 0.014), fixed(0.0));
    let scenario = |f: [Distribution; 4]| f.into_iter().chain(eff).collect::<Vec<_>>();
    let scenarios: Vec<(&str, Vec<Distribution>)> = s
        .scenarios
        .iter()
        .map(|sc| (sc.id.as_str(), sc.xi.clone()))
        .collect();
    assert_eq!(
        scenarios,
        [
            ("healthy", scenario([zero, zero, zero, zero])),
            ("intake_leak", scenario([leak, zero, zero, zero])),
            ("exhaust_leak", scenario([zero, leak, zero, zero])),
            ("vgt_drift", scenario([zero, zero, drift, zero])),
            ("egr_drift", scenario([zero, zero, zero, drift])),
        ]
    );
    assert_eq!(s.test, TestSpec::Steady { samples: 10 });
    assert_eq!(
        s.diagnosis.components,
        Components::Select { min: 1, max: 10 }
    );
    assert!(s.diagnosis.standardise);
}

/// docs/method.md §6 and §4-5, §10: the optimiser's defaults and the tolerances quoted.
#[test]
fn design_defaults_are_the_documented_ones() {
    let o = DesignOptions::new(Criterion::D);
    assert_eq!(o.constraint, ConstraintMode::Robust);
    assert_eq!(o.prior, PriorMode::Uncertain);
    assert_eq!(o.pac_pairs, PacPairs::FaultFaultAndFaultUncertain);
    assert_eq!(o.sensitivity, SensitivityMethod::Exact);
    assert_eq!(
        (
            o.seed,
            o.random_starts,
            o.grid_points,
            o.local_starts,
            o.max_local_evaluations
        ),
        (2019, 8, 256, 3, 200)
    );
    assert_eq!(ROBUST_BOX_SIGMAS, 3.0);
    assert_eq!(RANK_TOLERANCE, 1e-10);
    assert_eq!(DECISION_TOLERANCE, 1e-9);
}

/// Half a unit of the last digit of a decimal as printed (`0.0082` → 5e-5, `7.63e-5` → 5e-8).
fn half_unit(printed: &str) -> f64 {
    let (mantissa, exponent) = printed.split_once('e').unwrap_or((printed, "0"));
    let decimals = mantissa.split_once('.').map_or(0, |(_, d)| d.len()) as i32;
    let exponent: i32 = exponent.parse().expect("exponent");
    0.5 * 10f64.powi(exponent - decimals)
}

/// docs/method.md §15: the reproduction table is the golden fixtures' (k, N', ACCR to three
/// decimals, the paper's ACCR, every input to its last printed digit; "0" is under a millionth
/// of the input's range).
#[test]
fn reproduction_table_is_the_fixtures() {
    let method = read("docs/method.md");
    let rows = table_after(&method, "## 15. Reproduction");
    let mut seen = 0;
    for case in ["three-tank", "three-tank-dynamic", "diesel"] {
        let fixture: Value =
            serde_json::from_str(&read(&format!("tests/fixtures/reproduce-{case}.json")))
                .expect("fixture");
        let plant = cases::builtin(case).expect("case");
        for result in fixture["results"].as_array().expect("results") {
            let criterion = result["criterion"].as_str().expect("criterion");
            let row = rows
                .iter()
                .find(|r| r[0] == case && r[1] == criterion)
                .unwrap_or_else(|| panic!("docs/method.md §15 has no row {case} {criterion}"));
            seen += 1;
            let what = format!("{case} {criterion}");
            assert_eq!(row[3], result["k"].to_string(), "{what}: k");
            assert_eq!(row[4], result["components"].to_string(), "{what}: N'");
            let accuracy = result["accuracy"].as_f64().expect("accuracy");
            assert_eq!(row[5], format!("{accuracy:.3}"), "{what}: ACCR");
            let paper = paper_accuracy(case, criterion);
            assert_eq!(paper, result["paper_accuracy"].as_f64(), "{what}");
            match paper {
                None => assert_eq!(row[6], "—", "{what}: paper"),
                Some(p) => assert_eq!(row[6].parse::<f64>().ok(), Some(p), "{what}: paper"),
            }
            let inputs: Vec<(&str, &str)> = row[2]
                .split(", ")
                .map(|pair| pair.split_once(" = ").expect("name = value"))
                .collect();
            assert_eq!(inputs.len(), plant.spec().inputs.len(), "{what}");
            for (name, printed) in inputs {
                let value = result["design"][name].as_f64().expect("design value");
                let input = plant
                    .spec()
                    .inputs
                    .iter()
                    .find(|i| i.name == name)
                    .expect("input");
                let ok = if printed == "0" {
                    value.abs() <= 1e-6 * (input.upper - input.lower)
                } else {
                    let shown: f64 = printed.parse().expect("a number");
                    (value - shown).abs() <= half_unit(printed)
                };
                assert!(
                    ok,
                    "{what}: {name} = {value}, docs/method.md shows {printed}"
                );
            }
        }
    }
    assert_eq!(
        seen,
        rows.len(),
        "rows in docs/method.md §15 without a fixture result"
    );
}

// --- docs/diesel-model.md ----------------------------------------------------------------------

/// docs/diesel-model.md: the saturations, limits and constants it quotes.
#[test]
fn diesel_model_constants_are_the_documented_ones() {
    use afdi_core::model::diesel::{compressor, cylinder, egr, leaks, manifolds, steady, turbine};
    let d = Diesel::new();
    let p = d.params();
    let rpm = std::f64::consts::PI / 30.0;
    // §1: actuator and fuel saturations, the x_egr cap
    assert_eq!(
        (
            egr::saturate_command(-5.0_f64),
            egr::saturate_command(150.0_f64)
        ),
        (0.0, 100.0)
    );
    assert_eq!(
        (
            turbine::saturate_command(10.0_f64),
            turbine::saturate_command(150.0_f64)
        ),
        (20.0, 100.0)
    );
    assert_eq!(d.injected_fuel(1e-6, 2000.0), 1.0);
    assert_eq!(d.injected_fuel(0.0189, 500.0), 250.0);
    let u = [0.0100, 0.80, 0.40, 1500.0];
    let x = d.steady_state(&u, &diesel::NOMINAL_XI).expect("steady");
    let mut a = d.air_path(&x, &u, &diesel::NOMINAL_XI);
    a.w_egr = 100.0 * a.w_c();
    assert_eq!(a.x_egr(), 0.9);
    // §3, §5, §6: saturation constants
    assert_eq!((cylinder::T_E_MAX_K, cylinder::T_1_MIN_K), (1500.0, 273.0));
    assert_eq!(cylinder::MAX_FIXED_POINT_ITERATIONS, 200);
    assert_eq!(
        (turbine::PI_T_MAX, turbine::ETA_TM_LIMITS),
        (0.9999, (0.2, 1.0))
    );
    assert_eq!(
        (
            compressor::W_C_MIN,
            compressor::ETA_C_MIN,
            compressor::C_PHI1_MIN
        ),
        (1e-4, 0.2, 0.1)
    );
    // §7: integrator limits
    let l = manifolds::integrator_limits(p);
    assert_eq!(l[0], (0.5 * p.p_amb, 10.0 * p.p_amb));
    assert_eq!(l[1], (0.5 * p.p_amb, 20.0 * p.p_amb));
    assert_eq!((l[2], l[3]), ((0.0, 1.0), (0.0, 1.0)));
    assert!(close(l[4].0, 100.0 * rpm, 1e-12) && close(l[4].1, 200_000.0 * rpm, 1e-12));
    // §8-9: leaks, efficiencies, the engine
    assert_eq!(leaks::DEFAULT_REGULARISATION, 0.01);
    assert_eq!(
        diesel::NOMINAL_XI[4..],
        [0.736_360_787_972_458_3, 0.818_002_726_891_074]
    );
    assert_eq!((p.n_cyl, p.v_d), (6.0, 0.01274));
    // §10: the reference start
    let start = steady::reference_start(d.engine());
    assert_eq!((start[0], start[1]), (p.p_amb, p.p_amb));
    assert!(close(start[2], 50_000.0 * rpm, 1e-6), "{}", start[2]);
    // §11: the options' defaults
    let o = DieselOptions::default();
    assert_eq!(o.drift_unit, DriftUnit::FractionOfRange);
    assert!(o.fuel_saturation);
    assert_eq!(
        (o.leak_discharge_coefficient, o.leak_regularisation),
        (1.0, 0.01)
    );
}
