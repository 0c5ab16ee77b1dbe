//! What the data directory knows of this station's runs without the database: the last run
//! id this station gave (`DATA_DIR/last_run_id`, written when a run starts and at each start
//! that reads the database) and the runs its recordings are named after (`run-N….mcap`). A
//! station that starts without its shared database numbers its next run from them.

use crate::ids::RunId;
use std::path::Path;

const FILE: &str = "last_run_id";

/// Note `id` as the last run given, unless a higher one is noted (written aside, synced and
/// renamed: a crash leaves the old one).
pub fn note(data_dir: &Path, id: RunId) {
    if noted(data_dir).is_some_and(|n| n >= id.0) {
        return;
    }
    write_id(data_dir, FILE, id);
}

/// `id` into `data_dir/name`, durably.
fn write_id(data_dir: &Path, name: &str, id: RunId) {
    use std::io::Write;
    let (path, aside) = (data_dir.join(name), data_dir.join(format!("{name}.new")));
    let r = std::fs::File::create(&aside)
        .and_then(|mut f| {
            writeln!(f, "{}", id.0)?;
            f.sync_all()
        })
        .and_then(|()| std::fs::rename(&aside, &path));
    if let Err(e) = r {
        tracing::warn!("cannot note a run id in {}: {e}", path.display());
    }
}

fn read_id(data_dir: &Path, name: &str) -> Option<i64> {
    std::fs::read_to_string(data_dir.join(name)).ok().and_then(|t| t.trim().parse::<i64>().ok())
}

fn noted(data_dir: &Path) -> Option<i64> {
    read_id(data_dir, FILE)
}

/// The first run a station numbered without its database, until the database has been seen
/// not to know it (`DATA_DIR/first_run_alone`): kept across restarts, so a spool whose runs
/// the database already holds (an older data directory) is never merged into them.
pub fn alone(data_dir: &Path) -> Option<RunId> {
    read_id(data_dir, ALONE).map(RunId)
}

/// Note `first` as numbered alone (an earlier, lower one is kept).
pub fn note_alone(data_dir: &Path, first: RunId) {
    if alone(data_dir).is_some_and(|a| a <= first) {
        return;
    }
    write_id(data_dir, ALONE, first);
}

/// The database was seen not to know the runs numbered alone.
pub fn clear_alone(data_dir: &Path) {
    match std::fs::remove_file(data_dir.join(ALONE)) {
        Ok(()) => {}
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => {}
        Err(e) => tracing::warn!("cannot remove {}: {e}", data_dir.join(ALONE).display()),
    }
}

const ALONE: &str = "first_run_alone";

/// The highest run id the data directory knows of, if any.
pub fn last(data_dir: &Path) -> Option<RunId> {
    let noted = noted(data_dir);
    let recorded =
        std::fs::read_dir(data_dir.join("recordings")).into_iter().flatten().flatten().filter_map(|e| {
            let name = e.file_name();
            let digits: String =
                name.to_str()?.strip_prefix("run-")?.chars().take_while(char::is_ascii_digit).collect();
            digits.parse::<i64>().ok()
        });
    noted.into_iter().chain(recorded).max().map(RunId)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_last_run_is_the_highest_noted_or_recorded() {
        let dir = tempfile::tempdir().unwrap();
        assert_eq!(last(dir.path()), None);
        note(dir.path(), RunId(3));
        assert_eq!(last(dir.path()), Some(RunId(3)));
        std::fs::create_dir(dir.path().join("recordings")).unwrap();
        for f in ["run-7.part2.mcap", "run-5.mcap", "notes.txt", "run-x.mcap"] {
            std::fs::write(dir.path().join("recordings").join(f), b"").unwrap();
        }
        assert_eq!(last(dir.path()), Some(RunId(7)));
        note(dir.path(), RunId(9));
        assert_eq!(last(dir.path()), Some(RunId(9)));
        note(dir.path(), RunId(4));
        assert_eq!(noted(dir.path()), Some(9), "never lowered");
    }

    #[test]
    fn the_first_run_alone_is_the_lowest_until_cleared() {
        let dir = tempfile::tempdir().unwrap();
        assert_eq!(alone(dir.path()), None);
        note_alone(dir.path(), RunId(5));
        note_alone(dir.path(), RunId(7));
        assert_eq!(alone(dir.path()), Some(RunId(5)));
        clear_alone(dir.path());
        clear_alone(dir.path());
        assert_eq!(alone(dir.path()), None);
    }
}
