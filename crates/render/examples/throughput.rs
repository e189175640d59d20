//! Quick views/s probe: `cargo run --release -p circumspect-render --example throughput -- [batch...]`.
//!
//! Prints wall-clock views/s and the process CPU time per view (all threads, the
//! rasteriser's included), which is less sensitive to other load on the machine.

use std::time::{Duration, Instant};

use circumspect_render::{Backend, Frames, RenderRequest, Renderer};
use circumspect_scene::{generate_scene, CameraRig, SceneConfig, Setup};

/// User + system CPU seconds of this process so far (Linux `/proc/self/stat`, 100 Hz
/// ticks), or `None` elsewhere.
fn cpu_seconds() -> Option<f64> {
    let stat = std::fs::read_to_string("/proc/self/stat").ok()?;
    // Fields after the parenthesised command name; utime and stime are fields 14 and 15.
    let rest = stat.rsplit_once(')')?.1;
    let fields: Vec<&str> = rest.split_whitespace().collect();
    let utime: f64 = fields.get(11)?.parse().ok()?;
    let stime: f64 = fields.get(12)?.parse().ok()?;
    Some((utime + stime) / 100.0)
}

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
    let seconds: f64 = std::env::var("THROUGHPUT_SECONDS")
        .ok()
        .and_then(|s| s.parse().ok())
        .unwrap_or(2.0);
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
        let cpu_start = cpu_seconds();
        let start = Instant::now();
        let mut views = 0;
        while start.elapsed() < Duration::from_secs_f64(seconds) {
            renderer.render_into(&rig.intrinsics, &requests, &mut frames)?;
            views += batch;
        }
        let wall = start.elapsed().as_secs_f64();
        let cpu = match (cpu_start, cpu_seconds()) {
            (Some(a), Some(b)) => format!(", {:.3} ms CPU/view", 1e3 * (b - a) / views as f64),
            _ => String::new(),
        };
        println!(
            "{batch:>4} views/submit: {:>7.0} views/s{cpu}",
            views as f64 / wall
        );
    }
    Ok(())
}
