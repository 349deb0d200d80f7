// Colour calls of the compute rasteriser. Compiled appended to depth_compute.wgsl (it uses
// `views`, `params`, `positions`, `indices`, `setup` and `row_span` from there), and only on
// devices with 64-bit atomics.
//
// One pass: each (triangle, view) invocation shades every pixel centre it covers with the
// colour `fs_color` in render.wgsl computes and keeps, per pixel, the maximum of
// (1/z bits << 32 | packed RGBA8 sRGB). The high word makes that the nearest surface, as in
// the depth pass; the low word breaks ties among equal depths the same way whatever the
// invocation order. Shading occluded pixels too costs less on CPU rasterisers than a second
// walk over the triangles: their per-triangle setup, not the per-pixel work, dominates.

@group(0) @binding(5) var<storage, read_write> depth_color: array<atomic<u64>>;
// Per vertex 6 words, as `VertexAttributes` in render/resources.rs: normal xyz (f32), colour (RGBA8),
// uv (f32 × 2).
@group(1) @binding(2) var<storage, read> attributes: array<u32>;
@group(2) @binding(0) var base_color: texture_2d<f32>;
@group(2) @binding(1) var base_sampler: sampler;

const ATTRIBUTE_WORDS: u32 = 6u;
// Whether the mesh has a base-colour texture: a pipeline constant, so that the untextured
// pipeline has no sampling code at all (CPU rasterisers run both sides of a branch, masked).
override TEXTURED: bool = false;

fn attribute_word(i: u32, k: u32) -> u32 {
    return attributes[ATTRIBUTE_WORDS * i + k];
}

fn normal_of(i: u32) -> vec3<f32> {
    return vec3<f32>(
        bitcast<f32>(attribute_word(i, 0u)),
        bitcast<f32>(attribute_word(i, 1u)),
        bitcast<f32>(attribute_word(i, 2u)),
    );
}

fn uv_of(i: u32) -> vec2<f32> {
    return vec2<f32>(bitcast<f32>(attribute_word(i, 4u)), bitcast<f32>(attribute_word(i, 5u)));
}

fn srgb_to_linear(c: vec3<f32>) -> vec3<f32> {
    let lo = c / 12.92;
    let hi = pow((c + 0.055) / 1.055, vec3<f32>(2.4));
    return select(hi, lo, c <= vec3<f32>(0.04045));
}

// What an Rgba8UnormSrgb target does on store (before the rounding pack4x8unorm does).
fn linear_to_srgb(c: vec3<f32>) -> vec3<f32> {
    let lo = c * 12.92;
    let hi = 1.055 * pow(c, vec3<f32>(1.0 / 2.4)) - 0.055;
    return select(hi, lo, c <= vec3<f32>(0.0031308));
}

@compute @workgroup_size(64)
fn rasterize_color(@builtin(global_invocation_id) gid: vec3<u32>) {
    let tri = gid.x;
    let view = gid.y;
    if tri >= params.triangle_count {
        return;
    }
    let s = setup(tri, view);
    if !s.visible {
        return;
    }
    // Lighting in the object frame: with camera_from_object = [R | t] rigid,
    // |n_cam · (−p_cam)| / (|n_cam| |p_cam|) equals the same with n_obj and (c_obj − p_obj),
    // c_obj = −Rᵀ t the camera centre. It saves transforming positions and normals.
    let m = views[view].camera_from_object;
    let t = m[3].xyz;
    let camera_centre = -vec3<f32>(dot(m[0].xyz, t), dot(m[1].xyz, t), dot(m[2].xyz, t));
    let q0 = vertex(s.i0).xyz;
    let q1 = vertex(s.i1).xyz;
    let q2 = vertex(s.i2).xyz;
    let n0 = normal_of(s.i0);
    let n1 = normal_of(s.i1);
    let n2 = normal_of(s.i2);
    let col0 = unpack4x8unorm(attribute_word(s.i0, 3u)).rgb;
    let col1 = unpack4x8unorm(attribute_word(s.i1, 3u)).rgb;
    let col2 = unpack4x8unorm(attribute_word(s.i2, 3u)).rgb;
    let uv0 = uv_of(s.i0);
    let uv1 = uv_of(s.i1);
    let uv2 = uv_of(s.i2);
    // fs_color's fallback for meshes without normals: the face normal (its sign does not
    // matter, the lighting is two-sided).
    let face_normal = cross(q1 - q0, q2 - q0);

    let dz_dx = dot(s.a, s.iz);
    let base = view * params.tile_width * params.tile_height;
    let inv_far = 1.0 / params.far_m;
    for (var y = s.lo.y; y <= s.hi.y; y += 1.0) {
        let span = row_span(s, y);
        let z0 = dot(span.c, s.iz);
        let row = base + u32(y) * params.tile_width;
        for (var x = span.x0; x <= span.x1; x += 1.0) {
            let inv_z = dz_dx * x + z0;
            if inv_z < inv_far {
                continue;
            }
            // Perspective-correct weights from the screen-space barycentrics.
            let w = (span.c + s.a * x) * s.iz / inv_z;
            let position = q0 * w.x + q1 * w.y + q2 * w.z;
            var n = n0 * w.x + n1 * w.y + n2 * w.z;
            if dot(n, n) < 1e-12 {
                n = face_normal;
            }
            var texel = vec3<f32>(1.0);
            if TEXTURED {
                let uv = uv0 * w.x + uv1 * w.y + uv2 * w.z;
                // One mip level: the texel the fragment shader's implicit-lod sample takes.
                texel = textureSampleLevel(base_color, base_sampler, uv, 0.0).rgb;
            }
            let lambert = abs(dot(normalize(n), normalize(camera_centre - position)));
            let albedo = srgb_to_linear(col0 * w.x + col1 * w.y + col2 * w.z) * texel;
            let lit = clamp(
                albedo * (params.ambient + params.diffuse * lambert),
                vec3<f32>(0.0),
                vec3<f32>(1.0),
            );
            let rgba = pack4x8unorm(vec4<f32>(linear_to_srgb(lit), 1.0));
            let packed = (u64(bitcast<u32>(inv_z)) << 32u) | u64(rgba);
            atomicMax(&depth_color[row + u32(x)], packed);
        }
    }
}
