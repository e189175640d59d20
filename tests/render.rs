//! Integration tests of the render crate against independent references: parry ray casts
//! through pixel centres (depth, instance mask, shading), the other graphics backend,
//! and the renderer itself (determinism, batching, bad input).

use std::sync::{Mutex, OnceLock};

use circumspect_render::{
    visible_pixels, Backend, Frames, RenderError, RenderRequest, Renderer, GROUND_RADIUS_M,
    LANES_ENV, MASK_GROUND, MASK_OCCLUDER, MAX_LANES, MAX_OBJECTS,
};
use circumspect_scene::parry::query::Ray;
use circumspect_scene::{
    generate_scene, CameraRig, DepthNoise, Intrinsics, Mat4, Scene, SceneConfig, SceneError, Setup,
    Vec2, Vec3, ViewPose,
};

/// One renderer for the whole test binary (device creation and shader compilation are the
/// slow part on the software adapter). Tests lock it in turn.
fn shared_renderer() -> &'static Mutex<Renderer> {
    static RENDERER: OnceLock<Mutex<Renderer>> = OnceLock::new();
    RENDERER.get_or_init(|| {
        let renderer =
            Renderer::new(Backend::Auto).expect("no graphics adapter: install mesa-vulkan-drivers");
        eprintln!(
            "render tests run on {:?}, {} lane(s)",
            renderer.adapter_info(),
            renderer.lanes()
        );
        Mutex::new(renderer)
    })
}

