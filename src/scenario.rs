//! Scenario files (`scenarios/*.ron`): which model, which reflexes with which initial gains,
//! the objective and the optimiser settings. Loading resolves every name against the model and
//! builds the parameter space and the controller layout; `key=value` overrides change any setting.

use crate::model::Model;
use crate::model::load::{load_model, ron_options};
use crate::objective::{Measures, ObjectiveSpec};
use crate::optim::cmaes::Covariance;
use crate::params::{ParamInit, ParameterSpace};
use crate::reflex::{
    ControllerLayout, MAX_PHASES, MuscleReflexLayout, PhaseIndices, TrunkLayout, VestibularLayout,
    VestibularSource,
};
use serde::{Deserialize, Serialize};
use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::sync::Arc;

/// A muscle reflex: `source` feedback (itself when absent: monosynaptic) excites `target`.
#[derive(Debug, Clone, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct MuscleReflexSpec {
    /// Target muscle.
    pub target: String,
    /// Source muscle (antagonist); None for monosynaptic.
    #[serde(default)]
    pub source: Option<String>,
    /// Neural delay in s.
    pub delay: f64,
    /// Constant excitation (monosynaptic entries only).
    #[serde(default, rename = "C0")]
    pub c0: Option<ParamInit>,
    /// Length gain.
    #[serde(default, rename = "KL")]
    pub kl: Option<ParamInit>,
    /// Velocity gain.
    #[serde(default, rename = "KV")]
    pub kv: Option<ParamInit>,
    /// Force gain.
    #[serde(default, rename = "KF")]
    pub kf: Option<ParamInit>,
}

/// A vestibular reflex on a DoF's value q: u += KP·(P0 − q) + KV·(0 − q̇). The DoF is a pelvis
/// angle (`pelvis_tilt`, rad) in the thesis; a translation (`pelvis_tx`, `pelvis_tz`, m) serves as
/// a stand-in for the centre of mass's place over the feet, and `com_feet_x` / `com_feet_z` (m)
/// sense that place itself: the centre of mass minus the calcanei's midpoint, fore-aft / sideways.
#[derive(Debug, Clone, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct VestibularSpec {
    /// Target muscle.
    pub target: String,
    /// Sensed DoF (`pelvis_tilt`, `pelvis_tz`), or `com_feet_x` / `com_feet_z`.
    pub dof: String,
    /// Delay in s.
    pub delay: f64,
    /// Target value (rad for an angle, m for a translation).
    #[serde(rename = "P0")]
    pub p0: ParamInit,
    /// Position gain.
    #[serde(rename = "KP")]
    pub kp: ParamInit,
    /// Velocity gain.
    #[serde(rename = "KV")]
    pub kv: ParamInit,
}

/// Axis of a body's world orientation (ZXY Euler angles): z sagittal, x frontal, y transverse.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
pub enum Axis {
    /// Rotation about z (sagittal plane: extension/flexion).
    Z,
    /// Rotation about x (frontal plane: bending).
    X,
    /// Rotation about y (transverse plane: rotation).
    Y,
}

/// Trunk PD torque: τ = KP·(P0 − θ) + KV·(0 − ω) from a body's delayed world orientation.
#[derive(Debug, Clone, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct TrunkSpec {
    /// Actuated DoF whose actuator receives the torque.
    pub actuator: String,
    /// Body whose orientation is sensed.
    pub body: String,
    /// Orientation axis.
    pub axis: Axis,
    /// Delay in s.
    pub delay: f64,
    /// Target orientation (rad).
    #[serde(rename = "P0")]
    pub p0: ParamInit,
    /// Position gain (Nm/rad).
    #[serde(rename = "KP")]
    pub kp: ParamInit,
    /// Velocity gain (Nm·s/rad).
    #[serde(rename = "KV")]
    pub kv: ParamInit,
}

/// The two-phase reflex controller.
#[derive(Debug, Clone, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ControllerSpec {
    /// Left and right share gains (names without the side suffix).
    #[serde(default)]
    pub symmetric: bool,
    /// Phase 1 → 2 transition time (s).
    pub transition: ParamInit,
    /// Phase 2 → 3 transition time (s): the start of a standing phase with its own gains
    /// (`phase3.*`, initialised from the `phase2.*` entries of an init file that has no phase 3).
    /// Absent: the thesis's two phases.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub standing_transition: Option<ParamInit>,
    /// L0 of the length feedback.
    #[serde(default = "one")]
    pub length_offset: f64,
    /// Muscle reflexes.
    #[serde(default)]
    pub muscle_reflexes: Vec<MuscleReflexSpec>,
    /// Vestibular reflexes.
    #[serde(default)]
    pub vestibular: Vec<VestibularSpec>,
    /// Trunk PD torques.
    #[serde(default)]
    pub trunk: Vec<TrunkSpec>,
}

fn one() -> f64 {
    1.0
}

/// A passive prosthetic joint whose stiffness (Nm/deg) and damping (Nm·s/deg) are optimised.
#[derive(Debug, Clone, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ProsthesisSpec {
    /// Short name used in parameter names (`knee` → `prosthesis.knee.stiffness`).
    pub name: String,
    /// DoF of a passive joint in the model (`knee_angle_l`).
    pub dof: String,
    /// Stiffness in Nm/deg.
    pub stiffness: ParamInit,
    /// Damping in Nm·s/deg: both ways, or only while the angle increases (knee extension) where
    /// `damping_decreasing` is given.
    pub damping: ParamInit,
    /// Damping in Nm·s/deg while the angle decreases (knee flexion, ankle plantarflexion): a
    /// hydraulic knee's flexion resistance, set apart from its extension resistance. Absent, the
    /// model's passive joint keeps its own (or `damping` acts both ways) and no parameter is
    /// added; left out of a written scenario then, so that older scenarios keep their hash.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub damping_decreasing: Option<ParamInit>,
    /// Rest angle in deg, the angle at which the spring gives no torque: the prosthetist's
    /// alignment (an ankle set in dorsiflexion pushes the shank forward over the foot). Absent,
    /// the model's passive joint keeps its own rest angle and no parameter is added. Left out of
    /// a written scenario when absent, so that older scenarios keep their resolved text and hash
    /// (and their runs resume).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub rest_angle: Option<ParamInit>,
}

