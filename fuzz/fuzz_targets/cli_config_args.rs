//! The CLI's scene flags (`src/config_args.rs`, compiled in as a module) on an arbitrary
//! argument vector: clap parsing, then `ConfigArgs::to_config`, then `generate_scene`.
//! Every step must return `Ok` or `Err`, never panic.
//!
//! The input is split on NUL bytes into arguments (see the seeds). `--config FILE` is
//! dropped after parsing: reading arbitrary paths (`/dev/zero`) is not what is under test,
//! and `scene_config_json` covers the JSON side.
#![no_main]

use clap::Parser;
use libfuzzer_sys::fuzz_target;

#[path = "../../src/config_args.rs"]
#[allow(dead_code, missing_docs)]
mod config_args;

#[derive(Debug, Parser)]
#[command(name = "circumspect-scene-flags")]
struct Cli {
    #[command(flatten)]
    config: config_args::ConfigArgs,
}

fuzz_target!(|data: &[u8]| {
    let Ok(text) = std::str::from_utf8(data) else {
        return;
    };
    let argv = std::iter::once("circumspect").chain(text.split('\0'));
    let Ok(mut cli) = Cli::try_parse_from(argv) else {
        return;
    };
    cli.config.config = None;
    let Ok(config) = cli.config.to_config() else {
        return;
    };
    let views = config.n_views.saturating_mul(config.n_rings());
    if views > 256 || config.resolution[0] > 64 || config.resolution[1] > 64 || config.max_objects > 8 {
        return;
    }
    if let Ok(scene) = circumspect_scene::generate_scene(&config, 0, 0) {
        assert!(scene.objects.len() >= config.min_objects && scene.objects.len() <= config.max_objects);
    }
});
