// Object meshes: one instance per object (a model matrix and a colour from storage), flat
// normals from screen-space derivatives, lit like the terrain (terrain.wgsl).
//
// Included after common.wgsl and terrain.wgsl (groups 0 and 1 are the terrain's).

// Keep in sync with `ObjectGpu` in render/mod.rs.
struct ObjectParams {
    model: mat4x4<f32>,
    // rgb: linear albedo, a unused
    colour: vec4<f32>,
};

@group(2) @binding(0) var<storage, read> objects: array<ObjectParams>;

struct MeshOut {
    @builtin(position) clip: vec4<f32>,
    @location(0) world: vec3<f32>,
    @location(1) @interpolate(flat) colour: vec3<f32>,
};

@vertex
fn vs_mesh(@location(0) position: vec3<f32>, @builtin(instance_index) ii: u32) -> MeshOut {
    let o = objects[ii];
    let world = (o.model * vec4<f32>(position, 1.0)).xyz;
    var out: MeshOut;
    out.clip = g.view_proj * vec4<f32>(world, 1.0);
    out.world = world;
    out.colour = o.colour.rgb;
    return out;
}

@fragment
fn fs_mesh(in: MeshOut) -> @location(0) vec4<f32> {
    var n = normalize(cross(dpdx(in.world), dpdy(in.world)));
    // Face the eye whatever the winding and the framebuffer's y direction.
    if dot(n, g.camera_pos.xyz - in.world) < 0.0 {
        n = -n;
    }
    return vec4<f32>(terrain_light(in.colour, in.world, n), 1.0);
}
