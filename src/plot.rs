//! PNG plots of true and predicted joint angles, like the thesis's figures 13–18.

use std::path::Path;
use std::sync::OnceLock;

use plotters::prelude::*;
use plotters::style::FontStyle;

use crate::filters::Angles;

/// What a plot of predictions draws: the true angles and every predictor's at one latency, on
/// the frames scored ([`crate::evaluate`] makes them from a trace, a trial report from what the
/// display showed).
#[derive(Debug, Clone, Default)]
pub struct Series {
    /// Latency, milliseconds.
    pub latency_ms: f64,
    /// Segment index of each scored frame.
    pub segment: Vec<usize>,
    /// Target time of each scored frame, seconds.
    pub t: Vec<f64>,
    /// True angles at the target time, radians.
    pub truth: Vec<Angles>,
    /// Per predictor (in the order asked), its predictions, radians.
    pub predicted: Vec<(String, Vec<Angles>)>,
}

/// Errors of plotting.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum PlotError {
    /// No font to label the axes with.
    #[error("no TrueType font found for plot labels (looked for {0}); install Debian's fonts-dejavu-core")]
    NoFont(String),
    /// The plotting backend failed.
    #[error("plot {path}: {message}")]
    Draw {
        /// The file being drawn.
        path: String,
        /// What failed.
        message: String,
    },
}

const FONT_PATHS: [&str; 3] = [
    "/usr/share/fonts/truetype/dejavu/DejaVuSans.ttf",
    "/usr/share/fonts/dejavu/DejaVuSans.ttf",
    "/usr/share/fonts/TTF/DejaVuSans.ttf",
];

/// Register a sans-serif font with plotters once per process.
fn ensure_font() -> Result<(), PlotError> {
    static FONT: OnceLock<bool> = OnceLock::new();
    let ok = *FONT.get_or_init(|| {
        for p in FONT_PATHS {
            if let Ok(bytes) = std::fs::read(p) {
                // The font must live as long as the process: plotters keeps a reference.
                let bytes: &'static [u8] = Box::leak(bytes.into_boxed_slice());
                if plotters::style::register_font("sans-serif", FontStyle::Normal, bytes).is_ok() {
                    return true;
                }
            }
        }
        false
    });
    if ok {
        Ok(())
    } else {
        Err(PlotError::NoFont(FONT_PATHS.join(", ")))
    }
}

/// Map a plotting backend error to a [`PlotError`] naming the file.
fn drawing<E: std::fmt::Display>(path: &Path) -> impl Fn(E) -> PlotError + '_ {
    move |e| PlotError::Draw {
        path: path.display().to_string(),
        message: e.to_string(),
    }
}

const COLOURS: [RGBColor; 7] = [
    RGBColor(214, 39, 40),
    RGBColor(31, 119, 180),
    RGBColor(44, 160, 44),
    RGBColor(255, 127, 14),
    RGBColor(148, 103, 189),
    RGBColor(140, 86, 75),
    RGBColor(227, 119, 194),
];

