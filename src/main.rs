//! The `cyclomon` binary: a thin command line over the library.

mod cli;

// Large blocks (a record's columns, the model's runs) on huge pages: fewer page faults.
#[global_allocator]
static ALLOCATOR: cyclomon::huge_pages::HugePageAllocator = cyclomon::huge_pages::HugePageAllocator;

fn main() -> std::process::ExitCode {
    cli::main()
}
