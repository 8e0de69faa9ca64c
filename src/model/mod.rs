//! The musculoskeletal model: validated, index-resolved, SI-only data, and its kinematics.
//!
//! [`load`] reads RON model files ([`spec`]) and turns them into a [`Model`]; [`kinematics`]
//! computes body poses, muscle–tendon lengths and moment arms from DoF values without any physics
//! engine, so that `inspect`, validation and cross-checks share one definition of the geometry.

pub mod kinematics;
pub mod load;
pub mod spec;

use rapier3d_f64::na::Vector3;
pub use spec::{Dynamics, FibreSolver, FrictionIntegration, JointFormulation};

/// A rigid body with its frame at its centre of mass.
#[derive(Debug, Clone)]
pub struct Body {
    /// Body name.
    pub name: String,
    /// Mass in kg.
    pub mass: f64,
    /// Principal moments of inertia about the COM in kg·m².
    pub inertia: Vector3<f64>,
}

/// How a joint is realised: inferred from its DoFs.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum JointKind {
    /// Six DoFs (three translations, then three rotations) between ground and the root body.
    Free,
    /// Three rotations about a fixed point.
    Spherical,
    /// One rotation.
    Revolute,
}

/// A joint; `joints` in a [`Model`] are ordered parents first.
#[derive(Debug, Clone)]
pub struct Joint {
    /// Joint name.
    pub name: String,
    /// Parent body index, `None` for ground.
    pub parent: Option<usize>,
    /// Child body index.
    pub child: usize,
    /// Joint centre in the parent COM frame (m).
    pub pos_in_parent: Vector3<f64>,
    /// Joint centre in the child COM frame (m).
    pub pos_in_child: Vector3<f64>,
    /// Joint type.
    pub kind: JointKind,
    /// Indices of this joint's DoFs in [`Model::dofs`], in composition order.
    pub dofs: Vec<usize>,
}

pub use spec::DofKind;

/// One generalised coordinate.
#[derive(Debug, Clone)]
pub struct Dof {
    /// DoF name (OpenSim style).
    pub name: String,
    /// Owning joint index.
    pub joint: usize,
    /// Rotation (rad) or translation (m).
    pub kind: DofKind,
    /// Unit axis in the parent joint frame.
    pub axis: Vector3<f64>,
    /// Range (rad or m) beyond which the ligament torque acts.
    pub range: Option<(f64, f64)>,
    /// Ligament stiffness in Nm/rad.
    pub limit_stiffness: f64,
    /// Ligament damping factor in s/rad.
    pub limit_damping: f64,
    /// Passive viscous damping in Nm·s/rad.
    pub damping: f64,
    /// Initial value (rad or m).
    pub initial: f64,
}

/// A muscle path point: body index and position in its COM frame (m).
#[derive(Debug, Clone, Copy)]
pub struct PathPoint {
    /// Body index.
    pub body: usize,
    /// Position in the body COM frame (m).
    pub pos: Vector3<f64>,
}

/// A Hill-type muscle–tendon unit.
#[derive(Debug, Clone)]
pub struct Muscle {
    /// Muscle name.
    pub name: String,
    /// Maximum isometric force in N.
    pub max_isometric_force: f64,
    /// Optimal fibre length in m.
    pub optimal_fibre_length: f64,
    /// Tendon slack length in m.
    pub tendon_slack_length: f64,
    /// Pennation angle at optimal fibre length in rad.
    pub pennation_angle: f64,
    /// Path points, origin first.
    pub path: Vec<PathPoint>,
    /// Use the rigid-tendon form (short tendon compared with l_opt).
    pub rigid_tendon: bool,
}

/// Contact geometry shape.
#[derive(Debug, Clone, Copy)]
pub enum Shape {
    /// Sphere with radius (m).
    Sphere {
        /// Radius in m.
        radius: f64,
    },
    /// Capsule with radius (m), segment half-length (m) and unit axis (body frame).
    Capsule {
        /// Radius in m.
        radius: f64,
        /// Half of the central segment's length in m.
        half_length: f64,
        /// Unit segment axis in the body frame.
        axis: Vector3<f64>,
    },
}

