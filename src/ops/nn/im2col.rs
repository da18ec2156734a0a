//! The native backend's convolution arithmetic: im2col and col2im of one image in tiles of
//! output pixels, and the per-image GEMMs of the three passes (`ConvOp::run_native` runs the
//! images in parallel).

use super::conv::ConvGeom;
use crate::ops::native;

/// Output pixels per im2col tile on the native backend: a tile of `ci·kh·kw` rows stays within
/// about half a megabyte (a core's L2 holds it beside the weights), and is never narrower than
/// a GEMM's column blocks want.
fn tile_pixels(rows: usize, pixels: usize) -> usize {
    const TILE_ELEMENTS: usize = 128 * 1024;
    (TILE_ELEMENTS / rows.max(1)).max(64).min(pixels.max(1))
}

impl ConvGeom {
    /// Whether x itself is the im2col matrix (1×1, stride 1, no padding: ResNet's
    /// bottlenecks), so no copy is made.
    pub(super) fn is_pointwise(&self) -> bool {
        self.kh == 1 && self.kw == 1 && self.stride == 1 && self.taps_inside() && self.oh == self.h && self.ow == self.w
    }

    /// Rows of the im2col matrix: one per (input channel, tap).
    fn taps(&self) -> usize {
        self.ci * self.kh * self.kw
    }

    /// The outputs `[lo, hi)` along one axis whose tap `k` lands inside an input of `size`.
    fn inside(&self, k: usize, pad: isize, size: usize, outputs: usize) -> (usize, usize) {
        let s = self.stride as isize;
        let first = pad - k as isize; // o * stride >= first
        let last = size as isize - 1 + pad - k as isize; // o * stride <= last
        if last < 0 {
            return (0, 0);
        }
        let lo = if first <= 0 { 0 } else { (first + s - 1) / s } as usize;
        ((lo).min(outputs), ((last / s) as usize + 1).min(outputs))
    }

    /// For every tap row and every run of one output row's pixels within output pixels
    /// `p0..p0 + cols` of one image, whose taps land inside x: `f(row, column, x index, count)`,
    /// the run's x indices stepping by the stride. Taps outside x are not visited.
    fn for_each_run(&self, p0: usize, cols: usize, mut f: impl FnMut(usize, usize, usize, usize)) {
        let end = p0 + cols;
        for i in 0..self.ci {
            for ky in 0..self.kh {
                let (oy_lo, oy_hi) = self.inside(ky, self.pad_top, self.h, self.oh);
                for kx in 0..self.kw {
                    let row = (i * self.kh + ky) * self.kw + kx;
                    let (ox_lo, ox_hi) = self.inside(kx, self.pad_left, self.w, self.ow);
                    let mut p = p0;
                    while p < end {
                        let (oy, ox0) = (p / self.ow, p % self.ow);
                        let run_end = end.min((oy + 1) * self.ow);
                        let ox1 = ox0 + (run_end - p);
                        let (a, b) = (ox0.max(ox_lo), ox1.min(ox_hi));
                        if (oy_lo..oy_hi).contains(&oy) && a < b {
                            let iy = (oy * self.stride + ky) as isize - self.pad_top;
                            let ix = (a * self.stride + kx) as isize - self.pad_left;
                            f(row, p - p0 + a - ox0, (i * self.h + iy as usize) * self.w + ix as usize, b - a);
                        }
                        p = run_end;
                    }
                }
            }
        }
    }

    /// The im2col tile of output pixels `p0..p0 + cols` of one image: `[taps, cols]`.
    fn im2col(&self, x: &[f32], p0: usize, cols: usize, col: &mut Vec<f32>) {
        col.clear();
        col.resize(self.taps() * cols, 0.0);
        let stride = self.stride;
        self.for_each_run(p0, cols, |row, t, xi, count| {
            let dst = &mut col[row * cols + t..][..count];
            if stride == 1 {
                dst.copy_from_slice(&x[xi..xi + count]);
            } else {
                dst.iter_mut().zip(x[xi..].iter().step_by(stride)).for_each(|(d, &v)| *d = v);
            }
        });
    }

