//! Quick views/s probe: `cargo run --release -p circumspect-render --example throughput -- [batch...]`.

use std::time::{Duration, Instant};

use circumspect_render::{Backend, Frames, RenderRequest, Renderer};
use circumspect_scene::{generate_scene, CameraRig, SceneConfig, Setup};

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let batches: Vec<usize> = std::env::args()
        .skip(1)
        .filter_map(|a| a.parse().ok())
        .collect();
    let batches = if batches.is_empty() {
        vec![1, 36, 64, 256]
    } else {
        batches
    };
    let mut scenes = Vec::new();
    for setup in [Setup::Plain, Setup::Occluder] {
        let config = SceneConfig {
            setup,
            ..SceneConfig::default()
        };
        for index in 0..4 {
            scenes.push(generate_scene(&config, 0, index)?);
        }
    }
    let rig = CameraRig::from_config(&SceneConfig::default());
    let mut renderer = Renderer::new(Backend::Auto)?;
    println!("{:?}", renderer.adapter_info());
    let mut frames = Frames::default();
    for batch in batches {
        let requests: Vec<RenderRequest> = (0..batch)
            .map(|i| RenderRequest {
                scene: &scenes[i % scenes.len()],
                world_from_camera: rig.views[(i * 5) % rig.views.len()].world_from_camera,
            })
            .collect();
        renderer.render_into(&rig.intrinsics, &requests, &mut frames)?;
        let start = Instant::now();
        let mut views = 0;
        while start.elapsed() < Duration::from_secs(2) {
            renderer.render_into(&rig.intrinsics, &requests, &mut frames)?;
            views += batch;
        }
        println!(
            "{batch:>4} views/submit: {:>7.0} views/s",
            views as f64 / start.elapsed().as_secs_f64()
        );
    }
    Ok(())
}
