//! What a network looks at (`src/ops/saliency/`).

mod vbp;
