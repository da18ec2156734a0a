// AugMax's mixing weights from its state: [m, softmax(q)] for the mix kernel.
fn store_weights(i: u32, m: f32, q: vec3<f32>) {
    let e = exp(q - vec3<f32>(max(q.x, max(q.y, q.z))));
    let w = e / (e.x + e.y + e.z);
    weights[4u * i] = m;
    weights[4u * i + 1u] = w.x;
    weights[4u * i + 2u] = w.y;
    weights[4u * i + 3u] = w.z;
}
