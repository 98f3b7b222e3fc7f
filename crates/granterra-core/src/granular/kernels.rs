//! The per-substep stages after the grid: `contact_forces`, `body_reduce`, `integrate`,
//! `particle_update`, and the per-frame `rest_detect`.
//!
//! Each stage reads and writes plain slices, gather-style: a particle sums its own contacts in
//! the fixed order of the sorted grid, a body sums its own particles in index order, so results
//! are bit-identical whatever the number of threads. These are the CPU twins of the GPU
//! backend's WGSL stages of the same names.

use glam::{Mat3, Quat, Vec3, Vec3A, Vec4};
use rayon::prelude::*;

use super::boundary::{Bedrock, Container, Walls};
use super::grid::GridParams;
use super::material::ContactParams;
use super::neighbors::NeighbourList;
use super::state::{
    ContactHistory, GRANULE_PARTICLES, HISTORY_SLOTS, HistoryMut, NO_PARTNER, PARTNER_BEDROCK,
    PARTNER_CONTAINER, PARTNER_WALL0, State,
};

/// Particles per parallel work item.
pub const PARTICLE_CHUNK: usize = 1024;
/// Most touching neighbours gathered per particle before the slow path takes over.
pub const MAX_HITS: usize = 24;
/// Bodies per parallel work item.
pub const BODY_CHUNK: usize = 512;

/// Counters of one contact pass (integers, so their sums are deterministic).
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct ContactCounts {
    /// Contacts seen from each side (a particle pair counts twice, a boundary contact once).
    pub contacts: u64,
    /// Contacts that found no free history slot and acted without stored displacement.
    pub history_overflow: u64,
}

impl std::ops::Add for ContactCounts {
    type Output = Self;
    fn add(self, o: Self) -> Self {
        Self {
            contacts: self.contacts + o.contacts,
            history_overflow: self.history_overflow + o.history_overflow,
        }
    }
}

/// Padding entries at the end of the sorted position arrays (for 4-wide loads).
pub const SORTED_PAD: usize = 4;

/// Sorted positions as four plain arrays (x, y, z, body id as `f32`).
#[derive(Debug, Clone, Copy)]
pub struct SortedSoa<'a> {
    /// x of each sorted particle.
    pub x: &'a [f32],
    /// y of each sorted particle.
    pub y: &'a [f32],
    /// z of each sorted particle.
    pub z: &'a [f32],
    /// Body id of each sorted particle (exact `f32`).
    pub b: &'a [f32],
}

/// Inputs of [`contact_forces`] shared by all particles.
#[derive(Debug, Clone, Copy)]
pub struct ContactInputs<'a> {
    /// Contact constants.
    pub params: &'a ContactParams,
    /// Grid geometry.
    pub grid: &'a GridParams,
    /// Start of each cell in the sorted list (cells + 1 entries).
    pub cell_start: &'a [u32],
    /// Positions in cell order, x, y, z and body id (as exact `f32`) in four arrays, each
    /// padded with [`SORTED_PAD`] far-away entries at the end.
    pub sorted: SortedSoa<'a>,
    /// Velocities in cell order.
    pub sorted_vel: &'a [Vec4],
    /// Particle index of each sorted entry.
    pub sorted_index: &'a [u32],
    /// Positions in particle order (`w` = body id).
    pub positions: &'a [Vec4],
    /// Velocities in particle order.
    pub velocities: &'a [Vec4],
    /// Cell of each particle.
    pub particle_cell: &'a [u32],
    /// Angular velocity of each body (world).
    pub body_omega: &'a [Vec3],
    /// Inverse mass of each body (0 for frozen bodies): the contacts' effective masses.
    pub body_inv_mass: &'a [f32],
    /// Bedrock surface.
    pub bedrock: &'a Bedrock,
    /// Optional walls.
    pub walls: Option<&'a Walls>,
}

/// The exponent of the effective mass in the normal damping, `k_d m_eff^(2/5)`: with it, a
/// Hertzian contact with damping `k_d xi^(1/2) xi_dot` has the same restitution at every
/// effective mass (the ratio of damping to spring over a collision of speed `v` is
/// `k_d v^(1/5) / (k_r^(3/5) m_eff^(2/5))`).
pub const DAMPING_MASS_EXPONENT: f32 = 0.4;

/// Effective mass (sim units) of a contact between bodies of inverse masses `inv_i` and
/// `inv_j` (0 for a boundary or a frozen body), `1 / (inv_i + inv_j)`; 1 when both are
/// fixed (their force moves nothing).
#[inline(always)]
pub fn effective_mass(inv_i: f32, inv_j: f32) -> f32 {
    let inv = inv_i + inv_j;
    if inv > 0.0 { 1.0 / inv } else { 1.0 }
}

/// The normal damping coefficient of a contact of effective mass `m_eff`:
/// `k_d m_eff^(2/5)` ([`DAMPING_MASS_EXPONENT`]).
#[inline(always)]
pub fn contact_damping(k_d: f32, m_eff: f32) -> f32 {
    k_d * m_eff.powf(DAMPING_MASS_EXPONENT)
}

