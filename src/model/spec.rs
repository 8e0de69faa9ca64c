//! The model file format: plain serde data exactly as written in `scenarios/models/*.ron`.
//!
//! Units at this boundary follow the model specification: lengths in m, masses in kg, inertias in
//! kg·m², forces in N, DoF ranges in degrees (rotations) or m (translations), initial pose values in
//! rad or m. [`crate::model::Model`] is the validated, SI-only form the simulation uses.

use serde::{Deserialize, Serialize};
use std::collections::BTreeMap;

/// A map of numbers by name that refuses a name given twice (a plain map keeps the last one
/// silently).
fn unique_keys<'de, D>(deserializer: D) -> Result<BTreeMap<String, f64>, D::Error>
where
    D: serde::Deserializer<'de>,
{
    struct UniqueKeys;
    impl<'de> serde::de::Visitor<'de> for UniqueKeys {
        type Value = BTreeMap<String, f64>;
        fn expecting(&self, f: &mut std::fmt::Formatter) -> std::fmt::Result {
            f.write_str("a map of numbers by name, each name once")
        }
        fn visit_map<A: serde::de::MapAccess<'de>>(
            self,
            mut map: A,
        ) -> Result<Self::Value, A::Error> {
            let mut out = BTreeMap::new();
            while let Some((key, value)) = map.next_entry::<String, f64>()? {
                if out.contains_key(&key) {
                    return Err(serde::de::Error::custom(format!("`{key}` is given twice")));
                }
                out.insert(key, value);
            }
            Ok(out)
        }
    }
    deserializer.deserialize_map(UniqueKeys)
}

/// A model file holds either a complete model or a patch that names a base model and lists what
/// differs (used for the prosthesis model, so that it stays data, not code).
#[derive(Debug, Clone, Serialize, Deserialize)]
pub enum ModelFile {
    /// A complete model.
    Model(ModelSpec),
    /// Changes to the model in another file.
    ModelPatch(ModelPatch),
}

/// A complete musculoskeletal model with its environment.
#[derive(Debug, Clone, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ModelSpec {
    /// Model name, used in outputs.
    pub name: String,
    /// Gravitational acceleration magnitude in m/s², acting along −y.
    #[serde(default = "default_gravity")]
    pub gravity: f64,
    /// Rigid bodies, each with its frame at its centre of mass.
    pub bodies: Vec<BodySpec>,
    /// Joints forming a tree rooted at `ground`.
    pub joints: Vec<JointSpec>,
    /// Hill-type muscle–tendon units.
    #[serde(default)]
    pub muscles: Vec<MuscleSpec>,
    /// Contact geometry attached to bodies.
    #[serde(default)]
    pub contacts: Vec<ContactSpec>,
    /// Contact materials referenced by contact geometry and the environment.
    #[serde(default)]
    pub materials: Vec<MaterialSpec>,
    /// Ground and chair.
    pub environment: EnvironmentSpec,
    /// Initial generalised coordinates by DoF name (rad or m); unlisted DoFs start at 0.
    #[serde(default, deserialize_with = "unique_keys")]
    pub initial_pose: BTreeMap<String, f64>,
    /// Controlled torque actuators, one per DoF.
    #[serde(default)]
    pub actuators: Vec<ActuatorSpec>,
    /// Passive spring–dampers (prosthetic joints).
    #[serde(default)]
    pub passive_joints: Vec<PassiveJointSpec>,
    /// Muscle model constants shared by all muscles.
    #[serde(default)]
    pub muscle_dynamics: MuscleDynamicsSpec,
    /// Default ligament (joint-limit) properties.
    #[serde(default)]
    pub ligaments: LigamentSpec,
    /// Time step and solver settings.
    #[serde(default)]
    pub integration: IntegrationSpec,
    /// How the seated initial state is settled onto its supports.
    #[serde(default)]
    pub settle: SettleSpec,
}

fn default_gravity() -> f64 {
    9.81
}

