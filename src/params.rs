//! Free parameters: their definitions (initial mean, std, bounds), the parameter vector, and the
//! SCONE-style `.par` file (`name value mean std`, one per line).

use serde::{Deserialize, Serialize};
use std::collections::HashMap;
use std::fmt::Write as _;

/// Initial distribution and bounds of one parameter, written `(mean, std, min, max)` in scenarios.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct ParamInit(pub f64, pub f64, pub f64, pub f64);

impl ParamInit {
    /// Initial mean.
    pub fn mean(&self) -> f64 {
        self.0
    }
    /// Initial standard deviation (0 locks the parameter).
    pub fn std(&self) -> f64 {
        self.1
    }
    /// Lower bound.
    pub fn min(&self) -> f64 {
        self.2
    }
    /// Upper bound.
    pub fn max(&self) -> f64 {
        self.3
    }
}

/// A named parameter with its initial distribution and bounds.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ParamDef {
    /// Hierarchical, stable name (`phase1.vasti_r.KL`).
    pub name: String,
    /// Initial mean.
    pub mean: f64,
    /// Initial standard deviation.
    pub std: f64,
    /// Lower bound.
    pub min: f64,
    /// Upper bound.
    pub max: f64,
}

/// The ordered set of free parameters of a scenario.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct ParameterSpace {
    /// Parameters in vector order.
    pub params: Vec<ParamDef>,
}

/// Problems with parameter definitions or files.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum ParamError {
    /// min > max, a non-finite value, or a negative std.
    #[error("parameter `{name}`: {message}")]
    Invalid {
        /// Parameter name.
        name: String,
        /// What is wrong.
        message: String,
    },
    /// The same name twice.
    #[error("parameter `{0}` is defined twice")]
    Duplicate(String),
    /// A `.par` line that does not parse.
    #[error("{file}:{line}: {message}")]
    Format {
        /// File name.
        file: String,
        /// 1-based line.
        line: usize,
        /// What is wrong.
        message: String,
    },
}

impl ParameterSpace {
    /// Adds a parameter; names must be unique, min ≤ max, std ≥ 0, mean inside the bounds.
    pub fn add(&mut self, name: String, init: ParamInit) -> Result<usize, ParamError> {
        let bad = |message: String| ParamError::Invalid {
            name: name.clone(),
            message,
        };
        let ParamInit(mean, std, min, max) = init;
        if ![mean, std, min, max].iter().all(|v| v.is_finite()) {
            return Err(bad(format!(
                "(mean, std, min, max) must be finite, found ({mean}, {std}, {min}, {max})"
            )));
        }
        if min > max {
            return Err(bad(format!("min {min} > max {max}")));
        }
        if std < 0.0 {
            return Err(bad(format!("std {std} is negative")));
        }
        if mean < min || mean > max {
            return Err(bad(format!("mean {mean} lies outside [{min}, {max}]")));
        }
        if self.index(&name).is_some() {
            return Err(ParamError::Duplicate(name));
        }
        self.params.push(ParamDef {
            name,
            mean,
            std,
            min,
            max,
        });
        Ok(self.params.len() - 1)
    }

    /// Index of a parameter by name.
    pub fn index(&self, name: &str) -> Option<usize> {
        self.params.iter().position(|p| p.name == name)
    }

    /// Number of parameters.
    pub fn len(&self) -> usize {
        self.params.len()
    }

    /// Whether there are no parameters.
    pub fn is_empty(&self) -> bool {
        self.params.is_empty()
    }

    /// Initial means.
    pub fn means(&self) -> Vec<f64> {
        self.params.iter().map(|p| p.mean).collect()
    }

    /// The parameter vector a `.par` file describes: each parameter's value by exact name, its
    /// initial mean where the file lacks it. Also returns the names it lacked.
    pub fn values_from(&self, file: &ParFile) -> (Vec<f64>, Vec<String>) {
        let mut missing = Vec::new();
        let x = self
            .params
            .iter()
            .map(|p| {
                file.value(&p.name).unwrap_or_else(|| {
                    missing.push(p.name.clone());
                    p.mean
                })
            })
            .collect();
        (x, missing)
    }

    /// Indices of the free parameters (std > 0), in order.
    pub fn free(&self) -> Vec<usize> {
        (0..self.params.len())
            .filter(|&i| self.params[i].std > 0.0)
            .collect()
    }

