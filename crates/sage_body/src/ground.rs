//! The ground the feet stand on: height and normal at a horizontal position.
//!
//! Positions are in a Y-up world frame (the Bevy frame): `x` and `z` horizontal, `y` up.
//! [`FlatGround`] is the default. [`PlanarGround`] is a set of planar pieces (slopes, steps,
//! platforms), used by the tests and usable for simple levels. A game with physics backs the
//! trait with a downward ray cast, e.g. with avian:
//!
//! ```ignore
//! struct PhysicsGround<'a>(&'a SpatialQuery<'a, 'a>);
//! impl sage_body::ground::Ground for PhysicsGround<'_> {
//!     fn sample(&self, x: f32, z: f32) -> GroundSample {
//!         let from = Vec3::new(x, 3.0, z);
//!         match self.0.cast_ray(from, Dir3::NEG_Y, 10.0, true, &SpatialQueryFilter::default()) {
//!             Some(hit) => GroundSample { height: 3.0 - hit.distance, normal: hit.normal },
//!             None => GroundSample::FLAT_ZERO,
//!         }
//!     }
//! }
//! ```

use glam::{Vec2, Vec3};
use serde::{Deserialize, Serialize};

/// Height and normal of the ground at one place.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct GroundSample {
    /// Height (world Y) of the ground surface.
    pub height: f32,
    /// Unit surface normal (pointing up, `y > 0`).
    pub normal: Vec3,
}

impl GroundSample {
    /// Flat ground at height 0.
    pub const FLAT_ZERO: Self = Self {
        height: 0.0,
        normal: Vec3::Y,
    };
}

/// The ground under a horizontal position `(x, z)`.
pub trait Ground {
    /// Height and normal of the ground at `(x, z)`.
    fn sample(&self, x: f32, z: f32) -> GroundSample;

    /// Height of the ground at `(x, z)`.
    fn height(&self, x: f32, z: f32) -> f32 {
        self.sample(x, z).height
    }
}

/// A horizontal floor at one height.
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct FlatGround {
    /// World Y of the floor.
    pub height: f32,
}

impl Ground for FlatGround {
    fn sample(&self, _x: f32, _z: f32) -> GroundSample {
        GroundSample {
            height: self.height,
            normal: Vec3::Y,
        }
    }
}

/// A planar piece of ground over an axis-aligned rectangle of the horizontal plane.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct GroundPiece {
    /// Lower corner `(x, z)` of the rectangle it covers.
    pub min: Vec2,
    /// Upper corner `(x, z)`.
    pub max: Vec2,
    /// A point on the plane.
    pub point: Vec3,
    /// The plane's normal (normalised on use; must not be horizontal).
    pub normal: Vec3,
}

impl GroundPiece {
    /// A horizontal platform at height `y` over the rectangle.
    pub fn flat(min: Vec2, max: Vec2, y: f32) -> Self {
        Self {
            min,
            max,
            point: Vec3::new(min.x, y, min.y),
            normal: Vec3::Y,
        }
    }

    fn covers(&self, x: f32, z: f32) -> bool {
        x >= self.min.x && x <= self.max.x && z >= self.min.y && z <= self.max.y
    }

    fn height_at(&self, x: f32, z: f32) -> Option<f32> {
        let n = self.normal.try_normalize()?;
        if n.y.abs() < 1e-3 {
            return None;
        }
        // n · (p − point) = 0, solved for p.y
        Some(self.point.y - (n.x * (x - self.point.x) + n.z * (z - self.point.z)) / n.y)
    }
}

/// Ground made of planar pieces over a base floor: at any place the highest piece covering it
/// wins (a step is two pieces, a ramp one tilted piece).
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct PlanarGround {
    /// The floor where no piece covers.
    pub base: FlatGround,
    /// The pieces.
    pub pieces: Vec<GroundPiece>,
}

impl Ground for PlanarGround {
    fn sample(&self, x: f32, z: f32) -> GroundSample {
        let mut best = self.base.sample(x, z);
        for p in &self.pieces {
            if p.covers(x, z)
                && let Some(h) = p.height_at(x, z)
                && h > best.height
            {
                let n = p.normal.normalize();
                best = GroundSample {
                    height: h,
                    normal: if n.y < 0.0 { -n } else { n },
                };
            }
        }
        best
    }
}

impl<G: Ground + ?Sized> Ground for &G {
    fn sample(&self, x: f32, z: f32) -> GroundSample {
        (**self).sample(x, z)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn slope_and_step() {
        let g = PlanarGround {
            base: FlatGround { height: 0.0 },
            pieces: vec![
                // a 10° ramp rising along +X from x = 1
                GroundPiece {
                    min: Vec2::new(1.0, -5.0),
                    max: Vec2::new(3.0, 5.0),
                    point: Vec3::new(1.0, 0.0, 0.0),
                    normal: Vec3::new(-(10f32.to_radians().sin()), 10f32.to_radians().cos(), 0.0),
                },
                // a 15 cm step for z > 1
                GroundPiece::flat(Vec2::new(-5.0, 1.0), Vec2::new(0.5, 5.0), 0.15),
            ],
        };
        assert_eq!(g.height(0.0, 0.0), 0.0);
        assert!((g.height(2.0, 0.0) - 10f32.to_radians().tan()).abs() < 1e-5);
        assert!(g.sample(2.0, 0.0).normal.x < 0.0);
        assert_eq!(g.height(0.0, 2.0), 0.15);
        assert_eq!(g.sample(0.0, 2.0).normal, Vec3::Y);
    }
}
