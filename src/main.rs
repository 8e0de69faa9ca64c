//! The `sts-opt` command line: parses flags, calls the library, prints results.

use anyhow::{Context, Result, bail};
use clap::{Parser, Subcommand};
use std::io::IsTerminal;
use std::path::{Path, PathBuf};
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use sts_opt::controller::{ConstantExcitation, ExcitationTable};
use sts_opt::evaluate::Evaluator;
use sts_opt::model::load::{MAX_SUBSTEPS, MAX_TIME_STEP, MIN_TIME_STEP, load_model};
use sts_opt::model::{JointFormulation, Model};
use sts_opt::optim::run::{
    Outcome, Reporter, create_run_dir, current_mean, default_run_name, drive, initial_checkpoint,
    lock_run_dir, read_checkpoint_of,
};
use sts_opt::output::{csv_string, read_table, record, sto_string, write_atomic};
use sts_opt::params::{InitEdit, ParFile, parse_pattern_number, parse_pattern_path};
use sts_opt::scenario::load_scenario;
use sts_opt::sim::{Controller, Simulation};

/// Predictive sit-to-stand simulation with a 3D musculoskeletal model (rapier physics).
///
/// Units everywhere: SI (m, kg, N, s); angles in rad in trajectories (`inDegrees=no`) and in
/// degrees only where a file or flag says so (DoF ranges in model files).
#[derive(Parser)]
#[command(name = "sts-opt", version, about, long_about)]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Subcommand)]
enum Command {
    /// Show a model: total mass (kg), DoFs, and each muscle's MTU length (m), passive force (N:
    /// zero activation, fibre and tendon at rest) and moment arms (m) about every DoF it crosses,
    /// at the initial pose or at a pose given with --pose.
    Inspect {
        /// Model file (scenarios/models/*.ron).
        model: PathBuf,
        /// Override DoF values: NAME=VALUE in rad (rotations) or m (translations); repeatable.
        #[arg(long = "pose", value_name = "DOF=VALUE")]
        pose: Vec<String>,
        /// Print one JSON object (total_mass, dofs,
        /// muscles[].name/mtu_length/moment_arms/passive_force).
        #[arg(long)]
        json: bool,
    },
    /// Print a scenario as the optimiser sees it: a `ScenarioPatch` resolved against its base
    /// files, the overrides applied, paths absolute (the text a run records as scenario.ron),
    /// then the number of parameters (and how many are free) and the scenario hash.
    Resolve {
        /// Scenario file (scenarios/*.ron), a complete scenario or a patch.
        scenario: PathBuf,
        /// Overrides of scenario settings, as for `run`.
        overrides: Vec<String>,
    },
    /// Simulate a model (or a scenario with its initial reflex controller) from the settled seated
    /// pose and write the trajectory as OpenSim .sto and CSV (time in s, DoFs in rad/m, then
    /// speeds, COM, bodies, muscles, contacts, torques).
    Simulate {
        /// Model file, or scenario file.
        model: PathBuf,
        /// Simulated time in s.
        #[arg(long, default_value_t = 2.0, value_parser = duration_seconds)]
        duration: f64,
        /// Constant excitation for every muscle (0.01..1), or a .sto/.csv table with a `time`
        /// column and columns named after muscles (excitation) or actuated DoFs (torque, Nm),
        /// interpolated linearly; unlisted muscles stay at the minimum excitation.
        #[arg(long, default_value = "0.01")]
        excitation: String,
        /// Output folder (created if missing).
        #[arg(long)]
        out: PathBuf,
        /// Frames written per simulated second.
        #[arg(long, default_value_t = 100.0, value_parser = frame_rate)]
        rate: f64,
    },
    /// Optimise a scenario: batches of CMA-ES runs over the reflex gains (and prosthesis
    /// stiffness and damping), evaluated in parallel, written to results/<scenario>/<run>/
    /// (scenario.ron, run.json, history.csv, best.par, best.ron, checkpoint.json, log.txt, .lock)
    /// and, when it finishes, report/ (report.md, the SVG plots, analysis.json, and the best's
    /// trajectory.sto/.csv, motion.mot and external_loads.mot/.xml).
    /// Ctrl-C finishes the current generation, checkpoints and exits; `resume` continues.
    Run {
        /// Scenario file (scenarios/*.ron).
        scenario: PathBuf,
        /// Overrides of scenario settings, e.g. optimizer.generations=50 objective.task.weight=10
        /// (RON values; recorded in run.json).
        overrides: Vec<String>,
        /// Run folder name (default: the UTC start time).
        #[arg(long)]
        name: Option<String>,
        /// Results root folder.
        #[arg(long, default_value = "results")]
        results: PathBuf,
        /// Start from a .par file's mean and std (std 0 locks a parameter); unmatched names are
        /// listed. Same as optimizer.init_file.
        #[arg(long)]
        init: Option<PathBuf>,
        /// With --init: start from the file's value column (its best individual), not its mean.
        #[arg(long, requires = "init")]
        init_values: bool,
        /// JSON-lines events on stdout instead of a progress bar.
        #[arg(long)]
        json: bool,
    },
    /// Continue an interrupted (Ctrl-C, kill -9) or finished run from its checkpoint; the result
    /// equals an uninterrupted run.
    Resume {
        /// Run folder.
        run_dir: PathBuf,
        /// New generation limit per member and round (to extend a finished run).
        #[arg(long, value_parser = clap::value_parser!(u64).range(1..=1_000_000))]
        generations: Option<u64>,
        /// Worker threads (0: all cores) instead of the run's setting; results do not depend on it.
        #[arg(long, value_parser = thread_count)]
        threads: Option<usize>,
        /// JSON-lines events on stdout.
        #[arg(long)]
        json: bool,
    },
    /// Write a run's best parameters as SCONE .par (name value mean std), RON or CSV.
    Export {
        /// Run folder.
        run_dir: PathBuf,
        /// Output format.
        #[arg(long, default_value = "par", value_parser = ["par", "ron", "csv"])]
        format: String,
        /// Values to write: the best individual (its value, the distribution mean and stds when
        /// it was found), that mean (`mean`), or the search's distribution mean and stds as they
        /// stand now (`final-mean`: the current round's member with the lowest best), a steadier
        /// answer than the best when scores are noisy (`also_scored_randomly`'s `redrawn`).
        #[arg(long = "use", default_value = "best", value_parser = ["best", "mean", "final-mean"])]
        use_: String,
        /// Output file (default: standard output).
        #[arg(long)]
        out: Option<PathBuf>,
    },
    /// Write the init file of the next optimisation from a result's .par file: every mean set to
    /// the entry's value, stds and values kept or edited by name pattern (`*` = any
    /// characters), then printed as "N parameters, M free". Edits apply in this order:
    /// --stds-from, --stds-of, --scale, --std, --lock, --only, --values-of, --value. Point a
    /// scenario's `optimizer.init_file` at the output.
    /// Example, standing searched alone with 5 times the stds:
    /// `sts-opt init best.par --out start.par --only 'phase3.*' --scale 'phase3.*=5'`;
    /// a rise with another result's standing controller:
    /// `sts-opt init rise/best.par --out start.par --values-of 'phase3.*=stand/best.par'`
    Init {
        /// A .par file or a run folder (its best.par).
        input: PathBuf,
        /// Output file (written atomically).
        #[arg(long)]
        out: PathBuf,
        /// Where an entry's std is 0 (locked), take the std of the same name from this .par file.
        #[arg(long)]
        stds_from: Option<PathBuf>,
        /// PATTERN=FILE: give matching parameters the stds of the same names in this .par file
        /// (an earlier step's start), so that stds do not shrink from step to step (repeatable).
        #[arg(long, value_parser = parse_pattern_path)]
        stds_of: Vec<(String, PathBuf)>,
        /// PATTERN=FACTOR: multiply the stds of matching parameters (repeatable).
        #[arg(long, value_parser = parse_pattern_number)]
        scale: Vec<(String, f64)>,
        /// PATTERN=STD: set the stds of matching parameters (repeatable).
        #[arg(long, value_parser = parse_pattern_number)]
        std: Vec<(String, f64)>,
        /// PATTERN: lock matching parameters, std 0 (repeatable).
        #[arg(long)]
        lock: Vec<String>,
        /// PATTERN: lock every parameter that matches none of the --only patterns (repeatable).
        #[arg(long)]
        only: Vec<String>,
        /// PATTERN=FILE: give matching parameters the values of the same names in this .par file
        /// (another result), their stds kept: splices a controller phase (repeatable).
        #[arg(long, value_parser = parse_pattern_path)]
        values_of: Vec<(String, PathBuf)>,
        /// PATTERN=VALUE: set value and mean of matching parameters (repeatable).
        #[arg(long, value_parser = parse_pattern_number)]
        value: Vec<(String, f64)>,
        /// Check the written file against this scenario's parameters, as `run` would start from
        /// it: warns of names that match no parameter and of values outside their bounds (a
        /// .par file has no bounds; the run would start those at the nearer bound).
        #[arg(long)]
        scenario: Option<PathBuf>,
    },
    /// Re-simulate a parameter file (or a run folder's best.par) and print the score. Writes to
    /// --out: trajectory.sto and trajectory.csv (every state column), score.json (total and
    /// per-term breakdown), motion.mot (OpenSim coordinates, rad and m) and external_loads.mot with
    /// external_loads.xml (the contact forces as OpenSim external loads).
    Eval {
        /// A .par file or a run folder.
        input: PathBuf,
        /// Scenario (default: scenario.ron beside the .par file or in the run folder).
        #[arg(long)]
        scenario: Option<PathBuf>,
        /// Output folder.
        #[arg(long)]
        out: PathBuf,
        /// Frames written per simulated second.
        #[arg(long, default_value_t = 100.0, value_parser = frame_rate)]
        rate: f64,
        /// Integration time step (s) instead of the model's, on every model scored: a result
        /// that holds only at its own step is a numerical artefact (try half the step).
        #[arg(long, value_parser = time_step)]
        time_step: Option<f64>,
        /// Overrides of scenario settings, as for `run`: the same parameters under other
        /// conditions (`objective.duration=7`; `model=models/x.ron`, relative to the scenario).
        overrides: Vec<String>,
    },
    /// Check how a result holds when its parameters are perturbed: re-simulate it with every
    /// free parameter (or those matching --only) multiplied by 1 + spread·ε, ε ~ N(0, 1), for
    /// each spread and sample, and count the samples that still meet the baseline criteria.
    /// Writes robustness.csv (one row per simulation), robustness.json (per-spread summary)
    /// and robustness.svg (share meeting the criteria and score quartiles against the spread)
    /// to --out. The same seed gives the same table whatever the thread count.
    Robustness {
        /// A .par file or a run folder.
        input: PathBuf,
        /// Scenario (default: scenario.ron beside the .par file or in the run folder).
        #[arg(long)]
        scenario: Option<PathBuf>,
        /// Output folder.
        #[arg(long)]
        out: PathBuf,
        /// Relative standard deviations of the perturbation, comma-separated (0.001 = 0.1 %;
        /// each above 0 and at most 0.1).
        #[arg(long, value_delimiter = ',', default_value = "0.0003,0.001,0.003,0.01")]
        spread: Vec<f64>,
        /// Samples per spread.
        #[arg(long, default_value_t = 16, value_parser = count_up_to_10_000)]
        samples: usize,
        /// Seed of the deviations (sample k of every spread perturbs in the same directions). A
        /// result searched under `also_scored_randomly` with seed n is checked out of sample
        /// with another seed: seed n's first samples are the ones it was searched on.
        #[arg(long, default_value_t = 1)]
        seed: u64,
        /// Perturb only the parameters matching this pattern (`*` = any characters; locked
        /// ones included), e.g. 'prosthesis.*'; repeatable. Default: every free parameter.
        #[arg(long)]
        only: Vec<String>,
        /// Print the summary as one JSON object instead of a table.
        #[arg(long)]
        json: bool,
        /// Overrides of scenario settings, as for `eval` ('also_scored_on=[]' scores the
        /// model's own time step only).
        overrides: Vec<String>,
    },
    /// Write report.md, analysis.json and SVG plots (joint angles on normalised time, contact
    /// forces, activations, muscle forces, knee moment–angle with its fit, optimisation history)
    /// for a run folder's best.par or a .par file; every number is computed from the trajectory.
    /// The balance section continues the motion past the scenario's horizon and measures how a
    /// tiny nudge grows: whether the stand holds or is a slow fall timed to the horizon.
    Report {
        /// A run folder or a .par file.
        input: PathBuf,
        /// Scenario (default: scenario.ron beside the .par file or in the run folder).
        #[arg(long)]
        scenario: Option<PathBuf>,
        /// Output folder (default: <run folder>/report, or report/ beside the .par file).
        #[arg(long)]
        out: Option<PathBuf>,
        /// A baseline report's analysis.json: adds the compensation table (this model against it).
        #[arg(long)]
        baseline: Option<PathBuf>,
        /// Continue the motion to this time (s) for the balance section (default: twice the
        /// scenario's horizon; 0: no balance section).
        #[arg(long, value_parser = duration_seconds)]
        until: Option<f64>,
        /// Overrides of scenario settings, as for `eval`.
        overrides: Vec<String>,
    },
    /// Write the model as an OpenSim 4 .osim file (bodies, CustomJoints with our DoF names, axes,
    /// order and ranges, Millard2012EquilibriumMuscles, contact spheres and ground half-space,
    /// actuators, dampers and prosthetic spring–dampers). With --par, prosthetic stiffness and
    /// damping come from the file (names prosthesis.<joint>.stiffness/damping, per degree, and
    /// .rest_angle and a hydraulic joint's .damping_decreasing where the scenario frees them),
    /// read against the scenario as `eval` reads it (names missing from the file take the
    /// scenario's means, with a warning) and converted as a simulation converts them.
    ExportOsim {
        /// Model file.
        model: PathBuf,
        /// Output .osim file.
        #[arg(long)]
        out: PathBuf,
        /// Parameter file with optimised prosthesis values.
        #[arg(long)]
        par: Option<PathBuf>,
        /// Scenario that names the prosthetic joints (default: scenario.ron beside --par).
        #[arg(long)]
        scenario: Option<PathBuf>,
    },
    /// Sweep prosthesis (or any) parameters: each NAME=START:STOP:STEP value is locked and
    /// everything else re-optimised from the same initial guess (or, --chain, from the
    /// neighbouring point's best); points run in parallel, sharing the cores; writes sweep.csv
    /// and sweep.svg (cost, GRF asymmetry and knee-moment asymmetry against the value) into
    /// results/sweeps/<name>/. Ctrl-C checkpoints the running points; --resume continues.
    Sweep {
        /// Scenario file.
        scenario: PathBuf,
        /// NAME=START:STOP:STEP for swept parameters (several make a grid), and key=value
        /// scenario overrides.
        args: Vec<String>,
        /// Sweep folder name (default: the UTC start time).
        #[arg(long)]
        name: Option<String>,
        /// Results root folder.
        #[arg(long, default_value = "results")]
        results: PathBuf,
        /// Initial guess for every point: a .par file (its value column, the best individual).
        #[arg(long)]
        init: Option<PathBuf>,
        /// Chain the points (one swept parameter): from the initial guess's value, the points
        /// above it run upward and those below it downward, each from the best of the point
        /// before it, the two chains side by side. For a result that a whole step away no
        /// longer stands: each point re-tunes from its neighbour instead.
        #[arg(long)]
        chain: bool,
        /// Continue the sweep `--name` stopped by Ctrl-C or a kill: give the same command line
        /// and --resume. Finished points are read back, an interrupted point continues from its
        /// checkpoint, the rest run; the table equals an uninterrupted sweep's.
        #[arg(long, requires = "name")]
        resume: bool,
    },
    /// Run our CMA-ES on a standard test function from x0 ~ U[-4, 4]^n, sigma0 = 2, target 1e-8,
    /// once per seed (seeds 1..=K), so anyone can check the optimiser.
    CmaBench {
        /// sphere, ellipsoid, cigar, tablet, rosenbrock or rastrigin.
        #[arg(long)]
        function: String,
        /// Dimension n.
        #[arg(long, default_value_t = 10, value_parser = count_up_to_10_000)]
        dim: usize,
        /// Number of independent runs (seeds 1..=K).
        #[arg(long, default_value_t = 5, value_parser = clap::value_parser!(u64).range(1..=10_000))]
        seeds: u64,
        /// Evaluation budget per run.
        #[arg(long, default_value_t = 200_000, value_parser = clap::value_parser!(u64).range(1..=1_000_000_000))]
        budget: u64,
        /// Restart with doubled population when a run stalls (IPOP).
        #[arg(long)]
        ipop: bool,
        /// Print one JSON object per run: function, dim, seed, evaluations, best, success.
        #[arg(long)]
        json: bool,
    },
    /// Measure simulation speed in CPU time on one thread: microseconds per step and simulated
    /// seconds per CPU second, for a fixed excitation pattern (every muscle on a slow sine, trunk
    /// held by PD torques) on the baseline and prosthesis models at their own time step. Writes
    /// nothing; prints one line per measurement (`--json`: one JSON object).
    Bench {
        /// Model file (repeatable) [default: scenarios/models/baseline.ron and prosthesis.ron].
        #[arg(long)]
        model: Vec<PathBuf>,
        /// Simulated time in s.
        #[arg(long, default_value_t = 5.0, value_parser = duration_seconds)]
        duration: f64,
        /// Joint formulation to measure (overrides the model file); impulse joints run rapier's
        /// pipeline with explicit contacts.
        #[arg(long, value_parser = ["multibody", "impulse"])]
        joints: Option<String>,
        /// rapier substeps per step (overrides the model file; rapier's pipeline only).
        #[arg(long, value_parser = substep_count)]
        substeps: Option<usize>,
        /// Also measure each model on the reference step (rapier's pipeline, explicit contacts,
        /// bracketed fibres) at this time step in s, and print the speed-up per simulated second.
        #[arg(long, value_parser = time_step)]
        reference: Option<f64>,
        /// Also time each part of the step and print its share.
        #[arg(long)]
        profile: bool,
        /// Also measure scenario evaluations per second on 1 and 2 threads (repeatable).
        #[arg(long)]
        scenario: Vec<PathBuf>,
        /// Evaluations per thread-count measurement.
        #[arg(long, default_value_t = 16, value_parser = count_up_to_10_000)]
        evaluations: usize,
        /// Also time one CMA-ES generation at this many parameters (λ from the default rule).
        #[arg(long, value_parser = count_up_to_10_000)]
        cma_dim: Option<usize>,
        /// Print one JSON object: `models` (us_per_step, realtime_factor, dt, cpu_s, profile,
        /// and `reference` and `speedup` with --reference), `evaluations`, `cma`.
        #[arg(long)]
        json: bool,
    },
}