    /// Indices, in order, of the parameters matching any of `patterns` (`*` = any characters;
    /// locked ones included), or of the free ones when there are no patterns: what a random
    /// perturbation perturbs (`also_scored_randomly`'s `only`, `robustness --only`). A pattern
    /// that matches nothing is returned as the error.
    pub fn selected<'a>(&self, patterns: &'a [String]) -> Result<Vec<usize>, &'a str> {
        if patterns.is_empty() {
            return Ok(self.free());
        }
        let mut chosen = vec![false; self.params.len()];
        for p in patterns {
            let hits = indices_matching(self.params.iter().map(|d| d.name.as_str()), p);
            if hits.is_empty() {
                return Err(p);
            }
            for i in hits {
                chosen[i] = true;
            }
        }
        Ok((0..self.params.len()).filter(|&i| chosen[i]).collect())
    }

    /// Initial standard deviations.
    pub fn stds(&self) -> Vec<f64> {
        self.params.iter().map(|p| p.std).collect()
    }

    /// Lower bounds.
    pub fn lower(&self) -> Vec<f64> {
        self.params.iter().map(|p| p.min).collect()
    }

    /// Upper bounds.
    pub fn upper(&self) -> Vec<f64> {
        self.params.iter().map(|p| p.max).collect()
    }

    /// Applies a parameter file as the initial distribution: its mean (or, with `use_values`, its
    /// value: the best individual) and std; std 0 locks. Means are clamped into the bounds.
    /// A parameter the file does not name exactly takes the entry of its side-less name
    /// (`phase1.vasti_r.KL` ← `phase1.vasti.KL`), so a symmetric result initialises both sides of
    /// an asymmetric scenario; a standing-phase gain the file lacks takes its phase-2 entry
    /// (`phase3.vasti_r.KL` ← `phase2.vasti_r.KL`), so that a two-phase result starts a
    /// three-phase controller with the same behaviour. Reports the file's names that match no
    /// parameter and the start values that lay outside their bounds.
    pub fn apply_init(&mut self, file: &ParFile, use_values: bool) -> InitReport {
        let mut used = vec![false; file.entries.len()];
        let mut clamped = Vec::new();
        let find = |name: &str| {
            let exact = file.entries.iter().position(|e| e.name == name);
            exact.or_else(|| {
                let stem = sideless(name);
                file.entries.iter().position(|e| e.name == stem)
            })
        };
        for p in &mut self.params {
            let found = find(&p.name).or_else(|| {
                p.name
                    .strip_prefix("phase3.")
                    .and_then(|rest| find(&format!("phase2.{rest}")))
            });
            if let Some(k) = found {
                let e = &file.entries[k];
                used[k] = true;
                let start = if use_values { e.value } else { e.mean };
                p.mean = start.clamp(p.min, p.max);
                if p.mean != start {
                    clamped.push(ClampedStart {
                        name: p.name.clone(),
                        value: start,
                        min: p.min,
                        max: p.max,
                    });
                }
                p.std = e.std.max(0.0);
            }
        }
        let unmatched = file
            .entries
            .iter()
            .zip(used)
            .filter(|(_, u)| !u)
            .map(|(e, _)| e.name.clone())
            .collect();
        InitReport { unmatched, clamped }
    }
}

/// What [`ParameterSpace::apply_init`] could not take as given.
#[derive(Clone, Debug, Default, PartialEq, Serialize)]
pub struct InitReport {
    /// The file's names that match no parameter.
    pub unmatched: Vec<String>,
    /// Start values outside their parameter's bounds, which start at the nearer bound instead.
    pub clamped: Vec<ClampedStart>,
}

/// A start value moved into its parameter's bounds.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct ClampedStart {
    /// The parameter.
    pub name: String,
    /// The value the init file gave.
    pub value: f64,
    /// The parameter's lower bound.
    pub min: f64,
    /// The parameter's upper bound.
    pub max: f64,
}

/// A parameter name with the side suffixes removed from its muscle part:
/// `phase1.vasti_r-hamstrings_r.KL` → `phase1.vasti-hamstrings.KL`.
pub fn sideless(name: &str) -> String {
    let strip = |n: &str| {
        n.strip_suffix("_r")
            .or_else(|| n.strip_suffix("_l"))
            .unwrap_or(n)
            .to_string()
    };
    name.split('.')
        .map(|part| part.split('-').map(strip).collect::<Vec<_>>().join("-"))
        .collect::<Vec<_>>()
        .join(".")
}

