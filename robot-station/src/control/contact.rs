//! Contact sensing from a fingertip 6-axis wrench: the spherical-fingertip solution of
//! intrinsic contact sensing (Bicchi 1990, the paper's ref. [19]).
//!
//! The sensor measures the wrench `(f, m)` that the environment exerts on the fingertip, in
//! the sensor frame, with moments (N·mm) about the sensor origin. The fingertip is a sphere
//! of radius `R` centred at `o`. A soft-finger contact at the surface point `c = o + R u`
//! with outward unit normal `u` transmits a force `f` and a torsional moment `τ u`:
//!
//! ```text
//!   m = c × f + τ u        with m' = m − o × f:   m' = R u × f + τ u
//! ```
//!
//! Write `u = a f̂ + b ĝ + c ĥ` with `f̂ = f/|f|`, `ĝ` along the part of `m'` normal to `f`,
//! `ĥ = f̂ × ĝ`, and `μ = m'·f̂`, `ν = |m' − μ f̂|`, `F = R |f|`. Projecting on the three axes:
//! `τ a = μ`, `F c + τ b = ν`, `−F b + τ c = 0`, so `c = νF/(F²+τ²)`, `b = τν/(F²+τ²)`, and the
//! unit norm of `u` gives `τ⁴ + τ²(F² − μ² − ν²) − μ²F² = 0`, one non-negative root in `τ²`.
//! The sign is fixed by a pushing contact: the force on the finger points into it, `u·f < 0`,
//! so `a < 0` and `sign τ = −sign μ`. Everything is closed-form; no division by a quantity
//! that can vanish except `|f|`, which is checked first.

use dexlink_common::Vec3;

/// Wrench the environment exerts on a fingertip, in its sensor frame.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct Wrench {
    /// N.
    pub force: Vec3,
    /// N·mm, about the sensor origin.
    pub torque: Vec3,
}

/// Result of contact sensing, in the sensor frame.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct ContactEstimate {
    /// Contact point on the sphere, mm.
    pub point: Vec3,
    /// Unit contact normal, from the finger toward the object (outward from the fingertip).
    pub normal: Vec3,
    /// Normal force pressing the finger, N (≥ 0).
    pub normal_force: f64,
    /// Torsional moment about the normal, N·mm.
    pub torsion: f64,
}

/// Below this force magnitude (N) a wrench carries no usable contact information.
pub const MIN_FORCE_N: f64 = 1e-6;

/// Locate the contact on a spherical fingertip of radius `radius` (mm) centred at `center`
/// (sensor frame). `None` when the force is too small to say anything.
pub fn sense_sphere(w: &Wrench, center: &Vec3, radius: f64) -> Option<ContactEstimate> {
    let f = w.force;
    let fnorm = f.norm();
    if !(fnorm > MIN_FORCE_N) || !w.torque.iter().all(|v| v.is_finite()) {
        return None;
    }
    let m = w.torque - center.cross(&f);
    let fh = f / fnorm;
    let mu = m.dot(&fh);
    let mperp = m - fh * mu;
    let nu = mperp.norm();
    // ĝ: along the normal part of the moment; any unit vector normal to f when it vanishes.
    let gh = if nu > 1e-12 * (1.0 + mu.abs()) {
        mperp / nu
    } else {
        any_perpendicular(&fh)
    };
    let hh = fh.cross(&gh);
    let big_f = radius * fnorm;
    let p = big_f * big_f - mu * mu - nu * nu;
    // s = τ², the non-negative root; written to avoid cancellation when p > 0.
    let disc = (p * p + 4.0 * mu * mu * big_f * big_f).sqrt();
    let s = if p > 0.0 {
        2.0 * mu * mu * big_f * big_f / (p + disc)
    } else {
        0.5 * (disc - p)
    };
    let tau_abs = s.sqrt();
    let tau = if mu > 0.0 { -tau_abs } else { tau_abs };
    let den = big_f * big_f + s;
    let c = nu * big_f / den;
    let b = tau * nu / den;
    // Pushing contact: a < 0. Clamp round-off (and inconsistent, noisy wrenches) into the sphere.
    let a = -(1.0 - b * b - c * c).max(0.0).sqrt();
    let u = (fh * a + gh * b + hh * c).normalize();
    Some(ContactEstimate {
        point: center + u * radius,
        normal: u,
        normal_force: (-f.dot(&u)).max(0.0),
        torsion: m.dot(&u),
    })
}

/// A unit vector perpendicular to the unit vector `v`.
pub fn any_perpendicular(v: &Vec3) -> Vec3 {
    let helper = if v.x.abs() < 0.9 {
        Vec3::x()
    } else {
        Vec3::y()
    };
    v.cross(&helper).normalize()
}

/// On/off contact detection with hysteresis on the normal force.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct ContactHysteresis {
    pub on_n: f64,
    pub off_n: f64,
}

