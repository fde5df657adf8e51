//! The commands of the `grindvis` binary, one file per command group.
//!
//! # Layout
//!
//! | file | command |
//! |---|---|
//! | `serve.rs` | `serve`: settings (file, environment, flags), logging, the server until a signal |
//! | `client.rs` | `client …`, `health`: calls to a running service with the offline JSON files |
//! | `detect.rs` | `detect`: the Detect job on files, PNG report, PLY exports |
//! | `register.rs` | `register`: the registration alone |
//! | `calib.rs` | `calibrate`, `transform`, `fit-sphere` on files |
//! | `demo.rs` | `demo`: Detect on a built-in synthetic workpiece |
//! | `report.rs` | the PNG report (plotters, DejaVu Sans) |
//! | `sample.rs` | the sample of `detect` / `register`: a cloud or a CAD mesh |
//! | `output.rs` | stdout that ends quietly on a closed pipe |

pub mod calib;
pub mod client;
pub mod demo;
pub mod detect;
pub mod output;
pub mod register;
pub mod report;
pub mod sample;
pub mod serve;
