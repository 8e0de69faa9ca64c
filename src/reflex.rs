//! The two-phase reflex controller (methods §4): constant excitation, delayed monosynaptic and
//! antagonist length/velocity/force feedback, vestibular pelvis-tilt feedback, and trunk PD torques
//! on the lumbar and thorax orientation. Phase 1 runs until the transition time, phase 2 after;
//! a scenario may add a third phase (standing) from a second transition time, with its own gains,
//! so that the gains that lift the body need not also balance it.
//!
//! [`ControllerLayout`] is resolved once per scenario (which reflexes exist, their sensor channels,
//! delays and parameter indices); [`ControllerLayout::bind`] turns a parameter vector into a
//! [`ReflexController`] that runs allocation-free inside the simulation step.

use crate::model::Model;
use crate::sim::coords::decompose;
use crate::sim::{Controller, SimState};
use rapier3d_f64::na::Vector3;

/// Which gain of a reflex a parameter sets.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Gain {
    /// Constant excitation C0.
    C0,
    /// Length gain KL.
    KL,
    /// Velocity gain KV.
    KV,
    /// Force gain KF.
    KF,
    /// Position gain KP.
    KP,
    /// Position offset P0.
    P0,
}

/// How many controller phases there can be: rising (1), extension (2) and, where the scenario
/// has a `standing_transition`, standing (3).
pub const MAX_PHASES: usize = 3;

/// A gain's parameter index per phase (None: the gain is absent, or the phase is, and contributes
/// nothing).
pub type PhaseIndices = [Option<usize>; MAX_PHASES];

/// A resolved muscle reflex: target muscle, source muscle, delay, and parameters.
#[derive(Debug, Clone)]
pub struct MuscleReflexLayout {
    /// Target muscle index.
    pub target: usize,
    /// Source muscle index (= target for monosynaptic).
    pub source: usize,
    /// Delay in s.
    pub delay: f64,
    /// KL per phase.
    pub kl: PhaseIndices,
    /// KV per phase.
    pub kv: PhaseIndices,
    /// KF per phase.
    pub kf: PhaseIndices,
}

/// What a vestibular reflex senses, with its rate.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum VestibularSource {
    /// A DoF's value and speed (by DoF index; rad or m).
    Dof(usize),
    /// The whole-body centre of mass minus the midpoint of two bodies' centres of mass (the
    /// calcanei), along world axis `axis` (0 = x fore-aft, 2 = z sideways), m and m/s: where the
    /// body's weight is over the feet, which a pelvis angle or position does not tell.
    ComOverFeet {
        /// World axis index (0 = x, 1 = y, 2 = z).
        axis: usize,
        /// The two foot body indices.
        feet: [usize; 2],
    },
}

/// A resolved vestibular reflex on a DoF's value (pelvis tilt, or a pelvis translation) or on
/// the centre of mass's place over the feet.
#[derive(Debug, Clone)]
pub struct VestibularLayout {
    /// Target muscle index.
    pub target: usize,
    /// What it senses.
    pub source: VestibularSource,
    /// Delay in s.
    pub delay: f64,
    /// P0 per phase (rad, or m for a translation).
    pub p0: PhaseIndices,
    /// KP per phase.
    pub kp: PhaseIndices,
    /// KV per phase.
    pub kv: PhaseIndices,
}

/// A resolved trunk PD torque on an actuator from a body's world orientation about one axis.
#[derive(Debug, Clone)]
pub struct TrunkLayout {
    /// Actuator index in the model.
    pub actuator: usize,
    /// Sensed body index.
    pub body: usize,
    /// Which Euler angle of the body's world orientation (ZXY): 0 = z (sagittal), 1 = x, 2 = y.
    pub axis: usize,
    /// Delay in s.
    pub delay: f64,
    /// P0 per phase (rad).
    pub p0: PhaseIndices,
    /// KP per phase (Nm/rad).
    pub kp: PhaseIndices,
    /// KV per phase (Nm·s/rad).
    pub kv: PhaseIndices,
}

/// Everything needed to build a controller from a parameter vector.
#[derive(Debug, Clone)]
pub struct ControllerLayout {
    /// Parameter index of the phase 1 → 2 transition time (s).
    pub transition: usize,
    /// Parameter index of the phase 2 → 3 (standing) transition time (s); None: two phases.
    pub standing_transition: Option<usize>,
    /// L0 of the length feedback.
    pub length_offset: f64,
    /// C0 parameter per muscle per phase.
    pub c0: Vec<PhaseIndices>,
    /// Muscle reflexes.
    pub muscle_reflexes: Vec<MuscleReflexLayout>,
    /// Vestibular reflexes.
    pub vestibular: Vec<VestibularLayout>,
    /// Trunk PD torques.
    pub trunk: Vec<TrunkLayout>,
}

#[derive(Debug, Clone, Copy, Default)]
struct MonoGains {
    kl: f64,
    kv: f64,
    kf: f64,
}