/// `u` turned into the tangent plane of normal `n` with its length kept (as LAMMPS rotates a
/// contact's stored shear displacement), so a contact that rotates does not creep.
#[inline(always)]
fn into_tangent_plane(u: Vec3A, n: Vec3A) -> Vec3A {
    let len2 = u.length_squared();
    let t = u - u.dot(n) * n;
    let t_len2 = t.length_squared();
    if t_len2 > 0.0 {
        t * (len2 / t_len2).sqrt()
    } else {
        t
    }
}

/// Force on particle 1 of one contact, Bell et al.: normal `N` from 1 to 2, overlap `xi`,
/// relative contact velocity `v = v1 - v2`, normal damping `k_d` ([`contact_damping`] at the
/// contact's effective mass), friction coefficient `mu` (`p.mu`, or `p.mu_bed` against the
/// bedrock). Returns the force and, for the spring model, the new tangential displacement
/// (written into `disp`).
#[inline(always)]
fn contact_force(
    p: &ContactParams,
    k_d: f32,
    mu: f32,
    n: Vec3A,
    xi: f32,
    v: Vec3A,
    disp: &mut Vec3A,
    spring: bool,
) -> Vec3A {
    let sq = xi.sqrt();
    let xi_dot = v.dot(n);
    let fn_ = (-(k_d * sq * xi_dot + p.k_r * xi * sq)).min(0.0);
    let vt = v - xi_dot * n;
    let cap = mu * -fn_;
    let ft = if spring {
        // The stored displacement turned into the current tangent plane, accumulated, spring
        // plus dashpot, Coulomb cap (the spring then carries the capped force).
        let mut u = into_tangent_plane(*disp, n);
        u += vt * p.dt;
        let ks = p.k_s * sq;
        let mut ft = -ks * u - p.k_t * vt;
        let f2 = ft.length_squared();
        if f2 > cap * cap {
            ft *= cap / f2.sqrt();
            u = -ft / ks;
        }
        *disp = u;
        ft
    } else {
        let vt_len = vt.length();
        if vt_len > 1e-12 {
            -(cap.min(p.k_t * vt_len) / vt_len) * vt
        } else {
            Vec3A::ZERO
        }
    };
    fn_ * n + ft
}

/// Rolling torque on particle 1 of one contact (spring shear model, `mu_roll > 0`, the
/// contact's coefficient: `p.mu_roll`, or `p.mu_roll_bed` against the bedrock), after Ai et
/// al. 2011 (model C, elastic-plastic spring-dashpot): the rolling part of the relative
/// rotation, `w_roll = w_rel - (w_rel . n) n` (twist excluded), is accumulated into the angle
/// `th`, kept in the tangent plane; the torque is
/// `M = -k_s xi^(1/2) R*^2 th - k_roll w_roll`, capped at `mu_roll R* |f_n|`, with the rolling
/// radius `R* = r1 r2 / (r1 + r2)` (`r / 2` between two particles, `r` against a boundary).
/// When capped, the stored angle is reset so that the spring alone carries the cap. Returns the
/// torque and writes the new angle into `th`.
#[inline(always)]
fn rolling_torque(
    p: &ContactParams,
    mu_roll: f32,
    r_roll: f32,
    xi: f32,
    fn_mag: f32,
    n: Vec3A,
    w_rel: Vec3A,
    th: &mut Vec3A,
) -> Vec3A {
    let w_roll = w_rel - w_rel.dot(n) * n;
    let mut a = into_tangent_plane(*th, n) + w_roll * p.dt;
    let kr = p.k_s * xi.sqrt() * r_roll * r_roll;
    let mut m = -kr * a - p.k_roll * w_roll;
    let cap = mu_roll * r_roll * fn_mag;
    let m2 = m.length_squared();
    if m2 > cap * cap {
        m *= cap / m2.sqrt();
        a = -m / kr;
    }
    *th = a;
    m
}

/// Finds `partner` in a particle's old history: its shear displacement and rolling angle.
#[inline(always)]
fn history_find(h: &HistoryMut<'_>, partner: u32) -> (Vec3A, Vec3A) {
    for (k, &q) in h.partner.iter().enumerate() {
        if q == partner {
            return (Vec3A::from(h.shear[k]), Vec3A::from(h.roll[k]));
        }
        if q == NO_PARTNER {
            break;
        }
    }
    (Vec3A::ZERO, Vec3A::ZERO)
}

/// Contact forces: every particle sums the forces (`force`, `w` = contact count) and the torque
/// about its centre (`torque`) of its contacts with particles of other bodies in the 27 cells
/// around it, then with the bedrock and walls. Updates its own history slots (spring model).
pub fn contact_forces(
    inp: &ContactInputs<'_>,
    force: &mut [Vec4],
    torque: &mut [Vec4],
    history: &mut ContactHistory,
) -> ContactCounts {
    force
        .par_chunks_mut(PARTICLE_CHUNK)
        .zip(torque.par_chunks_mut(PARTICLE_CHUNK))
        .zip(history.par_chunks_mut(PARTICLE_CHUNK))
        .enumerate()
        .map(|(chunk, ((f, t), mut h))| {
            let base = chunk * PARTICLE_CHUNK;
            let mut counts = ContactCounts::default();
            for k in 0..f.len() {
                let (fo, to, c) = particle_contacts(inp, base + k, &mut h.particle(k));
                f[k] = fo;
                t[k] = to;
                counts = counts + c;
            }
            counts
        })
        .reduce(ContactCounts::default, |a, b| a + b)
}

