//! The on-board tasks ([`onboard::tasks`], re-exported) and the harnesses that put a world
//! around them: [`sil`] flies them in real time against the simulator, [`replay`] re-runs a
//! flight log's control steps.

pub use onboard::tasks::*;

pub mod replay;
pub mod sil;
