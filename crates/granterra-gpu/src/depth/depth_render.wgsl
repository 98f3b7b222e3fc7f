// depth_render: particles as sphere impostors into a top-down orthographic depth texture.
// CPU reference: granterra_core::convert::depth_render (same camera, same coverage rule:
// a pixel centre within the radius; the depth of the highest sphere surface point).

// Keep in sync with DepthParams in mod.rs.
struct DepthParams {
    min_xz: vec2<f32>,
    max_xz: vec2<f32>,
    y_camera: f32,
    near: f32,
    far: f32,
    radius: f32,
}

@group(0) @binding(0) var<uniform> params: DepthParams;
@group(0) @binding(1) var<storage, read> particles: array<vec4<f32>>;

struct VsOut {
    @builtin(position) position: vec4<f32>,
    // Offset from the sphere centre in the x/z plane, metres.
    @location(0) offset: vec2<f32>,
    @location(1) @interpolate(flat) centre_y: f32,
}

@vertex
fn vs_main(@builtin(vertex_index) vi: u32, @builtin(instance_index) ii: u32) -> VsOut {
    var corners = array<vec2<f32>, 6>(
        vec2<f32>(-1.0, -1.0), vec2<f32>(1.0, -1.0), vec2<f32>(1.0, 1.0),
        vec2<f32>(-1.0, -1.0), vec2<f32>(1.0, 1.0), vec2<f32>(-1.0, 1.0),
    );
    let p = particles[ii].xyz;
    // The quad is a little larger than the sphere; the fragment test decides coverage.
    let offset = corners[vi] * params.radius * 1.02;
    let w = p.xz + offset;
    let uv = (w - params.min_xz) / (params.max_xz - params.min_xz);
    var out: VsOut;
    // Row 0 of the texture (top of the framebuffer) is min_z, as in the CPU image.
    out.position = vec4<f32>(uv.x * 2.0 - 1.0, 1.0 - uv.y * 2.0, 0.5, 1.0);
    out.offset = offset;
    out.centre_y = p.y;
    return out;
}

@fragment
fn fs_main(in: VsOut) -> @builtin(frag_depth) f32 {
    let r2 = params.radius * params.radius;
    let d2 = dot(in.offset, in.offset);
    if d2 > r2 {
        discard;
    }
    let top = in.centre_y + sqrt(r2 - d2);
    let z = (params.y_camera - params.near - top) / (params.far - params.near);
    return clamp(z, 0.0, 1.0);
}
