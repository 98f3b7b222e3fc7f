// Stage body_reduce (CPU twin: granterra_core::granular::kernels::body_reduce): every body sums
// the forces and torques of its own particles, plus gravity. `body_reduce` runs one invocation
// per body and handles bodies of up to SMALL_BODY particles (granules: a fixed 4, in index
// order as on the CPU); `body_reduce_object` runs one workgroup per larger body (an object of
// thousands of particles): strided partial sums, then a tree reduction in workgroup memory.
// The `w` lanes carry the contact and history-overflow counts of the body's particles.

@group(0) @binding(0) var<uniform> params: SimParams;
@group(0) @binding(1) var<storage, read> body_static: array<BodyStatic>;
@group(0) @binding(2) var<storage, read> bodies: array<BodyDyn>;
@group(0) @binding(3) var<storage, read> positions: array<vec4<f32>>;
@group(0) @binding(4) var<storage, read> particle_ft: array<ForceTorque>;
@group(0) @binding(5) var<storage, read_write> body_ft: array<ForceTorque>;
@group(0) @binding(6) var<storage, read> objects: array<u32>;

@compute @workgroup_size(256)
fn body_reduce(@builtin(workgroup_id) wid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>,
               @builtin(local_invocation_index) lid: u32) {
    let b = linear_index(wid, nwg, lid);
    if b >= params.n_bodies {
        return;
    }
    let s = body_static[b];
    if s.count > SMALL_BODY {
        return;
    }
    let x = bodies[b].pos.xyz;
    var f = vec3<f32>(0.0);
    var t = vec3<f32>(0.0);
    var counts = vec2<f32>(0.0);
    for (var p = s.first; p < s.first + s.count; p++) {
        let ft = particle_ft[p];
        let arm = positions[p].xyz - x;
        f = f + ft.force.xyz;
        t = t + (cross(arm, ft.force.xyz) + ft.torque.xyz);
        counts = counts + vec2<f32>(ft.force.w, ft.torque.w);
    }
    body_ft[b] = ForceTorque(vec4<f32>(f + params.gravity * s.mass, counts.x),
                             vec4<f32>(t, counts.y));
}

var<workgroup> red_f: array<vec3<f32>, 256>;
var<workgroup> red_t: array<vec3<f32>, 256>;
var<workgroup> red_c: array<vec2<f32>, 256>;

@compute @workgroup_size(256)
fn body_reduce_object(@builtin(workgroup_id) wid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>,
                      @builtin(local_invocation_index) lid: u32) {
    let o = linear_group(wid, nwg);
    if o >= params.n_objects {
        return;
    }
    let b = objects[o];
    let s = body_static[b];
    let x = bodies[b].pos.xyz;
    var f = vec3<f32>(0.0);
    var t = vec3<f32>(0.0);
    var counts = vec2<f32>(0.0);
    for (var p = s.first + lid; p < s.first + s.count; p += WG) {
        let ft = particle_ft[p];
        let arm = positions[p].xyz - x;
        f = f + ft.force.xyz;
        t = t + (cross(arm, ft.force.xyz) + ft.torque.xyz);
        counts = counts + vec2<f32>(ft.force.w, ft.torque.w);
    }
    red_f[lid] = f;
    red_t[lid] = t;
    red_c[lid] = counts;
    workgroupBarrier();
    for (var half = WG / 2u; half > 0u; half = half / 2u) {
        if lid < half {
            red_f[lid] = red_f[lid] + red_f[lid + half];
            red_t[lid] = red_t[lid] + red_t[lid + half];
            red_c[lid] = red_c[lid] + red_c[lid + half];
        }
        workgroupBarrier();
    }
    if lid == 0u {
        body_ft[b] = ForceTorque(vec4<f32>(red_f[0] + params.gravity * s.mass, red_c[0].x),
                                 vec4<f32>(red_t[0], red_c[0].y));
    }
}
