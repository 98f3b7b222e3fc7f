//! `plots/*.png` of a run, drawn with plotters on a bitmap: frame rate over time, and update
//! against render time per frame. Text uses the DejaVu Sans font embedded in the binary.

use std::path::{Path, PathBuf};
use std::sync::Once;

use anyhow::{Result, anyhow};
use granterra_core::metrics::FrameRow;
use plotters::prelude::*;
use plotters::style::FontStyle;

/// DejaVu Sans (assets/fonts, Bitstream Vera licence), registered as "sans-serif".
pub static FONT: &[u8] = include_bytes!("../../../assets/fonts/DejaVuSans.ttf");

/// Size of each plot, pixels.
const SIZE: (u32, u32) = (960, 480);

fn register_font() -> Result<()> {
    static ONCE: Once = Once::new();
    let mut ok = true;
    ONCE.call_once(|| {
        ok = plotters::style::register_font("sans-serif", FontStyle::Normal, FONT).is_ok();
    });
    if ok {
        Ok(())
    } else {
        Err(anyhow!("the embedded plot font could not be read"))
    }
}

/// Mean of each window of `w` values ending at each index.
fn moving_average(v: &[f64], w: usize) -> Vec<f64> {
    let mut out = Vec::with_capacity(v.len());
    let mut sum = 0.0;
    for i in 0..v.len() {
        sum += v[i];
        if i >= w {
            sum -= v[i - w];
        }
        out.push(sum / (i + 1).min(w) as f64);
    }
    out
}

/// Upper end of a y axis showing `values` (with a margin; at least `floor`).
fn y_top(values: impl Iterator<Item = f64>, floor: f64) -> f64 {
    let max = values.filter(|v| v.is_finite()).fold(0.0, f64::max);
    (max * 1.1).max(floor)
}

/// Writes `frame_rate.png` and `update_vs_render.png` into `dir`; returns their paths.
pub fn write_plots(rows: &[FrameRow], dir: &Path) -> Result<Vec<PathBuf>> {
    register_font()?;
    let a = dir.join("frame_rate.png");
    frame_rate(rows, &a).map_err(|e| anyhow!("{}: cannot draw the plot: {e}", a.display()))?;
    let b = dir.join("update_vs_render.png");
    update_vs_render(rows, &b)
        .map_err(|e| anyhow!("{}: cannot draw the plot: {e}", b.display()))?;
    Ok(vec![a, b])
}

/// A plotted column: its legend, colour and how to read it from a row.
type Series = (&'static str, RGBColor, fn(&FrameRow) -> f64);

type PlotResult = std::result::Result<(), Box<dyn std::error::Error>>;

fn frame_rate(rows: &[FrameRow], path: &Path) -> PlotResult {
    let fps: Vec<f64> = rows
        .iter()
        .map(|r| {
            if r.frame_ms > 0.0 {
                1000.0 / r.frame_ms
            } else {
                0.0
            }
        })
        .collect();
    let avg = moving_average(&fps, 25);
    let t: Vec<f64> = rows.iter().map(|r| r.sim_time_s).collect();
    let x_max = t.last().copied().unwrap_or(1.0).max(0.02);
    let root = BitMapBackend::new(path, SIZE).into_drawing_area();
    root.fill(&WHITE)?;
    let mut chart = ChartBuilder::on(&root)
        .caption("Frame rate", ("sans-serif", 24))
        .margin(16)
        .x_label_area_size(44)
        .y_label_area_size(64)
        .build_cartesian_2d(0.0..x_max, 0.0..y_top(fps.iter().copied(), 1.0))?;
    chart
        .configure_mesh()
        .x_desc("simulated time (s)")
        .y_desc("frames per second")
        .label_style(("sans-serif", 14))
        .draw()?;
    let light = RGBColor(120, 150, 220);
    chart
        .draw_series(LineSeries::new(
            t.iter().copied().zip(fps.iter().copied()),
            &light,
        ))?
        .label("each frame")
        .legend(move |(x, y)| PathElement::new(vec![(x, y), (x + 20, y)], light));
    chart
        .draw_series(LineSeries::new(
            t.iter().copied().zip(avg.iter().copied()),
            BLUE.stroke_width(2),
        ))?
        .label("mean of 25 frames (0.5 s)")
        .legend(|(x, y)| PathElement::new(vec![(x, y), (x + 20, y)], BLUE.stroke_width(2)));
    chart
        .configure_series_labels()
        .label_font(("sans-serif", 14))
        .background_style(WHITE.mix(0.85))
        .border_style(BLACK)
        .position(SeriesLabelPosition::LowerRight)
        .draw()?;
    root.present()?;
    Ok(())
}

fn update_vs_render(rows: &[FrameRow], path: &Path) -> PlotResult {
    let x_max = rows.last().map_or(1, |r| r.frame + 1) as f64;
    let top = y_top(
        rows.iter()
            .flat_map(|r| [r.update_ms, r.render_ms, r.convert_ms]),
        1.0,
    );
    let root = BitMapBackend::new(path, SIZE).into_drawing_area();
    root.fill(&WHITE)?;
    let mut chart = ChartBuilder::on(&root)
        .caption("Update vs render time per frame", ("sans-serif", 24))
        .margin(16)
        .x_label_area_size(44)
        .y_label_area_size(64)
        .build_cartesian_2d(0.0..x_max, 0.0..top)?;
    chart
        .configure_mesh()
        .x_desc("frame")
        .y_desc("milliseconds")
        .label_style(("sans-serif", 14))
        .draw()?;
    let series: [Series; 3] = [
        ("update", RGBColor(30, 120, 40), |r| r.update_ms),
        ("render", RGBColor(200, 60, 40), |r| r.render_ms),
        ("conversion", RGBColor(120, 60, 160), |r| r.convert_ms),
    ];
    for (name, color, get) in series {
        if name == "conversion" && rows.iter().all(|r| r.convert_ms == 0.0) {
            continue;
        }
        chart
            .draw_series(LineSeries::new(
                rows.iter().map(|r| (r.frame as f64, get(r))),
                color.stroke_width(2),
            ))?
            .label(name)
            .legend(move |(x, y)| {
                PathElement::new(vec![(x, y), (x + 20, y)], color.stroke_width(2))
            });
    }
    chart
        .configure_series_labels()
        .label_font(("sans-serif", 14))
        .background_style(WHITE.mix(0.85))
        .border_style(BLACK)
        .position(SeriesLabelPosition::UpperRight)
        .draw()?;
    root.present()?;
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn moving_average_warms_up_then_slides() {
        let m = moving_average(&[2.0, 4.0, 6.0, 8.0], 2);
        assert_eq!(m, vec![2.0, 3.0, 5.0, 7.0]);
    }
}
