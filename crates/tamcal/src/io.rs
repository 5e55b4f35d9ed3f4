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
    write: impl FnOnce(&mut std::io::BufWriter<OutputFile>) -> Result<()>,
) -> Result<()> {
    let shown = path.display().to_string();
    if let Ok(meta) = std::fs::metadata(path) {
        if !meta.is_file() && !meta.is_dir() {
            let file = std::fs::OpenOptions::new()
                .write(true)
                .open(path)
                .map_err(|e| Error::io(&shown, e))?;
            // A device or pipe cannot be synced.
            let mut w = std::io::BufWriter::new(OutputFile::new(file, false));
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
    check_output_path(path)?;
    let dir = folder_of(path);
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
        let mut w = std::io::BufWriter::new(OutputFile::new(file, true));
        write(&mut w)?;
        let file = w
            .into_inner()
            .map_err(|e| Error::io(&shown, e.into_error()))?
            .finish()
            .map_err(|e| Error::io(&shown, e))?;
        file.sync_all().map_err(|e| Error::io(&shown, e))?;
        std::fs::rename(&tmp, path).map_err(|e| Error::io(&shown, e))
    })();
    if result.is_err() {
        let _ = std::fs::remove_file(&tmp);
    }
    result
}

/// Fails, saying what to do, where `path` cannot take an output file: it is a folder, or
/// its folder is not there. Commands check before their work, so that a long fit does
/// not end in an error and nothing saved.
pub fn check_output_path(path: &Path) -> Result<()> {
    let shown = path.display();
    if path.is_dir() {
        return Err(Error::Usage(format!(
            "{shown} is a folder: give the output a file name (in that folder, if it is to go there)"
        )));
    }
    let dir = folder_of(path);
    if !dir.is_dir() {
        return Err(Error::Usage(format!(
            "{shown}: there is no folder {}: create it first, or write the output elsewhere",
            dir.display()
        )));
    }
    Ok(())
}

/// Fails, saying so, where a file is in the way of the folder `dir` that outputs are to
/// go in ([`check_output_path`]'s counterpart for a folder of files).
pub fn check_output_folder(dir: &Path) -> Result<()> {
    if dir.exists() && !dir.is_dir() {
        return Err(Error::Usage(format!(
            "{} is a file, not a folder: give the folder the files are to go in",
            dir.display()
        )));
    }
    Ok(())
}

/// Creates the folder `dir`, and its parents, for outputs that are a folder of files.
pub fn create_folder(dir: &Path) -> Result<()> {
    check_output_folder(dir)?;
    std::fs::create_dir_all(dir).map_err(|e| Error::io(&dir.display().to_string(), e))
}

fn folder_of(path: &Path) -> &Path {
    path.parent()
        .filter(|p| !p.as_os_str().is_empty())
        .unwrap_or(Path::new("."))
}

/// Writes `text` to `path` atomically.
pub fn write_text(path: &Path, text: &str) -> Result<()> {
    let shown = path.display().to_string();
    write_atomically(path, |w| {
        w.write_all(text.as_bytes())
            .map_err(|e| Error::io(&shown, e))
    })
}

/// A file being written by [`write_atomically`]. A regular file's data go to disk while
/// it is written, not all in the sync before the rename: whenever another
/// [`OutputFile::EVERY`] bytes have been written, a helper thread syncs the file, and
/// the writer goes on. `apply` writes ~190 MB for a million rows; synced only at the
/// end, that sync kept it waiting a fifth of its run (0.29 s of 1.45 s, BENCHMARKS.md).
pub struct OutputFile {
    file: std::fs::File,
    /// Whether to sync as it is written (false for a device or a pipe).
    sync: bool,
    unsynced: usize,
    helper: Option<SyncHelper>,
}

struct SyncHelper {
    /// Holds at most one request: while the helper syncs, later ones are dropped, for
    /// its sync covers them or the next does.
    ask: std::sync::mpsc::SyncSender<()>,
    done: std::thread::JoinHandle<std::io::Result<()>>,
}

impl OutputFile {
    pub const EVERY: usize = 16 << 20;

    fn new(file: std::fs::File, sync: bool) -> Self {
        OutputFile {
            file,
            sync,
            unsynced: 0,
            helper: None,
        }
    }

    /// The file, once the helper has ended; the helper's error if a sync failed.
    fn finish(self) -> std::io::Result<std::fs::File> {
        if let Some(SyncHelper { ask, done }) = self.helper {
            drop(ask);
            done.join()
                .unwrap_or_else(|_| Err(std::io::Error::other("the sync thread panicked")))?;
        }
        Ok(self.file)
    }

    fn ask_for_sync(&mut self) -> std::io::Result<()> {
        if self.helper.is_none() {
            let file = self.file.try_clone()?;
            let (ask, asked) = std::sync::mpsc::sync_channel::<()>(1);
            let done = std::thread::spawn(move || {
                while asked.recv().is_ok() {
                    file.sync_data()?;
                }
                Ok(())
            });
            self.helper = Some(SyncHelper { ask, done });
        }
        if let Some(helper) = &self.helper {
            // Full: a sync is waiting to start, and will cover these bytes. Gone: the
            // helper ended on an error, which `finish` reports.
            let _ = helper.ask.try_send(());
        }
        Ok(())
    }
}

impl Write for OutputFile {
    fn write(&mut self, buf: &[u8]) -> std::io::Result<usize> {
        let n = self.file.write(buf)?;
        self.unsynced += n;
        if self.sync && self.unsynced >= Self::EVERY {
            self.unsynced = 0;
            self.ask_for_sync()?;
        }
        Ok(n)
    }

    fn flush(&mut self) -> std::io::Result<()> {
        self.file.flush()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_file_synced_as_it_is_written_holds_every_byte_and_nothing_else() {
        let dir = std::env::temp_dir().join(format!("tamcal-io-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let path = dir.join("big.bin");
        // Two and a half sync intervals, in writes that do not fall on their bounds.
        let piece: Vec<u8> = (0..=250u8).collect();
        let pieces = OutputFile::EVERY * 5 / 2 / piece.len();
        write_atomically(&path, |w| {
            assert!(w.get_ref().sync);
            for _ in 0..pieces {
                w.write_all(&piece).map_err(|e| Error::io("big.bin", e))?;
            }
            assert!(w.get_ref().helper.is_some(), "no sync while writing");
            Ok(())
        })
        .unwrap();
        let written = std::fs::read(&path).unwrap();
        assert_eq!(written.len(), pieces * piece.len());
        assert!(written.chunks(piece.len()).all(|c| c == piece));
        let names: Vec<_> = std::fs::read_dir(&dir)
            .unwrap()
            .map(|e| e.unwrap().file_name())
            .collect();
        assert_eq!(names, ["big.bin"]);
        std::fs::remove_dir_all(&dir).unwrap();
    }
}
