//! The `afdi` command line: `serve`, `design`, `train`, `reproduce`, and `openapi`,
//! `healthcheck` and `store import` for the service.

use std::io::Write;
use std::path::{Path, PathBuf};
use std::process::ExitCode;
use std::sync::Arc;
use std::sync::atomic::{AtomicU32, Ordering};

use clap::{Args, Parser, Subcommand, ValueEnum};

use afdi_core::design::constraints::ConstraintMode;
use afdi_core::design::criteria::Criterion;
use afdi_core::design::information::{PriorKind, PriorMode};
use afdi_core::design::optimize::{DesignOptions, evaluate_design, optimize};
use afdi_core::design::params::DesignParams;
use afdi_core::diagnosis::params::TrainingParams;
use afdi_core::diagnosis::training::train;
use afdi_core::model::diesel::{DieselOptions, DriftUnit};
use afdi_core::model::multi_test::{TestKind, TestPlan};
use afdi_core::model::user::UserPlant;
use afdi_core::model::user::definition::ModelDefinition;
use afdi_core::model::{Components, InitialState, Plant, PlantSpec, cases};
use afdi_core::progress::Progress;
use afdi_core::report::{ModelReport, model_report};
use afdi_core::reproduce::{format_table, reproduce};

/// Active fault diagnosis: optimal test designs and PCA/k-NN classifiers (Palmer & Bollas 2019).
#[derive(Debug, Parser)]
#[command(name = "afdi", version, about)]
pub struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Debug, Clone, Copy, ValueEnum)]
enum ConstraintArg {
    Robust,
    Anticipated,
}

#[derive(Debug, Clone, Copy, ValueEnum)]
enum PriorArg {
    Uncertain,
    All,
    Auto,
    On,
    Off,
}

impl PriorArg {
    fn mode(self) -> PriorMode {
        match self {
            Self::Uncertain => PriorMode::Uncertain,
            Self::All => PriorMode::All,
            Self::Auto => PriorMode::Auto,
            Self::On => PriorMode::On,
            Self::Off => PriorMode::Off,
        }
    }
}

/// Each dynamic test's input profile as a table, one line a level (nothing for a steady test).
fn print_staircase(spec: &PlantSpec, u: &[f64]) {
    let header: Vec<String> = spec
        .inputs
        .iter()
        .map(|i| format!("{:>14}", format!("{} [{}]", i.name, i.unit)))
        .collect();
    for k in 0..spec.n_tests() {
        let profile = spec.test_profile(u, k);
        if profile.is_empty() {
            continue;
        }
        if spec.n_tests() > 1 {
            println!("  input profile of test {}:", k + 1);
        } else {
            println!("  input profile:");
        }
        println!("    {:>17}  {}", "t [s]", header.join(" "));
        for level in &profile {
            let values: Vec<String> = level.inputs.iter().map(|v| format!("{v:>14.6e}")).collect();
            let span = format!("{:.0} - {:.0}", level.start_s, level.end_s);
            let note = if level.pre_test {
                "  (pre-test, nominal)"
            } else {
                ""
            };
            println!("    {span:>17}  {}{note}", values.join(" "));
        }
    }
}

/// The prior's name as the API and `--json` spell it.
fn prior_kind_name(kind: PriorKind) -> &'static str {
    match kind {
        PriorKind::None => "none",
        PriorKind::Uncertain => "uncertain",
        PriorKind::All => "all",
    }
}

/// `afdi store …`.
#[derive(Debug, Subcommand)]
enum StoreCommand {
    /// Copy a data directory (cases, classifiers, job records, active classifiers) into a
    /// PostgreSQL store; the directory's server must be stopped (its lock is taken).
    Import {
        /// The data directory.
        dir: PathBuf,
        /// The PostgreSQL store (postgres://user:password@host:port/database).
        #[arg(long = "store", env = "AFDI_STORE", value_name = "URL")]
        url: String,
    },
}