/// `text` as a number within `range`, or the error `expected` (NaN is in no range).
fn number_within<T>(
    text: &str,
    range: std::ops::RangeInclusive<T>,
    expected: String,
) -> Result<T, String>
where
    T: std::str::FromStr + PartialOrd,
    T::Err: std::fmt::Display,
{
    let v: T = text.parse().map_err(|e| format!("{e}"))?;
    if range.contains(&v) {
        Ok(v)
    } else {
        Err(expected)
    }
}

/// A simulated duration in s: positive, at most 600 s.
fn duration_seconds(text: &str) -> Result<f64, String> {
    let max = sts_opt::scenario::MAX_DURATION;
    let v = number_within(
        text,
        0.0..=max,
        format!("must be a positive number of seconds, at most {max}"),
    )?;
    if v > 0.0 {
        Ok(v)
    } else {
        Err(format!(
            "must be a positive number of seconds, at most {max}"
        ))
    }
}

/// Frames per simulated second: positive, at most 100 000.
fn frame_rate(text: &str) -> Result<f64, String> {
    let expected = "must be a positive number of frames per second, at most 100000".to_string();
    match number_within(text, 0.0..=100_000.0, expected.clone())? {
        v if v > 0.0 => Ok(v),
        _ => Err(expected),
    }
}

