//! Faults a test can inject into a real run, through environment variables (read on use): how
//! the program behaves when a device fails or the process dies is tested, not assumed.

use crate::error::{Error, Result};

/// `AUTOJOIN_FAIL_AT=EPOCH:STEP` makes that training step fail as a lost GPU device would.
pub fn step_fault(epoch: usize, step: usize) -> Result<()> {
    match std::env::var("AUTOJOIN_FAIL_AT") {
        Ok(at) if at == format!("{epoch}:{step}") => {
            Err(Error::Gpu(format!("device lost (injected by AUTOJOIN_FAIL_AT={at})")))
        }
        _ => Ok(()),
    }
}
