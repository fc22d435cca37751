//! Run manifests: outputs that cannot go stale.
//!
//! Every command that writes files leaves `manifest-<command>.toml` in its output directory:
//! the command, the aidnav version, a run id, its inputs (absolute path, size, SHA-256), its
//! settings, and the files it wrote (name, size, SHA-256). When the run has written its
//! outputs, [`Run::finish`] moves aside (renames into `stale/<command>-<run id>/`, never
//! deletes):
//! - what this command's earlier run listed (or, without a manifest, the files this command
//!   writes) that this run did not write again (`estimate --no-smooth` after `estimate`
//!   moves the old `smoothed.csv` aside);
//! - the outputs of every other run whose inputs this run replaced, and of the runs that
//!   read those, in turn (`simulate` into an estimate directory moves the estimate and its
//!   report aside).
//!
//! One run at a time writes a directory: [`Run::new`] creates it and takes an exclusive lock
//! on `DIR/.aidnav.lock` (`flock`, released by the system whatever ends the process, `kill
//! -9` included), held until the run and every clone of its lock ([`DirLock`]) are dropped; a
//! second run into the same directory is
//! refused at once, naming it. Two runs at once had written the same `*.partial` files: one
//! failed, the other ended with exit 0 and a garbled file that its manifest vouched for. The
//! run that takes the lock removes what a killed run left (its partial outputs and
//! temporary stores, by their exact names).
//!
//! Readers of a directory (`report`, `export`) take only files a manifest lists, and check
//! each against its size and hash ([`Manifest::verified`]); `report` also checks that
//! `truth.csv` comes from the run that wrote the dataset the estimate read.

use std::collections::BTreeMap;
use std::fs;
use std::io::Read;
use std::path::{Path, PathBuf};
use std::time::{SystemTime, UNIX_EPOCH};

use serde::{Deserialize, Serialize};
use sha2::{Digest, Sha256};

/// Errors of the manifest mechanism.
#[derive(Debug, thiserror::Error)]
pub enum ManifestError {
    /// I/O on a named file.
    #[error("{path}: {cause}")]
    Io {
        /// The file.
        path: String,
        /// What happened.
        cause: std::io::Error,
    },
    /// A manifest that does not parse.
    #[error("{path}: not a valid manifest: {what}")]
    Invalid {
        /// The manifest.
        path: String,
        /// What is wrong.
        what: String,
    },
    /// A listed file is missing or differs from what the manifest recorded.
    #[error("{path}: {what}")]
    Mismatch {
        /// The file.
        path: String,
        /// What differs.
        what: String,
    },
    /// Another run is writing the directory.
    #[error(
        "{dir}: another aidnav run is writing this directory (it holds {dir}/.aidnav.lock); wait for it to end or choose another output directory"
    )]
    Busy {
        /// The directory.
        dir: String,
    },
}

/// The partial outputs the commands write (`NAME.partial`, renamed to NAME when complete).
const PARTIAL_OUTPUTS: [&str; 9] = [
    "filter.csv",
    "innovations.csv",
    "smoothed.csv",
    "dataset.mcap",
    "estimator.toml",
    "truth.csv",
    "report.html",
    "live-filter.csv",
    "summary.txt",
];

/// Whether `name` is one of the temporary files a run writes: a partial output of
/// [`PARTIAL_OUTPUTS`], a run manifest's `manifest-*.toml.partial`, or a smoother's store
/// `aidnav-smoother-XXXXXX` / `aidnav-rows-XXXXXX` (six random characters).
fn is_leftover(name: &str) -> bool {
    if let Some(base) = name.strip_suffix(".partial") {
        return PARTIAL_OUTPUTS.contains(&base)
            || (base.starts_with("manifest-") && base.ends_with(".toml"));
    }
    ["aidnav-smoother-", "aidnav-rows-"].iter().any(|p| {
        name.strip_prefix(p)
            .is_some_and(|r| r.len() == 6 && r.chars().all(|c| c.is_ascii_alphanumeric()))
    })
}

