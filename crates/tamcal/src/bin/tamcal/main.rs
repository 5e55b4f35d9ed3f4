//! The `tamcal` command: a thin layer over the library that reads arguments, prints
//! tables or JSON on stdout, and logs on stderr.

mod args;
mod commands;
mod log;

use std::process::ExitCode;

use clap::Parser;

use args::{Cli, Command};
use commands::{
    cmd_apply, cmd_bench, cmd_compare, cmd_evaluate, cmd_field, cmd_fit, cmd_paper, cmd_report,
    cmd_show, cmd_simulate,
};
use log::Log;

fn main() -> ExitCode {
    let cli = Cli::parse();
    let log = Log {
        quiet: cli.quiet,
        verbose: cli.verbose,
    };
    let result = match &cli.command {
        Command::Simulate(a) => cmd_simulate(a, &log),
        Command::Fit(a) => cmd_fit(a, &log),
        Command::Apply(a) => cmd_apply(a, &log),
        Command::Evaluate(a) => cmd_evaluate(a, &log),
        Command::Show(a) => cmd_show(a),
        Command::Compare(a) => cmd_compare(a, &log),
        Command::Paper(a) => cmd_paper(a, &log),
        Command::Report(a) => cmd_report(a, &log),
        Command::Bench(a) => cmd_bench(a, &log),
        Command::Field(a) => cmd_field(a),
    };
    match result {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) if e.is_broken_pipe() => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("error: {e}");
            ExitCode::from(e.exit_code() as u8)
        }
    }
}
