//! The optimisation run: batches of independent CMA-ES members evaluated in parallel, rounds in
//! which the best of a batch seeds the next, checkpoints after every generation, and the files
//! of a run folder. A resumed run continues bit-for-bit where the checkpoint left off.
//!
//! Folder layout (`results/<scenario>/<run>/`): `scenario.ron` (resolved, overrides applied),
//! `run.json`, `history.csv`, `best.par`, `best.ron`, `checkpoint.json`, `log.txt`.

use crate::evaluate::Evaluator;
use crate::objective::Score;
use crate::optim::cmaes::CmaEs;
use crate::output::write_atomic;
use crate::params::ParFile;
use crate::scenario::Scenario;
use rayon::prelude::*;
use serde::{Deserialize, Serialize};
use std::fmt::Write as _;
use std::io::Write as _;
use std::path::{Path, PathBuf};
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::Instant;

/// One CMA-ES member of a batch.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct Member {
    /// Its optimiser state.
    pub es: CmaEs,
    /// Best parameter vector found by this member.
    pub best_x: Vec<f64>,
    /// Its score (None before the first generation).
    pub best: Option<f64>,
    /// Generations done in this round.
    pub generations: u64,
    /// Best score and generation at the start of the current stall window.
    pub stall_reference: (Option<f64>, u64),
    /// Why the member stopped, once it has.
    pub done: Option<String>,
}

/// One line of `history.csv`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct HistoryRow {
    /// Round (0-based).
    pub round: usize,
    /// Batch member (0-based).
    pub member: usize,
    /// Generation within the round (1-based).
    pub generation: u64,
    /// Evaluations of the whole run so far.
    pub evaluations: u64,
    /// Member's best candidate score so far. The run's start, evaluated before generation 1,
    /// is not a candidate: where no candidate beats it, `best.par` is the start and scores below
    /// this column.
    pub best: f64,
    /// Best score of this generation.
    pub generation_best: f64,
    /// Median score of this generation.
    pub median: f64,
    /// CMA-ES step size σ after the update.
    pub sigma: f64,
    /// Evaluations per second of wall time in this generation (the only non-deterministic column).
    pub evals_per_s: f64,
}

/// The best individual of the run.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct Best {
    /// Parameter values.
    pub x: Vec<f64>,
    /// Distribution mean of its member when it was found.
    pub mean: Vec<f64>,
    /// Distribution std of its member when it was found.
    pub std: Vec<f64>,
    /// Its score with breakdown.
    pub score: Score,
    /// Round, member and generation that found it; generation 0: the starting point.
    pub found: (usize, usize, u64),
}

/// Everything needed to continue a run exactly.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct Checkpoint {
    /// Format version.
    pub format: u32,
    /// Hash of the resolved scenario.
    pub scenario_hash: u64,
    /// Current round.
    pub round: usize,
    /// Generations per member and round.
    pub generation_limit: u64,
    /// Batch members of the current round.
    pub members: Vec<Member>,
    /// All history rows so far.
    pub history: Vec<HistoryRow>,
    /// Best so far.
    pub best: Option<Best>,
    /// Evaluations so far.
    pub evaluations: u64,
    /// Whether the run is complete.
    pub finished: bool,
}

/// Problems running or resuming.
#[derive(Debug, thiserror::Error)]
pub enum RunError {
    /// A file or folder could not be written or read.
    #[error("{path}: {source}")]
    Io {
        /// Path.
        path: PathBuf,
        /// Cause.
        source: std::io::Error,
    },
    /// The checkpoint cannot be used.
    #[error(
        "{path}: the checkpoint is corrupted or truncated ({message}); nothing was overwritten"
    )]
    Corrupt {
        /// Path.
        path: PathBuf,
        /// Parser message.
        message: String,
    },
    /// The scenario file of the run no longer matches its checkpoint.
    #[error("{0}")]
    Mismatch(String),
    /// Another process holds the run folder.
    #[error("{}: in use by {holder}; a run folder has one owner at a time", dir.display())]
    Busy {
        /// The run folder.
        dir: PathBuf,
        /// Who holds it (`pid N on HOST`).
        holder: String,
    },
}

