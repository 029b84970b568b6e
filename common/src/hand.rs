//! The hand model: one description of the robot hand that the controller, the simulator and
//! the operator's retargeting all use.
//!
//! ## Kinematic convention (documented in `assets/default_hand.toml` too)
//! Each finger has a *base frame* placed in the palm frame by `base_position_mm` and
//! `base_rpy_deg` (R = Rz(yaw)·Ry(pitch)·Rx(roll)). In the base frame the straight finger
//! points along +x. Joint 0 (abduction) turns about the base z axis; joint 1 (MCP flexion)
//! and joint 2 (PIP flexion) turn about the y axis of the abducted frame; the DIP joint is
//! coupled to the PIP as `q_dip = dip_ratio · q_pip`. Positive flexion curls the finger
//! toward the base frame's −z side (the palmar side). Links run along x: proximal (MCP→PIP),
//! middle (PIP→DIP), distal (DIP→fingertip sphere centre).
//!
//! The *fingertip position* is the centre of the fingertip sphere; its contact radius is the
//! rigid radius plus the compliant skin (3 mm by default, as in the paper's hand). The 6-axis
//! force/torque sensor frame is the distal frame, with the sphere centre at
//! `sensor_offset_mm` in it.

use crate::finger::{FingerId, MAX_FINGERS};
use crate::{Mat3, Vec3};
use nalgebra::Rotation3;
use serde::{Deserialize, Serialize};

/// Actuated joints per finger: abduction, MCP flexion, PIP flexion (DIP coupled).
pub const JOINTS_PER_FINGER: usize = 3;

/// The default hand description, bundled: human size, thumb opposing index and middle.
pub const DEFAULT_HAND_TOML: &str = include_str!("../assets/default_hand.toml");

/// The default hand with ring and little fingers added: five fingers, to measure how the
/// control tick scales with the hand.
pub const FIVE_FINGER_HAND_TOML: &str = include_str!("../assets/five_finger_hand.toml");

/// Errors loading or validating a hand description.
#[derive(Debug, thiserror::Error)]
pub enum HandError {
    #[error("hand description is not valid TOML for dexlink: {0}")]
    Parse(#[from] toml::de::Error),
    #[error("hand description has {0} fingers; dexlink supports 1 to {MAX_FINGERS}")]
    FingerCount(usize),
    #[error("finger {index}: unknown name {name:?} (expected thumb, index, middle, ring, little)")]
    UnknownFinger { index: usize, name: String },
    #[error("finger {0:?} appears twice")]
    DuplicateFinger(String),
    #[error("finger {finger}: {what}")]
    Invalid { finger: String, what: String },
}

/// One finger as written in the TOML hand description.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct FingerSpec {
    /// `thumb`, `index`, `middle`, `ring` or `little`.
    pub name: String,
    /// Position of the abduction joint in the palm frame, mm.
    pub base_position_mm: [f64; 3],
    /// Orientation of the finger base frame in the palm frame, degrees, R = Rz·Ry·Rx.
    pub base_rpy_deg: [f64; 3],
    /// Proximal, middle and distal link lengths, mm (distal ends at the sphere centre).
    pub link_lengths_mm: [f64; 3],
    /// DIP angle = `dip_ratio` × PIP angle.
    #[serde(default = "default_dip_ratio")]
    pub dip_ratio: f64,
    /// [min, max] per actuated joint (abduction, MCP, PIP), degrees.
    pub joint_limits_deg: [[f64; 2]; JOINTS_PER_FINGER],
    /// Torque limit per actuated joint, N·m.
    #[serde(default = "default_torque_limits")]
    pub torque_limits_nm: [f64; JOINTS_PER_FINGER],
    /// Radius of the rigid fingertip sphere, mm.
    pub tip_radius_mm: f64,
    /// Thickness of the compliant skin over it, mm (paper: 3 mm).
    #[serde(default = "default_skin")]
    pub skin_mm: f64,
    /// Radius of the phalanx capsules, mm (the simulator's collision geometry, and with the
    /// density the links' mass: see [`FingerModel::link_masses`]).
    #[serde(default = "default_link_radius")]
    pub link_radius_mm: f64,
    /// Density of the phalanges, kg/m³ (default 1000, a human finger's): with the capsule and
    /// fingertip geometry it gives each link's mass, which the simulator builds the finger
    /// from and the controller's gravity compensation holds up.
    #[serde(default = "default_link_density")]
    pub link_density_kg_m3: f64,
    /// Sphere centre in the fingertip sensor (distal) frame, mm.
    #[serde(default)]
    pub sensor_offset_mm: [f64; 3],
}

