//! Reading model files: RON parsing, patches, left/right mirroring, validation and resolution.
//!
//! Every problem is reported as a [`Diagnostic`] with file, line, column and what was expected.
//! Parse errors carry ron's own position. Semantic errors (unknown names, bad values) are located
//! by finding the offending entry's `name: "…"` (and the field after it) in the source text, so a
//! user sees the place to edit; a mirrored left-side entry points at its right-side source.

use super::spec::{
    BodySpec, ContactSpec, DofKind, JointSpec, MaterialSpec, ModelFile, ModelPatch, ModelSpec,
    MuscleSpec, PassiveJointSpec, ShapeSpec,
};
use super::{
    Actuator, Body, Chair, Contact, Dof, Joint, JointKind, Material, Model, Muscle, PassiveJoint,
    PathPoint, Shape,
};
use rapier3d_f64::na::Vector3;
use std::collections::{HashMap, HashSet};
use std::fmt;
use std::path::{Path, PathBuf};

/// How serious a diagnostic is.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Severity {
    /// The model cannot be used.
    Error,
    /// The model is usable but physically doubtful.
    Warning,
}

/// One located message about a model file.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Diagnostic {
    /// Error or warning.
    pub severity: Severity,
    /// File the problem is in.
    pub file: PathBuf,
    /// 1-based line.
    pub line: usize,
    /// 1-based column.
    pub column: usize,
    /// What is wrong and what was expected.
    pub message: String,
}

impl fmt::Display for Diagnostic {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        let kind = match self.severity {
            Severity::Error => "error",
            Severity::Warning => "warning",
        };
        write!(
            f,
            "{}:{}:{}: {kind}: {}",
            self.file.display(),
            self.line,
            self.column,
            self.message
        )
    }
}

/// A model file that could not be loaded, with every problem found.
#[derive(Debug, Clone, thiserror::Error)]
pub struct LoadError {
    /// All errors (and the warnings found before them).
    pub diagnostics: Vec<Diagnostic>,
}

impl fmt::Display for LoadError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        for (i, d) in self.diagnostics.iter().enumerate() {
            if i > 0 {
                writeln!(f)?;
            }
            write!(f, "{d}")?;
        }
        Ok(())
    }
}

/// A successfully loaded model.
#[derive(Debug, Clone)]
pub struct LoadedModel {
    /// The validated model.
    pub model: Model,
    /// The fully expanded specification (patch applied, mirrors expanded), for the record.
    pub spec: ModelSpec,
    /// Warnings about physically doubtful data.
    pub warnings: Vec<Diagnostic>,
}

/// Source texts of the files involved, for locating diagnostics.
#[derive(Debug, Default)]
struct Sources {
    files: Vec<(PathBuf, String)>,
}

/// Where an entry was written: file index and byte offset.
#[derive(Debug, Clone, Copy, Default)]
struct Origin {
    file: usize,
    offset: usize,
}

impl Sources {
    fn diagnostic(&self, severity: Severity, origin: Origin, message: String) -> Diagnostic {
        let (path, text) = &self.files[origin.file];
        let (line, column) = line_col(text, origin.offset);
        Diagnostic {
            severity,
            file: path.clone(),
            line,
            column,
            message,
        }
    }

    fn text(&self, file: usize) -> &str {
        &self.files[file].1
    }

    /// Origin of the `nth` entry written as `name: "<name>"` in a file.
    fn entry(&self, file: usize, name: &str, nth: usize) -> Origin {
        let offset = find_named_entry(self.text(file), name, nth).unwrap_or(0);
        Origin { file, offset }
    }

    /// Origin of `field:` at or after an entry's origin (falls back to the entry itself).
    fn field(&self, at: Origin, field: &str) -> Origin {
        let offset = find_key(self.text(at.file), at.offset, field).unwrap_or(at.offset);
        Origin {
            file: at.file,
            offset,
        }
    }

    /// Origin of the quoted string `"<s>"` at or after an origin.
    fn quoted(&self, at: Origin, s: &str) -> Origin {
        let pattern = format!("\"{s}\"");
        let offset = self.text(at.file)[at.offset..]
            .find(&pattern)
            .map_or(at.offset, |o| at.offset + o);
        Origin {
            file: at.file,
            offset,
        }
    }
}

/// The RON dialect of every sts-opt file: `Some` implied, newtype variants unwrapped.
pub fn ron_options() -> ron::Options {
    ron::Options::default().with_default_extension(
        ron::extensions::Extensions::IMPLICIT_SOME
            | ron::extensions::Extensions::UNWRAP_VARIANT_NEWTYPES,
    )
}

/// 1-based line and column of a byte offset in `text`.
pub fn line_col(text: &str, offset: usize) -> (usize, usize) {
    let before = &text[..offset.min(text.len())];
    let line = before.matches('\n').count() + 1;
    let column = before
        .rfind('\n')
        .map_or(before.len(), |nl| before.len() - nl - 1)
        + 1;
    (line, column)
}

fn find_named_entry(text: &str, name: &str, nth: usize) -> Option<usize> {
    let pattern = format!("\"{name}\"");
    let mut seen = 0;
    let mut from = 0;
    while let Some(pos) = text[from..].find(&pattern) {
        let at = from + pos;
        let before = text[..at].trim_end();
        if before.ends_with(':') && before[..before.len() - 1].trim_end().ends_with("name") {
            if seen == nth {
                return Some(at);
            }
            seen += 1;
        }
        from = at + pattern.len();
    }
    None
}

fn find_key(text: &str, from: usize, key: &str) -> Option<usize> {
    let mut start = from;
    while let Some(pos) = text[start..].find(key) {
        let at = start + pos;
        let prev_ok = text[..at]
            .chars()
            .next_back()
            .is_none_or(|c| !(c.is_alphanumeric() || c == '_'));
        let rest = text[at + key.len()..].trim_start();
        if prev_ok && rest.starts_with(':') {
            return Some(at);
        }
        start = at + key.len();
    }
    None
}

/// An entry with where it came from.
#[derive(Debug, Clone)]
struct Located<T> {
    item: T,
    origin: Origin,
}

/// A model specification with origins, before validation.
#[derive(Debug, Clone)]
struct Draft {
    spec: ModelSpec,
    bodies: Vec<Origin>,
    joints: Vec<Origin>,
    muscles: Vec<Origin>,
    contacts: Vec<Origin>,
    materials: Vec<Origin>,
    passive: Vec<Origin>,
    actuators: Vec<Origin>,
    pose: HashMap<String, Origin>,
    /// Where the integration settings were last set (the base or a patch that changed them).
    integration: Origin,
    /// Where the friction transition velocity was last set: the base's `environment`, or the top
    /// of a patch that changed it (both hold it as a field of that name).
    environment: Origin,
    top: Origin,
}

const RIGHT: &str = "_r";
const LEFT: &str = "_l";

