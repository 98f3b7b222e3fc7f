//! `plots/*.png` of a run, drawn with plotters on a bitmap, after the paper's figures: frame
//! rate over time (its Figures 10, 12 and 14), update against render time per frame (Figure 8),
//! host and GPU memory over time, and patches and particles over time. Frames in which a
//! conversion ran (heightfield to particles or back) are marked on the time plots, so the
//! spike after a particle insertion shows. Text uses the DejaVu Sans font embedded in the
//! binary.

use std::path::{Path, PathBuf};
use std::sync::Once;

use anyhow::{Result, anyhow};
use granterra_core::metrics::FrameRow;
use plotters::coord::types::RangedCoordf64;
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

/// Writes `frame_rate.png`, `update_vs_render.png` and `memory.png` into `dir`, and
/// `patches.png` when any patch lived; returns their paths.
pub fn write_plots(rows: &[FrameRow], dir: &Path) -> Result<Vec<PathBuf>> {
    register_font()?;
    let mut plots: Vec<(&str, fn(&[FrameRow], &Path) -> PlotResult)> = vec![
        ("frame_rate.png", frame_rate),
        ("update_vs_render.png", update_vs_render),
        ("memory.png", memory),
    ];
    if rows.iter().any(|r| r.patches.live() > 0) {
        plots.push(("patches.png", patches));
    }
    let mut out = Vec::new();
    for (name, draw) in plots {
        let p = dir.join(name);
        draw(rows, &p).map_err(|e| anyhow!("{}: cannot draw the plot: {e}", p.display()))?;
        out.push(p);
    }
    Ok(out)
}

/// Colour of the marks of frames in which a conversion ran.
const CONVERSION: RGBColor = RGBColor(235, 150, 150);

/// Times (x values from `x`) of the frames in which a conversion ran.
fn conversion_marks(rows: &[FrameRow], x: fn(&FrameRow) -> f64) -> Vec<f64> {
    rows.iter().filter(|r| r.convert_ms > 0.0).map(x).collect()
}

/// Draws a thin vertical line from `bottom` to `top` at each mark, with a legend entry.
fn draw_marks<DB: DrawingBackend, Y: Ranged<ValueType = f64>>(
    chart: &mut ChartContext<'_, DB, Cartesian2d<RangedCoordf64, Y>>,
    marks: &[f64],
    bottom: f64,
    top: f64,
) -> PlotResult
where
    DB::ErrorType: 'static,
{
    if marks.is_empty() {
        return Ok(());
    }
    chart
        .draw_series(
            marks
                .iter()
                .map(|&x| PathElement::new(vec![(x, bottom), (x, top)], CONVERSION)),
        )?
        .label("frame with a conversion")
        .legend(|(x, y)| PathElement::new(vec![(x, y), (x + 20, y)], CONVERSION.stroke_width(2)));
    Ok(())
}

