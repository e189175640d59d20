//! `circumspect scene`: one scene's ground truth, cameras and labels as JSON.

use anyhow::{Context, Result};
use circumspect_scene::{generate_scene, CameraRig, Scene, SceneConfig, ViewLabels};
use serde::Serialize;

use crate::config_args::ConfigArgs;

/// Print one scene's ground truth as JSON: objects, rests_on pairs, occluder, and per view
/// the camera pose, intrinsics and per-object labels.
#[derive(Debug, clap::Args)]
pub struct SceneArgs {
    #[command(flatten)]
    pub config: ConfigArgs,
    /// Generator seed.
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
    /// Scene index within the generator.
    #[arg(long, default_value_t = 0)]
    pub index: u64,
    /// Also render every view and add each object's visible pixel count (needs a graphics adapter).
    #[arg(long)]
    pub visibility: bool,
    /// Indent the JSON.
    #[arg(long)]
    pub pretty: bool,
}

#[derive(Serialize)]
struct ObjectInView {
    id: usize,
    position_camera_base: [f32; 3],
    uv: [f32; 2],
    in_frame: bool,
    #[serde(skip_serializing_if = "Option::is_none")]
    visible_pixels: Option<u32>,
}

#[derive(Serialize)]
struct ViewJson {
    view: usize,
    world_from_camera: [[f32; 4]; 4],
    #[serde(rename = "K")]
    k: [[f32; 3]; 3],
    objects: Vec<ObjectInView>,
}

#[derive(Serialize)]
struct SceneJson<'a> {
    config: &'a SceneConfig,
    #[serde(flatten)]
    scene: &'a Scene,
    views: Vec<ViewJson>,
}

/// The JSON document of `circumspect scene` (visible counts optional, `[view][object]`).
pub fn scene_json(
    config: &SceneConfig,
    scene: &Scene,
    visible: Option<&[Vec<u32>]>,
    pretty: bool,
) -> Result<String> {
    let rig = CameraRig::from_config(config);
    let views = (0..rig.views.len())
        .map(|v| {
            let labels = ViewLabels::compute(scene, &rig, v)?;
            Ok(ViewJson {
                view: v,
                world_from_camera: rig.views[v].world_from_camera_rows(),
                k: rig.intrinsics.k_rows(),
                objects: labels
                    .objects
                    .into_iter()
                    .map(|o| ObjectInView {
                        id: o.id,
                        position_camera_base: o.position_camera_base,
                        uv: o.uv,
                        in_frame: o.in_frame,
                        visible_pixels: visible.map(|vis| vis[v][o.id]),
                    })
                    .collect(),
            })
        })
        .collect::<Result<Vec<_>>>()?;
    let doc = SceneJson {
        config,
        scene,
        views,
    };
    Ok(if pretty {
        serde_json::to_string_pretty(&doc)?
    } else {
        serde_json::to_string(&doc)?
    })
}

pub fn run(args: &SceneArgs) -> Result<()> {
    let config = args.config.to_config()?;
    let scene = generate_scene(&config, args.seed, args.index)
        .with_context(|| format!("generating scene {} of seed {}", args.index, args.seed))?;
    let visible = if args.visibility {
        Some(crate::render_cmd::visible_pixels_per_view(&config, &scene)?)
    } else {
        None
    };
    println!(
        "{}",
        scene_json(&config, &scene, visible.as_deref(), args.pretty)?
    );
    Ok(())
}
