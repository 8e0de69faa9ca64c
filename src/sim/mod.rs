//! The physical simulation: rapier multibody skeleton, Hill muscles along their paths,
//! Hunt–Crossley contacts, ligament limits, trunk actuators and passive prosthetic joints.
//!
//! One [`Simulation::step`] asks a [`Controller`] for excitations and torques, advances muscles,
//! gathers every force, and advances the skeleton: by our own dynamics on rapier's multibody
//! ([`dynamics`], [`implicit_contact`]; `integration.dynamics: Crba`) or by rapier's pipeline
//! (`Rapier`, the reference). With our dynamics all buffers are allocated when the simulation is
//! built and the step allocates nothing (`tests/allocation.rs`); rapier's pipeline allocates
//! inside rapier.

pub mod coords;
pub mod dynamics;
pub mod implicit_contact;
pub mod world;

use crate::contact::{self, PairProperties, Penetration};
use crate::model::{DofKind, Dynamics, FrictionIntegration, Model, PassiveJoint, Shape};
use crate::muscle::{MuscleOutput, MuscleParams, MuscleState};
use coords::{joint_torque, read_coordinates};
use dynamics::{TreeDynamics, body_wrench};
use implicit_contact::ImplicitContact;
use rapier3d_f64::na::{Isometry3, Point3, Vector3, Vector6};
use rapier3d_f64::prelude::PhysicsPipeline;
use std::sync::Arc;
use world::{World, is_joint_rotation, to_glam, to_na};

/// What a controller commands for one step.
pub trait Controller {
    /// Writes muscle excitations (one per model muscle, clamped later to [u_min, 1]) and actuator
    /// torques (Nm, one per model actuator) for the step that starts at `state.time`.
    fn control(&mut self, state: &SimState, excitations: &mut [f64], torques: &mut [f64]);
}

/// Contact force output of one group (a foot or the seat), world frame.
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct ContactOutput {
    /// Total force on the body in N.
    pub force: Vector3<f64>,
    /// Centre of pressure in m: contact points weighted by normal force (zero when unloaded).
    pub cop: Vector3<f64>,
    /// Moment (Nm, world frame) of the contact forces about the centre of pressure: with `force`
    /// applied at `cop` it reproduces the contacts' resultant exactly (for feet on the ground,
    /// the free moment about the vertical from friction).
    pub torque: Vector3<f64>,
    /// The part of `force` the chair applies (N, world frame): a foot pressed on the seat's
    /// edge or struck against its underside is in contact but carries no standing load, so
    /// analyses take a foot's ground load as `force - chair_force`.
    pub chair_force: Vector3<f64>,
}

/// Everything observable about the simulation at one instant (SI units, rad).
#[derive(Debug, Clone)]
pub struct SimState {
    /// Time in s.
    pub time: f64,
    /// Generalised coordinates per DoF (rad, m).
    pub q: Vec<f64>,
    /// Generalised velocities per DoF (rad/s, m/s).
    pub qdot: Vec<f64>,
    /// Body COM poses (world).
    pub body_poses: Vec<Isometry3<f64>>,
    /// Body COM linear velocities (world, m/s).
    pub body_linvel: Vec<Vector3<f64>>,
    /// Body angular velocities (world, rad/s).
    pub body_angvel: Vec<Vector3<f64>>,
    /// Whole-body centre of mass (m).
    pub com: Vector3<f64>,
    /// Whole-body COM velocity (m/s).
    pub com_velocity: Vector3<f64>,
    /// Muscle states from the last step.
    pub muscles: Vec<MuscleOutput>,
    /// Contact forces per group from the last step.
    pub contacts: Vec<ContactOutput>,
    /// Ligament limit torque per DoF from the last step (Nm; 0 inside the range).
    pub limit_torques: Vec<f64>,
    /// Actuator torques applied in the last step (Nm).
    pub actuator_torques: Vec<f64>,
    /// Passive spring–damper torques of the last step (Nm), one per passive joint.
    pub passive_torques: Vec<f64>,
}

impl SimState {
    /// A state of `model` with every value zero and identity poses (for building synthetic states).
    pub fn new(model: &Model) -> Self {
        let (nb, nd) = (model.bodies.len(), model.dofs.len());
        Self {
            time: 0.0,
            q: vec![0.0; nd],
            qdot: vec![0.0; nd],
            body_poses: vec![Isometry3::identity(); nb],
            body_linvel: vec![Vector3::zeros(); nb],
            body_angvel: vec![Vector3::zeros(); nb],
            com: Vector3::zeros(),
            com_velocity: Vector3::zeros(),
            muscles: vec![MuscleOutput::default(); model.muscles.len()],
            contacts: vec![ContactOutput::default(); model.contact_groups.len()],
            limit_torques: vec![0.0; nd],
            actuator_torques: vec![0.0; model.actuators.len()],
            passive_torques: vec![0.0; model.passive_joints.len()],
        }
    }

