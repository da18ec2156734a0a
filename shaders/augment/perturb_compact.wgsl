// The images of a batch whose spec is not the identity, listed in order, with the grid of a
// perturbation pass over them (x, y: tiles of the image; z: the list's length) for an indirect
// dispatch: AugMix's chain passes past an image's depth skip it. One invocation: a batch is
// at most a few thousand specs.
struct Params {
    batch: u32,
    tiles_x: u32,
    tiles_y: u32,
    _pad: u32,
}

@group(0) @binding(0) var<uniform> p: Params;
@group(0) @binding(1) var<storage, read> specs: array<Spec>;
@group(0) @binding(2) var<storage, read_write> images: array<u32>;
@group(0) @binding(3) var<storage, read_write> grid: array<u32>;

fn is_identity(sp: Spec) -> bool {
    let amounts = sp.amount_r + sp.amount_g + sp.amount_b + sp.amount_h + sp.amount_s + sp.amount_v;
    return amounts == 0.0 && sp.blur_k <= 1u && sp.noise_sigma <= 0.0 && sp.distort <= 0.0 && sp.light == 0u;
}

@compute @workgroup_size(1)
fn perturb_compact() {
    var count = 0u;
    for (var i = 0u; i < p.batch; i++) {
        if !is_identity(specs[i]) {
            images[count] = i;
            count++;
        }
    }
    grid[0] = p.tiles_x;
    grid[1] = p.tiles_y;
    grid[2] = count;
}