/// Render on the shared renderer (also used by the label tests).
pub(crate) fn render(intrinsics: &Intrinsics, requests: &[RenderRequest<'_>]) -> Frames {
    let mut renderer = shared_renderer()
        .lock()
        .unwrap_or_else(std::sync::PoisonError::into_inner);
    renderer.render(intrinsics, requests).unwrap()
}

fn config(setup: Setup) -> SceneConfig {
    SceneConfig {
        setup,
        ..SceneConfig::default()
    }
}

/// Scenes of both setups.
fn scenes() -> Vec<(SceneConfig, Scene)> {
    let mut out = Vec::new();
    for setup in [Setup::Plain, Setup::Occluder] {
        let config = config(setup);
        for index in 0..3 {
            out.push((config.clone(), generate_scene(&config, 11, index).unwrap()));
        }
    }
    out
}

/// Ring views plus arbitrary poses: higher, closer, off-centre targets.
fn poses(config: &SceneConfig) -> Vec<Mat4> {
    let rig = CameraRig::from_config(config);
    let mut poses: Vec<Mat4> = rig
        .views
        .iter()
        .step_by(3)
        .map(|v| v.world_from_camera)
        .collect();
    for (eye, target) in [
        (Vec3::new(0.3, -0.9, 1.4), Vec3::new(0.1, 0.1, 0.0)),
        (Vec3::new(-0.7, 0.5, 0.35), Vec3::new(0.2, -0.1, 0.05)),
        (Vec3::new(1.1, 1.1, 0.6), Vec3::new(-0.2, 0.0, 0.1)),
    ] {
        poses.push(ViewPose::look_at(eye, target).world_from_camera);
    }
    poses
}

/// The reference hit of a ray: camera-frame depth, mask label and world normal.
#[derive(Debug, Clone, Copy)]
struct Hit {
    depth_m: f32,
    label: u8,
    normal_world: Vec3,
}

/// Nearest hit of the ray through pixel-centre coordinates `uv`, by parry ray casts
/// against the exact settled shapes, the occluder box and the ground disk. `None` for sky;
/// `Err(())` for a ray that meets the ground plane within 2 cm of the disk rim (the
/// rendered disk is a 64-gon, the reference a circle).
fn reference_hit(
    scene: &Scene,
    k: &Intrinsics,
    world_from_camera: Mat4,
    uv: Vec2,
) -> Result<Option<Hit>, ()> {
    let ray_camera = k.unproject(uv);
    let length = ray_camera.length();
    let origin = world_from_camera.w_axis.truncate();
    let dir = world_from_camera.transform_vector3(ray_camera / length);
    let ray = Ray::new(origin, dir);
    // toi is in metres along the unit ray; camera z = toi * (ray_camera.z / |ray_camera|).
    let to_depth = |toi: f32| toi / length;
    let mut best: Option<(f32, u8, Vec3)> = None;
    let consider = |best: &mut Option<(f32, u8, Vec3)>, toi: f32, label: u8, normal: Vec3| {
        if best.is_none_or(|(t, _, _)| toi < t) {
            *best = Some((toi, label, normal));
        }
    };
    for o in &scene.objects {
        let (shape, pose) = o.world_shape();
        if let Some(hit) = shape.cast_ray_and_get_normal(&pose, &ray, 100.0, true) {
            consider(&mut best, hit.time_of_impact, (o.id + 1) as u8, hit.normal);
        }
    }
    if let Some(occ) = &scene.occluder {
        let (shape, pose) = occ.world_shape();
        if let Some(hit) = shape.cast_ray_and_get_normal(&pose, &ray, 100.0, true) {
            consider(&mut best, hit.time_of_impact, MASK_OCCLUDER, hit.normal);
        }
    }
    if dir.z < 0.0 {
        let toi = -origin.z / dir.z;
        let p = origin + toi * dir;
        let r = p.x.hypot(p.y);
        if (r - GROUND_RADIUS_M).abs() < 0.02 && best.is_none_or(|(t, _, _)| toi < t) {
            return Err(());
        }
        if r <= GROUND_RADIUS_M {
            consider(&mut best, toi, MASK_GROUND, Vec3::Z);
        }
    }
    Ok(best.map(|(toi, label, normal_world)| Hit {
        depth_m: to_depth(toi),
        label,
        normal_world,
    }))
}

/// Whether the rendered mask has a different label within one pixel (8-neighbourhood).
fn near_silhouette(mask: &[u8], w: usize, h: usize, x: usize, y: usize) -> bool {
    let centre = mask[y * w + x];
    (y.saturating_sub(1)..=(y + 1).min(h - 1))
        .any(|yy| (x.saturating_sub(1)..=(x + 1).min(w - 1)).any(|xx| mask[yy * w + xx] != centre))
}

#[derive(Debug, Default)]
struct OracleStats {
    object_pixels: usize,
    depth_within_1cm: usize,
    labelled: usize,
    label_agrees: usize,
    interior_labelled: usize,
    interior_agrees: usize,
    shaded: usize,
    shade_within: usize,
    hue_checked: usize,
    hue_ok: usize,
}

#[test]
fn render_matches_parry_ray_casts_in_depth_mask_and_shading() {
    let light = Vec3::from_array(circumspect_render::LIGHT_TOWARDS_WORLD).normalize();
    let mut stats = OracleStats::default();
    let mut views = 0;
    for (config, scene) in scenes() {
        let k = CameraRig::from_config(&config).intrinsics;
        let poses = poses(&config);
        let requests: Vec<RenderRequest> = poses
            .iter()
            .map(|&world_from_camera| RenderRequest {
                scene: &scene,
                world_from_camera,
            })
            .collect();
        let frames = render(&k, &requests);
        let (w, h) = (k.width as usize, k.height as usize);
        for (v, &pose) in poses.iter().enumerate() {
            views += 1;
            let view = frames.view(v).unwrap();
            // Every second pixel in both directions, shifted per view.
            for y in (v % 2..h).step_by(2) {
                for x in ((v / 2) % 2..w).step_by(2) {
                    let uv = Vec2::new(x as f32 + 0.5, y as f32 + 0.5);
                    let Ok(hit) = reference_hit(&scene, &k, pose, uv) else {
                        continue;
                    };
                    let i = y * w + x;
                    let expected_label = hit.map_or(0, |h| h.label);
                    stats.labelled += 1;
                    stats.label_agrees += usize::from(view.mask[i] == expected_label);
                    if !near_silhouette(view.mask, w, h, x, y) {
                        stats.interior_labelled += 1;
                        stats.interior_agrees += usize::from(view.mask[i] == expected_label);
                    }
                    let Some(hit) = hit else {
                        assert_eq!(view.depth_m[i], 0.0, "sky pixel with depth");
                        continue;
                    };
                    if hit.label == MASK_GROUND || hit.label == MASK_OCCLUDER {
                        continue;
                    }
                    stats.object_pixels += 1;
                    stats.depth_within_1cm +=
                        usize::from((view.depth_m[i] - hit.depth_m).abs() <= 0.01);
                    if view.mask[i] != hit.label || near_silhouette(view.mask, w, h, x, y) {
                        continue;
                    }
                    // Colour = albedo × (0.4 + 0.6 max(0, n·l)), rounded.
                    let albedo = scene.objects[(hit.label - 1) as usize]
                        .colour
                        .rgb()
                        .map(f32::from);
                    let rgb = [0, 1, 2].map(|c| f32::from(view.rgb[3 * i + c]));
                    let shade = rgb.iter().sum::<f32>() / albedo.iter().sum::<f32>();
                    stats.hue_checked += 1;
                    stats.hue_ok +=
                        usize::from((0..3).all(|c| (rgb[c] - albedo[c] * shade).abs() <= 2.0));
                    let expected_shade = 0.4 + 0.6 * hit.normal_world.dot(light).max(0.0);
                    stats.shaded += 1;
                    stats.shade_within += usize::from((shade - expected_shade).abs() <= 0.06);
                }
            }
        }
    }
    eprintln!("oracle over {views} views: {stats:?}");
    let ratio = |a: usize, b: usize| a as f64 / b as f64;
    assert!(
        stats.object_pixels > 5_000,
        "too few object pixels sampled: {stats:?}"
    );
    // Tessellation allowance: curved surfaces straddle the exact surface by at most
    // ~2.5 mm radially (sphere and capsule 16-gons, cylinder and cone 24-gons, equal-area
    // radius); along a grazing ray that grows as 1/cos(incidence), so pixels right at a
    // silhouette may be off by more than 1 cm, or hit what is behind.
    assert!(
        ratio(stats.depth_within_1cm, stats.object_pixels) >= 0.99,
        "depth: {stats:?}"
    );
    // Labels over all sampled pixels, silhouettes included.
    assert!(
        ratio(stats.label_agrees, stats.labelled) >= 0.99,
        "mask: {stats:?}"
    );
    // Away from silhouettes (no other label within one pixel), where the tessellation
    // cannot move the boundary across a pixel centre, labels must be all but exact.
    assert!(
        ratio(stats.interior_agrees, stats.interior_labelled) >= 0.999,
        "mask interior: {stats:?}"
    );
    // Colour is the catalog albedo times one shade factor (hue kept, ±2 levels for
    // rounding), and the shade matches Lambert + ambient for the exact normal within 0.06
    // (shading is computed at the mesh vertices and interpolated across facets).
    assert!(
        ratio(stats.hue_ok, stats.hue_checked) >= 0.99,
        "hue: {stats:?}"
    );
    assert!(
        ratio(stats.shade_within, stats.shaded) >= 0.95,
        "shade: {stats:?}"
    );
}

#[test]
fn ground_and_occluder_depth_match_parry_ray_casts() {
    // Planar surfaces: the rasteriser interpolates camera z (clip w) exactly along a plane,
    // so the rendered depth is the ray-cast depth up to f32 rounding (~1e-6 relative at
    // depths of at most ~5 m, about 5 µm). 0.5 mm leaves room for that and is far below
    // what a misplaced plane or box gives (the tessellated objects' 1 cm does not apply).
    const PLANAR_DEPTH_TOL_M: f32 = 0.0005;
    let (mut ground, mut ground_ok, mut occluder, mut occluder_ok) = (0, 0, 0, 0);
    let mut worst_m: f32 = 0.0;
    for (config, scene) in scenes()
        .into_iter()
        .filter(|(c, _)| c.setup == Setup::Occluder)
    {
        let k = CameraRig::from_config(&config).intrinsics;
        let poses = poses(&config);
        let frames = render(&k, &requests_for(&scene, &poses));
        let (w, h) = (k.width as usize, k.height as usize);
        for (v, &pose) in poses.iter().enumerate() {
            let view = frames.view(v).unwrap();
            for y in 0..h {
                for x in 0..w {
                    let uv = Vec2::new(x as f32 + 0.5, y as f32 + 0.5);
                    let Ok(Some(hit)) = reference_hit(&scene, &k, pose, uv) else {
                        continue;
                    };
                    let i = y * w + x;
                    // Where the rendered label is the reference's away from any silhouette
                    // (the label test above covers the boundaries).
                    if view.mask[i] != hit.label || near_silhouette(view.mask, w, h, x, y) {
                        continue;
                    }
                    let error = (view.depth_m[i] - hit.depth_m).abs();
                    let ok = usize::from(error <= PLANAR_DEPTH_TOL_M);
                    let (n, n_ok) = match hit.label {
                        MASK_GROUND => (&mut ground, &mut ground_ok),
                        MASK_OCCLUDER => (&mut occluder, &mut occluder_ok),
                        _ => continue,
                    };
                    *n += 1;
                    *n_ok += ok;
                    worst_m = worst_m.max(error);
                }
            }
        }
    }
    eprintln!(
        "planar depth: ground {ground_ok}/{ground}, occluder {occluder_ok}/{occluder}, worst {worst_m} m"
    );
    assert!(
        ground > 10_000 && occluder > 1_000,
        "too few pixels sampled"
    );
    assert_eq!(ground_ok, ground, "ground depth off by up to {worst_m} m");
    assert_eq!(
        occluder_ok, occluder,
        "occluder depth off by up to {worst_m} m"
    );
}

fn requests_for<'a>(scene: &'a Scene, poses: &[Mat4]) -> Vec<RenderRequest<'a>> {
    poses
        .iter()
        .map(|&world_from_camera| RenderRequest {
            scene,
            world_from_camera,
        })
        .collect()
}