#[derive(Debug, Subcommand)]
enum Command {
    /// Run the HTTP service.
    Serve(crate::service::ServeArgs),
    /// Print the service's OpenAPI document (the committed openapi/openapi.json).
    Openapi,
    /// Manage the store.
    Store {
        #[command(subcommand)]
        action: StoreCommand,
    },
    /// Check that a local server answers GET /health (exit status 0 when healthy).
    Healthcheck {
        /// The server's address (0.0.0.0 means loopback).
        #[arg(long, env = "AFDI_ADDR", default_value = "127.0.0.1:8080")]
        addr: std::net::SocketAddr,
    },
    /// Optimise a test design.
    Design {
        #[command(flatten)]
        case: CaseArgs,
        /// Criterion: d, e, ds, pac, a, es, modified_e, g.
        #[arg(long)]
        criterion: String,
        /// State bounds over the ±3σ box (robust) or at ξ̃ (anticipated).
        #[arg(long, value_enum, default_value = "robust")]
        constraint: ConstraintArg,
        /// Prior information, added when the data FIM is singular at the nominal design:
        /// uncertain (the uncertain parameters' and inputs' only; the default), all (every
        /// element of xi, faults included; the earlier default, also called auto); on (every
        /// element, always), off.
        #[arg(long, value_enum, default_value = "uncertain")]
        prior: PriorArg,
        /// Seed of the random starts (default 2019).
        #[arg(long)]
        seed: Option<u64>,
        /// Evaluate the criterion at this design (comma-separated, in the design's order, as
        /// `afdi design` prints it) instead of optimising.
        #[arg(long, value_delimiter = ',')]
        at: Option<Vec<f64>>,
        /// Print JSON.
        #[arg(long)]
        json: bool,
    },
    /// Train and assess a classifier at a design, and write it as JSON.
    Train {
        #[command(flatten)]
        case: CaseArgs,
        /// The design, as comma-separated input values in the case's input order (SI; rpm for
        /// the diesel speed).
        #[arg(long, value_delimiter = ',', required = true)]
        design: Vec<f64>,
        #[command(flatten)]
        training: TrainingArgs,
        /// Output file (default: stdout).
        #[arg(long)]
        out: Option<std::path::PathBuf>,
    },
    /// Check a model definition file and print its report: the nominal test, the
    /// sensitivities, the information's rank and what the test cannot tell apart.
    CheckModel {
        /// The model definition (JSON; see examples/).
        file: PathBuf,
        /// Print the report as JSON.
        #[arg(long)]
        json: bool,
    },
    /// Reproduce the paper's tables for a case: the nominal, D, Ds, E and PAC designs, each
    /// trained and assessed.
    Reproduce {
        /// Case: three-tank or diesel (three-tank-dynamic, or three-tank with --dynamic).
        #[arg(required_unless_present = "model_file")]
        case: Option<String>,
        /// A model definition file (JSON) instead of a built-in case.
        #[arg(long = "model", value_name = "FILE", conflicts_with = "case")]
        model_file: Option<PathBuf>,
        /// The dynamic test (three-tank).
        #[arg(long)]
        dynamic: bool,
        /// Prior information of every design (as for `afdi design`; default uncertain).
        #[arg(long, value_enum, default_value = "uncertain")]
        prior: PriorArg,
        #[command(flatten)]
        model: ModelArgs,
        #[command(flatten)]
        training: TrainingArgs,
        /// Print one JSON object.
        #[arg(long)]
        json: bool,
    },
}

/// Which case, and its open modelling choices.
#[derive(Debug, Args)]
struct CaseArgs {
    /// Case id (three-tank, three-tank-dynamic, diesel).
    #[arg(long, required_unless_present = "model_file")]
    case: Option<String>,
    /// A model definition file (JSON; see examples/) instead of a built-in case.
    #[arg(long = "model", value_name = "FILE", conflicts_with = "case")]
    model_file: Option<PathBuf>,
    /// Use the dynamic test of the case (three-tank → three-tank-dynamic).
    #[arg(long)]
    dynamic: bool,
    #[command(flatten)]
    model: ModelArgs,
}

