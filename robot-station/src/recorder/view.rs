//! What the recording and the live view show in Foxglove's 3D and Plot panels, built from
//! one tick: the scene (the object's real parts from its description, and the hand as
//! [`dexlink_view::fingertips`] draws it, which the monitor shares), the frame transforms
//! palm → object and palm → fingertips, and the joint state.
//!
//! Frames: `palm` is the hand's frame (x toward the fingertips, z out of the back); `object`
//! is the object's frame as its description places its parts; `<finger>_tip` the centre of
//! each fingertip sphere. Foxglove works in metres: every length here is mm × 1e-3.

use dexlink_common::record::TickRecord;
use dexlink_common::{FingerId, HandModel};
use dexlink_sim::object::{Part, Shape};
use dexlink_view::{M, Tip, color, pose, stamp, v3};
use foxglove::messages::{
    CubePrimitive, CylinderPrimitive, FrameTransform, FrameTransforms, Quaternion, SceneEntity,
    SceneUpdate, SpherePrimitive,
};
use nalgebra::{UnitQuaternion, Vector3 as V};

/// What the views need besides the ticks: the object's parts and the hand's fingertips.
#[derive(Clone, Debug)]
pub struct SceneModel {
    /// The object's parts, in its own frame.
    pub parts: Vec<Part>,
    /// Fixed parts of the environment, in the palm frame.
    pub supports: Vec<Part>,
    /// Each finger's name and fingertip radius (mm).
    pub tips: Vec<(&'static str, f64)>,
}

impl SceneModel {
    pub fn new(object: &dexlink_sim::ObjectSpec, hand: &HandModel) -> SceneModel {
        SceneModel {
            parts: object.parts.clone(),
            supports: object.supports.clone(),
            tips: FingerId::all(hand.n_fingers())
                .map(|f| (f.name(), hand.finger(f).tip_radius))
                .collect(),
        }
    }
}

/// A part's orientation from its roll, pitch, yaw (R = Rz(yaw) Ry(pitch) Rx(roll)).
fn rpy(deg: [f64; 3]) -> UnitQuaternion<f64> {
    let r = deg.map(f64::to_radians);
    UnitQuaternion::from_euler_angles(r[0], r[1], r[2])
}

/// Draw `part` into `e` (cylinders and capsules along the part's z, as Foxglove's).
fn add_part(e: &mut SceneEntity, part: &Part, c: Option<foxglove::messages::Color>) {
    let q = rpy(part.rpy_deg);
    let (r, l) = (part.radius_mm, part.length_mm);
    match part.shape {
        Shape::Cylinder | Shape::Capsule => {
            e.cylinders.push(CylinderPrimitive {
                pose: pose(part.position_mm, q),
                size: Some(v3([2.0 * r, 2.0 * r, l], M)),
                bottom_scale: 1.0,
                top_scale: 1.0,
                color: c,
            });
            if part.shape == Shape::Capsule {
                for s in [-0.5, 0.5] {
                    let off = q * V::new(0.0, 0.0, s * l);
                    let p = [
                        part.position_mm[0] + off.x,
                        part.position_mm[1] + off.y,
                        part.position_mm[2] + off.z,
                    ];
                    e.spheres.push(SpherePrimitive {
                        pose: pose(p, q),
                        size: Some(v3([2.0 * r; 3], M)),
                        color: c,
                    });
                }
            }
        }
        Shape::Box => e.cubes.push(CubePrimitive {
            pose: pose(part.position_mm, q),
            size: Some(v3(part.size_mm, M)),
            color: c,
        }),
        Shape::Sphere => e.spheres.push(SpherePrimitive {
            pose: pose(part.position_mm, q),
            size: Some(v3([2.0 * r; 3], M)),
            color: c,
        }),
    }
}

/// The record's fingertips as the views draw them.
fn tips(r: &TickRecord, model: &SceneModel) -> Vec<Tip> {
    (0..r.n_fingers())
        .map(|i| Tip {
            name: model.tips.get(i).map_or("finger", |t| t.0),
            radius_mm: model.tips.get(i).map_or(10.0, |t| t.1),
            x_r: r.x_r.as_slice()[i],
            x_o: r.x_o_played.as_slice()[i],
            x_g: r.x_g.as_slice()[i],
            f_act: r.f_act.as_slice()[i],
            grasping: r.grasping.as_slice()[i],
            in_contact: r.in_contact.as_slice()[i],
        })
        .collect()
}

/// The scene at one tick: the object (in its own frame, which the transforms move), the
/// supports, and the hand ([`dexlink_view::fingertips`], x_o as played).
pub fn scene(r: &TickRecord, model: &SceneModel, wall_ns: u64) -> SceneUpdate {
    let entity = |id: &str, frame: &str| SceneEntity {
        timestamp: Some(stamp(wall_ns)),
        frame_id: frame.into(),
        id: id.into(),
        frame_locked: true,
        ..Default::default()
    };
    let mut object = entity("object", "object");
    for p in &model.parts {
        add_part(&mut object, p, color(0.55, 0.55, 0.62, 0.7));
    }
    let mut supports = entity("supports", "palm");
    for p in &model.supports {
        add_part(&mut supports, p, color(0.4, 0.35, 0.3, 0.5));
    }
    let hand = dexlink_view::fingertips(&tips(r, model), wall_ns);
    SceneUpdate {
        deletions: vec![],
        entities: vec![object, supports, hand],
    }
}

/// palm → object (the motion capture) and palm → each fingertip (x_r; the record has no
/// fingertip orientation, so the tips' frames keep the palm's).
pub fn transforms(r: &TickRecord, model: &SceneModel, wall_ns: u64) -> FrameTransforms {
    let t = |child: String, p: [f64; 3], q: Quaternion| FrameTransform {
        timestamp: Some(stamp(wall_ns)),
        parent_frame_id: "palm".into(),
        child_frame_id: child,
        translation: Some(v3(p, M)),
        rotation: Some(q),
    };
    let o = r.object_quat_xyzw;
    let mut out = vec![t(
        "object".into(),
        r.object_position_mm,
        Quaternion {
            x: o[0],
            y: o[1],
            z: o[2],
            w: o[3],
        },
    )];
    out.extend(dexlink_view::tip_transforms(&tips(r, model), wall_ns));
    FrameTransforms { transforms: out }
}

/// The joints of every finger, in the shape of ROS's `sensor_msgs/JointState` (Foxglove has
/// no joint-state schema of its own): names `<finger>.<abd|mcp|pip>`, measured positions
/// (rad), commanded positions (rad), torques (N·m).
#[derive(Debug, serde::Serialize)]
pub struct JointState {
    pub timestamp: serde_json::Value,
    pub name: Vec<String>,
    pub position: Vec<f32>,
    pub command: Vec<f32>,
    pub effort: Vec<f32>,
}

pub const JOINT_STATE_SCHEMA: &str = r#"{"$schema":"https://json-schema.org/draft/2020-12/schema","title":"dexlink.JointState","type":"object","description":"Every joint of the hand, as ROS's sensor_msgs/JointState: names <finger>.<abd|mcp|pip>, measured and commanded positions (rad), torques (N m).","properties":{"timestamp":{"type":"object","properties":{"sec":{"type":"integer"},"nsec":{"type":"integer"}}},"name":{"type":"array","items":{"type":"string"}},"position":{"type":"array","items":{"type":"number"}},"command":{"type":"array","items":{"type":"number"}},"effort":{"type":"array","items":{"type":"number"}}},"required":["timestamp","name","position","command","effort"]}"#;

pub fn joints(r: &TickRecord, model: &SceneModel, wall_ns: u64) -> JointState {
    let mut s = JointState {
        timestamp: serde_json::json!({"sec": wall_ns / 1_000_000_000, "nsec": wall_ns % 1_000_000_000}),
        name: vec![],
        position: vec![],
        command: vec![],
        effort: vec![],
    };
    for i in 0..r.n_fingers() {
        let f = model.tips.get(i).map_or("finger", |t| t.0);
        for (k, j) in ["abd", "mcp", "pip"].iter().enumerate() {
            s.name.push(format!("{f}.{j}"));
            // at the tick record's f32 precision (see `dexlink_common::record`)
            s.position.push(r.q.as_slice()[i][k] as f32);
            s.command.push(r.q_cmd.as_slice()[i][k] as f32);
            s.effort.push(r.tau.as_slice()[i][k] as f32);
        }
    }
    s
}

#[cfg(test)]
mod tests {
    use super::*;

