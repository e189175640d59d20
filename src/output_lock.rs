//! One writer per data-set directory: the OS lock that `dump` and `merge` take on
//! `DIR/.dump.lock`.
//!
//! The lock is an advisory `flock` held for as long as the returned file is open, so the OS
//! releases it when the process ends, however it ends; there is no stale lock to clean up.
//! It does not keep readers out, and on NFS a `flock` may be local to each client, so it
//! only holds writers off one another on the same machine.

use std::path::Path;

use anyhow::{bail, Context, Result};

/// The lock file that makes one writer at a time the only writer of a directory.
pub const LOCK_FILE: &str = ".dump.lock";

/// Take the exclusive lock on `dir` (an OS advisory lock on [`LOCK_FILE`], held until the
/// returned file is dropped or the process ends), or fail at once if another process holds
/// it, naming the directory and, where it can be told, the other process and its command.
///
/// # Errors
/// When the lock file cannot be opened or locked, or another process holds the lock.
pub fn lock_output(dir: &Path) -> Result<std::fs::File> {
    let path = dir.join(LOCK_FILE);
    let file = std::fs::OpenOptions::new()
        .create(true)
        .truncate(false)
        .write(true)
        .open(&path)
        .with_context(|| format!("--out: cannot open the lock file {}", path.display()))?;
    match file.try_lock() {
        Ok(()) => Ok(file),
        Err(std::fs::TryLockError::WouldBlock) => {
            let pid = lock_holder(&file);
            let command = pid.and_then(holder_subcommand).map_or_else(
                || "`circumspect dump` or `merge`".to_string(),
                |c| format!("`circumspect {c}`"),
            );
            let holder = pid.map_or_else(String::new, |pid| format!(" (process {pid})"));
            bail!(
                "--out {}: another {command}{holder} is writing to this directory; wait for it to finish, or write elsewhere",
                dir.display()
            )
        }
        Err(std::fs::TryLockError::Error(e)) => {
            Err(e).with_context(|| format!("--out: cannot lock {}", path.display()))
        }
    }
}

/// The process holding a `flock` on `file`, from `/proc/locks` (Linux; `None` elsewhere or
/// when it cannot be told).
fn lock_holder(file: &std::fs::File) -> Option<u32> {
    #[cfg(target_os = "linux")]
    {
        use std::os::unix::fs::MetadataExt;
        let inode = file.metadata().ok()?.ino();
        let locks = std::fs::read_to_string("/proc/locks").ok()?;
        // "1: FLOCK  ADVISORY  WRITE 12345 08:01:1234567 0 EOF": pid, then major:minor:inode.
        locks.lines().find_map(|line| {
            let fields: Vec<&str> = line.split_whitespace().collect();
            let (kind, pid, id) = (fields.get(1)?, fields.get(4)?, fields.get(5)?);
            let same = *kind == "FLOCK" && id.rsplit(':').next()?.parse::<u64>().ok()? == inode;
            same.then(|| pid.parse().ok()).flatten()
        })
    }
    #[cfg(not(target_os = "linux"))]
    {
        let _ = file;
        None
    }
}

/// The subcommand (`dump` or `merge`) that process `pid` runs, from `/proc/PID/cmdline`
/// (Linux; `None` elsewhere, or when it is not a circumspect writer we can name).
fn holder_subcommand(pid: u32) -> Option<&'static str> {
    let cmdline = std::fs::read(format!("/proc/{pid}/cmdline")).ok()?;
    let mut args = cmdline.split(|&b| b == 0);
    args.next()?; // the program; the CLI has no global flags, so the subcommand comes next
    match args.next()? {
        b"dump" => Some("dump"),
        b"merge" => Some("merge"),
        _ => None,
    }
}