#[test]
fn same_input_gives_identical_bytes_on_same_and_fresh_renderer() {
    let config = config(Setup::Occluder);
    let scene = generate_scene(&config, 3, 1).unwrap();
    let rig = CameraRig::from_config(&config);
    let poses: Vec<Mat4> = rig.views.iter().map(|v| v.world_from_camera).collect();
    let requests = requests_for(&scene, &poses);
    let a = render(&rig.intrinsics, &requests);
    let b = render(&rig.intrinsics, &requests);
    assert_eq!(a, b, "same renderer, same input, different bytes");
    let backend = shared_renderer()
        .lock()
        .unwrap_or_else(std::sync::PoisonError::into_inner)
        .adapter_info()
        .backend
        .clone();
    let backend = if backend == "gl" {
        Backend::Gl
    } else {
        Backend::Vulkan
    };
    let mut fresh = Renderer::new(backend).unwrap();
    let c = fresh.render(&rig.intrinsics, &requests).unwrap();
    assert_eq!(a, c, "fresh renderer gives different bytes");
}

#[test]
fn software_adapters_draw_on_one_lane_per_core() {
    let renderer = shared_renderer()
        .lock()
        .unwrap_or_else(std::sync::PoisonError::into_inner);
    let cores = std::thread::available_parallelism().map_or(1, std::num::NonZeroUsize::get);
    // A lane count set by the user is what the renderer opens (it accepted the value).
    let expected = if let Ok(value) = std::env::var(LANES_ENV) {
        value.trim().parse().unwrap()
    } else if renderer.adapter_info().software {
        cores.min(MAX_LANES)
    } else {
        1
    };
    assert_eq!(renderer.lanes(), expected);
}

