//! Conversion work off the frame ([`ConversionBudget::settle_thread`]): heightfield ->
//! granules, allocation, upload and settling of one patch on a worker thread, in a CPU
//! simulation of its own that the pooled backend then adopts settled
//! ([`GranularBackend::adopt`]); and a revert's depth image ([`DepthJob`]).
//!
//! The worker runs at the lowest scheduling priority, in a rayon pool of its own (the frame
//! loop's pool is never handed its tasks), so it takes the cores' idle time and yields them
//! to the frame. It settles frame by frame with the rule the manager applies in frames (at
//! least one frame, `settle_frames` or rest, never before the settling drag is released), so
//! the adopted simulation is bit-identical to the patch settled in frames. In lock step (the
//! default) each update gives it the frames it has due and waits while it is more than one
//! frame behind; free-running it settles on wall time.
//!
//! [`ConversionBudget::settle_thread`]: super::ConversionBudget::settle_thread

use std::sync::{Arc, Condvar, Mutex, MutexGuard};

use super::workers::{WorkerHandle, spawn_worker};
use crate::convert::{
    GranulePatch, OrthoCamera, PatchSpec, SampledDepth, ToGranulesOptions, depth_render,
    sample_depth_in_window, to_granules,
};
use crate::granular::{CpuBackend, FrameStats, GranularBackend, Material, SimConfig, Walls};
use crate::heightfield::{HeightWindow, Heightfield, Rect};

/// Everything the worker needs to settle a patch as the manager would in frames.
#[derive(Debug, Clone)]
pub(super) struct SettlePlan {
    /// A copy of the heightfield (the worker owns it).
    pub hf: Heightfield,
    pub spec: PatchSpec,
    pub opts: ToGranulesOptions,
    /// Material, capacities and grid height of the pooled simulations.
    pub sim: PatchSim,
    /// Settled after this many frames, or at rest, whichever comes first...
    pub settle_frames: u32,
    /// ...but never before this many (the settling drag's).
    pub drag_frames: u32,
    /// The fault limit on kinetic energy per particle, sim units.
    pub ke_limit: f64,
    /// Settle on wall time instead of keeping step with the frames given.
    pub free_running: bool,
    /// Worker threads (the frame loop's count).
    pub threads: usize,
}

/// What every pooled simulation is allocated with, besides the patch's own bounds.
#[derive(Debug, Clone, Copy)]
pub(super) struct PatchSim {
    pub material: Material,
    pub body_capacity: usize,
    pub particle_capacity: usize,
    /// Height of the grid above its floor, metres.
    pub grid_height_m: f32,
}

impl PatchSim {
    /// The simulation configuration of patch `g` (its granules' bounds, the pool's fixed
    /// capacity and grid height, walls at the grid's sides outside the frozen ring: an object
    /// or a granule thrown over the ring cannot leave the patch's simulation).
    pub(super) fn config(&self, g: &GranulePatch, particle_scale_m: f32) -> SimConfig {
        let mut config: SimConfig = g.sim_config(self.material);
        config.body_capacity = self.body_capacity;
        config.particle_capacity = self.particle_capacity;
        // A grid of fixed height: every lease allocates the same.
        config.bounds_max.y = config.bounds_min.y + self.grid_height_m / particle_scale_m;
        config.walls = Some(Walls {
            min: [config.bounds_min.x, config.bounds_min.z],
            max: [config.bounds_max.x, config.bounds_max.z],
        });
        config
    }
}

/// Whether a patch settled for `frames` frames, at rest after the last or not, is done: the
/// manager's rule for settling in frames.
pub(super) fn settled(frames: u32, at_rest: bool, settle_frames: u32, drag_frames: u32) -> bool {
    frames >= 1 && (frames >= settle_frames || at_rest) && frames >= drag_frames
}

/// A non-finite or runaway kinetic energy in a frame's statistics (limit per particle, sim
/// units): the fault's message.
pub(super) fn energy_fault(st: &FrameStats, ke_limit: f64) -> Option<String> {
    if !st.kinetic_energy.is_finite() {
        return Some(format!("non-finite kinetic energy in frame {}", st.frame));
    }
    let n = st.particles.max(1) as f64;
    if st.kinetic_energy / n > ke_limit {
        return Some(format!(
            "runaway energy in frame {}: {:.3e} per particle (limit {:.3e})",
            st.frame,
            st.kinetic_energy / n,
            ke_limit
        ));
    }
    None
}

