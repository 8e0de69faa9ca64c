//! `inspect`: a model's mass, DoFs and, at a pose, each muscle's MTU length, moment arms about
//! every DoF it crosses (from the engine-independent kinematics) and passive force.

use crate::model::kinematics::{body_poses, moment_arm, mtu_length};
use crate::model::{DofKind, Model};
use crate::muscle::MuscleParams;
use serde::Serialize;
use std::collections::BTreeMap;
use std::fmt::Write as _;

/// One DoF as reported.
#[derive(Debug, Clone, Serialize)]
pub struct DofInfo {
    /// DoF name.
    pub name: String,
    /// `rotation` (rad) or `translation` (m).
    pub kind: String,
    /// Range (rad or m), if limited.
    pub range: Option<(f64, f64)>,
    /// Value at the inspected pose (rad or m).
    pub value: f64,
}

/// One muscle as reported.
#[derive(Debug, Clone, Serialize)]
pub struct MuscleInfo {
    /// Muscle name.
    pub name: String,
    /// MTU length at the pose in m.
    pub mtu_length: f64,
    /// Moment arm about each DoF the muscle crosses, m (OpenSim sign convention).
    pub moment_arms: BTreeMap<String, f64>,
    /// Passive MTU force at the pose in N: zero activation, fibre and tendon in static
    /// equilibrium. What the pose alone pulls with, e.g. a re-attached muscle stretched by sitting.
    pub passive_force: f64,
}

/// Everything `inspect` prints.
#[derive(Debug, Clone, Serialize)]
pub struct InspectReport {
    /// Model name.
    pub model: String,
    /// Total mass in kg.
    pub total_mass: f64,
    /// DoF names in model order.
    pub dofs: Vec<String>,
    /// DoF details.
    pub dof_details: Vec<DofInfo>,
    /// Body masses in kg.
    pub body_masses: BTreeMap<String, f64>,
    /// Muscles.
    pub muscles: Vec<MuscleInfo>,
}

/// Inspects `model` at coordinates `q` (rad, m).
pub fn inspect(model: &Model, q: &[f64]) -> InspectReport {
    let poses = body_poses(model, q);
    let muscles = (0..model.muscles.len())
        .map(|m| {
            let l_mtu = mtu_length(model, m, &poses);
            let params = MuscleParams::new(&model.muscles[m], &model.muscle_dynamics);
            let passive_force = params.static_force(0.0, l_mtu);
            MuscleInfo {
                name: model.muscles[m].name.clone(),
                mtu_length: l_mtu,
                moment_arms: model
                    .muscle_dofs(m)
                    .into_iter()
                    .map(|d| (model.dofs[d].name.clone(), moment_arm(model, m, d, q)))
                    .collect(),
                passive_force,
            }
        })
        .collect();
    InspectReport {
        model: model.name.clone(),
        total_mass: model.total_mass(),
        dofs: model.dofs.iter().map(|d| d.name.clone()).collect(),
        dof_details: model
            .dofs
            .iter()
            .zip(q)
            .map(|(d, &value)| DofInfo {
                name: d.name.clone(),
                kind: match d.kind {
                    DofKind::Rotation => "rotation".into(),
                    DofKind::Translation => "translation".into(),
                },
                range: d.range,
                value,
            })
            .collect(),
        body_masses: model
            .bodies
            .iter()
            .map(|b| (b.name.clone(), b.mass))
            .collect(),
        muscles,
    }
}

/// Human-readable text of a report (angles in degrees, lengths in m).
pub fn to_text(r: &InspectReport) -> String {
    let mut s = String::new();
    let _ = writeln!(
        s,
        "model {}: total mass {:.4} kg, {} DoFs, {} muscles",
        r.model,
        r.total_mass,
        r.dofs.len(),
        r.muscles.len()
    );
    let _ = writeln!(s, "\nDoF                     value        range");
    for d in &r.dof_details {
        let (scale, unit) = if d.kind == "rotation" {
            (180.0 / std::f64::consts::PI, "deg")
        } else {
            (1.0, "m")
        };
        let range = d.range.map_or("free".to_string(), |(lo, hi)| {
            format!("{:.1} .. {:.1} {unit}", lo * scale, hi * scale)
        });
        let _ = writeln!(
            s,
            "{:<22} {:>9.4} {unit:<4} {range}",
            d.name,
            d.value * scale
        );
    }
    let _ = writeln!(
        s,
        "\nmuscle            MTU length [m]  passive [N]   moment arms [m]"
    );
    for m in &r.muscles {
        let arms: Vec<String> = m
            .moment_arms
            .iter()
            .map(|(k, v)| format!("{k} {v:+.4}"))
            .collect();
        let _ = writeln!(
            s,
            "{:<17} {:>10.4}      {:>11.1}   {}",
            m.name,
            m.mtu_length,
            m.passive_force,
            arms.join(", ")
        );
    }
    s
}
