//! One file per command: its clap arguments beside the code that calls the library.

pub mod bench;
pub mod compare;
pub mod data;
pub mod eval;
pub mod explain;
pub mod export;
pub mod flags;
pub mod info;
pub mod perturb;
pub mod predict;
pub mod progress;
pub mod train;

use autojoin::gpu::TilingMode;

/// `--tiling`'s values.
#[derive(Clone, Copy, Debug, clap::ValueEnum)]
pub enum TilingArg {
    Registers,
    Workgroup,
    Auto,
}

impl TilingArg {
    pub fn mode(self) -> TilingMode {
        match self {
            TilingArg::Registers => TilingMode::Registers,
            TilingArg::Workgroup => TilingMode::Staged,
            TilingArg::Auto => TilingMode::Auto,
        }
    }
}

/// Before any command: the GEMM layout, and the logger through which wgpu (and, under
/// `AUTOJOIN_VALIDATE=1`, Khronos' validation layer) reports on stderr; `RUST_LOG` filters it
/// (default: warnings and errors, but for EGL's report of each display it probes and cannot
/// open, which is how wgpu looks for an OpenGL adapter).
pub fn init(tiling: Option<TilingArg>) {
    autojoin::gpu::set_default_tiling(tiling.map(TilingArg::mode));
    let filter = env_logger::Env::default().default_filter_or("warn,wgpu_hal::gles::egl=off");
    env_logger::Builder::from_env(filter).init();
}

/// The settings of the subcommand given on the command line (not defaults), by flag.
pub fn given_settings(matches: &clap::ArgMatches) -> Vec<String> {
    let Some((_, sub)) = matches.subcommand() else {
        return Vec::new();
    };
    sub.ids()
        .filter(|id| sub.value_source(id.as_str()) == Some(clap::parser::ValueSource::CommandLine))
        .map(|id| format!("--{}", id.as_str().replace('_', "-")))
        .collect()
}

/// Print a report the library rendered.
pub fn print(report: autojoin::Result<String>) -> autojoin::Result<()> {
    print!("{}", report?);
    Ok(())
}

/// What `--help` and `docs/cli.md` leave out of `command` and its subcommands: a flag without
/// help, a command or flag the page does not name (a positional argument's name may do).
#[cfg(test)]
pub fn flag_problems(command: &clap::Command) -> Vec<String> {
    fn walk(cmd: &clap::Command, path: &str, docs: &str, found: &mut Vec<String>) {
        if !docs.contains(path) {
            found.push(format!("docs/cli.md does not name `{path}`"));
        }
        for arg in cmd.get_arguments() {
            let builtin = matches!(arg.get_id().as_str(), "help" | "version");
            let Some(long) = arg.get_long().filter(|_| !builtin) else { continue };
            if arg.get_help().is_none() {
                found.push(format!("{path} --{long} has no help"));
            }
            if !docs.contains(&format!("--{long}")) {
                found.push(format!("docs/cli.md does not name {path} --{long}"));
            }
        }
        for sub in cmd.get_subcommands() {
            walk(sub, &format!("{path} {}", sub.get_name()), docs, found);
        }
    }
    let docs = std::fs::read_to_string(concat!(env!("CARGO_MANIFEST_DIR"), "/docs/cli.md")).expect("docs/cli.md");
    let mut found = Vec::new();
    walk(command, command.get_name(), &docs, &mut found);
    found
}
