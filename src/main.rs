fn main() {
    if let Err(err) = partpose::cli::run() {
        eprintln!("Error: {err:#}");
        std::process::exit(partpose::cli::exit_code(&err));
    }
}
