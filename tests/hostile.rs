//! Hostile input and concurrent use: every case gets a clean error (the message and the exit code
//! are asserted), no panic, no hang, and leaves every file as it was.

mod common;

use common::Scratch;
use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::process::{Command, Output};

fn sts_opt_in(dir: &Path, args: &[&str]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_sts-opt"))
        .args(args)
        .current_dir(dir)
        .output()
        .unwrap()
}

/// Every file under `dir` with a hash of its contents (folders included), to compare before and
/// after a refused command. A run folder's `.lock` is left out: it records the last process that
/// held the folder, which a refused `resume` may have been.
fn snapshot(dir: &Path) -> BTreeMap<PathBuf, u64> {
    let mut out = BTreeMap::new();
    let mut stack = vec![dir.to_path_buf()];
    while let Some(d) = stack.pop() {
        for entry in std::fs::read_dir(&d).unwrap().flatten() {
            let p = entry.path();
            if p.is_dir() {
                out.insert(p.clone(), 0);
                stack.push(p);
            } else if p.file_name().is_some_and(|n| n != ".lock") {
                let hash = sts_opt::scenario::fnv1a(&std::fs::read(&p).unwrap());
                out.insert(p.clone(), hash);
            }
        }
    }
    out
}

/// Runs `args` in `dir` and asserts: exit code `code`, stderr containing `says`, no file under
/// `dir` changed, added or removed.
#[track_caller]
fn refused(dir: &Path, args: &[&str], code: i32, says: &str) {
    let before = snapshot(dir);
    let out = sts_opt_in(dir, args);
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert_eq!(out.status.code(), Some(code), "{args:?}: {stderr}");
    assert!(
        stderr.contains(says),
        "{args:?}: expected `{says}` in: {stderr}"
    );
    assert!(!stderr.contains("panicked"), "{args:?}: {stderr}");
    assert_eq!(snapshot(dir), before, "{args:?} changed files");
}

/// A scratch folder holding a copy of the baseline model with `edits` (text replacements), as
/// `m.ron`.
fn edited_model(label: &str, edits: &[(&str, &str)]) -> Scratch {
    let dir = Scratch::new(label);
    let mut text = std::fs::read_to_string(common::path("scenarios/models/baseline.ron")).unwrap();
    for (from, to) in edits {
        assert!(text.contains(from), "{from}");
        text = text.replacen(from, to, 1);
    }
    std::fs::write(&*dir.join("m.ron"), text).unwrap();
    dir
}

#[test]
fn nonsense_model_numbers_are_refused_at_their_place() {
    for (edit, says) in [
        (
            ("min_excitation: 0.01", "min_excitation: 2"),
            "m.ron:159:9: error: muscle_dynamics: `min_excitation` must be between 0 and 0.99",
        ),
        (
            ("initial_activation: 0.05", "initial_activation: 5"),
            "`initial_activation` must be between 0 and 1",
        ),
        (
            ("mass: 11.777", "mass: 1e308"),
            "body `pelvis`: `mass` must be between 0 and 1000 kg",
        ),
        (
            ("\"knee_angle_r\": -1.48", "\"knee_angle_r\": 3.0"),
            "initial_pose: `knee_angle_r` = 171.887 deg lies outside its range -120.000 to -5.000 deg by more than 10 deg",
        ),
        (
            ("\"hip_flexion_l\": 0.802", "\"hip_flexion_r\": 0.9"),
            "`hip_flexion_r` is given twice",
        ),
        (
            (
                "pos_in_parent: (0, -0.226, 0)",
                "pos_in_parent: (0, -1.8e19, 0)",
            ),
            "`pos_in_parent` must lie within 10 m of the body",
        ),
        (
            ("substeps: 1", "substeps: 4294967295"),
            "`substeps` must be between 1 and 64",
        ),
    ] {
        let dir = edited_model("hostile-model", &[edit]);
        refused(&dir, &["inspect", "m.ron"], 1, says);
    }
}

#[test]
fn two_passive_joints_on_one_dof_are_refused() {
    let dir = edited_model(
        "hostile-passive",
        &[(
            "initial_pose: {",
            "passive_joints: [\n(dof: \"knee_angle_l\", stiffness_nm_per_deg: 1, damping_nms_per_deg: 0, rest_angle_deg: 0),\n(dof: \"knee_angle_l\", stiffness_nm_per_deg: 2, damping_nms_per_deg: 0, rest_angle_deg: 0)],\n    initial_pose: {",
        )],
    );
    refused(
        &dir,
        &["inspect", "m.ron"],
        1,
        "passive joint on `knee_angle_l`: that DoF already has a passive joint",
    );
}

