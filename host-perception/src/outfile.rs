//! Output files that never destroy their inputs and never leave a half-written target.
//!
//! [`OutputFile::create`] refuses a target that is one of the inputs (the same path,
//! a symlink to it, or another name of the same inode) before anything is opened for
//! writing, then writes to a temporary file beside the target (same folder, so the
//! final rename is atomic). [`OutputFile::commit`] flushes it and renames it over the
//! target; dropped without a commit, the temporary file is removed and the previous
//! target, if any, is left as it was.

use std::fs::File;
use std::io::{self, Seek, SeekFrom, Write};
use std::path::{Path, PathBuf};
use thiserror::Error;

/// Why an output file could not be set up or finished.
#[derive(Debug, Error)]
pub enum OutFileError {
    /// The target is one of the inputs (by path, symlink or inode).
    #[error("refusing to write {target}: it is the input {input}")]
    SameAsInput {
        /// The output path as given.
        target: String,
        /// The input it would overwrite.
        input: String,
    },
    /// The target names a folder.
    #[error("cannot write {0}: it is a folder")]
    IsDir(String),
    /// The target's folder does not exist.
    #[error("cannot write {path}: its folder {folder} does not exist")]
    NoFolder {
        /// The output path as given.
        path: String,
        /// The folder that is missing.
        folder: String,
    },
    /// Creating, writing or renaming failed.
    #[error("writing {path}: {source}")]
    Io {
        /// The file concerned.
        path: String,
        /// The cause.
        source: io::Error,
    },
}

/// True when `a` and `b` name the same file: equal after resolving symlinks, or the
/// same device and inode (hard links). A path that does not exist matches nothing.
pub fn same_file(a: &Path, b: &Path) -> bool {
    if let (Ok(ca), Ok(cb)) = (a.canonicalize(), b.canonicalize())
        && ca == cb
    {
        return true;
    }
    same_inode(a, b)
}

#[cfg(unix)]
fn same_inode(a: &Path, b: &Path) -> bool {
    use std::os::unix::fs::MetadataExt;
    match (std::fs::metadata(a), std::fs::metadata(b)) {
        (Ok(ma), Ok(mb)) => ma.dev() == mb.dev() && ma.ino() == mb.ino(),
        _ => false,
    }
}

#[cfg(not(unix))]
fn same_inode(_: &Path, _: &Path) -> bool {
    false
}

/// Refuses `target` when it is any of `inputs`, a folder, or in a missing folder.
pub fn check_target(target: &Path, inputs: &[&Path]) -> Result<(), OutFileError> {
    let show = |p: &Path| p.display().to_string();
    for input in inputs {
        if same_file(target, input) {
            return Err(OutFileError::SameAsInput {
                target: show(target),
                input: show(input),
            });
        }
    }
    if target.is_dir() {
        return Err(OutFileError::IsDir(show(target)));
    }
    let folder = folder_of(target);
    if !folder.is_dir() {
        return Err(OutFileError::NoFolder {
            path: show(target),
            folder: show(folder),
        });
    }
    Ok(())
}

fn folder_of(target: &Path) -> &Path {
    match target.parent() {
        Some(p) if !p.as_os_str().is_empty() => p,
        _ => Path::new("."),
    }
}

/// A file being written beside its target, renamed over it by [`OutputFile::commit`].
#[derive(Debug)]
pub struct OutputFile {
    file: Option<File>,
    tmp: PathBuf,
    target: PathBuf,
}

impl OutputFile {
    /// Checks `target` against `inputs` (see [`check_target`]) and creates the
    /// temporary file `.NAME.PID.tmp` in the target's folder.
    pub fn create(target: &Path, inputs: &[&Path]) -> Result<Self, OutFileError> {
        check_target(target, inputs)?;
        let name = target
            .file_name()
            .map(|n| n.to_string_lossy().into_owned())
            .unwrap_or_else(|| "output".into());
        let tmp = folder_of(target).join(format!(".{name}.{}.tmp", std::process::id()));
        let file = std::fs::OpenOptions::new()
            .write(true)
            .read(true)
            .create_new(true)
            .open(&tmp)
            .map_err(|source| OutFileError::Io {
                path: format!("a temporary file beside {}", target.display()),
                source,
            })?;
        Ok(Self {
            file: Some(file),
            tmp,
            target: target.to_owned(),
        })
    }

