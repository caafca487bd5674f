//! Small helpers shared by the recording writer and the file sinks: atomic file writes.
//!
//! A file is written under a temporary name in the same directory (`.NAME.tmp`), flushed, then
//! renamed over `NAME`, so a reader (or a resumed run) never sees half a file.

use std::fs::File;
use std::io::{self, BufWriter, Write};
use std::path::{Path, PathBuf};

/// The temporary name used while `path` is written.
pub fn temp_path(path: &Path) -> PathBuf {
    let name = path
        .file_name()
        .map(|n| n.to_string_lossy().into_owned())
        .unwrap_or_default();
    path.with_file_name(format!(".{name}.tmp"))
}

/// Writes `path` atomically: `write` gets a buffered file under the temporary name; on success
/// the file is flushed and renamed to `path`, on failure the temporary file is removed.
///
/// I/O errors of the create, flush and rename become `io_err(path, error)`: they name `path`, the
/// file the caller asked for (the temporary file is an implementation detail beside it).
pub fn write_atomic<E>(
    path: &Path,
    io_err: impl Fn(PathBuf, io::Error) -> E,
    write: impl FnOnce(&mut BufWriter<File>) -> Result<(), E>,
) -> Result<(), E> {
    let tmp = temp_path(path);
    let err = |e| io_err(path.to_path_buf(), e);
    let result = (|| {
        let mut w = BufWriter::new(File::create(&tmp).map_err(err)?);
        write(&mut w)?;
        w.flush().map_err(err)?;
        Ok::<(), E>(())
    })();
    match result {
        Ok(()) => std::fs::rename(&tmp, path).map_err(err),
        Err(e) => {
            let _ = std::fs::remove_file(&tmp);
            Err(e)
        }
    }
}