fn io(path: &Path) -> impl FnOnce(std::io::Error) -> RunError + '_ {
    move |source| RunError::Io {
        path: path.to_path_buf(),
        source,
    }
}

/// How a run reports progress.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Reporter {
    /// Progress bar on a terminal.
    Bar,
    /// One plain line per generation.
    Lines,
    /// JSON-lines events on stdout.
    Json,
    /// Nothing (runs inside a sweep).
    Quiet,
}

/// How a call to [`drive`] ended.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum Outcome {
    /// All rounds done.
    Finished,
    /// Stopped by the interrupt flag after checkpointing.
    Interrupted,
}

/// Seed of batch member `k` in round `r`.
pub fn member_seed(base: u64, round: usize, k: usize) -> u64 {
    crate::scenario::fnv1a(format!("{base}/{round}/{k}").as_bytes())
}

/// A fresh checkpoint for round `round` with members starting from `mean` (std from the scenario).
fn new_round(s: &Scenario, mean: &[f64], round: usize) -> Vec<Member> {
    let o = &s.spec.optimizer;
    let stds: Vec<f64> = s.params.stds().iter().map(|v| v * o.std_scale).collect();
    (0..o.batch)
        .map(|k| Member {
            es: CmaEs::new(
                mean.to_vec(),
                &stds,
                s.params.lower(),
                s.params.upper(),
                o.population,
                member_seed(o.seed, round, k),
            )
            .with_covariance(o.covariance),
            best_x: mean.to_vec(),
            best: None,
            generations: 0,
            stall_reference: (None, 0),
            done: None,
        })
        .collect()
}

/// The first checkpoint of a run.
pub fn initial_checkpoint(s: &Scenario) -> Checkpoint {
    Checkpoint {
        format: CHECKPOINT_FORMAT,
        scenario_hash: s.hash,
        round: 0,
        generation_limit: s.spec.optimizer.generations,
        members: new_round(s, &s.params.means(), 0),
        history: Vec::new(),
        best: None,
        evaluations: 0,
        finished: false,
    }
}

/// The checkpoint format this version writes and reads.
pub const CHECKPOINT_FORMAT: u32 = 2;

/// `checkpoint.json` as written: the format, the FNV-1a hash of the checkpoint's exact JSON text
/// (16 hex digits), and that text.
#[derive(Deserialize)]
struct Envelope<'a> {
    format: u32,
    checksum: String,
    #[serde(borrow)]
    checkpoint: &'a serde_json::value::RawValue,
}

/// The text of `checkpoint.json` for `cp`.
fn checkpoint_text(cp: &Checkpoint) -> String {
    let body = serde_json::to_string(cp).expect("checkpoint serialises");
    format!(
        "{{\"format\":{CHECKPOINT_FORMAT},\"checksum\":\"{:016x}\",\"checkpoint\":{body}}}",
        crate::scenario::fnv1a(body.as_bytes())
    )
}

/// Reads a checkpoint, checking its format, its checksum and that its numbers fit together
/// ([`Checkpoint::validate`]); anything else is reported as corrupt, and nothing is written.
pub fn read_checkpoint(dir: &Path) -> Result<Checkpoint, RunError> {
    let path = dir.join("checkpoint.json");
    let text = crate::output::read_input(&path).map_err(io(&path))?;
    let corrupt = |message: String| RunError::Corrupt {
        path: path.clone(),
        message,
    };
    let envelope: Envelope = serde_json::from_str(&text).map_err(|e| {
        corrupt(format!(
            "{e}; a checkpoint is {{\"format\": {CHECKPOINT_FORMAT}, \"checksum\": .., \"checkpoint\": ..}}"
        ))
    })?;
    if envelope.format != CHECKPOINT_FORMAT {
        return Err(corrupt(format!(
            "format {} where this version reads format {CHECKPOINT_FORMAT}",
            envelope.format
        )));
    }
    let body = envelope.checkpoint.get();
    let sum = format!("{:016x}", crate::scenario::fnv1a(body.as_bytes()));
    if sum != envelope.checksum {
        return Err(corrupt(format!(
            "checksum {} does not match its contents ({sum}): the file was changed or damaged",
            envelope.checksum
        )));
    }
    let cp: Checkpoint = serde_json::from_str(body).map_err(|e| corrupt(e.to_string()))?;
    cp.validate().map_err(corrupt)?;
    Ok(cp)
}

