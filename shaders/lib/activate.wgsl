// The activations, shared by the activation kernels and the GEMM epilogues (conv and linear
// forward passes apply one to their output as they store it). Codes: 0 none, 1 ELU (alpha = 1),
// 2 ReLU, 3 sigmoid, as `Kind::code` numbers them.
fn elu(v: f32) -> f32 { return select(exp(v) - 1.0, v, v > 0.0); }
fn relu(v: f32) -> f32 { return max(v, 0.0); }
fn sigmoid(v: f32) -> f32 { return 1.0 / (1.0 + exp(-v)); }

fn activate(code: u32, v: f32) -> f32 {
    switch code {
        case 1u: { return elu(v); }
        case 2u: { return relu(v); }
        case 3u: { return sigmoid(v); }
        default: { return v; }
    }
}

fn elu_grad(y: f32) -> f32 { return select(y + 1.0, 1.0, y > 0.0); }
fn relu_grad(y: f32) -> f32 { return select(0.0, 1.0, y > 0.0); }
fn sigmoid_grad(y: f32) -> f32 { return y * (1.0 - y); }

// d act / d input as a function of the output y (all three are), 1 for code 0: how a GEMM or a
// reduction reads dy through a fused activation's derivative.
fn derivative(code: u32, y: f32) -> f32 {
    switch code {
        case 1u: { return elu_grad(y); }
        case 2u: { return relu_grad(y); }
        case 3u: { return sigmoid_grad(y); }
        default: { return 1.0; }
    }
}

// The activation code packed into bits 2..3 of an epilogue's flags word.
fn epilogue_activation(flags: u32) -> u32 { return (flags >> 2u) & 3u; }
