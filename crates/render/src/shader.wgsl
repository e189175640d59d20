// Flat-colour Lambert + ambient shading of instanced meshes into an atlas of views.
// One Rg32Uint target per pixel: x = bits of camera-frame depth (metres, f32),
// y = r | g << 8 | b << 16 | mask << 24.
//
// The host prepends `enable clip_distances;` and defines CLIP_TO_TILE as true when the
// device supports clip distances; each instance is then clipped to its view's tile, so all
// views of one mesh go in one draw. Otherwise each view is drawn under its own scissor.

const AMBIENT: f32 = 0.4;
const DIFFUSE: f32 = 0.6;

struct VertexOut {
    @builtin(position) position: vec4<f32>,
    @location(0) depth_m: f32,
    @location(1) normal_obj: vec3<f32>,
    @location(2) @interpolate(flat) light_obj: vec3<f32>,
    @location(3) @interpolate(flat) colour: u32,
    CLIP_FIELD
};

// The fragment stage's view of VertexOut (clip distances are vertex-stage only).
struct FragmentIn {
    @builtin(position) position: vec4<f32>,
    @location(0) depth_m: f32,
    @location(1) normal_obj: vec3<f32>,
    @location(2) @interpolate(flat) light_obj: vec3<f32>,
    @location(3) @interpolate(flat) colour: u32,
};

@vertex
fn vs_main(
    @location(0) position: vec3<f32>,
    @location(1) normal: vec3<f32>,
    @location(2) clip_row0: vec4<f32>,
    @location(3) clip_row1: vec4<f32>,
    @location(4) clip_row2: vec4<f32>,
    @location(5) clip_row3: vec4<f32>,
    @location(6) tile_ndc: vec4<f32>,
    @location(7) light_obj: vec3<f32>,
    @location(8) colour: u32,
) -> VertexOut {
    let p = vec4<f32>(position, 1.0);
    let clip = vec4<f32>(dot(clip_row0, p), dot(clip_row1, p), dot(clip_row2, p), dot(clip_row3, p));
    var out: VertexOut;
    out.position = clip;
    // clip.w is the camera-frame z: the projection's last row is (0, 0, 1, 0).
    out.depth_m = clip.w;
    out.normal_obj = normal;
    out.light_obj = light_obj;
    out.colour = colour;
    CLIP_ASSIGN
    return out;
}

@fragment
fn fs_main(in: FragmentIn) -> @location(0) vec2<u32> {
    let n = normalize(in.normal_obj);
    let shade = AMBIENT + DIFFUSE * max(dot(n, in.light_obj), 0.0);
    let albedo = vec3<f32>(
        f32(in.colour & 0xffu),
        f32((in.colour >> 8u) & 0xffu),
        f32((in.colour >> 16u) & 0xffu),
    );
    let rgb = vec3<u32>(clamp(round(albedo * shade), vec3<f32>(0.0), vec3<f32>(255.0)));
    let packed = rgb.x | (rgb.y << 8u) | (rgb.z << 16u) | (in.colour & 0xff000000u);
    return vec2<u32>(bitcast<u32>(in.depth_m), packed);
}
