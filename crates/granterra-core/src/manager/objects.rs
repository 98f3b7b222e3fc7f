//! Objects in a patch's simulation: their bodies and particles, and how they are renumbered
//! when one leaves.

/// An object's body in a patch's simulation.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct PatchObject {
    /// Its body index in the backend.
    pub body: u32,
    /// Its first particle.
    pub first_particle: usize,
    /// Its particles.
    pub particles: usize,
}

impl PatchObject {
    /// The index that body `body` of the same simulation has once this object's body is taken
    /// out ([`crate::granular::GranularBackend::remove_body`]): the bodies after it move down
    /// one, those before it keep theirs.
    pub fn body_after_removal(&self, body: u32) -> u32 {
        if body > self.body { body - 1 } else { body }
    }

    /// Another object of the same patch once this one is taken out: an object added after it
    /// moves down one body and this object's particles.
    pub fn object_after_removal(&self, other: PatchObject) -> PatchObject {
        if other.body > self.body {
            PatchObject {
                body: self.body_after_removal(other.body),
                first_particle: other.first_particle - self.particles,
                particles: other.particles,
            }
        } else {
            other
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_objects_after_a_removed_one_move_down_one_body_and_its_particles() {
        let object = |body, first_particle, particles| PatchObject {
            body,
            first_particle,
            particles,
        };
        // Granules are bodies 0..10 (40 particles); three objects follow.
        let (a, b, c) = (object(10, 40, 5), object(11, 45, 7), object(12, 52, 3));
        assert_eq!(b.object_after_removal(a), a);
        assert_eq!(b.object_after_removal(c), object(11, 45, 3));
        assert_eq!(a.object_after_removal(c), object(11, 47, 3));
        assert_eq!(b.body_after_removal(3), 3, "a granule keeps its body");
        assert_eq!(b.body_after_removal(12), 11);
        assert_eq!(b.body_after_removal(10), 10);
    }
}