/// Optimiser settings.
#[derive(Debug, Clone, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct OptimizerSpec {
    /// Base random seed; batch member k of round r uses a seed derived from it.
    pub seed: u64,
    /// Population λ (None: 4 + ⌊3 ln n⌋).
    #[serde(default)]
    pub population: Option<usize>,
    /// Multiplier on every parameter's initial std (σ0 = rms of the stds).
    #[serde(default = "one")]
    pub std_scale: f64,
    /// Generations per round and member.
    pub generations: u64,
    /// Independent optimisations per round.
    #[serde(default = "one_usize")]
    pub batch: usize,
    /// Rounds; each starts from the best of the previous round's batch.
    #[serde(default = "one_usize")]
    pub rounds: usize,
    /// Stop a member when its best improved by less than `min_improvement` (relative) over
    /// `stall_generations` generations (0: never).
    #[serde(default)]
    pub stall_generations: u64,
    /// See `stall_generations`.
    #[serde(default)]
    pub min_improvement: f64,
    /// `.par` file (relative to the scenario) whose mean and std initialise the parameters.
    #[serde(default)]
    pub init_file: Option<String>,
    /// Start from the init file's `value` column (its best individual) instead of its `mean`.
    #[serde(default)]
    pub init_use_values: bool,
    /// Worker threads (0: all cores). Results do not depend on it.
    #[serde(default)]
    pub threads: usize,
    /// Stop a candidate as soon as its score's lower bound exceeds the median score of its
    /// member's previous generation, and rank it by that bound. CMA-ES recombines only the better
    /// half, so this changes the search little and saves the time of simulating hopeless rises
    /// to the end. The cutoff comes from the recorded history: runs stay deterministic and a
    /// resumed run equals an uninterrupted one.
    #[serde(default)]
    pub cut_above_median: bool,
    /// Covariance model of CMA-ES: `Full` (default) or `Diagonal` (sep-CMA-ES, which adapts
    /// per-parameter scales much faster when hundreds of parameters are free).
    #[serde(default, skip_serializing_if = "Covariance::is_full")]
    pub covariance: Covariance,
}

fn one_usize() -> usize {
    1
}

/// A scenario file, written `Scenario(...)`.
#[derive(Debug, Clone, Serialize, Deserialize)]
#[serde(deny_unknown_fields, rename = "Scenario")]
pub struct ScenarioSpec {
    /// Scenario name (results go to `results/<name>/`).
    pub name: String,
    /// Model file, relative to the scenario file.
    pub model: String,
    /// Other model files (relative to the scenario file) every candidate is also scored on, for
    /// a result that holds beyond one model (the next step of a continuation, another time
    /// step): the score combines the totals on `model` and on these (`also_scored_as`). Each
    /// must have the same DoFs, muscles, actuators and passive joints, by name and in order.
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub also_scored_on: Vec<String>,
    /// Perturbations every candidate is also scored under, on `model`, for a result that does
    /// not rest on a knife edge: each maps parameter names to factors (`{"prosthesis.knee.stiffness":
    /// 1.05}`: that stiffness 5 % stiffer), the candidate's values of those parameters are
    /// multiplied by them, locked ones included, and the total under each perturbation joins
    /// the `also_scored_on` totals in the score (`also_scored_as`). Factors are finite and
    /// positive, so a bound of 0 (a stiffness) is never crossed.
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub also_scored_with: Vec<BTreeMap<String, f64>>,
    /// Random perturbations every candidate is also scored under, on `model`, for a result that
    /// does not hang on its exact values: perturbation k multiplies every free parameter (or
    /// those `only` names) by `1 + spread · ε` (ε ~ N(0, 1), drawn from `seed` and k alone, the
    /// same for every candidate; with `redrawn`, anew each generation), and its total joins the
    /// `also_scored_with` totals, after them.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub also_scored_randomly: Option<RandomPerturbations>,
    /// How the totals on `model`, the `also_scored_on` models and the `also_scored_with`
    /// perturbations combine into the score.
    #[serde(default, skip_serializing_if = "Combine::is_mean")]
    pub also_scored_as: Combine,
    /// Controller.
    pub controller: ControllerSpec,
    /// Optimised prosthetic joints.
    #[serde(default)]
    pub prosthesis: Vec<ProsthesisSpec>,
    /// Objective.
    pub objective: ObjectiveSpec,
    /// Optimiser.
    pub optimizer: OptimizerSpec,
}

/// A scenario file holds either a complete scenario or a patch on another scenario file.
#[derive(Debug, Clone, Deserialize)]
enum ScenarioFile {
    /// A complete scenario.
    Scenario(Box<ScenarioSpec>),
    /// Changes to the scenario in another file.
    ScenarioPatch(ScenarioPatch),
}

/// A scenario written as the changes to a base scenario (a step of a continuation, a variant of
/// a study): `set` replaces settings by path, as `key=value` overrides do (`optimizer.population`,
/// `objective.ranges.prosthetic_knee_straight.weight`), in sorted path order, so that a whole
/// group is replaced before a path inside it; then `remove` takes items out of lists (every item
/// that has all the fields of one of the given patterns: `(target: "vasti_l")`); then `append`
/// adds items to lists (`controller.vestibular`). Paths set here (`model`,
/// `optimizer.init_file`) are relative to this file.
#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ScenarioPatch {
    /// Base scenario file, relative to this file (itself a scenario or a patch).
    pub base: String,
    /// Settings replaced, by path: each value as written, read as an override's value is, so
    /// that a bare name (`Diagonal`, `com_feet_z`) keeps its text.
    #[serde(default)]
    pub set: std::collections::BTreeMap<String, Box<ron::value::RawValue>>,
    /// Items removed from lists, by the path of the list: each pattern removes every item whose
    /// fields include all of the pattern's, and must remove at least one.
    #[serde(default)]
    pub remove: std::collections::BTreeMap<String, Vec<Box<ron::value::RawValue>>>,
    /// Items appended to lists, by the path of the list.
    #[serde(default)]
    pub append: std::collections::BTreeMap<String, Vec<Box<ron::value::RawValue>>>,
}

/// How many base files a patch may stack on (more is taken for a cycle). A continuation writes
/// each step as a patch on the step before, so real chains are deep: step 54 stacks on 32.
const MAX_PATCH_DEPTH: usize = 256;

/// The file names a scenario with a position (parse error) or a named item (semantic error).
#[derive(Debug, Clone, thiserror::Error)]
#[error("{file}:{line}:{column}: error: {message}")]
pub struct ScenarioError {
    /// File.
    pub file: PathBuf,
    /// 1-based line (1 when unknown).
    pub line: usize,
    /// 1-based column.
    pub column: usize,
    /// What is wrong and what was expected.
    pub message: String,
}

/// An optimised prosthetic joint: which passive joint, and the indices of its parameters.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct ProsthesisBinding {
    /// Index into the model's passive joints.
    pub passive_joint: usize,
    /// Parameter index of the stiffness (Nm/deg).
    pub stiffness: usize,
    /// Parameter index of the damping (Nm·s/deg).
    pub damping: usize,
    /// Parameter index of the damping while the angle decreases (Nm·s/deg), where the scenario
    /// frees it.
    pub damping_decreasing: Option<usize>,
    /// Parameter index of the rest angle (deg), where the scenario frees it.
    pub rest_angle: Option<usize>,
}

/// Text to point at (a quoted name) and the message of a scenario problem.
type Problem = (String, String);

/// Adds (or, for shared symmetric names, reuses) a parameter.
type AddParam<'a> =
    dyn FnMut(&mut ParameterSpace, String, ParamInit) -> Result<usize, Problem> + 'a;

