//! Parameter sweeps: `name=START:STOP:STEP` ranges expanded into a grid of locked values, each
//! point re-optimised from the same initial guess, or, chained, from its neighbour's best;
//! results tabulated and plotted.

use crate::evaluate::Evaluator;
use crate::optim::run::{
    Outcome, Reporter, claim_run_dir, drive, initial_checkpoint, lock_run_dir, read_checkpoint_of,
    write_run_files,
};
use crate::output::write_atomic;
use crate::params::ParFile;
use crate::scenario::{Scenario, load_scenario};
use rayon::prelude::*;
use std::fmt::Write as _;
use std::path::{Path, PathBuf};
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};

/// One swept parameter and its values.
#[derive(Debug, Clone, PartialEq)]
pub struct SweepAxis {
    /// Parameter name.
    pub name: String,
    /// Values, START to STOP inclusive in steps of STEP.
    pub values: Vec<f64>,
}

/// Parses `name=START:STOP:STEP`; rejects a zero or negative step, start > stop and non-numbers.
pub fn parse_axis(arg: &str) -> Result<SweepAxis, String> {
    let (name, range) = arg
        .split_once('=')
        .ok_or_else(|| format!("`{arg}`: expected NAME=START:STOP:STEP"))?;
    let parts: Vec<&str> = range.split(':').collect();
    if parts.len() != 3 {
        return Err(format!(
            "`{arg}`: expected NAME=START:STOP:STEP, found {} fields after `=`",
            parts.len()
        ));
    }
    let num = |s: &str| {
        s.trim()
            .parse::<f64>()
            .map_err(|_| format!("`{arg}`: `{s}` is not a number"))
    };
    let (start, stop, step) = (num(parts[0])?, num(parts[1])?, num(parts[2])?);
    if !(start.is_finite() && stop.is_finite() && step.is_finite()) {
        return Err(format!("`{arg}`: values must be finite"));
    }
    if step <= 0.0 {
        return Err(format!("`{arg}`: the step must be positive, found {step}"));
    }
    if start > stop {
        return Err(format!(
            "`{arg}`: start {start} is greater than stop {stop}"
        ));
    }
    let n = ((stop - start) / step + 1e-9).floor() as usize + 1;
    if n > 10_000 {
        return Err(format!("`{arg}`: {n} points is too many"));
    }
    let decimals = match (decimals(parts[0]), decimals(parts[2])) {
        (Some(a), Some(b)) => Some(a.max(b)),
        _ => None,
    };
    Ok(SweepAxis {
        name: name.trim().to_string(),
        values: (0..n)
            .map(|i| round_to(start + i as f64 * step, decimals))
            .collect(),
    })
}

/// Digits after the decimal point as written (`0.1432` → 4), or `None` for a number in
/// exponent notation, whose value is then left as computed.
fn decimals(written: &str) -> Option<i32> {
    let written = written.trim();
    if written.contains(['e', 'E']) {
        return None;
    }
    Some(written.split_once('.').map_or(0, |(_, f)| f.len() as i32))
}

/// `v` rounded to `decimals` places, so that a grid point is the number a user would write
/// (0.3, not 0.1 + 2 × 0.1 = 0.30000000000000004): the same double as parsing it.
fn round_to(v: f64, decimals: Option<i32>) -> f64 {
    match decimals {
        Some(d) if d <= 15 => {
            let scale = 10f64.powi(d);
            (v * scale).round() / scale
        }
        _ => v,
    }
}

