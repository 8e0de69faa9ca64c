//! The command line as users call it.

mod common;

use std::process::Command;

fn sts_opt(args: &[&str]) -> std::process::Output {
    Command::new(env!("CARGO_BIN_EXE_sts-opt"))
        .args(args)
        .current_dir(env!("CARGO_MANIFEST_DIR"))
        .output()
        .unwrap()
}

/// Fails the calling test with the command's stderr unless it exited successfully.
#[track_caller]
fn assert_succeeded(out: &std::process::Output) {
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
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
    let dir = common::Scratch::new("cli-sim");
    let out = sts_opt(&[
        "simulate",
        "scenarios/models/baseline.ron",
        "--duration",
        "0.2",
        "--out",
        dir.to_str().unwrap(),
    ]);
    assert_succeeded(&out);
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
    let dir = common::Scratch::new("cli-exc");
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
    assert_succeeded(&out);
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
    let out = sts_opt(&[
        "bench",
        "--duration",
        "0.2",
        "--reference",
        "0.00025",
        "--profile",
        "--json",
    ]);
    assert!(out.status.success());
    let v: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    let models = v["models"].as_array().unwrap();
    assert_eq!(models.len(), 2, "the baseline and prosthesis models");
    for m in models {
        assert_eq!(m["dt"].as_f64(), Some(0.001), "{m}");
        assert_eq!(m["dynamics"], "Crba", "{m}");
        assert!(m["us_per_step"].as_f64().unwrap() > 0.0);
        assert!(m["realtime_factor"].as_f64().unwrap() > 0.0);
        assert_eq!(m["reference"]["dt"].as_f64(), Some(0.00025), "{m}");
        assert_eq!(m["reference"]["dynamics"], "Rapier", "{m}");
        assert!(m["speedup"].as_f64().unwrap() > 0.0);
        let shares: f64 = m["profile"]
            .as_array()
            .unwrap()
            .iter()
            .map(|p| p[1].as_f64().unwrap())
            .sum();
        assert!(
            (shares - 1.0).abs() < 1e-9,
            "profile shares sum to 1: {shares}"
        );
    }
    let bad = sts_opt(&["bench", "--duration", "0.2", "--reference", "0.01"]);
    assert!(!bad.status.success());
}