/// Random relative perturbations of the free parameters, or of those `only` names
/// (`also_scored_randomly`).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RandomPerturbations {
    /// Relative standard deviation (0.0003 = 0.03 %), above 0 and at most 0.1.
    pub spread: f64,
    /// Number of perturbations, at least 1.
    pub samples: u64,
    /// Seed of the deviations.
    #[serde(default = "default_seed")]
    pub seed: u64,
    /// Patterns (`*` = any characters) of the parameters perturbed, locked ones included
    /// (`["prosthesis.*"]`: a controller that tolerates the prosthesis's setting); empty, every
    /// free parameter. Left out of a written scenario when empty, so that older scenarios keep
    /// their hash.
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub only: Vec<String>,
    /// Draw the perturbations anew every generation of a run, so that a search cannot learn a
    /// fixed few: generation g's perturbation k is random perturbation g·samples + k (the same
    /// for every candidate of the generation, so that they are ranked under equal conditions,
    /// and `robustness --seed` with that sample number reproduces it). Outside a run (`eval`,
    /// the starting point) the draws are those of generation 0, perturbations 1..=samples.
    #[serde(default, skip_serializing_if = "std::ops::Not::not")]
    pub redrawn: bool,
}

fn default_seed() -> u64 {
    1
}

/// A perturbation a candidate is also scored under: parameters' values multiplied by factors.
#[derive(Debug, Clone, PartialEq)]
pub struct Perturbed {
    /// What it is, for messages (`prosthesis.knee.stiffness × 1.03`).
    pub name: String,
    /// (parameter index, factor) pairs.
    pub factors: Vec<(usize, f64)>,
    /// For an `also_scored_randomly` perturbation, its number k (1..=samples): which draw it
    /// is redrawn as in each generation.
    pub random_sample: Option<u64>,
}

/// How a candidate's totals on several models make its score.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
pub enum Combine {
    /// Their mean (the default): rewards a candidate that is good on most models, even one
    /// that fails on the hardest.
    #[default]
    Mean,
    /// The worst (largest) of them: a candidate is as good as it is on its hardest model, for a
    /// result that must hold on all (both time steps, both sides of a step).
    Worst,
}

impl Combine {
    /// Whether this is the default (`Mean`), which scenario files leave out.
    pub fn is_mean(&self) -> bool {
        *self == Combine::Mean
    }
}

/// A scenario resolved against its model.
#[derive(Debug, Clone)]
pub struct Scenario {
    /// The specification after overrides.
    pub spec: ScenarioSpec,
    /// Scenario file.
    pub path: PathBuf,
    /// Model file.
    pub model_path: PathBuf,
    /// The model.
    pub model: Arc<Model>,
    /// The `also_scored_on` models, in order.
    pub also_models: Vec<Arc<Model>>,
    /// The `also_scored_with` perturbations, then the `also_scored_randomly` ones (generation
    /// 0's draws), in order.
    pub perturbations: Vec<Perturbed>,
    /// The parameters `also_scored_randomly` perturbs (empty without it), in order.
    pub random_selection: Vec<usize>,
    /// Free parameters.
    pub params: ParameterSpace,
    /// Controller layout.
    pub layout: ControllerLayout,
    /// Optimised prosthetic joints.
    pub prosthesis: Vec<ProsthesisBinding>,
    /// What `init_file` could not give as written: names that matched no parameter, start
    /// values moved into their bounds.
    pub init_report: crate::params::InitReport,
    /// FNV-1a hash of the resolved scenario text, for the record.
    pub hash: u64,
    /// The overrides applied, as given.
    pub overrides: Vec<String>,
}

/// An error in the scenario file `path` (contents `text`), located at the first occurrence of
/// `needle` (the start of the file when it does not occur).
fn error_at(path: &Path, text: &str, needle: &str, message: String) -> ScenarioError {
    let (line, column) = crate::model::load::line_col(text, text.find(needle).unwrap_or(0));
    ScenarioError {
        file: path.to_path_buf(),
        line,
        column,
        message,
    }
}

/// Where a file path setting is written in `text`, given the absolute path it was resolved to:
/// the longest run of its trailing components that the text holds as a whole quoted path's end
/// (`"models/x.ron"`, `"../models/x.ron"`), so that an error about the file points at the line
/// that names it. Empty (the start of the file) when the text does not name it, as when the
/// setting comes from a patch's base.
fn written_path<'t>(text: &'t str, absolute: &str) -> &'t str {
    let components: Vec<&str> = absolute.split(['/', '\\']).collect();
    let mut found = "";
    for first in (0..components.len()).rev() {
        let suffix = components[first..].join("/");
        let quoted = format!("{suffix}\"");
        let hit = text
            .match_indices(&quoted)
            .find(|(at, _)| matches!(text[..*at].chars().next_back(), Some('"' | '/')));
        match hit {
            Some((at, _)) => found = &text[at..at + suffix.len()],
            None => break,
        }
    }
    found
}

/// A scenario as RON text that reads back identically (struct names, implicit `Some`).
fn resolved_ron(spec: &ScenarioSpec) -> String {
    let config = ron::ser::PrettyConfig::default()
        .struct_names(true)
        .extensions(ron::extensions::Extensions::IMPLICIT_SOME);
    ron::ser::to_string_pretty(spec, config).unwrap_or_default()
}

/// FNV-1a 64-bit hash.
pub fn fnv1a(bytes: &[u8]) -> u64 {
    bytes.iter().fold(0xcbf2_9ce4_8422_2325u64, |h, &b| {
        (h ^ u64::from(b)).wrapping_mul(0x0100_0000_01b3)
    })
}

/// An override's or a patch's value: RON in which a bare name in value position is read as its
/// text, which RON's untyped value would otherwise drop (to unit): an enum variant (`Diagonal`,
/// `axis: X`, at any depth) or a name such as a sensor (`dof=com_feet_z`).
fn override_value(raw: &str) -> Result<ron::Value, ron::error::SpannedError> {
    ron_options().from_str(&quote_bare_names(raw))
}

/// A `remove` pattern or an `append` item of a patch as a JSON tree, read as a setting's value.
fn patch_value(raw: &ron::value::RawValue) -> Result<serde_json::Value, String> {
    let value = override_value(raw.get_ron().trim()).map_err(|e| e.to_string())?;
    serde_json::to_value(value).map_err(|e| e.to_string())
}

/// How many `#` open a raw string whose `r` comes just before `after` (`r#"…"#`: 1), or `None`
/// when `after` does not open one (`r#type`, a raw identifier, does not).
fn raw_string_hashes(after: &[char]) -> Option<usize> {
    let hashes = after.iter().take_while(|&&h| h == '#').count();
    (after.get(hashes) == Some(&'"')).then_some(hashes)
}