impl Checkpoint {
    /// Checks that the checkpoint's parts fit together, so that continuing it cannot index out
    /// of range, divide by zero or loop for ever.
    pub fn validate(&self) -> Result<(), String> {
        use crate::scenario::{MAX_BATCH, MAX_GENERATIONS};
        if self.format != CHECKPOINT_FORMAT {
            return Err(format!("inner format {}", self.format));
        }
        if self.members.is_empty() || self.members.len() > MAX_BATCH {
            return Err(format!(
                "{} batch members (1 to {MAX_BATCH})",
                self.members.len()
            ));
        }
        if self.generation_limit == 0 || self.generation_limit > MAX_GENERATIONS as u64 {
            return Err(format!(
                "generation limit {} (1 to {MAX_GENERATIONS})",
                self.generation_limit
            ));
        }
        let n = self.members[0].es.mean.len();
        if self.round > crate::scenario::MAX_ROUNDS {
            return Err(format!("round {}", self.round));
        }
        if !self.finished && self.members.iter().all(|m| m.done.is_some()) {
            return Err("every member is done but the run is not finished".into());
        }
        for (k, m) in self.members.iter().enumerate() {
            m.es.validate(n).map_err(|e| format!("member {k}: {e}"))?;
            if m.stall_reference.1 > m.generations || m.es.eigen_evaluations > m.es.evaluations {
                return Err(format!("member {k}: counters run backwards"));
            }
            if m.best_x.len() != n {
                return Err(format!(
                    "member {k}: best_x has {} values, not {n}",
                    m.best_x.len()
                ));
            }
        }
        if let Some(b) = &self.best
            && (b.x.len() != n || b.mean.len() != n || b.std.len() != n)
        {
            return Err(format!("the best individual does not have {n} values"));
        }
        Ok(())
    }
}

/// Reads the checkpoint of a run to continue under scenario `s`, refusing one of another
/// scenario (its hash differs: continuing it would mix two searches); `hint` ends the refusal,
/// saying what to continue with instead.
pub fn read_checkpoint_of(dir: &Path, s: &Scenario, hint: &str) -> Result<Checkpoint, RunError> {
    let cp = read_checkpoint(dir)?;
    let n = cp.members[0].es.mean.len();
    if n != s.params.len() {
        return Err(RunError::Corrupt {
            path: dir.join("checkpoint.json"),
            message: format!(
                "it holds {n} parameters where the scenario has {}",
                s.params.len()
            ),
        });
    }
    if cp.round >= s.spec.optimizer.rounds {
        return Err(RunError::Corrupt {
            path: dir.join("checkpoint.json"),
            message: format!(
                "it is in round {} of a scenario with {} rounds",
                cp.round, s.spec.optimizer.rounds
            ),
        });
    }
    if cp.scenario_hash != s.hash {
        return Err(RunError::Mismatch(format!(
            "{}: the checkpoint is of another scenario (hash {:016x}, this one's {:016x}); {hint}",
            dir.display(),
            cp.scenario_hash,
            s.hash
        )));
    }
    Ok(cp)
}

/// `history.csv` text.
pub fn history_csv(rows: &[HistoryRow]) -> String {
    let mut s = String::from(
        "round,member,generation,evaluations,best,generation_best,median,sigma,evals_per_s\n",
    );
    for r in rows {
        let _ = writeln!(
            s,
            "{},{},{},{},{:?},{:?},{:?},{:?},{:.3}",
            r.round,
            r.member,
            r.generation,
            r.evaluations,
            r.best,
            r.generation_best,
            r.median,
            r.sigma,
            r.evals_per_s
        );
    }
    s
}