/// The open modelling choices of the built-in cases.
#[derive(Debug, Args)]
struct ModelArgs {
    /// Nominal design, comma-separated in the case's input order (SI; rpm for the diesel speed).
    #[arg(long, value_delimiter = ',')]
    nominal: Option<Vec<f64>>,
    /// Dynamic three-tank: the state at t = 0 (the steady state at the nominal design, or empty
    /// tanks).
    #[arg(long, value_enum)]
    initial: Option<InitialArg>,
    /// Diesel: unit of the actuator drifts.
    #[arg(long, value_enum)]
    drift_unit: Option<DriftUnitArg>,
    /// Diesel: do not saturate the injected fuel at 250 mg/cycle.
    #[arg(long)]
    no_fuel_saturation: bool,
    /// Diesel: discharge coefficient of the leak orifices.
    #[arg(long)]
    leak_cd: Option<f64>,
    /// Dynamic three-tank: input levels after the switch (`Nstep`, equal durations); the design
    /// then has 2 × steps values, u1[1], u2[1], u1[2], …
    #[arg(long)]
    steps: Option<usize>,
    /// Dynamic three-tank with --steps > 1: the switching times are design variables too
    /// (switch[2], …, in s), every level lasting at least this many seconds.
    #[arg(long, value_name = "MIN_S")]
    switching: Option<f64>,
    /// Tests per diagnosis, each with its own design (`Ntest`): a count of the case's test
    /// (`2`) or kinds in order (`steady,dynamic`; a dynamic test where the case has one). The
    /// design then has test1.u1, …, test2.u1, …; the measurement is test 1's samples, then
    /// test 2's.
    #[arg(long)]
    tests: Option<String>,
}

#[derive(Debug, Clone, Copy, ValueEnum)]
enum InitialArg {
    Steady,
    Empty,
}

#[derive(Debug, Clone, Copy, ValueEnum)]
enum DriftUnitArg {
    /// +0.40 = +40 percentage points.
    Fraction,
    /// +0.40 = +0.4 percentage points.
    Percent,
    /// +0.40 = +40 % of the command.
    Relative,
}

/// Training settings.
#[derive(Debug, Args)]
struct TrainingArgs {
    /// Monte Carlo runs per scenario and set (default 2000).
    #[arg(long)]
    runs: Option<usize>,
    /// Master seed (default 2019).
    #[arg(long)]
    seed: Option<u64>,
    /// Principal components N': a number, or a range MIN-MAX chosen with k on the validation
    /// set (default: the case's).
    #[arg(long)]
    components: Option<String>,
    /// Standardise the measurements by their fault-free standard deviation before PCA
    /// (default: the case's).
    #[arg(long)]
    standardise: Option<bool>,
}

impl TrainingArgs {
    /// The parameters as asked for; the library applies the defaults and limits.
    fn params(&self) -> Result<TrainingParams, String> {
        let components = match &self.components {
            None => None,
            Some(text) => Some(parse_components(text)?),
        };
        Ok(TrainingParams {
            runs_per_scenario: self.runs,
            seed: self.seed,
            components,
            standardise: self.standardise,
            k_candidates: None,
        })
    }
}

fn parse_components(text: &str) -> Result<Components, String> {
    let number = |t: &str| {
        t.trim()
            .parse::<usize>()
            .map_err(|_| format!("--components {text:?}: expected a number or MIN-MAX"))
    };
    match text.split_once('-') {
        Some((lo, hi)) => Ok(Components::Select {
            min: number(lo)?,
            max: number(hi)?,
        }),
        None => Ok(Components::Fixed { n: number(text)? }),
    }
}

