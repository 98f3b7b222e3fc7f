//! The scene's `[manager]` table: its flat keys fill the manager's grouped settings and the
//! world's trigger, the keys left out keep the settings' defaults, and one validation refuses
//! a bad value in a scene and in settings built in code alike, naming the table's key.

use std::path::Path;

use granterra_core::manager::{ManagerError, ManagerSettings};
use granterra_core::scene::{Scene, TriggerSpec};

fn parse(text: &str) -> Result<Scene, String> {
    Scene::parse(text, Path::new("m.toml"), Path::new(".")).map_err(|e| e.to_string())
}

#[test]
fn every_key_of_the_table_lands_in_its_group_and_the_others_keep_their_defaults() {
    let s = parse(
        "[manager]\npool_size = 3\npatch_size_m = 8.0\npatch_depth_m = 1.5\nmin_depth_d = 2.0\n\
         revert_after_s = 30.0\nfade_in_s = 0.5\nupload_budget_bytes = 4096\nlookahead_s = 1.0\n\
         scale_bands = [[0.0, 0.2], [40.0, 0.3]]\nconversion_budget_ms = 3.5\n\
         settle_budget_particle_substeps = 9000\nrevert_budget_rows = 32\n\
         to_granules_thread = true\nsettle_thread = true\nstep_budget_ms = 14.0\n\
         step_budget_particle_substeps = 5000\nstep_max_lag_frames = 3\n",
    )
    .unwrap();
    let m = &s.manager.settings;
    let d = ManagerSettings::default();
    assert_eq!(
        (m.pool.size, m.pool.patch_size_m, m.pool.patch_depth_m),
        (3, 8.0, 1.5)
    );
    assert_eq!(m.pool.min_depth_d, 2.0);
    assert_eq!(m.pool.particle_scale_m, 0.2, "the finest band");
    assert_eq!((m.revert.after_s, m.conversion.fade_in_s), (30.0, 0.5));
    assert_eq!(m.conversion.upload_budget_bytes_per_frame, 4096);
    let cb = &m.conversion.budget;
    assert_eq!(
        (cb.ms, cb.settle_particle_substeps, cb.revert_rows),
        (Some(3.5), Some(9000), Some(32))
    );
    assert!(cb.to_granules_thread && cb.settle_thread && !cb.settle_free_running);
    let sb = &m.step.budget;
    assert_eq!(
        (sb.ms, sb.particle_substeps, sb.max_lag_frames),
        (Some(14.0), Some(5000), 3)
    );
    assert_eq!(
        s.manager.trigger,
        TriggerSpec {
            lookahead_s: 1.0,
            scale_bands: vec![[0.0, 0.2], [40.0, 0.3]],
            particle_scale_m: None,
        }
    );
    // What the table has no key for is the settings' default.
    assert_eq!(m.lease, d.lease);
    assert_eq!(m.revert.resolution, d.revert.resolution);
    assert_eq!(m.conversion.settle_frames, d.conversion.settle_frames);
    assert_eq!(m.step.max_speed_m_s, d.step.max_speed_m_s);
    assert_eq!(m.pool.grid_height_m, d.pool.grid_height_m);
    // A fixed scale sizes the pool.
    let fixed = parse("[manager]\nparticle_scale_m = 0.3\n").unwrap();
    assert_eq!(fixed.manager.settings.pool.particle_scale_m, 0.3);
}

#[test]
fn one_rule_refuses_a_bad_value_in_a_scene_and_in_settings_naming_the_key() {
    type Set = fn(&mut ManagerSettings);
    let cases: [(&str, &str, Set); 6] = [
        ("revert_after_s = 0.0", "manager.revert_after_s", |s| {
            s.revert.after_s = 0.0
        }),
        (
            "upload_budget_bytes = 8",
            "manager.upload_budget_bytes",
            |s| s.conversion.upload_budget_bytes_per_frame = 8,
        ),
        ("min_depth_d = 2000.0", "manager.min_depth_d", |s| {
            s.pool.min_depth_d = 2000.0
        }),
        (
            "revert_budget_rows = 4",
            "manager.revert_budget_rows",
            |s| s.conversion.budget.revert_rows = Some(4),
        ),
        (
            "step_max_lag_frames = 0",
            "manager.step_max_lag_frames",
            |s| s.step.budget.max_lag_frames = 0,
        ),
        ("pool_size = 0", "manager.pool_size", |s| s.pool.size = 0),
    ];
    for (key, field, set) in cases {
        let msg = parse(&format!("[manager]\n{key}\n")).expect_err(key);
        assert!(!msg.contains('\n'), "not one line: {msg:?}");
        assert!(
            msg.starts_with(&format!("m.toml: {field}: ")),
            "{key}: {msg}"
        );
        let mut s = ManagerSettings::default();
        set(&mut s);
        let err = s.validate().expect_err(key);
        assert!(
            matches!(err, ManagerError::InvalidSetting { field: f, .. } if f == field),
            "{key}: {err:?}"
        );
        // The scene's message is the settings' own, after the file.
        assert_eq!(msg, format!("m.toml: {err}"), "{key}");
    }
    let msg = parse("[manager]\nrevert_after_s = -1.0\n").unwrap_err();
    assert_eq!(
        msg,
        "m.toml: manager.revert_after_s: must be positive and finite, not -1"
    );
}

#[test]
fn an_unknown_key_names_the_table_its_line_and_the_keys_it_has() {
    let msg = parse("[manager]\npool_size = 2\npool_sise = 3\n").unwrap_err();
    assert!(msg.contains("unknown field `pool_sise`"), "{msg}");
    assert!(msg.contains("in [manager] (line 3)"), "{msg}");
    assert!(
        msg.contains("pool_size") && msg.contains("step_max_lag_frames"),
        "lists the keys: {msg}"
    );
}