fn default_dip_ratio() -> f64 {
    0.7
}
fn default_torque_limits() -> [f64; 3] {
    [0.5, 0.8, 0.5]
}
fn default_skin() -> f64 {
    3.0
}
fn default_link_radius() -> f64 {
    8.0
}
fn default_link_density() -> f64 {
    1000.0
}

/// The TOML hand description.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct HandSpec {
    pub name: String,
    #[serde(rename = "finger")]
    pub fingers: Vec<FingerSpec>,
}

/// One finger, validated and in the units the code uses (mm, rad).
#[derive(Clone, Debug, PartialEq)]
pub struct FingerModel {
    pub id: FingerId,
    pub base_position: Vec3,
    pub base_rotation: Mat3,
    pub links: [f64; 3],
    pub dip_ratio: f64,
    /// [min, max] per actuated joint, rad.
    pub limits: [[f64; 2]; JOINTS_PER_FINGER],
    pub torque_limits: [f64; JOINTS_PER_FINGER],
    pub tip_radius: f64,
    pub skin: f64,
    pub link_radius: f64,
    /// kg/m³.
    pub link_density: f64,
    pub sensor_offset: Vec3,
}

/// The solid of one finger link, along the link's own x axis from its joint (mm): a capsule
/// from the joint to `capsule_length` (hemispherical caps beyond both ends included), and on
/// the distal link the fingertip ball. The simulator builds its colliders from these, and
/// [`FingerModel::link_masses`] their mass, so the two cannot disagree.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct LinkSolid {
    pub capsule_length: f64,
    pub capsule_radius: f64,
    /// Fingertip ball: (centre along x, radius), mm.
    pub ball: Option<(f64, f64)>,
}

/// Mass of a link (kg) and its centre of mass along the link's x axis from its joint (mm).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct LinkMass {
    pub mass_kg: f64,
    pub com_mm: f64,
}

/// Forward kinematics of one finger with every intermediate frame the simulator needs.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct FingerFrames {
    /// Joint origins in the palm frame: abduction/MCP (same point), PIP, DIP.
    pub joints: [Vec3; 3],
    /// Fingertip sphere centre, palm frame.
    pub tip: Vec3,
    /// Link frame rotations (palm frame): proximal, middle, distal (= sensor frame).
    pub link_rotations: [Mat3; 3],
    /// The base rotation after the abduction, `R_base Rz(q_abd)`: its y axis is every
    /// flexion axis.
    pub abduction_rotation: Mat3,
}

impl FingerModel {
    /// Radius at which the fingertip touches an object: rigid sphere plus skin, mm.
    pub fn contact_radius(&self) -> f64 {
        self.tip_radius + self.skin
    }

    /// Clamp joint angles to the limits.
    pub fn clamp(&self, q: [f64; 3]) -> [f64; 3] {
        let mut out = q;
        for (j, v) in out.iter_mut().enumerate() {
            *v = v.clamp(self.limits[j][0], self.limits[j][1]);
        }
        out
    }

    /// Mid-range joint angles: a safe warm start.
    pub fn mid_range(&self) -> [f64; 3] {
        let mut q = [0.0; 3];
        for (j, v) in q.iter_mut().enumerate() {
            *v = 0.5 * (self.limits[j][0] + self.limits[j][1]);
        }
        q
    }

