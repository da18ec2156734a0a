//! AugMix's op chains, shared by the recipes that mix them (AugMix, AugMax): per image of the
//! step, `AUGMIX_WIDTH` chains of up to `AUGMIX_DEPTH` Single cases, each pass drawn on the GPU
//! by the schedule kernel (`Draw::AugMixOp`; the identity past the chain's drawn depth) and
//! applied to the previous pass's 8-bit result, as the original applies ops to u8 images.

use crate::error::Result;
use crate::frame;
use crate::input::InputStage;
use crate::nn::Session;
use crate::ops::{DType, Op, View};
use crate::perturb::{AUGMIX_DEPTH, AUGMIX_WIDTH, Draw, SPEC_WORDS, augmix_slot};

/// Chain `j`'s result (f32 CHW, the batch), by name in the session.
pub fn chain_buffer(j: usize) -> String {
    format!("augmix chain {j}")
}

/// The ops that draw and apply the chains of mixed image `a` (0 or 1) for the step's batch;
/// returns the three chains' result buffers.
pub fn chain_ops(
    session: &mut Session,
    input: &InputStage,
    a: usize,
    ops: &mut Vec<Op>,
) -> Result<[View; AUGMIX_WIDTH]> {
    let b = input.batch;
    let bytes = [
        View::whole(session.scratch("augmix pass 0", b * frame::LEN, DType::U32)?),
        View::whole(session.scratch("augmix pass 1", b * frame::LEN, DType::U32)?),
    ];
    let mut chains = Vec::with_capacity(AUGMIX_WIDTH);
    for j in 0..AUGMIX_WIDTH {
        let chain = View::whole(session.scratch(&chain_buffer(j), b * frame::LEN, DType::F32)?);
        for t in 0..AUGMIX_DEPTH {
            let specs = View::whole(session.scratch(&format!("augmix specs {t}"), b * SPEC_WORDS, DType::U32)?);
            ops.push(input.schedule_op(Draw::AugMixOp(augmix_slot(a, j, t)), specs));
            let mut pass = input.perturb(specs);
            if t > 0 {
                pass.source = bytes[(t - 1) % 2];
                pass.unpacked_source = true;
            }
            if t + 1 == AUGMIX_DEPTH {
                pass.network = Some(chain);
            } else {
                pass.bytes = Some(bytes[t % 2]);
            }
            ops.push(pass.op());
        }
        chains.push(chain);
    }
    Ok(chains.try_into().expect("one buffer per chain"))
}
