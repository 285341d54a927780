//! Learning-curve plots (plotters, with the DejaVu Sans font compiled in so that no system
//! font library is needed).

use std::path::Path;

use anyhow::{Result, anyhow};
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
    let (x_max, mut y_min, mut y_max) = (
        steps.iter().cloned().fold(1.0, f64::max),
        returns.iter().cloned().fold(f64::INFINITY, f64::min),
        returns.iter().cloned().fold(f64::NEG_INFINITY, f64::max),
    );
    let pad = ((y_max - y_min) * 0.05).max(1.0);
    y_min -= pad;
    y_max += pad;

    let root = BitMapBackend::new(path, (900, 560)).into_drawing_area();
    root.fill(&WHITE).map_err(|e| anyhow!("{e}"))?;
    let mut chart = ChartBuilder::on(&root)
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
        .label_style(("sans-serif", 14))
        .draw()
        .map_err(|e| anyhow!("{e}"))?;
    chart
        .draw_series(LineSeries::new(
            steps.iter().cloned().zip(returns.iter().cloned()),
            BLUE.mix(0.25),
        ))
        .map_err(|e| anyhow!("{e}"))?
        .label("episode return")
        .legend(|(x, y)| PathElement::new(vec![(x, y), (x + 20, y)], BLUE.mix(0.25)));
    chart
        .draw_series(LineSeries::new(
            steps.iter().cloned().zip(smooth),
            BLUE.stroke_width(2),
        ))
        .map_err(|e| anyhow!("{e}"))?
        .label(format!("moving mean ({window} episodes)"))
        .legend(|(x, y)| PathElement::new(vec![(x, y), (x + 20, y)], BLUE.stroke_width(2)));
    for &m in markers {
        chart
            .draw_series(LineSeries::new(
                [(m, y_min), (m, y_max)],
                RED.stroke_width(2),
            ))
            .map_err(|e| anyhow!("{e}"))?;
    }
    chart
        .configure_series_labels()
        .background_style(WHITE.mix(0.8))
        .border_style(BLACK)
        .label_font(("sans-serif", 14))
        .draw()
        .map_err(|e| anyhow!("{e}"))?;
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

/// Two-sided 95% critical value of Student's t with `df` degrees of freedom.
pub fn t95(df: usize) -> f64 {
    const TABLE: [f64; 30] = [
        12.706, 4.303, 3.182, 2.776, 2.571, 2.447, 2.365, 2.306, 2.262, 2.228, 2.201, 2.179, 2.160,
        2.145, 2.131, 2.120, 2.110, 2.101, 2.093, 2.086, 2.080, 2.074, 2.069, 2.064, 2.060, 2.056,
        2.052, 2.048, 2.045, 2.042,
    ];
    match df {
        0 => f64::NAN,
        1..=30 => TABLE[df - 1],
        _ => 1.96 + 2.4 / df as f64,
    }
}

/// Mean and half-width of the 95% confidence interval of the mean (Student's t).
pub fn mean_ci95(xs: &[f64]) -> (f64, f64) {
    let n = xs.len();
    let mean = xs.iter().sum::<f64>() / n as f64;
    if n < 2 {
        return (mean, f64::NAN);
    }
    let var = xs.iter().map(|x| (x - mean).powi(2)).sum::<f64>() / (n - 1) as f64;
    (mean, t95(n - 1) * (var / n as f64).sqrt())
}

/// One method's curve: per episode, the mean over seeds and the 95% interval.
pub struct Band {
    pub label: String,
    pub mean: Vec<f64>,
    pub half_width: Vec<f64>,
    pub seeds: usize,
}