/// The contacts of one particle `i` (see [`contact_forces`]).
#[inline]
pub fn particle_contacts(
    inp: &ContactInputs<'_>,
    i: usize,
    h: &mut HistoryMut<'_>,
) -> (Vec4, Vec4, ContactCounts) {
    let law = LawInputs {
        params: inp.params,
        positions: inp.positions,
        velocities: inp.velocities,
        body_omega: inp.body_omega,
        body_inv_mass: inp.body_inv_mass,
        bedrock: inp.bedrock,
        walls: inp.walls,
        container: None,
    };
    particle_contacts_from(&law, &GridCandidates(inp), i, h)
}

/// What the contact law of one particle reads besides its candidates: shared by the grid
/// search of [`contact_forces`] and the neighbour lists of [`contact_forces_listed`].
#[derive(Debug, Clone, Copy)]
pub struct LawInputs<'a> {
    /// Contact constants.
    pub params: &'a ContactParams,
    /// Positions in particle order (`w` = body id).
    pub positions: &'a [Vec4],
    /// Velocities in particle order.
    pub velocities: &'a [Vec4],
    /// Angular velocity of each body (world).
    pub body_omega: &'a [Vec3],
    /// Inverse mass of each body (0 for frozen bodies).
    pub body_inv_mass: &'a [f32],
    /// Bedrock surface.
    pub bedrock: &'a Bedrock,
    /// Optional walls.
    pub walls: Option<&'a Walls>,
    /// Optional laboratory container (the CPU stepper's alone).
    pub container: Option<&'a Container>,
}

/// A source of contact candidates for one particle: calls `hit(position, velocity, body,
/// partner id)` for every particle of another body closer than a diameter, in a fixed order.
trait Candidates {
    fn visit(
        &self,
        i: usize,
        pi: Vec3A,
        bi: f32,
        d: f32,
        hit: impl FnMut(Vec3A, Vec3A, usize, u32),
    );
}

/// The 27 grid cells around the particle, scanned in sorted order.
struct GridCandidates<'i, 'a>(&'i ContactInputs<'a>);

impl Candidates for GridCandidates<'_, '_> {
    #[inline(always)]
    fn visit(
        &self,
        i: usize,
        pi: Vec3A,
        bi: f32,
        d: f32,
        mut hit: impl FnMut(Vec3A, Vec3A, usize, u32),
    ) {
        let inp = self.0;
        let g = inp.grid;
        let c = inp.particle_cell[i];
        let nx = g.dims[0];
        let ny = g.dims[1];
        let nz = g.dims[2];
        let cx = c % nx;
        let cy = (c / nx) % ny;
        let cz = c / (nx * ny);
        let x0 = cx.saturating_sub(1);
        let x1 = (cx + 1).min(nx - 1);
        // The 9 contiguous ranges (3 cells along x each) of the 27-cell neighbourhood.
        let mut ranges = [(0usize, 0usize); 9];
        let mut nr = 0;
        for z in cz.saturating_sub(1)..=(cz + 1).min(nz - 1) {
            for y in cy.saturating_sub(1)..=(cy + 1).min(ny - 1) {
                let row = (z * ny + y) * nx;
                ranges[nr] = (
                    inp.cell_start[(row + x0) as usize] as usize,
                    inp.cell_start[(row + x1 + 1) as usize] as usize,
                );
                nr += 1;
            }
        }
        let so = inp.sorted;
        // Four candidates at a time: lanes closer than a diameter and of another body become
        // hits (in sorted order), then the contact law runs on the few hits.
        let mut hits = [0u32; MAX_HITS];
        let mut nh = 0usize;
        let d2 = Vec4::splat(d * d);
        let (px, py, pz, pb) = (
            Vec4::splat(pi.x),
            Vec4::splat(pi.y),
            Vec4::splat(pi.z),
            Vec4::splat(bi),
        );
        for &(start, end) in &ranges[..nr] {
            let mut k = start;
            while k < end {
                let dx = Vec4::from_slice(&so.x[k..k + 4]) - px;
                let dy = Vec4::from_slice(&so.y[k..k + 4]) - py;
                let dz = Vec4::from_slice(&so.z[k..k + 4]) - pz;
                let dd = dx * dx + dy * dy + dz * dz;
                let other = Vec4::from_slice(&so.b[k..k + 4]).cmpne(pb).bitmask();
                let left = end - k;
                let valid = if left >= 4 { 0xF } else { (1u32 << left) - 1 };
                let mut m = dd.cmplt(d2).bitmask() & other & valid;
                while m != 0 {
                    let lane = m.trailing_zeros() as usize;
                    if nh < MAX_HITS {
                        hits[nh] = (k + lane) as u32;
                    }
                    nh += 1;
                    m &= m - 1;
                }
                k += 4;
            }
        }
        let mut handle = |k: usize| {
            hit(
                Vec3A::new(so.x[k], so.y[k], so.z[k]),
                Vec3A::from(inp.sorted_vel[k].truncate()),
                so.b[k] as usize,
                inp.sorted_index[k],
            );
        };
        for &k in &hits[..nh.min(MAX_HITS)] {
            handle(k as usize);
        }
        if nh > MAX_HITS {
            // More touching neighbours than MAX_HITS (only possible with deep overlaps): scan
            // again in the same order and handle the ones beyond the first MAX_HITS, so that
            // nothing is dropped.
            let mut seen = 0usize;
            for &(start, end) in &ranges[..nr] {
                for k in start..end {
                    let dv = Vec3A::new(so.x[k], so.y[k], so.z[k]) - pi;
                    if dv.length_squared() < d * d && so.b[k] != bi {
                        seen += 1;
                        if seen > MAX_HITS {
                            handle(k);
                        }
                    }
                }
            }
        }
    }
}