/// The best individual as a `.par` file (value = best, mean/std = its member's distribution).
pub fn best_par(s: &Scenario, best: &Best) -> ParFile {
    ParFile::new(&s.params, &best.x, &best.mean, &best.std)
}

/// The best individual as RON: parameters by name and the score breakdown.
pub fn best_ron(s: &Scenario, best: &Best) -> String {
    #[derive(Serialize)]
    struct BestFile<'a> {
        scenario: &'a str,
        score: &'a Score,
        parameters: std::collections::BTreeMap<&'a str, f64>,
    }
    let parameters = s
        .params
        .params
        .iter()
        .zip(&best.x)
        .map(|(p, &v)| (p.name.as_str(), v))
        .collect();
    let file = BestFile {
        scenario: &s.spec.name,
        score: &best.score,
        parameters,
    };
    ron::ser::to_string_pretty(&file, ron::ser::PrettyConfig::default()).unwrap_or_default()
}

fn log(dir: &Path, line: &str) {
    if let Ok(mut f) = std::fs::OpenOptions::new()
        .create(true)
        .append(true)
        .open(dir.join("log.txt"))
    {
        let _ = writeln!(f, "{line}");
    }
}

fn median(v: &[f64]) -> f64 {
    let mut s = v.to_vec();
    s.sort_by(f64::total_cmp);
    let n = s.len();
    if n % 2 == 1 {
        s[n / 2]
    } else {
        0.5 * (s[n / 2 - 1] + s[n / 2])
    }
}

/// Writes history, best files (when `improved`) and the checkpoint, each atomically.
fn save(dir: &Path, s: &Scenario, cp: &Checkpoint, improved: bool) -> Result<(), RunError> {
    let p = dir.join("history.csv");
    write_atomic(&p, history_csv(&cp.history).as_bytes()).map_err(io(&p))?;
    if improved && let Some(best) = &cp.best {
        let p = dir.join("best.par");
        write_atomic(&p, best_par(s, best).to_text().as_bytes()).map_err(io(&p))?;
        let p = dir.join("best.ron");
        write_atomic(&p, best_ron(s, best).as_bytes()).map_err(io(&p))?;
    }
    let p = dir.join("checkpoint.json");
    write_atomic(&p, checkpoint_text(cp).as_bytes()).map_err(io(&p))
}

/// The search as it stands: the distribution mean and stds (σ·√diag C) of the current round's
/// member with the lowest best so far (the first of equals), or None before its first
/// generation. Under noisy scores (`also_scored_randomly`'s `redrawn`) the mean is a steadier
/// estimate than the best individual, which may owe its score to a mild draw.
pub fn current_mean(cp: &Checkpoint) -> Option<(Vec<f64>, Vec<f64>)> {
    cp.members
        .iter()
        .filter_map(|m| m.best.map(|b| (b, m)))
        .min_by(|a, b| a.0.total_cmp(&b.0))
        .map(|(_, m)| (m.es.mean.iter().copied().collect(), m.es.stds()))
}

/// The run-wide number (from 1) of the generation member `k` is about to evaluate: round r's
/// generation g is r·generation_limit + g, so that it is the same however the run was resumed.
fn run_generation(cp: &Checkpoint, k: usize) -> u64 {
    cp.round as u64 * cp.generation_limit + cp.members[k].generations + 1
}