/// An integration time step in s, within the model files' bounds.
fn time_step(text: &str) -> Result<f64, String> {
    use sts_opt::model::load::{MAX_TIME_STEP, MIN_TIME_STEP};
    number_within(
        text,
        MIN_TIME_STEP..=MAX_TIME_STEP,
        format!("expected between {MIN_TIME_STEP} and {MAX_TIME_STEP} s"),
    )
}

/// A worker thread count: 0 (all cores) to 1024.
fn thread_count(text: &str) -> Result<usize, String> {
    let max = sts_opt::scenario::MAX_THREADS;
    number_within(text, 0..=max, format!("must be at most {max}"))
}

/// A rapier substep count, 1 to 64.
fn substep_count(text: &str) -> Result<usize, String> {
    let max = sts_opt::model::load::MAX_SUBSTEPS;
    number_within(text, 1..=max, format!("must be between 1 and {max}"))
}

/// A count of 1 to 10 000 (samples, evaluations, dimensions).
fn count_up_to_10_000(text: &str) -> Result<usize, String> {
    number_within(text, 1..=10_000, "must be between 1 and 10000".into())
}

/// `path` made absolute through its existing part (the file itself may not exist yet), so that two
/// spellings of one file compare equal.
fn resolved(path: &Path) -> PathBuf {
    if let Ok(p) = std::fs::canonicalize(path) {
        return p;
    }
    let parent = match path.parent() {
        Some(p) if !p.as_os_str().is_empty() => p,
        _ => Path::new("."),
    };
    match (std::fs::canonicalize(parent), path.file_name()) {
        (Ok(dir), Some(name)) => dir.join(name),
        _ => path.to_path_buf(),
    }
}

/// Whether `dir` is a run folder (it holds a run's `run.json` or `checkpoint.json`).
fn is_run_folder(dir: &Path) -> bool {
    dir.join("run.json").exists() || dir.join("checkpoint.json").exists()
}

/// Refuses to write the file `out` over one of this command's `inputs`, or over a file that a run
/// folder already holds (its checkpoint, best parameters, scenario, history and log are the run).
fn refuse_overwrite(out: &Path, inputs: &[&Path]) -> Result<()> {
    let target = resolved(out);
    if let Some(input) = inputs.iter().find(|i| resolved(i) == target) {
        bail!(
            "--out {}: that is this command's input {}; outputs never overwrite inputs, write elsewhere",
            out.display(),
            input.display()
        );
    }
    if let Some(dir) = target.parent()
        && is_run_folder(dir)
        && target.exists()
    {
        bail!(
            "--out {}: {} is a run folder and the file is one of its own; write elsewhere",
            out.display(),
            dir.display()
        );
    }
    Ok(())
}

/// Refuses an output folder that is a run folder: the files written there would replace the
/// run's own.
fn refuse_run_folder_as_output(out: &Path) -> Result<()> {
    if is_run_folder(out) {
        bail!(
            "--out {}: that is a run folder; write the outputs to a folder of their own",
            out.display()
        );
    }
    Ok(())
}

fn load(path: &Path) -> Result<Model> {
    match load_model(path) {
        Ok(loaded) => {
            for w in &loaded.warnings {
                eprintln!("{w}");
            }
            Ok(loaded.model)
        }
        Err(e) => bail!("{e}"),
    }
}

fn parse_pose(model: &Model, pose: &[String]) -> Result<Vec<f64>> {
    let mut q = model.initial_coordinates();
    for item in pose {
        let (name, value) = item
            .split_once('=')
            .with_context(|| format!("--pose `{item}`: expected DOF=VALUE"))?;
        let d = model
            .dof_index(name)
            .with_context(|| format!("--pose: unknown DoF `{name}`"))?;
        let v: f64 = value
            .parse()
            .with_context(|| format!("--pose {name}: `{value}` is not a number"))?;
        if !v.is_finite() {
            bail!("--pose {name}: `{value}` is not a finite number (rad or m)");
        }
        q[d] = v;
    }
    Ok(q)
}

fn excitation_controller(model: &Model, spec: &str) -> Result<Box<dyn Controller>> {
    let min = model.muscle_dynamics.min_excitation;
    if let Ok(v) = spec.parse::<f64>() {
        if !(v.is_finite() && (0.0..=1.0).contains(&v)) {
            bail!("--excitation {v}: a constant excitation must be between 0 and 1");
        }
        return Ok(Box::new(ConstantExcitation::uniform(model, v)));
    }
    let table = read_table(Path::new(spec)).map_err(|e| anyhow::anyhow!("--excitation: {e}"))?;
    let known = |l: &str| {
        model.muscle_index(l).is_some()
            || model.actuators.iter().any(|a| model.dofs[a.dof].name == l)
    };
    let unknown: Vec<&str> = table.labels[1..]
        .iter()
        .map(String::as_str)
        .filter(|l| !known(l))
        .collect();
    if !unknown.is_empty() {
        bail!(
            "--excitation {spec}: columns {unknown:?} name no muscle or actuated DoF of model `{}`",
            model.name
        );
    }
    Ok(Box::new(ExcitationTable {
        times: table.rows.iter().map(|r| r[0]).collect(),
        muscle_columns: model
            .muscles
            .iter()
            .map(|m| table.column(&m.name))
            .collect(),
        actuator_columns: model
            .actuators
            .iter()
            .map(|a| table.column(&model.dofs[a.dof].name))
            .collect(),
        values: table.rows,
        default_excitation: min,
    }))
}

