//! Particle shells: closed (no gap wider than a particle spacing, no leak into the inside), the
//! counts of the paper's Figure 1 (barrel and bunny at particle densities 0.25 and 0.5,
//! printed with `--nocapture`), mass from the mesh, the cache, and the pictures under docs/.
//!
//! `GRANTERRA_WRITE_DOCS=1 cargo test -p granterra-core --test mesh_shell` rewrites
//! docs/shell-barrel.png and docs/shell-bunny.png: three orthographic panels each, the mesh
//! (flat shaded), its shell at density 0.25 and at density 0.5 (particles as shaded spheres
//! with per-pixel sphere depth). The specks of background seen through a shell are the
//! channels of a cubic lattice of touching spheres (0.41 diameters wide), lined up through
//! the front and back walls; they are narrower than a particle.

use granterra_core::mesh::{
    BarrelParams, MassSource, ParticleShell, SampleGrid, ShellCache, ShellOptions, TriMesh, barrel,
    build_shell, classify_inside, cuboid, particle_scale_for_density, uv_sphere,
};
use std::collections::{HashMap, VecDeque};
use std::path::{Path, PathBuf};

fn repo_root() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("../..")
}

fn bunny() -> TriMesh {
    TriMesh::load(repo_root().join("assets/models/bunny.obj")).unwrap()
}

fn world_positions(shell: &ParticleShell) -> Vec<glam::DVec3> {
    let com = glam::DVec3::from(shell.center_of_mass_m.map(f64::from));
    shell
        .offsets_m
        .iter()
        .map(|o| com + glam::DVec3::from(o.map(f64::from)))
        .collect()
}

/// Deterministic surface points: all vertices plus `n` area-weighted random points.
fn surface_points(mesh: &TriMesh, n: usize) -> Vec<glam::DVec3> {
    let v: Vec<glam::DVec3> = mesh
        .positions
        .iter()
        .map(|p| glam::DVec3::from(p.map(f64::from)))
        .collect();
    let mut cum = Vec::with_capacity(mesh.triangles.len());
    let mut total = 0.0;
    for t in &mesh.triangles {
        let [a, b, c] = t.map(|i| v[i as usize]);
        total += 0.5 * (b - a).cross(c - a).length();
        cum.push(total);
    }
    let mut state: u64 = 0x9e37_79b9_7f4a_7c15;
    let mut rnd = move || {
        state ^= state << 13;
        state ^= state >> 7;
        state ^= state << 17;
        (state >> 11) as f64 / (1u64 << 53) as f64
    };
    let mut pts = v.clone();
    for _ in 0..n {
        let x = rnd() * total;
        let ti = cum
            .partition_point(|&c| c < x)
            .min(mesh.triangles.len() - 1);
        let [a, b, c] = mesh.triangles[ti].map(|i| v[i as usize]);
        let (mut r1, mut r2) = (rnd(), rnd());
        if r1 + r2 > 1.0 {
            r1 = 1.0 - r1;
            r2 = 1.0 - r2;
        }
        pts.push(a + (b - a) * r1 + (c - a) * r2);
    }
    pts
}

/// Largest distance from a surface point to its nearest shell particle (metres).
fn worst_gap(mesh: &TriMesh, shell: &ParticleShell) -> f64 {
    let s = f64::from(shell.particle_diameter_m);
    let parts = world_positions(shell);
    let mut bins: HashMap<[i64; 3], Vec<usize>> = HashMap::new();
    let key = |p: glam::DVec3| [p.x, p.y, p.z].map(|c| (c / s).floor() as i64);
    for (i, p) in parts.iter().enumerate() {
        bins.entry(key(*p)).or_default().push(i);
    }
    let mut worst = 0.0f64;
    for q in surface_points(mesh, 40_000) {
        let k = key(q);
        let mut best = f64::INFINITY;
        for dz in -2..=2 {
            for dy in -2..=2 {
                for dx in -2..=2 {
                    if let Some(list) = bins.get(&[k[0] + dx, k[1] + dy, k[2] + dz]) {
                        for &i in list {
                            best = best.min(parts[i].distance(q));
                        }
                    }
                }
            }
        }
        worst = worst.max(best);
    }
    worst
}

