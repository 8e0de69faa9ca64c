//! Reflex controller, objective, run / resume / export / eval.

mod common;

use std::path::{Path, PathBuf};
use std::sync::Arc;
use std::sync::atomic::AtomicBool;
use sts_opt::evaluate::Evaluator;
use sts_opt::objective::{ComOverFeetSpec, LoadShareSpec, Measures, ObjectiveSpec};
use sts_opt::optim::cmaes::Covariance;
use sts_opt::optim::run::{
    Outcome, Reporter, RunError, create_run_dir, drive, initial_checkpoint, read_checkpoint,
    read_checkpoint_of,
};
use sts_opt::params::{ParFile, ParamError, ParamInit, ParameterSpace};
use sts_opt::reflex::{ControllerLayout, MuscleReflexLayout, VestibularLayout, VestibularSource};
use sts_opt::scenario::{Scenario, fnv1a, load_scenario};
use sts_opt::sim::{Controller, SimState};

fn tmp(name: &str) -> common::Scratch {
    common::Scratch::new(&format!("optimise-{name}"))
}

/// A fast variant of a scenario: short rises, small populations.
fn quick(file: &str, extra: &[&str]) -> Scenario {
    let mut o: Vec<String> = [
        "objective.duration=0.25",
        "optimizer.population=6",
        "optimizer.generations=4",
        "optimizer.batch=2",
    ]
    .iter()
    .map(|s| s.to_string())
    .collect();
    o.extend(extra.iter().map(|s| s.to_string()));
    load_scenario(&common::path(file), &o).unwrap_or_else(|e| panic!("{e}"))
}

#[test]
fn parameter_names_follow_the_scheme() {
    let b = load_scenario(&common::path("scenarios/baseline.ron"), &[]).unwrap();
    for name in [
        "transition",
        "phase1.vasti.KL",
        "phase2.vasti-hamstrings.KL",
        "phase1.glut_max-pelvis_tilt.KP",
        "phase2.lumbar_extension.KP",
        "phase1.glut_med.C0",
    ] {
        assert!(b.params.index(name).is_some(), "baseline lacks {name}");
    }
    assert!(
        b.params
            .params
            .iter()
            .all(|p| !p.name.contains("_r.") && !p.name.contains("_l.")),
        "symmetric names carry no side"
    );
    let p = load_scenario(&common::path("scenarios/prosthesis.ron"), &[]).unwrap();
    for name in [
        "phase1.vasti_r.KL",
        "phase1.hamstrings_l.C0",
        "prosthesis.knee.stiffness",
        "prosthesis.ankle.damping",
    ] {
        assert!(p.params.index(name).is_some(), "prosthesis lacks {name}");
    }
    assert!(
        p.params.index("phase1.vasti_l.KL").is_none(),
        "no reflex for a removed muscle"
    );
    assert_eq!(p.prosthesis.len(), 2);
}

#[test]
fn par_files_round_trip_bit_exactly() {
    let s = load_scenario(&common::path("scenarios/prosthesis.ron"), &[]).unwrap();
    let values: Vec<f64> = s.params.means().iter().map(|v| v + 1.0 / 3.0).collect();
    let par = ParFile::new(&s.params, &values, &s.params.means(), &s.params.stds());
    let back = ParFile::parse(&par.to_text(), "x.par").unwrap();
    assert_eq!(back, par);
    let mut space = s.params.clone();
    let mut init = par.clone();
    init.entries.push(sts_opt::params::ParEntry {
        name: "phase1.no_such.KL".into(),
        value: 1.0,
        mean: 1.0,
        std: 0.0,
    });
    let report = space.apply_init(&init, false);
    assert_eq!(report.unmatched, vec!["phase1.no_such.KL".to_string()]);
    assert!(report.clamped.is_empty(), "{:?}", report.clamped);

    let k = space.index("prosthesis.knee.stiffness").unwrap();
    let (lo, hi) = (space.params[k].min, space.params[k].max);
    init.entries[k].mean = hi + 1.0;
    let report = space.apply_init(&init, false);
    assert_eq!(
        report.clamped,
        vec![sts_opt::params::ClampedStart {
            name: "prosthesis.knee.stiffness".into(),
            value: hi + 1.0,
            min: lo,
            max: hi,
        }]
    );
    assert_eq!(
        space.params[k].mean, hi,
        "an out-of-bounds start is clamped"
    );
    assert!(matches!(
        ParFile::parse("a 1 2 3\nb x 1 1\n", "f.par"),
        Err(ParamError::Format { line: 2, .. })
    ));
    assert!(matches!(
        ParFile::parse("a 1\na 2\n", "f.par"),
        Err(ParamError::Format { line: 2, .. })
    ));
}

#[test]
fn bad_parameter_definitions_are_refused() {
    let mut space = ParameterSpace::default();
    let e = space
        .add("k".into(), ParamInit(0.5, 0.1, 1.0, 0.0))
        .unwrap_err();
    assert_eq!(e.to_string(), "parameter `k`: min 1 > max 0");
    space
        .add("k".into(), ParamInit(0.5, 0.1, 0.0, 1.0))
        .unwrap();
    assert_eq!(
        space
            .add("k".into(), ParamInit(0.5, 0.1, 0.0, 1.0))
            .unwrap_err(),
        ParamError::Duplicate("k".into())
    );
    // In a scenario file the message names the place.
    let text = std::fs::read_to_string(common::path("scenarios/baseline.ron")).unwrap();
    let d = tmp("minmax");
    let bad = text.replacen("KL: (0.24, 0.024, 0, 10)", "KL: (0.24, 0.024, 10, 0)", 1);
    std::fs::write(
        d.join("s.ron"),
        bad.replace(
            "models/baseline.ron",
            &common::path("scenarios/models/baseline.ron")
                .display()
                .to_string(),
        ),
    )
    .unwrap();
    let e = load_scenario(&d.join("s.ron"), &[])
        .unwrap_err()
        .to_string();
    assert!(
        e.contains("phase1.psoas.KL") && e.contains("min 10 > max 0") && e.contains("s.ron:"),
        "{e}"
    );
}

#[test]
fn a_scenario_naming_a_missing_muscle_is_an_error() {
    // The committed prosthesis result's scenario, resolved in full (the main scenario is a patch).
    let text = std::fs::read_to_string(common::path("results/prosthesis/scenario.ron")).unwrap();
    let d = tmp("missing");
    let bad = text.replacen("target: \"hamstrings_l\"", "target: \"vasti_l\"", 1);
    assert_ne!(
        bad, text,
        "the scenario has a hamstrings_l reflex to rename"
    );
    std::fs::write(
        d.join("s.ron"),
        bad.replace(
            "\"../../scenarios/",
            &format!("\"{}/", common::path("scenarios").display()),
        ),
    )
    .unwrap();
    let e = load_scenario(&d.join("s.ron"), &[]).unwrap_err();
    assert!(e.message.contains("missing muscle `vasti_l`"), "{e}");
    assert!(e.line > 1, "located: {e}");
}

#[test]
fn overrides_change_settings_and_reject_unknown_keys() {
    let s = quick(
        "scenarios/baseline.ron",
        &[
            "objective.task.weight=7.5",
            "controller.muscle_reflexes.0.delay=0.02",
            "optimizer.population=None",
        ],
    );
    assert_eq!(s.spec.objective.task.weight, 7.5);
    assert_eq!(
        s.spec.optimizer.population, None,
        "`None` is RON's, not a variant name"
    );
    assert_eq!(s.spec.controller.muscle_reflexes[0].delay, 0.02);
    let e = load_scenario(
        &common::path("scenarios/baseline.ron"),
        &["objective.tsak.weight=1".into()],
    )
    .unwrap_err();
    assert!(e.message.contains("no setting `tsak`"), "{e}");
    // A value that is not RON is a string: a path needs no quotes, and a number setting still
    // refuses it.
    let s = quick(
        "scenarios/baseline.ron",
        &["model=models/continuation/c0_passive_joints.ron"],
    );
    assert!(
        s.spec.model.ends_with("c0_passive_joints.ron"),
        "{}",
        s.spec.model
    );
    let e = load_scenario(
        &common::path("scenarios/baseline.ron"),
        &["optimizer.population=1O".into()],
    )
    .unwrap_err();
    assert!(e.message.contains("invalid type: string \"1O\""), "{e}");
    // A bare name is its text, as a variant's is: a sensor needs no quotes either.
    let s = quick(
        "scenarios/baseline.ron",
        &["controller.vestibular.0.dof=com_feet_z"],
    );
    assert_eq!(s.spec.controller.vestibular[0].dof, "com_feet_z");
}

#[test]
fn the_covariance_setting_reaches_the_optimiser_and_its_default_keeps_old_hashes() {
    let load = |extra: &[&str]| quick("scenarios/baseline.ron", extra);
    let (plain, full, diagonal) = (
        load(&[]),
        load(&["optimizer.covariance=Full"]),
        load(&["optimizer.covariance=Diagonal"]),
    );
    // The default is left out of the recorded scenario, so runs begun before the setting existed
    // still resume.
    assert_eq!(plain.hash, full.hash);
    assert_ne!(plain.hash, diagonal.hash);
    let covariance = |s: &Scenario| initial_checkpoint(s).members[0].es.strategy.covariance;
    assert_eq!(covariance(&plain), Covariance::Full);
    assert_eq!(covariance(&diagonal), Covariance::Diagonal);
    // A patch sets a variant by its bare name, as an override does, or by its string.
    for value in ["Diagonal", "\"Diagonal\""] {
        let patch =
            format!(r#"ScenarioPatch(base: "BASE", set: {{ "optimizer.covariance": {value} }})"#);
        let s = load_patch("patch-variant", &patch).unwrap_or_else(|e| panic!("{e}"));
        assert_eq!(covariance(&s), Covariance::Diagonal, "{value}");
    }
}

#[test]
fn a_patch_reads_variant_names_at_any_depth() {
    let s = load_patch(
        "patch-nested-variants",
        r##"ScenarioPatch(
    base: "BASE",
    set: {
        // A capitalised name in a comment (X) or a string stays as written.
        "name": r#"a "Y" b"#,
        "controller.trunk.2": (actuator: "lumbar_rotation", body: "lumbar", axis: X, delay: 0.035,
            P0: (0, 0.001, -0.5, 0.5), KP: (100, 10, 0, 500), KV: (20, 2, 0, 50)),
    },
    remove: { "controller.trunk": [(axis: Z, body: "thorax")] },
    append: {
        "controller.trunk": [(actuator: "thorax_extension", body: "thorax", axis: Y, delay: 0.03,
            P0: (0, 0.001, -0.5, 0.5), KP: (100, 10, 0, 500), KV: (20, 2, 0, 50))],
    },
)"##,
    )
    .unwrap_or_else(|e| panic!("{e}"));
    let trunk: Vec<_> = s
        .spec
        .controller
        .trunk
        .iter()
        .map(|t| (t.body.as_str(), t.axis))
        .collect();
    use sts_opt::scenario::Axis;
    assert_eq!(
        trunk,
        [
            ("lumbar", Axis::Z),
            ("lumbar", Axis::X),
            ("lumbar", Axis::X),
            ("thorax", Axis::Y)
        ]
    );
    assert_eq!(s.spec.name, r#"a "Y" b"#);
}

/// Writes `patch` (a `ScenarioPatch`; `BASE` stands for the absolute path of
/// scenarios/baseline.ron) as p.ron into a fresh temporary folder, with the baseline's best.par
/// beside it as start.par, and loads it.
fn load_patch(name: &str, patch: &str) -> Result<Scenario, sts_opt::scenario::ScenarioError> {
    load_patch_with(name, patch, &[])
}

/// [`load_patch`] with `key=value` overrides.
fn load_patch_with(
    name: &str,
    patch: &str,
    overrides: &[String],
) -> Result<Scenario, sts_opt::scenario::ScenarioError> {
    let d = tmp(name);
    let base = common::path("scenarios/baseline.ron").display().to_string();
    std::fs::write(d.join("p.ron"), patch.replace("BASE", &base)).unwrap();
    std::fs::copy(
        common::path("results/baseline/best.par"),
        d.join("start.par"),
    )
    .unwrap();
    load_scenario(&d.join("p.ron"), overrides)
}

#[test]
fn a_scenario_patch_sets_by_path_and_name_and_appends_to_lists() {
    let base = load_scenario(&common::path("scenarios/baseline.ron"), &[]).unwrap();
    let s = load_patch(
        "patch",
        r#"ScenarioPatch(
    base: "BASE",
    set: {
        "name": "patched",
        "optimizer.population": 12,
        "optimizer.init_file": "start.par",
        "objective.ranges.ankle_angle.weight": 3.5,
        "controller.muscle_reflexes.0.delay": 0.02,
    },
    append: {
        "controller.vestibular": [
            (target: "soleus_r", dof: "pelvis_tx", delay: 0.05, P0: (0.3, 0.01, -1, 1), KP: (0, 0.1, -5, 5), KV: (0, 0.1, -5, 5)),
        ],
    },
)"#,
    )
    .unwrap_or_else(|e| panic!("{e}"));
    assert_eq!(s.spec.name, "patched");
    assert_eq!(s.spec.optimizer.population, Some(12));
    assert_eq!(s.spec.controller.muscle_reflexes[0].delay, 0.02);
    let weight = |sc: &Scenario| {
        sc.spec
            .objective
            .ranges
            .iter()
            .find(|r| r.name == "ankle_angle")
            .map(|r| r.weight)
    };
    assert_eq!(weight(&s), Some(3.5));
    assert_ne!(weight(&base), Some(3.5));
    // The init file set by the patch is found beside the patch, and all its names match.
    let init = s.spec.optimizer.init_file.clone().unwrap_or_default();
    assert!(
        init.ends_with("start.par") && init.contains("sts-opt-optimise"),
        "{init}"
    );
    assert!(s.init_report.unmatched.is_empty(), "{:?}", s.init_report);
    // The appended reflex adds P0, KP and KV for both phases; the rest comes from the base.
    assert_eq!(
        s.spec.controller.vestibular.len(),
        base.spec.controller.vestibular.len() + 1
    );
    assert_eq!(s.params.len(), base.params.len() + 6);
    assert_eq!(s.spec.model, base.spec.model);
    assert_eq!(s.spec.objective.duration, base.spec.objective.duration);
}

