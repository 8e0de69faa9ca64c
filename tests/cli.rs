//! The command line as users call it.

use std::process::Command;

fn sts_opt(args: &[&str]) -> std::process::Output {
    Command::new(env!("CARGO_BIN_EXE_sts-opt"))
        .args(args)
        .current_dir(env!("CARGO_MANIFEST_DIR"))
        .output()
        .unwrap()
}

#[test]
fn inspect_json_reports_mass_dofs_and_moment_arms() {
    let out = sts_opt(&["inspect", "scenarios/models/baseline.ron", "--json"]);
    assert!(out.status.success());
    let v: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    assert!((v["total_mass"].as_f64().unwrap() - 74.5314).abs() < 1e-9);
    assert_eq!(v["dofs"].as_array().unwrap().len(), 20);
    let muscles = v["muscles"].as_array().unwrap();
    assert_eq!(muscles.len(), 24);
    let vasti = muscles.iter().find(|m| m["name"] == "vasti_r").unwrap();
    assert!(vasti["mtu_length"].as_f64().unwrap() > 0.1);
    assert!(vasti["moment_arms"]["knee_angle_r"].as_f64().unwrap() > 0.0);
}

#[test]
fn inspect_at_a_given_pose_changes_lengths() {
    let at = |pose: &str| {
        let out = sts_opt(&[
            "inspect",
            "scenarios/models/baseline.ron",
            "--json",
            "--pose",
            pose,
        ]);
        let v: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
        let m = v["muscles"]
            .as_array()
            .unwrap()
            .iter()
            .find(|m| m["name"] == "vasti_r")
            .unwrap()
            .clone();
        m["mtu_length"].as_f64().unwrap()
    };
    assert!(
        at("knee_angle_r=-0.1") < at("knee_angle_r=-1.5"),
        "a straighter knee shortens the vasti"
    );
    let bad = sts_opt(&[
        "inspect",
        "scenarios/models/baseline.ron",
        "--pose",
        "knee=1",
    ]);
    assert!(!bad.status.success());
    assert!(String::from_utf8_lossy(&bad.stderr).contains("unknown DoF `knee`"));
}

#[test]
fn simulate_writes_sto_and_csv_with_dof_columns() {
    let dir = std::env::temp_dir().join(format!("sts-opt-cli-sim-{}", std::process::id()));
    let out = sts_opt(&[
        "simulate",
        "scenarios/models/baseline.ron",
        "--duration",
        "0.2",
        "--out",
        dir.to_str().unwrap(),
    ]);
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let sto = std::fs::read_to_string(dir.join("trajectory.sto")).unwrap();
    assert!(sto.contains("inDegrees=no\nendheader\n"));
    let table = sts_opt::output::parse_table(&sto, "trajectory.sto").unwrap();
    assert_eq!(table.labels[0], "time");
    assert_eq!(table.labels[1], "pelvis_tx");
    assert_eq!(table.labels[2], "pelvis_ty");
    assert!(table.column("vasti_r.force").is_some());
    assert!(table.column("seat_force_y").is_some());
    assert_eq!(table.rows.len(), 21);
    let csv = sts_opt::output::read_table(&dir.join("trajectory.csv")).unwrap();
    assert_eq!(csv.labels, table.labels);
    assert_eq!(csv.rows, table.rows);
}

#[test]
fn simulate_with_an_excitation_table() {
    let dir = std::env::temp_dir().join(format!("sts-opt-cli-exc-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let file = dir.join("u.csv");
    std::fs::write(
        &file,
        "time,vasti_r,lumbar_extension\n0,0.01,0\n0.1,1.0,20\n",
    )
    .unwrap();
    let out = sts_opt(&[
        "simulate",
        "scenarios/models/baseline.ron",
        "--duration",
        "0.1",
        "--excitation",
        file.to_str().unwrap(),
        "--out",
        dir.to_str().unwrap(),
    ]);
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let t = sts_opt::output::read_table(&dir.join("trajectory.csv")).unwrap();
    let u = t.series("vasti_r.excitation").unwrap();
    assert!(u[u.len() - 1] > 0.9 && u[1] < 0.2, "{u:?}");
    let bad = dir.join("bad.csv");
    std::fs::write(&bad, "time,vastus\n0,1\n").unwrap();
    let out = sts_opt(&[
        "simulate",
        "scenarios/models/baseline.ron",
        "--excitation",
        bad.to_str().unwrap(),
        "--out",
        dir.to_str().unwrap(),
    ]);
    assert!(!out.status.success());
    assert!(String::from_utf8_lossy(&out.stderr).contains("vastus"));
}

#[test]
fn bench_json_reports_speed() {
    let out = sts_opt(&["bench", "--duration", "0.2", "--json"]);
    assert!(out.status.success());
    let v: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    assert!(v["us_per_step"].as_f64().unwrap() > 0.0);
    assert!(v["realtime_factor"].as_f64().unwrap() > 0.0);
}

#[test]
fn bad_model_files_give_located_messages_not_panics() {
    let dir = std::env::temp_dir().join(format!("sts-opt-cli-bad-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let bad = dir.join("bad.ron");
    std::fs::write(&bad, "Model(name: \"x\", bodies: [(name: \"a\", mass: 1)]").unwrap();
    let out = sts_opt(&["inspect", bad.to_str().unwrap()]);
    assert_eq!(out.status.code(), Some(1));
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(err.contains("bad.ron:1:"), "{err}");
    assert!(!err.contains("panicked"));
}

#[test]
fn help_teaches_units() {
    let out = sts_opt(&["simulate", "--help"]);
    let text = String::from_utf8_lossy(&out.stdout);
    assert!(
        text.contains("rad") && text.contains("Simulated time in s"),
        "{text}"
    );
    let out = sts_opt(&["inspect", "--help"]);
    assert!(String::from_utf8_lossy(&out.stdout).contains("moment arms (m)"));
}