/// Flood-fills the shell's grid from a corner through non-shell samples (6-connected) and
/// returns (inside samples reached, inside samples not in the shell).
fn flood_leaks(mesh: &TriMesh, shell: &ParticleShell, padding: usize) -> (usize, usize) {
    let grid = SampleGrid::around(mesh, shell.particle_diameter_m, padding).unwrap();
    let (inside, _) = classify_inside(mesh, &grid);
    let mut wall = vec![false; grid.len()];
    for p in world_positions(shell) {
        let g = (p - glam::DVec3::from(grid.origin)) / grid.spacing;
        let r = g.round();
        assert!(
            (g - r).abs().max_element() < 1e-3,
            "particle off the grid: {g:?}"
        );
        wall[grid.index(r.x as usize, r.y as usize, r.z as usize)] = true;
    }
    let [nx, ny, nz] = grid.dims;
    let mut seen = vec![false; grid.len()];
    let mut queue = VecDeque::from([0usize]);
    seen[0] = true;
    while let Some(idx) = queue.pop_front() {
        let [i, j, k] = grid.coords(idx);
        let mut push = |n: usize| {
            if !seen[n] && !wall[n] {
                seen[n] = true;
                queue.push_back(n);
            }
        };
        if i > 0 {
            push(idx - 1);
        }
        if i + 1 < nx {
            push(idx + 1);
        }
        if j > 0 {
            push(idx - nx);
        }
        if j + 1 < ny {
            push(idx + nx);
        }
        if k > 0 {
            push(idx - nx * ny);
        }
        if k + 1 < nz {
            push(idx + nx * ny);
        }
    }
    let interior: Vec<usize> = (0..grid.len()).filter(|&i| inside[i] && !wall[i]).collect();
    let leaked = interior.iter().filter(|&&i| seen[i]).count();
    (leaked, interior.len())
}

fn check_closed(name: &str, mesh: &TriMesh, shell: &ParticleShell) {
    let s = f64::from(shell.particle_diameter_m);
    let gap = worst_gap(mesh, shell);
    let (leaked, interior) = flood_leaks(mesh, shell, ShellOptions::default().padding_cells);
    println!(
        "{name}: s = {s:.4} m, {} particles ({} boundary + {} gap-fill), worst surface gap {:.3} s, interior {interior}, leaked {leaked}",
        shell.len(),
        shell.boundary_particles,
        shell.gap_fill_particles,
        gap / s
    );
    assert!(
        gap <= s * (1.0 + 1e-6),
        "{name}: a surface point is {gap} m from the shell"
    );
    assert_eq!(
        leaked, 0,
        "{name}: flood fill from outside leaked into the inside"
    );
}

#[test]
fn shells_are_closed() {
    let sphere = uv_sphere(0.5, 48, 24);
    let cube = cuboid([0.8, 0.5, 0.6]);
    let barrel = barrel(&BarrelParams::default());
    let bunny = bunny();
    for (name, mesh, s) in [
        ("sphere", &sphere, 0.05f32),
        ("box", &cube, 0.05),
        ("barrel", &barrel, 0.0225),
        ("bunny", &bunny, 0.0248),
        ("bunny coarse", &bunny, 0.0495),
        ("bunny very coarse", &bunny, 0.12),
    ] {
        let shell = build_shell(mesh, &ShellOptions::new(s, 700.0)).unwrap();
        check_closed(name, mesh, &shell);
    }
}