/// `text` with every bare name that stands as a value quoted (`X` -> `"X"`, `com_feet_z` ->
/// `"com_feet_z"`): not RON's own words (`None`, `NaN`, `inf`, `true`, `false`), not a number,
/// not a name before `(` (`Some(1)`, a struct name), a field name before `:` or a raw
/// identifier's `r#`, and nothing inside strings or comments.
fn quote_bare_names(text: &str) -> String {
    let chars: Vec<char> = text.chars().collect();
    let mut out = String::with_capacity(text.len() + 8);
    let mut i = 0;
    while i < chars.len() {
        let c = chars[i];
        let start = i;
        if c == '"' {
            i += 1;
            while i < chars.len() && chars[i] != '"' {
                i += if chars[i] == '\\' { 2 } else { 1 };
            }
            i = (i + 1).min(chars.len());
        } else if c == 'r'
            && let Some(hashes) = raw_string_hashes(&chars[i + 1..])
        {
            let close: String = std::iter::once('"')
                .chain("#".repeat(hashes).chars())
                .collect();
            let body = i + 2 + hashes;
            let rest: String = chars[body.min(chars.len())..].iter().collect();
            i = body
                + rest.find(&close).map_or(rest.chars().count(), |at| {
                    rest[..at].chars().count() + close.chars().count()
                });
        } else if c == '/' && chars.get(i + 1) == Some(&'/') {
            while i < chars.len() && chars[i] != '\n' {
                i += 1;
            }
        } else if c == '/' && chars.get(i + 1) == Some(&'*') {
            i += 2;
            while i < chars.len() && !(chars[i] == '*' && chars.get(i + 1) == Some(&'/')) {
                i += 1;
            }
            i = (i + 2).min(chars.len());
        } else if c.is_alphanumeric() || c == '_' {
            while i < chars.len() && (chars[i].is_alphanumeric() || chars[i] == '_') {
                i += 1;
            }
            let word: String = chars[start..i].iter().collect();
            let next = chars[i..].iter().find(|n| !n.is_whitespace());
            let is_bare_name = (c.is_alphabetic() || c == '_')
                && !matches!(word.as_str(), "None" | "NaN" | "inf" | "true" | "false")
                && !matches!(next, Some('(' | ':' | '#'));
            if is_bare_name {
                out.push('"');
                out.push_str(&word);
                out.push('"');
                continue;
            }
        } else {
            i += 1;
        }
        out.extend(&chars[start..i.min(chars.len())]);
    }
    out
}

/// Sets `value` at `path` in the scenario's JSON tree (settings by name, list items by index or
/// by their `name`) and checks that the tree is still a scenario, so that an error names the
/// setting that caused it; `label` says which (`override \`a=1\``, `set \`a\``). Used by `key=value`
/// overrides and by a patch's `set`.
fn set_path(
    tree: &mut serde_json::Value,
    path: &str,
    value: &ron::Value,
    label: &str,
) -> Result<(), String> {
    let value = serde_json::to_value(value).map_err(|e| format!("{label}: {e}"))?;
    *lookup(tree, path, true).map_err(|m| format!("{label}: {m}"))? = value;
    serde_json::from_value::<ScenarioSpec>(tree.clone()).map_err(|e| format!("{label}: {e}"))?;
    Ok(())
}

/// The list at `path` in the scenario's JSON tree, for a patch's `remove` or `append` (`op`).
fn list_at<'a>(
    tree: &'a mut serde_json::Value,
    path: &str,
    op: &str,
) -> Result<&'a mut Vec<serde_json::Value>, String> {
    match lookup(tree, path, false).map_err(|m| format!("{op} `{path}`: {m}"))? {
        serde_json::Value::Array(list) => Ok(list),
        _ => Err(format!("{op} `{path}`: not a list")),
    }
}

/// Whether a list item matches a `remove` pattern: an item with every field of a pattern that is a
/// group of settings, or one equal to a pattern that is a value. Numbers compare by value, so that
/// `10` matches `10.0`.
fn has_fields(item: &serde_json::Value, pattern: &serde_json::Value) -> bool {
    use serde_json::Value::{Array, Number, Object};
    match (item, pattern) {
        (Object(item), Object(pattern)) => pattern
            .iter()
            .all(|(k, p)| item.get(k).is_some_and(|v| has_fields(v, p))),
        (Array(item), Array(pattern)) => {
            item.len() == pattern.len() && item.iter().zip(pattern).all(|(v, p)| has_fields(v, p))
        }
        (Number(a), Number(b)) => a.as_f64() == b.as_f64(),
        _ => item == pattern,
    }
}

/// The node at `path` in the scenario's JSON tree: settings by name, list items by index or by
/// their `name` (`objective.ranges.ankle_angle`). With `create_last`, a last key the tree lacks
/// is added (an optional setting the file left out; deserialising the tree then rejects a key
/// that is no setting).
fn lookup<'a>(
    root: &'a mut serde_json::Value,
    path: &str,
    create_last: bool,
) -> Result<&'a mut serde_json::Value, String> {
    let mut node = root;
    let last = path.split('.').count() - 1;
    for (depth, key) in path.split('.').enumerate() {
        let here = path.split('.').take(depth).collect::<Vec<_>>().join(".");
        let here = if here.is_empty() {
            "the scenario".to_string()
        } else {
            format!("`{here}`")
        };
        node = match node {
            serde_json::Value::Object(map) => {
                if create_last && depth == last {
                    map.entry(key).or_insert(serde_json::Value::Null);
                }
                if !map.contains_key(key) {
                    let known = map.keys().cloned().collect::<Vec<_>>().join(", ");
                    return Err(format!("{here} has no setting `{key}` (known: {known})"));
                }
                map.get_mut(key).expect("checked")
            }
            serde_json::Value::Array(items) => {
                let len = items.len();
                let i = match key.parse::<usize>() {
                    Ok(i) => i,
                    Err(_) => items
                        .iter()
                        .position(|item| item.get("name").and_then(|n| n.as_str()) == Some(key))
                        .ok_or_else(|| {
                            format!("{here} is a list with no item named `{key}` (use an index or a name)")
                        })?,
                };
                items
                    .get_mut(i)
                    .ok_or_else(|| format!("index {i} is past the end of {here} ({len} items)"))?
            }
            _ => return Err(format!("{here} is a value, not a group of settings")),
        };
    }
    Ok(node)
}

/// Makes the model, `also_scored_on` and init-file paths absolute (relative ones are relative to
/// `file`'s folder; a file that does not exist yet keeps its name, which errors then show), so
/// that the resolved scenario a run records works from its own folder.
fn make_paths_absolute(spec: &mut ScenarioSpec, file: &Path) {
    let dir = file.parent().unwrap_or(Path::new("."));
    let absolute = |rel: &str| -> String {
        let p = dir.join(rel);
        std::fs::canonicalize(&p)
            .or_else(|_| std::path::absolute(&p))
            .unwrap_or(p)
            .display()
            .to_string()
    };
    spec.model = absolute(&spec.model);
    for m in &mut spec.also_scored_on {
        *m = absolute(m);
    }
    if let Some(init) = spec.optimizer.init_file.take() {
        spec.optimizer.init_file = Some(absolute(&init));
    }
}