impl Shape {
    /// Radius of the swept sphere in m.
    pub fn radius(&self) -> f64 {
        match *self {
            Shape::Sphere { radius } | Shape::Capsule { radius, .. } => radius,
        }
    }
}

/// Contact geometry on a body.
#[derive(Debug, Clone)]
pub struct Contact {
    /// Contact name.
    pub name: String,
    /// Body index.
    pub body: usize,
    /// Shape.
    pub shape: Shape,
    /// Centre in the body COM frame (m).
    pub pos: Vector3<f64>,
    /// Material index.
    pub material: usize,
    /// Output group index into [`Model::contact_groups`].
    pub group: usize,
}

/// Hunt–Crossley material.
#[derive(Debug, Clone)]
pub struct Material {
    /// Material name.
    pub name: String,
    /// Elastic stiffness E in N/m².
    pub stiffness: f64,
    /// Dissipation in s/m.
    pub dissipation: f64,
    /// Static friction coefficient.
    pub static_friction: f64,
    /// Dynamic friction coefficient.
    pub dynamic_friction: f64,
    /// Viscous friction coefficient in s/m.
    pub viscous_friction: f64,
}

/// Axis-aligned chair seat box.
#[derive(Debug, Clone)]
pub struct Chair {
    /// Centre in world coordinates (m).
    pub centre: Vector3<f64>,
    /// Half extents (m).
    pub half_extents: Vector3<f64>,
    /// Material index.
    pub material: usize,
}

/// A torque actuator on one DoF.
#[derive(Debug, Clone)]
pub struct Actuator {
    /// DoF index.
    pub dof: usize,
    /// Torque limit in Nm.
    pub max_torque: f64,
}

/// A passive rotational spring–damper, SI units: τ = −k·(q − q0) − c(q̇)·q̇.
#[derive(Debug, Clone)]
pub struct PassiveJoint {
    /// DoF index.
    pub dof: usize,
    /// Stiffness in Nm/rad.
    pub stiffness: f64,
    /// Damping in Nm·s/rad: both ways, or while the angle increases where `damping_decreasing`
    /// is set.
    pub damping: f64,
    /// Damping in Nm·s/rad while the angle decreases (knee flexion); `None`: `damping` both ways.
    pub damping_decreasing: Option<f64>,
    /// Rest angle in rad.
    pub rest_angle: f64,
}

impl PassiveJoint {
    /// The damping (Nm·s/rad) acting at angular velocity `qdot` (rad/s).
    pub fn damping_at(&self, qdot: f64) -> f64 {
        match self.damping_decreasing {
            Some(c) if qdot < 0.0 => c,
            _ => self.damping,
        }
    }

    /// The joint's torque (Nm) at angle `q` (rad) and angular velocity `qdot` (rad/s).
    pub fn torque(&self, q: f64, qdot: f64) -> f64 {
        -self.stiffness * (q - self.rest_angle) - self.damping_at(qdot) * qdot
    }
}

/// Muscle model constants (see [`spec::MuscleDynamicsSpec`]).
pub type MuscleDynamics = spec::MuscleDynamicsSpec;