    fn model() -> SceneModel {
        let spec = dexlink_sim::ObjectSpec::load("screwdriver").unwrap();
        SceneModel::new(&spec, &HandModel::default_hand())
    }

    #[test]
    fn the_scene_draws_the_objects_own_parts_and_every_fingertip() {
        let m = model();
        let mut r = TickRecord::empty(3);
        r.x_r.as_mut_slice()[1] = [80.0, 11.0, -55.0];
        r.f_act.as_mut_slice()[1] = [-2.0, 0.0, 0.0];
        r.grasping.as_mut_slice()[1] = true;
        let s = scene(&r, &m, 1_700_000_000_123_456_789);
        let object = &s.entities[0];
        assert_eq!(object.frame_id, "object");
        // the screwdriver: a 30 x 100 mm grip and a 6 x 80 mm shaft 90 mm down its axis
        assert_eq!(object.cylinders.len(), 2);
        let shaft = &object.cylinders[1];
        let size = shaft.size.as_ref().unwrap();
        assert!((size.x - 0.006).abs() < 1e-12 && (size.z - 0.080).abs() < 1e-12);
        assert!((shaft.pose.as_ref().unwrap().position.as_ref().unwrap().z + 0.090).abs() < 1e-12);
        let hand = &s.entities[2];
        assert_eq!(hand.spheres.len(), 9, "x_r, x_o and x_g for three fingers");
        assert_eq!(hand.arrows.len(), 1, "one finger pushes");
        let a = &hand.arrows[0];
        assert!(
            (a.shaft_length + a.head_length - 0.020).abs() < 1e-12,
            "2 N: 20 mm"
        );
        // the arrow points along -x: its orientation turns +x onto -x
        let q = a.pose.as_ref().unwrap().orientation.as_ref().unwrap();
        let q = UnitQuaternion::from_quaternion(nalgebra::Quaternion::new(q.w, q.x, q.y, q.z));
        assert!((q * V::x() - V::new(-1.0, 0.0, 0.0)).norm() < 1e-9);
        let ts = object.timestamp.as_ref().unwrap();
        assert_eq!(ts, &stamp(1_700_000_000_123_456_789));
    }

    #[test]
    fn transforms_place_the_object_and_each_tip_in_the_palm() {
        let m = model();
        let mut r = TickRecord::empty(3);
        r.object_position_mm = [10.0, 0.0, -55.0];
        r.x_r.as_mut_slice()[2] = [90.0, -11.0, -50.0];
        let t = transforms(&r, &m, 5);
        let names: Vec<&str> = t
            .transforms
            .iter()
            .map(|t| t.child_frame_id.as_str())
            .collect();
        assert_eq!(names, ["object", "thumb_tip", "index_tip", "middle_tip"]);
        let mid = t.transforms[3].translation.as_ref().unwrap();
        assert!((mid.x - 0.090).abs() < 1e-12 && (mid.z + 0.050).abs() < 1e-12);
        let j = joints(&r, &m, 5);
        assert_eq!(j.name.len(), 9);
        assert_eq!(j.name[3], "index.abd");
    }
}
