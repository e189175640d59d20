// Flat-colour Lambert + ambient shading of instanced meshes. One Rg32Uint target per
// pixel: x = bits of the depth along the camera's z axis (metres, f32),
// y = r | g << 8 | b << 16 | mask << 24.
//
// A render pass draws one scene for up to MAX_VIEWS views of it. Where the device has
// multiview, the host replaces VIEW_INDEX_PARAM by the `view_index` builtin and VIEW_INDEX
// by its name, and each view of the pass goes to its own array layer; otherwise a pass
// has one view and VIEW_INDEX is 0.

const AMBIENT: f32 = 0.4;
// `only_view` of an instance drawn in every view of its pass.
const ALL_VIEWS: u32 = 0xffffffffu;
const DIFFUSE: f32 = 0.6;

struct PassViews {
    // clip_from_world of each view of the pass.
    clip_from_world: array<mat4x4<f32>, MAX_VIEWS>,
};

@group(0) @binding(0) var<uniform> pass_views: PassViews;

struct VertexOut {
    @builtin(position) position: vec4<f32>,
    @location(0) depth_m: f32,
    @location(1) shade: f32,
    @location(2) @interpolate(flat) colour: u32,
};

@vertex
fn vs_main(
    @location(0) position: vec3<f32>,
    @location(1) normal: vec3<f32>,
    // The rows of the instance's world_from_mesh.
    @location(2) world_row0: vec4<f32>,
    @location(3) world_row1: vec4<f32>,
    @location(4) world_row2: vec4<f32>,
    @location(5) light_obj: vec3<f32>,
    @location(6) colour: u32,
    @location(7) only_view: u32,
    VIEW_INDEX_PARAM
) -> VertexOut {
    let p = vec4<f32>(position, 1.0);
    let world = vec4<f32>(dot(world_row0, p), dot(world_row1, p), dot(world_row2, p), 1.0);
    var clip = pass_views.clip_from_world[VIEW_INDEX] * world;
    if only_view != ALL_VIEWS && only_view != VIEW_INDEX {
        // Another view's instance: every vertex beyond the right edge, so the triangle is
        // rejected whole (never clipped).
        clip = vec4<f32>(2.0, 2.0, 0.5, 1.0);
    }
    var out: VertexOut;
    out.position = clip;
    // clip.w is z in the camera coordinate frame: the projection's last row is (0, 0, 1, 0).
    out.depth_m = clip.w;
    // Lambert + ambient per vertex, interpolated across the triangle (Gouraud).
    out.shade = AMBIENT + DIFFUSE * max(dot(normal, light_obj), 0.0);
    out.colour = colour;
    return out;
}

@fragment
fn fs_main(in: VertexOut) -> @location(0) vec2<u32> {
    let shade = in.shade;
    let albedo = vec3<f32>(
        f32(in.colour & 0xffu),
        f32((in.colour >> 8u) & 0xffu),
        f32((in.colour >> 16u) & 0xffu),
    );
    let rgb = vec3<u32>(clamp(round(albedo * shade), vec3<f32>(0.0), vec3<f32>(255.0)));
    let packed = rgb.x | (rgb.y << 8u) | (rgb.z << 16u) | (in.colour & 0xff000000u);
    return vec2<u32>(bitcast<u32>(in.depth_m), packed);
}