/// Mean learning curves with 95% confidence bands across seeds against episodes, and
/// vertical lines at `markers` (episode numbers).
pub fn bands(
    path: &Path,
    title: &str,
    caption: &str,
    bands: &[Band],
    markers: &[f64],
) -> Result<()> {
    register_font();
    let episodes = bands.iter().map(|b| b.mean.len()).max().unwrap_or(0);
    if episodes == 0 {
        return Err(anyhow!("nothing to plot"));
    }
    let lo = bands
        .iter()
        .flat_map(|b| {
            b.mean
                .iter()
                .zip(&b.half_width)
                .map(|(m, h)| m - h.max(0.0))
        })
        .filter(|v| v.is_finite())
        .fold(f64::INFINITY, f64::min);
    let hi = bands
        .iter()
        .flat_map(|b| {
            b.mean
                .iter()
                .zip(&b.half_width)
                .map(|(m, h)| m + h.max(0.0))
        })
        .filter(|v| v.is_finite())
        .fold(f64::NEG_INFINITY, f64::max);
    let pad = ((hi - lo) * 0.05).max(1.0);
    let root = BitMapBackend::new(path, (1000, 620)).into_drawing_area();
    root.fill(&WHITE).map_err(|e| anyhow!("{e}"))?;
    let (top, bottom) = root.split_vertically(590);
    bottom
        .draw_text(
            caption,
            &("sans-serif", 13).into_text_style(&bottom),
            (12, 6),
        )
        .map_err(|e| anyhow!("{e}"))?;
    let mut chart = ChartBuilder::on(&top)
        .caption(title, ("sans-serif", 22))
        .margin(12)
        .x_label_area_size(40)
        .y_label_area_size(60)
        .build_cartesian_2d(0.0..episodes as f64, (lo - pad)..(hi + pad))
        .map_err(|e| anyhow!("{e}"))?;
    chart
        .configure_mesh()
        .x_desc("episode")
        .y_desc("episode return")
        .label_style(("sans-serif", 14))
        .draw()
        .map_err(|e| anyhow!("{e}"))?;
    let palette = [BLUE, RED, GREEN, MAGENTA, CYAN, BLACK];
    for (b, color) in bands.iter().zip(palette.iter().cycle()) {
        let upper: Vec<(f64, f64)> = b
            .mean
            .iter()
            .zip(&b.half_width)
            .enumerate()
            .map(|(i, (m, h))| (i as f64 + 1.0, m + h.max(0.0)))
            .collect();
        let lower: Vec<(f64, f64)> = b
            .mean
            .iter()
            .zip(&b.half_width)
            .enumerate()
            .map(|(i, (m, h))| (i as f64 + 1.0, m - h.max(0.0)))
            .rev()
            .collect();
        let polygon: Vec<(f64, f64)> = upper
            .into_iter()
            .chain(lower)
            .filter(|p| p.1.is_finite())
            .collect();
        chart
            .draw_series(std::iter::once(Polygon::new(polygon, color.mix(0.15))))
            .map_err(|e| anyhow!("{e}"))?;
        let color = *color;
        chart
            .draw_series(LineSeries::new(
                b.mean.iter().enumerate().map(|(i, m)| (i as f64 + 1.0, *m)),
                color.stroke_width(2),
            ))
            .map_err(|e| anyhow!("{e}"))?
            .label(format!("{} ({} seeds)", b.label, b.seeds))
            .legend(move |(x, y)| {
                PathElement::new(vec![(x, y), (x + 20, y)], color.stroke_width(2))
            });
    }
    for &m in markers {
        chart
            .draw_series(DashedLineSeries::new(
                [(m, lo - pad), (m, hi + pad)],
                6,
                4,
                BLACK.stroke_width(1),
            ))
            .map_err(|e| anyhow!("{e}"))?;
    }
    chart
        .configure_series_labels()
        .position(SeriesLabelPosition::LowerRight)
        .background_style(WHITE.mix(0.8))
        .border_style(BLACK)
        .label_font(("sans-serif", 14))
        .draw()
        .map_err(|e| anyhow!("{e}"))?;
    root.present().map_err(|e| anyhow!("{e}"))?;
    Ok(())
}

#[cfg(test)]
mod stats_tests {
    use super::*;

    #[test]
    fn ci_by_hand() {
        // xs = 1, 2, 3, 4: mean 2.5, sample sd sqrt(5/3), t(3) = 3.182:
        // half-width = 3.182 * sqrt(5/3) / 2 = 2.0540...
        let (m, h) = mean_ci95(&[1.0, 2.0, 3.0, 4.0]);
        assert_eq!(m, 2.5);
        assert!((h - 3.182 * (5.0f64 / 3.0).sqrt() / 2.0).abs() < 1e-12);
        assert!(mean_ci95(&[7.0]).1.is_nan());
        assert_eq!(t95(10), 2.228);
    }
}
