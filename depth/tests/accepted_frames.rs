//! Property: a frame that the wire validation accepts (`FrameHeader::validate_frame`) never
//! panics localization or pre-processing, whatever its intrinsics, depth unit, hint and
//! pixels, and every crop it gives is finite and in [−1, 1]. Errors are fine (a clear
//! refusal is the service's `no-hand` or `bad-frame`); panics and NaN crops are not.

use kinehand_depth::camera::Intrinsics;
use kinehand_depth::localize::{LocalizeConfig, Localizer, PixelBox};
use kinehand_depth::preprocess::{Crop, CubeConfig, Preprocessor};
use kinehand_depth::DepthFrame;
use kinehand_proto::{FrameHeader, HandHint, Hint, HintKind, MAX_PRINCIPAL_PX};
use nalgebra::Vector3;
use proptest::prelude::*;

/// A log-uniform value in [lo, hi].
fn log_uniform(lo: f64, hi: f64) -> impl Strategy<Value = f64> {
    (lo.ln()..=hi.ln()).prop_map(f64::exp)
}

#[derive(Debug, Clone)]
enum Pixels {
    Zero,
    Full,
    Random(Vec<u16>),
    /// A disc of this depth (units) on a far wall.
    Blob(u16),
}

fn pixels() -> impl Strategy<Value = Pixels> {
    prop_oneof![
        Just(Pixels::Zero),
        Just(Pixels::Full),
        proptest::collection::vec(any::<u16>(), 64).prop_map(Pixels::Random),
        prop_oneof![Just(1u16), Just(2u16), 100u16..3000, Just(u16::MAX - 1)]
            .prop_map(Pixels::Blob),
    ]
}

fn render(p: &Pixels, w: usize, h: usize) -> Vec<u16> {
    let mut out = vec![0u16; w * h];
    match p {
        Pixels::Zero => {}
        Pixels::Full => out.fill(u16::MAX),
        Pixels::Random(v) => {
            for (i, o) in out.iter_mut().enumerate() {
                *o = v[(i * 7919) % v.len()];
            }
        }
        Pixels::Blob(d) => {
            let (cx, cy, r) = (
                w as f64 / 2.0,
                h as f64 / 2.0,
                (w.min(h) as f64 / 4.0).max(1.0),
            );
            for y in 0..h {
                for x in 0..w {
                    let inside = (x as f64 - cx).powi(2) + (y as f64 - cy).powi(2) <= r * r;
                    out[y * w + x] = if inside { *d } else { d.saturating_mul(2) };
                }
            }
        }
    }
    out
}

fn any_hint_f32() -> impl Strategy<Value = f32> {
    prop_oneof![
        Just(1e-30f32),
        Just(1e9f32),
        Just(f32::MAX),
        Just(f32::MIN_POSITIVE / 2.0),
        Just(0.0f32),
        -2000.0f32..5000.0,
    ]
}

prop_compose! {
    fn frame()(
        (w, h) in prop_oneof![Just((1u32, 1u32)), Just((2, 3)), Just((7, 5)), Just((64, 48)), Just((160, 120))],
        fx in log_uniform(1.0, 1e5),
        fy in log_uniform(1.0, 1e5),
        cx in -MAX_PRINCIPAL_PX..=MAX_PRINCIPAL_PX,
        cy in prop_oneof![Just(0.0), -100.0f64..200.0],
        unit in log_uniform(1e-3, 1e3),
        kind in prop_oneof![Just(0u32), Just(1u32), Just(2u32)],
        hint in [any_hint_f32(), any_hint_f32(), any_hint_f32(), any_hint_f32()],
        p in pixels(),
    ) -> (FrameHeader, Vec<u16>) {
        let mut header = FrameHeader {
            width: w,
            height: h,
            depth_unit_mm: unit as f32,
            hint: HandHint { kind: HintKind(kind), values: hint },
            ..FrameHeader::default()
        };
        header.set_intrinsics(fx, fy, cx, cy);
        let px = render(&p, w as usize, h as usize);
        (header, px)
    }
}

/// The `DepthFrame` the service's receiver makes of an accepted sample.
fn depth_frame(h: &FrameHeader, pixels: &[u16]) -> DepthFrame {
    DepthFrame {
        intrinsics: Intrinsics {
            fx: h.fx,
            fy: h.fy,
            cx: h.cx,
            cy: h.cy,
            width: h.width,
            height: h.height,
        },
        depth_unit_mm: f64::from(h.depth_unit_mm),
        pixels: pixels.to_vec(),
    }
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(400))]

    #[test]
    fn an_accepted_frame_never_panics_localization_or_preprocessing((header, pixels) in frame()) {
        prop_assume!(header.validate_frame(&pixels).is_ok());
        let frame = depth_frame(&header, &pixels);
        let mut localizer = Localizer::new(LocalizeConfig::default());
        let mut pre = Preprocessor::new(CubeConfig::default());
        let mut crop = Crop::new(CubeConfig::default());
        let mut centres = vec![localizer.automatic(&frame).ok()];
        match header.hint.get() {
            Ok(Some(Hint::ComUvd { u, v, depth_mm })) => centres.push(
                Localizer::centre_from_uvd(
                    &frame,
                    &Vector3::new(f64::from(u), f64::from(v), f64::from(depth_mm)),
                )
                .ok(),
            ),
            Ok(Some(Hint::Box { u0, v0, u1, v1 })) => centres.push(
                localizer
                    .centre_from_box(
                        &frame,
                        &PixelBox {
                            u0: f64::from(u0),
                            v0: f64::from(v0),
                            u1: f64::from(u1),
                            v1: f64::from(v1),
                        },
                    )
                    .ok(),
            ),
            _ => {}
        }
        for com in centres.into_iter().flatten() {
            if pre.run(&frame, &com, &mut crop).is_ok() {
                prop_assert!(
                    crop.image.iter().all(|v| v.is_finite() && (-1.0..=1.0).contains(v)),
                    "a crop with values outside [-1, 1] from centre {com:?}"
                );
            }
        }
    }
}