#[test]
fn a_scenario_patch_removes_list_items_by_their_fields() {
    let base = load_scenario(&common::path("scenarios/baseline.ron"), &[]).unwrap();
    let s = load_patch(
        "patch-remove",
        r#"ScenarioPatch(
    base: "BASE",
    remove: {
        "controller.muscle_reflexes": [(target: "tib_ant_r"), (source: "hamstrings_r", delay: 0.02)],
        "controller.vestibular": [(target: "psoas_r", KP: (0.05, 0.01, -10, 10))],
    },
)"#,
    )
    .unwrap_or_else(|e| panic!("{e}"));
    let reflexes = |sc: &Scenario| {
        let r = &sc.spec.controller.muscle_reflexes;
        r.iter()
            .map(|r| (r.target.clone(), r.source.clone(), r.delay))
            .collect::<Vec<_>>()
    };
    let kept: Vec<_> = reflexes(&base)
        .into_iter()
        .filter(|(target, source, _)| {
            target != "tib_ant_r" && source.as_deref() != Some("hamstrings_r")
        })
        .collect();
    assert!(kept.len() + 3 < base.spec.controller.muscle_reflexes.len());
    assert_eq!(reflexes(&s), kept, "the others stay, in their order");
    assert_eq!(
        s.spec.controller.vestibular.len(),
        base.spec.controller.vestibular.len() - 1
    );
    assert!(
        s.spec
            .controller
            .vestibular
            .iter()
            .all(|v| v.target != "psoas_r")
    );
    let none = load_patch(
        "patch-remove-none",
        "ScenarioPatch(\n    base: \"BASE\",\n    remove: {\n        \"controller.vestibular\": [(target: \"soleus_r\", delay: 0.5)],\n    },\n)",
    )
    .unwrap_err();
    assert!(
        none.message.contains("no item matches") && none.line == 4,
        "{none}"
    );
    // Step 6 is written as a patch on step 5 that removes the reflexes of the muscles its model
    // lacks; it resolves to the complete file it replaced (commit 57238e8): the hash of that
    // file's resolved text, with the absolute paths made relative to the repository.
    let step6 = load_scenario(
        &common::path("scenarios/continuation/6_muscles_removed.ron"),
        &[],
    )
    .unwrap();
    let root = common::path("").display().to_string();
    let relative = step6.resolved_text().replace(&root, "ROOT/");
    assert_eq!(fnv1a(relative.as_bytes()), 0xada9_57b2_8d9f_91c5);
}

#[test]
fn every_committed_scenario_loads() {
    // The continuation writes each step as a patch on the step before, so its chains are deep
    // (step 55 stacks on 33 bases); every step must still load, model and init file included.
    let mut files = Vec::new();
    for dir in ["scenarios", "scenarios/continuation"] {
        for entry in std::fs::read_dir(common::path(dir)).unwrap() {
            let path = entry.unwrap().path();
            if path.extension().is_some_and(|e| e == "ron") {
                files.push(path);
            }
        }
    }
    assert!(files.len() > 50, "{}", files.len());
    for f in &files {
        if let Err(e) = load_scenario(f, &[]) {
            panic!("{}: {e}", f.display());
        }
    }
}

