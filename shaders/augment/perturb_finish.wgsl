// Pass 3 of 3: Gaussian noise, then radial distortion, then the lighting change (lib/light.wgsl),
// then the outputs.
// The blurred image is rounded to 8 bits (the original blurs u8 images); noise adds
// sigma * N(0, 1) per pixel and channel, keyed by the pixel so that the distortion can sample
// noisy pixels anywhere, and clamps (the original's u8 cast wraps around; we do not copy that).
// Distortion is OpenCV's undistort with k1 = k2 = d, p1 = p2 = k3 = 0, fx = fy = 1000,
// (cx, cy) = (W/2, H/2): output pixel (u, v) samples the source at (u', v') with
// x = (u - cx)/f, y = (v - cy)/f, r2 = x^2 + y^2, u' = cx + f x (1 + d r2 + d r2^2) (same for v),
// bilinearly, with black outside (exact bilinear weights, not OpenCV's 5-bit table).
@group(0) @binding(0) var<uniform> shape: Shape;
@group(0) @binding(1) var<storage, read> specs: array<Spec>;
@group(0) @binding(2) var<storage, read> blurred: array<f32>;
// May hold halves (elem3, see the prelude).
@group(0) @binding(3) var<storage, read_write> network: array<elem3>;
// The 8-bit result, one u32 per channel value, HWC: invocations cannot share words race-free.
@group(0) @binding(4) var<storage, read_write> bytes: array<u32>;
@group(0) @binding(5) var<storage, read> images: array<u32>;

fn noisy(image: u32, x: i32, y: i32, channel: u32, sp: Spec) -> f32 {
    if x < 0 || y < 0 || x >= i32(shape.width) || y >= i32(shape.height) { return 0.0; }
    let p = u32(y) * shape.width + u32(x);
    let v = clamp(round(blurred[3u * (image * pixel_count(shape) + p) + channel]), 0.0, 255.0);
    if sp.noise_sigma <= 0.0 { return v; }
    let n = rng_gaussian(rng_key(sp.noise_key, 3u * p + channel, 0x6e6f6973u));
    return clamp(round(v + sp.noise_sigma * n), 0.0, 255.0);
}

@compute @workgroup_size(TILE, TILE)
fn perturb_finish(@builtin(workgroup_id) wid: vec3<u32>, @builtin(local_invocation_id) lid: vec3<u32>) {
    let px = tile_pixel(wid, lid, shape);
    if !in_image(px, shape) { return; }
    let image = px.image;
    let pixel = px.index;
    let i = px.global;
    let y = px.y;
    let x = px.x;
    let sp = specs[image];
    var rgb = vec3<f32>(0.0);
    if sp.distort <= 0.0 {
        for (var c = 0u; c < 3u; c++) { rgb[c] = noisy(image, i32(x), i32(y), c, sp); }
    } else {
        let f = 1000.0;
        let cx = f32(shape.width) * 0.5;
        let cy = f32(shape.height) * 0.5;
        let nx = (f32(x) - cx) / f;
        let ny = (f32(y) - cy) / f;
        let r2 = nx * nx + ny * ny;
        let radial = 1.0 + sp.distort * r2 + sp.distort * r2 * r2;
        let sx = cx + f * nx * radial;
        let sy = cy + f * ny * radial;
        let x0 = floor(sx);
        let y0 = floor(sy);
        let fx = sx - x0;
        let fy = sy - y0;
        let ix = i32(clamp(x0, -2.0, f32(shape.width) + 1.0));
        let iy = i32(clamp(y0, -2.0, f32(shape.height) + 1.0));
        for (var c = 0u; c < 3u; c++) {
            let top = mix(noisy(image, ix, iy, c, sp), noisy(image, ix + 1, iy, c, sp), fx);
            let bottom = mix(noisy(image, ix, iy + 1, c, sp), noisy(image, ix + 1, iy + 1, c, sp), fx);
            rgb[c] = clamp(round(mix(top, bottom, fy)), 0.0, 255.0);
        }
    }
    if sp.light != 0u {
        let relit = light_pixel(rgb, sp.light, sp.light_level, sp.noise_key, x, y, shape.width, shape.height);
        rgb = clamp(round(relit), vec3<f32>(0.0), vec3<f32>(255.0));
    }
    if (shape.flags & 1u) != 0u {
        let base = shape.network_off + image * 3u * pixel_count(shape) + pixel;
        network[base] = elem3(rgb.x / 255.0);
        network[base + pixel_count(shape)] = elem3(rgb.y / 255.0);
        network[base + 2u * pixel_count(shape)] = elem3(rgb.z / 255.0);
    }
    if (shape.flags & 2u) != 0u {
        bytes[3u * i] = u32(rgb.x);
        bytes[3u * i + 1u] = u32(rgb.y);
        bytes[3u * i + 2u] = u32(rgb.z);
    }
}