impl ContactHysteresis {
    pub fn update(&self, was_on: bool, normal_force: Option<f64>) -> bool {
        match normal_force {
            None => false,
            Some(fnrm) if was_on => fnrm >= self.off_n,
            Some(fnrm) => fnrm >= self.on_n,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    fn unit(theta: f64, phi: f64) -> Vec3 {
        Vec3::new(
            phi.cos() * theta.sin(),
            phi.sin() * theta.sin(),
            theta.cos(),
        )
    }

    /// A contact wrench at a point of the sphere with a force inside a friction cone.
    fn wrench_at(center: Vec3, r: f64, u: Vec3, fn_: f64, ft: Vec3, tau: f64) -> Wrench {
        let ft = ft - u * ft.dot(&u);
        let f = -u * fn_ + ft;
        let c = center + u * r;
        Wrench {
            force: f,
            torque: c.cross(&f) + u * tau,
        }
    }

    proptest! {
        #[test]
        fn recovers_point_normal_and_torsion(
            theta in 0.0f64..std::f64::consts::PI, phi in -3.2f64..3.2,
            fn_ in 0.05f64..20.0, tx in -1.0f64..1.0, ty in -1.0f64..1.0, tz in -1.0f64..1.0,
            tau in -5.0f64..5.0, ox in -5.0f64..5.0, oz in -5.0f64..5.0,
        ) {
            let center = Vec3::new(ox, 0.0, oz);
            let r = 10.0;
            let u = unit(theta, phi);
            // tangential force up to 0.8 of the normal force
            let ft = Vec3::new(tx, ty, tz) * (0.8 * fn_ / 3f64.sqrt());
            let w = wrench_at(center, r, u, fn_, ft, tau);
            let est = sense_sphere(&w, &center, r).unwrap();
            prop_assert!((est.point - (center + u * r)).norm() < 1e-6, "point error {}", (est.point - (center + u * r)).norm());
            prop_assert!((est.normal - u).norm() < 1e-6);
            prop_assert!((est.normal_force - fn_).abs() < 1e-6);
            prop_assert!((est.torsion - tau).abs() < 1e-6);
        }

        #[test]
        fn bounded_under_sensor_noise(
            theta in 0.3f64..2.8, phi in -3.2f64..3.2, fn_ in 1.0f64..10.0,
            n in proptest::collection::vec(-1.0f64..1.0, 6),
        ) {
            let r = 10.0;
            let u = unit(theta, phi);
            let mut w = wrench_at(Vec3::zeros(), r, u, fn_, Vec3::new(0.1, -0.2, 0.05), 0.5);
            // 0.02 N force noise, 0.2 N·mm moment noise: a good fingertip sensor.
            w.force += Vec3::new(n[0], n[1], n[2]) * 0.02;
            w.torque += Vec3::new(n[3], n[4], n[5]) * 0.2;
            let est = sense_sphere(&w, &Vec3::zeros(), r).unwrap();
            prop_assert!(est.point.iter().all(|v| v.is_finite()));
            prop_assert!((est.normal.norm() - 1.0).abs() < 1e-9);
            // |δc| ≲ (|δm| + R|δf|)/|f|: bound it with a factor 3 of margin.
            let bound = 3.0 * (0.2 * 3f64.sqrt() + r * 0.02 * 3f64.sqrt()) / fn_;
            let err = (est.point - u * r).norm();
            prop_assert!(err < bound, "error {} bound {}", err, bound);
        }

        #[test]
        fn degenerate_wrenches_never_nan(
            fx in -1e-3f64..1e-3, mx in -1e3f64..1e3, my in -1e3f64..1e3, big in any::<bool>(),
        ) {
            // Tiny or purely tangential forces, and moments far larger than R|f| allows.
            let f = if big { Vec3::new(fx * 1e3, 0.0, 0.0) } else { Vec3::new(fx, 0.0, 0.0) };
            let w = Wrench { force: f, torque: Vec3::new(mx, my, 0.0) };
            if let Some(e) = sense_sphere(&w, &Vec3::zeros(), 10.0) {
                prop_assert!(e.point.iter().all(|v| v.is_finite()));
                prop_assert!(e.normal_force.is_finite() && e.torsion.is_finite());
                prop_assert!((e.point.norm() - 10.0).abs() < 1e-6);
            }
        }
    }

    #[test]
    fn zero_and_nan_wrenches_are_no_contact() {
        assert!(sense_sphere(&Wrench::default(), &Vec3::zeros(), 10.0).is_none());
        let w = Wrench {
            force: Vec3::new(f64::NAN, 0.0, 1.0),
            torque: Vec3::zeros(),
        };
        assert!(sense_sphere(&w, &Vec3::zeros(), 10.0).is_none());
    }

    #[test]
    fn hysteresis_holds_between_thresholds() {
        let h = ContactHysteresis {
            on_n: 0.3,
            off_n: 0.15,
        };
        assert!(!h.update(false, Some(0.2)));
        assert!(h.update(false, Some(0.35)));
        assert!(h.update(true, Some(0.2)));
        assert!(!h.update(true, Some(0.1)));
        assert!(!h.update(true, None));
    }
}