#[test]
fn paper_rule_alone_leaves_thin_parts_open_and_gap_closing_fixes_them() {
    // A plate thinner than the spacing: no sample lies inside most of it.
    let plate = cuboid([1.0, 0.03, 0.7]).transformed(1.0, [0.0, 0.011, 0.0]);
    let s = 0.1;
    let bare = build_shell(
        &plate,
        &ShellOptions {
            close_gaps: false,
            ..ShellOptions::new(s, 700.0)
        },
    )
    .unwrap();
    assert!(
        worst_gap(&plate, &bare) > f64::from(s),
        "the paper's rule alone leaves a gap"
    );
    let closed = build_shell(&plate, &ShellOptions::new(s, 700.0)).unwrap();
    assert!(closed.gap_fill_particles > 0);
    check_closed("thin plate", &plate, &closed);
    // The mass still comes from the mesh, not from the particles.
    assert!((f64::from(closed.mass_kg) - 1.0 * 0.03 * 0.7 * 700.0).abs() < 1e-3);
}

#[test]
fn slightly_open_mesh_still_gives_a_closed_shell() {
    let closed = bunny();
    let mut open = closed.clone();
    // Punch three holes of a few triangles each.
    for start in [2900usize, 1700, 300] {
        open.triangles.drain(start..start + 3);
    }
    assert!(!open.is_closed());
    let s = 0.0248;
    let a = build_shell(&closed, &ShellOptions::new(s, 700.0)).unwrap();
    let b = build_shell(&open, &ShellOptions::new(s, 700.0)).unwrap();
    assert_eq!(a.mass_source, MassSource::ClosedMesh);
    assert!(
        matches!(b.mass_source, MassSource::InsideSamples { .. }),
        "{:?}",
        b.mass_source
    );
    println!(
        "open bunny: {} particles vs {} closed; volume {:.4} vs {:.4} m^3; {:?}",
        b.len(),
        a.len(),
        b.volume_m3,
        a.volume_m3,
        b.sign_stats
    );
    assert!((b.volume_m3 / a.volume_m3 - 1.0).abs() < 0.03);
    assert!((b.len() as f64 / a.len() as f64 - 1.0).abs() < 0.02);
    check_closed("open bunny", &open, &b);
}

#[test]
fn figure_1_particle_counts() {
    let meshes = [
        ("barrel", barrel(&BarrelParams::default())),
        ("bunny", bunny()),
    ];
    println!("Figure 1 shells (density d: particle diameter s = d * L / 10, L = longest side)");
    for (name, mesh) in &meshes {
        let area = mesh.surface_area();
        for density in [0.25f32, 0.5] {
            let s = particle_scale_for_density(mesh, density);
            let t = std::time::Instant::now();
            let shell = build_shell(mesh, &ShellOptions::new(s, 700.0)).unwrap();
            let ms = t.elapsed().as_secs_f64() * 1e3;
            let per_area = area / f64::from(s).powi(2);
            let ratio = shell.len() as f64 / per_area;
            let paper_rule = build_shell(
                mesh,
                &ShellOptions {
                    close_gaps: false,
                    ..ShellOptions::new(s, 700.0)
                },
            )
            .unwrap();
            println!(
                "{name:>6} density {density}: s = {s:.4} m, {} particles ({} by the paper's rule + {} gap-fill; the rule alone gives {}), area/s^2 = {per_area:.0}, ratio {ratio:.2}, mass {:.1} kg ({:?}), built in {ms:.1} ms",
                shell.len(),
                shell.boundary_particles,
                shell.gap_fill_particles,
                paper_rule.len(),
                shell.mass_kg,
                shell.mass_source,
            );
            assert_eq!(paper_rule.len(), shell.boundary_particles);
            // One 6-connected boundary layer holds max(|n_x|, |n_y|, |n_z|) / s^2 samples per
            // unit area of a surface with normal n, between 1/sqrt(3) and 1; curvature and the
            // gap-fill pass add some.
            assert!(
                (0.5..=1.6).contains(&ratio),
                "{name} at {density}: ratio {ratio}"
            );
            assert_eq!(shell.mass_source, MassSource::ClosedMesh);
        }
    }
}