/// A patch settled by the worker.
#[derive(Debug)]
pub(super) struct Settled {
    pub granules: GranulePatch,
    pub backend: CpuBackend,
    pub frames: u32,
    pub substeps: u64,
    pub particle_substeps: u64,
}

#[derive(Debug, Default)]
struct Progress {
    /// Frames the worker may have settled (lock step).
    allowed: u64,
    /// Frames it has settled.
    done: u64,
    /// The patch has settled (set with the last frame's `done`; the result follows).
    settled: bool,
    /// It has stopped (settled, failed or cancelled).
    finished: bool,
    /// The patch is gone: stop.
    cancelled: bool,
}

#[derive(Debug, Default)]
struct Shared {
    progress: Mutex<Progress>,
    changed: Condvar,
}

impl Shared {
    fn lock(&self) -> MutexGuard<'_, Progress> {
        // A panic elsewhere cannot leave the counters half-written: take them as they are.
        self.progress.lock().unwrap_or_else(|e| e.into_inner())
    }
}

/// Marks the worker finished however it ends (a panic included).
struct FinishOnDrop(Arc<Shared>);

impl Drop for FinishOnDrop {
    fn drop(&mut self) {
        self.0.lock().finished = true;
        self.0.changed.notify_all();
    }
}

/// A patch being converted and settled on a worker thread. Dropping it stops the worker
/// (its result is thrown away).
#[derive(Debug)]
pub(super) struct SettleJob {
    handle: Option<WorkerHandle<Settled>>,
    shared: Arc<Shared>,
    free_running: bool,
}

impl SettleJob {
    /// Starts the worker; where no thread can be started, nothing runs (the plan is dropped).
    pub(super) fn spawn(plan: SettlePlan) -> Option<Self> {
        let shared = Arc::new(Shared::default());
        let free_running = plan.free_running;
        let threads = plan.threads;
        // The guard travels with the plan: however the worker ends (its pool refused, an
        // error, a panic), it is marked finished, so an update waiting on it wakes.
        let input = (plan, FinishOnDrop(Arc::clone(&shared)));
        let handle = spawn_worker("settle", threads, input, |(plan, finish)| {
            run(plan, &finish.0)
        })
        .ok()?;
        Some(Self {
            handle: Some(handle),
            shared,
            free_running,
        })
    }

    /// Gives the worker `frames` more frames of simulated time; in lock step, waits while it
    /// is more than one frame behind the frames given (not at all free-running). The time
    /// waited, milliseconds (0 where it did not wait).
    pub(super) fn advance(&mut self, frames: u32) -> f64 {
        let mut p = self.shared.lock();
        p.allowed += u64::from(frames);
        self.shared.changed.notify_all();
        let behind = |p: &Progress| !p.finished && !p.settled && p.done + 1 < p.allowed;
        if self.free_running || !behind(&p) {
            return 0.0;
        }
        let t = std::time::Instant::now();
        while behind(&p) {
            p = self
                .shared
                .changed
                .wait(p)
                .unwrap_or_else(|e| e.into_inner());
        }
        t.elapsed().as_secs_f64() * 1e3
    }

    /// Whether the worker has settled the patch or stopped ([`SettleJob::take`] then waits
    /// at most for the thread to hand its result over).
    pub(super) fn is_finished(&self) -> bool {
        let p = self.shared.lock();
        p.finished || p.settled
    }

    /// The settled patch (blocks until the worker ends); a fault, an error or a panic there
    /// is an error naming it.
    pub(super) fn take(mut self) -> Result<Settled, String> {
        self.handle
            .take()
            .ok_or("the settle thread was taken")?
            .join("settle")
    }
}

impl Drop for SettleJob {
    fn drop(&mut self) {
        self.shared.lock().cancelled = true;
        self.shared.changed.notify_all();
    }
}