/// Hits of one particle gathered before sorting; more take the slow path (selection).
const LIST_HITS: usize = 32;

/// A particle's Verlet neighbour list (particles of other bodies within a diameter plus the
/// skin when the list was built). The hits are visited in the order of the fine grid's sorted
/// list now (by current cell, then particle id), the order the grid search of
/// [`contact_forces`] visits them, so both sum the same contacts in the same order and give
/// bit-identical results.
struct ListCandidates<'a> {
    list: &'a [u32],
    positions: &'a [Vec4],
    velocities: &'a [Vec4],
    /// Current fine-grid cell of every particle.
    cell: &'a [u32],
}

impl ListCandidates<'_> {
    #[inline(always)]
    fn touching(&self, pi: Vec3A, d2: f32, j: u32) -> bool {
        let pj4 = self.positions[j as usize];
        // The same expression as the grid search's 4-wide test, so both find the same hits.
        let dx = pj4.x - pi.x;
        let dy = pj4.y - pi.y;
        let dz = pj4.z - pi.z;
        dx * dx + dy * dy + dz * dz < d2
    }
}

impl Candidates for ListCandidates<'_> {
    #[inline(always)]
    fn visit(
        &self,
        _i: usize,
        pi: Vec3A,
        _bi: f32,
        d: f32,
        mut hit: impl FnMut(Vec3A, Vec3A, usize, u32),
    ) {
        let d2 = d * d;
        let key = |j: u32| ((self.cell[j as usize] as u64) << 32) | j as u64;
        let mut call = |k: u64| {
            let j = k as u32 as usize;
            let pj4 = self.positions[j];
            hit(
                Vec3A::from(pj4.truncate()),
                Vec3A::from(self.velocities[j].truncate()),
                pj4.w as usize,
                j as u32,
            );
        };
        let mut hits = [0u64; LIST_HITS];
        let mut nh = 0usize;
        for &j in self.list {
            if self.touching(pi, d2, j) {
                if nh < LIST_HITS {
                    // Insertion into the sorted prefix (a few hits per particle).
                    let k = key(j);
                    let mut s = nh;
                    while s > 0 && hits[s - 1] > k {
                        hits[s] = hits[s - 1];
                        s -= 1;
                    }
                    hits[s] = k;
                }
                nh += 1;
            }
        }
        if nh <= LIST_HITS {
            for &k in &hits[..nh] {
                call(k);
            }
        } else {
            // Deep overlaps only: visit in key order by repeated selection of the next key.
            let mut last: Option<u64> = None;
            for _ in 0..nh {
                let mut next = u64::MAX;
                for &j in self.list {
                    let k = key(j);
                    if k < next && last.is_none_or(|l| k > l) && self.touching(pi, d2, j) {
                        next = k;
                    }
                }
                call(next);
                last = Some(next);
            }
        }
    }
}

