//! Physics checks against analytic results.

mod common;

use common::{HoldController, model};
use nalgebra::Vector3;
use sts_opt::controller::ConstantExcitation;
use sts_opt::evaluate::Evaluator;
use sts_opt::model::JointFormulation;
use sts_opt::model::PassiveJoint;
use sts_opt::model::{Dynamics, FibreSolver, FrictionIntegration};
use sts_opt::objective::DivergenceSpec;
use sts_opt::params::ParFile;
use sts_opt::scenario::load_scenario;
use sts_opt::sim::Simulation;
use sts_opt::stability::Divergence;

#[test]
fn free_body_falls_along_the_analytic_parabola() {
    let m = model("tests/data/free_body.ron");
    let mut sim = Simulation::new(m.clone());
    let mut c = ConstantExcitation::uniform(&m, 0.0);
    let ty = m.dof_index("box_ty").unwrap();
    let (g, dt) = (m.gravity, m.time_step);
    for _ in 0..1000 {
        sim.step(&mut c).unwrap();
    }
    let t = sim.state().time;
    let y = sim.state().q[ty];
    let analytic = 10.0 - 0.5 * g * t * t;
    // Semi-implicit Euler lands g·dt·t/2 below the parabola after time t; allow 10 % above that.
    let bound = 0.55 * g * dt * t;
    assert!(
        (y - analytic).abs() <= bound,
        "y {y} vs analytic {analytic} (bound {bound})"
    );
    assert!(
        (sim.state().qdot[ty] + g * t).abs() < 1e-9,
        "velocity {}",
        sim.state().qdot[ty]
    );
    let tx = m.dof_index("box_tx").unwrap();
    assert!(sim.state().q[tx].abs() < 1e-12, "no horizontal drift");
}

/// Period of a physical pendulum with amplitude `theta0`: T = 4·√(I/(m g L))·K(sin(θ0/2)).
fn pendulum_period(i_pivot: f64, mgl: f64, theta0: f64) -> f64 {
    let k = (theta0 / 2.0).sin();
    let (mut a, mut b) = (1.0f64, (1.0 - k * k).sqrt());
    for _ in 0..30 {
        let (an, bn) = (0.5 * (a + b), (a * b).sqrt());
        a = an;
        b = bn;
    }
    let big_k = std::f64::consts::PI / (2.0 * a);
    4.0 * (i_pivot / mgl).sqrt() * big_k
}

fn pendulum_run(formulation: JointFormulation) -> (f64, f64, f64) {
    let mut mm = (*model("tests/data/pendulum.ron")).clone();
    mm.joint_formulation = formulation;
    let m = std::sync::Arc::new(mm);
    let mut sim = Simulation::new(m.clone());
    let mut c = ConstantExcitation::uniform(&m, 0.0);
    let (mass, l, g) = (1.5, 1.0, m.gravity);
    let i_pivot = 0.02 + mass * l * l;
    let energy = |q: f64, qd: f64| 0.5 * i_pivot * qd * qd + mass * g * l * (1.0 - q.cos());
    let e0 = energy(sim.state().q[0], sim.state().qdot[0]);
    let mut crossings = Vec::new();
    let mut prev = sim.state().q[0];
    let mut max_energy_error: f64 = 0.0;
    while sim.state().time < 10.0 {
        sim.step(&mut c).unwrap();
        let (q, qd, t) = (sim.state().q[0], sim.state().qdot[0], sim.state().time);
        if prev > 0.0 && q <= 0.0 {
            crossings.push(t - m.time_step * q / (q - prev));
        }
        prev = q;
        max_energy_error = max_energy_error.max((energy(q, qd) - e0).abs() / e0);
    }
    let periods = (crossings.len() - 1) as f64;
    let period = (crossings[crossings.len() - 1] - crossings[0]) / periods;
    (
        period,
        pendulum_period(i_pivot, mass * g * l, 0.3),
        max_energy_error,
    )
}