    /// The whole-body centre of mass relative to the mean centre of mass of `bodies` (the feet,
    /// say), and the same difference of velocities (m, m/s; world axes): where the body's weight
    /// is over its base of support. `bodies` must not be empty.
    pub fn com_relative_to(&self, bodies: &[usize]) -> (Vector3<f64>, Vector3<f64>) {
        let n = bodies.len() as f64;
        let position = bodies
            .iter()
            .map(|&b| self.body_poses[b].translation.vector)
            .sum::<Vector3<f64>>()
            / n;
        let velocity = bodies
            .iter()
            .map(|&b| self.body_linvel[b])
            .sum::<Vector3<f64>>()
            / n;
        (self.com - position, self.com_velocity - velocity)
    }
}

/// Why a simulation cannot continue.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum SimError {
    /// A state value became NaN or infinite.
    #[error("simulation became non-finite at t = {time:.4} s ({what})")]
    NonFinite {
        /// Time in s.
        time: f64,
        /// Which quantity.
        what: String,
    },
    /// A state value left every physical bound (a speed over [`MAX_SPEED`], a position over
    /// [`MAX_DISTANCE`] from the origin): the integration blew up, whether or not it has reached
    /// infinity yet.
    #[error("simulation diverged at t = {time:.4} s ({what})")]
    Diverged {
        /// Time in s.
        time: f64,
        /// Which quantity.
        what: String,
    },
    /// rapier quarantined a body (its own non-finite guard).
    #[error("rapier disabled a diverging body at t = {time:.4} s")]
    Quarantined {
        /// Time in s.
        time: f64,
    },
}

/// Largest generalised speed (rad/s or m/s) a simulation may reach before it counts as diverged:
/// a hundred times anything a human body or a prosthesis does.
pub const MAX_SPEED: f64 = 1000.0;
/// Largest distance of a DoF's translation from the origin (m) before it counts as diverged.
pub const MAX_DISTANCE: f64 = 1000.0;

/// Per-contact precomputed data.
#[derive(Debug, Clone)]
struct ContactData {
    ground: PairProperties,
    chair: Option<PairProperties>,
}

/// A running simulation of one model.
pub struct Simulation {
    model: Arc<Model>,
    world: World,
    pipeline: PhysicsPipeline,
    muscle_params: Vec<MuscleParams>,
    muscle_states: Vec<MuscleState>,
    contact_data: Vec<ContactData>,
    state: SimState,
    excitations: Vec<f64>,
    torques: Vec<f64>,
    joint_tau: Vec<f64>,
    path_world: Vec<Vec<Point3<f64>>>,
    contact_weights: Vec<f64>,
    /// Friction force of each contact pair ([`pair_index`]) in the last step (N).
    previous_friction: Vec<Vector3<f64>>,
    friction_reversals: u64,
    /// Our own dynamics (`integration.dynamics: Crba`); `None` steps rapier's pipeline.
    crba: Option<Box<CrbaStep>>,
    /// Time per part of the step, when profiling.
    profile: Option<Box<StepProfile>>,
    steps: u64,
}

/// The parts of a step that [`StepProfile`] times, in step order.
pub const STEP_PARTS: [&str; 10] = [
    "controller",
    "muscles",
    "contact detection",
    "joint torques",
    "mass matrix (CRBA)",
    "bias forces (RNEA; with no contact, the LTDL solve)",
    "implicit contact solve (stiffened LTDL; secant pass, Newton pass if needed)",
    "kinematics (forward kinematics on rapier's joint transforms, motion subspaces)",
    "rapier pipeline step",
    "state read-out",
];

/// Accumulated wall time (s) per part of the step ([`STEP_PARTS`]), for `sts-opt bench
/// --profile`: one clock reading per part, so it costs a little time of its own.
#[derive(Debug, Clone, Default)]
pub struct StepProfile {
    /// Seconds per part, in [`STEP_PARTS`] order.
    pub seconds: [f64; STEP_PARTS.len()],
    last: Option<std::time::Instant>,
}

impl StepProfile {
    /// Charges the time since the last mark to part `part`.
    fn mark(&mut self, part: usize) {
        let now = std::time::Instant::now();
        if let Some(last) = self.last {
            self.seconds[part] += (now - last).as_secs_f64();
        }
        self.last = Some(now);
    }
}

/// Charges the time since the last mark to `part` when profiling.
fn mark(profile: &mut Option<Box<StepProfile>>, part: usize) {
    if let Some(p) = profile {
        p.mark(part);
    }
}