/// One line of a `.par` file.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ParEntry {
    /// Parameter name.
    pub name: String,
    /// The individual's value (what evaluation uses).
    pub value: f64,
    /// Distribution mean (what a new optimisation starts from).
    pub mean: f64,
    /// Distribution standard deviation (0 locks the parameter).
    pub std: f64,
}

/// A SCONE-style parameter file.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct ParFile {
    /// Entries in file order.
    pub entries: Vec<ParEntry>,
}

impl ParFile {
    /// Builds a file from names, values, means and stds.
    pub fn new(space: &ParameterSpace, values: &[f64], means: &[f64], stds: &[f64]) -> Self {
        Self {
            entries: space
                .params
                .iter()
                .enumerate()
                .map(|(i, p)| ParEntry {
                    name: p.name.clone(),
                    value: values[i],
                    mean: means[i],
                    std: stds[i],
                })
                .collect(),
        }
    }

    /// The file text: `name value mean std`, values written so they read back bit-exactly.
    pub fn to_text(&self) -> String {
        let width = self.entries.iter().map(|e| e.name.len()).max().unwrap_or(0);
        let mut s = String::new();
        for e in &self.entries {
            let _ = writeln!(
                s,
                "{:<width$} {:?} {:?} {:?}",
                e.name, e.value, e.mean, e.std
            );
        }
        s
    }

    /// Parses `.par` text; `#` and `;` start comments; `file` is used in messages.
    pub fn parse(text: &str, file: &str) -> Result<Self, ParamError> {
        let mut entries = Vec::new();
        let mut seen = HashMap::new();
        for (i, raw) in text.lines().enumerate() {
            let line = raw.split(['#', ';']).next().unwrap_or("").trim();
            if line.is_empty() {
                continue;
            }
            let err = |message: String| ParamError::Format {
                file: file.to_string(),
                line: i + 1,
                message,
            };
            let fields: Vec<&str> = line.split_whitespace().collect();
            if fields.len() < 2 || fields.len() > 4 {
                return Err(err(format!(
                    "expected `name value mean std`, found {} fields",
                    fields.len()
                )));
            }
            // The field's position, not its text: a wrong file is not echoed back.
            let num = |k: usize, what: &str| -> Result<f64, ParamError> {
                match fields[k].parse::<f64>() {
                    Ok(v) if v.is_finite() => Ok(v),
                    Ok(_) => Err(err(format!(
                        "the {what} (field {}) must be a finite number",
                        k + 1
                    ))),
                    Err(_) => Err(err(format!("the {what} (field {}) is not a number", k + 1))),
                }
            };
            let value = num(1, "value")?;
            let mean = if fields.len() > 2 {
                num(2, "mean")?
            } else {
                value
            };
            let std = if fields.len() > 3 {
                num(3, "std")?
            } else {
                0.0
            };
            if !(0.0..=MAX_STD).contains(&std) {
                return Err(err(format!(
                    "the std (field 4) must be between 0 (locked) and {MAX_STD}, found {std:?}"
                )));
            }
            if seen.insert(fields[0].to_string(), i).is_some() {
                return Err(err(format!("parameter `{}` appears twice", fields[0])));
            }
            entries.push(ParEntry {
                name: fields[0].to_string(),
                value,
                mean,
                std,
            });
        }
        if entries.is_empty() {
            return Err(ParamError::Format {
                file: file.to_string(),
                line: 1,
                message: "no parameters: expected lines of `name value mean std`".into(),
            });
        }
        Ok(Self { entries })
    }

    /// Value of a parameter by name.
    pub fn value(&self, name: &str) -> Option<f64> {
        self.entry(name).map(|e| e.value)
    }

    /// The entry named exactly `name`, if the file has one.
    pub fn entry(&self, name: &str) -> Option<&ParEntry> {
        self.entries.iter().find(|e| e.name == name)
    }
}

/// Largest standard deviation a `.par` file may give a parameter: far above any gain or prosthesis
/// setting's range, far below what overflows σ.
pub const MAX_STD: f64 = 1e6;