#[test]
fn pendulum_period_and_energy_over_ten_seconds() {
    for formulation in [JointFormulation::Multibody, JointFormulation::Impulse] {
        let (period, analytic, energy_error) = pendulum_run(formulation);
        // Tolerances: period within 0.2 %, energy within 1 % over 10 s (about 5 periods).
        assert!(
            (period - analytic).abs() / analytic < 2e-3,
            "{formulation:?}: period {period} vs {analytic}"
        );
        assert!(
            energy_error < 0.01,
            "{formulation:?}: energy error {energy_error}"
        );
        eprintln!(
            "{formulation:?}: period {period:.5} s (analytic {analytic:.5}), max energy error {:.3e}",
            energy_error
        );
    }
}

#[test]
fn model_masses_match_the_specification() {
    let bm = model("scenarios/models/baseline.ron");
    assert!(
        (bm.total_mass() - 74.5314).abs() < 1e-9,
        "{}",
        bm.total_mass()
    );
    let pm = model("scenarios/models/prosthesis.ron");
    let expected = 74.5314 - (9.3014 - 6.1507) - (3.7075 - 1.5) - (1.25 - 0.75);
    assert!(
        (pm.total_mass() - expected).abs() < 1e-9,
        "{}",
        pm.total_mass()
    );
    let mass = |n: &str| pm.bodies[pm.body_index(n).unwrap()].mass;
    assert_eq!(
        (mass("femur_l"), mass("tibia_l"), mass("calcn_l")),
        (6.1507, 1.5, 0.75)
    );
    assert_eq!(
        (mass("femur_r"), mass("tibia_r"), mass("calcn_r")),
        (9.3014, 3.7075, 1.25)
    );
    assert_eq!(bm.dofs.len(), 20);
    assert_eq!(pm.dofs.len(), 20);
    assert_eq!(bm.muscles.len(), 24);
    assert_eq!(pm.muscles.len(), 19);
}

#[test]
fn seated_model_at_minimum_excitation_stays_seated() {
    let m = model("tests/data/seated_hold.ron");
    let mut sim = Simulation::new(m.clone());
    let q0 = sim.state().q.clone();
    let mut c = HoldController::new(&m, &q0, m.muscle_dynamics.min_excitation);
    let p0 = sim.state().body_poses[0].translation.vector;
    let mut vertical = 0.0;
    let mut samples = 0.0;
    while sim.state().time < 2.0 - 1e-9 {
        sim.step(&mut c).unwrap();
        if sim.state().time > 1.9 {
            vertical += sim.state().contacts.iter().map(|g| g.force.y).sum::<f64>();
            samples += 1.0;
        }
    }
    let moved = (sim.state().body_poses[0].translation.vector - p0).norm();
    let mean = vertical / samples;
    eprintln!(
        "seated rest: pelvis moved {moved:.4} m ({:?}), contacts carry {mean:.1} N of {:.1} N",
        sim.state().body_poses[0].translation.vector - p0,
        m.weight()
    );
    assert!(moved < 0.01, "pelvis moved {moved} m");
    assert!(
        (mean - m.weight()).abs() < 0.01 * m.weight(),
        "vertical contact force {mean} N vs weight {} N",
        m.weight()
    );
    let seat = m.contact_group_index("seat").unwrap();
    assert!(
        sim.state().contacts[seat].force.y > 0.3 * m.weight(),
        "the chair carries the body"
    );
}

