//! OpenSim 4 export: the same model as an `.osim` file (bodies, CustomJoints with the same DoF
//! names, axes, order and ranges, Millard2012EquilibriumMuscles with the same parameters and
//! path points, contact spheres and the ground half-space with Hunt–Crossley forces, trunk
//! coordinate actuators, passive dampers and prosthetic spring–dampers), and OpenSim motion and
//! external-loads files for our trajectories.

use crate::model::{DofKind, JointKind, Model, Shape};
use crate::output::Table;
use std::fmt::Write as _;

fn v3(v: &rapier3d_f64::na::Vector3<f64>) -> String {
    format!("{:?} {:?} {:?}", v.x, v.y, v.z)
}

fn esc(s: &str) -> String {
    s.replace('&', "&amp;")
        .replace('<', "&lt;")
        .replace('>', "&gt;")
}

/// Axes that complete `used` (rotation axes in order) to three, for OpenSim's unused transform
/// axes, which must be independent of the used ones.
fn complete_axes(used: &[rapier3d_f64::na::Vector3<f64>]) -> Vec<rapier3d_f64::na::Vector3<f64>> {
    use rapier3d_f64::na::Vector3;
    let mut axes = used.to_vec();
    for c in [Vector3::z(), Vector3::x(), Vector3::y()] {
        if axes.len() == 3 {
            break;
        }
        let independent = match axes.len() {
            0 => true,
            1 => axes[0].cross(&c).norm() > 1e-6,
            _ => axes[0].cross(&axes[1]).dot(&c).abs() > 1e-6,
        };
        if independent {
            axes.push(c);
        }
    }
    axes
}