/// The state and buffers of our own step ([`dynamics`], [`implicit_contact`]).
#[derive(Clone)]
struct CrbaStep {
    tree: TreeDynamics,
    /// Linearly implicit contacts (`friction: Implicit`).
    contact: Option<ImplicitContact>,
    /// Pair slot ([`pair_index`]), contact group and chair flag of each of `contact`'s pairs.
    pair_info: Vec<(usize, usize, bool)>,
    /// Force and torque about the centre of mass (N, Nm, world) on each model body this step.
    body_forces: Vec<(Vector3<f64>, Vector3<f64>)>,
    /// External wrench per multibody link.
    wrenches: Vec<Vector6<f64>>,
    /// Generalised velocity (rapier's order), force, Newton–Euler bias, dt·D + dt²·K diagonal and
    /// displacement.
    velocity: Vec<f64>,
    force: Vec<f64>,
    bias: Vec<f64>,
    extra_diagonal: Vec<f64>,
    displacement: Vec<f64>,
}

/// Whole steps of `time_step` (s) in `period` (s), at least 1: every how many steps a
/// recording writes a frame, or a running check looks.
pub fn steps_in(period: f64, time_step: f64) -> u64 {
    (period / time_step).round().max(1.0) as u64
}

/// Friction forces below this (N) are not counted when they reverse between two steps.
pub const REVERSAL_FORCE_THRESHOLD: f64 = 10.0;

/// Index of the contact pair of model contact `contact`, capsule end `end` (0 for a sphere) and
/// environment `environment` (0 ground, 1 chair): four pairs per contact.
fn pair_index(contact: usize, end: usize, environment: usize) -> usize {
    (contact * 2 + end) * 2 + environment
}

/// Environment index of the chair in [`pair_index`].
const CHAIR_ENVIRONMENT: usize = 1;

/// Records a pair's friction force of this step, counting a reversal against the last one
/// (both above [`REVERSAL_FORCE_THRESHOLD`]).
fn record_friction(previous: &mut Vector3<f64>, friction: Vector3<f64>, reversals: &mut u64) {
    if friction.dot(previous) < 0.0
        && friction.norm() > REVERSAL_FORCE_THRESHOLD
        && previous.norm() > REVERSAL_FORCE_THRESHOLD
    {
        *reversals += 1;
    }
    *previous = friction;
}

/// Adds one contact pair's force `f` (N, world) at `point` with unit normal `normal` to its
/// group's output (`chair`: the pair is against the chair) and its normal force to the group's
/// centre-of-pressure weight `weight` (N); [`Simulation::finish_contact_outputs`] turns the sums
/// into the centre of pressure and the moment about it.
fn add_to_group(
    group: &mut ContactOutput,
    weight: &mut f64,
    chair: bool,
    point: &Vector3<f64>,
    normal: &Vector3<f64>,
    f: &Vector3<f64>,
) {
    group.force += f;
    if chair {
        group.chair_force += f;
    }
    let fn_ = f.dot(normal).max(0.0);
    group.cop += point * fn_;
    group.torque += point.cross(f);
    *weight += fn_;
}

/// Adds force `f` (N, world, through the centre of mass) and torque `t` (Nm, world) to model
/// body `body`: to our own step's body forces with `dynamics: Crba`, else to rapier's body.
fn add_body_force(
    world: &mut World,
    crba: &mut Option<Box<CrbaStep>>,
    body: usize,
    f: &Vector3<f64>,
    t: &Vector3<f64>,
) {
    match crba {
        Some(crba) => {
            let (force, torque) = &mut crba.body_forces[body];
            *force += f;
            *torque += t;
        }
        None => {
            let rb = &mut world.bodies[world.handles[body]];
            rb.add_force(to_glam(f), false);
            rb.add_torque(to_glam(t), false);
        }
    }
}

impl Clone for Simulation {
    fn clone(&self) -> Self {
        Self {
            model: self.model.clone(),
            world: self.world.clone(),
            pipeline: PhysicsPipeline::new(),
            muscle_params: self.muscle_params.clone(),
            muscle_states: self.muscle_states.clone(),
            contact_data: self.contact_data.clone(),
            state: self.state.clone(),
            excitations: self.excitations.clone(),
            torques: self.torques.clone(),
            joint_tau: self.joint_tau.clone(),
            path_world: self.path_world.clone(),
            contact_weights: self.contact_weights.clone(),
            previous_friction: self.previous_friction.clone(),
            friction_reversals: self.friction_reversals,
            crba: self.crba.clone(),
            profile: self.profile.clone(),
            steps: self.steps,
        }
    }
}

impl Simulation {
    /// Builds the simulation at the model's initial pose, settled onto its supports when the model
    /// asks for it, with muscles in static equilibrium at the initial activation.
    pub fn new(model: Arc<Model>) -> Self {
        let mut q = model.initial_coordinates();
        if let Some((dof, search, load)) = model.settle {
            q[dof] = settle_height(&model, &q, dof, search, load);
        }
        Self::at_pose(model, &q)
    }

