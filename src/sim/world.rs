//! The rapier world built from a [`Model`]: bodies, joints (multibody or impulse), and the
//! read-out of body poses and velocities. Everything here is plain, cloneable data, so a template
//! world can be cloned per evaluation.

use crate::model::kinematics::{body_poses, joint_rotation};
use crate::model::{DofKind, JointFormulation, JointKind, Model};
use rapier3d_f64::math::{Pose, Rotation, Vector};
use rapier3d_f64::na::{Isometry3, Quaternion, Translation3, UnitQuaternion, Vector3};
use rapier3d_f64::prelude::*;

/// All rapier state sets, cloneable as one value.
#[derive(Clone)]
pub struct World {
    /// Solver settings (time step, substeps).
    pub params: IntegrationParameters,
    /// Island bookkeeping.
    pub islands: IslandManager,
    /// Broad phase (unused: no colliders).
    pub broad_phase: BroadPhaseBvh,
    /// Narrow phase (unused: no colliders).
    pub narrow_phase: NarrowPhase,
    /// Rigid bodies, one per model body.
    pub bodies: RigidBodySet,
    /// Colliders (none: contacts are computed by hand).
    pub colliders: ColliderSet,
    /// Impulse joints (impulse formulation).
    pub impulse_joints: ImpulseJointSet,
    /// Multibody joints (multibody formulation).
    pub multibody_joints: MultibodyJointSet,
    /// Soft bodies (none).
    pub soft_bodies: SoftBodySet,
    /// Continuous collision detection (unused).
    pub ccd: CCDSolver,
    /// Gravity vector in m/s².
    pub gravity: Vector,
    /// rapier handle of each model body.
    pub handles: Vec<RigidBodyHandle>,
    /// Multibody link id of each model body (multibody formulation).
    pub links: Vec<usize>,
    /// Which formulation this world uses.
    pub formulation: JointFormulation,
}

/// Converts a nalgebra vector to rapier's glam vector.
pub fn to_glam(v: &Vector3<f64>) -> Vector {
    Vector::new(v.x, v.y, v.z)
}

/// Converts a rapier glam vector to nalgebra.
pub fn to_na(v: Vector) -> Vector3<f64> {
    Vector3::new(v.x, v.y, v.z)
}

/// A rapier pose as a nalgebra isometry.
pub fn pose_to_na(p: &Pose) -> Isometry3<f64> {
    let r = p.rotation;
    Isometry3::from_parts(
        Translation3::new(p.translation.x, p.translation.y, p.translation.z),
        UnitQuaternion::new_unchecked(Quaternion::new(r.w, r.x, r.y, r.z)),
    )
}

fn pose_to_glam(p: &Isometry3<f64>) -> Pose {
    let q = p.rotation.quaternion();
    Pose::from_parts(
        to_glam(&p.translation.vector),
        Rotation::from_xyzw(q.i, q.j, q.k, q.w),
    )
}

