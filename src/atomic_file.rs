//! Output files replaced whole or not at all.
//!
//! Every file the binary writes (a replay's recording, `predict`'s and `labels`' JSON, a
//! calibration, a label heatmap, a data set's images and pose lists) is first written to a
//! temporary file beside it and renamed over it at the end, so a run that fails part-way (a
//! bad input, a full disk, a kill) leaves whatever file was there before untouched: an earlier
//! run's results are never lost to a half-written one. The rename also never writes through a
//! hard link, so an output that is another name of an input stays intact.
//!
//! `tempfile` makes the temporary file (unique name, removed if dropped); what it does not do,
//! and this module adds, is keep what writing the file in place would have kept: the replaced
//! file's permissions, a symbolic link (its target is replaced, the link kept), and the cases
//! a rename cannot serve, which are written in place as before —
//! - a file that is read-only or belongs to another user or group (a rename would replace a
//!   protected file, or change its owner);
//! - a dangling symbolic link (writing creates its target);
//! - anything under `/dev` or `/proc` (`/dev/stdout` redirected to a file: a rename would
//!   replace the file behind the shell's descriptor);
//! - a folder where no file can be made (read-only);
//! - an output that is a mount point (a file bind-mounted into a container) or whose rename
//!   crosses file systems: the finished temporary file is copied over it. That copy cannot be
//!   atomic; if it fails (a full disk), the complete output is kept in the temporary file and
//!   the error says where.

use std::fs::File;
use std::io::{self, Write};
use std::path::{Path, PathBuf};

/// Where an output at some path is written.
#[derive(Debug)]
pub enum Destination {
    /// A temporary file beside the target, open for writing, and what renames it over the
    /// target ([`Pending::commit`]).
    Temporary(File, Pending),
    /// The path exists and is no regular file (`/dev/null`, a FIFO): it can only be written in
    /// place.
    NotRegular,
    /// A regular file (or the place for one) that is written in place: see the
    /// [module docs](self) for when.
    InPlace,
}

/// A temporary file that becomes the output when committed (and is removed if dropped).
#[derive(Debug)]
pub struct Pending {
    temp: tempfile::TempPath,
    target: PathBuf,
}

impl Pending {
    /// Renames the temporary file over the output (its contents must be written and flushed).
    /// Where the output cannot be renamed over (a mount point, another file system), its
    /// contents are copied over it instead.
    pub fn commit(self) -> io::Result<()> {
        match self.temp.persist(&self.target) {
            Ok(()) => Ok(()),
            Err(e)
                if matches!(
                    e.error.kind(),
                    io::ErrorKind::ResourceBusy | io::ErrorKind::CrossesDevices
                ) =>
            {
                copy_over(e.path, &self.target)
            }
            Err(e) => Err(e.error),
        }
    }

    /// The file the rename will replace (the output, or the file a symbolic link at it names).
    pub fn target(&self) -> &Path {
        &self.target
    }
}

/// Copies the finished `temp` over `target` (where no rename can replace it). The temporary
/// file is removed once the copy is complete; if the copy fails it is kept, and the error
/// names it: it then holds the only complete copy of the output (the target may be cut short).
fn copy_over(temp: tempfile::TempPath, target: &Path) -> io::Result<()> {
    let mut opened = false;
    let copied = (|| {
        let mut from = File::open(&temp)?;
        let mut to = File::create(target)?;
        opened = true;
        io::copy(&mut from, &mut to)?;
        to.flush()
    })();
    let Err(e) = copied else {
        return Ok(()); // (`temp` is removed as it drops.)
    };
    let state = if opened {
        "is incomplete"
    } else {
        "was not changed"
    };
    let kept = match temp.keep() {
        Ok(path) => format!("the complete output is kept at {}", path.display()),
        Err(k) => format!("the complete output could not be kept either: {}", k.error),
    };
    Err(io::Error::new(
        e.kind(),
        format!(
            "copying the output over {} failed ({e}): it {state}; {kept}",
            target.display()
        ),
    ))
}