    /// Builds the simulation at coordinates `q` (rad, m), zero velocity.
    pub fn at_pose(model: Arc<Model>, q: &[f64]) -> Self {
        let world = World::new(&model, q);
        let muscle_params: Vec<MuscleParams> = model
            .muscles
            .iter()
            .map(|m| MuscleParams {
                fibre_solver: model.fibre_solver,
                ..MuscleParams::new(m, &model.muscle_dynamics)
            })
            .collect();
        let material = |i: usize| &model.materials[i];
        let contact_data = model
            .contacts
            .iter()
            .map(|c| ContactData {
                ground: PairProperties::combine(
                    material(c.material),
                    material(model.ground_material),
                ),
                chair: model
                    .chair
                    .as_ref()
                    .map(|ch| PairProperties::combine(material(c.material), material(ch.material))),
            })
            .collect();
        let path_world = model
            .muscles
            .iter()
            .map(|m| vec![Point3::origin(); m.path.len()])
            .collect();
        let mut sim = Self {
            state: SimState::new(&model),
            excitations: vec![0.0; model.muscles.len()],
            torques: vec![0.0; model.actuators.len()],
            joint_tau: vec![0.0; model.dofs.len()],
            muscle_states: Vec::with_capacity(model.muscles.len()),
            muscle_params,
            contact_data,
            path_world,
            contact_weights: vec![0.0; model.contact_groups.len()],
            previous_friction: vec![Vector3::zeros(); pair_index(model.contacts.len(), 0, 0)],
            friction_reversals: 0,
            crba: None,
            profile: None,
            world,
            pipeline: PhysicsPipeline::new(),
            model,
            steps: 0,
        };
        sim.crba = sim.build_crba();
        if sim.crba.is_none() && sim.model.dynamics == Dynamics::Crba {
            // A lone free body has no multibody: rapier's pipeline steps it, with explicit
            // contacts; the model says so, for whoever reads it back.
            let model = Arc::make_mut(&mut sim.model);
            model.dynamics = Dynamics::Rapier;
            model.friction_integration = FrictionIntegration::Explicit;
        }
        sim.read_state();
        let a0 = sim.model.muscle_dynamics.initial_activation;
        for m in 0..sim.model.muscles.len() {
            let (l, v) = sim.mtu_length_velocity(m);
            let st = MuscleState::equilibrium(&sim.muscle_params[m], a0, l);
            sim.muscle_states.push(st);
            let p = &sim.muscle_params[m];
            let force = p.tendon_force_at(l, st.fibre_length);
            sim.state.muscles[m] = MuscleOutput {
                excitation: a0,
                activation: a0,
                fibre_length: st.fibre_length,
                fibre_velocity: 0.0,
                mtu_length: l,
                mtu_velocity: v,
                force: if p.rigid_tendon {
                    p.fibre_force(a0, st.fibre_length, 0.0).0.max(0.0)
                } else {
                    force
                },
                active_fibre_force: p.fibre_force(a0, st.fibre_length, 0.0).1,
                force_length: crate::muscle::active_force_length(
                    st.fibre_length / p.optimal_length,
                ),
            };
        }
        sim.compute_contacts(false);
        sim
    }

    /// Replaces passive joint `p` (its stiffness, dampings and rest angle; the DoF must stay the
    /// same), in the model and in rapier.
    pub fn set_passive_joint(&mut self, p: usize, joint: PassiveJoint) {
        let model = Arc::make_mut(&mut self.model);
        assert_eq!(
            model.passive_joints[p].dof, joint.dof,
            "a passive joint keeps its DoF"
        );
        model.passive_joints[p] = joint;
        let qdot = self.state.qdot[model.passive_joints[p].dof];
        self.world.update_passive(&self.model, p, qdot);
    }

    /// Starts timing the parts of every step from now on (see [`Self::profile`]).
    pub fn start_profile(&mut self) {
        self.profile = Some(Box::default());
    }

    /// Time per part of the steps since [`Self::start_profile`].
    pub fn profile(&self) -> Option<&StepProfile> {
        self.profile.as_deref()
    }

    /// The rapier skeleton (read-only): for checks of our dynamics against rapier's and for tools.
    pub fn world(&self) -> &World {
        &self.world
    }

    /// The model being simulated.
    pub fn model(&self) -> &Model {
        &self.model
    }

    /// The current state.
    pub fn state(&self) -> &SimState {
        &self.state
    }

    /// Number of steps taken.
    pub fn steps(&self) -> u64 {
        self.steps
    }

    /// Muscle state (activation, fibre length) per muscle.
    pub fn muscle_states(&self) -> &[MuscleState] {
        &self.muscle_states
    }