    /// y (+)= W · im2col(x) for one image (`y`: `[co, oh·ow]`).
    pub(super) fn forward_image(&self, x: &[f32], w: &[f32], y: &mut [f32], accumulate: bool) {
        let (taps, pixels) = (self.taps(), self.oh * self.ow);
        let weight = native::Mat { data: w, strides: native::Strides::row_major(taps) };
        let out = native::Strides::row_major(pixels);
        if self.is_pointwise() {
            let col = native::Mat { data: x, strides: native::Strides::row_major(pixels) };
            // SAFETY: y is this image's exclusive [co, pixels] slice.
            return unsafe {
                native::gemm_into(self.co, pixels, taps, weight, col, y.as_mut_ptr(), out, 1.0, accumulate)
            };
        }
        let tile = tile_pixels(taps, pixels);
        let mut col = Vec::new();
        for p0 in (0..pixels).step_by(tile) {
            let cols = tile.min(pixels - p0);
            self.im2col(x, p0, cols, &mut col);
            let col = native::Mat { data: &col, strides: native::Strides::row_major(cols) };
            assert!(y.len() >= (self.co - 1) * pixels + p0 + cols);
            // SAFETY: the block [co, p0..p0+cols] lies inside y, this image's exclusive slice.
            unsafe { native::gemm_into(self.co, cols, taps, weight, col, y[p0..].as_mut_ptr(), out, 1.0, accumulate) };
        }
    }

    /// dx (+)= col2im(Wᵀ · dy) for one image (`dx`: `[ci, h·w]`).
    pub(super) fn input_grad_image(&self, dy: &[f32], w: &[f32], dx: &mut [f32], accumulate: bool) {
        let (taps, pixels) = (self.taps(), self.oh * self.ow);
        let weight_t = native::Mat { data: w, strides: native::Strides::transposed(taps) };
        if self.is_pointwise() {
            let dy = native::Mat { data: dy, strides: native::Strides::row_major(pixels) };
            return native::gemm_slice(taps, pixels, self.co, weight_t, dy, dx, 1.0, accumulate);
        }
        if !accumulate {
            dx.fill(0.0);
        }
        let tile = tile_pixels(taps, pixels);
        let mut dcol = vec![0.0f32; taps * tile];
        for p0 in (0..pixels).step_by(tile) {
            let cols = tile.min(pixels - p0);
            let dy_tile = native::Mat { data: &dy[p0..], strides: native::Strides::row_major(pixels) };
            native::gemm_slice(taps, cols, self.co, weight_t, dy_tile, &mut dcol, 1.0, false);
            let stride = self.stride;
            self.for_each_run(p0, cols, |row, t, xi, count| {
                let src = &dcol[row * cols + t..][..count];
                dx[xi..].iter_mut().step_by(stride).zip(src).for_each(|(d, &v)| *d += v);
            });
        }
    }

    /// dW (+)= dy · im2col(x)ᵀ for one image.
    pub(super) fn weight_grad_image(&self, x: &[f32], dy: &[f32], dw: &mut [f32], accumulate: bool) {
        let (taps, pixels) = (self.taps(), self.oh * self.ow);
        if self.is_pointwise() {
            let dy = native::Mat { data: dy, strides: native::Strides::row_major(pixels) };
            let x_t = native::Mat { data: x, strides: native::Strides::transposed(pixels) };
            return native::gemm_slice(self.co, taps, pixels, dy, x_t, dw, 1.0, accumulate);
        }
        let tile = tile_pixels(taps, pixels);
        let mut col = Vec::new();
        for (i, p0) in (0..pixels).step_by(tile).enumerate() {
            let cols = tile.min(pixels - p0);
            self.im2col(x, p0, cols, &mut col);
            let dy_tile = native::Mat { data: &dy[p0..], strides: native::Strides::row_major(pixels) };
            let col_t = native::Mat { data: &col, strides: native::Strides::transposed(cols) };
            native::gemm_slice(self.co, taps, cols, dy_tile, col_t, dw, 1.0, accumulate || i > 0);
        }
    }
}