/// Remove what runs killed in `dir` left (their partial outputs and temporary stores, a
/// smoother's store of a long mission being hundreds of MB): with the lock held no other run
/// can be writing them. Only those names ([`is_leftover`]; a user's `notes.partial` or
/// `aidnav-car.mcap` stays), files only; one that cannot be removed is left.
fn remove_leftovers(dir: &Path) {
    let Ok(entries) = fs::read_dir(dir) else {
        return;
    };
    for e in entries.flatten() {
        let name = e.file_name();
        if is_leftover(&name.to_string_lossy()) && e.file_type().is_ok_and(|t| t.is_file()) {
            let _ = fs::remove_file(e.path());
        }
    }
}

/// An exclusive hold on an output directory (see the module documentation). A clone is the
/// same hold, for a command whose steps are runs of their own (`aidnav pipeline`: simulate,
/// estimate, report); the directory is released when the last clone is dropped. A directory
/// this lock created is removed again when the lock ends with nothing in it but the lock file
/// (a refused run leaves no empty directory behind), with the parents it created; in a
/// directory that was there, a lock file this lock created goes if nothing else is in it.
#[derive(Clone, Debug)]
pub struct DirLock {
    _held: std::sync::Arc<Held>,
}

#[derive(Debug)]
struct Held {
    _file: fs::File,
    /// The lock file (absolute), when this lock created it: removed at the end if the
    /// directory then holds nothing else (a refused run into an empty directory leaves it
    /// empty).
    made_file: Option<PathBuf>,
    /// The directories this lock created (absolute), the deepest first: the directory and
    /// each parent it had to create (`-o a/b/c` where only `a`'s parent existed), and any
    /// `..` passed through (`new/..` creates `new`). Each is removed at the end if empty.
    created: Vec<PathBuf>,
}

impl Drop for Held {
    fn drop(&mut self) {
        // What is not empty stays (`remove_dir` refuses it): first those beside the lock
        // file (`new` of `new/..`), then, the lock file gone, the directory and its parents.
        let remove_dirs = || {
            for d in &self.created {
                let _ = fs::remove_dir(d);
            }
        };
        remove_dirs();
        if let Some(file) = &self.made_file
            && let Some(dir) = file.parent()
        {
            let only_lock = fs::read_dir(dir).is_ok_and(|entries| {
                entries
                    .flatten()
                    .all(|e| e.file_name() == std::ffi::OsStr::new(LOCK_FILE))
            });
            if only_lock {
                // Still held while removed: a run that opened the file meanwhile finds, once
                // it holds it, that it is no longer the directory's lock file and starts again
                // ([`lock_dir`]).
                let _ = fs::remove_file(file);
            }
        }
        remove_dirs();
    }
}

/// The lock file's name in a locked directory.
const LOCK_FILE: &str = ".aidnav.lock";

/// Create `dir` and any parents it lacks, one at a time; the absolute paths of those this
/// call created, the deepest first (what existed, or what another run created meanwhile, is
/// not listed: `a/../b` creates `a` and lists it, not the `b` that was there).
fn create_dirs(dir: &Path) -> std::io::Result<Vec<PathBuf>> {
    let mut created = Vec::new();
    // Component by component (`ancestors` would take `fresh/.`'s parent for `fresh`'s).
    let mut p = PathBuf::new();
    for c in dir.components() {
        p.push(c);
        match fs::create_dir(&p) {
            Ok(()) => created.push(fs::canonicalize(&p)?),
            Err(e) if e.kind() == std::io::ErrorKind::AlreadyExists && p.is_dir() => {}
            Err(e) if e.kind() == std::io::ErrorKind::AlreadyExists => {
                return Err(std::io::Error::other(
                    match (fs::read_link(&p), fs::metadata(&p)) {
                        (Ok(target), Err(_)) => format!(
                            "{} is a symbolic link to {}, which does not exist: create it or choose another output directory",
                            p.display(),
                            target.display()
                        ),
                        (Ok(target), Ok(_)) => format!(
                            "{} is a symbolic link to {}, which is not a directory",
                            p.display(),
                            target.display()
                        ),
                        (Err(_), _) => format!("{} is a file, not a directory", p.display()),
                    },
                ));
            }
            Err(e) => return Err(e),
        }
    }
    created.reverse();
    Ok(created)
}

