// Shared by the clipmap passes (terrain.wgsl, shadow.wgsl): bindings of group 0, toroidal
// height lookups and the transition blend of Asirvatham & Hoppe (GPU Gems 2 ch. 2).
//
// Keep `Globals` in sync with `GlobalsGpu` in renderer.rs (a layout test checks its size).

struct Globals {
    view_proj: mat4x4<f32>,
    light_view_proj: mat4x4<f32>,
    // xyz: eye (world), w: fog density (1/m)
    camera_pos: vec4<f32>,
    // xyz: unit vector towards the sun, w: ambient term
    sun_dir: vec4<f32>,
    // world xz rectangle of the terrain: min x, min z, max x, max z
    terrain_rect: vec4<f32>,
    // heightfield origin x, z; finest spacing s0; transition width w (grid units)
    grid: vec4<f32>,
    // height min, height max, texture repeat (m), shadow depth bias
    shading: vec4<f32>,
    // n, texture size T, level count, flags (1: shadows, 2: tint levels)
    params: vec4<u32>,
    // viewer x, z (world); unused, unused
    viewer: vec4<f32>,
    // linear sky (clear and fog) colour, w unused
    sky: vec4<f32>,
    // per level: origin x, origin z (grid units of the level), unused, unused
    levels: array<vec4<i32>, 16>,
};

@group(0) @binding(0) var<uniform> g: Globals;
@group(0) @binding(1) var heights: texture_2d_array<f32>;

struct InstanceIn {
    @location(1) offset: vec2<u32>,
    @location(2) level: u32,
};

struct Surface {
    // world position
    world: vec3<f32>,
    normal: vec3<f32>,
    // transition weight towards the coarser level
    alpha: f32,
};

fn wrap_texel(p: vec2<i32>) -> vec2<i32> {
    // T is a power of two: `&` wraps negative coordinates too.
    let mask = i32(g.params.y) - 1;
    return vec2<i32>(p.x & mask, p.y & mask);
}

// Height of grid point `p` of level `l`.
fn height_at(l: u32, p: vec2<i32>) -> f32 {
    return textureLoad(heights, wrap_texel(p), i32(l), 0).x;
}

// Clamps `p` to the grid points the level's texture holds (origin .. origin + T - 1).
fn clamp_to_level(l: u32, p: vec2<i32>) -> vec2<i32> {
    let o = g.levels[l].xy;
    let t = i32(g.params.y);
    return clamp(p, o, o + vec2<i32>(t - 1));
}

// Height gradient (dh/dx, dh/dz) at grid point `p` of level `l`, central differences in metres.
fn gradient_at(l: u32, p: vec2<i32>) -> vec2<f32> {
    let xm = clamp_to_level(l, p - vec2<i32>(1, 0));
    let xp = clamp_to_level(l, p + vec2<i32>(1, 0));
    let zm = clamp_to_level(l, p - vec2<i32>(0, 1));
    let zp = clamp_to_level(l, p + vec2<i32>(0, 1));
    let spacing = g.grid.z * exp2(f32(l));
    let dx = (height_at(l, xp) - height_at(l, xm)) / (f32(xp.x - xm.x) * spacing);
    let dz = (height_at(l, zp) - height_at(l, zm)) / (f32(zp.y - zm.y) * spacing);
    return vec2<f32>(dx, dz);
}

fn normal_from_gradient(d: vec2<f32>) -> vec3<f32> {
    return normalize(vec3<f32>(-d.x, 1.0, -d.y));
}

// Bilinear height and gradient of level `l` at the (possibly half-integer) grid point `q`.
fn coarse_sample(l: u32, q: vec2<f32>) -> vec3<f32> {
    let p0 = vec2<i32>(floor(q));
    let f = q - floor(q);
    let h00 = height_at(l, p0);
    let h10 = height_at(l, p0 + vec2<i32>(1, 0));
    let h01 = height_at(l, p0 + vec2<i32>(0, 1));
    let h11 = height_at(l, p0 + vec2<i32>(1, 1));
    let d00 = gradient_at(l, p0);
    let d10 = gradient_at(l, p0 + vec2<i32>(1, 0));
    let d01 = gradient_at(l, p0 + vec2<i32>(0, 1));
    let d11 = gradient_at(l, p0 + vec2<i32>(1, 1));
    let h = mix(mix(h00, h10, f.x), mix(h01, h11, f.x), f.y);
    let d = mix(mix(d00, d10, f.x), mix(d01, d11, f.x), f.y);
    return vec3<f32>(h, d);
}

// The surface point of a footprint vertex: fine height blended towards the coarser level
// (z' = (1 - alpha) z_fine + alpha z_coarse, the same for normals) and clamped to the terrain.
fn clipmap_surface(local: vec2<u32>, inst: InstanceIn) -> Surface {
    let l = inst.level;
    let lv = g.levels[l];
    let local_grid = vec2<i32>(inst.offset + local);
    let p = lv.xy + local_grid;
    let spacing = g.grid.z * exp2(f32(l));
    var xz = g.grid.xy + vec2<f32>(p) * spacing;

    var h = height_at(l, p);
    var nrm = normal_from_gradient(gradient_at(l, p));
    var alpha = 0.0;
    if l + 1u < g.params.z {
        let n = f32(g.params.x);
        let w = g.grid.w;
        let dist = abs(xz - g.viewer.xy) / spacing;
        let a = clamp((dist - vec2<f32>((n - 1.0) * 0.5 - w - 1.0)) / w, vec2<f32>(0.0), vec2<f32>(1.0));
        alpha = max(a.x, a.y);
        // The outer boundary always takes the coarser level's values, so it lies exactly on
        // the coarser level's edges (no cracks).
        let last = i32(g.params.x) - 1;
        if any(local_grid == vec2<i32>(0)) || any(local_grid == vec2<i32>(last)) {
            alpha = 1.0;
        }
        let c = coarse_sample(l + 1u, vec2<f32>(p) * 0.5);
        h = mix(h, c.x, alpha);
        nrm = normalize(mix(nrm, normal_from_gradient(c.yz), alpha));
    }
    // Grid points beyond the heightfield collapse onto its edge.
    xz = clamp(xz, g.terrain_rect.xy, g.terrain_rect.zw);
    var s: Surface;
    s.world = vec3<f32>(xz.x, h, xz.y);
    s.normal = nrm;
    s.alpha = alpha;
    return s;
}
