//! Files that are never left half-written.

use std::io::Write;
use std::path::Path;

use crate::error::{Error, Result};

/// How the temporary files of [`write_atomic`] end.
const TEMPORARY: &str = ".tmp";

/// The folder `path` names a file or folder in (`.` for a bare name).
pub fn folder_of(path: &Path) -> &Path {
    path.parent().filter(|p| !p.as_os_str().is_empty()).unwrap_or(Path::new("."))
}

/// Whether a file name is one of [`write_atomic`]'s temporary files (`.NAME.PID.tmp`).
pub fn is_temporary(name: &str) -> bool {
    name.starts_with('.') && name.ends_with(TEMPORARY)
}

/// A durable write or state change (a file staged or renamed into place, a folder made, a file
/// removed, a lock taken or released, a TensorBoard record appended): a named crash point.
/// Test hooks, as SQLite's crash tests stop at the N-th write: `AUTOJOIN_POINTS=FILE` appends
/// each point's name to FILE as it is reached; `AUTOJOIN_CRASH_AT=N` ends the process at the
/// N-th point, as a kill -9 would.
pub fn point(what: &str) {
    use std::sync::atomic::{AtomicUsize, Ordering};
    static REACHED: AtomicUsize = AtomicUsize::new(0);
    let n = REACHED.fetch_add(1, Ordering::SeqCst) + 1;
    if let Ok(list) = std::env::var("AUTOJOIN_POINTS") {
        let line = format!("{what}\n");
        let _ = std::fs::OpenOptions::new()
            .create(true)
            .append(true)
            .open(list)
            .and_then(|mut f| f.write_all(line.as_bytes()));
    }
    if std::env::var("AUTOJOIN_CRASH_AT").is_ok_and(|at| at.trim() == n.to_string()) {
        std::process::abort();
    }
}

/// Test hook: with `AUTOJOIN_CRASH_BEFORE_RENAME=NAME:K` the process dies (as a kill -9 would)
/// after writing the temporary file of the K-th write of `NAME`, before renaming it into place.
fn crash_point(name: &std::ffi::OsStr) {
    use std::sync::atomic::{AtomicUsize, Ordering};
    static WRITES: AtomicUsize = AtomicUsize::new(0);
    let Ok(hook) = std::env::var("AUTOJOIN_CRASH_BEFORE_RENAME") else { return };
    let Some((target, k)) = hook.rsplit_once(':') else { return };
    if name.to_str() == Some(target) && (WRITES.fetch_add(1, Ordering::SeqCst) + 1).to_string() == k {
        std::process::abort();
    }
}

/// Test hook: with `AUTOJOIN_FAIL_WRITE=NAME:K` the K-th write of `NAME` fails after part of
/// its temporary file is written, as on a full disk.
fn full_disk(name: &std::ffi::OsStr) -> std::io::Result<()> {
    use std::sync::atomic::{AtomicUsize, Ordering};
    static WRITES: AtomicUsize = AtomicUsize::new(0);
    let Ok(hook) = std::env::var("AUTOJOIN_FAIL_WRITE") else { return Ok(()) };
    let Some((target, k)) = hook.rsplit_once(':') else { return Ok(()) };
    if name.to_str() == Some(target) && (WRITES.fetch_add(1, Ordering::SeqCst) + 1).to_string() == k {
        return Err(std::io::Error::new(
            std::io::ErrorKind::StorageFull,
            "No space left on device (AUTOJOIN_FAIL_WRITE)",
        ));
    }
    Ok(())
}

/// Write `data` to a temporary file beside `path`, flush it to disk, then rename it over `path`:
/// readers see the old file or the new one, never a torn one, and a write that fails (a full
/// disk, a read-only folder) leaves the old one and no temporary file.
pub fn write_atomic(path: &Path, data: &[u8]) -> Result<()> {
    write_all_atomic(&[(path, data)])
}