    fn read_state(&mut self) {
        let s = &mut self.state;
        match self.crba.as_deref() {
            Some(crba) => {
                for (b, &link) in self.world.links.iter().enumerate() {
                    s.body_poses[b] = crba.tree.link_pose(link);
                    (s.body_angvel[b], s.body_linvel[b]) = crba.tree.link_twist(link);
                }
            }
            None => {
                self.world
                    .read_bodies(&mut s.body_poses, &mut s.body_linvel, &mut s.body_angvel)
            }
        }
        read_coordinates(
            &self.model,
            &s.body_poses,
            &s.body_linvel,
            &s.body_angvel,
            &mut s.q,
            &mut s.qdot,
        );
        let total = self.model.total_mass();
        let mut com = Vector3::zeros();
        let mut vel = Vector3::zeros();
        for (i, b) in self.model.bodies.iter().enumerate() {
            com += s.body_poses[i].translation.vector * b.mass;
            vel += s.body_linvel[i] * b.mass;
        }
        s.com = com / total;
        s.com_velocity = vel / total;
        for (m, muscle) in self.model.muscles.iter().enumerate() {
            for (k, p) in muscle.path.iter().enumerate() {
                self.path_world[m][k] = s.body_poses[p.body] * Point3::from(p.pos);
            }
        }
    }

    fn point_velocity(&self, body: usize, point: &Point3<f64>) -> Vector3<f64> {
        let s = &self.state;
        s.body_linvel[body]
            + s.body_angvel[body].cross(&(point.coords - s.body_poses[body].translation.vector))
    }

    /// MTU length (m) and lengthening velocity (m/s) of muscle `m` in the current state.
    fn mtu_length_velocity(&self, m: usize) -> (f64, f64) {
        let path = &self.model.muscles[m].path;
        let pts = &self.path_world[m];
        let (mut length, mut velocity) = (0.0, 0.0);
        for k in 0..pts.len() - 1 {
            let d = pts[k + 1] - pts[k];
            let len = d.norm();
            length += len;
            if path[k].body != path[k + 1].body && len > 1e-12 {
                let dv = self.point_velocity(path[k + 1].body, &pts[k + 1])
                    - self.point_velocity(path[k].body, &pts[k]);
                velocity += dv.dot(&d) / len;
            }
        }
        (length, velocity)
    }

    /// Contact forces of the current state; with `apply`, also adds them to the bodies. With
    /// linearly implicit contacts, `apply` instead registers the step's penetrating pairs, whose
    /// forces the step solves and reports ([`Self::report_implicit_contacts`]).
    fn compute_contacts(&mut self, apply: bool) {
        for g in self.state.contacts.iter_mut() {
            *g = ContactOutput::default();
        }
        self.contact_weights.fill(0.0);
        let deferred = apply
            && self
                .crba
                .as_ref()
                .is_some_and(|crba| crba.contact.is_some());
        if deferred && let Some(crba) = self.crba.as_deref_mut() {
            crba.pair_info.clear();
            if let Some(solver) = crba.contact.as_mut() {
                solver.pairs.clear();
            }
        }
        let v_t = self.model.friction_transition_velocity;
        for (ci, c) in self.model.contacts.iter().enumerate() {
            let pose = self.state.body_poses[c.body];
            let centre = pose * Point3::from(c.pos);
            let (ends, n) = match c.shape {
                Shape::Sphere { .. } => ([centre, centre], 1),
                Shape::Capsule {
                    half_length, axis, ..
                } => {
                    let a = pose.rotation * axis * half_length;
                    ([centre - a, centre + a], 2)
                }
            };
            let radius = c.shape.radius();
            for (e, end) in ends.iter().take(n).enumerate() {
                let data = &self.contact_data[ci];
                let tests: [(Option<Penetration>, Option<&PairProperties>); 2] = [
                    (
                        contact::sphere_ground(&end.coords, radius),
                        Some(&data.ground),
                    ),
                    (
                        self.model
                            .chair
                            .as_ref()
                            .and_then(|ch| contact::sphere_box(&end.coords, radius, ch)),
                        data.chair.as_ref(),
                    ),
                ];
                for (k, (pen, props)) in tests.into_iter().enumerate() {
                    let pair = pair_index(ci, e, k);
                    let (Some(pen), Some(props)) = (pen, props) else {
                        if apply {
                            self.previous_friction[pair] = Vector3::zeros();
                        }
                        continue;
                    };
                    if deferred && let Some(crba) = self.crba.as_deref_mut() {
                        crba.pair_info.push((pair, c.group, k == CHAIR_ENVIRONMENT));
                        if let Some(solver) = crba.contact.as_mut() {
                            solver.pairs.push(implicit_contact::Pair {
                                link: self.world.links[c.body],
                                point: pen.point,
                                normal: pen.normal,
                                depth: pen.depth,
                                radius,
                                props: *props,
                            });
                        }
                        continue;
                    }
                    let point = Point3::from(pen.point);
                    let v = self.point_velocity(c.body, &point);
                    let f = contact::contact_force(props, radius, &pen, &v, v_t);
                    add_to_group(
                        &mut self.state.contacts[c.group],
                        &mut self.contact_weights[c.group],
                        k == CHAIR_ENVIRONMENT,
                        &pen.point,
                        &pen.normal,
                        &f,
                    );
                    if apply {
                        record_friction(
                            &mut self.previous_friction[pair],
                            f - pen.normal * f.dot(&pen.normal),
                            &mut self.friction_reversals,
                        );
                        let arm = pen.point - pose.translation.vector;
                        add_body_force(&mut self.world, &mut self.crba, c.body, &f, &arm.cross(&f));
                    }
                }
            }
        }
        if !deferred {
            self.finish_contact_outputs();
        }
    }

