//! Dirty-rectangle tracking of heightfield edits.

/// An axis-aligned rectangle of samples: `x0..x0 + w` by `z0..z0 + h`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, serde::Serialize, serde::Deserialize)]
pub struct Rect {
    /// First sample along x.
    pub x0: usize,
    /// First sample along z.
    pub z0: usize,
    /// Samples along x.
    pub w: usize,
    /// Samples along z.
    pub h: usize,
}

impl Rect {
    /// One past the last sample along x.
    pub fn x1(&self) -> usize {
        self.x0 + self.w
    }
    /// One past the last sample along z.
    pub fn z1(&self) -> usize {
        self.z0 + self.h
    }
    /// Whether the rectangle holds no sample.
    pub fn is_empty(&self) -> bool {
        self.w == 0 || self.h == 0
    }
    /// The smallest rectangle holding both.
    pub fn union(&self, o: &Rect) -> Rect {
        let x0 = self.x0.min(o.x0);
        let z0 = self.z0.min(o.z0);
        Rect {
            x0,
            z0,
            w: self.x1().max(o.x1()) - x0,
            h: self.z1().max(o.z1()) - z0,
        }
    }
    /// The rectangle grown by `k` samples on every side, clipped to a `width` x `depth` grid.
    /// `gaussian_3x3_border(rect.grown_within(k, w, d), 2 * k)` filters a band of `k` samples
    /// either side of the seam of a region spliced in at `rect`.
    pub fn grown_within(&self, k: usize, width: usize, depth: usize) -> Rect {
        let x0 = self.x0.saturating_sub(k).min(width);
        let z0 = self.z0.saturating_sub(k).min(depth);
        let x1 = self.x1().saturating_add(k).min(width).max(x0);
        let z1 = self.z1().saturating_add(k).min(depth).max(z0);
        Rect {
            x0,
            z0,
            w: x1 - x0,
            h: z1 - z0,
        }
    }
    /// Whether the two share or touch a sample.
    pub fn touches(&self, o: &Rect) -> bool {
        self.x0 <= o.x1() && o.x0 <= self.x1() && self.z0 <= o.z1() && o.z0 <= self.z1()
    }
}

/// Collects edited rectangles, merging those that touch.
#[derive(Debug, Clone, Default)]
pub struct DirtyTracker {
    rects: Vec<Rect>,
}

impl DirtyTracker {
    /// Records an edit.
    pub fn mark(&mut self, rect: Rect) {
        if rect.is_empty() {
            return;
        }
        let mut r = rect;
        // Merge with every rectangle it touches until none is left to merge.
        loop {
            let before = self.rects.len();
            self.rects.retain(|o| {
                if o.touches(&r) {
                    r = r.union(o);
                    false
                } else {
                    true
                }
            });
            if self.rects.len() == before {
                break;
            }
        }
        self.rects.push(r);
    }
    /// Whether nothing is pending.
    pub fn is_empty(&self) -> bool {
        self.rects.is_empty()
    }
    /// Takes the pending rectangles.
    pub fn take(&mut self) -> Vec<Rect> {
        std::mem::take(&mut self.rects)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn grown_within_clips_to_the_grid() {
        let r = Rect {
            x0: 2,
            z0: 5,
            w: 4,
            h: 3,
        };
        assert_eq!(
            r.grown_within(1, 100, 100),
            Rect {
                x0: 1,
                z0: 4,
                w: 6,
                h: 5
            }
        );
        assert_eq!(
            r.grown_within(3, 7, 9),
            Rect {
                x0: 0,
                z0: 2,
                w: 7,
                h: 7
            }
        );
        assert_eq!(r.grown_within(0, 100, 100), r);
    }

    #[test]
    fn touching_rects_merge_and_distant_ones_do_not() {
        let mut t = DirtyTracker::default();
        t.mark(Rect {
            x0: 0,
            z0: 0,
            w: 2,
            h: 2,
        });
        t.mark(Rect {
            x0: 10,
            z0: 10,
            w: 2,
            h: 2,
        });
        t.mark(Rect {
            x0: 0,
            z0: 0,
            w: 0,
            h: 5,
        });
        assert_eq!(t.take().len(), 2);
        // A rect bridging two pending ones merges all three.
        t.mark(Rect {
            x0: 0,
            z0: 0,
            w: 2,
            h: 2,
        });
        t.mark(Rect {
            x0: 10,
            z0: 10,
            w: 2,
            h: 2,
        });
        t.mark(Rect {
            x0: 2,
            z0: 2,
            w: 8,
            h: 8,
        });
        assert_eq!(
            t.take(),
            vec![Rect {
                x0: 0,
                z0: 0,
                w: 12,
                h: 12
            }]
        );
        assert!(t.is_empty());
    }
}
