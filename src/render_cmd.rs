//! `circumspect render` (contact sheets of every view of one scene) and `circumspect info`
//! (the graphics adapter and versions), plus the visible-pixel counts of `scene --visibility`.

use std::fs::File;
use std::io::BufWriter;
use std::path::{Path, PathBuf};

use anyhow::{Context, Result};
use circumspect_render::{
    visible_pixels, Backend, Frames, RenderRequest, Renderer, MASK_GROUND, MASK_OCCLUDER,
};
use circumspect_scene::{generate_scene, CameraRig, Scene, SceneConfig};

use crate::config_args::ConfigArgs;

/// Render every camera view of one scene and write contact sheets (one tile per view, in
/// view order, row-major): color.png, depth.png (turbo colour map, near = blue, far = red,
/// no hit = black; with the config's depth noise, as dump stores it) and mask.png (one
/// colour per instance id; ground dark grey, occluder light grey, background black).
#[derive(Debug, clap::Args)]
pub struct RenderArgs {
    #[command(flatten)]
    pub config: ConfigArgs,
    /// Generator seed.
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
    /// Scene index within the generator.
    #[arg(long, default_value_t = 0)]
    pub index: u64,
    /// Directory for color.png, depth.png and mask.png (created if missing).
    #[arg(long, value_name = "DIR", default_value = "render")]
    pub out: PathBuf,
    /// Graphics backend: auto (hardware first, then software Vulkan, then software GL;
    /// `CIRCUMSPECT_BACKEND` overrides it), vulkan or gl.
    #[arg(long, value_name = "auto|vulkan|gl", default_value = "auto")]
    pub backend: String,
}

/// Print the graphics adapter the renderer would use (name, backend, device type, driver)
/// and the versions of circumspect and wgpu.
#[derive(Debug, clap::Args)]
pub struct InfoArgs {
    /// Graphics backend to probe: auto, vulkan or gl.
    #[arg(long, value_name = "auto|vulkan|gl", default_value = "auto")]
    pub backend: String,
    /// Print JSON instead of text.
    #[arg(long)]
    pub json: bool,
}

fn renderer(backend: &str) -> Result<Renderer> {
    let backend: Backend = backend.parse().context("--backend")?;
    Ok(Renderer::new(backend)?)
}

fn render_rig(renderer: &mut Renderer, config: &SceneConfig, scene: &Scene) -> Result<Frames> {
    let rig = CameraRig::from_config(config);
    let requests: Vec<RenderRequest> = rig
        .views
        .iter()
        .map(|v| RenderRequest {
            scene,
            world_from_camera: v.world_from_camera,
        })
        .collect();
    Ok(renderer.render(&rig.intrinsics, &requests)?)
}

/// Visible pixel counts `[view][object id]` of every rig view of `scene`.
pub fn visible_pixels_per_view(config: &SceneConfig, scene: &Scene) -> Result<Vec<Vec<u32>>> {
    let mut renderer = renderer("auto")?;
    let frames = render_rig(&mut renderer, config, scene)?;
    Ok((0..frames.count)
        .filter_map(|v| frames.view(v))
        .map(|view| visible_pixels(view.mask, scene.objects.len()))
        .collect())
}

/// Turbo colour map (Mikhailov 2019), polynomial approximation, `t` in [0, 1].
fn turbo(t: f32) -> [u8; 3] {
    let t = t.clamp(0.0, 1.0);
    let r = 0.135_721_4
        + t * (4.615_392_6
            + t * (-42.660_32 + t * (132.131_08 + t * (-152.942_4 + t * 59.286_38))));
    let g = 0.091_402_61
        + t * (2.194_188_4
            + t * (4.842_966_6 + t * (-14.185_033 + t * (4.277_298_6 + t * 2.829_566))));
    let b = 0.106_673_3
        + t * (12.641_946 + t * (-60.582_05 + t * (110.362_77 + t * (-89.903_11 + t * 27.348_25))));
    [r, g, b].map(|c| (c.clamp(0.0, 1.0) * 255.0).round() as u8)
}

/// A distinct colour per mask value.
fn mask_colour(value: u8) -> [u8; 3] {
    match value {
        0 => [0, 0, 0],
        MASK_GROUND => [60, 60, 60],
        MASK_OCCLUDER => [150, 150, 150],
        id => {
            // Golden-angle hues, full saturation.
            let hue = (f32::from(id) * 137.508).rem_euclid(360.0) / 60.0;
            let x = 1.0 - (hue.rem_euclid(2.0) - 1.0).abs();
            let (r, g, b) = match hue as u32 {
                0 => (1.0, x, 0.0),
                1 => (x, 1.0, 0.0),
                2 => (0.0, 1.0, x),
                3 => (0.0, x, 1.0),
                4 => (x, 0.0, 1.0),
                _ => (1.0, 0.0, x),
            };
            [r, g, b].map(|c: f32| (c * 235.0 + 20.0) as u8)
        }
    }
}