    /// Centres of pressure and moments about them from the accumulated group sums.
    fn finish_contact_outputs(&mut self) {
        for (g, &w) in self.state.contacts.iter_mut().zip(&self.contact_weights) {
            g.cop = if w > 0.0 { g.cop / w } else { Vector3::zeros() };
            g.torque -= g.cop.cross(&g.force);
        }
    }

    /// Reports the forces the linearly implicit contact solve applied this step: contact outputs,
    /// centres of pressure and friction reversals.
    fn report_implicit_contacts(&mut self) {
        let Some(crba) = self.crba.as_deref() else {
            return;
        };
        let Some(solver) = crba.contact.as_ref() else {
            return;
        };
        for ((pair, f), &(slot, group, chair)) in
            solver.pairs.iter().zip(&solver.forces).zip(&crba.pair_info)
        {
            add_to_group(
                &mut self.state.contacts[group],
                &mut self.contact_weights[group],
                chair,
                &pair.point,
                &pair.normal,
                f,
            );
            record_friction(
                &mut self.previous_friction[slot],
                f - pair.normal * f.dot(&pair.normal),
                &mut self.friction_reversals,
            );
        }
        self.finish_contact_outputs();
    }

    /// How many times, over all steps so far, a contact's friction force (above
    /// [`REVERSAL_FORCE_THRESHOLD`]) pointed against its direction of the step before. A few are
    /// physical (a foot that stops sliding); one per step and contact is the period-two chatter of
    /// an explicit friction force too stiff for the time step (docs/physics.md, "Time step and speed").
    pub fn friction_reversals(&self) -> u64 {
        self.friction_reversals
    }

    /// Advances the simulation by one time step.
    pub fn step(&mut self, controller: &mut dyn Controller) -> Result<(), SimError> {
        let dt = self.model.time_step;
        if let Some(p) = self.profile.as_deref_mut() {
            p.last = Some(std::time::Instant::now());
        }
        controller.control(&self.state, &mut self.excitations, &mut self.torques);
        match self.crba.as_deref_mut() {
            Some(crba) => crba.body_forces.fill((Vector3::zeros(), Vector3::zeros())),
            None => {
                for (_, rb) in self.world.bodies.iter_mut() {
                    rb.reset_forces(false);
                    rb.reset_torques(false);
                }
            }
        }
        mark(&mut self.profile, 0);
        self.apply_muscles(dt);
        mark(&mut self.profile, 1);
        self.compute_contacts(true);
        mark(&mut self.profile, 2);
        self.apply_joint_torques();
        mark(&mut self.profile, 3);
        if self.crba.is_some() {
            self.step_crba(dt);
            self.report_implicit_contacts();
            mark(&mut self.profile, 6);
        } else {
            self.world.step_pipeline(&mut self.pipeline);
            mark(&mut self.profile, 8);
        }
        self.steps += 1;
        self.state.time = self.steps as f64 * dt;
        if !self.pipeline.quarantine().is_empty() {
            return Err(SimError::Quarantined {
                time: self.state.time,
            });
        }
        self.read_state();
        let finite = self.check_finite();
        mark(&mut self.profile, 9);
        finite
    }

    /// Our own dynamics for `integration.dynamics: Crba`, when the model's world is a multibody.
    fn build_crba(&self) -> Option<Box<CrbaStep>> {
        if self.model.dynamics != Dynamics::Crba
            || self.world.formulation != crate::model::JointFormulation::Multibody
        {
            return None;
        }
        let multibody = self.world.multibody();
        let n_links = multibody.num_links();
        let (mut mass, mut inertia) = (vec![0.0; n_links], vec![Vector3::zeros(); n_links]);
        for (b, &link) in self.world.links.iter().enumerate() {
            mass[link] = self.model.bodies[b].mass;
            inertia[link] = self.model.bodies[b].inertia;
        }
        let mut tree = TreeDynamics::new(multibody, mass, inertia);
        let ndofs = tree.ndofs();
        let velocity: Vec<f64> = multibody.generalized_velocity().iter().copied().collect();
        tree.update_kinematics(multibody, &velocity);
        let max_pairs = pair_index(self.model.contacts.len(), 0, 0);
        let contact_bodies = {
            let mut bodies: Vec<usize> = self.model.contacts.iter().map(|c| c.body).collect();
            bodies.sort_unstable();
            bodies.dedup();
            bodies.len()
        };
        Some(Box::new(CrbaStep {
            tree,
            contact: (self.model.friction_integration == FrictionIntegration::Implicit)
                .then(|| ImplicitContact::new(max_pairs, contact_bodies, ndofs)),
            pair_info: Vec::with_capacity(max_pairs),
            body_forces: vec![(Vector3::zeros(), Vector3::zeros()); self.model.bodies.len()],
            wrenches: vec![Vector6::zeros(); n_links],
            velocity,
            force: vec![0.0; ndofs],
            bias: vec![0.0; ndofs],
            extra_diagonal: vec![0.0; ndofs],
            displacement: vec![0.0; ndofs],
        }))
    }