/// Whether this is a CI run (`CI` set to 1, true or yes), where both backends are
/// installed (Vulkan on lavapipe, GL on llvmpipe).
fn in_ci() -> bool {
    std::env::var("CI").is_ok_and(|v| {
        ["1", "true", "yes"]
            .iter()
            .any(|yes| v.trim().eq_ignore_ascii_case(yes))
    })
}

/// For a test that cannot run here: a failure in CI (what it needs is installed there, so
/// its absence is a fault), otherwise a note on stderr saying why it was skipped.
fn skip_outside_ci(test: &str, reason: &str) {
    assert!(!in_ci(), "{test} cannot run in CI: {reason}");
    eprintln!("SKIPPED {test}: {reason}");
}

/// With more than one lane (a software adapter on a multi-core machine) the 40 views below
/// are split over devices; the bytes must still match lone renders.
#[test]
fn batched_render_equals_one_view_per_call() {
    let mut batch_scenes = Vec::new();
    for setup in [Setup::Plain, Setup::Occluder] {
        let config = config(setup);
        batch_scenes.push(generate_scene(&config, 5, 0).unwrap());
        batch_scenes.push(generate_scene(&config, 5, 1).unwrap());
    }
    let config = SceneConfig::default();
    let rig = CameraRig::from_config(&config);
    // 40 views mixing four scenes and ring poses.
    let requests: Vec<RenderRequest> = (0..40)
        .map(|i| RenderRequest {
            scene: &batch_scenes[i % 4],
            world_from_camera: rig.views[(7 * i) % 36].world_from_camera,
        })
        .collect();
    let batched = render(&rig.intrinsics, &requests);
    // Every view is rasterised on its own layer in the same coordinates with the same
    // arithmetic (alone or sharing a multiview pass with views of its scene), so a view's
    // bytes do not depend on what else is in the batch: exact equality, bit for bit.
    for (v, request) in requests.iter().enumerate() {
        let single = render(&rig.intrinsics, std::slice::from_ref(request));
        let (a, b) = (batched.view(v).unwrap(), single.view(0).unwrap());
        assert_eq!(a.mask, b.mask, "view {v}: mask differs from a lone render");
        assert_eq!(a.rgb, b.rgb, "view {v}: colour differs from a lone render");
        let bits = |d: &[f32]| d.iter().map(|x| x.to_bits()).collect::<Vec<_>>();
        assert_eq!(
            bits(a.depth_m),
            bits(b.depth_m),
            "view {v}: depth differs from a lone render"
        );
    }
}