/// A rigid body; its frame origin is its centre of mass and its axes are principal axes.
#[derive(Debug, Clone, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct BodySpec {
    /// Unique body name (`ground` is reserved for the world).
    pub name: String,
    /// Mass in kg.
    pub mass: f64,
    /// Principal moments of inertia (Ixx, Iyy, Izz) about the COM in kg·m².
    pub inertia: [f64; 3],
    /// Also create the left-side twin (`_r` → `_l`).
    #[serde(default)]
    pub mirror: bool,
}

/// A joint between a parent and a child body.
#[derive(Debug, Clone, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct JointSpec {
    /// Unique joint name.
    pub name: String,
    /// Parent body name, or `ground` for the free root joint.
    pub parent: String,
    /// Child body name.
    pub child: String,
    /// Joint centre in the parent's COM frame (m); ignored for the root.
    #[serde(default)]
    pub pos_in_parent: [f64; 3],
    /// Joint centre in the child's COM frame (m); ignored for the root.
    #[serde(default)]
    pub pos_in_child: [f64; 3],
    /// The joint's degrees of freedom in composition order.
    pub dofs: Vec<DofSpec>,
    /// Also create the left-side twin.
    #[serde(default)]
    pub mirror: bool,
}

/// Whether a DoF rotates about or translates along its axis.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, Default)]
pub enum DofKind {
    /// Rotation about the axis (rad inside, degrees for ranges in files).
    #[default]
    Rotation,
    /// Translation along the axis (m).
    Translation,
}

/// One degree of freedom of a joint.
#[derive(Debug, Clone, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct DofSpec {
    /// Unique DoF name, as in OpenSim (`hip_flexion_r`).
    pub name: String,
    /// Rotation or translation.
    #[serde(default)]
    pub kind: DofKind,
    /// Axis in the parent joint frame (aligned with the parent COM frame).
    pub axis: [f64; 3],
    /// Range (min, max): degrees for rotations, m for translations; beyond it ligaments act.
    #[serde(default)]
    pub range: Option<(f64, f64)>,
    /// Ligament stiffness beyond the range in Nm/rad; defaults to `ligaments.stiffness`.
    #[serde(default)]
    pub limit_stiffness: Option<f64>,
    /// Ligament damping factor d in s/rad; defaults to `ligaments.damping`.
    #[serde(default)]
    pub limit_damping: Option<f64>,
    /// Passive viscous damping in Nm·s/rad (lumbar and thorax: 20).
    #[serde(default)]
    pub damping: f64,
}

/// A path point: body name and position in that body's COM frame (m).
#[derive(Debug, Clone, Serialize, Deserialize, PartialEq)]
pub struct PathPoint(pub String, pub [f64; 3]);

/// A Hill-type muscle–tendon unit.
#[derive(Debug, Clone, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct MuscleSpec {
    /// Unique muscle name (`vasti_r`).
    pub name: String,
    /// Maximum isometric force in N.
    pub max_isometric_force: f64,
    /// Optimal fibre length in m.
    pub optimal_fibre_length: f64,
    /// Tendon slack length in m.
    pub tendon_slack_length: f64,
    /// Pennation angle at optimal fibre length in rad.
    #[serde(default)]
    pub pennation_angle: f64,
    /// Path points from origin to insertion.
    pub path: Vec<PathPoint>,
    /// Also create the left-side twin.
    #[serde(default)]
    pub mirror: bool,
}

/// Shape of a contact geometry attached to a body.
#[derive(Debug, Clone, Serialize, Deserialize, PartialEq)]
pub enum ShapeSpec {
    /// Sphere of the given radius (m).
    Sphere {
        /// Radius in m.
        radius: f64,
    },
    /// Capsule: a segment of the given length (m) along `axis` (body frame), swept by `radius`.
    Capsule {
        /// Radius in m.
        radius: f64,
        /// Length of the central segment in m.
        length: f64,
        /// Segment direction in the body frame.
        axis: [f64; 3],
    },
}

/// Contact geometry on a body, tested against the ground and the chair.
#[derive(Debug, Clone, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ContactSpec {
    /// Unique contact name (`heel_r`).
    pub name: String,
    /// Body carrying the geometry.
    pub body: String,
    /// Geometry shape.
    pub shape: ShapeSpec,
    /// Centre in the body's COM frame (m).
    pub pos: [f64; 3],
    /// Material name.
    pub material: String,
    /// Which force output this contact contributes to (`foot_r`, `foot_l`, `seat`).
    pub group: String,
    /// Also create the left-side twin.
    #[serde(default)]
    pub mirror: bool,
}