#[derive(Debug, Clone, Copy, Default)]
struct PdGains {
    p0: f64,
    kp: f64,
    kv: f64,
}

/// Sensor channels: per muscle (L, V, F), then per vestibular DoF (q, q̇) and per trunk (θ, ω).
#[derive(Debug, Clone)]
struct SensorHistory {
    channels: usize,
    capacity: usize,
    /// Ring buffer, `capacity` rows of `channels` values.
    data: Vec<f64>,
    /// Number of samples pushed so far.
    count: usize,
}

impl SensorHistory {
    fn new(channels: usize, max_delay: f64, spacing: f64) -> Self {
        let capacity = (max_delay / spacing).ceil() as usize + 3;
        Self {
            channels,
            capacity,
            data: vec![0.0; channels * capacity],
            count: 0,
        }
    }

    fn push(&mut self, values: &[f64]) {
        let row = self.count % self.capacity;
        self.data[row * self.channels..(row + 1) * self.channels].copy_from_slice(values);
        self.count += 1;
    }

    /// Start of sample `index`'s row in `data`.
    fn row(&self, index: usize) -> usize {
        (index % self.capacity) * self.channels
    }

    /// Where every channel's value `back` samples (a delay over the spacing, computed once when
    /// the controller is bound) before the newest one is read: the two samples around it and
    /// the linear weight of the newer; before the first sample, the first sample. A delay that is
    /// a whole number of samples reads one sample.
    fn tap(&self, back: f64) -> Tap {
        let newest = self.count - 1;
        let at = newest as f64 - back;
        if at <= 0.0 {
            let first = self.row(0);
            return Tap {
                older: first,
                newer: first,
                frac: 0.0,
            };
        }
        // `at` > 0, so truncation is the floor.
        let i0 = at as usize;
        let frac = at - i0 as f64;
        let older = self.row(i0);
        if frac < 1e-12 {
            return Tap {
                older,
                newer: older,
                frac: 0.0,
            };
        }
        Tap {
            older,
            newer: self.row(i0 + 1),
            frac,
        }
    }

    /// Value of `channel` at `tap`.
    fn read(&self, tap: Tap, channel: usize) -> f64 {
        let a = self.data[tap.older + channel];
        if tap.frac == 0.0 {
            return a;
        }
        a + (self.data[tap.newer + channel] - a) * tap.frac
    }
}

/// A delayed reading position in the sensor history ([`SensorHistory::tap`]).
#[derive(Debug, Clone, Copy)]
struct Tap {
    older: usize,
    newer: usize,
    frac: f64,
}

/// A bound two-phase reflex controller.
#[derive(Debug, Clone)]
pub struct ReflexController {
    transition: f64,
    /// Start of phase 3 (s); infinite without one.
    standing_transition: f64,
    length_offset: f64,
    c0: [Vec<f64>; MAX_PHASES],
    /// Per reflex, vestibular and trunk entry: its targets, its delay in samples (delay over the
    /// time step: the sensor history holds one sample a step) and its gains per phase.
    muscle: Vec<(usize, usize, f64, [MonoGains; MAX_PHASES])>,
    vestibular: Vec<(usize, usize, f64, [PdGains; MAX_PHASES])>,
    trunk: Vec<(usize, usize, usize, f64, [PdGains; MAX_PHASES])>,
    optimal_lengths: Vec<f64>,
    max_forces: Vec<f64>,
    vestibular_sources: Vec<VestibularSource>,
    history: SensorHistory,
    sensors: Vec<f64>,
}

fn get(x: &[f64], idx: &PhaseIndices, phase: usize) -> f64 {
    idx[phase].map_or(0.0, |i| x[i])
}

