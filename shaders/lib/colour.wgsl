// OpenCV's 8-bit RGB <-> HSV (cvtColor COLOR_RGB2HSV / COLOR_HSV2RGB, H in [0, 180)).
// RGB -> HSV is OpenCV's fixed-point integer path (hsv_shift = 12, rounded reciprocal tables),
// so it is exact and identical on every device; HSV -> RGB is OpenCV's float path
// (HSV2RGB_f, then rounding to nearest, ties to even as cvRound).
const HSV_SHIFT: u32 = 12u;

fn rgb_to_hsv(rgb: vec3<i32>) -> vec3<i32> {
    let r = rgb.x;
    let g = rgb.y;
    let b = rgb.z;
    let v = max(r, max(g, b));
    let diff = v - min(r, min(g, b));
    // sdiv_table[v] = round(255 << 12 / v), hdiv_table[d] = round(180 << 12 / (6 d)); no ties occur.
    let sdiv = select(0, (2 * (255 << HSV_SHIFT) + v) / (2 * v), v > 0);
    let hdiv = select(0, (2 * (30 << HSV_SHIFT) + diff) / (2 * diff), diff > 0);
    let s = (diff * sdiv + (1 << (HSV_SHIFT - 1u))) >> HSV_SHIFT;
    var h: i32;
    if v == r {
        h = g - b;
    } else if v == g {
        h = b - r + 2 * diff;
    } else {
        h = r - g + 4 * diff;
    }
    h = (h * hdiv + (1 << (HSV_SHIFT - 1u))) >> HSV_SHIFT;
    h += select(0, 180, h < 0);
    return vec3<i32>(h, s, v);
}

fn hsv_to_rgb(hsv: vec3<i32>) -> vec3<i32> {
    let s = f32(hsv.y) * (1.0 / 255.0);
    let v = f32(hsv.z) * (1.0 / 255.0);
    var rgb = vec3<f32>(v);
    if s != 0.0 {
        var h = f32(hsv.x) * (6.0 / 180.0);
        if h < 0.0 { h += 6.0; }
        if h >= 6.0 { h -= 6.0; }
        var sector = i32(floor(h));
        h -= f32(sector);
        if sector < 0 || sector >= 6 { sector = 0; h = 0.0; }
        let t0 = v;
        let t1 = v * (1.0 - s);
        let t2 = v * (1.0 - s * h);
        let t3 = v * (1.0 - s * (1.0 - h));
        switch sector {
            case 0: { rgb = vec3<f32>(t0, t3, t1); }
            case 1: { rgb = vec3<f32>(t2, t0, t1); }
            case 2: { rgb = vec3<f32>(t1, t0, t3); }
            case 3: { rgb = vec3<f32>(t1, t2, t0); }
            case 4: { rgb = vec3<f32>(t3, t1, t0); }
            default: { rgb = vec3<f32>(t0, t1, t2); }
        }
    }
    return vec3<i32>(clamp(round(rgb * 255.0), vec3<f32>(0.0), vec3<f32>(255.0)));
}