/// Plot the first `max_frames` frames of segment `segment` of a series: one panel per angle,
/// the true angle at the target time in black, and each predictor named in `only` (all, if
/// empty) in a colour.
pub fn plot_series(
    s: &Series,
    segment: usize,
    max_frames: usize,
    only: &[String],
    title: &str,
    path: &Path,
) -> Result<(), PlotError> {
    ensure_font()?;
    let idx: Vec<usize> = (0..s.t.len())
        .filter(|&k| s.segment[k] == segment)
        .take(max_frames)
        .collect();
    let root = BitMapBackend::new(path, (1200, 1000)).into_drawing_area();
    root.fill(&WHITE).map_err(drawing(path))?;
    let root = root
        .titled(title, ("sans-serif", 24))
        .map_err(drawing(path))?;
    let panels = root.split_evenly((3, 1));
    let (t0, t1) = match (idx.first(), idx.last()) {
        (Some(&a), Some(&b)) if s.t[b] > s.t[a] => (s.t[a], s.t[b]),
        _ => (0.0, 1.0),
    };
    for (j, panel) in panels.iter().enumerate() {
        // The y range follows the true angle (padded), so that one wild predictor does not
        // flatten the others; predictions beyond it are clipped at the frame.
        let mut lo = f64::INFINITY;
        let mut hi = f64::NEG_INFINITY;
        for &k in &idx {
            let v = s.truth[k][j].to_degrees();
            lo = lo.min(v);
            hi = hi.max(v);
        }
        if !lo.is_finite() {
            (lo, hi) = (-1.0, 1.0);
        }
        let pad = (0.5 * (hi - lo)).max(5.0);
        let (lo, hi) = (lo - pad, hi + pad);
        let mut chart = ChartBuilder::on(panel)
            .margin(10)
            .x_label_area_size(35)
            .y_label_area_size(60)
            .build_cartesian_2d(t0..t1, lo..hi)
            .map_err(drawing(path))?;
        chart
            .configure_mesh()
            .x_desc("time (s)")
            .y_desc(format!("θ{} (deg)", j + 1))
            .label_style(("sans-serif", 14))
            .draw()
            .map_err(drawing(path))?;
        chart
            .draw_series(LineSeries::new(
                idx.iter().map(|&k| (s.t[k], s.truth[k][j].to_degrees())),
                BLACK.stroke_width(2),
            ))
            .map_err(drawing(path))?
            .label("true")
            .legend(|(x, y)| PathElement::new(vec![(x, y), (x + 20, y)], BLACK.stroke_width(2)));
        let shown = s
            .predicted
            .iter()
            .filter(|(n, _)| only.is_empty() || only.contains(n));
        for (c, (name, p)) in shown.enumerate() {
            let colour = COLOURS[c % COLOURS.len()];
            chart
                .draw_series(LineSeries::new(
                    idx.iter()
                        .map(|&k| (s.t[k], p[k][j].to_degrees().clamp(lo, hi))),
                    colour.stroke_width(1),
                ))
                .map_err(drawing(path))?
                .label(name.as_str())
                .legend(move |(x, y)| {
                    PathElement::new(vec![(x, y), (x + 20, y)], colour.stroke_width(2))
                });
        }
        chart
            .configure_series_labels()
            .background_style(WHITE.mix(0.8))
            .border_style(BLACK)
            .label_font(("sans-serif", 14))
            .draw()
            .map_err(drawing(path))?;
    }
    root.present().map_err(drawing(path))?;
    Ok(())
}

/// Plot mean completion time against latency, one line per predictor, with ±1 standard deviation
/// bars (thesis Table 2 as a figure). `rows` are (predictor, latency ms, mean ms, sd ms); rows
/// with no finished trial (NaN mean) are left out.
pub fn plot_completion(
    rows: &[(String, f64, f64, f64)],
    title: &str,
    path: &Path,
) -> Result<(), PlotError> {
    ensure_font()?;
    let finite: Vec<&(String, f64, f64, f64)> = rows.iter().filter(|r| r.2.is_finite()).collect();
    let x_max = finite.iter().map(|r| r.1).fold(0.0f64, f64::max).max(1.0) * 1.05;
    let y_max = finite
        .iter()
        .map(|r| (r.2 + r.3) / 1000.0)
        .fold(0.0f64, f64::max)
        .max(1.0)
        * 1.1;
    let root = BitMapBackend::new(path, (1000, 700)).into_drawing_area();
    root.fill(&WHITE).map_err(drawing(path))?;
    let mut chart = ChartBuilder::on(&root)
        .caption(title, ("sans-serif", 22))
        .margin(15)
        .x_label_area_size(45)
        .y_label_area_size(60)
        .build_cartesian_2d(-0.02 * x_max..x_max, 0.0..y_max)
        .map_err(drawing(path))?;
    chart
        .configure_mesh()
        .x_desc("latency (ms)")
        .y_desc("completion time (s)")
        .label_style(("sans-serif", 15))
        .draw()
        .map_err(drawing(path))?;
    let mut names: Vec<&str> = Vec::new();
    for r in &finite {
        if !names.contains(&r.0.as_str()) {
            names.push(&r.0);
        }
    }
    for (c, name) in names.iter().enumerate() {
        let colour = COLOURS[c % COLOURS.len()];
        let pts: Vec<(f64, f64, f64)> = finite
            .iter()
            .filter(|r| r.0 == *name)
            .map(|r| (r.1, r.2 / 1000.0, r.3 / 1000.0))
            .collect();
        chart
            .draw_series(LineSeries::new(
                pts.iter().map(|p| (p.0, p.1)),
                colour.stroke_width(2),
            ))
            .map_err(drawing(path))?
            .label(*name)
            .legend(move |(x, y)| {
                PathElement::new(vec![(x, y), (x + 20, y)], colour.stroke_width(2))
            });
        chart
            .draw_series(pts.iter().map(|p| {
                ErrorBar::new_vertical(p.0, p.1 - p.2, p.1, p.1 + p.2, colour.filled(), 8)
            }))
            .map_err(drawing(path))?;
    }
    chart
        .configure_series_labels()
        .position(SeriesLabelPosition::UpperLeft)
        .background_style(WHITE.mix(0.8))
        .border_style(BLACK)
        .label_font(("sans-serif", 15))
        .draw()
        .map_err(drawing(path))?;
    root.present().map_err(drawing(path))?;
    Ok(())
}