/// Whether the open `file` is the one at `path` now (not one unlinked since it was opened).
fn same_file(file: &fs::File, path: &Path) -> bool {
    use std::os::unix::fs::MetadataExt;
    match (file.metadata(), fs::metadata(path)) {
        (Ok(a), Ok(b)) => a.dev() == b.dev() && a.ino() == b.ino(),
        _ => false,
    }
}

/// Create `dir` if needed and take its lock, or fail at once if another run holds it.
pub fn lock_dir(dir: &Path) -> Result<DirLock, ManifestError> {
    if dir.exists() && !dir.is_dir() {
        return Err(ManifestError::Io {
            path: dir.display().to_string(),
            cause: std::io::Error::other("a file, not a directory: choose an output directory"),
        });
    }
    let path = dir.join(LOCK_FILE);
    // Another run's lock may end, removing the directory it created and its lock file,
    // between this run's creating the directory and opening the file, or opening and locking
    // it: then again, a few times.
    let mut created = Vec::new();
    for attempt in 1.. {
        match create_dirs(dir) {
            Ok(c) => created.extend(c),
            // A directory on the way removed by another run's end meanwhile.
            Err(e) if e.kind() == std::io::ErrorKind::NotFound && attempt < 5 => continue,
            Err(e) => return Err(io(dir)(e)),
        }
        let open = |new: bool| {
            fs::OpenOptions::new()
                .create_new(new)
                .create(!new)
                .truncate(false)
                .write(true)
                .open(&path)
        };
        let (file, made) = match open(true) {
            Ok(f) => (Ok(f), true),
            Err(e) if e.kind() == std::io::ErrorKind::AlreadyExists => (open(false), false),
            Err(e) => (Err(e), false),
        };
        let file = match file {
            Ok(f) => f,
            Err(e) if e.kind() == std::io::ErrorKind::NotFound && attempt < 5 => continue,
            Err(e) => return Err(io(&path)(e)),
        };
        let held = |file: fs::File, created: Vec<PathBuf>| DirLock {
            _held: std::sync::Arc::new(Held {
                _file: file,
                made_file: made
                    .then(|| fs::canonicalize(dir).ok().map(|d| d.join(LOCK_FILE)))
                    .flatten(),
                created,
            }),
        };
        return match file.try_lock() {
            // Locked after another run's end unlinked it: no lock; again.
            Ok(()) if !same_file(&file, &path) => {
                if attempt < 5 {
                    continue;
                }
                Err(ManifestError::Busy {
                    dir: dir.display().to_string(),
                })
            }
            Ok(()) => {
                remove_leftovers(dir);
                Ok(held(file, created))
            }
            Err(fs::TryLockError::WouldBlock) => Err(ManifestError::Busy {
                dir: dir.display().to_string(),
            }),
            // A filesystem without locks (some network mounts): the run goes ahead unlocked,
            // as every run did before the lock.
            Err(fs::TryLockError::Error(cause))
                if matches!(cause.kind(), std::io::ErrorKind::Unsupported)
                    || cause.raw_os_error() == Some(37) =>
            {
                Ok(held(file, created))
            }
            Err(fs::TryLockError::Error(cause)) => Err(ManifestError::Io {
                path: path.display().to_string(),
                cause,
            }),
        };
    }
    unreachable!("the loop returns")
}

fn io(path: &Path) -> impl FnOnce(std::io::Error) -> ManifestError + '_ {
    move |cause| ManifestError::Io {
        path: path.display().to_string(),
        cause,
    }
}

/// A file a run read or wrote.
#[derive(Clone, Debug, PartialEq, Eq, Serialize, Deserialize)]
pub struct FileEntry {
    /// What the file was to the run (`dataset`, `config`, `scenario`, `truth`, ...), or for an
    /// output its name.
    pub role: String,
    /// Inputs: the absolute path (or `builtin:NAME`); outputs: the name in the directory.
    pub path: String,
    /// Size [bytes].
    pub bytes: u64,
    /// SHA-256, hex.
    pub sha256: String,
}

