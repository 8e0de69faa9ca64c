//! Seeded mutation fuzzing of every reader of user input: model files, scenario files, `.par`
//! files, excitation tables, checkpoints and `key=value` overrides. Each case mutates a real file
//! (flipped, deleted or inserted bytes, hostile tokens such as `NaN`, `1e308`, `-1`, truncation,
//! a duplicated slice) and asserts that reading it returns `Ok` or an error, never a panic, within
//! a time bound. A model that loads is also stepped, and a checkpoint that reads is validated.
//!
//! The suite runs `CASES` cases per reader; `cargo test --release --test fuzz -- --ignored` runs
//! `LONG_CASES` per reader (model files, checkpoints and the other readers in three tests).

mod common;

use common::Scratch;
use std::panic::AssertUnwindSafe;
use std::path::Path;
use std::sync::Arc;
use std::time::{Duration, Instant};
use sts_opt::model::load::load_model;
use sts_opt::params::ParFile;
use sts_opt::scenario::load_scenario;
use sts_opt::sim::Simulation;

/// Cases per reader in the test suite.
const CASES: usize = 400;
/// Cases per reader in the long (ignored) run.
const LONG_CASES: usize = 100_000;
/// Longest a single case may take.
const CASE_LIMIT: Duration = Duration::from_secs(10);

/// xorshift64*: a small deterministic generator, so that every failure names a reproducible case.
struct Rng(u64);

impl Rng {
    fn next(&mut self) -> u64 {
        self.0 ^= self.0 >> 12;
        self.0 ^= self.0 << 25;
        self.0 ^= self.0 >> 27;
        self.0.wrapping_mul(0x2545_F491_4F6C_DD1D)
    }
    fn below(&mut self, n: usize) -> usize {
        (self.next() % n.max(1) as u64) as usize
    }
}

const TOKENS: [&str; 18] = [
    "NaN",
    "inf",
    "-inf",
    "1e308",
    "-1",
    "0",
    "1e-300",
    "4294967295",
    "18446744073709551615",
    "\"",
    "(",
    ")",
    "[",
    "]",
    ",",
    ":",
    "\"\"",
    "/dev/zero",
];

/// One to four mutations of `text`.
fn mutate(text: &str, rng: &mut Rng) -> String {
    let mut bytes = text.as_bytes().to_vec();
    for _ in 0..1 + rng.below(4) {
        let at = rng.below(bytes.len() + 1);
        match rng.below(6) {
            0 if !bytes.is_empty() => {
                let i = at.min(bytes.len() - 1);
                bytes[i] ^= 1 << rng.below(8);
            }
            1 => {
                let end = (at + 1 + rng.below(16)).min(bytes.len());
                bytes.drain(at.min(end)..end);
            }
            2 | 3 => {
                let token = TOKENS[rng.below(TOKENS.len())].as_bytes();
                bytes.splice(at..at, token.iter().copied());
            }
            4 => bytes.truncate(at),
            _ => {
                let end = (at + rng.below(64)).min(bytes.len());
                let slice = bytes[at.min(end)..end].to_vec();
                bytes.splice(at..at, slice);
            }
        }
    }
    String::from_utf8_lossy(&bytes).into_owned()
}

/// Runs `cases` mutations of `original` through `read`, asserting no panic and no case over
/// [`CASE_LIMIT`]; returns how many were read without error.
fn fuzz(
    name: &str,
    original: &str,
    cases: usize,
    seed: u64,
    mut read: impl FnMut(&str) -> bool,
) -> usize {
    let mut rng = Rng(seed);
    let mut accepted = 0;
    for case in 0..cases {
        let text = mutate(original, &mut rng);
        let start = Instant::now();
        let outcome = std::panic::catch_unwind(AssertUnwindSafe(|| read(&text)));
        let took = start.elapsed();
        match outcome {
            Ok(ok) => accepted += usize::from(ok),
            Err(_) => panic!("{name} case {case} (seed {seed}) panicked on:\n{text}"),
        }
        assert!(
            took < CASE_LIMIT,
            "{name} case {case} (seed {seed}) took {took:?}"
        );
    }
    eprintln!("{name}: {cases} cases, {accepted} read without error, none panicked");
    accepted
}

/// Reads a model file; one that loads is simulated for 20 steps (a loader that lets nonsense
/// through shows here).
fn read_model(dir: &Path, text: &str) -> bool {
    let path = dir.join("m.ron");
    std::fs::write(&path, text).unwrap();
    match load_model(&path) {
        Ok(loaded) => {
            let model = Arc::new(loaded.model);
            let mut sim = Simulation::new(model.clone());
            let mut controller = sts_opt::controller::ConstantExcitation::uniform(&model, 0.3);
            for _ in 0..20 {
                if sim.step(&mut controller).is_err() {
                    break;
                }
            }
            true
        }
        Err(_) => false,
    }
}

fn model_readers(cases: usize) {
    let dir = Scratch::new("fuzz-model");
    let original = std::fs::read_to_string(common::path("scenarios/models/baseline.ron")).unwrap();
    fuzz("model", &original, cases, 1, |t| read_model(&dir, t));
}

