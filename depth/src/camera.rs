//! Pinhole intrinsics and the uvd ↔ xyz conversions.
//!
//! kinehand's camera frame: x right, y down, z forward, millimetres. The NYU label files use
//! fy = −587.07 (y up); kinehand uses +587.07 with y down for every dataset, which gives the
//! same 3D distances (both sides of an error flip together).

use nalgebra::Vector3;
use serde::{Deserialize, Serialize};

#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Intrinsics {
    pub fx: f64,
    pub fy: f64,
    pub cx: f64,
    pub cy: f64,
    pub width: u32,
    pub height: u32,
}

impl Intrinsics {
    /// BigHand 2.2M / HANDS 2017.
    pub const HANDS17: Intrinsics = Intrinsics {
        fx: 475.065948,
        fy: 475.065857,
        cx: 315.944855,
        cy: 245.287079,
        width: 640,
        height: 480,
    };
    /// NYU (Kinect v1), with y down.
    pub const NYU: Intrinsics = Intrinsics {
        fx: 588.03,
        fy: 587.07,
        cx: 320.0,
        cy: 240.0,
        width: 640,
        height: 480,
    };
    /// ICVL (Creative Interactive Gesture Camera).
    pub const ICVL: Intrinsics = Intrinsics {
        fx: 240.99,
        fy: 240.96,
        cx: 160.0,
        cy: 120.0,
        width: 320,
        height: 240,
    };
    /// MSRA 2015.
    pub const MSRA: Intrinsics = Intrinsics {
        fx: 241.42,
        fy: 241.42,
        cx: 160.0,
        cy: 120.0,
        width: 320,
        height: 240,
    };

    /// Pixel (u, v) at depth d (mm) → camera point (mm).
    pub fn uvd_to_xyz(&self, u: f64, v: f64, d: f64) -> Vector3<f64> {
        Vector3::new((u - self.cx) * d / self.fx, (v - self.cy) * d / self.fy, d)
    }

    /// Camera point (mm) → pixel (u, v) and depth (mm).
    pub fn xyz_to_uvd(&self, p: &Vector3<f64>) -> Vector3<f64> {
        Vector3::new(
            p.x * self.fx / p.z + self.cx,
            p.y * self.fy / p.z + self.cy,
            p.z,
        )
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn uvd_round_trip() {
        for k in [
            Intrinsics::NYU,
            Intrinsics::ICVL,
            Intrinsics::MSRA,
            Intrinsics::HANDS17,
        ] {
            let p = k.uvd_to_xyz(100.5, 37.25, 612.0);
            let q = k.xyz_to_uvd(&p);
            assert!((q - Vector3::new(100.5, 37.25, 612.0)).norm() < 1e-9);
        }
    }

    #[test]
    fn the_principal_point_is_on_the_optical_axis() {
        let p = Intrinsics::NYU.uvd_to_xyz(320.0, 240.0, 700.0);
        assert_eq!(p, Vector3::new(0.0, 0.0, 700.0));
        // y grows downward: a pixel below the centre has y > 0.
        assert!(Intrinsics::NYU.uvd_to_xyz(320.0, 300.0, 700.0).y > 0.0);
    }
}