/// The .par file at `input`, or a run folder's best.par, with the path it was read from.
/// The `.par` file `input` names: itself, or a run folder's `best.par`.
fn par_path(input: &Path) -> PathBuf {
    if input.is_dir() {
        input.join("best.par")
    } else {
        input.to_path_buf()
    }
}

fn read_par(input: &Path) -> Result<(ParFile, PathBuf)> {
    let path = par_path(input);
    let text = sts_opt::output::read_input(&path)
        .with_context(|| format!("cannot read {}", path.display()))?;
    let par = ParFile::parse(&text, &path.display().to_string())?;
    Ok((par, path))
}

/// Prints to stderr what a scenario could not take from its init file as given: names that match
/// no parameter, and start values outside their bounds (which start at the nearer bound).
fn warn_init_report(report: &sts_opt::params::InitReport) {
    for n in &report.unmatched {
        eprintln!("warning: init file parameter `{n}` matches no parameter of the scenario");
    }
    for c in &report.clamped {
        eprintln!(
            "warning: init file starts `{}` at {}, outside its bounds [{}, {}]: it starts at {} instead",
            c.name,
            c.value,
            c.min,
            c.max,
            c.value.clamp(c.min, c.max)
        );
    }
}

/// The scenario and parameter values of a run folder (its best.par) or a .par file (scenario
/// beside it unless given). Lists names that match nothing and parameters the file lacks.
fn scenario_and_values(
    input: &Path,
    scenario: Option<PathBuf>,
    overrides: &[String],
) -> Result<(sts_opt::scenario::Scenario, Vec<f64>, PathBuf)> {
    let (par, par_path) = read_par(input)?;
    let scenario = scenario.unwrap_or_else(|| {
        par_path
            .parent()
            .unwrap_or(Path::new("."))
            .join("scenario.ron")
    });
    let s = load_scenario(&scenario, overrides).map_err(|e| anyhow::anyhow!("{e}"))?;
    let (x, missing) = s.params.values_from(&par);
    let unknown: Vec<&str> = par
        .entries
        .iter()
        .map(|e| e.name.as_str())
        .filter(|n| s.params.index(n).is_none())
        .collect();
    if !unknown.is_empty() {
        eprintln!(
            "warning: {} names in {} match no parameter: {}",
            unknown.len(),
            par_path.display(),
            unknown.join(", ")
        );
    }
    if !missing.is_empty() {
        eprintln!(
            "warning: {} parameters not in {} use their scenario means: {}",
            missing.len(),
            par_path.display(),
            missing.join(", ")
        );
    }
    Ok((s, x, par_path))
}

/// `sts-opt robustness`: the reference and the perturbed samples simulated on the scenario's
/// threads, the table, summary and plot written to `out`, the summary printed.
fn robustness(
    input: &Path,
    scenario: Option<PathBuf>,
    out: &Path,
    mut p: sts_opt::robustness::Perturbation,
    only: &[String],
    json: bool,
    overrides: &[String],
) -> Result<()> {
    if let Some(bad) = p.problem() {
        bail!("{bad}");
    }
    let (s, x, _) = scenario_and_values(input, scenario, overrides)?;
    p.selected = sts_opt::robustness::select(&s.params, only).map_err(|e| anyhow::anyhow!(e))?;
    let interval = sts_opt::sim::steps_in(sts_opt::analysis::FRAME_PERIOD, s.model.time_step);
    let duration = s.spec.objective.duration;
    let pool = rayon::ThreadPoolBuilder::new()
        .num_threads(s.spec.optimizer.threads)
        .build()?;
    let ev = Evaluator::new(s);
    let total = 1 + p.spreads.len() * p.samples;
    let bar = (!json && std::io::stderr().is_terminal()).then(|| {
        let b = indicatif::ProgressBar::new(total as u64);
        b.set_style(
            indicatif::ProgressStyle::with_template(
                "{bar:30} {pos}/{len} simulations  [{elapsed} < {eta}]",
            )
            .expect("valid template"),
        );
        b
    });
    let done = || {
        if let Some(b) = &bar {
            b.inc(1);
        }
    };
    let outcomes = pool
        .install(|| sts_opt::robustness::run(&ev, &x, &p, interval, &done))
        .map_err(|e| anyhow::anyhow!(e))?;
    if let Some(b) = bar {
        b.finish_and_clear();
    }
    let summary = sts_opt::robustness::Summary {
        perturbed: p.selected.len(),
        seed: p.seed,
        spreads: sts_opt::robustness::summarise(&outcomes, &p.spreads, duration),
        reference: outcomes[0].clone(),
    };
    refuse_run_folder_as_output(out)?;
    std::fs::create_dir_all(out).with_context(|| format!("cannot create {}", out.display()))?;
    write_atomic(
        &out.join("robustness.csv"),
        sts_opt::robustness::csv(&outcomes).as_bytes(),
    )?;
    write_atomic(
        &out.join("robustness.json"),
        serde_json::to_string_pretty(&summary)?.as_bytes(),
    )?;
    write_atomic(
        &out.join("robustness.svg"),
        sts_opt::robustness::svg(&summary.spreads, summary.reference.score).as_bytes(),
    )?;
    if json {
        println!("{}", serde_json::to_string(&summary)?);
    } else {
        print!("{}", sts_opt::robustness::summary_text(&summary));
        println!(
            "wrote {}, robustness.json and robustness.svg",
            out.join("robustness.csv").display()
        );
    }
    Ok(())
}

/// Writes `motion.mot` (coordinates), `external_loads.mot` and `external_loads.xml` (contact
/// forces per foot and seat at their centres of pressure) for OpenSim.
fn write_opensim_motion(out: &Path, model: &Model, table: &sts_opt::output::Table) -> Result<()> {
    write_atomic(
        &out.join("motion.mot"),
        sto_string(&sts_opt::osim::motion(model, table), "motion", false).as_bytes(),
    )?;
    write_atomic(
        &out.join("external_loads.mot"),
        sto_string(
            &sts_opt::osim::external_loads(model, table),
            "external_loads",
            false,
        )
        .as_bytes(),
    )?;
    write_atomic(
        &out.join("external_loads.xml"),
        sts_opt::osim::external_loads_xml(model, "external_loads.mot").as_bytes(),
    )?;
    Ok(())
}

/// How a sweep starts: the initial guess, whether points chain, whether it continues a stopped
/// sweep.
struct SweepStart {
    init: Option<PathBuf>,
    chain: bool,
    resume: bool,
}

