//! Learning-curve plots (plotters, with the DejaVu Sans font compiled in so that no system
//! font library is needed).

use std::path::Path;

use anyhow::{Result, anyhow};
use plotters::coord::types::RangedCoordf64;
use plotters::prelude::*;

static FONT: &[u8] = include_bytes!("../../assets/fonts/DejaVuSans.ttf");

fn register_font() {
    static ONCE: std::sync::Once = std::sync::Once::new();
    ONCE.call_once(|| {
        let _ = plotters::style::register_font("sans-serif", FontStyle::Normal, FONT);
    });
}

/// Moving average over the last `window` points (shorter at the start).
pub fn moving_average(values: &[f64], window: usize) -> Vec<f64> {
    let window = window.max(1);
    let mut sum = 0.0;
    values
        .iter()
        .enumerate()
        .map(|(i, v)| {
            sum += v;
            if i >= window {
                sum -= values[i - window];
            }
            sum / (i + 1).min(window) as f64
        })
        .collect()
}

/// Pixels beside a chart for its legend, so that the legend never covers data.
const LEGEND_WIDTH: u32 = 210;

/// One legend row: a line (solid or dashed) in a colour, and its text.
struct LegendEntry {
    text: String,
    color: RGBAColor,
    dashed: bool,
}

impl LegendEntry {
    fn line(text: &str, color: RGBAColor) -> Self {
        Self {
            text: text.to_owned(),
            color,
            dashed: false,
        }
    }
    fn dashed(text: &str, color: RGBAColor) -> Self {
        Self {
            dashed: true,
            ..Self::line(text, color)
        }
    }
}

/// The legend, drawn in its own area beside the chart (text wrapped to fit).
fn draw_legend<DB: DrawingBackend>(
    area: &DrawingArea<DB, plotters::coord::Shift>,
    entries: &[LegendEntry],
) -> Result<(), DrawingAreaErrorKind<DB::ErrorType>> {
    let style = ("sans-serif", 13).into_text_style(area);
    let mut y = 40;
    for entry in entries {
        let stroke = entry.color.stroke_width(2);
        if entry.dashed {
            for x in [4, 14] {
                area.draw(&PathElement::new(vec![(x, y + 7), (x + 6, y + 7)], stroke))?;
            }
        } else {
            area.draw(&PathElement::new(vec![(4, y + 7), (24, y + 7)], stroke))?;
        }
        for line in wrap(&entry.text, 24) {
            area.draw_text(&line, &style, (30, y))?;
            y += 16;
        }
        y += 6;
    }
    Ok(())
}