impl World {
    /// Builds the world for `model` at coordinates `q` (rad, m) with zero velocity.
    pub fn new(model: &Model, q: &[f64]) -> Self {
        let params = IntegrationParameters {
            dt: model.time_step,
            num_solver_iterations: model.substeps,
            ..Default::default()
        };
        let mut world = World {
            params,
            islands: IslandManager::new(),
            broad_phase: BroadPhaseBvh::new(),
            narrow_phase: NarrowPhase::new(),
            bodies: RigidBodySet::new(),
            colliders: ColliderSet::new(),
            impulse_joints: ImpulseJointSet::new(),
            multibody_joints: MultibodyJointSet::new(),
            soft_bodies: SoftBodySet::new(),
            ccd: CCDSolver::new(),
            gravity: Vector::new(0.0, -model.gravity, 0.0),
            handles: Vec::new(),
            links: Vec::new(),
            formulation: model.joint_formulation,
        };
        let poses = body_poses(model, q);
        for (b, pose) in model.bodies.iter().zip(&poses) {
            let rb = RigidBodyBuilder::dynamic()
                .pose(pose_to_glam(pose))
                .additional_mass_properties(MassProperties::new(
                    Vector::ZERO,
                    b.mass,
                    to_glam(&b.inertia),
                ))
                .can_sleep(false)
                .build();
            world.handles.push(world.bodies.insert(rb));
        }
        let mut anchor = None;
        for joint in model.joints.iter().filter(|j| j.kind != JointKind::Free) {
            let parent = match joint.parent {
                Some(p) => world.handles[p],
                None => *anchor
                    .get_or_insert_with(|| world.bodies.insert(RigidBodyBuilder::fixed().build())),
            };
            let child = world.handles[joint.child];
            let (a1, a2) = (to_glam(&joint.pos_in_parent), to_glam(&joint.pos_in_child));
            let generic: GenericJoint = match joint.kind {
                JointKind::Spherical => SphericalJointBuilder::new()
                    .local_anchor1(a1)
                    .local_anchor2(a2)
                    .contacts_enabled(false)
                    .into(),
                _ => RevoluteJointBuilder::new(to_glam(&model.dofs[joint.dofs[0]].axis))
                    .local_anchor1(a1)
                    .local_anchor2(a2)
                    .contacts_enabled(false)
                    .into(),
            };
            match model.joint_formulation {
                JointFormulation::Multibody => {
                    world
                        .multibody_joints
                        .insert(parent, child, generic, true)
                        .expect("validated joint graph is a tree");
                }
                JointFormulation::Impulse => {
                    world.impulse_joints.insert(parent, child, generic, true);
                }
            }
        }
        if model.joints.len() == 1 && model.joints[0].kind == JointKind::Free {
            // A single free body has no joints: a plain rigid body.
            world.formulation = JointFormulation::Impulse;
        } else if model.joint_formulation == JointFormulation::Multibody {
            world.configure_multibody(model, q);
        }
        world
    }

    fn configure_multibody(&mut self, model: &Model, q: &[f64]) {
        let root = self.handles[model.joints[0].child];
        let link = *self
            .multibody_joints
            .rigid_body_link(root)
            .expect("root is in the multibody");
        let mb = self
            .multibody_joints
            .get_multibody_mut(link.multibody)
            .expect("multibody exists");
        mb.set_self_contacts_enabled(false);
        self.links = self
            .handles
            .iter()
            .map(|&h| {
                self.multibody_joints
                    .rigid_body_link(h)
                    .expect("every body is a link")
                    .id
            })
            .collect();
        let mb = self
            .multibody_joints
            .get_multibody_mut(link.multibody)
            .expect("multibody exists");
        let mut displacement = vec![0.0; mb.ndofs()];
        // Offset of each model DoF in the generalised velocity, as built: rapier renumbers them
        // once a fixed root's six DoFs are dropped (a test rig hinged to the ground), so the
        // passive joints' springs and dampings, set now and changed later, read the link's offset
        // afresh ([`Self::update_passive`]).
        let mut assembly = vec![0; model.dofs.len()];
        for (j, joint) in model.joints.iter().enumerate() {
            let lk = mb.link(self.links[joint.child]).expect("link exists");
            let asm = lk.assembly_id();
            match joint.kind {
                JointKind::Free => {
                    for (k, &d) in joint.dofs.iter().enumerate() {
                        assembly[d] = asm + k;
                    }
                }
                JointKind::Spherical => {
                    let rot = joint_rotation(model, j, q).scaled_axis();
                    for (k, &d) in joint.dofs.iter().enumerate() {
                        assembly[d] = asm + k;
                        displacement[asm + k] = rot[k];
                    }
                }
                JointKind::Revolute => {
                    assembly[joint.dofs[0]] = asm;
                    displacement[asm] = q[joint.dofs[0]];
                }
            }
        }
        mb.apply_displacements(&displacement);
        mb.damping_mut().fill(0.0);
        for (d, dof) in model.dofs.iter().enumerate() {
            if model.joints[dof.joint].kind != JointKind::Free {
                mb.damping_mut()[assembly[d]] = dof.damping;
            }
        }
        mb.forward_kinematics(&self.bodies, true);
        mb.update_rigid_bodies(&mut self.bodies, true);
        for p in 0..model.passive_joints.len() {
            self.update_passive(model, p, 0.0);
        }
    }