#[test]
fn views_cut_by_the_image_border_batch_like_lone_views() {
    // Close-ups cut objects at the image border (a multiview pass must not hold them: the
    // software rasteriser loses the layer of clipped triangles), mixed in one batch with
    // ring views of the same scene that share passes.
    let config = config(Setup::Occluder);
    let scene = generate_scene(&config, 9, 0).unwrap();
    let rig = CameraRig::from_config(&config);
    let mut poses: Vec<Mat4> = Vec::new();
    for (i, view) in rig.views.iter().enumerate().step_by(2) {
        poses.push(view.world_from_camera);
        // A close-up that an object fills and overflows.
        let object = &scene.objects[i % scene.objects.len()];
        let centre = Vec3::from_array(object.position_world);
        let a = i as f32 * 0.17;
        let offset = Vec3::new(a.cos(), a.sin(), 0.8) * (0.9 * object.size_m);
        poses.push(ViewPose::look_at(centre + offset, centre).world_from_camera);
    }
    let requests = requests_for(&scene, &poses);
    let batched = render(&rig.intrinsics, &requests);
    let (w, h) = (
        rig.intrinsics.width as usize,
        rig.intrinsics.height as usize,
    );
    let mut cut_views = 0;
    for (v, request) in requests.iter().enumerate() {
        let single = render(&rig.intrinsics, std::slice::from_ref(request));
        let (a, b) = (batched.view(v).unwrap(), single.view(0).unwrap());
        let on_border =
            |i: usize| i.is_multiple_of(w) || i % w == w - 1 || i / w == 0 || i / w == h - 1;
        let is_object = |m: u8| (1..=MAX_OBJECTS as u8).contains(&m);
        cut_views += usize::from((0..w * h).any(|i| on_border(i) && is_object(a.mask[i])));
        assert_eq!(a.mask, b.mask, "view {v}: mask differs from a lone render");
        assert_eq!(a.rgb, b.rgb, "view {v}: colour differs from a lone render");
        assert!(
            a.depth_m
                .iter()
                .zip(b.depth_m)
                .all(|(x, y)| x.to_bits() == y.to_bits()),
            "view {v}: depth differs from a lone render"
        );
    }
    assert!(
        cut_views >= 10,
        "only {cut_views} views have an object on the image border"
    );
}