/// Episode returns against environment steps, raw and smoothed, with optional vertical lines
/// (e.g. the Self-Transfer switch) at the given steps.
pub fn learning_curve(
    path: &Path,
    title: &str,
    steps: &[f64],
    returns: &[f64],
    markers: &[f64],
) -> Result<()> {
    register_font();
    if steps.is_empty() {
        return Err(anyhow!("no finished episodes to plot"));
    }
    let window = (returns.len() / 20).clamp(1, 20);
    let smooth = moving_average(returns, window);
    let smooth_label = if window == 1 {
        "episode return".to_owned()
    } else {
        format!("moving mean over {window} episodes")
    };
    let (x_max, mut y_min, mut y_max) = (
        steps.iter().cloned().fold(1.0, f64::max),
        returns.iter().cloned().fold(f64::INFINITY, f64::min),
        returns.iter().cloned().fold(f64::NEG_INFINITY, f64::max),
    );
    let pad = ((y_max - y_min) * 0.05).max(1.0);
    y_min -= pad;
    y_max += pad;

    let root = BitMapBackend::new(path, (1000, 560)).into_drawing_area();
    root.fill(&WHITE).map_err(|e| anyhow!("{e}"))?;
    let (plot_area, legend_area) = root.split_horizontally(1000 - LEGEND_WIDTH);
    let mut chart = ChartBuilder::on(&plot_area)
        .caption(title, ("sans-serif", 22))
        .margin(12)
        .x_label_area_size(40)
        .y_label_area_size(60)
        .build_cartesian_2d(0.0..x_max, y_min..y_max)
        .map_err(|e| anyhow!("{e}"))?;
    chart
        .configure_mesh()
        .x_desc("environment steps")
        .y_desc("episode return")
        .x_label_formatter(&|x| format!("{x:.0}"))
        .y_label_formatter(&|y| format!("{y:.0}"))
        .label_style(("sans-serif", 14))
        .draw()
        .map_err(|e| anyhow!("{e}"))?;
    chart
        .draw_series(LineSeries::new(
            steps.iter().cloned().zip(returns.iter().cloned()),
            BLUE.mix(0.25),
        ))
        .map_err(|e| anyhow!("{e}"))?;
    chart
        .draw_series(LineSeries::new(
            steps.iter().cloned().zip(smooth),
            BLUE.stroke_width(2),
        ))
        .map_err(|e| anyhow!("{e}"))?;
    for &m in markers {
        chart
            .draw_series(DashedLineSeries::new(
                [(m, y_min), (m, y_max)],
                6,
                4,
                RED.stroke_width(2),
            ))
            .map_err(|e| anyhow!("{e}"))?;
    }
    let mut legend = vec![
        LegendEntry::line("each episode", BLUE.mix(0.25).to_rgba()),
        LegendEntry::line(&smooth_label, BLUE.to_rgba()),
    ];
    if !markers.is_empty() {
        legend.push(LegendEntry::dashed("advisor switch", RED.to_rgba()));
    }
    if window == 1 {
        legend.remove(0);
    }
    draw_legend(&legend_area, &legend).map_err(|e| anyhow!("{e}"))?;
    root.present().map_err(|e| anyhow!("{e}"))?;
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn moving_average_by_hand() {
        assert_eq!(
            moving_average(&[1.0, 3.0, 5.0, 7.0], 2),
            [1.0, 2.0, 4.0, 6.0]
        );
        assert_eq!(moving_average(&[2.0, 4.0], 5), [2.0, 3.0]);
    }

    #[test]
    fn writes_a_png() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("curve.png");
        learning_curve(&path, "test", &[1.0, 2.0, 3.0], &[-3.0, -2.0, -1.0], &[2.0]).unwrap();
        let bytes = std::fs::read(&path).unwrap();
        assert_eq!(&bytes[1..4], b"PNG");
    }
}

/// One curve of a panel: per x, the mean over seeds and the half-width of its 95% interval.
pub struct Band {
    pub label: String,
    /// Index into the palette, so that one method has one colour in every figure.
    pub color: usize,
    /// x of the first point; the points are `dx` apart.
    pub x0: f64,
    pub dx: f64,
    pub mean: Vec<f64>,
    pub half_width: Vec<f64>,
    pub seeds: usize,
}

/// One chart: bands, dashed vertical lines at (x, palette index), and optionally a zero line.
pub struct Panel {
    pub title: String,
    pub x_desc: String,
    pub y_desc: String,
    pub bands: Vec<Band>,
    pub markers: Vec<(f64, usize)>,
    pub zero_line: bool,
}

const PALETTE: [RGBColor; 8] = [
    RGBColor(31, 119, 180),
    RGBColor(214, 39, 40),
    RGBColor(44, 160, 44),
    RGBColor(148, 103, 189),
    RGBColor(255, 127, 14),
    RGBColor(23, 190, 207),
    RGBColor(140, 86, 75),
    RGBColor(0, 0, 0),
];

fn color(i: usize) -> RGBColor {
    PALETTE[i % PALETTE.len()]
}

/// Characters per caption line (13 px DejaVu Sans in a 1000 px wide figure).
const CAPTION_CHARS: usize = 140;

/// Greedy word wrap at `width` characters.
fn wrap(text: &str, width: usize) -> Vec<String> {
    let mut lines: Vec<String> = vec![String::new()];
    for word in text.split_whitespace() {
        let last = lines.last_mut().expect("one line");
        if !last.is_empty() && last.len() + 1 + word.len() > width {
            lines.push(word.to_owned());
        } else {
            if !last.is_empty() {
                last.push(' ');
            }
            last.push_str(word);
        }
    }
    lines
}

fn caption_height(caption: &str) -> i32 {
    12 + 17 * wrap(caption, CAPTION_CHARS).len() as i32
}

/// A panel's chart: f64 on both axes.
type PanelChart<'a, DB> = ChartContext<'a, DB, Cartesian2d<RangedCoordf64, RangedCoordf64>>;

