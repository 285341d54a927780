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