fn mirror_name(name: &str) -> String {
    match name.strip_suffix(RIGHT) {
        Some(stem) => format!("{stem}{LEFT}"),
        None => name.to_string(),
    }
}

fn mirror_point(p: [f64; 3]) -> [f64; 3] {
    [p[0], p[1], -p[2]]
}

/// Rotation axes are pseudo-vectors: reflecting z keeps flexion (z) and flips adduction (x) and
/// rotation (y); translation axes reflect like points.
fn mirror_axis(kind: DofKind, a: [f64; 3]) -> [f64; 3] {
    match kind {
        DofKind::Rotation => [-a[0], -a[1], a[2]],
        DofKind::Translation => mirror_point(a),
    }
}

fn mirrored_body(b: &BodySpec) -> BodySpec {
    BodySpec {
        name: mirror_name(&b.name),
        mirror: false,
        ..b.clone()
    }
}

fn mirrored_joint(j: &JointSpec) -> JointSpec {
    JointSpec {
        name: mirror_name(&j.name),
        parent: mirror_name(&j.parent),
        child: mirror_name(&j.child),
        pos_in_parent: mirror_point(j.pos_in_parent),
        pos_in_child: mirror_point(j.pos_in_child),
        dofs: j
            .dofs
            .iter()
            .map(|d| super::spec::DofSpec {
                name: mirror_name(&d.name),
                axis: mirror_axis(d.kind, d.axis),
                ..d.clone()
            })
            .collect(),
        mirror: false,
    }
}

fn mirrored_muscle(m: &MuscleSpec) -> MuscleSpec {
    MuscleSpec {
        name: mirror_name(&m.name),
        path: m
            .path
            .iter()
            .map(|p| super::spec::PathPoint(mirror_name(&p.0), mirror_point(p.1)))
            .collect(),
        mirror: false,
        ..m.clone()
    }
}

fn mirrored_contact(c: &ContactSpec) -> ContactSpec {
    let shape = match &c.shape {
        ShapeSpec::Capsule {
            radius,
            length,
            axis,
        } => ShapeSpec::Capsule {
            radius: *radius,
            length: *length,
            axis: mirror_point(*axis),
        },
        s => s.clone(),
    };
    ContactSpec {
        name: mirror_name(&c.name),
        body: mirror_name(&c.body),
        group: mirror_name(&c.group),
        pos: mirror_point(c.pos),
        shape,
        mirror: false,
        material: c.material.clone(),
    }
}

/// Expands `mirror: true` entries into right + left pairs, keeping origins.
fn expand<T: Clone>(
    items: Vec<Located<T>>,
    name: impl Fn(&T) -> &str,
    mirrored: impl Fn(&T) -> Option<T>,
    sources: &Sources,
    errors: &mut Vec<Diagnostic>,
) -> Vec<Located<T>> {
    let mut out = Vec::with_capacity(items.len() * 2);
    for entry in items {
        let twin = mirrored(&entry.item);
        if twin.is_some() && !name(&entry.item).ends_with(RIGHT) {
            errors.push(sources.diagnostic(
                Severity::Error,
                entry.origin,
                format!(
                    "`{}` has `mirror: true`, which needs a right-side name ending in `_r`",
                    name(&entry.item)
                ),
            ));
        }
        let origin = entry.origin;
        out.push(entry);
        if let Some(item) = twin {
            out.push(Located { item, origin });
        }
    }
    out
}

fn locate_all<T>(
    items: &[T],
    name: impl Fn(&T) -> &str,
    sources: &Sources,
    file: usize,
) -> Vec<Origin> {
    let mut counts: HashMap<String, usize> = HashMap::new();
    items
        .iter()
        .map(|it| {
            let n = name(it).to_string();
            let nth = counts.entry(n.clone()).or_default();
            let o = sources.entry(file, &n, *nth);
            *nth += 1;
            o
        })
        .collect()
}

fn parse_file(path: &Path, sources: &mut Sources) -> Result<(ModelFile, usize), Vec<Diagnostic>> {
    let text = crate::output::read_input(path).map_err(|e| {
        vec![Diagnostic {
            severity: Severity::Error,
            file: path.to_path_buf(),
            line: 1,
            column: 1,
            message: format!("cannot read model file: {e}"),
        }]
    })?;
    let parsed: Result<ModelFile, _> = ron_options().from_str(&text);
    sources.files.push((path.to_path_buf(), text));
    let file = sources.files.len() - 1;
    match parsed {
        Ok(m) => Ok((m, file)),
        Err(e) => Err(vec![Diagnostic {
            severity: Severity::Error,
            file: path.to_path_buf(),
            line: e.span.start.line,
            column: e.span.start.col,
            message: match &e.code {
                // Not even the right kind of file: say so without echoing its first word.
                ron::Error::NoSuchEnumVariant { outer, .. }
                    if outer.as_deref() == Some("ModelFile") =>
                {
                    "not a model file: it does not start with `Model(` or `ModelPatch(` (see scenarios/models/)".to_string()
                }
                code => format!(
                    "{code} (expected a `Model(...)` or `ModelPatch(...)` as in scenarios/models/)"
                ),
            },
        }]),
    }
}

fn draft_from_spec(spec: ModelSpec, file: usize, sources: &Sources) -> Draft {
    let bodies = locate_all(&spec.bodies, |b| &b.name, sources, file);
    let joints = locate_all(&spec.joints, |j| &j.name, sources, file);
    let muscles = locate_all(&spec.muscles, |m| &m.name, sources, file);
    let contacts = locate_all(&spec.contacts, |c| &c.name, sources, file);
    let materials = locate_all(&spec.materials, |m| &m.name, sources, file);
    let top = Origin { file, offset: 0 };
    let key_origin = |section: &str, key: &str| {
        let sec = sources.field(top, section);
        sources.quoted(sec, key)
    };
    let passive = spec
        .passive_joints
        .iter()
        .map(|p| key_origin("passive_joints", &p.dof))
        .collect();
    let actuators = spec
        .actuators
        .iter()
        .map(|a| key_origin("actuators", &a.dof))
        .collect();
    let pose = spec
        .initial_pose
        .keys()
        .map(|k| (k.clone(), key_origin("initial_pose", k)))
        .collect();
    Draft {
        spec,
        bodies,
        joints,
        muscles,
        contacts,
        materials,
        passive,
        actuators,
        pose,
        integration: sources.field(top, "integration"),
        environment: sources.field(top, "environment"),
        top,
    }
}

fn zip_located<T: Clone>(items: &[T], origins: &[Origin]) -> Vec<Located<T>> {
    items
        .iter()
        .zip(origins)
        .map(|(item, &origin)| Located {
            item: item.clone(),
            origin,
        })
        .collect()
}

