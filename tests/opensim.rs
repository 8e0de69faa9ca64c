//! Cross-checks run by OpenSim itself (PyPI `opensim` 4.6, installed by .ci/run): the exported
//! model loads without warnings, has our total mass, and gives our muscle–tendon lengths and
//! moment arms within 1e-6 m at seated, mid-rise, standing and random poses; our `.sto` reads
//! back through OpenSim's TimeSeriesTable. Without the package these tests print why and pass
//! without checking, unless `STS_OPT_REQUIRE_PEERS` is set (as `.ci/run` does): then they fail.

mod common;

use std::process::Command;
use sts_opt::inspect::inspect;
use sts_opt::model::Model;

/// Inverse-dynamics tolerance for rotational DoFs (Nm): 1 % of the largest net moment of the rise
/// (lumbar extension, about 200 Nm). What remains between two exact rigid-body solvers is our
/// integrator's first order: forces are computed from the state at the start of a 0.5 ms step,
/// while rapier's joint damping is implicit (end-of-step velocity) and the Euler-angle rates of
/// the 3-DoF joints change within the step. Measured: at most 0.74 Nm (hip adduction, at
/// seat-off) and 1.78 N; leaving out the contacts' free moment gives 16 Nm at the hips.
const ID_TOLERANCE_NM: f64 = 2.0;
/// Inverse-dynamics tolerance for the pelvis translations (N), 0.7 % of body weight: the
/// residual forces must vanish as the pelvis has no actuator.
const ID_TOLERANCE_N: f64 = 5.0;

/// Runs `tests/opensim/<script>` with `args` and returns its stdout and stderr; fails when OpenSim
/// disagrees. Where OpenSim is missing (exit 2) it prints why and returns `None`, or fails when
/// `STS_OPT_REQUIRE_PEERS` is set.
fn run_opensim_script(script: &str, args: &[&std::path::Path]) -> Option<(String, String)> {
    let out = Command::new("python3")
        .arg(common::path(&format!("tests/opensim/{script}")))
        .args(args)
        .output()
        .expect("python3 runs");
    let stdout = String::from_utf8_lossy(&out.stdout).to_string();
    let stderr = String::from_utf8_lossy(&out.stderr).to_string();
    if out.status.code() == Some(2) {
        assert!(
            std::env::var_os("STS_OPT_REQUIRE_PEERS").is_none(),
            "OpenSim is not installed: {stderr}"
        );
        eprintln!("skipped: the OpenSim cross-check {script} needs OpenSim: {stderr}");
        return None;
    }
    assert!(
        out.status.success(),
        "OpenSim ({script}) disagrees with sts-opt:\n{stdout}\n{stderr}"
    );
    Some((stdout, stderr))
}

fn poses(m: &Model) -> Vec<Vec<f64>> {
    let q0 = m.initial_coordinates();
    let set = |pairs: &[(&str, f64)]| {
        let mut q = q0.clone();
        for (n, v) in pairs {
            q[m.dof_index(n).unwrap()] = *v;
        }
        q
    };
    let mut out = vec![
        q0.clone(),
        set(&[
            ("pelvis_tilt", 0.1),
            ("hip_flexion_r", 0.6),
            ("hip_flexion_l", 0.6),
            ("knee_angle_r", -0.9),
            ("knee_angle_l", -0.9),
            ("ankle_angle_r", 0.2),
            ("ankle_angle_l", 0.2),
            ("lumbar_extension", -0.5),
        ]),
        set(&[
            ("pelvis_tilt", 0.0),
            ("pelvis_ty", 0.95),
            ("hip_flexion_r", 0.05),
            ("hip_flexion_l", 0.05),
            ("knee_angle_r", -0.05),
            ("knee_angle_l", -0.05),
            ("ankle_angle_r", 0.0),
            ("ankle_angle_l", 0.0),
            ("lumbar_extension", -0.05),
        ]),
    ];
    // Random poses within the DoF ranges (a fixed linear congruential sequence).
    let mut state: u64 = 12345;
    for _ in 0..5 {
        let mut q = q0.clone();
        for (d, dof) in m.dofs.iter().enumerate() {
            state = state
                .wrapping_mul(6364136223846793005)
                .wrapping_add(1442695040888963407);
            let u = (state >> 11) as f64 / (1u64 << 53) as f64;
            let (lo, hi) = dof.range.unwrap_or((-0.3, 0.3));
            q[d] += if dof.range.is_some() {
                lo + u * (hi - lo) - q0[d]
            } else {
                (u - 0.5) * 0.6
            };
        }
        out.push(q);
    }
    out
}