/// Makes the temporary file for an output at `path`: `.NAME.XXXXXX.partial` in the folder of
/// `path` (of the file it links to, for a symbolic link), with the permissions of the file it
/// will replace, or those `File::create` gives a new file. An error is one creating the
/// temporary file other than a refused permission (a full disk, a missing folder): the output,
/// written in place, would fail the same way after being truncated.
pub fn destination(path: &Path) -> io::Result<Destination> {
    // (`metadata` follows symbolic links.)
    let existing = std::fs::metadata(path).ok();
    let special = path.starts_with("/dev") || path.starts_with("/proc");
    match &existing {
        Some(m) if !m.is_file() => return Ok(Destination::NotRegular),
        Some(m) if special || m.permissions().readonly() => return Ok(Destination::InPlace),
        None if special => return Ok(Destination::InPlace),
        None if std::fs::symlink_metadata(path).is_ok() => return Ok(Destination::InPlace),
        _ => {}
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
    // A new file gets the permissions `File::create` would give it (0o666 less the umask), not
    // a temporary file's 0o600.
    #[cfg(unix)]
    {
        use std::os::unix::fs::PermissionsExt;
        builder.permissions(std::fs::Permissions::from_mode(0o666));
    }
    let temp = match builder.tempfile_in(dir) {
        Ok(temp) => temp,
        Err(e) if e.kind() == io::ErrorKind::PermissionDenied => return Ok(Destination::InPlace),
        Err(e) => {
            // tempfile's error names the temporary file (`REASON at path ".out.json.Xa9.partial"`),
            // which the user never asked for: name the folder, and keep the system's reason.
            let text = e.to_string();
            let reason = text.split(" at path ").next().unwrap_or(&text);
            return Err(io::Error::new(
                e.kind(),
                format!("cannot create a file in {}: {reason}", dir.display()),
            ));
        }
    };
    if let Some(m) = &existing {
        #[cfg(unix)]
        {
            // Another owner's (or group's) file keeps them: written in place, as before.
            use std::os::unix::fs::MetadataExt;
            let made = temp.as_file().metadata()?;
            if (made.uid(), made.gid()) != (m.uid(), m.gid()) {
                return Ok(Destination::InPlace);
            }
        }
        // Set on the open file, past the umask that applied when it was created.
        temp.as_file().set_permissions(m.permissions())?;
    }
    let (file, temp) = temp.into_parts();
    Ok(Destination::Temporary(file, Pending { temp, target }))
}

/// Writes `contents` to `path` whole or not at all (see the [module docs](self)); a path that
/// is no regular file, or one of the cases the module docs list, is written in place.
///
/// ```
/// let dir = tempfile::tempdir().unwrap();
/// let path = dir.path().join("out.json");
/// gaussloc::atomic_file::write(&path, b"{}\n").unwrap();
/// assert_eq!(std::fs::read(&path).unwrap(), b"{}\n");
/// ```
pub fn write(path: &Path, contents: &[u8]) -> io::Result<()> {
    match destination(path)? {
        Destination::Temporary(mut file, pending) => {
            file.write_all(contents)?;
            file.flush()?;
            drop(file);
            pending.commit()
        }
        Destination::NotRegular | Destination::InPlace => std::fs::write(path, contents),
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

    /// A copy over the output that fails (here onto `/dev/full`: no space left) keeps the
    /// complete output in the temporary file and names it; one that succeeds leaves nothing.
    /// Before, the temporary file was removed: the run's only complete output was lost.
    #[test]
    fn a_failed_copy_over_the_output_keeps_the_complete_one() {
        let dir = tempfile::tempdir().unwrap();
        let temp_of = |content: &[u8]| {
            let mut t = tempfile::NamedTempFile::new_in(dir.path()).unwrap();
            t.write_all(content).unwrap();
            t.into_temp_path()
        };
        let out = dir.path().join("out.mcap");
        copy_over(temp_of(b"results"), &out).unwrap();
        assert_eq!(std::fs::read(&out).unwrap(), b"results");
        assert_eq!(names(dir.path()), ["out.mcap"]);
        let full = Path::new("/dev/full");
        if !full.exists() {
            return;
        }
        let e = copy_over(temp_of(b"results"), full)
            .unwrap_err()
            .to_string();
        assert!(
            e.contains("/dev/full") && e.contains("is incomplete"),
            "{e}"
        );
        let kept: Vec<String> = names(dir.path())
            .into_iter()
            .filter(|n| n != "out.mcap")
            .collect();
        assert_eq!(kept.len(), 1, "{kept:?}");
        assert!(e.contains(&kept[0]), "{e}");
        assert_eq!(
            std::fs::read(dir.path().join(&kept[0])).unwrap(),
            b"results"
        );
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
        let Ok(Destination::Temporary(mut file, pending)) = destination(&path) else {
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
        // 0o666: bits a umask of 022 would strip from a file created with this mode.
        std::fs::set_permissions(&real, std::fs::Permissions::from_mode(0o666)).unwrap();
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
        assert_eq!(mode & 0o777, 0o666);
    }

    #[cfg(unix)]
    #[test]
    fn a_dangling_symbolic_link_gets_its_target_written() {
        let dir = tempfile::tempdir().unwrap();
        let real = dir.path().join("elsewhere.json");
        let link = dir.path().join("link.json");
        std::os::unix::fs::symlink(&real, &link).unwrap();
        write(&link, b"new").unwrap();
        assert!(std::fs::symlink_metadata(&link).unwrap().is_symlink());
        assert_eq!(std::fs::read(&real).unwrap(), b"new");
    }

    /// A read-only file is written in place: refused where the permissions bite (not as root),
    /// never silently replaced by a new file.
    #[cfg(unix)]
    #[test]
    fn a_read_only_file_is_written_in_place() {
        use std::os::unix::fs::{MetadataExt, PermissionsExt};
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("protected.json");
        std::fs::write(&path, b"old").unwrap();
        std::fs::set_permissions(&path, std::fs::Permissions::from_mode(0o444)).unwrap();
        let inode = std::fs::metadata(&path).unwrap().ino();
        assert!(matches!(destination(&path), Ok(Destination::InPlace)));
        match write(&path, b"new") {
            Ok(()) => assert_eq!(std::fs::read(&path).unwrap(), b"new"),
            Err(e) => {
                assert_eq!(e.kind(), io::ErrorKind::PermissionDenied);
                assert_eq!(std::fs::read(&path).unwrap(), b"old");
            }
        }
        let m = std::fs::metadata(&path).unwrap();
        assert_eq!((m.ino(), m.permissions().mode() & 0o777), (inode, 0o444));
    }

    /// Another user's file keeps its owner: written in place (the test needs root, to hand
    /// the file to another user; elsewhere it checks nothing).
    #[cfg(unix)]
    #[test]
    fn another_users_file_keeps_its_owner() {
        use std::os::unix::fs::MetadataExt;
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("theirs.json");
        std::fs::write(&path, b"old").unwrap();
        if std::os::unix::fs::chown(&path, Some(1), Some(1)).is_err() {
            eprintln!("not root: cannot give the file to another user");
            return;
        }
        assert!(matches!(destination(&path), Ok(Destination::InPlace)));
        write(&path, b"new").unwrap();
        let m = std::fs::metadata(&path).unwrap();
        assert_eq!((m.uid(), m.gid()), (1, 1));
        assert_eq!(std::fs::read(&path).unwrap(), b"new");
    }

    #[test]
    fn a_missing_folder_is_an_error() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("no/such/folder/out.json");
        let e = write(&path, b"x").unwrap_err();
        assert_eq!(e.kind(), io::ErrorKind::NotFound);
        // The error names the folder, not the temporary file the user never asked for.
        let text = e.to_string();
        assert!(
            text.contains("cannot create a file in") && text.contains("no/such/folder"),
            "{text}"
        );
        assert!(!text.contains(".partial"), "{text}");
    }

    /// Where the rename cannot replace the output (here: the temporary file on another file
    /// system; in use, a file bind-mounted into a container), its contents are copied over it.
    #[cfg(target_os = "linux")]
    #[test]
    fn a_rename_across_file_systems_copies_instead() {
        use std::os::unix::fs::MetadataExt;
        let dir = tempfile::tempdir().unwrap();
        let other = Path::new("/dev/shm");
        let device = |p: &Path| std::fs::metadata(p).map(|m| m.dev()).ok();
        if device(other).is_none() || device(other) == device(dir.path()) {
            eprintln!("no second file system to try");
            return;
        }
        let target = dir.path().join("out.json");
        std::fs::write(&target, b"old").unwrap();
        let mut temp = tempfile::NamedTempFile::new_in(other).unwrap();
        temp.write_all(b"new contents").unwrap();
        let temp = temp.into_temp_path();
        let temp_path = temp.to_path_buf();
        let pending = Pending {
            temp,
            target: target.clone(),
        };
        pending.commit().unwrap();
        assert_eq!(std::fs::read(&target).unwrap(), b"new contents");
        assert!(!temp_path.exists(), "the temporary file is removed");
    }

    #[cfg(unix)]
    #[test]
    fn a_device_is_written_in_place() {
        let path = Path::new("/dev/null");
        assert!(matches!(destination(path), Ok(Destination::NotRegular)));
        write(path, b"discarded").unwrap();
    }
}
