//! `SceneConfig`: every knob of the generator and the camera rig, validated before any work.

use serde::{Deserialize, Serialize};

use crate::catalog::{Colour, Shape};
use crate::depth_noise::DepthNoise;
use crate::error::SceneError;

/// Every field name of [`SceneConfig`], as in JSON, Python and (with `-` for `_`) the CLI.
pub const FIELD_NAMES: [&str; 17] = [
    "setup",
    "min_objects",
    "max_objects",
    "stack_prob",
    "area_radius_m",
    "size_jitter",
    "object_size_m",
    "occluder_size_m",
    "shapes",
    "colours",
    "n_views",
    "ring_radius_m",
    "ring_height_m",
    "elevations_deg",
    "fov_y_deg",
    "resolution",
    "depth_noise",
];

/// The two scene setups of the paper.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Setup {
    /// Objects on the ground within a disk.
    Plain,
    /// A grey box stands at the centre; objects are placed in the ring around it.
    Occluder,
}

impl Setup {
    /// Lower-case name, as in configs and the CLI.
    #[must_use]
    pub fn name(self) -> &'static str {
        match self {
            Setup::Plain => "plain",
            Setup::Occluder => "occluder",
        }
    }

    /// Parse a lower-case name.
    #[must_use]
    pub fn from_name(name: &str) -> Option<Setup> {
        match name {
            "plain" => Some(Setup::Plain),
            "occluder" => Some(Setup::Occluder),
            _ => None,
        }
    }
}

/// Configuration of the scene generator and the camera rig.
///
/// Unknown JSON fields are rejected, missing ones take their defaults. `depth_noise` is
/// left out of the JSON while it is off, so a config without noise reads and writes the
/// same JSON as before the field existed.
///
/// # Example
/// ```
/// use circumspect_scene::{SceneConfig, Setup};
/// let config = SceneConfig { setup: Setup::Occluder, max_objects: 4, ..SceneConfig::default() };
/// config.validate().unwrap();
/// assert_eq!(config.n_views, 36);
/// ```
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct SceneConfig {
    /// `plain` or `occluder`.
    pub setup: Setup,
    /// Fewest objects per scene (inclusive).
    pub min_objects: usize,
    /// Most objects per scene (inclusive).
    pub max_objects: usize,
    /// Probability that an object is stacked on an existing flat-topped object.
    pub stack_prob: f32,
    /// Radius of the disk that holds the objects, metres.
    pub area_radius_m: f32,
    /// Relative size jitter: sizes are drawn uniformly in `object_size_m × [1 − j, 1 + j]`.
    pub size_jitter: f32,
    /// Characteristic object size, metres.
    pub object_size_m: f32,
    /// Occluder box size (x, y, z), metres (`occluder` setup only).
    pub occluder_size_m: [f32; 3],
    /// Shapes that may appear.
    pub shapes: Vec<Shape>,
    /// Colours that may appear.
    pub colours: Vec<Colour>,
    /// Views per ring.
    pub n_views: usize,
    /// Horizontal radius of the default camera ring, metres.
    pub ring_radius_m: f32,
    /// Height of the default camera ring, metres.
    pub ring_height_m: f32,
    /// Elevation angles of the rings, degrees. Empty: one ring at `ring_height_m`. Otherwise
    /// one ring per angle, at the default ring's distance from the scene centre.
    pub elevations_deg: Vec<f32>,
    /// Vertical field of view, degrees.
    pub fov_y_deg: f32,
    /// Image size `[width, height]` in pixels.
    pub resolution: [u32; 2],
    /// Depth-sensor noise added to the depth of every view that `BatchEnv` (live) and
    /// `dump` produce, seeded per `(seed, scene index, view)`; `None` (the default): exact
    /// depth. The renderer itself always draws exact depth.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub depth_noise: Option<DepthNoise>,
}

