// The clipmap terrain pass: blended heights and normals (common.wgsl), Lambert + ambient
// lighting, texturing by slope and height with a procedural detail pattern in per-vertex
// texture coordinates (world xz / repeat, continuous across levels, after Torchelsen et al.),
// optional PCF shadow lookup, distance fog, and an optional per-level debug tint. Fragments
// inside the mask rectangles (live particle patches under the masked compositing) are
// discarded. The particle and mesh passes (crate::render) include this file for
// `terrain_albedo` and `terrain_light`, so sand granules and the terrain share one colour.

@group(1) @binding(0) var shadow_map: texture_depth_2d;
@group(1) @binding(1) var shadow_sampler: sampler_comparison;

// Keep in sync with `MaskGpu` in renderer.rs.
struct TerrainMask {
    // x: rectangles in use
    count: vec4<u32>,
    // world min x, min z, max x, max z
    rects: array<vec4<f32>, 16>,
};

@group(1) @binding(2) var<uniform> mask: TerrainMask;

fn masked(xz: vec2<f32>) -> bool {
    for (var i = 0u; i < min(mask.count.x, 16u); i += 1u) {
        let r = mask.rects[i];
        if all(xz >= r.xy) && all(xz <= r.zw) {
            return true;
        }
    }
    return false;
}

struct VsOut {
    @builtin(position) clip: vec4<f32>,
    @location(0) world: vec3<f32>,
    @location(1) normal: vec3<f32>,
    @location(2) uv: vec2<f32>,
    @location(3) @interpolate(flat) level: u32,
    @location(4) alpha: f32,
};

@vertex
fn vs_main(@location(0) local: vec2<u32>, inst: InstanceIn) -> VsOut {
    let s = clipmap_surface(local, inst);
    var out: VsOut;
    out.clip = g.view_proj * vec4<f32>(s.world, 1.0);
    out.world = s.world;
    out.normal = s.normal;
    out.uv = s.world.xz / g.shading.z;
    out.level = inst.level;
    out.alpha = s.alpha;
    return out;
}

fn hash2(p: vec2<f32>) -> f32 {
    var q = fract(p * vec2<f32>(0.1031, 0.1030));
    q += dot(q, q.yx + 33.33);
    return fract((q.x + q.y) * q.x);
}

fn value_noise(p: vec2<f32>) -> f32 {
    let i = floor(p);
    let f = fract(p);
    let u = f * f * (3.0 - 2.0 * f);
    let a = hash2(i);
    let b = hash2(i + vec2<f32>(1.0, 0.0));
    let c = hash2(i + vec2<f32>(0.0, 1.0));
    let d = hash2(i + vec2<f32>(1.0, 1.0));
    return mix(mix(a, b, u.x), mix(c, d, u.x), u.y);
}

// Detail pattern in [0, 1]: three octaves of value noise over the texture coordinates.
fn detail(uv: vec2<f32>) -> f32 {
    return 0.5 * value_noise(uv) + 0.3 * value_noise(uv * 4.13 + 7.1) + 0.2 * value_noise(uv * 17.7 + 3.3);
}

fn srgb(c: vec3<f32>) -> vec3<f32> {
    return pow(c, vec3<f32>(2.2));
}

fn shadow_factor(world: vec3<f32>, normal: vec3<f32>) -> f32 {
    if (g.params.w & 1u) == 0u {
        return 1.0;
    }
    let c = g.light_view_proj * vec4<f32>(world, 1.0);
    let ndc = c.xyz / c.w;
    let uv = vec2<f32>(ndc.x * 0.5 + 0.5, 0.5 - ndc.y * 0.5);
    if any(uv < vec2<f32>(0.0)) || any(uv > vec2<f32>(1.0)) || ndc.z > 1.0 {
        return 1.0;
    }
    let texel = 1.0 / f32(textureDimensions(shadow_map).x);
    // Steeper towards the light: more bias.
    let cos_l = clamp(dot(normal, g.sun_dir.xyz), 0.05, 1.0);
    let bias = g.shading.w * (1.0 + 2.0 * sqrt(1.0 - cos_l * cos_l) / cos_l);
    var sum = 0.0;
    for (var dy = -1; dy <= 1; dy += 1) {
        for (var dx = -1; dx <= 1; dx += 1) {
            let o = vec2<f32>(f32(dx), f32(dy)) * texel;
            sum += textureSampleCompareLevel(shadow_map, shadow_sampler, uv + o, ndc.z - bias);
        }
    }
    return sum / 9.0;
}

