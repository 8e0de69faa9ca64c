//! Our own skeleton dynamics (`integration.dynamics: Crba`) against rapier's pipeline, the
//! reference: the mass matrix and the generalised accelerations for the same state and forces.

mod common;

use common::model;
use rapier3d_f64::na::{Vector3, Vector6};
use rapier3d_f64::prelude::PhysicsPipeline;
use std::sync::Arc;
use sts_opt::evaluate::Evaluator;
use sts_opt::model::{DofKind, Dynamics, FibreSolver, FrictionIntegration, Model};
use sts_opt::output::Table;
use sts_opt::params::ParFile;
use sts_opt::scenario::load_scenario;
use sts_opt::sim::Simulation;
use sts_opt::sim::dynamics::{TreeDynamics, body_wrench, implicit_joint_terms};
use sts_opt::sim::world::{World, to_glam, to_na};

/// The seated start of `path`'s model on rapier's pipeline (the reference), and its world.
fn seated(path: &str) -> (Arc<Model>, World) {
    let mut m = (*model(path)).clone();
    m.dynamics = Dynamics::Rapier;
    m.friction_integration = FrictionIntegration::Explicit;
    let m = Arc::new(m);
    let sim = Simulation::new(m.clone());
    (m, sim.world().clone())
}

/// The committed result `results/<name>` `time` s into its rise (on the integration it was found
/// with), and its world: a moving state with the feet and the seat loaded.
fn mid_rise(name: &str, time: f64) -> (Arc<Model>, World) {
    let s = load_scenario(&common::path(&format!("results/{name}/scenario.ron")), &[]).unwrap();
    let par = format!("results/{name}/best.par");
    let text = std::fs::read_to_string(common::path(&par)).unwrap();
    let (x, missing) = s.params.values_from(&ParFile::parse(&text, &par).unwrap());
    assert!(missing.is_empty(), "{missing:?}");
    let mut sim = Simulation::new(s.model.clone());
    for b in &s.prosthesis {
        let joint = sts_opt::evaluate::prosthesis_joint(b, sim.model(), &x);
        sim.set_passive_joint(b.passive_joint, joint);
    }
    let m = Arc::new(sim.model().clone());
    let mut controller = s.layout.bind(&m, &x);
    while sim.state().time < time {
        sim.step(&mut controller).unwrap();
    }
    (m, sim.world().clone())
}

/// A fixed set of forces and torques (N, Nm, world) per model body.
fn forces(m: &Model) -> Vec<(Vector3<f64>, Vector3<f64>)> {
    (0..m.bodies.len())
        .map(|b| {
            let x = b as f64;
            (
                Vector3::new(
                    30.0 * (0.7 * x).sin(),
                    50.0 * (1.3 * x).cos(),
                    20.0 * (2.1 * x).sin(),
                ),
                Vector3::new(
                    4.0 * (0.4 * x).cos(),
                    3.0 * (1.7 * x).sin(),
                    5.0 * (0.9 * x).cos(),
                ),
            )
        })
        .collect()
}

/// rapier's generalised acceleration of `world` under `forces` after one step of `dt` s, and its
/// augmented mass matrix M + dt·D + dt²·K rebuilt from its LU factors (row-major).
fn rapier_step(world: &World, m: &Model, dt: f64) -> (Vec<f64>, Vec<f64>) {
    let mut w = world.clone();
    w.params.dt = dt;
    for (b, (f, t)) in forces(m).iter().enumerate() {
        let rb = &mut w.bodies[w.handles[b]];
        rb.reset_forces(false);
        rb.reset_torques(false);
        rb.add_force(to_glam(f), false);
        rb.add_torque(to_glam(t), false);
    }
    w.step_pipeline(&mut PhysicsPipeline::new());
    let mb = w.multibody();
    let lu = mb.inv_augmented_mass();
    let mut h = lu.l() * lu.u();
    lu.p().inv_permute_rows(&mut h);
    let n = mb.ndofs();
    let mass = (0..n * n).map(|i| h[(i / n, i % n)]).collect();
    (
        mb.generalized_acceleration().iter().copied().collect(),
        mass,
    )
}