fn sweep(
    scenario: &Path,
    args: &[String],
    name: Option<String>,
    results: &Path,
    start: SweepStart,
) -> Result<()> {
    let SweepStart {
        init,
        chain,
        resume,
    } = start;
    let mut overrides: Vec<String> = Vec::new();
    let mut axis_args = Vec::new();
    for a in args {
        if a.split_once('=')
            .is_some_and(|(_, v)| v.matches(':').count() == 2 && !v.contains('"'))
        {
            axis_args.push(a.clone());
        } else {
            overrides.push(a.clone());
        }
    }
    if axis_args.is_empty() {
        bail!("sweep needs at least one NAME=START:STOP:STEP");
    }
    if chain && axis_args.len() > 1 {
        bail!(
            "--chain sweeps one parameter; {} were given",
            axis_args.len()
        );
    }
    if let Some(init) = init {
        let abs =
            std::fs::canonicalize(&init).with_context(|| format!("--init {}", init.display()))?;
        overrides.push(format!(
            "optimizer.init_file={:?}",
            abs.display().to_string()
        ));
        overrides.push("optimizer.init_use_values=true".into());
    }
    let base = load_scenario(scenario, &overrides).map_err(|e| anyhow::anyhow!("{e}"))?;
    let axes = axis_args
        .iter()
        .map(|a| sts_opt::sweep::parse_axis(a))
        .collect::<Result<Vec<_>, _>>()
        .map_err(|e| anyhow::anyhow!(e))?;
    let points = sts_opt::sweep::grid(&axes).map_err(|e| anyhow::anyhow!(e))?;
    let indices = sts_opt::sweep::indices_of(&base, &axes).map_err(|e| anyhow::anyhow!(e))?;
    let name = name.unwrap_or_else(default_run_name);
    if !sts_opt::output::is_one_component(&name) {
        bail!("sweep name `{name}`: must be one folder name (not empty, no `/`, not `.` or `..`)");
    }
    let guess = base.params.means();
    let chains = chain.then(|| {
        let values: Vec<f64> = points.iter().map(|p| p[0]).collect();
        sts_opt::sweep::chains(&values, guess[indices[0]])
    });
    // The cores are shared among the points that run side by side: the two chains, or every
    // point unchained (results do not depend on the thread count).
    let side_by_side = chains.as_ref().map_or(points.len(), |c| {
        c.iter().filter(|order| !order.is_empty()).count()
    });
    let cores = std::thread::available_parallelism().map_or(1, |n| n.get());
    let setup = sts_opt::sweep::Sweep {
        scenario,
        overrides: &overrides,
        root: results.join("sweeps").join(&name),
        indices,
        base,
        threads: (cores / side_by_side.max(1)).max(1),
        resume,
    };
    if !resume
        && let Some(k) =
            (0..points.len()).find(|&k| setup.point_dir(k).join("checkpoint.json").exists())
    {
        bail!(
            "{} already holds a run; choose another --name, or add --resume to continue it",
            setup.point_dir(k).display()
        );
    }
    println!(
        "sweep `{name}`: {} points of {}{} -> {}",
        points.len(),
        axes.iter()
            .map(|a| a.name.as_str())
            .collect::<Vec<_>>()
            .join(" × "),
        if chain {
            " chained (each from its neighbour's best)"
        } else {
            ""
        },
        setup.root.display()
    );
    let interrupt = interrupt_on_ctrl_c(
        "the running points finish their generation and checkpoint, no new point starts",
    );
    let rows = setup
        .run(&points, chains.as_ref(), &guess, &interrupt, &|line| {
            println!("  {line}")
        })
        .map_err(|e| anyhow::anyhow!(e))?;
    let finished = rows.iter().filter(|r| r.is_some()).count();
    if finished < rows.len() {
        println!(
            "interrupted: {finished} of {} points finished; continue with the same command and --resume (--name {name})",
            rows.len()
        );
        return Ok(());
    }
    let rows: Vec<_> = rows.into_iter().flatten().collect();
    let root = &setup.root;
    write_atomic(
        &root.join("sweep.csv"),
        sts_opt::sweep::csv(&axes, &rows).as_bytes(),
    )?;
    write_atomic(
        &root.join("sweep.svg"),
        sts_opt::sweep::svg(&axes, &rows).as_bytes(),
    )?;
    println!(
        "wrote {} and {}",
        root.join("sweep.csv").display(),
        root.join("sweep.svg").display()
    );
    Ok(())
}

/// The flag a first Ctrl-C raises (printing what happens next, `then`) so that the work in hand
/// can checkpoint and stop; a second Ctrl-C exits at once with status 130.
fn interrupt_on_ctrl_c(then: &'static str) -> Arc<AtomicBool> {
    let interrupt = Arc::new(AtomicBool::new(false));
    let flag = interrupt.clone();
    let _ = ctrlc::set_handler(move || {
        if flag.swap(true, Ordering::SeqCst) {
            std::process::exit(130);
        }
        eprintln!("\ninterrupt: {then} (Ctrl-C again to abort)");
    });
    interrupt
}

fn optimise(
    s: sts_opt::scenario::Scenario,
    mut cp: sts_opt::optim::run::Checkpoint,
    dir: &Path,
    json: bool,
) -> Result<()> {
    let interrupt = interrupt_on_ctrl_c("finishing the current generation, then checkpointing");
    let reporter = if json {
        Reporter::Json
    } else if std::io::stderr().is_terminal() {
        Reporter::Bar
    } else {
        Reporter::Lines
    };
    if !json {
        println!(
            "{}: {} parameters ({} free), batch {}, {} rounds of {} generations -> {}",
            s.spec.name,
            s.params.len(),
            s.params.free().len(),
            s.spec.optimizer.batch,
            s.spec.optimizer.rounds,
            cp.generation_limit,
            dir.display()
        );
    }
    let ev = Evaluator::new(s);
    let outcome =
        drive(&mut cp, &ev, dir, reporter, &interrupt).map_err(|e| anyhow::anyhow!("{e}"))?;
    let best = cp.best.as_ref().map_or(f64::NAN, |b| b.score.total);
    match outcome {
        Outcome::Finished => {
            if json {
                println!(
                    "{}",
                    serde_json::json!({"event": "finished", "best": best, "evaluations": cp.evaluations, "dir": dir.display().to_string()})
                );
            } else {
                println!(
                    "finished: best score {best:.6} after {} evaluations; best parameters in {}",
                    cp.evaluations,
                    dir.join("best.par").display()
                );
            }
        }
        Outcome::Interrupted => {
            if json {
                println!(
                    "{}",
                    serde_json::json!({"event": "interrupted", "best": best, "evaluations": cp.evaluations, "dir": dir.display().to_string()})
                );
            } else {
                println!(
                    "interrupted: checkpoint written; continue with `sts-opt resume {}`",
                    dir.display()
                );
            }
        }
    }
    if let Some(b) = &cp.best
        && outcome == Outcome::Finished
    {
        let s = ev.scenario();
        let interval = sts_opt::sim::steps_in(sts_opt::analysis::FRAME_PERIOD, s.model.time_step);
        let (score, table) = ev.evaluate_recorded(&b.x, interval);
        let history = sts_opt::report::read_history(&dir.join("history.csv"))
            .map_err(|e| anyhow::anyhow!(e))?;
        let out = dir.join("report");
        let title = format!("sts-opt report: {} ({})", s.spec.name, dir.display());
        let model = sts_opt::evaluate::model_with_prosthesis(s, &b.x);
        let balance = sts_opt::balance::check_balance(s, &b.x, 2.0 * s.spec.objective.duration);
        if let Err(e) = &balance {
            eprintln!("the report has no balance section: {e}");
        }
        let extras = sts_opt::report::Extras {
            title: &title,
            baseline: None,
            balance: balance.as_ref().ok(),
        };
        sts_opt::report::write_report(&out, &model, &table, Some(&score), &history, &extras)
            .map_err(|e| anyhow::anyhow!(e))?;
        // The best's motion beside its report: the trajectory and the OpenSim files.
        write_atomic(
            &out.join("trajectory.sto"),
            sto_string(&table, &model.name, false).as_bytes(),
        )?;
        write_atomic(&out.join("trajectory.csv"), csv_string(&table).as_bytes())?;
        write_opensim_motion(&out, &model, &table)?;
        if !json {
            println!("report: {}", out.join("report.md").display());
        }
    }
    if let Some(b) = &cp.best {
        for pb in &ev.scenario().prosthesis {
            let (k, c) = (&pb.stiffness, &pb.damping);
            let dof = &ev.scenario().model.dofs
                [ev.scenario().model.passive_joints[pb.passive_joint].dof]
                .name;
            let deg_to_rad = sts_opt::evaluate::PER_DEG_TO_PER_RAD;
            let thesis = sts_opt::report::thesis_prosthesis(dof).map_or(String::new(), |(k, c)| {
                format!("; thesis {k:.4} Nm/deg, {c:.4} Nm·s/deg")
            });
            let rest = pb
                .rest_angle
                .map_or(String::new(), |r| format!(", rest angle {:.2} deg", b.x[r]));
            let (damping, decreasing) = match pb.damping_decreasing {
                Some(i) => (
                    "damping while extending",
                    format!(
                        ", while flexing {:.4} Nm·s/deg ({:.3} Nm·s/rad)",
                        b.x[i],
                        b.x[i] * deg_to_rad
                    ),
                ),
                None => ("damping", String::new()),
            };
            println!(
                "  {dof}: stiffness {:.4} Nm/deg ({:.3} Nm/rad), {damping} {:.4} Nm·s/deg ({:.3} Nm·s/rad){decreasing}{rest}{thesis}",
                b.x[*k],
                b.x[*k] * deg_to_rad,
                b.x[*c],
                b.x[*c] * deg_to_rad
            );
        }
    }
    Ok(())
}

