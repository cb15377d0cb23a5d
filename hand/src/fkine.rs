//! Forward kinematics (FKINE): Λ → 21 joints, single and batched, with the Jacobian
//! ∂joints/∂Λ for inverse kinematics.
//!
//! `j = T_BASE(b) · T_VEC,i(v_i) · Π_n T_DH,n(θ_i,n, r_i,n) · (0, 0, 0, 1)ᵀ` (paper eq. 5):
//! the DH chains of [`crate::dh`] run in the hand-base frame, moved to the finger base by
//! v_i and to the camera by the base pose b. Nothing is allocated per call.

use crate::dh::{self, ChainDef};
use crate::error::{HandError, Result};
use crate::joints::{Finger, Joint, N_JOINTS};
use crate::params::{self, HandParams, N_PARAMS};
use nalgebra::{Matrix3, Vector3};

/// 21 joint positions, mm, in HANDS 2017 order.
pub type Joints = [Vector3<f64>; N_JOINTS];

/// The kinematic frames of the bones from [`HandModel::fkine_frames`], camera (or whatever Λ's
/// base lives in) coordinates, per digit (T, I, M, R, P) and bone (proximal to distal).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct BoneFrames {
    /// The unit direction of each bone, from its proximal joint to its distal one.
    pub direction: [[Vector3<f64>; 3]; 5],
    /// The unit axis the bone flexes about: a positive flexion angle turns the bone's
    /// direction toward `axis × direction` (the palm side).
    pub flexion_axis: [[Vector3<f64>; 3]; 5],
    /// The hand base's rotation R(b_r): its columns are the hand-base axes (DESIGN.md §2:
    /// +x toward the fingers, +y toward the thumb of a right hand, +z out of the back).
    pub base_rotation: Matrix3<f64>,
}

impl Default for BoneFrames {
    fn default() -> Self {
        BoneFrames {
            direction: [[Vector3::zeros(); 3]; 5],
            flexion_axis: [[Vector3::zeros(); 3]; 5],
            base_rotation: Matrix3::identity(),
        }
    }
}

/// ∂joint_j / ∂Λ_k, indexed `[j][k]`.
#[derive(Clone)]
pub struct Jacobian(pub [[Vector3<f64>; N_PARAMS]; N_JOINTS]);

impl Jacobian {
    pub fn zeros() -> Box<Jacobian> {
        Box::new(Jacobian([[Vector3::zeros(); N_PARAMS]; N_JOINTS]))
    }
}

#[derive(Debug, Clone, Copy)]
struct RowConst {
    cos_offset: f64,
    sin_offset: f64,
    cos_alpha: f64,
    sin_alpha: f64,
    d_mm: f64,
    bone: Option<usize>,
}

#[derive(Debug, Clone, Copy)]
struct ChainConst {
    base_rotation: Matrix3<f64>,
    base_is_identity: bool,
    rows: [RowConst; 5],
    joint_rows: [usize; 3],
}

impl From<ChainDef> for ChainConst {
    fn from(c: ChainDef) -> Self {
        let rows = c.rows.map(|r| RowConst {
            cos_offset: r.theta_offset_rad.cos(),
            sin_offset: r.theta_offset_rad.sin(),
            cos_alpha: r.alpha_rad.cos(),
            sin_alpha: r.alpha_rad.sin(),
            d_mm: r.d_mm,
            bone: r.bone,
        });
        ChainConst {
            base_rotation: c.base_rotation,
            base_is_identity: c.base_rotation == Matrix3::identity(),
            rows,
            joint_rows: c.joint_rows,
        }
    }
}

/// The kinematic hand model: the five DH chains with their constants precomputed.
#[derive(Debug, Clone, Copy)]
pub struct HandModel {
    chains: [ChainConst; 5],
}

impl Default for HandModel {
    fn default() -> Self {
        Self::with_thumb(dh::THUMB_REST_DIRECTION_RAD, dh::THUMB_PRONATION_RAD)
    }
}