/// Parses a scenario file (`text` read from `path`), resolving a `ScenarioPatch` against its
/// base files; `depth` counts the patches stacked so far.
fn read_spec(path: &Path, text: &str, depth: usize) -> Result<ScenarioSpec, ScenarioError> {
    let fail = |needle: &str, message: String| error_at(path, text, needle, message);
    let file: ScenarioFile = ron_options().from_str(text).map_err(|e| ScenarioError {
        file: path.to_path_buf(),
        line: e.span.start.line,
        column: e.span.start.col,
        message: match &e.code {
            // Not even the right kind of file: say so without echoing its first word.
            ron::Error::NoSuchEnumVariant { outer, .. }
                if outer.as_deref() == Some("ScenarioFile") =>
            {
                "not a scenario file: it does not start with `Scenario(` or `ScenarioPatch(` \
                 (see scenarios/baseline.ron)"
                    .to_string()
            }
            code => format!(
                "{code} (expected a `Scenario(...)` as in scenarios/baseline.ron or a \
                 `ScenarioPatch(...)` as in scenarios/continuation/)"
            ),
        },
    })?;
    let patch = match file {
        ScenarioFile::Scenario(mut spec) => {
            make_paths_absolute(&mut spec, path);
            return Ok(*spec);
        }
        ScenarioFile::ScenarioPatch(patch) => patch,
    };
    if depth >= MAX_PATCH_DEPTH {
        return Err(fail(
            &patch.base,
            format!("more than {MAX_PATCH_DEPTH} stacked patches: do the bases form a cycle?"),
        ));
    }
    let base_path = path.parent().unwrap_or(Path::new(".")).join(&patch.base);
    let base_text = crate::output::read_input(&base_path).map_err(|e| {
        fail(
            &patch.base,
            format!("cannot read base scenario `{}`: {e}", base_path.display()),
        )
    })?;
    let base = read_spec(&base_path, &base_text, depth + 1)?;
    let mut tree = serde_json::to_value(&base).map_err(|e| fail("", e.to_string()))?;
    // Errors point at the quoted path in the patch file.
    for (key, raw) in &patch.set {
        let at = format!("\"{key}\"");
        let value = override_value(raw.get_ron().trim())
            .map_err(|e| fail(&at, format!("set `{key}`: {e}")))?;
        set_path(&mut tree, key, &value, &format!("set `{key}`")).map_err(|m| fail(&at, m))?;
    }
    for (key, patterns) in &patch.remove {
        let at = format!("\"{key}\"");
        let list = list_at(&mut tree, key, "remove").map_err(|m| fail(&at, m))?;
        for pattern in patterns {
            let pattern =
                patch_value(pattern).map_err(|m| fail(&at, format!("remove `{key}`: {m}")))?;
            let before = list.len();
            list.retain(|item| !has_fields(item, &pattern));
            if list.len() == before {
                return Err(fail(
                    &at,
                    format!("remove `{key}`: no item matches {pattern}"),
                ));
            }
        }
    }
    for (key, items) in &patch.append {
        let at = format!("\"{key}\"");
        let list = list_at(&mut tree, key, "append").map_err(|m| fail(&at, m))?;
        for item in items {
            list.push(patch_value(item).map_err(|m| fail(&at, format!("append `{key}`: {m}")))?);
        }
    }
    let mut spec: ScenarioSpec = serde_json::from_value(tree).map_err(|e| {
        fail(
            "",
            format!("after the patch on `{}`: {e}", base_path.display()),
        )
    })?;
    make_paths_absolute(&mut spec, path);
    Ok(spec)
}

/// Loads a scenario file, applies `key=value` overrides, loads its model and resolves everything.
pub fn load_scenario(path: &Path, overrides: &[String]) -> Result<Scenario, ScenarioError> {
    let text = crate::output::read_input(path).map_err(|e| ScenarioError {
        file: path.to_path_buf(),
        line: 1,
        column: 1,
        message: format!("cannot read scenario file: {e}"),
    })?;
    let fail = |needle: &str, message: String| error_at(path, &text, needle, message);
    let mut spec = read_spec(path, &text, 0)?;
    if !overrides.is_empty() {
        let mut tree = serde_json::to_value(&spec).map_err(|e| fail("", e.to_string()))?;
        for o in overrides {
            let (key, raw) = o
                .split_once('=')
                .ok_or_else(|| fail("", format!("override `{o}`: expected key=value")))?;
            // Text that is not RON is a string (a path: `model=models/x.ron`); a setting of
            // another type still rejects it when the tree is read back.
            let v = override_value(raw).unwrap_or_else(|_| ron::Value::String(raw.to_string()));
            if let ron::Value::Number(n) = &v
                && !n.into_f64().is_finite()
            {
                return Err(fail(
                    "",
                    format!("override `{o}`: `{raw}` is not a finite number"),
                ));
            }
            set_path(&mut tree, key, &v, &format!("override `{o}`")).map_err(|m| fail("", m))?;
        }
        spec = serde_json::from_value(tree)
            .map_err(|e| fail("", format!("after overrides {overrides:?}: {e}")))?;
        make_paths_absolute(&mut spec, path);
    }
    let dir = path.parent().unwrap_or(Path::new("."));
    let model_path = PathBuf::from(&spec.model);
    let loaded = load_model(&model_path).map_err(|e| {
        fail(
            written_path(&text, &spec.model),
            format!("model `{}` could not be loaded:\n{e}", spec.model),
        )
    })?;
    let model = loaded.model;
    let also_models = spec
        .also_scored_on
        .iter()
        .map(|path| load_also_scored(path, &model).map_err(|m| fail(written_path(&text, path), m)))
        .collect::<Result<Vec<_>, _>>()?;
    let (params, layout, prosthesis) =
        build_parameters(&spec, &model).map_err(|(needle, msg)| fail(&needle, msg))?;
    Measures::new(&spec.objective, &model).map_err(|e| fail("objective", e.to_string()))?;
    if let Some(d) = &spec.objective.divergence {
        crate::stability::check_divergence(d, &model)
            .map_err(|e| fail("divergence", e.to_string()))?;
    }
    check_settings(&spec).map_err(|(needle, msg)| fail(&needle, msg))?;
    let perturbations = resolve_perturbations(&spec.also_scored_with, &params)
        .map_err(|(needle, msg)| fail(&needle, msg))?;
    let mut params = params;
    let mut init_report = crate::params::InitReport::default();
    if let Some(init) = &spec.optimizer.init_file {
        let p = dir.join(init);
        let par_text = crate::output::read_input(&p).map_err(|e| {
            fail(
                written_path(&text, init),
                format!("init_file `{}`: {e}", p.display()),
            )
        })?;
        let par = crate::params::ParFile::parse(&par_text, &p.display().to_string())
            .map_err(|e| fail(written_path(&text, init), e.to_string()))?;
        init_report = params.apply_init(&par, spec.optimizer.init_use_values);
    }
    let mut perturbations = perturbations;
    let mut random_selection = Vec::new();
    if let Some(r) = &spec.also_scored_randomly {
        let (selection, random) =
            random_perturbations(r, &params).map_err(|(needle, msg)| fail(&needle, msg))?;
        perturbations.extend(random);
        random_selection = selection;
    }
    let resolved = resolved_ron(&spec);
    Ok(Scenario {
        hash: fnv1a(resolved.as_bytes()),
        spec,
        path: path.to_path_buf(),
        model_path,
        model: Arc::new(model),
        also_models,
        perturbations,
        random_selection,
        params,
        layout,
        prosthesis,
        init_report,
        overrides: overrides.to_vec(),
    })
}