/// The contact law of one particle over the candidates of `cands`, then the bedrock and the
/// walls; returns its force (`w` = contact count), torque and counters, and rewrites its
/// history slots (spring model).
#[inline(always)]
fn particle_contacts_from(
    law: &LawInputs<'_>,
    cands: &impl Candidates,
    i: usize,
    h: &mut HistoryMut<'_>,
) -> (Vec4, Vec4, ContactCounts) {
    let p = law.params;
    let spring = p.spring != 0;
    let r = p.radius;
    let d = 2.0 * r;
    let pi4 = law.positions[i];
    let pi = Vec3A::from(pi4.truncate());
    let bi = pi4.w;
    let vi = Vec3A::from(law.velocities[i].truncate());
    let wi = Vec3A::from(law.body_omega[bi as usize]);
    let inv_i = law.body_inv_mass[bi as usize];

    let mut new_p = [NO_PARTNER; HISTORY_SLOTS];
    let mut new_s = [Vec3::ZERO; HISTORY_SLOTS];
    let mut new_r = [Vec3::ZERO; HISTORY_SLOTS];
    let mut n_new = 0usize;
    let mut counts = ContactCounts::default();
    let mut f = Vec3A::ZERO;
    let mut t = Vec3A::ZERO;

    // One contact: normal from i to the partner, overlap, relative contact velocity, the
    // partner's inverse mass (0 for a boundary), and the contact's friction and rolling
    // coefficients and rolling radius (the bedrock has its own coefficients).
    let mut apply = |n: Vec3A,
                     xi: f32,
                     v: Vec3A,
                     w_rel: Vec3A,
                     partner: u32,
                     inv_j: f32,
                     (mu, mu_roll, r_roll): (f32, f32, f32),
                     counts: &mut ContactCounts| {
        let (mut disp, mut th) = if spring {
            history_find(h, partner)
        } else {
            (Vec3A::ZERO, Vec3A::ZERO)
        };
        let k_d = contact_damping(p.k_d, effective_mass(inv_i, inv_j));
        let fc = contact_force(p, k_d, mu, n, xi, v, &mut disp, spring);
        counts.contacts += 1;
        f += fc;
        t += ((r - 0.5 * xi) * n).cross(fc);
        if mu_roll > 0.0 {
            let fn_mag = fc.dot(n).abs();
            if spring {
                t += rolling_torque(p, mu_roll, r_roll, xi, fn_mag, n, w_rel, &mut th);
            } else {
                // Rolling resistance against the rolling part of the relative rotation,
                // capped like Bell's shear.
                let w_roll = w_rel - w_rel.dot(n) * n;
                let wl = w_roll.length();
                if wl > 1e-12 {
                    t -= ((mu_roll * r_roll * fn_mag).min(p.k_roll * wl) / wl) * w_roll;
                }
            }
        }
        if spring {
            if n_new < HISTORY_SLOTS {
                new_p[n_new] = partner;
                new_s[n_new] = Vec3::from(disp);
                new_r[n_new] = Vec3::from(th);
                n_new += 1;
            } else {
                counts.history_overflow += 1;
            }
        }
    };

    let grains = (p.mu, p.mu_roll, 0.5 * r);
    cands.visit(i, pi, bi, d, |pj, vj, bj, partner| {
        let dv = pj - pi;
        let dist = dv.length();
        let n = if dist > 1e-6 { dv / dist } else { Vec3A::Y };
        let xi = d - dist;
        let wj = Vec3A::from(law.body_omega[bj]);
        let v = vi - vj + (wi + wj).cross(r * n);
        let inv_j = law.body_inv_mass[bj];
        apply(n, xi, v, wi - wj, partner, inv_j, grains, &mut counts);
    });

    // Bedrock: contact with the tangent plane below the particle, with the bedrock's friction
    // and rolling resistance.
    if let Some((hb, hx, hz)) = law.bedrock.sample(pi.x, pi.z) {
        let up = Vec3A::new(-hx, 1.0, -hz).normalize();
        let dist = (pi.y - hb) * up.y;
        let xi = r - dist;
        if xi > 0.0 {
            let n = -up;
            let v = vi + wi.cross(r * n);
            let coeffs = (p.mu_bed, p.mu_roll_bed, r);
            apply(n, xi, v, wi, PARTNER_BEDROCK, 0.0, coeffs, &mut counts);
        }
    }
    if let Some(w) = law.walls {
        let planes = [
            (pi.x - w.min[0], Vec3A::NEG_X),
            (w.max[0] - pi.x, Vec3A::X),
            (pi.z - w.min[1], Vec3A::NEG_Z),
            (w.max[1] - pi.z, Vec3A::Z),
        ];
        let coeffs = (p.mu_wall, p.mu_roll, r);
        for (k, (dist, n)) in planes.into_iter().enumerate() {
            let xi = r - dist;
            if xi > 0.0 {
                let v = vi + wi.cross(r * n);
                let id = PARTNER_WALL0 - k as u32;
                apply(n, xi, v, wi, id, 0.0, coeffs, &mut counts);
            }
        }
    }
    if let Some(c) = law.container
        && let Some((xi, n)) = c.contact(pi.into(), r)
    {
        let n = Vec3A::from(n);
        let v = vi - Vec3A::new(0.0, c.lift_speed, 0.0) + wi.cross(r * n);
        let coeffs = (c.friction, p.mu_roll, r);
        apply(n, xi, v, wi, PARTNER_CONTAINER, 0.0, coeffs, &mut counts);
    }
    if spring {
        h.partner.copy_from_slice(&new_p);
        h.shear[..n_new].copy_from_slice(&new_s[..n_new]);
        h.roll[..n_new].copy_from_slice(&new_r[..n_new]);
    }
    (
        Vec3::from(f).extend(counts.contacts as f32),
        Vec3::from(t).extend(0.0),
        counts,
    )
}

/// [`contact_forces`] with the candidates of each particle taken from its Verlet neighbour
/// list (`lists`, see [`super::neighbors::NeighbourList`]) instead of a grid search: the same
/// contact law and history, each particle summing its own contacts in the grid search's order
/// (current fine cell, then particle id, from [`NeighbourList::cells`]), so results are
/// bit-identical to [`contact_forces`] and whatever the number of threads. The lists must be
/// up to date ([`NeighbourList::update`] on these positions).
pub fn contact_forces_listed(
    law: &LawInputs<'_>,
    lists: &NeighbourList,
    force: &mut [Vec4],
    torque: &mut [Vec4],
    history: &mut ContactHistory,
) -> ContactCounts {
    let chunk = lists.chunk();
    force
        .par_chunks_mut(chunk)
        .zip(torque.par_chunks_mut(chunk))
        .zip(history.par_chunks_mut(chunk))
        .enumerate()
        .map(|(c, ((f, t), mut h))| {
            let base = c * chunk;
            let mut counts = ContactCounts::default();
            for k in 0..f.len() {
                let cands = ListCandidates {
                    list: lists.neighbours(base + k),
                    positions: law.positions,
                    velocities: law.velocities,
                    cell: lists.cells(),
                };
                let (fo, to, cc) =
                    particle_contacts_from(law, &cands, base + k, &mut h.particle(k));
                f[k] = fo;
                t[k] = to;
                counts = counts + cc;
            }
            counts
        })
        .reduce(ContactCounts::default, |a, b| a + b)
}