/// Our generalised acceleration and M̃ for the same world, forces and `dt`.
fn own_step(world: &World, m: &Model, dt: f64) -> (Vec<f64>, Vec<f64>) {
    let mb = world.multibody();
    let n_links = mb.num_links();
    let (mut mass, mut inertia) = (vec![0.0; n_links], vec![Vector3::zeros(); n_links]);
    for (b, &link) in world.links.iter().enumerate() {
        mass[link] = m.bodies[b].mass;
        inertia[link] = m.bodies[b].inertia;
    }
    let mut tree = TreeDynamics::new(mb, mass, inertia);
    let n = tree.ndofs();
    let v: Vec<f64> = mb.generalized_velocity().iter().copied().collect();
    tree.update_kinematics(mb, &v);
    let mut wrenches = vec![Vector6::zeros(); n_links];
    for (b, (f, t)) in forces(m).iter().enumerate() {
        let link = world.links[b];
        wrenches[link] = body_wrench(&tree.link_com(link), f, t);
    }
    let (mut extra, mut force) = (vec![0.0; n], vec![0.0; n]);
    implicit_joint_terms(mb, dt, &v, &mut extra, &mut force);
    let matrix = tree.mass_matrix(&extra);
    let mut bias = vec![0.0; n];
    tree.bias_forces(&to_na(world.gravity), &wrenches, &mut bias);
    for (f, b) in force.iter_mut().zip(&bias) {
        *f -= b;
    }
    tree.solve(&mut force);
    (force, matrix)
}

fn relative_difference(a: &[f64], b: &[f64]) -> f64 {
    let scale = b.iter().fold(0.0f64, |s, x| s.max(x.abs()));
    a.iter()
        .zip(b)
        .fold(0.0f64, |e, (x, y)| e.max((x - y).abs()))
        / scale
}

/// Richardson extrapolation to dt → 0 of a first-order quantity: 2·a(h/2) − a(h).
fn extrapolated(f: impl Fn(f64) -> Vec<f64>, h: f64) -> Vec<f64> {
    let (coarse, fine) = (f(h), f(0.5 * h));
    fine.iter().zip(&coarse).map(|(a, b)| 2.0 * a - b).collect()
}

fn compare(what: &str, (m, world): (Arc<Model>, World)) {
    let dt = m.time_step;
    let (_, rapier_mass) = rapier_step(&world, &m, dt);
    let (_, own_mass) = own_step(&world, &m, dt);
    let mass_error = relative_difference(&own_mass, &rapier_mass);
    // rapier's accelerations take the Coriolis and gyroscopic terms semi-implicitly (an O(dt)
    // change); both sides are extrapolated to dt → 0, where they must agree.
    let h = 2.5e-7;
    let rapier_acc = extrapolated(|dt| rapier_step(&world, &m, dt).0, h);
    let own_acc = extrapolated(|dt| own_step(&world, &m, dt).0, h);
    let acc_error = relative_difference(&own_acc, &rapier_acc);
    let (same_dt_rapier, same_dt_own) = (rapier_step(&world, &m, dt).0, own_step(&world, &m, dt).0);
    eprintln!(
        "{what}: mass matrix {mass_error:.2e}, accelerations {acc_error:.2e} \
         (dt -> 0), {:.2e} at dt {dt} s",
        relative_difference(&same_dt_own, &same_dt_rapier)
    );
    assert!(mass_error < 1e-10, "mass matrix off by {mass_error:e}");
    assert!(acc_error < 1e-10, "accelerations off by {acc_error:e}");
}

#[test]
fn mass_matrix_and_accelerations_equal_rapiers() {
    compare("baseline seated", seated("scenarios/models/baseline.ron"));
    compare(
        "prosthesis seated",
        seated("scenarios/models/prosthesis.ron"),
    );
    compare(
        "committed baseline rise at 1.0 s",
        mid_rise("baseline", 1.0),
    );
    compare(
        "committed prosthesis rise at 1.3 s",
        mid_rise("prosthesis", 1.3),
    );
}

/// An integration setting to simulate with.
#[derive(Clone, Copy, Debug)]
struct Integration {
    dt: f64,
    dynamics: Dynamics,
    friction: FrictionIntegration,
    fibre: FibreSolver,
}

/// The explicit reference: rapier's pipeline, explicit contacts, bracketed fibres, 0.0625 ms.
const REFERENCE: Integration = Integration {
    dt: 0.0000625,
    dynamics: Dynamics::Rapier,
    friction: FrictionIntegration::Explicit,
    fibre: FibreSolver::Bracketed,
};

/// The fast step at `dt` s.
fn fast(dt: f64) -> Integration {
    Integration {
        dt,
        dynamics: Dynamics::Crba,
        friction: FrictionIntegration::Implicit,
        fibre: FibreSolver::Newton { iterations: 3 },
    }
}

