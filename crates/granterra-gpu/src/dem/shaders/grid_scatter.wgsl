// Stage grid_scatter (CPU twin: granterra_core::granular::grid::grid_scatter): particle indices
// into cell order. `grid_scatter` puts particle i at `cell_start[c] + rank` (the rank from
// grid_count's atomic, so no atomics here); `grid_cell_sort` then orders each cell's short run
// by particle index, which makes the result identical to the CPU's stable scatter (and the
// order of contact sums deterministic).

@group(0) @binding(0) var<uniform> params: SimParams;
// read_write: it shares the force buffer with `sorted_index` (one usage per buffer and dispatch).
@group(0) @binding(1) var<storage, read_write> cell_rank: array<vec2<u32>>;
@group(0) @binding(2) var<storage, read> cell_start: array<u32>;
@group(0) @binding(3) var<storage, read_write> sorted_index: array<u32>;

@compute @workgroup_size(256)
fn grid_scatter(@builtin(workgroup_id) wid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>,
                @builtin(local_invocation_index) lid: u32) {
    let i = linear_index(wid, nwg, lid);
    if i >= params.n_particles {
        return;
    }
    let cr = cell_rank[i];
    sorted_index[cell_start[cr.x] + cr.y] = i;
}

@compute @workgroup_size(256)
fn grid_cell_sort(@builtin(workgroup_id) wid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>,
                  @builtin(local_invocation_index) lid: u32) {
    let c = linear_index(wid, nwg, lid);
    if c >= params.cell_count {
        return;
    }
    let start = cell_start[c];
    let end = cell_start[c + 1u];
    // Insertion sort: cells hold a handful of particles.
    for (var k = start + 1u; k < end; k++) {
        let v = sorted_index[k];
        var j = k;
        while j > start && sorted_index[j - 1u] > v {
            sorted_index[j] = sorted_index[j - 1u];
            j = j - 1u;
        }
        sorted_index[j] = v;
    }
}