#[test]
fn mass_comes_from_the_mesh_and_offsets_from_its_centre_of_mass() {
    let mesh = barrel(&BarrelParams::default()).transformed(1.0, [3.0, 1.0, -2.0]);
    let rho = 700.0;
    let shell = build_shell(&mesh, &ShellOptions::new(0.045, rho)).unwrap();
    let props = granterra_core::mesh::mass_properties(&mesh, rho).unwrap();
    assert_eq!(f64::from(shell.mass_kg), props.mass_kg as f32 as f64);
    assert!((shell.center_of_mass_m[0] - 3.0).abs() < 1e-4);
    // A shell's own mass distribution would be far lighter and more spread out.
    let n = shell.len() as f32;
    let shell_iyy: f32 = shell
        .offsets_m
        .iter()
        .map(|o| (o[0] * o[0] + o[2] * o[2]) * shell.mass_kg / n)
        .sum();
    assert!(
        shell.inertia_kg_m2[1][1] < 0.8 * shell_iyy,
        "solid, not hollow"
    );
    // The offsets are centred near the centre of mass (the barrel is symmetric).
    let mean: [f32; 3] = [0, 1, 2].map(|a| shell.offsets_m.iter().map(|o| o[a]).sum::<f32>() / n);
    assert!(mean.iter().all(|m| m.abs() < 0.01), "mean offset {mean:?}");
}

#[test]
fn cache_builds_each_mesh_and_scale_once() {
    let mut cache = ShellCache::new();
    let b = barrel(&BarrelParams::default());
    let s1 = cache
        .get_or_build(&b, &ShellOptions::new(0.05, 700.0))
        .unwrap();
    let s2 = cache
        .get_or_build(&b.clone(), &ShellOptions::new(0.05, 700.0))
        .unwrap();
    assert!(std::sync::Arc::ptr_eq(&s1, &s2));
    assert_eq!(cache.builds(), 1);
    // Another density is a rescale, not a rebuild.
    let heavy = cache
        .get_or_build(&b, &ShellOptions::new(0.05, 1400.0))
        .unwrap();
    assert_eq!(cache.builds(), 1);
    assert!((heavy.mass_kg - 2.0 * s1.mass_kg).abs() < 1e-3 * s1.mass_kg);
    assert_eq!(heavy.offsets_m, s1.offsets_m);
    // Another scale or another mesh is a new build.
    cache
        .get_or_build(&b, &ShellOptions::new(0.1, 700.0))
        .unwrap();
    let moved = b.transformed(1.0, [0.0, 1.0, 0.0]);
    cache
        .get_or_build(&moved, &ShellOptions::new(0.05, 700.0))
        .unwrap();
    assert_eq!(cache.builds(), 3);
    assert_eq!(cache.len(), 3);
    assert!(
        cache
            .get_or_build(&b, &ShellOptions::new(-1.0, 700.0))
            .is_err()
    );
}

// ---- pictures ------------------------------------------------------------------------------

const PANEL: u32 = 360;
const BACKGROUND: [u8; 3] = [250, 250, 247];

struct View {
    right: glam::DVec3,
    up: glam::DVec3,
    toward_viewer: glam::DVec3,
    centre: glam::DVec3,
    px_per_m: f64,
}

impl View {
    fn new(mesh: &TriMesh) -> Self {
        let yaw = 35f64.to_radians();
        let pitch = 22f64.to_radians();
        let toward_viewer = glam::DVec3::new(
            yaw.sin() * pitch.cos(),
            pitch.sin(),
            yaw.cos() * pitch.cos(),
        );
        let right = glam::DVec3::Y.cross(toward_viewer).normalize();
        let up = toward_viewer.cross(right);
        let (lo, hi) = mesh.bounds();
        let lo = glam::DVec3::from(lo.map(f64::from));
        let hi = glam::DVec3::from(hi.map(f64::from));
        Self {
            right,
            up,
            toward_viewer,
            centre: 0.5 * (lo + hi),
            px_per_m: 0.78 * f64::from(PANEL) / (hi - lo).length(),
        }
    }

