//! The `relume` program: logging, then one subcommand of [`relume::cli`], then the exit status.

use clap::Parser;

fn main() -> std::process::ExitCode {
    tracing_subscriber::fmt()
        // Warnings and errors unless RUST_LOG says otherwise (a warning such as an unlabelled
        // capture falling back to an uncalibrated prior must reach the user).
        .with_env_filter(
            tracing_subscriber::EnvFilter::try_from_default_env()
                .unwrap_or_else(|_| tracing_subscriber::EnvFilter::new("warn")),
        )
        .with_writer(std::io::stderr)
        .init();
    let cli = relume::cli::Cli::parse();
    match relume::cli::run(cli.cmd) {
        Ok(()) => std::process::ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("Error: {}", relume::cli::error_text(&e));
            std::process::ExitCode::from(relume::cli::exit_status(&e))
        }
    }
}