fn unzip_located<T>(items: Vec<Located<T>>) -> (Vec<T>, Vec<Origin>) {
    items.into_iter().map(|l| (l.item, l.origin)).unzip()
}

fn expand_mirrors(d: &mut Draft, sources: &Sources, errors: &mut Vec<Diagnostic>) {
    let (b, bo) = unzip_located(expand(
        zip_located(&d.spec.bodies, &d.bodies),
        |b: &BodySpec| &b.name,
        |b| b.mirror.then(|| mirrored_body(b)),
        sources,
        errors,
    ));
    let (j, jo) = unzip_located(expand(
        zip_located(&d.spec.joints, &d.joints),
        |j: &JointSpec| &j.name,
        |j| j.mirror.then(|| mirrored_joint(j)),
        sources,
        errors,
    ));
    let (m, mo) = unzip_located(expand(
        zip_located(&d.spec.muscles, &d.muscles),
        |m: &MuscleSpec| &m.name,
        |m| m.mirror.then(|| mirrored_muscle(m)),
        sources,
        errors,
    ));
    let (c, co) = unzip_located(expand(
        zip_located(&d.spec.contacts, &d.contacts),
        |c: &ContactSpec| &c.name,
        |c| c.mirror.then(|| mirrored_contact(c)),
        sources,
        errors,
    ));
    d.spec.bodies = b
        .into_iter()
        .map(|x| BodySpec { mirror: false, ..x })
        .collect();
    d.spec.joints = j
        .into_iter()
        .map(|x| JointSpec { mirror: false, ..x })
        .collect();
    d.spec.muscles = m
        .into_iter()
        .map(|x| MuscleSpec { mirror: false, ..x })
        .collect();
    d.spec.contacts = c
        .into_iter()
        .map(|x| ContactSpec { mirror: false, ..x })
        .collect();
    d.bodies = bo;
    d.joints = jo;
    d.muscles = mo;
    d.contacts = co;
}

/// How many patches deep a model file may be: the continuation's models are chains of a dozen
/// patches (a test variant of one adds more); deeper is taken for a patch that names itself.
pub const MAX_PATCH_DEPTH: usize = 32;

/// Shortest accepted time step (s): below it a rise costs millions of steps.
pub const MIN_TIME_STEP: f64 = 1e-5;

/// Largest body mass (kg) and principal moment of inertia (kg·m²) a model may give: far above any
/// human segment or prosthesis, far below what overflows the dynamics.
pub const MAX_BODY_MASS: f64 = 1000.0;
/// See [`MAX_BODY_MASS`].
pub const MAX_BODY_INERTIA: f64 = 1000.0;
/// How far outside its range an initial pose value may lie with a warning (deg for rotations, m
/// for translations); further is an error.
pub const POSE_OUTSIDE_RANGE_DEG: f64 = 10.0;
/// See [`POSE_OUTSIDE_RANGE_DEG`].
pub const POSE_OUTSIDE_RANGE_M: f64 = 0.05;
/// Largest joint offset from a body's centre of mass (m).
pub const MAX_OFFSET: f64 = 10.0;

/// Longest accepted time step (s): stiff contacts and short-tendon muscles need at most this.
pub const MAX_TIME_STEP: f64 = 5e-3;

/// Most rapier solver substeps per step.
pub const MAX_SUBSTEPS: usize = 64;

fn load_draft(path: &Path, sources: &mut Sources, depth: usize) -> Result<Draft, Vec<Diagnostic>> {
    let (file, idx) = parse_file(path, sources)?;
    let mut errors = Vec::new();
    match file {
        ModelFile::Model(spec) => {
            let mut draft = draft_from_spec(spec, idx, sources);
            expand_mirrors(&mut draft, sources, &mut errors);
            if errors.is_empty() {
                Ok(draft)
            } else {
                Err(errors)
            }
        }
        ModelFile::ModelPatch(patch) => {
            let top = Origin {
                file: idx,
                offset: 0,
            };
            if depth > MAX_PATCH_DEPTH {
                return Err(vec![sources.diagnostic(
                    Severity::Error,
                    sources.field(top, "base"),
                    format!(
                        "patch chain deeper than {MAX_PATCH_DEPTH} files (does a patch name \
                         itself as its base?)"
                    ),
                )]);
            }
            let base_path = path.parent().unwrap_or(Path::new(".")).join(&patch.base);
            let mut draft = load_draft(&base_path, sources, depth + 1).map_err(|mut e| {
                e.insert(
                    0,
                    sources.diagnostic(
                        Severity::Error,
                        sources.field(top, "base"),
                        format!("base model `{}` could not be loaded:", base_path.display()),
                    ),
                );
                e
            })?;
            apply_patch(&mut draft, patch, idx, sources, &mut errors);
            if errors.is_empty() {
                Ok(draft)
            } else {
                Err(errors)
            }
        }
    }
}

