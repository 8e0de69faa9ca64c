//! Engine-independent kinematics: body poses from DoF values, muscle–tendon lengths and moment arms.
//!
//! The simulation uses rapier's own kinematics; these functions are the reference the simulation
//! is tested against, and what `inspect` and model validation use.

use super::{DofKind, JointKind, Model};
use rapier3d_f64::na::{Isometry3, Point3, Translation3, Unit, UnitQuaternion, Vector3};

/// Rotation of a joint relative to its parent frame from its rotational DoF values, composed in
/// listed order (intrinsic): R = R(axis₁, q₁)·R(axis₂, q₂)·…
pub fn joint_rotation(model: &Model, joint: usize, q: &[f64]) -> UnitQuaternion<f64> {
    let mut rot = UnitQuaternion::identity();
    for &d in &model.joints[joint].dofs {
        let dof = &model.dofs[d];
        if dof.kind == DofKind::Rotation {
            rot *= UnitQuaternion::from_axis_angle(&Unit::new_unchecked(dof.axis), q[d]);
        }
    }
    rot
}

/// World pose of every body's COM frame for the coordinates `q` (rad, m).
pub fn body_poses(model: &Model, q: &[f64]) -> Vec<Isometry3<f64>> {
    let mut poses = vec![Isometry3::identity(); model.bodies.len()];
    for (j, joint) in model.joints.iter().enumerate() {
        let rot = joint_rotation(model, j, q);
        let pose = match joint.kind {
            JointKind::Free => {
                let t: Vector3<f64> = joint
                    .dofs
                    .iter()
                    .filter(|&&d| model.dofs[d].kind == DofKind::Translation)
                    .map(|&d| model.dofs[d].axis * q[d])
                    .sum();
                Isometry3::from_parts(Translation3::from(t), rot)
            }
            JointKind::Spherical | JointKind::Revolute => {
                let parent = joint.parent.map_or(Isometry3::identity(), |p| poses[p]);
                parent
                    * Translation3::from(joint.pos_in_parent)
                    * rot
                    * Translation3::from(-joint.pos_in_child)
            }
        };
        poses[joint.child] = pose;
    }
    poses
}

/// Whole-body centre of mass (m) for the given body poses.
pub fn centre_of_mass(model: &Model, poses: &[Isometry3<f64>]) -> Vector3<f64> {
    let total = model.total_mass();
    model
        .bodies
        .iter()
        .zip(poses)
        .map(|(b, p)| p.translation.vector * b.mass)
        .sum::<Vector3<f64>>()
        / total
}

/// World positions of a muscle's path points.
pub fn path_points(model: &Model, muscle: usize, poses: &[Isometry3<f64>]) -> Vec<Point3<f64>> {
    model.muscles[muscle]
        .path
        .iter()
        .map(|p| poses[p.body] * Point3::from(p.pos))
        .collect()
}

/// Muscle–tendon length (m): the polyline length through the path points.
pub fn mtu_length(model: &Model, muscle: usize, poses: &[Isometry3<f64>]) -> f64 {
    let pts = path_points(model, muscle, poses);
    pts.windows(2).map(|w| (w[1] - w[0]).norm()).sum()
}

/// Moment arm (m per rad, or dimensionless for translations) of a muscle about a DoF at `q`:
/// r = −∂L/∂q by central differences, the OpenSim convention (positive: the muscle's tension
/// drives the DoF in its positive direction).
pub fn moment_arm(model: &Model, muscle: usize, dof: usize, q: &[f64]) -> f64 {
    const H: f64 = 1e-6;
    let mut qp = q.to_vec();
    qp[dof] += H;
    let lp = mtu_length(model, muscle, &body_poses(model, &qp));
    qp[dof] -= 2.0 * H;
    let lm = mtu_length(model, muscle, &body_poses(model, &qp));
    -(lp - lm) / (2.0 * H)
}