/// The parameters `also_scored_randomly` perturbs (its `only` patterns' matches, or the free
/// ones: std > 0 after the init file) and its generation-0 perturbations of them; a spread
/// outside (0, 0.1], no samples, a pattern that matches nothing or nothing to perturb is refused
/// (located at the setting, or at the pattern).
fn random_perturbations(
    r: &RandomPerturbations,
    params: &ParameterSpace,
) -> Result<(Vec<usize>, Vec<Perturbed>), Problem> {
    let problem = |msg: String| ("also_scored_randomly".to_string(), msg);
    if !crate::params::is_valid_spread(r.spread) {
        return Err(problem(format!(
            "also_scored_randomly: spread {} must be above 0 and at most {}",
            r.spread,
            crate::params::MAX_SPREAD
        )));
    }
    if r.samples == 0 {
        return Err(problem(
            "also_scored_randomly: samples must be at least 1".into(),
        ));
    }
    let selection = params.selected(&r.only).map_err(|p| {
        (
            format!("{p:?}"),
            format!("also_scored_randomly: `only` pattern `{p}` matches no parameter"),
        )
    })?;
    if selection.is_empty() {
        return Err(problem(
            "also_scored_randomly: no parameter to perturb (none is free; give `only`)".into(),
        ));
    }
    let what = if r.only.is_empty() {
        format!("{} free parameters", selection.len())
    } else {
        format!("{} parameters ({})", selection.len(), r.only.join(", "))
    };
    let anew = if r.redrawn {
        ", drawn anew each generation"
    } else {
        ""
    };
    let perturbations = (1..=r.samples)
        .map(|k| Perturbed {
            name: format!(
                "random perturbation {k} of {what} (spread {}, seed {}{anew})",
                r.spread, r.seed
            ),
            factors: crate::params::random_factors(&selection, r.seed, k, r.spread),
            random_sample: Some(k),
        })
        .collect();
    Ok((selection, perturbations))
}

/// The `also_scored_with` perturbations as (parameter index, factor) pairs; a name that is no
/// parameter, or a factor that is not finite and positive, is refused (located at the name).
fn resolve_perturbations(
    perturbations: &[BTreeMap<String, f64>],
    params: &ParameterSpace,
) -> Result<Vec<Perturbed>, Problem> {
    perturbations
        .iter()
        .map(|factors| {
            let factors = factors
                .iter()
                .map(|(name, &factor)| {
                    let i = params.index(name).ok_or_else(|| {
                        (
                            format!("\"{name}\""),
                            format!(
                                "also_scored_with: `{name}` is not a parameter of this scenario"
                            ),
                        )
                    })?;
                    if !(factor.is_finite() && factor > 0.0) {
                        return Err((
                            format!("\"{name}\""),
                            format!(
                                "also_scored_with: the factor of `{name}` is {factor}; expected a \
                                 finite number above 0"
                            ),
                        ));
                    }
                    Ok((i, factor))
                })
                .collect::<Result<Vec<_>, Problem>>()?;
            let name = factors
                .iter()
                .map(|&(i, f)| format!("{} × {f}", params.params[i].name))
                .collect::<Vec<_>>()
                .join(", ");
            Ok(Perturbed {
                name,
                factors,
                random_sample: None,
            })
        })
        .collect()
}

/// Loads an `also_scored_on` model and checks that the scenario's parameters mean the same on
/// it as on the scenario's model: the same DoFs, muscles, actuators and passive joints (by the
/// names of their DoFs), by name and in order.
fn load_also_scored(path: &str, model: &Model) -> Result<Arc<Model>, String> {
    let other = load_model(Path::new(path))
        .map_err(|e| format!("also_scored_on model `{path}` could not be loaded:\n{e}"))?
        .model;
    let what = ["DoFs", "muscles", "actuators", "passive joints"];
    let (ours, theirs) = (parameter_targets(model), parameter_targets(&other));
    match (0..4).find(|&i| ours[i] != theirs[i]) {
        Some(i) => Err(format!(
            "also_scored_on model `{path}` has other {} than `{}` ({:?} against {:?}); the \
             scenario's parameters would mean other things on it",
            what[i], model.name, theirs[i], ours[i]
        )),
        None => Ok(Arc::new(other)),
    }
}

/// What a scenario's parameters are bound to, by name and in order: the DoFs, the muscles, and
/// the DoFs of the actuators and of the passive joints.
fn parameter_targets(m: &Model) -> [Vec<&str>; 4] {
    let dof = |i: usize| m.dofs[i].name.as_str();
    [
        m.dofs.iter().map(|d| d.name.as_str()).collect(),
        m.muscles.iter().map(|d| d.name.as_str()).collect(),
        m.actuators.iter().map(|a| dof(a.dof)).collect(),
        m.passive_joints.iter().map(|p| dof(p.dof)).collect(),
    ]
}

fn check_settings(spec: &ScenarioSpec) -> Result<(), Problem> {
    let o = &spec.optimizer;
    let bad = |k: &str, m: String| Err((k.to_string(), m));
    if !crate::output::is_one_component(&spec.name) {
        return bad(
            "name",
            format!(
                "`name` {:?} must be one folder name (not empty, no `/`, not `.` or `..`): runs go to RESULTS/NAME/",
                spec.name
            ),
        );
    }
    if o.generations == 0 {
        return bad(
            "generations",
            "optimizer.generations must be at least 1".into(),
        );
    }
    if o.batch == 0 || o.rounds == 0 {
        return bad(
            "batch",
            "optimizer.batch and optimizer.rounds must be at least 1".into(),
        );
    }
    if o.population.is_some_and(|p| p < 2) {
        return bad(
            "population",
            "optimizer.population must be at least 2".into(),
        );
    }
    if !(o.std_scale.is_finite() && o.std_scale > 0.0) {
        return bad("std_scale", "optimizer.std_scale must be positive".into());
    }
    for (key, value, max) in [
        ("threads", o.threads, MAX_THREADS),
        ("generations", o.generations as usize, MAX_GENERATIONS),
        ("batch", o.batch, MAX_BATCH),
        ("rounds", o.rounds, MAX_ROUNDS),
        ("population", o.population.unwrap_or(2), MAX_POPULATION),
    ] {
        if value > max {
            return bad(
                key,
                format!("optimizer.{key} must be at most {max}, found {value}"),
            );
        }
    }
    let ob = &spec.objective;
    if !(ob.duration.is_finite() && ob.duration > 0.0 && ob.duration <= MAX_DURATION) {
        return bad(
            "duration",
            format!(
                "objective.duration must be a positive number of seconds, at most {MAX_DURATION}, found {:?}",
                ob.duration
            ),
        );
    }
    if !(ob.failure_score.is_finite() && ob.failure_score > 0.0 && ob.failure_score <= 1e12) {
        return bad(
            "failure_score",
            format!(
                "objective.failure_score must be positive (it bounds every score from above) and at most 1e12, found {:?}",
                ob.failure_score
            ),
        );
    }
    if !(ob.fall_fraction.is_finite() && ob.fall_fraction > 0.0 && ob.fall_fraction < 1.0) {
        return bad(
            "fall_fraction",
            format!(
                "objective.fall_fraction must lie between 0 and 1 (of the initial COM height), found {:?}",
                ob.fall_fraction
            ),
        );
    }
    // Every weight of the objective, however deep: a negative one would reward what it measures.
    let tree = serde_json::to_value(ob).map_err(|e| ("objective".to_string(), e.to_string()))?;
    if let Some((key, value, place)) = negative_weight(&tree) {
        return bad(
            &place,
            format!("objective: `{key}` must be zero or a positive weight, found {value}"),
        );
    }
    Ok(())
}

