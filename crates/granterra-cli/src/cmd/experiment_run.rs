//! `granterra run` of a scene with an `[experiment]` table: the laboratory experiment on the
//! CPU stepper, then `experiment.json` (its measurements), `plots/experiment.png` (the
//! deposit's profile with its fitted flank, and the energy over time), `particles_0.ply` and
//! the files every run writes (metrics, events, summary and their plots).

use std::path::{Path, PathBuf};
use std::time::Instant;

use anyhow::{Context, Result, bail};
use granterra_core::granular::GranularError;
use granterra_core::granular::experiment::{self, FrameSample};
use granterra_core::metrics::{
    Event, EventLog, FrameRow, MetricsCsv, PatchCounts, RunSummary, heap_bytes, rss_bytes,
};
use granterra_core::scene::Scene;

use super::run::Settings;
use super::scenario::Backend;
use crate::output::{OutputDir, finish_outputs, write_particles_ply};

/// The files an experiment run writes besides the plots.
const EXPERIMENT_FILES: [&str; 5] = [
    "metrics.csv",
    "events.jsonl",
    "summary.json",
    "experiment.json",
    "particles_0.ply",
];

/// Runs the scene's experiment to its end and writes its outputs; prints a summary line.
pub fn run_experiment(scene: Scene, s: &Settings, inputs: &[PathBuf]) -> Result<()> {
    let Some(spec) = scene.experiment.clone() else {
        bail!("{}: the scene has no [experiment]", scene.source.display());
    };
    if s.backend == Backend::Gpu {
        bail!(
            "{}: experiment: the laboratory experiments run on the CPU stepper (--backend cpu)",
            scene.source.display()
        );
    }
    let input_refs: Vec<&Path> = inputs.iter().map(PathBuf::as_path).collect();
    let out = OutputDir::prepare(&s.out, &input_refs)?;
    let name = scene.name();
    let mut csv = MetricsCsv::create(&out.file("metrics.csv"))?;
    let mut log = EventLog::create(&out.file("events.jsonl"))?;
    log.log(
        &Event::new(0.0, None, "run_started")
            .with("scene", &name)
            .with("backend", "cpu")
            .with("experiment", spec.kind()),
    )?;

    let wall = Instant::now();
    let mut rows: Vec<FrameRow> = Vec::new();
    let mut phase = None;
    let mut last = Instant::now();
    let mut io_error: Option<anyhow::Error> = None;
    let mut on_frame = |f: &FrameSample| {
        let ms = last.elapsed().as_secs_f64() * 1e3;
        last = Instant::now();
        let t = f.stats.sim_time_s;
        let mut write = || -> Result<()> {
            if phase != Some(f.phase) {
                phase = Some(f.phase);
                log.log(
                    &Event::new(t, Some(0), "experiment_phase")
                        .with("phase", f.phase.name())
                        .with("granules", f.granules),
                )?;
            }
            let row = FrameRow {
                frame: rows.len() as u64,
                sim_time_s: t,
                frame_ms: ms,
                update_ms: ms,
                interval_ms: ms,
                particles_active: if f.stats.at_rest {
                    0
                } else {
                    f.stats.particles as u64
                },
                patches: PatchCounts {
                    active: u32::from(!f.stats.at_rest),
                    resting: u32::from(f.stats.at_rest),
                    ..PatchCounts::default()
                },
                patch_frames_stepped: 1,
                history_overflow: f.stats.history_overflow,
                contact_passes: f.stats.passes,
                rss_bytes: rss_bytes(),
                heap_bytes: heap_bytes(),
                ..FrameRow::default()
            };
            csv.write_row(&row)?;
            rows.push(row);
            Ok(())
        };
        if io_error.is_none() {
            io_error = write().err();
        }
        if f.stats.frame % 250 == 0 {
            eprintln!(
                "{name}: {} frames, {t:.1} s simulated, {} granules ({})",
                f.stats.frame,
                f.granules,
                f.phase.name()
            );
        }
        io_error.is_none() && !crate::interrupt::requested()
    };
    crate::interrupt::install();
    let result = experiment::run(&spec, &scene.material, scene.run.seed, &mut on_frame);
    if let Some(e) = io_error {
        return Err(e);
    }
    let wall_s = wall.elapsed().as_secs_f64();
    let fill = |summary: &mut RunSummary, interrupted: bool| {
        summary.scene = name.clone();
        summary.backend = "cpu".to_owned();
        summary.rendered = false;
        summary.wall_time_s = wall_s;
        summary.interrupted = interrupted;
    };
    if matches!(result, Err(GranularError::Stopped)) {
        // Interrupted: the frames so far, without the measurements of an unfinished run.
        let t = rows.last().map_or(0.0, |r| r.sim_time_s);
        let finished = Event::new(t, None, "run_finished")
            .with("frames", rows.len())
            .with("wall_s", wall_s)
            .with("interrupted", true);
        let files = EXPERIMENT_FILES[..3]
            .iter()
            .map(|f| (*f).to_owned())
            .collect();
        let summary = finish_outputs(&out, &rows, files, 0, log, csv, finished, |s| fill(s, true))?;
        return Err(crate::interrupt::Interrupted::new(summary.frames, out.root()).into());
    }
    let done = result.with_context(|| format!("{}: experiment", scene.source.display()))?;
    let report = &done.report;

    let json = out.file("experiment.json");
    let text = serde_json::to_string_pretty(report).context("experiment.json")?;
    std::fs::write(&json, text + "\n")
        .with_context(|| format!("{}: cannot write the measurements", json.display()))?;
    let sim = &done.sim;
    let st = sim.state();
    let positions: Vec<[f32; 3]> = st
        .particles
        .position
        .iter()
        .map(|p| sim.to_world(p.truncate()).to_array())
        .collect();
    let bodies: Vec<u32> = st.particles.position.iter().map(|p| p.w as u32).collect();
    write_particles_ply(
        &out.file("particles_0.ply"),
        &positions,
        &bodies,
        sim.config().particle_scale_m,
        &[format!("experiment {}", report.kind)],
    )?;
    let mut files: Vec<String> = EXPERIMENT_FILES.iter().map(|f| (*f).to_owned()).collect();
    let plot = out.subdir("plots")?.join("experiment.png");
    crate::plots::experiment_plot(report, &plot)?;
    files.push("plots/experiment.png".to_owned());

    let finished = Event::new(sim.sim_time_s(), None, "run_finished")
        .with("frames", rows.len())
        .with("wall_s", wall_s)
        .with("at_rest", report.at_rest)
        .with("interrupted", false);
    finish_outputs(&out, &rows, files, 0, log, csv, finished, |s| {
        fill(s, false)
    })?;
    let d = &report.deposit;
    let column = report.column.map_or(String::new(), |c| {
        format!(
            "column H {:.3} m, R {:.3} m, a {:.2}; ",
            c.height_m, c.size_m, c.aspect_ratio
        )
    });
    let flank = d.flank_angle_deg.map_or("no flank to fit".to_owned(), |a| {
        format!("flank {a:.1} degrees")
    });
    println!(
        "{} ({} granules, seed {}): {column}runout {:.3} m, final height {:.3} m, {flank}; {} in {:.2} s; written to {}/",
        report.kind,
        report.granules,
        report.seed,
        d.runout_m,
        d.final_height_m,
        if report.at_rest {
            "at rest"
        } else {
            "not at rest"
        },
        report.flow_s,
        out.root().display()
    );
    Ok(())
}