    /// One semi-implicit Euler step of our own dynamics: M̃·(v⁺ − v) = dt·(τ − bias − D·v −
    /// K·(q − q₀) − dt·K·v) with M̃ = M + dt·D + dt²·K, the contacts solved into v⁺ when they are
    /// linearly implicit, then q⁺ = q ⊕ dt·v⁺ and forward kinematics on rapier's joint transforms.
    fn step_crba(&mut self, dt: f64) {
        let Some(crba) = self.crba.as_deref_mut() else {
            return;
        };
        let gravity = to_na(self.world.gravity);
        crba.wrenches.fill(Vector6::zeros());
        for (b, (f, t)) in crba.body_forces.iter().enumerate() {
            let link = self.world.links[b];
            crba.wrenches[link] = body_wrench(&crba.tree.link_com(link), f, t);
        }
        let world = &mut self.world;
        let root = world
            .multibody_joints
            .rigid_body_link(world.handles[0])
            .expect("root link")
            .multibody;
        let multibody = world
            .multibody_joints
            .get_multibody_mut(root)
            .expect("multibody");
        dynamics::implicit_joint_terms(
            multibody,
            dt,
            &crba.velocity,
            &mut crba.extra_diagonal,
            &mut crba.force,
        );
        crba.tree.form_mass_matrix(&crba.extra_diagonal);
        mark(&mut self.profile, 4);
        crba.tree
            .bias_forces(&gravity, &crba.wrenches, &mut crba.bias);
        for (f, b) in crba.force.iter_mut().zip(&crba.bias) {
            *f -= b;
        }
        match crba.contact.as_mut() {
            Some(solver) if !solver.pairs.is_empty() => {
                mark(&mut self.profile, 5);
                solver.solve(
                    &mut crba.tree,
                    dt,
                    self.model.friction_transition_velocity,
                    &crba.force,
                    &mut crba.velocity,
                );
            }
            _ => {
                if let Some(solver) = crba.contact.as_mut() {
                    solver.forces.clear();
                }
                crba.tree.factorise_with_body_terms(&[]);
                crba.tree.solve(&mut crba.force);
                for (v, a) in crba.velocity.iter_mut().zip(&crba.force) {
                    *v += dt * a;
                }
                mark(&mut self.profile, 5);
            }
        }
        mark(&mut self.profile, 6);
        multibody
            .generalized_velocity_mut()
            .copy_from_slice(&crba.velocity);
        for (d, v) in crba.displacement.iter_mut().zip(&crba.velocity) {
            *d = dt * v;
        }
        multibody.apply_displacements(&crba.displacement);
        crba.tree.update_kinematics(multibody, &crba.velocity);
        mark(&mut self.profile, 7);
    }

    fn check_finite(&self) -> Result<(), SimError> {
        let s = &self.state;
        let bad = |what: &str| {
            Err(SimError::NonFinite {
                time: s.time,
                what: what.to_string(),
            })
        };
        if !s.q.iter().chain(&s.qdot).all(|v| v.is_finite()) {
            return bad("joint coordinates");
        }
        if let Some(d) = s.qdot.iter().position(|v| v.abs() > MAX_SPEED) {
            return Err(SimError::Diverged {
                time: s.time,
                what: format!(
                    "`{}` moves at {:.3e}, over {MAX_SPEED} rad/s or m/s",
                    self.model.dofs[d].name, s.qdot[d]
                ),
            });
        }
        if let Some(d) = (0..s.q.len()).find(|&d| {
            self.model.dofs[d].kind == DofKind::Translation && s.q[d].abs() > MAX_DISTANCE
        }) {
            return Err(SimError::Diverged {
                time: s.time,
                what: format!(
                    "`{}` is {:.3e} m from the origin, over {MAX_DISTANCE} m",
                    self.model.dofs[d].name, s.q[d]
                ),
            });
        }
        if !s
            .muscles
            .iter()
            .all(|m| m.force.is_finite() && m.fibre_length.is_finite())
        {
            return bad("muscle state");
        }
        Ok(())
    }

