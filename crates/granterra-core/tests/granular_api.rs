//! Materials, blocks, bad input, faults, the grid stages, boundaries and the backend trait.

use glam::{Quat, Vec3, Vec4};
use granterra_core::granular::grid::{
    GridParams, grid_clear, grid_count, grid_scatter, prefix_scan,
};
use granterra_core::granular::lab::SplitMix64;
use granterra_core::granular::{
    Bedrock, BlockSpec, BodyInit, CpuBackend, GranularBackend, GranularError, GranularSim, Ground,
    LabSim, Material, MaterialSpec, Preset, SimConfig, UploadChunk,
};
use granterra_core::heightfield::Heightfield;

#[test]
fn material_spec_parses_presets_and_overrides() {
    let m: MaterialSpec = toml::from_str("preset = \"gravel\"\nfriction = 0.7").unwrap();
    let r = m.resolve().unwrap();
    assert_eq!(r.friction, 0.7);
    assert_eq!(r.stiffness, Material::preset(Preset::Gravel).stiffness);
    let e = toml::from_str::<MaterialSpec>("preset = \"sand\"\nfrictoin = 0.7").unwrap_err();
    assert!(e.to_string().contains("frictoin"), "{e}");
    for preset in [Preset::Sand, Preset::Gravel, Preset::Rubble] {
        Material::preset(preset).validate().unwrap();
    }
}

#[test]
fn bad_material_parameters_name_the_field() {
    for (field, spec) in [
        (
            "material.friction",
            MaterialSpec {
                friction: Some(f32::NAN),
                ..Default::default()
            },
        ),
        (
            "material.stiffness",
            MaterialSpec {
                stiffness: Some(-1.0),
                ..Default::default()
            },
        ),
        (
            "material.damping",
            MaterialSpec {
                damping: Some(0.0),
                ..Default::default()
            },
        ),
        (
            "material.rest_time_s",
            MaterialSpec {
                rest_time_s: Some(f32::INFINITY),
                ..Default::default()
            },
        ),
    ] {
        match spec.resolve() {
            Err(GranularError::InvalidParameter { field: f, .. }) => assert_eq!(f, field),
            other => panic!("{field}: {other:?}"),
        }
    }
}

fn cyl(r: f32) -> BlockSpec {
    BlockSpec::Cylinder {
        center: [0.5, 0.5],
        radius_m: r,
        height_m: 0.3,
        particle_scale_m: 0.05,
        base_y_m: None,
    }
}

#[test]
fn block_specs_parse_and_bad_blocks_are_refused() {
    let b: BlockSpec = toml::from_str(
        "shape = \"box\"\nmin = [0.0, 0.0, 0.0]\nmax = [1.0, 0.5, 1.0]\nparticle_scale_m = 0.05",
    )
    .unwrap();
    assert!(matches!(b, BlockSpec::Box { .. }));
    let e = toml::from_str::<BlockSpec>("shape = \"cylinder\"\ncenter = [1.0, 1.0]\nradius_m = 0.5\nheight_m = 1.0\nparticle_scale_m = 0.05\nradius = 2.0").unwrap_err();
    assert!(e.to_string().contains("radius"), "{e}");
    let ground = || Ground::flat(0.0, [0.0, 0.0], [1.0, 1.0]);
    let m = MaterialSpec::default();
    // NaN radius in the second block.
    match LabSim::new(&[cyl(0.2), cyl(f32::NAN)], &m, ground(), 1).map(|_| ()) {
        Err(GranularError::InvalidParameter { field, .. }) => {
            assert_eq!(field, "block[1].radius_m")
        }
        other => panic!("{other:?}"),
    }
    // Outside the ground.
    match LabSim::new(&[cyl(0.2), cyl(0.7)], &m, ground(), 1).map(|_| ()) {
        Err(GranularError::BlockOutside { field, .. }) => assert_eq!(field, "block[1]"),
        other => panic!("{other:?}"),
    }
    // Capacity.
    match LabSim::with_capacity(&[cyl(0.3)], &m, ground(), 1, 20).map(|_| ()) {
        Err(GranularError::CapacityExceeded {
            what: "particles",
            capacity: 20,
            ..
        }) => {}
        other => panic!("{other:?}"),
    }
    // Mixed particle scales.
    let other = BlockSpec::Cylinder {
        center: [0.5, 0.5],
        radius_m: 0.2,
        height_m: 0.3,
        particle_scale_m: 0.04,
        base_y_m: None,
    };
    match LabSim::new(&[cyl(0.2), other], &m, ground(), 1).map(|_| ()) {
        Err(GranularError::InvalidParameter { field, .. }) => {
            assert_eq!(field, "block[1].particle_scale_m")
        }
        other => panic!("{other:?}"),
    }
}

