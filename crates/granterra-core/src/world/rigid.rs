//! An object off any patch: a rigid body (centre of mass, orientation quaternion, linear and
//! angular momentum) under gravity, colliding with the bilinear heightfield.
//!
//! Contact: the body's surface sample points (its mesh vertices and points on its faces, see
//! [`RigidShape::from_mesh`]) are tested against the heightfield. A point below the surface by
//! `d` along the surface normal `n` feels a damped penalty force
//! `f_n = max(0, k d - c v_n)` and Coulomb friction `f_t = -min(mu f_n, c_t |v_t|) v_t/|v_t|`
//! (viscously regularised, so slow sliding is damped rather than stopped dead). The total
//! stiffness and damping are those of one spring-damper of natural frequency `stiffness_hz`
//! and damping ratio `damping_ratio` carrying the whole mass, shared among the points in
//! contact: a resting body sinks `g / (2 pi f)^2` (2.5 mm at 10 Hz) whatever its shape and
//! mass, and does not bounce. Integration is semi-implicit Euler at `substeps` per 20 ms
//! frame. A body in contact whose speed stays under `rest_speed_m_s` for `rest_time_s` comes
//! to rest: its momenta are zeroed and it is no longer stepped (no jitter, no creep) until
//! something moves it.

use glam::{Mat3, Quat, Vec3};

use crate::heightfield::Heightfield;

/// Parameters of the rigid-body contact with the heightfield (plain fields, defaults given).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct RigidParams {
    /// Natural frequency of the contact spring carrying the whole mass, Hz. (default: 10)
    pub stiffness_hz: f32,
    /// Damping ratio of the normal contact, dimensionless (1 = critical). (default: 0.9)
    pub damping_ratio: f32,
    /// Coulomb friction coefficient against the terrain. (default: 0.7)
    pub friction: f32,
    /// Substeps per 20 ms frame. (default: 20)
    pub substeps: u32,
    /// Speed (of the centre of mass, and of the farthest point by rotation) under which a body
    /// in contact is resting, m/s. (default: 0.05)
    pub rest_speed_m_s: f32,
    /// How long a body must rest to come to rest, seconds. (default: 0.3)
    pub rest_time_s: f32,
    /// Gravity, m/s^2. (default: (0, -9.80665, 0))
    pub gravity_m_s2: Vec3,
}

impl Default for RigidParams {
    fn default() -> Self {
        Self {
            stiffness_hz: 10.0,
            damping_ratio: 0.9,
            friction: 0.7,
            substeps: 20,
            rest_speed_m_s: 0.05,
            rest_time_s: 0.3,
            gravity_m_s2: Vec3::new(0.0, -crate::granular::material::STANDARD_GRAVITY, 0.0),
        }
    }
}

/// Mass properties and contact points of a rigid body, shared by every body of one mesh.
#[derive(Debug, Clone, PartialEq)]
pub struct RigidShape {
    /// Mass, kg.
    pub mass_kg: f32,
    /// Inertia tensor about the centre of mass, body (mesh) axes, kg m^2.
    pub inertia_kg_m2: Mat3,
    /// Centre of mass in the mesh frame, metres.
    pub center_of_mass_m: Vec3,
    /// Contact sample points relative to the centre of mass, body axes, metres.
    pub points: Vec<Vec3>,
    /// Largest distance of a point from the centre of mass, metres.
    pub radius_m: f32,
}

/// Most contact points taken from a mesh (its vertices and points on its faces).
pub const MAX_CONTACT_POINTS: usize = 1024;

/// Spacing of the contact points sampled on a mesh's faces, as a fraction of the largest
/// side of its bounding box: a large flat face is felt across, not only at its corners (a
/// bump of the terrain between a cube's corners would pierce its bottom face unfelt).
pub const FACE_SAMPLE_FRACTION: f32 = 1.0 / 6.0;

impl RigidShape {
    /// The same body felt at every k-th of its contact points, at most `n` (at least 1): a
    /// cheaper copy for predictions. Mass, inertia and radius are kept.
    pub fn with_at_most(&self, n: usize) -> RigidShape {
        let k = self.points.len().div_ceil(n.max(1)).max(1);
        RigidShape {
            mass_kg: self.mass_kg,
            inertia_kg_m2: self.inertia_kg_m2,
            center_of_mass_m: self.center_of_mass_m,
            points: self.points.iter().copied().step_by(k).collect(),
            radius_m: self.radius_m,
        }
    }

