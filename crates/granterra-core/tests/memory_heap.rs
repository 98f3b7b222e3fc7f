//! The live heap over many patch cycles: a lease, its conversion and settling on worker
//! threads, the revert and the return to the pool leave nothing behind. The whole binary's
//! allocations are counted (`CountingAllocator` is its global allocator), so it holds this one
//! test.

use granterra_core::granular::CpuBackend;
use granterra_core::heightfield::Heightfield;
use granterra_core::manager::*;
use granterra_core::metrics::{CountingAllocator, heap_bytes};

mod manager_support;

use manager_support::*;

#[global_allocator]
static ALLOCATOR: CountingAllocator = CountingAllocator;

/// Cycles run before the first measurement (the pool's simulations, the threads' first
/// allocations and the manager's buffers reach their sizes).
const WARM_UP: usize = 3;
/// Cycles measured after the warm-up.
const MEASURED: usize = 6;
/// Growth allowed per cycle: the soak's target (under 1 MB per 10 minutes of resident
/// memory) over the patch cycles the soak runs in 10 minutes (641 an hour: 107).
const GROWTH_PER_CYCLE: u64 = 1_000_000 / 107;

#[test]
fn the_live_heap_stays_flat_over_patch_cycles_on_worker_threads() {
    let settings = {
        let mut cfg = small_patches();
        cfg.pool.size = 2;
        cfg.conversion.settle_frames = 25;
        cfg.conversion.fade_in_s = 0.0;
        cfg.revert.after_s = 0.6;
        cfg.conversion.budget = ConversionBudget {
            to_granules_thread: true,
            settle_thread: true,
            ..Default::default()
        };
        cfg
    };
    let mut hf = Heightfield::from_vec(40, 24, 0.5, vec![SURFACE; 40 * 24]).unwrap();
    let mut m = TerrainManager::new(settings, vec![CpuBackend::new(), CpuBackend::new()]).unwrap();
    let mut now = 0.0;
    let mut heap = Vec::new();
    let mut reverted = 0;
    for cycle in 0..WARM_UP + MEASURED {
        let a = m.request_patch([5.0, 6.0], now).unwrap();
        let b = m.request_patch([14.5, 6.0], now).unwrap();
        let mut frames = 0;
        while m.patch(a).is_some() || m.patch(b).is_some() {
            now += DT;
            m.update(&mut hf, now, DT);
            reverted += m
                .events_drain()
                .into_iter()
                .filter(|e| e.reason == Reason::Reverted)
                .count();
            frames += 1;
            assert!(frames < 2000, "cycle {cycle}: the patches did not return");
            // A worker may still be converting.
            std::thread::sleep(std::time::Duration::from_micros(200));
        }
        assert_eq!(m.free_slots(), 2);
        heap.push(heap_bytes());
    }
    assert_eq!(reverted, 2 * (WARM_UP + MEASURED));
    let base = heap[WARM_UP - 1];
    let worst = heap[WARM_UP..].iter().copied().max().unwrap();
    println!(
        "live heap after each cycle (bytes): {heap:?}; largest growth after the warm-up {} over {MEASURED} cycles",
        worst as i64 - base as i64
    );
    assert!(base > 0, "the counting allocator is installed");
    assert!(
        worst <= base + GROWTH_PER_CYCLE * MEASURED as u64,
        "the live heap grew from {base} to {worst} bytes over {MEASURED} cycles (at most {} a cycle)",
        GROWTH_PER_CYCLE
    );
}
