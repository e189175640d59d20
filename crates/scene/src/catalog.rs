//! The catalog: primitive shapes, their dimensions, and the object colours.
//!
//! Every shape is described in its own *object frame*: origin at the centre of its bounding
//! box, +z up when it rests in its natural pose (the capsule lies along +x).

use serde::{Deserialize, Serialize};

/// A primitive shape of the catalog.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Shape {
    /// Axis-aligned cube, side = size.
    Cube,
    /// Sphere, diameter = size.
    Sphere,
    /// Upright cylinder, diameter = height = size.
    Cylinder,
    /// Upright cone, base diameter = height = size.
    Cone,
    /// Capsule lying along the object's x axis, length 1.25 × size.
    Capsule,
    /// Square pyramid, base side = height = size.
    Pyramid,
}

impl Shape {
    /// Every shape, in catalog order (the order of their indices).
    pub const ALL: [Shape; 6] = [
        Shape::Cube,
        Shape::Sphere,
        Shape::Cylinder,
        Shape::Cone,
        Shape::Capsule,
        Shape::Pyramid,
    ];

    /// Index in [`Shape::ALL`]; the class id used by labels.
    #[must_use]
    pub fn index(self) -> usize {
        self as usize
    }

    /// Lower-case name, as in configs and JSON.
    #[must_use]
    pub fn name(self) -> &'static str {
        match self {
            Shape::Cube => "cube",
            Shape::Sphere => "sphere",
            Shape::Cylinder => "cylinder",
            Shape::Cone => "cone",
            Shape::Capsule => "capsule",
            Shape::Pyramid => "pyramid",
        }
    }

    /// Parse a lower-case name.
    #[must_use]
    pub fn from_name(name: &str) -> Option<Shape> {
        Shape::ALL.into_iter().find(|s| s.name() == name)
    }

    /// Whether another object can be stacked on it (a flat, horizontal top).
    #[must_use]
    pub fn has_flat_top(self) -> bool {
        matches!(self, Shape::Cube | Shape::Cylinder)
    }

    /// The dimensions of this shape for a characteristic size `size_m`.
    #[must_use]
    pub fn dims(self, size_m: f32) -> ShapeDims {
        let half = 0.5 * size_m;
        match self {
            Shape::Cube => ShapeDims::Cube { half_side_m: half },
            Shape::Sphere => ShapeDims::Sphere { radius_m: half },
            Shape::Cylinder => ShapeDims::Cylinder {
                radius_m: half,
                half_height_m: half,
            },
            Shape::Cone => ShapeDims::Cone {
                radius_m: half,
                half_height_m: half,
            },
            Shape::Capsule => {
                let radius_m = 0.3 * size_m;
                ShapeDims::Capsule {
                    radius_m,
                    half_segment_m: 0.625 * size_m - radius_m,
                }
            }
            Shape::Pyramid => ShapeDims::Pyramid {
                half_base_m: half,
                half_height_m: half,
            },
        }
    }
}

/// Metric dimensions of one shape in its object frame.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(tag = "kind", rename_all = "snake_case")]
pub enum ShapeDims {
    /// Cube centred at the origin.
    Cube {
        /// Half the side length.
        half_side_m: f32,
    },
    /// Sphere centred at the origin.
    Sphere {
        /// Radius.
        radius_m: f32,
    },
    /// Cylinder along z, centred at the origin.
    Cylinder {
        /// Radius.
        radius_m: f32,
        /// Half the height.
        half_height_m: f32,
    },
    /// Cone along z, apex up, centred at the middle of its height.
    Cone {
        /// Base radius.
        radius_m: f32,
        /// Half the height.
        half_height_m: f32,
    },
    /// Capsule whose segment runs along x from `-half_segment_m` to `+half_segment_m`.
    Capsule {
        /// Radius of the hemispherical caps and the cylinder.
        radius_m: f32,
        /// Half the length of the inner segment.
        half_segment_m: f32,
    },
    /// Square pyramid, base at `z = -half_height_m`, apex at `z = +half_height_m`.
    Pyramid {
        /// Half the side of the square base.
        half_base_m: f32,
        /// Half the height.
        half_height_m: f32,
    },
}

