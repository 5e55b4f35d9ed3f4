//! Output files are written whole or not at all.

use std::io::Write;
use std::path::Path;

use crate::error::{Error, Result};

/// Writes through `write` into a temporary file beside `path`, then renames it over
/// `path`. If `write` fails, the temporary file is removed and `path` is untouched.
///
/// A `path` that is a device or a pipe (`/dev/null`, a named pipe another program
/// reads) is written in place, as it comes: renaming over it would put a regular file
/// where the device was, and every later writer to `/dev/null` would fill that file.
/// A symbolic link is followed, so that the link stays and its target gets the file.
pub fn write_atomically(
    path: &Path,
    write: impl FnOnce(&mut std::io::BufWriter<std::fs::File>) -> Result<()>,
) -> Result<()> {
    let shown = path.display().to_string();
    if let Ok(meta) = std::fs::metadata(path) {
        if !meta.is_file() && !meta.is_dir() {
            let file = std::fs::OpenOptions::new()
                .write(true)
                .open(path)
                .map_err(|e| Error::io(&shown, e))?;
            let mut w = std::io::BufWriter::new(file);
            write(&mut w)?;
            return w.flush().map_err(|e| Error::io(&shown, e));
        }
    }
    let resolved;
    let path = match std::fs::symlink_metadata(path) {
        Ok(m) if m.file_type().is_symlink() => {
            // A link to a file not there yet names where it is to be.
            resolved = match std::fs::canonicalize(path) {
                Ok(p) => p,
                Err(_) => {
                    let target = std::fs::read_link(path).map_err(|e| Error::io(&shown, e))?;
                    path.parent().unwrap_or(Path::new(".")).join(target)
                }
            };
            resolved.as_path()
        }
        _ => path,
    };
    let dir = path
        .parent()
        .filter(|p| !p.as_os_str().is_empty())
        .unwrap_or(Path::new("."));
    let name = path
        .file_name()
        .ok_or_else(|| Error::Usage(format!("{shown}: not a file name")))?;
    let tmp = dir.join(format!(
        ".{}.{}.tmp",
        name.to_string_lossy(),
        std::process::id()
    ));
    let result = (|| {
        let file = std::fs::File::create(&tmp).map_err(|e| Error::io(&shown, e))?;
        let mut w = std::io::BufWriter::new(file);
        write(&mut w)?;
        let file = w
            .into_inner()
            .map_err(|e| Error::io(&shown, e.into_error()))?;
        file.sync_all().map_err(|e| Error::io(&shown, e))?;
        std::fs::rename(&tmp, path).map_err(|e| Error::io(&shown, e))
    })();
    if result.is_err() {
        let _ = std::fs::remove_file(&tmp);
    }
    result
}

/// Writes `text` to `path` atomically.
pub fn write_text(path: &Path, text: &str) -> Result<()> {
    let shown = path.display().to_string();
    write_atomically(path, |w| {
        w.write_all(text.as_bytes())
            .map_err(|e| Error::io(&shown, e))
    })
}
