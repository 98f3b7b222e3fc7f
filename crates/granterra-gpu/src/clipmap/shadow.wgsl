// The clipmap shadow pass: depth of the terrain seen by the directional light (orthographic).

@vertex
fn vs_shadow(@location(0) local: vec2<u32>, inst: InstanceIn) -> @builtin(position) vec4<f32> {
    let s = clipmap_surface(local, inst);
    return g.light_view_proj * vec4<f32>(s.world, 1.0);
}
