//! The lease rules: the samples a patch's lease takes, how far apart two patches' squares
//! must lie for both to be leased, and the gap the world leaves when it places a patch next
//! to another. The manager refuses requests and the world places and holds back patches by
//! these same rules.
//!
//! A lease takes the samples inside a patch's square and `border_ring` more on every side
//! (the band the revert's border blend smooths), and two leases may not touch. Two squares
//! more than `2 border_ring + 1` cells apart therefore have leases that do not touch. Each
//! square grows by a margin of `lease_margin_m`, but at least `border_ring + 1` cells, and
//! two grown squares may not overlap: the gap between the sides of two patches is at least
//! twice that margin.

use crate::heightfield::{Heightfield, Rect};

use super::settings::LeaseSettings;

/// How much farther than the gap the world places a patch from another's square, metres, so
/// that rounding never brings the two within the gap.
pub const CLEARANCE_M: f32 = 1e-3;

/// A patch's square on the ground: centre (x, z) and side, metres.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Square {
    /// Centre (x, z), metres.
    pub center_m: [f32; 2],
    /// Side, metres.
    pub size_m: f32,
}

impl Square {
    /// The square of side `size_m` centred on `center_m`.
    pub fn new(center_m: [f32; 2], size_m: f32) -> Self {
        Self { center_m, size_m }
    }

    /// Whether the sides of `self` and `other` lie closer than `gap_m` along both axes (for a
    /// gap of 0: whether they overlap).
    pub fn closer_than(self, other: Square, gap_m: f32) -> bool {
        let reach = 0.5 * self.size_m + 0.5 * other.size_m + gap_m;
        (0..2).all(|k| (self.center_m[k] - other.center_m[k]).abs() < reach)
    }
}

impl LeaseSettings {
    /// The margin each square grows by, metres: `margin_m`, but at least `border_ring + 1`
    /// cells of a heightfield of cells `cell_m` (`None`: no heightfield seen yet, the margin
    /// alone).
    pub fn margin_on(&self, cell_m: Option<f32>) -> f32 {
        let reach = cell_m.map_or(0.0, |c| (self.border_ring as f32 + 1.0) * c);
        self.margin_m.max(reach)
    }

    /// The least gap between the sides of two squares whose patches may both be leased,
    /// metres: both grown by [`Self::margin_on`].
    pub fn gap_m(&self, cell_m: Option<f32>) -> f32 {
        2.0 * self.margin_on(cell_m)
    }

    /// The gap the world leaves between a patch it places and another's square, metres:
    /// [`Self::gap_m`] and [`CLEARANCE_M`].
    pub fn placement_gap_m(&self, cell_m: f32) -> f32 {
        self.gap_m(Some(cell_m)) + CLEARANCE_M
    }

    /// Whether two squares lie too close for both to be leased on a heightfield of cells
    /// `cell_m`: closer than [`Self::gap_m`] (the rule a request is refused by).
    pub fn squares_conflict(&self, a: Square, b: Square, cell_m: Option<f32>) -> bool {
        a.closer_than(b, self.gap_m(cell_m))
    }

    /// The samples the lease of a patch covering the samples `rect` of `hf` takes: `rect` and
    /// `border_ring` samples more on every side, within the heightfield.
    pub fn leased(&self, rect: Rect, hf: &Heightfield) -> Rect {
        rect.grown_within(self.border_ring, hf.width(), hf.depth())
    }
}

/// Whether two leases may not both be held: they share or touch a sample.
pub fn leases_touch(a: &Rect, b: &Rect) -> bool {
    a.touches(b)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn rules(margin_m: f32, border_ring: usize) -> LeaseSettings {
        LeaseSettings {
            margin_m,
            border_ring,
        }
    }

    #[test]
    fn the_margin_covers_the_border_ring_once_the_cells_are_known() {
        let r = rules(0.1, 2);
        assert_eq!(r.margin_on(None), 0.1);
        assert_eq!(r.margin_on(Some(0.5)), 1.5, "2 + 1 cells of 0.5 m");
        assert_eq!(rules(2.0, 2).margin_on(Some(0.5)), 2.0);
        assert_eq!(r.gap_m(Some(0.5)), 3.0);
    }

    #[test]
    fn squares_conflict_closer_than_the_gap() {
        let r = rules(1.0, 0);
        let a = Square::new([0.0, 0.0], 4.0);
        // Sides 2 m apart along x: exactly the gap of twice the margin.
        let at_gap = Square::new([6.0, 0.0], 4.0);
        assert!(!r.squares_conflict(a, at_gap, None));
        assert!(r.squares_conflict(a, Square::new([5.9, 0.0], 4.0), None));
        // Apart along z alone is apart.
        assert!(!r.squares_conflict(a, Square::new([0.0, 6.5], 4.0), None));
        assert!(r.squares_conflict(a, a, None));
    }

    #[test]
    fn a_square_placed_at_the_placement_gap_is_not_refused_and_leases_do_not_touch() {
        let cell = 0.5;
        let r = rules(0.1, 2);
        let hf = Heightfield::from_vec(64, 16, cell, vec![0.0; 64 * 16]).unwrap();
        let a = Square::new([6.0, 4.0], 4.0);
        let x = a.center_m[0] + 0.5 * a.size_m + 0.5 * 4.0 + r.placement_gap_m(cell);
        let b = Square::new([x, 4.0], 4.0);
        assert!(!r.squares_conflict(a, b, Some(cell)));
        let samples = |s: Square| {
            let x0 = ((s.center_m[0] - 0.5 * s.size_m) / cell).ceil() as usize;
            let x1 = ((s.center_m[0] + 0.5 * s.size_m) / cell).floor() as usize;
            Rect {
                x0,
                z0: 4,
                w: x1 - x0 + 1,
                h: 8,
            }
        };
        let (la, lb) = (r.leased(samples(a), &hf), r.leased(samples(b), &hf));
        assert!(!leases_touch(&la, &lb), "{la:?} {lb:?}");
        // Half a cell nearer and the squares conflict.
        let nearer = Square::new([x - 0.5 * cell, 4.0], 4.0);
        assert!(r.squares_conflict(a, nearer, Some(cell)));
    }

    #[test]
    fn a_lease_takes_the_border_ring_within_the_heightfield() {
        let hf = Heightfield::from_vec(10, 8, 1.0, vec![0.0; 80]).unwrap();
        let r = rules(0.0, 2);
        let inner = Rect {
            x0: 3,
            z0: 3,
            w: 2,
            h: 2,
        };
        let grown = Rect {
            x0: 1,
            z0: 1,
            w: 6,
            h: 6,
        };
        assert_eq!(r.leased(inner, &hf), grown);
        let corner = Rect {
            x0: 0,
            z0: 6,
            w: 2,
            h: 2,
        };
        let clipped = Rect {
            x0: 0,
            z0: 4,
            w: 4,
            h: 4,
        };
        assert_eq!(r.leased(corner, &hf), clipped);
    }
}