/// A run's manifest as stored.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Manifest {
    /// The command (`simulate`, `estimate`, ...).
    pub command: String,
    /// The program and version that ran it.
    pub version: String,
    /// Run id: UTC start time `YYYYMMDDTHHMMSS.mmmZ`.
    pub run_id: String,
    /// Settings (command-line choices), as text.
    #[serde(default)]
    pub settings: BTreeMap<String, String>,
    /// Inputs.
    #[serde(default)]
    pub input: Vec<FileEntry>,
    /// Outputs, in the manifest's directory.
    #[serde(default)]
    pub output: Vec<FileEntry>,
}

/// The manifest file name of a command.
pub fn file_name(command: &str) -> String {
    format!("manifest-{command}.toml")
}

/// SHA-256 of a file, hex, and its size.
pub fn hash_file(path: &Path) -> Result<(String, u64), ManifestError> {
    let mut f = fs::File::open(path).map_err(io(path))?;
    let mut h = Sha256::new();
    let mut buf = vec![0u8; 1 << 20];
    let mut n = 0u64;
    loop {
        let k = f.read(&mut buf).map_err(io(path))?;
        if k == 0 {
            break;
        }
        h.update(&buf[..k]);
        n += k as u64;
    }
    Ok((hex(&h.finalize()), n))
}

/// SHA-256 of bytes, hex.
pub fn hash_bytes(b: &[u8]) -> String {
    hex(&Sha256::digest(b))
}

fn hex(b: &[u8]) -> String {
    b.iter().map(|x| format!("{x:02x}")).collect()
}

/// UTC `YYYYMMDDTHHMMSS.mmmZ` of a time (civil date from days, H. Hinnant's algorithm).
fn utc_id(t: SystemTime) -> String {
    let d = t.duration_since(UNIX_EPOCH).unwrap_or_default();
    let secs = d.as_secs() as i64;
    let (days, rem) = (secs.div_euclid(86_400), secs.rem_euclid(86_400));
    let z = days + 719_468;
    let era = z.div_euclid(146_097);
    let doe = z - era * 146_097;
    let yoe = (doe - doe / 1460 + doe / 36_524 - doe / 146_096) / 365;
    let doy = doe - (365 * yoe + yoe / 4 - yoe / 100);
    let mp = (5 * doy + 2) / 153;
    let day = doy - (153 * mp + 2) / 5 + 1;
    let month = if mp < 10 { mp + 3 } else { mp - 9 };
    let year = yoe + era * 400 + i64::from(month <= 2);
    format!(
        "{year:04}{month:02}{day:02}T{:02}{:02}{:02}.{:03}Z",
        rem / 3600,
        rem / 60 % 60,
        rem % 60,
        d.subsec_millis()
    )
}

fn absolute(p: &Path) -> PathBuf {
    fs::canonicalize(p).unwrap_or_else(|_| {
        std::env::current_dir()
            .map(|d| d.join(p))
            .unwrap_or_else(|_| p.to_path_buf())
    })
}

/// Read `dir/manifest-<command>.toml`, `None` if there is none.
pub fn read(dir: &Path, command: &str) -> Result<Option<Manifest>, ManifestError> {
    read_file(&dir.join(file_name(command)))
}

fn read_file(p: &Path) -> Result<Option<Manifest>, ManifestError> {
    let text = match fs::read_to_string(p) {
        Ok(t) => t,
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => return Ok(None),
        Err(e) => return Err(io(p)(e)),
    };
    toml::from_str(&text)
        .map(Some)
        .map_err(|e| ManifestError::Invalid {
            path: p.display().to_string(),
            what: crate::policy::clip(e.message()).into_owned(),
        })
}

/// Every manifest in `dir`, with its file name.
pub fn all(dir: &Path) -> Result<Vec<(String, Manifest)>, ManifestError> {
    let mut out = Vec::new();
    let Ok(entries) = fs::read_dir(dir) else {
        return Ok(out);
    };
    let mut names: Vec<String> = entries
        .filter_map(|e| e.ok())
        .filter_map(|e| e.file_name().into_string().ok())
        .filter(|n| n.starts_with("manifest-") && n.ends_with(".toml"))
        .collect();
    names.sort();
    for n in names {
        if let Some(m) = read_file(&dir.join(&n))? {
            out.push((n, m));
        }
    }
    Ok(out)
}