/// Advances one generation of every active member: asks, evaluates all candidates in parallel,
/// tells, records history. Returns whether the run's best improved.
fn generation(cp: &mut Checkpoint, ev: &Evaluator, pool: &rayon::ThreadPool, dir: &Path) -> bool {
    let s = ev.scenario();
    let start = Instant::now();
    let active: Vec<usize> = (0..cp.members.len())
        .filter(|&k| cp.members[k].done.is_none())
        .collect();
    let mut asked: Vec<(usize, Vec<f64>)> = Vec::new();
    for &k in &active {
        asked.extend(cp.members[k].es.ask().iter().map(|x| (k, x.clone())));
    }
    let cutoffs: Vec<Option<f64>> = (0..cp.members.len())
        .map(|k| {
            s.spec.optimizer.cut_above_median.then(|| {
                cp.history
                    .iter()
                    .rev()
                    .find(|r| r.round == cp.round && r.member == k)
                    .map(|r| r.median)
            })?
        })
        .collect();
    let scores: Vec<Score> = pool.install(|| {
        asked
            .par_iter()
            .map(|(k, x)| ev.evaluate_in(x, run_generation(cp, *k), cutoffs[*k]))
            .collect()
    });
    let rate = asked.len() as f64 / start.elapsed().as_secs_f64().max(1e-9);
    let mut improved = false;
    for &k in &active {
        let idx: Vec<usize> = (0..asked.len()).filter(|&i| asked[i].0 == k).collect();
        let totals: Vec<f64> = idx.iter().map(|&i| scores[i].total).collect();
        for &i in &idx {
            if scores[i].terms.is_empty() {
                log(
                    dir,
                    &format!(
                        "round {} member {k} generation {}: candidate failed: {}",
                        cp.round,
                        cp.members[k].generations + 1,
                        scores[i].reason.as_deref().unwrap_or("?")
                    ),
                );
            }
        }
        let m = &mut cp.members[k];
        m.es.tell(&totals).expect("scores are finite and complete");
        m.generations += 1;
        cp.evaluations += totals.len() as u64;
        let (gi, &gen_best) = totals
            .iter()
            .enumerate()
            .min_by(|a, b| a.1.total_cmp(b.1))
            .expect("λ ≥ 2");
        if m.best.is_none_or(|b| gen_best < b) {
            m.best = Some(gen_best);
            m.best_x = asked[idx[gi]].1.clone();
        }
        if cp.best.as_ref().is_none_or(|b| gen_best < b.score.total) {
            cp.best = Some(Best {
                x: asked[idx[gi]].1.clone(),
                mean: m.es.mean.iter().copied().collect(),
                std: m.es.stds(),
                score: scores[idx[gi]].clone(),
                found: (cp.round, k, m.generations),
            });
            improved = true;
        }
        cp.history.push(HistoryRow {
            round: cp.round,
            member: k,
            generation: m.generations,
            evaluations: cp.evaluations,
            best: m.best.unwrap_or(gen_best),
            generation_best: gen_best,
            median: median(&totals),
            sigma: m.es.sigma,
            evals_per_s: rate,
        });
        let o = &s.spec.optimizer;
        if m.generations >= cp.generation_limit {
            m.done = Some(format!("reached {} generations", cp.generation_limit));
        } else if o.stall_generations > 0
            && m.generations.saturating_sub(m.stall_reference.1) >= o.stall_generations
        {
            let best = m.best.unwrap_or(gen_best);
            if let (Some(reference), _) = m.stall_reference
                && reference - best < o.min_improvement * reference.abs()
            {
                m.done = Some(format!(
                    "improved less than {} over {} generations",
                    o.min_improvement, o.stall_generations
                ));
            } else {
                m.stall_reference = (Some(best), m.generations);
            }
        }
    }
    improved
}