/// Panels stacked vertically under a title, with a caption at the bottom.
fn draw_panels<DB: DrawingBackend>(
    root: DrawingArea<DB, plotters::coord::Shift>,
    title: &str,
    caption: &str,
    panels: &[Panel],
) -> Result<()>
where
    DB::ErrorType: 'static,
{
    let e = |e: DrawingAreaErrorKind<DB::ErrorType>| anyhow!("{e}");
    root.fill(&WHITE).map_err(e)?;
    let (_, height) = root.dim_in_pixel();
    let (head, rest) = root.split_vertically(36);
    head.draw_text(title, &("sans-serif", 22).into_text_style(&head), (12, 8))
        .map_err(e)?;
    let lines = wrap(caption, CAPTION_CHARS);
    let (body, foot) = rest.split_vertically(height as i32 - 36 - caption_height(caption));
    for (i, line) in lines.iter().enumerate() {
        foot.draw_text(
            line,
            &("sans-serif", 13).into_text_style(&foot),
            (12, 6 + 17 * i as i32),
        )
        .map_err(e)?;
    }
    for (area, panel) in body.split_evenly((panels.len(), 1)).iter().zip(panels) {
        draw_panel(area, panel)?;
    }
    root.present().map_err(e)?;
    Ok(())
}

/// The value range a panel's y axis shows: every band with its interval, padded by 5% (at
/// least 1); (-1, 1) padded where there is no finite value.
fn y_range(panel: &Panel) -> (f64, f64) {
    let points = || {
        panel.bands.iter().flat_map(|b| {
            b.mean
                .iter()
                .zip(&b.half_width)
                .flat_map(|(m, h)| [m - h.max(0.0), m + h.max(0.0), *m])
        })
    };
    let lo = points()
        .filter(|v| v.is_finite())
        .fold(f64::INFINITY, f64::min);
    let hi = points()
        .filter(|v| v.is_finite())
        .fold(f64::NEG_INFINITY, f64::max);
    let (lo, hi) = if lo.is_finite() {
        (lo, hi)
    } else {
        (-1.0, 1.0)
    };
    let pad = ((hi - lo) * 0.05).max(1.0);
    (lo - pad, hi + pad)
}

/// One panel: axes, the optional zero line, the bands, the dashed markers and the legend.
fn draw_panel<DB: DrawingBackend>(
    area: &DrawingArea<DB, plotters::coord::Shift>,
    panel: &Panel,
) -> Result<()>
where
    DB::ErrorType: 'static,
{
    let e = |e: DrawingAreaErrorKind<DB::ErrorType>| anyhow!("{e}");
    let (lo, hi) = y_range(panel);
    let (width, _) = area.dim_in_pixel();
    let (area, legend_area) = area.split_horizontally(width.saturating_sub(LEGEND_WIDTH));
    let area = &area;
    let x_max = panel
        .bands
        .iter()
        .map(|b| b.x0 + (b.mean.len() as f64 - 1.0) * b.dx)
        .fold(1.0, f64::max);
    let mut chart = ChartBuilder::on(area)
        .caption(&panel.title, ("sans-serif", 18))
        .margin(10)
        .x_label_area_size(36)
        .y_label_area_size(64)
        .build_cartesian_2d(0.0..x_max, lo..hi)
        .map_err(e)?;
    chart
        .configure_mesh()
        .x_desc(panel.x_desc.as_str())
        .y_desc(panel.y_desc.as_str())
        .x_label_formatter(&|x| format!("{x:.0}"))
        .y_label_formatter(&|y| format!("{y:.0}"))
        .label_style(("sans-serif", 13))
        .draw()
        .map_err(e)?;
    if panel.zero_line {
        chart
            .draw_series(LineSeries::new([(0.0, 0.0), (x_max, 0.0)], BLACK.mix(0.5)))
            .map_err(e)?;
    }
    for b in &panel.bands {
        draw_band(&mut chart, b)?;
    }
    for &(m, ci) in &panel.markers {
        chart
            .draw_series(DashedLineSeries::new(
                [(m, lo), (m, hi)],
                6,
                4,
                color(ci).stroke_width(1),
            ))
            .map_err(e)?;
    }
    let mut legend: Vec<LegendEntry> = panel
        .bands
        .iter()
        .map(|b| {
            LegendEntry::line(
                &format!(
                    "{} ({} seed{})",
                    b.label,
                    b.seeds,
                    if b.seeds == 1 { "" } else { "s" }
                ),
                color(b.color).to_rgba(),
            )
        })
        .collect();
    let mut switch_colors: Vec<usize> = panel.markers.iter().map(|&(_, c)| c).collect();
    switch_colors.sort_unstable();
    switch_colors.dedup();
    for c in switch_colors {
        let label = panel
            .bands
            .iter()
            .find(|b| b.color == c)
            .map_or("advisor switch".to_owned(), |b| {
                format!("{}: advisor switch", b.label)
            });
        legend.push(LegendEntry::dashed(&label, color(c).to_rgba()));
    }
    draw_legend(&legend_area, &legend).map_err(e)?;
    Ok(())
}

