use clap::Parser;

fn main() {
    let cli = dtamp::cli::Cli::parse();
    if let Err(e) = dtamp::cli::run(cli) {
        eprintln!("error: {e:#}");
        std::process::exit(1);
    }
}