fn apply_patch(
    d: &mut Draft,
    patch: ModelPatch,
    file: usize,
    sources: &Sources,
    errors: &mut Vec<Diagnostic>,
) {
    let top = Origin { file, offset: 0 };
    let err = |errors: &mut Vec<Diagnostic>, at: Origin, msg: String| {
        errors.push(sources.diagnostic(Severity::Error, at, msg));
    };
    d.spec.name = patch.name.clone();
    let bodies_sec = sources.field(top, "bodies");
    for u in &patch.bodies {
        let at = sources.quoted(bodies_sec, &u.name);
        match d.spec.bodies.iter().position(|b| b.name == u.name) {
            Some(i) => {
                if let Some(m) = u.mass {
                    d.spec.bodies[i].mass = m;
                }
                if let Some(inertia) = u.inertia {
                    d.spec.bodies[i].inertia = inertia;
                }
                d.bodies[i] = at;
            }
            None => err(
                errors,
                at,
                format!("unknown body `{}`: the base model has no such body", u.name),
            ),
        }
    }
    let sec = sources.field(top, "remove_muscles");
    for name in &patch.remove_muscles {
        match d.spec.muscles.iter().position(|m| &m.name == name) {
            Some(i) => {
                d.spec.muscles.remove(i);
                d.muscles.remove(i);
            }
            None => err(
                errors,
                sources.quoted(sec, name),
                format!("cannot remove unknown muscle `{name}`: the base model has no such muscle"),
            ),
        }
    }
    let sec = sources.field(top, "muscles");
    for u in &patch.muscles {
        let at = sources.quoted(sec, &u.name);
        match d.spec.muscles.iter().position(|m| m.name == u.name) {
            Some(i) => {
                let m = &mut d.spec.muscles[i];
                if let Some(v) = u.max_isometric_force {
                    m.max_isometric_force = v;
                }
                if let Some(v) = u.optimal_fibre_length {
                    m.optimal_fibre_length = v;
                }
                if let Some(v) = u.tendon_slack_length {
                    m.tendon_slack_length = v;
                }
                if let Some(v) = u.pennation_angle {
                    m.pennation_angle = v;
                }
                if let Some(p) = &u.path {
                    m.path = p.clone();
                }
                d.muscles[i] = at;
            }
            None => err(
                errors,
                at,
                format!(
                    "unknown muscle `{}`: the base model has no such muscle",
                    u.name
                ),
            ),
        }
    }
    let added = locate_all(&patch.add_muscles, |m| &m.name, sources, file);
    let added = expand(
        zip_located(&patch.add_muscles, &added),
        |m: &MuscleSpec| &m.name,
        |m| m.mirror.then(|| mirrored_muscle(m)),
        sources,
        errors,
    );
    for l in added {
        d.spec.muscles.push(MuscleSpec {
            mirror: false,
            ..l.item
        });
        d.muscles.push(l.origin);
    }
    let sec = sources.field(top, "remove_contacts");
    for name in &patch.remove_contacts {
        match d.spec.contacts.iter().position(|c| &c.name == name) {
            Some(i) => {
                d.spec.contacts.remove(i);
                d.contacts.remove(i);
            }
            None => err(
                errors,
                sources.quoted(sec, name),
                format!(
                    "cannot remove unknown contact `{name}`: the base model has no such contact"
                ),
            ),
        }
    }
    let added = locate_all(&patch.add_contacts, |c| &c.name, sources, file);
    let added = expand(
        zip_located(&patch.add_contacts, &added),
        |c: &ContactSpec| &c.name,
        |c| c.mirror.then(|| mirrored_contact(c)),
        sources,
        errors,
    );
    for l in added {
        d.spec.contacts.push(ContactSpec {
            mirror: false,
            ..l.item
        });
        d.contacts.push(l.origin);
    }
    let added = locate_all(&patch.add_materials, |m| &m.name, sources, file);
    for (m, o) in patch.add_materials.iter().zip(added) {
        d.spec.materials.push(m.clone());
        d.materials.push(o);
    }
    let sec = sources.field(top, "add_passive_joints");
    for p in &patch.add_passive_joints {
        d.spec.passive_joints.push(p.clone());
        d.passive.push(sources.quoted(sec, &p.dof));
    }
    let sec = sources.field(top, "add_actuators");
    for a in &patch.add_actuators {
        d.spec.actuators.push(a.clone());
        d.actuators.push(sources.quoted(sec, &a.dof));
    }
    let sec = sources.field(top, "initial_pose");
    for (k, v) in &patch.initial_pose {
        d.spec.initial_pose.insert(k.clone(), *v);
        d.pose.insert(k.clone(), sources.quoted(sec, k));
    }
    let (int, new) = (&mut d.spec.integration, &patch.integration);
    if new.time_step.is_some()
        || new.substeps.is_some()
        || new.joints.is_some()
        || new.friction.is_some()
        || new.dynamics.is_some()
        || new.fibre.is_some()
    {
        d.integration = sources.field(top, "integration");
    }
    int.time_step = new.time_step.unwrap_or(int.time_step);
    int.substeps = new.substeps.unwrap_or(int.substeps);
    int.joints = new.joints.unwrap_or(int.joints);
    int.friction = new.friction.unwrap_or(int.friction);
    int.dynamics = new.dynamics.unwrap_or(int.dynamics);
    int.fibre = new.fibre.unwrap_or(int.fibre);
    if let Some(v_t) = patch.friction_transition_velocity {
        d.spec.environment.friction_transition_velocity = v_t;
        d.environment = top;
    }
}

/// Loads, patches, mirrors, validates and resolves a model file.
pub fn load_model(path: &Path) -> Result<LoadedModel, LoadError> {
    let mut sources = Sources::default();
    let draft =
        load_draft(path, &mut sources, 0).map_err(|diagnostics| LoadError { diagnostics })?;
    resolve(draft, &sources)
}

struct Checker<'a> {
    sources: &'a Sources,
    errors: Vec<Diagnostic>,
    warnings: Vec<Diagnostic>,
}

impl Checker<'_> {
    fn error(&mut self, at: Origin, msg: String) {
        self.errors
            .push(self.sources.diagnostic(Severity::Error, at, msg));
    }

    fn warn(&mut self, at: Origin, msg: String) {
        self.warnings
            .push(self.sources.diagnostic(Severity::Warning, at, msg));
    }

    /// Checks that a value is finite and strictly positive.
    fn positive(&mut self, at: Origin, field: &str, what: &str, value: f64, unit: &str) -> bool {
        if value.is_finite() && value > 0.0 {
            return true;
        }
        let at = self.sources.field(at, field);
        self.error(
            at,
            format!("{what}: `{field}` must be a positive number of {unit}, found {value:?}"),
        );
        false
    }

    /// Checks that a value is finite and within [lo, hi].
    #[allow(clippy::too_many_arguments)]
    fn within(
        &mut self,
        at: Origin,
        field: &str,
        what: &str,
        value: f64,
        (lo, hi): (f64, f64),
        unit: &str,
    ) -> bool {
        if value.is_finite() && (lo..=hi).contains(&value) {
            return true;
        }
        let at = self.sources.field(at, field);
        self.error(
            at,
            format!("{what}: `{field}` must be between {lo} and {hi} {unit}, found {value:?}"),
        );
        false
    }

    /// Checks that a value is finite and not negative.
    fn non_negative(&mut self, at: Origin, field: &str, what: &str, value: f64, unit: &str) {
        if !(value.is_finite() && value >= 0.0) {
            let at = self.sources.field(at, field);
            self.error(
                at,
                format!(
                    "{what}: `{field}` must be zero or a positive number of {unit}, found {value}"
                ),
            );
        }
    }

    /// Checks that every component is finite.
    fn finite(&mut self, at: Origin, field: &str, what: &str, values: &[f64]) -> bool {
        if values.iter().all(|v| v.is_finite()) {
            return true;
        }
        let at = self.sources.field(at, field);
        self.error(
            at,
            format!("{what}: `{field}` must contain finite numbers, found {values:?}"),
        );
        false
    }

    fn unique(&mut self, kind: &str, names: &[&str], origins: &[Origin]) -> HashMap<String, usize> {
        let mut map = HashMap::new();
        for (i, (&n, &o)) in names.iter().zip(origins).enumerate() {
            if map.insert(n.to_string(), i).is_some() {
                self.error(
                    o,
                    format!("duplicate {kind} name `{n}`: every {kind} needs a unique name"),
                );
            }
        }
        map
    }
}

fn vec3(a: [f64; 3]) -> Vector3<f64> {
    Vector3::new(a[0], a[1], a[2])
}

