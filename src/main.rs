//! The `afdi` binary: see [`afdi::cli`].

fn main() -> std::process::ExitCode {
    afdi::cli::main()
}
