//! The crate's error type: every failure a user can cause or meet is a value, never a panic, and
//! of a kind a caller can match: a program embedding the library tells a bad setting from bad
//! data, a lost device or a run folder in the wrong state without reading the message. Each
//! kind's message is the whole sentence the CLI prints (it names the flag, file or folder); the
//! fields beside it are for programs.

use std::fmt;
use std::path::PathBuf;

#[derive(Debug)]
#[non_exhaustive]
pub enum Error {
    /// A setting out of range or at odds with another, checked before any work: `name` is the
    /// flag (`--lr`), the `config.json` key or the environment variable it came from.
    Setting { name: String, message: String },
    /// Bad data in a recording or index: the file, the line where there is one (1-based), what
    /// is wrong there.
    Data { path: PathBuf, line: Option<usize>, message: String },
    /// A file that is not what it should be: a model, checkpoint, config, report or image that
    /// does not parse or does not fit.
    BadFile { path: PathBuf, message: String },
    /// A file or folder could not be read or written.
    Io { path: PathBuf, source: std::io::Error },
    /// A run folder not in the state the command needs: a run where a new one should start, no
    /// checkpoint to resume, another process's lock, a folder that is not a run.
    RunFolder { path: PathBuf, message: String },
    /// No GPU adapter could be found or opened.
    NoAdapter(String),
    /// The GPU device was lost (a driver reset, a GPU removed): the session is gone.
    DeviceLost(String),
    /// The network or a buffer does not fit the device's memory or limits; `largest_batch` is
    /// the largest batch that fits where it is known.
    OutOfMemory { message: String, largest_batch: Option<usize> },
    /// The GPU reported a validation or internal error.
    Gpu(String),
    /// A loss became infinite or NaN (a learning rate or loss weight too large, most often).
    Diverged(String),
    /// Training stopped part-way: the epoch (and step) it stopped in, what the run folder keeps,
    /// and why.
    Stopped { epoch: usize, step: Option<usize>, kept: String, cause: Box<Error> },
    /// Anything else: a caller's misuse of the library (shapes, programs, names), an argument
    /// that makes no sense.
    Invalid(String),
}

pub type Result<T> = std::result::Result<T, Error>;

impl Error {
    pub fn invalid(msg: impl Into<String>) -> Self {
        Error::Invalid(msg.into())
    }
    pub fn io(path: impl Into<PathBuf>, source: std::io::Error) -> Self {
        Error::Io { path: path.into(), source }
    }
    /// A bad setting `name` (a flag such as `--lr`, a key, a variable); `message` names it.
    pub fn setting(name: impl Into<String>, message: impl Into<String>) -> Self {
        Error::Setting { name: name.into(), message: message.into() }
    }
    /// Bad data at `path` (line `line` where there is one); `message` names both.
    pub fn data(path: impl Into<PathBuf>, line: Option<usize>, message: impl Into<String>) -> Self {
        Error::Data { path: path.into(), line, message: message.into() }
    }
    /// The file at `path` is not what it should be: the message is `path: what`.
    pub fn bad_file(path: impl Into<PathBuf>, what: impl fmt::Display) -> Self {
        let path = path.into();
        let message = format!("{}: {what}", path.display());
        Error::BadFile { path, message }
    }
    /// The run folder `path` is not in the state needed; `message` names it.
    pub fn run_folder(path: impl Into<PathBuf>, message: impl Into<String>) -> Self {
        Error::RunFolder { path: path.into(), message: message.into() }
    }
    /// Out of memory, with the largest batch that fits where it is known.
    pub fn out_of_memory(message: impl Into<String>, largest_batch: Option<usize>) -> Self {
        Error::OutOfMemory { message: message.into(), largest_batch }
    }

    /// The error behind a [`Error::Stopped`] (this one otherwise): what a caller matches on to
    /// decide whether to retry, shrink the batch or fix the data.
    pub fn root(&self) -> &Error {
        match self {
            Error::Stopped { cause, .. } => cause.root(),
            other => other,
        }
    }
}

impl fmt::Display for Error {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            Error::NoAdapter(msg) => write!(f, "no GPU adapter: {msg}"),
            Error::Gpu(msg) => write!(f, "GPU error: {msg}"),
            Error::DeviceLost(msg) => write!(f, "GPU error: {msg}"),
            Error::OutOfMemory { message, .. } => f.write_str(message),
            Error::Io { path, source } => write!(f, "{}: {source}", path.display()),
            Error::Setting { message, .. }
            | Error::Data { message, .. }
            | Error::BadFile { message, .. }
            | Error::RunFolder { message, .. }
            | Error::Diverged(message)
            | Error::Invalid(message) => f.write_str(message),
            Error::Stopped { epoch, step: None, kept, cause } => {
                write!(f, "training stopped in epoch {epoch}: {cause}. {kept}")
            }
            Error::Stopped { epoch, step: Some(step), kept, cause } => {
                write!(f, "training stopped in epoch {epoch}: step {step}: {cause}. {kept}")
            }
        }
    }
}

impl std::error::Error for Error {
    fn source(&self) -> Option<&(dyn std::error::Error + 'static)> {
        match self {
            Error::Io { source, .. } => Some(source),
            Error::Stopped { cause, .. } => Some(cause.as_ref()),
            _ => None,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A stopped run keeps its cause: the kind under it, the message in the sentence, the
    /// I/O error as `source()` two levels down.
    #[test]
    fn a_stopped_run_keeps_its_cause() {
        let io = std::io::Error::new(std::io::ErrorKind::StorageFull, "no space left");
        let cause = Box::new(Error::io("/r/log.csv", io));
        let stopped = Error::Stopped { epoch: 3, step: None, kept: "Kept: x".into(), cause };
        assert_eq!(stopped.to_string(), "training stopped in epoch 3: /r/log.csv: no space left. Kept: x");
        let lost = Box::new(Error::DeviceLost("gone".into()));
        let at_step = Error::Stopped { epoch: 0, step: Some(2), kept: "Kept: y".into(), cause: lost };
        assert_eq!(at_step.to_string(), "training stopped in epoch 0: step 2: GPU error: gone. Kept: y");
        assert!(matches!(at_step.root(), Error::DeviceLost(_)));
        assert!(matches!(stopped.root(), Error::Io { path, .. } if path == std::path::Path::new("/r/log.csv")));
        let source = std::error::Error::source(&stopped).and_then(std::error::Error::source).unwrap();
        assert_eq!(source.to_string(), "no space left");
        let file = Error::bad_file("/r/model.safetensors", "not a safetensors file");
        assert_eq!(file.to_string(), "/r/model.safetensors: not a safetensors file");
    }
}