/// Hunt–Crossley contact material; pair values combine as k = k1k2/(k1+k2), c = (c1+c2)/2,
/// μ = √(μ1μ2).
#[derive(Debug, Clone, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct MaterialSpec {
    /// Unique material name.
    pub name: String,
    /// Hunt–Crossley elastic stiffness E in N/m² (OpenSim form, k_HC = 4/3·√r·E).
    pub stiffness: f64,
    /// Hunt–Crossley dissipation c in s/m.
    pub dissipation: f64,
    /// Static friction coefficient μ_s.
    pub static_friction: f64,
    /// Dynamic friction coefficient μ_d.
    pub dynamic_friction: f64,
    /// Viscous friction coefficient μ_v in s/m.
    #[serde(default)]
    pub viscous_friction: f64,
}

/// The world the model sits in.
#[derive(Debug, Clone, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct EnvironmentSpec {
    /// Ground plane material; the plane is y = 0.
    pub ground_material: String,
    /// The chair seat, if any.
    #[serde(default)]
    pub chair: Option<ChairSpec>,
    /// Hollars friction transition velocity v_t in m/s.
    #[serde(default = "default_transition_velocity")]
    pub friction_transition_velocity: f64,
}

fn default_transition_velocity() -> f64 {
    0.1
}

/// An axis-aligned box seat.
#[derive(Debug, Clone, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ChairSpec {
    /// Box centre in world coordinates (m).
    pub centre: [f64; 3],
    /// Full box size (x, y, z) in m.
    pub size: [f64; 3],
    /// Material name.
    pub material: String,
}

/// A controlled torque actuator on one DoF.
#[derive(Debug, Clone, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ActuatorSpec {
    /// DoF the torque acts on.
    pub dof: String,
    /// Magnitude limit on the commanded torque in Nm.
    pub max_torque: f64,
}

/// A passive spring–damper τ = −k·(q − q0) − c·q̇ on one rotational DoF (prosthetic joints), c
/// optionally different while the angle decreases (a hydraulic knee's flexion resistance).
/// Values are per degree, as prosthetists and the thesis quote them.
#[derive(Debug, Clone, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct PassiveJointSpec {
    /// DoF name.
    pub dof: String,
    /// Stiffness k in Nm/deg.
    pub stiffness_nm_per_deg: f64,
    /// Damping c in Nm·s/deg: both ways, or only while the angle increases where
    /// `damping_decreasing_nms_per_deg` is given.
    pub damping_nms_per_deg: f64,
    /// Damping in Nm·s/deg while the angle decreases (q̇ < 0): a hydraulic knee's separate flexion
    /// resistance (knee flexion is negative in the model; at the ankle, plantarflexion). Absent,
    /// `damping_nms_per_deg` acts both ways; left out of a written model then, so that older
    /// models keep their text.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub damping_decreasing_nms_per_deg: Option<f64>,
    /// Rest angle q0 in degrees.
    #[serde(default)]
    pub rest_angle_deg: f64,
}

/// Constants of the Hill-type muscle model (methods §1).
#[derive(Debug, Clone, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct MuscleDynamicsSpec {
    /// Maximum contraction velocity in optimal fibre lengths per second.
    pub max_contraction_velocity: f64,
    /// Fibre damping β (normalised force per normalised velocity).
    pub fibre_damping: f64,
    /// Activation rate constant in 1/s.
    pub activation_rate: f64,
    /// Deactivation rate constant in 1/s.
    pub deactivation_rate: f64,
    /// Lower excitation clamp.
    pub min_excitation: f64,
    /// Activation at t = 0, used for the initial static equilibrium.
    pub initial_activation: f64,
    /// Muscles whose tendon slack length is below this multiple of l_opt use a rigid tendon.
    pub rigid_tendon_below_ratio: f64,
    /// Body tissue density in kg/m³ (for muscle mass in the metabolic model).
    pub tissue_density: f64,
    /// Specific tension in Pa (for muscle mass in the metabolic model).
    pub specific_tension: f64,
}

