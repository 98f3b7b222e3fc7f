// Particle patches as sphere impostors: one camera-facing quad per particle, the ray-sphere
// intersection in the fragment shader, the true sphere depth written (reverse-Z, the clipmap's
// `Globals.view_proj`), the terrain's albedo and light (terrain.wgsl) with a per-granule
// variation by body id, and the patch's fade-in alpha.
//
// Included after common.wgsl and terrain.wgsl (groups 0 and 1 are the terrain's).

// Keep in sync with `PatchGpu` in render/mod.rs.
struct PatchParams {
    // xyz: world origin of the sim frame (metres), w: particle scale (world diameter, metres)
    origin_scale: vec4<f32>,
    // x: alpha (fade-in), y: per-granule colour variation, z: body id mode (0: w holds the
    // body id, 1: the body id is the particle index / 4), w: unused
    params: vec4<f32>,
};

@group(2) @binding(0) var<uniform> patch_params: PatchParams;
// xyz: position (sim units), w: body id (as f32), the DEM backend's `Positions` layout.
@group(2) @binding(1) var<storage, read> particles: array<vec4<f32>>;

struct ParticleOut {
    @builtin(position) clip: vec4<f32>,
    // Offset of the quad point from the sphere centre, in the plane through the centre facing
    // the eye, metres.
    @location(0) offset: vec3<f32>,
    @location(1) @interpolate(flat) centre: vec3<f32>,
    @location(2) @interpolate(flat) tint: f32,
    // The terrain's normal and height under the granule's centre (the heights are a
    // vertex-stage binding).
    @location(3) @interpolate(flat) surface_n: vec3<f32>,
    @location(4) @interpolate(flat) surface_h: f32,
};

fn hash_u32(x: u32) -> u32 {
    var h = x * 747796405u + 2891336453u;
    h = ((h >> ((h >> 28u) + 4u)) ^ h) * 277803737u;
    return (h >> 22u) ^ h;
}

// The terrain's surface at world `xz`: x the bilinear height, yz the height gradient, from the
// finest clipmap level whose texture holds it; w 0 where none does. Granules are textured and
// lit as the surface they came from.
fn terrain_surface_at(xz: vec2<f32>) -> vec4<f32> {
    let t = i32(g.params.y);
    for (var l = 0u; l < g.params.z; l += 1u) {
        let spacing = g.grid.z * exp2(f32(l));
        let q = (xz - g.grid.xy) / spacing;
        let p = vec2<i32>(floor(q));
        let o = g.levels[l].xy;
        if all(p > o) && all(p + vec2<i32>(1) < o + vec2<i32>(t - 1)) {
            return vec4<f32>(coarse_sample(l, q), 1.0);
        }
    }
    return vec4<f32>(0.0);
}