fn crosscheck(model_file: &str) -> Option<String> {
    let m = common::model(model_file);
    let dir = common::Scratch::new(&format!("osim-{}", m.name));
    let osim = dir.join("model.osim");
    std::fs::write(&osim, sts_opt::osim::model_to_osim(&m)).unwrap();
    let poses: Vec<serde_json::Value> = poses(&m)
        .iter()
        .map(|q| {
            let r = inspect(&m, q);
            serde_json::json!({
                "q": m.dofs.iter().zip(q).map(|(d, v)| (d.name.clone(), serde_json::json!(v))).collect::<serde_json::Map<String, serde_json::Value>>(),
                "muscles": r.muscles.iter().map(|mi| (mi.name.clone(), serde_json::json!({"mtu_length": mi.mtu_length, "moment_arms": mi.moment_arms}))).collect::<serde_json::Map<String, serde_json::Value>>(),
            })
        })
        .collect();
    // A short simulated trajectory written by our .sto writer, for the TimeSeriesTable check.
    let mut sim = sts_opt::sim::Simulation::new(m.clone());
    let mut c = sts_opt::controller::ConstantExcitation::uniform(&m, 0.05);
    let table = sts_opt::output::record(&mut sim, &mut c, 0.05, 5).table;
    let sto = dir.join("trajectory.sto");
    std::fs::write(&sto, sts_opt::output::sto_string(&table, &m.name, false)).unwrap();
    let expected = serde_json::json!({
        "tolerance_m": 1e-6,
        "total_mass": m.total_mass(),
        "poses": poses,
        "sto": {"path": sto, "labels": table.labels[1..], "times": table.series("time").unwrap(), "check_column": "vasti_r.force", "check_values": table.series("vasti_r.force").unwrap()},
    });
    let exp = dir.join("expected.json");
    std::fs::write(&exp, serde_json::to_string(&expected).unwrap()).unwrap();
    let (stdout, stderr) = run_opensim_script("crosscheck.py", &[&osim, &exp])?;
    for line in stdout.lines().chain(stderr.lines()) {
        assert!(
            !line.contains("[warning]") && !line.contains("[error]"),
            "OpenSim complained: {line}"
        );
    }
    Some(stdout)
}

#[test]
fn opensim_agrees_on_mass_lengths_and_moment_arms_of_the_baseline() {
    if let Some(report) = crosscheck("scenarios/models/baseline.ron") {
        eprintln!("baseline: {report}");
    }
}

#[test]
fn opensim_agrees_on_mass_lengths_and_moment_arms_of_the_prosthesis_model() {
    if let Some(report) = crosscheck("scenarios/models/prosthesis.ron") {
        eprintln!("prosthesis: {report}");
    }
}

/// The exported prosthetic spring–dampers give OpenSim our torque, for a hydraulic knee (flexion
/// damped 100 times more than extension, written with `max`/`min` of q̇) in both directions and
/// for the symmetric ankle.
#[test]
fn opensim_gives_our_torque_for_a_hydraulic_prosthetic_knee() {
    let mut m = (*common::model("scenarios/models/prosthesis.ron")).clone();
    let per_rad = 180.0 / std::f64::consts::PI;
    for p in &mut m.passive_joints {
        if m.dofs[p.dof].name == "knee_angle_l" {
            p.damping_decreasing = Some(100.0 * p.damping);
            p.rest_angle = 3f64.to_radians();
        }
        p.stiffness = 0.5 * per_rad;
    }
    let dir = common::Scratch::new("osim-hydraulic");
    let osim = dir.join("model.osim");
    std::fs::write(&osim, sts_opt::osim::model_to_osim(&m)).unwrap();
    let mut cases = Vec::new();
    for p in &m.passive_joints {
        let name = &m.dofs[p.dof].name;
        for (q, qdot) in [(-0.5, 1.0), (-0.5, -1.0), (0.2, -0.3)] {
            cases.push(serde_json::json!({
                "force": format!("{name}_prosthesis"),
                "coordinate": name,
                "q": q,
                "qdot": qdot,
                "torque": p.torque(q, qdot),
            }));
        }
    }
    let exp = dir.join("expected.json");
    std::fs::write(&exp, serde_json::to_string(&cases).unwrap()).unwrap();
    if let Some((stdout, _)) = run_opensim_script("passive_torque.py", &[&osim, &exp]) {
        eprintln!("{stdout}");
    }
}