/// Lay out `count` tiles of `w × h` RGB pixels in a grid with 2-pixel gaps.
fn contact_sheet(
    count: usize,
    w: usize,
    h: usize,
    pixel: impl Fn(usize, usize) -> [u8; 3],
) -> (Vec<u8>, u32, u32) {
    const GAP: usize = 2;
    let cols = (count as f64).sqrt().ceil().max(1.0) as usize;
    let rows = count.div_ceil(cols);
    let sheet_w = cols * w + (cols - 1) * GAP;
    let sheet_h = rows * h + (rows.saturating_sub(1)) * GAP;
    let mut data = vec![255u8; sheet_w * sheet_h * 3];
    for v in 0..count {
        let (x0, y0) = ((v % cols) * (w + GAP), (v / cols) * (h + GAP));
        for y in 0..h {
            for x in 0..w {
                let o = 3 * ((y0 + y) * sheet_w + x0 + x);
                data[o..o + 3].copy_from_slice(&pixel(v, y * w + x));
            }
        }
    }
    (data, sheet_w as u32, sheet_h as u32)
}

fn write_png(path: &Path, rgb: &[u8], width: u32, height: u32) -> Result<()> {
    let file = File::create(path).with_context(|| format!("cannot create {}", path.display()))?;
    let mut encoder = png::Encoder::new(BufWriter::new(file), width, height);
    encoder.set_color(png::ColorType::Rgb);
    encoder.set_depth(png::BitDepth::Eight);
    let mut writer = encoder
        .write_header()
        .with_context(|| format!("writing {}", path.display()))?;
    writer
        .write_image_data(rgb)
        .with_context(|| format!("writing {}", path.display()))?;
    writer
        .finish()
        .with_context(|| format!("writing {}", path.display()))?;
    Ok(())
}

pub fn run(args: &RenderArgs) -> Result<()> {
    let config = args.config.to_config()?;
    let scene = generate_scene(&config, args.seed, args.index)
        .with_context(|| format!("generating scene {} of seed {}", args.index, args.seed))?;
    let mut renderer = renderer(&args.backend)?;
    let info = renderer.adapter_info().clone();
    crate::print_stdout(&format!(
        "adapter: {} ({}, {}, driver {} {})",
        info.name, info.backend, info.device_type, info.driver, info.driver_info
    ))?;
    let mut frames = render_rig(&mut renderer, &config, &scene)?;
    let rig = CameraRig::from_config(&config);
    let views: Vec<(&Scene, usize)> = (0..rig.views.len()).map(|v| (&scene, v)).collect();
    circumspect_episode::add_depth_noise(&rig, &views, &mut frames)?;
    std::fs::create_dir_all(&args.out)
        .with_context(|| format!("--out: cannot create {}", args.out.display()))?;
    let (w, h, n) = (frames.width as usize, frames.height as usize, frames.count);
    let px = w * h;

    let (rgb, sw, sh) = contact_sheet(n, w, h, |v, i| {
        let o = 3 * (v * px + i);
        [frames.rgb[o], frames.rgb[o + 1], frames.rgb[o + 2]]
    });
    write_png(&args.out.join("color.png"), &rgb, sw, sh)?;

    let hits = frames.depth_m.iter().copied().filter(|z| *z > 0.0);
    let (near, far) = hits.fold((f32::INFINITY, 0.0f32), |(lo, hi), z| {
        (lo.min(z), hi.max(z))
    });
    let span = (far - near).max(1e-6);
    let (depth, _, _) = contact_sheet(n, w, h, |v, i| {
        let z = frames.depth_m[v * px + i];
        if z > 0.0 {
            turbo((z - near) / span)
        } else {
            [0, 0, 0]
        }
    });
    write_png(&args.out.join("depth.png"), &depth, sw, sh)?;

    let (mask, _, _) = contact_sheet(n, w, h, |v, i| mask_colour(frames.mask[v * px + i]));
    write_png(&args.out.join("mask.png"), &mask, sw, sh)?;
    crate::print_stdout(&format!(
        "wrote {n} views ({w}x{h}) of scene {} (seed {}, {} objects{}) to {}: color.png, depth.png (turbo, {near:.2} m blue .. {far:.2} m red), mask.png",
        args.index,
        args.seed,
        scene.objects.len(),
        if scene.occluder.is_some() { ", occluder" } else { "" },
        args.out.display()
    ))?;
    Ok(())
}

pub fn run_info(args: &InfoArgs) -> Result<()> {
    let renderer = renderer(&args.backend)?;
    let info = renderer.adapter_info();
    if args.json {
        let doc = serde_json::json!({
            "circumspect": env!("CARGO_PKG_VERSION"),
            "wgpu": circumspect_render::WGPU_VERSION,
            "adapter": info,
        });
        crate::print_stdout(&serde_json::to_string_pretty(&doc)?)?;
    } else {
        let lines = [
            format!("circumspect {}", env!("CARGO_PKG_VERSION")),
            format!("wgpu        {}", circumspect_render::WGPU_VERSION),
            format!("adapter     {}", info.name),
            format!("backend     {}", info.backend),
            format!(
                "device type {}{}",
                info.device_type,
                if info.software { " (software)" } else { "" }
            ),
            format!("driver      {} {}", info.driver, info.driver_info),
            format!(
                "views/pass  {}{}",
                info.views_per_pass,
                if info.views_per_pass > 1 {
                    " (multiview)"
                } else {
                    ""
                }
            ),
        ];
        crate::print_stdout(&lines.join("\n"))?;
    }
    Ok(())
}