/// [`write_atomic`] for files that go together (a report in three forms): every one is written
/// to its temporary file first, and only when all are whole are they renamed into place, so
/// that a failed write replaces none of them.
pub fn write_all_atomic(files: &[(&Path, &[u8])]) -> Result<()> {
    let mut staged = Vec::with_capacity(files.len());
    for &(path, data) in files {
        match stage(path, data) {
            Ok(tmp) => staged.push(tmp),
            Err(e) => {
                for tmp in &staged {
                    let _ = std::fs::remove_file(tmp);
                }
                return Err(e);
            }
        }
    }
    for (tmp, &(path, _)) in staged.iter().zip(files) {
        if let Err(e) = std::fs::rename(tmp, path) {
            let _ = std::fs::remove_file(tmp);
            return Err(Error::io(path, e));
        }
    }
    let mut folders: Vec<&Path> = files.iter().map(|(path, _)| folder_of(path)).collect();
    folders.dedup();
    folders.into_iter().try_for_each(sync_folder)?;
    for &(path, _) in files {
        point(&format!("renamed {}", path.file_name().unwrap_or_default().to_string_lossy()));
    }
    Ok(())
}

/// Flush a folder's entries to disk, so that a file renamed into it is there after a power cut
/// (the file's data was flushed before the rename). POSIX only: elsewhere a rename's entry is
/// as durable as the file system makes it.
fn sync_folder(dir: &Path) -> Result<()> {
    #[cfg(unix)]
    std::fs::File::open(dir).and_then(|d| d.sync_all()).map_err(|e| Error::io(dir, e))?;
    #[cfg(not(unix))]
    let _ = dir;
    Ok(())
}

/// Remove the temporary files of `path` that killed processes left beside it (`.NAME.PID.tmp`
/// of a PID no longer running): what a command that writes one output file (not a run folder,
/// whose lock holder clears them) calls before writing it.
pub fn remove_killed_temporaries(path: &Path) -> Result<()> {
    let (dir, Some(name)) = (folder_of(path), path.file_name()) else { return Ok(()) };
    let prefix = format!(".{}.", name.to_string_lossy());
    let Ok(entries) = std::fs::read_dir(dir) else { return Ok(()) };
    for entry in entries.flatten() {
        let file = entry.file_name().to_string_lossy().into_owned();
        let pid = file.strip_prefix(&prefix).and_then(|rest| rest.strip_suffix(TEMPORARY)).and_then(|p| p.parse().ok());
        if pid.is_some_and(|pid| !process_alive(pid)) {
            std::fs::remove_file(entry.path()).map_err(|e| Error::io(entry.path(), e))?;
            point("removed a temporary file");
        }
    }
    Ok(())
}

/// `data` in a temporary file beside `path`, flushed to disk (removed again if that fails).
fn stage(path: &Path, data: &[u8]) -> Result<std::path::PathBuf> {
    let dir = folder_of(path);
    let name = path.file_name().ok_or_else(|| Error::invalid(format!("{} is not a file path", path.display())))?;
    let tmp = dir.join(format!(".{}.{}{TEMPORARY}", name.to_string_lossy(), std::process::id()));
    let result = (|| {
        let mut f = std::fs::File::create(&tmp)?;
        f.write_all(&data[..data.len() / 2])?;
        full_disk(name)?;
        f.write_all(&data[data.len() / 2..])?;
        f.sync_all()?;
        crash_point(name);
        point(&format!("staged {}", name.to_string_lossy()));
        Ok(())
    })();
    if let Err(e) = result {
        let _ = std::fs::remove_file(&tmp);
        return Err(Error::io(path, e));
    }
    Ok(tmp)
}

/// Pretty JSON, written atomically.
pub fn write_json(path: &Path, value: &impl serde::Serialize) -> Result<()> {
    let text = serde_json::to_string_pretty(value).map_err(|e| Error::invalid(format!("{}: {e}", path.display())))?;
    write_atomic(path, text.as_bytes())
}

/// A JSON file as `T`; errors name the file (and the line and column of a syntax error).
pub fn read_json<T: serde::de::DeserializeOwned>(path: &Path) -> Result<T> {
    let text = std::fs::read_to_string(path).map_err(|e| Error::io(path, e))?;
    let bad = |what: String| Error::bad_file(path, what);
    // serde_json keeps the last of a key given twice: which one the writer meant is a guess.
    if let Ok(TopKeys(keys)) = serde_json::from_str::<TopKeys>(&text)
        && let Some(twice) = keys.iter().enumerate().find(|(i, k)| keys[..*i].contains(k)).map(|(_, k)| k)
    {
        return Err(bad(format!("`{twice}` is given twice")));
    }
    serde_json::from_str(&text).map_err(|e| bad(e.to_string()))
}

