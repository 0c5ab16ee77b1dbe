//! What sync reads and writes on disk: a recording opened only where the station records
//! (a regular file, no link followed), and a copy made inside the archive only.

use super::*;

/// A recording the database names, as sync may read it: the file of that name directly in
/// `recordings_dir`, a regular file, opened without following a symbolic link. A stored path
/// that names another folder (one that exists), or climbs with `..`, is refused, as is a link
/// or anything but a regular file: the message names the file and why.
pub(super) fn open_recording(
    recordings_dir: &Path,
    stored: &str,
) -> Result<(PathBuf, std::fs::File), String> {
    use std::os::unix::fs::OpenOptionsExt;
    let path = Path::new(stored);
    if path.components().any(|c| matches!(c, std::path::Component::ParentDir)) {
        return Err(format!("{stored} climbs out of its folder (`..`); not archived"));
    }
    let name = path.file_name().ok_or_else(|| format!("{stored} has no file name; not archived"))?;
    // The recordings folder itself, not a link to another (which would make any file there
    // the station's).
    if std::fs::symlink_metadata(recordings_dir).is_ok_and(|m| m.file_type().is_symlink()) {
        return Err(format!(
            "{stored}: the recordings folder {} is a symbolic link; not archived",
            recordings_dir.display()
        ));
    }
    let dir = std::fs::canonicalize(recordings_dir)
        .map_err(|e| format!("{stored}: the recordings folder {}: {e}", recordings_dir.display()))?;
    if path.is_absolute()
        && let Some(parent) = path.parent()
        && let Ok(parent) = std::fs::canonicalize(parent)
        && parent != dir
    {
        return Err(format!(
            "{stored} is outside the recordings folder {}; not archived",
            recordings_dir.display()
        ));
    }
    let src = dir.join(name);
    let file = match std::fs::OpenOptions::new().read(true).custom_flags(libc::O_NOFOLLOW).open(&src) {
        Ok(f) => f,
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => return Err(format!("{stored} is missing")),
        Err(e) if e.raw_os_error() == Some(libc::ELOOP) => {
            return Err(format!("{} is a symbolic link; not archived", src.display()));
        }
        Err(e) => return Err(format!("{}: {e}", src.display())),
    };
    let meta = file.metadata().map_err(|e| format!("{}: {e}", src.display()))?;
    if !meta.is_file() {
        return Err(format!("{} is not a regular file; not archived", src.display()));
    }
    // A recording the station wrote has one name; another name is another file's.
    if std::os::unix::fs::MetadataExt::nlink(&meta) > 1 {
        return Err(format!("{} has other hard links; not archived", src.display()));
    }
    Ok((src, file))
}

pub(super) async fn read_whole(mut file: std::fs::File) -> std::io::Result<Vec<u8>> {
    tokio::task::spawn_blocking(move || {
        let mut bytes = Vec::new();
        std::io::Read::read_to_end(&mut file, &mut bytes)?;
        Ok(bytes)
    })
    .await
    .map_err(std::io::Error::other)?
}

/// Write `bytes` to `dest` whole (a `.part` file, synced, renamed); `(false, 0)` when `dest`
/// is already there with the same contents.
pub(super) async fn archive_bytes(bytes: Vec<u8>, dest: &Path) -> std::io::Result<(bool, u64)> {
    let dest = dest.to_owned();
    tokio::task::spawn_blocking(move || {
        let len = bytes.len() as u64;
        if std::fs::symlink_metadata(&dest).is_ok_and(|m| m.is_file() && m.len() == len)
            && same_contents(&bytes, &dest)?
        {
            return Ok((false, 0));
        }
        use std::os::unix::fs::OpenOptionsExt;
        let parent = dest.parent().expect("an archive directory");
        std::fs::create_dir_all(parent)?;
        // The station's folder in the archive is a folder, not a link to elsewhere.
        if std::fs::symlink_metadata(parent)?.file_type().is_symlink() {
            return Err(std::io::Error::other(format!(
                "{} is a symbolic link; nothing written",
                parent.display()
            )));
        }
        let mut part = dest.clone().into_os_string();
        part.push(".part");
        let part = PathBuf::from(part);
        // A `.part` left behind (or a link planted there) is removed, not written through.
        match std::fs::remove_file(&part) {
            Ok(()) => {}
            Err(e) if e.kind() == std::io::ErrorKind::NotFound => {}
            Err(e) => return Err(e),
        }
        let mut f = std::fs::OpenOptions::new()
            .write(true)
            .create_new(true)
            .mode(0o640)
            .custom_flags(libc::O_NOFOLLOW)
            .open(&part)?;
        std::io::Write::write_all(&mut f, &bytes)?;
        f.sync_all()?;
        drop(f);
        std::fs::rename(&part, &dest)?;
        // The rename itself, on the directory.
        std::fs::File::open(parent)?.sync_all()?;
        Ok((true, len))
    })
    .await
    .map_err(std::io::Error::other)?
}

pub(super) fn same_contents(a: &[u8], b: &Path) -> std::io::Result<bool> {
    use sha2::Digest;
    let mut h = sha2::Sha256::new();
    std::io::copy(&mut std::fs::File::open(b)?, &mut h)?;
    Ok(sha2::Sha256::digest(a).to_vec() == h.finalize().to_vec())
}
