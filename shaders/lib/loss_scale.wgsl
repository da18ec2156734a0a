// Gradient seeds of the losses under dynamic loss scaling (--precision f16, ops/loss_scale.rs):
// where LOSS_SCALED, each seed is multiplied by the scale, whose f32 bits are word 0 of the
// state, so that small gradients stay above half precision's least normal value.
@group(0) @binding(5) var<storage, read> loss_scale: array<u32>;

override LOSS_SCALED: bool = false;

fn scaled_seed(g: f32) -> f32 {
    if !LOSS_SCALED { return g; }
    return g * bitcast<f32>(loss_scale[0]);
}