impl CaseArgs {
    fn plant(&self) -> Result<Arc<dyn Plant>, String> {
        self.model.load(
            self.case.as_deref(),
            self.model_file.as_deref(),
            self.dynamic,
        )
    }
}

/// Reads and compiles a model definition file.
fn user_plant(path: &Path) -> Result<UserPlant, String> {
    let text = std::fs::read_to_string(path).map_err(|e| format!("{}: {e}", path.display()))?;
    let definition: ModelDefinition =
        serde_json::from_str(&text).map_err(|e| format!("{}: {e}", path.display()))?;
    UserPlant::new(definition).map_err(|e| format!("{}: {e}", path.display()))
}

/// `--tests`: a count or comma-separated kinds.
fn parse_tests(text: &str) -> Result<TestPlan, String> {
    if let Ok(n) = text.trim().parse::<usize>() {
        return Ok(TestPlan::Count(n));
    }
    text.split(',')
        .map(|k| match k.trim() {
            "steady" => Ok(TestKind::Steady),
            "dynamic" => Ok(TestKind::Dynamic),
            other => Err(format!(
                "--tests {text:?}: {other:?} is neither a count nor steady or dynamic"
            )),
        })
        .collect::<Result<Vec<_>, _>>()
        .map(TestPlan::Kinds)
}

impl ModelArgs {
    /// The test plan of `--tests` (the case's one test without it).
    fn test_plan(&self) -> Result<TestPlan, String> {
        let plan = match &self.tests {
            None => TestPlan::default(),
            Some(text) => parse_tests(text)?,
        };
        plan.check().map_err(|e| format!("--tests: {e}"))?;
        Ok(plan)
    }

    /// The built-in case `case` with these choices, or the model in `file`, with the tests of
    /// `--tests`.
    fn load(
        &self,
        case: Option<&str>,
        file: Option<&Path>,
        dynamic: bool,
    ) -> Result<Arc<dyn Plant>, String> {
        let plant = self.load_case(case, file, dynamic)?;
        self.test_plan()?
            .apply(plant)
            .map_err(|e| format!("--tests: {e}"))
    }

    fn load_case(
        &self,
        case: Option<&str>,
        file: Option<&Path>,
        dynamic: bool,
    ) -> Result<Arc<dyn Plant>, String> {
        match (case, file) {
            (_, Some(path)) => {
                if self.nominal.is_some()
                    || self.initial.is_some()
                    || self.drift_unit.is_some()
                    || self.no_fuel_saturation
                    || self.leak_cd.is_some()
                    || self.steps.is_some()
                    || self.switching.is_some()
                    || dynamic
                {
                    return Err(
                        "--nominal, --initial, --steps, --switching, --dynamic and the diesel options apply to built-in cases; a model file states its own"
                            .into(),
                    );
                }
                Ok(Arc::new(user_plant(path)?))
            }
            (Some(case), None) => self.plant(case, dynamic),
            (None, None) => Err("give --case or --model".into()),
        }
    }

    fn plant(&self, case: &str, dynamic: bool) -> Result<Arc<dyn Plant>, String> {
        let id = if dynamic && !case.ends_with("-dynamic") {
            format!("{case}-dynamic")
        } else {
            case.to_string()
        };
        let diesel = (self.drift_unit.is_some()
            || self.no_fuel_saturation
            || self.leak_cd.is_some())
        .then(|| {
            let mut o = DieselOptions::default();
            if let Some(unit) = self.drift_unit {
                o.drift_unit = match unit {
                    DriftUnitArg::Fraction => DriftUnit::FractionOfRange,
                    DriftUnitArg::Percent => DriftUnit::PercentagePoints,
                    DriftUnitArg::Relative => DriftUnit::RelativeToCommand,
                };
            }
            o.fuel_saturation = !self.no_fuel_saturation;
            if let Some(cd) = self.leak_cd {
                o.leak_discharge_coefficient = cd;
            }
            o
        });
        if let Some(cd) = self.leak_cd
            && !(cd > 0.0 && cd <= 1.0)
        {
            return Err(format!("--leak-cd {cd} is outside (0, 1]"));
        }
        let n_states = cases::builtin(&id).map_or(0, |p| p.spec().states.len());
        let overrides = cases::CaseOverrides {
            nominal: self.nominal.clone(),
            initial_state: self.initial.map(|i| match i {
                InitialArg::Steady => InitialState::SteadyAtNominal,
                InitialArg::Empty => InitialState::Given {
                    state: vec![0.0; n_states],
                },
            }),
            diesel,
            steps: self.steps,
            switching_min_duration_s: self.switching,
        };
        cases::builtin_with(&id, &overrides).map_err(|e| e.to_string())
    }
}

