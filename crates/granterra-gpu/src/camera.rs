//! A perspective look-at camera (world: metres, y up).
//!
//! Depth convention: **reverse-Z**. [`Camera::view_proj`] maps the near plane to depth 1 and the
//! far plane to depth 0, so depth buffers are cleared to 0.0 and tested with
//! `CompareFunction::Greater`; this keeps float depth precise over kilometres of terrain.

use glam::{Mat4, Vec3};

/// A perspective camera looking from `eye` at `target`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Camera {
    /// Position of the eye, metres.
    pub eye: Vec3,
    /// Point looked at, metres.
    pub target: Vec3,
    /// Up direction (default: +y).
    pub up: Vec3,
    /// Vertical field of view, degrees (default: 60).
    pub fov_y_deg: f32,
    /// Near plane distance, metres (default: 0.5).
    pub near: f32,
    /// Far plane distance, metres (default: 20,000).
    pub far: f32,
}

impl Default for Camera {
    fn default() -> Self {
        Self {
            eye: Vec3::new(0.0, 50.0, 0.0),
            target: Vec3::new(100.0, 0.0, 100.0),
            up: Vec3::Y,
            fov_y_deg: 60.0,
            near: 0.5,
            far: 20_000.0,
        }
    }
}

impl Camera {
    /// A camera at `eye` looking at `target` with the default lens.
    pub fn look_at(eye: Vec3, target: Vec3) -> Self {
        Self {
            eye,
            target,
            ..Self::default()
        }
    }

    /// The world-to-view matrix (right-handed, looking down -z in view space).
    pub fn view(&self) -> Mat4 {
        Mat4::look_at_rh(self.eye, self.target, self.up)
    }

    /// The projection for a viewport of `aspect` = width / height, reverse-Z (near -> 1, far -> 0).
    pub fn proj(&self, aspect: f32) -> Mat4 {
        // Swapping near and far in a standard [0, 1] projection gives reverse-Z.
        Mat4::perspective_rh(self.fov_y_deg.to_radians(), aspect, self.far, self.near)
    }

    /// `proj(aspect) * view()`.
    pub fn view_proj(&self, aspect: f32) -> Mat4 {
        self.proj(aspect) * self.view()
    }

    /// Unit vector from the eye towards the target.
    pub fn forward(&self) -> Vec3 {
        (self.target - self.eye).normalize_or(Vec3::NEG_Z)
    }
}