/// Seated at rest, under either friction integration, the seat's contact force is all the
/// chair's and the feet's is all the ground's: the split the analyses read a foot's ground load
/// from.
#[test]
fn seated_contact_forces_are_split_between_chair_and_ground() {
    for friction in [FrictionIntegration::Explicit, FrictionIntegration::Implicit] {
        let mut m = (*model("tests/data/seated_hold.ron")).clone();
        m.joint_formulation = JointFormulation::Multibody;
        m.friction_integration = friction;
        let m = std::sync::Arc::new(m);
        let mut sim = Simulation::new(m.clone());
        let q0 = sim.state().q.clone();
        let mut c = HoldController::new(&m, &q0, m.muscle_dynamics.min_excitation);
        while sim.state().time < 0.3 {
            sim.step(&mut c).unwrap();
        }
        let contacts = &sim.state().contacts;
        let seat = &contacts[m.contact_group_index("seat").unwrap()];
        assert!(
            seat.force.y > 0.3 * m.weight(),
            "{friction:?}: seat {seat:?}"
        );
        assert_eq!(
            seat.chair_force, seat.force,
            "{friction:?}: the seat's force"
        );
        for foot in ["foot_r", "foot_l"] {
            let g = &contacts[m.contact_group_index(foot).unwrap()];
            assert!(g.force.y > 0.05 * m.weight(), "{friction:?}: {foot} {g:?}");
            assert_eq!(
                g.chair_force,
                Vector3::zeros(),
                "{friction:?}: {foot} on the chair"
            );
        }
    }
}

#[test]
fn strong_knee_and_hip_extensors_lift_the_pelvis_off_the_chair() {
    let m = model("scenarios/models/baseline.ron");
    let mut sim = Simulation::new(m.clone());
    let q0 = sim.state().q.clone();
    let mut c = HoldController::new(&m, &q0, m.muscle_dynamics.min_excitation);
    for (i, muscle) in m.muscles.iter().enumerate() {
        if muscle.name.starts_with("vasti") || muscle.name.starts_with("glut_max") {
            c.excitation[i] = 1.0;
        }
    }
    let seat = m.contact_group_index("seat").unwrap();
    let ty = m.dof_index("pelvis_ty").unwrap();
    let mut seat_off = None;
    let mut highest = q0[ty];
    while sim.state().time < 1.0 {
        sim.step(&mut c).unwrap();
        highest = highest.max(sim.state().q[ty]);
        if seat_off.is_none() && sim.state().contacts[seat].force.y == 0.0 {
            seat_off = Some(sim.state().time);
        }
    }
    assert!(seat_off.is_some(), "the seat force never fell to zero");
    assert!(
        highest > q0[ty] + 0.05,
        "pelvis rose only to {highest} from {}",
        q0[ty]
    );
}

#[test]
fn the_same_run_twice_is_bitwise_identical() {
    let m = model("scenarios/models/baseline.ron");
    let run = || {
        let mut sim = Simulation::new(m.clone());
        let mut c = sts_opt::bench::BenchPattern::new(&m, &sim.state().q.clone());
        sts_opt::output::record(&mut sim, &mut c, 0.5, 10).table
    };
    let (a, b) = (run(), run());
    assert_eq!(a.rows.len(), b.rows.len());
    for (ra, rb) in a.rows.iter().zip(&b.rows) {
        for (x, y) in ra.iter().zip(rb) {
            assert_eq!(x.to_bits(), y.to_bits());
        }
    }
}

#[test]
fn multibody_readout_matches_the_reference_kinematics() {
    let m = model("scenarios/models/baseline.ron");
    let sim = Simulation::new(m.clone());
    let poses = sts_opt::model::kinematics::body_poses(&m, &sim.state().q);
    for (p, r) in sim.state().body_poses.iter().zip(&poses) {
        assert!((p.translation.vector - r.translation.vector).norm() < 1e-9);
        assert!(p.rotation.angle_to(&r.rotation) < 1e-9);
    }
    let q0 = m.initial_coordinates();
    for (d, dof) in m.dofs.iter().enumerate() {
        if dof.name != "pelvis_ty" {
            assert!(
                (sim.state().q[d] - q0[d]).abs() < 1e-9,
                "{}: {} vs {}",
                dof.name,
                sim.state().q[d],
                q0[d]
            );
        }
    }
}