#[test]
fn bad_model_files_give_located_messages_not_panics() {
    let dir = common::Scratch::new("cli-bad");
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

const QUICK: [&str; 5] = [
    "objective.duration=0.25",
    "optimizer.population=6",
    "optimizer.generations=25",
    "optimizer.batch=2",
    "optimizer.threads=2",
];

fn start_run(root: &std::path::Path, name: &str) -> std::process::Child {
    let mut args = vec![
        "run",
        "scenarios/baseline.ron",
        "--json",
        "--name",
        name,
        "--results",
        root.to_str().unwrap(),
    ];
    args.extend(QUICK);
    Command::new(env!("CARGO_BIN_EXE_sts-opt"))
        .args(&args)
        .current_dir(env!("CARGO_MANIFEST_DIR"))
        .stdout(std::process::Stdio::piped())
        .spawn()
        .unwrap()
}

/// Waits until the run's JSON stream reports `n` generations, then returns its reader.
fn wait_generations(
    child: &mut std::process::Child,
    n: usize,
) -> std::io::BufReader<std::process::ChildStdout> {
    use std::io::BufRead;
    let mut reader = std::io::BufReader::new(child.stdout.take().unwrap());
    let mut seen = 0;
    let mut line = String::new();
    while seen < n {
        line.clear();
        assert!(reader.read_line(&mut line).unwrap() > 0, "run ended early");
        if line.contains("\"generation\"") {
            seen += 1;
        }
    }
    reader
}

#[test]
fn kill_9_and_ctrl_c_then_resume_equal_an_uninterrupted_run() {
    let root = common::Scratch::new("cli-kill");
    let mut straight = start_run(&root, "straight");
    assert!(straight.wait().unwrap().success());
    let dir = |n: &str| root.join("baseline").join(n);

    let mut killed = start_run(&root, "killed");
    let _reader = wait_generations(&mut killed, 3);
    killed.kill().unwrap(); // SIGKILL
    killed.wait().unwrap();
    // Resumed on one thread: the thread count does not change results.
    let out = sts_opt(&[
        "resume",
        dir("killed").to_str().unwrap(),
        "--threads",
        "1",
        "--json",
    ]);
    assert_succeeded(&out);
    assert_eq!(
        common::history_without_rates(&dir("straight")),
        common::history_without_rates(&dir("killed"))
    );

    let mut interrupted = start_run(&root, "interrupted");
    let mut reader = wait_generations(&mut interrupted, 3);
    Command::new("kill")
        .args(["-INT", &interrupted.id().to_string()])
        .status()
        .unwrap();
    let mut rest = String::new();
    std::io::Read::read_to_string(&mut reader, &mut rest).unwrap();
    assert!(
        interrupted.wait().unwrap().success(),
        "Ctrl-C exits cleanly"
    );
    assert!(rest.contains("\"interrupted\""), "{rest}");
    let out = sts_opt(&["resume", dir("interrupted").to_str().unwrap(), "--json"]);
    assert!(out.status.success());
    assert_eq!(
        common::history_without_rates(&dir("straight")),
        common::history_without_rates(&dir("interrupted"))
    );
    let par = |n: &str| std::fs::read_to_string(dir(n).join("best.par")).unwrap();
    assert_eq!(par("straight"), par("killed"));
    assert_eq!(par("straight"), par("interrupted"));

    // export and eval work on the finished run and reproduce its best score.
    let out = sts_opt(&[
        "export",
        dir("straight").to_str().unwrap(),
        "--format",
        "csv",
    ]);
    assert!(String::from_utf8_lossy(&out.stdout).starts_with("name,value,mean,std\ntransition,"));
    // `eval` of the finished run into root/<out> with `extra` arguments: its score.json.
    let eval = |out: &str, extra: &[&str]| -> serde_json::Value {
        let (run_dir, out_dir) = (dir("straight"), root.join(out));
        let mut args = vec![
            "eval",
            run_dir.to_str().unwrap(),
            "--out",
            out_dir.to_str().unwrap(),
        ];
        args.extend(extra);
        assert_succeeded(&sts_opt(&args));
        serde_json::from_str(&std::fs::read_to_string(out_dir.join("score.json")).unwrap()).unwrap()
    };
    let score = eval("eval", &[]);
    let cp: serde_json::Value = serde_json::from_str(
        &std::fs::read_to_string(dir("straight").join("checkpoint.json")).unwrap(),
    )
    .unwrap();
    assert_eq!(score["total"], cp["checkpoint"]["best"]["score"]["total"]);

    // `--use final-mean` writes the distribution mean of the member with the lowest best as
    // the checkpoint holds it, not the best individual.
    let out = sts_opt(&[
        "export",
        dir("straight").to_str().unwrap(),
        "--format",
        "csv",
        "--use",
        "final-mean",
    ]);
    assert_succeeded(&out);
    let values: Vec<f64> = String::from_utf8_lossy(&out.stdout)
        .lines()
        .skip(1)
        .map(|l| l.split(',').nth(1).unwrap().parse().unwrap())
        .collect();
    let members = cp["checkpoint"]["members"].as_array().unwrap();
    let lowest = members
        .iter()
        .min_by(|a, b| {
            a["best"]
                .as_f64()
                .unwrap()
                .total_cmp(&b["best"].as_f64().unwrap())
        })
        .unwrap();
    let mean: Vec<f64> = lowest["es"]["mean"][0]
        .as_array()
        .unwrap()
        .iter()
        .map(|v| v.as_f64().unwrap())
        .collect();
    assert_eq!(values, mean);
    let best: Vec<f64> = cp["checkpoint"]["best"]["x"]
        .as_array()
        .unwrap()
        .iter()
        .map(|v| v.as_f64().unwrap())
        .collect();
    assert_ne!(values, best, "the mean is not the best individual");
    assert!(root.join("eval/trajectory.sto").exists());

    // eval takes overrides as run does: the same parameters over a shorter horizon.
    let short = eval("eval-short", &["objective.duration=0.125"]);
    let time = |v: &serde_json::Value| v["simulated_time"].as_f64().unwrap();
    assert!((time(&score) - 0.25).abs() < 1e-9, "{score}");
    assert!((time(&short) - 0.125).abs() < 1e-9, "{short}");
    assert_ne!(short["total"], score["total"]);

    // --time-step: the model's own step gives the same bits, half of it another score; a step
    // out of range is refused.
    let own = eval("eval-own-step", &["--time-step", "0.001"]);
    assert_eq!(own["total"], score["total"]);
    let half = eval("eval-half-step", &["--time-step", "0.0005"]);
    assert_ne!(half["total"], score["total"]);
    assert!((time(&half) - 0.25).abs() < 1e-9, "{half}");
    let at_step = |out: &str, step: &str| {
        sts_opt(&[
            "eval",
            dir("straight").to_str().unwrap(),
            "--out",
            root.join(out).to_str().unwrap(),
            "--time-step",
            step,
        ])
    };
    let printed = at_step("eval-half-step", "0.0005");
    assert!(
        String::from_utf8_lossy(&printed.stdout)
            .contains("time step 5e-4 s (--time-step; the model's own is 1e-3 s)"),
        "{}",
        String::from_utf8_lossy(&printed.stdout)
    );
    for step in ["0.0051", "0.000009"] {
        let bad = at_step("eval-bad", step);
        assert!(!bad.status.success());
        assert!(
            String::from_utf8_lossy(&bad.stderr).contains("expected between 0.00001 and 0.005 s")
        );
    }
}

/// A chained sweep of two points small enough for a test, named `name` under `root`, with
/// `extra` arguments.
fn sweep_command(root: &std::path::Path, name: &str, extra: &[&str]) -> Command {
    let mut c = Command::new(env!("CARGO_BIN_EXE_sts-opt"));
    c.args([
        "sweep",
        "scenarios/prosthesis.ron",
        "prosthesis.knee.stiffness=0.1:0.2:0.1",
        "objective.duration=0.1",
        "optimizer.generations=6",
        "optimizer.batch=1",
        "optimizer.population=4",
        "--chain",
        "--name",
        name,
        "--results",
        root.to_str().unwrap(),
    ])
    .args(extra)
    .current_dir(env!("CARGO_MANIFEST_DIR"));
    c
}

#[test]
fn sweep_ctrl_c_then_resume_equals_an_uninterrupted_sweep() {
    let root = common::Scratch::new("cli-sweep-resume");
    assert_succeeded(&sweep_command(&root, "straight", &[]).output().unwrap());
    let point = |name: &str, k: usize| root.join(format!("sweeps/{name}/prosthesis/point-{k}"));

    let mut child = sweep_command(&root, "stopped", &[])
        .stdout(std::process::Stdio::piped())
        .stderr(std::process::Stdio::null())
        .spawn()
        .unwrap();
    // Ctrl-C once point 0 has finished a generation.
    let history = point("stopped", 0).join("history.csv");
    while std::fs::read_to_string(&history).map_or(0, |t| t.lines().count()) < 2 {
        std::thread::sleep(std::time::Duration::from_millis(5));
    }
    Command::new("kill")
        .args(["-INT", &child.id().to_string()])
        .status()
        .unwrap();
    let mut printed = String::new();
    std::io::Read::read_to_string(child.stdout.as_mut().unwrap(), &mut printed).unwrap();
    assert!(child.wait().unwrap().success(), "Ctrl-C exits cleanly");
    assert!(
        printed.contains("point 0 [0.1]: interrupted") && printed.contains("--resume"),
        "{printed}"
    );
    assert!(!root.join("sweeps/stopped/sweep.csv").exists());
    assert!(
        !point("stopped", 1).join("checkpoint.json").exists(),
        "no point starts after Ctrl-C"
    );
    let generations = |name: &str, k: usize| common::history_without_rates(&point(name, k)).len();
    assert!(generations("stopped", 0) < generations("straight", 0));

    let out = sweep_command(&root, "stopped", &["--resume"])
        .output()
        .unwrap();
    assert_succeeded(&out);
    let csv = |name: &str| {
        std::fs::read_to_string(root.join(format!("sweeps/{name}/sweep.csv"))).unwrap()
    };
    assert_eq!(csv("stopped"), csv("straight"));
    for k in 0..2 {
        assert_eq!(
            common::history_without_rates(&point("stopped", k)),
            common::history_without_rates(&point("straight", k))
        );
    }
    // Resumed again, the finished sweep is only read back: the same table, no new generation.
    assert_succeeded(
        &sweep_command(&root, "stopped", &["--resume"])
            .output()
            .unwrap(),
    );
    assert_eq!(csv("stopped"), csv("straight"));
    assert_eq!(generations("stopped", 1), generations("straight", 1));
    // --resume needs the name of the sweep it continues.
    let mut unnamed = Command::new(env!("CARGO_BIN_EXE_sts-opt"));
    unnamed.args([
        "sweep",
        "scenarios/prosthesis.ron",
        "prosthesis.knee.stiffness=0.1:0.2:0.1",
        "--resume",
    ]);
    let out = unnamed.output().unwrap();
    assert!(!out.status.success());
    assert!(String::from_utf8_lossy(&out.stderr).contains("--name"));
}

#[test]
fn sweep_runs_each_point_and_rejects_bad_ranges() {
    let root = common::Scratch::new("cli-sweep");
    let out = sts_opt(&[
        "sweep",
        "scenarios/prosthesis.ron",
        "prosthesis.knee.stiffness=0.1:0.3:0.1",
        "objective.duration=0.1",
        "optimizer.generations=1",
        "optimizer.batch=1",
        "optimizer.population=4",
        "--name",
        "s",
        "--results",
        root.to_str().unwrap(),
    ]);
    assert_succeeded(&out);
    let csv = std::fs::read_to_string(root.join("sweeps/s/sweep.csv")).unwrap();
    let lines: Vec<&str> = csv.lines().collect();
    assert_eq!(
        lines[0],
        "prosthesis.knee.stiffness,cost,grf_doa_percent,knee_moment_doa_percent,meets_criteria"
    );
    assert_eq!(lines.len(), 4);
    assert!(
        lines[1..].iter().all(|l| l.ends_with(",false")),
        "0.1 s of rising meets no criterion: {csv}"
    );
    assert!(
        lines[3].starts_with("0.30000000000000004,") || lines[3].starts_with("0.3,"),
        "{}",
        lines[3]
    );
    assert!(
        std::fs::read_to_string(root.join("sweeps/s/sweep.svg"))
            .unwrap()
            .contains("<path")
    );
    // Each point locked its value: the point's best.par carries it with std 0.
    let par = std::fs::read_to_string(root.join("sweeps/s/prosthesis/point-0/best.par")).unwrap();
    let line = par
        .lines()
        .find(|l| l.starts_with("prosthesis.knee.stiffness"))
        .unwrap();
    let f: Vec<&str> = line.split_whitespace().collect();
    assert_eq!((f[1], f[3]), ("0.1", "0.0"));
    // Unchained, every point starts from the initial guess (the scenario's init file).
    let start = |sweep: &str, k: usize| {
        let path = root.join(format!("sweeps/{sweep}/prosthesis/point-{k}/start.par"));
        sts_opt::params::ParFile::parse(&std::fs::read_to_string(&path).unwrap(), "start.par")
            .unwrap()
    };
    let guess = sts_opt::params::ParFile::parse(
        &std::fs::read_to_string(common::path("results/prosthesis/best.par")).unwrap(),
        "best.par",
    )
    .unwrap();
    let others = |par: &sts_opt::params::ParFile| -> Vec<(String, f64)> {
        par.entries
            .iter()
            .filter(|e| e.name != "prosthesis.knee.stiffness")
            .map(|e| (e.name.clone(), e.value))
            .collect()
    };
    assert_eq!(others(&start("s", 2)), others(&guess));
    assert!(
        std::fs::read_to_string(root.join("sweeps/s/prosthesis/point-2/scenario.ron"))
            .unwrap()
            .contains("point-2/start.par"),
        "the point's scenario names its start"
    );
    // Chained, each point after the first starts from the best of the point before it.
    let out = sts_opt(&[
        "sweep",
        "scenarios/prosthesis.ron",
        "prosthesis.knee.stiffness=0.1:0.2:0.1",
        "objective.duration=0.1",
        "optimizer.generations=1",
        "optimizer.batch=1",
        "optimizer.population=4",
        "--chain",
        "--name",
        "c",
        "--results",
        root.to_str().unwrap(),
    ]);
    assert_succeeded(&out);
    assert!(String::from_utf8_lossy(&out.stdout).contains("chained"));
    let best0 = sts_opt::params::ParFile::parse(
        &std::fs::read_to_string(root.join("sweeps/c/prosthesis/point-0/best.par")).unwrap(),
        "best.par",
    )
    .unwrap();
    assert_eq!(others(&start("c", 0)), others(&guess));
    assert_eq!(others(&start("c", 1)), others(&best0));
    assert_ne!(others(&best0), others(&guess), "the first point moved");
    // The same name again is refused before anything is overwritten.
    let again = sts_opt(&[
        "sweep",
        "scenarios/prosthesis.ron",
        "prosthesis.knee.stiffness=0.1:0.2:0.1",
        "--chain",
        "--name",
        "c",
        "--results",
        root.to_str().unwrap(),
    ]);
    assert!(!again.status.success());
    assert!(String::from_utf8_lossy(&again.stderr).contains("already holds a run"));
    for (arg, message) in [
        (
            "prosthesis.knee.stiffness=0.1:0.3:0",
            "step must be positive",
        ),
        ("prosthesis.knee.stiffness=0.3:0.1:0.1", "greater than stop"),
        (
            "prosthesis.kne.stiffness=0.1:0.3:0.1",
            "unknown parameter `prosthesis.kne.stiffness`",
        ),
        (
            "prosthesis.knee.stiffness=0.1:0.3:0.1 prosthesis.knee.damping=0:0.1:0.1 --chain",
            "--chain sweeps one parameter; 2 were given",
        ),
    ] {
        let mut args = vec!["sweep", "scenarios/prosthesis.ron"];
        args.extend(arg.split(' '));
        args.extend(["--results", root.to_str().unwrap()]);
        let out = sts_opt(&args);
        assert!(!out.status.success());
        assert!(
            String::from_utf8_lossy(&out.stderr).contains(message),
            "{arg}: {}",
            String::from_utf8_lossy(&out.stderr)
        );
    }
}

#[test]
fn resolve_prints_a_patch_as_the_scenario_it_stands_for() {
    let out = sts_opt(&[
        "resolve",
        &common::path("scenarios/continuation/3_muscles_50_knee.ron")
            .display()
            .to_string(),
        "optimizer.population=7",
    ]);
    assert_succeeded(&out);
    let text = String::from_utf8_lossy(&out.stdout);
    // The patch's own settings, its base chain's (step 2, step 1) and the override.
    assert!(text.contains("\nScenario("), "{text}");
    assert!(text.contains("name: \"continuation-3_muscles_50_knee\""));
    assert!(text.contains("prosthetic_knee_straight"));
    assert!(text.contains("c2_muscles_50.ron"));
    assert!(text.contains("population: 7"));
    let last = text.lines().last().unwrap_or("");
    assert!(
        last.starts_with("// 581 parameters (") && last.contains("scenario hash"),
        "{last}"
    );
}

#[test]
fn init_checks_its_output_against_a_scenario_bounds() {
    // The prosthetic knee's stiffness is bounded to [0, 5] Nm/deg in the prosthesis scenarios:
    // a .par file has no bounds, so only a check against the scenario can say 7 is outside.
    let dir = common::Scratch::new("cli-init-bounds");
    let out_file = dir.join("start.par");
    let init = |value: &str| {
        sts_opt(&[
            "init",
            "results/prosthesis/continuation/51_myodesis_slack_48/best.par",
            "--out",
            &out_file.display().to_string(),
            "--value",
            value,
            "--scenario",
            "scenarios/continuation/52_myodesis_slack_50.ron",
        ])
    };
    let out = init("prosthesis.knee.stiffness=7");
    assert_succeeded(&out);
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(
        stderr.contains("`prosthesis.knee.stiffness` at 7, outside its bounds [0, 5]"),
        "{stderr}"
    );
    let stdout = String::from_utf8_lossy(&out.stdout);
    assert!(
        stdout.contains("0 unmatched, 1 outside their bounds"),
        "{stdout}"
    );
    let out = init("prosthesis.knee.stiffness=0.2");
    assert_succeeded(&out);
    assert!(!String::from_utf8_lossy(&out.stderr).contains("warning"));
    let stdout = String::from_utf8_lossy(&out.stdout);
    assert!(
        stdout.contains("0 unmatched, 0 outside their bounds"),
        "{stdout}"
    );
}

#[test]
fn init_reproduces_the_committed_start_of_a_continuation_step() {
    // Step 17 searched standing alone from step 16's best: phase 3 with 5 times its stds and the
    // standing transition at 0.1 s, everything else locked.
    let dir = common::Scratch::new("cli-init");
    let out_file = dir.join("start.par");
    let out = sts_opt(&[
        "init",
        "results/prosthesis/continuation/16_hamstrings_myodesis/best.par",
        "--out",
        &out_file.display().to_string(),
        "--only",
        "phase3.*",
        "--only",
        "standing_transition",
        "--scale",
        "phase3.*=5",
        "--std",
        "standing_transition=0.1",
    ]);
    assert_succeeded(&out);
    assert!(String::from_utf8_lossy(&out.stdout).contains("783 parameters, 260 free"));
    let read = |p: &std::path::Path| {
        sts_opt::params::ParFile::parse(&std::fs::read_to_string(p).unwrap(), "x").unwrap()
    };
    let committed = read(&common::path(
        "results/prosthesis/continuation/17_hamstrings_standing/stage_start.par",
    ));
    assert_eq!(read(&out_file), committed);
    let bad = sts_opt(&[
        "init",
        "results/prosthesis/continuation/16_hamstrings_myodesis/best.par",
        "--out",
        &out_file.display().to_string(),
        "--lock",
        "phase4.*",
    ]);
    assert!(!bad.status.success());
    assert!(String::from_utf8_lossy(&bad.stderr).contains("--lock phase4.*: no parameter matches"));
    // Step 32 took its stds from earlier starts (phase 3 from step 27's, phase 2 and the rise
    // transition from step 19's best) in three passes; --stds-of does it in one.
    let step = |s: &str| format!("results/prosthesis/continuation/{s}");
    let pattern_file = |pattern: &str, file: String| format!("{pattern}={file}");
    let out = sts_opt(&[
        "init",
        &step("31_rect_fem_25_restart/best.par"),
        "--out",
        &out_file.display().to_string(),
        "--stds-of",
        &pattern_file(
            "phase3.*",
            step("27_rect_fem_44_standing_diagonal/stage_start.par"),
        ),
        "--stds-of",
        &pattern_file("phase2.*", step("19_rect_fem_knee_arm_75/best.par")),
        "--stds-of",
        &pattern_file("transition", step("19_rect_fem_knee_arm_75/best.par")),
        "--only",
        "phase2.*",
        "--only",
        "phase3.*",
        "--only",
        "transition",
        "--only",
        "standing_transition",
        "--only",
        "prosthesis.*",
        "--std",
        "standing_transition=0.1",
        "--std",
        "prosthesis.*=0.02",
    ]);
    assert_succeeded(&out);
    assert!(String::from_utf8_lossy(&out.stdout).contains("783 parameters, 500 free"));
    let committed = read(&common::path(&step(
        "32_rect_fem_18_rise_open/stage_start.par",
    )));
    assert_eq!(read(&out_file), committed);
    // Step 134 spliced step 131b's standing controller into step 128's rise with a script;
    // --values-of makes the same start in one command, byte for byte.
    let out = sts_opt(&[
        "init",
        &step("128_c7_com_10cm_behind/best.par"),
        "--out",
        &out_file.display().to_string(),
        "--values-of",
        &pattern_file(
            "phase3.*",
            step("131b_c7_standing_forward_neutral/best.par"),
        ),
        "--stds-of",
        &pattern_file("*", step("120_c7_foot_down/stage_start.par")),
        "--stds-of",
        &pattern_file(
            "phase3.*",
            step("129b_c7_standing_baseline_gains/stage_start.par"),
        ),
    ]);
    assert_succeeded(&out);
    let committed = std::fs::read_to_string(common::path(&step(
        "134_c7_rise_onto_standing_forward/stage_start.par",
    )))
    .unwrap();
    assert_eq!(std::fs::read_to_string(&out_file).unwrap(), committed);
}

#[test]
fn export_osim_writes_the_committed_prosthesis_into_the_model() {
    // The committed result's prosthetic knee and ankle, per degree in best.par, must reach the
    // .osim file's spring–damper expressions per radian, the ankle's rest angle in radians.
    let dir = common::Scratch::new("cli-export-osim");
    let osim = dir.join("prosthesis.osim");
    let out = sts_opt(&[
        "export-osim",
        "scenarios/models/continuation/c7_dt125.ron",
        "--out",
        &osim.display().to_string(),
        "--par",
        "results/prosthesis/best.par",
    ]);
    assert_succeeded(&out);
    let par = sts_opt::params::ParFile::parse(
        &std::fs::read_to_string(common::path("results/prosthesis/best.par")).unwrap(),
        "best.par",
    )
    .unwrap();
    let value = |n: &str| par.value(n).unwrap_or_else(|| panic!("best.par lacks {n}"));
    let text = std::fs::read_to_string(&osim).unwrap();
    let expression = |dof: &str| -> (f64, f64, f64) {
        let start = text
            .find(&format!(r#"name="{dof}_prosthesis""#))
            .unwrap_or_else(|| panic!("no {dof}_prosthesis force"));
        let e = &text[start..];
        let e = &e[e.find("<expression>").unwrap() + 12..e.find("</expression>").unwrap()];
        // The writer's form: -k*(q-(q0))-c*qdot.
        let parse = |t: &str| t.parse::<f64>().unwrap_or_else(|_| panic!("{t} in {e}"));
        let (k, rest) = e
            .strip_prefix('-')
            .and_then(|e| e.split_once("*(q-("))
            .unwrap_or_else(|| panic!("unexpected expression {e}"));
        let (q0, rest) = rest.split_once("))-").unwrap();
        let c = rest.strip_suffix("*qdot").unwrap();
        (parse(k), parse(q0), parse(c))
    };
    let per_rad = 180.0 / std::f64::consts::PI;
    let close = |a: f64, b: f64| (a - b).abs() <= 1e-9 * b.abs().max(1.0);
    let (k, rest, c) = expression("knee_angle_l");
    assert!(
        close(k, value("prosthesis.knee.stiffness") * per_rad),
        "{k}"
    );
    assert!(close(c, value("prosthesis.knee.damping") * per_rad), "{c}");
    assert_eq!(rest, 0.0);
    let (k, rest, c) = expression("ankle_angle_l");
    assert!(
        close(k, value("prosthesis.ankle.stiffness") * per_rad),
        "{k}"
    );
    assert!(close(c, value("prosthesis.ankle.damping") * per_rad), "{c}");
    assert!(
        close(rest, value("prosthesis.ankle.rest_angle").to_radians()),
        "{rest}"
    );
}

#[test]
fn robustness_writes_its_table_summary_and_plot_and_refuses_bad_settings() {
    let dir = common::Scratch::new("cli-robust");
    let out = dir.join("rob");
    let out = out.to_str().unwrap();
    let run = |extra: &[&str]| {
        let mut args = vec!["robustness", "results/baseline/best.par", "--out", out];
        args.extend(extra);
        args.push("objective.duration=0.3");
        sts_opt(&args)
    };
    let printed = run(&["--samples", "2", "--spread", "0.001,0.01", "--json"]);
    assert_succeeded(&printed);
    let summary: serde_json::Value = serde_json::from_slice(&printed.stdout).unwrap();
    let spreads = summary["spreads"].as_array().unwrap();
    assert_eq!(spreads.len(), 2);
    assert_eq!(spreads[1]["spread"], 0.01);
    assert_eq!(spreads[1]["samples"], 2);
    assert!(spreads[1]["departing"].as_u64().unwrap() <= 2);
    assert!(summary["reference"]["departs_at"].is_null());
    assert_eq!(summary["perturbed"], 301, "the baseline's free parameters");
    // The reference is `eval`'s score of the same file under the same overrides.
    let eval_out = dir.join("eval");
    assert_succeeded(&sts_opt(&[
        "eval",
        "results/baseline/best.par",
        "--out",
        eval_out.to_str().unwrap(),
        "objective.duration=0.3",
    ]));
    let score: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(eval_out.join("score.json")).unwrap())
            .unwrap();
    assert_eq!(summary["reference"]["score"], score["total"]);
    let csv = std::fs::read_to_string(dir.join("rob/robustness.csv")).unwrap();
    assert_eq!(csv.lines().count(), 1 + 1 + 2 * 2, "{csv}");
    assert!(
        std::fs::read_to_string(dir.join("rob/robustness.svg"))
            .unwrap()
            .starts_with("<svg")
    );

    for (args, says) in [
        (
            vec!["--spread", "0"],
            "a spread must be above 0 and at most 0.1",
        ),
        (
            vec!["--samples", "0"],
            "invalid value '0' for '--samples <SAMPLES>': must be between 1 and 10000",
        ),
        (
            vec!["--only", "phase9.*"],
            "`phase9.*` matches no parameter",
        ),
    ] {
        let refused = run(&args);
        assert!(!refused.status.success());
        let stderr = String::from_utf8_lossy(&refused.stderr);
        assert!(stderr.contains(says), "{args:?}: {stderr}");
    }
}

/// A finished run leaves the best's motion beside its report: the trajectory for sts-opt and
/// the OpenSim motion and external loads.
#[test]
fn a_finished_run_writes_the_best_motion_beside_its_report() {
    let root = common::Scratch::new("cli-run-motion");
    let out = sts_opt(&[
        "run",
        "scenarios/baseline.ron",
        "--name",
        "r",
        "--results",
        root.to_str().unwrap(),
        "optimizer.generations=1",
        "optimizer.population=4",
        "objective.duration=0.3",
    ]);
    assert_succeeded(&out);
    let report = root.join("baseline/r/report");
    for file in [
        "report.md",
        "trajectory.sto",
        "trajectory.csv",
        "motion.mot",
        "external_loads.mot",
        "external_loads.xml",
    ] {
        assert!(report.join(file).is_file(), "{file}");
    }
    let motion = std::fs::read_to_string(report.join("motion.mot")).unwrap();
    assert!(motion.contains("endheader") && motion.contains("knee_angle_r"));
}