#[test]
fn vulkan_and_gl_give_the_same_images() {
    let vulkan = Renderer::new(Backend::Vulkan);
    let gl = Renderer::new(Backend::Gl);
    let (mut vulkan, mut gl) = match (vulkan, gl) {
        (Ok(v), Ok(g)) => (v, g),
        (v, g) => {
            skip_outside_ci(
                "vulkan_and_gl_give_the_same_images",
                &format!(
                    "needs both backends; vulkan: {}, gl: {}",
                    v.map_or_else(|e| e.to_string(), |r| r.adapter_info().name.clone()),
                    g.map_or_else(|e| e.to_string(), |r| r.adapter_info().name.clone())
                ),
            );
            return;
        }
    };
    eprintln!(
        "comparing {:?} with {:?}",
        vulkan.adapter_info(),
        gl.adapter_info()
    );
    for setup in [Setup::Plain, Setup::Occluder] {
        let config = config(setup);
        let scene = generate_scene(&config, 21, 0).unwrap();
        let rig = CameraRig::from_config(&config);
        let poses: Vec<Mat4> = rig.views.iter().map(|v| v.world_from_camera).collect();
        let requests = requests_for(&scene, &poses);
        let a = vulkan.render(&rig.intrinsics, &requests).unwrap();
        let b = gl.render(&rig.intrinsics, &requests).unwrap();
        let total = a.mask.len();
        let mask_diff = a.mask.iter().zip(&b.mask).filter(|(x, y)| x != y).count();
        let same_label = |i: usize| a.mask[i] == b.mask[i];
        let depth_diff = (0..total)
            .filter(|&i| same_label(i) && (a.depth_m[i] - b.depth_m[i]).abs() > 1e-4)
            .count();
        let rgb_diff = (0..total)
            .filter(|&i| {
                same_label(i) && (0..3).any(|c| a.rgb[3 * i + c].abs_diff(b.rgb[3 * i + c]) > 2)
            })
            .count();
        eprintln!("{setup:?}: vulkan vs gl over {total} pixels: mask {mask_diff}, depth {depth_diff}, rgb {rgb_diff} differ");
        // Tolerance: different rasterisers may flip pixel centres that lie (within float
        // rounding) on an edge; depth within 0.1 mm and colour within 2 levels elsewhere.
        assert!(
            mask_diff * 1_000 <= total,
            "{setup:?}: mask differs in {mask_diff} of {total}"
        );
        assert!(
            depth_diff * 1_000 <= total,
            "{setup:?}: depth differs in {depth_diff} of {total}"
        );
        assert!(
            rgb_diff * 1_000 <= total,
            "{setup:?}: colour differs in {rgb_diff} of {total}"
        );
    }
}

#[test]
fn occluder_hides_objects_from_some_views_and_counts_match_the_mask() {
    let config = config(Setup::Occluder);
    let rig = CameraRig::from_config(&config);
    let mut hidden_somewhere = false;
    for index in 0..4 {
        let scene = generate_scene(&config, 2, index).unwrap();
        let poses: Vec<Mat4> = rig.views.iter().map(|v| v.world_from_camera).collect();
        let frames = render(&rig.intrinsics, &requests_for(&scene, &poses));
        let counts: Vec<Vec<u32>> = (0..frames.count)
            .map(|v| visible_pixels(frames.view(v).unwrap().mask, scene.objects.len()))
            .collect();
        for v in 0..frames.count {
            let mask = frames.view(v).unwrap().mask;
            assert!(
                mask.contains(&MASK_OCCLUDER),
                "view {v}: occluder not visible"
            );
            for id in 0..scene.objects.len() {
                let direct = mask.iter().filter(|&&m| m == (id + 1) as u8).count() as u32;
                assert_eq!(counts[v][id], direct);
            }
        }
        for id in 0..scene.objects.len() {
            let max = counts.iter().map(|c| c[id]).max().unwrap_or(0);
            let min = counts.iter().map(|c| c[id]).min().unwrap_or(0);
            assert!(
                max > 20,
                "scene {index}: object {id} never clearly visible ({max} px)"
            );
            hidden_somewhere |= min * 4 < max;
        }
    }
    assert!(
        hidden_somewhere,
        "the occluder never hides any object substantially"
    );
}

