// Rasteriser in compute shaders: one invocation per (triangle, view).
//
// `rasterize` covers the pixel centres inside its projected triangle and keeps the nearest
// camera z per pixel with an atomic. On CPU rasterisers (lavapipe) this skips the
// fixed-function front end, whose per-triangle cost dominates when hundreds of small views
// are drawn.
//
// Colour calls use `rasterize_color` in color_compute.wgsl, which is compiled with this file
// (it shares `setup` and `row_span`) on devices with 64-bit atomics.
//
// Depth is stored as the bits of 1/z: for positive floats the bit pattern grows with the
// value, so atomicMax keeps the nearest surface, a cleared (zero) word means background, and
// the inner loop needs no division (the reader takes z = 1 / stored).

struct ViewUniform {
    clip_from_object: mat4x4<f32>,
    camera_from_object: mat4x4<f32>,
};

struct Params {
    tile_width: u32,
    tile_height: u32,
    triangle_count: u32,
    // 1: skip triangles facing away (the mesh is closed and wound counter-clockwise outside).
    cull_back_faces: u32,
    near_m: f32,
    far_m: f32,
    ambient: f32,
    diffuse: f32,
    _pad0: u32,
    _pad1: u32,
    _pad2: u32,
    _pad3: u32,
};

@group(0) @binding(0) var<storage, read> views: array<ViewUniform>;
@group(0) @binding(1) var<uniform> params: Params;
@group(0) @binding(2) var<storage, read_write> depth_bits: array<atomic<u32>>;
@group(1) @binding(0) var<storage, read> positions: array<f32>;
@group(1) @binding(1) var<storage, read> indices: array<u32>;

fn vertex(i: u32) -> vec4<f32> {
    return vec4<f32>(positions[3u * i], positions[3u * i + 1u], positions[3u * i + 2u], 1.0);
}

fn cross2(a: vec2<f32>, b: vec2<f32>) -> f32 {
    return a.x * b.y - a.y * b.x;
}

// One triangle in one view, set up for the row walk. `visible` false: nothing to draw.
struct Setup {
    visible: bool,
    lo: vec2<f32>,
    hi: vec2<f32>,
    // Screen-space barycentrics b = a·x + cy·y + c_at_y0, one component per edge.
    a: vec3<f32>,
    cy: vec3<f32>,
    c_at_y0: vec3<f32>,
    // 1/w (= 1/z) at the vertices.
    iz: vec3<f32>,
    // Vertex indices.
    i0: u32,
    i1: u32,
    i2: u32,
};

fn setup(tri: u32, view: u32) -> Setup {
    var s: Setup;
    s.visible = false;
    s.i0 = indices[3u * tri];
    s.i1 = indices[3u * tri + 1u];
    s.i2 = indices[3u * tri + 2u];
    let m = views[view].clip_from_object;
    let c0 = m * vertex(s.i0);
    let c1 = m * vertex(s.i1);
    let c2 = m * vertex(s.i2);
    // Views whose mesh reaches the near plane are drawn by the raster pipeline (which clips);
    // here such triangles are skipped.
    if min(c0.w, min(c1.w, c2.w)) <= params.near_m {
        return s;
    }
    let size = vec2<f32>(f32(params.tile_width), f32(params.tile_height));
    // Clip space to OpenCV pixel coordinates (pixel (u, v) centred on integers): the inverse
    // of the viewport mapping the raster pipeline uses, so both agree.
    let s0 = vec2<f32>(c0.x / c0.w + 1.0, 1.0 - c0.y / c0.w) * 0.5 * size - vec2<f32>(0.5);
    let s1 = vec2<f32>(c1.x / c1.w + 1.0, 1.0 - c1.y / c1.w) * 0.5 * size - vec2<f32>(0.5);
    let s2 = vec2<f32>(c2.x / c2.w + 1.0, 1.0 - c2.y / c2.w) * 0.5 * size - vec2<f32>(0.5);
    let area = cross2(s1 - s0, s2 - s0);
    // With v pointing down, a triangle counter-clockwise seen from the camera has area < 0.
    if area == 0.0 || (params.cull_back_faces != 0u && area > 0.0) {
        return s;
    }
    s.lo = max(ceil(min(s0, min(s1, s2))), vec2<f32>(0.0));
    s.hi = min(floor(max(s0, max(s1, s2))), size - vec2<f32>(1.0));
    if s.lo.x > s.hi.x || s.lo.y > s.hi.y {
        return s;
    }
    let inv_area = 1.0 / area;
    let ex = vec3<f32>(s2.x - s1.x, s0.x - s2.x, s1.x - s0.x);
    let ey = vec3<f32>(s2.y - s1.y, s0.y - s2.y, s1.y - s0.y);
    let ox = vec3<f32>(s1.x, s2.x, s0.x);
    let oy = vec3<f32>(s1.y, s2.y, s0.y);
    s.a = -ey * inv_area;
    s.cy = ex * inv_area;
    s.c_at_y0 = (ey * ox - ex * oy) * inv_area;
    s.iz = vec3<f32>(1.0 / c0.w, 1.0 / c1.w, 1.0 / c2.w);
    s.visible = true;
    return s;
}

// The covered pixels of row y: x0..=x1 (empty when x1 < x0), and the barycentrics at x = 0.
struct Span {
    x0: f32,
    x1: f32,
    c: vec3<f32>,
};

fn row_span(s: Setup, y: f32) -> Span {
    // Inside means all barycentrics ≥ 0. Each edge bounds a row's span from one side, so only
    // covered pixels are visited. Vector form: no per-edge loop or array indexing.
    let rising = s.a > vec3<f32>(0.0);
    let falling = s.a < vec3<f32>(0.0);
    let flat = !(rising | falling);
    let big = vec3<f32>(1e30);
    var out: Span;
    out.c = s.cy * y + s.c_at_y0;
    let t = -out.c / s.a;
    let from_left = select(-big, ceil(t), rising);
    let from_right = select(big, floor(t), falling);
    out.x0 = max(s.lo.x, max(from_left.x, max(from_left.y, from_left.z)));
    out.x1 = min(s.hi.x, min(from_right.x, min(from_right.y, from_right.z)));
    if any(flat & (out.c < vec3<f32>(0.0))) {
        out.x1 = out.x0 - 1.0;
    }
    return out;
}

@compute @workgroup_size(64)
fn rasterize(@builtin(global_invocation_id) gid: vec3<u32>) {
    let tri = gid.x;
    let view = gid.y;
    if tri >= params.triangle_count {
        return;
    }
    let s = setup(tri, view);
    if !s.visible {
        return;
    }
    // 1/z is affine in screen space: perspective-correct z at each pixel centre.
    let dz_dx = dot(s.a, s.iz);
    let base = view * params.tile_width * params.tile_height;
    let inv_far = 1.0 / params.far_m;
    for (var y = s.lo.y; y <= s.hi.y; y += 1.0) {
        let span = row_span(s, y);
        let z0 = dot(span.c, s.iz);
        let row = base + u32(y) * params.tile_width;
        for (var x = span.x0; x <= span.x1; x += 1.0) {
            let inv_z = dz_dx * x + z0;
            if inv_z >= inv_far {
                atomicMax(&depth_bits[row + u32(x)], bitcast<u32>(inv_z));
            }
        }
    }
}