/// Runs (or continues) the optimisation in `dir` until finished or interrupted.
pub fn drive(
    cp: &mut Checkpoint,
    ev: &Evaluator,
    dir: &Path,
    reporter: Reporter,
    interrupt: &Arc<AtomicBool>,
) -> Result<Outcome, RunError> {
    let s = ev.scenario();
    let threads = s.spec.optimizer.threads;
    let pool = rayon::ThreadPoolBuilder::new()
        .num_threads(threads)
        .build()
        .expect("thread pool");
    let total = s.spec.optimizer.rounds as u64 * cp.generation_limit;
    let bar = (reporter == Reporter::Bar).then(|| {
        let b = indicatif::ProgressBar::new(total);
        b.set_style(
            indicatif::ProgressStyle::with_template(
                "{bar:30} {pos}/{len} generations  {msg}  [{elapsed} < {eta}]",
            )
            .expect("valid template"),
        );
        b
    });
    if cp.evaluations == 0 && cp.best.is_none() {
        // The starting point itself (the init file's values or the scenario means) is the first
        // best, so that a run refining a result never ends worse than it started.
        let x = s.params.means();
        let score = ev.evaluate(&x);
        log(dir, &format!("starting point scores {:?}", score.total));
        cp.evaluations = 1;
        cp.best = Some(Best {
            mean: x.clone(),
            std: s.params.stds(),
            x,
            score,
            found: (0, 0, 0),
        });
        save(dir, s, cp, true)?;
    }
    let done_of = |cp: &Checkpoint| {
        cp.round as u64 * cp.generation_limit
            + cp.members.iter().map(|m| m.generations).max().unwrap_or(0)
    };
    let (started, done_at_start) = (std::time::Instant::now(), done_of(cp));
    while !cp.finished {
        let improved = generation(cp, ev, &pool, dir);
        if cp.members.iter().all(|m| m.done.is_some()) {
            let best = cp
                .best
                .as_ref()
                .map(|b| b.x.clone())
                .unwrap_or_else(|| s.params.means());
            for (k, m) in cp.members.iter().enumerate() {
                log(
                    dir,
                    &format!(
                        "round {} member {k}: {} (best {})",
                        cp.round,
                        m.done.as_deref().unwrap_or(""),
                        m.best.map_or("none yet".to_string(), |b| format!("{b:.6}"))
                    ),
                );
            }
            if cp.round + 1 < s.spec.optimizer.rounds {
                cp.round += 1;
                cp.members = new_round(s, &best, cp.round);
                log(
                    dir,
                    &format!("round {} starts from the best so far", cp.round),
                );
            } else {
                cp.finished = true;
            }
        }
        save(dir, s, cp, improved)?;
        let Some(row) = cp.history.last() else {
            continue;
        };
        let best = cp.best.as_ref().map_or(f64::INFINITY, |b| b.score.total);
        let done_generations = done_of(cp);
        // At most this long to go: members that stall end their round early.
        let eta = {
            let done_here = done_generations.saturating_sub(done_at_start).max(1) as f64;
            let left = total.saturating_sub(done_generations) as f64;
            format_duration(started.elapsed().as_secs_f64() / done_here * left)
        };
        match reporter {
            Reporter::Bar => {
                if let Some(b) = &bar {
                    b.set_position(done_generations.min(total));
                    b.set_message(format!(
                        "best {best:.4}  σ {:.3e}  {:.1} evals/s",
                        row.sigma, row.evals_per_s
                    ));
                }
            }
            Reporter::Lines => println!(
                "round {} generation {:>4}  evaluations {:>7}  best {:.6}  median {:.6}  sigma {:.3e}  {:.1} evals/s  ETA {eta}",
                row.round,
                row.generation,
                row.evaluations,
                best,
                row.median,
                row.sigma,
                row.evals_per_s
            ),
            Reporter::Quiet => {}
            Reporter::Json => println!(
                "{}",
                serde_json::json!({"event": "generation", "round": row.round, "generation": row.generation,
                    "evaluations": row.evaluations, "best": best, "median": row.median, "sigma": row.sigma,
                    "evals_per_s": row.evals_per_s, "improved": improved})
            ),
        }
        if interrupt.load(Ordering::SeqCst) && !cp.finished {
            log(
                dir,
                &format!(
                    "interrupted after {} evaluations; checkpoint written",
                    cp.evaluations
                ),
            );
            if let Some(b) = &bar {
                b.abandon();
            }
            return Ok(Outcome::Interrupted);
        }
    }
    if let Some(b) = &bar {
        b.finish();
    }
    log(
        dir,
        &format!("finished after {} evaluations", cp.evaluations),
    );
    Ok(Outcome::Finished)
}

