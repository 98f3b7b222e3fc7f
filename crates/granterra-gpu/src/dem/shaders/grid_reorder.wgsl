// Stage grid_reorder (CPU twin: granterra_core::granular::grid::grid_reorder): positions copied
// into cell order (with the particle index alongside) for the contact search, and each
// particle's velocity computed from its body, `v = V + w x (R o)`, as particle_update computes
// the position (no per-particle velocity buffer: the body state holds it).

@group(0) @binding(0) var<uniform> params: SimParams;
@group(0) @binding(1) var<storage, read> sorted_index: array<u32>;
@group(0) @binding(2) var<storage, read> positions: array<vec4<f32>>;
@group(0) @binding(3) var<storage, read> particle_static: array<ParticleStatic>;
@group(0) @binding(4) var<storage, read_write> sorted: array<SortedParticle>;
@group(0) @binding(5) var<storage, read> bodies: array<BodyDyn>;

@compute @workgroup_size(256)
fn grid_reorder(@builtin(workgroup_id) wid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>,
                @builtin(local_invocation_index) lid: u32) {
    let k = linear_index(wid, nwg, lid);
    if k >= params.n_particles {
        return;
    }
    let i = sorted_index[k];
    let ps = particle_static[i];
    let body = bodies[ps.body];
    let r = quat_rotate(body.q, ps.offset);
    sorted[k] = SortedParticle(positions[i], body.vel.xyz + cross(body.omega.xyz, r), i);
}
