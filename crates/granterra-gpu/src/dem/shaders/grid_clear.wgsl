// Stage grid_clear (CPU twin: granterra_core::granular::grid::grid_clear): zero the per-cell
// counters, plus the one extra entry that prefix_scan turns into the total.

@group(0) @binding(0) var<uniform> params: SimParams;
@group(0) @binding(1) var<storage, read_write> cells: array<u32>;

@compute @workgroup_size(256)
fn grid_clear(@builtin(workgroup_id) wid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>,
              @builtin(local_invocation_index) lid: u32) {
    let c = linear_index(wid, nwg, lid);
    if c > params.cell_count {
        return;
    }
    cells[c] = 0u;
}
