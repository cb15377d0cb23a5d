//! Depth frames: `u16` pixels, row-major, with the sensor's intrinsics and depth unit.

use crate::camera::Intrinsics;
use serde::{Deserialize, Serialize};

/// One depth frame. `pixels[v * width + u]`; 0 means no measurement.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct DepthFrame {
    pub intrinsics: Intrinsics,
    /// Millimetres per depth unit (1.0 for NYU, ICVL, BigHand).
    pub depth_unit_mm: f64,
    pub pixels: Vec<u16>,
}

impl DepthFrame {
    /// An empty (all 0) frame of the intrinsics' size.
    pub fn empty(intrinsics: Intrinsics, depth_unit_mm: f64) -> Self {
        let n = intrinsics.width as usize * intrinsics.height as usize;
        DepthFrame {
            intrinsics,
            depth_unit_mm,
            pixels: vec![0; n],
        }
    }

    pub fn width(&self) -> usize {
        self.intrinsics.width as usize
    }

    pub fn height(&self) -> usize {
        self.intrinsics.height as usize
    }

    /// Depth in mm at pixel (u, v); `None` where there is no measurement or outside.
    pub fn depth_mm(&self, u: usize, v: usize) -> Option<f64> {
        if u >= self.width() || v >= self.height() {
            return None;
        }
        match self.pixels[v * self.width() + u] {
            0 => None,
            d => Some(f64::from(d) * self.depth_unit_mm),
        }
    }
}
