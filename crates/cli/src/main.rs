//! `volstream`: inspect, convert, cut, encode and serve biomedical volumes.
//!
//! Exit status: 0 on success, 1 on an I/O or runtime failure, 2 on bad usage
//! or a bad input file. Errors are one line on stderr naming the file.

/// `println!` that returns a [`Failure`] instead of panicking when standard
/// output is closed (`volstream info x | head`).
macro_rules! outln {
    ($($t:tt)*) => {{
        use std::io::Write as _;
        writeln!(std::io::stdout().lock(), $($t)*).map_err($crate::failure::Failure::stdout)?;
    }};
}

mod args;
mod codec_cmds;
mod commands;
mod failure;
mod net;

use clap::Parser;
use failure::Failure;
use std::process::ExitCode;

fn main() -> ExitCode {
    // Parse errors and --help are handled by clap (exit 2 and 0).
    let cli = args::Cli::parse();
    let outcome = std::panic::catch_unwind(|| commands::run(cli));
    match outcome {
        Ok(Ok(())) => ExitCode::SUCCESS,
        Ok(Err(failure)) => report(&failure),
        Err(_) => report(&Failure::runtime(
            "internal error (a bug in volstream; please report it)",
        )),
    }
}

fn report(failure: &Failure) -> ExitCode {
    if failure.is_broken_pipe() {
        return ExitCode::SUCCESS;
    }
    eprintln!("volstream: error: {}", failure.message());
    ExitCode::from(failure.code())
}