/// How to turn a result's `.par` file into the init file of the next optimisation (`sts-opt
/// init`): every mean starts at the entry's value, then stds and values are edited by name
/// pattern. The edits apply in this order whatever the order on the command line: fill zero stds
/// from another file, take stds by pattern from other files, scale, set, lock, keep only, take
/// values by pattern from other files, set values.
/// Patterns are names with `*` for any run of characters (`phase3.*`); a pattern that names no
/// parameter is an error, so a typo cannot silently lock or free nothing.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct InitEdit {
    /// Where an entry's std is 0, take the std of the same name in this file (if it has one):
    /// unlocks what the result had locked, at the step size of an earlier search.
    pub stds_from: Option<ParFile>,
    /// Give matching entries the stds of the same names in the file (an earlier step's start),
    /// whatever their own: a chain of steps that each scaled the stds of the best before it
    /// would compound CMA-ES's own shrinking. Entries the file lacks keep theirs.
    pub stds_of: Vec<(String, ParFile)>,
    /// Multiply the std of matching entries by the factor.
    pub scale: Vec<(String, f64)>,
    /// Set the std of matching entries.
    pub std: Vec<(String, f64)>,
    /// Lock matching entries (std 0).
    pub lock: Vec<String>,
    /// If not empty: lock every entry that matches none of these.
    pub only: Vec<String>,
    /// Give matching entries the values (and means) of the same names in the file, their stds
    /// kept: splices one result's controller phase into another's (`phase3.*` of a standing
    /// search into a rise). Entries the file lacks keep theirs.
    pub values_of: Vec<(String, ParFile)>,
    /// Set value and mean of matching entries.
    pub value: Vec<(String, f64)>,
}

/// `count` standard normal numbers from a generator seeded by `seed` and `sample` alone: the
/// relative deviations of random perturbation number `sample` (`sts-opt robustness`, a
/// scenario's `also_scored_randomly`), the same whatever else is drawn or in which order.
pub fn normal_deviations(seed: u64, sample: u64, count: usize) -> Vec<f64> {
    use rand::{RngExt, SeedableRng};
    let mut rng = rand::rngs::Xoshiro256PlusPlus::seed_from_u64(
        seed ^ sample.wrapping_add(1).wrapping_mul(0x9E37_79B9_7F4A_7C15),
    );
    (0..count)
        .map(|_| rng.sample::<f64, _>(rand_distr::StandardNormal))
        .collect()
}

/// Largest relative spread of a random perturbation: a factor 1 + spread·ε turns negative only
/// for ε below −1/spread, −10 here, which a normal deviate never reaches in practice.
pub const MAX_SPREAD: f64 = 0.1;

/// Whether `spread` is a relative spread a random perturbation accepts: above 0, at most
/// [`MAX_SPREAD`].
pub fn is_valid_spread(spread: f64) -> bool {
    spread.is_finite() && spread > 0.0 && spread <= MAX_SPREAD
}

/// The factors of random perturbation number `sample` of the parameters `selected`: (index,
/// 1 + spread·ε) with ε from [`normal_deviations`]. A scenario's `also_scored_randomly` and
/// `sts-opt robustness` both perturb with these, so their perturbation k is the same.
pub fn random_factors(
    selected: &[usize],
    seed: u64,
    sample: u64,
    spread: f64,
) -> Vec<(usize, f64)> {
    let eps = normal_deviations(seed, sample, selected.len());
    selected
        .iter()
        .zip(eps)
        .map(|(&i, e)| (i, 1.0 + spread * e))
        .collect()
}

/// `x` with each (index, factor) of `factors` applied (the value multiplied by the factor),
/// written into `out`, which is cleared first.
pub fn scaled_into(x: &[f64], factors: &[(usize, f64)], out: &mut Vec<f64>) {
    out.clear();
    out.extend_from_slice(x);
    for &(i, factor) in factors {
        out[i] *= factor;
    }
}

/// Whether `name` matches `pattern`, where `*` stands for any run of characters (none included).
pub fn matches_pattern(pattern: &str, name: &str) -> bool {
    let mut parts = pattern.split('*');
    let first = parts.next().unwrap_or("");
    let Some(mut rest) = name.strip_prefix(first) else {
        return false;
    };
    let parts: Vec<&str> = parts.collect();
    let Some((last, middle)) = parts.split_last() else {
        return rest.is_empty();
    };
    for part in middle {
        match rest.find(part) {
            Some(i) => rest = &rest[i + part.len()..],
            None => return false,
        }
    }
    rest.len() >= last.len() && rest.ends_with(last)
}