/// A plotted column: its legend, colour and how to read it from a row.
type Series = (&'static str, RGBColor, fn(&FrameRow) -> f64);

type PlotResult = std::result::Result<(), Box<dyn std::error::Error>>;

fn frame_rate(rows: &[FrameRow], path: &Path) -> PlotResult {
    let rate = |ms: f64| if ms > 0.0 { 1000.0 / ms } else { 0.0 };
    let fps: Vec<f64> = rows.iter().map(|r| rate(r.frame_ms)).collect();
    let avg = moving_average(&fps, 25);
    // A paced run (its frames wait for the next 20 ms tick) also gets the rate it shows:
    // 1000 / interval.
    let paced = rows.iter().any(|r| r.interval_ms > r.frame_ms + 1.0);
    let shown: Vec<f64> = rows.iter().map(|r| rate(r.interval_ms)).collect();
    let t: Vec<f64> = rows.iter().map(|r| r.sim_time_s).collect();
    let x_max = t.last().copied().unwrap_or(1.0).max(0.02);
    // A log axis: headless frames with nothing to step run at 10^4-10^5 fps, the stepping
    // ones at tens, and a spike must show in both.
    let top = y_top(fps.iter().copied(), 100.0);
    let bottom = fps
        .iter()
        .copied()
        .filter(|v| v.is_finite() && *v > 0.0)
        .fold(f64::INFINITY, f64::min)
        .min(30.0)
        * 0.8;
    let root = BitMapBackend::new(path, SIZE).into_drawing_area();
    root.fill(&WHITE)?;
    let mut chart = ChartBuilder::on(&root)
        .caption("Frame rate", ("sans-serif", 24))
        .margin(16)
        .x_label_area_size(44)
        .y_label_area_size(64)
        .build_cartesian_2d(0.0..x_max, (bottom..top).log_scale())?;
    chart
        .configure_mesh()
        .x_desc("simulated time (s)")
        .y_desc("frames per second (log)")
        .label_style(("sans-serif", 14))
        .draw()?;
    draw_marks(
        &mut chart,
        &conversion_marks(rows, |r| r.sim_time_s),
        bottom,
        top,
    )?;
    let fps: Vec<f64> = fps.iter().map(|v| v.max(bottom)).collect();
    let avg: Vec<f64> = avg.iter().map(|v| v.max(bottom)).collect();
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
    if paced {
        let shown: Vec<f64> = shown.iter().map(|v| v.max(bottom)).collect();
        let green = RGBColor(20, 140, 60);
        chart
            .draw_series(LineSeries::new(
                t.iter().copied().zip(shown.iter().copied()),
                green.stroke_width(2),
            ))?
            .label("shown, paced to 20 ms (1000 / interval)")
            .legend(move |(x, y)| {
                PathElement::new(vec![(x, y), (x + 20, y)], green.stroke_width(2))
            });
    }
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
    draw_marks(
        &mut chart,
        &conversion_marks(rows, |r| r.frame as f64),
        0.0,
        top,
    )?;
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

/// Host memory (resident set and live heap), GPU memory and the pooled simulations' memory
/// over time, MiB.
fn memory(rows: &[FrameRow], path: &Path) -> PlotResult {
    const MIB: f64 = 1024.0 * 1024.0;
    let x_max = rows.last().map_or(1.0, |r| r.sim_time_s).max(0.02);
    let series: [Series; 4] = [
        ("host (resident set)", RGBColor(30, 90, 180), |r| {
            r.rss_bytes as f64 / MIB
        }),
        ("host (live heap)", RGBColor(140, 80, 170), |r| {
            r.heap_bytes as f64 / MIB
        }),
        (
            "GPU (renderer and GPU simulations)",
            RGBColor(200, 60, 40),
            |r| r.gpu_bytes as f64 / MIB,
        ),
        (
            "pooled simulations at capacity",
            RGBColor(30, 140, 60),
            |r| r.sim_bytes as f64 / MIB,
        ),
    ];
    let top = y_top(
        rows.iter()
            .flat_map(|r| series.iter().map(move |s| (s.2)(r))),
        1.0,
    );
    let root = BitMapBackend::new(path, SIZE).into_drawing_area();
    root.fill(&WHITE)?;
    let mut chart = ChartBuilder::on(&root)
        .caption("Memory", ("sans-serif", 24))
        .margin(16)
        .x_label_area_size(44)
        .y_label_area_size(64)
        .build_cartesian_2d(0.0..x_max, 0.0..top)?;
    chart
        .configure_mesh()
        .x_desc("simulated time (s)")
        .y_desc("MiB")
        .label_style(("sans-serif", 14))
        .draw()?;
    draw_marks(
        &mut chart,
        &conversion_marks(rows, |r| r.sim_time_s),
        0.0,
        top,
    )?;
    for (name, color, get) in series {
        if rows.iter().all(|r| get(r) == 0.0) {
            continue;
        }
        chart
            .draw_series(LineSeries::new(
                rows.iter().map(|r| (r.sim_time_s, get(r))),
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
        .position(SeriesLabelPosition::LowerRight)
        .draw()?;
    root.present()?;
    Ok(())
}

/// Patches by state (left axis) and particles simulated and drawn (right axis) over time.
fn patches(rows: &[FrameRow], path: &Path) -> PlotResult {
    let x_max = rows.last().map_or(1.0, |r| r.sim_time_s).max(0.02);
    let top = y_top(rows.iter().map(|r| f64::from(r.patches.live())), 1.0).ceil();
    let ptop = y_top(
        rows.iter()
            .flat_map(|r| [r.particles_active as f64, r.particles_drawn as f64]),
        1.0,
    );
    let root = BitMapBackend::new(path, SIZE).into_drawing_area();
    root.fill(&WHITE)?;
    let mut chart = ChartBuilder::on(&root)
        .caption("Patches and particles", ("sans-serif", 24))
        .margin(16)
        .x_label_area_size(44)
        .y_label_area_size(64)
        .right_y_label_area_size(80)
        .build_cartesian_2d(0.0..x_max, 0.0..top)?
        .set_secondary_coord(0.0..x_max, 0.0..ptop);
    chart
        .configure_mesh()
        .x_desc("simulated time (s)")
        .y_desc("patches")
        .label_style(("sans-serif", 14))
        .draw()?;
    chart
        .configure_secondary_axes()
        .y_desc("particles")
        .label_style(("sans-serif", 14))
        .draw()?;
    let states: [(&str, RGBColor, fn(&FrameRow) -> u32); 6] = [
        ("staging", RGBColor(150, 150, 150), |r| r.patches.staging),
        ("settling", RGBColor(230, 160, 30), |r| r.patches.settling),
        ("fading in", RGBColor(200, 200, 40), |r| r.patches.fading),
        ("active", RGBColor(30, 150, 50), |r| r.patches.active),
        ("at rest", RGBColor(200, 50, 50), |r| r.patches.resting),
        ("reverting", RGBColor(120, 60, 160), |r| r.patches.reverting),
    ];
    for (name, color, get) in states {
        if rows.iter().all(|r| get(r) == 0) {
            continue;
        }
        chart
            .draw_series(LineSeries::new(
                rows.iter().map(|r| (r.sim_time_s, f64::from(get(r)))),
                color.stroke_width(2),
            ))?
            .label(name)
            .legend(move |(x, y)| {
                PathElement::new(vec![(x, y), (x + 20, y)], color.stroke_width(2))
            });
    }
    let particle_series: [Series; 2] = [
        ("particles simulated", RGBColor(40, 40, 40), |r| {
            r.particles_active as f64
        }),
        ("particles drawn", RGBColor(90, 140, 230), |r| {
            r.particles_drawn as f64
        }),
    ];
    for (name, color, get) in particle_series {
        chart
            .draw_secondary_series(LineSeries::new(
                rows.iter().map(|r| (r.sim_time_s, get(r))),
                color,
            ))?
            .label(name)
            .legend(move |(x, y)| PathElement::new(vec![(x, y), (x + 20, y)], color));
    }
    chart
        .configure_series_labels()
        .label_font(("sans-serif", 14))
        .background_style(WHITE.mix(0.85))
        .border_style(BLACK)
        .position(SeriesLabelPosition::UpperLeft)
        .draw()?;
    root.present()?;
    Ok(())
}

/// `plots/experiment.png` of a laboratory experiment: on the left the deposit's profile
/// (height over distance from the axis or the back wall), the settled column's before the
/// release (collapses) and the fitted flank as a line through the profile at half its
/// height; on the right the energy over time (kinetic, gravitational above the base, elastic),
/// in units of one particle's `m g d`.
pub fn experiment_plot(
    r: &granterra_core::granular::experiment::ExperimentReport,
    path: &Path,
) -> Result<()> {
    register_font()?;
    draw_experiment(r, path).map_err(|e| anyhow!("{}: cannot draw the plot: {e}", path.display()))
}

fn draw_experiment(
    r: &granterra_core::granular::experiment::ExperimentReport,
    path: &Path,
) -> PlotResult {
    let root = BitMapBackend::new(path, (1400, 520)).into_drawing_area();
    root.fill(&WHITE)?;
    let (left, right) = root.split_horizontally(760);
    let d = r.particle_scale_m as f64;
    let heights = r
        .profile
        .iter()
        .chain(&r.column_profile)
        .map(|p| p[1] as f64);
    let top = y_top(heights, 4.0 * d);
    // The deposit's extent: the last bin with sand, with a margin.
    let last = r
        .profile
        .iter()
        .chain(&r.column_profile)
        .filter(|p| p[1] > 0.0)
        .map(|p| p[0] as f64)
        .fold(0.0, f64::max);
    let x_max = (last * 1.1 + 2.0 * d).max(top * 1.5);
    let mut chart = ChartBuilder::on(&left)
        .caption(format!("{}: deposit profile", r.kind), ("sans-serif", 22))
        .margin(16)
        .x_label_area_size(44)
        .y_label_area_size(64)
        .build_cartesian_2d(0.0..x_max, 0.0..top)?;
    chart
        .configure_mesh()
        .x_desc(if r.kind == "channel-collapse" {
            "distance from the back wall (m)"
        } else {
            "distance from the axis (m)"
        })
        .y_desc("height above the base (m)")
        .label_style(("sans-serif", 14))
        .draw()?;
    let sand = RGBColor(190, 130, 50);
    let grey = RGBColor(120, 120, 120);
    if !r.column_profile.is_empty() {
        chart
            .draw_series(LineSeries::new(
                r.column_profile.iter().map(|p| (p[0] as f64, p[1] as f64)),
                grey.stroke_width(2),
            ))?
            .label("settled column")
            .legend(move |(x, y)| {
                PathElement::new(vec![(x, y), (x + 20, y)], grey.stroke_width(2))
            });
    }
    chart
        .draw_series(LineSeries::new(
            r.profile.iter().map(|p| (p[0] as f64, p[1] as f64)),
            sand.stroke_width(3),
        ))?
        .label("deposit")
        .legend(move |(x, y)| PathElement::new(vec![(x, y), (x + 20, y)], sand.stroke_width(3)));
    if let Some(angle) = r.deposit.flank_angle_deg {
        // Through the profile where it falls to half the final height, over 20-80 % of it.
        let h = r.deposit.final_height_m as f64;
        let peak = r.profile.iter().position(|p| p[1] as f64 >= h).unwrap_or(0);
        if let Some(mid) = r.profile[peak..].iter().find(|p| (p[1] as f64) <= 0.5 * h) {
            let t = (angle as f64).to_radians().tan();
            let (x0, y0) = (mid[0] as f64, mid[1] as f64);
            let at = |y: f64| x0 + (y0 - y) / t;
            let blue = RGBColor(30, 60, 200);
            chart
                .draw_series(LineSeries::new(
                    [(at(0.8 * h), 0.8 * h), (at(0.2 * h), 0.2 * h)],
                    blue.stroke_width(2),
                ))?
                .label(format!("flank {angle:.1} degrees (20-80 %)"))
                .legend(move |(x, y)| {
                    PathElement::new(vec![(x, y), (x + 20, y)], blue.stroke_width(2))
                });
        }
    }
    chart
        .configure_series_labels()
        .label_font(("sans-serif", 14))
        .background_style(WHITE.mix(0.85))
        .border_style(BLACK)
        .position(SeriesLabelPosition::UpperRight)
        .draw()?;

    let t0 = r.energy.first().map_or(0.0, |e| e.t_s);
    let t1 = r.energy.last().map_or(1.0, |e| e.t_s).max(t0 + 0.02);
    let e_top = y_top(
        r.energy
            .iter()
            .flat_map(|e| [e.kinetic, e.potential, e.elastic]),
        1.0,
    );
    let mut chart = ChartBuilder::on(&right)
        .caption("energy", ("sans-serif", 22))
        .margin(16)
        .x_label_area_size(44)
        .y_label_area_size(72)
        .build_cartesian_2d(t0..t1, 0.0..e_top)?;
    chart
        .configure_mesh()
        .x_desc("simulated time (s)")
        .y_desc("energy (particle m g d)")
        .label_style(("sans-serif", 14))
        .draw()?;
    type Part = fn(&granterra_core::granular::experiment::EnergySample) -> f64;
    let series: [(&str, RGBColor, Part); 3] = [
        ("gravitational above the base", RGBColor(30, 90, 180), |e| {
            e.potential
        }),
        ("kinetic", RGBColor(200, 60, 40), |e| e.kinetic),
        ("elastic", RGBColor(30, 140, 60), |e| e.elastic),
    ];
    for (name, color, get) in series {
        chart
            .draw_series(LineSeries::new(
                r.energy.iter().map(|e| (e.t_s, get(e))),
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

    #[test]
    fn plots_of_a_run_with_patches_and_conversions() {
        use granterra_core::metrics::PatchCounts;
        let rows: Vec<FrameRow> = (0..200u64)
            .map(|i| FrameRow {
                frame: i,
                sim_time_s: (i + 1) as f64 * 0.02,
                frame_ms: if i == 50 { 40.0 } else { 16.0 },
                update_ms: 8.0,
                render_ms: 6.0,
                convert_ms: if i == 50 { 20.0 } else { 0.0 },
                patches: PatchCounts {
                    active: u32::from(i >= 50),
                    ..Default::default()
                },
                particles_active: if i >= 50 { 4000 } else { 0 },
                particles_drawn: if i >= 50 { 4000 } else { 0 },
                rss_bytes: 100 << 20,
                gpu_bytes: 50 << 20,
                sim_bytes: 10 << 20,
                ..Default::default()
            })
            .collect();
        let dir = std::env::temp_dir().join(format!("granterra-plots-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let paths = write_plots(&rows, &dir).unwrap();
        let names: Vec<String> = paths
            .iter()
            .map(|p| p.file_name().unwrap().to_string_lossy().into_owned())
            .collect();
        assert_eq!(
            names,
            [
                "frame_rate.png",
                "update_vs_render.png",
                "memory.png",
                "patches.png"
            ]
        );
        for p in &paths {
            let img = image::open(p).unwrap();
            assert_eq!((img.width(), img.height()), SIZE);
        }
        assert_eq!(conversion_marks(&rows, |r| r.frame as f64), vec![50.0]);
        std::fs::remove_dir_all(&dir).ok();
    }
}
