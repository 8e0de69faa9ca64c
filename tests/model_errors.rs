//! Every model-file error class gives its message with file, line and column; nothing panics.

mod common;

use std::path::{Path, PathBuf};
use sts_opt::model::load::{Severity, load_model};

fn base_text() -> String {
    std::fs::read_to_string(BASELINE).unwrap()
}

/// A model file written into its own scratch folder, which goes when this is dropped.
struct Written {
    path: PathBuf,
    _dir: common::Scratch,
}

impl std::ops::Deref for Written {
    type Target = Path;
    fn deref(&self) -> &Path {
        &self.path
    }
}

fn write(name: &str, text: &str) -> Written {
    let dir = common::Scratch::new(&format!("model-errors-{name}"));
    let path = dir.join(name);
    std::fs::write(&path, text).unwrap();
    Written { path, _dir: dir }
}

/// The baseline model file's absolute path.
const BASELINE: &str = concat!(env!("CARGO_MANIFEST_DIR"), "/scenarios/models/baseline.ron");

/// Writes a `ModelPatch` on the baseline named `name` whose changes `body` start on line 2.
fn patch_on_baseline(name: &str, body: &str) -> Written {
    write(
        name,
        &format!("ModelPatch(base: \"{BASELINE}\", name: \"x\",\n  {body})\n"),
    )
}

/// Loads a variant of the baseline with `from` replaced by `to`; returns the error text.
fn error_for(name: &str, from: &str, to: &str) -> String {
    let text = base_text();
    assert!(text.contains(from), "test setup: `{from}` not in baseline");
    let p = write(name, &text.replacen(from, to, 1));
    match load_model(&p) {
        Ok(_) => panic!("{name}: loaded without error"),
        Err(e) => {
            assert!(e.diagnostics.iter().any(|d| d.severity == Severity::Error));
            e.to_string()
        }
    }
}

fn line_of(text: &str, needle: &str) -> usize {
    text.lines().position(|l| l.contains(needle)).unwrap() + 1
}

#[test]
fn unknown_body_in_a_path_point() {
    let e = error_for(
        "path.ron",
        "(\"femur_r\", (0.029, -0.0224, 0.031))",
        "(\"femr_r\", (0.029, -0.0224, 0.031))",
    );
    assert!(
        e.contains("muscle `vasti_r` path point: unknown body `femr_r`"),
        "{e}"
    );
    let line = line_of(&base_text(), "(\"femur_r\", (0.029, -0.0224, 0.031))");
    assert!(e.contains(&format!("path.ron:{line}:")), "{e}");
}

#[test]
fn duplicate_names() {
    let e = error_for("dup.ron", "(name: \"iliacus_r\"", "(name: \"psoas_r\"");
    assert!(e.contains("duplicate muscle name `psoas_r`"), "{e}");
    let e = error_for(
        "dupbody.ron",
        "(name: \"lumbar\", mass",
        "(name: \"pelvis\", mass",
    );
    assert!(e.contains("duplicate body name `pelvis`"), "{e}");
    let e = error_for(
        "dupdof.ron",
        "(name: \"lumbar_bending\"",
        "(name: \"lumbar_extension\"",
    );
    assert!(e.contains("duplicate DoF name `lumbar_extension`"), "{e}");
}

#[test]
fn non_positive_mass_inertia_and_optimal_length() {
    let e = error_for("mass.ron", "mass: 11.777", "mass: -1.0");
    assert!(
        e.contains("body `pelvis`: `mass` must be a positive number of kg, found -1"),
        "{e}"
    );
    assert!(
        e.contains(&format!(
            "mass.ron:{}:",
            line_of(&base_text(), "mass: 11.777")
        )),
        "{e}"
    );
    let e = error_for(
        "inertia.ron",
        "inertia: (0.1028, 0.0871, 0.0579)",
        "inertia: (0.1028, 0, 0.0579)",
    );
    assert!(
        e.contains("body `pelvis`: `inertia` must be a positive number of kg·m², found 0"),
        "{e}"
    );
    let e = error_for(
        "lopt.ron",
        "optimal_fibre_length: 0.0993",
        "optimal_fibre_length: 0",
    );
    assert!(
        e.contains("muscle `vasti_r`: `optimal_fibre_length` must be a positive number of m"),
        "{e}"
    );
}