/// The keys of a JSON document's top-level object, in order and with repeats (none for any
/// other document).
struct TopKeys(Vec<String>);

impl<'de> serde::Deserialize<'de> for TopKeys {
    fn deserialize<D: serde::Deserializer<'de>>(d: D) -> std::result::Result<Self, D::Error> {
        struct Visitor;
        impl<'de> serde::de::Visitor<'de> for Visitor {
            type Value = TopKeys;
            fn expecting(&self, f: &mut std::fmt::Formatter) -> std::fmt::Result {
                f.write_str("a JSON document")
            }
            fn visit_map<A: serde::de::MapAccess<'de>>(self, mut map: A) -> std::result::Result<TopKeys, A::Error> {
                let mut keys = Vec::new();
                while let Some(key) = map.next_key::<String>()? {
                    map.next_value::<serde::de::IgnoredAny>()?;
                    keys.push(key);
                }
                Ok(TopKeys(keys))
            }
            fn visit_seq<A: serde::de::SeqAccess<'de>>(self, mut seq: A) -> std::result::Result<TopKeys, A::Error> {
                while seq.next_element::<serde::de::IgnoredAny>()?.is_some() {}
                Ok(TopKeys(Vec::new()))
            }
        }
        d.deserialize_any(Visitor)
    }
}

/// Where `path` resolves to, whether or not it exists yet (its folder must, for a new file).
fn resolved(path: &Path) -> Option<std::path::PathBuf> {
    if let Ok(p) = path.canonicalize() {
        return Some(p);
    }
    let dir = folder_of(path);
    Some(dir.canonicalize().ok()?.join(path.file_name()?))
}

/// Refuse an output path that is one of the command's inputs (after resolving links and `..`).
pub fn check_not_an_input(output: &Path, inputs: &[&Path]) -> Result<()> {
    let out = resolved(output);
    for input in inputs {
        if out.is_some() && resolved(input) == out {
            return Err(Error::setting(
                "--out",
                format!("{} is an input of this command; choose another output path", output.display()),
            ));
        }
    }
    Ok(())
}

/// Refuse an output file that exists unless `replace` (`--force`) says to replace it.
pub fn check_replaceable(out: &Path, replace: bool) -> Result<()> {
    if out.exists() && !replace {
        let message = format!("{} exists; choose another --out, or --force to replace it", out.display());
        return Err(Error::setting("--out", message));
    }
    Ok(())
}

/// Check, before any work, that `dir` is (or can be made) a writable folder: its nearest
/// existing ancestor is a folder that takes a new file. Leaves nothing behind.
pub fn check_writable_folder(dir: &Path) -> Result<()> {
    if dir.exists() && !dir.is_dir() {
        return Err(Error::setting("--out", format!("{} exists and is not a folder", dir.display())));
    }
    let mut ancestor = dir;
    while !ancestor.exists() {
        ancestor = folder_of(ancestor);
    }
    if !ancestor.is_dir() {
        return Err(Error::setting(
            "--out",
            format!("cannot make {}: {} is not a folder", dir.display(), ancestor.display()),
        ));
    }
    let probe = ancestor.join(format!(".autojoin-probe.{}{TEMPORARY}", std::process::id()));
    std::fs::write(&probe, b"").map_err(|e| Error::io(ancestor, e))?;
    let _ = std::fs::remove_file(&probe);
    Ok(())
}

/// Whether process `pid` runs (Linux: it has a /proc entry and is no zombie, as a killed
/// process is until its parent reaps it; elsewhere a lock is never taken as stale).
pub fn process_alive(pid: u32) -> bool {
    let proc = Path::new("/proc");
    if !proc.is_dir() {
        return true;
    }
    match std::fs::read_to_string(proc.join(pid.to_string()).join("stat")) {
        // `pid (name) state ...`: the state follows the last parenthesis.
        Ok(stat) => stat
            .rsplit_once(')')
            .and_then(|(_, rest)| rest.trim_start().chars().next())
            .is_some_and(|s| s != 'Z' && s != 'X'),
        Err(_) => false,
    }
}