    /// The shape of a mesh (metres, already scaled) with its mass properties. Contact points:
    /// its distinct vertices, and points on its faces at most [`FACE_SAMPLE_FRACTION`] of
    /// its bounding box's largest side apart (a barycentric grid on each triangle longer
    /// than that), at most [`MAX_CONTACT_POINTS`] in all (every k-th face point, then every
    /// k-th vertex, where there are more).
    pub fn from_mesh(
        mesh: &crate::mesh::TriMesh,
        props: &crate::mesh::MassProperties,
    ) -> RigidShape {
        let com = Vec3::from(props.center_of_mass_m.map(|v| v as f32));
        let welded = mesh.welded();
        let n = welded.positions.len();
        let stride = n.div_ceil(MAX_CONTACT_POINTS).max(1);
        let mut points: Vec<Vec3> = welded
            .positions
            .iter()
            .step_by(stride)
            .map(|p| Vec3::from(*p) - com)
            .collect();
        // Face points, each once (shared edges quantised to a thousandth of the spacing).
        let (mut lo, mut hi) = (Vec3::splat(f32::INFINITY), Vec3::splat(f32::NEG_INFINITY));
        for p in &welded.positions {
            lo = lo.min(Vec3::from(*p));
            hi = hi.max(Vec3::from(*p));
        }
        let spacing = (hi - lo).max_element() * FACE_SAMPLE_FRACTION;
        let room = MAX_CONTACT_POINTS.saturating_sub(points.len());
        if spacing.is_finite() && spacing > 0.0 && room > 0 {
            let key = |p: Vec3| (p / (spacing * 1e-3)).round().as_ivec3().to_array();
            let mut seen: std::collections::HashSet<[i32; 3]> =
                points.iter().map(|p| key(*p + com)).collect();
            let mut face = Vec::new();
            for t in &welded.triangles {
                let [a, b, c] = t.map(|k| Vec3::from(welded.positions[k as usize]));
                let longest = (b - a).length().max((c - b).length()).max((a - c).length());
                let m = (longest / spacing).ceil() as usize;
                if m < 2 {
                    continue;
                }
                for i in 0..=m {
                    for j in 0..=m - i {
                        let (u, v) = (i as f32 / m as f32, j as f32 / m as f32);
                        let p = a + u * (b - a) + v * (c - a);
                        if seen.insert(key(p)) {
                            face.push(p - com);
                        }
                    }
                }
            }
            let k = face.len().div_ceil(room).max(1);
            points.extend(face.into_iter().step_by(k));
        }
        let radius_m = points.iter().map(|p| p.length()).fold(0.0f32, f32::max);
        let i = props.inertia_kg_m2;
        RigidShape {
            mass_kg: props.mass_kg as f32,
            inertia_kg_m2: Mat3::from_cols_array_2d(&i.map(|r| r.map(|v| v as f32))).transpose(),
            center_of_mass_m: com,
            points,
            radius_m,
        }
    }
}

/// A rigid body in the world (metres, kilograms, seconds).
#[derive(Debug, Clone, PartialEq)]
pub struct RigidBody {
    /// Centre of mass, world.
    pub position: Vec3,
    /// Orientation, body (mesh axes) to world.
    pub orientation: Quat,
    /// Linear momentum, kg m/s.
    pub momentum: Vec3,
    /// Angular momentum about the centre of mass, world axes, kg m^2/s.
    pub angular_momentum: Vec3,
    /// Whether the body is at rest (not stepped).
    pub at_rest: bool,
    /// Whether some point touched the terrain in the last substep.
    pub in_contact: bool,
    rest_timer_s: f32,
}