impl Default for SceneConfig {
    fn default() -> Self {
        Self {
            setup: Setup::Plain,
            min_objects: 3,
            max_objects: 6,
            stack_prob: 0.35,
            area_radius_m: 0.6,
            size_jitter: 0.0,
            object_size_m: 0.16,
            occluder_size_m: [0.3, 0.3, 0.5],
            shapes: Shape::ALL.to_vec(),
            colours: Colour::ALL.to_vec(),
            n_views: 36,
            ring_radius_m: 1.6,
            ring_height_m: 1.0,
            elevations_deg: Vec::new(),
            fov_y_deg: 45.0,
            resolution: [128, 128],
            depth_noise: None,
        }
    }
}

fn invalid(field: &'static str, reason: impl Into<String>) -> SceneError {
    SceneError::InvalidConfig {
        field,
        reason: reason.into(),
    }
}

fn positive(field: &'static str, value: f32) -> Result<(), SceneError> {
    if value.is_finite() && value > 0.0 {
        Ok(())
    } else {
        Err(invalid(
            field,
            format!("must be a finite number > 0, got {value}"),
        ))
    }
}

impl SceneConfig {
    /// Parse a JSON object (missing fields take defaults) and validate it.
    ///
    /// # Errors
    /// `InvalidConfig` naming the field for malformed JSON, unknown fields or bad values.
    pub fn from_json(text: &str) -> Result<Self, SceneError> {
        let value: serde_json::Value =
            serde_json::from_str(text).map_err(|e| invalid("config", format!("not JSON: {e}")))?;
        Self::from_json_value(value)
    }

    /// As [`SceneConfig::from_json`], from a parsed JSON value.
    ///
    /// # Errors
    /// `InvalidConfig` naming the field.
    pub fn from_json_value(value: serde_json::Value) -> Result<Self, SceneError> {
        let serde_json::Value::Object(map) = value else {
            return Err(invalid(
                "config",
                "expected a JSON object of SceneConfig fields",
            ));
        };
        // Deserialise field by field, so that a type error names its field.
        for (key, v) in &map {
            let Some(field) = FIELD_NAMES.iter().copied().find(|k| *k == key.as_str()) else {
                return Err(SceneError::InvalidConfig {
                    field: "config",
                    reason: format!(
                        "unknown field `{key}`; known fields: {}",
                        FIELD_NAMES.join(", ")
                    ),
                });
            };
            let mut one = serde_json::Map::new();
            one.insert(field.to_string(), v.clone());
            if let Err(e) = serde_json::from_value::<SceneConfig>(serde_json::Value::Object(one)) {
                return Err(invalid(field, e.to_string()));
            }
        }
        let config: SceneConfig = serde_json::from_value(serde_json::Value::Object(map))
            .map_err(|e| invalid("config", e.to_string()))?;
        config.validate()?;
        Ok(config)
    }

    /// The default config of a setup.
    #[must_use]
    pub fn for_setup(setup: Setup) -> Self {
        Self {
            setup,
            ..Self::default()
        }
    }