/// The worker: the conversion, the allocation and upload, then frame after frame until the
/// patch has settled.
fn run(plan: SettlePlan, shared: &Shared) -> Result<Settled, String> {
    let SettlePlan {
        hf,
        spec,
        opts,
        sim,
        settle_frames,
        drag_frames,
        ke_limit,
        free_running,
        threads: _,
    } = plan;
    let granules = to_granules(&hf, &spec, &opts).map_err(|e| format!("to granules: {e}"))?;
    drop(hf);
    let mut backend = CpuBackend::new();
    backend
        .allocate(sim.config(&granules, spec.particle_scale_m))
        .map_err(|e| format!("allocate: {e}"))?;
    for chunk in &granules.chunks {
        backend
            .upload(&chunk.to_upload())
            .map_err(|e| format!("upload: {e}"))?;
    }
    let particles = backend.stats().particles as u64;
    let (mut frames, mut at_rest, mut substeps) = (0u32, false, 0u64);
    while !settled(frames, at_rest, settle_frames, drag_frames) {
        {
            let mut p = shared.lock();
            while !p.cancelled && !free_running && p.allowed <= u64::from(frames) {
                p = shared.changed.wait(p).unwrap_or_else(|e| e.into_inner());
            }
            if p.cancelled {
                return Err("settle thread: cancelled".into());
            }
        }
        let st = backend.step_frame().map_err(|e| e.to_string())?;
        if let Some(msg) = energy_fault(&st, ke_limit) {
            return Err(msg);
        }
        frames += 1;
        at_rest = st.at_rest;
        substeps += u64::from(st.substeps);
        {
            let mut p = shared.lock();
            p.done = u64::from(frames);
            p.settled = settled(frames, at_rest, settle_frames, drag_frames);
        }
        shared.changed.notify_all();
    }
    Ok(Settled {
        granules,
        backend,
        frames,
        substeps,
        particle_substeps: substeps * particles,
    })
}

/// A revert's depth image drawn on a worker thread (lowest priority, a rayon pool of its
/// own) and reduced there to the heightfield's samples over the patch
/// ([`crate::convert::sample_depth_in_window`], from a window of the terrain): the image
/// [`crate::convert::depth_render`] draws (bit-identical to [`super::SlicedDepthRender`]'s,
/// however sliced) and the samples [`crate::convert::splice_depth`] would take of it, taken
/// in by a later update, which only writes them. Dropping it throws them away (a contact
/// cancelled the revert).
#[derive(Debug)]
pub(super) struct DepthJob {
    handle: WorkerHandle<SampledDepth>,
}

/// What a [`DepthJob`] draws and samples: the particles (world, metres) and their radius,
/// the camera and image size, the patch, its samples and the terrain window around them.
pub(super) struct DepthInput {
    pub positions: Vec<glam::Vec3>,
    pub radius_m: f32,
    pub camera: OrthoCamera,
    pub size: [u32; 2],
    pub spec: PatchSpec,
    pub rect: Rect,
    pub window: HeightWindow,
}

impl DepthJob {
    /// Starts drawing and sampling `input` with `threads` workers
    /// ([`crate::convert::depth_render`]: the sort by z included). Where no thread can be
    /// started the input comes back.
    pub(super) fn spawn(input: DepthInput, threads: usize) -> Result<Self, DepthInput> {
        let handle = spawn_worker("depth", threads, input, move |d: DepthInput| {
            let [width, height] = d.size;
            depth_render(&d.positions, d.radius_m, &d.camera, width, height)
                .and_then(|image| sample_depth_in_window(&d.window, d.rect, &d.spec, &image))
                .map_err(|e| format!("to heightfield: {e}"))
        })?;
        Ok(Self { handle })
    }

    /// Whether the samples are ready (taking them will not block).
    pub(super) fn is_finished(&self) -> bool {
        self.handle.is_finished()
    }

    /// The samples (blocks until they are done); a panic there is an error naming it.
    pub(super) fn take(self) -> Result<SampledDepth, String> {
        self.handle.join("depth")
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_settle_rule_waits_for_the_drag_and_takes_rest_or_the_frame_count() {
        // settle_frames 20, drag 60: never before 60 frames, even at rest.
        assert!(!settled(59, true, 20, 60));
        assert!(settled(60, false, 20, 60));
        // No drag: rest ends it early, the count ends it otherwise; never before one frame.
        assert!(settled(3, true, 20, 0));
        assert!(!settled(3, false, 20, 0));
        assert!(settled(20, false, 20, 0));
        assert!(!settled(0, true, 0, 0));
    }
}