impl HandModel {
    /// The kinehand model with a different thumb rest direction and pronation (for studies of
    /// the model itself; everything else uses [`HandModel::default`]).
    pub fn with_thumb(direction_rad: f64, pronation_rad: f64) -> Self {
        HandModel {
            chains: Finger::ALL.map(|f| dh::chain(f, direction_rad, pronation_rad).into()),
        }
    }

    /// Λ → 21 joints (mm).
    pub fn fkine(&self, p: &HandParams) -> Joints {
        let mut out = [Vector3::zeros(); N_JOINTS];
        self.forward(&p.0, &mut out, None, None);
        out
    }

    /// Λ → 21 joints into a caller's buffer.
    pub fn fkine_into(&self, p: &[f64; N_PARAMS], out: &mut Joints) {
        self.forward(p, out, None, None);
    }

    /// Λ → 21 joints and the frames of the bones (their directions and flexion axes from the
    /// same chain products), for joint orientations.
    pub fn fkine_frames(&self, p: &HandParams, out: &mut Joints, frames: &mut BoneFrames) {
        self.forward(&p.0, out, None, Some(frames));
    }

    /// Λ → 21 joints and ∂joints/∂Λ.
    pub fn fkine_with_jacobian(&self, p: &HandParams, out: &mut Joints, jac: &mut Jacobian) {
        for row in jac.0.iter_mut() {
            row.fill(Vector3::zeros());
        }
        self.forward(&p.0, out, Some(jac), None);
    }

    /// A batch of hands: `params` holds B × 61 values, `joints` receives B × 63 (x, y, z per
    /// joint, HANDS 2017 order).
    pub fn fkine_batch(&self, params: &[f64], joints: &mut [f64]) -> Result<()> {
        let batch = check_batch(params.len(), joints.len())?;
        let mut out = [Vector3::zeros(); N_JOINTS];
        for b in 0..batch {
            let p: &[f64; N_PARAMS] = params[b * N_PARAMS..(b + 1) * N_PARAMS]
                .try_into()
                .expect("slice length checked");
            self.forward(p, &mut out, None, None);
            for (j, v) in out.iter().enumerate() {
                joints[b * 63 + 3 * j..b * 63 + 3 * j + 3].copy_from_slice(v.as_slice());
            }
        }
        Ok(())
    }

    /// [`HandModel::fkine_batch`] for `f32` buffers (network outputs), computed in `f64`.
    pub fn fkine_batch_f32(&self, params: &[f32], joints: &mut [f32]) -> Result<()> {
        let batch = check_batch(params.len(), joints.len())?;
        let mut p = [0.0f64; N_PARAMS];
        let mut out = [Vector3::zeros(); N_JOINTS];
        for b in 0..batch {
            for (dst, src) in p.iter_mut().zip(&params[b * N_PARAMS..(b + 1) * N_PARAMS]) {
                *dst = f64::from(*src);
            }
            self.forward(&p, &mut out, None, None);
            for (j, v) in out.iter().enumerate() {
                for c in 0..3 {
                    joints[b * 63 + 3 * j + c] = v[c] as f32;
                }
            }
        }
        Ok(())
    }