fn with_integration(m: &Model, i: Integration) -> Arc<Model> {
    let mut m = m.clone();
    m.time_step = i.dt;
    m.dynamics = i.dynamics;
    m.friction_integration = i.friction;
    m.fibre_solver = i.fibre;
    Arc::new(m)
}

/// The committed result `results/<name>` simulated to 1.0 s with `integration`: its trajectory
/// sampled every millisecond and its friction reversals.
fn committed_rise(name: &str, integration: Integration) -> (Table, u64) {
    let path = common::path(&format!("results/{name}/scenario.ron"));
    let mut s = load_scenario(&path, &["objective.duration=1.0".to_string()]).unwrap();
    s.model = with_integration(&s.model, integration);
    for also in s.also_models.iter_mut() {
        *also = with_integration(also, integration);
    }
    let par = format!("results/{name}/best.par");
    let text = std::fs::read_to_string(common::path(&par)).unwrap();
    let (x, missing) = s.params.values_from(&ParFile::parse(&text, &par).unwrap());
    assert!(missing.is_empty(), "{missing:?}");
    let every = (0.001 / integration.dt).round() as u64;
    let (score, table) = Evaluator::new(s).evaluate_recorded(&x, every);
    (table, score.friction_reversals)
}

/// How far a trajectory is from the reference up to `until` s.
struct Difference {
    /// Largest pelvis translation difference (m).
    pelvis: f64,
    /// Largest joint angle difference (rad) and its DoF.
    joint: f64,
    worst_joint: String,
    /// Each foot's vertical impulse, relative difference.
    impulse: [f64; 2],
}

fn trajectory_difference(a: &Table, reference: &Table, model: &Model, until: f64) -> Difference {
    let mut d = Difference {
        pelvis: 0.0,
        joint: 0.0,
        worst_joint: String::new(),
        impulse: [0.0; 2],
    };
    let mut impulse = [(0.0, 0.0); 2];
    for (ra, rb) in a
        .rows
        .iter()
        .zip(&reference.rows)
        .take_while(|(r, _)| r[0] <= until + 1e-9)
    {
        assert!((ra[0] - rb[0]).abs() < 1e-9, "sampled at the same times");
        for dof in &model.dofs {
            let c = a.column(&dof.name).unwrap();
            let e = (ra[c] - rb[c]).abs();
            if dof.kind == DofKind::Translation {
                d.pelvis = d.pelvis.max(e);
            } else if e > d.joint {
                d.joint = e;
                d.worst_joint = dof.name.clone();
            }
        }
        for (k, foot) in ["foot_r", "foot_l"].iter().enumerate() {
            let c = a.column(&format!("{foot}_force_y")).unwrap();
            impulse[k].0 += ra[c] * 0.001;
            impulse[k].1 += rb[c] * 0.001;
        }
    }
    for (k, (x, y)) in impulse.iter().enumerate() {
        d.impulse[k] = ((x - y) / y).abs();
    }
    d
}

/// Asserts the fast step's accuracy: over 0–1.0 s the pelvis within 1 mm and every joint within
/// 1° of the reference, each foot's vertical impulse within 1 %, at most 10 friction reversals.
fn assert_close(what: &str, fast_run: (Table, u64), reference: &Table, model: &Model) {
    let (table, reversals) = fast_run;
    let d = trajectory_difference(&table, reference, model, 1.0);
    eprintln!(
        "{what}, 0-1 s against 0.0625 ms: pelvis {:.3} mm, joint {:.3} deg ({}), vertical \
         impulse {:.3} % / {:.3} %, {reversals} friction reversals",
        d.pelvis * 1e3,
        d.joint.to_degrees(),
        d.worst_joint,
        d.impulse[0] * 100.0,
        d.impulse[1] * 100.0
    );
    assert!(d.pelvis < 1e-3, "{what}: pelvis {} mm", d.pelvis * 1e3);
    assert!(
        d.joint.to_degrees() < 1.0,
        "{what}: {} {} deg",
        d.worst_joint,
        d.joint.to_degrees()
    );
    assert!(
        d.impulse.iter().all(|&e| e < 0.01),
        "{what}: impulses {:?}",
        d.impulse
    );
    assert!(reversals <= 10, "{what}: {reversals} friction reversals");
}

#[test]
fn the_committed_baseline_rise_at_one_millisecond_follows_a_fine_explicit_step() {
    let (reference, _) = committed_rise("baseline", REFERENCE);
    let model = load_scenario(&common::path("results/baseline/scenario.ron"), &[])
        .unwrap()
        .model;
    assert_close(
        "baseline at 1 ms",
        committed_rise("baseline", fast(0.001)),
        &reference,
        &model,
    );
}

