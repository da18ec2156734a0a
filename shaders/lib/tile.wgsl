// How the three perturbation passes find their pixel (uses each pass's `shape` and `images`).
//
// The passes run on a grid of TILE x TILE tiles per image (workgroup x over columns, y over
// rows, z the image, or with flag bit 4 the entry of the `images` list each pass declares), so
// a pass can run over a list the GPU compacted (AugMix's chains past their depth).
const TILE: u32 = 8u;

struct Pixel {
    image: u32,
    x: u32,
    y: u32,
    // Index within the image, and within the batch (image * pixel_count + index).
    index: u32,
    global: u32,
}

fn tile_pixel(wid: vec3<u32>, lid: vec3<u32>, s: Shape) -> Pixel {
    var image = wid.z;
    if (s.flags & 16u) != 0u { image = images[wid.z]; }
    let x = wid.x * TILE + lid.x;
    let y = wid.y * TILE + lid.y;
    let index = y * s.width + x;
    return Pixel(image, x, y, index, image * pixel_count(s) + index);
}

fn in_image(p: Pixel, s: Shape) -> bool { return p.x < s.width && p.y < s.height; }