#[test]
fn files_that_are_not_inputs_are_refused_without_echoing_them() {
    let dir = Scratch::new("hostile-files");
    let d = &*dir;
    std::fs::write(d.join("secret"), "root:x:0:0:hunter2\n").unwrap();
    std::fs::write(
        d.join("patch.ron"),
        "ModelPatch(base: \"secret\", name: \"p\")\n",
    )
    .unwrap();
    std::fs::write(d.join("scenario.ron"), "ScenarioPatch(base: \"secret\")\n").unwrap();
    // 65 MB of nothing, without writing them: a sparse file.
    std::fs::File::create(d.join("huge.ron"))
        .unwrap()
        .set_len(65 * 1024 * 1024)
        .unwrap();
    for (args, says) in [
        (vec!["inspect", "secret"], "not a model file"),
        (vec!["inspect", "patch.ron"], "not a model file"),
        (vec!["resolve", "scenario.ron"], "not a scenario file"),
        (
            vec!["inspect", "/dev/zero"],
            "is not a regular file (a device or a pipe)",
        ),
        (
            vec!["inspect", "huge.ron"],
            "larger than 64 MB: refused as an input file",
        ),
    ] {
        let before = snapshot(d);
        let out = sts_opt_in(d, &args);
        let stderr = String::from_utf8_lossy(&out.stderr);
        assert_eq!(out.status.code(), Some(1), "{args:?}: {stderr}");
        assert!(stderr.contains(says), "{args:?}: {stderr}");
        assert!(
            !stderr.contains("root") && !stderr.contains("hunter2"),
            "{stderr}"
        );
        assert_eq!(snapshot(d), before);
    }
}

#[test]
fn nonsense_scenario_settings_are_refused_at_their_place() {
    let dir = Scratch::new("hostile-scenario");
    let scenario = common::path("scenarios/baseline.ron");
    let scenario = scenario.to_str().unwrap();
    for (setting, says) in [
        (
            "optimizer.threads=100000",
            "optimizer.threads must be at most 1024, found 100000",
        ),
        (
            "objective.failure_score=-1",
            "objective.failure_score must be positive",
        ),
        (
            "objective.task.weight=-1",
            "baseline.ron:114:9: error: objective: `weight` must be zero or a positive weight, found -1.0",
        ),
        (
            "objective.fall_fraction=2",
            "objective.fall_fraction must lie between 0 and 1",
        ),
        (
            "objective.duration=1e6",
            "objective.duration must be a positive number of seconds, at most 600",
        ),
        ("objective.task.weight=NaN", "`NaN` is not a finite number"),
        ("name=../../x", "`name` \"../../x\" must be one folder name"),
        ("name=", "must be one folder name"),
    ] {
        refused(&dir, &["resolve", scenario, setting], 1, says);
    }
}

#[test]
fn nonsense_parameter_files_are_refused() {
    let dir = Scratch::new("hostile-par");
    let d = &*dir;
    let scenario = common::path("scenarios/baseline.ron");
    for (name, text, says) in [
        (
            "nan.par",
            "phase1.vasti.C0 nan 0.1 0.01\n",
            "nan.par:1: the value (field 2) must be a finite number",
        ),
        (
            "negative.par",
            "phase1.vasti.C0 0.1 0.1 -1\n",
            "the std (field 4) must be between 0 (locked) and 1000000, found -1.0",
        ),
        ("huge.par", "phase1.vasti.C0 0.1 0.1 1e308\n", "found 1e308"),
        ("empty.par", "", "no parameters"),
        (
            "words.par",
            "root:x:0:0 hunter2\n",
            "the value (field 2) is not a number",
        ),
    ] {
        std::fs::write(d.join(name), text).unwrap();
        refused(
            d,
            &[
                "eval",
                name,
                "--scenario",
                scenario.to_str().unwrap(),
                "--out",
                "out",
            ],
            1,
            says,
        );
    }
}

