//! Faults a test can inject into a real run, through environment variables (read once per
//! process): how the program behaves when a device fails or the process dies is tested, not
//! assumed.

use std::sync::OnceLock;

use crate::error::{Error, Result};

/// An `EPOCH:STEP` variable's value, read once per process.
fn step_of(variable: &'static str, cell: &'static OnceLock<Option<(usize, usize)>>) -> Option<(usize, usize)> {
    *cell.get_or_init(|| {
        let text = std::env::var(variable).ok()?;
        let (e, s) = text.split_once(':')?;
        Some((e.parse().ok()?, s.parse().ok()?))
    })
}

/// `AUTOJOIN_FAIL_AT=EPOCH:STEP` makes that training step fail as a lost GPU device would;
/// `AUTOJOIN_KILL_AT=EPOCH:STEP` ends the process there at once, as a kill -9 would (no
/// destructor runs: the lock and whatever the run wrote stay).
pub fn step_fault(epoch: usize, step: usize) -> Result<()> {
    static KILL: OnceLock<Option<(usize, usize)>> = OnceLock::new();
    if step_of("AUTOJOIN_KILL_AT", &KILL) == Some((epoch, step)) {
        std::process::abort();
    }
    static AT: OnceLock<Option<(usize, usize)>> = OnceLock::new();
    match step_of("AUTOJOIN_FAIL_AT", &AT) {
        Some((e, s)) if (e, s) == (epoch, step) => {
            Err(Error::DeviceLost(format!("device lost (injected by AUTOJOIN_FAIL_AT={e}:{s})")))
        }
        _ => Ok(()),
    }
}