fn scenario_readers(cases: usize) {
    let dir = Scratch::new("fuzz-scenario");
    std::fs::create_dir_all(dir.join("models")).unwrap();
    std::fs::copy(
        common::path("scenarios/models/baseline.ron"),
        dir.join("models/baseline.ron"),
    )
    .unwrap();
    std::fs::create_dir_all(dir.join("init")).unwrap();
    for entry in std::fs::read_dir(common::path("scenarios/init"))
        .unwrap()
        .flatten()
    {
        std::fs::copy(entry.path(), dir.join("init").join(entry.file_name())).unwrap();
    }
    let original = std::fs::read_to_string(common::path("scenarios/baseline.ron")).unwrap();
    let path = dir.join("s.ron");
    fuzz("scenario", &original, cases, 2, |t| {
        std::fs::write(&path, t).unwrap();
        load_scenario(&path, &[]).is_ok()
    });
    // Overrides: a valid key with a mutated value, or a mutated key.
    let scenario = common::path("scenarios/baseline.ron");
    fuzz("override", "objective.task.weight=100", cases, 3, |t| {
        load_scenario(&scenario, &[t.to_string()]).is_ok()
    });
}

fn par_readers(cases: usize) {
    let original = std::fs::read_to_string(common::path("results/baseline/best.par")).unwrap();
    fuzz("par", &original, cases, 4, |t| {
        ParFile::parse(t, "fuzz.par").is_ok()
    });
    let table = std::fs::read_to_string(common::path("tests/data/rise.csv")).unwrap();
    fuzz("table", &table, cases, 5, |t| {
        sts_opt::output::parse_table(t, "fuzz.csv").is_ok()
    });
}

fn checkpoint_readers(cases: usize) {
    let dir = Scratch::new("fuzz-checkpoint");
    let scenario = common::path("scenarios/baseline.ron");
    let best = common::path("results/baseline/best.par");
    let small = dir.join("small.par");
    let sts_opt = |args: &[&str]| {
        let out = std::process::Command::new(env!("CARGO_BIN_EXE_sts-opt"))
            .args(args)
            .output()
            .unwrap();
        assert!(
            out.status.success(),
            "{}",
            String::from_utf8_lossy(&out.stderr)
        );
    };
    // Four free parameters: a 48 kB checkpoint with every part a full one has (a 301-free one is
    // 4.9 MB, too slow to write and parse 100 000 times).
    sts_opt(&[
        "init",
        best.to_str().unwrap(),
        "--only",
        "phase1.vasti.*",
        "--out",
        small.to_str().unwrap(),
    ]);
    sts_opt(&[
        "run",
        scenario.to_str().unwrap(),
        "--name",
        "r",
        "--results",
        dir.to_str().unwrap(),
        "--init",
        small.to_str().unwrap(),
        "optimizer.generations=1",
        "optimizer.population=4",
        "objective.duration=0.1",
    ]);
    let run_dir = dir.join("baseline/r");
    let path = run_dir.join("checkpoint.json");
    let original = std::fs::read_to_string(&path).unwrap();
    // Mutations of the whole file (the checksum refuses nearly all of them) and of the
    // checkpoint itself under a checksum made to match, which only the validation stands in
    // front of.
    fuzz("checkpoint file", &original, cases, 6, |t| {
        std::fs::write(&path, t).unwrap();
        sts_opt::optim::run::read_checkpoint(&run_dir).is_ok()
    });
    let envelope: serde_json::Value = serde_json::from_str(&original).unwrap();
    let body = serde_json::to_string(&envelope["checkpoint"]).unwrap();
    fuzz("checkpoint contents", &body, cases, 7, |t| {
        let sum = format!("{:016x}", sts_opt::scenario::fnv1a(t.as_bytes()));
        std::fs::write(
            &path,
            format!("{{\"format\":2,\"checksum\":\"{sum}\",\"checkpoint\":{t}}}"),
        )
        .unwrap();
        match sts_opt::optim::run::read_checkpoint(&run_dir) {
            Ok(mut cp) => {
                // A checkpoint that validates can be continued: ask and tell run on it.
                let es = &mut cp.members[0].es;
                let scores = vec![1.0; es.ask().len()];
                es.tell(&scores).is_ok()
            }
            Err(_) => false,
        }
    });
}

#[test]
fn every_reader_survives_mutated_input() {
    model_readers(CASES);
    scenario_readers(CASES);
    par_readers(CASES);
    checkpoint_readers(CASES);
}

#[test]
#[ignore = "long: 100 000 cases"]
fn model_files_survive_a_long_run_of_mutated_input() {
    model_readers(LONG_CASES);
}

#[test]
#[ignore = "long: 100 000 cases per reader"]
fn scenarios_parameters_and_tables_survive_a_long_run_of_mutated_input() {
    scenario_readers(LONG_CASES);
    par_readers(LONG_CASES);
}

#[test]
#[ignore = "long: 100 000 cases per reader"]
fn checkpoints_survive_a_long_run_of_mutated_input() {
    checkpoint_readers(LONG_CASES);
}
