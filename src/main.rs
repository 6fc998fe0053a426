//! The `afdi` binary: see [`afdi::cli`].

/// mimalloc instead of the system allocator: a request to `/diagnose` makes a few dozen small
/// allocations (the parsed samples, the extensions and headers, the response), and the training
/// and assessment make many more; glibc's malloc, free and consolidation were 11-13 % of the
/// server's CPU per request in the profile of issue 12. The binary only: the library (and so the
/// tests and in-process benches) keeps the system allocator.
#[global_allocator]
static ALLOCATOR: mimalloc::MiMalloc = mimalloc::MiMalloc;

fn main() -> std::process::ExitCode {
    afdi::cli::main()
}
