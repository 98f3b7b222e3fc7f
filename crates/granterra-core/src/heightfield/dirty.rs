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
