//! The `SceneConfig` fields as command-line flags, shared by every subcommand.

use anyhow::{bail, Context, Result};
use circumspect_scene::{Colour, DepthNoise, SceneConfig, Setup, Shape};

/// Scene generator and camera flags. Each flag is a `SceneConfig` field; unset flags keep
/// the value of `--config` (if given) or the default.
#[derive(Debug, Clone, Default, clap::Args)]
pub struct ConfigArgs {
    /// JSON file with a SceneConfig object; flags given on the command line override it.
    #[arg(long, value_name = "FILE")]
    pub config: Option<std::path::PathBuf>,
    /// Scene setup: plain (objects in a disk) or occluder (a grey box at the centre).
    #[arg(long, value_name = "plain|occluder")]
    pub setup: Option<String>,
    /// Fewest objects per scene (inclusive) [default: 3].
    #[arg(long, alias = "min_objects", value_name = "N")]
    pub min_objects: Option<usize>,
    /// Most objects per scene (inclusive) [default: 6].
    #[arg(long, alias = "max_objects", value_name = "N")]
    pub max_objects: Option<usize>,
    /// Probability of stacking an object on a cube or cylinder [default: 0.35].
    #[arg(
        long,
        alias = "stack_prob",
        value_name = "P",
        allow_negative_numbers = true
    )]
    pub stack_prob: Option<f32>,
    /// Radius of the object area, metres [default: 0.6].
    #[arg(
        long,
        alias = "area_radius_m",
        value_name = "M",
        allow_negative_numbers = true
    )]
    pub area_radius_m: Option<f32>,
    /// Relative size jitter j: sizes uniform in object_size_m × [1-j, 1+j] [default: 0].
    #[arg(
        long,
        alias = "size_jitter",
        value_name = "J",
        allow_negative_numbers = true
    )]
    pub size_jitter: Option<f32>,
    /// Characteristic object size, metres [default: 0.16].
    #[arg(
        long,
        alias = "object_size_m",
        value_name = "M",
        allow_negative_numbers = true
    )]
    pub object_size_m: Option<f32>,
    /// Occluder box size x,y,z in metres (occluder setup) [default: 0.3,0.3,0.5].
    #[arg(
        long,
        alias = "occluder_size_m",
        value_name = "X,Y,Z",
        value_delimiter = ',',
        allow_hyphen_values = true
    )]
    pub occluder_size_m: Option<Vec<f32>>,
    /// Comma-separated shapes that may appear [default: all six].
    #[arg(long, value_name = "LIST", value_delimiter = ',')]
    pub shapes: Option<Vec<String>>,
    /// Comma-separated colours that may appear [default: all eight].
    #[arg(long, value_name = "LIST", value_delimiter = ',')]
    pub colours: Option<Vec<String>>,
    /// Views per camera ring [default: 36].
    #[arg(long, alias = "n_views", value_name = "N")]
    pub n_views: Option<usize>,
    /// Horizontal radius of the camera ring, metres [default: 1.6].
    #[arg(
        long,
        alias = "ring_radius_m",
        value_name = "M",
        allow_negative_numbers = true
    )]
    pub ring_radius_m: Option<f32>,
    /// Height of the camera ring, metres [default: 1.0].
    #[arg(
        long,
        alias = "ring_height_m",
        value_name = "M",
        allow_negative_numbers = true
    )]
    pub ring_height_m: Option<f32>,
    /// Comma-separated ring elevations in degrees (several rings) [default: one ring].
    #[arg(
        long,
        alias = "elevations_deg",
        value_name = "LIST",
        value_delimiter = ',',
        allow_hyphen_values = true
    )]
    pub elevations_deg: Option<Vec<f32>>,
    /// Vertical field of view, degrees [default: 45].
    #[arg(
        long,
        alias = "fov_y_deg",
        value_name = "DEG",
        allow_negative_numbers = true
    )]
    pub fov_y_deg: Option<f32>,
    /// Image size: N (square) or WxH [default: 128].
    #[arg(long, value_name = "N|WxH")]
    pub resolution: Option<String>,
    /// Depth-sensor noise added to the depth that dump stores (and render draws): off, on
    /// (the default sensor: sigma_a_m=0.0012, sigma_b_per_m=0.0019, edge_jump_m=0.05,
    /// edge_dropout_prob=0.5, quantisation_m=0.001), or comma-separated NAME=VALUE pairs
    /// that change the sensor of --config, or else the default one; the axial standard
    /// deviation is sigma_a_m + sigma_b_per_m * z^2, and quantisation_m=0 turns rounding off
    /// [default: off].
    #[arg(
        long,
        alias = "depth_noise",
        value_name = "off|on|NAME=VALUE,..",
        allow_hyphen_values = true
    )]
    pub depth_noise: Option<String>,
}