@vertex
fn vs_particle(@builtin(vertex_index) vi: u32, @builtin(instance_index) ii: u32) -> ParticleOut {
    var corners = array<vec2<f32>, 6>(
        vec2<f32>(-1.0, -1.0), vec2<f32>(1.0, -1.0), vec2<f32>(1.0, 1.0),
        vec2<f32>(-1.0, -1.0), vec2<f32>(1.0, 1.0), vec2<f32>(-1.0, 1.0),
    );
    let p = particles[ii];
    let s = patch_params.origin_scale.w;
    let r = 0.5 * s;
    let c = patch_params.origin_scale.xyz + s * p.xyz;
    let to_c = c - g.camera_pos.xyz;
    let d2 = dot(to_c, to_c);
    var out: ParticleOut;
    out.centre = c;
    let surface = terrain_surface_at(c.xz);
    if surface.w > 0.5 {
        out.surface_n = normal_from_gradient(surface.yz);
        out.surface_h = surface.x;
    } else {
        out.surface_n = vec3<f32>(0.0, 1.0, 0.0);
        out.surface_h = c.y;
    }
    var body = u32(max(p.w, 0.0));
    if patch_params.params.z > 0.5 {
        body = ii / 4u;
    }
    out.tint = f32(hash_u32(body) & 0xffffu) / 65535.0 - 0.5;
    if d2 <= r * r * 1.0001 {
        // The eye is inside the sphere: nothing to draw.
        out.clip = vec4<f32>(0.0, 0.0, -1.0, 1.0);
        out.offset = vec3<f32>(0.0);
        return out;
    }
    let dn = to_c * inverseSqrt(d2);
    var up_ref = vec3<f32>(0.0, 1.0, 0.0);
    if abs(dn.y) > 0.99 {
        up_ref = vec3<f32>(1.0, 0.0, 0.0);
    }
    let right = normalize(cross(dn, up_ref));
    let up = cross(right, dn);
    // The silhouette seen from the eye, in the plane through the centre: r d / sqrt(d^2 - r^2).
    let half = r * sqrt(d2 / (d2 - r * r)) * 1.01;
    let k = corners[vi];
    let offset = (right * k.x + up * k.y) * half;
    out.clip = g.view_proj * vec4<f32>(c + offset, 1.0);
    out.offset = offset;
    return out;
}

struct ParticleFrag {
    @location(0) colour: vec4<f32>,
    @builtin(frag_depth) depth: f32,
};

@fragment
fn fs_particle(in: ParticleOut) -> ParticleFrag {
    let r = 0.5 * patch_params.origin_scale.w;
    // Ray from the eye through centre + offset, solved relative to the centre so that metre-
    // scale granules stay precise hundreds of metres from the eye (no |eye - c|^2 - r^2).
    let dvec = in.centre - g.camera_pos.xyz;
    let d2 = dot(dvec, dvec);
    let o = in.offset;
    let o2 = dot(o, o);
    let ray = dvec + o;
    let len2 = d2 + o2;
    let u = ray * inverseSqrt(len2);
    // Squared distance of the centre from the ray: d^2 |o|^2 / (d^2 + |o|^2).
    let p2 = d2 * o2 / len2;
    if p2 >= r * r {
        discard;
    }
    let half_chord = sqrt(r * r - p2);
    // Closest point of the ray to the centre, relative to it, then back along the ray.
    let kk = d2 / len2;
    let closest = -(o2 / len2) * dvec + kk * o;
    let rel = closest - half_chord * u;
    let hit = in.centre + rel;
    let n = rel / r;
    let clip = g.view_proj * vec4<f32>(hit, 1.0);

    let surface_n = in.surface_n;
    // The albedo of the terrain's surface at the hit's xz (its height on the surface's plane
    // through the centre's), not at the hit's own height: the albedo's height bands belong
    // to the place, and a granule a radius above or below the surface is the same sand.
    let surface_h = in.surface_h - dot(surface_n.xz / surface_n.y, hit.xz - in.centre.xz);
    var albedo = terrain_albedo(vec3<f32>(hit.x, surface_h, hit.z), surface_n, hit.xz / g.shading.z);
    albedo = albedo * (1.0 + 2.0 * patch_params.params.y * in.tint);
    // The surface's normal tilted by a third of the sphere's relief: the sphere's normal less
    // its mean over the disc the eye sees (two thirds of the way towards the eye), so granules
    // read as round and the bed's mean shading stays about the surface's from any view.
    let shade_n = normalize(surface_n + (n + (2.0 / 3.0) * u) / 3.0);
    var frag: ParticleFrag;
    // The terrain's shadow at the same surface point: the bed's surface is the heightfield's
    // (its own shadows between granules are finer than the shadow map).
    let shadow = shadow_factor(vec3<f32>(hit.x, surface_h, hit.z), surface_n);
    frag.colour = vec4<f32>(terrain_light_with(albedo, hit, shade_n, shadow), patch_params.params.x);
    frag.depth = clamp(clip.z / clip.w, 0.0, 1.0);
    return frag;
}