impl Default for MuscleDynamicsSpec {
    fn default() -> Self {
        Self {
            max_contraction_velocity: 10.0,
            fibre_damping: 0.1,
            activation_rate: 100.0,
            deactivation_rate: 25.0,
            min_excitation: 0.01,
            initial_activation: 0.05,
            rigid_tendon_below_ratio: 0.0,
            tissue_density: 1059.7,
            specific_tension: 0.25e6,
        }
    }
}

/// Default ligament limit torque τ = −k·θ·(1 + d·ω).
#[derive(Debug, Clone, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct LigamentSpec {
    /// Stiffness k in Nm/rad.
    pub stiffness: f64,
    /// Damping factor d in s/rad.
    pub damping: f64,
}

impl Default for LigamentSpec {
    fn default() -> Self {
        Self {
            stiffness: 500.0,
            damping: 0.0,
        }
    }
}

/// How joints are formulated in rapier.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, Default)]
pub enum JointFormulation {
    /// Reduced coordinates (`MultibodyJointSet`): no drift, implicit passive springs.
    #[default]
    Multibody,
    /// Maximal coordinates with impulse constraints (`ImpulseJointSet`).
    Impulse,
}

/// How the contacts' friction force enters a time step.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
pub enum FrictionIntegration {
    /// The Hunt–Crossley and Hollars forces of the step's start velocity (methods §2 as written).
    /// Needs a short step: a loaded foot's friction chatters above about 0.25 ms.
    Explicit,
    /// Linearly implicit: every penetrating pair's normal damping and friction (as a damper of
    /// its secant slope) act on the end-of-step velocity, all pairs solved together in
    /// the same step through their effective inverse mass J·M̃⁻¹·Jᵀ. Needs `dynamics: Crba`.
    Implicit,
}

/// Who computes the skeleton's dynamics each step.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
pub enum Dynamics {
    /// rapier's own `PhysicsPipeline::step` (dense mass matrix, LU, its integrator): the reference.
    Rapier,
    /// Our step on rapier's multibody data: Composite-Rigid-Body mass matrix with the implicit
    /// damping and spring diagonal, tree-sparse LᵀDL, Newton–Euler bias forces, semi-implicit
    /// Euler. Needs `joints: Multibody`.
    Crba,
}

/// How the fibre length of an elastic-tendon muscle is found each step (backward Euler on the
/// fibre–tendon force balance).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
pub enum FibreSolver {
    /// A bracketed Illinois search to 1e-9 of l_opt (about ten residual evaluations).
    Bracketed,
    /// Newton's method from the fibre length extrapolated with the last step's fibre velocity, with
    /// the analytic derivative and a fall-back to the bracketed search where it ends far from
    /// equilibrium; at most `iterations` steps, fewer once the force balance is within 1e-9 of
    /// F_max (3 match the bracketed search to within the time step's own error).
    Newton {
        /// Most iterations per step, 1–10.
        iterations: usize,
    },
}

/// Time stepping. Unset fields take the fast step: 1 ms, our own dynamics, linearly implicit
/// contacts, Newton fibre lengths with 3 iterations.
#[derive(Debug, Clone, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct IntegrationSpec {
    /// Time step in s.
    pub time_step: f64,
    /// rapier solver substeps per step.
    pub substeps: usize,
    /// Joint formulation.
    pub joints: JointFormulation,
    /// Friction integration.
    pub friction: FrictionIntegration,
    /// Skeleton dynamics.
    pub dynamics: Dynamics,
    /// Fibre-length solver.
    pub fibre: FibreSolver,
}

impl Default for IntegrationSpec {
    fn default() -> Self {
        Self {
            time_step: 0.001,
            substeps: 1,
            joints: JointFormulation::Multibody,
            friction: FrictionIntegration::Implicit,
            dynamics: Dynamics::Crba,
            fibre: FibreSolver::Newton { iterations: 3 },
        }
    }
}

