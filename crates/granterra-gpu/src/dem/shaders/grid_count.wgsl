// Stage grid_count (CPU twin: granterra_core::granular::grid::grid_count): the cell of every
// particle and the number of particles per cell. The atomic increment also returns the
// particle's rank within its cell, kept for grid_scatter (the only atomics of the stepper).

@group(0) @binding(0) var<uniform> params: SimParams;
@group(0) @binding(1) var<storage, read> positions: array<vec4<f32>>;
@group(0) @binding(2) var<storage, read_write> cell_rank: array<vec2<u32>>;
@group(0) @binding(3) var<storage, read_write> cells: array<atomic<u32>>;

@compute @workgroup_size(256)
fn grid_count(@builtin(workgroup_id) wid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>,
              @builtin(local_invocation_index) lid: u32) {
    let i = linear_index(wid, nwg, lid);
    if i >= params.n_particles {
        return;
    }
    let c = cell_index(params, cell_coords(params, positions[i].xyz));
    let r = atomicAdd(&cells[c], 1u);
    cell_rank[i] = vec2<u32>(c, r);
}