#[test]
fn nan_values() {
    let e = error_for(
        "nan.ron",
        "max_isometric_force: 4530",
        "max_isometric_force: NaN",
    );
    assert!(
        e.contains("`max_isometric_force` must be a positive number of N, found NaN"),
        "{e}"
    );
}

#[test]
fn joint_graph_must_be_a_tree() {
    let e = error_for(
        "tree.ron",
        "name: \"thorax\", parent: \"lumbar\"",
        "name: \"thorax\", parent: \"thorax\"",
    );
    assert!(
        e.contains("not connected to ground") && e.contains("not a tree"),
        "{e}"
    );
    let e = error_for(
        "twoparents.ron",
        "name: \"thorax\", parent: \"lumbar\", child: \"thorax\"",
        "name: \"thorax\", parent: \"lumbar\", child: \"lumbar\"",
    );
    assert!(e.contains("already has parent joint"), "{e}");
}

#[test]
fn unknown_dof_in_the_initial_pose() {
    let e = error_for("pose.ron", "\"pelvis_tilt\": 0.44", "\"pelvis_tlt\": 0.44");
    assert!(e.contains("initial_pose: unknown DoF `pelvis_tlt`"), "{e}");
}

#[test]
fn syntax_errors_carry_ron_positions() {
    let text = base_text();
    let e = error_for("syntax.ron", "mass: 11.777,", "mass: 11.777,,");
    let line = line_of(&text, "mass: 11.777");
    assert!(e.contains(&format!("syntax.ron:{line}:")), "{e}");
    let e = error_for("field.ron", "mass: 11.777", "weight: 11.777");
    assert!(e.contains("weight"), "{e}");
}

#[test]
fn doubtful_data_warns_but_loads() {
    let text = base_text().replacen("tendon_slack_length: 0.25,", "tendon_slack_length: 2.5,", 1);
    let p = write("warn.ron", &text);
    let loaded = load_model(&p).expect("warnings do not stop loading");
    let w: Vec<String> = loaded.warnings.iter().map(|d| d.to_string()).collect();
    assert!(
        w.iter()
            .any(|w| w.contains("muscle `soleus_r`") && w.contains("slack")),
        "{w:?}"
    );
    assert!(
        w.iter()
            .any(|w| w.contains("body `lumbar`") && w.contains("exceeds the sum")),
        "{w:?}"
    );
    assert!(w.iter().all(|w| w.contains("warning")));
}

#[test]
fn patch_errors_point_into_the_patch_file() {
    let p = patch_on_baseline("patch.ron", "remove_muscles: [\"vasti_x\"]");
    let e = load_model(&p).unwrap_err().to_string();
    assert!(
        e.contains("patch.ron:2:") && e.contains("unknown muscle `vasti_x`"),
        "{e}"
    );
}

#[test]
fn garbage_never_panics() {
    let text = base_text();
    let mut cases: Vec<String> = vec![
        String::new(),
        "Model(".into(),
        "\u{0}\u{1}".into(),
        "ModelPatch(base: \"nope.ron\", name: \"x\")".into(),
    ];
    for cut in (0..text.len()).step_by(997) {
        if text.is_char_boundary(cut) {
            cases.push(text[..cut].to_string());
        }
    }
    for (i, c) in cases.iter().enumerate() {
        let p = write(&format!("garbage{i}.ron"), c);
        assert!(load_model(&p).is_err(), "case {i} loaded");
    }
    assert!(
        load_model(std::path::Path::new("/nonexistent/model.ron"))
            .unwrap_err()
            .to_string()
            .contains("cannot read")
    );
}

/// Integration settings that cannot work together, or out of range, are refused at their field.
#[test]
fn integration_settings_are_checked_at_their_field() {
    for (name, from, to, message) in [
        (
            "implicit.ron",
            "dynamics: Crba",
            "dynamics: Rapier",
            "`friction: Implicit` needs `dynamics: Crba`",
        ),
        (
            "crba_impulse.ron",
            "joints: Multibody",
            "joints: Impulse",
            "`joints: Impulse` runs rapier's pipeline: it needs `dynamics: Rapier, friction: Explicit`",
        ),
        (
            "substeps.ron",
            "substeps: 1,",
            "substeps: 65,",
            "`substeps` must be between 1 and 64, found 65",
        ),
        (
            "newton.ron",
            "Newton(iterations: 3)",
            "Newton(iterations: 0)",
            "must be between 1 and 10, found 0",
        ),
        (
            "dynamics_name.ron",
            "dynamics: Crba",
            "dynamics: Featherstone",
            "Featherstone",
        ),
    ] {
        let e = error_for(name, from, to);
        assert!(e.contains(message), "{name}: {e}");
        let line = line_of(&base_text(), from);
        assert!(e.contains(&format!("{name}:{line}:")), "{name}: {e}");
    }
}