    /// Check every field; the error names the first field at fault.
    ///
    /// # Errors
    /// `SceneError::InvalidConfig`.
    #[allow(clippy::too_many_lines)] // one check per field, in field order
    pub fn validate(&self) -> Result<(), SceneError> {
        let floats: [(&'static str, &[f32]); 9] = [
            ("stack_prob", std::slice::from_ref(&self.stack_prob)),
            ("area_radius_m", std::slice::from_ref(&self.area_radius_m)),
            ("size_jitter", std::slice::from_ref(&self.size_jitter)),
            ("object_size_m", std::slice::from_ref(&self.object_size_m)),
            ("occluder_size_m", &self.occluder_size_m),
            ("ring_radius_m", std::slice::from_ref(&self.ring_radius_m)),
            ("ring_height_m", std::slice::from_ref(&self.ring_height_m)),
            ("elevations_deg", &self.elevations_deg),
            ("fov_y_deg", std::slice::from_ref(&self.fov_y_deg)),
        ];
        // `depth_noise` checks its own floats, below.
        for (field, values) in floats {
            if let Some(v) = values.iter().find(|v| !v.is_finite()) {
                return Err(invalid(field, format!("must be a finite number, got {v}")));
            }
        }
        if self.shapes.is_empty() {
            return Err(invalid("shapes", "needs at least one shape"));
        }
        if self.colours.is_empty() {
            return Err(invalid("colours", "needs at least one colour"));
        }
        let mut shapes = self.shapes.clone();
        shapes.sort();
        shapes.dedup();
        let mut colours = self.colours.clone();
        colours.sort();
        colours.dedup();
        if shapes.len() != self.shapes.len() {
            return Err(invalid("shapes", "lists a shape twice"));
        }
        if colours.len() != self.colours.len() {
            return Err(invalid("colours", "lists a colour twice"));
        }
        if self.min_objects == 0 {
            return Err(invalid("min_objects", "must be at least 1"));
        }
        if self.min_objects > self.max_objects {
            return Err(invalid(
                "min_objects",
                format!(
                    "min_objects ({}) is greater than max_objects ({})",
                    self.min_objects, self.max_objects
                ),
            ));
        }
        let pairs = shapes.len() * colours.len();
        if self.max_objects > pairs {
            return Err(invalid(
                "max_objects",
                format!(
                    "{} objects need {} unique (shape, colour) pairs, but {} shapes × {} colours give only {pairs}",
                    self.max_objects, self.max_objects, shapes.len(), colours.len()
                ),
            ));
        }
        if self.max_objects > 32 {
            return Err(invalid(
                "max_objects",
                "at most 32 objects per scene are supported",
            ));
        }
        if !(self.stack_prob.is_finite() && (0.0..=1.0).contains(&self.stack_prob)) {
            return Err(invalid(
                "stack_prob",
                format!("must be in [0, 1], got {}", self.stack_prob),
            ));
        }
        positive("area_radius_m", self.area_radius_m)?;
        positive("object_size_m", self.object_size_m)?;
        if !(self.size_jitter.is_finite() && (0.0..0.9).contains(&self.size_jitter)) {
            return Err(invalid(
                "size_jitter",
                format!("must be in [0, 0.9), got {}", self.size_jitter),
            ));
        }
        for v in self.occluder_size_m {
            positive("occluder_size_m", v)?;
        }
        if self.n_views == 0 {
            return Err(invalid("n_views", "must be at least 1"));
        }
        if self.n_views > 4096 {
            return Err(invalid("n_views", "at most 4096 views per ring"));
        }
        positive("ring_radius_m", self.ring_radius_m)?;
        if !self.ring_height_m.is_finite() || self.ring_height_m <= 0.0 {
            return Err(invalid(
                "ring_height_m",
                format!("must be a finite number > 0, got {}", self.ring_height_m),
            ));
        }
        if self.ring_height_m.hypot(self.ring_radius_m) <= self.area_radius_m {
            return Err(invalid(
                "ring_radius_m",
                "the camera ring must lie outside the object area",
            ));
        }
        for &e in &self.elevations_deg {
            if !(e.is_finite() && e > -89.0 && e < 89.0) {
                return Err(invalid(
                    "elevations_deg",
                    format!("each elevation must be in (-89, 89) degrees, got {e}"),
                ));
            }
        }
        if self.elevations_deg.len() > 64 {
            return Err(invalid("elevations_deg", "at most 64 rings"));
        }
        if !(self.fov_y_deg.is_finite() && self.fov_y_deg > 1.0 && self.fov_y_deg < 170.0) {
            return Err(invalid(
                "fov_y_deg",
                format!("must be in (1, 170) degrees, got {}", self.fov_y_deg),
            ));
        }
        let [w, h] = self.resolution;
        if w == 0 || h == 0 || w > 4096 || h > 4096 {
            return Err(invalid(
                "resolution",
                format!("width and height must be in 1..=4096, got {w}x{h}"),
            ));
        }
        if self.setup == Setup::Occluder {
            let inner = self.occluder_clearance_m();
            if inner + 2.0 * self.max_footprint_m() >= self.area_radius_m {
                return Err(invalid(
                    "area_radius_m",
                    format!(
                        "the ring around the occluder is empty: area_radius_m {} must exceed {:.3}",
                        self.area_radius_m,
                        inner + 2.0 * self.max_footprint_m()
                    ),
                ));
            }
        } else if 2.0 * self.max_footprint_m() >= self.area_radius_m * 2.0 {
            return Err(invalid(
                "area_radius_m",
                "the area is smaller than one object",
            ));
        }
        if let Some(noise) = &self.depth_noise {
            noise.validate()?;
        }
        Ok(())
    }

    /// Number of rings (1 when `elevations_deg` is empty).
    #[must_use]
    pub fn n_rings(&self) -> usize {
        self.elevations_deg.len().max(1)
    }

    /// Total number of views: `n_views × n_rings`.
    #[must_use]
    pub fn total_views(&self) -> usize {
        self.n_views * self.n_rings()
    }

    /// Largest object footprint radius this config can produce, metres.
    #[must_use]
    pub fn max_footprint_m(&self) -> f32 {
        let size = self.object_size_m * (1.0 + self.size_jitter);
        self.shapes
            .iter()
            .map(|s| s.dims(size).footprint_radius_m())
            .fold(0.0, f32::max)
    }

    /// Distance from the centre that objects keep clear of in the `occluder` setup: the
    /// occluder's half diagonal plus a margin.
    #[must_use]
    pub fn occluder_clearance_m(&self) -> f32 {
        0.5 * self.occluder_size_m[0].hypot(self.occluder_size_m[1]) + 0.01
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn field_of(result: Result<(), SceneError>) -> &'static str {
        match result {
            Err(SceneError::InvalidConfig { field, .. }) => field,
            other => panic!("expected InvalidConfig, got {other:?}"),
        }
    }

    #[test]
    fn defaults_are_valid_for_both_setups() {
        SceneConfig::for_setup(Setup::Plain).validate().unwrap();
        SceneConfig::for_setup(Setup::Occluder).validate().unwrap();
    }

    #[test]
    #[allow(clippy::too_many_lines)] // one case per field
    fn each_bad_field_is_named() {
        let base = SceneConfig::default();
        let cases: Vec<(SceneConfig, &str)> = vec![
            (
                SceneConfig {
                    shapes: vec![],
                    ..base.clone()
                },
                "shapes",
            ),
            (
                SceneConfig {
                    colours: vec![],
                    ..base.clone()
                },
                "colours",
            ),
            (
                SceneConfig {
                    min_objects: 5,
                    max_objects: 4,
                    ..base.clone()
                },
                "min_objects",
            ),
            (
                SceneConfig {
                    shapes: vec![Shape::Cube],
                    colours: vec![Colour::Red, Colour::Blue],
                    min_objects: 1,
                    max_objects: 3,
                    ..base.clone()
                },
                "max_objects",
            ),
            (
                SceneConfig {
                    object_size_m: 0.0,
                    ..base.clone()
                },
                "object_size_m",
            ),
            (
                SceneConfig {
                    object_size_m: -1.0,
                    ..base.clone()
                },
                "object_size_m",
            ),
            (
                SceneConfig {
                    area_radius_m: f32::NAN,
                    ..base.clone()
                },
                "area_radius_m",
            ),
            (
                SceneConfig {
                    stack_prob: f32::NAN,
                    ..base.clone()
                },
                "stack_prob",
            ),
            (
                SceneConfig {
                    stack_prob: 1.5,
                    ..base.clone()
                },
                "stack_prob",
            ),
            (
                SceneConfig {
                    n_views: 0,
                    ..base.clone()
                },
                "n_views",
            ),
            (
                SceneConfig {
                    fov_y_deg: f32::INFINITY,
                    ..base.clone()
                },
                "fov_y_deg",
            ),
            (
                SceneConfig {
                    resolution: [0, 128],
                    ..base.clone()
                },
                "resolution",
            ),
            (
                SceneConfig {
                    elevations_deg: vec![f32::NAN],
                    ..base.clone()
                },
                "elevations_deg",
            ),
            (
                SceneConfig {
                    occluder_size_m: [0.3, 0.0, 0.5],
                    ..base.clone()
                },
                "occluder_size_m",
            ),
            (
                SceneConfig {
                    size_jitter: -0.1,
                    ..base.clone()
                },
                "size_jitter",
            ),
            (
                SceneConfig {
                    depth_noise: Some(DepthNoise {
                        sigma_b_per_m: f32::INFINITY,
                        ..DepthNoise::default()
                    }),
                    ..base.clone()
                },
                "depth_noise",
            ),
            (
                SceneConfig {
                    depth_noise: Some(DepthNoise {
                        edge_dropout_prob: -0.5,
                        ..DepthNoise::default()
                    }),
                    ..base.clone()
                },
                "depth_noise",
            ),
        ];
        for (config, field) in cases {
            assert_eq!(field_of(config.validate()), field, "{config:?}");
        }
    }

    #[test]
    fn json_round_trips_and_rejects_unknown_fields() {
        let config = SceneConfig {
            setup: Setup::Occluder,
            elevations_deg: vec![10.0, 30.0],
            ..SceneConfig::default()
        };
        let text = serde_json::to_string(&config).unwrap();
        assert_eq!(SceneConfig::from_json(&text).unwrap(), config);
        assert_eq!(
            SceneConfig::from_json("{}").unwrap(),
            SceneConfig::default()
        );
        let err = SceneConfig::from_json(r#"{"n_veiws": 3}"#).unwrap_err();
        assert!(err.to_string().contains("n_veiws"), "{err}");
        let err = SceneConfig::from_json(r#"{"n_views": "many"}"#).unwrap_err();
        assert!(
            matches!(
                err,
                SceneError::InvalidConfig {
                    field: "n_views",
                    ..
                }
            ),
            "{err}"
        );
        let err = SceneConfig::from_json(r#"{"setup": "spiral"}"#).unwrap_err();
        assert!(
            matches!(err, SceneError::InvalidConfig { field: "setup", .. }),
            "{err}"
        );
        let err = SceneConfig::from_json("[1, 2]").unwrap_err();
        assert!(
            matches!(
                err,
                SceneError::InvalidConfig {
                    field: "config",
                    ..
                }
            ),
            "{err}"
        );
        // Every field is serialised under its FIELD_NAMES name; `depth_noise` only when it is
        // on.
        let keys = |config: &SceneConfig| -> Vec<String> {
            let value = serde_json::to_value(config).unwrap();
            let mut keys: Vec<String> = value.as_object().unwrap().keys().cloned().collect();
            keys.sort();
            keys
        };
        let sorted = |names: &[&str]| -> Vec<String> {
            let mut names: Vec<String> = names.iter().map(ToString::to_string).collect();
            names.sort();
            names
        };
        let noisy = SceneConfig {
            depth_noise: Some(DepthNoise::default()),
            ..SceneConfig::default()
        };
        assert_eq!(keys(&noisy), sorted(&FIELD_NAMES));
        assert_eq!(FIELD_NAMES.last(), Some(&"depth_noise"));
        assert_eq!(keys(&SceneConfig::default()), sorted(&FIELD_NAMES[..16]));
    }

    #[test]
    fn depth_noise_json_takes_defaults_and_names_the_field() {
        let config = SceneConfig::from_json(r#"{"depth_noise": {"quantisation_m": 0}}"#).unwrap();
        let expected = DepthNoise {
            quantisation_m: 0.0,
            ..DepthNoise::default()
        };
        assert_eq!(config.depth_noise, Some(expected));
        let text = serde_json::to_string(&config).unwrap();
        assert_eq!(SceneConfig::from_json(&text).unwrap(), config);
        assert_eq!(
            SceneConfig::from_json(r#"{"depth_noise": {}}"#)
                .unwrap()
                .depth_noise,
            Some(DepthNoise::default())
        );
        assert_eq!(
            SceneConfig::from_json(r#"{"depth_noise": null}"#).unwrap(),
            SceneConfig::default()
        );
        for (text, needle) in [
            (r#"{"depth_noise": {"sigma": 1}}"#, "unknown field `sigma`"),
            (r#"{"depth_noise": {"sigma_a_m": "big"}}"#, "invalid type"),
            (r#"{"depth_noise": 0.5}"#, "invalid type"),
            (
                r#"{"depth_noise": {"sigma_a_m": -1}}"#,
                "`sigma_a_m` must be >= 0, got -1",
            ),
        ] {
            match SceneConfig::from_json(text) {
                Err(SceneError::InvalidConfig {
                    field: "depth_noise",
                    reason,
                }) => assert!(reason.contains(needle), "{text}: {reason}"),
                other => panic!("{text}: {other:?}"),
            }
        }
    }
}
