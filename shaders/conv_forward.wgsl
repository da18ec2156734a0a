// Conv2d forward as an implicit GEMM: rows = output channels, columns = output pixels of the
// whole batch (b, oy, ox), k = (i, ky, kx). in0 = x, in1 = weight; out = y.

struct GemmRow { w: u32 }                      // offset of weight row o
struct GemmCol { x: u32, iy: i32, ix: i32 }   // image offset and top-left input position
struct GemmK { c: u32, ky: i32, kx: i32, k: u32 }

fn gemm_row(row: u32) -> GemmRow { return GemmRow(cv.in1_off + row * cv.ci * cv.kh * cv.kw); }

fn gemm_col(col: u32) -> GemmCol {
    let pixels = cv.oh * cv.ow;
    let b = col / pixels;
    let pix = col - b * pixels;
    let oy = pix / cv.ow;
    let ox = pix - oy * cv.ow;
    return GemmCol(cv.in0_off + b * cv.ci * cv.h * cv.w,
                   i32(oy * cv.stride) - cv.pad_top, i32(ox * cv.stride) - cv.pad_left);
}

fn gemm_k(k: u32) -> GemmK {
    let taps = cv.kh * cv.kw;
    let i = k / taps;
    let t = k - i * taps;
    let ky = t / cv.kw;
    return GemmK(i * cv.h * cv.w, i32(ky), i32(t - ky * cv.kw), k);
}

fn gemm_a(r: GemmRow, k: GemmK) -> f32 { return in1[r.w + k.k]; }
fn gemm_b(c: GemmCol, k: GemmK) -> f32 { return load_2d(c.x + k.c, c.iy + k.ky, c.ix + k.kx, cv.h, cv.w); }

fn gemm_store(row: u32, col: u32, value: f32) {
    let pixels = cv.oh * cv.ow;
    let b = col / pixels;
    store_out((b * cv.co + row) * pixels + (col - b * pixels), row, value);
}

@compute @workgroup_size(WG_X, WG_Y)
fn conv_forward(@builtin(workgroup_id) wid: vec3<u32>, @builtin(local_invocation_id) lid: vec3<u32>) {
    let origin = gemm_origin(wid, lid);
    gemm_block(cv.co, cv.n * cv.oh * cv.ow, origin.x, origin.y, 0u, cv.ci * cv.kh * cv.kw);
}