/// Body reduce: each body sums the forces and torques of its own particles in index order,
/// plus gravity `gravity * mass`. Outputs the total force and torque about the centre of mass.
pub fn body_reduce(
    first_particle: &[u32],
    particle_count: &[u32],
    body_pos: &[Vec3],
    mass: &[f32],
    gravity: Vec3,
    particle_pos: &[Vec4],
    particle_force: &[Vec4],
    particle_torque: &[Vec4],
    body_force: &mut [Vec3],
    body_torque: &mut [Vec3],
) {
    body_force
        .par_chunks_mut(BODY_CHUNK)
        .zip(body_torque.par_chunks_mut(BODY_CHUNK))
        .enumerate()
        .for_each(|(chunk, (bf, bt))| {
            let base = chunk * BODY_CHUNK;
            for k in 0..bf.len() {
                let b = base + k;
                let first = first_particle[b] as usize;
                let n = particle_count[b] as usize;
                let (f, t) = body_wrench(
                    body_pos[b],
                    &particle_pos[first..first + n],
                    &particle_force[first..first + n],
                    &particle_torque[first..first + n],
                );
                bf[k] = f + gravity * mass[b];
                bt[k] = t;
            }
        });
}

/// Force and torque about `centre` of one body's particles, summed in index order (the sum
/// [`body_reduce`] and [`body_reduce_integrate`] share; gravity not included).
#[inline(always)]
fn body_wrench(centre: Vec3, pos: &[Vec4], force: &[Vec4], torque: &[Vec4]) -> (Vec3, Vec3) {
    let x = Vec3A::from(centre);
    let mut f = Vec3A::ZERO;
    let mut t = Vec3A::ZERO;
    for ((p, fp), tp) in pos.iter().zip(force).zip(torque) {
        let fp = Vec3A::from(fp.truncate());
        let arm = Vec3A::from(p.truncate()) - x;
        f += fp;
        t += arm.cross(fp) + Vec3A::from(tp.truncate());
    }
    (Vec3::from(f), Vec3::from(t))
}

/// The bodies' mutable state arrays, as [`advance_free_bodies`] walks them.
struct BodyArrays<'a> {
    position: &'a mut [Vec3],
    orientation: &'a mut [Quat],
    momentum: &'a mut [Vec3],
    angular_momentum: &'a mut [Vec3],
    velocity: &'a mut [Vec3],
    omega: &'a mut [Vec3],
}

/// Advances every free body (`inv_mass != 0`) by `dt` under the force and torque that
/// `wrench(body, position)` gives it, in parallel chunks of [`BODY_CHUNK`] bodies; the driver
/// [`integrate`] and [`body_reduce_integrate`] share. Returns the first body whose state is
/// not finite, if any.
fn advance_free_bodies(
    dt: f32,
    inv_mass: &[f32],
    inv_inertia: &[Mat3],
    drag: Option<GranuleDrag<'_>>,
    s: BodyArrays<'_>,
    wrench: impl Fn(usize, Vec3) -> (Vec3, Vec3) + Sync,
) -> Option<u32> {
    s.position
        .par_chunks_mut(BODY_CHUNK)
        .zip(s.orientation.par_chunks_mut(BODY_CHUNK))
        .zip(s.momentum.par_chunks_mut(BODY_CHUNK))
        .zip(s.angular_momentum.par_chunks_mut(BODY_CHUNK))
        .zip(s.velocity.par_chunks_mut(BODY_CHUNK))
        .zip(s.omega.par_chunks_mut(BODY_CHUNK))
        .enumerate()
        .map(|(chunk, (((((x, q), pm), l), v), w))| {
            let base = chunk * BODY_CHUNK;
            let mut bad = None;
            for k in 0..x.len() {
                let b = base + k;
                let im = inv_mass[b];
                if im == 0.0 {
                    continue;
                }
                let (force, torque) = wrench(b, x[k]);
                let body = BodyMut {
                    x: &mut x[k],
                    q: &mut q[k],
                    pm: &mut pm[k],
                    l: &mut l[k],
                    v: &mut v[k],
                    w: &mut w[k],
                };
                let factor = match drag {
                    Some(d) if d.particle_count[b] as usize <= GRANULE_PARTICLES => d.factor,
                    _ => 1.0,
                };
                let finite = advance_body(dt, force, torque, factor, im, inv_inertia[b], body);
                if bad.is_none() && !finite {
                    bad = Some(b as u32);
                }
            }
            bad
        })
        .reduce(|| None, |a, b| a.or(b))
}