    fn forward(
        &self,
        p: &[f64; N_PARAMS],
        out: &mut Joints,
        mut jac: Option<&mut Jacobian>,
        mut frames: Option<&mut BoneFrames>,
    ) {
        let t = Vector3::new(p[0], p[1], p[2]);
        let phi = Vector3::new(p[3], p[4], p[5]);
        let rb = rotation_from_axis_angle(&phi);
        if let Some(f) = frames.as_deref_mut() {
            f.base_rotation = rb;
        }

        let wrist_slot = params::vector_index(params::WRIST_VECTOR_SLOT);
        let vw = Vector3::new(p[wrist_slot], p[wrist_slot + 1], p[wrist_slot + 2]);
        out[Joint::W.index()] = t + rb * vw;
        if let Some(jac) = jac.as_deref_mut() {
            set_block(&mut jac.0[Joint::W.index()], wrist_slot, &rb);
        }

        for finger in Finger::ALL {
            let chain = &self.chains[finger.index()];
            let slot = params::vector_slot(finger);
            let v = match slot {
                Some(s) => {
                    let i = params::vector_index(s);
                    Vector3::new(p[i], p[i + 1], p[i + 2])
                }
                None => Vector3::zeros(),
            };
            let mut pos = t + rb * v;
            let rot0 = if chain.base_is_identity {
                rb
            } else {
                rb * chain.base_rotation
            };
            let (mut x, mut y, mut z) = (
                rot0.column(0).into_owned(),
                rot0.column(1).into_owned(),
                rot0.column(2).into_owned(),
            );
            let base = finger.base_joint().index();
            let chain_joints = finger.chain_joints().map(|j| j.index());
            out[base] = pos;

            // Per row: rotation axis and pivot (for ∂/∂θ) and bone direction (for ∂/∂r).
            let mut axes = [Vector3::zeros(); 5];
            let mut pivots = [Vector3::zeros(); 5];
            let mut bone_dirs = [Vector3::zeros(); 5];
            let want_jac = jac.is_some();
            let mut k = 0;
            for (n, row) in chain.rows.iter().enumerate() {
                if want_jac {
                    axes[n] = z;
                    pivots[n] = pos;
                }
                let (st, ct) = sin_cos(p[params::angle_index(finger, n)]);
                let c = ct * row.cos_offset - st * row.sin_offset;
                let s = st * row.cos_offset + ct * row.sin_offset;
                let a0 = x * c + y * s;
                let a1 = y * c - x * s;
                if let Some(b) = row.bone {
                    pos += a0 * p[params::bone_index(finger, b)];
                    // The row rotates about z (its axis before the update below) and its
                    // bone runs along a0.
                    if let Some(f) = frames.as_deref_mut() {
                        f.direction[finger.index()][b] = a0;
                        f.flexion_axis[finger.index()][b] = z;
                    }
                }
                if row.d_mm != 0.0 {
                    pos += z * row.d_mm;
                }
                if want_jac {
                    bone_dirs[n] = a0;
                }
                let r1 = a1 * row.cos_alpha + z * row.sin_alpha;
                let r2 = z * row.cos_alpha - a1 * row.sin_alpha;
                (x, y, z) = (a0, r1, r2);
                if k < 3 && chain.joint_rows[k] == n {
                    out[chain_joints[k]] = pos;
                    k += 1;
                }
            }

            if let Some(jac) = jac.as_deref_mut() {
                if let Some(s) = slot {
                    let vi = params::vector_index(s);
                    set_block(&mut jac.0[base], vi, &rb);
                    for &j in &chain_joints {
                        set_block(&mut jac.0[j], vi, &rb);
                    }
                }
                for (k, &j) in chain_joints.iter().enumerate() {
                    let last_row = chain.joint_rows[k];
                    for n in 0..=last_row {
                        jac.0[j][params::angle_index(finger, n)] =
                            axes[n].cross(&(out[j] - pivots[n]));
                        if let Some(b) = chain.rows[n].bone {
                            jac.0[j][params::bone_index(finger, b)] = bone_dirs[n];
                        }
                    }
                }
            }
        }

        if let Some(jac) = jac {
            let jl = left_jacobian_so3(&phi);
            for (j, row) in jac.0.iter_mut().enumerate() {
                let rel = out[j] - t;
                let d_phi = -rel.cross_matrix() * jl;
                for c in 0..3 {
                    row[c] = Vector3::ith(c, 1.0);
                    row[3 + c] = d_phi.column(c).into_owned();
                }
            }
        }
    }
}