/// How the spring hinge swings: its period (s), amplitude decay rate (1/s) and first trough (rad;
/// released at +0.2 rad, so the first half-swing is a decreasing one).
struct Swing {
    period: f64,
    decay: f64,
    first_trough: f64,
}

/// The spring hinge's swing over 5 s with damping `damping_nms_per_deg`, or that only while the
/// angle increases and `damping_decreasing` (Nm·s/deg) while it decreases.
fn oscillate(
    damping_nms_per_deg: f64,
    damping_decreasing: Option<f64>,
    formulation: JointFormulation,
) -> Swing {
    let per_rad = 180.0 / std::f64::consts::PI;
    let mut mm = (*model("tests/data/spring_hinge.ron")).clone();
    mm.passive_joints[0].damping = damping_nms_per_deg * per_rad;
    mm.passive_joints[0].damping_decreasing = damping_decreasing.map(|c| c * per_rad);
    mm.joint_formulation = formulation;
    let m = std::sync::Arc::new(mm);
    let mut sim = Simulation::new(m.clone());
    let mut c = ConstantExcitation::uniform(&m, 0.0);
    let mut crossings = Vec::new();
    let mut peaks = Vec::new();
    let mut first_trough = None;
    let (mut prev, mut prev_rate) = (sim.state().q[0], 0.0);
    while sim.state().time < 5.0 {
        sim.step(&mut c).unwrap();
        let (q, qd, t) = (sim.state().q[0], sim.state().qdot[0], sim.state().time);
        if prev > 0.0 && q <= 0.0 {
            crossings.push(t);
        }
        if prev_rate > 0.0 && qd <= 0.0 {
            peaks.push((t, q));
        }
        if prev_rate < 0.0 && qd >= 0.0 && first_trough.is_none() {
            first_trough = Some(q);
        }
        prev = q;
        prev_rate = qd;
    }
    let period = (crossings[crossings.len() - 1] - crossings[0]) / (crossings.len() - 1) as f64;
    let (first, last) = (peaks[0], peaks[peaks.len() - 1]);
    Swing {
        period,
        decay: (first.1 / last.1).ln() / (last.0 - first.0),
        first_trough: first_trough.expect("the hinge swings back"),
    }
}

#[test]
fn passive_spring_damper_has_the_known_stiffness_and_damping() {
    let i_hinge = 0.02 + 1.5;
    let k = 180.0 / std::f64::consts::PI;
    let analytic_period = std::f64::consts::TAU * (i_hinge / k).sqrt();
    for formulation in [JointFormulation::Multibody, JointFormulation::Impulse] {
        let undamped = oscillate(0.0, None, formulation);
        let (period, decay_undamped) = (undamped.period, undamped.decay);
        assert!(
            (period - analytic_period).abs() / analytic_period < 5e-3,
            "{formulation:?}: period {period} vs {analytic_period}"
        );
        let decay = oscillate(0.01, None, formulation).decay;
        // Amplitude decays as e^{-c t / (2 I)}; subtract the integrator's own decay (undamped run).
        let c = 0.01 * 180.0 / std::f64::consts::PI;
        let expected = c / (2.0 * i_hinge);
        let measured = decay - decay_undamped;
        assert!(
            (measured - expected).abs() / expected < 0.1,
            "{formulation:?}: decay {measured} vs {expected} (integrator {decay_undamped})"
        );
        eprintln!(
            "{formulation:?}: period {period:.5} s (analytic {analytic_period:.5}), decay {measured:.4}/s (analytic {expected:.4}), integrator decay {decay_undamped:.4}/s"
        );
    }
}

