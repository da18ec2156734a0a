//! OpenCV's 8-bit RGB <-> HSV, as `shaders/lib/colour.wgsl` (see there for the method).

const HSV_SHIFT: i32 = 12;

pub fn rgb_to_hsv([r, g, b]: [i32; 3]) -> [i32; 3] {
    let v = r.max(g).max(b);
    let diff = v - r.min(g).min(b);
    let sdiv = if v > 0 { (2 * (255 << HSV_SHIFT) + v) / (2 * v) } else { 0 };
    let hdiv = if diff > 0 { (2 * (30 << HSV_SHIFT) + diff) / (2 * diff) } else { 0 };
    let s = (diff * sdiv + (1 << (HSV_SHIFT - 1))) >> HSV_SHIFT;
    let h = if v == r {
        g - b
    } else if v == g {
        b - r + 2 * diff
    } else {
        r - g + 4 * diff
    };
    let mut h = (h * hdiv + (1 << (HSV_SHIFT - 1))) >> HSV_SHIFT;
    if h < 0 {
        h += 180;
    }
    [h, s, v]
}

pub fn hsv_to_rgb([h, s, v]: [i32; 3]) -> [i32; 3] {
    let s = s as f32 * (1.0 / 255.0);
    let v = v as f32 * (1.0 / 255.0);
    let mut rgb = [v; 3];
    if s != 0.0 {
        let mut h = h as f32 * (6.0 / 180.0);
        if h < 0.0 {
            h += 6.0;
        }
        if h >= 6.0 {
            h -= 6.0;
        }
        let mut sector = h.floor() as i32;
        h -= sector as f32;
        if !(0..6).contains(&sector) {
            sector = 0;
            h = 0.0;
        }
        let t = [v, v * (1.0 - s), v * (1.0 - s * h), v * (1.0 - s * (1.0 - h))];
        rgb = match sector {
            0 => [t[0], t[3], t[1]],
            1 => [t[2], t[0], t[1]],
            2 => [t[1], t[0], t[3]],
            3 => [t[1], t[2], t[0]],
            4 => [t[3], t[1], t[0]],
            _ => [t[0], t[1], t[2]],
        };
    }
    rgb.map(|c| (c * 255.0).round_ties_even().clamp(0.0, 255.0) as i32)
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Expected values computed by hand from OpenCV's documented 8-bit formulas (cvtColor,
    /// "RGB <-> HSV": V = max, S = 255 (V - min) / V, H = 60 (G - B) / (V - min) etc. halved),
    /// rounded to nearest as OpenCV's fixed-point path does.
    #[test]
    fn rgb_to_hsv_matches_opencv_formulas() {
        let cases = [
            ([255, 0, 0], [0, 255, 255]),    // red
            ([0, 255, 0], [60, 255, 255]),   // green: 120 degrees / 2
            ([0, 0, 255], [120, 255, 255]),  // blue: 240 / 2
            ([255, 255, 0], [30, 255, 255]), // yellow
            ([128, 128, 128], [0, 0, 128]),  // grey: no hue, no saturation
            ([0, 0, 0], [0, 0, 0]),
            ([200, 100, 50], [10, 191, 200]), // H = 60*50/150/2 = 10, S = 255*150/200 = 191.25
            ([10, 20, 30], [105, 170, 30]),   // H = (240 + 60*(-10)/20)/2 = 105, S = 255*20/30 = 170
            ([255, 0, 1], [0, 255, 255]),     // H = 60*(-1)/255/2 = -0.12 rounds to 0: no wrap
        ];
        for (rgb, want) in cases {
            assert_eq!(rgb_to_hsv(rgb), want, "rgb {rgb:?}");
        }
        // A negative hue that rounds below zero wraps: (255, 0, 60): 60*(-60)/255/2 = -7.06 -> 173.
        assert_eq!(rgb_to_hsv([255, 0, 60]), [173, 255, 255]);
    }

    #[test]
    fn hsv_to_rgb_inverts_pure_colours_and_round_trips_closely() {
        for (rgb, hsv) in [([255, 0, 0], [0, 255, 255]), ([0, 255, 0], [60, 255, 255]), ([0, 0, 255], [120, 255, 255])]
        {
            assert_eq!(hsv_to_rgb(hsv), rgb);
        }
        // 8-bit HSV loses precision: H has 180 steps of 2 degrees, and half a step moves a
        // saturated channel by up to 255 / 60 = 4.25 levels, plus rounding of S and V.
        let mut worst = 0;
        for r in (0..256).step_by(15) {
            for g in (0..256).step_by(17) {
                for b in (0..256).step_by(13) {
                    let back = hsv_to_rgb(rgb_to_hsv([r, g, b]));
                    worst = worst.max((back[0] - r).abs()).max((back[1] - g).abs()).max((back[2] - b).abs());
                }
            }
        }
        assert!(worst <= 6, "round trip moved a channel by {worst}");
    }
}
