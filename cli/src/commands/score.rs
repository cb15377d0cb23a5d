//! `kinehand score`: the paper's evaluation (SPEC §6) of a prediction file against a label
//! file of the same format.
//!
//! Both files are label files (one frame a line, per joint u v d) read by
//! [`kinehand_data::read_labels`], which converts uvd to camera millimetres with the dataset's
//! intrinsics. NYU's evaluation uses fy = −587.07 (y up) where kinehand uses +587.07 (y down):
//! both sides of every difference flip together, so the 3D distances are those the public
//! evaluation defines. The error of a joint is its 3D Euclidean distance, mm, computed in f64.
//!
//! Prints the mean over all frames and joints, a per-joint table and a few points of the
//! within-D curve (share of frames whose worst joint is within D mm, D = 0..80); `--out-dir`
//! also writes `score.json` and the curve as `within_d.png`. The last stdout line is
//! `mean error X.XXX mm over N frames`.

use anyhow::{bail, Context, Result};
use clap::{Args, ValueEnum};
use kinehand_data::{read_labels, Labels};
use kinehand_hand::joint_map::DatasetFormat;
use serde::Serialize;
use std::path::{Path, PathBuf};

/// The formats whose label files hold uvd per joint (the evaluation collection's format).
#[derive(Clone, Copy, ValueEnum)]
pub enum ScoreFormat {
    /// NYU: 14 joints per line (Pinky.T … Palm).
    Nyu,
    /// ICVL: 16 joints per line (Palm, then Thumb … Pinky × Root, Mid, Tip), an optional image
    /// path first.
    Icvl,
}

impl From<ScoreFormat> for DatasetFormat {
    fn from(f: ScoreFormat) -> Self {
        match f {
            ScoreFormat::Nyu => DatasetFormat::Nyu,
            ScoreFormat::Icvl => DatasetFormat::Icvl,
        }
    }
}

#[derive(Args)]
pub struct ScoreArgs {
    #[arg(long, value_enum)]
    format: ScoreFormat,
    /// The ground-truth label file (e.g. NYU's `test_labels_uvd.txt`).
    #[arg(long)]
    labels: PathBuf,
    /// The predictions, same format and frame order as the labels.
    #[arg(long)]
    predictions: PathBuf,
    /// Write `score.json` and `within_d.png` here (created if missing). Without it nothing is
    /// written.
    #[arg(long)]
    out_dir: Option<PathBuf>,
}

/// The largest D of the within-D curve, mm (the paper's plots end there).
pub const MAX_D_MM: u32 = 80;

/// The evaluation of one prediction file.
#[derive(Debug, Clone, Serialize)]
pub struct Score {
    pub frames: usize,
    pub joint_names: Vec<String>,
    /// Mean over all frames and joints, mm.
    pub mean_error_mm: f64,
    /// Mean over frames, per joint in label order, mm.
    pub per_joint_mean_mm: Vec<f64>,
    /// `within_d[D]`: share of frames (0..1) whose worst joint error is ≤ D mm, D = 0..=80.
    pub within_d: Vec<f64>,
}

/// Scores `predictions` against `labels` (same format, same frame count).
pub fn score(labels: &Labels, predictions: &Labels, joint_names: &[&str]) -> Result<Score> {
    let (n, m) = (labels.frames(), predictions.frames());
    if n != m {
        bail!("the labels have {n} frames but the predictions have {m}");
    }
    let j = labels.points_per_frame;
    if predictions.points_per_frame != j || joint_names.len() != j {
        bail!(
            "the labels have {j} joints per frame, the predictions {}",
            predictions.points_per_frame
        );
    }
    let mut sum = 0.0;
    let mut per_joint = vec![0.0; j];
    let mut worst = Vec::with_capacity(n);
    for f in 0..n {
        let mut w = 0.0f64;
        for (k, (a, b)) in labels.frame(f).iter().zip(predictions.frame(f)).enumerate() {
            let e = (a - b).norm();
            sum += e;
            per_joint[k] += e;
            w = w.max(e);
        }
        worst.push(w);
    }
    per_joint.iter_mut().for_each(|v| *v /= n as f64);
    let within_d = (0..=MAX_D_MM)
        .map(|d| worst.iter().filter(|&&w| w <= f64::from(d)).count() as f64 / n as f64)
        .collect();
    Ok(Score {
        frames: n,
        joint_names: joint_names.iter().map(|s| s.to_string()).collect(),
        mean_error_mm: sum / (n * j) as f64,
        per_joint_mean_mm: per_joint,
        within_d,
    })
}

