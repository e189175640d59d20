//! `SceneConfig::from_json` on arbitrary UTF-8, then `generate_scene` on whatever parses:
//! both must return `Ok` or `Err`, never panic.
#![no_main]

use circumspect_scene::{generate_scene, SceneConfig};
use libfuzzer_sys::fuzz_target;

fuzz_target!(|data: &[u8]| {
    let Ok(text) = std::str::from_utf8(data) else {
        return;
    };
    let Ok(config) = SceneConfig::from_json(text) else {
        return;
    };
    // Parsing succeeded, so the config validated: the accessors must not panic either.
    let _ = config.max_footprint_m();
    let _ = config.occluder_clearance_m();
    // Bound the work per input (physics settling dominates; views only cost memory).
    let views = config.n_views.saturating_mul(config.n_rings());
    if views > 256 || config.resolution[0] > 64 || config.resolution[1] > 64 || config.max_objects > 8 {
        return;
    }
    // Ok(scene) or Err(Unsatisfiable): both fine; a panic is the bug.
    if let Ok(scene) = generate_scene(&config, 0, 0) {
        assert!(scene.objects.len() >= config.min_objects && scene.objects.len() <= config.max_objects);
    }
});
