//! Training: the world-model objective (`loss`, with `imagined`'s open-loop term), our checkpointable Adam (`optim`), the
//! open-loop diagnostic (`openloop`), and the resumable loop behind `lps pretrain` and
//! `lps finetune` (`run`).

pub mod bank;
mod checkpoint;
pub mod gates;
pub mod imagined;
#[cfg(test)]
mod imagined_tests;
pub mod loss;
pub mod openloop;
pub mod optim;
pub mod plot;
pub mod preview;
pub mod profile;
pub mod run;
mod start;
pub mod value;