    /// Full forward kinematics: `R_0 = R_base Rz(q_abd)`, then the flexions about `R_0`'s y
    /// axis add up, `R_1 = R_0 Ry(q_mcp)`, `R_2 = R_0 Ry(q_mcp + q_pip)`,
    /// `R_3 = R_0 Ry(q_mcp + (1 + dip_ratio) q_pip)`; each link along its frame's x axis.
    pub fn frames(&self, q: &[f64; 3]) -> FingerFrames {
        let b = &self.base_rotation;
        let (bx, by, bz): (Vec3, Vec3, Vec3) =
            (b.column(0).into(), b.column(1).into(), b.column(2).into());
        let (s0, c0) = q[0].sin_cos();
        let x0 = bx * c0 + by * s0;
        let y0 = by * c0 - bx * s0;
        let flexed = |phi: f64| {
            let (s, c) = phi.sin_cos();
            Mat3::from_columns(&[x0 * c - bz * s, y0, x0 * s + bz * c])
        };
        let r1 = flexed(q[1]);
        let r2 = flexed(q[1] + q[2]);
        let r3 = flexed(q[1] + (1.0 + self.dip_ratio) * q[2]);
        let p0 = self.base_position;
        let p1 = p0 + r1.column(0) * self.links[0];
        let p2 = p1 + r2.column(0) * self.links[1];
        let tip = p2 + r3.column(0) * self.links[2];
        FingerFrames {
            joints: [p0, p1, p2],
            tip,
            link_rotations: [r1, r2, r3],
            abduction_rotation: Mat3::from_columns(&[x0, y0, bz]),
        }
    }

    /// Fingertip sphere centre in the palm frame, mm.
    pub fn fk(&self, q: &[f64; 3]) -> Vec3 {
        self.frames(q).tip
    }

    /// Fingertip position and the 3×3 position Jacobian d tip / d q (mm/rad), with the DIP
    /// coupling folded into the PIP column.
    pub fn fk_jacobian(&self, q: &[f64; 3]) -> (Vec3, Mat3) {
        let fr = self.frames(q);
        (fr.tip, self.tip_jacobian(&fr))
    }

    /// The fingertip's position Jacobian (mm/rad) at frames already computed.
    pub fn tip_jacobian(&self, fr: &FingerFrames) -> Mat3 {
        self.point_jacobian(fr, 2, &fr.tip)
    }

    /// Position Jacobian (mm/rad) of a point `p` fixed to link `link` (0 proximal, 1 middle,
    /// 2 distal) at the frames `fr`, with the DIP coupling folded into the PIP column: the
    /// joints beyond the link do not move it.
    fn point_jacobian(&self, fr: &FingerFrames, link: usize, p: &Vec3) -> Mat3 {
        let a0: Vec3 = self.base_rotation.column(2).into();
        let ay: Vec3 = fr.abduction_rotation.column(1).into(); // every flexion axis
        let c0 = a0.cross(&(p - fr.joints[0]));
        let c1 = ay.cross(&(p - fr.joints[0]));
        let c2 = match link {
            0 => Vec3::zeros(),
            1 => ay.cross(&(p - fr.joints[1])),
            _ => ay.cross(&(p - fr.joints[1])) + ay.cross(&(p - fr.joints[2])) * self.dip_ratio,
        };
        Mat3::from_columns(&[c0, c1, c2])
    }

    /// The solids of the proximal, middle and distal links. The distal link is a thinner stub
    /// from the DIP up to the fingertip ball (contact radius) centred at its end.
    pub fn link_solids(&self) -> [LinkSolid; 3] {
        let r = self.link_radius;
        let rc = self.contact_radius();
        let capsule = |len: f64, radius: f64| LinkSolid {
            capsule_length: len,
            capsule_radius: radius,
            ball: None,
        };
        [
            capsule(self.links[0], r),
            capsule(self.links[1], r),
            LinkSolid {
                ball: Some((self.links[2], rc)),
                ..capsule((self.links[2] - rc).max(0.5), 0.9 * r)
            },
        ]
    }

    /// Mass and centre of mass of each link, from its solids and the link density.
    pub fn link_masses(&self) -> [LinkMass; 3] {
        use std::f64::consts::PI;
        let rho = self.link_density * 1e-9; // kg/mm³
        self.link_solids().map(|s| {
            let r = s.capsule_radius;
            let m_cap = rho * (PI * r * r * s.capsule_length + 4.0 / 3.0 * PI * r * r * r);
            let mut m = m_cap;
            let mut moment = m_cap * 0.5 * s.capsule_length;
            if let Some((at, rb)) = s.ball {
                let m_ball = rho * 4.0 / 3.0 * PI * rb * rb * rb;
                m += m_ball;
                moment += m_ball * at;
            }
            LinkMass {
                mass_kg: m,
                com_mm: if m > 0.0 { moment / m } else { 0.0 },
            }
        })
    }

