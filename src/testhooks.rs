//! Faults a test can inject into a real run, through environment variables (read once per
//! process): how the program behaves when a device fails or the process dies is tested, not
//! assumed.

use std::sync::OnceLock;

use crate::error::{Error, Result};

/// `AUTOJOIN_FAIL_AT=EPOCH:STEP` makes that training step fail as a lost GPU device would.
pub fn step_fault(epoch: usize, step: usize) -> Result<()> {
    static AT: OnceLock<Option<(usize, usize)>> = OnceLock::new();
    let at = AT.get_or_init(|| {
        let text = std::env::var("AUTOJOIN_FAIL_AT").ok()?;
        let (e, s) = text.split_once(':')?;
        Some((e.parse().ok()?, s.parse().ok()?))
    });
    match *at {
        Some((e, s)) if (e, s) == (epoch, step) => {
            Err(Error::Gpu(format!("device lost (injected by AUTOJOIN_FAIL_AT={e}:{s})")))
        }
        _ => Ok(()),
    }
}