/// Prints progress to stderr in 5 % steps.
struct StderrProgress {
    label: String,
    last: AtomicU32,
}

impl StderrProgress {
    fn new(label: &str) -> Self {
        Self {
            label: label.into(),
            last: AtomicU32::new(0),
        }
    }
}

impl Progress for StderrProgress {
    fn report(&self, fraction: f64) {
        let step = (fraction.clamp(0.0, 1.0) * 20.0).floor() as u32;
        if self.last.fetch_max(step, Ordering::Relaxed) < step {
            eprintln!("{}: {:>3}%", self.label, step * 5);
        }
    }
    fn cancelled(&self) -> bool {
        false
    }
}

/// The report as text, for a plant engineer.
fn format_report(plant: &UserPlant, r: &ModelReport) -> String {
    use std::fmt::Write as _;
    let spec = plant.spec();
    let mut out = String::new();
    let (rhs, outputs) = plant.instructions();
    let _ = writeln!(out, "{}: {}", spec.id, spec.title);
    let _ = writeln!(
        out,
        "  compiled: {} inputs, {} elements of ξ ({} faults), {} states, {} outputs; {rhs} + {outputs} instructions",
        spec.inputs.len(),
        spec.xi.len(),
        spec.n_faults(),
        spec.states.len(),
        spec.outputs.len()
    );
    let at: Vec<&str> = r.nominal_runs.iter().map(|n| n.at.as_str()).collect();
    let _ = writeln!(
        out,
        "  nominal test ({}): runs at {}; the state bounds hold",
        spec.test.mode(),
        at.join(", ")
    );
    let _ = writeln!(
        out,
        "  sensitivities: exact (AD) against central differences (relative step {:e}): largest gap {:.2e} ({})",
        r.sensitivities.relative_step,
        r.sensitivities.largest_relative_gap,
        r.sensitivities.worst_element
    );
    for info in &r.information {
        let eig: Vec<String> = info
            .eigenvalues
            .iter()
            .map(|v| format!("{v:.3e}"))
            .collect();
        let _ = writeln!(
            out,
            "  information {}: rank {} of {} (threshold {:e} of the largest eigenvalue); eigenvalues {}",
            match info.prior_kind {
                _ if !info.prior => "of the data",
                Some(PriorKind::Uncertain) => "with the prior of the uncertain elements",
                _ => "with the prior of every element",
            },
            info.rank,
            info.size,
            r.rank_tolerance,
            eig.join(", ")
        );
        for p in &info.correlated_pairs {
            let _ = writeln!(
                out,
                "    strongly correlated: {} and {} ({:+.4})",
                p.a, p.b, p.correlation
            );
        }
    }
    if !r.confounded.is_empty() {
        let _ = writeln!(out, "  what this test cannot tell apart:");
        for d in &r.confounded {
            let _ = writeln!(out, "    - {}", d.description);
        }
    }
    if !r.null_space.is_empty() {
        let _ = writeln!(
            out,
            "  null space of the data information ({} directions):",
            r.null_space.len()
        );
        for d in &r.null_space {
            let _ = writeln!(out, "    - {}", d.description);
        }
    }
    if !r.warnings.is_empty() {
        let _ = writeln!(out, "  warnings:");
        for w in &r.warnings {
            let _ = writeln!(out, "    - {}: {}", w.kind, w.message);
        }
    }
    out
}