#[test]
fn lab_blocks_fill_their_shape_without_overlap_and_write_ply() {
    let lab = LabSim::new(
        &[cyl(0.3)],
        &MaterialSpec::default(),
        Ground::flat(0.25, [0.0, 0.0], [1.0, 1.0]),
        4,
    )
    .unwrap();
    let pos = lab.world_positions();
    let st = lab.sim().state();
    assert_eq!(pos.len(), 4 * st.bodies.len());
    for p in &pos {
        let r = ((p.x - 0.5).powi(2) + (p.z - 0.5).powi(2)).sqrt();
        assert!(
            r < 0.3 + 0.03 && p.y > 0.25 && p.y < 0.25 + 0.3 + 0.05,
            "{p}"
        );
    }
    // No two particles of different granules overlap at the start.
    for i in 0..pos.len() {
        for j in i + 1..pos.len() {
            if st.particles.body[i] != st.particles.body[j] {
                assert!(pos[i].distance(pos[j]) >= 0.05 * 0.999, "{i} {j}");
            }
        }
    }
    let dir = std::env::temp_dir().join(format!("granterra-ply-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let path = dir.join("particles_0.ply");
    lab.write_ply(&path).unwrap();
    let text = std::fs::read_to_string(&path).unwrap();
    assert!(text.starts_with("ply\nformat ascii 1.0\n"));
    assert!(text.contains(&format!("element vertex {}", pos.len())));
    let first: Vec<f32> = text
        .split("end_header\n")
        .nth(1)
        .unwrap()
        .lines()
        .next()
        .unwrap()
        .split(' ')
        .map(|v| v.parse().unwrap())
        .collect();
    assert_eq!(first.len(), 4);
    assert!((first[0] - pos[0].x).abs() < 1e-5 && first[3] == 0.0);
    std::fs::remove_dir_all(&dir).unwrap();
}

#[test]
fn a_non_finite_state_stops_the_sim_with_a_fault() {
    let mut lab = LabSim::new(
        &[cyl(0.2)],
        &MaterialSpec::default(),
        Ground::flat(0.0, [0.0, 0.0], [1.0, 1.0]),
        2,
    )
    .unwrap();
    lab.step_frame().unwrap();
    lab.sim_mut().state_mut().bodies.momentum[3] = Vec3::new(f32::NAN, 0.0, 0.0);
    match lab.step_frame().map(|_| ()) {
        Err(GranularError::NonFinite { body: 3, .. }) => {}
        other => panic!("{other:?}"),
    }
    assert!(matches!(lab.step_frame(), Err(GranularError::Faulted(_))));
    let ev: Vec<_> = lab.events().iter().filter(|e| e.kind == "fault").collect();
    assert_eq!(ev.len(), 1);
    assert!(serde_json::to_string(ev[0]).unwrap().contains("non-finite"));
}

#[test]
fn counting_sort_grid_finds_every_pair_even_outside_the_volume() {
    let grid = GridParams::covering(Vec3::ZERO, Vec3::new(6.0, 4.0, 5.0));
    let mut rng = SplitMix64::new(3);
    // Half the points inside, half far outside on every side.
    let pos: Vec<Vec4> = (0..2000)
        .map(|i| {
            let f = if i % 2 == 0 { 1.0 } else { 4.0 };
            let c = Vec3::new(3.0, 2.0, 2.5);
            let r = Vec3::new(
                rng.next_f32() - 0.5,
                rng.next_f32() - 0.5,
                rng.next_f32() - 0.5,
            );
            (c + r * Vec3::new(6.0, 4.0, 5.0) * f).extend(i as f32)
        })
        .collect();
    let mut cell = vec![0u32; pos.len()];
    let mut count = vec![7u32; grid.cell_count()];
    let mut start = vec![0u32; grid.cell_count() + 1];
    let mut cursor = vec![0u32; grid.cell_count()];
    let mut sorted = vec![0u32; pos.len()];
    grid_clear(&mut count);
    grid_count(&grid, &pos, &mut cell, &mut count);
    prefix_scan(&count, &mut start);
    grid_scatter(&cell, &start, &mut cursor, &mut sorted);
    assert_eq!(start[grid.cell_count()] as usize, pos.len());
    // Every particle exactly once, grouped by cell, stable within a cell.
    let mut seen = vec![false; pos.len()];
    for c in 0..grid.cell_count() {
        let r = &sorted[start[c] as usize..start[c + 1] as usize];
        assert!(r.windows(2).all(|w| w[0] < w[1]));
        for &i in r {
            assert_eq!(cell[i as usize] as usize, c);
            seen[i as usize] = true;
        }
    }
    assert!(seen.iter().all(|&s| s));
    // Every pair closer than 1 lies in neighbouring (clamped) cells.
    let d = grid.dims;
    let coords = |c: u32| [c % d[0], (c / d[0]) % d[1], c / (d[0] * d[1])];
    let mut pairs = 0;
    for i in 0..pos.len() {
        for j in i + 1..pos.len() {
            if pos[i].truncate().distance(pos[j].truncate()) < 1.0 {
                pairs += 1;
                let (a, b) = (coords(cell[i]), coords(cell[j]));
                for k in 0..3 {
                    assert!(
                        a[k].abs_diff(b[k]) <= 1,
                        "pair {i} {j} not in neighbouring cells"
                    );
                }
            }
        }
    }
    assert!(pairs > 50, "{pairs}");
}

fn free_sim(bedrock: Bedrock, cap: usize) -> GranularSim {
    GranularSim::new(SimConfig {
        body_capacity: cap,
        particle_capacity: 4 * cap,
        particle_scale_m: 0.05,
        origin_m: Vec3::ZERO,
        gravity_m_s2: Vec3::new(0.0, -9.80665, 0.0),
        bounds_min: Vec3::new(-2.0, -1.0, -2.0),
        bounds_max: Vec3::new(2.0, 3.0, 2.0),
        bedrock,
        walls: None,
        material: Material::default(),
    })
    .unwrap()
}

#[test]
fn contacts_above_the_grid_are_still_found() {
    // Two granules colliding head-on far above the grid volume (no gravity effect on the
    // contact: both fall together).
    let mut s = free_sim(Bedrock::None, 2);
    s.add_granule(
        Vec3::new(-1.2, 40.0, 0.0),
        Quat::IDENTITY,
        Vec3::new(20.0, 0.0, 0.0),
        false,
    )
    .unwrap();
    s.add_granule(
        Vec3::new(1.2, 40.0, 0.0),
        Quat::IDENTITY,
        Vec3::new(-20.0, 0.0, 0.0),
        false,
    )
    .unwrap();
    let mut max_contacts = 0;
    for _ in 0..10 * s.substeps_per_frame() {
        max_contacts = max_contacts.max(s.substep().unwrap().contacts);
    }
    assert!(max_contacts > 0);
    let b = &s.state().bodies;
    assert!(
        b.velocity[0].x < 0.0 && b.velocity[1].x > 0.0,
        "they must bounce apart"
    );
}

#[test]
fn granule_rests_on_a_sloped_heightfield_with_the_right_normal() {
    // A 10 degree slope along x: friction 0.5 holds a granule; the mean contact force is
    // gravity reversed, tilted off the vertical.
    let mut hf = Heightfield::new(21, 21, 0.05).unwrap();
    let t = 10f32.to_radians().tan();
    for z in 0..21 {
        for x in 0..21 {
            hf.set(x, z, x as f32 * 0.05 * t);
        }
    }
    let bedrock = Bedrock::from_heightfield(&hf, Vec3::ZERO, 0.05, 0.0);
    let (h, hx, _) = bedrock.sample(10.0, 10.0).unwrap();
    assert!((h - 10.0 * t).abs() < 1e-4 && (hx - t).abs() < 1e-4);
    let mut s = GranularSim::new(SimConfig {
        bounds_min: Vec3::new(0.0, -1.0, 0.0),
        bounds_max: Vec3::new(20.0, 10.0, 20.0),
        bedrock,
        ..free_sim(Bedrock::None, 1).config().clone()
    })
    .unwrap();
    // Resting on three of its particles: a tetrahedron pointing up.
    let q = Quat::from_rotation_arc(Vec3::new(1.0, 1.0, 1.0).normalize(), Vec3::Y);
    let q = Quat::from_rotation_z(10f32.to_radians()) * q;
    s.add_granule(Vec3::new(10.0, 10.0 * t + 0.8, 10.0), q, Vec3::ZERO, false)
        .unwrap();
    for _ in 0..100 {
        s.step_frame().unwrap();
    }
    let start = s.state().bodies.position[0];
    for _ in 0..50 {
        s.step_frame().unwrap();
    }
    let b = &s.state().bodies;
    assert!(
        b.position[0].distance(start) < 0.01,
        "slid {}",
        b.position[0].distance(start)
    );
    let f: Vec3 = s.state().particles.force.iter().map(|f| f.truncate()).sum();
    let g = s.gravity() * 4.0;
    assert!(
        (f + g).length() < 0.02 * g.length(),
        "contact force {f} vs weight {g}"
    );
}

#[test]
fn cpu_backend_through_the_trait() {
    let mut be = CpuBackend::new();
    assert!(matches!(be.step_frame(), Err(GranularError::NotAllocated)));
    let cfg = free_sim(Bedrock::Flat { height: 0.0 }, 3).config().clone();
    be.allocate(cfg).unwrap();
    let g = |x: f32, frozen| BodyInit::Granule {
        position: Vec3::new(x, 1.0, 0.0),
        orientation: Quat::IDENTITY,
        velocity: Vec3::ZERO,
        frozen,
    };
    be.upload(&UploadChunk {
        bodies: vec![g(-1.2, false), g(1.2, true)],
    })
    .unwrap();
    // Two more bodies than capacity: refused whole, nothing added.
    let e = be
        .upload(&UploadChunk {
            bodies: vec![g(0.0, false), g(0.5, false)],
        })
        .unwrap_err();
    assert!(
        matches!(
            e,
            GranularError::CapacityExceeded {
                what: "bodies",
                capacity: 3,
                requested: 4
            }
        ),
        "{e}"
    );
    assert_eq!(be.stats().bodies, 2);
    for _ in 0..50 {
        be.step_frame().unwrap();
    }
    let mut pos = Vec::new();
    be.read_positions(&mut pos).unwrap();
    assert_eq!(pos.len(), 8);
    let mut bodies = Vec::new();
    be.read_bodies(&mut bodies).unwrap();
    // The free granule fell onto the floor; the frozen one hangs where it was.
    assert!(bodies[0].position[1] < 0.9);
    assert_eq!(bodies[1].position, [1.2, 1.0, 0.0]);
    let st = be.stats();
    assert_eq!((st.particles, st.bodies), (8, 2));
    assert!(st.substeps_per_frame > 1 && st.bytes > 0);
}

/// An uploaded chunk goes in with one wake per run of granules (waking clears every body's
/// rest timer, so once per granule made uploads quadratic), and ends in the state of adding
/// its granules one by one: bit for bit after 30 frames, including the settling drag's clock
/// and the rest detection, also when the chunk lands on a bed that is at rest.
#[test]
fn a_chunk_upload_equals_adding_its_granules_one_by_one() {
    let mut rng = SplitMix64::new(5);
    let place = |k: usize, layer: f32| {
        let (i, j) = ((k % 5) as f32, (k / 5) as f32);
        Vec3::new(-4.0 + 2.5 * i, 1.3 + layer, -4.0 + 2.5 * j)
    };
    let first: Vec<(Vec3, Quat)> = (0..25).map(|k| (place(k, 0.0), rng.rotation())).collect();
    let second: Vec<(Vec3, Quat)> = (0..25).map(|k| (place(k, 2.4), rng.rotation())).collect();
    let mut cfg = free_sim(Bedrock::Flat { height: 0.0 }, 50).config().clone();
    cfg.bounds_min = Vec3::new(-6.0, -1.0, -6.0);
    cfg.bounds_max = Vec3::new(6.0, 8.0, 6.0);
    let chunk = |gs: &[(Vec3, Quat)]| UploadChunk {
        bodies: gs
            .iter()
            .map(|&(position, orientation)| BodyInit::Granule {
                position,
                orientation,
                velocity: Vec3::ZERO,
                frozen: false,
            })
            .collect(),
    };
    let mut be = CpuBackend::new();
    be.allocate(cfg.clone()).unwrap();
    let mut one = GranularSim::new(cfg).unwrap();
    be.upload(&chunk(&first)).unwrap();
    for &(p, q) in &first {
        one.add_granule(p, q, Vec3::ZERO, false).unwrap();
    }
    // Let the first layer come to rest, then add the second on top of it.
    let mut rested = false;
    for _ in 0..200 {
        let a = be.step_frame().unwrap();
        let b = one.step_frame().unwrap();
        assert_eq!(a.at_rest, b.at_rest);
        if a.at_rest {
            rested = true;
            break;
        }
    }
    assert!(rested, "the first layer came to rest");
    be.upload(&chunk(&second)).unwrap();
    for &(p, q) in &second {
        one.add_granule(p, q, Vec3::ZERO, false).unwrap();
    }
    assert!(!be.stats().at_rest && !one.at_rest());
    for _ in 0..30 {
        let a = be.step_frame().unwrap();
        let b = one.step_frame().unwrap();
        assert_eq!(a.at_rest, b.at_rest);
    }
    let (sa, sb) = (be.sim().unwrap().state(), one.state());
    assert_eq!(sa.particles.position, sb.particles.position);
    assert_eq!(sa.bodies.rest_time, sb.bodies.rest_time);
}