fn resolve(d: Draft, sources: &Sources) -> Result<LoadedModel, LoadError> {
    let mut c = Checker {
        sources,
        errors: Vec::new(),
        warnings: Vec::new(),
    };
    let s = &d.spec;

    // Bodies.
    let body_names: Vec<&str> = s.bodies.iter().map(|b| b.name.as_str()).collect();
    let body_idx = c.unique("body", &body_names, &d.bodies);
    let mut bodies = Vec::new();
    for (b, &o) in s.bodies.iter().zip(&d.bodies) {
        let what = format!("body `{}`", b.name);
        if b.name == "ground" {
            c.error(
                o,
                "`ground` is reserved for the world and cannot be a body name".into(),
            );
        }
        if c.positive(o, "mass", &what, b.mass, "kg") {
            c.within(o, "mass", &what, b.mass, (0.0, MAX_BODY_MASS), "kg");
        }
        let ok = b.inertia.iter().all(|&v| {
            c.positive(o, "inertia", &what, v, "kg·m²")
                && c.within(o, "inertia", &what, v, (0.0, MAX_BODY_INERTIA), "kg·m²")
        });
        if ok {
            let mut i = b.inertia;
            i.sort_by(f64::total_cmp);
            if i[2] > i[0] + i[1] {
                let at = sources.field(o, "inertia");
                c.warn(at, format!(
                    "{what}: largest principal moment {} exceeds the sum of the other two ({}); no real body has this inertia",
                    i[2], i[0] + i[1]
                ));
            }
        }
        bodies.push(Body {
            name: b.name.clone(),
            mass: b.mass,
            inertia: vec3(b.inertia),
        });
    }
    let body_of = |c: &mut Checker, at: Origin, name: &str, what: &str| -> Option<usize> {
        let found = body_idx.get(name).copied();
        if found.is_none() {
            let at = sources.quoted(at, name);
            let mut known: Vec<&str> = body_idx.keys().map(String::as_str).collect();
            known.sort_unstable();
            c.error(
                at,
                format!(
                    "{what}: unknown body `{name}` (known bodies: {})",
                    known.join(", ")
                ),
            );
        }
        found
    };

    // Joints and DoFs.
    let joint_names: Vec<&str> = s.joints.iter().map(|j| j.name.as_str()).collect();
    c.unique("joint", &joint_names, &d.joints);
    let mut dof_names = Vec::new();
    let mut dof_origins = Vec::new();
    for (j, &o) in s.joints.iter().zip(&d.joints) {
        for dof in &j.dofs {
            dof_names.push(dof.name.as_str());
            dof_origins.push(sources.quoted(o, &dof.name));
        }
    }
    c.unique("DoF", &dof_names, &dof_origins);
    let mut parent_of: HashMap<usize, usize> = HashMap::new();
    let mut roots = Vec::new();
    let mut joint_bodies = Vec::new();
    for (ji, (j, &o)) in s.joints.iter().zip(&d.joints).enumerate() {
        let what = format!("joint `{}`", j.name);
        let child = if j.child == "ground" {
            c.error(
                sources.field(o, "child"),
                format!("{what}: `ground` cannot be a child"),
            );
            None
        } else {
            body_of(&mut c, sources.field(o, "child"), &j.child, &what)
        };
        let parent = if j.parent == "ground" {
            roots.push(ji);
            Some(None)
        } else {
            body_of(&mut c, sources.field(o, "parent"), &j.parent, &what).map(Some)
        };
        if let Some(ch) = child
            && let Some(prev) = parent_of.insert(ch, ji)
        {
            c.error(o, format!(
                    "{what}: body `{}` already has parent joint `{}`; the joint graph must be a tree (one parent per body)",
                    j.child, s.joints[prev].name
                ));
        }
        for (field, offset) in [
            ("pos_in_parent", &j.pos_in_parent),
            ("pos_in_child", &j.pos_in_child),
        ] {
            if c.finite(o, field, &what, offset) && offset.iter().any(|v| v.abs() > MAX_OFFSET) {
                let at = sources.field(o, field);
                c.error(
                    at,
                    format!("{what}: `{field}` must lie within {MAX_OFFSET} m of the body, found {offset:?}"),
                );
            }
        }
        joint_bodies.push((parent, child));
    }
    if roots.len() != 1 {
        c.error(
            d.top,
            format!(
                "the joint graph must have exactly one root joint with parent `ground`, found {}",
                roots.len()
            ),
        );
    }
    // Order joints parents-first by walking the tree from the root.
    let mut order = Vec::new();
    if let [root] = roots[..] {
        let mut stack = vec![root];
        let mut visited = HashSet::new();
        while let Some(ji) = stack.pop() {
            if !visited.insert(ji) {
                continue;
            }
            order.push(ji);
            if let (_, Some(child)) = joint_bodies[ji] {
                let mut kids: Vec<usize> = joint_bodies
                    .iter()
                    .enumerate()
                    .filter(|(_, (p, _))| *p == Some(Some(child)))
                    .map(|(k, _)| k)
                    .collect();
                kids.reverse();
                stack.extend(kids);
            }
        }
        for (bi, b) in s.bodies.iter().enumerate() {
            let reached = order.iter().any(|&ji| joint_bodies[ji].1 == Some(bi));
            if !reached && c.errors.is_empty() {
                c.error(d.bodies[bi], format!(
                    "body `{}` is not connected to ground through the joints: the joint graph is not a tree rooted at ground (a loop, or a missing joint)",
                    b.name
                ));
            }
        }
    }
    let mut joints = Vec::new();
    let mut dofs: Vec<Dof> = Vec::new();
    let mut dof_remap = HashMap::new();
    for &ji in &order {
        let (j, o) = (&s.joints[ji], d.joints[ji]);
        let what = format!("joint `{}`", j.name);
        let (Some(parent), Some(child)) = joint_bodies[ji] else {
            continue;
        };
        let rotations: Vec<_> = j
            .dofs
            .iter()
            .filter(|x| x.kind == DofKind::Rotation)
            .collect();
        let translations = j.dofs.len() - rotations.len();
        let kind = match (parent.is_none(), rotations.len(), translations) {
            (true, 3, 3) if j.dofs[..3].iter().all(|x| x.kind == DofKind::Translation) => {
                JointKind::Free
            }
            (_, 3, 0) => JointKind::Spherical,
            (_, 1, 0) => JointKind::Revolute,
            _ => {
                c.error(sources.field(o, "dofs"), format!(
                    "{what}: unsupported DoFs; expected 1 rotation (hinge) or 3 rotations (ball), or for a free root joint from ground 3 translations followed by 3 rotations"
                ));
                JointKind::Revolute
            }
        };
        let mut indices = Vec::new();
        for dof in &j.dofs {
            let at = sources.quoted(o, &dof.name);
            let dwhat = format!("DoF `{}`", dof.name);
            let mut axis = vec3(dof.axis);
            if !c.finite(at, "axis", &dwhat, &dof.axis) || axis.norm() < 1e-12 {
                c.error(
                    sources.field(at, "axis"),
                    format!("{dwhat}: `axis` must be a non-zero direction"),
                );
                axis = Vector3::z();
            }
            axis.normalize_mut();
            let scale = match dof.kind {
                DofKind::Rotation => std::f64::consts::PI / 180.0,
                DofKind::Translation => 1.0,
            };
            let range = dof.range.map(|(lo, hi)| (lo * scale, hi * scale));
            if let Some((lo, hi)) = dof.range
                && (!(lo.is_finite() && hi.is_finite()) || lo > hi)
            {
                c.error(
                    sources.field(at, "range"),
                    format!(
                        "{dwhat}: `range` must be (min, max) with min <= max, found ({lo}, {hi})"
                    ),
                );
            }
            let limit_stiffness = dof.limit_stiffness.unwrap_or(s.ligaments.stiffness);
            let limit_damping = dof.limit_damping.unwrap_or(s.ligaments.damping);
            // A default from `ligaments` is checked once, at its own line, below.
            if let Some(k) = dof.limit_stiffness {
                c.non_negative(at, "limit_stiffness", &dwhat, k, "Nm/rad");
            }
            if let Some(d) = dof.limit_damping {
                c.non_negative(at, "limit_damping", &dwhat, d, "s/rad");
            }
            c.non_negative(at, "damping", &dwhat, dof.damping, "Nm·s/rad");
            dof_remap.insert(dof.name.clone(), dofs.len());
            indices.push(dofs.len());
            dofs.push(Dof {
                name: dof.name.clone(),
                joint: joints.len(),
                kind: dof.kind,
                axis,
                range,
                limit_stiffness,
                limit_damping,
                damping: dof.damping,
                initial: 0.0,
            });
        }
        if kind == JointKind::Spherical || kind == JointKind::Free {
            let axes: Vec<Vector3<f64>> = indices
                .iter()
                .filter(|&&k| dofs[k].kind == DofKind::Rotation)
                .map(|&k| dofs[k].axis)
                .collect();
            let orthogonal =
                (0..3).all(|a| ((a + 1)..3).all(|b| axes[a].dot(&axes[b]).abs() < 1e-9));
            if !orthogonal {
                c.error(
                    sources.field(o, "dofs"),
                    format!("{what}: the three rotation axes must be mutually perpendicular"),
                );
            }
        }
        joints.push(Joint {
            name: j.name.clone(),
            parent,
            child,
            pos_in_parent: vec3(j.pos_in_parent),
            pos_in_child: vec3(j.pos_in_child),
            kind,
            dofs: indices,
        });
    }
    let dof_of = |c: &mut Checker, at: Origin, name: &str, what: &str| -> Option<usize> {
        let found = dof_remap.get(name).copied();
        if found.is_none() {
            c.error(at, format!("{what}: unknown DoF `{name}`"));
        }
        found
    };
    for (k, v) in &s.initial_pose {
        let at = d.pose.get(k).copied().unwrap_or(d.top);
        if let Some(i) = dof_of(&mut c, at, k, "initial_pose") {
            if v.is_finite() {
                dofs[i].initial = *v;
                if let Some((lo, hi)) = dofs[i].range
                    && !(lo..=hi).contains(v)
                {
                    let (value, lo, hi, unit, slack) = match dofs[i].kind {
                        DofKind::Rotation => (
                            v.to_degrees(),
                            lo.to_degrees(),
                            hi.to_degrees(),
                            "deg",
                            POSE_OUTSIDE_RANGE_DEG,
                        ),
                        DofKind::Translation => (*v, lo, hi, "m", POSE_OUTSIDE_RANGE_M),
                    };
                    let message = format!(
                        "initial_pose: `{k}` = {value:.3} {unit} lies outside its range {lo:.3} to {hi:.3} {unit}"
                    );
                    if value < lo - slack || value > hi + slack {
                        c.error(at, format!("{message} by more than {slack} {unit}"));
                    } else {
                        c.warn(
                            at,
                            format!("{message}; its limit pushes it back from the first step"),
                        );
                    }
                }
            } else {
                c.error(
                    at,
                    format!("initial_pose: `{k}` must be a finite number (rad or m), found {v}"),
                );
            }
        }
    }

    // Materials.
    let mat_names: Vec<&str> = s.materials.iter().map(|m| m.name.as_str()).collect();
    let mat_idx = c.unique("material", &mat_names, &d.materials);
    let materials: Vec<Material> = s
        .materials
        .iter()
        .zip(&d.materials)
        .map(|(m, &o)| check_material(&mut c, m, o))
        .collect();
    let material_of = |c: &mut Checker, at: Origin, name: &str, what: &str| -> usize {
        mat_idx.get(name).copied().unwrap_or_else(|| {
            c.error(
                sources.quoted(at, name),
                format!("{what}: unknown material `{name}`"),
            );
            0
        })
    };

    // Muscles.
    let muscle_names: Vec<&str> = s.muscles.iter().map(|m| m.name.as_str()).collect();
    c.unique("muscle", &muscle_names, &d.muscles);
    let md = &s.muscle_dynamics;
    let mut muscles = Vec::new();
    for (m, &o) in s.muscles.iter().zip(&d.muscles) {
        let what = format!("muscle `{}`", m.name);
        c.positive(o, "max_isometric_force", &what, m.max_isometric_force, "N");
        let lopt_ok = c.positive(
            o,
            "optimal_fibre_length",
            &what,
            m.optimal_fibre_length,
            "m",
        );
        c.positive(o, "tendon_slack_length", &what, m.tendon_slack_length, "m");
        if !(m.pennation_angle.is_finite() && (0.0..1.5).contains(&m.pennation_angle)) {
            c.error(
                sources.field(o, "pennation_angle"),
                format!(
                    "{what}: `pennation_angle` must be in [0, 1.5) rad, found {}",
                    m.pennation_angle
                ),
            );
        }
        if m.path.len() < 2 {
            c.error(
                sources.field(o, "path"),
                format!(
                    "{what}: `path` needs at least two points (origin and insertion), found {}",
                    m.path.len()
                ),
            );
        }
        let mut path = Vec::new();
        for p in &m.path {
            c.finite(o, "path", &what, &p.1);
            if let Some(b) = body_of(
                &mut c,
                sources.field(o, "path"),
                &p.0,
                &format!("{what} path point"),
            ) {
                path.push(PathPoint {
                    body: b,
                    pos: vec3(p.1),
                });
            }
        }
        let rigid =
            lopt_ok && m.tendon_slack_length < md.rigid_tendon_below_ratio * m.optimal_fibre_length;
        muscles.push(Muscle {
            name: m.name.clone(),
            max_isometric_force: m.max_isometric_force,
            optimal_fibre_length: m.optimal_fibre_length,
            tendon_slack_length: m.tendon_slack_length,
            pennation_angle: m.pennation_angle,
            path,
            rigid_tendon: rigid,
        });
    }

    // Contacts.
    let contact_names: Vec<&str> = s.contacts.iter().map(|x| x.name.as_str()).collect();
    c.unique("contact", &contact_names, &d.contacts);
    let mut contact_groups: Vec<String> = Vec::new();
    let mut contacts = Vec::new();
    for (k, &o) in s.contacts.iter().zip(&d.contacts) {
        let what = format!("contact `{}`", k.name);
        let body = body_of(&mut c, sources.field(o, "body"), &k.body, &what);
        let material = material_of(&mut c, sources.field(o, "material"), &k.material, &what);
        c.finite(o, "pos", &what, &k.pos);
        let shape = match &k.shape {
            ShapeSpec::Sphere { radius } => {
                c.positive(o, "radius", &what, *radius, "m");
                Shape::Sphere { radius: *radius }
            }
            ShapeSpec::Capsule {
                radius,
                length,
                axis,
            } => {
                c.positive(o, "radius", &what, *radius, "m");
                c.non_negative(o, "length", &what, *length, "m");
                let a = vec3(*axis);
                if !c.finite(o, "axis", &what, axis) || a.norm() < 1e-12 {
                    c.error(
                        sources.field(o, "axis"),
                        format!("{what}: `axis` must be a non-zero direction"),
                    );
                }
                Shape::Capsule {
                    radius: *radius,
                    half_length: 0.5 * length,
                    axis: a.try_normalize(0.0).unwrap_or(Vector3::z()),
                }
            }
        };
        let group = contact_groups
            .iter()
            .position(|g| *g == k.group)
            .unwrap_or_else(|| {
                contact_groups.push(k.group.clone());
                contact_groups.len() - 1
            });
        if let Some(body) = body {
            contacts.push(Contact {
                name: k.name.clone(),
                body,
                shape,
                pos: vec3(k.pos),
                material,
                group,
            });
        }
    }

    // Environment.
    let env_at = sources.field(d.top, "environment");
    let ground_material = material_of(
        &mut c,
        env_at,
        &s.environment.ground_material,
        "environment",
    );
    let chair = s.environment.chair.as_ref().map(|ch| {
        let at = sources.field(env_at, "chair");
        c.finite(at, "centre", "chair", &ch.centre);
        for &v in &ch.size {
            c.positive(at, "size", "chair", v, "m");
        }
        Chair {
            centre: vec3(ch.centre),
            half_extents: vec3(ch.size) * 0.5,
            material: material_of(&mut c, sources.field(at, "material"), &ch.material, "chair"),
        }
    });
    c.positive(
        d.environment,
        "friction_transition_velocity",
        "environment",
        s.environment.friction_transition_velocity,
        "m/s",
    );

    // Actuators and passive joints.
    let mut actuators = Vec::new();
    for (a, &o) in s.actuators.iter().zip(&d.actuators) {
        if let Some(dof) = dof_of(&mut c, o, &a.dof, "actuator") {
            c.positive(
                o,
                "max_torque",
                &format!("actuator on `{}`", a.dof),
                a.max_torque,
                "Nm",
            );
            actuators.push(Actuator {
                dof,
                max_torque: a.max_torque,
            });
        }
    }
    let mut passive_joints: Vec<PassiveJoint> = Vec::new();
    for (p, &o) in s.passive_joints.iter().zip(&d.passive) {
        if let Some(pj) = check_passive(&mut c, p, o, &dof_of, &dofs) {
            if passive_joints.iter().any(|other| other.dof == pj.dof) {
                c.error(
                    o,
                    format!("passive joint on `{}`: that DoF already has a passive joint; give it one spring and damper", p.dof),
                );
            }
            passive_joints.push(pj);
        }
    }

    // Global settings.
    let ligaments_at = sources.field(d.top, "ligaments");
    c.non_negative(
        ligaments_at,
        "stiffness",
        "ligaments",
        s.ligaments.stiffness,
        "Nm/rad",
    );
    c.non_negative(
        ligaments_at,
        "damping",
        "ligaments",
        s.ligaments.damping,
        "s/rad",
    );
    let g_at = sources.field(d.top, "gravity");
    if !(s.gravity.is_finite() && s.gravity >= 0.0) {
        c.error(
            g_at,
            format!(
                "`gravity` must be a non-negative number of m/s², found {}",
                s.gravity
            ),
        );
    }
    let int_at = d.integration;
    let dt = s.integration.time_step;
    if !(MIN_TIME_STEP..=MAX_TIME_STEP).contains(&dt) {
        c.error(sources.field(int_at, "time_step"), format!(
            "integration: `time_step` must be between {MIN_TIME_STEP} and {MAX_TIME_STEP} s (1e-3 recommended), found {dt}"
        ));
    }
    use crate::model::{Dynamics, FibreSolver, FrictionIntegration, JointFormulation};
    if s.integration.joints != JointFormulation::Multibody
        && (s.integration.dynamics == Dynamics::Crba
            || s.integration.friction == FrictionIntegration::Implicit)
    {
        c.error(
            sources.field(int_at, "joints"),
            "integration: `joints: Impulse` runs rapier's pipeline: it needs `dynamics: Rapier, friction: Explicit` (the fast step's `Crba` and `Implicit`, also the defaults, work on the multibody)".into(),
        );
    } else if s.integration.friction == FrictionIntegration::Implicit
        && s.integration.dynamics != Dynamics::Crba
    {
        c.error(
            sources.field(int_at, "friction"),
            "integration: `friction: Implicit` needs `dynamics: Crba` (it is solved inside that step)".into(),
        );
    }
    if !(1..=MAX_SUBSTEPS).contains(&s.integration.substeps) {
        c.error(
            sources.field(int_at, "substeps"),
            format!(
                "integration: `substeps` must be between 1 and {MAX_SUBSTEPS}, found {}",
                s.integration.substeps
            ),
        );
    }
    if let FibreSolver::Newton { iterations } = s.integration.fibre
        && !(1..=10).contains(&iterations)
    {
        c.error(
            sources.field(int_at, "fibre"),
            format!("integration: `fibre: Newton(iterations: ..)` must be between 1 and 10, found {iterations}"),
        );
    }
    let md_at = sources.field(d.top, "muscle_dynamics");
    for (field, v, unit) in [
        (
            "max_contraction_velocity",
            md.max_contraction_velocity,
            "l_opt/s",
        ),
        ("activation_rate", md.activation_rate, "1/s"),
        ("deactivation_rate", md.deactivation_rate, "1/s"),
        ("tissue_density", md.tissue_density, "kg/m³"),
        ("specific_tension", md.specific_tension, "Pa"),
    ] {
        c.positive(md_at, field, "muscle_dynamics", v, unit);
    }
    // Excitations run from min_excitation to 1 (every muscle's maximum).
    c.within(
        md_at,
        "min_excitation",
        "muscle_dynamics",
        md.min_excitation,
        (0.0, 0.99),
        "(fraction; the maximum is 1)",
    );
    c.within(
        md_at,
        "initial_activation",
        "muscle_dynamics",
        md.initial_activation,
        (0.0, 1.0),
        "(fraction)",
    );
    c.non_negative(
        md_at,
        "fibre_damping",
        "muscle_dynamics",
        md.fibre_damping,
        "(normalised)",
    );
    c.non_negative(
        md_at,
        "rigid_tendon_below_ratio",
        "muscle_dynamics",
        md.rigid_tendon_below_ratio,
        "(ratio)",
    );
    let settle_at = sources.field(d.top, "settle");
    let settle = if s.settle.dof.is_empty() {
        None
    } else {
        dof_of(&mut c, settle_at, &s.settle.dof, "settle").and_then(|i| {
            if dofs[i].kind != DofKind::Translation {
                c.error(
                    settle_at,
                    format!("settle: `{}` must be a translational DoF", s.settle.dof),
                );
                return None;
            }
            let (lo, hi) = s.settle.search;
            if !(lo.is_finite() && hi.is_finite() && lo < hi) {
                c.error(
                    settle_at,
                    format!(
                        "settle: `search` must be (min, max) with min < max, found ({lo}, {hi})"
                    ),
                );
            }
            c.positive(
                settle_at,
                "load_fraction",
                "settle",
                s.settle.load_fraction,
                "(fraction of body weight)",
            );
            Some((i, s.settle.search, s.settle.load_fraction))
        })
    };

    if !c.errors.is_empty() {
        let mut diagnostics = c.errors;
        diagnostics.extend(c.warnings);
        return Err(LoadError { diagnostics });
    }
    let model = Model {
        name: s.name.clone(),
        gravity: s.gravity,
        bodies,
        joints,
        dofs,
        muscles,
        contacts,
        contact_groups,
        materials,
        ground_material,
        chair,
        friction_transition_velocity: s.environment.friction_transition_velocity,
        actuators,
        passive_joints,
        muscle_dynamics: md.clone(),
        time_step: s.integration.time_step,
        substeps: s.integration.substeps,
        joint_formulation: s.integration.joints,
        friction_integration: s.integration.friction,
        dynamics: s.integration.dynamics,
        fibre_solver: s.integration.fibre,
        settle,
    };
    let mut warnings = c.warnings;
    warnings.extend(slack_tendon_warnings(&model, &d, sources));
    Ok(LoadedModel {
        model,
        spec: d.spec,
        warnings,
    })
}

