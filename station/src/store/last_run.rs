//! What the data directory knows of this station's runs without the database: the last run
//! id this station gave (`DATA_DIR/last_run_id`, written when a run starts and at each start
//! that reads the database) and the runs its recordings are named after (`run-N….mcap`). A
//! station that starts without its shared database numbers its next run from them.

use crate::ids::RunId;
use std::path::Path;

const FILE: &str = "last_run_id";

/// Note `id` as the last run given (written aside and renamed: a crash leaves the old one).
pub fn note(data_dir: &Path, id: RunId) {
    let (path, aside) = (data_dir.join(FILE), data_dir.join(format!("{FILE}.new")));
    let r = std::fs::write(&aside, format!("{}\n", id.0)).and_then(|()| std::fs::rename(&aside, &path));
    if let Err(e) = r {
        tracing::warn!("cannot note the last run id in {}: {e}", path.display());
    }
}

/// The highest run id the data directory knows of, if any.
pub fn last(data_dir: &Path) -> Option<RunId> {
    let noted = std::fs::read_to_string(data_dir.join(FILE)).ok().and_then(|t| t.trim().parse::<i64>().ok());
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
    }
}
