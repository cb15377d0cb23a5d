//! The PNG plots of the tools (plotters into a buffer, saved with `image`): the within-D
//! curves of `kinehand score` / `eval`, and the latency percentiles of `kinehand bench`.

use anyhow::{Context, Result};
use std::path::{Path, PathBuf};

/// The within-D curves run from 0 to this D, mm (the paper's plots end there).
pub const MAX_D_MM: u32 = 80;

const W: u32 = 800;
const H: u32 = 560;

fn plot_err(e: &dyn std::fmt::Display) -> anyhow::Error {
    anyhow::anyhow!("cannot draw the plot: {e}")
}

fn warn_without_text(text: bool, path: &Path) {
    if !text {
        eprintln!(
            "warning: no DejaVu Sans font found; {} has no text",
            path.display()
        );
    }
}

fn save(buf: Vec<u8>, path: &Path) -> Result<()> {
    let img = image::RgbImage::from_raw(W, H, buf).context("plot buffer size")?;
    img.save(path)
        .with_context(|| format!("cannot write {}", path.display()))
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
    let text = register_font();
    warn_without_text(text, path);
    let mut buf = vec![0u8; (W * H * 3) as usize];
    {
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
    save(buf, path)
}

/// One rate of `kinehand bench` on the latency plot.
pub struct LatencyPoint {
    /// Frames per second offered (rate 0: the rate that was sent).
    pub rate: f64,
    pub p50_ms: f64,
    pub p99_ms: f64,
    pub p999_ms: f64,
    pub max_ms: f64,
}

/// The latency percentiles (log scale, ms) against the offered rate (log scale, frames/s),
/// one line per percentile.
pub fn plot_latency(points: &[LatencyPoint], title: &str, path: &Path) -> Result<()> {
    use plotters::prelude::*;
    anyhow::ensure!(!points.is_empty(), "no rate to plot");
    let text = register_font();
    warn_without_text(text, path);
    let mut points: Vec<&LatencyPoint> = points.iter().collect();
    points.sort_by(|a, b| a.rate.total_cmp(&b.rate));
    let (x0, x1) = (
        points[0].rate.max(1.0) / 1.5,
        points[points.len() - 1].rate.max(1.0) * 1.5,
    );
    let all = points
        .iter()
        .flat_map(|p| [p.p50_ms, p.p99_ms, p.p999_ms, p.max_ms]);
    let (lo, hi) = all.fold((f64::MAX, f64::MIN), |(lo, hi), v| (lo.min(v), hi.max(v)));
    let (y0, y1) = ((lo.max(1e-3) / 1.5).min(0.5), (hi * 1.5).max(2.0));
    let mut buf = vec![0u8; (W * H * 3) as usize];
    {
        let root = BitMapBackend::with_buffer(&mut buf, (W, H)).into_drawing_area();
        root.fill(&WHITE).map_err(|e| plot_err(&e))?;
        let mut builder = ChartBuilder::on(&root);
        builder.margin(16);
        if text {
            builder
                .caption(title, ("sans-serif", 20))
                .x_label_area_size(44)
                .y_label_area_size(56);
        }
        let mut chart = builder
            .build_cartesian_2d((x0..x1).log_scale(), (y0..y1).log_scale())
            .map_err(|e| plot_err(&e))?;
        if text {
            chart
                .configure_mesh()
                .x_desc("offered frames/s")
                .y_desc("capture → received latency of ok results (ms)")
                .x_label_formatter(&|v| format!("{v:.0}"))
                .y_label_formatter(&|v| format!("{v}"))
                .label_style(("sans-serif", 14))
                .draw()
                .map_err(|e| plot_err(&e))?;
        }
        type Series = (&'static str, fn(&LatencyPoint) -> f64);
        let series: [Series; 4] = [
            ("p50", |p| p.p50_ms),
            ("p99", |p| p.p99_ms),
            ("p99.9", |p| p.p999_ms),
            ("max", |p| p.max_ms),
        ];
        for (k, (label, value)) in series.iter().enumerate() {
            let color = Palette99::pick(k).to_rgba();
            let line: Vec<(f64, f64)> = points.iter().map(|p| (p.rate, value(p))).collect();
            chart
                .draw_series(line.iter().map(|&c| Circle::new(c, 4, color.filled())))
                .map_err(|e| plot_err(&e))?;
            let drawn = chart
                .draw_series(LineSeries::new(line, color.stroke_width(2)))
                .map_err(|e| plot_err(&e))?;
            if text {
                drawn.label(*label).legend(move |(x, y)| {
                    PathElement::new([(x, y), (x + 18, y)], color.stroke_width(2))
                });
            }
        }
        if text {
            chart
                .configure_series_labels()
                .position(SeriesLabelPosition::UpperLeft)
                .label_font(("sans-serif", 13))
                .background_style(WHITE.mix(0.85))
                .border_style(BLACK)
                .draw()
                .map_err(|e| plot_err(&e))?;
        }
        root.present().map_err(|e| plot_err(&e))?;
    }
    save(buf, path)
}

/// One line of [`plot_lines`].
pub struct Line {
    pub label: String,
    pub points: Vec<(f64, f64)>,
    /// Drawn dashed (e.g. the seen error beside the unseen one).
    pub dashed: bool,
    /// Lines of one colour group share a colour.
    pub colour: usize,
}

/// Lines of points, log-scaled x (counts), linear y from 0.
pub fn plot_lines(
    lines: &[Line],
    title: &str,
    x_desc: &str,
    y_desc: &str,
    path: &Path,
) -> Result<()> {
    use plotters::prelude::*;
    let all: Vec<(f64, f64)> = lines
        .iter()
        .flat_map(|l| l.points.iter().copied())
        .collect();
    anyhow::ensure!(!all.is_empty(), "nothing to plot");
    let text = register_font();
    warn_without_text(text, path);
    let (x0, x1) = all
        .iter()
        .fold((f64::MAX, f64::MIN), |(a, b), p| (a.min(p.0), b.max(p.0)));
    let y1 = all.iter().fold(0.0f64, |a, p| a.max(p.1)) * 1.15;
    let (x0, x1) = (x0.max(0.5) / 1.4, x1.max(1.0) * 1.4);
    let mut buf = vec![0u8; (W * H * 3) as usize];
    {
        let root = BitMapBackend::with_buffer(&mut buf, (W, H)).into_drawing_area();
        root.fill(&WHITE).map_err(|e| plot_err(&e))?;
        let mut builder = ChartBuilder::on(&root);
        builder.margin(16);
        if text {
            builder
                .caption(title, ("sans-serif", 20))
                .x_label_area_size(44)
                .y_label_area_size(56);
        }
        let mut chart = builder
            .build_cartesian_2d((x0..x1).log_scale(), 0.0..y1.max(1.0))
            .map_err(|e| plot_err(&e))?;
        if text {
            chart
                .configure_mesh()
                .x_desc(x_desc)
                .y_desc(y_desc)
                .x_label_formatter(&|v| format!("{v:.0}"))
                .label_style(("sans-serif", 14))
                .draw()
                .map_err(|e| plot_err(&e))?;
        }
        for line in lines {
            let color = Palette99::pick(line.colour).to_rgba();
            let mut pts = line.points.clone();
            pts.sort_by(|a, b| a.0.total_cmp(&b.0));
            chart
                .draw_series(pts.iter().map(|&c| Circle::new(c, 4, color.filled())))
                .map_err(|e| plot_err(&e))?;
            let style = color.stroke_width(2);
            let drawn = if line.dashed {
                chart
                    .draw_series(DashedLineSeries::new(pts, 8, 6, style))
                    .map_err(|e| plot_err(&e))?
            } else {
                chart
                    .draw_series(LineSeries::new(pts, style))
                    .map_err(|e| plot_err(&e))?
            };
            if text {
                // The legend's sample is dashed like its line (two strokes with a gap).
                let gap = if line.dashed { 11 } else { 7 };
                drawn.label(line.label.clone()).legend(move |(x, y)| {
                    EmptyElement::at((x, y))
                        + PathElement::new([(0, 0), (7, 0)], color.stroke_width(2))
                        + PathElement::new([(gap, 0), (18, 0)], color.stroke_width(2))
                });
            }
        }
        if text {
            chart
                .configure_series_labels()
                .position(SeriesLabelPosition::UpperRight)
                .label_font(("sans-serif", 13))
                .background_style(WHITE.mix(0.85))
                .border_style(BLACK)
                .draw()
                .map_err(|e| plot_err(&e))?;
        }
        root.present().map_err(|e| plot_err(&e))?;
    }
    save(buf, path)
}
