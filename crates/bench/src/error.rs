//! The errors of the benchmarks: what they cannot measure, named with its value.

/// A benchmark that cannot run.
#[derive(Debug, thiserror::Error)]
pub enum BenchError {
    /// An option out of range.
    #[error("benchmark option `{name}` = {value}: {why}")]
    Option {
        /// The option.
        name: &'static str,
        /// Its value.
        value: String,
        /// What it must be.
        why: &'static str,
    },
    /// A thread pool that cannot start.
    #[error("cannot start {threads} threads: {source}")]
    Threads {
        /// Threads asked for.
        threads: usize,
        /// Why not.
        source: rayon::ThreadPoolBuildError,
    },
    /// A network that cannot be built.
    #[error(transparent)]
    Net(#[from] hms_nets::NetError),
    /// A system configuration whose networks cannot be listed.
    #[error(transparent)]
    System(#[from] hms_system::SystemError),
}

/// The result of a benchmark.
pub type Result<T> = std::result::Result<T, BenchError>;