    fn apply_muscles(&mut self, dt: f64) {
        let md = &self.model.muscle_dynamics;
        for m in 0..self.model.muscles.len() {
            let (l, v) = self.mtu_length_velocity(m);
            let out = self.muscle_states[m].step(
                &self.muscle_params[m],
                md,
                self.excitations[m],
                l,
                v,
                dt,
            );
            self.state.muscles[m] = out;
            if out.force <= 0.0 {
                continue;
            }
            let path = &self.model.muscles[m].path;
            let pts = &self.path_world[m];
            for k in 0..pts.len() - 1 {
                let (a, b) = (path[k].body, path[k + 1].body);
                if a == b {
                    continue;
                }
                let d = pts[k + 1] - pts[k];
                let len = d.norm();
                if len < 1e-12 {
                    continue;
                }
                let f = d * (out.force / len);
                for (body, point, force) in [(a, pts[k], f), (b, pts[k + 1], -f)] {
                    let arm = point.coords - self.state.body_poses[body].translation.vector;
                    add_body_force(
                        &mut self.world,
                        &mut self.crba,
                        body,
                        &force,
                        &arm.cross(&force),
                    );
                }
            }
        }
    }

    /// Ligament limits, actuators and (for impulse joints) passive springs and dampers, as
    /// generalised torques mapped to joint torque pairs.
    fn apply_joint_torques(&mut self) {
        let model = &self.model;
        let s = &mut self.state;
        let tau = &mut self.joint_tau;
        tau.fill(0.0);
        for (d, dof) in model.dofs.iter().enumerate() {
            s.limit_torques[d] = 0.0;
            if dof.kind != DofKind::Rotation {
                continue;
            }
            if let Some((lo, hi)) = dof.range {
                let excursion = if s.q[d] > hi {
                    s.q[d] - hi
                } else if s.q[d] < lo {
                    s.q[d] - lo
                } else {
                    0.0
                };
                if excursion != 0.0 {
                    let limit = -dof.limit_stiffness
                        * excursion
                        * (1.0 + dof.limit_damping * s.qdot[d] * excursion.signum()).max(0.0);
                    s.limit_torques[d] = limit;
                    tau[d] += limit;
                }
            }
        }
        for (a, act) in model.actuators.iter().enumerate() {
            let t = self.torques[a].clamp(-act.max_torque, act.max_torque);
            s.actuator_torques[a] = t;
            tau[act.dof] += t;
        }
        let explicit_passive = self.world.formulation == crate::model::JointFormulation::Impulse;
        for (p, pj) in model.passive_joints.iter().enumerate() {
            let qdot = s.qdot[pj.dof];
            let t = pj.torque(s.q[pj.dof], qdot);
            s.passive_torques[p] = t;
            if explicit_passive {
                tau[pj.dof] += t;
            } else if pj.damping_decreasing.is_some() {
                self.world.set_passive_damping(model, pj.dof, qdot);
            }
        }
        if explicit_passive {
            for (d, dof) in model.dofs.iter().enumerate() {
                if is_joint_rotation(model, d) {
                    tau[d] -= dof.damping * s.qdot[d];
                }
            }
        }
        for (j, joint) in model.joints.iter().enumerate() {
            if joint.dofs.iter().all(|&d| tau[d] == 0.0) {
                continue;
            }
            let parent_pose = joint
                .parent
                .map_or(Isometry3::identity(), |p| s.body_poses[p]);
            let t = joint_torque(model, j, &parent_pose, &s.q, tau);
            let zero = Vector3::zeros();
            add_body_force(&mut self.world, &mut self.crba, joint.child, &zero, &t);
            if let Some(parent) = joint.parent {
                add_body_force(&mut self.world, &mut self.crba, parent, &zero, &-t);
            }
        }
    }
}

/// Vertical force (N) the contacts carry with the body static at coordinates `q`.
pub fn static_support_force(model: &Arc<Model>, q: &[f64]) -> f64 {
    let mut sim = Simulation::at_pose(model.clone(), q);
    sim.compute_contacts(false);
    sim.state.contacts.iter().map(|c| c.force.y).sum()
}

/// SCONE's `initial_load`: bisection on one translational DoF so that the static contact forces
/// carry `load` × body weight. Returns the DoF value (m).
pub fn settle_height(
    model: &Arc<Model>,
    q: &[f64],
    dof: usize,
    search: (f64, f64),
    load: f64,
) -> f64 {
    let target = load * model.weight();
    let mut qq = q.to_vec();
    let (mut lo, mut hi) = (q[dof] + search.0, q[dof] + search.1);
    for _ in 0..60 {
        let mid = 0.5 * (lo + hi);
        qq[dof] = mid;
        if static_support_force(model, &qq) > target {
            lo = mid;
        } else {
            hi = mid;
        }
    }
    0.5 * (lo + hi)
}