/// The files a run writes into its folder before its first checkpoint; a folder holding only
/// these (and no checkpoint) is a run that never got going, and `run` may start it again.
const FILES_BEFORE_CHECKPOINT: [&str; 5] = [
    "scenario.ron",
    "run.json",
    "log.txt",
    "start.par",
    LOCK_FILE,
];

/// The lock file of a run folder.
const LOCK_FILE: &str = ".lock";

/// Whether `name` is a temporary file of [`write_atomic`] (`.NAME.tmpPID`).
fn is_temporary(name: &str) -> bool {
    name.starts_with('.')
        && name
            .rsplit_once(".tmp")
            .is_some_and(|(_, pid)| !pid.is_empty() && pid.bytes().all(|b| b.is_ascii_digit()))
}

/// The exclusive hold of one process on a run folder: an advisory lock on its `.lock` file,
/// which names the holder (pid and host). The operating system releases it when the process
/// ends, however it ends, so a lock whose holder is gone is simply taken.
#[derive(Debug)]
pub struct RunLock {
    _file: std::fs::File,
}

/// Takes the lock of run folder `dir` (which must exist), or names its holder and refuses.
/// Once held, temporary files that a killed writer left in the folder are removed.
pub fn lock_run_dir(dir: &Path) -> Result<RunLock, RunError> {
    use std::io::{Read, Seek, Write};
    let path = dir.join(LOCK_FILE);
    let mut file = std::fs::File::options()
        .read(true)
        .write(true)
        .create(true)
        .truncate(false)
        .open(&path)
        .map_err(io(&path))?;
    match file.try_lock() {
        Ok(()) => {}
        Err(std::fs::TryLockError::WouldBlock) => {
            let mut holder = String::new();
            let _ = file.read_to_string(&mut holder);
            return Err(RunError::Busy {
                dir: dir.to_path_buf(),
                holder: holder.trim().to_string(),
            });
        }
        Err(std::fs::TryLockError::Error(e)) => return Err(io(&path)(e)),
    }
    let host = host_name();
    file.set_len(0).map_err(io(&path))?;
    file.rewind().map_err(io(&path))?;
    writeln!(file, "pid {} on {host}", std::process::id()).map_err(io(&path))?;
    for entry in std::fs::read_dir(dir).map_err(io(dir))?.flatten() {
        if entry.file_name().to_str().is_some_and(is_temporary) {
            let _ = std::fs::remove_file(entry.path());
        }
    }
    Ok(RunLock { _file: file })
}

/// This machine's host name (`?` if the system does not say).
fn host_name() -> String {
    let mut buffer = [0u8; 256];
    // SAFETY: `gethostname` writes at most `buffer.len()` bytes into the buffer it is given.
    let rc = unsafe { libc::gethostname(buffer.as_mut_ptr().cast(), buffer.len()) };
    if rc != 0 {
        return "?".into();
    }
    let end = buffer.iter().position(|&b| b == 0).unwrap_or(buffer.len());
    String::from_utf8_lossy(&buffer[..end]).into_owned()
}

/// Creates a run folder, takes its lock and writes `scenario.ron` and `run.json`. Refuses a
/// folder that holds a run (a checkpoint) or files a run did not write.
pub fn create_run_dir(
    s: &Scenario,
    root: &Path,
    name: &str,
) -> Result<(PathBuf, RunLock), RunError> {
    let (dir, lock) = claim_run_dir(root, &s.spec.name, name)?;
    write_run_files(s, &dir)?;
    Ok((dir, lock))
}

