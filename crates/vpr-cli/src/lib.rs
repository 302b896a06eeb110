//! What the `vpr` and `vpr-train` programs share: the global options, the context they give,
//! the arguments of experiment commands and the pipeline's progress bars. `vpr-train` is a program of its
//! own because it links libtorch, whose start-up every other command would otherwise pay.

pub mod context;
pub mod experiment;
pub mod progress;

use std::ffi::OsString;
use std::path::PathBuf;

use crate::context::Context;

/// The options every command takes, before or after its name.
#[derive(Debug, Clone, clap::Args)]
pub struct GlobalArgs {
    /// Folder holding the datasets.
    #[arg(long, global = true, env = "VPR_DATA_ROOT", default_value = "data")]
    pub data_root: PathBuf,
    /// Folder of the manifests (datasets.toml, techniques.toml, experiments/).
    #[arg(long, global = true, env = "VPR_MANIFESTS")]
    pub manifests: Option<PathBuf>,
    /// Folder of the artifact store (computed matrices, labels, models).
    #[arg(
        long,
        global = true,
        env = "VPR_ARTIFACTS",
        default_value = "artifacts"
    )]
    pub artifacts: PathBuf,
    /// No progress bars and no summary lines on stderr.
    #[arg(long, short, global = true)]
    pub quiet: bool,
    /// More log output (repeat for more).
    #[arg(long, short, global = true, action = clap::ArgAction::Count)]
    pub verbose: u8,
}

impl GlobalArgs {
    /// Logs to stderr at the level `--quiet` and `--verbose` ask for, unless `RUST_LOG` says
    /// otherwise.
    pub fn init_logging(&self) {
        let level = match (self.quiet, self.verbose) {
            (true, _) => "error",
            (false, 0) => "warn",
            (false, 1) => "info",
            (false, _) => "debug",
        };
        let filter = tracing_subscriber::EnvFilter::try_from_default_env()
            .unwrap_or_else(|_| tracing_subscriber::EnvFilter::new(level));
        tracing_subscriber::fmt()
            .with_env_filter(filter)
            .with_writer(std::io::stderr)
            .init();
    }

    /// The context these options give.
    pub fn context(&self) -> Context {
        Context::new(
            self.data_root.clone(),
            self.artifacts.clone(),
            self.manifests.clone(),
            self.quiet,
        )
    }

    /// These options as arguments of another program of the toolkit, so that it sees what this
    /// one was given, whether from the command line or the environment.
    pub fn to_args(&self) -> Vec<OsString> {
        // `--name=value` in one argument, so that a value starting with `-` stays a value.
        let option = |name: &str, value: &PathBuf| {
            let mut arg = OsString::from(format!("--{name}="));
            arg.push(value);
            arg
        };
        let mut args = vec![
            option("data-root", &self.data_root),
            option("artifacts", &self.artifacts),
        ];
        if let Some(dir) = &self.manifests {
            args.push(option("manifests", dir));
        }
        if self.quiet {
            args.push("--quiet".into());
        }
        args.extend((0..self.verbose).map(|_| OsString::from("--verbose")));
        args
    }
}