    /// Pixel x, pixel y, depth toward the viewer (metres).
    fn project(&self, p: glam::DVec3) -> (f64, f64, f64) {
        let d = p - self.centre;
        (
            0.5 * f64::from(PANEL) + d.dot(self.right) * self.px_per_m,
            0.5 * f64::from(PANEL) - d.dot(self.up) * self.px_per_m,
            d.dot(self.toward_viewer),
        )
    }
}

struct Panel {
    rgb: Vec<[u8; 3]>,
    depth: Vec<f64>,
}

impl Panel {
    fn new() -> Self {
        let n = (PANEL * PANEL) as usize;
        Self {
            rgb: vec![BACKGROUND; n],
            depth: vec![f64::NEG_INFINITY; n],
        }
    }

    fn plot(&mut self, x: i64, y: i64, depth: f64, rgb: [u8; 3]) {
        if x < 0 || y < 0 || x >= i64::from(PANEL) || y >= i64::from(PANEL) {
            return;
        }
        let i = (y as u32 * PANEL + x as u32) as usize;
        if depth > self.depth[i] {
            self.depth[i] = depth;
            self.rgb[i] = rgb;
        }
    }

    fn covered(&self) -> Vec<bool> {
        self.depth.iter().map(|d| d.is_finite()).collect()
    }
}

fn shade(base: [f32; 3], normal: glam::DVec3) -> [u8; 3] {
    let light = glam::DVec3::new(-0.45, 0.65, 0.62).normalize();
    let k = (0.3 + 0.7 * normal.dot(light).max(0.0)) as f32;
    base.map(|c| (c * k * 255.0).clamp(0.0, 255.0) as u8)
}

/// The mesh, flat shaded, with a depth buffer.
fn draw_mesh(mesh: &TriMesh, view: &View, base: [f32; 3]) -> Panel {
    let mut panel = Panel::new();
    for t in &mesh.triangles {
        let w = t.map(|i| glam::DVec3::from(mesh.positions[i as usize].map(f64::from)));
        let n = (w[1] - w[0]).cross(w[2] - w[0]).normalize_or_zero();
        let nv = glam::DVec3::new(n.dot(view.right), n.dot(view.up), n.dot(view.toward_viewer));
        if nv.z <= 0.0 {
            continue;
        }
        let colour = shade(base, nv);
        let p = w.map(|q| view.project(q));
        let (x0, x1) = (
            p.iter().map(|q| q.0).fold(f64::MAX, f64::min),
            p.iter().map(|q| q.0).fold(f64::MIN, f64::max),
        );
        let (y0, y1) = (
            p.iter().map(|q| q.1).fold(f64::MAX, f64::min),
            p.iter().map(|q| q.1).fold(f64::MIN, f64::max),
        );
        let area = (p[1].0 - p[0].0) * (p[2].1 - p[0].1) - (p[1].1 - p[0].1) * (p[2].0 - p[0].0);
        if area.abs() < 1e-12 {
            continue;
        }
        for y in y0.floor() as i64..=y1.ceil() as i64 {
            for x in x0.floor() as i64..=x1.ceil() as i64 {
                let (px, py) = (x as f64 + 0.5, y as f64 + 0.5);
                let e = |a: (f64, f64, f64), b: (f64, f64, f64)| {
                    ((b.0 - a.0) * (py - a.1) - (b.1 - a.1) * (px - a.0)) / area
                };
                let (l2, l0, l1) = (e(p[0], p[1]), e(p[1], p[2]), e(p[2], p[0]));
                if l0 < 0.0 || l1 < 0.0 || l2 < 0.0 {
                    continue;
                }
                panel.plot(x, y, l0 * p[0].2 + l1 * p[1].2 + l2 * p[2].2, colour);
            }
        }
    }
    panel
}