impl InitEdit {
    /// The edited file, or a message naming the first pattern that matches no entry.
    pub fn apply(&self, file: &ParFile) -> Result<ParFile, String> {
        for (option, list) in [("scale", &self.scale), ("std", &self.std)] {
            if let Some((p, v)) = list.iter().find(|(_, v)| *v < 0.0) {
                return Err(format!("--{option} {p}={v}: a std cannot be negative"));
            }
        }
        let mut out = file.clone();
        for e in &mut out.entries {
            e.mean = e.value;
        }
        if let Some(other) = &self.stds_from {
            let stds: HashMap<&str, f64> = other
                .entries
                .iter()
                .map(|e| (e.name.as_str(), e.std))
                .collect();
            for e in out.entries.iter_mut().filter(|e| e.std == 0.0) {
                if let Some(&std) = stds.get(e.name.as_str()) {
                    e.std = std;
                }
            }
        }
        for (p, other) in &self.stds_of {
            for (i, e) in taken_from(&out, "stds-of", p, other)? {
                out.entries[i].std = e.std;
            }
        }
        for (p, factor) in &self.scale {
            for i in matching(&out, "scale", p)? {
                out.entries[i].std *= factor;
            }
        }
        for (p, std) in &self.std {
            for i in matching(&out, "std", p)? {
                out.entries[i].std = *std;
            }
        }
        for p in &self.lock {
            for i in matching(&out, "lock", p)? {
                out.entries[i].std = 0.0;
            }
        }
        if !self.only.is_empty() {
            let mut kept = vec![false; out.entries.len()];
            for p in &self.only {
                for i in matching(&out, "only", p)? {
                    kept[i] = true;
                }
            }
            for (e, k) in out.entries.iter_mut().zip(kept) {
                if !k {
                    e.std = 0.0;
                }
            }
        }
        for (p, other) in &self.values_of {
            for (i, e) in taken_from(&out, "values-of", p, other)? {
                out.entries[i].value = e.value;
                out.entries[i].mean = e.value;
            }
        }
        for (p, v) in &self.value {
            for i in matching(&out, "value", p)? {
                out.entries[i].value = *v;
                out.entries[i].mean = *v;
            }
        }
        Ok(out)
    }
}

/// Splits a command-line `PATTERN=FILE` (`--stds-of 'phase3.*=start.par'`).
pub fn parse_pattern_path(arg: &str) -> Result<(String, std::path::PathBuf), String> {
    match arg.split_once('=') {
        Some((pattern, path)) if !pattern.is_empty() && !path.is_empty() => {
            Ok((pattern.to_string(), path.into()))
        }
        _ => Err(format!("`{arg}`: expected PATTERN=FILE")),
    }
}

/// The entries of `file` that match `pattern`, each with the entry of the same name in `other`;
/// an error when `other` has none of them (a wrong file, not a partial match).
fn taken_from<'a>(
    file: &ParFile,
    option: &str,
    pattern: &str,
    other: &'a ParFile,
) -> Result<Vec<(usize, &'a ParEntry)>, String> {
    let pairs: Vec<(usize, &ParEntry)> = matching(file, option, pattern)?
        .into_iter()
        .filter_map(|i| other.entry(&file.entries[i].name).map(|e| (i, e)))
        .collect();
    if pairs.is_empty() {
        Err(format!(
            "--{option} {pattern}=...: the file has none of the parameters it matches"
        ))
    } else {
        Ok(pairs)
    }
}

/// Indices (in order) of the `names` that `pattern` matches ([`matches_pattern`]).
pub fn indices_matching<'a>(names: impl Iterator<Item = &'a str>, pattern: &str) -> Vec<usize> {
    names
        .enumerate()
        .filter(|(_, name)| matches_pattern(pattern, name))
        .map(|(i, _)| i)
        .collect()
}

/// Indices of the entries `pattern` matches, or a message naming `--option` if there are none.
fn matching(file: &ParFile, option: &str, pattern: &str) -> Result<Vec<usize>, String> {
    let hits = indices_matching(file.entries.iter().map(|e| e.name.as_str()), pattern);
    if hits.is_empty() {
        Err(format!("--{option} {pattern}: no parameter matches"))
    } else {
        Ok(hits)
    }
}

/// Parses `PATTERN=NUMBER` (the `--scale`, `--std` and `--value` arguments of `sts-opt init`).
pub fn parse_pattern_number(arg: &str) -> Result<(String, f64), String> {
    let (pattern, number) = arg
        .rsplit_once('=')
        .ok_or_else(|| format!("`{arg}`: expected PATTERN=NUMBER"))?;
    let v: f64 = number
        .trim()
        .parse()
        .map_err(|_| format!("`{arg}`: `{number}` is not a number"))?;
    if pattern.is_empty() || !v.is_finite() {
        return Err(format!("`{arg}`: expected PATTERN=NUMBER"));
    }
    Ok((pattern.to_string(), v))
}
