//! How far the fast step is from a fine explicit reference, over 0–1.0 s, at several time steps:
//! the committed baseline and prosthesis rises, and every muscle at a constant 0.3 excitation on
//! both models (the body slides back on the seat). Prints the largest pelvis translation and
//! joint angle differences, sampled every 2 ms, and the friction reversals.
//!
//! `cargo run --release --example step_accuracy [DT ...]` (default 0.00025 0.0005 0.001 0.002).

use std::path::PathBuf;
use std::sync::Arc;
use sts_opt::evaluate::Evaluator;
use sts_opt::model::load::load_model;
use sts_opt::model::{DofKind, Dynamics, FibreSolver, FrictionIntegration, Model};
use sts_opt::params::ParFile;
use sts_opt::scenario::load_scenario;
use sts_opt::sim::{Controller, SimState, Simulation};

/// The explicit reference step (s): rapier's pipeline, explicit contacts, bracketed fibres.
const REFERENCE_STEP: f64 = 0.0000625;
/// Sampling period of the comparison (s): a multiple of every step compared.
const SAMPLE: f64 = 0.002;
/// Compared window (s).
const UNTIL: f64 = 1.0;

fn crate_path(rel: &str) -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR")).join(rel)
}

/// `model` at step `dt`: the fast step, or with `reference` the explicit one.
fn integrated(model: &Model, dt: f64, reference: bool) -> Arc<Model> {
    let mut m = model.clone();
    m.time_step = dt;
    if reference {
        m.dynamics = Dynamics::Rapier;
        m.friction_integration = FrictionIntegration::Explicit;
        m.fibre_solver = FibreSolver::Bracketed;
    } else {
        m.dynamics = Dynamics::Crba;
        m.friction_integration = FrictionIntegration::Implicit;
        m.fibre_solver = FibreSolver::Newton { iterations: 3 };
    }
    Arc::new(m)
}

/// A run: generalised coordinates every [`SAMPLE`], its model and its friction reversals.
struct Run {
    rows: Vec<Vec<f64>>,
    model: Arc<Model>,
    reversals: u64,
}

/// The committed result `results/<name>` to [`UNTIL`].
fn committed_rise(name: &str, dt: f64, reference: bool) -> Run {
    let path = crate_path(&format!("results/{name}/scenario.ron"));
    let mut s = load_scenario(&path, &[format!("objective.duration={UNTIL}")])
        .unwrap_or_else(|e| panic!("{e}"));
    s.model = integrated(&s.model, dt, reference);
    for also in s.also_models.iter_mut() {
        *also = integrated(also, dt, reference);
    }
    let par = crate_path(&format!("results/{name}/best.par"));
    let text = std::fs::read_to_string(&par).unwrap_or_else(|e| panic!("{e}"));
    let parsed =
        ParFile::parse(&text, &par.display().to_string()).unwrap_or_else(|e| panic!("{e}"));
    let (x, _) = s.params.values_from(&parsed);
    let model = s.model.clone();
    let every = (SAMPLE / dt).round() as u64;
    let (score, table) = Evaluator::new(s).evaluate_recorded(&x, every);
    let columns: Vec<usize> = model
        .dofs
        .iter()
        .map(|d| table.column(&d.name).expect("a column per DoF"))
        .collect();
    let rows = table
        .rows
        .iter()
        .filter(|r| r[0] > 0.0 && r[0] <= UNTIL + 1e-9)
        .map(|r| columns.iter().map(|&c| r[c]).collect())
        .collect();
    Run {
        rows,
        model,
        reversals: score.friction_reversals,
    }
}

/// Every muscle at 0.3, actuators off.
struct Constant;

impl Controller for Constant {
    fn control(&mut self, _: &SimState, excitations: &mut [f64], torques: &mut [f64]) {
        excitations.fill(0.3);
        torques.fill(0.0);
    }
}

/// The model file `path` under a constant excitation to [`UNTIL`].
fn constant_excitation(path: &str, dt: f64, reference: bool) -> Run {
    let loaded = load_model(&crate_path(path)).unwrap_or_else(|e| panic!("{e}"));
    let model = integrated(&loaded.model, dt, reference);
    let mut sim = Simulation::new(model.clone());
    let every = (SAMPLE / dt).round() as u64;
    let mut rows = Vec::new();
    while sim.state().time < UNTIL - 1e-9 {
        if let Err(e) = sim.step(&mut Constant) {
            eprintln!("{path} at {dt} s: stopped: {e}");
            break;
        }
        if sim.steps().is_multiple_of(every) {
            rows.push(sim.state().q.clone());
        }
    }
    Run {
        rows,
        model,
        reversals: sim.friction_reversals(),
    }
}

/// Largest pelvis translation (mm) and joint angle (deg, with its DoF) difference.
fn difference(run: &Run, reference: &Run) -> String {
    let (mut pelvis, mut joint, mut worst) = (0.0_f64, 0.0_f64, String::new());
    for (a, b) in run.rows.iter().zip(&reference.rows) {
        for (k, dof) in run.model.dofs.iter().enumerate() {
            let e = (a[k] - b[k]).abs();
            if dof.kind == DofKind::Translation {
                pelvis = pelvis.max(e);
            } else if e > joint {
                joint = e;
                worst = dof.name.clone();
            }
        }
    }
    let compared = run.rows.len().min(reference.rows.len());
    format!(
        "{:.2} mm / {:.2} deg ({worst}), {} friction reversals, {compared} samples",
        pelvis * 1e3,
        joint.to_degrees(),
        run.reversals
    )
}

fn main() {
    let parsed: Result<Vec<f64>, _> = std::env::args().skip(1).map(|a| a.parse()).collect();
    let steps = match parsed {
        Ok(v) if !v.is_empty() => v,
        Ok(_) => vec![0.00025, 0.0005, 0.001, 0.002],
        Err(e) => panic!("a time step in s: {e}"),
    };
    for name in ["baseline", "prosthesis"] {
        let reference = committed_rise(name, REFERENCE_STEP, true);
        for &dt in &steps {
            let run = committed_rise(name, dt, false);
            println!(
                "committed {name} rise at {dt} s: {}",
                difference(&run, &reference)
            );
        }
    }
    for path in [
        "scenarios/models/baseline.ron",
        "scenarios/models/prosthesis.ron",
    ] {
        let reference = constant_excitation(path, REFERENCE_STEP, true);
        for &dt in &steps {
            let run = constant_excitation(path, dt, false);
            println!(
                "{path}, constant 0.3, at {dt} s: {}",
                difference(&run, &reference)
            );
        }
    }
}