/// A validated model ready to simulate. All units SI, angles in rad.
#[derive(Debug, Clone)]
pub struct Model {
    /// Model name.
    pub name: String,
    /// Gravity magnitude in m/s² along −y.
    pub gravity: f64,
    /// Bodies.
    pub bodies: Vec<Body>,
    /// Joints, parents before children; `joints[0]` is the free root joint.
    pub joints: Vec<Joint>,
    /// DoFs in joint order.
    pub dofs: Vec<Dof>,
    /// Muscles.
    pub muscles: Vec<Muscle>,
    /// Contact geometry.
    pub contacts: Vec<Contact>,
    /// Names of the contact force outputs (`foot_r`, `foot_l`, `seat`).
    pub contact_groups: Vec<String>,
    /// Contact materials.
    pub materials: Vec<Material>,
    /// Ground material index.
    pub ground_material: usize,
    /// Chair seat, if any.
    pub chair: Option<Chair>,
    /// Friction transition velocity in m/s.
    pub friction_transition_velocity: f64,
    /// Torque actuators.
    pub actuators: Vec<Actuator>,
    /// Passive spring–dampers.
    pub passive_joints: Vec<PassiveJoint>,
    /// Muscle constants.
    pub muscle_dynamics: MuscleDynamics,
    /// Time step in s.
    pub time_step: f64,
    /// Solver substeps per step.
    pub substeps: usize,
    /// Joint formulation in rapier.
    pub joint_formulation: JointFormulation,
    /// Friction integration (implicit needs the Crba dynamics).
    pub friction_integration: FrictionIntegration,
    /// Who computes the skeleton's dynamics.
    pub dynamics: Dynamics,
    /// How elastic-tendon fibre lengths are solved.
    pub fibre_solver: FibreSolver,
    /// Settling: DoF index, search interval (m) and load fraction.
    pub settle: Option<(usize, (f64, f64), f64)>,
}

impl Model {
    /// Total mass in kg.
    pub fn total_mass(&self) -> f64 {
        self.bodies.iter().map(|b| b.mass).sum()
    }

    /// Body weight in N.
    pub fn weight(&self) -> f64 {
        self.total_mass() * self.gravity
    }

    /// Index of the DoF with this name.
    pub fn dof_index(&self, name: &str) -> Option<usize> {
        self.dofs.iter().position(|d| d.name == name)
    }

    /// Index of the muscle with this name.
    pub fn muscle_index(&self, name: &str) -> Option<usize> {
        self.muscles.iter().position(|m| m.name == name)
    }

    /// Index of the body with this name.
    pub fn body_index(&self, name: &str) -> Option<usize> {
        self.bodies.iter().position(|b| b.name == name)
    }

    /// Index of the contact group with this name (into [`Model::contact_groups`]).
    pub fn contact_group_index(&self, name: &str) -> Option<usize> {
        self.contact_groups.iter().position(|g| g == name)
    }

    /// Initial DoF values (rad or m).
    pub fn initial_coordinates(&self) -> Vec<f64> {
        self.dofs.iter().map(|d| d.initial).collect()
    }

    /// DoFs whose joints lie on the path between two bodies (the DoFs a muscle crosses).
    pub fn dofs_between(&self, a: usize, b: usize) -> Vec<usize> {
        let chain = |mut body: usize| {
            let mut joints = Vec::new();
            while let Some(j) = self.joints.iter().position(|j| j.child == body) {
                joints.push(j);
                match self.joints[j].parent {
                    Some(p) => body = p,
                    None => break,
                }
            }
            joints
        };
        let (ca, cb) = (chain(a), chain(b));
        let mut joints: Vec<usize> = ca
            .iter()
            .filter(|j| !cb.contains(j))
            .chain(cb.iter().filter(|j| !ca.contains(j)))
            .copied()
            .collect();
        joints.sort_unstable();
        joints
            .iter()
            .flat_map(|&j| self.joints[j].dofs.iter().copied())
            .collect()
    }

    /// DoFs crossed by a muscle (between its first and last path bodies, through all path bodies).
    pub fn muscle_dofs(&self, muscle: usize) -> Vec<usize> {
        let path = &self.muscles[muscle].path;
        let mut dofs = Vec::new();
        for pair in path.windows(2) {
            for d in self.dofs_between(pair[0].body, pair[1].body) {
                if !dofs.contains(&d) {
                    dofs.push(d);
                }
            }
        }
        dofs.sort_unstable();
        dofs
    }
}