#[test]
fn out_of_range_command_line_numbers_are_refused() {
    let dir = Scratch::new("hostile-cli");
    let d = &*dir;
    let model = common::path("scenarios/models/baseline.ron");
    let model = model.to_str().unwrap();
    let run = common::path("results/baseline");
    let run = run.to_str().unwrap();
    for (args, says) in [
        (
            vec!["simulate", model, "--duration", "1e308", "--out", "o"],
            "must be a positive number of seconds, at most 600",
        ),
        (
            vec!["bench", "--duration", "NaN"],
            "must be a positive number of seconds",
        ),
        (
            vec!["cma-bench", "--function", "sphere", "--seeds", "0"],
            "invalid value '0' for '--seeds <SEEDS>'",
        ),
        (
            vec!["eval", run, "--time-step", "1e-300", "--out", "o"],
            "expected between 0.00001 and 0.005 s",
        ),
        (
            vec!["resume", run, "--generations", "18446744073709551615"],
            "invalid value '18446744073709551615'",
        ),
        (
            vec!["resume", run, "--threads", "100000"],
            "must be at most 1024",
        ),
    ] {
        refused(d, &args, 2, says);
    }
    refused(
        d,
        &["inspect", model, "--pose", "knee_angle_r=NaN"],
        1,
        "--pose knee_angle_r: `NaN` is not a finite number",
    );
}

#[test]
fn sweeps_refuse_huge_grids_and_name_what_exists() {
    let dir = Scratch::new("hostile-sweep");
    let scenario = common::path("scenarios/prosthesis.ron");
    let scenario = scenario.to_str().unwrap();
    refused(
        &dir,
        &[
            "sweep",
            scenario,
            "prosthesis.knee.stiffness=0:1:0.001",
            "prosthesis.knee.damping=0:1:0.001",
            "--results",
            "r",
        ],
        1,
        "a grid of 1001 × 1001 points is over the 10000 a sweep may have",
    );
    let out = sts_opt_in(&dir, &["sweep", scenario, "nope=0:1:0.5", "--results", "r"]);
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert_eq!(out.status.code(), Some(1), "{stderr}");
    assert!(stderr.contains("unknown parameter `nope`"), "{stderr}");
    assert!(!stderr.contains("(e.g. )"), "{stderr}");
}

/// A finished run of a few evaluations in `root/results/baseline/<name>`.
fn small_run(root: &Path, name: &str) -> PathBuf {
    let scenario = common::path("scenarios/baseline.ron");
    let out = sts_opt_in(
        root,
        &[
            "run",
            scenario.to_str().unwrap(),
            "--name",
            name,
            "--results",
            "results",
            "optimizer.generations=1",
            "optimizer.population=4",
            "objective.duration=0.2",
        ],
    );
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    root.join("results/baseline").join(name)
}

#[test]
fn damaged_or_inconsistent_checkpoints_are_refused_before_use() {
    let dir = Scratch::new("hostile-checkpoint");
    let run = small_run(&dir, "r");
    let path = run.join("checkpoint.json");
    let good = std::fs::read_to_string(&path).unwrap();
    let run_arg = run.to_str().unwrap();
    // A changed digit: the checksum no longer matches.
    let flipped = good.replacen("\"generation_limit\":1", "\"generation_limit\":7", 1);
    assert_ne!(flipped, good);
    std::fs::write(&path, &flipped).unwrap();
    refused(&dir, &["resume", run_arg], 1, "does not match its contents");
    // Another format.
    std::fs::write(&path, good.replacen("{\"format\":2,", "{\"format\":99,", 1)).unwrap();
    refused(
        &dir,
        &["resume", run_arg],
        1,
        "format 99 where this version reads format 2",
    );
    // Consistent checksums over inconsistent contents.
    let envelope: serde_json::Value = serde_json::from_str(&good).unwrap();
    for (what, pointer, value) in [
        (
            "lambda 0",
            "/members/0/es/strategy/lambda",
            serde_json::json!(0),
        ),
        (
            "a free index out of range",
            "/members/0/es/free/0",
            serde_json::json!(999_999),
        ),
        (
            "a negative sigma",
            "/members/0/es/sigma",
            serde_json::json!(-1.0),
        ),
        (
            "a short weights list",
            "/members/0/es/strategy/weights",
            serde_json::json!([1.0]),
        ),
        (
            "lambda 1e9",
            "/members/0/es/strategy/lambda",
            serde_json::json!(1_000_000_000),
        ),
    ] {
        let mut body = envelope["checkpoint"].clone();
        *body
            .pointer_mut(pointer)
            .unwrap_or_else(|| panic!("{what}")) = value;
        write_with_checksum(&path, &body);
        refused(&dir, &["resume", run_arg], 1, "the checkpoint is corrupted");
    }
    // The random generator's state all zero.
    let mut body = envelope["checkpoint"].clone();
    let rng = body.pointer_mut("/members/0/es/rng").unwrap();
    *rng = zeroed(rng);
    write_with_checksum(&path, &body);
    refused(&dir, &["resume", run_arg], 1, "all zero");
}