/// The shell's particles as shaded spheres (true sphere depth per pixel).
fn draw_shell(shell: &ParticleShell, view: &View, base: [f32; 3]) -> Panel {
    let mut panel = Panel::new();
    let r_m = 0.5 * f64::from(shell.particle_diameter_m);
    let r_px = r_m * view.px_per_m;
    for p in world_positions(shell) {
        let (cx, cy, cz) = view.project(p);
        for y in (cy - r_px).floor() as i64..=(cy + r_px).ceil() as i64 {
            for x in (cx - r_px).floor() as i64..=(cx + r_px).ceil() as i64 {
                let dx = (x as f64 + 0.5 - cx) / r_px;
                let dy = (y as f64 + 0.5 - cy) / r_px;
                let rr = dx * dx + dy * dy;
                if rr > 1.0 {
                    continue;
                }
                let nz = (1.0 - rr).sqrt();
                let normal = glam::DVec3::new(dx, -dy, nz);
                panel.plot(x, y, cz + nz * r_m, shade(base, normal));
            }
        }
    }
    panel
}

fn iou(a: &[bool], b: &[bool]) -> f64 {
    let inter = a.iter().zip(b).filter(|(x, y)| **x && **y).count();
    let union = a.iter().zip(b).filter(|(x, y)| **x || **y).count();
    inter as f64 / union.max(1) as f64
}

#[test]
fn pictures_of_the_shells() {
    let out_dir = if std::env::var_os("GRANTERRA_WRITE_DOCS").is_some() {
        repo_root().join("docs")
    } else {
        std::env::temp_dir().join(format!("granterra-shell-pictures-{}", std::process::id()))
    };
    std::fs::create_dir_all(&out_dir).unwrap();
    let models = [
        (
            "barrel",
            barrel(&BarrelParams::default()),
            [0.62f32, 0.42, 0.25],
            [0.80f32, 0.55, 0.30],
        ),
        ("bunny", bunny(), [0.72, 0.72, 0.70], [0.85, 0.68, 0.45]),
    ];
    for (name, mesh, mesh_rgb, particle_rgb) in &models {
        let view = View::new(mesh);
        let mesh_panel = draw_mesh(mesh, &view, *mesh_rgb);
        let mut panels = vec![mesh_panel];
        for density in [0.25f32, 0.5] {
            let s = particle_scale_for_density(mesh, density);
            let shell = build_shell(mesh, &ShellOptions::new(s, 700.0)).unwrap();
            panels.push(draw_shell(&shell, &view, *particle_rgb));
        }
        let reference = panels[0].covered();
        let frac = reference.iter().filter(|c| **c).count() as f64 / reference.len() as f64;
        assert!(frac > 0.1, "{name}: the mesh covers {frac} of its panel");
        for (k, panel) in panels.iter().enumerate().skip(1) {
            let overlap = iou(&reference, &panel.covered());
            println!("{name}: silhouette IoU of shell {k} with the mesh {overlap:.3}");
            assert!(
                overlap > 0.8,
                "{name}: shell {k} silhouette differs from the mesh ({overlap})"
            );
        }
        let w = PANEL * panels.len() as u32;
        let mut img = image::RgbImage::new(w, PANEL);
        for (k, panel) in panels.iter().enumerate() {
            for y in 0..PANEL {
                for x in 0..PANEL {
                    let c = panel.rgb[(y * PANEL + x) as usize];
                    img.put_pixel(k as u32 * PANEL + x, y, image::Rgb(c));
                }
            }
        }
        let path = out_dir.join(format!("shell-{name}.png"));
        img.save(&path).unwrap();
        println!("wrote {}", path.display());
    }
}
