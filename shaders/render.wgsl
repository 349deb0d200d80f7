// Batched tile renderer: every draw is one view (one atlas tile, its own viewport and scissor);
// the draw's instance index selects the view's matrices. Outputs metric camera-space depth
// (R32Float, z in metres) and, in the colour pipeline, shaded sRGB colour.

struct ViewUniform {
    // Pinhole projection from K (OpenCV axes and pixel centres) times camera_from_object.
    clip_from_object: mat4x4<f32>,
    camera_from_object: mat4x4<f32>,
};

struct Shading {
    ambient: f32,
    diffuse: f32,
    _pad0: f32,
    _pad1: f32,
};

@group(0) @binding(0) var<storage, read> views: array<ViewUniform>;
@group(0) @binding(1) var<uniform> shading: Shading;
@group(1) @binding(0) var base_color: texture_2d<f32>;
@group(1) @binding(1) var base_sampler: sampler;

// ---- depth only: one varying, one R32Float target ----

struct DepthVarying {
    @builtin(position) clip: vec4<f32>,
    @location(0) z_m: f32,
};

@vertex
fn vs_depth(@location(0) position: vec3<f32>, @builtin(instance_index) view: u32) -> DepthVarying {
    let v = views[view];
    let p = vec4<f32>(position, 1.0);
    var out: DepthVarying;
    out.clip = v.clip_from_object * p;
    // Interpolated perspective-correctly, camera-space z is exact on the triangle's plane.
    out.z_m = (v.camera_from_object * p).z;
    return out;
}

@fragment
fn fs_depth(in: DepthVarying) -> @location(0) f32 {
    return in.z_m;
}

// ---- depth + colour ----

struct ColorVarying {
    @builtin(position) clip: vec4<f32>,
    @location(0) position_cam: vec3<f32>,
    @location(1) normal_cam: vec3<f32>,
    @location(2) color: vec4<f32>,
    @location(3) uv: vec2<f32>,
};

struct ColorTargets {
    @location(0) depth_m: f32,
    @location(1) color: vec4<f32>,
};

@vertex
fn vs_color(
    @location(0) position: vec3<f32>,
    @location(1) normal: vec3<f32>,
    @location(2) color: vec4<f32>,
    @location(3) uv: vec2<f32>,
    @builtin(instance_index) view: u32,
) -> ColorVarying {
    let v = views[view];
    let p = vec4<f32>(position, 1.0);
    var out: ColorVarying;
    out.clip = v.clip_from_object * p;
    out.position_cam = (v.camera_from_object * p).xyz;
    // Rigid transform: the rotation is its own normal matrix.
    out.normal_cam = (v.camera_from_object * vec4<f32>(normal, 0.0)).xyz;
    out.color = color;
    out.uv = uv;
    return out;
}

fn srgb_to_linear(c: vec3<f32>) -> vec3<f32> {
    let lo = c / 12.92;
    let hi = pow((c + 0.055) / 1.055, vec3<f32>(2.4));
    return select(hi, lo, c <= vec3<f32>(0.04045));
}

@fragment
fn fs_color(in: ColorVarying) -> ColorTargets {
    // Derivatives and the texture sample stay in uniform control flow; choose afterwards.
    let face_normal = cross(dpdx(in.position_cam), dpdy(in.position_cam));
    let texel = textureSample(base_color, base_sampler, in.uv);
    var n = in.normal_cam;
    if dot(n, n) < 1e-12 {
        n = face_normal;
    }
    // Head light at the camera centre; two-sided so that meshes with mixed winding shade alike.
    let to_light = normalize(-in.position_cam);
    let lambert = abs(dot(normalize(n), to_light));
    // Meshes without a texture sample a white texel. The texture view is sRGB, so the sample
    // is already linear.
    let albedo = srgb_to_linear(in.color.rgb) * texel.rgb;
    let lit = albedo * (shading.ambient + shading.diffuse * lambert);
    var out: ColorTargets;
    out.depth_m = in.position_cam.z;
    // The target is Rgba8UnormSrgb: the hardware encodes linear to sRGB on store.
    out.color = vec4<f32>(clamp(lit, vec3<f32>(0.0), vec3<f32>(1.0)), 1.0);
    return out;
}