/// The model as an OpenSim 4 `.osim` document.
pub fn model_to_osim(model: &Model) -> String {
    let mut s = String::new();
    let _ = writeln!(s, r#"<?xml version="1.0" encoding="UTF-8" ?>"#);
    let _ = writeln!(s, r#"<OpenSimDocument Version="40000">"#);
    let _ = writeln!(s, r#"<Model name="{}">"#, esc(&model.name));
    let _ = writeln!(
        s,
        "<credits>Exported by sts-opt {} from model `{}`</credits>",
        env!("CARGO_PKG_VERSION"),
        esc(&model.name)
    );
    let _ = writeln!(s, "<gravity>0 {:?} 0</gravity>", -model.gravity);
    let _ = writeln!(s, r#"<Ground name="ground"/>"#);
    let _ = writeln!(s, r#"<BodySet name="bodyset"><objects>"#);
    for b in &model.bodies {
        let _ = writeln!(
            s,
            r#"<Body name="{}"><mass>{:?}</mass><mass_center>0 0 0</mass_center><inertia>{} 0 0 0</inertia></Body>"#,
            esc(&b.name),
            b.mass,
            v3(&b.inertia)
        );
    }
    let _ = writeln!(s, "</objects></BodySet>");
    let _ = writeln!(s, r#"<JointSet name="jointset"><objects>"#);
    for joint in &model.joints {
        let parent_name = joint
            .parent
            .map_or("ground".to_string(), |p| model.bodies[p].name.clone());
        let parent_path = joint.parent.map_or("/ground".to_string(), |p| {
            format!("/bodyset/{}", model.bodies[p].name)
        });
        let child = &model.bodies[joint.child].name;
        let _ = writeln!(s, r#"<CustomJoint name="{}">"#, esc(&joint.name));
        let _ = writeln!(
            s,
            "<socket_parent_frame>{parent_name}_offset</socket_parent_frame><socket_child_frame>{child}_offset</socket_child_frame>"
        );
        let _ = writeln!(s, "<coordinates>");
        for &d in &joint.dofs {
            let dof = &model.dofs[d];
            let range = dof.range.unwrap_or(match dof.kind {
                DofKind::Rotation => (-std::f64::consts::PI, std::f64::consts::PI),
                DofKind::Translation => (-10.0, 10.0),
            });
            let _ = writeln!(
                s,
                r#"<Coordinate name="{}"><default_value>{:?}</default_value><range>{:?} {:?}</range><clamped>false</clamped><locked>false</locked></Coordinate>"#,
                esc(&dof.name),
                dof.initial,
                range.0,
                range.1
            );
        }
        let _ = writeln!(s, "</coordinates><frames>");
        let (pp, pc) = if joint.kind == JointKind::Free {
            (
                rapier3d_f64::na::Vector3::zeros(),
                rapier3d_f64::na::Vector3::zeros(),
            )
        } else {
            (joint.pos_in_parent, joint.pos_in_child)
        };
        let _ = writeln!(
            s,
            r#"<PhysicalOffsetFrame name="{parent_name}_offset"><socket_parent>{parent_path}</socket_parent><translation>{}</translation><orientation>0 0 0</orientation></PhysicalOffsetFrame>"#,
            v3(&pp)
        );
        let _ = writeln!(
            s,
            r#"<PhysicalOffsetFrame name="{child}_offset"><socket_parent>/bodyset/{child}</socket_parent><translation>{}</translation><orientation>0 0 0</orientation></PhysicalOffsetFrame>"#,
            v3(&pc)
        );
        let _ = writeln!(s, "</frames><SpatialTransform>");
        let rot: Vec<usize> = joint
            .dofs
            .iter()
            .copied()
            .filter(|&d| model.dofs[d].kind == DofKind::Rotation)
            .collect();
        let tra: Vec<usize> = joint
            .dofs
            .iter()
            .copied()
            .filter(|&d| model.dofs[d].kind == DofKind::Translation)
            .collect();
        let rot_axes = complete_axes(&rot.iter().map(|&d| model.dofs[d].axis).collect::<Vec<_>>());
        for (k, axis) in rot_axes.iter().enumerate() {
            transform_axis(
                &mut s,
                &format!("rotation{}", k + 1),
                rot.get(k).map(|&d| model.dofs[d].name.as_str()),
                axis,
            );
        }
        let tra_axes = complete_axes(&tra.iter().map(|&d| model.dofs[d].axis).collect::<Vec<_>>());
        let order = [
            rapier3d_f64::na::Vector3::x(),
            rapier3d_f64::na::Vector3::y(),
            rapier3d_f64::na::Vector3::z(),
        ];
        for k in 0..3 {
            let axis = if tra.is_empty() {
                order[k]
            } else {
                tra_axes[k]
            };
            transform_axis(
                &mut s,
                &format!("translation{}", k + 1),
                tra.get(k).map(|&d| model.dofs[d].name.as_str()),
                &axis,
            );
        }
        let _ = writeln!(s, "</SpatialTransform></CustomJoint>");
    }
    let _ = writeln!(s, "</objects></JointSet>");
    let _ = writeln!(
        s,
        r#"<ContactGeometrySet name="contactgeometryset"><objects>"#
    );
    let _ = writeln!(
        s,
        r#"<ContactHalfSpace name="ground_plane"><socket_frame>/ground</socket_frame><location>0 0 0</location><orientation>0 0 -1.5707963267948966</orientation></ContactHalfSpace>"#
    );
    // OpenSim has no box contact: the chair seat becomes a half-space at its top surface, paired
    // only with spheres that start above it (the buttocks).
    let seat_top = model.chair.as_ref().map(|c| c.centre.y + c.half_extents.y);
    if let Some(top) = seat_top {
        let _ = writeln!(
            s,
            r#"<ContactHalfSpace name="chair_top"><socket_frame>/ground</socket_frame><location>0 {top:?} 0</location><orientation>0 0 -1.5707963267948966</orientation></ContactHalfSpace>"#
        );
    }
    let poses = crate::model::kinematics::body_poses(model, &model.initial_coordinates());
    let mut spheres: Vec<(String, usize, bool)> = Vec::new();
    for c in &model.contacts {
        let body = &model.bodies[c.body].name;
        let centres: Vec<(String, rapier3d_f64::na::Vector3<f64>)> = match c.shape {
            Shape::Sphere { .. } => vec![(c.name.clone(), c.pos)],
            Shape::Capsule {
                half_length, axis, ..
            } => vec![
                (format!("{}_a", c.name), c.pos - axis * half_length),
                (format!("{}_b", c.name), c.pos + axis * half_length),
            ],
        };
        for (name, centre) in centres {
            let _ = writeln!(
                s,
                r#"<ContactSphere name="{name}"><socket_frame>/bodyset/{body}</socket_frame><location>{}</location><orientation>0 0 0</orientation><radius>{:?}</radius></ContactSphere>"#,
                v3(&centre),
                c.shape.radius()
            );
            let height = (poses[c.body] * rapier3d_f64::na::Point3::from(centre)).y;
            let on_chair = seat_top.is_some_and(|top| height > top);
            spheres.push((name, c.material, on_chair));
        }
    }
    let _ = writeln!(s, "</objects></ContactGeometrySet>");
    let _ = writeln!(s, r#"<ForceSet name="forceset"><objects>"#);
    for m in &model.muscles {
        let _ = writeln!(
            s,
            r#"<Millard2012EquilibriumMuscle name="{}"><GeometryPath name="path"><PathPointSet><objects>"#,
            esc(&m.name)
        );
        for (k, p) in m.path.iter().enumerate() {
            let _ = writeln!(
                s,
                r#"<PathPoint name="{}-P{}"><socket_parent_frame>/bodyset/{}</socket_parent_frame><location>{}</location></PathPoint>"#,
                esc(&m.name),
                k + 1,
                model.bodies[p.body].name,
                v3(&p.pos)
            );
        }
        let _ = writeln!(s, "</objects></PathPointSet></GeometryPath>");
        let _ = writeln!(
            s,
            "<max_isometric_force>{:?}</max_isometric_force><optimal_fiber_length>{:?}</optimal_fiber_length><tendon_slack_length>{:?}</tendon_slack_length><pennation_angle_at_optimal>{:?}</pennation_angle_at_optimal><max_contraction_velocity>{:?}</max_contraction_velocity><fiber_damping>{:?}</fiber_damping>",
            m.max_isometric_force,
            m.optimal_fibre_length,
            m.tendon_slack_length,
            m.pennation_angle,
            model.muscle_dynamics.max_contraction_velocity,
            model.muscle_dynamics.fibre_damping
        );
        let _ = writeln!(s, "</Millard2012EquilibriumMuscle>");
    }
    for (name, material, on_chair) in &spheres {
        let m = &model.materials[*material];
        let (env, plane) = match (&model.chair, on_chair) {
            (Some(chair), true) => (&model.materials[chair.material], "chair_top"),
            _ => (&model.materials[model.ground_material], "ground_plane"),
        };
        let p = crate::contact::PairProperties::combine(m, env);
        let _ = writeln!(
            s,
            r#"<HuntCrossleyForce name="contact_{name}"><HuntCrossleyForce_ContactParametersSet><objects><HuntCrossleyForce_ContactParameters><geometry>{name} {plane}</geometry><stiffness>{:?}</stiffness><dissipation>{:?}</dissipation><static_friction>{:?}</static_friction><dynamic_friction>{:?}</dynamic_friction><viscous_friction>{:?}</viscous_friction></HuntCrossleyForce_ContactParameters></objects></HuntCrossleyForce_ContactParametersSet><transition_velocity>{:?}</transition_velocity></HuntCrossleyForce>"#,
            p.stiffness,
            p.dissipation,
            p.static_friction,
            p.dynamic_friction,
            p.viscous_friction,
            model.friction_transition_velocity
        );
    }
    for a in &model.actuators {
        let d = &model.dofs[a.dof].name;
        let _ = writeln!(
            s,
            r#"<CoordinateActuator name="{d}_actuator"><coordinate>{d}</coordinate><optimal_force>1</optimal_force><min_control>{:?}</min_control><max_control>{:?}</max_control></CoordinateActuator>"#,
            -a.max_torque, a.max_torque
        );
    }
    for d in model.dofs.iter().filter(|d| d.damping > 0.0) {
        let _ = writeln!(
            s,
            r#"<ExpressionBasedCoordinateForce name="{}_damper"><coordinate>{}</coordinate><expression>-{:?}*qdot</expression></ExpressionBasedCoordinateForce>"#,
            d.name, d.name, d.damping
        );
    }
    for p in &model.passive_joints {
        let d = &model.dofs[p.dof].name;
        let damping = match p.damping_decreasing {
            Some(c) => format!("{:?}*max(qdot,0)-{c:?}*min(qdot,0)", p.damping),
            None => format!("{:?}*qdot", p.damping),
        };
        let _ = writeln!(
            s,
            r#"<ExpressionBasedCoordinateForce name="{d}_prosthesis"><coordinate>{d}</coordinate><expression>-{:?}*(q-({:?}))-{damping}</expression></ExpressionBasedCoordinateForce>"#,
            p.stiffness, p.rest_angle
        );
    }
    let _ = writeln!(s, "</objects></ForceSet>");
    let _ = writeln!(s, "</Model>\n</OpenSimDocument>");
    s
}

fn transform_axis(
    s: &mut String,
    name: &str,
    coordinate: Option<&str>,
    axis: &rapier3d_f64::na::Vector3<f64>,
) {
    let function = match coordinate {
        Some(_) => {
            r#"<LinearFunction name="function"><coefficients>1 0</coefficients></LinearFunction>"#
        }
        None => r#"<Constant name="function"><value>0</value></Constant>"#,
    };
    let _ = writeln!(
        s,
        r#"<TransformAxis name="{name}"><coordinates>{}</coordinates><axis>{}</axis>{function}</TransformAxis>"#,
        coordinate.unwrap_or(""),
        v3(axis)
    );
}

/// The coordinates of a trajectory as an OpenSim motion (`.mot`, radians: `inDegrees=no`).
pub fn motion(model: &Model, t: &Table) -> Table {
    let cols: Vec<usize> = model
        .dofs
        .iter()
        .filter_map(|d| t.column(&d.name))
        .collect();
    let mut labels = vec!["time".to_string()];
    labels.extend(model.dofs.iter().map(|d| d.name.clone()));
    Table {
        labels,
        rows: t
            .rows
            .iter()
            .map(|r| {
                std::iter::once(r[0])
                    .chain(cols.iter().map(|&c| r[c]))
                    .collect()
            })
            .collect(),
    }
}

/// Contact forces per group as OpenSim external loads (`<group>_force_v{x,y,z}`,
/// `<group>_force_p{x,y,z}`, `<group>_torque_{x,y,z}`): the force our contacts applied, at its
/// centre of pressure, with the moment about that point (zero where a trajectory written before
/// the torque columns existed lacks them). With [`external_loads_xml`] OpenSim applies it to the
/// named body.
pub fn external_loads(model: &Model, t: &Table) -> Table {
    let mut labels = vec!["time".to_string()];
    let mut cols = Vec::new();
    for g in &model.contact_groups {
        for c in crate::output::CONTACT_COLUMNS {
            cols.push(t.column(&format!("{g}_{c}")));
        }
        for c in [
            "force_vx", "force_vy", "force_vz", "force_px", "force_py", "force_pz",
        ] {
            labels.push(format!("{g}_{c}"));
        }
        for c in ["torque_x", "torque_y", "torque_z"] {
            labels.push(format!("{g}_{c}"));
        }
    }
    let rows = t
        .rows
        .iter()
        .map(|r| {
            let mut out = vec![r[0]];
            for g in cols.chunks(crate::output::CONTACT_COLUMNS.len()) {
                out.extend(g.iter().map(|c| c.map_or(0.0, |c| r[c])));
            }
            out
        })
        .collect();
    Table { labels, rows }
}

/// OpenSim `ExternalLoads` XML naming, per contact group, the body it acts on and the columns of
/// `datafile` (the external-loads `.mot`).
pub fn external_loads_xml(model: &Model, datafile: &str) -> String {
    let mut s = String::new();
    let _ = writeln!(s, r#"<?xml version="1.0" encoding="UTF-8" ?>"#);
    let _ = writeln!(
        s,
        r#"<OpenSimDocument Version="40000"><ExternalLoads name="contacts"><objects>"#
    );
    for (g, group) in model.contact_groups.iter().enumerate() {
        let Some(c) = model.contacts.iter().find(|c| c.group == g) else {
            continue;
        };
        let body = &model.bodies[c.body].name;
        let _ = writeln!(
            s,
            r#"<ExternalForce name="{group}"><applied_to_body>{body}</applied_to_body><force_expressed_in_body>ground</force_expressed_in_body><point_expressed_in_body>ground</point_expressed_in_body><force_identifier>{group}_force_v</force_identifier><point_identifier>{group}_force_p</point_identifier><torque_identifier>{group}_torque_</torque_identifier></ExternalForce>"#
        );
    }
    let _ = writeln!(
        s,
        "</objects><datafile>{datafile}</datafile></ExternalLoads></OpenSimDocument>"
    );
    s
}
