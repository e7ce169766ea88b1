//! Output files replaced whole or not at all.
//!
//! Every file the binary writes (a replay's recording, `predict`'s and `labels`' JSON, a
//! calibration, a data set's pose lists) is first written to a temporary file beside it and
//! renamed over it at the end, so a run that fails part-way (a bad input, a full disk, a
//! kill) leaves whatever file was there before untouched: an earlier run's results are never
//! lost to a half-written one. The rename also never writes through a hard link, so an output
//! that is another name of an input stays intact.
//!
//! `tempfile` makes the temporary file (unique name, removed if dropped); what it does not do,
//! and this module adds, is keep the replaced file's permissions and follow a symbolic link
//! (its target is replaced, the link kept), as writing the file in place would.

use std::fs::File;
use std::io::{self, Write};
use std::path::{Path, PathBuf};

/// Where an output at some path is written.
#[derive(Debug)]
pub enum Destination {
    /// A temporary file beside the target, open for writing, and what renames it over the
    /// target ([`Pending::commit`]).
    Temporary(File, Pending),
    /// The path exists and is no regular file (`/dev/null`, `/dev/stdout`, a FIFO): it can only
    /// be written in place.
    NotRegular,
    /// No temporary file can be made beside it (e.g. a writable file in a read-only folder):
    /// write in place.
    NoTemporary,
}

/// A temporary file that becomes the output when committed (and is removed if dropped).
#[derive(Debug)]
pub struct Pending {
    temp: tempfile::TempPath,
    target: PathBuf,
}

impl Pending {
    /// Renames the temporary file over the output (its contents must be written and flushed).
    pub fn commit(self) -> io::Result<()> {
        self.temp.persist(&self.target).map_err(|e| e.error)
    }

    /// The file the rename will replace (the output, or the file a symbolic link at it names).
    pub fn target(&self) -> &Path {
        &self.target
    }
}

/// Makes the temporary file for an output at `path`: `.NAME.XXXXXX.partial` in the folder of
/// `path` (of the file it links to, for a symbolic link), with the permissions of the file it
/// will replace, or those `File::create` gives a new file.
pub fn destination(path: &Path) -> Destination {
    // (`metadata` follows symbolic links.)
    let existing = std::fs::metadata(path).ok();
    if existing.as_ref().is_some_and(|m| !m.is_file()) {
        return Destination::NotRegular;
    }
    let target = match &existing {
        Some(_) => std::fs::canonicalize(path).unwrap_or_else(|_| path.to_path_buf()),
        None => path.to_path_buf(),
    };
    let dir = match target.parent() {
        Some(d) if !d.as_os_str().is_empty() => d,
        _ => Path::new("."),
    };
    let name = target.file_name().map(|n| n.to_string_lossy().into_owned());
    let prefix = format!(".{}.", name.as_deref().unwrap_or("output"));
    let mut builder = tempfile::Builder::new();
    builder.prefix(&prefix).suffix(".partial");
    // The final file gets the permissions `File::create` would give a new one (0o666 less
    // the umask), not a temporary file's 0o600; an existing one keeps its own.
    #[cfg(unix)]
    {
        use std::os::unix::fs::PermissionsExt;
        builder.permissions(std::fs::Permissions::from_mode(0o666));
    }
    if let Some(m) = &existing {
        builder.permissions(m.permissions());
    }
    match builder.tempfile_in(dir) {
        Ok(temp) => {
            let (file, temp) = temp.into_parts();
            Destination::Temporary(file, Pending { temp, target })
        }
        Err(_) => Destination::NoTemporary,
    }
}

/// Writes `contents` to `path` whole or not at all (see the [module docs](self)); a path that
/// is no regular file, or beside which no temporary file can be made, is written in place.
///
/// ```
/// let dir = tempfile::tempdir().unwrap();
/// let path = dir.path().join("out.json");
/// gaussloc::atomic_file::write(&path, b"{}\n").unwrap();
/// assert_eq!(std::fs::read(&path).unwrap(), b"{}\n");
/// ```
pub fn write(path: &Path, contents: &[u8]) -> io::Result<()> {
    match destination(path) {
        Destination::Temporary(mut file, pending) => {
            file.write_all(contents)?;
            file.flush()?;
            pending.commit()
        }
        Destination::NotRegular | Destination::NoTemporary => std::fs::write(path, contents),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Names in `dir`, sorted (to see that no temporary file is left behind).
    fn names(dir: &Path) -> Vec<String> {
        let mut n: Vec<String> = std::fs::read_dir(dir)
            .unwrap()
            .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
            .collect();
        n.sort();
        n
    }

    #[test]
    fn replaces_the_file_whole_and_leaves_nothing_beside_it() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("out.json");
        write(&path, b"first").unwrap();
        write(&path, b"second").unwrap();
        assert_eq!(std::fs::read(&path).unwrap(), b"second");
        assert_eq!(names(dir.path()), ["out.json"]);
    }

    #[test]
    fn an_uncommitted_output_leaves_the_old_file_untouched() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("out.json");
        std::fs::write(&path, b"earlier results").unwrap();
        let Destination::Temporary(mut file, pending) = destination(&path) else {
            panic!("a temporary file")
        };
        file.write_all(b"half of a new").unwrap();
        drop(file);
        assert_eq!(pending.target(), std::fs::canonicalize(&path).unwrap());
        drop(pending); // the run failed before committing
        assert_eq!(std::fs::read(&path).unwrap(), b"earlier results");
        assert_eq!(
            names(dir.path()),
            ["out.json"],
            "the temporary file is removed"
        );
    }

    #[test]
    fn a_hard_link_to_the_output_keeps_the_old_contents() {
        let dir = tempfile::tempdir().unwrap();
        let input = dir.path().join("input.json");
        let output = dir.path().join("output.json");
        std::fs::write(&input, b"input").unwrap();
        std::fs::hard_link(&input, &output).unwrap();
        write(&output, b"output").unwrap();
        assert_eq!(std::fs::read(&input).unwrap(), b"input");
        assert_eq!(std::fs::read(&output).unwrap(), b"output");
    }

    #[cfg(unix)]
    #[test]
    fn keeps_permissions_and_follows_symbolic_links() {
        use std::os::unix::fs::PermissionsExt;
        let dir = tempfile::tempdir().unwrap();
        let real = dir.path().join("real.json");
        std::fs::write(&real, b"old").unwrap();
        std::fs::set_permissions(&real, std::fs::Permissions::from_mode(0o640)).unwrap();
        let link = dir.path().join("link.json");
        std::os::unix::fs::symlink(&real, &link).unwrap();
        write(&link, b"new").unwrap();
        assert!(
            std::fs::symlink_metadata(&link)
                .unwrap()
                .file_type()
                .is_symlink()
        );
        assert_eq!(std::fs::read(&real).unwrap(), b"new");
        let mode = std::fs::metadata(&real).unwrap().permissions().mode();
        assert_eq!(mode & 0o777, 0o640);
    }

    #[cfg(unix)]
    #[test]
    fn a_device_is_written_in_place() {
        let path = Path::new("/dev/null");
        assert!(matches!(destination(path), Destination::NotRegular));
        write(path, b"discarded").unwrap();
    }
}