fn write_json<T: serde::Serialize>(value: &T) -> Result<(), String> {
    let text = serde_json::to_string_pretty(value).map_err(|e| e.to_string())?;
    let mut out = std::io::stdout().lock();
    writeln!(out, "{text}").map_err(|e| e.to_string())
}

fn init_tracing() {
    use std::io::IsTerminal;
    let filter = tracing_subscriber::EnvFilter::try_from_default_env()
        .unwrap_or_else(|_| tracing_subscriber::EnvFilter::new("info"));
    let _ = tracing_subscriber::fmt()
        .with_env_filter(filter)
        .with_ansi(std::io::stdout().is_terminal())
        .try_init();
}

fn serve(args: crate::service::ServeArgs) -> Result<(), String> {
    init_tracing();
    let runtime = tokio::runtime::Builder::new_multi_thread()
        .enable_all()
        .thread_name("afdi-http")
        .build()
        .map_err(|e| format!("cannot start the async runtime: {e}"))?;
    runtime
        .block_on(crate::service::run(args))
        .map_err(|e| format!("{e:#}"))
}

/// `afdi store import DIR --store URL`.
fn store_import(dir: &Path, url: &str) -> Result<(), String> {
    use crate::service::store::{Store, import, postgres};
    if !postgres::is_url(url) {
        return Err(
            "--store: a PostgreSQL URL, postgres://user:password@host:port/database".into(),
        );
    }
    if !dir.is_dir() {
        return Err(format!("{}: not a directory", dir.display()));
    }
    let from = Store::open(dir).map_err(|e| e.to_string())?;
    let to = Store::connect(url).map_err(|e| e.to_string())?;
    let imported = import(&from, &to).map_err(|e| e.to_string())?;
    for reason in &imported.skipped {
        eprintln!("skipped: {reason}");
    }
    let counts: Vec<String> = imported
        .copied
        .iter()
        .map(|(c, n)| format!("{n} {}", c.kind()))
        .collect();
    println!(
        "imported {} into {}: {}",
        dir.display(),
        to.describe(),
        counts.join(", ")
    );
    Ok(())
}