/// The committed prosthesis rise keeps its intact foot tapping in a reflex clonus (about 10 Hz)
/// while seated; the fast step holds that oscillation's phase to 1° at 0.25 ms, not at 0.5 ms
/// (1.08°) or 1 ms (1.67°).
#[test]
fn the_committed_prosthesis_rise_at_a_quarter_millisecond_follows_a_fine_explicit_step() {
    let (reference, _) = committed_rise("prosthesis", REFERENCE);
    let path = common::path("results/prosthesis/scenario.ron");
    let model = load_scenario(&path, &[]).unwrap().model;
    assert_close(
        "prosthesis at 0.25 ms",
        committed_rise("prosthesis", fast(0.00025)),
        &reference,
        &model,
    );
}

/// A simulation driven far past anything physical (every muscle a million times stronger,
/// fully excited) on the fast step stops with a reason, and an evaluation of it ends early with a
/// finite score and a logged reason: no panic.
#[test]
fn a_diverging_fast_step_ends_with_a_reason_not_a_panic() {
    let mut m = (*model("scenarios/models/baseline.ron")).clone();
    for muscle in m.muscles.iter_mut() {
        muscle.max_isometric_force *= 1e6;
    }
    let m = Arc::new(m);
    let mut sim = Simulation::new(m.clone());
    let mut controller = sts_opt::controller::ConstantExcitation::uniform(&m, 1.0);
    let mut stopped = None;
    for _ in 0..5000 {
        if let Err(e) = sim.step(&mut controller) {
            stopped = Some(e);
            break;
        }
    }
    let e = stopped.expect("the simulation diverges");
    eprintln!("stopped: {e}");
    // Caught while still finite: a speed over the physical bound.
    assert!(e.to_string().contains("diverged"), "{e}");

    let mut s = load_scenario(&common::path("scenarios/baseline.ron"), &[]).unwrap();
    s.model = m;
    let x = s.params.means();
    let score = Evaluator::new(s.clone()).evaluate(&x);
    eprintln!("score {} ({:?})", score.total, score.reason);
    assert_eq!(score.total, s.spec.objective.failure_score);
    assert!(
        score
            .reason
            .as_deref()
            .is_some_and(|r| r.contains("diverged"))
    );
    assert!(
        score.simulated_time < 0.1,
        "ended early: {}",
        score.simulated_time
    );
    assert!(score.reason.is_some());
}

/// The prosthesis model standing, every joint servoed (`tests/data/standing_hold.ron`), its light
/// capsule foot carrying at least a tenth of body weight (measured: a fifth), for 2 s at 1 ms: on
/// the fast step it neither chatters nor diverges (2 friction reversals); with explicit contacts
/// on rapier's pipeline at the same step it does one or the other (rapier quarantines a body at
/// 0.019 s).
#[test]
fn a_loaded_light_prosthetic_foot_at_one_millisecond_neither_chatters_nor_diverges() {
    let stand = |integration: Integration| {
        let m = with_integration(&model("tests/data/standing_hold.ron"), integration);
        let mut sim = Simulation::new(m.clone());
        let q0 = sim.state().q.clone();
        let mut c = common::HoldController::new(&m, &q0, m.muscle_dynamics.min_excitation);
        c.kp = 3000.0;
        c.kd = 10.0;
        let foot = m.contact_group_index("foot_l").unwrap();
        let mut least_load = f64::INFINITY;
        while sim.state().time < 2.0 {
            if let Err(e) = sim.step(&mut c) {
                return Err(e.to_string());
            }
            if sim.state().time > 0.5 {
                least_load = least_load.min(sim.state().contacts[foot].force.y);
            }
        }
        Ok((sim.friction_reversals(), least_load / m.weight()))
    };
    let (reversals, load) = stand(fast(0.001)).expect("the fast step stands");
    let explicit = stand(Integration {
        dt: 0.001,
        ..REFERENCE
    });
    eprintln!(
        "1 ms: {reversals} friction reversals, the prosthetic foot carrying at least {:.0} % of \
         body weight after 0.5 s; rapier explicit at 1 ms: {explicit:?}",
        load * 100.0
    );
    assert!(reversals <= 10, "{reversals} friction reversals");
    assert!(load > 0.1, "the prosthetic foot is loaded: {load}");
    assert!(
        explicit.is_err() || explicit.as_ref().is_ok_and(|(r, _)| *r > 1000),
        "explicit contacts at 1 ms: {explicit:?}"
    );
}