/// The first field named `weight` or `…_weight` whose value is not a finite number ≥ 0: its
/// name, its value, and the text that locates it (the enclosing entry's `name` or field).
fn negative_weight(v: &serde_json::Value) -> Option<(String, String, String)> {
    fn search(v: &serde_json::Value, place: &str) -> Option<(String, String, String)> {
        match v {
            serde_json::Value::Object(map) => {
                let here = map
                    .get("name")
                    .and_then(|n| n.as_str())
                    .map_or(place.to_string(), |n| format!("\"{n}\""));
                map.iter().find_map(|(k, x)| {
                    let weight = k == "weight" || k.ends_with("_weight");
                    let place = if weight && k != "weight" {
                        k.clone()
                    } else {
                        here.clone()
                    };
                    match x {
                        serde_json::Value::Number(n)
                            if weight && !n.as_f64().is_some_and(|w| w >= 0.0) =>
                        {
                            Some((k.clone(), n.to_string(), place))
                        }
                        serde_json::Value::Null if weight => Some((k.clone(), "NaN".into(), place)),
                        _ => search(x, &format!("{k}:")),
                    }
                })
            }
            serde_json::Value::Array(items) => items.iter().find_map(|x| search(x, place)),
            _ => None,
        }
    }
    search(v, "objective")
}

/// A neural delay (s) within 0 to [`MAX_DELAY`], or the problem at the quoted name `at`.
fn check_delay(delay: f64, at: &str, what: &str) -> Result<(), Problem> {
    if (0.0..=MAX_DELAY).contains(&delay) {
        return Ok(());
    }
    Err((
        format!("\"{at}\""),
        format!("{what}: delay must be between 0 and {MAX_DELAY} s, found {delay:?}"),
    ))
}

/// Largest worker thread count a scenario may ask for.
pub const MAX_THREADS: usize = 1024;
/// Largest generation budget per round.
pub const MAX_GENERATIONS: usize = 1_000_000;
/// Largest batch (parallel optimisations) and round count.
pub const MAX_BATCH: usize = 1024;
/// See [`MAX_BATCH`].
pub const MAX_ROUNDS: usize = 10_000;
/// Largest CMA-ES population.
pub const MAX_POPULATION: usize = 10_000;
/// Longest simulated duration (s).
pub const MAX_DURATION: f64 = 600.0;
/// Longest neural delay (s).
pub const MAX_DELAY: f64 = 1.0;

fn strip_side(name: &str) -> &str {
    name.strip_suffix("_r")
        .or_else(|| name.strip_suffix("_l"))
        .unwrap_or(name)
}

/// What a vestibular reflex's `dof` names: a model DoF, or `com_feet_x` / `com_feet_z`, the
/// centre of mass fore-aft / sideways of the calcanei's midpoint (m; the model needs bodies
/// `calcn_r` and `calcn_l`). `None` if it is neither.
fn vestibular_source(model: &Model, name: &str) -> Option<VestibularSource> {
    let axis = match name {
        "com_feet_x" => 0,
        "com_feet_z" => 2,
        _ => return model.dof_index(name).map(VestibularSource::Dof),
    };
    let feet = [model.body_index("calcn_r")?, model.body_index("calcn_l")?];
    Some(VestibularSource::ComOverFeet { axis, feet })
}

