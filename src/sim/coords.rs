//! Generalised coordinates and velocities from body poses and twists, and the mapping of
//! generalised (per-DoF) torques to the physical torque a joint transmits.
//!
//! A ball or free joint's rotation is R = R(a₁,q₁)·R(a₂,q₂)·R(a₃,q₃) about three perpendicular
//! axes (OpenSim's body-fixed sequence). Its relative angular velocity, in the parent frame, is
//! ω = E(q)·q̇ with E = [a₁, R₁a₂, R₁R₂a₃]; a generalised torque τ therefore needs the physical
//! torque E⁻ᵀ·τ (power balance τ·q̇ = T·ω).

use crate::model::{DofKind, JointKind, Model};
use rapier3d_f64::na::{Isometry3, Matrix3, Rotation3, Unit, UnitQuaternion, Vector3};

/// Angles (q₁, q₂, q₃) of R = R(a₁,q₁)·R(a₂,q₂)·R(a₃,q₃) for perpendicular unit axes.
pub fn decompose(axes: &[Vector3<f64>; 3], r: &Rotation3<f64>) -> [f64; 3] {
    let [a1, a2, a3] = axes;
    let m = r.matrix();
    let eps = a1.dot(&a2.cross(a3)).signum();
    let q2 = (eps * a1.dot(&(m * a3))).clamp(-1.0, 1.0).asin();
    let q1 = (-eps * a2.dot(&(m * a3))).atan2(a3.dot(&(m * a3)));
    let q3 = (-eps * a1.dot(&(m * a2))).atan2(a1.dot(&(m * a1)));
    [q1, q2, q3]
}

/// The matrix E(q) mapping Euler-angle rates to relative angular velocity (parent frame).
pub fn rate_matrix(axes: &[Vector3<f64>; 3], q: &[f64; 3]) -> Matrix3<f64> {
    let r1 = Rotation3::from_axis_angle(&Unit::new_unchecked(axes[0]), q[0]);
    let r2 = Rotation3::from_axis_angle(&Unit::new_unchecked(axes[1]), q[1]);
    Matrix3::from_columns(&[axes[0], r1 * axes[1], r1 * r2 * axes[2]])
}

/// Rotation angle about unit `axis` of a rotation that is (close to) purely about that axis, in (−π, π].
pub fn hinge_angle(rot: &UnitQuaternion<f64>, axis: &Vector3<f64>) -> f64 {
    let q = rot.quaternion();
    let s = q.imag().dot(axis);
    let mut angle = 2.0 * s.atan2(q.w);
    if angle > std::f64::consts::PI {
        angle -= 2.0 * std::f64::consts::PI;
    } else if angle <= -std::f64::consts::PI {
        angle += 2.0 * std::f64::consts::PI;
    }
    angle
}

/// Rotation axes of a joint with three rotational DoFs.
pub fn rotation_axes(model: &Model, joint: usize) -> [Vector3<f64>; 3] {
    let mut axes = [Vector3::zeros(); 3];
    let rot_dofs = model.joints[joint]
        .dofs
        .iter()
        .filter(|&&d| model.dofs[d].kind == DofKind::Rotation);
    for (slot, &d) in axes.iter_mut().zip(rot_dofs) {
        *slot = model.dofs[d].axis;
    }
    axes
}

/// Fills `q` and `qdot` (rad, m; rad/s, m/s) from body poses and twists.
pub fn read_coordinates(
    model: &Model,
    poses: &[Isometry3<f64>],
    linvel: &[Vector3<f64>],
    angvel: &[Vector3<f64>],
    q: &mut [f64],
    qdot: &mut [f64],
) {
    for (j, joint) in model.joints.iter().enumerate() {
        let child = joint.child;
        let (r_parent, w_parent) = match joint.parent {
            Some(p) => (poses[p].rotation, angvel[p]),
            None => (UnitQuaternion::identity(), Vector3::zeros()),
        };
        let r_rel = r_parent.inverse() * poses[child].rotation;
        let w_rel = r_parent.inverse() * (angvel[child] - w_parent);
        match joint.kind {
            JointKind::Revolute => {
                let d = joint.dofs[0];
                let axis = model.dofs[d].axis;
                q[d] = hinge_angle(&r_rel, &axis);
                qdot[d] = w_rel.dot(&axis);
            }
            JointKind::Spherical | JointKind::Free => {
                let axes = rotation_axes(model, j);
                let angles = decompose(&axes, &r_rel.to_rotation_matrix());
                let e = rate_matrix(&axes, &angles);
                let rates = e.lu().solve(&w_rel).unwrap_or_else(Vector3::zeros);
                let mut k = 0;
                for &d in &joint.dofs {
                    match model.dofs[d].kind {
                        DofKind::Rotation => {
                            q[d] = angles[k];
                            qdot[d] = rates[k];
                            k += 1;
                        }
                        DofKind::Translation => {
                            let axis = model.dofs[d].axis;
                            q[d] = poses[child].translation.vector.dot(&axis);
                            qdot[d] = linvel[child].dot(&axis);
                        }
                    }
                }
            }
        }
    }
}

/// Physical torque (world frame, on the child; the parent gets the opposite) that realises the
/// generalised torques `tau` (Nm, indexed by DoF) on a non-root joint at coordinates `q`.
pub fn joint_torque(
    model: &Model,
    joint: usize,
    parent_pose: &Isometry3<f64>,
    q: &[f64],
    tau: &[f64],
) -> Vector3<f64> {
    let jt = &model.joints[joint];
    let local = match jt.kind {
        JointKind::Revolute => model.dofs[jt.dofs[0]].axis * tau[jt.dofs[0]],
        JointKind::Spherical => {
            let axes = rotation_axes(model, joint);
            let angles = [q[jt.dofs[0]], q[jt.dofs[1]], q[jt.dofs[2]]];
            let t = Vector3::new(tau[jt.dofs[0]], tau[jt.dofs[1]], tau[jt.dofs[2]]);
            let e = rate_matrix(&axes, &angles);
            e.transpose().lu().solve(&t).unwrap_or_else(Vector3::zeros)
        }
        JointKind::Free => Vector3::zeros(),
    };
    parent_pose.rotation * local
}
