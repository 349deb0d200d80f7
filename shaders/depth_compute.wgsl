// Depth-only rasteriser in a compute shader: one invocation per (triangle, view). Each covers
// the pixel centres inside its projected triangle and keeps the nearest camera z per pixel
// with an atomic. On CPU rasterisers (lavapipe) this skips the fixed-function front end,
// whose per-triangle cost dominates when hundreds of small views are drawn.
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
    _pad1: f32,
    _pad2: f32,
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

@compute @workgroup_size(64)
fn rasterize(@builtin(global_invocation_id) gid: vec3<u32>) {
    let tri = gid.x;
    let view = gid.y;
    if tri >= params.triangle_count {
        return;
    }
    let m = views[view].clip_from_object;
    let c0 = m * vertex(indices[3u * tri]);
    let c1 = m * vertex(indices[3u * tri + 1u]);
    let c2 = m * vertex(indices[3u * tri + 2u]);
    // Views whose mesh reaches the near plane are drawn by the raster pipeline (which clips);
    // here such triangles are skipped.
    if min(c0.w, min(c1.w, c2.w)) <= params.near_m {
        return;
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
        return;
    }
    let lo = max(ceil(min(s0, min(s1, s2))), vec2<f32>(0.0));
    let hi = min(floor(max(s0, max(s1, s2))), size - vec2<f32>(1.0));
    if lo.x > hi.x || lo.y > hi.y {
        return;
    }
    // Screen-space barycentrics b = a·x + cy·y + c_at_y0, one component per edge; inside
    // means all ≥ 0. Each edge bounds a row's span from one side, so only covered pixels are
    // visited. Vector form: no per-edge loop or array indexing in the row loop.
    let inv_area = 1.0 / area;
    let ex = vec3<f32>(s2.x - s1.x, s0.x - s2.x, s1.x - s0.x);
    let ey = vec3<f32>(s2.y - s1.y, s0.y - s2.y, s1.y - s0.y);
    let ox = vec3<f32>(s1.x, s2.x, s0.x);
    let oy = vec3<f32>(s1.y, s2.y, s0.y);
    let a = -ey * inv_area;
    let cy = ex * inv_area;
    let c_at_y0 = (ey * ox - ex * oy) * inv_area;
    let rising = a > vec3<f32>(0.0);
    let falling = a < vec3<f32>(0.0);
    let flat = !(rising | falling);
    let iz = vec3<f32>(1.0 / c0.w, 1.0 / c1.w, 1.0 / c2.w);
    // 1/z is affine in screen space: perspective-correct z at each pixel centre.
    let dz_dx = dot(a, iz);
    let base = view * params.tile_width * params.tile_height;
    let inv_far = 1.0 / params.far_m;
    let big = vec3<f32>(1e30);
    for (var y = lo.y; y <= hi.y; y += 1.0) {
        let c = cy * y + c_at_y0;
        let t = -c / a;
        let from_left = select(-big, ceil(t), rising);
        let from_right = select(big, floor(t), falling);
        let x0 = max(lo.x, max(from_left.x, max(from_left.y, from_left.z)));
        var x1 = min(hi.x, min(from_right.x, min(from_right.y, from_right.z)));
        if any(flat & (c < vec3<f32>(0.0))) {
            x1 = x0 - 1.0;
        }
        let z0 = dot(c, iz);
        let row = base + u32(y) * params.tile_width;
        for (var x = x0; x <= x1; x += 1.0) {
            let inv_z = dz_dx * x + z0;
            if inv_z >= inv_far {
                let index = row + u32(x);
                let encoded = bitcast<u32>(inv_z);
                atomicMax(&depth_bits[index], encoded);
            }
        }
    }
}