impl Manifest {
    /// The output entry of `name`.
    pub fn output(&self, name: &str) -> Option<&FileEntry> {
        self.output.iter().find(|e| e.path == name)
    }

    /// The input entry with `role`.
    pub fn input(&self, role: &str) -> Option<&FileEntry> {
        self.input.iter().find(|e| e.role == role)
    }

    /// `dir/name` if this manifest lists it and the file has the recorded size and hash;
    /// `Ok(None)` if the manifest does not list it; an error if it is listed but missing or
    /// different (changed since the run that wrote it).
    pub fn verified(&self, dir: &Path, name: &str) -> Result<Option<PathBuf>, ManifestError> {
        let Some(e) = self.output(name) else {
            return Ok(None);
        };
        let p = dir.join(name);
        let shown = p.display().to_string();
        let (sha, bytes) = match hash_file(&p) {
            Ok(x) => x,
            Err(ManifestError::Io { cause, .. })
                if cause.kind() == std::io::ErrorKind::NotFound =>
            {
                return Err(ManifestError::Mismatch {
                    path: shown,
                    what: format!(
                        "listed in {} of run {} but missing",
                        file_name(&self.command),
                        self.run_id
                    ),
                });
            }
            Err(e) => return Err(e),
        };
        if sha != e.sha256 || bytes != e.bytes {
            return Err(ManifestError::Mismatch {
                path: shown,
                what: format!(
                    "changed since {} run {} wrote it ({bytes} bytes now, {} then; a different SHA-256): rerun that command",
                    self.command, self.run_id, e.bytes
                ),
            });
        }
        Ok(Some(p))
    }
}

/// A run being recorded: inputs and settings as it starts, outputs when it ends.
#[derive(Debug)]
pub struct Run {
    command: String,
    dir: PathBuf,
    started: SystemTime,
    settings: BTreeMap<String, String>,
    inputs: Vec<FileEntry>,
    _lock: DirLock,
}

impl Run {
    /// A run of `command` writing into `dir`: the directory is created and locked for it
    /// ([`lock_dir`]; [`ManifestError::Busy`] if another run holds it).
    pub fn new(command: &str, dir: &Path) -> Result<Self, ManifestError> {
        Ok(Self::with_lock(command, dir, lock_dir(dir)?))
    }

    /// A run of `command` writing into `dir`, whose lock the command took when it began
    /// writing ([`lock_dir`]).
    pub fn with_lock(command: &str, dir: &Path, lock: DirLock) -> Self {
        Self {
            command: command.to_owned(),
            dir: dir.to_path_buf(),
            started: SystemTime::now(),
            settings: BTreeMap::new(),
            inputs: Vec::new(),
            _lock: lock,
        }
    }

    /// Record an input file (hashed now, before the run reads it).
    pub fn input(&mut self, role: &str, path: &Path) -> Result<(), ManifestError> {
        let (sha256, bytes) = hash_file(path)?;
        self.inputs.push(FileEntry {
            role: role.to_owned(),
            path: absolute(path).display().to_string(),
            bytes,
            sha256,
        });
        Ok(())
    }

    /// Record an input that is not a file (a built-in scenario): its name and text.
    pub fn input_text(&mut self, role: &str, name: &str, text: &str) {
        self.inputs.push(FileEntry {
            role: role.to_owned(),
            path: name.to_owned(),
            bytes: text.len() as u64,
            sha256: hash_bytes(text.as_bytes()),
        });
    }

    /// Record a setting.
    pub fn setting(&mut self, key: &str, value: impl std::fmt::Display) {
        self.settings.insert(key.to_owned(), value.to_string());
    }

