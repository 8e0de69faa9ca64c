//! Shared test helpers.
#![allow(dead_code)]

use std::path::{Path, PathBuf};
use std::sync::Arc;
use sts_opt::model::Model;
use sts_opt::model::load::load_model;
use sts_opt::sim::{Controller, SimState};

/// Path relative to the crate root.
pub fn path(rel: &str) -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR")).join(rel)
}

/// A fresh folder under the system's temporary folder, named `sts-opt-<label>-<process id>`,
/// removed when dropped. A panicking test keeps its folder so that the files behind the failure
/// can be read. The tests of one binary share the process id and run in parallel, so each needs
/// its own label.
pub struct Scratch(PathBuf);

impl Scratch {
    /// Creates the folder, emptying what an earlier run of the same process id left there.
    pub fn new(label: &str) -> Self {
        let dir = std::env::temp_dir().join(format!("sts-opt-{label}-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&dir);
        std::fs::create_dir_all(&dir).unwrap();
        Self(dir)
    }
}

impl std::ops::Deref for Scratch {
    type Target = Path;
    fn deref(&self) -> &Path {
        &self.0
    }
}

impl Drop for Scratch {
    fn drop(&mut self) {
        if !std::thread::panicking() {
            let _ = std::fs::remove_dir_all(&self.0);
        }
    }
}

/// Loads a model file that must be valid.
pub fn model(rel: &str) -> Arc<Model> {
    match load_model(&path(rel)) {
        Ok(l) => Arc::new(l.model),
        Err(e) => panic!("{e}"),
    }
}

/// Every muscle at one excitation; actuators hold their DoF at a target with PD torques.
#[derive(Clone)]
pub struct HoldController {
    /// Muscle excitation.
    pub excitation: Vec<f64>,
    /// (DoF index, target) per actuator.
    pub targets: Vec<(usize, f64)>,
    /// Proportional gain, Nm/rad.
    pub kp: f64,
    /// Derivative gain, Nm·s/rad.
    pub kd: f64,
}

impl HoldController {
    /// Holds every actuated DoF at its value in `q0`, muscles at `u`.
    pub fn new(model: &Model, q0: &[f64], u: f64) -> Self {
        Self {
            excitation: vec![u; model.muscles.len()],
            targets: model.actuators.iter().map(|a| (a.dof, q0[a.dof])).collect(),
            kp: 2000.0,
            kd: 5.0,
        }
    }
}

impl Controller for HoldController {
    fn control(&mut self, s: &SimState, e: &mut [f64], t: &mut [f64]) {
        e.copy_from_slice(&self.excitation);
        for (tau, &(d, q0)) in t.iter_mut().zip(&self.targets) {
            *tau = self.kp * (q0 - s.q[d]) - self.kd * s.qdot[d];
        }
    }
}

/// A run's `history.csv` lines without the machine-dependent `evals_per_s` column.
pub fn history_without_rates(dir: &std::path::Path) -> Vec<String> {
    std::fs::read_to_string(dir.join("history.csv"))
        .unwrap()
        .lines()
        .map(|l| l.rsplit_once(',').unwrap().0.to_string())
        .collect()
}
