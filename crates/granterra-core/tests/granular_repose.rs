//! Angle of repose of sand: a column collapses onto a flat floor; the settled pile's slope is
//! fitted and must lie within 30-35 degrees (docs/dem-repose.md). Bell's velocity-capped shear
//! alone is measured alongside and reported.
//!
//! Set `GRANTERRA_REPOSE_PLOT=path.png` to render the side view of the settled pile.

use granterra_core::granular::{BlockSpec, Ground, LabSim, MaterialSpec, ShearModel};

/// Settles a cylinder of sand and returns the fitted repose angle (degrees) and positions.
fn repose(shear: ShearModel, seed: u64) -> (f32, Vec<[f32; 3]>, f32) {
    let s = 0.05;
    let block = BlockSpec::Cylinder {
        center: [1.5, 1.5],
        radius_m: 0.42,
        height_m: 0.9,
        particle_scale_m: s,
        base_y_m: None,
    };
    let material = MaterialSpec {
        shear_model: Some(shear),
        ..MaterialSpec::default()
    };
    let mut lab = LabSim::new(&[block], &material, Ground::flat(0.0, [0.0, 0.0], [3.0, 3.0]), seed).unwrap();
    let n = lab.sim().state().bodies.len();
    assert!(n > 500 && n < 3000, "{n} granules");
    for _ in 0..250 {
        if lab.step_frame().unwrap().at_rest {
            break;
        }
    }
    let pos: Vec<[f32; 3]> = lab.world_positions().iter().map(|p| p.to_array()).collect();
    (pile_angle(&pos, [1.5, 1.5], s), pos, s)
}

/// Fits the slope of the pile's surface: the highest particle top in radial bins of one
/// diameter, a least-squares line over the flank between 15% and 85% of the peak height.
pub fn pile_angle(pos: &[[f32; 3]], c: [f32; 2], d: f32) -> f32 {
    let bins = 200;
    let mut top = vec![f32::NEG_INFINITY; bins];
    for p in pos {
        let r = ((p[0] - c[0]).powi(2) + (p[2] - c[1]).powi(2)).sqrt();
        let k = (r / d) as usize;
        if k < bins {
            top[k] = top[k].max(p[1] + 0.5 * d);
        }
    }
    let peak = top.iter().copied().fold(f32::NEG_INFINITY, f32::max);
    let (mut sx, mut sy, mut sxx, mut sxy, mut n) = (0.0f64, 0.0f64, 0.0f64, 0.0f64, 0.0f64);
    for (k, &h) in top.iter().enumerate() {
        if h.is_finite() && h > 0.15 * peak && h < 0.85 * peak {
            let r = (k as f64 + 0.5) * d as f64;
            sx += r;
            sy += h as f64;
            sxx += r * r;
            sxy += r * h as f64;
            n += 1.0;
        }
    }
    assert!(n >= 4.0, "too few flank bins to fit ({n})");
    let slope = (n * sxy - sx * sy) / (n * sxx - sx * sx);
    (-slope).atan().to_degrees() as f32
}

#[test]
fn sand_settles_at_thirty_to_thirty_five_degrees() {
    let (angle, pos, s) = repose(ShearModel::Spring, 11);
    println!("sand (spring shear): repose angle {angle:.1} degrees");
    if let Ok(path) = std::env::var("GRANTERRA_REPOSE_PLOT") {
        plot(&path, &pos, s, angle);
    }
    assert!((30.0..=35.0).contains(&angle), "repose angle {angle}");
}

#[test]
fn bell_shear_alone_is_measured() {
    let (angle, ..) = repose(ShearModel::Bell, 11);
    println!("sand with Bell's velocity-capped shear only: repose angle {angle:.1} degrees");
    // Without a memory of tangential displacement the slope creeps lower than the spring's.
    assert!(angle > 5.0 && angle < 35.0, "angle {angle}");
}

fn plot(path: &str, pos: &[[f32; 3]], s: f32, angle: f32) {
    let (w, h) = (1200u32, 420u32);
    let mut img = image::RgbImage::from_pixel(w, h, image::Rgb([255, 255, 255]));
    let x0 = 0.0f32;
    let span = 3.0f32;
    let ppm = w as f32 / span;
    let ground = h - 20;
    for x in 0..w {
        img.put_pixel(x, ground, image::Rgb([80, 80, 80]));
    }
    // Slab |z - 1.5| < 2 diameters, coloured by depth.
    for p in pos {
        if (p[2] - 1.5).abs() > 2.0 * s {
            continue;
        }
        let px = ((p[0] - x0) * ppm) as i32;
        let py = ground as i32 - (p[1] * ppm) as i32;
        let rad = (0.5 * s * ppm) as i32;
        for dy in -rad..=rad {
            for dx in -rad..=rad {
                if dx * dx + dy * dy <= rad * rad {
                    let (x, y) = (px + dx, py + dy);
                    if x >= 0 && y >= 0 && (x as u32) < w && (y as u32) < h {
                        img.put_pixel(x as u32, y as u32, image::Rgb([200, 150, 60]));
                    }
                }
            }
        }
    }
    // Reference lines at the fitted angle from the pile's foot on each side.
    let t = angle.to_radians().tan();
    for x in 0..w {
        let wx = x as f32 / ppm;
        for (foot, sign) in [(pos.iter().map(|p| p[0]).fold(f32::MAX, f32::min), 1.0f32), (pos.iter().map(|p| p[0]).fold(f32::MIN, f32::max), -1.0)] {
            let y = sign * (wx - foot) * t;
            if y > 0.0 {
                let py = ground as i32 - (y * ppm) as i32;
                if py >= 0 && py < h as i32 && (wx - 1.5).abs() < (1.5f32 - foot).abs() {
                    img.put_pixel(x, py as u32, image::Rgb([30, 60, 200]));
                }
            }
        }
    }
    img.save(path).unwrap();
}