#[test]
fn bad_input_gives_render_errors_not_panics() {
    let config = SceneConfig::default();
    let scene = generate_scene(&config, 0, 0).unwrap();
    let rig = CameraRig::from_config(&config);
    let good = RenderRequest {
        scene: &scene,
        world_from_camera: rig.views[0].world_from_camera,
    };
    let mut renderer = shared_renderer()
        .lock()
        .unwrap_or_else(std::sync::PoisonError::into_inner);
    assert!(matches!(
        renderer.render(&rig.intrinsics, &[]),
        Err(RenderError::EmptyRequest)
    ));
    let zero_width = Intrinsics {
        width: 0,
        ..rig.intrinsics
    };
    assert!(matches!(
        renderer.render(&zero_width, &[good]),
        Err(RenderError::InvalidIntrinsics { field: "width", .. })
    ));
    let huge = Intrinsics {
        height: 1 << 20,
        ..rig.intrinsics
    };
    assert!(matches!(
        renderer.render(&huge, &[good]),
        Err(RenderError::InvalidIntrinsics {
            field: "height",
            ..
        })
    ));
    let nan_focal = Intrinsics {
        fx: f32::NAN,
        ..rig.intrinsics
    };
    assert!(matches!(
        renderer.render(&nan_focal, &[good]),
        Err(RenderError::InvalidIntrinsics { field: "fx", .. })
    ));
    let mut nan_pose = good;
    nan_pose.world_from_camera.w_axis.x = f32::NAN;
    assert!(matches!(
        renderer.render(&rig.intrinsics, &[good, nan_pose]),
        Err(RenderError::InvalidPose { request: 1, .. })
    ));
    // In a batch split over lanes, the index is still the batch's: the bad pose sits in
    // the last lane's run whatever the lane count.
    let mut long = vec![good; 11];
    long.push(nan_pose);
    assert!(
        matches!(
            renderer.render(&rig.intrinsics, &long),
            Err(RenderError::InvalidPose { request: 11, .. })
        ),
        "lanes: {}",
        renderer.lanes()
    );
    let singular = RenderRequest {
        world_from_camera: Mat4::ZERO,
        ..good
    };
    assert!(matches!(
        renderer.render(&rig.intrinsics, &[singular]),
        Err(RenderError::InvalidPose { .. })
    ));
    let mut broken = scene.clone();
    broken.objects[0].size_m = -1.0;
    let bad_scene = RenderRequest {
        scene: &broken,
        ..good
    };
    assert!(matches!(
        renderer.render(&rig.intrinsics, &[bad_scene]),
        Err(RenderError::InvalidScene {
            request: 0,
            object: 0,
            ..
        })
    ));
    // The renderer still works after rejected calls.
    let frames = renderer.render(&rig.intrinsics, &[good]).unwrap();
    assert_eq!(frames.count, 1);
    assert!(frames.view(1).is_none());
    drop(renderer);
    assert!(matches!(
        "metal".parse::<Backend>(),
        Err(RenderError::UnknownBackend { .. })
    ));
    assert_eq!("GL".parse::<Backend>().unwrap(), Backend::Gl);
    let mut depth = frames.depth_m.clone();
    assert!(matches!(
        DepthNoise::default().apply(&mut depth, 64, 64, 0),
        Err(SceneError::DepthShape { .. })
    ));
}

#[test]
fn depth_noise_is_seeded_and_keeps_sky_empty() {
    let config = SceneConfig::default();
    let scene = generate_scene(&config, 0, 1).unwrap();
    let rig = CameraRig::from_config(&config);
    let frames = render(
        &rig.intrinsics,
        &requests_for(&scene, &[rig.views[4].world_from_camera]),
    );
    let (w, h) = (frames.width as usize, frames.height as usize);
    let noise = DepthNoise::default();
    let mut a = frames.depth_m.clone();
    let mut b = frames.depth_m.clone();
    noise.apply(&mut a, w, h, 9).unwrap();
    noise.apply(&mut b, w, h, 9).unwrap();
    assert_eq!(a, b);
    let mut changed = 0;
    for (clean, noisy) in frames.depth_m.iter().zip(&a) {
        if *clean == 0.0 {
            assert_eq!(*noisy, 0.0);
        } else if *noisy != 0.0 {
            // Within 5 σ(z) plus one quantisation step.
            let sigma = noise.sigma_a_m + noise.sigma_b_per_m * clean * clean;
            assert!(
                (noisy - clean).abs() < 5.0 * sigma + noise.quantisation_m,
                "{clean} -> {noisy}"
            );
            changed += usize::from(noisy != clean);
        }
    }
    assert!(changed > w * h / 4);
}