/// `--depth-noise`: `off`, `on` (the default sensor) or `NAME=VALUE` pairs over `base` (the
/// sensor of `--config`), or over the default sensor when there is none.
fn parse_depth_noise(text: &str, base: Option<DepthNoise>) -> Result<Option<DepthNoise>> {
    match text.trim() {
        "off" => return Ok(None),
        "on" => return Ok(Some(DepthNoise::default())),
        _ => {}
    }
    let mut noise = base.unwrap_or_default();
    for pair in text.split(',') {
        let (name, value) = pair.split_once('=').with_context(|| {
            format!("--depth-noise: `{pair}` is not NAME=VALUE (or give off or on)")
        })?;
        let value: f32 = value
            .trim()
            .parse()
            .with_context(|| format!("--depth-noise: {name}: `{value}` is not a number"))?;
        let slot = match name.trim() {
            "sigma_a_m" => &mut noise.sigma_a_m,
            "sigma_b_per_m" => &mut noise.sigma_b_per_m,
            "edge_jump_m" => &mut noise.edge_jump_m,
            "edge_dropout_prob" => &mut noise.edge_dropout_prob,
            "quantisation_m" => &mut noise.quantisation_m,
            other => bail!(
                "--depth-noise: unknown parameter `{other}` (sigma_a_m, sigma_b_per_m, edge_jump_m, edge_dropout_prob, quantisation_m)"
            ),
        };
        *slot = value;
    }
    Ok(Some(noise))
}

fn parse_resolution(text: &str) -> Result<[u32; 2]> {
    let parse = |s: &str| -> Result<u32> {
        s.trim()
            .parse::<u32>()
            .with_context(|| format!("--resolution: `{text}` is not N or WxH"))
    };
    if let Some((w, h)) = text.split_once(['x', 'X']) {
        Ok([parse(w)?, parse(h)?])
    } else {
        let n = parse(text)?;
        Ok([n, n])
    }
}

impl ConfigArgs {
    /// The validated config these flags describe.
    pub fn to_config(&self) -> Result<SceneConfig> {
        let mut config = match &self.config {
            Some(path) => {
                let text = std::fs::read_to_string(path)
                    .with_context(|| format!("--config: cannot read {}", path.display()))?;
                SceneConfig::from_json(&text)
                    .with_context(|| format!("--config {}", path.display()))?
            }
            None => SceneConfig::default(),
        };
        if let Some(setup) = &self.setup {
            config.setup = Setup::from_name(setup)
                .with_context(|| format!("--setup: unknown setup `{setup}` (plain or occluder)"))?;
        }
        macro_rules! set {
            ($($field:ident),*) => { $( if let Some(v) = self.$field.clone() { config.$field = v; } )* };
        }
        set!(
            min_objects,
            max_objects,
            stack_prob,
            area_radius_m,
            size_jitter,
            object_size_m,
            n_views,
            ring_radius_m,
            ring_height_m,
            elevations_deg,
            fov_y_deg
        );
        if let Some(size) = &self.occluder_size_m {
            config.occluder_size_m = <[f32; 3]>::try_from(size.as_slice()).map_err(|_| {
                anyhow::anyhow!(
                    "--occluder-size-m: needs three sizes x,y,z, got {}",
                    size.len()
                )
            })?;
        }
        if let Some(shapes) = &self.shapes {
            config.shapes = shapes
                .iter()
                .map(|s| {
                    Shape::from_name(s).with_context(|| format!("--shapes: unknown shape `{s}`"))
                })
                .collect::<Result<_>>()?;
        }
        if let Some(colours) = &self.colours {
            config.colours = colours
                .iter()
                .map(|c| {
                    Colour::from_name(c).with_context(|| format!("--colours: unknown colour `{c}`"))
                })
                .collect::<Result<_>>()?;
        }
        if let Some(resolution) = &self.resolution {
            config.resolution = parse_resolution(resolution)?;
        }
        if let Some(noise) = &self.depth_noise {
            config.depth_noise = parse_depth_noise(noise, config.depth_noise)?;
        }
        if let Err(e) = config.validate() {
            bail!("{e}");
        }
        Ok(config)
    }
}
