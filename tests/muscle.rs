//! Muscle curves, equilibrium and moment-arm signs.

mod common;

use common::model;
use sts_opt::inspect::inspect;
use sts_opt::muscle::*;

fn close(a: f64, b: f64, tol: f64) -> bool {
    (a - b).abs() <= tol
}

#[test]
fn curves_match_reference_points() {
    assert!(close(active_force_length(1.0), 1.0, 1e-12));
    assert!(close(active_force_length(0.5), 0.125, 1e-12));
    assert!(close(
        active_force_length(1.5),
        1.5 * 0.125 - 2.75 * 0.25 + 1.0,
        1e-12
    ));
    assert_eq!(active_force_length(0.4), 0.0);
    assert_eq!(active_force_length(1.9), 0.0);
    assert!(close(force_velocity(0.0), 1.0, 1e-12));
    assert_eq!(force_velocity(-1.0), 0.0);
    assert!(close(force_velocity(-0.5), 0.227 * 0.5 / 0.727, 1e-12));
    assert!(close(force_velocity(0.5), 0.91 / 0.61, 1e-12));
    assert!(force_velocity(100.0) < 1.6 && force_velocity(100.0) > 1.59);
    assert_eq!(passive_force_length(0.9), 0.0);
    assert!(close(
        passive_force_length(1.5),
        1.08027 * 0.125 + 1.27368 * 0.25,
        1e-12
    ));
    assert_eq!(tendon_force(-0.01), 0.0);
    assert!(close(
        tendon_force(0.033),
        260.972 * 0.033 * 0.033 + 7.9706 * 0.033,
        1e-12
    ));
}

#[test]
fn activation_rises_at_activation_rate_and_falls_at_deactivation_rate() {
    let md = sts_opt::model::MuscleDynamics::default();
    // From 0 towards u = 1: a(t) = 1 − e^{−100 t}.
    let a = activation_step(0.0, 1.0, 0.01, &md);
    assert!(close(a, 1.0 - (-1.0f64).exp(), 1e-12));
    // From 1 towards u = 0: a(t) = e^{−25 t}.
    let a = activation_step(1.0, 0.0, 0.04, &md);
    assert!(close(a, (-1.0f64).exp(), 1e-12));
}

#[test]
fn static_equilibrium_at_rest() {
    let m = model("scenarios/models/baseline.ron");
    let md = &m.muscle_dynamics;
    let q = m.initial_coordinates();
    let report = inspect(&m, &q);
    for (i, muscle) in m.muscles.iter().enumerate() {
        let p = MuscleParams::new(muscle, md);
        let l_mtu = report.muscles[i].mtu_length;
        let mut st = MuscleState::equilibrium(&p, 0.05, l_mtu);
        let (f_m, _) = p.fibre_force(0.05, st.fibre_length, 0.0);
        let f_t = p.tendon_force_at(l_mtu, st.fibre_length);
        assert!(
            close(
                f_t,
                f_m * p.cos_pennation(st.fibre_length),
                1e-6 * p.max_force
            ),
            "{}: {f_t} vs {f_m}",
            muscle.name
        );
        // Holding length and activation, the fibre stays where it is.
        let before = st.fibre_length;
        for _ in 0..100 {
            st.step(&p, md, 0.05, l_mtu, 0.0, 1e-3);
        }
        assert!(
            close(st.fibre_length, before, 1e-7),
            "{}: fibre drifted {} -> {}",
            muscle.name,
            before,
            st.fibre_length
        );
    }
}

#[test]
fn a_tetanised_muscle_shortens_and_pulls() {
    let m = model("scenarios/models/baseline.ron");
    let v = m.muscle_index("vasti_r").unwrap();
    let p = MuscleParams::new(&m.muscles[v], &m.muscle_dynamics);
    let l_mtu = p.slack_length + p.optimal_length;
    let mut st = MuscleState::equilibrium(&p, 0.01, l_mtu);
    let before = st.fibre_length;
    let mut out = MuscleOutput::default();
    for _ in 0..200 {
        out = st.step(&p, &m.muscle_dynamics, 1.0, l_mtu, 0.0, 1e-3);
    }
    assert!(
        st.fibre_length < before,
        "fibre shortens against the tendon"
    );
    assert!(
        out.force > 0.5 * p.max_force,
        "isometric tetanus force {}",
        out.force
    );
    assert!(out.activation > 0.99);
}