fn check_material(c: &mut Checker, m: &MaterialSpec, o: Origin) -> Material {
    let what = format!("material `{}`", m.name);
    c.positive(o, "stiffness", &what, m.stiffness, "N/m²");
    c.non_negative(o, "dissipation", &what, m.dissipation, "s/m");
    c.non_negative(
        o,
        "static_friction",
        &what,
        m.static_friction,
        "(coefficient)",
    );
    c.non_negative(
        o,
        "dynamic_friction",
        &what,
        m.dynamic_friction,
        "(coefficient)",
    );
    c.non_negative(o, "viscous_friction", &what, m.viscous_friction, "s/m");
    Material {
        name: m.name.clone(),
        stiffness: m.stiffness,
        dissipation: m.dissipation,
        static_friction: m.static_friction,
        dynamic_friction: m.dynamic_friction,
        viscous_friction: m.viscous_friction,
    }
}

fn check_passive(
    c: &mut Checker,
    p: &PassiveJointSpec,
    o: Origin,
    dof_of: &dyn Fn(&mut Checker, Origin, &str, &str) -> Option<usize>,
    dofs: &[Dof],
) -> Option<PassiveJoint> {
    let what = format!("passive joint on `{}`", p.dof);
    let dof = dof_of(c, o, &p.dof, "passive joint")?;
    if dofs[dof].kind != DofKind::Rotation {
        c.error(o, format!("{what}: the DoF must be a rotation"));
    }
    c.non_negative(
        o,
        "stiffness_nm_per_deg",
        &what,
        p.stiffness_nm_per_deg,
        "Nm/deg",
    );
    c.non_negative(
        o,
        "damping_nms_per_deg",
        &what,
        p.damping_nms_per_deg,
        "Nm·s/deg",
    );
    if let Some(c_decreasing) = p.damping_decreasing_nms_per_deg {
        c.non_negative(
            o,
            "damping_decreasing_nms_per_deg",
            &what,
            c_decreasing,
            "Nm·s/deg",
        );
    }
    c.finite(o, "rest_angle_deg", &what, &[p.rest_angle_deg]);
    let per_rad = 180.0 / std::f64::consts::PI;
    Some(PassiveJoint {
        dof,
        stiffness: p.stiffness_nm_per_deg * per_rad,
        damping: p.damping_nms_per_deg * per_rad,
        damping_decreasing: p.damping_decreasing_nms_per_deg.map(|c| c * per_rad),
        rest_angle: p.rest_angle_deg / per_rad,
    })
}