impl ControllerLayout {
    /// Binds parameter values `x` into a controller for `model` (sensor spacing = the time step).
    pub fn bind(&self, model: &Model, x: &[f64]) -> ReflexController {
        let n = model.muscles.len();
        let c0 = std::array::from_fn(|p| (0..n).map(|m| get(x, &self.c0[m], p)).collect());
        let muscle = self
            .muscle_reflexes
            .iter()
            .map(|r| {
                let g = std::array::from_fn(|p| MonoGains {
                    kl: get(x, &r.kl, p),
                    kv: get(x, &r.kv, p),
                    kf: get(x, &r.kf, p),
                });
                (r.target, r.source, r.delay / model.time_step, g)
            })
            .collect();
        let mut vestibular_sources: Vec<VestibularSource> = Vec::new();
        let vestibular = self
            .vestibular
            .iter()
            .map(|v| {
                let slot = vestibular_sources
                    .iter()
                    .position(|&d| d == v.source)
                    .unwrap_or_else(|| {
                        vestibular_sources.push(v.source);
                        vestibular_sources.len() - 1
                    });
                let g = std::array::from_fn(|p| PdGains {
                    p0: get(x, &v.p0, p),
                    kp: get(x, &v.kp, p),
                    kv: get(x, &v.kv, p),
                });
                (v.target, slot, v.delay / model.time_step, g)
            })
            .collect();
        let trunk = self
            .trunk
            .iter()
            .map(|t| {
                let g = std::array::from_fn(|p| PdGains {
                    p0: get(x, &t.p0, p),
                    kp: get(x, &t.kp, p),
                    kv: get(x, &t.kv, p),
                });
                (t.actuator, t.body, t.axis, t.delay / model.time_step, g)
            })
            .collect::<Vec<_>>();
        let channels = 3 * n + 2 * vestibular_sources.len() + 2 * self.trunk.len();
        let max_delay = self
            .muscle_reflexes
            .iter()
            .map(|r| r.delay)
            .chain(self.vestibular.iter().map(|v| v.delay))
            .chain(self.trunk.iter().map(|t| t.delay))
            .fold(0.0, f64::max);
        ReflexController {
            transition: x[self.transition],
            standing_transition: self.standing_transition.map_or(f64::INFINITY, |i| x[i]),
            length_offset: self.length_offset,
            c0,
            muscle,
            vestibular,
            trunk,
            optimal_lengths: model
                .muscles
                .iter()
                .map(|m| m.optimal_fibre_length)
                .collect(),
            max_forces: model
                .muscles
                .iter()
                .map(|m| m.max_isometric_force)
                .collect(),
            vestibular_sources,
            history: SensorHistory::new(channels, max_delay, model.time_step),
            sensors: vec![0.0; channels],
        }
    }
}

/// World orientation angles (ZXY: sagittal z, frontal x, transverse y) of a body and the
/// matching world angular-velocity components.
fn body_orientation(state: &SimState, body: usize) -> ([f64; 3], [f64; 3]) {
    let axes = [Vector3::z(), Vector3::x(), Vector3::y()];
    let angles = decompose(&axes, &state.body_poses[body].rotation.to_rotation_matrix());
    let w = state.body_angvel[body];
    (angles, [w.z, w.x, w.y])
}

impl ReflexController {
    /// The phase (0, 1, or 2 for the standing phase) at time `t` s.
    pub fn phase(&self, t: f64) -> usize {
        if t < self.transition {
            0
        } else if t < self.standing_transition {
            1
        } else {
            2
        }
    }

    fn record_sensors(&mut self, state: &SimState) {
        let n = self.optimal_lengths.len();
        for m in 0..n {
            let out = &state.muscles[m];
            self.sensors[3 * m] = out.fibre_length / self.optimal_lengths[m];
            self.sensors[3 * m + 1] = out.fibre_velocity / self.optimal_lengths[m];
            self.sensors[3 * m + 2] = out.force / self.max_forces[m];
        }
        let mut k = 3 * n;
        for &source in &self.vestibular_sources {
            let (value, rate) = match source {
                VestibularSource::Dof(d) => (state.q[d], state.qdot[d]),
                VestibularSource::ComOverFeet { axis, feet } => {
                    let (offset, rate) = state.com_relative_to(&feet);
                    (offset[axis], rate[axis])
                }
            };
            self.sensors[k] = value;
            self.sensors[k + 1] = rate;
            k += 2;
        }
        for t in &self.trunk {
            let (angles, rates) = body_orientation(state, t.1);
            self.sensors[k] = angles[t.2];
            self.sensors[k + 1] = rates[t.2];
            k += 2;
        }
        self.history.push(&self.sensors);
    }
}

impl Controller for ReflexController {
    fn control(&mut self, state: &SimState, excitations: &mut [f64], torques: &mut [f64]) {
        self.record_sensors(state);
        let phase = self.phase(state.time);
        let n = self.optimal_lengths.len();
        excitations.copy_from_slice(&self.c0[phase]);
        let h = &self.history;
        for &(target, source, back, gains) in &self.muscle {
            let g = gains[phase];
            let tap = h.tap(back);
            let l = h.read(tap, 3 * source);
            let v = h.read(tap, 3 * source + 1);
            let f = h.read(tap, 3 * source + 2);
            excitations[target] += g.kl * (l - self.length_offset) + g.kv * v.max(0.0) + g.kf * f;
        }
        for &(target, slot, back, gains) in &self.vestibular {
            let g = gains[phase];
            let tap = h.tap(back);
            let q = h.read(tap, 3 * n + 2 * slot);
            let qd = h.read(tap, 3 * n + 2 * slot + 1);
            excitations[target] += g.kp * (g.p0 - q) - g.kv * qd;
        }
        torques.fill(0.0);
        let base = 3 * n + 2 * self.vestibular_sources.len();
        for (k, &(actuator, _, _, back, gains)) in self.trunk.iter().enumerate() {
            let g = gains[phase];
            let tap = h.tap(back);
            let theta = h.read(tap, base + 2 * k);
            let omega = h.read(tap, base + 2 * k + 1);
            torques[actuator] += g.kp * (g.p0 - theta) - g.kv * omega;
        }
    }
}