#[test]
fn a_hydraulic_damper_resists_only_its_own_direction() {
    // Damping 0.01 Nm·s/deg in one direction only: the hinge, released at +0.2 rad, loses the
    // first half-swing's share (e^{-c T / (4 I)}, 9 %) only where its first, decreasing swing is
    // the damped one, and over many swings decays at half the rate of the same damping both ways
    // (c / (4 I)).
    let i_hinge = 0.02 + 1.5;
    let c = 0.01 * 180.0 / std::f64::consts::PI;
    for formulation in [JointFormulation::Multibody, JointFormulation::Impulse] {
        let undamped = oscillate(0.0, None, formulation);
        let flexion_only = oscillate(0.0, Some(0.01), formulation);
        let extension_only = oscillate(0.01, Some(0.0), formulation);
        let half_swing = (-c * undamped.period / (4.0 * i_hinge)).exp();
        let lost = |s: &Swing| s.first_trough / undamped.first_trough;
        assert!(
            (lost(&flexion_only) - half_swing).abs() < 0.01,
            "{formulation:?}: the damped first half-swing keeps {} of its amplitude, expected {half_swing}",
            lost(&flexion_only)
        );
        assert!(
            (lost(&extension_only) - 1.0).abs() < 0.002,
            "{formulation:?}: the undamped first half-swing keeps {} of its amplitude",
            lost(&extension_only)
        );
        let expected = c / (4.0 * i_hinge);
        eprintln!(
            "{formulation:?}: first half-swing keeps {:.4} (damped; analytic {half_swing:.4}) and {:.4} (undamped); decay {:.4} and {:.4}/s (analytic {expected:.4})",
            lost(&flexion_only),
            lost(&extension_only),
            flexion_only.decay - undamped.decay,
            extension_only.decay - undamped.decay
        );
        for (which, swing) in [("flexion", &flexion_only), ("extension", &extension_only)] {
            let measured = swing.decay - undamped.decay;
            assert!(
                (measured - expected).abs() / expected < 0.1,
                "{formulation:?}, {which} damping only: decay {measured} vs {expected}"
            );
        }
    }
}

/// The baseline scenario with time step `dt` and friction integration `friction`, and the
/// parameters of `par` (relative to the repository).
fn baseline_with(dt: f64, friction: FrictionIntegration, par: &str) -> (Evaluator, Vec<f64>) {
    let mut s = load_scenario(&common::path("scenarios/baseline.ron"), &[]).unwrap();
    let mut m = (*s.model).clone();
    m.time_step = dt;
    m.friction_integration = friction;
    // Explicit contacts on the reference step (rapier's pipeline, bracketed fibres); implicit
    // ones on the fast step.
    if friction == FrictionIntegration::Explicit {
        m.dynamics = Dynamics::Rapier;
        m.fibre_solver = FibreSolver::Bracketed;
    }
    s.model = std::sync::Arc::new(m);
    let text = std::fs::read_to_string(common::path(par)).unwrap();
    let (x, missing) = s.params.values_from(&ParFile::parse(&text, par).unwrap());
    assert!(missing.is_empty(), "{missing:?}");
    (Evaluator::new(s), x)
}

/// Friction reversals of the stage-8 baseline candidate (`tests/data/standing_candidate.par`, a
/// model that rises and stands on both feet) simulated for 5 s, and the time it stood.
fn standing_candidate_reversals(dt: f64, friction: FrictionIntegration) -> (u64, f64) {
    let (ev, x) = baseline_with(dt, friction, "tests/data/standing_candidate.par");
    let score = ev.evaluate(&x);
    (score.friction_reversals, score.simulated_time)
}

#[test]
fn standing_feet_chatter_at_half_a_millisecond_and_not_at_the_model_time_step() {
    // The reference step the committed baseline result was found at (explicit contacts).
    let model_dt = model("scenarios/models/baseline_rapier_250us.ron").time_step;
    let (at_model, t_model) = standing_candidate_reversals(model_dt, FrictionIntegration::Explicit);
    let (at_half_ms, t_half) = standing_candidate_reversals(0.0005, FrictionIntegration::Explicit);
    eprintln!(
        "friction reversals: {at_model} at {model_dt} s ({t_model} s simulated), \
         {at_half_ms} at 0.0005 s ({t_half} s)"
    );
    assert!(
        t_model > 4.99 && t_half > 4.99,
        "the candidate stands to the end"
    );
    assert!(
        at_half_ms > 10_000,
        "0.5 ms chatters: {at_half_ms} reversals"
    );
    assert!(
        at_model < 50,
        "the model's time step does not: {at_model} reversals"
    );
}