    /// The run has written `outputs` (names in its directory): hash them, move aside what
    /// is stale (see the module documentation), and write the manifest. `writes` lists every
    /// file this command can write, for a directory an earlier version left without a
    /// manifest. Returns the paths moved aside.
    pub fn finish(self, outputs: &[&str], writes: &[&str]) -> Result<Vec<PathBuf>, ManifestError> {
        let run_id = utc_id(self.started);
        let mut out = Vec::new();
        for name in outputs {
            let (sha256, bytes) = hash_file(&self.dir.join(name))?;
            out.push(FileEntry {
                role: (*name).to_owned(),
                path: (*name).to_owned(),
                bytes,
                sha256,
            });
        }
        let mine = file_name(&self.command);
        let mut moved = Vec::new();
        // 1. This command's earlier outputs that this run did not write again.
        let previous = read(&self.dir, &self.command)?;
        let (prev_id, prev_names): (String, Vec<String>) = match &previous {
            Some(m) => (
                m.run_id.clone(),
                m.output.iter().map(|e| e.path.clone()).collect(),
            ),
            None => (
                format!("unlisted-{run_id}"),
                writes.iter().map(|s| (*s).to_owned()).collect(),
            ),
        };
        let keep = |n: &str| outputs.contains(&n);
        let stale: Vec<String> = prev_names.into_iter().filter(|n| !keep(n)).collect();
        self.move_aside(&format!("{}-{prev_id}", self.command), &stale, &mut moved)?;
        // 2. Runs whose inputs this run replaced, and the runs that read theirs, in turn.
        let mut replaced: Vec<(PathBuf, String)> = out
            .iter()
            .map(|e| (absolute(&self.dir.join(&e.path)), e.sha256.clone()))
            .collect();
        let mut done = vec![mine.clone()];
        loop {
            let mut changed = false;
            for (file, m) in all(&self.dir)? {
                if done.contains(&file) {
                    continue;
                }
                let depends = m.input.iter().any(|i| {
                    replaced
                        .iter()
                        .any(|(p, sha)| Path::new(&i.path) == p && &i.sha256 != sha)
                });
                if !depends {
                    continue;
                }
                done.push(file.clone());
                changed = true;
                let names: Vec<String> = m
                    .output
                    .iter()
                    .map(|e| e.path.clone())
                    .filter(|n| !keep(n))
                    .chain(std::iter::once(file.clone()))
                    .collect();
                for e in &m.output {
                    replaced.push((absolute(&self.dir.join(&e.path)), String::new()));
                }
                self.move_aside(&format!("{}-{}", m.command, m.run_id), &names, &mut moved)?;
            }
            if !changed {
                break;
            }
        }
        // 3. The manifest, written whole and renamed into place.
        let m = Manifest {
            command: self.command.clone(),
            version: concat!("aidnav ", env!("CARGO_PKG_VERSION")).to_owned(),
            run_id,
            settings: self.settings,
            input: self.inputs,
            output: out,
        };
        let text = format!(
            "# aidnav run manifest: what this run read and wrote (SHA-256, checkable with sha256sum).\n# `aidnav report` and `aidnav export` read only files a manifest lists.\n{}",
            toml::to_string(&m).map_err(|e| ManifestError::Invalid {
                path: mine.clone(),
                what: e.to_string(),
            })?
        );
        let path = self.dir.join(&mine);
        let tmp = self.dir.join(format!("{mine}.partial"));
        fs::write(&tmp, text).map_err(io(&tmp))?;
        fs::rename(&tmp, &path).map_err(io(&path))?;
        Ok(moved)
    }