/// Settling of the initial pose: bisection on one translational DoF (SCONE `initial_load`) so that
/// the supports carry `load_fraction` of body weight, then a passive hold to let contacts settle.
#[derive(Debug, Clone, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct SettleSpec {
    /// DoF adjusted by the bisection (normally `pelvis_ty`); empty disables settling.
    pub dof: String,
    /// Search interval for that DoF relative to its initial value, in m.
    pub search: (f64, f64),
    /// Fraction of body weight the static contact forces must carry.
    pub load_fraction: f64,
}

impl Default for SettleSpec {
    fn default() -> Self {
        Self {
            dof: "pelvis_ty".into(),
            search: (-0.2, 0.2),
            load_fraction: 1.0,
        }
    }
}

/// Changes applied to a base model file.
#[derive(Debug, Clone, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ModelPatch {
    /// Path of the base model file, relative to this file.
    pub base: String,
    /// Name of the resulting model.
    pub name: String,
    /// Body property changes.
    #[serde(default)]
    pub bodies: Vec<BodyUpdate>,
    /// Muscles to remove.
    #[serde(default)]
    pub remove_muscles: Vec<String>,
    /// Muscle property changes.
    #[serde(default)]
    pub muscles: Vec<MuscleUpdate>,
    /// Muscles to add.
    #[serde(default)]
    pub add_muscles: Vec<MuscleSpec>,
    /// Contacts to remove.
    #[serde(default)]
    pub remove_contacts: Vec<String>,
    /// Contacts to add.
    #[serde(default)]
    pub add_contacts: Vec<ContactSpec>,
    /// Materials to add.
    #[serde(default)]
    pub add_materials: Vec<MaterialSpec>,
    /// Passive joints to add.
    #[serde(default)]
    pub add_passive_joints: Vec<PassiveJointSpec>,
    /// Torque actuators to add.
    #[serde(default)]
    pub add_actuators: Vec<ActuatorSpec>,
    /// Initial pose values to override.
    #[serde(default, deserialize_with = "unique_keys")]
    pub initial_pose: BTreeMap<String, f64>,
    /// Integration settings to override (a time-step check of a result without copying models).
    #[serde(default)]
    pub integration: IntegrationUpdate,
    /// New Hollars friction transition velocity v_t in m/s (`environment`'s setting): a contact
    /// under steady shear creeps at a speed proportional to v_t.
    #[serde(default)]
    pub friction_transition_velocity: Option<f64>,
}

/// Changed integration settings; unset fields keep the base value.
#[derive(Debug, Clone, Default, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct IntegrationUpdate {
    /// New time step in s.
    #[serde(default)]
    pub time_step: Option<f64>,
    /// New rapier solver substeps per step.
    #[serde(default)]
    pub substeps: Option<usize>,
    /// New joint formulation.
    #[serde(default)]
    pub joints: Option<JointFormulation>,
    /// New friction integration.
    #[serde(default)]
    pub friction: Option<FrictionIntegration>,
    /// New skeleton dynamics.
    #[serde(default)]
    pub dynamics: Option<Dynamics>,
    /// New fibre-length solver.
    #[serde(default)]
    pub fibre: Option<FibreSolver>,
}

/// Changed properties of one body; unset fields keep the base value.
#[derive(Debug, Clone, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct BodyUpdate {
    /// Body name.
    pub name: String,
    /// New mass in kg.
    #[serde(default)]
    pub mass: Option<f64>,
    /// New principal inertia in kg·m².
    #[serde(default)]
    pub inertia: Option<[f64; 3]>,
}

/// Changed properties of one muscle; unset fields keep the base value.
#[derive(Debug, Clone, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct MuscleUpdate {
    /// Muscle name.
    pub name: String,
    /// New F_max in N.
    #[serde(default)]
    pub max_isometric_force: Option<f64>,
    /// New l_opt in m.
    #[serde(default)]
    pub optimal_fibre_length: Option<f64>,
    /// New tendon slack length in m.
    #[serde(default)]
    pub tendon_slack_length: Option<f64>,
    /// New pennation angle in rad.
    #[serde(default)]
    pub pennation_angle: Option<f64>,
    /// New path.
    #[serde(default)]
    pub path: Option<Vec<PathPoint>>,
}