#[test]
fn implicit_friction_does_not_chatter_at_one_millisecond() {
    let (explicit, _) = standing_candidate_reversals(0.001, FrictionIntegration::Explicit);
    let (implicit, t) = standing_candidate_reversals(0.001, FrictionIntegration::Implicit);
    eprintln!("friction reversals at 1 ms: explicit {explicit}, implicit {implicit} ({t} s)");
    assert!(
        explicit > 5_000,
        "explicit friction chatters at 1 ms: {explicit}"
    );
    assert!(implicit < 50, "implicit friction does not: {implicit}");
}

#[test]
fn implicit_friction_reproduces_the_explicit_rise_within_two_millimetres() {
    // The committed baseline rise, 0-2 s (seated, seat-off, rise, standing).
    let par = "results/baseline/best.par";
    let run = |dt: f64, friction| {
        let (ev, x) = baseline_with(dt, friction, par);
        ev.evaluate_recorded(&x, (0.01 / dt).round() as u64).1
    };
    let largest = |a: &sts_opt::output::Table, b: &sts_opt::output::Table| {
        let mut worst = [0.0f64; 3];
        for (ra, rb) in a.rows.iter().zip(&b.rows).take_while(|(r, _)| r[0] <= 2.0) {
            for (w, name) in worst
                .iter_mut()
                .zip(["pelvis_ty", "calcn_r_x", "calcn_l_z"])
            {
                let c = a.column(name).unwrap();
                *w = w.max((ra[c] - rb[c]).abs());
            }
        }
        worst
    };
    let explicit = run(0.00025, FrictionIntegration::Explicit);
    let implicit = run(0.00025, FrictionIntegration::Implicit);
    let finer = run(0.000125, FrictionIntegration::Explicit);
    let (step_error, method) = (largest(&explicit, &finer), largest(&explicit, &implicit));
    eprintln!(
        "0-2 s at 0.25 ms, largest differences (pelvis_ty, calcn_r_x, calcn_l_z) in m: implicit vs \
         explicit {method:?}; explicit vs explicit at 0.125 ms {step_error:?}"
    );
    // The same rise within 2 mm (measured 1.6 mm, five times the explicit step's own error of
    // 0.3 mm: the implicit option buys stability at long steps, not accuracy at short ones).
    assert!(method.iter().all(|&d| d < 2e-3), "{method:?}");
    assert!(step_error.iter().all(|&d| d < 1e-3), "{step_error:?}");
}

fn divergence_spec(torque: f64) -> DivergenceSpec {
    DivergenceSpec {
        nudge_time: 0.05,
        actuator: "lumbar_extension".to_string(),
        torque,
        start_time: 0.1,
        end_time: None,
        max_rate: 0.0,
        weight: 1.0,
    }
}

/// Runs `sim` under `c` for `duration` s (or until a step fails: then `false`) with a twin of
/// `spec` beside it, calling `each` after every step.
fn run_with_twin(
    mut sim: Simulation,
    mut c: HoldController,
    spec: &DivergenceSpec,
    duration: f64,
    mut each: impl FnMut(&Simulation),
) -> (Divergence<HoldController>, bool) {
    let mut twin = Divergence::new(spec, sim.model()).unwrap();
    let steps = (duration / sim.model().time_step).round() as u64;
    for _ in 0..steps {
        if sim.step(&mut c).is_err() {
            return (twin, false);
        }
        twin.after_step(sim.steps(), &sim, &c);
        each(&sim);
    }
    (twin, true)
}

