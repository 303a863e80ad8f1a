//! The launcher package: the run-time pieces that start, supervise and
//! record a run (`run`), the experiment tools built on them (`tools`:
//! sweeps, comparisons, soaks, benchmarks), the files both write and read
//! (`outputs`) and the statistics every figure reports (`stats`); `cli`
//! hands each `hindsight` subcommand to one of them.

pub mod cli;
pub mod outputs;
pub mod run;
pub mod stats;
pub mod tools;

pub use outputs::Outcome;
pub use run::{HeadOptions, LaunchOptions, default_bin_dir, launch};