/// The settling drag of one substep (see [`super::material::SettlingDrag`]): the factor on
/// the momenta of the bodies of at most [`GRANULE_PARTICLES`] particles (granules; objects are
/// exempt), as both backends apply it.
#[derive(Debug, Clone, Copy)]
pub struct GranuleDrag<'a> {
    /// Factor on momentum and angular momentum, `exp(-rate dt)` (below 1).
    pub factor: f32,
    /// Particles of each body (which bodies are granules).
    pub particle_count: &'a [u32],
}

/// One body's mutable state, as [`advance_body`] updates it.
struct BodyMut<'a> {
    x: &'a mut Vec3,
    q: &'a mut Quat,
    pm: &'a mut Vec3,
    l: &'a mut Vec3,
    v: &'a mut Vec3,
    w: &'a mut Vec3,
}

/// Advances one free body by `dt` (semi-implicit Euler, orientation normalised) under `force`
/// and `torque`; the one integration step [`integrate`] and [`body_reduce_integrate`] share.
/// A `drag` factor below 1 (the settling drag) multiplies the new momenta before they move
/// the body; 1 leaves the step exactly as without it. Returns whether the new state is finite.
#[inline(always)]
fn advance_body(
    dt: f32,
    force: Vec3,
    torque: Vec3,
    drag: f32,
    im: f32,
    inv_inertia: Mat3,
    b: BodyMut<'_>,
) -> bool {
    *b.pm += force * dt;
    *b.l += torque * dt;
    if drag != 1.0 {
        *b.pm *= drag;
        *b.l *= drag;
    }
    *b.v = *b.pm * im;
    *b.x += *b.v * dt;
    let rot = Mat3::from_quat(*b.q);
    let wk = rot * (inv_inertia * (rot.transpose() * *b.l));
    let dq = Quat::from_xyzw(wk.x, wk.y, wk.z, 0.0) * *b.q;
    let qn = Quat::from_xyzw(
        b.q.x + 0.5 * dt * dq.x,
        b.q.y + 0.5 * dt * dq.y,
        b.q.z + 0.5 * dt * dq.z,
        b.q.w + 0.5 * dt * dq.w,
    )
    .normalize();
    *b.q = qn;
    let rot = Mat3::from_quat(qn);
    *b.w = rot * (inv_inertia * (rot.transpose() * *b.l));
    b.x.is_finite() && b.pm.is_finite() && b.l.is_finite() && qn.is_finite()
}

/// Integrate (semi-implicit Euler): momenta from forces, then positions and orientations
/// (normalised) from the new velocities; frozen bodies (`inv_mass == 0`) do not move.
/// Updates the derived velocity and angular velocity. Returns the first body whose state is
/// not finite, if any.
pub fn integrate(
    dt: f32,
    body_force: &[Vec3],
    body_torque: &[Vec3],
    inv_mass: &[f32],
    inv_inertia: &[Mat3],
    position: &mut [Vec3],
    orientation: &mut [Quat],
    momentum: &mut [Vec3],
    angular_momentum: &mut [Vec3],
    velocity: &mut [Vec3],
    omega: &mut [Vec3],
) -> Option<u32> {
    integrate_damped(
        dt,
        None,
        body_force,
        body_torque,
        inv_mass,
        inv_inertia,
        position,
        orientation,
        momentum,
        angular_momentum,
        velocity,
        omega,
    )
}

/// [`integrate`] with the settling drag applied to the granules (the CPU twin of the GPU
/// stage's drag); `drag: None` is exactly [`integrate`].
pub fn integrate_damped(
    dt: f32,
    drag: Option<GranuleDrag<'_>>,
    body_force: &[Vec3],
    body_torque: &[Vec3],
    inv_mass: &[f32],
    inv_inertia: &[Mat3],
    position: &mut [Vec3],
    orientation: &mut [Quat],
    momentum: &mut [Vec3],
    angular_momentum: &mut [Vec3],
    velocity: &mut [Vec3],
    omega: &mut [Vec3],
) -> Option<u32> {
    let state = BodyArrays {
        position,
        orientation,
        momentum,
        angular_momentum,
        velocity,
        omega,
    };
    advance_free_bodies(dt, inv_mass, inv_inertia, drag, state, |b, _| {
        (body_force[b], body_torque[b])
    })
}

/// Body reduce and integrate fused into one pass over the bodies (the stepper's fast path):
/// each body sums its own particles in index order exactly as [`body_reduce`] does, then
/// advances exactly as [`integrate`] does, so the results are bit-identical to the two stages
/// run one after the other. Returns the first body whose state is not finite, if any.
pub fn body_reduce_integrate(
    dt: f32,
    gravity: Vec3,
    first_particle: &[u32],
    particle_count: &[u32],
    mass: &[f32],
    inv_mass: &[f32],
    inv_inertia: &[Mat3],
    particle_pos: &[Vec4],
    particle_force: &[Vec4],
    particle_torque: &[Vec4],
    position: &mut [Vec3],
    orientation: &mut [Quat],
    momentum: &mut [Vec3],
    angular_momentum: &mut [Vec3],
    velocity: &mut [Vec3],
    omega: &mut [Vec3],
) -> Option<u32> {
    body_reduce_integrate_damped(
        dt,
        None,
        gravity,
        first_particle,
        particle_count,
        mass,
        inv_mass,
        inv_inertia,
        particle_pos,
        particle_force,
        particle_torque,
        position,
        orientation,
        momentum,
        angular_momentum,
        velocity,
        omega,
    )
}