/// OpenSim's inverse dynamics on our simulated rise (the committed baseline, 0–2 s), with our
/// contact forces as its external loads, against our net joint moments (muscles, ligaments,
/// trunk actuators, joint damping).
///
/// The frames are aligned with our integrator: the forces recorded at step n were computed from
/// the state of step n − 1 and produced the acceleration (q̇ₙ − q̇ₙ₋₁)/dt, so OpenSim gets the
/// state of step n − 1, that acceleration, and (at that time) the loads recorded at step n.
#[test]
fn opensim_inverse_dynamics_agrees_with_our_net_joint_moments() {
    use sts_opt::output::Table;
    let results = common::path("results/baseline");
    let s = sts_opt::scenario::load_scenario(
        &results.join("scenario.ron"),
        &["objective.duration=2.0".to_string()],
    )
    .unwrap();
    let par_path = results.join("best.par");
    let par =
        sts_opt::params::ParFile::parse(&std::fs::read_to_string(&par_path).unwrap(), "best.par")
            .unwrap();
    let (x, missing) = s.params.values_from(&par);
    assert!(missing.is_empty(), "{missing:?}");
    let m = s.model.clone();
    let dt = m.time_step;
    let (score, table) = sts_opt::evaluate::Evaluator::new(s).evaluate_recorded(&x, 1);
    assert!(score.reason.is_none(), "{:?}", score.reason);
    let q_cols: Vec<usize> = m
        .dofs
        .iter()
        .map(|d| table.column(&d.name).unwrap())
        .collect();
    let u_cols: Vec<usize> = m
        .dofs
        .iter()
        .map(|d| table.column(&format!("{}_speed", d.name)).unwrap())
        .collect();
    // Our moments: forces of row n at the pose of row n − 1 (the pose they were computed at).
    let rows = &table.rows;
    let shifted = Table {
        labels: table.labels.clone(),
        rows: (1..rows.len())
            .map(|n| {
                let mut r = rows[n].clone();
                for &c in &q_cols {
                    r[c] = rows[n - 1][c];
                }
                r
            })
            .collect(),
    };
    let ours = sts_opt::analysis::net_joint_moments(&m, &shifted).unwrap();
    // A frame every 5 ms: 400 frames over the 2 s.
    let frames: Vec<serde_json::Value> = (1..rows.len())
        .step_by(((0.005 / dt).round() as usize).max(1))
        .map(|n| {
            let (prev, now) = (&rows[n - 1], &rows[n]);
            serde_json::json!({
                "time": prev[0],
                "q": q_cols.iter().map(|&c| prev[c]).collect::<Vec<_>>(),
                "u": u_cols.iter().map(|&c| prev[c]).collect::<Vec<_>>(),
                "udot": u_cols.iter().map(|&c| (now[c] - prev[c]) / dt).collect::<Vec<_>>(),
                "ours": ours.rows[n - 1][1..].to_vec(),
            })
        })
        .collect();
    // External loads of row n at the time of row n − 1.
    let loads = sts_opt::osim::external_loads(&m, &table);
    let loads = Table {
        labels: loads.labels,
        rows: (1..loads.rows.len())
            .map(|n| {
                let mut r = loads.rows[n].clone();
                r[0] = loads.rows[n - 1][0];
                r
            })
            .collect(),
    };
    let dir = common::Scratch::new("osim-id");
    let osim = dir.join("model.osim");
    std::fs::write(&osim, sts_opt::osim::model_to_osim(&m)).unwrap();
    std::fs::write(
        dir.join("loads.mot"),
        sts_opt::output::sto_string(&loads, "external_loads", false),
    )
    .unwrap();
    let xml = dir.join("loads.xml");
    std::fs::write(&xml, sts_opt::osim::external_loads_xml(&m, "loads.mot")).unwrap();
    let expected = serde_json::json!({
        "tolerance_rotation_nm": ID_TOLERANCE_NM,
        "tolerance_translation_n": ID_TOLERANCE_N,
        "dofs": m.dofs.iter().map(|d| d.name.clone()).collect::<Vec<_>>(),
        "frames": frames,
    });
    let exp = dir.join("frames.json");
    std::fs::write(&exp, serde_json::to_string(&expected).unwrap()).unwrap();
    if let Some((stdout, _)) = run_opensim_script("inverse_dynamics.py", &[&osim, &xml, &exp]) {
        eprintln!("inverse dynamics: {stdout}");
    }
}
