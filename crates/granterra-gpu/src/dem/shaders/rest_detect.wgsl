// Stage rest_detect (CPU twin: granterra_core::granular::kernels::rest_detect), once per frame:
// a body whose kinetic energy per mass is under 0.5 rest_speed^2 accumulates rest time, any
// other body's timer restarts. `rest_detect` reduces the kinetic energy, the count of bodies
// not yet rested, and the last substep's contact and the frame's overflow counts per workgroup
// (tree reduction); `rest_finish` (one workgroup) sums the partials into the statistics block,
// decides stepping / at rest / faulted, and writes the indirect dispatch arguments of the next
// frame (zero workgroups unless stepping), so a patch at rest stops without a CPU round trip.

@group(0) @binding(0) var<uniform> params: SimParams;
@group(0) @binding(1) var<storage, read> body_static: array<BodyStatic>;
@group(0) @binding(2) var<storage, read_write> bodies: array<BodyDyn>;
@group(0) @binding(3) var<storage, read_write> rest_time: array<f32>;
@group(0) @binding(4) var<storage, read> body_ft: array<ForceTorque>;
@group(0) @binding(5) var<storage, read_write> partials: array<RestPartial>;
@group(0) @binding(6) var<storage, read_write> control: array<u32>;
@group(0) @binding(7) var<storage, read_write> stats: array<u32>;

var<workgroup> red_ke: array<f32, 256>;
var<workgroup> red_n: array<vec3<u32>, 256>;

@compute @workgroup_size(256)
fn rest_detect(@builtin(workgroup_id) wid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>,
               @builtin(local_invocation_index) lid: u32) {
    let group = linear_group(wid, nwg);
    if group * WG >= params.n_bodies {
        return;
    }
    let b = group * WG + lid;
    var ke = 0.0;
    var counts = vec3<u32>(0u);
    if b < params.n_bodies {
        let s = body_static[b];
        var st = bodies[b];
        counts.y = u32(body_ft[b].force.w);
        counts.z = u32(st.ang_mom.w);
        st.ang_mom.w = 0.0;
        bodies[b].ang_mom = st.ang_mom;
        if s.inv_mass != 0.0 {
            let v = st.vel.xyz;
            let e = 0.5 * s.mass * dot(v, v) + 0.5 * dot(st.omega.xyz, st.ang_mom.xyz);
            ke = e;
            var rt = rest_time[b];
            if e / s.mass < params.rest_limit {
                rt = rt + params.frame_dt;
            } else {
                rt = 0.0;
            }
            rest_time[b] = rt;
            if rt < params.rest_time_s {
                counts.x = 1u;
            }
        }
    }
    red_ke[lid] = ke;
    red_n[lid] = counts;
    workgroupBarrier();
    for (var half = WG / 2u; half > 0u; half = half / 2u) {
        if lid < half {
            red_ke[lid] = red_ke[lid] + red_ke[lid + half];
            red_n[lid] = red_n[lid] + red_n[lid + half];
        }
        workgroupBarrier();
    }
    if lid == 0u {
        partials[group] = RestPartial(red_ke[0], red_n[0].x, red_n[0].y, red_n[0].z);
    }
}

@compute @workgroup_size(256)
fn rest_finish(@builtin(local_invocation_index) lid: u32) {
    var ke = 0.0;
    var counts = vec3<u32>(0u);
    for (var g = lid; g < params.n_partials; g += WG) {
        let p = partials[g];
        ke = ke + p.kinetic_energy;
        counts = counts + vec3<u32>(p.not_rested, p.contacts, p.overflow);
    }
    red_ke[lid] = ke;
    red_n[lid] = counts;
    workgroupBarrier();
    for (var half = WG / 2u; half > 0u; half = half / 2u) {
        if lid < half {
            red_ke[lid] = red_ke[lid] + red_ke[lid + half];
            red_n[lid] = red_n[lid] + red_n[lid + half];
        }
        workgroupBarrier();
    }
    if lid == 0u {
        let before = control[CTRL_STATE];
        var state = before;
        let fault = control[CTRL_FAULT];
        if fault != NO_PARTNER {
            state = STATE_FAULTED;
        } else if state == STATE_STEPPING && red_n[0].x == 0u && params.n_bodies > 0u {
            state = STATE_AT_REST;
        }
        control[CTRL_STATE] = state;
        let frame = control[CTRL_FRAME] + 1u;
        control[CTRL_FRAME] = frame;
        for (var s = 0u; s < SLOTS; s++) {
            let on = state == STATE_STEPPING;
            control[s * 3u] = select(0u, control[CTRL_TEMPLATE + s * 3u], on);
            control[s * 3u + 1u] = select(1u, control[CTRL_TEMPLATE + s * 3u + 1u], on);
            control[s * 3u + 2u] = 1u;
        }
        // Keep in sync with layout.rs `DemStats`.
        stats[0] = bitcast<u32>(red_ke[0]);
        stats[1] = red_n[0].x;
        stats[2] = red_n[0].y;
        stats[3] = red_n[0].z;
        stats[4] = state;
        stats[5] = fault;
        stats[6] = frame;
        stats[7] = select(0u, 1u, before == STATE_STEPPING && state == STATE_AT_REST);
    }
}