/// Writes checkpoint contents `body` as a checkpoint file whose checksum matches them.
fn write_with_checksum(path: &Path, body: &serde_json::Value) {
    let text = serde_json::to_string(body).unwrap();
    let sum = format!("{:016x}", sts_opt::scenario::fnv1a(text.as_bytes()));
    std::fs::write(
        path,
        format!("{{\"format\":2,\"checksum\":\"{sum}\",\"checkpoint\":{text}}}"),
    )
    .unwrap();
}

fn zeroed(v: &serde_json::Value) -> serde_json::Value {
    match v {
        serde_json::Value::Number(_) => serde_json::json!(0),
        serde_json::Value::Array(a) => a.iter().map(zeroed).collect(),
        serde_json::Value::Object(o) => {
            serde_json::Value::Object(o.iter().map(|(k, x)| (k.clone(), zeroed(x))).collect())
        }
        other => other.clone(),
    }
}

#[test]
fn a_run_folder_has_one_owner_and_outputs_never_overwrite_inputs() {
    let dir = Scratch::new("hostile-owner");
    let root = &*dir;
    let run = small_run(root, "r");
    let run_arg = run.to_str().unwrap();
    let scenario = common::path("scenarios/baseline.ron");
    let scenario = scenario.to_str().unwrap();

    // Held by another process (here: this test): resume and run name the holder and refuse.
    let lock = sts_opt::optim::run::lock_run_dir(&run).unwrap();
    refused(
        root,
        &["resume", run_arg],
        1,
        &format!("in use by pid {}", std::process::id()),
    );
    drop(lock);

    // A second run into the same folder, and into a non-empty folder it did not create.
    refused(
        root,
        &["run", scenario, "--name", "r", "--results", "results"],
        1,
        "already holds a run",
    );
    std::fs::create_dir_all(root.join("results/baseline/mine")).unwrap();
    std::fs::write(root.join("results/baseline/mine/notes.txt"), "mine").unwrap();
    refused(
        root,
        &["run", scenario, "--name", "mine", "--results", "results"],
        1,
        "is not empty (notes.txt)",
    );
    for name in ["../../x", "", "/tmp/x", "."] {
        refused(
            root,
            &["run", scenario, "--name", name, "--results", "results"],
            1,
            "must be one folder name",
        );
    }

    // Outputs over a run's own files or over the command's own input.
    for (args, says) in [
        (
            vec![
                "export",
                run_arg,
                "--out",
                "results/baseline/r/checkpoint.json",
            ],
            "is a run folder and the file is one of its own",
        ),
        (
            vec![
                "export",
                run_arg,
                "--format",
                "ron",
                "--out",
                "results/baseline/r/best.par",
            ],
            "is a run folder and the file is one of its own",
        ),
        (
            vec![
                "init",
                "results/baseline/r/best.par",
                "--out",
                "results/baseline/r/./best.par",
            ],
            "that is this command's input",
        ),
        (
            vec!["eval", run_arg, "--out", run_arg],
            "that is a run folder",
        ),
    ] {
        refused(root, &args, 1, says);
    }
    std::fs::copy(
        common::path("scenarios/models/baseline.ron"),
        root.join("m.ron"),
    )
    .unwrap();
    refused(
        root,
        &["export-osim", "m.ron", "--out", "m.ron"],
        1,
        "that is this command's input",
    );

    // Temporary files a killed writer left are removed when the folder is next taken.
    let stale = run.join(".checkpoint.json.tmp4242");
    std::fs::write(&stale, "half a checkpoint").unwrap();
    let out = sts_opt_in(root, &["resume", run_arg]);
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    assert!(!stale.exists());
}