/// The cartesian product of the axes' values, first axis slowest.
pub fn grid(axes: &[SweepAxis]) -> Result<Vec<Vec<f64>>, String> {
    let count = axes
        .iter()
        .try_fold(1usize, |n, a| n.checked_mul(a.values.len()))
        .filter(|&n| n <= MAX_GRID_POINTS);
    if count.is_none() {
        let sizes: Vec<String> = axes.iter().map(|a| a.values.len().to_string()).collect();
        return Err(format!(
            "a grid of {} points is over the {MAX_GRID_POINTS} a sweep may have; use coarser steps",
            sizes.join(" × ")
        ));
    }
    let mut points = vec![Vec::new()];
    for a in axes {
        points = points
            .iter()
            .flat_map(|p| a.values.iter().map(move |&v| [p.clone(), vec![v]].concat()))
            .collect();
    }
    Ok(points)
}

/// Most points a sweep's grid may have in all.
pub const MAX_GRID_POINTS: usize = 10_000;

/// The order a chained sweep of one axis runs its `values` (ascending) in, from an initial guess
/// at `start`: the indices of the values at or above `start`, upward, and those below it,
/// downward. Each chain's first point starts from the initial guess and every later one from
/// the best of the point before it, so no point is more than one step from where it starts
/// and the two chains can run side by side.
pub fn chains(values: &[f64], start: f64) -> [Vec<usize>; 2] {
    let up = (0..values.len()).filter(|&k| values[k] >= start).collect();
    let down = (0..values.len())
        .rev()
        .filter(|&k| values[k] < start)
        .collect();
    [up, down]
}

/// One sweep point's outcome.
#[derive(Debug, Clone, PartialEq)]
pub struct PointOutcome {
    /// The swept values.
    pub point: Vec<f64>,
    /// The score of the point's best.
    pub cost: f64,
    /// Degree of asymmetry of the vertical ground reaction force (%).
    pub grf_doa: f64,
    /// Degree of asymmetry of the peak knee moments (%).
    pub knee_doa: f64,
    /// Whether the point's best meets the baseline's criteria over 0–5 s (it stands).
    pub meets_criteria: bool,
}

/// What every point of a sweep shares: the scenario file, its overrides, the scenario they
/// load to (the initial guess), the swept parameters' indices, the sweep's folder, each point's
/// worker threads (the cores shared among the points that run side by side) and whether points
/// with a checkpoint continue from it.
pub struct Sweep<'a> {
    /// Scenario file.
    pub scenario: &'a Path,
    /// Overrides every point loads it with (the initial guess's init file among them).
    pub overrides: &'a [String],
    /// The scenario as loaded with `overrides`.
    pub base: Scenario,
    /// Indices of the swept parameters, in axis order.
    pub indices: Vec<usize>,
    /// The sweep's folder: point k runs in `<root>/<scenario name>/point-k`.
    pub root: PathBuf,
    /// Worker threads of each point.
    pub threads: usize,
    /// Whether a point with a checkpoint continues from it.
    pub resume: bool,
}

/// The indices of the swept parameters in `base`, or a message naming an unknown parameter
/// (with some that exist) or a value outside its parameter's bounds.
pub fn indices_of(base: &Scenario, axes: &[SweepAxis]) -> Result<Vec<usize>, String> {
    axes.iter()
        .map(|a| {
            let i = base.params.index(&a.name).ok_or_else(|| {
                let close: Vec<&str> = base
                    .params
                    .params
                    .iter()
                    .map(|p| p.name.as_str())
                    .filter(|n| {
                        n.starts_with("prosthesis.")
                            || n.contains(a.name.split('.').next().unwrap_or(""))
                    })
                    .take(8)
                    .collect();
                if close.is_empty() {
                    format!(
                        "unknown parameter `{}` (`sts-opt resolve SCENARIO` lists the scenario's parameters)",
                        a.name
                    )
                } else {
                    format!("unknown parameter `{}` (e.g. {})", a.name, close.join(", "))
                }
            })?;
            let p = &base.params.params[i];
            match a.values.iter().find(|v| **v < p.min || **v > p.max) {
                Some(v) => Err(format!(
                    "{} = {v} lies outside its bounds [{}, {}]",
                    a.name, p.min, p.max
                )),
                None => Ok(i),
            }
        })
        .collect()
}

