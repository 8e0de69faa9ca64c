//! `bench`: simulation speed on one thread for a fixed excitation pattern, and (for impulse
//! joints) how far joint anchors drift apart.

use crate::model::{JointKind, Model};
use crate::sim::{Controller, SimState, Simulation};
use rapier3d_f64::na::{Isometry3, Point3};
use serde::Serialize;
use std::sync::Arc;
use std::time::Instant;

/// The fixed excitation pattern: every muscle follows 0.15 + 0.1·sin(2π·t/1.3 s + phase), with
/// phases spread over the muscles; trunk actuators hold the initial joint angles with PD torques
/// (Kp 200 Nm/rad, Kd 20 Nm·s/rad). Deterministic, so every run simulates the same motion.
#[derive(Debug, Clone)]
pub struct BenchPattern {
    held: Vec<(usize, f64)>,
}

impl BenchPattern {
    /// Pattern for a model starting at `q0`.
    pub fn new(model: &Model, q0: &[f64]) -> Self {
        Self {
            held: model.actuators.iter().map(|a| (a.dof, q0[a.dof])).collect(),
        }
    }
}

impl Controller for BenchPattern {
    fn control(&mut self, s: &SimState, excitations: &mut [f64], torques: &mut [f64]) {
        let n = excitations.len().max(1) as f64;
        for (m, e) in excitations.iter_mut().enumerate() {
            let phase = std::f64::consts::TAU * m as f64 / n;
            *e = 0.15 + 0.1 * (std::f64::consts::TAU * s.time / 1.3 + phase).sin();
        }
        for (t, &(d, q0)) in torques.iter_mut().zip(&self.held) {
            *t = 200.0 * (q0 - s.q[d]) - 20.0 * s.qdot[d];
        }
    }
}

/// Benchmark figures of one model.
#[derive(Debug, Clone, Serialize)]
pub struct BenchReport {
    /// Model name.
    pub model: String,
    /// Joint formulation.
    pub joints: String,
    /// Skeleton dynamics (`Crba` or `Rapier`).
    pub dynamics: String,
    /// Contact integration (`Implicit` or `Explicit`).
    pub friction: String,
    /// Time step (s).
    pub dt: f64,
    /// Steps taken.
    pub steps: u64,
    /// Simulated time (s).
    pub simulated_s: f64,
    /// CPU time of the stepping thread (s): what the steps cost, whatever else the machine runs.
    pub cpu_s: f64,
    /// Wall-clock time (s), for comparison.
    pub wall_s: f64,
    /// CPU microseconds per step.
    pub us_per_step: f64,
    /// Simulated seconds per CPU second.
    pub realtime_factor: f64,
    /// Largest distance between a joint's two anchors (mm; nonzero only for impulse joints).
    pub max_joint_separation_mm: f64,
    /// Why the run stopped early, if it did.
    pub stopped: Option<String>,
    /// Share of the step per part (with `profile`): part name and fraction of the profiled time.
    pub profile: Vec<(String, f64)>,
}

/// CPU time consumed by the calling thread (s), from the kernel's per-thread clock.
pub fn thread_cpu_seconds() -> f64 {
    let mut ts = libc::timespec {
        tv_sec: 0,
        tv_nsec: 0,
    };
    // SAFETY: `clock_gettime` writes one `timespec` through a valid pointer and reads nothing else.
    let rc = unsafe { libc::clock_gettime(libc::CLOCK_THREAD_CPUTIME_ID, &mut ts) };
    if rc != 0 {
        return f64::NAN;
    }
    ts.tv_sec as f64 + ts.tv_nsec as f64 * 1e-9
}

/// Largest distance between the two anchors of any joint (m): zero for multibody joints, the
/// constraint drift for impulse joints.
pub fn joint_separation(model: &Model, state: &SimState) -> f64 {
    model
        .joints
        .iter()
        .filter(|j| j.kind != JointKind::Free)
        .map(|j| {
            let parent = j
                .parent
                .map_or(Isometry3::identity(), |p| state.body_poses[p]);
            let p = parent * Point3::from(j.pos_in_parent);
            let c = state.body_poses[j.child] * Point3::from(j.pos_in_child);
            (p - c).norm()
        })
        .fold(0.0, f64::max)
}