/// sin and cos of an angle, to within a few ulp of `f64::sin_cos`: a Cody–Waite reduction
/// to [−π/4, π/4] and the fdlibm kernel polynomials. The 25 calls are most of FKINE's time
/// and libm's general `sincos` costs about twice as much; huge or non-finite angles take the
/// libm path.
#[inline]
#[allow(clippy::excessive_precision)] // fdlibm's coefficients, as published
pub fn sin_cos(x: f64) -> (f64, f64) {
    const PIO2_HI: f64 = 1.570_796_326_734_125_6;
    const PIO2_LO: f64 = 6.077_100_506_506_192e-11;
    const TWO_OVER_PI: f64 = std::f64::consts::FRAC_2_PI;
    if x.is_nan() || x.abs() >= 1.0e5 {
        return x.sin_cos();
    }
    // Round to the nearest quadrant with the 1.5·2⁵² trick (no libm call, no SSE4.1 needed).
    const MAGIC: f64 = 6_755_399_441_055_744.0;
    let shifted = x * TWO_OVER_PI + MAGIC;
    let quadrant = shifted.to_bits() & 3;
    let k = shifted - MAGIC;
    let r = (x - k * PIO2_HI) - k * PIO2_LO;
    let z = r * r;
    let s = r + r
        * z
        * (-1.666_666_666_666_663_2e-1
            + z * (8.333_333_333_322_49e-3
                + z * (-1.984_126_982_985_795e-4
                    + z * (2.755_731_370_707_006_8e-6
                        + z * (-2.505_076_025_340_686_3e-8 + z * 1.589_690_995_211_55e-10)))));
    let c = 1.0 - 0.5 * z
        + z * z
            * (4.166_666_666_666_660_2e-2
                + z * (-1.388_888_888_887_411e-3
                    + z * (2.480_158_728_947_673e-5
                        + z * (-2.755_731_435_139_066_3e-7
                            + z * (2.087_572_321_298_175e-9 + z * -1.135_964_755_778_819_5e-11)))));
    // Quadrant q: bit 0 swaps sin and cos (negating the new cos), bit 1 negates both.
    let (s, c) = if quadrant & 1 == 0 { (s, c) } else { (c, -s) };
    let sign = if quadrant & 2 == 0 { 1.0 } else { -1.0 };
    (s * sign, c * sign)
}

/// Rodrigues' formula, the same rotation as `Rotation3::new`.
fn rotation_from_axis_angle(phi: &Vector3<f64>) -> Matrix3<f64> {
    let theta2 = phi.norm_squared();
    let k = phi.cross_matrix();
    let (a, b) = if theta2 < 1e-12 {
        (1.0 - theta2 / 6.0, 0.5 - theta2 / 24.0)
    } else {
        let theta = theta2.sqrt();
        let (s, c) = sin_cos(theta);
        (s / theta, (1.0 - c) / theta2)
    };
    Matrix3::identity() + k * a + k * k * b
}

fn set_block(row: &mut [Vector3<f64>; N_PARAMS], start: usize, m: &Matrix3<f64>) {
    for c in 0..3 {
        row[start + c] = m.column(c).into_owned();
    }
}

fn check_batch(params_len: usize, joints_len: usize) -> Result<usize> {
    if params_len % N_PARAMS != 0 || joints_len != params_len / N_PARAMS * 3 * N_JOINTS {
        return Err(HandError::BatchShape {
            params_len,
            joints_len,
        });
    }
    Ok(params_len / N_PARAMS)
}

/// The left Jacobian of SO(3): `Exp(φ + δ) ≈ Exp(J_l(φ) δ) · Exp(φ)`.
pub fn left_jacobian_so3(phi: &Vector3<f64>) -> Matrix3<f64> {
    let theta2 = phi.norm_squared();
    let k = phi.cross_matrix();
    let (a, b) = if theta2 < 1e-10 {
        (0.5 - theta2 / 24.0, 1.0 / 6.0 - theta2 / 120.0)
    } else {
        let theta = theta2.sqrt();
        (
            (1.0 - theta.cos()) / theta2,
            (theta - theta.sin()) / (theta2 * theta),
        )
    };
    Matrix3::identity() + k * a + k * k * b
}

#[cfg(test)]
mod tests {
    #[test]
    fn fast_sin_cos_agrees_with_libm() {
        let mut worst: f64 = 0.0;
        for i in 0..200_001 {
            let x = -100.0 + i as f64 * 1e-3;
            let (s, c) = super::sin_cos(x);
            worst = worst.max((s - x.sin()).abs()).max((c - x.cos()).abs());
        }
        assert!(worst < 1e-14, "worst {worst}");
        for x in [f64::NAN, f64::INFINITY, 1e9] {
            let (s, _) = super::sin_cos(x);
            assert!(s.to_bits() == x.sin().to_bits() || (s.is_nan() && x.sin().is_nan()));
        }
    }
}