/// The twin of `tests/data/seated_hold.ron` held in its settled pose (every muscle at its
/// minimum) after `duration` s; the simulation must not fail.
fn seated_twin(spec: &DivergenceSpec, duration: f64) -> Divergence<HoldController> {
    let m = model("tests/data/seated_hold.ron");
    let sim = Simulation::new(m.clone());
    let c = HoldController::new(&m, &sim.state().q, m.muscle_dynamics.min_excitation);
    let (twin, completed) = run_with_twin(sim, c, spec, duration, |_| {});
    assert!(completed, "the seated simulation failed");
    twin
}

/// A body held in the chair by the seat and PD trunk torques is stable: a twin of it nudged once
/// by a tiny trunk torque falls back towards it (a negative growth rate, charged nothing), and
/// the distance between the two scales with the nudge, so the twin is an exact clone running in
/// the linear range and not a second simulation that differs by itself.
#[test]
fn a_nudged_twin_of_a_seated_body_returns_and_its_distance_scales_with_the_nudge() {
    let run = |torque: f64| {
        let twin = seated_twin(&divergence_spec(torque), 0.6);
        (twin.rate().unwrap(), twin.distance().unwrap(), twin.term())
    };
    let (rate, small, term) = run(1e-3);
    let (rate_large, large, _) = run(1e-2);
    assert!(rate < -0.5, "the seated twin grows at {rate}/s");
    assert_eq!((term.value, term.weighted), (rate, 0.0));
    assert!(
        (large / small - 10.0).abs() < 0.1,
        "10× the nudge moves the twin {} × as far ({small} m, {large} m)",
        large / small
    );
    assert!(
        (rate_large - rate).abs() < 0.01,
        "{rate} against {rate_large}"
    );
}

#[test]
fn a_divergence_spec_that_nudges_nothing_or_measures_before_the_nudge_is_refused() {
    let m = model("tests/data/seated_hold.ron");
    let refused = |spec: DivergenceSpec| match Divergence::<HoldController>::new(&spec, &m) {
        Ok(_) => panic!("{spec:?} accepted"),
        Err(e) => e.to_string(),
    };
    let e = refused(DivergenceSpec {
        actuator: "pelvis_tilt".to_string(),
        ..divergence_spec(1e-3)
    });
    assert!(e.contains("no torque actuator on DoF `pelvis_tilt`"), "{e}");
    let e = refused(divergence_spec(0.0));
    assert!(e.contains("torque 0 Nm nudges nothing"), "{e}");
    let e = refused(DivergenceSpec {
        start_time: 0.04,
        ..divergence_spec(1e-3)
    });
    assert!(
        e.contains("start_time 0.04 s must not be before nudge_time 0.05 s"),
        "{e}"
    );
    let e = refused(DivergenceSpec {
        end_time: Some(0.1),
        ..divergence_spec(1e-3)
    });
    assert!(
        e.contains("end_time 0.1 s must be after start_time 0.1 s"),
        "{e}"
    );
}

/// A fit window with an end gives, in a simulation that goes on past it, exactly the rate of a
/// simulation that stops there: a balance check can continue a motion past its horizon and still
/// fit the rate over the horizon.
#[test]
fn a_divergence_window_that_ends_fits_what_a_simulation_ending_there_fits() {
    let run = |duration: f64, end_time: Option<f64>| {
        let spec = DivergenceSpec {
            end_time,
            ..divergence_spec(1e-3)
        };
        seated_twin(&spec, duration).rate().unwrap()
    };
    let stopped = run(0.4, None);
    assert_eq!(run(0.6, Some(0.4)).to_bits(), stopped.to_bits());
    assert_ne!(run(0.6, None).to_bits(), stopped.to_bits());
}

