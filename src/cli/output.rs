//! Writing to stdout: a closed pipe (`grindvis … | head`) ends the program quietly with exit
//! code 0, as a Unix filter should, instead of the panic `println!` gives.

use std::io::{ErrorKind, Write};

/// Writes `text` and a newline to stdout and flushes. On a closed pipe the process exits 0;
/// on any other write error it says so on stderr and exits 2.
pub fn line(text: &str) {
    let mut out = std::io::stdout().lock();
    if let Err(e) = writeln!(out, "{text}").and_then(|()| out.flush()) {
        if e.kind() == ErrorKind::BrokenPipe {
            std::process::exit(0);
        }
        eprintln!("grindvis: writing to stdout: {e}");
        std::process::exit(2);
    }
}