/// Creates (or takes again, if a run left it before its first checkpoint) the run folder
/// `root/scenario/name` and takes its lock, writing nothing else. Refuses a folder that holds a
/// run (a checkpoint) or files a run did not write.
pub fn claim_run_dir(
    root: &Path,
    scenario: &str,
    name: &str,
) -> Result<(PathBuf, RunLock), RunError> {
    if !crate::output::is_one_component(name) {
        return Err(RunError::Mismatch(format!(
            "run name `{name}`: must be one folder name (not empty, no `/`, not `.` or `..`)"
        )));
    }
    let dir = root.join(scenario).join(name);
    if dir.join("checkpoint.json").exists() {
        return Err(RunError::Mismatch(format!(
            "{} already holds a run; choose another --name or resume it",
            dir.display()
        )));
    }
    if let Ok(entries) = std::fs::read_dir(&dir) {
        let foreign: Vec<String> = entries
            .flatten()
            .filter_map(|e| e.file_name().to_str().map(str::to_string))
            .filter(|n| !FILES_BEFORE_CHECKPOINT.contains(&n.as_str()) && !is_temporary(n))
            .collect();
        if !foreign.is_empty() {
            return Err(RunError::Mismatch(format!(
                "{} is not empty ({}): a run starts only in a new folder or one a run left \
                 before its first checkpoint; choose another --name",
                dir.display(),
                foreign.join(", ")
            )));
        }
    }
    std::fs::create_dir_all(&dir).map_err(io(&dir))?;
    let lock = lock_run_dir(&dir)?;
    Ok((dir, lock))
}

/// Writes a new run's `scenario.ron` and `run.json` into its claimed folder.
pub fn write_run_files(s: &Scenario, dir: &Path) -> Result<(), RunError> {
    let p = dir.join("scenario.ron");
    write_atomic(&p, s.resolved_text().as_bytes()).map_err(io(&p))?;
    let info = serde_json::json!({
        "program": "sts-opt",
        "version": env!("CARGO_PKG_VERSION"),
        "scenario": s.path.display().to_string(),
        "scenario_hash": format!("{:016x}", s.hash),
        "model": s.model_path.display().to_string(),
        "seed": s.spec.optimizer.seed,
        "overrides": s.overrides,
        "parameters": s.params.len(),
        "unmatched_init_names": s.init_report.unmatched,
        "clamped_init": s.init_report.clamped,
        "start_time": utc_now(),
    });
    let p = dir.join("run.json");
    write_atomic(
        &p,
        serde_json::to_string_pretty(&info)
            .expect("json")
            .as_bytes(),
    )
    .map_err(io(&p))
}

/// A duration in s as `1h02m`, `3m05s` or `12s`.
fn format_duration(seconds: f64) -> String {
    let s = seconds.max(0.0).round() as u64;
    match s {
        0..60 => format!("{s}s"),
        60..3600 => format!("{}m{:02}s", s / 60, s % 60),
        _ => format!("{}h{:02}m", s / 3600, s % 3600 / 60),
    }
}

/// Default run or sweep folder name: the UTC time as `YYYYMMDD-HHMMSS`.
pub fn default_run_name() -> String {
    utc_now()
        .replace([':', '-'], "")
        .replace('T', "-")
        .trim_end_matches('Z')
        .to_string()
}

/// Current UTC time as `YYYY-MM-DDTHH:MM:SSZ`.
pub fn utc_now() -> String {
    let secs = std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .map_or(0, |d| d.as_secs());
    let (days, rem) = ((secs / 86_400) as i64, secs % 86_400);
    // Civil-from-days (Howard Hinnant's algorithm).
    let z = days + 719_468;
    let era = z.div_euclid(146_097);
    let doe = z - era * 146_097;
    let yoe = (doe - doe / 1460 + doe / 36_524 - doe / 146_096) / 365;
    let doy = doe - (365 * yoe + yoe / 4 - yoe / 100);
    let mp = (5 * doy + 2) / 153;
    let d = doy - (153 * mp + 2) / 5 + 1;
    let m = if mp < 10 { mp + 3 } else { mp - 9 };
    let y = yoe + era * 400 + i64::from(m <= 2);
    format!(
        "{y:04}-{m:02}-{d:02}T{:02}:{:02}:{:02}Z",
        rem / 3600,
        rem % 3600 / 60,
        rem % 60
    )
}