    /// Joint torques (N·m; abduction, MCP, PIP with the coupled DIP folded in) that hold the
    /// finger's links up against gravity `g` (palm frame, m/s²) at joint angles `q`:
    /// `τ = −Σ_links J_com,iᵀ m_i g`, the gravity compensation of the joint impedance.
    pub fn gravity_torques(&self, q: &[f64; 3], g: &Vec3) -> [f64; 3] {
        self.gravity_torques_at(&self.frames(q), &self.link_masses(), g)
    }

    /// [`FingerModel::gravity_torques`] at frames already computed, with the link masses
    /// of [`FingerModel::link_masses`] (computed once by a caller that ticks).
    pub fn gravity_torques_at(
        &self,
        fr: &FingerFrames,
        masses: &[LinkMass; 3],
        g: &Vec3,
    ) -> [f64; 3] {
        let mut tau = Vec3::zeros();
        for (i, lm) in masses.iter().enumerate() {
            let p = fr.joints[i] + fr.link_rotations[i].column(0) * lm.com_mm;
            let j = self.point_jacobian(fr, i, &p);
            tau -= j.transpose() * (g * lm.mass_kg) * 1e-3; // mm·N → N·m
        }
        [tau.x, tau.y, tau.z]
    }

    /// Rotation of the fingertip sensor frame in the palm frame.
    pub fn sensor_rotation(&self, q: &[f64; 3]) -> Mat3 {
        self.frames(q).link_rotations[2]
    }
}

/// The whole hand.
#[derive(Clone, Debug, PartialEq)]
pub struct HandModel {
    pub name: String,
    fingers: Vec<FingerModel>,
}

impl HandModel {
    /// The bundled default: human size, thumb opposing index and middle.
    pub fn default_hand() -> HandModel {
        HandModel::from_toml(DEFAULT_HAND_TOML).expect("bundled hand description is valid")
    }

    /// Parse and validate a TOML hand description.
    pub fn from_toml(text: &str) -> Result<HandModel, HandError> {
        let spec: HandSpec = toml::from_str(text)?;
        HandModel::from_spec(&spec)
    }

    /// Validate a parsed description. Fingers are stored by id, whatever order the file uses.
    pub fn from_spec(spec: &HandSpec) -> Result<HandModel, HandError> {
        let n = spec.fingers.len();
        if n == 0 || n > MAX_FINGERS {
            return Err(HandError::FingerCount(n));
        }
        let mut slots: [Option<FingerModel>; MAX_FINGERS] = Default::default();
        for (index, f) in spec.fingers.iter().enumerate() {
            let id = FingerId::from_name(&f.name).ok_or_else(|| HandError::UnknownFinger {
                index,
                name: f.name.clone(),
            })?;
            if slots[id.index()].is_some() {
                return Err(HandError::DuplicateFinger(f.name.clone()));
            }
            check_finger(f)?;
            let [roll, pitch, yaw] = f.base_rpy_deg.map(f64::to_radians);
            let rot = Rotation3::from_euler_angles(roll, pitch, yaw);
            slots[id.index()] = Some(FingerModel {
                id,
                base_position: Vec3::from(f.base_position_mm),
                base_rotation: *rot.matrix(),
                links: f.link_lengths_mm,
                dip_ratio: f.dip_ratio,
                limits: f.joint_limits_deg.map(|l| l.map(f64::to_radians)),
                torque_limits: f.torque_limits_nm,
                tip_radius: f.tip_radius_mm,
                skin: f.skin_mm,
                link_radius: f.link_radius_mm,
                link_density: f.link_density_kg_m3,
                sensor_offset: Vec3::from(f.sensor_offset_mm),
            });
        }
        // Fingers must be numbered 0..n without gaps so that FingerMap indexing is dense.
        let mut fingers = Vec::with_capacity(n);
        for (i, slot) in slots.into_iter().enumerate().take(n) {
            match slot {
                Some(f) => fingers.push(f),
                None => {
                    return Err(HandError::Invalid {
                        finger: FingerId::new(i)
                            .map(|f| f.short_name())
                            .unwrap_or("?")
                            .into(),
                        what: format!(
                            "a hand with {n} fingers must have fingers 0..{n} (thumb, index, middle, ...)"
                        ),
                    });
                }
            }
        }
        Ok(HandModel {
            name: spec.name.clone(),
            fingers,
        })
    }