#[test]
fn moment_arm_signs_follow_anatomy() {
    let m = model("scenarios/models/baseline.ron");
    let r = inspect(&m, &m.initial_coordinates());
    let arm = |muscle: &str, dof: &str| {
        r.muscles
            .iter()
            .find(|x| x.name == muscle)
            .unwrap()
            .moment_arms[dof]
    };
    for side in ["r", "l"] {
        let s = |n: &str| format!("{n}_{side}");
        // OpenSim convention: positive moment arm drives the DoF positive (knee_angle > 0 extends,
        // hip_flexion > 0 flexes, ankle_angle > 0 dorsiflexes, hip_adduction > 0 adducts).
        assert!(
            arm(&s("vasti"), &s("knee_angle")) > 0.01,
            "vasti extend the knee"
        );
        assert!(
            arm(&s("rect_fem"), &s("knee_angle")) > 0.01,
            "rectus femoris extends the knee"
        );
        assert!(
            arm(&s("rect_fem"), &s("hip_flexion")) > 0.01,
            "rectus femoris flexes the hip"
        );
        assert!(
            arm(&s("hamstrings"), &s("knee_angle")) < -0.01,
            "hamstrings flex the knee"
        );
        assert!(
            arm(&s("hamstrings"), &s("hip_flexion")) < -0.01,
            "hamstrings extend the hip"
        );
        assert!(
            arm(&s("bifemsh"), &s("knee_angle")) < -0.01,
            "biceps femoris short head flexes the knee"
        );
        assert!(
            arm(&s("gastroc"), &s("ankle_angle")) < -0.01,
            "gastrocnemius plantarflexes"
        );
        assert!(
            arm(&s("gastroc"), &s("knee_angle")) < 0.0,
            "gastrocnemius flexes the knee"
        );
        assert!(
            arm(&s("soleus"), &s("ankle_angle")) < -0.01,
            "soleus plantarflexes"
        );
        assert!(
            arm(&s("tib_ant"), &s("ankle_angle")) > 0.01,
            "tibialis anterior dorsiflexes"
        );
        assert!(
            arm(&s("glut_max"), &s("hip_flexion")) < -0.01,
            "gluteus maximus extends the hip"
        );
        assert!(
            arm(&s("psoas"), &s("hip_flexion")) > 0.01,
            "psoas flexes the hip"
        );
        assert!(
            arm(&s("iliacus"), &s("hip_flexion")) > 0.01,
            "iliacus flexes the hip"
        );
        assert!(
            arm(&s("add_mag"), &s("hip_adduction")) > 0.01,
            "adductor magnus adducts"
        );
        assert!(
            arm(&s("glut_med"), &s("hip_adduction")) < -0.01,
            "gluteus medius abducts"
        );
        assert!(
            arm(&s("psoas"), "lumbar_extension") < -0.01,
            "psoas flexes the lumbar spine"
        );
    }
}

#[test]
fn static_force_is_zero_on_a_slack_muscle_and_grows_with_stretch() {
    let m = model("scenarios/models/baseline.ron");
    let i = m.muscle_index("hamstrings_r").unwrap();
    let p = MuscleParams::new(&m.muscles[i], &m.muscle_dynamics);
    let slack = p.slack_length + 0.9 * p.optimal_length;
    assert_eq!(p.static_force(0.0, slack), 0.0, "fibre and tendon slack");
    let mut previous = 0.0;
    for stretch in [1.2, 1.4, 1.6] {
        let l_mtu = p.slack_length + stretch * p.optimal_length;
        let force = p.static_force(0.0, l_mtu);
        assert!(force > previous, "{stretch}: {force} after {previous}");
        let fibre = MuscleState::equilibrium(&p, 0.0, l_mtu).fibre_length;
        assert!(close(
            force,
            p.tendon_force_at(l_mtu, fibre),
            1e-9 * p.max_force
        ));
        previous = force;
    }
    let l_mtu = p.slack_length + p.optimal_length;
    assert!(
        p.static_force(0.5, l_mtu) > 0.3 * p.max_force,
        "activation adds active force at l_opt"
    );
}