#[test]
fn bad_scenario_patches_are_located_errors() {
    let unknown = load_patch(
        "patch-unknown",
        "ScenarioPatch(\n    base: \"BASE\",\n    set: {\n        \"optimizer.populaton\": 12,\n    },\n)",
    )
    .unwrap_err();
    assert!(
        unknown.message.contains("unknown field `populaton`") && unknown.line == 4,
        "{unknown}"
    );
    let no_item = load_patch(
        "patch-item",
        r#"ScenarioPatch(base: "BASE", set: { "objective.ranges.ankle.weight": 1 })"#,
    )
    .unwrap_err();
    assert!(
        no_item.message.contains("no item named `ankle`"),
        "{no_item}"
    );
    let not_list = load_patch(
        "patch-list",
        r#"ScenarioPatch(base: "BASE", append: { "objective.task": [1] })"#,
    )
    .unwrap_err();
    assert!(not_list.message.contains("not a list"), "{not_list}");
    let d = tmp("patch-cycle");
    std::fs::write(d.join("a.ron"), r#"ScenarioPatch(base: "b.ron")"#).unwrap();
    std::fs::write(d.join("b.ron"), r#"ScenarioPatch(base: "a.ron")"#).unwrap();
    let cycle = load_scenario(&d.join("a.ron"), &[]).unwrap_err();
    assert!(cycle.message.contains("cycle"), "{cycle}");
    // A missing init file is named once, even from a scenario given by a relative path (tests
    // run in the package folder).
    let rel = Path::new("target").join(format!("sts-opt-no-init-{}", std::process::id()));
    std::fs::create_dir_all(&rel).unwrap();
    let base = common::path("scenarios/baseline.ron").display().to_string();
    std::fs::write(
        rel.join("p.ron"),
        format!(
            r#"ScenarioPatch(base: {base:?}, set: {{ "optimizer.init_file": "missing.par" }})"#
        ),
    )
    .unwrap();
    let no_init = load_scenario(&rel.join("p.ron"), &[]).unwrap_err();
    let name = rel.file_name().unwrap().to_str().unwrap();
    assert_eq!(
        no_init.message.matches(name).count(),
        1,
        "the missing init file's path, once: {no_init}"
    );
    assert!(no_init.message.contains("missing.par"), "{no_init}");
    std::fs::remove_dir_all(&rel).unwrap();
    let missing = load_patch("patch-missing", r#"ScenarioPatch(base: "nowhere.ron")"#).unwrap_err();
    assert!(
        missing.message.contains("cannot read base scenario")
            && missing.to_string().contains("p.ron:1:"),
        "{missing}"
    );
}

#[test]
fn a_file_that_cannot_be_loaded_is_located_where_the_scenario_names_it() {
    let located = |name: &str, setting: &str| {
        let patch = format!("ScenarioPatch(\n    base: \"BASE\",\n    set: {{ {setting} }},\n)");
        let e = load_patch(name, &patch).unwrap_err();
        (e.line, e.column, e.message)
    };
    let (line, column, message) = located("missing-model", r#""model": "models/nowhere.ron""#);
    assert_eq!((line, column), (3, 22), "{message}");
    assert!(message.contains("model `") && message.contains("cannot read model file"));
    let (line, column, message) =
        located("missing-also", r#""also_scored_on": ["../x/nowhere.ron"]"#);
    assert_eq!((line, column), (3, 32), "{message}");
    assert!(message.contains("also_scored_on model"), "{message}");
    let (line, column, message) =
        located("missing-init", r#""optimizer.init_file": "nowhere.par""#);
    assert_eq!((line, column), (3, 36), "{message}");
    assert!(message.contains("init_file"), "{message}");
}

/// Controller output for a synthetic state history in which `set` changes the state at `t_step`.
fn response(
    layout: &ControllerLayout,
    x: &[f64],
    t_step: f64,
    set: impl Fn(&mut SimState),
) -> Vec<(f64, f64)> {
    let m = common::model("scenarios/models/baseline.ron");
    let mut c = layout.bind(&m, x);
    let mut state = SimState::new(&m);
    for out in &mut state.muscles {
        out.fibre_length = 0.1;
    }
    let mut e = vec![0.0; m.muscles.len()];
    let mut t = vec![0.0; m.actuators.len()];
    let mut out = Vec::new();
    for k in 0..(0.2 / m.time_step).round() as usize {
        state.time = k as f64 * m.time_step;
        if state.time >= t_step - 1e-12 {
            set(&mut state);
        }
        c.control(&state, &mut e, &mut t);
        out.push((state.time, e[0]));
    }
    out
}

/// The output at time `t` (s).
fn at(r: &[(f64, f64)], t: f64) -> f64 {
    r.iter()
        .min_by(|a, b| (a.0 - t).abs().total_cmp(&(b.0 - t).abs()))
        .unwrap()
        .1
}

fn first_change(r: &[(f64, f64)]) -> f64 {
    r.iter()
        .find(|(_, v)| (v - r[0].1).abs() > 1e-12)
        .map(|&(t, _)| t)
        .expect("output changed")
}

/// A two-phase controller of `n` muscles with one vestibular reflex on muscle 0 sensing
/// `source` after `delay` s; parameters x = [transition, KP, P0, KV, ...].
fn one_vestibular_reflex(n: usize, source: VestibularSource, delay: f64) -> ControllerLayout {
    ControllerLayout {
        transition: 0,
        standing_transition: None,
        length_offset: 1.0,
        c0: vec![[None; 3]; n],
        muscle_reflexes: vec![],
        vestibular: vec![VestibularLayout {
            target: 0,
            source,
            delay,
            p0: [Some(2), Some(2), None],
            kp: [Some(1), Some(1), None],
            kv: [Some(3), Some(3), None],
        }],
        trunk: vec![],
    }
}

#[test]
fn a_sensor_step_reaches_the_output_exactly_after_its_delay() {
    let m = common::model("scenarios/models/baseline.ron");
    let n = m.muscles.len();
    let tilt = m.dof_index("pelvis_tilt").unwrap();
    // x: [transition, KP, P0, KV, KF]
    let x = [10.0, 1.0, 0.0, 0.0, 2.0];
    let vest = one_vestibular_reflex(n, VestibularSource::Dof(tilt), 0.045);
    let r = response(&vest, &x, 0.050, |s| s.q[tilt] = 0.3);
    assert!(
        (first_change(&r) - 0.095).abs() < 1e-9,
        "vestibular step seen at {}",
        first_change(&r)
    );
    assert!(
        (at(&r, 0.15) + 0.3).abs() < 1e-12,
        "u = KP·(P0 − q) = −0.3, got {}",
        at(&r, 0.15)
    );
    let force = ControllerLayout {
        vestibular: vec![],
        muscle_reflexes: vec![MuscleReflexLayout {
            target: 0,
            source: 5,
            delay: 0.020,
            kl: [None; 3],
            kv: [None; 3],
            kf: [Some(4), Some(4), None],
        }],
        ..vest.clone()
    };
    let max_force = m.muscles[5].max_isometric_force;
    let r = response(&force, &x, 0.030, |s| s.muscles[5].force = 0.5 * max_force);
    assert!(
        (first_change(&r) - 0.050).abs() < 1e-9,
        "force step seen at {}",
        first_change(&r)
    );
    assert!(
        (at(&r, 0.1) - 1.0).abs() < 1e-12,
        "u = KF·F = 2·0.5, got {}",
        at(&r, 0.1)
    );
}

#[test]
fn a_vestibular_reflex_may_sense_the_com_over_the_feet() {
    let s = load_scenario(
        &common::path("scenarios/baseline.ron"),
        &["controller.vestibular.0.dof=\"com_feet_z\"".to_string()],
    )
    .unwrap_or_else(|e| panic!("{e}"));
    assert_eq!(s.spec.controller.vestibular[0].target, "psoas_r");
    assert!(
        s.params.index("phase1.psoas-com_feet_z.KP").is_some(),
        "named after the sensed quantity (symmetric: no side)"
    );
    assert!(matches!(
        s.layout.vestibular[0].source,
        VestibularSource::ComOverFeet { axis: 2, .. }
    ));
    let e = load_scenario(
        &common::path("scenarios/baseline.ron"),
        &["controller.vestibular.0.dof=\"com_feet_y\"".to_string()],
    )
    .unwrap_err()
    .to_string();
    assert!(
        e.contains("unknown DoF `com_feet_y`") && e.contains("com_feet_z"),
        "{e}"
    );
}

/// The centre-of-mass sensor reads the COM minus the calcanei's midpoint along its axis, and its
/// rate the same difference of velocities, after the reflex's delay.
#[test]
fn the_com_over_feet_sensor_reads_the_com_against_the_feet_midpoint() {
    let m = common::model("scenarios/models/baseline.ron");
    let n = m.muscles.len();
    let feet = [
        m.body_index("calcn_r").unwrap(),
        m.body_index("calcn_l").unwrap(),
    ];
    // x: [transition, KP, P0, KV]
    let x = [10.0, 2.0, 0.01, 0.5];
    let layout = one_vestibular_reflex(n, VestibularSource::ComOverFeet { axis: 2, feet }, 0.04);
    let r = response(&layout, &x, 0.05, |s| {
        s.com = nalgebra::Vector3::new(0.5, 0.9, 0.3);
        s.com_velocity = nalgebra::Vector3::new(1.0, 1.0, 0.2);
        s.body_poses[feet[0]].translation.vector.z = 0.2;
        s.body_poses[feet[1]].translation.vector.z = -0.1;
        s.body_poses[feet[1]].translation.vector.x = 7.0;
        s.body_linvel[feet[0]].z = 0.1;
        s.body_linvel[feet[1]].z = 0.1;
    });
    // Before the step: COM and feet at 0, u = KP·P0 = 0.02.
    assert!((at(&r, 0.05) - 0.02).abs() < 1e-12, "{}", at(&r, 0.05));
    assert!(
        (first_change(&r) - 0.09).abs() < 1e-9,
        "seen at {}",
        first_change(&r)
    );
    // After: z = 0.3 − (0.2 − 0.1)/2 = 0.25, ż = 0.2 − 0.1 = 0.1 (x is not read);
    // u = 2·(0.01 − 0.25) − 0.5·0.1 = −0.53.
    assert!((at(&r, 0.15) + 0.53).abs() < 1e-12, "{}", at(&r, 0.15));
}

#[test]
fn the_phase_switches_at_the_transition_times() {
    let m = common::model("scenarios/models/baseline.ron");
    let mut c0 = vec![[None; 3]; m.muscles.len()];
    c0[0] = [Some(1), Some(2), Some(4)];
    let two = ControllerLayout {
        transition: 0,
        standing_transition: None,
        length_offset: 1.0,
        c0,
        muscle_reflexes: vec![],
        vestibular: vec![],
        trunk: vec![],
    };
    // x: [transition, phase-1 C0, phase-2 C0, standing transition, phase-3 C0]
    let x = [0.1, 0.2, 0.7, 0.15, 0.4];
    let r = response(&two, &x, 1.0, |_| ());
    assert_eq!(at(&r, 0.0995), 0.2);
    assert_eq!(at(&r, 0.1), 0.7, "phase 2 from t = transition");
    assert_eq!(
        at(&r, 0.19),
        0.7,
        "no phase 3 without a standing transition"
    );
    let three = ControllerLayout {
        standing_transition: Some(3),
        ..two
    };
    let r = response(&three, &x, 1.0, |_| ());
    assert_eq!(at(&r, 0.0995), 0.2);
    assert_eq!(at(&r, 0.1495), 0.7);
    assert_eq!(at(&r, 0.15), 0.4, "phase 3 from t = standing transition");
}

#[test]
fn a_standing_phase_starts_as_a_copy_of_phase_2() {
    let short = ["objective.duration=1.2".to_string()];
    let two = load_scenario(&common::path("scenarios/baseline.ron"), &short).unwrap();
    let three = load_patch_with(
        "standing",
        r#"ScenarioPatch(
    base: "BASE",
    set: {
        "controller.standing_transition": (0.9, 0.05, 0.5, 3),
        "optimizer.init_file": "start.par",
        "optimizer.init_use_values": true,
    },
)"#,
        &short,
    )
    .unwrap_or_else(|e| panic!("{e}"));
    let count = |s: &Scenario, prefix: &str| {
        s.params
            .params
            .iter()
            .filter(|p| p.name.starts_with(prefix))
            .count()
    };
    let phase2 = count(&two, "phase2.");
    assert_eq!(count(&three, "phase3."), phase2);
    assert_eq!(three.params.len(), two.params.len() + phase2 + 1);
    for p in three
        .params
        .params
        .iter()
        .filter(|p| p.name.starts_with("phase3."))
    {
        let twin = three
            .params
            .index(&p.name.replacen("phase3.", "phase2.", 1));
        let twin = &three.params.params[twin.expect("phase-2 twin")];
        assert_eq!((p.mean, p.std), (twin.mean, twin.std), "{}", p.name);
    }
    // The baseline's best, run by both controllers: phase 3 from 0.9 s with phase 2's gains
    // behaves exactly as phase 2 does.
    let par = ParFile::parse(
        &std::fs::read_to_string(common::path("results/baseline/best.par")).unwrap(),
        "best.par",
    )
    .unwrap();
    let (x2, _) = two.params.values_from(&par);
    let x3 = three.params.means();
    let s2 = Evaluator::new(two).evaluate(&x2);
    let st = three.params.index("standing_transition").unwrap();
    let c0 = three.params.index("phase3.vasti.C0").unwrap();
    let ev = Evaluator::new(three);
    let s3 = ev.evaluate(&x3);
    assert_eq!(s2.total.to_bits(), s3.total.to_bits());
    // A changed phase-3 gain changes the result, unless phase 3 starts after the end.
    let mut x = x3.clone();
    x[c0] += 0.3;
    assert_ne!(ev.evaluate(&x).total, s2.total);
    x[st] = 3.0;
    assert_eq!(ev.evaluate(&x).total.to_bits(), s2.total.to_bits());
}

fn objective() -> ObjectiveSpec {
    let s = load_scenario(&common::path("scenarios/baseline.ron"), &[]).unwrap();
    let mut o = s.spec.objective.clone();
    o.duration = 2.0;
    o
}

fn term(score: &sts_opt::objective::Score, name: &str) -> f64 {
    score.terms.iter().find(|t| t.name == name).unwrap().value
}

/// The objective's range term called `name`, to edit.
fn range_mut<'a>(o: &'a mut ObjectiveSpec, name: &str) -> &'a mut sts_opt::objective::RangeSpec {
    o.ranges.iter_mut().find(|r| r.name == name).unwrap()
}

#[test]
fn objective_terms_on_synthetic_trajectories() {
    let m = common::model("scenarios/models/baseline.ron");
    let o = objective();
    let mut measures = Measures::new(&o, &m).unwrap();
    let ty = m.dof_index("pelvis_ty").unwrap();
    let knee = m.dof_index("knee_angle_r").unwrap();
    let knee_l = m.dof_index("knee_angle_l").unwrap();
    let hip_add = m.dof_index("hip_adduction_l").unwrap();
    let mut s = SimState::new(&m);
    for out in &mut s.muscles {
        out.activation = 0.5;
        out.excitation = 0.5;
        out.fibre_length = 0.0;
    }
    s.actuator_torques[0] = 10.0;
    for k in 1..=2000 {
        s.time = k as f64 * 1e-3;
        s.q[ty] = 0.78; // 0.10 m below the 0.88 m target
        s.q[knee] = -2f64.to_radians(); // 3° past the −5° limit
        s.q[knee_l] = -10f64.to_radians(); // inside
        s.q[hip_add] = 20f64.to_radians(); // 5° past 15°
        s.com.y = 1.0;
        measures.update(&m, &s, 1e-3);
    }
    let score = measures.finish(sts_opt::objective::End::Complete);
    // Task: absolute penalty 1 per m below 0.88 m, from 1.5 s on.
    assert!(
        (term(&score, "task") - 0.10).abs() < 1e-9,
        "{}",
        term(&score, "task")
    );
    assert!((term(&score, "knee_overextension") - 3.0).abs() < 1e-6);
    // Squared penalty 0.01 per deg².
    assert!((term(&score, "hip_adduction") - 0.25).abs() < 1e-6);
    assert!((term(&score, "cubed_activation") - 0.125).abs() < 1e-12);
    assert!((term(&score, "trunk_torque") - 100.0).abs() < 1e-9);
    assert_eq!(term(&score, "fall"), 0.0);
    let sum: f64 = score.terms.iter().map(|t| t.weighted).sum();
    assert_eq!(score.total, sum);
    // A fall at 1 s loses half the duration; the task penalty of the fall continues.
    let mut measures = Measures::new(&o, &m).unwrap();
    let mut s = SimState::new(&m);
    s.q[ty] = 0.5;
    for k in 1..=1000 {
        s.time = k as f64 * 1e-3;
        measures.update(&m, &s, 1e-3);
    }
    let fell = measures
        .clone()
        .finish(sts_opt::objective::End::Fell("fell".into()));
    assert!((term(&fell, "fall") - 0.5).abs() < 1e-12);
    assert!(
        (term(&fell, "task") - 0.88).abs() < 1e-9,
        "{}",
        term(&fell, "task")
    );
    // Given up at 1 s with the pelvis at 0.5 m: the window counts at 0.38 m below, and the lost
    // half of the duration pays the fall term as a fall would.
    let gave_up = measures.finish(sts_opt::objective::End::GaveUp("hopeless".into()));
    assert!(
        (term(&gave_up, "task") - 0.38).abs() < 1e-9,
        "{}",
        term(&gave_up, "task")
    );
    assert!((term(&gave_up, "fall") - 0.5).abs() < 1e-12);
}

/// Steps `measures` through `steps` millisecond samples of a state that `pose` sets at each time
/// (s), and returns the first time and reason a give-up rule fired, if one did.
fn first_give_up(
    m: &sts_opt::model::Model,
    measures: &mut Measures,
    s: &mut SimState,
    steps: usize,
    mut pose: impl FnMut(&mut SimState, f64),
) -> Option<(f64, String)> {
    for k in 0..=steps {
        s.time = k as f64 * 1e-3;
        pose(s, s.time);
        measures.update(m, s, 1e-3);
        if let Some(reason) = measures.hopeless(m, s) {
            return Some((s.time, reason));
        }
    }
    None
}

/// The error `Measures::new` gives for `o` with its give-up rules changed by `edit`.
fn give_up_refusal(
    o: &ObjectiveSpec,
    m: &sts_opt::model::Model,
    edit: impl Fn(&mut sts_opt::objective::GiveUpSpec),
) -> String {
    let mut bad = o.clone();
    edit(bad.give_up.as_mut().unwrap());
    Measures::new(&bad, m).err().unwrap().to_string()
}

/// The give-up rules of the baseline scenario with `setting` (an override) applied.
fn give_up_in_scenario(setting: &str) -> sts_opt::objective::GiveUpSpec {
    let s = load_scenario(
        &common::path("scenarios/baseline.ron"),
        &[setting.to_string()],
    )
    .unwrap();
    s.spec.objective.give_up.unwrap()
}

#[test]
fn a_lifted_foot_gives_the_candidate_up_from_its_start_time() {
    use sts_opt::objective::{GiveUpSpec, LiftedSpec};
    let m = common::model("scenarios/models/baseline.ron");
    let mut o = objective();
    o.give_up = Some(GiveUpSpec {
        time: 10.0,
        min: 0.0,
        lifted: vec![LiftedSpec {
            body: "calcn_l".into(),
            height: 0.02,
            slide: None,
            start_time: 0.5,
        }],
        com_sideways: None,
        com_behind: None,
    });
    let foot = m.body_index("calcn_l").unwrap();
    let mut measures = Measures::new(&o, &m).unwrap();
    let mut s = SimState::new(&m);
    let start = s.body_poses[foot].translation.vector;
    // The foot's rise above its first-step height (m) at each time (s): 3 cm before the check
    // starts, 1.5 cm after it, then 2.5 cm from 1.2 s.
    let rise = |t: f64| match t {
        t if t < 0.2 => 0.0,
        t if t < 0.4 => 0.03,
        t if t < 1.2 => 0.015,
        _ => 0.025,
    };
    let (t, reason) = first_give_up(&m, &mut measures, &mut s, 2000, |s, t| {
        s.body_poses[foot].translation.vector = start + nalgebra::Vector3::y() * rise(t);
    })
    .expect("the lifted foot was never given up");
    assert!((t - 1.2).abs() < 1e-9, "given up at {t} s");
    assert!(reason.contains("calcn_l lifted"), "{reason}");
    // A foot moved 5 cm along the ground (3-4-5 split between x and z) from 1 s is not lifted;
    // with a 4 cm slide limit it is given up as slid, and with a 6 cm one it is not.
    let slid = |slide: Option<f64>| {
        let mut o = o.clone();
        o.give_up.as_mut().unwrap().lifted[0].slide = slide;
        let mut measures = Measures::new(&o, &m).unwrap();
        let mut s = SimState::new(&m);
        first_give_up(&m, &mut measures, &mut s, 2000, |s, t| {
            let moved = if t < 1.0 { 0.0 } else { 0.01 };
            s.body_poses[foot].translation.vector =
                start + nalgebra::Vector3::new(3.0 * moved, 0.0, 4.0 * moved);
        })
    };
    assert_eq!(slid(None), None);
    assert_eq!(slid(Some(0.06)), None);
    let (t, reason) = slid(Some(0.04)).expect("the slid foot was never given up");
    assert!((t - 1.0).abs() < 1e-9, "given up at {t} s");
    assert!(reason.contains("calcn_l slid more than 0.04 m"), "{reason}");
    // A body the model lacks and a height or slide that is not above zero are refused, naming
    // them.
    let refused =
        |edit: &dyn Fn(&mut LiftedSpec)| give_up_refusal(&o, &m, |g| edit(&mut g.lifted[0]));
    let e = refused(&|l| l.body = "calcn_x".into());
    assert!(e.contains("calcn_x"), "{e}");
    let e = refused(&|l| l.height = 0.0);
    assert!(e.contains("height 0 m"), "{e}");
    let e = refused(&|l| l.slide = Some(-0.01));
    assert!(e.contains("slide -0.01 m"), "{e}");
    // A scenario writes the rule as a list under `give_up`.
    let lifted = give_up_in_scenario(
        r#"objective.give_up.lifted=[(body: "calcn_l", height: 0.03, slide: 0.05)]"#,
    )
    .lifted;
    let read = (lifted[0].height, lifted[0].slide, lifted[0].start_time);
    assert_eq!(read, (0.03, Some(0.05), 0.0));
}

#[test]
fn a_centre_of_mass_out_of_its_sideways_band_gives_the_candidate_up_from_its_start_time() {
    use sts_opt::objective::{ComSidewaysSpec, GiveUpSpec};
    let m = common::model("scenarios/models/baseline.ron");
    let mut o = objective();
    o.give_up = Some(GiveUpSpec {
        time: 10.0,
        min: 0.0,
        lifted: Vec::new(),
        com_sideways: Some(ComSidewaysSpec {
            bodies: vec!["calcn_r".into(), "calcn_l".into()],
            half_width: 0.05,
            start_time: 1.0,
        }),
        com_behind: None,
    });
    let (right, left) = (
        m.body_index("calcn_r").unwrap(),
        m.body_index("calcn_l").unwrap(),
    );
    let mut s = SimState::new(&m);
    let centre = (s.body_poses[right].translation.z + s.body_poses[left].translation.z) / 2.0;
    // The centre of mass's sideways distance from the feet's starting midpoint (m) at each time
    // (s): 10 cm before the check starts, 3 cm after it, then 6 cm to the prosthetic side from
    // 1.4 s. The feet move with the centre of mass, to show that the band stays where it began.
    let sideways = |t: f64| match t {
        t if t < 0.5 => 0.0,
        t if t < 1.0 => 0.1,
        t if t < 1.4 => 0.03,
        _ => -0.06,
    };
    let (right_z, left_z) = (
        s.body_poses[right].translation.z,
        s.body_poses[left].translation.z,
    );
    let mut measures = Measures::new(&o, &m).unwrap();
    let (t, reason) = first_give_up(&m, &mut measures, &mut s, 2000, |s, t| {
        let d = sideways(t);
        s.com.z = centre + d;
        s.body_poses[right].translation.z = right_z + d;
        s.body_poses[left].translation.z = left_z + d;
    })
    .expect("the centre of mass was never given up");
    assert!((t - 1.4).abs() < 1e-9, "given up at {t} s");
    assert!(
        reason.contains("centre of mass -0.060 m sideways, beyond 0.05 m"),
        "{reason}"
    );
    // Bodies the model lacks, no bodies and a half-width that is not above zero are refused.
    let refused = |edit: &dyn Fn(&mut ComSidewaysSpec)| {
        give_up_refusal(&o, &m, |g| edit(g.com_sideways.as_mut().unwrap()))
    };
    let e = refused(&|c| c.bodies[1] = "calcn_x".into());
    assert!(e.contains("unknown body `calcn_x`"), "{e}");
    let e = refused(&|c| c.bodies.clear());
    assert!(e.contains("no bodies"), "{e}");
    let e = refused(&|c| c.half_width = 0.0);
    assert!(e.contains("half_width 0 m"), "{e}");
    // A scenario writes the band under `give_up`.
    let band = give_up_in_scenario(
        r#"objective.give_up.com_sideways=Some((bodies: ["calcn_r", "calcn_l"], half_width: 0.06, start_time: 1.2))"#,
    )
    .com_sideways
    .unwrap();
    assert_eq!((band.half_width, band.start_time), (0.06, 1.2));
}

#[test]
fn a_centre_of_mass_too_far_behind_the_feet_gives_the_candidate_up_from_its_start_time() {
    use sts_opt::objective::{ComBehindSpec, GiveUpSpec};
    let m = common::model("scenarios/models/baseline.ron");
    let mut o = objective();
    o.give_up = Some(GiveUpSpec {
        time: 10.0,
        min: 0.0,
        lifted: Vec::new(),
        com_sideways: None,
        com_behind: Some(ComBehindSpec {
            bodies: vec!["calcn_r".into(), "calcn_l".into()],
            distance: 0.15,
            start_time: 1.5,
        }),
    });
    let (right, left) = (
        m.body_index("calcn_r").unwrap(),
        m.body_index("calcn_l").unwrap(),
    );
    let mut s = SimState::new(&m);
    let (right_x, left_x) = (
        s.body_poses[right].translation.x,
        s.body_poses[left].translation.x,
    );
    // The centre of mass's distance behind the heels' mean (m) at each time (s): 30 cm before
    // the check starts, 10 cm after it, then 16 cm from 1.8 s. The feet move 5 cm forward from
    // 1.7 s with the centre of mass 10 cm behind their new place, to show that the distance is
    // measured from where they are, not from where they were placed.
    let behind = |t: f64| match t {
        t if t < 1.5 => (0.3, 0.0),
        t if t < 1.7 => (0.1, 0.0),
        t if t < 1.8 => (0.1, 0.05),
        _ => (0.16, 0.05),
    };
    let mut measures = Measures::new(&o, &m).unwrap();
    let (t, reason) = first_give_up(&m, &mut measures, &mut s, 2500, |s, t| {
        let (d, forward) = behind(t);
        s.body_poses[right].translation.x = right_x + forward;
        s.body_poses[left].translation.x = left_x + forward;
        s.com.x = (right_x + left_x) / 2.0 + forward - d;
    })
    .expect("the centre of mass was never given up");
    assert!((t - 1.8).abs() < 1e-9, "given up at {t} s");
    assert!(
        reason.contains("centre of mass 0.160 m behind the feet, beyond 0.15 m"),
        "{reason}"
    );
    let refused = |edit: &dyn Fn(&mut ComBehindSpec)| {
        give_up_refusal(&o, &m, |g| edit(g.com_behind.as_mut().unwrap()))
    };
    let e = refused(&|c| c.bodies[0] = "calcn_x".into());
    assert!(
        e.contains("give_up.com_behind: unknown body `calcn_x`"),
        "{e}"
    );
    let e = refused(&|c| c.bodies.clear());
    assert!(e.contains("give_up.com_behind: no bodies"), "{e}");
    let e = refused(&|c| c.distance = -0.1);
    assert!(e.contains("distance -0.1 m"), "{e}");
    let limit = give_up_in_scenario(
        r#"objective.give_up.com_behind=Some((bodies: ["calcn_r", "calcn_l"], distance: 0.2))"#,
    )
    .com_behind
    .unwrap();
    assert_eq!((limit.distance, limit.start_time), (0.2, 0.0));
}

#[test]
fn a_range_term_with_an_end_time_counts_only_its_window() {
    let m = common::model("scenarios/models/baseline.ron");
    let knee = m.dof_index("knee_angle_r").unwrap();
    let knee_l = m.dof_index("knee_angle_l").unwrap();
    let run = |end_time: Option<f64>| {
        let mut o = objective();
        let r = range_mut(&mut o, "knee_overextension");
        r.start_time = 0.5;
        r.end_time = end_time;
        let mut measures = Measures::new(&o, &m).unwrap();
        let mut s = SimState::new(&m);
        s.q[knee_l] = -10f64.to_radians(); // inside [−180°, −5°]
        let mut bounds = Vec::new();
        for k in 1..=2000 {
            s.time = k as f64 * 1e-3;
            // 7° past the −5° limit before 0.5 s, 3° past until 1 s, 9° past after.
            let past: f64 = if s.time < 0.5 {
                7.0
            } else if s.time <= 1.0 {
                3.0
            } else {
                9.0
            };
            s.q[knee] = (past - 5.0).to_radians();
            measures.update(&m, &s, 1e-3);
            bounds.push(measures.lower_bound());
        }
        (measures.finish(sts_opt::objective::End::Complete), bounds)
    };
    // Window 0.5-1 s: 3° at every sample, whatever comes before and after.
    let (windowed, bounds) = run(Some(1.0));
    let v = term(&windowed, "knee_overextension");
    assert!((v - 3.0).abs() < 1e-6, "{v}");
    assert!(bounds.iter().all(|&b| b <= windowed.total + 1e-12));
    // No end: 0.5-2 s, a third at 3° and two thirds at 9°.
    let (open, _) = run(None);
    let v = term(&open, "knee_overextension");
    assert!((v - 7.0).abs() < 2e-2, "{v}");
    // A scenario names the end as a plain number.
    let s = load_scenario(
        &common::path("scenarios/baseline.ron"),
        &["objective.ranges.knee_overextension.end_time=1.2".to_string()],
    )
    .unwrap();
    let r = s.spec.objective.ranges.iter();
    let ends: Vec<_> = r.map(|r| (r.name.as_str(), r.end_time)).collect();
    assert!(
        ends.contains(&("knee_overextension", Some(1.2))),
        "{ends:?}"
    );
    assert!(ends.contains(&("lumbar_extension", None)), "{ends:?}");
    // A window that ends before it starts is refused, naming the term.
    let mut o = objective();
    let r = range_mut(&mut o, "pelvis_tilt");
    r.start_time = 1.0;
    r.end_time = Some(0.5);
    let e = Measures::new(&o, &m).err().unwrap().to_string();
    assert!(e.contains("pelvis_tilt") && e.contains("end_time"), "{e}");
}

#[test]
fn foot_sliding_counts_only_beyond_its_allowance() {
    let m = common::model("scenarios/models/baseline.ron");
    let mut o = objective();
    o.foot_displacement = vec![sts_opt::objective::FootSpec {
        body: "calcn_r".into(),
        vertical_weight: 1.0,
        horizontal_weight: 1.0,
        horizontal_allowance: 0.01,
    }];
    let mut measures = Measures::new(&o, &m).unwrap();
    let foot = m.body_index("calcn_r").unwrap();
    let mut s = SimState::new(&m);
    let start = s.body_poses[foot].translation.vector;
    // The foot slides sideways at 1 cm/s (3-4-5 split between x and z) for 2 s: it passes the
    // 1 cm allowance at 1 s, so ∫(0.01 t − 0.01) dt over [1, 2] s = 0.005 m·s, / 2 s = 2.5 mm.
    for k in 0..=2000 {
        let t = k as f64 * 1e-3;
        s.time = t;
        s.body_poses[foot].translation.vector =
            start + nalgebra::Vector3::new(0.006 * t, 0.0, 0.008 * t);
        measures.update(&m, &s, 1e-3);
    }
    let score = measures.finish(sts_opt::objective::End::Complete);
    let sliding = term(&score, "foot_horizontal_calcn_r");
    assert!((sliding - 0.0025).abs() < 1e-5, "{sliding}");
    assert_eq!(term(&score, "foot_vertical_calcn_r"), 0.0);
}

#[test]
fn the_seat_load_term_is_the_mean_load_left_on_the_chair() {
    let m = common::model("scenarios/models/baseline.ron");
    let mut o = objective();
    o.seat_load = Some(sts_opt::objective::SeatLoadSpec {
        group: "seat".into(),
        start_time: 0.5,
        weight: 1.0,
    });
    let seat = m.contact_group_index("seat").unwrap();
    let run = |until: f64| {
        let mut measures = Measures::new(&o, &m).unwrap();
        let mut s = SimState::new(&m);
        for k in 1..=(until * 1000.0).round() as usize {
            s.time = k as f64 * 1e-3;
            // Half the body weight on the seat until 1 s, then none.
            s.contacts[seat].force.y = if s.time <= 1.0 { 0.5 * m.weight() } else { 0.0 };
            measures.update(&m, &s, 1e-3);
        }
        measures
    };
    // Window 0.5-2 s: 0.5 BW for 0.5 s of 1.5 s.
    let complete = run(2.0).finish(sts_opt::objective::End::Complete);
    let v = term(&complete, "seat_load");
    assert!((v - 0.5 * 0.5 / 1.5).abs() < 2e-3, "{v}");
    // Given up at 1 s while still half on the seat: the rest counts at that load.
    let gave_up = run(1.0).finish(sts_opt::objective::End::GaveUp("hopeless".into()));
    let v = term(&gave_up, "seat_load");
    assert!((v - 0.5).abs() < 2e-3, "{v}");
    assert!(
        sts_opt::objective::Measures::new(
            &sts_opt::objective::ObjectiveSpec {
                seat_load: Some(sts_opt::objective::SeatLoadSpec {
                    group: "sofa".into(),
                    start_time: 0.0,
                    weight: 1.0
                }),
                ..o.clone()
            },
            &m
        )
        .is_err()
    );
}

/// A centre-of-mass-over-feet term: the centre of mass kept 0-0.15 m ahead of the mean of both
/// calcanei from `start_time` s.
fn com_over_feet(start_time: f64, end_time: Option<f64>) -> ComOverFeetSpec {
    ComOverFeetSpec {
        name: "com_over_feet".into(),
        bodies: vec!["calcn_r".into(), "calcn_l".into()],
        min: 0.0,
        max: 0.15,
        lateral: None,
        weight: 100.0,
        reference_at_start: false,
        start_time,
        end_time,
    }
}

#[test]
fn the_com_over_feet_term_charges_the_distance_outside_its_band() {
    let m = common::model("scenarios/models/baseline.ron");
    let body = |b: &str| m.body_index(b).unwrap();
    let (right, left) = (body("calcn_r"), body("calcn_l"));
    // Feet at x = 0.30 and 0.40 (reference 0.35); the centre of mass at 0.25 (0.10 behind the
    // band) until 1 s, at 0.40 (inside) to 1.5 s, then at 0.60 (0.10 ahead of it). `end` stops
    // the simulation early (a fall) after that many seconds.
    let run = |term: ComOverFeetSpec, end: f64| {
        let mut o = objective();
        o.com_over_feet = vec![term];
        let mut measures = Measures::new(&o, &m).unwrap();
        let mut s = SimState::new(&m);
        s.body_poses[right].translation.x = 0.30;
        s.body_poses[left].translation.x = 0.40;
        let mut bounds = Vec::new();
        for k in 1..=(end * 1000.0).round() as usize {
            s.time = k as f64 * 1e-3;
            s.com.x = if s.time <= 1.0 {
                0.25
            } else if s.time <= 1.5 {
                0.40
            } else {
                0.60
            };
            measures.update(&m, &s, 1e-3);
            bounds.push(measures.lower_bound());
        }
        let finished = if end < 2.0 {
            sts_opt::objective::End::Fell("test".into())
        } else {
            sts_opt::objective::End::Complete
        };
        let score = measures.finish(finished);
        assert!(bounds.iter().all(|&b| b <= score.total + 1e-12));
        score
    };
    // 0.5-1 s: 0.10 m behind the band at every sample.
    let v = term(&run(com_over_feet(0.5, Some(1.0)), 2.0), "com_over_feet");
    assert!((v - 0.10).abs() < 1e-3, "{v}");
    // 0-2 s: 0.10 m for half of the time, 0 for a quarter, 0.10 m ahead for a quarter.
    let score = run(com_over_feet(0.0, None), 2.0);
    let v = term(&score, "com_over_feet");
    assert!((v - 0.075).abs() < 1e-3, "{v}");
    let weighted = score.terms.iter().find(|t| t.name == "com_over_feet");
    assert!((weighted.unwrap().weighted - 7.5).abs() < 0.1);
    // Ended at 1.2 s, inside the band: the rest of a 1.1-2 s window counts at the last sample, 0.
    let v = term(&run(com_over_feet(1.1, None), 1.2), "com_over_feet");
    assert!(v.abs() < 1e-12, "{v}");
    // Ended at 0.8 s, before its 1-2 s window, behind the band: the whole window counts at 0.10.
    let v = term(&run(com_over_feet(1.0, None), 0.8), "com_over_feet");
    assert!((v - 0.10).abs() < 1e-9, "{v}");
    // With a sideways band of ±0.05 m about the feet's mean z (0) and the centre of mass 0.08 m
    // to the side: 0.03 m more at every sample. `left_z` is where the prosthetic foot is moved
    // (lifted and swung) after the first step.
    let mut sideways = com_over_feet(0.5, Some(1.0));
    sideways.lateral = Some(0.05);
    let run_sideways = |reference_at_start: bool, left_z: f64| {
        let mut spec = sideways.clone();
        spec.reference_at_start = reference_at_start;
        let mut o = objective();
        o.com_over_feet = vec![spec];
        let mut measures = Measures::new(&o, &m).unwrap();
        let mut s = SimState::new(&m);
        s.body_poses[right].translation.x = 0.30;
        s.body_poses[left].translation.x = 0.40;
        s.body_poses[right].translation.z = 0.1;
        s.body_poses[left].translation.z = -0.1;
        for k in 1..=1000 {
            s.time = k as f64 * 1e-3;
            s.com.x = 0.25;
            s.com.z = 0.08;
            measures.update(&m, &s, 1e-3);
            s.body_poses[left].translation.z = left_z;
        }
        term(
            &measures.finish(sts_opt::objective::End::Complete),
            "com_over_feet",
        )
    };
    let v = run_sideways(false, -0.1);
    assert!((v - 0.13).abs() < 1e-3, "{v}");
    // The prosthetic foot moved 0.16 m sideways after the first step: followed, the feet's mean
    // z moves to the centre of mass's (0.08 m) and the sideways excess goes from 0.03 to 0;
    // measured from the start it stays.
    let (followed, fixed) = (run_sideways(false, 0.06), run_sideways(true, 0.06));
    assert!((followed - 0.10).abs() < 1e-3, "{followed}");
    assert!((fixed - 0.13).abs() < 1e-3, "{fixed}");
    // Bad terms are refused with their name: an unknown body, no bodies, min above max, a
    // negative sideways band, an end before the start.
    let mut o = objective();
    let mut bad = com_over_feet(0.0, None);
    bad.bodies.push("hand".into());
    o.com_over_feet = vec![bad];
    let e = Measures::new(&o, &m).err().unwrap().to_string();
    assert!(
        e.contains("com_over_feet") && e.contains("unknown body `hand`"),
        "{e}"
    );
    let mut bad = com_over_feet(0.0, None);
    bad.bodies.clear();
    o.com_over_feet = vec![bad];
    let e = Measures::new(&o, &m).err().unwrap().to_string();
    assert!(e.contains("no bodies"), "{e}");
    let mut bad = com_over_feet(0.0, None);
    bad.min = 0.2;
    o.com_over_feet = vec![bad];
    let e = Measures::new(&o, &m).err().unwrap().to_string();
    assert!(e.contains("min 0.2 > max 0.15"), "{e}");
    sideways.lateral = Some(-0.01);
    o.com_over_feet = vec![sideways];
    let e = Measures::new(&o, &m).err().unwrap().to_string();
    assert!(e.contains("lateral half-width -0.01 is negative"), "{e}");
    o.com_over_feet = vec![com_over_feet(1.0, Some(0.5))];
    let e = Measures::new(&o, &m).err().unwrap().to_string();
    assert!(e.contains("com_over_feet") && e.contains("end_time"), "{e}");
}

/// A load-share term on the left foot's share of both feet's load, 0.5 allowed, from `start` s.
fn prosthetic_share(start_time: f64, end_time: Option<f64>) -> LoadShareSpec {
    LoadShareSpec {
        name: "prosthetic_share".into(),
        group: "foot_l".into(),
        of: vec!["foot_l".into(), "foot_r".into()],
        max: 0.5,
        weight: 10.0,
        min_load: 0.5,
        start_time,
        end_time,
    }
}

#[test]
fn the_load_share_term_charges_the_share_above_its_maximum() {
    let m = common::model("scenarios/models/baseline.ron");
    let group = |g: &str| m.contact_group_index(g).unwrap();
    let (left, right) = (group("foot_l"), group("foot_r"));
    let run_with = |share: LoadShareSpec, chair: bool| {
        let mut o = objective();
        o.load_share = vec![share];
        let mut measures = Measures::new(&o, &m).unwrap();
        let mut s = SimState::new(&m);
        let mut bounds = Vec::new();
        for k in 1..=2000 {
            s.time = k as f64 * 1e-3;
            // The left foot carries 80 % of the feet's load until 1 s, then 40 %, then 90 % of
            // only 0.3 body weight in all from 1.5 s (a fall); the right foot the rest.
            let l = if s.time <= 1.0 {
                0.8
            } else if s.time <= 1.5 {
                0.4
            } else {
                0.9
            };
            let w = m.weight();
            let whole = if s.time <= 1.5 { w } else { 0.3 * w };
            s.contacts[left].force.y = l * whole;
            s.contacts[right].force.y = (1.0 - l) * whole;
            if chair {
                s.contacts[left].chair_force.y = s.contacts[left].force.y;
            }
            measures.update(&m, &s, 1e-3);
            bounds.push(measures.lower_bound());
        }
        let score = measures.finish(sts_opt::objective::End::Complete);
        assert!(bounds.iter().all(|&b| b <= score.total + 1e-12));
        score
    };
    let run = |share: LoadShareSpec| run_with(share, false);
    // 0.5-1 s: 0.8 of the load, 0.3 above the maximum, at every sample.
    let v = term(&run(prosthetic_share(0.5, Some(1.0))), "prosthetic_share");
    assert!((v - 0.3).abs() < 1e-9, "{v}");
    // The same force applied by the chair is no ground load: the left foot's share is 0.
    let v = term(
        &run_with(prosthetic_share(0.5, Some(1.0)), true),
        "prosthetic_share",
    );
    assert_eq!(v, 0.0);
    // 0-2 s: 0.3 for the first half, under the maximum to 1.5 s, and the light samples after
    // count 0.
    let score = run(prosthetic_share(0.0, None));
    let v = term(&score, "prosthetic_share");
    assert!((v - 0.15).abs() < 1e-3, "{v}");
    let weighted = score.terms.iter().find(|t| t.name == "prosthetic_share");
    assert!((weighted.unwrap().weighted - 1.5).abs() < 1e-2);
    // Bad terms are refused with their name: a group outside its whole, an unknown group, an
    // end before the start.
    let mut o = objective();
    let mut bad = prosthetic_share(0.0, None);
    bad.of = vec!["foot_r".into()];
    o.load_share = vec![bad];
    let e = Measures::new(&o, &m).err().unwrap().to_string();
    assert!(
        e.contains("prosthetic_share") && e.contains("does not include"),
        "{e}"
    );
    let mut bad = prosthetic_share(0.0, None);
    bad.of.push("hand".into());
    o.load_share = vec![bad];
    let e = Measures::new(&o, &m).err().unwrap().to_string();
    assert!(e.contains("unknown contact group `hand`"), "{e}");
    o.load_share = vec![prosthetic_share(1.0, Some(0.5))];
    let e = Measures::new(&o, &m).err().unwrap().to_string();
    assert!(
        e.contains("prosthetic_share") && e.contains("end_time"),
        "{e}"
    );
}

#[test]
fn basal_metabolic_rate_at_rest() {
    let m = common::model("scenarios/models/baseline.ron");
    let s = SimState::new(&m);
    let mass: Vec<f64> = vec![0.0; m.muscles.len()];
    let e = sts_opt::objective::metabolic_rate(&m, &s, &mass, 0.5, m.total_mass());
    assert!((e - 1.51 * m.total_mass()).abs() < 1e-9);
}

fn run_to_end(s: Scenario, root: &Path, name: &str, interrupt_first: bool) -> PathBuf {
    let (dir, _lock) = create_run_dir(&s, root, name).unwrap();
    let mut cp = initial_checkpoint(&s);
    let ev = Evaluator::new(s);
    let flag = Arc::new(AtomicBool::new(interrupt_first));
    let outcome = drive(&mut cp, &ev, &dir, Reporter::Json, &flag).unwrap();
    if interrupt_first {
        assert_eq!(outcome, Outcome::Interrupted);
        let s = load_scenario(&dir.join("scenario.ron"), &[]).unwrap();
        let mut cp = read_checkpoint(&dir).unwrap();
        assert_eq!(
            cp.scenario_hash, s.hash,
            "the recorded scenario reloads to the same hash"
        );
        assert_eq!(
            read_checkpoint_of(&dir, &s, "").unwrap().history,
            cp.history
        );
        let changed = load_scenario(
            &dir.join("scenario.ron"),
            &["objective.duration=0.3".into()],
        )
        .unwrap();
        let refused = read_checkpoint_of(&dir, &changed, "start it anew")
            .unwrap_err()
            .to_string();
        assert!(
            refused.contains("the checkpoint is of another scenario")
                && refused.ends_with("; start it anew"),
            "{refused}"
        );
        let ev = Evaluator::new(s);
        let flag = Arc::new(AtomicBool::new(false));
        assert_eq!(
            drive(&mut cp, &ev, &dir, Reporter::Json, &flag).unwrap(),
            Outcome::Finished
        );
    } else {
        assert_eq!(outcome, Outcome::Finished);
    }
    dir
}

#[test]
fn an_interrupted_and_resumed_run_equals_an_uninterrupted_one() {
    let root = tmp("resume");
    let a = run_to_end(
        quick("scenarios/baseline.ron", &["optimizer.rounds=2"]),
        &root,
        "straight",
        false,
    );
    let b = run_to_end(
        quick("scenarios/baseline.ron", &["optimizer.rounds=2"]),
        &root,
        "resumed",
        true,
    );
    let (ha, hb) = (
        common::history_without_rates(&a),
        common::history_without_rates(&b),
    );
    assert_eq!(
        ha.len(),
        1 + 2 * 2 * 4,
        "header + rounds × batch × generations"
    );
    assert_eq!(ha, hb);
    let par = |d: &Path| std::fs::read_to_string(d.join("best.par")).unwrap();
    assert_eq!(par(&a), par(&b));
}

#[test]
fn results_do_not_depend_on_the_thread_count() {
    let root = tmp("threads");
    let a = run_to_end(
        quick(
            "scenarios/prosthesis.ron",
            &["optimizer.threads=1", "optimizer.generations=2"],
        ),
        &root,
        "one",
        false,
    );
    let b = run_to_end(
        quick(
            "scenarios/prosthesis.ron",
            &["optimizer.threads=2", "optimizer.generations=2"],
        ),
        &root,
        "two",
        false,
    );
    assert_eq!(
        common::history_without_rates(&a),
        common::history_without_rates(&b)
    );
}

#[test]
fn eval_reproduces_the_best_score_exactly() {
    let root = tmp("eval");
    let s = quick("scenarios/prosthesis.ron", &["optimizer.generations=2"]);
    let dir = run_to_end(s, &root, "r", false);
    let cp = read_checkpoint(&dir).unwrap();
    let best = cp.best.unwrap();
    let s = load_scenario(&dir.join("scenario.ron"), &[]).unwrap();
    let par = ParFile::parse(
        &std::fs::read_to_string(dir.join("best.par")).unwrap(),
        "best.par",
    )
    .unwrap();
    let (x, missing) = s.params.values_from(&par);
    assert!(missing.is_empty(), "{missing:?}");
    let score = Evaluator::new(s).evaluate(&x);
    assert_eq!(score.total.to_bits(), best.score.total.to_bits());
    assert_eq!(score, best.score);
}

#[test]
fn corrupted_checkpoints_and_unwritable_folders_give_clear_errors() {
    let root = tmp("corrupt");
    let dir = run_to_end(
        quick(
            "scenarios/baseline.ron",
            &["optimizer.generations=1", "optimizer.batch=1"],
        ),
        &root,
        "r",
        false,
    );
    let path = dir.join("checkpoint.json");
    let text = std::fs::read_to_string(&path).unwrap();
    std::fs::write(&path, &text[..text.len() / 2]).unwrap();
    let e = read_checkpoint(&dir).unwrap_err();
    assert!(matches!(e, RunError::Corrupt { .. }));
    assert!(
        e.to_string().contains("corrupted or truncated")
            && e.to_string().contains("nothing was overwritten")
    );
    assert_eq!(
        std::fs::read_to_string(&path).unwrap().len(),
        text.len() / 2,
        "left as it was"
    );
    let file = root.join("a_file");
    std::fs::write(&file, "x").unwrap();
    let s = quick("scenarios/baseline.ron", &[]);
    let e = create_run_dir(&s, &file, "r").unwrap_err();
    assert!(matches!(e, RunError::Io { .. }), "{e}");
}

#[test]
fn a_failed_simulation_gets_the_finite_failure_score_and_a_reason() {
    let s = quick("scenarios/baseline.ron", &[]);
    let failure = s.spec.objective.failure_score;
    let mut x = s.params.means();
    x[3] = f64::NAN;
    let score = Evaluator::new(s).evaluate(&x);
    assert_eq!(score.total, failure);
    assert!(score.reason.unwrap().contains("not finite"));
}

#[test]
fn a_symmetric_result_initialises_both_sides_of_the_prosthesis_scenario() {
    assert_eq!(
        sts_opt::params::sideless("phase1.vasti_r-hamstrings_r.KL"),
        "phase1.vasti-hamstrings.KL"
    );
    let b = load_scenario(&common::path("scenarios/baseline.ron"), &[]).unwrap();
    let values: Vec<f64> = b
        .params
        .params
        .iter()
        .map(|p| p.mean + 0.5 * p.std)
        .collect();
    let par = ParFile::new(&b.params, &values, &b.params.means(), &b.params.stds());
    let mut space = load_scenario(&common::path("scenarios/prosthesis.ron"), &[])
        .unwrap()
        .params;
    let report = space.apply_init(&par, true);
    assert!(report.unmatched.is_empty(), "{report:?}");
    let v = |s: &ParameterSpace, n: &str| s.params[s.index(n).unwrap()].mean;
    let expected = values[b.params.index("phase1.hamstrings.KL").unwrap()];
    assert_eq!(v(&space, "phase1.hamstrings_r.KL"), expected);
    assert_eq!(v(&space, "phase1.hamstrings_l.KL"), expected);
}

#[test]
fn sweep_ranges_expand_and_bad_ones_are_refused() {
    use sts_opt::sweep::{chains, grid, parse_axis};
    let a = parse_axis("prosthesis.knee.stiffness=0.1:0.5:0.1").unwrap();
    assert_eq!(a.name, "prosthesis.knee.stiffness");
    assert_eq!(a.values.len(), 5);
    assert!((a.values[4] - 0.5).abs() < 1e-12);
    assert!(
        parse_axis("k=0.1:0.5:0")
            .unwrap_err()
            .contains("step must be positive")
    );
    assert!(
        parse_axis("k=0.5:0.1:0.1")
            .unwrap_err()
            .contains("greater than stop")
    );
    assert!(
        parse_axis("k=0.1:x:0.1")
            .unwrap_err()
            .contains("not a number")
    );
    assert!(
        parse_axis("k0.1:0.5:0.1")
            .unwrap_err()
            .contains("expected NAME=START:STOP:STEP")
    );
    let b = parse_axis("c=1:2:1").unwrap();
    assert_eq!(grid(&[a, b]).unwrap().len(), 10);
    // Grid points are the numbers one would write, the doubles that parsing them gives.
    let thesis = parse_axis("k=0:0.3:0.1").unwrap().values;
    assert_eq!(thesis, vec![0.0, 0.1, 0.2, 0.3], "not 0.30000000000000004");
    let thesis = parse_axis("k=0:0.2864:0.1432").unwrap().values;
    assert_eq!(thesis, vec![0.0, 0.1432, 0.2864]);
    let exponent = parse_axis("k=0:3e-1:1e-1").unwrap().values;
    assert_eq!(exponent.len(), 4, "exponent notation expands as before");
    // Chained from 0.037: up from 0.1, down from 0; from either end, one chain.
    let values = [0.0, 0.1, 0.2, 0.3];
    assert_eq!(chains(&values, 0.037), [vec![1, 2, 3], vec![0]]);
    assert_eq!(chains(&values, 0.1), [vec![1, 2, 3], vec![0]]);
    assert_eq!(chains(&values, 0.0), [vec![0, 1, 2, 3], vec![]]);
    assert_eq!(chains(&values, 0.5), [vec![], vec![3, 2, 1, 0]]);
}

#[test]
fn bound_prosthesis_parameters_reach_the_passive_joints() {
    // A known stiffness, damping and rest angle give the known torque: τ = −k·(q − q0) − c·q̇.
    let s = quick("scenarios/prosthesis.ron", &[]);
    let mut sim = sts_opt::sim::Simulation::new(s.model.clone());
    let b = s.prosthesis[0];
    let (k_deg, c_deg, q0) = (0.5, 0.02, 5f64.to_radians());
    let per_rad = sts_opt::evaluate::PER_DEG_TO_PER_RAD;
    let dof = s.model.passive_joints[b.passive_joint].dof;
    let joint = sts_opt::model::PassiveJoint {
        dof,
        stiffness: k_deg * per_rad,
        damping: c_deg * per_rad,
        damping_decreasing: None,
        rest_angle: q0,
    };
    sim.set_passive_joint(b.passive_joint, joint);
    let mut c = sts_opt::controller::ConstantExcitation::uniform(&s.model, 0.01);
    sim.step(&mut c).unwrap();
    let (q, qd) = (sim.state().q[dof], sim.state().qdot[dof]);
    sim.step(&mut c).unwrap();
    let expected = -k_deg * per_rad * (q - q0) - c_deg * per_rad * qd;
    assert!((sim.state().passive_torques[b.passive_joint] - expected).abs() < 1e-9);
    assert_eq!(
        sim.model().passive_joints[b.passive_joint].stiffness,
        k_deg * per_rad
    );
    let name = &s.params.params[b.stiffness].name;
    assert_eq!(name, "prosthesis.knee.stiffness");
    assert_eq!(
        b.rest_angle, None,
        "prosthesis.ron frees the ankle's rest angle, not the knee's"
    );
    let ankle = s.prosthesis[1]
        .rest_angle
        .expect("the ankle's rest angle is free");
    assert_eq!(s.params.params[ankle].name, "prosthesis.ankle.rest_angle");
}

/// A score carries the nudged twin's growth rate only where the motion reached two samples of the
/// fit window; the `divergence` term counts 0 either way, so only the score's rate tells.
#[test]
fn a_score_has_a_divergence_rate_only_when_the_window_was_sampled() {
    let score = |duration: &str| {
        let divergence = "objective.divergence=Some((nudge_time: 0.1, actuator: \"lumbar_extension\", \
            torque: 0.001, start_time: 0.15, weight: 1))";
        let s = quick("scenarios/baseline.ron", &[duration, divergence]);
        let x = s.params.means();
        Evaluator::new(s).evaluate(&x)
    };
    let term = |s: &sts_opt::objective::Score| {
        s.terms
            .iter()
            .find(|t| t.name == sts_opt::stability::TERM_NAME)
            .expect("the divergence term")
            .value
    };
    let sampled = score("objective.duration=0.3");
    let rate = sampled.divergence_rate.expect("16 samples, a rate");
    assert_eq!(rate, term(&sampled));
    assert_ne!(rate, 0.0);
    let unsampled = score("objective.duration=0.155");
    assert_eq!(unsampled.divergence_rate, None, "one sample, no rate");
    assert_eq!(term(&unsampled), 0.0);
}

#[test]
fn a_freed_flexion_damping_reaches_the_prosthetic_knee() {
    // `damping_decreasing` frees a hydraulic knee's flexion resistance apart from its extension
    // resistance: the parameter reaches the model, and the simulated joint's torque uses the
    // damping of the direction it moves in: τ = −k·(q − q0) − c(q̇)·q̇.
    let prosthesis = |flexion: &str| {
        format!(
            "prosthesis=[(name: \"knee\", dof: \"knee_angle_l\", stiffness: (0.1, 0.02, 0, 5), \
             damping: (0.02, 0.01, 0, 2){flexion}), (name: \"ankle\", dof: \"ankle_angle_l\", \
             stiffness: (0.2, 0.1, 0, 5), damping: (0.1, 0.01, 0, 2))]"
        )
    };
    let hydraulic = prosthesis(", damping_decreasing: Some((2, 0.1, 0, 10))");
    let s = quick("scenarios/prosthesis.ron", &[&hydraulic]);
    let b = s.prosthesis[0];
    let i = b
        .damping_decreasing
        .expect("the knee's flexion damping is a parameter");
    assert_eq!(
        s.params.params[i].name,
        "prosthesis.knee.damping_decreasing"
    );
    assert_eq!(s.prosthesis[1].damping_decreasing, None);
    let per_rad = sts_opt::evaluate::PER_DEG_TO_PER_RAD;
    let mut x = s.params.means();
    (x[b.damping], x[i]) = (0.02, 2.0);
    let model = sts_opt::evaluate::model_with_prosthesis(&s, &x);
    let knee = &model.passive_joints[b.passive_joint];
    assert_eq!(knee.damping_decreasing, Some(2.0 * per_rad));
    assert_eq!(knee.damping, 0.02 * per_rad);
    assert_eq!(
        model.passive_joints[s.prosthesis[1].passive_joint].damping_decreasing,
        None
    );
    let joint = knee.clone();
    let mut sim = sts_opt::sim::Simulation::new(s.model.clone());
    sim.set_passive_joint(b.passive_joint, joint.clone());
    let mut c = sts_opt::controller::ConstantExcitation::uniform(&s.model, 0.01);
    let mut directions = [false; 2];
    for _ in 0..2000 {
        let (q, qd) = (sim.state().q[joint.dof], sim.state().qdot[joint.dof]);
        sim.step(&mut c).unwrap();
        let damping = if qd < 0.0 { 2.0 } else { 0.02 } * per_rad;
        let expected = -joint.stiffness * (q - joint.rest_angle) - damping * qd;
        let tau = sim.state().passive_torques[b.passive_joint];
        assert!((tau - expected).abs() < 1e-9, "{tau} against {expected}");
        directions[usize::from(qd < 0.0)] |= qd.abs() > 1e-3;
    }
    assert_eq!(directions, [true, true], "the knee moved both ways");
    // Its two dampings equal, the hydraulic knee is the symmetric one bit for bit.
    let symmetric = quick("scenarios/prosthesis.ron", &[&prosthesis("")]);
    let mut y = symmetric.params.means();
    let symmetric_knee = symmetric.prosthesis[0];
    y[symmetric_knee.damping] = x[b.damping];
    let mut x_equal = x.clone();
    x_equal[i] = x[b.damping];
    assert_eq!(
        Evaluator::new(s).evaluate(&x_equal),
        Evaluator::new(symmetric).evaluate(&y)
    );
}

#[test]
fn a_freed_rest_angle_aligns_the_prosthetic_ankle() {
    // The ankle's rest angle (deg) freed as a parameter reaches the model and the simulated joint:
    // a stiff ankle set 15 deg in dorsiflexion dorsiflexes the seated prosthetic ankle by more than
    // half of that (0.24 rad measured) against the same ankle set at 0.
    let prosthesis = "prosthesis=[(name: \"knee\", dof: \"knee_angle_l\", stiffness: (0.1, 0.02, 0, 5), \
        damping: (0.02, 0.01, 0, 2)), (name: \"ankle\", dof: \"ankle_angle_l\", stiffness: (5, 0.1, 0, 5), \
        damping: (0.1, 0.01, 0, 2), rest_angle: Some((0, 1, -20, 20)))]";
    let s = quick("scenarios/prosthesis.ron", &[prosthesis]);
    let b = s.prosthesis[1];
    let r = b.rest_angle.expect("the ankle's rest angle is a parameter");
    assert_eq!(s.params.params[r].name, "prosthesis.ankle.rest_angle");
    let (k_deg, c_deg) = (5.0, 0.1);
    let mut x = s.params.means();
    (x[b.stiffness], x[b.damping], x[r]) = (k_deg, c_deg, 15.0);
    let model = sts_opt::evaluate::model_with_prosthesis(&s, &x);
    assert_eq!(
        model.passive_joints[b.passive_joint].rest_angle,
        15f64.to_radians()
    );
    let ev = sts_opt::evaluate::Evaluator::new(s);
    let ankle_at_end = |rest_deg: f64| {
        let mut x = x.clone();
        x[r] = rest_deg;
        let (_, t) = ev.evaluate_recorded(&x, 40);
        let q = sts_opt::analysis::column(&t, "ankle_angle_l").unwrap();
        let tau = sts_opt::analysis::column(&t, "ankle_angle_l.passive_torque").unwrap();
        let qd = sts_opt::analysis::column(&t, "ankle_angle_l_speed").unwrap();
        let k = k_deg * sts_opt::evaluate::PER_DEG_TO_PER_RAD;
        let c = c_deg * sts_opt::evaluate::PER_DEG_TO_PER_RAD;
        // A row's torque was computed at the start of its last step, one step before its angle:
        // it agrees to 0.5 Nm, where a rest angle 15 deg off would be k·15° = 75 Nm off.
        let i = q.len() - 1;
        let expected = -k * (q[i] - rest_deg.to_radians()) - c * qd[i];
        assert!(
            (tau[i] - expected).abs() < 0.5,
            "{} against {expected}",
            tau[i]
        );
        q[i]
    };
    let (neutral, dorsiflexed) = (ankle_at_end(0.0), ankle_at_end(15.0));
    assert!(
        dorsiflexed - neutral > 0.5 * 15f64.to_radians(),
        "ankle {dorsiflexed} rad at rest 15 deg against {neutral} rad at rest 0"
    );
}

#[test]
fn a_cut_candidate_scores_a_lower_bound_of_its_full_score() {
    let s = quick("scenarios/baseline.ron", &["objective.duration=1.0"]);
    let x = s.params.means();
    let ev = Evaluator::new(s);
    let full = ev.evaluate(&x);
    assert!(full.reason.is_none(), "runs to the end: {:?}", full.reason);
    // A cutoff above the full score never triggers: the bound only grows towards the score.
    let kept = ev.evaluate_in(&x, 0, Some(full.total * 1.01));
    assert_eq!(kept, full);
    let cutoff = 0.5 * full.total;
    let cut = ev.evaluate_in(&x, 0, Some(cutoff));
    let reason = cut.reason.clone().unwrap_or_default();
    assert!(reason.starts_with("cut at"), "{reason}");
    assert!(
        cut.simulated_time < 1.0,
        "stopped early: {}",
        cut.simulated_time
    );
    assert!(
        cut.total > cutoff && cut.total <= full.total,
        "bound {} vs cutoff {cutoff} and full score {}",
        cut.total,
        full.total
    );
    for t in &cut.terms {
        let f = full.terms.iter().find(|f| f.name == t.name).unwrap();
        assert!(
            t.weighted <= f.weighted + 1e-12,
            "{}: {} > {}",
            t.name,
            t.weighted,
            f.weighted
        );
    }
}

#[test]
fn a_run_starts_from_its_starting_point_and_never_ends_worse() {
    let s = quick("scenarios/baseline.ron", &["optimizer.generations=2"]);
    let start = Evaluator::new(s.clone()).evaluate(&s.params.means());
    let root = tmp("start");
    let dir = run_to_end(s, &root, "start", false);
    let cp = read_checkpoint(&dir).unwrap();
    let best = cp.best.unwrap();
    assert!(
        best.score.total <= start.total,
        "{} > {}",
        best.score.total,
        start.total
    );
    // 1 (the starting point) + 2 generations × 2 members × 6 candidates.
    assert_eq!(cp.evaluations, 25);
    let log = std::fs::read_to_string(dir.join("log.txt")).unwrap();
    assert!(
        log.contains(&format!("starting point scores {:?}", start.total)),
        "{log}"
    );
}

#[test]
fn init_files_start_at_the_values_and_edit_stds_by_pattern() {
    use sts_opt::params::{InitEdit, ParEntry, matches_pattern};
    assert!(matches_pattern("phase3.*", "phase3.psoas_r.KL"));
    assert!(matches_pattern("*.KL", "phase3.psoas_r.KL"));
    assert!(matches_pattern("phase*.psoas_r.*", "phase1.psoas_r.C0"));
    assert!(matches_pattern("transition", "transition"));
    assert!(!matches_pattern("transition", "standing_transition"));
    assert!(!matches_pattern("phase3.*", "phase2.psoas_r.KL"));
    assert!(!matches_pattern("*a*a", "a"), "two a's needed, one there");
    let entry = |name: &str, value: f64, std: f64| ParEntry {
        name: name.into(),
        value,
        mean: value + 10.0,
        std,
    };
    let file = ParFile {
        entries: vec![
            entry("transition", 0.7, 0.0),
            entry("phase2.a.KL", 1.0, 0.0),
            entry("phase3.a.KL", 2.0, 0.1),
            entry("phase3.b.KV", 3.0, 0.2),
        ],
    };
    let earlier = ParFile {
        entries: vec![
            entry("phase2.a.KL", 0.0, 0.5),
            entry("transition", 0.0, 0.0),
        ],
    };
    let edit = InitEdit {
        stds_from: Some(earlier),
        stds_of: vec![],
        scale: vec![("phase*.a.*".into(), 2.0)],
        std: vec![("phase3.b.KV".into(), 0.05)],
        lock: vec!["phase2.*".into()],
        only: vec![],
        values_of: vec![],
        value: vec![("transition".into(), 0.8)],
    };
    let out = edit.apply(&file).unwrap();
    let stds: Vec<f64> = out.entries.iter().map(|e| e.std).collect();
    // filled 0.5, scaled to 1.0, then locked; 0.1 scaled; 0.05 set.
    assert_eq!(stds, vec![0.0, 0.0, 0.2, 0.05]);
    assert!(out.entries.iter().all(|e| e.mean == e.value));
    assert_eq!(out.value("transition"), Some(0.8));
    assert_eq!(out.value("phase3.a.KL"), Some(2.0));
    let only = InitEdit {
        only: vec!["phase3.a.*".into()],
        ..InitEdit::default()
    };
    let stds_after = |edit: &InitEdit| -> Vec<f64> {
        edit.apply(&file)
            .unwrap()
            .entries
            .iter()
            .map(|e| e.std)
            .collect()
    };
    assert_eq!(stds_after(&only), vec![0.0, 0.0, 0.1, 0.0]);
    let typo = InitEdit {
        lock: vec!["phase4.*".into()],
        ..InitEdit::default()
    };
    assert_eq!(
        typo.apply(&file).unwrap_err(),
        "--lock phase4.*: no parameter matches"
    );
    let negative = InitEdit {
        scale: vec![("phase3.*".into(), -1.0)],
        ..InitEdit::default()
    };
    assert!(negative.apply(&file).unwrap_err().contains("negative"));
    // --stds-of replaces stds whatever they are (0.1 -> 0.7), before the scale (x2); names the
    // file lacks keep theirs (phase3.b.KV); a file with none of the matched names is refused.
    let start = ParFile {
        entries: vec![
            entry("phase3.a.KL", 0.0, 0.7),
            entry("transition", 0.0, 0.3),
        ],
    };
    let reset = InitEdit {
        stds_of: vec![("phase3.*".into(), start.clone())],
        scale: vec![("phase3.a.*".into(), 2.0)],
        ..InitEdit::default()
    };
    assert_eq!(stds_after(&reset), vec![0.0, 0.0, 1.4, 0.2]);
    let none_there = InitEdit {
        stds_of: vec![("phase2.*".into(), start)],
        ..InitEdit::default()
    };
    assert!(
        none_there
            .apply(&file)
            .unwrap_err()
            .contains("--stds-of phase2.*=...: the file has none")
    );
    // --values-of takes values and means by name (2.0 -> 5.0), keeps the stds, leaves names the
    // file lacks alone (phase3.b.KV) and runs before --value, which still wins where both match.
    let other = ParFile {
        entries: vec![
            entry("phase3.a.KL", 5.0, 9.0),
            entry("transition", 0.9, 9.0),
        ],
    };
    let spliced = InitEdit {
        values_of: vec![
            ("phase3.*".into(), other.clone()),
            ("transition".into(), other.clone()),
        ],
        value: vec![("transition".into(), 0.8)],
        ..InitEdit::default()
    }
    .apply(&file)
    .unwrap();
    let values: Vec<f64> = spliced.entries.iter().map(|e| e.value).collect();
    assert_eq!(values, vec![0.8, 1.0, 5.0, 3.0]);
    assert!(spliced.entries.iter().all(|e| e.mean == e.value));
    assert_eq!(
        stds_after(&InitEdit::default()),
        spliced.entries.iter().map(|e| e.std).collect::<Vec<_>>()
    );
    let wrong_file = InitEdit {
        values_of: vec![("phase2.*".into(), other)],
        ..InitEdit::default()
    };
    assert!(
        wrong_file
            .apply(&file)
            .unwrap_err()
            .contains("--values-of phase2.*=...: the file has none")
    );
}

#[test]
fn also_scored_on_models_combine_into_the_score() {
    let step = "scenarios/continuation/27_rect_fem_44_standing_diagonal.ron";
    let r37 = "../models/continuation/c5h_r37_dt125.ron";
    // A horizon that ends 5 ms after the last bound check (every 10 ms), so that a model can
    // finish above a cutoff without being cut during its run (the `cut before` case below).
    let scenario = |extra: &[&str]| quick(step, &[&["objective.duration=0.255"], extra].concat());
    let own = scenario(&[]);
    let x = own.params.means();
    let alone = |s: Scenario| Evaluator::new(s).evaluate(&x);
    let on_own = alone(own.clone());
    let on_r37 = alone(scenario(&[&format!("model={r37}")]));
    assert_ne!(on_own.total, on_r37.total, "the two models differ");

    let both = Evaluator::new(scenario(&[&format!("also_scored_on=[{r37:?}]")]));
    let score = both.evaluate(&x);
    assert_eq!(score.total, (on_own.total + on_r37.total) / 2.0);
    assert_eq!(score.also_scored, vec![on_r37.total]);
    assert_eq!(
        score.terms, on_own.terms,
        "the terms are the scenario model's"
    );
    // A cutoff below the mean stops early with a bound above the cutoff and not above the mean.
    let cutoff = score.total * 0.9;
    let cut = both.evaluate_in(&x, 0, Some(cutoff));
    assert!(cut.total > cutoff && cut.total <= score.total, "{cut:?}");
    assert!(cut.reason.is_some_and(|r| r.contains("cut")));

    // As the worst: the larger total; a cutoff below the scenario model's own score cuts it
    // and the other model is not simulated; one between the two totals cuts above it.
    let worst = Evaluator::new(scenario(&[
        &format!("also_scored_on=[{r37:?}]"),
        "also_scored_as=Worst",
    ]));
    let score = worst.evaluate(&x);
    assert_eq!(score.total, on_own.total.max(on_r37.total));
    assert_eq!(score.also_scored, vec![on_r37.total]);
    let (low, high) = (
        on_own.total.min(on_r37.total),
        on_own.total.max(on_r37.total),
    );
    let early = worst.evaluate_in(&x, 0, Some(on_own.total * 0.5));
    assert!(early.also_scored.is_empty(), "{early:?}");
    assert!(early.total > on_own.total * 0.5 && early.total <= on_own.total);
    assert!(early.reason.is_some_and(|r| r.contains("cut")));
    // A cutoff just below the scenario model's own score: its bound never passes the cutoff
    // during the run, so the model finishes above it, and the other model is cut before it is
    // simulated.
    let finished = worst.evaluate_in(&x, 0, Some(on_own.total - 1e-9));
    assert!(finished.also_scored.is_empty(), "{finished:?}");
    assert_eq!(finished.total, on_own.total);
    assert!(
        finished
            .reason
            .as_ref()
            .is_some_and(|r| r.starts_with("cut before") && r.contains("worst at least")),
        "{finished:?}"
    );
    let between = worst.evaluate_in(&x, 0, Some((low + high) / 2.0));
    assert!(
        between.total > (low + high) / 2.0 && between.total <= high,
        "{between:?}"
    );

    // The same model twice scores as once, bit for bit.
    let twice = scenario(&["also_scored_on=[\"../models/continuation/c5h_r44_dt125.ron\"]"]);
    assert_eq!(alone(twice).total, on_own.total);

    // A model whose muscles differ is refused: the parameters would mean other things on it.
    let e = load_scenario(
        &common::path("scenarios/baseline.ron"),
        &["also_scored_on=[\"models/prosthesis.ron\"]".into()],
    )
    .unwrap_err();
    assert!(
        e.message.contains("also_scored_on model") && e.message.contains("other muscles"),
        "{e}"
    );
}

/// Continuation step 27 (a prosthesis model) over 0.255 s, with `extra` overrides.
fn step_27(extra: &[&str]) -> Scenario {
    quick(
        "scenarios/continuation/27_rect_fem_44_standing_diagonal.ron",
        &[&["objective.duration=0.255"], extra].concat(),
    )
}

#[test]
fn random_perturbations_are_the_robustness_samples_and_scored_as_written() {
    let scenario = step_27;
    let own = scenario(&[]);
    let x = own.params.means();
    let free: Vec<usize> = (0..own.params.len())
        .filter(|&i| own.params.params[i].std > 0.0)
        .collect();
    assert!(free.len() < own.params.len(), "the step locks some");
    let randomly = scenario(&["also_scored_randomly=(spread: 0.01, samples: 2, seed: 5)"]);
    assert_eq!(randomly.perturbations.len(), 2);
    for (k, p) in randomly.perturbations.iter().enumerate() {
        let eps = sts_opt::params::normal_deviations(5, k as u64 + 1, free.len());
        let expected: Vec<(usize, f64)> = free
            .iter()
            .zip(&eps)
            .map(|(&i, e)| (i, 1.0 + 0.01 * e))
            .collect();
        assert_eq!(p.factors, expected, "perturbation {}", k + 1);
    }
    let score = Evaluator::new(randomly).evaluate(&x);

    // Each total is `robustness`'s sample of the same seed, number and spread, bit for bit,
    // whatever the thread count; the score is their mean with the unperturbed total.
    let unperturbed = Evaluator::new(own);
    let p = sts_opt::robustness::Perturbation {
        spreads: vec![0.01],
        samples: 2,
        seed: 5,
        selected: free,
    };
    let in_pool = |threads: usize| {
        rayon::ThreadPoolBuilder::new()
            .num_threads(threads)
            .build()
            .unwrap()
            .install(|| sts_opt::robustness::run(&unperturbed, &x, &p, 40, &|| {}))
            .unwrap()
    };
    let outcomes = in_pool(2);
    assert_eq!(outcomes, in_pool(1));
    let totals: Vec<f64> = outcomes.iter().map(|o| o.score).collect();
    assert_eq!(totals[0], unperturbed.evaluate(&x).total);
    assert_eq!(score.also_scored, totals[1..]);
    assert_ne!(totals[1], totals[2], "two perturbations, two motions");
    assert_eq!(score.total, (totals[0] + totals[1] + totals[2]) / 3.0);
    assert_eq!((outcomes[0].spread, outcomes[0].sample), (0.0, 0));
    assert_eq!((outcomes[2].spread, outcomes[2].sample), (0.01, 2));
    assert_eq!(outcomes[0].departs_at, None);

    // A spread outside (0, 0.1] and no samples are refused where the scenario writes them.
    for (set, says) in [
        (
            "(spread: 0.2, samples: 2)",
            "spread 0.2 must be above 0 and at most 0.1",
        ),
        ("(spread: 0.0, samples: 2)", "spread 0 must be above 0"),
        ("(spread: 0.01, samples: 0)", "samples must be at least 1"),
    ] {
        let patch = format!(
            "ScenarioPatch(\n    base: \"BASE\",\n    set: {{ \"also_scored_randomly\": {set} }},\n)"
        );
        let e = load_patch("random-perturbation", &patch).unwrap_err();
        assert_eq!((e.line, e.column), (3, 13), "{e}");
        assert!(e.message.contains(says), "{e}");
    }
}

#[test]
fn random_perturbations_of_named_parameters_are_drawn_anew_each_generation() {
    let own = step_27(&[]);
    let x = own.params.means();
    let prosthesis = own.params.selected(&["prosthesis.*".into()]).unwrap();
    assert!(prosthesis.len() >= 4, "{prosthesis:?}");
    let setting = "also_scored_randomly=(spread: 0.01, samples: 2, seed: 5, only: [\"prosthesis.*\"], redrawn: true)";
    let redrawn = step_27(&[setting]);
    assert_eq!(redrawn.random_selection, prosthesis);
    let p = &redrawn.perturbations;
    assert!(
        p[0].name.contains("of 4 parameters (prosthesis.*)")
            || p[0].name.contains("(prosthesis.*)")
    );
    assert!(
        p[0].name.contains("drawn anew each generation"),
        "{}",
        p[0].name
    );
    assert_eq!(
        p[1].factors,
        sts_opt::params::random_factors(&prosthesis, 5, 2, 0.01)
    );
    let ev = Evaluator::new(redrawn);

    // Outside a run (generation 0) the draws are perturbations 1 and 2; generation 1's are
    // `robustness`'s samples 3 and 4 of the same seed and selection, bit for bit.
    let unperturbed = Evaluator::new(own.clone());
    let p = sts_opt::robustness::Perturbation {
        spreads: vec![0.01],
        samples: 4,
        seed: 5,
        selected: prosthesis,
    };
    let samples: Vec<f64> = sts_opt::robustness::run(&unperturbed, &x, &p, 40, &|| {})
        .unwrap()
        .iter()
        .map(|o| o.score)
        .collect();
    assert_eq!(ev.evaluate(&x).also_scored, samples[1..3]);
    assert_eq!(ev.evaluate_in(&x, 0, None).also_scored, samples[1..3]);
    let first = ev.evaluate_in(&x, 1, None);
    assert_eq!(first.also_scored, samples[3..5]);
    assert_eq!(first.total, (samples[0] + samples[3] + samples[4]) / 3.0);
    assert_ne!(samples[1], samples[3], "another generation, other draws");

    // Without `redrawn` every generation is scored under the same draws.
    let fixed = Evaluator::new(step_27(&[
        "also_scored_randomly=(spread: 0.01, samples: 2, seed: 5, only: [\"prosthesis.*\"])",
    ]));
    assert_eq!(fixed.evaluate_in(&x, 3, None).also_scored, samples[1..3]);

    // A pattern that matches nothing is refused where the scenario writes it.
    let patch = "ScenarioPatch(\n    base: \"BASE\",\n    set: { \"also_scored_randomly\": (spread: 0.01, samples: 2, only: [\"phase1.nothing.*\"]) },\n)";
    let e = load_patch("random-only", patch).unwrap_err();
    assert_eq!(e.line, 3, "{e}");
    let at = patch.lines().nth(2).unwrap().find("\"phase1").unwrap() + 1;
    assert_eq!(e.column, at, "{e}");
    assert!(
        e.message
            .contains("`phase1.nothing.*` matches no parameter"),
        "{e}"
    );
}

#[test]
fn a_resumed_run_under_redrawn_perturbations_equals_an_uninterrupted_one() {
    let root = tmp("resume-redrawn");
    let settings = [
        "optimizer.rounds=2",
        "optimizer.generations=2",
        "also_scored_randomly=(spread: 0.01, samples: 1, redrawn: true)",
    ];
    let a = run_to_end(
        quick("scenarios/baseline.ron", &settings),
        &root,
        "straight",
        false,
    );
    let b = run_to_end(
        quick("scenarios/baseline.ron", &settings),
        &root,
        "resumed",
        true,
    );
    let fixed = run_to_end(
        quick(
            "scenarios/baseline.ron",
            &settings[..2]
                .iter()
                .copied()
                .chain(["also_scored_randomly=(spread: 0.01, samples: 1)"])
                .collect::<Vec<_>>(),
        ),
        &root,
        "fixed",
        false,
    );
    let h = common::history_without_rates;
    assert_eq!(h(&a), h(&b));
    assert_ne!(
        h(&a),
        h(&fixed),
        "the draws change from generation to generation"
    );
}

#[test]
fn perturbations_are_scored_and_combine_into_the_score() {
    let scenario = step_27;
    let own = scenario(&[]);
    let x = own.params.means();
    // Locked or free, a perturbation applies all the same.
    let knee = own.params.index("prosthesis.knee.stiffness").unwrap();
    let name = own.params.params[knee].name.clone();
    let on_own = Evaluator::new(own.clone()).evaluate(&x);
    let mut stiffer = x.clone();
    stiffer[knee] *= 1.5;
    let on_stiffer = Evaluator::new(own).evaluate(&stiffer);
    assert_ne!(on_own.total, on_stiffer.total, "the perturbation matters");

    let setting = format!("also_scored_with=[{{{name:?}: 1.5}}]");
    let mean = Evaluator::new(scenario(&[&setting]));
    assert_eq!(mean.case_names(), vec![format!("{name} × 1.5")]);
    let score = mean.evaluate(&x);
    assert_eq!(score.total, (on_own.total + on_stiffer.total) / 2.0);
    assert_eq!(score.also_scored, vec![on_stiffer.total]);
    assert_eq!(
        score.terms, on_own.terms,
        "the terms are the unperturbed run's"
    );
    let worst = Evaluator::new(scenario(&[&setting, "also_scored_as=Worst"]));
    assert_eq!(worst.evaluate(&x).total, on_own.total.max(on_stiffer.total));
    // A factor of 1 is the unperturbed run, bit for bit.
    let unit = Evaluator::new(scenario(&[&format!(
        "also_scored_with=[{{{name:?}: 1.0}}]"
    )]));
    assert_eq!(unit.evaluate(&x).also_scored, vec![on_own.total]);

    // A name that is no parameter, and a factor that is not above 0, are refused where the
    // scenario writes them.
    let refused = |set: &str| {
        let patch = format!("ScenarioPatch(\n    base: \"BASE\",\n    set: {{ {set} }},\n)");
        load_patch("perturbation", &patch).unwrap_err()
    };
    let e = refused(r#""also_scored_with": [{"phase1.nothing": 1.1}]"#);
    assert_eq!((e.line, e.column), (3, 34), "{e}");
    assert!(
        e.message.contains("`phase1.nothing` is not a parameter"),
        "{e}"
    );
    let e = refused(r#""also_scored_with": [{"transition": 0.0}]"#);
    assert_eq!((e.line, e.column), (3, 34), "{e}");
    assert!(
        e.message.contains("expected a finite number above 0"),
        "{e}"
    );
}
