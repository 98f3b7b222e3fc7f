//! Bit-identical results across runs and rayon thread counts (gather-style accumulation).

use granterra_core::granular::{BlockSpec, Ground, LabSim, MaterialSpec};

fn run() -> Vec<[u32; 4]> {
    let block = BlockSpec::Cylinder {
        center: [0.75, 0.75],
        radius_m: 0.6,
        height_m: 0.5,
        particle_scale_m: 0.05,
        base_y_m: None,
    };
    let mut lab = LabSim::new(
        &[block],
        &MaterialSpec::default(),
        Ground::flat(0.0, [0.0, 0.0], [1.5, 1.5]),
        42,
    )
    .unwrap();
    for _ in 0..15 {
        lab.step_frame().unwrap();
    }
    let st = lab.sim().state();
    st.particles
        .position
        .iter()
        .zip(&st.particles.velocity)
        .map(|(p, v)| [p.x.to_bits(), p.y.to_bits(), p.z.to_bits(), v.y.to_bits()])
        .collect()
}

#[test]
fn identical_across_runs_and_thread_counts() {
    let one = rayon::ThreadPoolBuilder::new()
        .num_threads(1)
        .build()
        .unwrap();
    let two = rayon::ThreadPoolBuilder::new()
        .num_threads(2)
        .build()
        .unwrap();
    let a = one.install(run);
    let b = two.install(run);
    let c = two.install(run);
    assert!(a.len() > 1000, "{} particles", a.len());
    assert_eq!(a, b, "1 thread vs 2 threads");
    assert_eq!(b, c, "two runs on 2 threads");
}