/// The thesis re-attaches the residual hamstrings to the femur by shortening only the tendon
/// slack length (0.1216 m) and reports 1392 N of mostly passive force while balancing; sitting
/// flexes the hip further and stretches it more. Its Appendix F values (tendon slack 0.18 m,
/// optimal fibre 0.075 m; continuation model c9) leave a fraction of that.
#[test]
fn sitting_stretches_the_re_attached_hamstrings_of_the_prosthesis_model() {
    let passive = |path: &str, muscle: &str| {
        let m = model(path);
        let r = inspect(&m, &m.initial_coordinates());
        r.muscles
            .iter()
            .find(|x| x.name == muscle)
            .unwrap()
            .passive_force
    };
    let prosthesis = "scenarios/models/prosthesis.ron";
    let residual = passive(prosthesis, "hamstrings_l");
    assert!(residual > 1000.0, "re-attached hamstrings: {residual} N");
    let intact = passive(prosthesis, "hamstrings_r");
    assert!(intact < 50.0, "intact hamstrings: {intact} N");
    let appendix_f = passive(
        "scenarios/models/continuation/c9_hamstrings_appendix_f.ron",
        "hamstrings_l",
    );
    assert!(
        appendix_f < 0.4 * residual,
        "Appendix F: {appendix_f} N against {residual} N"
    );
}

/// Newton fibre lengths match the bracketed search, and where Newton's few iterations end far
/// from equilibrium (a sudden stretch from slack past the tendon's kink) the step falls back to
/// the bracketed search rather than returning an unbalanced fibre.
#[test]
fn newton_fibre_lengths_match_the_bracketed_search_and_fall_back_where_they_cannot() {
    let m = model("scenarios/models/baseline.ron");
    let md = &m.muscle_dynamics;
    let v = m.muscle_index("vasti_r").unwrap();
    let bracketed = MuscleParams {
        fibre_solver: sts_opt::model::FibreSolver::Bracketed,
        ..MuscleParams::new(&m.muscles[v], md)
    };
    let newton = |iterations| MuscleParams {
        fibre_solver: sts_opt::model::FibreSolver::Newton { iterations },
        ..bracketed
    };
    let slack = bracketed.slack_length + 0.9 * bracketed.optimal_length;
    let dt = 1e-3;
    // A smooth lengthening: three iterations agree with the bracketed search.
    let (mut a, mut b) = (
        MuscleState::equilibrium(&bracketed, 0.3, slack + 0.1 * bracketed.optimal_length),
        MuscleState::equilibrium(&bracketed, 0.3, slack + 0.1 * bracketed.optimal_length),
    );
    for k in 0..200 {
        let l = slack + 0.1 * bracketed.optimal_length + 0.02 * (k as f64 * dt * 6.0).sin();
        let fa = a.step(&bracketed, md, 0.5, l, 0.0, dt).force;
        let fb = b.step(&newton(3), md, 0.5, l, 0.0, dt).force;
        assert!(
            (fa - fb).abs() < 1e-3 * bracketed.max_force,
            "{k}: {fa} vs {fb}"
        );
    }
    // From a slack tendon, one step stretched by 5 cm: one Newton iteration cannot reach the
    // balance; the result is the bracketed search's.
    let start = MuscleState::equilibrium(&bracketed, 0.05, slack - 0.02);
    let (mut a, mut b) = (start, start);
    let fa = a.step(&bracketed, md, 1.0, slack + 0.03, 0.0, dt);
    let fb = b.step(&newton(1), md, 1.0, slack + 0.03, 0.0, dt);
    let balance = |p: &MuscleParams, s: &MuscleState, out: &MuscleOutput| {
        let (f_m, _) = p.fibre_force(out.activation, s.fibre_length, out.fibre_velocity);
        (p.tendon_force_at(out.mtu_length, s.fibre_length) - f_m * p.cos_pennation(s.fibre_length))
            .abs()
    };
    eprintln!(
        "stretch: bracketed {:.1} N, Newton(1) {:.1} N; imbalance {:.2e} / {:.2e} N",
        fa.force,
        fb.force,
        balance(&bracketed, &a, &fa),
        balance(&newton(1), &b, &fb)
    );
    assert!(balance(&newton(1), &b, &fb) < 1e-3 * bracketed.max_force);
    assert!((fa.force - fb.force).abs() < 1e-3 * bracketed.max_force);
}