impl RigidBody {
    /// A body at `position` (centre of mass) with orientation and velocities.
    pub fn new(
        shape: &RigidShape,
        position: Vec3,
        orientation: Quat,
        velocity_m_s: Vec3,
        angular_velocity: Vec3,
    ) -> Self {
        let r = Mat3::from_quat(orientation);
        let i_world = r * shape.inertia_kg_m2 * r.transpose();
        Self {
            position,
            orientation,
            momentum: velocity_m_s * shape.mass_kg,
            angular_momentum: i_world * angular_velocity,
            at_rest: false,
            in_contact: false,
            rest_timer_s: 0.0,
        }
    }

    /// Linear velocity, m/s.
    pub fn velocity(&self, shape: &RigidShape) -> Vec3 {
        self.momentum / shape.mass_kg
    }

    /// Angular velocity, world axes, rad/s.
    pub fn angular_velocity(&self, shape: &RigidShape) -> Vec3 {
        let r = Mat3::from_quat(self.orientation);
        let inv = shape.inertia_kg_m2.inverse();
        (r * inv * r.transpose()) * self.angular_momentum
    }

    /// Wakes a body at rest (it is stepped again).
    pub fn wake(&mut self) {
        self.at_rest = false;
        self.rest_timer_s = 0.0;
    }

    /// The lowest contact point of the body in the world, with its orientation held.
    pub fn lowest_point(&self, shape: &RigidShape) -> Vec3 {
        let low = shape
            .points
            .iter()
            .map(|p| self.orientation * *p)
            .min_by(|a, b| a.y.total_cmp(&b.y))
            .unwrap_or(Vec3::ZERO);
        self.position + low
    }

    /// The highest contact point's height in the world.
    pub fn top_y(&self, shape: &RigidShape) -> f32 {
        shape
            .points
            .iter()
            .map(|p| (self.orientation * *p).y)
            .fold(f32::NEG_INFINITY, f32::max)
            + self.position.y
    }

    /// Deepest penetration of a contact point below the heightfield, metres (0 if none).
    pub fn penetration(&self, shape: &RigidShape, hf: &Heightfield) -> f32 {
        shape
            .points
            .iter()
            .map(|p| {
                let w = self.position + self.orientation * *p;
                hf.sample_bilinear(w.x, w.z) - w.y
            })
            .fold(0.0f32, f32::max)
    }

    /// Advances `dt` seconds (one frame) in `params.substeps` substeps; a body at rest is not
    /// stepped. Returns whether the body touched the terrain during the frame.
    pub fn step(
        &mut self,
        shape: &RigidShape,
        hf: &Heightfield,
        params: &RigidParams,
        dt: f32,
    ) -> bool {
        if self.at_rest {
            return true;
        }
        let n = params.substeps.max(1);
        let h = dt / n as f32;
        let m = shape.mass_kg;
        let w0 = std::f32::consts::TAU * params.stiffness_hz;
        let inv_inertia = shape.inertia_kg_m2.inverse();
        let mut touched = false;
        let mut contacts: Vec<(Vec3, Vec3, f32)> = Vec::with_capacity(shape.points.len());
        for _ in 0..n {
            let rot = Mat3::from_quat(self.orientation);
            let inv_i_world = rot * inv_inertia * rot.transpose();
            let v = self.momentum / m;
            let omega = inv_i_world * self.angular_momentum;
            contacts.clear();
            for p in &shape.points {
                let r = rot * *p;
                let w = self.position + r;
                let d = hf.sample_bilinear(w.x, w.z) - w.y;
                if d > 0.0 {
                    let normal = hf.normal_at(w.x, w.z);
                    // Depth along the normal of the local tangent plane.
                    contacts.push((r, normal, d * normal.y));
                }
            }
            let mut force = params.gravity_m_s2 * m;
            let mut torque = Vec3::ZERO;
            if !contacts.is_empty() {
                touched = true;
                let share = m / contacts.len() as f32;
                let k = share * w0 * w0;
                let c = 2.0 * params.damping_ratio * share * w0;
                let c_t = 4.0 * c;
                for &(r, normal, depth) in &contacts {
                    let vp = v + omega.cross(r);
                    let vn = vp.dot(normal);
                    let fn_ = (k * depth - c * vn).max(0.0);
                    let vt = vp - vn * normal;
                    let speed_t = vt.length();
                    let mut f = normal * fn_;
                    if speed_t > 1e-9 {
                        let ft = (params.friction * fn_).min(c_t * speed_t);
                        f -= vt * (ft / speed_t);
                    }
                    force += f;
                    torque += r.cross(f);
                }
            }
            self.in_contact = !contacts.is_empty();
            self.momentum += force * h;
            self.angular_momentum += torque * h;
            self.position += self.momentum / m * h;
            let omega = inv_i_world * self.angular_momentum;
            let dq = Quat::from_xyzw(omega.x, omega.y, omega.z, 0.0) * self.orientation;
            self.orientation = Quat::from_xyzw(
                self.orientation.x + 0.5 * h * dq.x,
                self.orientation.y + 0.5 * h * dq.y,
                self.orientation.z + 0.5 * h * dq.z,
                self.orientation.w + 0.5 * h * dq.w,
            )
            .normalize();
        }
        // Rest: in contact and slow (the farthest point's speed by rotation included).
        let speed = (self.momentum / m).length();
        let spin = self.angular_velocity(shape).length() * shape.radius_m;
        if touched && speed < params.rest_speed_m_s && spin < params.rest_speed_m_s {
            self.rest_timer_s += dt;
            if self.rest_timer_s >= params.rest_time_s {
                self.at_rest = true;
                self.momentum = Vec3::ZERO;
                self.angular_momentum = Vec3::ZERO;
            }
        } else {
            self.rest_timer_s = 0.0;
        }
        touched
    }
}