#[test]
fn a_patch_changes_only_the_integration_settings_it_names() {
    let base = load_model(std::path::Path::new(BASELINE)).unwrap().model;
    let p = patch_on_baseline("dt.ron", "integration: (time_step: 0.000125)");
    let m = load_model(&p).unwrap().model;
    assert_eq!(m.time_step, 0.000125);
    assert_ne!(base.time_step, m.time_step);
    assert_eq!(m.substeps, base.substeps);
    assert_eq!(m.joint_formulation, base.joint_formulation);
    assert_eq!(m.friction_integration, base.friction_integration);
    assert_eq!(m.dynamics, base.dynamics);
    assert_eq!(m.fibre_solver, base.fibre_solver);
    let p = patch_on_baseline("dt_bad.ron", "integration: (time_step: 0.1, substep: 2)");
    let e = load_model(&p).unwrap_err().to_string();
    assert!(e.contains("dt_bad.ron:2:") && e.contains("substep"), "{e}");
    for (name, dt) in [("dt_long.ron", "0.0051"), ("dt_short.ron", "0.000009")] {
        let p = patch_on_baseline(name, &format!("integration: (time_step: {dt})"));
        let e = load_model(&p).unwrap_err().to_string();
        assert!(
            e.contains(&format!("{name}:2:17:"))
                && e.contains("must be between 0.00001 and 0.005 s"),
            "{e}"
        );
    }
}

/// A patch can set the friction transition velocity (the creep of a contact under shear scales
/// with it), and a value that is not positive is refused at the patch's line.
#[test]
fn a_patch_sets_the_friction_transition_velocity() {
    let base = load_model(std::path::Path::new(BASELINE)).unwrap().model;
    let p = patch_on_baseline("vt.ron", "friction_transition_velocity: 0.01");
    let m = load_model(&p).unwrap().model;
    assert_eq!(m.friction_transition_velocity, 0.01);
    assert_ne!(base.friction_transition_velocity, 0.01);
    assert_eq!(m.time_step, base.time_step);
    let p = patch_on_baseline("vt_bad.ron", "friction_transition_velocity: -0.1");
    let e = load_model(&p).unwrap_err().to_string();
    assert!(
        e.contains("vt_bad.ron:2:")
            && e.contains("`friction_transition_velocity` must be a positive number of m/s"),
        "{e}"
    );
}

/// A patch that names itself as its base is refused at its `base` field instead of recursing.
#[test]
fn a_patch_that_is_its_own_base_is_refused() {
    let p = write("loop.ron", "ModelPatch(base: \"loop.ron\", name: \"x\")\n");
    let e = load_model(&p).unwrap_err().to_string();
    assert!(
        e.contains("loop.ron:1:") && e.contains("patch chain deeper than 32 files"),
        "{e}"
    );
}

/// A passive joint's damping while flexing (`damping_decreasing_nms_per_deg`) loads in SI units,
/// and a negative one is refused at its own line.
#[test]
fn a_passive_joint_damps_flexion_apart_only_with_a_valid_damping() {
    let joint = |c: &str| {
        format!(
            "add_passive_joints: [(dof: \"knee_angle_r\", stiffness_nm_per_deg: 0, damping_nms_per_deg: 0.1,\n  damping_decreasing_nms_per_deg: {c})]"
        )
    };
    let p = patch_on_baseline("hydraulic.ron", &joint("2.0"));
    let m = load_model(&p).unwrap().model;
    let knee = m.passive_joints.last().unwrap();
    assert_eq!(m.dofs[knee.dof].name, "knee_angle_r");
    assert_eq!(
        knee.damping_decreasing,
        Some(2.0 * 180.0 / std::f64::consts::PI)
    );
    let p = patch_on_baseline("hydraulic_bad.ron", &joint("-1"));
    let e = load_model(&p).unwrap_err().to_string();
    assert!(
        e.contains("hydraulic_bad.ron:3:")
            && e.contains(
                "`damping_decreasing_nms_per_deg` must be zero or a positive number of Nm·s/deg"
            ),
        "{e}"
    );
}