#[derive(Serialize)]
struct Report<'a> {
    format: &'static str,
    labels: String,
    predictions: String,
    #[serde(flatten)]
    score: &'a Score,
    /// `[D, share]` pairs of the curve, for plotting elsewhere.
    within_d_mm: Vec<(u32, f64)>,
}

pub fn run(args: ScoreArgs) -> Result<()> {
    let format: DatasetFormat = args.format.into();
    let read = |what: &str, path: &Path| {
        read_labels(format, path)
            .with_context(|| format!("cannot read the {what} file {}", path.display()))
    };
    let labels = read("label", &args.labels)?;
    let predictions = read("prediction", &args.predictions)?;
    if labels.frames() != predictions.frames() {
        bail!(
            "frame counts differ: the labels {} have {} frames, the predictions {} have {}",
            args.labels.display(),
            labels.frames(),
            args.predictions.display(),
            predictions.frames()
        );
    }
    let map = format.joint_map();
    let s = score(&labels, &predictions, &map.dataset_names)?;

    println!(
        "kinehand score: {} labels {}, predictions {}, {} frames × {} joints",
        format.name(),
        args.labels.display(),
        args.predictions.display(),
        s.frames,
        s.joint_names.len()
    );
    println!("{:<12} {:>10}", "joint", "mean mm");
    for (name, e) in s.joint_names.iter().zip(&s.per_joint_mean_mm) {
        println!("{name:<12} {e:>10.3}");
    }
    let points: Vec<String> = (10..=MAX_D_MM)
        .step_by(10)
        .map(|d| format!("{d} mm {:.1}%", 100.0 * s.within_d[d as usize]))
        .collect();
    println!("frames with every joint within D: {}", points.join(", "));

    if let Some(dir) = &args.out_dir {
        std::fs::create_dir_all(dir).with_context(|| format!("cannot create {}", dir.display()))?;
        let report = Report {
            format: format.name(),
            labels: args.labels.display().to_string(),
            predictions: args.predictions.display().to_string(),
            score: &s,
            within_d_mm: (0..=MAX_D_MM).zip(s.within_d.iter().copied()).collect(),
        };
        let json = dir.join("score.json");
        std::fs::write(&json, serde_json::to_string_pretty(&report)? + "\n")
            .with_context(|| format!("cannot write {}", json.display()))?;
        let png = dir.join("within_d.png");
        let title = format!(
            "{}: {} (mean {:.3} mm)",
            format.name(),
            file_stem(&args.predictions),
            s.mean_error_mm
        );
        plot_within_d(&s.within_d, &title, &png)?;
        println!("wrote {} and {}", json.display(), png.display());
    }
    println!(
        "mean error {:.3} mm over {} frames",
        s.mean_error_mm, s.frames
    );
    Ok(())
}

fn file_stem(p: &Path) -> String {
    p.file_stem()
        .map(|s| s.to_string_lossy().into_owned())
        .unwrap_or_else(|| p.display().to_string())
}

/// Registers the plot's text font once: DejaVu Sans as fontconfig finds it, else Debian's
/// path. False when neither can be read (the plot is then drawn without text).
fn register_font() -> bool {
    use std::sync::OnceLock;
    static REGISTERED: OnceLock<bool> = OnceLock::new();
    *REGISTERED.get_or_init(|| {
        let from_fontconfig = std::process::Command::new("fc-match")
            .args(["--format=%{file}", "DejaVu Sans"])
            .output()
            .ok()
            .filter(|o| o.status.success())
            .map(|o| PathBuf::from(String::from_utf8_lossy(&o.stdout).trim()));
        let candidates = from_fontconfig.into_iter().chain([PathBuf::from(
            "/usr/share/fonts/truetype/dejavu/DejaVuSans.ttf",
        )]);
        for path in candidates {
            if let Ok(bytes) = std::fs::read(&path) {
                // plotters keeps fonts for the whole process: one small leak per run.
                let bytes: &'static [u8] = Box::leak(bytes.into_boxed_slice());
                let style = plotters::style::FontStyle::Normal;
                if plotters::style::register_font("sans-serif", style, bytes).is_ok() {
                    return true;
                }
            }
        }
        false
    })
}