/// A predicted contact of a body with the terrain.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PredictedContact {
    /// Seconds from now.
    pub in_s: f32,
    /// World point of the contact (the body's lowest point then), metres.
    pub point_m: Vec3,
    /// The body's centre of mass then, metres (a patch is centred under it).
    pub center_m: Vec3,
}

/// The first contact of the body's lowest point with the heightfield along its ballistic path
/// (current velocity, gravity, orientation held) within `lookahead_s`, checked every
/// `step_s`; `None` if it stays clear.
pub fn predict_contact(
    body: &RigidBody,
    shape: &RigidShape,
    hf: &Heightfield,
    gravity_m_s2: Vec3,
    lookahead_s: f32,
    step_s: f32,
) -> Option<PredictedContact> {
    let low = body.lowest_point(shape) - body.position;
    let v = body.velocity(shape);
    let steps = (lookahead_s / step_s.max(1e-3)).ceil().max(0.0) as u32;
    for i in 0..=steps {
        let t = (i as f32 * step_s).min(lookahead_s);
        let c = body.position + v * t + 0.5 * gravity_m_s2 * t * t;
        let p = c + low;
        if p.y <= hf.sample_bilinear(p.x, p.z) {
            return Some(PredictedContact {
                in_s: t,
                point_m: p,
                center_m: c,
            });
        }
    }
    None
}

/// Where a body on the heightfield goes: its centre of mass at the end of each frame of
/// `frame_s` (stepped as [`RigidBody::step`] does, on a copy) for up to `horizon_s`, and
/// whether it came to rest within that time (its resting centre is then the last point).
#[derive(Debug, Clone, PartialEq)]
pub struct PredictedPath {
    /// Centre of mass now and at the end of each frame stepped, metres.
    pub points_m: Vec<Vec3>,
    /// Whether it came to rest (at the last point).
    pub stops: bool,
}

/// Steps a copy of `body` on `hf` frame by frame until it rests or `horizon_s` has passed
/// (see [`PredictedPath`]). The body itself is not touched.
pub fn predict_path(
    body: &RigidBody,
    shape: &RigidShape,
    hf: &Heightfield,
    params: &RigidParams,
    horizon_s: f32,
    frame_s: f32,
) -> PredictedPath {
    let mut b = body.clone();
    let mut points_m = vec![b.position];
    let frames = if frame_s > 0.0 && horizon_s > 0.0 {
        (horizon_s / frame_s).ceil() as usize
    } else {
        0
    };
    for _ in 0..frames {
        if b.at_rest {
            break;
        }
        b.step(shape, hf, params, frame_s);
        if !b.position.is_finite() {
            break;
        }
        points_m.push(b.position);
    }
    PredictedPath {
        points_m,
        stops: b.at_rest,
    }
}
