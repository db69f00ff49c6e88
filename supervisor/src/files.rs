//! The files the supervisor writes, and the directory it writes a report
//! into.
//!
//! - Every file is created anew: an earlier file of that name (or a
//!   symlink planted in its place) is removed first, and the new one is
//!   opened with `O_CREAT | O_EXCL | O_NOFOLLOW`, so a symlink that appears
//!   between the two is never followed.
//! - A report directory ([`prepare_report_dir`]) is refused (before anything
//!   starts) when it is not a directory or cannot be written; the files of
//!   an earlier report in it are removed before the new run writes, so two
//!   runs never mix, and files that are not a report's are left alone.

use std::fs::{File, OpenOptions};
use std::io::{self, Write};
use std::os::unix::fs::OpenOptionsExt;
use std::path::Path;

/// The files and folders of a run's report (`simulate`, `run`, a sweep
/// point), removed from a directory before a new report is written there.
pub const REPORT_ENTRIES: &[&str] = &[
    "timeseries.csv",
    "summary.json",
    "fig3.svg",
    "config.toml",
    "histograms",
    "run.mcap",
];

/// The file extensions inside a report's `histograms/`.
const HISTOGRAM_FILES: &[&str] = &["hgrm", "svg"];

/// Creates `path` anew for writing (see the module documentation).
pub fn create_new(path: &Path) -> io::Result<File> {
    let failed =
        |e: io::Error| io::Error::new(e.kind(), format!("cannot write {}: {e}", path.display()));
    match std::fs::remove_file(path) {
        Ok(()) => {}
        Err(e) if e.kind() == io::ErrorKind::NotFound => {}
        Err(e) => return Err(failed(e)),
    }
    OpenOptions::new()
        .write(true)
        .create_new(true)
        .mode(0o644)
        .custom_flags(libc::O_NOFOLLOW)
        .open(path)
        .map_err(failed)
}

/// Writes `bytes` into `path`, created anew.
pub fn write_new(path: &Path, bytes: &[u8]) -> io::Result<()> {
    let mut f = create_new(path)?;
    f.write_all(bytes)
        .and_then(|()| f.flush())
        .map_err(|e| io::Error::new(e.kind(), format!("cannot write {}: {e}", path.display())))
}

/// Makes `dir` ready for a report: created if missing; refused if it is
/// not a directory or cannot be written (the message says what to do);
/// the entries of an earlier report in it removed.
pub fn prepare_report_dir(dir: &Path) -> io::Result<()> {
    let refused = |what: String| {
        io::Error::new(
            io::ErrorKind::InvalidInput,
            format!(
                "--out {} {what}; give a directory this user can write (it is created if missing)",
                dir.display()
            ),
        )
    };
    match std::fs::metadata(dir) {
        Ok(m) if !m.is_dir() => return Err(refused("exists and is not a directory".into())),
        Ok(_) => {}
        Err(e) if e.kind() == io::ErrorKind::NotFound => {}
        Err(e) => return Err(refused(format!("cannot be used ({e})"))),
    }
    std::fs::create_dir_all(dir).map_err(|e| refused(format!("cannot be created ({e})")))?;
    // Can a file be made there at all (permissions, a read-only or full
    // file system)? Better to know before anything starts.
    let probe = dir.join(".hand-stack-write-probe");
    write_new(&probe, b"probe\n").map_err(|e| refused(format!("cannot be written ({e})")))?;
    let _ = std::fs::remove_file(&probe);
    for name in REPORT_ENTRIES {
        remove_entry(&dir.join(name)).map_err(|e| {
            refused(format!(
                "holds an earlier report whose {name} cannot be removed ({e})"
            ))
        })?;
    }
    Ok(())
}

/// Removes a file, a symlink, or a report's `histograms/` folder (its
/// histogram files, then the folder if that empties it).
fn remove_entry(path: &Path) -> io::Result<()> {
    let meta = match std::fs::symlink_metadata(path) {
        Ok(m) => m,
        Err(e) if e.kind() == io::ErrorKind::NotFound => return Ok(()),
        Err(e) => return Err(e),
    };
    if !meta.is_dir() {
        return std::fs::remove_file(path);
    }
    for entry in std::fs::read_dir(path)? {
        let p = entry?.path();
        let ours = p
            .extension()
            .and_then(|x| x.to_str())
            .is_some_and(|x| HISTOGRAM_FILES.contains(&x));
        if ours {
            std::fs::remove_file(&p)?;
        }
    }
    // Not empty: it holds something of the user's; leave it.
    let _ = std::fs::remove_dir(path);
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn an_earlier_report_is_removed_and_foreign_files_kept() {
        let d = tempfile::tempdir().unwrap();
        let dir = d.path();
        std::fs::write(dir.join("timeseries.csv"), "old").unwrap();
        std::fs::write(dir.join("summary.json"), "{}").unwrap();
        std::fs::create_dir(dir.join("histograms")).unwrap();
        std::fs::write(dir.join("histograms/plant_wakeup.hgrm"), "old").unwrap();
        std::fs::write(dir.join("notes.txt"), "mine").unwrap();
        prepare_report_dir(dir).unwrap();
        assert!(!dir.join("timeseries.csv").exists());
        assert!(!dir.join("summary.json").exists());
        assert!(!dir.join("histograms").exists());
        assert_eq!(
            std::fs::read_to_string(dir.join("notes.txt")).unwrap(),
            "mine"
        );
        assert!(!dir.join(".hand-stack-write-probe").exists());
    }

    #[test]
    fn a_file_or_an_unwritable_directory_is_refused_with_what_to_do() {
        let d = tempfile::tempdir().unwrap();
        let file = d.path().join("a-file");
        std::fs::write(&file, "x").unwrap();
        let e = prepare_report_dir(&file).unwrap_err().to_string();
        assert!(
            e.contains("is not a directory") && e.contains("give a directory"),
            "{e}"
        );
        let e = prepare_report_dir(&file.join("below"))
            .unwrap_err()
            .to_string();
        assert!(e.contains("cannot be used"), "{e}");
    }

    #[test]
    fn a_planted_symlink_is_replaced_not_followed() {
        let d = tempfile::tempdir().unwrap();
        let victim = d.path().join("victim");
        std::fs::write(&victim, "precious").unwrap();
        let report = d.path().join("summary.json");
        std::os::unix::fs::symlink(&victim, &report).unwrap();
        write_new(&report, b"{}").unwrap();
        assert_eq!(std::fs::read_to_string(&victim).unwrap(), "precious");
        assert_eq!(std::fs::read_to_string(&report).unwrap(), "{}");
        assert!(!std::fs::symlink_metadata(&report)
            .unwrap()
            .file_type()
            .is_symlink());
    }
}