/// One band: its shaded interval and its mean line, with a legend entry.
fn draw_band<DB: DrawingBackend>(chart: &mut PanelChart<'_, DB>, b: &Band) -> Result<()>
where
    DB::ErrorType: 'static,
{
    let e = |e: DrawingAreaErrorKind<DB::ErrorType>| anyhow!("{e}");
    let c = color(b.color);
    let x = |i: usize| b.x0 + i as f64 * b.dx;
    let upper = b
        .mean
        .iter()
        .zip(&b.half_width)
        .enumerate()
        .map(|(i, (m, h))| (x(i), m + h.max(0.0)));
    let lower: Vec<_> = b
        .mean
        .iter()
        .zip(&b.half_width)
        .enumerate()
        .map(|(i, (m, h))| (x(i), m - h.max(0.0)))
        .collect();
    let polygon: Vec<(f64, f64)> = upper
        .chain(lower.into_iter().rev())
        .filter(|p| p.1.is_finite())
        .collect();
    chart
        .draw_series(std::iter::once(Polygon::new(polygon, c.mix(0.15))))
        .map_err(e)?;
    chart
        .draw_series(LineSeries::new(
            b.mean.iter().enumerate().map(|(i, m)| (x(i), *m)),
            c.stroke_width(2),
        ))
        .map_err(e)?;
    Ok(())
}

/// Writes the panels as `stem.png` and `stem.svg` (each atomically: drawn to a temporary
/// file, then renamed).
pub fn figure(stem: &Path, title: &str, caption: &str, panels: &[Panel]) -> Result<()> {
    register_font();
    if panels
        .iter()
        .all(|p| p.bands.iter().all(|b| b.mean.is_empty()))
    {
        return Err(anyhow!("nothing to plot"));
    }
    let size = (
        1000,
        36 + caption_height(caption) as u32 + 420 * panels.len().max(1) as u32,
    );
    let name = stem
        .file_name()
        .ok_or_else(|| anyhow!("{} is not a file name", stem.display()))?
        .to_string_lossy()
        .into_owned();
    for ext in ["png", "svg"] {
        let path = stem.with_file_name(format!("{name}.{ext}"));
        let tmp = stem.with_file_name(format!(".{name}.tmp.{ext}"));
        if ext == "png" {
            draw_panels(
                BitMapBackend::new(&tmp, size).into_drawing_area(),
                title,
                caption,
                panels,
            )?;
        } else {
            draw_panels(
                SVGBackend::new(&tmp, size).into_drawing_area(),
                title,
                caption,
                panels,
            )?;
        }
        std::fs::rename(&tmp, &path).map_err(|e| anyhow!("writing {}: {e}", path.display()))?;
    }
    Ok(())
}

#[cfg(test)]
mod figure_tests {
    use super::*;

    #[test]
    fn captions_wrap_at_word_boundaries() {
        assert_eq!(wrap("aa bb cc", 5), ["aa bb", "cc"]);
        assert_eq!(wrap("one", 2), ["one"]);
        assert_eq!(wrap("", 10), [""]);
    }

    #[test]
    fn writes_png_and_svg() {
        let dir = tempfile::tempdir().unwrap();
        let band = |label: &str, c| Band {
            label: label.into(),
            color: c,
            x0: 1.0,
            dx: 1.0,
            mean: vec![-3.0, -2.0, -1.0],
            half_width: vec![1.0, f64::NAN, 0.5],
            seeds: 2,
        };
        let panel = Panel {
            title: "env".into(),
            x_desc: "episode".into(),
            y_desc: "return".into(),
            bands: vec![band("a", 0), band("b", 1)],
            markers: vec![(2.0, 1)],
            zero_line: true,
        };
        figure(&dir.path().join("fig"), "t", "caption", &[panel]).unwrap();
        let png = std::fs::read(dir.path().join("fig.png")).unwrap();
        assert_eq!(&png[1..4], b"PNG");
        let svg = std::fs::read_to_string(dir.path().join("fig.svg")).unwrap();
        assert!(svg.starts_with("<svg") && svg.contains("caption"));
        assert!(figure(&dir.path().join("empty"), "t", "c", &[]).is_err());
    }
}