    fn move_aside(
        &self,
        group: &str,
        names: &[String],
        moved: &mut Vec<PathBuf>,
    ) -> Result<(), ManifestError> {
        for n in names {
            // Only plain names inside the directory (a hostile manifest cannot move files
            // elsewhere).
            if n.contains('/') || n.contains('\\') || n == ".." || n.is_empty() {
                continue;
            }
            let from = self.dir.join(n);
            if !from.exists() {
                continue;
            }
            let to_dir = self.dir.join("stale").join(group);
            fs::create_dir_all(&to_dir).map_err(io(&to_dir))?;
            let mut to = to_dir.join(n);
            let mut k = 1;
            while to.exists() {
                to = to_dir.join(format!("{n}.{k}"));
                k += 1;
            }
            fs::rename(&from, &to).map_err(io(&from))?;
            moved.push(to);
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn utc_ids_of_known_times() {
        let t = |s: u64| utc_id(UNIX_EPOCH + std::time::Duration::from_millis(s));
        assert_eq!(t(0), "19700101T000000.000Z");
        // 2000-02-29 12:34:56.789 UTC (a leap day).
        assert_eq!(t(951_827_696_789), "20000229T123456.789Z");
        // 2026-12-31 23:59:59 UTC.
        assert_eq!(t(1_798_761_599_000), "20261231T235959.000Z");
    }

    /// A second run into a locked directory is refused at once, naming it; the lock goes
    /// with the run that held it.
    #[test]
    fn one_run_at_a_time_writes_a_directory() {
        let d = tempfile::tempdir().unwrap();
        let first = Run::new("estimate", d.path()).unwrap();
        let e = Run::new("estimate", d.path()).unwrap_err();
        assert!(matches!(e, ManifestError::Busy { .. }), "{e}");
        assert!(
            e.to_string().contains("another aidnav run is writing"),
            "{e}"
        );
        assert!(lock_dir(d.path()).is_err());
        drop(first);
        let again = Run::new("simulate", d.path()).unwrap();
        again.finish(&[], &[]).unwrap();
        lock_dir(d.path()).unwrap();
    }

    /// A directory the lock created goes with the lock when nothing was written into it (a
    /// refused import had left an empty directory holding only the lock file); one that held
    /// anything, or that was there before, stays. A clone is the same hold.
    #[test]
    fn a_directory_the_lock_made_and_nothing_filled_goes_with_it() {
        let d = tempfile::tempdir().unwrap();
        let fresh = d.path().join("a/b");
        let lock = lock_dir(&fresh).unwrap();
        let clone = lock.clone();
        drop(lock);
        assert!(lock_dir(&fresh).is_err(), "the clone still holds it");
        drop(clone);
        // With the parent it created too (it had left `a`).
        assert!(!d.path().join("a").exists());
        // A parent that was there stays.
        fs::create_dir(d.path().join("p")).unwrap();
        drop(lock_dir(&d.path().join("p/q/r")).unwrap());
        assert!(d.path().join("p").is_dir() && !d.path().join("p/q").exists());
        let filled = d.path().join("filled");
        let lock = lock_dir(&filled).unwrap();
        fs::write(filled.join("filter.csv"), "x").unwrap();
        drop(lock);
        assert!(filled.join("filter.csv").is_file());
        let before = d.path().join("before");
        fs::create_dir(&before).unwrap();
        drop(lock_dir(&before).unwrap());
        assert!(before.is_dir());
        // Through `..` and `.`: what was there stays, what the lock made goes (a review's
        // cases: `new/../before/sub` had removed `before` and left `new`; `fresh/.` stayed).
        drop(lock_dir(&d.path().join("new/../before/sub")).unwrap());
        assert!(before.is_dir() && !before.join("sub").exists());
        assert!(!d.path().join("new").exists());
        drop(lock_dir(&d.path().join("fresh/.")).unwrap());
        assert!(!d.path().join("fresh").exists());
        // A directory that was there and empty is left empty by a run that wrote nothing (it
        // had kept the lock file); one whose lock file was there keeps it.
        let empty = d.path().join("empty");
        fs::create_dir(&empty).unwrap();
        drop(lock_dir(&empty).unwrap());
        assert_eq!(fs::read_dir(&empty).unwrap().count(), 0);
        fs::write(empty.join(LOCK_FILE), "").unwrap();
        drop(lock_dir(&empty).unwrap());
        assert!(empty.join(LOCK_FILE).is_file());
        // `new/..` is the directory that was there: `new` goes (it had stayed, and the lock
        // file with it).
        drop(lock_dir(&d.path().join("before/new/..")).unwrap());
        assert!(!before.join("new").exists() && !before.join(LOCK_FILE).exists());
        // A broken symbolic link is named as one (it had said "File exists").
        let link = d.path().join("link");
        std::os::unix::fs::symlink(d.path().join("nowhere"), &link).unwrap();
        let err = lock_dir(&link).unwrap_err().to_string();
        assert!(
            err.contains("is a symbolic link to") && err.contains("nowhere, which does not exist"),
            "{err}"
        );
    }

    /// What a killed run left (its partial outputs and temporary stores) is removed when the
    /// next run takes the directory; its outputs and other files stay.
    #[test]
    fn a_killed_runs_leftovers_go_when_the_next_run_takes_the_directory() {
        let d = tempfile::tempdir().unwrap();
        let dir = d.path();
        for n in [
            "aidnav-smoother-3rHlOA",
            "aidnav-rows-THR3P5",
            "filter.csv.partial",
            "manifest-estimate.toml.partial",
            "filter.csv",
            "notes.txt",
            // A user's files that look alike stay (a probe's `aidnav-car.mcap`, the run's
            // own input, had been deleted).
            "aidnav-car.mcap",
            "aidnav-smoother-notes.txt",
            "notes.partial",
        ] {
            fs::write(dir.join(n), "x").unwrap();
        }
        fs::create_dir(dir.join("aidnav-archive")).unwrap();
        let _run = Run::new("estimate", dir).unwrap();
        let mut left: Vec<String> = fs::read_dir(dir)
            .unwrap()
            .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
            .collect();
        left.sort();
        assert_eq!(
            left,
            [
                ".aidnav.lock",
                "aidnav-archive",
                "aidnav-car.mcap",
                "aidnav-smoother-notes.txt",
                "filter.csv",
                "notes.partial",
                "notes.txt"
            ]
        );
    }

    #[test]
    fn sha256_of_a_known_text() {
        assert_eq!(
            hash_bytes(b"abc"),
            "ba7816bf8f01cfea414140de5dae2223b00361a396177a9cb410ff61f20015ad"
        );
    }

    #[test]
    fn a_rerun_moves_aside_what_it_does_not_rewrite_and_the_runs_that_depend_on_it() {
        let d = tempfile::tempdir().unwrap();
        let dir = d.path();
        let w = |n: &str, s: &str| fs::write(dir.join(n), s).unwrap();
        // simulate -> dataset; estimate reads it -> filter + smoothed; report reads those.
        w("dataset.mcap", "data 1");
        Run::new("simulate", dir)
            .unwrap()
            .finish(&["dataset.mcap"], &[])
            .unwrap();
        w("filter.csv", "f1");
        w("smoothed.csv", "s1");
        let mut e = Run::new("estimate", dir).unwrap();
        e.input("dataset", &dir.join("dataset.mcap")).unwrap();
        e.finish(&["filter.csv", "smoothed.csv"], &[]).unwrap();
        w("report.html", "r1");
        let mut r = Run::new("report", dir).unwrap();
        r.input("filter", &dir.join("filter.csv")).unwrap();
        r.finish(&["report.html"], &[]).unwrap();
        // estimate --no-smooth: smoothed.csv is moved aside, and the report that read the old
        // filter.csv with it.
        w("filter.csv", "f2");
        let mut e = Run::new("estimate", dir).unwrap();
        e.input("dataset", &dir.join("dataset.mcap")).unwrap();
        let moved = e.finish(&["filter.csv"], &[]).unwrap();
        let names: Vec<String> = moved
            .iter()
            .map(|p| p.file_name().unwrap().to_string_lossy().into_owned())
            .collect();
        assert!(names.contains(&"smoothed.csv".to_owned()), "{names:?}");
        assert!(names.contains(&"report.html".to_owned()), "{names:?}");
        assert!(!dir.join("smoothed.csv").exists() && !dir.join("report.html").exists());
        assert!(moved.iter().all(|p| p.exists()), "moved, not deleted");
        let m = read(dir, "estimate").unwrap().unwrap();
        assert!(m.output("smoothed.csv").is_none());
        assert!(m.verified(dir, "filter.csv").unwrap().is_some());
        // A new simulation moves the estimate aside (its dataset was replaced).
        w("dataset.mcap", "data 2");
        let moved = Run::new("simulate", dir)
            .unwrap()
            .finish(&["dataset.mcap"], &[])
            .unwrap();
        assert!(!dir.join("filter.csv").exists(), "{moved:?}");
        assert!(read(dir, "estimate").unwrap().is_none());
        // A listed file changed by hand is refused.
        w("dataset.mcap", "data 3");
        let m = read(dir, "simulate").unwrap().unwrap();
        let e = m.verified(dir, "dataset.mcap").unwrap_err().to_string();
        assert!(e.contains("changed since simulate run"), "{e}");
    }
}
