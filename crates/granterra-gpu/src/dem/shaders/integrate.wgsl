// Stage integrate (CPU twin: granterra_core::granular::kernels::integrate): semi-implicit Euler
// from the previous copy of the body state into the other (double buffering). Frozen bodies,
// and every body while the patch is at rest or faulted, are copied unchanged. The first
// non-finite body is recorded in the control block (atomicMin), which stops the patch at the
// next rest detection. The `w` of the angular momentum accumulates the frame's history
// overflow count. The settling drag (`params.drag` below 1, CPU twin `kernels::integrate_damped`)
// multiplies the new momenta of the granules (bodies of at most SMALL_BODY particles).

@group(0) @binding(0) var<uniform> params: SimParams;
@group(0) @binding(1) var<storage, read> body_ft: array<ForceTorque>;
@group(0) @binding(2) var<storage, read> body_static: array<BodyStatic>;
@group(0) @binding(3) var<storage, read> dyn_in: array<BodyDyn>;
@group(0) @binding(4) var<storage, read_write> dyn_out: array<BodyDyn>;
@group(0) @binding(5) var<storage, read_write> control: array<atomic<u32>>;

@compute @workgroup_size(256)
fn integrate(@builtin(workgroup_id) wid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>,
             @builtin(local_invocation_index) lid: u32) {
    let b = linear_index(wid, nwg, lid);
    if b >= params.n_bodies {
        return;
    }
    var st = dyn_in[b];
    let s = body_static[b];
    let im = s.inv_mass;
    if atomicLoad(&control[CTRL_STATE]) != STATE_STEPPING {
        dyn_out[b] = st;
        return;
    }
    let ft = body_ft[b];
    if im == 0.0 {
        st.ang_mom.w = st.ang_mom.w + ft.torque.w;
        dyn_out[b] = st;
        return;
    }
    let dt = params.dt;
    var pm = st.momentum.xyz + ft.force.xyz * dt;
    var l = st.ang_mom.xyz + ft.torque.xyz * dt;
    if params.drag != 1.0 && s.count <= SMALL_BODY {
        pm = pm * params.drag;
        l = l * params.drag;
    }
    let v = pm * im;
    let x = st.pos.xyz + v * dt;
    let q = st.q;
    let rot = mat3_from_quat(q);
    let wk = rot * (s.inv_inertia * (transpose(rot) * l));
    let dq = quat_mul(vec4<f32>(wk, 0.0), q);
    let qn = normalize(q + 0.5 * dt * dq);
    let rot2 = mat3_from_quat(qn);
    let w = rot2 * (s.inv_inertia * (transpose(rot2) * l));
    st.pos = vec4<f32>(x, 0.0);
    st.q = qn;
    st.momentum = vec4<f32>(pm, 0.0);
    st.ang_mom = vec4<f32>(l, st.ang_mom.w + ft.torque.w);
    st.vel = vec4<f32>(v, 0.0);
    st.omega = vec4<f32>(w, 0.0);
    dyn_out[b] = st;
    if non_finite4(vec4<f32>(x, 0.0)) || non_finite4(vec4<f32>(pm, 0.0)) || non_finite4(vec4<f32>(l, 0.0))
        || non_finite4(qn) {
        atomicMin(&control[CTRL_FAULT], b);
    }
}
