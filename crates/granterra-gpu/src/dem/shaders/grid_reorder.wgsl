// Stage grid_reorder (CPU twin: granterra_core::granular::grid::grid_reorder): positions and
// velocities copied into cell order (with the particle index alongside) for the contact search.

@group(0) @binding(0) var<uniform> params: SimParams;
@group(0) @binding(1) var<storage, read> sorted_index: array<u32>;
@group(0) @binding(2) var<storage, read> positions: array<vec4<f32>>;
@group(0) @binding(3) var<storage, read> velocities: array<vec4<f32>>;
@group(0) @binding(4) var<storage, read_write> sorted: array<SortedParticle>;

@compute @workgroup_size(256)
fn grid_reorder(@builtin(workgroup_id) wid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>,
                @builtin(local_invocation_index) lid: u32) {
    let k = linear_index(wid, nwg, lid);
    if k >= params.n_particles {
        return;
    }
    let i = sorted_index[k];
    sorted[k] = SortedParticle(positions[i], velocities[i].xyz, i);
}