impl ShapeDims {
    /// Half the extent along the object's z axis: the height of its origin above the
    /// surface it rests on.
    #[must_use]
    pub fn half_height_m(&self) -> f32 {
        match *self {
            ShapeDims::Cube { half_side_m } => half_side_m,
            ShapeDims::Sphere { radius_m } | ShapeDims::Capsule { radius_m, .. } => radius_m,
            ShapeDims::Cylinder { half_height_m, .. }
            | ShapeDims::Cone { half_height_m, .. }
            | ShapeDims::Pyramid { half_height_m, .. } => half_height_m,
        }
    }

    /// Radius of the smallest vertical cylinder about the origin that holds the shape
    /// (whatever its yaw): its footprint for placement.
    #[must_use]
    pub fn footprint_radius_m(&self) -> f32 {
        match *self {
            ShapeDims::Cube { half_side_m } => half_side_m * std::f32::consts::SQRT_2,
            ShapeDims::Sphere { radius_m }
            | ShapeDims::Cylinder { radius_m, .. }
            | ShapeDims::Cone { radius_m, .. } => radius_m,
            ShapeDims::Capsule {
                radius_m,
                half_segment_m,
            } => radius_m + half_segment_m,
            ShapeDims::Pyramid { half_base_m, .. } => half_base_m * std::f32::consts::SQRT_2,
        }
    }
}

/// An object colour of the catalog. Grey is not one: it is reserved for ground and occluder.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Colour {
    /// Red.
    Red,
    /// Green.
    Green,
    /// Blue.
    Blue,
    /// Yellow.
    Yellow,
    /// Cyan.
    Cyan,
    /// Magenta.
    Magenta,
    /// Orange.
    Orange,
    /// White.
    White,
}

impl Colour {
    /// Every colour, in catalog order (the order of their indices).
    pub const ALL: [Colour; 8] = [
        Colour::Red,
        Colour::Green,
        Colour::Blue,
        Colour::Yellow,
        Colour::Cyan,
        Colour::Magenta,
        Colour::Orange,
        Colour::White,
    ];

    /// Albedo of the ground plane (sRGB, 0..=255).
    pub const GROUND_RGB: [u8; 3] = [128, 128, 128];
    /// Albedo of the occluder (sRGB, 0..=255).
    pub const OCCLUDER_RGB: [u8; 3] = [96, 96, 96];

    /// Index in [`Colour::ALL`]; the class id used by labels.
    #[must_use]
    pub fn index(self) -> usize {
        self as usize
    }

    /// Lower-case name, as in configs and JSON.
    #[must_use]
    pub fn name(self) -> &'static str {
        match self {
            Colour::Red => "red",
            Colour::Green => "green",
            Colour::Blue => "blue",
            Colour::Yellow => "yellow",
            Colour::Cyan => "cyan",
            Colour::Magenta => "magenta",
            Colour::Orange => "orange",
            Colour::White => "white",
        }
    }

    /// Parse a lower-case name.
    #[must_use]
    pub fn from_name(name: &str) -> Option<Colour> {
        Colour::ALL.into_iter().find(|c| c.name() == name)
    }

    /// Albedo (sRGB, 0..=255).
    #[must_use]
    pub fn rgb(self) -> [u8; 3] {
        match self {
            Colour::Red => [220, 40, 40],
            Colour::Green => [40, 190, 60],
            Colour::Blue => [40, 80, 230],
            Colour::Yellow => [235, 215, 40],
            Colour::Cyan => [40, 210, 220],
            Colour::Magenta => [210, 50, 210],
            Colour::Orange => [245, 140, 30],
            Colour::White => [240, 240, 240],
        }
    }
}

#[cfg(test)]
mod tests {
    use super::{Colour, Shape};

    #[test]
    fn names_round_trip_and_indices_follow_catalog_order() {
        for (i, s) in Shape::ALL.into_iter().enumerate() {
            assert_eq!(Shape::from_name(s.name()), Some(s));
            assert_eq!(s.index(), i);
        }
        for (i, c) in Colour::ALL.into_iter().enumerate() {
            assert_eq!(Colour::from_name(c.name()), Some(c));
            assert_eq!(c.index(), i);
        }
        assert_eq!(Shape::from_name("grey"), None);
        assert_eq!(Colour::from_name("grey"), None);
    }

    #[test]
    fn every_dimension_scales_with_size() {
        for s in Shape::ALL {
            let a = s.dims(0.16);
            let b = s.dims(0.32);
            assert!((b.half_height_m() - 2.0 * a.half_height_m()).abs() < 1e-6);
            assert!((b.footprint_radius_m() - 2.0 * a.footprint_radius_m()).abs() < 1e-6);
        }
    }
}