/// Ends the process quietly, as Unix tools do, when stdout is a closed pipe (`sts-opt eval … |
/// head`): `println!` panics on a broken pipe, and that is not an error of ours to report.
fn exit_quietly_on_broken_pipe() {
    let default = std::panic::take_hook();
    std::panic::set_hook(Box::new(move |info| {
        let message = info
            .payload()
            .downcast_ref::<String>()
            .map(String::as_str)
            .or_else(|| info.payload().downcast_ref::<&str>().copied())
            .unwrap_or("");
        if message.contains("failed printing to stdout") && message.contains("Broken pipe") {
            std::process::exit(141);
        }
        default(info);
    }));
}

/// One `bench` line: the model, its step and its speed, and the profile when there is one.
fn print_bench(r: &sts_opt::bench::BenchReport) {
    println!(
        "{}: {} dynamics, {} contacts, {} joints, dt {:e} s: {} steps ({:.2} s simulated) in {:.3} s of CPU ({:.3} s wall): {:.2} us/step, {:.1}x real time on one thread{}",
        r.model,
        r.dynamics,
        r.friction,
        r.joints,
        r.dt,
        r.steps,
        r.simulated_s,
        r.cpu_s,
        r.wall_s,
        r.us_per_step,
        r.realtime_factor,
        if r.max_joint_separation_mm > 1e-6 {
            format!("; max joint separation {:.3} mm", r.max_joint_separation_mm)
        } else {
            String::new()
        }
    );
    if let Some(s) = &r.stopped {
        println!("  stopped early: {s}");
    }
    for (part, share) in &r.profile {
        println!("  {:>5.1} %  {part}", share * 100.0);
    }
}

fn main() {
    exit_quietly_on_broken_pipe();
    if let Err(e) = run(Cli::parse()) {
        eprintln!("error: {e:#}");
        std::process::exit(1);
    }
}