impl Sweep<'_> {
    /// The folder of point `k`.
    pub fn point_dir(&self, k: usize) -> PathBuf {
        self.root
            .join(&self.base.spec.name)
            .join(format!("point-{k}"))
    }

    /// Optimises every point, unchained side by side from `guess`, or along `chains` (each
    /// chain's points one after the other, each from the best of the one before; the chains
    /// side by side), on rayon's threads. Returns each point's outcome in point order, `None`
    /// for a point interrupted (checkpointed) or not started; `say` receives a line per point.
    /// A point after a failed one in its chain fails too.
    pub fn run(
        &self,
        points: &[Vec<f64>],
        chains: Option<&[Vec<usize>; 2]>,
        guess: &[f64],
        interrupt: &Arc<AtomicBool>,
        say: &(dyn Fn(String) + Sync),
    ) -> Result<Vec<Option<PointOutcome>>, String> {
        let Some(chains) = chains else {
            return points
                .par_iter()
                .enumerate()
                .map(|(k, point)| {
                    Ok(self
                        .run_point(k, point, guess, interrupt, say)?
                        .map(|d| d.0))
                })
                .collect();
        };
        let mut rows: Vec<(usize, Result<Option<PointOutcome>, String>)> = chains
            .par_iter()
            .flat_map_iter(|order| {
                let mut from = guess.to_vec();
                let mut failed = false;
                order
                    .iter()
                    .map(|&k| {
                        let outcome = if failed {
                            Err(format!("point {k}: the point before it failed"))
                        } else {
                            self.run_point(k, &points[k], &from, interrupt, say)
                        };
                        let row = outcome.map(|done| {
                            done.map(|(row, best)| {
                                from = best;
                                row
                            })
                        });
                        failed = row.is_err();
                        (k, row)
                    })
                    .collect::<Vec<_>>()
            })
            .collect();
        rows.sort_by_key(|(k, _)| *k);
        rows.into_iter().map(|(_, r)| r).collect()
    }

    /// Optimises point `k` (the swept values `point`) from `start` (a full parameter vector):
    /// writes its start, the swept values locked (std 0), as the point's `start.par`, loads
    /// the scenario with that as its init file (so the point's `scenario.ron` names where it
    /// began), runs it (on resume, from its checkpoint where it has one) and scores its best;
    /// returns the outcome and the best vector, or None when interrupted (before it started,
    /// or checkpointed after a generation).
    fn run_point(
        &self,
        k: usize,
        point: &[f64],
        start: &[f64],
        interrupt: &Arc<AtomicBool>,
        say: &(dyn Fn(String) + Sync),
    ) -> Result<Option<(PointOutcome, Vec<f64>)>, String> {
        if interrupt.load(Ordering::SeqCst) {
            return Ok(None);
        }
        let mut values = start.to_vec();
        let mut stds = self.base.params.stds();
        for (&i, &v) in self.indices.iter().zip(point) {
            values[i] = v;
            stds[i] = 0.0;
        }
        let dir = self.point_dir(k);
        let at = |p: &Path, e: std::io::Error| format!("{}: {e}", p.display());
        // The point's folder is held before anything is written into it.
        let resuming = self.resume && dir.join("checkpoint.json").exists();
        let lock = if resuming {
            lock_run_dir(&dir)
        } else {
            claim_run_dir(&self.root, &self.base.spec.name, &format!("point-{k}")).map(|(_, l)| l)
        }
        .map_err(|e| e.to_string())?;
        let start_par = dir.join("start.par");
        let par = ParFile::new(&self.base.params, &values, &values, &stds);
        write_atomic(&start_par, par.to_text().as_bytes()).map_err(|e| at(&start_par, e))?;
        let mut overrides = self.overrides.to_vec();
        overrides.push(format!(
            "optimizer.init_file={:?}",
            start_par.display().to_string()
        ));
        overrides.push("optimizer.init_use_values=true".into());
        let mut s = load_scenario(self.scenario, &overrides).map_err(|e| e.to_string())?;
        s.spec.optimizer.threads = self.threads;
        let mut cp = if resuming {
            read_checkpoint_of(
                &dir,
                &s,
                "--resume needs the command line the sweep started with",
            )
            .map_err(|e| e.to_string())?
        } else {
            write_run_files(&s, &dir).map_err(|e| e.to_string())?;
            initial_checkpoint(&s)
        };
        let _lock = lock;
        let model = s.model.clone();
        let ev = Evaluator::new(s);
        let outcome =
            drive(&mut cp, &ev, &dir, Reporter::Quiet, interrupt).map_err(|e| e.to_string())?;
        if outcome == Outcome::Interrupted {
            say(format!(
                "point {k} {point:?}: interrupted after {} evaluations, checkpointed",
                cp.evaluations
            ));
            return Ok(None);
        }
        let best = cp.best.ok_or("no generation ran")?;
        let (score, table) = ev.evaluate_recorded(&best.x, 10);
        let (a, _) = crate::report::analyse(&model, &table)?;
        let meets_criteria = a.criteria.as_ref().is_some_and(|c| c.all_met());
        say(format!(
            "point {k} {point:?}: cost {:.6}, GRF DoA {:.1} %, knee moment DoA {:.1} %, {}",
            score.total,
            a.grf_doa,
            a.knee_doa,
            if meets_criteria {
                "meets the criteria"
            } else {
                "does not meet the criteria"
            }
        ));
        let row = PointOutcome {
            point: point.to_vec(),
            cost: score.total,
            grf_doa: a.grf_doa,
            knee_doa: a.knee_doa,
            meets_criteria,
        };
        Ok(Some((row, best.x)))
    }
}