/// The within-D curve as a PNG: D (mm) against the share of frames, in percent.
pub fn plot_within_d(within_d: &[f64], title: &str, path: &Path) -> Result<()> {
    plot_within_d_curves(&[("", within_d)], title, path)
}

/// Several labelled within-D curves in one PNG (a legend when any label is non-empty).
pub fn plot_within_d_curves(curves: &[(&str, &[f64])], title: &str, path: &Path) -> Result<()> {
    use plotters::prelude::*;
    const W: u32 = 800;
    const H: u32 = 560;
    let text = register_font();
    if !text {
        eprintln!(
            "warning: no DejaVu Sans font found; {} has no text",
            path.display()
        );
    }
    let mut buf = vec![0u8; (W * H * 3) as usize];
    {
        let plot_err = |e: &dyn std::fmt::Display| anyhow::anyhow!("cannot draw the plot: {e}");
        let root = BitMapBackend::with_buffer(&mut buf, (W, H)).into_drawing_area();
        root.fill(&WHITE).map_err(|e| plot_err(&e))?;
        let x_max = f64::from(MAX_D_MM);
        let mut builder = ChartBuilder::on(&root);
        builder.margin(16);
        if text {
            builder
                .caption(title, ("sans-serif", 22))
                .x_label_area_size(44)
                .y_label_area_size(56);
        }
        let mut chart = builder
            .build_cartesian_2d(0f64..x_max, 0f64..100f64)
            .map_err(|e| plot_err(&e))?;
        if text {
            chart
                .configure_mesh()
                .x_desc("D (mm)")
                .y_desc("frames with every joint within D (%)")
                .x_labels(9)
                .y_labels(11)
                .x_label_formatter(&|v| format!("{v:.0}"))
                .y_label_formatter(&|v| format!("{v:.0}"))
                .label_style(("sans-serif", 14))
                .draw()
                .map_err(|e| plot_err(&e))?;
        } else {
            let grey = RGBColor(220, 220, 220);
            for d in (0..=MAX_D_MM).step_by(10) {
                let x = f64::from(d);
                chart
                    .draw_series(LineSeries::new([(x, 0.0), (x, 100.0)], grey))
                    .map_err(|e| plot_err(&e))?;
            }
            for p in (0..=100).step_by(10) {
                let y = f64::from(p);
                chart
                    .draw_series(LineSeries::new([(0.0, y), (x_max, y)], grey))
                    .map_err(|e| plot_err(&e))?;
            }
        }
        for (k, (label, within_d)) in curves.iter().enumerate() {
            let color = Palette99::pick(k).to_rgba();
            let curve = within_d
                .iter()
                .enumerate()
                .map(|(d, &share)| (d as f64, 100.0 * share));
            let series = chart
                .draw_series(LineSeries::new(curve, color.stroke_width(2)))
                .map_err(|e| plot_err(&e))?;
            if text && !label.is_empty() {
                series.label(*label).legend(move |(x, y)| {
                    PathElement::new([(x, y), (x + 18, y)], color.stroke_width(2))
                });
            }
        }
        if text && curves.iter().any(|(l, _)| !l.is_empty()) {
            chart
                .configure_series_labels()
                .position(SeriesLabelPosition::LowerRight)
                .label_font(("sans-serif", 13))
                .background_style(WHITE.mix(0.85))
                .border_style(BLACK)
                .draw()
                .map_err(|e| plot_err(&e))?;
        }
        root.present().map_err(|e| plot_err(&e))?;
    }
    let img = image::RgbImage::from_raw(W, H, buf).context("plot buffer size")?;
    img.save(path)
        .with_context(|| format!("cannot write {}", path.display()))?;
    Ok(())
}