    /// The temporary file's path (where the bytes are until the commit).
    pub fn temp_path(&self) -> &Path {
        &self.tmp
    }

    /// Flushes the file to disk and renames it over the target.
    pub fn commit(mut self) -> Result<(), OutFileError> {
        let io = |path: &Path| {
            let path = path.display().to_string();
            move |source| OutFileError::Io { path, source }
        };
        if let Some(f) = self.file.take() {
            f.sync_all().map_err(io(&self.tmp))?;
        }
        std::fs::rename(&self.tmp, &self.target).map_err(io(&self.target))
    }

    fn file(&mut self) -> io::Result<&mut File> {
        self.file
            .as_mut()
            .ok_or_else(|| io::Error::other("output file already committed"))
    }
}

impl Write for OutputFile {
    fn write(&mut self, buf: &[u8]) -> io::Result<usize> {
        self.file()?.write(buf)
    }
    fn flush(&mut self) -> io::Result<()> {
        self.file()?.flush()
    }
}

impl Seek for OutputFile {
    fn seek(&mut self, pos: SeekFrom) -> io::Result<u64> {
        self.file()?.seek(pos)
    }
}

impl Drop for OutputFile {
    fn drop(&mut self) {
        if self.file.take().is_some() {
            // Not committed: the target keeps its previous content.
            let _ = std::fs::remove_file(&self.tmp);
        }
    }
}

#[cfg(test)]
#[allow(clippy::unwrap_used)]
mod tests {
    use super::*;

    fn dir(name: &str) -> PathBuf {
        let d =
            std::env::temp_dir().join(format!("subtrack-outfile-{name}-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&d);
        std::fs::create_dir_all(&d).unwrap();
        d
    }

    #[test]
    fn refuses_the_input_by_path_symlink_and_hard_link() {
        let d = dir("same");
        let input = d.join("in.raw");
        std::fs::write(&input, b"data").unwrap();
        assert!(OutputFile::create(&input, &[&input]).is_err());
        let dotted = d.join(".").join("in.raw");
        assert!(OutputFile::create(&dotted, &[&input]).is_err());
        #[cfg(unix)]
        {
            let link = d.join("link.raw");
            std::os::unix::fs::symlink(&input, &link).unwrap();
            assert!(OutputFile::create(&link, &[&input]).is_err());
            assert!(OutputFile::create(&input, &[&link]).is_err());
            let hard = d.join("hard.raw");
            std::fs::hard_link(&input, &hard).unwrap();
            assert!(OutputFile::create(&hard, &[&input]).is_err());
        }
        assert_eq!(std::fs::read(&input).unwrap(), b"data");
        std::fs::remove_dir_all(&d).unwrap();
    }

    #[test]
    fn the_target_changes_only_on_commit() {
        let d = dir("commit");
        let target = d.join("out.csv");
        std::fs::write(&target, b"old").unwrap();
        {
            let mut f = OutputFile::create(&target, &[]).unwrap();
            f.write_all(b"new").unwrap();
            assert_eq!(std::fs::read(&target).unwrap(), b"old");
        }
        assert_eq!(
            std::fs::read(&target).unwrap(),
            b"old",
            "dropped: unchanged"
        );
        assert_eq!(
            std::fs::read_dir(&d).unwrap().count(),
            1,
            "temp file removed"
        );
        let mut f = OutputFile::create(&target, &[]).unwrap();
        f.write_all(b"new").unwrap();
        f.commit().unwrap();
        assert_eq!(std::fs::read(&target).unwrap(), b"new");
        std::fs::remove_dir_all(&d).unwrap();
    }

    #[test]
    fn refuses_folders_and_missing_folders() {
        let d = dir("folders");
        assert!(matches!(
            OutputFile::create(&d, &[]),
            Err(OutFileError::IsDir(_))
        ));
        let missing = d.join("missing").join("o.mcap");
        let e = OutputFile::create(&missing, &[]).unwrap_err();
        assert!(e.to_string().contains("does not exist"), "{e}");
        std::fs::remove_dir_all(&d).unwrap();
    }
}