/// How a body servoed in a standing pose fares over `duration` s: the largest forward or
/// sideways excursion of its centre of mass from the start (m) and the growth rate of a twin
/// nudged at 0.5 s, fitted from 1.0 s (None when the motion ended first).
fn servoed_stand(
    file: &str,
    kp: f64,
    prosthesis: Option<[f64; 4]>,
    duration: f64,
) -> (f64, Option<f64>) {
    let m = model(file);
    let mut sim = Simulation::new(m.clone());
    let q0 = sim.state().q.clone();
    if let Some([knee_k, knee_c, ankle_k, ankle_c]) = prosthesis {
        let per_rad = 180.0 / std::f64::consts::PI;
        for p in 0..m.passive_joints.len() {
            let dof = m.passive_joints[p].dof;
            let (k, c) = if m.dofs[dof].name.starts_with("knee") {
                (knee_k, knee_c)
            } else {
                (ankle_k, ankle_c)
            };
            let joint = PassiveJoint {
                dof,
                stiffness: k * per_rad,
                damping: c * per_rad,
                damping_decreasing: None,
                rest_angle: q0[dof],
            };
            sim.set_passive_joint(p, joint);
        }
    }
    let mut c = HoldController::new(&m, &q0, m.muscle_dynamics.min_excitation);
    (c.kp, c.kd) = (kp, 10.0);
    let spec = DivergenceSpec {
        nudge_time: 0.5,
        start_time: 1.0,
        ..divergence_spec(1e-3)
    };
    let com0 = sim.state().com;
    let mut excursion: f64 = 0.0;
    let (twin, _) = run_with_twin(sim, c, &spec, duration, |sim| {
        let d = sim.state().com - com0;
        excursion = excursion.max(d.x.abs()).max(d.z.abs());
    });
    (excursion, twin.rate())
}

/// The contact model lets a stiff body stand still: the prosthesis model's upright start, every
/// joint (the prosthetic knee and ankle included) servoed to its pose at 3000 Nm/rad with every
/// muscle at its minimum, keeps its centre of mass within 5 cm for 4 s (it sways 2.4 cm) and a
/// nudge does not grow (−0.25/s). At 1000 Nm/rad it falls (1.4 m). With the biological joints servoed the same way
/// and the prosthesis left to its springs, it stands only with a nearly rigid prosthesis: at the
/// committed result's knee and ankle (0.035 and 0.78 Nm/deg) it falls within 2 s, at 20 and
/// 40 Nm/deg it stands (2.8 cm, −0.54/s). So a stand as unstable as the searched ones (about 2/s) is not forced
/// by the contacts; and a soft passive prosthesis is what the muscles must make up for.
#[test]
fn a_stiffly_servoed_body_stands_still_on_the_prosthesis_model_only_with_a_stiff_prosthesis() {
    let (excursion, rate) = servoed_stand("tests/data/standing_hold.ron", 3000.0, None, 4.0);
    let rate = rate.unwrap();
    assert!(excursion < 0.05, "servoed stand moved {excursion} m");
    assert!(rate < 0.2, "servoed stand's twin grows at {rate}/s");
    let (excursion, _) = servoed_stand("tests/data/standing_hold.ron", 1000.0, None, 3.0);
    assert!(
        excursion > 0.2,
        "a softer servo held the stand ({excursion} m)"
    );
    let committed = [0.035, 0.0922, 0.784, 0.0101];
    let residual = "tests/data/standing_hold_residual.ron";
    let (excursion, _) = servoed_stand(residual, 3000.0, Some(committed), 3.0);
    assert!(
        excursion > 0.2,
        "the committed prosthesis held ({excursion} m)"
    );
    let (excursion, rate) = servoed_stand(residual, 3000.0, Some([20.0, 0.0246, 40.0, 0.135]), 4.0);
    let rate = rate.unwrap();
    assert!(
        excursion < 0.05,
        "a nearly rigid prosthesis moved {excursion} m"
    );
    assert!(
        rate < 0.2,
        "with a nearly rigid prosthesis the twin grows at {rate}/s"
    );
}