/// Warns about muscles whose MTU is shorter than the tendon slack length over the whole range of
/// the DoFs they cross (sampled on a grid from the initial pose): such a tendon never transmits force.
fn slack_tendon_warnings(model: &Model, d: &Draft, sources: &Sources) -> Vec<Diagnostic> {
    use super::kinematics::{body_poses, mtu_length};
    let q0 = model.initial_coordinates();
    let mut out = Vec::new();
    for (mi, m) in model.muscles.iter().enumerate() {
        let crossed = model.muscle_dofs(mi);
        let mut longest: f64 = 0.0;
        let samples = 3usize;
        let combos = samples.pow(crossed.len() as u32).min(20_000);
        let mut q = q0.clone();
        for combo in 0..combos {
            let mut k = combo;
            for &dof in &crossed {
                let (lo, hi) = model.dofs[dof].range.unwrap_or((-1.0, 1.0));
                let s = (k % samples) as f64 / (samples - 1) as f64;
                q[dof] = lo + s * (hi - lo);
                k /= samples;
            }
            longest = longest.max(mtu_length(model, mi, &body_poses(model, &q)));
        }
        if longest < m.tendon_slack_length {
            let o = d
                .spec
                .muscles
                .iter()
                .position(|s| s.name == m.name)
                .map_or(d.top, |i| d.muscles[i]);
            out.push(sources.diagnostic(
                Severity::Warning,
                sources.field(o, "tendon_slack_length"),
                format!(
                    "muscle `{}`: tendon slack length {} m exceeds the longest muscle–tendon length {:.4} m over the ranges of the DoFs it crosses; the tendon is slack everywhere and the muscle can never pull",
                    m.name, m.tendon_slack_length, longest
                ),
            ));
        }
    }
    out
}