/// Simulates `duration` s of the [`BenchPattern`] on `model` and times the steps on this thread
/// (CPU time). With `profile`, a second, profiled run gives each part's share of a step. Joint
/// separations are measured after the timed run, on a copy, so they do not count.
pub fn run(model: Arc<Model>, duration: f64, profile: bool) -> BenchReport {
    let steps = (duration / model.time_step).round() as u64;
    let start_sim = Simulation::new(model.clone());
    let pattern = BenchPattern::new(&model, &start_sim.state().q);
    let stepped = |profiled: bool| {
        let mut sim = start_sim.clone();
        let mut pattern = pattern.clone();
        if profiled {
            sim.start_profile();
        }
        let mut stopped = None;
        let (wall, cpu) = (Instant::now(), thread_cpu_seconds());
        for _ in 0..steps {
            if let Err(e) = sim.step(&mut pattern) {
                stopped = Some(e.to_string());
                break;
            }
        }
        let times = (thread_cpu_seconds() - cpu, wall.elapsed().as_secs_f64());
        (sim, stopped, times)
    };
    let (sim, stopped, (cpu, wall)) = stepped(false);
    let done = sim.steps();
    let mut separation: f64 = 0.0;
    {
        let mut sim = start_sim.clone();
        let mut pattern = pattern.clone();
        for _ in 0..done {
            if sim.step(&mut pattern).is_err() {
                break;
            }
            separation = separation.max(joint_separation(&model, sim.state()));
        }
    }
    let shares = if profile {
        let (sim, _, _) = stepped(true);
        let seconds = sim.profile().map(|p| p.seconds).unwrap_or_default();
        let total: f64 = seconds.iter().sum();
        crate::sim::STEP_PARTS
            .iter()
            .zip(seconds)
            .filter(|(_, s)| *s > 0.0)
            .map(|(name, s)| (name.to_string(), s / total))
            .collect()
    } else {
        Vec::new()
    };
    let simulated = done as f64 * model.time_step;
    BenchReport {
        model: model.name.clone(),
        joints: format!("{:?}", model.joint_formulation),
        dynamics: format!("{:?}", model.dynamics),
        friction: format!("{:?}", model.friction_integration),
        dt: model.time_step,
        steps: done,
        simulated_s: simulated,
        cpu_s: cpu,
        wall_s: wall,
        us_per_step: cpu * 1e6 / done.max(1) as f64,
        realtime_factor: simulated / cpu,
        max_joint_separation_mm: separation * 1e3,
        stopped,
        profile: shares,
    }
}

/// Throughput of scenario evaluations.
#[derive(Debug, Clone, Serialize)]
pub struct EvaluationBench {
    /// Scenario name.
    pub scenario: String,
    /// Worker threads.
    pub threads: usize,
    /// Evaluations run.
    pub evaluations: usize,
    /// Wall time in s.
    pub wall_s: f64,
    /// Evaluations per second.
    pub evals_per_s: f64,
    /// Mean simulated time per evaluation (s; falls end early).
    pub mean_simulated_s: f64,
}

/// Evaluates `count` candidates sampled around the scenario's initial mean on `threads` threads.
pub fn evaluations(
    ev: &crate::evaluate::Evaluator,
    threads: usize,
    count: usize,
) -> EvaluationBench {
    use rayon::prelude::*;
    let s = ev.scenario();
    let mut es = crate::optim::cmaes::CmaEs::new(
        s.params.means(),
        &s.params.stds(),
        s.params.lower(),
        s.params.upper(),
        Some(count),
        1,
    );
    let xs = es.ask().to_vec();
    let pool = rayon::ThreadPoolBuilder::new()
        .num_threads(threads)
        .build()
        .expect("thread pool");
    let start = Instant::now();
    let scores: Vec<_> = pool.install(|| xs.par_iter().map(|x| ev.evaluate(x)).collect());
    let wall = start.elapsed().as_secs_f64();
    EvaluationBench {
        scenario: s.spec.name.clone(),
        threads,
        evaluations: count,
        wall_s: wall,
        evals_per_s: count as f64 / wall,
        mean_simulated_s: scores.iter().map(|s| s.simulated_time).sum::<f64>() / count as f64,
    }
}

/// Time of one CMA-ES generation (ask + tell, including the lazy eigendecomposition when due).
#[derive(Debug, Clone, Serialize)]
pub struct CmaBench {
    /// Dimension.
    pub dim: usize,
    /// Population λ.
    pub lambda: usize,
    /// Generations timed.
    pub generations: usize,
    /// Mean milliseconds per generation.
    pub ms_per_generation: f64,
}

/// Times `generations` CMA-ES generations on the sphere function in `dim` dimensions.
pub fn cma_update(dim: usize, generations: usize) -> CmaBench {
    let mut es = crate::optim::cmaes::CmaEs::new(
        vec![1.0; dim],
        &vec![0.5; dim],
        vec![-10.0; dim],
        vec![10.0; dim],
        None,
        1,
    );
    let start = Instant::now();
    for _ in 0..generations {
        let xs = es.ask();
        let scores: Vec<f64> = xs
            .iter()
            .map(|x| crate::optim::testfns::sphere(x))
            .collect();
        es.tell(&scores).expect("finite");
    }
    CmaBench {
        dim,
        lambda: es.strategy.lambda,
        generations,
        ms_per_generation: start.elapsed().as_secs_f64() * 1e3 / generations as f64,
    }
}
