//! Pieces of the command line that are presentation, not computation.

pub mod calib;
pub mod client;
pub mod font;
pub mod report;