/// `sweep.csv`: the swept values, then cost, GRF and knee moment asymmetry (%) and whether the
/// point meets the criteria, a row per point.
pub fn csv(axes: &[SweepAxis], rows: &[PointOutcome]) -> String {
    let mut csv = axes
        .iter()
        .map(|a| a.name.clone())
        .collect::<Vec<_>>()
        .join(",");
    csv.push_str(",cost,grf_doa_percent,knee_moment_doa_percent,meets_criteria\n");
    for r in rows {
        let values: Vec<String> = r.point.iter().map(|v| format!("{v:?}")).collect();
        let _ = writeln!(
            csv,
            "{},{:?},{:?},{:?},{}",
            values.join(","),
            r.cost,
            r.grf_doa,
            r.knee_doa,
            r.meets_criteria
        );
    }
    csv
}

/// `sweep.svg`: cost, GRF asymmetry and knee moment asymmetry against the first swept value,
/// with vertical lines at the points that meet the criteria.
pub fn svg(axes: &[SweepAxis], rows: &[PointOutcome]) -> String {
    let x: Vec<f64> = rows.iter().map(|r| r.point[0]).collect();
    let standing: Vec<f64> = rows
        .iter()
        .filter(|r| r.meets_criteria)
        .map(|r| r.point[0])
        .collect();
    let chart = |title: &str, unit: &str, y: Vec<f64>| crate::svg::Chart {
        title: title.into(),
        x_label: axes[0].name.clone(),
        y_label: unit.into(),
        series: vec![crate::svg::Series {
            name: title.into(),
            x: x.clone(),
            y,
            dashed: false,
        }],
        markers: standing.clone(),
    };
    crate::svg::grid(
        &[
            chart(
                "cost (vertical lines: points that meet the criteria)",
                "score",
                rows.iter().map(|r| r.cost).collect(),
            ),
            chart(
                "vertical GRF asymmetry",
                "%",
                rows.iter().map(|r| r.grf_doa).collect(),
            ),
            chart(
                "knee moment asymmetry",
                "%",
                rows.iter().map(|r| r.knee_doa).collect(),
            ),
        ],
        3,
    )
}