    pub fn n_fingers(&self) -> usize {
        self.fingers.len()
    }

    pub fn finger(&self, f: FingerId) -> &FingerModel {
        &self.fingers[f.index()]
    }

    pub fn fingers(&self) -> &[FingerModel] {
        &self.fingers
    }

    /// A loose bound on where any fingertip can be, for input validation: the palm-frame box
    /// around all finger bases grown by the finger lengths, mm.
    pub fn workspace_bounds(&self) -> (Vec3, Vec3) {
        let mut lo = Vec3::repeat(f64::INFINITY);
        let mut hi = Vec3::repeat(f64::NEG_INFINITY);
        for f in &self.fingers {
            let reach: f64 = f.links.iter().sum::<f64>() + f.contact_radius();
            lo = lo.inf(&(f.base_position - Vec3::repeat(reach)));
            hi = hi.sup(&(f.base_position + Vec3::repeat(reach)));
        }
        (lo, hi)
    }
}

/// The checks of one finger's description: finite numbers within their ranges.
fn check_finger(f: &FingerSpec) -> Result<(), HandError> {
    let bad = |what: String| HandError::Invalid {
        finger: f.name.clone(),
        what,
    };
    let all_finite = f
        .base_position_mm
        .iter()
        .chain(&f.base_rpy_deg)
        .chain(&f.link_lengths_mm)
        .chain(f.joint_limits_deg.iter().flatten())
        .chain(&f.torque_limits_nm)
        .chain(&f.sensor_offset_mm)
        .chain([
            &f.dip_ratio,
            &f.tip_radius_mm,
            &f.skin_mm,
            &f.link_radius_mm,
        ])
        .all(|v| v.is_finite());
    if !all_finite {
        return Err(bad("every number must be finite".into()));
    }
    if f.link_lengths_mm.iter().any(|&l| l <= 0.0 || l > 200.0) {
        return Err(bad(format!(
            "link lengths must be in (0, 200] mm, got {:?}",
            f.link_lengths_mm
        )));
    }
    for (j, lim) in f.joint_limits_deg.iter().enumerate() {
        if lim[0] >= lim[1] || lim[0] < -180.0 || lim[1] > 180.0 {
            return Err(bad(format!(
                "joint {j} limits must satisfy -180 <= min < max <= 180 deg, got {lim:?}"
            )));
        }
    }
    if !(0.0..=2.0).contains(&f.dip_ratio) {
        return Err(bad(format!(
            "dip_ratio must be in [0, 2], got {}",
            f.dip_ratio
        )));
    }
    if f.tip_radius_mm <= 0.0 || f.skin_mm < 0.0 || f.link_radius_mm <= 0.0 {
        return Err(bad("radii must be positive and skin non-negative".into()));
    }
    if !(f.link_density_kg_m3.is_finite() && f.link_density_kg_m3 > 0.0) {
        return Err(bad(
            "link_density_kg_m3 must be positive (a massless link leaves the \
             simulated finger ill-posed; gravity_compensation = false in the \
             control settings turns the compensation off)"
                .into(),
        ));
    }
    if f.torque_limits_nm.iter().any(|&t| t <= 0.0) {
        return Err(bad("torque limits must be positive".into()));
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    fn hand() -> HandModel {
        HandModel::default_hand()
    }

    /// Potential energy of a finger's links in gravity `g` (m/s²), J: `−Σ m_i g·p_i`.
    fn potential(f: &FingerModel, q: &[f64; 3], g: &Vec3) -> f64 {
        let fr = f.frames(q);
        f.link_masses()
            .iter()
            .enumerate()
            .map(|(i, lm)| {
                let p = fr.joints[i] + fr.link_rotations[i].column(0) * lm.com_mm;
                -lm.mass_kg * g.dot(&(p * 1e-3))
            })
            .sum()
    }

    #[test]
    fn gravity_torques_are_the_gradient_of_the_links_potential_energy() {
        let h = hand();
        let g = Vec3::new(1.0, -2.0, -9.81);
        for f in FingerId::all(h.n_fingers()) {
            let m = h.finger(f);
            for q in [[0.0, 0.0, 0.0], [0.2, 0.6, 0.9], [-0.3, 1.2, 0.4]] {
                let tau = m.gravity_torques(&q, &g);
                for k in 0..3 {
                    let e = 1e-6;
                    let (mut qp, mut qm) = (q, q);
                    qp[k] += e;
                    qm[k] -= e;
                    let fd = (potential(m, &qp, &g) - potential(m, &qm, &g)) / (2.0 * e);
                    assert!(
                        (tau[k] - fd).abs() < 1e-9,
                        "{f} q {q:?} joint {k}: {} vs dV/dq {fd}",
                        tau[k]
                    );
                }
                assert!(tau.iter().any(|t| t.abs() > 1e-4), "{f} {q:?}: no torque");
            }
        }
        // no gravity, no torque; no mass, no torque
        let m = h.finger(FingerId::INDEX);
        assert_eq!(
            m.gravity_torques(&[0.1, 0.5, 0.5], &Vec3::zeros()),
            [0.0; 3]
        );
        let light = FingerModel {
            link_density: 0.0,
            ..m.clone()
        };
        assert_eq!(light.gravity_torques(&[0.1, 0.5, 0.5], &g), [0.0; 3]);
    }

    /// The frames against the rotations composed one joint at a time (DIP about its own
    /// axis after the PIP's), the definition the angle sums implement.
    #[test]
    fn the_five_finger_hand_loads_with_its_fingers_in_order() {
        let h = HandModel::from_toml(FIVE_FINGER_HAND_TOML).unwrap();
        assert_eq!(h.n_fingers(), 5);
        assert_eq!(h.finger(FingerId::LITTLE).links, [36.0, 20.0, 15.0]);
    }

    #[test]
    fn frames_are_the_joint_rotations_composed() {
        use nalgebra::Vector3;
        let h = hand();
        let mut rng = crate::rng::Rng::new(7);
        for m in h.fingers() {
            for _ in 0..50 {
                let q = [0, 1, 2].map(|k| {
                    let [lo, hi] = m.limits[k];
                    lo + rng.uniform() * (hi - lo)
                });
                let ry = |a: f64| *Rotation3::from_axis_angle(&Vector3::y_axis(), a).matrix();
                let r0 = m.base_rotation
                    * *Rotation3::from_axis_angle(&Vector3::z_axis(), q[0]).matrix();
                let r1 = r0 * ry(q[1]);
                let r2 = r1 * ry(q[2]);
                let r3 = r2 * ry(m.dip_ratio * q[2]);
                let tip = m.base_position
                    + r1.column(0) * m.links[0]
                    + r2.column(0) * m.links[1]
                    + r3.column(0) * m.links[2];
                let fr = m.frames(&q);
                assert!((fr.tip - tip).norm() < 1e-12, "{q:?}");
                for (a, b) in fr.link_rotations.iter().zip([r1, r2, r3]) {
                    assert!((a - b).norm() < 1e-12, "{q:?}");
                }
                assert!((fr.abduction_rotation - r0).norm() < 1e-12);
            }
        }
    }

    #[test]
    fn link_masses_are_those_of_the_capsules_and_the_fingertip_ball() {
        use std::f64::consts::PI;
        let h = hand();
        let m = h.finger(FingerId::THUMB);
        let lm = m.link_masses();
        // proximal: a 40 mm capsule of radius 8 mm at 1000 kg/m³
        let cap = (PI * 64.0 * 40.0 + 4.0 / 3.0 * PI * 512.0) * 1e-6;
        assert!((lm[0].mass_kg - cap).abs() < 1e-12, "{:?}", lm[0]);
        assert!((lm[0].com_mm - 20.0).abs() < 1e-12);
        // distal: stub plus the 10 mm fingertip ball at its end pulls the centre outward
        assert!(lm[2].com_mm > 0.5 * m.links[2] && lm[2].com_mm < m.links[2]);
        let total: f64 = lm.iter().map(|l| l.mass_kg).sum();
        assert!((0.015..0.04).contains(&total), "thumb {total} kg");
        for rho in ["-1.0", "0.0", "nan"] {
            let bad = DEFAULT_HAND_TOML.replacen(
                "link_radius_mm = 8.0",
                &format!("link_radius_mm = 8.0\nlink_density_kg_m3 = {rho}"),
                1,
            );
            assert!(
                HandModel::from_toml(&bad).is_err(),
                "density {rho} accepted"
            );
        }
        let ok = DEFAULT_HAND_TOML.replacen(
            "link_radius_mm = 8.0",
            "link_radius_mm = 8.0\nlink_density_kg_m3 = 500.0",
            1,
        );
        let light = HandModel::from_toml(&ok).unwrap();
        let half = light.finger(FingerId::THUMB).link_masses()[0].mass_kg;
        assert!((half - 0.5 * cap).abs() < 1e-12);
    }

    #[test]
    fn default_hand_loads_with_three_fingers() {
        let h = hand();
        assert_eq!(h.n_fingers(), 3);
        assert_eq!(h.finger(FingerId::THUMB).id, FingerId::THUMB);
        assert!((h.finger(FingerId::INDEX).contact_radius() - 10.0).abs() < 1e-12);
    }

    #[test]
    fn thumb_opposes_index_and_middle() {
        // At mid-range flexion the thumb tip and the index/middle tips face each other across
        // a gap the size of a screwdriver grip (10 to 80 mm), below the palm.
        let h = hand();
        let q = [0.0, 0.6, 0.6];
        let th = h.finger(FingerId::THUMB).fk(&q);
        for f in [FingerId::INDEX, FingerId::MIDDLE] {
            let tip = h.finger(f).fk(&q);
            let gap = (tip - th).norm();
            assert!((10.0..80.0).contains(&gap), "{f}: gap {gap}");
            assert!(tip.z < 0.0 && th.z < 0.0, "tips below the palm");
        }
    }

    #[test]
    fn rejects_bad_descriptions() {
        let bad_len = DEFAULT_HAND_TOML.replacen("link_lengths_mm = [", "link_lengths_mm = [-", 1);
        assert!(matches!(
            HandModel::from_toml(&bad_len),
            Err(HandError::Invalid { .. })
        ));
        let unknown = DEFAULT_HAND_TOML.replacen("name = \"thumb\"", "name = \"toe\"", 1);
        assert!(matches!(
            HandModel::from_toml(&unknown),
            Err(HandError::UnknownFinger { .. })
        ));
        let extra = format!("{DEFAULT_HAND_TOML}\nsurprise = 1\n");
        assert!(matches!(
            HandModel::from_toml(&extra),
            Err(HandError::Parse(_))
        ));
        let dup = DEFAULT_HAND_TOML.replacen("name = \"index\"", "name = \"thumb\"", 1);
        assert!(matches!(
            HandModel::from_toml(&dup),
            Err(HandError::DuplicateFinger(_))
        ));
    }

    #[test]
    fn four_finger_hand_is_possible() {
        let mut spec: HandSpec = toml::from_str(DEFAULT_HAND_TOML).unwrap();
        let mut ring = spec.fingers[2].clone();
        ring.name = "ring".into();
        ring.base_position_mm[1] -= 20.0;
        spec.fingers.push(ring);
        let h = HandModel::from_spec(&spec).unwrap();
        assert_eq!(h.n_fingers(), 4);
        assert_eq!(h.finger(FingerId::RING).id, FingerId::RING);
    }

    proptest! {
        #[test]
        fn jacobian_matches_finite_differences(
            f in 0usize..3, a in -0.3f64..0.3, b in -0.1f64..1.5, c in 0.0f64..1.7
        ) {
            let h = hand();
            let m = h.finger(FingerId::new(f).unwrap());
            let q = [a, b, c];
            let (_, j) = m.fk_jacobian(&q);
            let eps = 1e-6;
            for k in 0..3 {
                let mut qp = q; qp[k] += eps;
                let mut qm = q; qm[k] -= eps;
                let num = (m.fk(&qp) - m.fk(&qm)) / (2.0 * eps);
                let err = (num - j.column(k)).norm();
                prop_assert!(err < 1e-5, "column {} error {}", k, err);
            }
        }

        #[test]
        fn link_rotations_are_rotations(a in -0.3f64..0.3, b in -0.1f64..1.5, c in 0.0f64..1.7) {
            let h = hand();
            let fr = h.finger(FingerId::THUMB).frames(&[a, b, c]);
            for r in fr.link_rotations {
                prop_assert!((r.transpose() * r - Mat3::identity()).norm() < 1e-12);
                prop_assert!((r.determinant() - 1.0).abs() < 1e-12);
            }
        }
    }
}
