//! Localization and pre-processing on the real NYU test frame 1.

use kinehand_data::{read_labels, require_data};
use kinehand_depth::localize::{LocalizeConfig, Localizer};
use kinehand_depth::preprocess::{Crop, CubeConfig, Preprocessor};
use kinehand_depth::{DepthFrame, Intrinsics};
use kinehand_hand::joint_map::DatasetFormat;
use nalgebra::Vector3;

/// NYU frame 1 (RGB PNG, depth = G·256 + B) and its 14 labelled points.
fn nyu_frame_1() -> (DepthFrame, Vec<Vector3<f64>>) {
    let dir = require_data("nyu");
    let img = image::open(dir.join("depth_1_0000001.png"))
        .expect("the shared NYU frame (set KINEHAND_DATA)")
        .to_rgb8();
    let mut f = DepthFrame::empty(Intrinsics::NYU, 1.0);
    for (i, p) in img.pixels().enumerate() {
        f.pixels[i] = u16::from(p[1]) * 256 + u16::from(p[2]);
    }
    let labels = read_labels(DatasetFormat::Nyu, &dir.join("test_labels_uvd.txt")).unwrap();
    (f, labels.frame(0).to_vec())
}

#[test]
fn automatic_localization_finds_the_hand_of_nyu_frame_1() {
    let (frame, points) = nyu_frame_1();
    let palm = points[13];
    let com = Localizer::new(LocalizeConfig::default())
        .automatic(&frame)
        .unwrap();
    let err = (com - palm).norm();
    eprintln!("automatic COM {com:?}, palm {palm:?}, {err:.1} mm");
    assert!(
        err < 40.0,
        "automatic COM {err:.1} mm from the labelled palm centre"
    );
}

#[test]
fn localization_from_the_labels_lands_on_the_hand() {
    let (frame, points) = nyu_frame_1();
    let mut loc = Localizer::new(LocalizeConfig::default());
    let com = loc.centre_from_joints(&frame, &points).unwrap();
    // The paper's centre: the middle of the joints' image box, at the depth of the hand's
    // depth cluster.
    let k = Intrinsics::NYU;
    let uv: Vec<Vector3<f64>> = points.iter().map(|p| k.xyz_to_uvd(p)).collect();
    let (u0, u1) = uv
        .iter()
        .fold((f64::MAX, f64::MIN), |(a, b), p| (a.min(p.x), b.max(p.x)));
    let (v0, v1) = uv
        .iter()
        .fold((f64::MAX, f64::MIN), |(a, b), p| (a.min(p.y), b.max(p.y)));
    let c = k.xyz_to_uvd(&com);
    assert!((c.x - 0.5 * (u0 + u1)).abs() < 1e-6 && (c.y - 0.5 * (v0 + v1)).abs() < 1e-6);
    let (zmin, zmax) = points
        .iter()
        .fold((f64::MAX, f64::MIN), |(a, b), p| (a.min(p.z), b.max(p.z)));
    assert!(
        com.z > zmin - 30.0 && com.z < zmax,
        "COM depth {} vs joints {zmin}..{zmax}",
        com.z
    );
    // A COM hint in uvd is taken as given.
    let hint = Localizer::centre_from_uvd(&frame, &Vector3::new(320.0, 240.0, 700.0)).unwrap();
    assert_eq!(hint, Vector3::new(0.0, 0.0, 700.0));
}

#[test]
fn the_nyu_crop_holds_the_hand_and_the_joints_round_trip() {
    let (frame, points) = nyu_frame_1();
    let com = Localizer::new(LocalizeConfig::default())
        .automatic(&frame)
        .unwrap();
    let mut pre = Preprocessor::new(CubeConfig::default());
    let mut crop = Crop::new(CubeConfig::default());
    pre.run(&frame, &com, &mut crop).unwrap();
    let n = 176;
    for (i, p) in points.iter().enumerate() {
        let c = crop.geometry.camera_to_cube(p);
        let g = crop.geometry.cube_to_grid(&c);
        assert!(
            g.x > 0.0 && g.x < n as f64 && g.y > 0.0 && g.y < n as f64,
            "point {i} at {g:?}"
        );
        let value = crop.image[g.y as usize * n + g.x as usize];
        eprintln!(
            "point {i}: joint z {:.1} surface {:.1}",
            c.z,
            f64::from(value) * 150.0
        );
        assert!(value < 1.0, "point {i} lands on background");
        let back = crop
            .geometry
            .cube_to_camera(&crop.geometry.grid_to_cube(&g));
        assert!((back - p).norm() < 0.5);
    }
    let fg = crop.image.iter().filter(|&&v| v < 1.0).count();
    eprintln!("{fg} foreground pixels");
    assert!(fg > 2000 && fg < n * n / 2, "{fg} foreground pixels");
}
