// Stage particle_update (CPU twin: granterra_core::granular::kernels::particle_update): world
// position of every particle from its body, `x = X + R o`; `w` of the position is the body id.
// The velocity `V + w x (R o)` is not stored: grid_reorder computes it from the body.

@group(0) @binding(0) var<uniform> params: SimParams;
@group(0) @binding(1) var<storage, read> particle_static: array<ParticleStatic>;
@group(0) @binding(2) var<storage, read> bodies: array<BodyDyn>;
@group(0) @binding(3) var<storage, read_write> positions: array<vec4<f32>>;

@compute @workgroup_size(256)
fn particle_update(@builtin(workgroup_id) wid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>,
                   @builtin(local_invocation_index) lid: u32) {
    let p = linear_index(wid, nwg, lid);
    if p >= params.n_particles {
        return;
    }
    let ps = particle_static[p];
    let body = bodies[ps.body];
    let r = quat_rotate(body.q, ps.offset);
    positions[p] = vec4<f32>(body.pos.xyz + r, f32(ps.body));
}