#[test]
fn a_run_killed_before_its_first_checkpoint_says_to_run_again_and_can() {
    let dir = Scratch::new("hostile-early");
    let root = &*dir;
    let run = small_run(root, "r");
    // As a kill before the first checkpoint leaves it.
    for f in ["checkpoint.json", "history.csv", "best.par", "best.ron"] {
        std::fs::remove_file(run.join(f)).unwrap();
    }
    std::fs::remove_dir_all(run.join("report")).unwrap();
    refused(
        root,
        &["resume", run.to_str().unwrap()],
        1,
        "the run stopped before its first checkpoint, so there is nothing to resume; start it again with `sts-opt run SCENARIO --name r`",
    );
    let again = small_run(root, "r");
    assert!(again.join("checkpoint.json").exists());
}

#[test]
fn a_diverging_simulation_exits_with_its_reason() {
    // Contacts a hundred thousand times too stiff for rapier's explicit step.
    let dir = edited_model(
        "hostile-diverge",
        &[
            (
                "(name: \"foot\", stiffness: 2.0e7",
                "(name: \"foot\", stiffness: 1.0e12",
            ),
            (
                "(name: \"ground\", stiffness: 2.0e7",
                "(name: \"ground\", stiffness: 1.0e12",
            ),
            (
                "dynamics: Crba, friction: Implicit",
                "dynamics: Rapier, friction: Explicit",
            ),
        ],
    );
    let out = sts_opt_in(
        &dir,
        &[
            "simulate",
            "m.ron",
            "--duration",
            "1",
            "--excitation",
            "0.3",
            "--out",
            "o",
        ],
    );
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert_eq!(out.status.code(), Some(1), "{stderr}");
    assert!(
        stderr.contains("the simulation stopped early: simulation diverged"),
        "{stderr}"
    );
}

#[test]
fn refusals_leave_folders_that_are_not_runs_untouched() {
    let dir = Scratch::new("hostile-notrun");
    let root = &*dir;
    // A folder holding a best.par, as the continuation's step folders do (no run.json).
    let step = root.join("step");
    std::fs::create_dir_all(&step).unwrap();
    std::fs::copy(
        common::path("results/baseline/best.par"),
        step.join("best.par"),
    )
    .unwrap();
    refused(
        root,
        &["init", "step", "--out", "step/best.par"],
        1,
        "that is this command's input",
    );
    // `resume` of a folder that is not a run creates no lock file there.
    refused(root, &["resume", "step"], 1, "not a run folder");
    assert!(!step.join(".lock").exists());
}

#[test]
fn export_refuses_a_checkpoint_its_scenario_does_not_match() {
    let dir = Scratch::new("hostile-export");
    let run = small_run(&dir, "r");
    // The run's scenario.ron edited after the fact: another scenario than the checkpoint's.
    let path = run.join("scenario.ron");
    let text = std::fs::read_to_string(&path).unwrap();
    std::fs::write(
        &path,
        text.replacen("generations: 1,", "generations: 2,", 1),
    )
    .unwrap();
    refused(
        &dir,
        &["export", run.to_str().unwrap()],
        1,
        "the checkpoint is of another scenario",
    );
}

/// Two `run`s of one name at once: while the first holds its folder before its first checkpoint
/// (the lock taken, only scenario.ron and run.json written), the second names the holder and
/// refuses, writing nothing.
#[test]
fn a_second_run_of_one_name_refuses_while_the_first_holds_the_folder() {
    let dir = Scratch::new("hostile-twin");
    let root = &*dir;
    let folder = root.join("results/baseline/r");
    std::fs::create_dir_all(&folder).unwrap();
    std::fs::write(folder.join("run.json"), "{\"program\": \"sts-opt\"}").unwrap();
    let lock = sts_opt::optim::run::lock_run_dir(&folder).unwrap();
    let scenario = common::path("scenarios/baseline.ron");
    refused(
        root,
        &[
            "run",
            scenario.to_str().unwrap(),
            "--name",
            "r",
            "--results",
            "results",
        ],
        1,
        &format!("in use by pid {}", std::process::id()),
    );
    drop(lock);
}

/// An output folder that cannot be made (here under /proc, which even root cannot write) is named
/// with the system's reason, not the bare reason alone.
#[test]
fn an_unwritable_output_folder_is_named_with_the_reason() {
    let dir = Scratch::new("hostile-unwritable");
    let model = common::path("scenarios/models/baseline.ron");
    refused(
        &dir,
        &[
            "simulate",
            model.to_str().unwrap(),
            "--duration",
            "0.1",
            "--out",
            "/proc/sts-opt/out",
        ],
        1,
        "cannot create /proc/sts-opt/out: No such file or directory",
    );
}