fn level_tint(l: u32) -> vec3<f32> {
    let palette = array<vec3<f32>, 8>(
        vec3<f32>(0.90, 0.20, 0.20),
        vec3<f32>(0.95, 0.60, 0.10),
        vec3<f32>(0.90, 0.90, 0.15),
        vec3<f32>(0.25, 0.80, 0.25),
        vec3<f32>(0.15, 0.75, 0.85),
        vec3<f32>(0.25, 0.35, 0.95),
        vec3<f32>(0.65, 0.30, 0.90),
        vec3<f32>(0.90, 0.40, 0.70),
    );
    return palette[l % 8u];
}

// Albedo (linear) of the terrain at `world` with surface normal `n` and texture coordinates
// `uv` (world xz / repeat): damp sand low, dry sand, pale crests high, rock on steep slopes,
// modulated by the detail pattern.
fn terrain_albedo(world: vec3<f32>, n: vec3<f32>, uv: vec2<f32>) -> vec3<f32> {
    let span = max(g.shading.y - g.shading.x, 1e-3);
    let hn = clamp((world.y - g.shading.x) / span, 0.0, 1.0);
    let slope = 1.0 - n.y;
    let dt = detail(uv);

    let damp = srgb(vec3<f32>(0.55, 0.46, 0.34));
    let sand = srgb(vec3<f32>(0.86, 0.74, 0.54));
    let crest = srgb(vec3<f32>(0.93, 0.85, 0.68));
    let rock = srgb(vec3<f32>(0.50, 0.44, 0.40));
    var base = mix(damp, sand, smoothstep(0.04, 0.22, hn + (dt - 0.5) * 0.06));
    base = mix(base, crest, smoothstep(0.72, 0.97, hn));
    let rockiness = smoothstep(0.16, 0.32, slope + (dt - 0.5) * 0.12);
    return mix(base, rock, rockiness) * (0.82 + 0.36 * dt);
}

// Sun (Lambert, shadowed) and sky (ambient) light on `albedo` at `world` with normal `n`, then
// distance fog: the terrain's lighting, shared by the particle and mesh passes.
fn terrain_light(albedo: vec3<f32>, world: vec3<f32>, n: vec3<f32>) -> vec3<f32> {
    return terrain_light_with(albedo, world, n, shadow_factor(world, n));
}

// `terrain_light` with the shadow factor (1: sunlit) given.
fn terrain_light_with(albedo: vec3<f32>, world: vec3<f32>, n: vec3<f32>, shadow: f32) -> vec3<f32> {
    let sun = g.sun_dir.xyz;
    let ambient = g.sun_dir.w;
    let lambert = max(dot(n, sun), 0.0) * shadow;
    let sky_fill = 0.5 + 0.5 * n.y;
    var colour = albedo * (ambient * sky_fill * vec3<f32>(0.85, 0.92, 1.05) + (1.0 - ambient) * lambert * vec3<f32>(1.05, 1.0, 0.92));

    let dist = length(world - g.camera_pos.xyz);
    let fog = 1.0 - exp(-dist * g.camera_pos.w);
    return mix(colour, g.sky.xyz, fog);
}

@fragment
fn fs_main(in: VsOut) -> @location(0) vec4<f32> {
    if masked(in.world.xz) {
        discard;
    }
    let n = normalize(in.normal);
    var albedo = terrain_albedo(in.world, n, in.uv);

    if (g.params.w & 2u) != 0u {
        let tint = mix(level_tint(in.level), level_tint(in.level + 1u), in.alpha);
        albedo = mix(albedo, tint, 0.6);
    }
    return vec4<f32>(terrain_light(albedo, in.world, n), 1.0);
}