fn run(cli: Cli) -> Result<(), String> {
    match cli.command {
        Command::Serve(args) => serve(args),
        Command::Openapi => std::io::stdout()
            .lock()
            .write_all(
                crate::service::openapi::spec_json(
                    &crate::service::openapi::DocConfig::reference(),
                    &cases::all(),
                )
                .as_bytes(),
            )
            .map_err(|e| format!("cannot write the document: {e}")),
        Command::Store {
            action: StoreCommand::Import { dir, url },
        } => store_import(&dir, &url),
        Command::Healthcheck { addr } => {
            crate::service::healthcheck(addr, std::time::Duration::from_secs(3))
        }
        Command::Design {
            case,
            criterion,
            constraint,
            prior,
            seed,
            at,
            json,
        } => {
            let plant = case.plant()?;
            let criterion = Criterion::parse(&criterion).ok_or_else(|| {
                format!(
                    "unknown criterion {criterion:?}; use one of {}",
                    Criterion::ALL.map(|c| c.id()).join(", ")
                )
            })?;
            let options = DesignParams {
                constraint: Some(match constraint {
                    ConstraintArg::Robust => ConstraintMode::Robust,
                    ConstraintArg::Anticipated => ConstraintMode::Anticipated,
                }),
                prior: Some(prior.mode()),
                seed,
                tests: Some(case.model.test_plan()?),
                ..DesignParams::new(criterion)
            }
            .check()
            .map_err(|e| e.to_string())?;
            let result = match &at {
                Some(u) => evaluate_design(plant.as_ref(), u, &options),
                None => optimize(plant.as_ref(), &options, &StderrProgress::new("design")),
            }
            .map_err(|e| e.to_string())?;
            if json {
                write_json(&result)
            } else {
                if at.is_some() {
                    println!("{} design evaluated by {}:", result.case, criterion.id());
                } else {
                    println!("{} {}-optimal design:", result.case, criterion.id());
                }
                for v in &result.design {
                    println!("  {} = {:.6e} {}", v.name, v.value, v.unit);
                }
                let u: Vec<f64> = result.design.iter().map(|v| v.value).collect();
                print_staircase(plant.spec(), &u);
                println!(
                    "  criterion: {}",
                    serde_json::to_string(&result.value).unwrap_or_default()
                );
                println!(
                    "  information rank {} of {} (data alone: {}), prior {}",
                    result.information.rank,
                    result.information.size,
                    result.information.data_rank,
                    prior_kind_name(result.prior_kind())
                );
                if let Some(share) = result.fault_data_information {
                    println!(
                        "  data information of the least informed fault direction: {share:.4e}"
                    );
                }
                if let Some(r) = &result.rejected {
                    println!(
                        "  {} candidate designs rejected as uninformative (fault data information < {}); first: {:?}",
                        r.count,
                        r.min_fault_data_information,
                        r.designs.first()
                    );
                }
                for m in &result.margins {
                    println!(
                        "  {} {:?} bound {:.4}: worst {:.4}, margin {:.3e}",
                        m.state, m.side, m.limit, m.worst, m.margin
                    );
                }
                println!(
                    "  constraint: {:?}, {} evaluations",
                    result.constraint, result.evaluations
                );
                Ok(())
            }
        }
        Command::Train {
            case,
            design,
            training,
            out,
        } => {
            let plant = case.plant()?;
            let options = training
                .params()?
                .check(plant.spec())
                .map_err(|e| e.to_string())?;
            let classifier = train(
                plant.as_ref(),
                &design,
                &options,
                &StderrProgress::new("train"),
            )
            .map_err(|e| e.to_string())?;
            eprintln!(
                "accuracy {:.3}, k = {}, N' = {}",
                classifier.assessment.accuracy, classifier.k, classifier.pca.n_components
            );
            match out {
                Some(path) => {
                    let text = serde_json::to_string(&classifier).map_err(|e| e.to_string())?;
                    std::fs::write(&path, text).map_err(|e| format!("{}: {e}", path.display()))
                }
                None => write_json(&classifier),
            }
        }
        Command::CheckModel { file, json } => {
            let plant = user_plant(&file)?;
            let report = model_report(&plant).map_err(|e| format!("{}: {e}", file.display()))?;
            if json {
                write_json(&report)
            } else {
                print!("{}", format_report(&plant, &report));
                Ok(())
            }
        }
        Command::Reproduce {
            case,
            model_file,
            dynamic,
            prior,
            model,
            training,
            json,
        } => {
            let plant = model.load(case.as_deref(), model_file.as_deref(), dynamic)?;
            let training = training
                .params()?
                .check(plant.spec())
                .map_err(|e| e.to_string())?;
            let design = DesignOptions {
                prior: prior.mode(),
                tests: model.test_plan()?,
                ..DesignOptions::new(Criterion::D)
            };
            let r = reproduce(
                plant.as_ref(),
                &design,
                &training,
                &StderrProgress::new("reproduce"),
            )
            .map_err(|e| e.to_string())?;
            if json {
                write_json(&r)
            } else {
                print!("{}", format_table(&r));
                Ok(())
            }
        }
    }
}

/// Entry point of the `afdi` binary.
pub fn main() -> ExitCode {
    let cli = Cli::parse();
    match run(cli) {
        Ok(()) => ExitCode::SUCCESS,
        Err(message) => {
            eprintln!("error: {message}");
            ExitCode::FAILURE
        }
    }
}