/// [`body_reduce_integrate`] with the settling drag applied to the granules; `drag: None` is
/// exactly [`body_reduce_integrate`].
pub fn body_reduce_integrate_damped(
    dt: f32,
    drag: Option<GranuleDrag<'_>>,
    gravity: Vec3,
    first_particle: &[u32],
    particle_count: &[u32],
    mass: &[f32],
    inv_mass: &[f32],
    inv_inertia: &[Mat3],
    particle_pos: &[Vec4],
    particle_force: &[Vec4],
    particle_torque: &[Vec4],
    position: &mut [Vec3],
    orientation: &mut [Quat],
    momentum: &mut [Vec3],
    angular_momentum: &mut [Vec3],
    velocity: &mut [Vec3],
    omega: &mut [Vec3],
) -> Option<u32> {
    let state = BodyArrays {
        position,
        orientation,
        momentum,
        angular_momentum,
        velocity,
        omega,
    };
    advance_free_bodies(dt, inv_mass, inv_inertia, drag, state, |b, x| {
        let first = first_particle[b] as usize;
        let n = particle_count[b] as usize;
        let (f, t) = body_wrench(
            x,
            &particle_pos[first..first + n],
            &particle_force[first..first + n],
            &particle_torque[first..first + n],
        );
        (f + gravity * mass[b], t)
    })
}

/// Particle update: world position and velocity of every particle from its body
/// (`x = X + R o`, `v = V + w x (R o)`); `w` of the position is the body id.
pub fn particle_update(
    particle_body: &[u32],
    offset: &[Vec3],
    body_pos: &[Vec3],
    orientation: &[Quat],
    velocity: &[Vec3],
    omega: &[Vec3],
    positions: &mut [Vec4],
    velocities: &mut [Vec4],
) {
    positions
        .par_chunks_mut(PARTICLE_CHUNK)
        .zip(velocities.par_chunks_mut(PARTICLE_CHUNK))
        .enumerate()
        .for_each(|(chunk, (xs, vs))| {
            let base = chunk * PARTICLE_CHUNK;
            for k in 0..xs.len() {
                let p = base + k;
                let b = particle_body[p] as usize;
                let r = orientation[b] * offset[p];
                xs[k] = (body_pos[b] + r).extend(b as f32);
                vs[k] = (velocity[b] + omega[b].cross(r)).extend(0.0);
            }
        });
}

/// [`particle_update`] of every particle of `state` from its bodies.
pub fn update_particles(state: &mut State) {
    let b = &state.bodies;
    let p = &mut state.particles;
    particle_update(
        &p.body,
        &p.offset,
        &b.position,
        &b.orientation,
        &b.velocity,
        &b.omega,
        &mut p.position,
        &mut p.velocity,
    );
}

/// Kinetic energy of the free bodies (translational and rotational, sim units), summed in
/// body order as [`rest_detect`] sums it.
pub fn kinetic_energy(b: &super::state::Bodies) -> f64 {
    let mut ke = 0.0f64;
    for i in 0..b.len() {
        if b.inv_mass[i] == 0.0 {
            continue;
        }
        ke += body_energy(b.mass[i], b.velocity[i], b.omega[i], b.angular_momentum[i]) as f64;
    }
    ke
}

/// A body's kinetic energy, translational and rotational: `m v^2 / 2 + w . L / 2`.
#[inline]
fn body_energy(mass: f32, velocity: Vec3, omega: Vec3, angular_momentum: Vec3) -> f32 {
    0.5 * mass * velocity.length_squared() + 0.5 * omega.dot(angular_momentum)
}

/// Rest detection (once per frame of `frame_dt` seconds): a body whose kinetic energy per mass
/// is under `0.5 rest_speed^2` accumulates rest time, any other body's timer restarts. Returns
/// the total kinetic energy and whether every moving body has rested for `rest_time_s`.
pub fn rest_detect(
    frame_dt: f32,
    rest_speed: f32,
    rest_time_s: f32,
    mass: &[f32],
    inv_mass: &[f32],
    velocity: &[Vec3],
    omega: &[Vec3],
    angular_momentum: &[Vec3],
    rest_time: &mut [f32],
) -> (f64, bool) {
    let limit = 0.5 * rest_speed * rest_speed;
    let mut ke = 0.0f64;
    let mut all = true;
    for b in 0..mass.len() {
        if inv_mass[b] == 0.0 {
            continue;
        }
        let e = body_energy(mass[b], velocity[b], omega[b], angular_momentum[b]);
        ke += e as f64;
        if e / mass[b] < limit {
            rest_time[b] += frame_dt;
        } else {
            rest_time[b] = 0.0;
        }
        if rest_time[b] < rest_time_s {
            all = false;
        }
    }
    (ke, all)
}
