//! Pieces of the command line that are presentation, not computation.

pub mod calib;
pub mod font;
pub mod report;