    /// Applies a changed passive joint of `model` (index `p`) to the multibody's implicit spring and
    /// damping, the damping chosen for angular velocity `qdot` (rad/s); impulse joints read it
    /// from the model every step.
    pub fn update_passive(&mut self, model: &Model, p: usize, qdot: f64) {
        if self.formulation != JointFormulation::Multibody {
            return;
        }
        let dof = model.passive_joints[p].dof;
        self.set_passive_damping(model, dof, qdot);
        let stiffness: f64 = model
            .passive_joints
            .iter()
            .filter(|q| q.dof == dof)
            .map(|q| q.stiffness)
            .sum();
        let id = self.links[model.joints[model.dofs[dof].joint].child];
        self.multibody_mut()
            .link_mut(id)
            .expect("link exists")
            .joint
            .set_spring(3, stiffness, model.passive_joints[p].rest_angle);
    }

    /// Sets the multibody's implicit damping of DoF `dof` to the DoF's own plus that of its
    /// passive joints at angular velocity `qdot` (rad/s): called every step for a joint whose
    /// damping depends on the direction of motion.
    pub fn set_passive_damping(&mut self, model: &Model, dof: usize, qdot: f64) {
        let passive: f64 = model
            .passive_joints
            .iter()
            .filter(|q| q.dof == dof)
            .map(|q| q.damping_at(qdot))
            .sum();
        let joint = &model.joints[model.dofs[dof].joint];
        let offset = joint
            .dofs
            .iter()
            .position(|&d| d == dof)
            .expect("the joint's DoF");
        let link = self.links[joint.child];
        let mb = self.multibody_mut();
        let asm = mb.link(link).expect("link exists").assembly_id() + offset;
        mb.damping_mut()[asm] = model.dofs[dof].damping + passive;
    }

    /// Advances the whole world one step with rapier's own `PhysicsPipeline` (the reference
    /// dynamics), with the forces and torques added to its bodies.
    pub fn step_pipeline(&mut self, pipeline: &mut PhysicsPipeline) {
        pipeline.step(
            self.gravity,
            &self.params,
            &mut self.islands,
            &mut self.broad_phase,
            &mut self.narrow_phase,
            &mut self.bodies,
            &mut self.colliders,
            &mut self.impulse_joints,
            &mut self.multibody_joints,
            &mut self.soft_bodies,
            &mut self.ccd,
            &(),
            &(),
        );
    }

    /// The skeleton's multibody (multibody formulation).
    pub fn multibody(&self) -> &Multibody {
        let link = self
            .multibody_joints
            .rigid_body_link(self.handles[0])
            .expect("root link");
        self.multibody_joints
            .get_multibody(link.multibody)
            .expect("multibody")
    }

    /// Reads every body's COM pose (world) from the multibody's links into `poses`.
    pub fn read_poses(&self, poses: &mut [Isometry3<f64>]) {
        let mb = self.multibody();
        for (pose, &id) in poses.iter_mut().zip(&self.links) {
            *pose = pose_to_na(mb.link(id).expect("link exists").local_to_world());
        }
    }

    fn multibody_mut(&mut self) -> &mut Multibody {
        let link = *self
            .multibody_joints
            .rigid_body_link(self.handles[0])
            .expect("root link");
        self.multibody_joints
            .get_multibody_mut(link.multibody)
            .expect("multibody")
    }

    /// Reads every body's COM pose and twist (linear COM velocity, angular velocity; world) into
    /// the given buffers.
    pub fn read_bodies(
        &self,
        poses: &mut [Isometry3<f64>],
        linvel: &mut [Vector3<f64>],
        angvel: &mut [Vector3<f64>],
    ) {
        match self.formulation {
            JointFormulation::Multibody => {
                self.read_poses(poses);
                let mb = self.multibody();
                let qd = mb.generalized_velocity();
                for (i, &id) in self.links.iter().enumerate() {
                    let twist = mb.body_jacobian(id) * qd;
                    linvel[i] = Vector3::new(twist[0], twist[1], twist[2]);
                    angvel[i] = Vector3::new(twist[3], twist[4], twist[5]);
                }
            }
            JointFormulation::Impulse => {
                for (i, &h) in self.handles.iter().enumerate() {
                    let rb = &self.bodies[h];
                    poses[i] = pose_to_na(rb.position());
                    linvel[i] = to_na(rb.linvel());
                    angvel[i] = to_na(rb.angvel());
                }
            }
        }
    }
}

/// Whether a DoF is a rotation of a non-root joint (the ones that carry joint torques).
pub fn is_joint_rotation(model: &Model, dof: usize) -> bool {
    model.dofs[dof].kind == DofKind::Rotation
        && model.joints[model.dofs[dof].joint].kind != JointKind::Free
}