/// Builds the parameter space and controller layout; errors name the offending text.
fn build_parameters(
    spec: &ScenarioSpec,
    model: &Model,
) -> Result<(ParameterSpace, ControllerLayout, Vec<ProsthesisBinding>), Problem> {
    let c = &spec.controller;
    let mut space = ParameterSpace::default();
    let sym = c.symmetric;
    let side = |n: &str| {
        if sym {
            strip_side(n).to_string()
        } else {
            n.to_string()
        }
    };
    // Adds a parameter, or reuses it when symmetric sides share the name with identical init.
    let mut add =
        |space: &mut ParameterSpace, name: String, init: ParamInit| -> Result<usize, Problem> {
            if let Some(i) = space.index(&name) {
                if sym {
                    return Ok(i);
                }
                return Err((name.clone(), format!("parameter `{name}` is defined twice")));
            }
            space.add(name.clone(), init).map_err(|e| {
                (
                    name.rsplit('.').nth(1).unwrap_or(&name).to_string(),
                    e.to_string(),
                )
            })
        };
    let transition = add(&mut space, "transition".into(), c.transition)?;
    let standing_transition = match c.standing_transition {
        Some(init) => Some(add(&mut space, "standing_transition".into(), init)?),
        None => None,
    };
    let phases = if standing_transition.is_some() { 3 } else { 2 };
    let muscle = |n: &str| {
        model.muscle_index(n).ok_or_else(|| {
            (
                format!("\"{n}\""),
                format!(
                    "controller references a missing muscle `{n}` (model `{}` has: {})",
                    model.name,
                    model
                        .muscles
                        .iter()
                        .map(|m| m.name.as_str())
                        .collect::<Vec<_>>()
                        .join(", ")
                ),
            )
        })
    };
    let mut c0 = vec![[None; MAX_PHASES]; model.muscles.len()];
    let mut reflexes = Vec::new();
    let per_phase = |space: &mut ParameterSpace,
                     add: &mut AddParam,
                     stem: &str,
                     gain: &str,
                     init: Option<ParamInit>|
     -> Result<PhaseIndices, Problem> {
        let mut out = [None; MAX_PHASES];
        if let Some(init) = init {
            for (p, slot) in out.iter_mut().take(phases).enumerate() {
                *slot = Some(add(space, format!("phase{}.{stem}.{gain}", p + 1), init)?);
            }
        }
        Ok(out)
    };
    for r in &c.muscle_reflexes {
        let target = muscle(&r.target)?;
        let source = match &r.source {
            Some(s) => muscle(s)?,
            None => target,
        };
        check_delay(r.delay, &r.target, &format!("reflex on `{}`", r.target))?;
        let stem = match &r.source {
            Some(s) => format!("{}-{}", side(&r.target), side(s)),
            None => side(&r.target),
        };
        if r.source.is_none() {
            c0[target] = per_phase(&mut space, &mut add, &stem, "C0", r.c0)?;
        } else if r.c0.is_some() {
            return Err((
                format!("\"{}\"", r.target),
                format!("reflex `{stem}`: C0 belongs to the monosynaptic entry"),
            ));
        }
        reflexes.push(MuscleReflexLayout {
            target,
            source,
            delay: r.delay,
            kl: per_phase(&mut space, &mut add, &stem, "KL", r.kl)?,
            kv: per_phase(&mut space, &mut add, &stem, "KV", r.kv)?,
            kf: per_phase(&mut space, &mut add, &stem, "KF", r.kf)?,
        });
    }
    let mut vestibular = Vec::new();
    for v in &c.vestibular {
        let target = muscle(&v.target)?;
        let source = vestibular_source(model, &v.dof).ok_or_else(|| {
            (
                format!("\"{}\"", v.dof),
                format!(
                    "vestibular reflex: unknown DoF `{}` (a model DoF, or `com_feet_x` / \
                     `com_feet_z` on a model with calcn_r and calcn_l)",
                    v.dof
                ),
            )
        })?;
        check_delay(
            v.delay,
            &v.dof,
            &format!("vestibular reflex on `{}`", v.target),
        )?;
        let stem = format!("{}-{}", side(&v.target), v.dof);
        vestibular.push(VestibularLayout {
            target,
            source,
            delay: v.delay,
            p0: per_phase(&mut space, &mut add, &stem, "P0", Some(v.p0))?,
            kp: per_phase(&mut space, &mut add, &stem, "KP", Some(v.kp))?,
            kv: per_phase(&mut space, &mut add, &stem, "KV", Some(v.kv))?,
        });
    }
    let mut trunk = Vec::new();
    for t in &c.trunk {
        let actuator = model
            .actuators
            .iter()
            .position(|a| model.dofs[a.dof].name == t.actuator)
            .ok_or_else(|| {
                (
                    format!("\"{}\"", t.actuator),
                    format!(
                        "trunk controller: `{}` has no actuator in the model",
                        t.actuator
                    ),
                )
            })?;
        let body = model.body_index(&t.body).ok_or_else(|| {
            (
                format!("\"{}\"", t.body),
                format!("trunk controller: unknown body `{}`", t.body),
            )
        })?;
        check_delay(
            t.delay,
            &t.body,
            &format!("trunk controller on `{}`", t.actuator),
        )?;
        let stem = t.actuator.clone();
        trunk.push(TrunkLayout {
            actuator,
            body,
            axis: match t.axis {
                Axis::Z => 0,
                Axis::X => 1,
                Axis::Y => 2,
            },
            delay: t.delay,
            p0: per_phase(&mut space, &mut add, &stem, "P0", Some(t.p0))?,
            kp: per_phase(&mut space, &mut add, &stem, "KP", Some(t.kp))?,
            kv: per_phase(&mut space, &mut add, &stem, "KV", Some(t.kv))?,
        });
    }
    let mut prosthesis = Vec::new();
    for p in &spec.prosthesis {
        let dof = model.dof_index(&p.dof).ok_or_else(|| {
            (
                format!("\"{}\"", p.dof),
                format!("prosthesis `{}`: unknown DoF `{}`", p.name, p.dof),
            )
        })?;
        let pj = model
            .passive_joints
            .iter()
            .position(|j| j.dof == dof)
            .ok_or_else(|| {
                (
                    format!("\"{}\"", p.dof),
                    format!(
                        "prosthesis `{}`: `{}` has no passive joint in model `{}`",
                        p.name, p.dof, model.name
                    ),
                )
            })?;
        let k = add(
            &mut space,
            format!("prosthesis.{}.stiffness", p.name),
            p.stiffness,
        )?;
        let c = add(
            &mut space,
            format!("prosthesis.{}.damping", p.name),
            p.damping,
        )?;
        let mut optional = |field: &str, init: Option<ParamInit>| match init {
            Some(init) => add(&mut space, format!("prosthesis.{}.{field}", p.name), init).map(Some),
            None => Ok(None),
        };
        let damping_decreasing = optional("damping_decreasing", p.damping_decreasing)?;
        let rest_angle = optional("rest_angle", p.rest_angle)?;
        prosthesis.push(ProsthesisBinding {
            passive_joint: pj,
            stiffness: k,
            damping: c,
            damping_decreasing,
            rest_angle,
        });
    }
    let layout = ControllerLayout {
        transition,
        standing_transition,
        length_offset: c.length_offset,
        c0,
        muscle_reflexes: reflexes,
        vestibular,
        trunk,
    };
    Ok((space, layout, prosthesis))
}

impl Scenario {
    /// The resolved scenario as RON text (what `results/.../scenario.ron` records).
    pub fn resolved_text(&self) -> String {
        resolved_ron(&self.spec)
    }

    /// The same scenario integrated at `time_step` (s) on its model and on every
    /// `also_scored_on` model: the check that a result is not an artefact of its step (half
    /// the step is the usual one). Refused outside 1e-5–5e-3 s, the bounds a model file's step
    /// has.
    pub fn with_time_step(mut self, time_step: f64) -> Result<Self, String> {
        use crate::model::load::{MAX_TIME_STEP, MIN_TIME_STEP};
        if !(MIN_TIME_STEP..=MAX_TIME_STEP).contains(&time_step) {
            return Err(format!(
                "time step {time_step} s: expected between {MIN_TIME_STEP} and {MAX_TIME_STEP} s"
            ));
        }
        for model in std::iter::once(&mut self.model).chain(&mut self.also_models) {
            Arc::make_mut(model).time_step = time_step;
        }
        Ok(self)
    }
}

#[cfg(test)]
mod tests {
    use super::quote_bare_names;

    #[test]
    fn bare_names_are_quoted_and_nothing_else() {
        let cases = [
            ("Diagonal", r#""Diagonal""#),
            (
                "(axis: X, n: None, f: NaN, s: Some(Y), t: Foo(1), u: [Z])",
                r#"(axis: "X", n: None, f: NaN, s: Some("Y"), t: Foo(1), u: ["Z"])"#,
            ),
            (r##"r#"a "B" c"#"##, r##"r#"a "B" c"#"##),
            ("\"q \\\" W\"", "\"q \\\" W\""),
            ("// C\nD /* E */", "// C\n\"D\" /* E */"),
            ("(r#type: X, x: 1e5)", r#"(r#type: "X", x: 1e5)"#),
            ("com_feet_z", r#""com_feet_z""#),
            (
                "(dof: pelvis_tz, on: true, off: false, big: inf, h: 0x1f, w: -inf)",
                r#"(dof: "pelvis_tz", on: true, off: false, big: inf, h: 0x1f, w: -inf)"#,
            ),
        ];
        for (text, quoted) in cases {
            assert_eq!(quote_bare_names(text), quoted, "{text}");
        }
    }
}