fn run(cli: Cli) -> Result<()> {
    match cli.command {
        Command::Run {
            scenario,
            mut overrides,
            name,
            results,
            init,
            init_values,
            json,
        } => {
            if let Some(init) = init {
                let abs = std::fs::canonicalize(&init)
                    .with_context(|| format!("--init {}", init.display()))?;
                overrides.push(format!(
                    "optimizer.init_file={:?}",
                    abs.display().to_string()
                ));
                overrides.push(format!("optimizer.init_use_values={init_values}"));
            }
            let s = load_scenario(&scenario, &overrides).map_err(|e| anyhow::anyhow!("{e}"))?;
            warn_init_report(&s.init_report);
            let name = name.unwrap_or_else(default_run_name);
            let (dir, _lock) =
                create_run_dir(&s, &results, &name).map_err(|e| anyhow::anyhow!("{e}"))?;
            let cp = initial_checkpoint(&s);
            optimise(s, cp, &dir, json)?;
        }
        Command::Resume {
            run_dir,
            generations,
            threads,
            json,
        } => {
            // Checked before the lock is taken, so that a refused folder is left untouched.
            if !is_run_folder(&run_dir) {
                bail!(
                    "{}: not a run folder (it has no run.json or checkpoint.json)",
                    run_dir.display()
                );
            }
            if !run_dir.join("checkpoint.json").exists() {
                bail!(
                    "{}: the run stopped before its first checkpoint, so there is nothing to \
                     resume; start it again with `sts-opt run SCENARIO --name {}` (it may reuse \
                     this folder)",
                    run_dir.display(),
                    run_dir
                        .file_name()
                        .and_then(|n| n.to_str())
                        .unwrap_or("NAME")
                );
            }
            let _lock = lock_run_dir(&run_dir).map_err(|e| anyhow::anyhow!("{e}"))?;
            let mut s = load_scenario(&run_dir.join("scenario.ron"), &[])
                .map_err(|e| anyhow::anyhow!("{e}"))?;
            let mut cp = read_checkpoint_of(
                &run_dir,
                &s,
                "scenario.ron was changed; resume needs the scenario the run started with",
            )
            .map_err(|e| anyhow::anyhow!("{e}"))?;
            if let Some(t) = threads {
                s.spec.optimizer.threads = t;
            }
            if let Some(g) = generations {
                cp.generation_limit = g;
                for m in &mut cp.members {
                    if m.done.as_deref().is_some_and(|d| d.starts_with("reached"))
                        && m.generations < g
                    {
                        m.done = None;
                        cp.finished = false;
                    }
                }
            }
            if cp.finished {
                println!(
                    "{}: the run is already finished; extend it with --generations N",
                    run_dir.display()
                );
                return Ok(());
            }
            optimise(s, cp, &run_dir, json)?;
        }
        Command::Export {
            run_dir,
            format,
            use_,
            out,
        } => {
            let s = load_scenario(&run_dir.join("scenario.ron"), &[])
                .map_err(|e| anyhow::anyhow!("{e}"))?;
            let cp = read_checkpoint_of(
                &run_dir,
                &s,
                "scenario.ron was changed; export needs the scenario the run started with",
            )
            .map_err(|e| anyhow::anyhow!("{e}"))?;
            let best = cp.best.as_ref().with_context(|| {
                format!(
                    "{}: the run has no evaluated generation yet",
                    run_dir.display()
                )
            })?;
            let par = match use_.as_str() {
                "mean" => ParFile::new(&s.params, &best.mean, &best.mean, &best.std),
                "final-mean" => {
                    let (mean, std) = current_mean(&cp).with_context(|| {
                        format!(
                            "{}: the current round has no evaluated generation yet",
                            run_dir.display()
                        )
                    })?;
                    ParFile::new(&s.params, &mean, &mean, &std)
                }
                _ => ParFile::new(&s.params, &best.x, &best.mean, &best.std),
            };
            let text = match format.as_str() {
                "par" => par.to_text(),
                "ron" => ron::ser::to_string_pretty(&par, ron::ser::PrettyConfig::default())?,
                _ => {
                    let mut t = String::from("name,value,mean,std\n");
                    for e in &par.entries {
                        t.push_str(&format!(
                            "{},{:?},{:?},{:?}\n",
                            e.name, e.value, e.mean, e.std
                        ));
                    }
                    t
                }
            };
            match out {
                Some(p) => {
                    refuse_overwrite(&p, &[&run_dir.join("scenario.ron")])?;
                    write_atomic(&p, text.as_bytes())
                        .with_context(|| format!("cannot write {}", p.display()))?
                }
                None => print!("{text}"),
            }
        }
        Command::Init {
            input,
            out,
            stds_from,
            stds_of,
            scale,
            std,
            lock,
            only,
            values_of,
            value,
            scenario,
        } => {
            // The files read, a run folder standing for its best.par.
            let mut inputs: Vec<PathBuf> = vec![par_path(&input)];
            inputs.extend(stds_from.as_deref().map(par_path));
            inputs.extend(stds_of.iter().chain(&values_of).map(|(_, p)| par_path(p)));
            inputs.extend(scenario.clone());
            let inputs: Vec<&Path> = inputs.iter().map(PathBuf::as_path).collect();
            refuse_overwrite(&out, &inputs)?;
            let read_each = |list: &[(String, PathBuf)]| -> anyhow::Result<Vec<(String, ParFile)>> {
                list.iter()
                    .map(|(pattern, p)| read_par(p).map(|(par, _)| (pattern.clone(), par)))
                    .collect()
            };
            let edit = InitEdit {
                stds_from: stds_from
                    .as_deref()
                    .map(|p| read_par(p).map(|(par, _)| par))
                    .transpose()?,
                stds_of: read_each(&stds_of)?,
                scale,
                std,
                lock,
                only,
                values_of: read_each(&values_of)?,
                value,
            };
            let par = edit
                .apply(&read_par(&input)?.0)
                .map_err(|e| anyhow::anyhow!(e))?;
            write_atomic(&out, par.to_text().as_bytes())
                .with_context(|| format!("cannot write {}", out.display()))?;
            let free = par.entries.iter().filter(|e| e.std > 0.0).count();
            println!(
                "{}: {} parameters, {free} free",
                out.display(),
                par.entries.len()
            );
            if let Some(scenario) = scenario {
                let abs = std::fs::canonicalize(&out)
                    .with_context(|| format!("cannot read back {}", out.display()))?;
                let overrides = [
                    format!("optimizer.init_file={:?}", abs.display().to_string()),
                    "optimizer.init_use_values=true".to_string(),
                ];
                let s = load_scenario(&scenario, &overrides).map_err(|e| anyhow::anyhow!("{e}"))?;
                warn_init_report(&s.init_report);
                println!(
                    "checked against {}: {} unmatched, {} outside their bounds",
                    scenario.display(),
                    s.init_report.unmatched.len(),
                    s.init_report.clamped.len()
                );
            }
        }
        Command::ExportOsim {
            model,
            out,
            par,
            scenario,
        } => {
            let mut inputs: Vec<&Path> = vec![&model];
            inputs.extend(par.as_deref());
            inputs.extend(scenario.as_deref());
            refuse_overwrite(&out, &inputs)?;
            let mut m = load(&model)?;
            if let Some(par_path) = par {
                let (s, x, par_path) = scenario_and_values(&par_path, scenario, &[])?;
                let fitted = sts_opt::evaluate::model_with_prosthesis(&s, &x);
                for b in &s.prosthesis {
                    let fitted_joint = &fitted.passive_joints[b.passive_joint];
                    let name = &fitted.dofs[fitted_joint.dof].name;
                    let dof = m.dof_index(name).with_context(|| {
                        format!(
                            "{} has no DoF `{name}` (named by the scenario of {})",
                            model.display(),
                            par_path.display()
                        )
                    })?;
                    let pj = m
                        .passive_joints
                        .iter_mut()
                        .find(|p| p.dof == dof)
                        .with_context(|| format!("model has no passive joint on `{name}`"))?;
                    *pj = sts_opt::model::PassiveJoint {
                        dof,
                        ..fitted_joint.clone()
                    };
                }
            }
            // Default coordinate values: the settled seated pose our simulations start from.
            if let Some((dof, search, load)) = m.settle {
                let shared = Arc::new(m.clone());
                m.dofs[dof].initial = sts_opt::sim::settle_height(
                    &shared,
                    &m.initial_coordinates(),
                    dof,
                    search,
                    load,
                );
            }
            write_atomic(&out, sts_opt::osim::model_to_osim(&m).as_bytes())
                .with_context(|| format!("cannot write {}", out.display()))?;
            println!(
                "wrote {} ({} bodies, {} coordinates, {} muscles)",
                out.display(),
                m.bodies.len(),
                m.dofs.len(),
                m.muscles.len()
            );
        }
        Command::Sweep {
            scenario,
            args,
            name,
            results,
            init,
            chain,
            resume,
        } => {
            sweep(
                &scenario,
                &args,
                name,
                &results,
                SweepStart {
                    init,
                    chain,
                    resume,
                },
            )?;
        }
        Command::Report {
            input,
            scenario,
            out,
            baseline,
            until,
            overrides,
        } => {
            let baseline: Option<sts_opt::report::Analysis> = match baseline {
                Some(p) => Some(
                    serde_json::from_str(
                        &sts_opt::output::read_input(&p)
                            .with_context(|| format!("cannot read {}", p.display()))?,
                    )
                    .with_context(|| format!("{}: not an analysis.json", p.display()))?,
                ),
                None => None,
            };
            let (s, x, _) = scenario_and_values(&input, scenario, &overrides)?;
            let out = out.unwrap_or_else(|| {
                if input.is_dir() {
                    input.join("report")
                } else {
                    input.parent().unwrap_or(Path::new(".")).join("report")
                }
            });
            let history = if input.is_dir() && input.join("history.csv").exists() {
                sts_opt::report::read_history(&input.join("history.csv"))
                    .map_err(|e| anyhow::anyhow!(e))?
            } else {
                Vec::new()
            };
            let title = format!("sts-opt report: {} ({})", s.spec.name, input.display());
            let model = sts_opt::evaluate::model_with_prosthesis(&s, &x);
            let interval = sts_opt::sim::steps_in(sts_opt::analysis::FRAME_PERIOD, model.time_step);
            let until = until.unwrap_or(2.0 * s.spec.objective.duration);
            let balance = if until == 0.0 {
                None
            } else {
                Some(
                    sts_opt::balance::check_balance(&s, &x, until)
                        .map_err(|e| anyhow::anyhow!(e))?,
                )
            };
            let (score, table) = Evaluator::new(s).evaluate_recorded(&x, interval);
            refuse_run_folder_as_output(&out)?;
            std::fs::create_dir_all(&out)
                .with_context(|| format!("cannot create {}", out.display()))?;
            write_atomic(
                &out.join("trajectory.sto"),
                sto_string(&table, &model.name, false).as_bytes(),
            )?;
            write_atomic(&out.join("trajectory.csv"), csv_string(&table).as_bytes())?;
            let extras = sts_opt::report::Extras {
                title: &title,
                baseline: baseline.as_ref(),
                balance: balance.as_ref(),
            };
            let a = sts_opt::report::write_report(
                &out,
                &model,
                &table,
                Some(&score),
                &history,
                &extras,
            )
            .map_err(|e| anyhow::anyhow!(e))?;
            println!(
                "report in {} (score {:.6}; seat-off {}; end {})",
                out.join("report.md").display(),
                score.total,
                a.seat_off.map_or("—".into(), |v| format!("{v:.3} s")),
                a.end.map_or("—".into(), |v| format!("{v:.3} s"))
            );
        }
        Command::Eval {
            input,
            scenario,
            out,
            rate,
            time_step,
            overrides,
        } => {
            let (mut s, x, _) = scenario_and_values(&input, scenario, &overrides)?;
            let own_step = s.model.time_step;
            if let Some(dt) = time_step {
                s = s.with_time_step(dt).map_err(|e| anyhow::anyhow!(e))?;
            }
            let interval = sts_opt::sim::steps_in(1.0 / rate, s.model.time_step);
            let name = s.model.name.clone();
            let ev = Evaluator::new(s);
            let (score, table) = ev.evaluate_recorded(&x, interval);
            refuse_run_folder_as_output(&out)?;
            std::fs::create_dir_all(&out)
                .with_context(|| format!("cannot create {}", out.display()))?;
            write_atomic(
                &out.join("trajectory.sto"),
                sto_string(&table, &name, false).as_bytes(),
            )?;
            write_atomic(&out.join("trajectory.csv"), csv_string(&table).as_bytes())?;
            write_atomic(
                &out.join("score.json"),
                serde_json::to_string_pretty(&score)?.as_bytes(),
            )?;
            write_opensim_motion(&out, ev.scenario().model.as_ref(), &table)?;
            println!(
                "score {:?} ({:.3} s simulated{})",
                score.total,
                score.simulated_time,
                score
                    .reason
                    .as_ref()
                    .map_or(String::new(), |r| format!("; {r}"))
            );
            if let Some(dt) = time_step {
                println!("  time step {dt:e} s (--time-step; the model's own is {own_step:e} s)");
            }
            for t in &score.terms {
                println!("  {:<20} {:>14.6} -> {:.6}", t.name, t.value, t.weighted);
            }
            for (total, case) in score.also_scored.iter().zip(ev.case_names()) {
                println!(
                    "  also scored on {case}: {total:?} (the score is the {})",
                    match ev.scenario().spec.also_scored_as {
                        sts_opt::scenario::Combine::Mean => "mean",
                        sts_opt::scenario::Combine::Worst => "worst",
                    }
                );
            }
            println!(
                "  friction reversals {} (a friction force > {} N flipping direction between two steps; \
                 many mean chatter: use a smaller time step)",
                score.friction_reversals,
                sts_opt::sim::REVERSAL_FORCE_THRESHOLD
            );
            let stand = sts_opt::analysis::stand_measures(
                &table,
                sts_opt::analysis::STANDING_PELVIS_HEIGHT,
            )
            .map_err(|e| anyhow::anyhow!(e))?;
            print!("{}", sts_opt::analysis::stand_text(&stand));
            let criteria = sts_opt::analysis::criteria(&table, sts_opt::analysis::CRITERIA_HORIZON)
                .map_err(|e| anyhow::anyhow!(e))?;
            print!("{}", sts_opt::analysis::criteria_text(&criteria));
        }
        Command::Robustness {
            input,
            scenario,
            out,
            spread,
            samples,
            seed,
            only,
            json,
            overrides,
        } => robustness(
            &input,
            scenario,
            &out,
            sts_opt::robustness::Perturbation {
                spreads: spread,
                samples,
                seed,
                selected: Vec::new(),
            },
            &only,
            json,
            &overrides,
        )?,
        Command::Inspect { model, pose, json } => {
            let m = load(&model)?;
            let q = parse_pose(&m, &pose)?;
            let report = sts_opt::inspect::inspect(&m, &q);
            if json {
                println!("{}", serde_json::to_string_pretty(&report)?);
            } else {
                print!("{}", sts_opt::inspect::to_text(&report));
            }
        }
        Command::Resolve {
            scenario,
            overrides,
        } => {
            let s = load_scenario(&scenario, &overrides).map_err(|e| anyhow::anyhow!("{e}"))?;
            println!("{}", s.resolved_text());
            let free = s.params.free().len();
            println!(
                "// {} parameters ({free} free, the rest locked at std 0), scenario hash {:016x}",
                s.params.len(),
                s.hash
            );
        }
        Command::Simulate {
            model,
            duration,
            excitation,
            out,
            rate,
        } => {
            refuse_run_folder_as_output(&out)?;
            std::fs::create_dir_all(&out)
                .with_context(|| format!("cannot create {}", out.display()))?;
            let text = sts_opt::output::read_input(&model)
                .with_context(|| format!("cannot read {}", model.display()))?;
            if text.contains("Scenario(") {
                // A scenario: its reflex controller at the initial parameter means.
                let s = load_scenario(&model, &[format!("objective.duration={duration:?}")])
                    .map_err(|e| anyhow::anyhow!("{e}"))?;
                let interval = sts_opt::sim::steps_in(1.0 / rate, s.model.time_step);
                let (x, name) = (s.params.means(), s.model.name.clone());
                let (score, table) = Evaluator::new(s).evaluate_recorded(&x, interval);
                write_atomic(
                    &out.join("trajectory.sto"),
                    sto_string(&table, &name, false).as_bytes(),
                )?;
                write_atomic(&out.join("trajectory.csv"), csv_string(&table).as_bytes())?;
                println!(
                    "simulated {:.3} s of `{name}` with the scenario's initial controller (score {:.6}{}) into {}",
                    score.simulated_time,
                    score.total,
                    score
                        .reason
                        .as_deref()
                        .map_or(String::new(), |r| format!("; {r}")),
                    out.display()
                );
                // A failed simulation (it diverged) has no terms, only its reason.
                if score.terms.is_empty()
                    && let Some(reason) = &score.reason
                {
                    bail!(
                        "the simulation stopped early: {reason} (the frames up to it are written)"
                    );
                }
                return Ok(());
            }
            let m = Arc::new(load(&model)?);
            let mut controller = excitation_controller(&m, &excitation)?;
            let interval = sts_opt::sim::steps_in(1.0 / rate, m.time_step);
            let mut sim = Simulation::new(m.clone());
            let rec = record(&mut sim, controller.as_mut(), duration, interval);
            let sto = out.join("trajectory.sto");
            let csv = out.join("trajectory.csv");
            write_atomic(&sto, sto_string(&rec.table, &m.name, false).as_bytes())
                .with_context(|| format!("cannot write {}", sto.display()))?;
            write_atomic(&csv, csv_string(&rec.table).as_bytes())
                .with_context(|| format!("cannot write {}", csv.display()))?;
            write_opensim_motion(&out, &m, &rec.table)?;
            let last = rec.table.rows.last().map_or(0.0, |r| r[0]);
            println!(
                "simulated {last:.3} s of `{}`: {} frames in {} and {}",
                m.name,
                rec.table.rows.len(),
                sto.display(),
                csv.display()
            );
            if let Some(e) = rec.error {
                bail!("the simulation stopped early: {e} (the frames up to it are written)");
            }
        }
        Command::CmaBench {
            function,
            dim,
            seeds,
            budget,
            ipop,
            json,
        } => {
            let f = sts_opt::optim::testfns::by_name(&function).with_context(|| {
                format!(
                    "unknown function `{function}`; use one of {:?}",
                    sts_opt::optim::testfns::NAMES
                )
            })?;
            if dim < 2 {
                bail!("--dim must be at least 2");
            }
            for seed in 1..=seeds {
                let x0 = sts_opt::optim::testfns::uniform_start(dim, seed);
                let r = sts_opt::optim::cmaes::minimize(f, &x0, 2.0, budget, 1e-8, ipop, seed);
                if json {
                    let v = serde_json::json!({"function": function, "dim": dim, "seed": seed, "evaluations": r.evaluations, "best": r.best, "success": r.success, "restarts": r.restarts});
                    println!("{v}");
                } else {
                    println!(
                        "{function} n={dim} seed {seed}: {} after {} evaluations ({}, {} restarts)",
                        r.best,
                        r.evaluations,
                        if r.success {
                            "reached 1e-8"
                        } else {
                            "did not reach 1e-8"
                        },
                        r.restarts
                    );
                }
            }
        }
        Command::Bench {
            model,
            duration,
            joints,
            substeps,
            reference,
            profile,
            scenario,
            evaluations,
            cma_dim,
            json,
        } => {
            let models = if model.is_empty() {
                vec![
                    PathBuf::from("scenarios/models/baseline.ron"),
                    PathBuf::from("scenarios/models/prosthesis.ron"),
                ]
            } else {
                model
            };
            if let Some(dt) = reference
                && !(MIN_TIME_STEP..=MAX_TIME_STEP).contains(&dt)
            {
                bail!("--reference {dt} s: expected between {MIN_TIME_STEP} and {MAX_TIME_STEP} s");
            }
            let mut reports = Vec::new();
            for path in &models {
                let mut m = load(path)?;
                if let Some(j) = &joints {
                    if j == "impulse" {
                        m.joint_formulation = JointFormulation::Impulse;
                        m.dynamics = sts_opt::model::Dynamics::Rapier;
                        m.friction_integration = sts_opt::model::FrictionIntegration::Explicit;
                    } else {
                        m.joint_formulation = JointFormulation::Multibody;
                    }
                }
                if let Some(s) = substeps {
                    if !(1..=MAX_SUBSTEPS).contains(&s) {
                        bail!("--substeps must be between 1 and {MAX_SUBSTEPS}");
                    }
                    m.substeps = s;
                }
                let reference_model = reference.map(|dt| {
                    let mut r = m.clone();
                    r.time_step = dt;
                    r.dynamics = sts_opt::model::Dynamics::Rapier;
                    r.friction_integration = sts_opt::model::FrictionIntegration::Explicit;
                    r.fibre_solver = sts_opt::model::FibreSolver::Bracketed;
                    r
                });
                let r = sts_opt::bench::run(Arc::new(m), duration, profile);
                let base =
                    reference_model.map(|m| sts_opt::bench::run(Arc::new(m), duration, false));
                if !json {
                    print_bench(&r);
                    if let Some(b) = &base {
                        print_bench(b);
                        println!(
                            "  speed-up per simulated second: {:.1}x",
                            r.realtime_factor / b.realtime_factor
                        );
                    }
                }
                reports.push((r, base));
            }
            let mut evaluation_reports = Vec::new();
            for path in &scenario {
                let s = load_scenario(path, &[]).map_err(|e| anyhow::anyhow!("{e}"))?;
                let ev = Evaluator::new(s);
                let one = sts_opt::bench::evaluations(&ev, 1, evaluations);
                let two = sts_opt::bench::evaluations(&ev, 2, evaluations);
                if !json {
                    println!(
                        "{}: {:.2} evaluations/s on 1 thread, {:.2} on 2 threads (speed-up {:.2}); mean simulated time {:.2} s per evaluation",
                        one.scenario,
                        one.evals_per_s,
                        two.evals_per_s,
                        two.evals_per_s / one.evals_per_s,
                        one.mean_simulated_s
                    );
                }
                evaluation_reports.push(serde_json::json!({"evaluations_1_thread": one, "evaluations_2_threads": two, "speedup": two.evals_per_s / one.evals_per_s}));
            }
            let cma = cma_dim.map(|n| sts_opt::bench::cma_update(n, 50));
            if let Some(c) = &cma
                && !json
            {
                println!(
                    "CMA-ES at n = {}, lambda = {}: {:.2} ms per generation (ask + tell)",
                    c.dim, c.lambda, c.ms_per_generation
                );
            }
            if json {
                let models: Vec<serde_json::Value> = reports
                    .iter()
                    .map(|(r, base)| {
                        let mut v = serde_json::to_value(r).expect("serialisable");
                        if let Some(b) = base {
                            v["reference"] = serde_json::to_value(b).expect("serialisable");
                            v["speedup"] = serde_json::json!(r.realtime_factor / b.realtime_factor);
                        }
                        v
                    })
                    .collect();
                println!(
                    "{}",
                    serde_json::json!({"models": models, "evaluations": evaluation_reports, "cma": cma})
                );
            }
        }
    }
    Ok(())
}
